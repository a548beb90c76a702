"""Population encoder, the paper's five input codings, the group decoder and the readouts of
the output populations (firing rate, or ILC-SAN's non-spiking integrator neurons).

Shapes: E seeds, B batch, N state dimensions, J neurons per population, K = N * J encoder outputs
(observation-major: index ``i * J + j``), T timesteps, M action dimensions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .ensemble import uniform_

CODINGS = ("pop", "pop-det", "pop-uni", "pop-poi", "poi")
#: How the output populations' spikes become the pre-tanh action: ``rate``, the group decoder of
#: the firing rates over T (PopSAN, MDC-SAN; ILC-SAN's ``fr-mlp``); or the membrane voltage of one
#: non-spiking integrator neuron per action dimension fed by the group decoder of each step's spikes
#: (ILC-SAN; docs/design.md, 'ILC-SAN: non-spiking readout'): ``last`` (``last-mem``, its voltage
#: after step T), ``mean`` (``mean-mem``, its mean over the T steps), ``signed-max`` (ILC-SAN's
#: ``max-mem``, SpikingJelly's ``max-abs-mem``: the voltage of largest magnitude over the T steps,
#: with its sign).
READOUTS = ("rate", "last", "mean", "signed-max")


def check_coding(coding: str) -> str:
    if coding not in CODINGS:
        raise ValueError(f"unknown coding {coding!r}; allowed: {', '.join(CODINGS)}")
    return coding


def check_readout(readout: str) -> str:
    if readout not in READOUTS:
        raise ValueError(f"unknown readout {readout!r}; allowed: {', '.join(READOUTS)}")
    return readout


class PopEncoder(nn.Module):
    """Gaussian receptive fields, J per state dimension (Eq. 1).

    ``A[i, j] = exp(-(s_i - mu_ij)^2 / (2 sigma_ij^2))``; ``mu`` starts evenly spaced over
    ``mu_range``, ``sigma`` at ``sigma_init``; both are trainable, with shape ``[E, N, J]``.
    Input ``s`` ``[E, B, N]`` -> ``A`` ``[E, B, N * J]``.
    """

    def __init__(
        self,
        n_seeds: int,
        obs_dim: int,
        pop_size: int = 10,
        mu_range: Sequence[float] = (-3.0, 3.0),
        sigma_init: float = math.sqrt(0.15),
    ) -> None:
        super().__init__()
        centres = torch.linspace(mu_range[0], mu_range[1], pop_size)
        self.mu = nn.Parameter(centres.expand(n_seeds, obs_dim, pop_size).clone())
        self.sigma = nn.Parameter(torch.full((n_seeds, obs_dim, pop_size), float(sigma_init)))
        self.obs_dim, self.pop_size = obs_dim, pop_size

    def forward(self, s: Tensor) -> Tensor:
        e, b, n = s.shape
        d = s.unsqueeze(-1) - self.mu.unsqueeze(1)  # [E, B, N, J]
        a = torch.exp(-0.5 * d * d / (self.sigma * self.sigma).unsqueeze(1))
        return a.reshape(e, b, n * self.pop_size)


def poisson_probability(s: Tensor, clip: float = 3.0) -> Tensor:
    """The ``poi`` coding's firing probability of a normalised state: the linear map of
    ``[-clip, clip]`` onto ``[0, 1]``, ``p = (s + clip) / (2 clip)``, clamped."""
    return ((s + clip) / (2 * clip)).clamp(0.0, 1.0)


def spike_trains(
    a: Tensor,
    coding: str,
    timesteps: int,
    det_threshold: float = 1.0,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Input spikes ``I_t`` for t = 1..T from stimulation strengths ``a`` ``[E, B, K]`` in [0, 1].

    Returns ``[E, T, B, K]``. ``pop-det``: pseudo-voltage ``P += a``, spike where
    ``P > det_threshold``, ``P -= spike * det_threshold`` (Eqs. 4-5). ``pop-uni``: ``a > U`` with
    ``U ~ U[0, 1)`` (Eq. 2). ``pop-poi`` and ``poi``: ``Bernoulli(a)`` (Eq. 3, Bernoulli limit).
    Gradients pass straight through to ``a``: ``dI_t / da = 1`` at every step.
    """
    e, b, k = a.shape
    if coding == "pop-det":
        p = torch.zeros_like(a)
        steps = []
        with torch.no_grad():
            for _ in range(timesteps):
                p = p + a
                s = (p > det_threshold).to(a.dtype)
                p = p - s * det_threshold
                steps.append(s)
        spikes = torch.stack(steps, dim=1)
    elif coding in ("pop-uni", "pop-poi", "poi"):
        u = torch.rand((e, timesteps, b, k), generator=generator, device=a.device, dtype=a.dtype)
        if coding == "pop-uni":
            spikes = (a.detach().unsqueeze(1) > u).to(a.dtype)
        else:
            spikes = torch.bernoulli(a.detach().unsqueeze(1).expand(e, timesteps, b, k), generator=generator)
    else:
        raise ValueError(f"coding {coding!r} makes no spike trains; spiking codings: pop-det, pop-uni, pop-poi, poi")
    if not a.requires_grad:
        return spikes
    return spikes + (a - a.detach()).unsqueeze(1)


