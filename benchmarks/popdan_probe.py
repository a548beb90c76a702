"""Where Pop-DAN's actions saturate: the pre-tanh values, the output units, the hidden layers and
each parameter group's gradient and update over the first updates of a run, for dan and pop-dan.

    python benchmarks/popdan_probe.py --envs Hopper-v5 Walker2d-v5 --seeds 0 1 2 3 4 \
        --configs dan pop-dan:linear pop-dan:relu pop-dan:sigmoid \
        --out benchmarks/results/popdan-probe/probe-DATE.csv.gz    # then the summary it prints
    python benchmarks/popdan_probe.py --summary benchmarks/results/popdan-probe/probe-DATE.csv.gz

Each configuration trains as ``mdcsan train`` would (the reproduction's protocol and today's
defaults: 10k uniform random steps, then one update per step, batch 100), all seeds in one
process, for ``--steps`` environment steps (default 13000: the first 3000 updates). Every
``--every`` updates that train the actor, on that update's batch, it records per seed:

- ``z_p50``, ``z_p90``, ``z_p99``: percentiles of |z|, z the pre-tanh action ``[B, M]``;
- ``z_flat``: the fraction of z with tanh'(z) = 1 - tanh(z)^2 below 1e-6 (|z| > 7.25; in float32
  tanh' is exactly 0 from |z| = 9.01), ``act_sat``: the fraction with |tanh z| > 0.99 (what
  progress.csv's ``act_saturated`` counts for the acting policy);
- ``u_p50``, ``u_p99``, ``u_neg`` (pop-dan): |u| percentiles and the negative fraction of the
  M x J output units u the group decoder reads;
- ``hK_dead``: the fraction of hidden layer K's ReLU units that are 0 for the whole batch;
- ``grad:NAME``, ``step:NAME``: per parameter group, the gradient's norm and the update's norm
  relative to the parameter's, ``|d theta| / |theta|``.

Rows go to ``--out`` as CSV (env, config, seed, update, step, metric, value); the summary gives per
seed the share of recorded updates with ``act_sat`` > 0.9, with ``z_flat`` > 0.5 and with no actor
gradient at all (every group's norm exactly 0), and the medians of ``z_flat``, ``z_p99`` and
``u_p99`` over the last third of the updates.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import statistics
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import IO

import torch
from torch import Tensor

from mdcsan.actors import DAN, PopDAN
from mdcsan.config import TrainConfig
from mdcsan.train import prepare_run

#: tanh'(z) below this counts as flat.
FLAT = 1e-6
#: |tanh z| above this counts as saturated (progress.csv's ``act_saturated``).
SATURATED = 0.99
FIELDS = ("env", "config", "seed", "update", "step", "metric", "value")


def open_text(path: Path, mode: str) -> IO[str]:
    """``path`` opened as text for CSV (``mode`` "r" or "a"), through gzip when it ends in ``.gz``."""
    if path.suffix == ".gz":
        return gzip.open(path, mode + "t", newline="")
    return open(path, mode, newline="")


def percentile(x: Tensor, q: float) -> Tensor:
    """Per seed, the q-quantile of ``x [E, ...]`` over everything but the seed axis."""
    return torch.quantile(x.flatten(1), q, dim=1)


def measurements(actor: DAN | PopDAN, obs: Tensor) -> dict[str, Tensor]:
    """Per-seed ``[E]`` statistics of the layers on normalised observations ``obs [E, B, obs_dim]``,
    read by hooks on the actor's own forward pass: each linear layer's output (the hidden ones
    before their ReLU) and, for pop-dan, the units its group decoder reads."""
    seen: dict[str, Tensor] = {}
    hooks = [layer.register_forward_hook(lambda m, i, o, k=k: seen.__setitem__(f"layer{k}", o))
             for k, layer in enumerate(actor.mlp.layers)]
    if isinstance(actor, PopDAN):
        hooks.append(actor.decoder.register_forward_hook(lambda m, i, o: seen.__setitem__("units", i[0])))
    try:
        with torch.no_grad():
            z = actor.pre_action(obs)[0]
    finally:
        for h in hooks:
            h.remove()
    out = {f"z_p{q}": percentile(z.abs(), q / 100) for q in (50, 90, 99)}
    out["z_flat"] = ((1 - torch.tanh(z) ** 2) < FLAT).float().flatten(1).mean(1)
    out["act_sat"] = (torch.tanh(z).abs() > SATURATED).float().flatten(1).mean(1)
    if "units" in seen:
        units = seen["units"]
        out["u_p50"], out["u_p99"] = percentile(units.abs(), 0.5), percentile(units.abs(), 0.99)
        out["u_neg"] = (units < 0).float().flatten(1).mean(1)
    for k in range(1, len(actor.mlp.layers)):
        out[f"h{k}_dead"] = (seen[f"layer{k - 1}"].amax(dim=1) <= 0).float().mean(1)
    return out


def probe(env: str, config: str, seeds: list[int], steps: int, start_steps: int, every: int,
          writer: csv.DictWriter) -> None:
    """Train ``config`` (``dan`` or ``pop-dan:OUTPUT``) on ``env`` for ``steps`` steps, writing the
    measurements of every ``every``-th actor update."""
    actor_name, _, pop_output = config.partition(":")
    cfg = TrainConfig(env=env, actor=actor_name, seeds=seeds, total_steps=steps, eval_every=steps, eval_episodes=1,
                      start_steps=start_steps,
                      pop_output=pop_output or None, progress=False, fused=False)
    with tempfile.TemporaryDirectory() as tmp, prepare_run(cfg, Path(tmp) / "run") as trainer:
        actor, td3 = trainer.actor, trainer.algorithm
        assert isinstance(actor, DAN | PopDAN)
        params = dict(actor.named_parameters())
        actor_updates = 0
        for step in range(1, steps + 1):
            a, _ = trainer.collect.act(trainer.acting, trainer.algorithm.explore, step - 1)
            trainer.collect.step(a, step)
            for _ in range(cfg.updates_at(step)):
                batch = trainer.replay.sample(cfg.batch_size)
                trains_actor = (td3.updates + 1) % td3.cfg.policy_delay == 0
                record = trains_actor and actor_updates % every == 0
                if record:
                    rows = measurements(actor, trainer.norm.normalize(batch.obs))
                    before = {n: p.detach().clone() for n, p in params.items()}
                td3.update(batch)
                actor_updates += trains_actor
                if not record:
                    continue
                for n, p in params.items():
                    assert p.grad is not None
                    rows[f"grad:{n}"] = p.grad.flatten(1).norm(dim=1)
                    rows[f"step:{n}"] = (p.detach() - before[n]).flatten(1).norm(dim=1) / before[n].flatten(1).norm(
                        dim=1)
                for metric, values in rows.items():
                    for s, v in zip(seeds, values.tolist(), strict=True):
                        writer.writerow({"env": env, "config": config, "seed": s, "update": td3.updates,
                                         "step": step, "metric": metric, "value": f"{v:.6g}"})
        print(f"{env} {config}: {td3.updates} updates", file=sys.stderr, flush=True)


def last_third(m: dict[str, list[tuple[int, float]]], name: str) -> str:
    """The median of metric ``name`` over the last third of its records, or a dash without any."""
    values = [v for _, v in m.get(name, [])]
    return f"{statistics.median(values[-max(1, len(values) // 3):]):.2f}" if values else "–"


def summary(path: Path) -> str:
    """A markdown table per (env, config, seed) of the measurements in ``path``."""
    series: dict[tuple[str, str, int], dict[str, list[tuple[int, float]]]] = defaultdict(lambda: defaultdict(list))
    with open_text(path, "r") as f:
        for r in csv.DictReader(f):
            series[(r["env"], r["config"], int(r["seed"]))][r["metric"]].append((int(r["update"]), float(r["value"])))
    head = ("| env | config | seed | act_sat > 0.9 | z_flat > 0.5 | no actor gradient | first update act_sat > 0.9 "
            "| z_flat, last third | z_p99, last third | u_p99, last third | act_sat, last |\n"
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    lines = [head]
    for (env, config, seed), m in sorted(series.items()):
        sat, flat = m["act_sat"], m["z_flat"]
        first = next((u for u, v in sat if v > 0.9), None)
        grads = [m[name] for name in m if name.startswith("grad:")]
        # an update whose gradient is exactly zero for every parameter group: the actor learns nothing
        none = sum(all(g[i][1] == 0.0 for g in grads) for i in range(len(sat))) / len(sat)
        lines.append(f"| {env} | {config} | {seed} | {sum(v > 0.9 for _, v in sat) / len(sat):.0%} "
                     f"| {sum(v > 0.5 for _, v in flat) / len(flat):.0%} | {none:.0%} "
                     f"| {first if first is not None else '–'} | {last_third(m, 'z_flat')} "
                     f"| {last_third(m, 'z_p99')} | {last_third(m, 'u_p99')} | {sat[-1][1]:.2f} |")
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=["Hopper-v5", "Walker2d-v5"], metavar="ID")
    p.add_argument("--configs", nargs="+", default=["dan", "pop-dan:linear"], metavar="CONFIG",
                   help="dan, or pop-dan:OUTPUT, OUTPUT one of --pop-output's choices (default: dan pop-dan:linear)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4], metavar="S")
    p.add_argument("--steps", type=int, default=13_000, help="environment steps per seed (default 13000)")
    p.add_argument("--start-steps", type=int, default=10_000, help="uniform random steps first (default 10000)")
    p.add_argument("--every", type=int, default=20, help="record every N-th actor update (default 20)")
    p.add_argument("--out", type=Path, help="CSV of the measurements, gzipped if it ends in .gz (appended to)")
    p.add_argument("--summary", type=Path, metavar="CSV", help="only print the summary of an earlier --out")
    args = p.parse_args()
    if args.summary is not None:
        print(summary(args.summary))
        return 0
    if args.out is None:
        p.error("--out is required unless --summary is given")
    torch.set_num_threads(1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    new = not args.out.exists()
    with open_text(args.out, "a") as f:
        writer = csv.DictWriter(f, FIELDS)
        if new:
            writer.writeheader()
        for env in args.envs:
            for config in args.configs:
                probe(env, config, args.seeds, args.steps, args.start_steps, args.every, writer)
                f.flush()
    print(summary(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
