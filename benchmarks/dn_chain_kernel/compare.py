"""The DN chain kernel (`dn_chain.c` through `chain_op.py`) against the library's compiled chain.

    python benchmarks/dn_chain_kernel/compare.py [--rounds 2]

First checks that the kernel's spikes equal the plain step loop's (`run_layer`) bitwise and its
input gradient to 1e-5, for a constant input and one per step, in eager mode and inside a compiled
`torch.func.grad_and_value` graph. Then times the kernel alone (five seeds, batch 100, 256 neurons,
T = 5, one thread) beside a copy of a tensor of the spikes' size, and whole compiled mdc-san TD3
updates (bf16-mixed, one thread; five seeds, one seed) with and without the kernel, each in a
process of its own, interleaved. An experiment of the speed issue (benchmarks/results/history/2026-12-16.md,
'A first neuron-chain kernel'); the library does not use the kernel.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
import chain_op  # noqa: E402

from mdcsan.actors import make_actor  # noqa: E402
from mdcsan.critics import TwinCritic  # noqa: E402
from mdcsan.neurons import DN, run_layer  # noqa: E402
from mdcsan.replay import Batch, RunningNorm  # noqa: E402
from mdcsan.td3 import TD3, TD3Config  # noqa: E402

E, B, N, T = 5, 100, 256, 5


def timed(fn, repeats: int = 100) -> float:
    for _ in range(10):
        fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def check() -> None:
    neuron = DN()
    for constant in (True, False):
        torch.manual_seed(0)
        syn = torch.randn(3, 7, 70) * 0.7 if constant else torch.randn(3, T, 7, 70) * 0.7
        weights = torch.randn(3, T, 7, 70)
        leaf = syn.clone().requires_grad_(True)
        plain = run_layer(neuron, leaf, T, constant)
        (plain_grad,) = torch.autograd.grad((plain * weights).sum(), leaf)
        leaf = syn.clone().requires_grad_(True)
        fast = chain_op.kernel_layer(neuron, leaf, T, constant)
        (grad,) = torch.autograd.grad((fast * weights).sum(), leaf)
        compiled = torch.compile(torch.no_grad()(torch.func.grad(
            lambda s, c=constant, w=weights: (chain_op.kernel_layer(neuron, s * 1.0, T, c) * w).sum())))(syn)
        assert torch.equal(fast, plain.detach())
        torch.testing.assert_close(grad, plain_grad, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(compiled, plain_grad, rtol=1e-5, atol=1e-5)
        print(f"{'constant input' if constant else 'input per step'}: spikes equal, gradient max |diff| "
              f"{(grad - plain_grad).abs().max():.1e} eager, {(compiled - plain_grad).abs().max():.1e} compiled")


def kernel_alone() -> None:
    params = [0.5, *DN().theta, 0.5, 0.5]
    for constant in (True, False):
        syn = torch.randn(E, B, N) * 0.7 if constant else torch.randn(E, T, B, N) * 0.7
        grad, spikes = torch.randn(E, T, B, N), torch.empty(E, T, B, N)
        fwd = timed(lambda s=syn, c=constant: torch.ops.mdcsan_bench.dn_chain(s, c, T, params))
        bwd = timed(lambda s=syn, c=constant, g=grad: torch.ops.mdcsan_bench.dn_chain_backward(s, g, c, T, params))
        copy = timed(lambda s=spikes, g=grad: s.copy_(g))
        print(f"kernel alone, {'constant input' if constant else 'input per step'}: forward {fwd * 1e3:.3f} ms, "
              f"backward {bwd * 1e3:.3f} ms; a copy of the spikes' size {copy * 1e3:.3f} ms")


def update_ms(seeds: int, kernel: bool) -> float:
    """Mean time of 100 compiled mdc-san updates (Hopper sizes) after 4 that compile."""
    if kernel:
        chain_op.use_kernel()
    ids = tuple(range(seeds))
    td3 = TD3(make_actor("mdc-san", 11, 3, seeds=ids), TwinCritic(11, 3, ids), RunningNorm(seeds, 11),
              TD3Config(precision="bf16-mixed")).compile()
    g = torch.Generator().manual_seed(0)
    batch = Batch(torch.randn(seeds, B, 11, generator=g), torch.randn(seeds, B, 11, generator=g),
                  torch.rand(seeds, B, 3, generator=g) * 2 - 1, torch.randn(seeds, B, generator=g),
                  torch.zeros(seeds, B))
    for _ in range(4):
        td3.update(batch)
    return timed(lambda: td3.update(batch), repeats=100) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--update", nargs=2, type=int, metavar=("SEEDS", "KERNEL"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.update:
        print(update_ms(args.update[0], bool(args.update[1])))
        return
    check()
    kernel_alone()
    for r in range(args.rounds):
        for seeds in (5, 1):
            ms = {k: float(subprocess.run([sys.executable, __file__, "--update", str(seeds), str(k)], check=True,
                                          capture_output=True, text=True).stdout.split()[-1]) for k in (1, 0)}
            print(f"round {r + 1}, {seeds} seed{'s' if seeds > 1 else ''}: update {ms[0]:.2f} ms compiled chain, "
                  f"{ms[1]:.2f} ms kernel, kernel/compiled {ms[1] / ms[0]:.2f}")


if __name__ == "__main__":
    main()
