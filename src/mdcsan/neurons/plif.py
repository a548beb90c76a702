"""The parametric LIF neuron (PLIF) of Fang et al., "Incorporating Learnable Membrane Time Constant to
Enhance Learning of Spiking Neural Networks", ICCV 2021: a LIF neuron without a synaptic current
whose membrane time constant tau is learned, one per layer (docs/design.md, 'PLIF').

Per step, state V, O from zero (the paper's charge with decaying input, hard reset to
``V_reset = 0``)::

    V' = V_{t-1} (1 - O_{t-1})                  # reset to 0 after a spike
    H  = V' + (x_t - V') / tau                  # charge: 1 / tau = sigmoid(w)
       = (1 - 1/tau) V' + x_t / tau             # as computed, NIR's LIF step (plif_to_lif)
    O_t = 1[H > V_th];  V_t = H

with ``w`` trainable, one per seed and layer (``w [E, 1, 1]``), starting at ``-ln(tau_0 - 1)`` so
that ``tau = tau_0`` (2 by default). With ``decay_input=0`` (SpikingJelly's ``decay_input=False``)
the input enters whole, ``H = (1 - 1/tau) V' + x_t``. It has no fused chain: autograd over :meth:`PLIF.step` trains
it, ``w`` included. NIR expresses it as ``nir.LIF``, one time constant per neuron (:func:`plif_to_lif`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from .kind import NeuronKind, NeuronLayer, NIRMapping, Ops, Param
from .surrogates import RECT, Surrogate

if TYPE_CHECKING:  # nir is an optional dependency: pip install "mdcsan[nir]"
    import nir


class PLIFState(NamedTuple):
    v: Tensor
    spikes: Tensor


class PLIF(NeuronLayer):
    """PLIF neurons: ``w [E, 1, 1]``, one trainable ``1 / tau = sigmoid(w)`` per seed for the
    layer's neurons, starting at ``1 / tau_init``; the input decays with tau where
    ``decay_input`` is 1 (the paper's charge), enters whole where it is 0."""

    kind = "plif"
    State = PLIFState

    def __init__(self, generators: Sequence[torch.Generator], tau_init: float = 2.0, decay_input: int = 1,
                 threshold: float = 0.5, surrogate: Surrogate = RECT) -> None:
        super().__init__(threshold, surrogate)
        self.w = nn.Parameter(torch.full((len(generators), 1, 1), -math.log(tau_init - 1.0)))
        self.decay_input = bool(decay_input)

    def inverse_tau(self) -> Tensor:
        """``1 / tau = sigmoid(w)``, ``[E, 1, 1]``: broadcasts against layer tensors ``[E, B, N]``."""
        return torch.sigmoid(self.w)

    def step(self, x: Tensor, state: PLIFState, gradient: bool = True) -> tuple[Tensor, PLIFState]:
        v = state.v * (1.0 - state.spikes)  # hard reset to V_reset = 0
        k = self.inverse_tau()
        h = (1.0 - k) * v + (k * x if self.decay_input else x)  # H = V' + (x - V') / tau, or V' - V' / tau + x
        o = self.fire(h, gradient)
        return o, PLIFState(h, o)


def plif_to_lif(neuron: PLIF, size: int, dt: float) -> tuple[nir.LIF, float]:
    """The ``nir.LIF`` of ``size`` neurons of a one-seed layer whose forward-Euler step at ``dt``
    seconds, ``v' = (1 - dt/tau) v + (dt/tau) r I``, is the PLIF's charge, with the input gain
    ``(dt/tau) r = 1`` that snnTorch's importer takes: ``tau = dt / k`` (``k = 1 / tau_steps``),
    ``r = tau / dt``, ``v_leak = 0``, ``v_threshold = V_th``, ``v_reset = 0``, each ``[size]``
    (float64); returns the node and the gain of the edges into it: ``k`` where the input decays,
    1 where it enters whole."""
    import nir

    k = float(neuron.inverse_tau().detach().reshape(-1)[0])
    tau = dt / k

    def full(x: float) -> np.ndarray:
        return np.full(size, x, dtype=np.float64)

    node = nir.LIF(tau=full(tau), r=full(tau / dt), v_leak=full(0.0), v_threshold=full(neuron.threshold),
                   v_reset=full(0.0))
    return node, k if neuron.decay_input else 1.0


def _nir_problem(neuron: PLIF) -> str | None:
    k = float(neuron.inverse_tau().detach().reshape(-1)[0])
    return None if k > 0.0 else "its PLIF's learned 1 / tau is 0 in float32, an infinite time constant"


def _nir_metadata(layers: Sequence[PLIF]) -> dict[str, Any]:
    return {"model": "plif", "threshold": layers[0].threshold,
            "inverse_tau": [float(n.inverse_tau().detach().reshape(-1)[0]) for n in layers],
            "decay_input": int(layers[0].decay_input),
            "update": "V' = V (1 - O); H = (1 - inverse_tau[l]) V' + inverse_tau[l] x (decay_input 1) or + x "
                      "(decay_input 0); O = H > threshold; V = H; one inverse_tau per layer l (input to output); zero "
                      "state at t = 1"}


def _update_ops(neuron: PLIF) -> Ops:
    # H as V' + k (x - V') (1 MAC, 1 AC), or with the input whole (1 - k) V' + x (1 MAC, 1 - k once
    # per layer); the reset a select
    return Ops(mac=1, ac=1 if neuron.decay_input else 0)


KIND = NeuronKind(
    PLIF, "parametric LIF (Fang et al., ICCV 2021): a LIF without synaptic current, its tau learned per layer",
    params={"tau_init": Param(2.0, "tau at the start (in steps), learned per layer as 1 / tau = sigmoid(w)",
                              lambda tau: None if tau > 1.0 else "must be above 1"),
            "decay_input": Param(1, "1: the input decays with tau, H = V + (x - V) / tau (the paper's); 0: it "
                                 "enters whole, H = V - V / tau + x",
                                 lambda d: None if d in (0, 1) else "must be 0 or 1")},
    ops=_update_ops,
    nir=NIRMapping(node=plif_to_lif, metadata=_nir_metadata, problem=_nir_problem),
)
