"""The evaluation protocol: noise-free episodes, vectorised over seeds and episodes.

Episode k of every evaluation is reset with seed ``seed_base + k``: evaluation seeds do not depend
on training, and every seed and evaluation point is judged on the same starting states.
``mdcsan eval`` evaluates a run folder's saved policies as its training evaluated them
(:func:`evaluate_run`), so the policies of its last evaluation give that row of
``evaluations.csv`` again.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .actors import stack_members
from .config import add_flags, env_kwargs_words, from_record, given_settings, read_record
from .envs import check_task, make_env, to_bounds
from .errors import UserError
from .replay import RunningNorm
from .runs import Policy, evaluation_rows, last_evaluations, load_policy, policy_seeds
from .torch_ops import compile_static

#: ``act(obs [E, n, obs_dim], active [E, n]) -> actions [E, n, act_dim]`` in the task's bounds.
ActFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: ``act(obs [E, n, obs_dim], active [E, n]) -> (actions [E, n, act_dim], firing rates {layer: [E, n]})``.
RatedActFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, dict[str, np.ndarray]]]
#: An E-seed actor's forward pass: normalised observations ``[E, n, obs_dim]`` -> (actions in
#: [-1, 1] ``[E, n, act_dim]``, firing rates ``{layer: [E, n]}``).
Forward = Callable[[Tensor], tuple[Tensor, dict[str, Tensor]]]
#: Episodes per evaluation of a folder that records none (an imported policy's).
DEFAULT_EPISODES = 10


class Evaluator:
    """E x n evaluation tasks, made once (with the keyword arguments ``env_kwargs`` of
    ``gymnasium.make``) and reused at every evaluation."""

    def __init__(self, env_id: str, n_groups: int, episodes: int, seed_base: int = 0,
                 max_steps: int | None = None, *, env_kwargs: Mapping[str, Any] | None = None) -> None:
        if episodes < 1:
            raise UserError(f"the number of evaluation episodes must be at least 1, got {episodes}")
        self.envs = [[make_env(env_id, env_kwargs=env_kwargs) for _ in range(episodes)] for _ in range(n_groups)]
        self.n_groups, self.episodes, self.seed_base = n_groups, episodes, seed_base
        limit = self.envs[0][0].spec.max_episode_steps if self.envs[0][0].spec else None
        self.max_steps = max_steps or limit or 1000

    def run(self, act: ActFn) -> dict[str, np.ndarray]:
        """Run one episode in every task; returns ``returns`` and ``lengths`` ``[E, n]``."""
        e, n = self.n_groups, self.episodes
        obs = np.stack([np.stack([env.reset(seed=self.seed_base + k)[0] for k, env in enumerate(row)])
                        for row in self.envs])
        returns = np.zeros((e, n))
        lengths = np.zeros((e, n), dtype=np.int64)
        active = np.ones((e, n), dtype=bool)
        for _ in range(self.max_steps):
            actions = act(obs, active)
            for i, j in zip(*np.nonzero(active), strict=True):
                o, r, term, trunc, _ = self.envs[i][j].step(actions[i, j])
                obs[i, j] = o
                returns[i, j] += r
                lengths[i, j] += 1
                if term or trunc:
                    active[i, j] = False
            if not active.any():
                break
        return {"returns": returns, "lengths": lengths}

    def close(self) -> None:
        for row in self.envs:
            for env in row:
                env.close()


def summarize(result: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-group ``return_mean``, ``return_std`` (population std over episodes), ``length_mean``."""
    r = result["returns"]
    return {"return_mean": r.mean(1), "return_std": r.std(1), "length_mean": result["lengths"].mean(1)}