class GroupDecoder(nn.Module):
    """One weight vector and bias per action dimension over its group of output firing rates:
    ``a_m = w_m . fr_m + b_m`` (Algorithm 1, last line).

    weight ``[E, M, J]``, bias ``[E, 1, M]``; firing rates ``[E, B, M * J]`` -> ``[E, B, M]``.
    Initialised like PopSAN's grouped ``Conv1d``: U(-1/sqrt(J), 1/sqrt(J)).
    """

    def __init__(self, act_dim: int, group_size: int, generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(group_size)
        self.act_dim, self.group_size = act_dim, group_size
        self.weight = nn.Parameter(uniform_((act_dim, group_size), bound, generators))
        self.bias = nn.Parameter(uniform_((1, act_dim), bound, generators))

    def forward(self, fr: Tensor) -> Tensor:
        e, b, _ = fr.shape
        groups = fr.reshape(e, b, self.act_dim, self.group_size)
        return (groups * self.weight.unsqueeze(1)).sum(-1) + self.bias


def integrator_voltages(currents: Tensor, decay: float = 1.0) -> Tensor:
    """Membrane voltages of non-spiking integrator neurons (docs/design.md, 'ILC-SAN: non-spiking
    readout'): ``u_0 = 0``, ``u_t = decay * u_{t-1} + I_t``, no threshold, no reset. ``currents``
    ``I`` ``[E, T, B, M]`` -> ``u`` ``[E, T, B, M]``. ``decay`` 1 (ILC-SAN's default ``v_decay``)
    is a pure integrator, ``u_t = I_1 + ... + I_t``."""
    if decay == 1.0:
        return torch.cumsum(currents, dim=1)
    u, out = torch.zeros_like(currents[:, 0]), []
    for t in range(currents.shape[1]):
        u = decay * u + currents[:, t]
        out.append(u)
    return torch.stack(out, dim=1)


def voltage_readout(u: Tensor, readout: str) -> Tensor:
    """The statistic of the integrator voltages ``u`` ``[E, T, B, M]`` that a voltage readout
    (:data:`READOUTS`; docs/design.md, 'ILC-SAN: non-spiking readout') takes as the pre-tanh
    action ``[E, B, M]``: ``last`` ``u_T``, ``mean`` the mean over t, ``signed-max`` the ``u_t``
    of largest ``|u_t|`` (the first such t), sign kept; its gradient reaches that step only."""
    if readout == "last":
        return u[:, -1]
    if readout == "mean":
        return u.mean(dim=1)
    if readout == "signed-max":
        return torch.gather(u, 1, u.abs().argmax(dim=1, keepdim=True)).squeeze(1)
    raise ValueError(f"{readout!r} is not a voltage readout; voltage readouts: "
                     f"{', '.join(r for r in READOUTS if r != 'rate')}")
