"""Time the compiled actor-loss pass through the frozen twin critic (Q1 forward, gradient with
respect to the action) with the MLPs' ReLU (``mdcsan.ensemble.relu``) against ``torch.relu``,
whose backward TorchInductor saves as a bool mask.

    python benchmarks/relu_mask.py [THREADS]

Hopper sizes: 11-dim observations, 3-dim actions, batch 100, critics (256, 256); E seeds.
"""

import statistics
import sys
import time

import torch

import mdcsan.ensemble as ensemble
from mdcsan.critics import TwinCritic


def time_pass(seeds: int, precision: str, relu_fn, repeats: int = 200) -> float:
    """Median ms of one compiled Q1 forward and action-gradient backward."""
    torch._dynamo.reset()
    ensemble.relu = relu_fn
    critic = TwinCritic(11, 3, range(seeds)).requires_grad_(False)
    obs, act = torch.randn(seeds, 100, 11), torch.randn(seeds, 100, 3, requires_grad=True)
    q1 = torch.compile(critic.q1, dynamic=False)

    def run() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16-mixed"):
            q = q1(obs, act).float().mean(dim=1)
        torch.autograd.grad(q.sum(), act)

    for _ in range(5):
        run()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        run()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def main() -> None:
    torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    print("| seeds | precision | torch.relu (ms) | mdcsan relu (ms) | ratio |")
    print("|---|---|---|---|---|")
    ours = ensemble.relu
    try:
        for seeds in (1, 5):
            for precision in ("fp32", "bf16-mixed"):
                old, new = time_pass(seeds, precision, torch.relu), time_pass(seeds, precision, ours)
                print(f"| {seeds} | {precision} | {old:.3f} | {new:.3f} | {old / new:.2f} |", flush=True)
    finally:
        ensemble.relu = ours


if __name__ == "__main__":
    main()