def evaluate_with_rates(evaluator: Evaluator, act: RatedActFn) -> dict[str, Any]:
    """One evaluation (:meth:`Evaluator.run`) of an actor that reports its layers' firing rates as
    it acts: :func:`summarize`'s per-group figures ``[E]`` and ``rates {layer: [E]}``, each layer's
    rate averaged over the steps of the episodes still running."""
    rate_sum: dict[str, np.ndarray] = {}
    counts = np.zeros(evaluator.n_groups)

    def actions(obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        a, rates = act(obs, active)
        w = active.astype(np.float64)
        for layer, r in rates.items():
            rate_sum[layer] = rate_sum.get(layer, 0.0) + (r * w).sum(1)
        counts[:] += w.sum(1)
        return a

    result = summarize(evaluator.run(actions))
    return {**result, "rates": {layer: s / np.maximum(counts, 1) for layer, s in rate_sum.items()}}


def policies_act(policies: list[Policy]) -> ActFn:
    """Batch every seed's policy into one ``ActFn``."""
    def act(obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        return np.stack([p.act(obs[i]) for i, p in enumerate(policies)])
    return act


def actor_act(forward: Forward, normalize: Callable[[Tensor], Tensor], act_low: np.ndarray, act_high: np.ndarray,
              device: torch.device | str) -> RatedActFn:
    """How an evaluation acts with an E-seed actor, in training and in ``mdcsan eval`` alike: raw
    observations ``[E, n, obs_dim]`` as float32 on ``device``, ``normalize``, ``forward`` without
    gradients, its actions mapped onto ``[act_low, act_high]`` and its firing rates."""
    def act(obs: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        with torch.no_grad():
            a, stats = forward(normalize(torch.as_tensor(obs, dtype=torch.float32, device=device)))
        return to_bounds(a.cpu().numpy(), act_low, act_high), {k: r.cpu().numpy() for k, r in stats.items()}
    return act


def run_protocol(run_dir: Path) -> dict[str, Any]:
    """How ``run_dir``'s training evaluated: ``seed_base`` (its ``eval_seed``), ``episodes``,
    ``fused`` (whether its actor ran compiled), ``blocks`` (the seeds it evaluated together: its
    worker blocks, else all its seeds) and ``env_kwargs`` (the keyword arguments its task was made
    with). A folder not trained by ``mdcsan train`` (an imported policy's) gets seed base 0,
    :data:`DEFAULT_EPISODES` episodes, no compilation, one block and the task's defaults."""
    record = read_record(run_dir) if (Path(run_dir) / "config.json").is_file() else {}
    if "total_steps" not in record:
        return {"seed_base": 0, "episodes": DEFAULT_EPISODES, "fused": False,
                "blocks": [record.get("seeds", policy_seeds(run_dir))], "env_kwargs": {}}
    cfg = from_record(record)
    return {"seed_base": cfg.eval_seed, "episodes": cfg.eval_episodes, "fused": cfg.use_fused(),
            "blocks": record.get("worker_seeds") or [cfg.seeds], "env_kwargs": cfg.env_kwargs}


def evaluate_block(policies: Sequence[Policy], episodes: int, seed_base: int, fused: bool,
                   env_kwargs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Evaluate seeds trained together as their run evaluated them: one E-seed actor
    (:func:`~mdcsan.actors.stack_members`) acting on every seed's episodes at once, observations
    normalised by the run's statistics exactly as in training, on the CPU, the forward pass
    compiled as the run's was (``fused``). Random input spikes are drawn from torch's generator
    seeded with the first seed (training drew them from its running generator: such runs repeat
    their numbers here, but not their training's). The task is made with ``env_kwargs``. Returns
    :func:`evaluate_with_rates`'s result."""
    first = policies[0]
    actor = stack_members([p.actor for p in policies]).eval()
    mean, var = (torch.as_tensor(np.stack([getattr(p, k) for p in policies])) for k in ("obs_mean", "obs_var"))
    norm = RunningNorm.with_moments(mean, var, clip=first.clip, eps=first.eps, mode=first.obs_norm)
    forward = compile_static(actor.forward_with_stats, "cpu") if fused else actor.forward_with_stats
    evaluator = Evaluator(first.env_id, len(policies), episodes, seed_base, env_kwargs=env_kwargs)
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(first.seed)
            return evaluate_with_rates(evaluator, actor_act(forward, norm.normalize, first.act_low, first.act_high,
                                                            "cpu"))
    finally:
        evaluator.close()


def evaluate_run(run_dir: Path, episodes: int | None = None, seeds: list[int] | None = None,
                 seed_base: int | None = None, fused: bool | None = None,
                 env_kwargs: Mapping[str, Any] | None = None) -> dict[int, dict[str, float]]:
    """Evaluate the saved policies of a run folder as its training evaluated them
    (:func:`run_protocol`, :func:`evaluate_block`): ``episodes``, ``seed_base``, ``fused`` and
    ``env_kwargs`` (its task's keyword arguments) default to the run's, and each block of seeds
    trained together is evaluated whole (``seeds``: report only these). On the kind of CPU and
    the PyTorch that trained it, the policies of a run's last evaluation (with a deterministic
    input coding) give that evaluation's numbers in ``evaluations.csv`` to the bit. Returns per
    seed ``return_mean``, ``return_std``, ``length_mean``."""
    available = policy_seeds(run_dir)
    if not available:
        raise UserError(f"{run_dir} holds no policies: is it a run folder that reached an evaluation?")
    wanted = available if seeds is None else seeds
    missing = sorted(set(wanted) - set(available))
    if missing:
        raise UserError(f"{run_dir} has no policy for seeds {missing}; seeds with policies: {available}")
    protocol = run_protocol(run_dir)
    blocks = [[s for s in block if s in available] for block in protocol["blocks"]]
    blocks += [[s] for s in available if not any(s in block for block in blocks)]
    results: dict[int, dict[str, float]] = {}
    for block in blocks:
        if not set(block) & set(wanted):
            continue
        stats = evaluate_block([load_policy(run_dir, s) for s in block], episodes or protocol["episodes"],
                               protocol["seed_base"] if seed_base is None else seed_base,
                               protocol["fused"] if fused is None else fused,
                               protocol["env_kwargs"] if env_kwargs is None else env_kwargs)
        results.update({s: {k: float(stats[k][i]) for k in ("return_mean", "return_std", "length_mean")}
                        for i, s in enumerate(block)})
    return {s: results[s] for s in wanted}


def against_recorded(run_dir: Path, results: Mapping[int, Mapping[str, float]]) -> str:
    """A line comparing ``results`` (of :func:`evaluate_run` with the run's own protocol) with the
    rows of ``evaluations.csv`` at the steps its policies were written (each seed's last row for
    policy files that do not record their step): equal to the bit, or the largest relative
    difference."""
    rows, last = evaluation_rows(run_dir), last_evaluations(run_dir)
    steps = {s: load_policy(run_dir, s).step for s in results}
    unrecorded = sorted(f"{s} (step {step})" for s, step in steps.items() if step is not None and (s, step) not in rows)
    if unrecorded:
        return f"{run_dir}'s evaluations.csv has no row for the policies of seeds {', '.join(unrecorded)}"
    recorded = {s: rows[s, step] if step is not None else last[s] for s, step in steps.items()
                if step is not None or s in last}
    if not recorded:
        return f"{run_dir} records no evaluation of these seeds to compare with"
    keys = ("return_mean", "return_std", "length_mean")
    diffs = [abs(results[s][k] - float(row[k])) / max(abs(float(row[k])), 1e-12)
             for s, row in recorded.items() for k in keys]
    where = f"evaluations.csv at step {', '.join(sorted({row['step'] for row in recorded.values()}, key=int))}"
    if max(diffs) == 0:
        return f"the same returns, standard deviations and lengths as {where}, to the bit"
    reasons = "another kind of CPU or PyTorch than the run's, or a random input coding"
    if None in steps.values():
        reasons += ", or policies newer than that row"
    return f"differs from {where} by up to {max(diffs):.2g} relative ({reasons})"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a run folder's saved policies",
                       description="Evaluate each seed's saved policy without exploration noise, as the run's "
                       "training evaluated it (its episodes, reset seeds and seed blocks), and print, per seed, the "
                       "mean and standard deviation of the return; with the run's protocol, also whether they "
                       "equal the run's last evaluation in evaluations.csv. Episode k is reset with seed "
                       "SEED_BASE + k.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    p.add_argument("--episodes", type=int, default=None,
                   help=f"episodes per seed (default: the run's --eval-episodes, else {DEFAULT_EPISODES})")
    p.add_argument("--seed", type=int, nargs="+", default=None, dest="seeds", help="only these seeds")
    p.add_argument("--seed-base", type=int, default=None,
                   help="reset seed of the first episode (default: the run's --eval-seed, else 0)")
    p.add_argument("--fused", action=argparse.BooleanOptionalAction, default=None,
                   help="compile the actor's forward pass (default: as the run did, which its last evaluation's "
                   "numbers need; --no-fused skips minutes of compilation and rounds differently)")
    p.add_argument("--video", type=Path, metavar="OUT.mp4",
                   help="instead, render one episode (reset with SEED_BASE) of the first seed given, or the lowest, "
                   "offscreen to an MP4 file")
    p.add_argument("--max-steps", type=int, default=1000, help="longest video episode, in steps (default 1000)")
    add_flags(p, ["env_kwargs"], helps={
        "env_kwargs": "keyword arguments of gymnasium.make for the task instead of the run's --env-kwargs, KEY=VALUE "
        "each, read as `mdcsan train --env-kwargs` reads them; none: the task's defaults (default: the run's)"})
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    protocol = run_protocol(args.run_dir)
    seed_base = protocol["seed_base"] if args.seed_base is None else args.seed_base
    env_kwargs = given_settings(args).get("env_kwargs", protocol["env_kwargs"])
    own_task = env_kwargs == protocol["env_kwargs"]
    first = args.seeds[0] if args.seeds else None
    if not own_task:
        env_id = load_policy(args.run_dir, first).env_id
        check_task(env_id, env_kwargs)  # before a video or minutes of compilation
        print(f"on {env_id} made with {' '.join(env_kwargs_words(env_kwargs)) or 'its defaults'}, not as the run "
              "trained")
    if args.video is not None:
        from .video import render_episode

        policy = load_policy(args.run_dir, first)
        path = render_episode(policy.env_id, policy.act, args.video, seed=seed_base, max_steps=args.max_steps,
                              env_kwargs=env_kwargs)
        print(f"seed {policy.seed}: wrote {path}")
        return 0
    if args.fused is not False and protocol.get("fused"):
        print("compiling the actor's forward pass as the run did (minutes with a cold compilation cache; "
              "--no-fused skips it)", file=sys.stderr)
    episodes = args.episodes or protocol["episodes"]
    results = evaluate_run(args.run_dir, episodes, args.seeds, seed_base, args.fused, env_kwargs)
    print(f"{'seed':>6} {'return_mean':>12} {'return_std':>11} {'length_mean':>12}")
    for s, r in results.items():
        print(f"{s:>6} {r['return_mean']:>12.1f} {r['return_std']:>11.1f} {r['length_mean']:>12.1f}")
    means = np.array([r["return_mean"] for r in results.values()])
    print(f"{'all':>6} {means.mean():>12.1f} {means.std():>11.1f}   ({len(means)} seeds x {episodes} episodes)")
    as_trained = args.fused in (None, protocol["fused"])
    if episodes == protocol["episodes"] and seed_base == protocol["seed_base"] and as_trained and own_task:
        print(against_recorded(args.run_dir, results))
    return 0
