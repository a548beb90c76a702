"""The seed dimension (docs/design.md, 'The seed axis'): layers whose every tensor carries a leading seed axis E.

Member k of an E-member layer is initialised from seed k's own generator, so it holds exactly the
parameters a one-member layer built from the same generator state holds. :func:`count_ops` counts
the synaptic operations of a stack of such layers, for the energy estimate.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn


def seed_generators(seeds: Sequence[int], stream: str) -> list[torch.Generator]:
    """One CPU generator per seed for a named stream ("actor", "critic", ...); a seed's generator
    depends only on that seed and the stream, never on the other seeds of the run."""
    tag = int.from_bytes(stream.encode()[:8].ljust(8, b"\0"), "little")
    gens = []
    for s in seeds:
        state = np.random.SeedSequence([int(s), tag]).generate_state(2, dtype=np.uint32)
        gens.append(torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1])))
    return gens


def uniform_(shape: Sequence[int], bound: float, generators: Sequence[torch.Generator]) -> Tensor:
    """``[E, *shape]`` drawn from U(-bound, bound), member k from ``generators[k]``."""
    return torch.stack([(torch.rand(*shape, generator=g) * 2 - 1) * bound for g in generators])


def normal_(shape: Sequence[int], std: float, generators: Sequence[torch.Generator]) -> Tensor:
    """``[E, *shape]`` drawn from N(0, std^2), member k from ``generators[k]``."""
    return torch.stack([torch.randn(*shape, generator=g) * std for g in generators])


class _ReLU(torch.autograd.Function):
    """ReLU whose backward multiplies by ``sign(y)`` of its saved output ``y`` (1 where y > 0, else
    0): the same gradient as ``torch.relu``'s, up to the sign of zeros (and NaN where an infinite
    gradient meets y = 0). ``torch.relu``'s backward reads the mask ``y <= 0``; where nothing else
    needs ``y`` (the critic in the actor's loss, whose weights are not trained there), TorchInductor
    saves that mask as a bool tensor, and its CPU code stores and loads bool tensors at about 10 ns
    an element (torch 2.13), several times the layer's matrix product. A float saved tensor keeps
    both passes vectorised (measured: ``benchmarks/results/history/2026-12-13.md``)."""

    @staticmethod
    def forward(x: Tensor) -> Tensor:
        return torch.relu(x)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (y,) = ctx.saved_tensors
        return grad * torch.sign(y)


def relu(x: Tensor) -> Tensor:
    """``torch.relu(x)`` for any shape. Under ``torch.compile`` it is :class:`_ReLU`, whose backward
    TorchInductor keeps in float; eager code keeps ``torch.relu``, whose one-kernel backward is the
    faster one there (the critic's eager pass in the actor's loss: 1.9 against 2.2 ms, five seeds,
    one thread)."""
    return _ReLU.apply(x) if torch.compiler.is_compiling() else torch.relu(x)


class EnsembleLinear(nn.Module):
    """E independent affine maps, applied with one batched matmul.

    weight ``[E, in, out]``, bias ``[E, 1, out]``; input ``[E, B, in]`` -> output ``[E, B, out]``.
    Initialised as ``torch.nn.Linear`` is: U(-1/sqrt(in), 1/sqrt(in)) for weight and bias.
    """

    def __init__(self, in_features: int, out_features: int, generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        self.in_features, self.out_features = in_features, out_features
        self.weight = nn.Parameter(uniform_((in_features, out_features), bound, generators))
        self.bias = nn.Parameter(uniform_((1, out_features), bound, generators))

    #: Under bf16 autocast, products of fewer multiply-adds (e * B * in * out) than this stay in
    #: fp32: oneDNN's bf16 call costs about 35 us more than its fp32 one on the 2-core AMX machine
    #: whatever the size, more than bf16 saves below about 3 million
    #: (``benchmarks/bf16_small_matmul.py``).
    #: The products of the backward pass have the forward's size and follow its precision.
    bf16_min_macs: int = 3 * 2**20

    def forward(self, x: Tensor, members: slice = slice(None)) -> Tensor:
        """``x [e, B, in]`` -> ``[e, B, out]`` with the members selected by ``members``.

        ``bmm`` then ``+ bias``, not ``baddbmm``: ``baddbmm`` first copies the broadcast bias into
        its output, a pass over ``[e, B, out]`` that TorchInductor cannot fuse, while the addition
        fuses into the next elementwise loop (ReLU, a neuron chain, a cast). Under bf16 autocast
        the bias is added to the bf16 product in fp32, so the output is fp32."""
        bias, weight = self.bias[members], self.weight[members]
        device = x.device.type
        macs = x.shape[0] * x.shape[1] * weight.shape[1] * weight.shape[2]
        if torch.is_autocast_enabled(device) and macs < self.bf16_min_macs:
            with torch.autocast(device, enabled=False):
                return torch.bmm(x.to(weight.dtype), weight) + bias
        return torch.bmm(x, weight) + bias


class EnsembleMLP(nn.Module):
    """E independent MLPs with ReLU between layers and a linear last layer: ``[E, B, sizes[0]]``
    -> ``[E, B, sizes[-1]]``."""

    def __init__(self, sizes: Sequence[int], generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            EnsembleLinear(a, b, generators) for a, b in zip(sizes[:-1], sizes[1:], strict=True)
        )

    def forward(self, x: Tensor, members: slice = slice(None)) -> Tensor:
        return self.layers[-1](self.hidden(x, members), members)

    def hidden(self, x: Tensor, members: slice = slice(None)) -> Tensor:
        """The last hidden layer's activations ``[E, B, sizes[-2]]``, what the linear last layer reads."""
        for i in range(len(self.layers) - 1):
            x = relu(self.layers[i](x, members))
        return x


def count_ops(layer_sizes: Sequence[tuple[int, int]], input_spikes: Sequence[float | None],
              timesteps: int = 1) -> dict[str, float]:
    """Synaptic operations of a stack of dense layers over one forward pass of ``timesteps`` steps
    (docs/design.md, 'Energy accounting').

    ``layer_sizes[l] = (in_l, out_l)``. ``input_spikes[l]`` is the number of spikes layer l
    receives over the whole pass (summed over its ``in_l`` inputs and the T steps), or ``None``
    where layer l's input is analog and the same at every step (computed once).

    Returns ``{"ac": sum of spikes_l * out_l over spike-fed layers, "mac": sum of in_l * out_l over
    analog layers, "mac_naive": timesteps * mac}``.
    """
    if len(layer_sizes) != len(input_spikes):
        raise ValueError(f"one input spike count per layer: {len(layer_sizes)} layers, "
                         f"{len(input_spikes)} counts")
    if timesteps < 1:
        raise ValueError(f"timesteps must be at least 1, got {timesteps}")
    ac = mac = 0.0
    for (n_in, n_out), spikes in zip(layer_sizes, input_spikes, strict=True):
        if spikes is None:
            mac += n_in * n_out
        else:
            if not 0 <= spikes <= n_in * timesteps:
                raise ValueError(f"a layer with {n_in} inputs receives between 0 and {n_in * timesteps} "
                                 f"spikes in {timesteps} steps, got {spikes}")
            ac += spikes * n_out
    return {"ac": ac, "mac": mac, "mac_naive": timesteps * mac}


def layer_sizes(layers: Iterable[Any]) -> list[tuple[int, int]]:
    """``(in_features, out_features)`` of each layer."""
    return [(layer.in_features, layer.out_features) for layer in layers]
