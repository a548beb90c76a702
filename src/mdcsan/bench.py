"""``mdcsan bench``: steady-state training throughput, where the time goes, memory and GFLOP/s.

It runs the training loop's own pieces (:meth:`~mdcsan.collect.Collector.act`,
:meth:`~mdcsan.collect.Collector.step`, the algorithm's update on a sampled batch: TD3's, or
``--algo``'s) after a warm-up that fills the replay store and compiles what is compiled, then
times ``--steps`` environment steps with one gradient step each, and one evaluation.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import multiprocessing.synchronize
import queue
import resource
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode

from .config import (
    LONG_RUN_STEPS,
    TrainConfig,
    add_flags,
    env_kwargs_words,
    given_settings,
    machine_settings,
    seed_blocks,
)
from .envs import check_task
from .errors import UserError
from .machine import cpu_cores
from .train import Trainer, prepare_run

#: The seeds ``mdcsan bench`` trains together unless told otherwise.
DEFAULT_SEEDS = tuple(range(10))
#: The training settings ``mdcsan bench`` takes, as flags of ``mdcsan train``.
BENCHED = ("env", "env_kwargs", "actor", "algo", "log_std", "coding", "neuron", "seeds", "batch_size", "buffer_size",
           "eval_episodes", "device", "precision", "fused", "workers")
#: Where ``mdcsan bench``'s defaults differ from training's.
BENCH_DEFAULTS: dict[str, Any] = {"seeds": list(DEFAULT_SEEDS), "eval_episodes": 2, "fused": True}


def bench_config(warmup: int, **settings: Any) -> TrainConfig:
    """The training settings of a benchmark: ``settings`` (:class:`~mdcsan.config.TrainConfig`
    fields) in a run that never evaluates or stops by itself, shows no progress bar, and takes
    ``warmup`` uniform random steps before the policy acts and updates begin."""
    return TrainConfig(**{"eval_episodes": BENCH_DEFAULTS["eval_episodes"], **settings}, total_steps=10 ** 9,
                       eval_every=10 ** 9, start_steps=warmup, progress=False)


def check_bench(cfg: TrainConfig, steps: int, warmup: int) -> None:
    """Raise :class:`UserError` for a benchmark that cannot run: the settings ``cfg``
    (:func:`bench_config`), ``steps`` timed steps after ``warmup`` random ones."""
    if not cfg.seeds or steps < 1 or warmup < cfg.batch_size:
        raise UserError(f"need at least one seed, --steps >= 1 and --warmup >= the batch size ({cfg.batch_size})")
    cfg.validate()


def check_processes(processes: int, seeds: Sequence[int]) -> None:
    """Raise :class:`UserError` unless ``processes`` can split ``seeds``, one seed each at least."""
    if processes < 1 or processes > len(seeds):
        raise UserError(f"--workers must be between 1 and the number of seeds ({len(seeds)}), got {processes}")


def benchmark(env: str = "Hopper-v5", actor: str = "mdc-san", seeds: Sequence[int] = DEFAULT_SEEDS,
              steps: int = 3000, warmup: int = 300, device: str = "cpu", fused: bool = True, precision: str = "fp32",
              eval_episodes: int = 2, threads: int | None = None, batch_size: int = 100,
              buffer_size: int = TrainConfig.buffer_size, coding: str | None = None, neuron: str | None = None,
              algo: str = TrainConfig.algo, log_std: str = TrainConfig.log_std,
              env_kwargs: Mapping[str, Any] | None = None, ready: Callable[[], object] | None = None) -> dict[str, Any]:
    """Measure ``steps`` training steps of ``seeds`` trained together after ``warmup`` random
    steps and ``warmup // 3`` warm-up training steps; ``ready`` (if given) is
    called between the warm-up and the timed steps. The replay store has training's capacity
    unless ``buffer_size`` says otherwise, so per-step costs that grow with it show. Returns a
    flat dict of figures (see ``mdcsan bench --help``). ``coding`` and ``neuron``: a spiking actor's
    (None: the actor's own); ``algo`` and ``log_std``: the algorithm (:mod:`mdcsan.algorithms`);
    ``env_kwargs``: keyword arguments of ``gymnasium.make`` for the task."""
    cfg = bench_config(warmup, env=env, env_kwargs=dict(env_kwargs or {}), actor=actor, algo=algo, log_std=log_std,
                       coding=coding, neuron=neuron, seeds=list(seeds), eval_episodes=eval_episodes,
                       batch_size=batch_size, buffer_size=buffer_size, device=device, fused=fused, precision=precision)
    check_bench(cfg, steps, warmup)
    if threads:
        torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory(prefix="mdcsan-bench-") as tmp:
        trainer = prepare_run(cfg, Path(tmp))
        try:
            return _measure(trainer, steps, warmup, ready)
        finally:
            trainer.close()


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _measure(trainer: Trainer, steps: int, warmup: int, ready: Callable[[], object] | None) -> dict[str, Any]:
    cfg, dev, algorithm = trainer.cfg, trainer.device, trainer.algorithm

    def one_step(times: dict[str, float] | None) -> None:
        t0 = time.perf_counter()
        a, _ = trainer.collect.act(trainer.acting, algorithm.explore, trainer.step)
        _sync(dev)
        t1 = time.perf_counter()
        trainer.collect.step(a, trainer.step + 1)
        trainer.step += 1
        t2 = time.perf_counter()
        if trainer.step > cfg.start_steps:
            algorithm.update(trainer.replay.sample(cfg.batch_size))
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
    if ready is not None:
        ready()
    times = {"act": 0.0, "env": 0.0, "update": 0.0}
    start = time.perf_counter()
    for _ in range(steps):
        one_step(times)
    train_s = time.perf_counter() - start
    window = [start, time.perf_counter()]  # system-wide monotonic clock: comparable across processes
    # counted after the timed steps: compiled code runs slower for the rest of the process once a
    # FlopCounterMode has been active (measured 2x for mdc-san)
    with FlopCounterMode(display=False) as flops:
        algorithm.update(trainer.replay.sample(cfg.batch_size))
    update_flops = flops.get_total_flops()

    t0 = time.perf_counter()
    trainer.evaluate()
    eval_s = time.perf_counter() - t0
    e = len(cfg.seeds)
    per_seed = steps / train_s
    return {
        "env": cfg.env, "env_kwargs": cfg.env_kwargs, "actor": cfg.actor, "algo": cfg.algo,
        "coding": trainer.actor.options.get("coding"),
        "neuron": trainer.actor.options.get("neuron"), "seeds": e, "first_seed": cfg.seeds[0], "processes": 1,
        "steps": steps, "device": cfg.device,
        "fused": cfg.use_fused(),
        "precision": cfg.precision, "batch_size": cfg.batch_size, "buffer_size": cfg.buffer_size,
        "threads": torch.get_num_threads(),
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
        "timed_window": window,
    }


def _child(kwargs: dict[str, Any], barrier: multiprocessing.synchronize.Barrier,
           results: multiprocessing.Queue) -> None:
    try:
        results.put(("ok", benchmark(**kwargs, ready=lambda: barrier.wait(timeout=3600))))
    except BaseException as exc:  # report any failure to the parent, and release the others
        barrier.abort()
        results.put(("error", f"{type(exc).__name__}: {exc}"))


def benchmark_workers(processes: int, seeds: Sequence[int] = DEFAULT_SEEDS, threads: int | None = None,
                      **kwargs: Any) -> dict[str, Any]:
    """Split ``seeds`` into ``processes`` near-equal blocks and benchmark each block in its own
    process, all at once, their timed steps started together (as ``mdcsan train --workers`` runs
    them). Aggregate throughput = all timed seed-steps over the span from the first process's
    start to the last one's end.

    ``kwargs`` are :func:`benchmark`'s; ``threads`` defaults to the cores divided among the processes.
    """
    check_processes(processes, seeds)
    threads = threads or max(1, cpu_cores() // processes)
    ctx = multiprocessing.get_context("spawn")
    barrier, results = ctx.Barrier(processes), ctx.Queue()
    children = [ctx.Process(target=_child, args=(dict(kwargs, seeds=block, threads=threads), barrier, results))
                for block in seed_blocks(list(seeds), processes)]
    for c in children:
        c.start()
    outcomes: list[tuple[str, Any]] = []
    while len(outcomes) < len(children):
        try:
            outcomes.append(results.get(timeout=5))
        except queue.Empty:  # a process killed before it could report: stop the others
            dead = [c.exitcode for c in children if c.exitcode not in (None, 0)]
            if dead:
                for c in children:
                    c.terminate()
                raise UserError(f"a benchmark process died (exit status {dead[0]}) before reporting; "
                                "run with --workers 1 to see its error") from None
    for c in children:
        c.join()
    errors = [msg for kind, msg in outcomes if kind == "error"]
    if errors:
        raise UserError(f"a benchmark process failed: {errors[0]}")
    parts = sorted((r for _, r in outcomes), key=lambda r: r["first_seed"])
    span = max(r["timed_window"][1] for r in parts) - min(r["timed_window"][0] for r in parts)
    total = sum(r["seeds"] * r["steps"] for r in parts)
    agg = dict(parts[0])
    agg.update({
        "seeds": len(seeds), "first_seed": seeds[0], "processes": processes,
        "seed_steps_per_s": round(total / span, 2), "steps_per_s_per_seed": round(total / span / len(seeds), 2),
        "time_split_s": {k: round(sum(r["time_split_s"][k] for r in parts), 3) for k in parts[0]["time_split_s"]},
        "update_ms": round(sum(r["update_ms"] for r in parts) / processes, 3),
        "update_gflop": round(sum(r["update_gflop"] for r in parts), 4),
        "achieved_gflop_per_s": round(sum(r["achieved_gflop_per_s"] for r in parts), 1),
        "warmup_s": max(r["warmup_s"] for r in parts),
        "peak_rss_mb": round(sum(r["peak_rss_mb"] for r in parts), 1),
        "timed_window": [min(r["timed_window"][0] for r in parts), max(r["timed_window"][1] for r in parts)],
        "per_process": parts,
    })
    return agg


def format_result(r: dict[str, Any]) -> str:
    split = r["time_split_s"]
    total = sum(split.values())
    parts = ", ".join(f"{k} {v:.2f} s ({100 * v / total:.0f}%)" for k, v in split.items())
    procs = f" in each of {r['processes']} processes" if r["processes"] > 1 else ""
    task = " ".join([r["env"], *env_kwargs_words(r["env_kwargs"])])
    return (f"{task} {r['actor']} {r['algo']} x{r['seeds']} seeds ({r['device']}, {r['precision']}, "
            f"fused={r['fused']}, {r['threads']} threads{procs})\n"
            f"  per seed   {r['steps_per_s_per_seed']:.1f} steps/s\n"
            f"  aggregate  {r['seed_steps_per_s']:.1f} seed-steps/s\n"
            f"  time       {parts}\n"
            f"  update     {r['update_ms']:.2f} ms, {r['update_gflop']:.3f} GFLOP, "
            f"{r['achieved_gflop_per_s']:.1f} GFLOP/s\n"
            f"  memory     peak RSS {r['peak_rss_mb']:.0f} MB"
            + (f", peak CUDA {r['peak_cuda_mb']:.0f} MB" if r["peak_cuda_mb"] is not None else "")
            + f"\n  warm-up    {r['warmup_s']:.1f} s (random steps, first updates, compilation)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench", help="measure training throughput",
        description="Steady-state training throughput (environment steps with one gradient step each) after a "
        "warm-up, per seed and in aggregate, the time split into acting, environment, update and one evaluation, "
        "peak memory and achieved GFLOP/s of the update.")
    add_flags(p, list(BENCHED), defaults=BENCH_DEFAULTS,
              helps={"seeds": "seeds trained together",
                     "fused": f"compile the update and the spiking neurons' timesteps, as training runs of at "
                     f"least {LONG_RUN_STEPS} steps do",
                     "precision": f"fp32 or bf16-mixed (default: what a training run of {LONG_RUN_STEPS} steps "
                     "takes on this machine)",
                     "workers": f"split the seeds among N processes run at once and report their aggregate "
                     f"(default: what a training run of {LONG_RUN_STEPS} steps takes on this machine)",
                     "eval_episodes": "episodes of the timed evaluation"})
    p.add_argument("--steps", type=int, default=3000, help="measured steps (default 3000)")
    p.add_argument("--warmup", type=int, default=300, help="random steps before the measured ones (default 300)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads per process (default: the cores divided among the workers)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``mdcsan bench``: print the figures of :func:`benchmark` (or :func:`benchmark_workers`)."""
    defaults = TrainConfig()
    kwargs = {**{k: getattr(defaults, k) for k in BENCHED}, **BENCH_DEFAULTS, **given_settings(args)}
    given_workers = kwargs.pop("workers")
    # every setting checked, and the task made once, before a note is printed or a process started
    check_bench(bench_config(args.warmup, **kwargs), args.steps, args.warmup)
    if given_workers is not None:
        check_processes(given_workers, kwargs["seeds"])
    check_task(kwargs["env"], kwargs["env_kwargs"])
    # what a long training run with these settings would take on this machine
    layout, notes = machine_settings(TrainConfig(**{k: kwargs[k] for k in ("env", "actor", "seeds", "device",
                                                                            "precision")},
                                                 workers=given_workers, total_steps=LONG_RUN_STEPS))
    workers = layout.workers or 1
    kwargs.update(steps=args.steps, warmup=args.warmup, precision=layout.precision)
    if not args.json:
        for note in notes:
            print(note)
    if workers == 1:
        result = benchmark(threads=args.threads, **kwargs)
    else:
        result = benchmark_workers(workers, threads=args.threads, **kwargs)
    print(json.dumps(result) if args.json else format_result(result))
    return 0
