"""The dynamic neuron with one trainable theta per seed and neuron, for the paper's pre-learning of
the dynamic parameters (its section "Pre-learning of the dynamic parameters"; ``mdcsan prelearn``).

The step and the fused chain are the DN's (:mod:`~mdcsan.neurons.dn`) with theta a parameter
``[E, 4, N]`` drawn uniformly in :data:`LEARNABLE_THETA_INIT`, from each seed's own generator.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .dn import DN, NO_NIR, THETA_STAR, DNChain
from .dn import KIND as DN_KIND
from .kind import CURRENT_DECAY, NeuronKind
from .surrogates import RECT, Surrogate

#: Ranges of the uniform random initialisation of the learnable DN, per parameter (keys: the
#: :data:`~mdcsan.neurons.dn.THETA_PARAMETERS` in order): our reading of the paper's "We randomly
#: initialize the dynamic parameters". They bracket theta* widely, keep theta_u > 0 (U decays) and
#: theta_s >= 0 (a spike raises U); their midpoints lie within 0.03 of theta* but for theta_s (0.2
#: against 0.132).
LEARNABLE_THETA_INIT: dict[str, tuple[float, float]] = {
    "theta_v": (-0.5, 0.2),
    "theta_u": (0.2, 0.9),
    "theta_r": (-0.2, 0.2),
    "theta_s": (0.0, 0.4),
}


class LearnableDN(DN):
    """Dynamic neurons with one trainable (theta_v, theta_u, theta_r, theta_s) per neuron.

    ``theta_param`` has shape ``[E, 4, N]``: seed, parameter, neuron. It is drawn uniformly in
    :data:`LEARNABLE_THETA_INIT`, from each seed's own generator.
    """

    kind = "dn-learnable"

    def __init__(self, size: int, generators: Sequence[torch.Generator], current_decay: float = 0.5,
                 threshold: float = 0.5, surrogate: Surrogate = RECT) -> None:
        super().__init__(THETA_STAR, current_decay, threshold, surrogate)
        lo = torch.tensor([r[0] for r in LEARNABLE_THETA_INIT.values()]).unsqueeze(-1)
        hi = torch.tensor([r[1] for r in LEARNABLE_THETA_INIT.values()]).unsqueeze(-1)
        draws = torch.stack([torch.rand(4, size, generator=g) for g in generators])
        self.theta_param = nn.Parameter(lo + (hi - lo) * draws)  # [E, 4, N]

    def thetas(self) -> Tensor:
        """``[4, E, 1, N]``: broadcasts against layer tensors ``[E, B, N]``."""
        return self.theta_param.transpose(0, 1).unsqueeze(2)


def _fused(neuron: LearnableDN, syn: Tensor, timesteps: int, constant: bool, recurrent: Tensor | None) -> Tensor:
    return DNChain.apply(syn, neuron.thetas(), recurrent, neuron, timesteps, constant)[0]


KIND = NeuronKind(
    LearnableDN, "the dynamic neuron with a trainable theta per seed and neuron (the pre-learning of theta*)",
    params={"current_decay": CURRENT_DECAY}, ops=DN_KIND.ops, fused=_fused, nir_reason=NO_NIR,
)
