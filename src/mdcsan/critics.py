"""Q networks (256 relu, 256 relu, 1) on the normalised state and the action, per seed: the twin
critics of TD3 and SAC, DDPG's single one."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .ensemble import EnsembleMLP, seed_generators


class Critics(nn.Module):
    """``n_critics`` Q networks of every seed as one ensemble of ``n_critics * E`` MLPs (members
    0..E-1 are Q1, E..2E-1 Q2, ...), so all are evaluated by the same batched matmuls. Q_i of seed
    k draws its initial weights from seed k's stream ``critic{i}``, so Q1 is the same network
    whatever ``n_critics`` (TD3's twin critics, 2; DDPG's one).

    ``forward(obs [E, B, obs_dim], act [E, B, act_dim]) -> (q1 [E, B], ..., q_n [E, B])``.
    """

    def __init__(self, obs_dim: int, act_dim: int, seeds: Sequence[int], hidden_sizes: Sequence[int] = (256, 256),
                 n_critics: int = 2):
        super().__init__()
        if n_critics < 1:
            raise ValueError(f"n_critics must be at least 1, got {n_critics}")
        self.n_seeds, self.n_critics = len(seeds), n_critics
        gens = [g for i in range(n_critics) for g in seed_generators(seeds, f"critic{i + 1}")]
        self.mlp = EnsembleMLP([obs_dim + act_dim, *hidden_sizes, 1], gens)

    def forward(self, obs: Tensor, act: Tensor) -> tuple[Tensor, ...]:
        x = torch.cat([obs, act], dim=-1)
        q = self.mlp(x if self.n_critics == 1 else x.repeat(self.n_critics, 1, 1)).squeeze(-1)
        e = self.n_seeds
        return tuple(q[i * e:(i + 1) * e] for i in range(self.n_critics))

    def q1(self, obs: Tensor, act: Tensor) -> Tensor:
        """Q1 only, ``[E, B]`` (the actor's objective in TD3 and DDPG): evaluates just the first E members."""
        return self.mlp(torch.cat([obs, act], dim=-1), slice(0, self.n_seeds)).squeeze(-1)


def smallest(qs: tuple[Tensor, ...]) -> Tensor:
    """The elementwise minimum of the critics' values (clipped double-Q; the one value of a
    single critic)."""
    low = qs[0]
    for q in qs[1:]:
        low = torch.minimum(low, q)
    return low
