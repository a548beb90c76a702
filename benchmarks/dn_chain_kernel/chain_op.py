"""The DN chain kernel of `dn_chain.c` as PyTorch operators, for the experiment in `compare.py`.

`dn_chain.c` is compiled with gcc (-O3 -march=native -ffp-contract=off, so each operation rounds as
the PyTorch step loop does) and called through ctypes from two operators, `mdcsan_bench::dn_chain`
and `mdcsan_bench::dn_chain_backward`, defined with `torch.library.Library` (a CPU and a Meta
kernel each, no autograd kernel) and joined by an `autograd.Function` that saves its input in
`setup_context`. That is the form `torch.func.grad_and_value` and TorchInductor accept inside the
compiled TD3 update; a `torch.library.custom_op` with `register_autograd` is refused by
`torch.func` in PyTorch 2.13. The build check is a compile-time constant
(`torch.compiler.assume_constant_result`): traced, it would break the graph.

`use_kernel()` routes the spiking actors' fixed-theta DN layers (without intra-layer weights,
float32 on the CPU) through it, by replacing `mdcsan.actors.run_layer_fast`.
"""

from __future__ import annotations

import ctypes
import functools
import subprocess
import tempfile
from pathlib import Path

import torch
from torch import Tensor

import mdcsan.actors
from mdcsan.neurons import SURROGATES, run_layer_fast

SOURCE = Path(__file__).with_name("dn_chain.c")
CFLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-std=c11", "-shared", "-fPIC")

LIB = torch.library.Library("mdcsan_bench", "DEF")  # noqa: TOR901
LIB.define("dn_chain(Tensor syn, bool constant, int timesteps, float[] params) -> Tensor")
LIB.define("dn_chain_backward(Tensor syn, Tensor grad, bool constant, int timesteps, float[] params) -> Tensor")


@functools.cache
def library() -> ctypes.CDLL:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "libdn_chain.so"
        subprocess.run(["gcc", *CFLAGS, str(SOURCE), "-o", str(path)], check=True)
        lib = ctypes.CDLL(str(path))
    p, n, i = ctypes.c_void_p, ctypes.c_long, ctypes.c_int
    lib.dn_chain_forward.argtypes = [p, i, p, n, n, n, p]
    lib.dn_chain_backward.argtypes = [p, p, i, p, n, n, n, p]
    return lib


@torch.compiler.assume_constant_result
def built() -> bool:
    return library() is not None


def _elements(syn: Tensor, constant: bool) -> int:
    return syn[0].numel() if constant else syn[0, 0].numel()


def _forward(syn: Tensor, constant: bool, timesteps: int, params: list[float]) -> Tensor:
    syn = syn.contiguous()
    spikes = torch.empty((syn.shape[0], timesteps, *syn.shape[1 if constant else 2:]))
    p = torch.tensor(params)
    library().dn_chain_forward(syn.data_ptr(), int(constant), spikes.data_ptr(), syn.shape[0], timesteps,
                               _elements(syn, constant), p.data_ptr())
    return spikes


def _backward(syn: Tensor, grad: Tensor, constant: bool, timesteps: int, params: list[float]) -> Tensor:
    syn, grad = syn.contiguous(), grad.contiguous().float()
    out = torch.empty_like(syn)
    p = torch.tensor(params)
    library().dn_chain_backward(syn.data_ptr(), grad.data_ptr(), int(constant), out.data_ptr(), syn.shape[0],
                                timesteps, _elements(syn, constant), p.data_ptr())
    return out


LIB.impl("dn_chain", _forward, "CPU")
LIB.impl("dn_chain_backward", _backward, "CPU")
LIB.impl("dn_chain", lambda syn, constant, timesteps, params: syn.new_empty(
    (syn.shape[0], timesteps, *syn.shape[1 if constant else 2:])), "Meta")
LIB.impl("dn_chain_backward", lambda syn, grad, constant, timesteps, params: torch.empty_like(syn), "Meta")


class KernelChain(torch.autograd.Function):
    @staticmethod
    def forward(syn, constant, timesteps, params):
        return torch.ops.mdcsan_bench.dn_chain(syn, constant, timesteps, params)

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.save_for_backward(inputs[0])
        ctx.constant, ctx.timesteps, ctx.params = inputs[1:]

    @staticmethod
    def backward(ctx, grad):
        (syn,) = ctx.saved_tensors
        return (torch.ops.mdcsan_bench.dn_chain_backward(syn, grad, ctx.constant, ctx.timesteps, ctx.params),
                None, None, None)


def kernel_layer(neuron, syn: Tensor, timesteps: int, constant: bool, recurrent: Tensor | None = None) -> Tensor:
    """`run_layer_fast` with fixed-theta DN layers (no intra-layer weights, float32 CPU) in the kernel."""
    if (neuron.kind != "dn" or type(neuron.surrogate) is not SURROGATES["rect"] or recurrent is not None
            or syn.dtype != torch.float32 or syn.device.type != "cpu" or not built()):
        return run_layer_fast(neuron, syn, timesteps, constant, recurrent)
    params = [neuron.current_decay, *neuron.theta, neuron.threshold, neuron.surrogate.width]
    return KernelChain.apply(syn, constant, timesteps, [float(x) for x in params])


def use_kernel() -> None:
    mdcsan.actors.run_layer_fast = kernel_layer
