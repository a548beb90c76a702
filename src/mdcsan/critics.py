"""Twin Q networks (256 relu, 256 relu, 1) on the normalised state and the action, per seed."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .ensemble import EnsembleMLP, seed_generators


class TwinCritic(nn.Module):
    """Q1 and Q2 of every seed as one ensemble of 2E MLPs (members 0..E-1 are Q1, E..2E-1 Q2), so
    both are evaluated by the same batched matmuls.

    ``forward(obs [E, B, obs_dim], act [E, B, act_dim]) -> (q1 [E, B], q2 [E, B])``.
    """

    def __init__(self, obs_dim: int, act_dim: int, seeds: Sequence[int], hidden_sizes: Sequence[int] = (256, 256)):
        super().__init__()
        self.n_seeds = len(seeds)
        gens = seed_generators(seeds, "critic1") + seed_generators(seeds, "critic2")
        self.mlp = EnsembleMLP([obs_dim + act_dim, *hidden_sizes, 1], gens)

    def forward(self, obs: Tensor, act: Tensor) -> tuple[Tensor, Tensor]:
        x = torch.cat([obs, act], dim=-1)
        q = self.mlp(x.repeat(2, 1, 1)).squeeze(-1)
        return q[: self.n_seeds], q[self.n_seeds:]

    def q1(self, obs: Tensor, act: Tensor) -> Tensor:
        """Q1 only, ``[E, B]`` (the actor's objective): evaluates just the first E members."""
        return self.mlp(torch.cat([obs, act], dim=-1), slice(0, self.n_seeds)).squeeze(-1)
