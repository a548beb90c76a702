"""A hand-written DN chain kernel (`dn_chain.c`) against the compiled `run_layer_fast`, one process.

    python benchmarks/dn_chain_kernel/compare.py [--rounds 2]

Builds `dn_chain.c` with gcc (-O3 -march=native -ffp-contract=off: no fused multiply-adds, so the
spikes match the plain step loop) into a temporary folder, calls it through ctypes, and times
forward plus backward pass of one five-seed layer of 256 fixed-theta DNs, batch 100, T = 5,
against `torch.compile` of `torch.func.grad_and_value` of the same chain (one thread), interleaved,
for a constant input and an input per step. Checks first that both give the spikes and the input
gradient of the plain autograd loop (`run_layer`). An experiment for the speed issue's kernel work:
the library does not use the kernel (benchmarks/README.md, 'A first such kernel').

The chain's input is `s * 1.0`, not `s` itself: compiled `torch.func.grad` of the chain whose
input is the differentiated tensor itself returns wrong gradients (PyTorch 2.13; with any
operation in between, as in training's layers, it is exact).
"""

from __future__ import annotations

import argparse
import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

import torch

from mdcsan.neurons import DN, run_layer, run_layer_fast

E, B, N, T = 5, 100, 256, 5


def build(folder: Path) -> ctypes.CDLL:
    lib_path = folder / "libdn_chain.so"
    subprocess.run(["gcc", "-O3", "-march=native", "-ffp-contract=off", "-shared", "-fPIC",
                    str(Path(__file__).with_name("dn_chain.c")), "-o", str(lib_path)], check=True)
    lib = ctypes.CDLL(str(lib_path))
    f, n, p = ctypes.c_float, ctypes.c_long, ctypes.c_void_p
    lib.dn_forward.argtypes = [p, ctypes.c_int, p, p, n, n, n, f, f, f, f, f, f]
    lib.dn_backward.argtypes = [p, p, ctypes.c_int, p, n, n, n, f, f, f, f, f, f, f]
    return lib


def timed(fn, repeats: int = 50) -> float:
    for _ in range(5):
        fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    neuron = DN()
    tv, tu, tr, ts = neuron.theta
    consts = (neuron.current_decay, tv, tu, tr, ts, neuron.threshold)
    with tempfile.TemporaryDirectory() as tmp:
        lib = build(Path(tmp))
        for constant in (True, False):
            torch.manual_seed(0)
            syn = torch.randn(E, B, N) * 0.5 if constant else torch.randn(E, T, B, N) * 0.5
            gout = torch.randn(E, T, B, N)

            def kernel(syn=syn, gout=gout, constant=constant):
                spikes, v = torch.empty(E, T, B, N), torch.empty(E, T, B, N)
                lib.dn_forward(syn.data_ptr(), int(constant), spikes.data_ptr(), v.data_ptr(), E, T, B * N, *consts)
                grad = torch.empty_like(syn)
                lib.dn_backward(gout.data_ptr(), v.data_ptr(), int(constant), grad.data_ptr(), E, T, B * N, *consts,
                                neuron.window)
                return spikes, grad

            compiled = torch.compile(lambda s, gout=gout, constant=constant: torch.func.grad_and_value(
                lambda s: (run_layer_fast(neuron, s * 1.0, T, constant) * gout).sum())(s), dynamic=False)
            leaf = syn.clone().requires_grad_(True)
            ref_spikes = run_layer(neuron, leaf, T, constant)
            ref_grad = torch.autograd.grad((ref_spikes * gout).sum(), leaf)[0]
            spikes, grad = kernel()
            kernel_diff = (grad - ref_grad).abs().max()
            compiled_diff = (compiled(syn)[0] - ref_grad).abs().max()
            print(f"{'constant input' if constant else 'input per step'}: kernel spikes equal "
                  f"{torch.equal(spikes, ref_spikes.detach())}, gradient max |diff| {kernel_diff:.1e}; "
                  f"compiled gradient max |diff| {compiled_diff:.1e}")
            for r in range(args.rounds):
                c, k = timed(lambda compiled=compiled, syn=syn: compiled(syn)), timed(kernel)
                print(f"  round {r + 1}: compiled {c * 1e3:.3f} ms, kernel {k * 1e3:.3f} ms, "
                      f"compiled/kernel {c / k:.2f}")


if __name__ == "__main__":
    main()
