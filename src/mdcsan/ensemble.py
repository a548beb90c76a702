"""The seed dimension (DESIGN.md section 4): layers whose every tensor carries a leading seed axis E.

Member k of an E-member layer is initialised from seed k's own generator, so it holds exactly the
parameters a one-member layer built from the same generator state holds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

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

    def forward(self, x: Tensor, members: slice = slice(None)) -> Tensor:
        """``x [e, B, in]`` -> ``[e, B, out]`` with the members selected by ``members``."""
        return torch.baddbmm(self.bias[members], x, self.weight[members])


class EnsembleMLP(nn.Module):
    """E independent MLPs with ReLU between layers and a linear last layer: ``[E, B, sizes[0]]``
    -> ``[E, B, sizes[-1]]``."""

    def __init__(self, sizes: Sequence[int], generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            EnsembleLinear(a, b, generators) for a, b in zip(sizes[:-1], sizes[1:])
        )

    def forward(self, x: Tensor, members: slice = slice(None)) -> Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x, members)
            if i < len(self.layers) - 1:
                x = torch.relu(x)
        return x
