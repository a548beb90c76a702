"""``mdcsan bench``: steady-state training throughput, where the time goes, memory and GFLOP/s.

It runs the training loop's own pieces (``Trainer.act``, ``Trainer.env_step``, the TD3 update on a
sampled batch) after a warm-up that fills the replay store and compiles what is compiled, then
times ``--steps`` environment steps with one gradient step each, and one evaluation.
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode

from .actors import ACTORS
from .errors import UserError
from .td3 import PRECISIONS
from .train import TrainConfig, prepare_run


def benchmark(env: str = "Hopper-v5", actor: str = "mdc-san", seeds: int = 10, steps: int = 3000,
              warmup: int = 300, device: str = "cpu", fused: bool = True, precision: str = "fp32",
              eval_episodes: int = 2, threads: int | None = None, batch_size: int = 100) -> dict[str, Any]:
    """Measure ``steps`` training steps of ``seeds`` seeds after ``warmup`` random steps and
    ``warmup // 3`` warm-up training steps. Returns a flat dict of figures (see ``mdcsan bench --help``)."""
    if seeds < 1 or steps < 1 or warmup < batch_size:
        raise UserError(f"need --seeds >= 1, --steps >= 1 and --warmup >= the batch size ({batch_size})")
    if threads:
        torch.set_num_threads(threads)
    cfg = TrainConfig(env=env, actor=actor, seeds=list(range(seeds)), total_steps=10 ** 9, eval_every=10 ** 9,
                      eval_episodes=eval_episodes, start_steps=warmup, batch_size=batch_size,
                      buffer_size=warmup + steps + 1000, device=device, progress=False, fused=fused,
                      precision=precision)
    with tempfile.TemporaryDirectory(prefix="mdcsan-bench-") as tmp:
        trainer = prepare_run(cfg, tmp)
        try:
            return _measure(trainer, steps, warmup)
        finally:
            trainer.close()


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _measure(trainer, steps: int, warmup: int) -> dict[str, Any]:
    cfg, dev, td3 = trainer.cfg, trainer.device, trainer.td3

    def one_step(times: dict[str, float] | None) -> None:
        t0 = time.perf_counter()
        a, _ = trainer.act()
        _sync(dev)
        t1 = time.perf_counter()
        trainer.env_step(a)
        trainer.step += 1
        t2 = time.perf_counter()
        if trainer.step > cfg.start_steps:
            td3.update(trainer.replay.sample(cfg.batch_size))
            _sync(dev)
        t3 = time.perf_counter()
        if times is not None:
            times["act"] += t1 - t0
            times["env"] += t2 - t1
            times["update"] += t3 - t2

    compile_start = time.perf_counter()
    for _ in range(warmup + max(warmup // 3, 20)):
        one_step(None)
    warm_s = time.perf_counter() - compile_start
    times = {"act": 0.0, "env": 0.0, "update": 0.0}
    start = time.perf_counter()
    for _ in range(steps):
        one_step(times)
    train_s = time.perf_counter() - start
    # counted after the timed steps: compiled code runs slower for the rest of the process once a
    # FlopCounterMode has been active (measured 2x for mdc-san)
    with FlopCounterMode(display=False) as flops:
        td3.update(trainer.replay.sample(cfg.batch_size))
    update_flops = flops.get_total_flops()

    t0 = time.perf_counter()
    trainer.evaluate()
    eval_s = time.perf_counter() - t0
    e = len(cfg.seeds)
    per_seed = steps / train_s
    return {
        "env": cfg.env, "actor": cfg.actor, "seeds": e, "steps": steps, "device": cfg.device,
        "fused": cfg.use_fused(),
        "precision": cfg.precision, "batch_size": cfg.batch_size, "threads": torch.get_num_threads(),
        "torch": torch.__version__, "steps_per_s_per_seed": round(per_seed, 2),
        "seed_steps_per_s": round(per_seed * e, 2),
        "time_split_s": {"act": round(times["act"], 3), "env": round(times["env"], 3),
                         "update": round(times["update"], 3), "eval": round(eval_s, 3)},
        "update_ms": round(times["update"] / steps * 1e3, 3),
        "update_gflop": round(update_flops / 1e9, 4),
        "achieved_gflop_per_s": round(update_flops * steps / max(times["update"], 1e-9) / 1e9, 1),
        "warmup_s": round(warm_s, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "peak_cuda_mb": round(torch.cuda.max_memory_allocated() / 2 ** 20, 1) if dev.type == "cuda" else None,
    }


def format_result(r: dict[str, Any]) -> str:
    split = r["time_split_s"]
    total = sum(split.values())
    parts = ", ".join(f"{k} {v:.2f} s ({100 * v / total:.0f}%)" for k, v in split.items())
    return (f"{r['env']} {r['actor']} x{r['seeds']} seeds ({r['device']}, {r['precision']}, "
            f"fused={r['fused']}, {r['threads']} threads)\n"
            f"  per seed   {r['steps_per_s_per_seed']:.1f} steps/s\n"
            f"  aggregate  {r['seed_steps_per_s']:.1f} seed-steps/s\n"
            f"  time       {parts}\n"
            f"  update     {r['update_ms']:.2f} ms, {r['update_gflop']:.3f} GFLOP, {r['achieved_gflop_per_s']:.1f} GFLOP/s\n"
            f"  memory     peak RSS {r['peak_rss_mb']:.0f} MB"
            + (f", peak CUDA {r['peak_cuda_mb']:.0f} MB" if r["peak_cuda_mb"] is not None else "")
            + f"\n  warm-up    {r['warmup_s']:.1f} s (random steps, first updates, compilation)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench", help="measure training throughput",
        description="Steady-state training throughput (environment steps with one gradient step each) after a "
        "warm-up, per seed and in aggregate, the time split into acting, environment, update and one evaluation, "
        "peak memory and achieved GFLOP/s of the update.")
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--actor", default="mdc-san", choices=list(ACTORS))
    p.add_argument("--seeds", type=int, default=10, help="number of seeds trained together (default 10)")
    p.add_argument("--steps", type=int, default=3000, help="measured steps (default 3000)")
    p.add_argument("--warmup", type=int, default=300, help="random steps before the measured ones (default 300)")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--precision", default="fp32", choices=PRECISIONS)
    p.add_argument("--no-fused", dest="fused", action="store_false", help="the plain update and neuron loop, not compiled")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--eval-episodes", type=int, default=2, help="episodes of the timed evaluation (default 2)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    result = benchmark(args.env, args.actor, args.seeds, args.steps, args.warmup, args.device, args.fused,
                       args.precision, args.eval_episodes, args.threads)
    print(json.dumps(result) if args.json else format_result(result))
    return 0
