"""fp32 against bf16 for the batched matrix products of the update, and which one the
``bf16-mixed`` size rule (``EnsembleLinear.bf16_min_macs``) picks.

For each layer shape of Hopper-v5 (batch 100, T = 5) at the member counts the targets use, it times
a layer's three products (forward, and the backward's weight and input gradients, each a ``bmm``) in
fp32 and in bf16, eager, and prints microseconds per call. On the 2-core AMX machine a bf16 call
costs about 35 us more than its fp32 one whatever its size, so below about 3 million multiply-adds fp32
is the faster.

    python benchmarks/bf16_small_matmul.py [--threads 1]

With ``--update ACTOR SEEDS`` it times whole compiled TD3 updates instead (Hopper-v5, batch 100),
interleaved in one process against drift: fp32, bf16-mixed with every product in bf16
(``bf16_min_macs = 0``), and bf16-mixed with the size rule.

    python benchmarks/bf16_small_matmul.py --update mdc-san 1 --threads 2
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import torch

from mdcsan.ensemble import EnsembleLinear

# (members, rows, in, out): critic layers at 2 x seeds members, actor layers at seeds members;
# rows are the batch (100) or batch x T (500)
SHAPES = [
    (e, m, k, n)
    for e in (1, 2, 5, 10)
    for m, k, n in [(100, 14, 256), (100, 11, 256), (100, 110, 256), (100, 256, 256), (500, 256, 256),
                    (500, 256, 30), (100, 256, 3), (100, 256, 1)]
]


def _time_us(fn, reps: int) -> float:
    for _ in range(10):
        fn()
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t) / reps * 1e6


def layer_us(e: int, m: int, k: int, n: int, dtype: torch.dtype, reps: int) -> float:
    """Microseconds for one layer's forward product and its two backward products."""
    x, w = torch.randn(e, m, k, dtype=dtype), torch.randn(e, k, n, dtype=dtype)
    g = torch.randn(e, m, n, dtype=dtype)
    return (_time_us(lambda: torch.bmm(x, w), reps) + _time_us(lambda: torch.bmm(x.transpose(1, 2), g), reps)
            + _time_us(lambda: torch.bmm(g, w.transpose(1, 2)), reps))


def update_ms(actor: str, seeds: int, rounds: int) -> dict[str, float]:
    """Median milliseconds per compiled update for fp32, bf16 everywhere and the size rule."""
    from mdcsan.config import TrainConfig
    from mdcsan.train import prepare_run

    def trainer(precision: str, min_macs: int | None):
        cfg = TrainConfig(env="Hopper-v5", actor=actor, seeds=list(range(seeds)), total_steps=10**9,
                          eval_every=10**9, start_steps=300, batch_size=100, buffer_size=5000, progress=False,
                          fused=True, precision=precision)
        tr = prepare_run(cfg, tempfile.mkdtemp())
        if min_macs is not None:
            td3 = tr.algorithm
            for net in (td3.actor, td3.critic, td3.actor_target, td3.critic_target):
                for m in net.modules():
                    if isinstance(m, EnsembleLinear):
                        m.bf16_min_macs = min_macs
        for _ in range(400):
            a, _ = tr.collect.act(tr.acting, tr.algorithm.explore, tr.step)
            tr.collect.step(a, tr.step + 1)
            tr.step += 1
        for _ in range(30):
            tr.algorithm.update(tr.replay.sample(100))
        return tr

    trainers = {"fp32": trainer("fp32", None), "bf16 everywhere": trainer("bf16-mixed", 0),
                "bf16 size rule": trainer("bf16-mixed", None)}
    times: dict[str, list[float]] = {k: [] for k in trainers}
    for _ in range(rounds):
        for name, tr in trainers.items():
            batches = [tr.replay.sample(100) for _ in range(40)]
            t = time.perf_counter()
            for b in batches:
                tr.algorithm.update(b)
            times[name].append((time.perf_counter() - t) / 40 * 1e3)
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--reps", type=int, default=200)
    p.add_argument("--update", nargs=2, metavar=("ACTOR", "SEEDS"), help="time whole updates instead")
    p.add_argument("--rounds", type=int, default=25, help="interleaved rounds of 40 updates (--update)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.update:
        actor, seeds = args.update[0], int(args.update[1])
        print(f"{actor}, {seeds} seed(s), {args.threads} thread(s), median ms per update over {args.rounds} rounds")
        for name, ms in update_ms(actor, seeds, args.rounds).items():
            print(f"  {name:16s} {ms:.3f}")
        return
    print(f"torch {torch.__version__}, {args.threads} thread(s); us per layer (forward + 2 backward products)")
    print(f"{'members':>7} {'rows':>4} {'in':>3} {'out':>3} {'MACs':>10} {'fp32':>7} {'bf16':>7} {'bf16/fp32':>9}"
          f" {'rule picks':>10} {'faster':>6}")
    for e, m, k, n in SHAPES:
        macs = e * m * k * n
        fp32, bf16 = (layer_us(e, m, k, n, dt, args.reps) for dt in (torch.float32, torch.bfloat16))
        pick = "bf16" if macs >= EnsembleLinear.bf16_min_macs else "fp32"
        print(f"{e:7d} {m:4d} {k:3d} {n:3d} {macs:10d} {fp32:7.0f} {bf16:7.0f} {bf16 / fp32:9.2f} {pick:>10}"
              f" {'bf16' if bf16 < fp32 else 'fp32':>6}", flush=True)


if __name__ == "__main__":
    main()
