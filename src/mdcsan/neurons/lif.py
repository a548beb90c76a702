"""The current-based LIF neuron (PopSAN's; docs/design.md, 'Neurons'), its fused chain, and its
NIR mapping onto ``nir.CubaLIF``.

Per step, state C, V, O from zero: ``C = d_c C + x``; ``V = d_v V (1 - O) + C``;
``O = 1[V > V_th]``. Without a spike this is the Euler step of Eq. 6.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from .chain import chain, input_grad, recurrent_grad, recurrent_input_t, recurrent_weight_grad
from .kind import CURRENT_DECAY, NeuronKind, NeuronLayer, NIRMapping, Ops, Param, between
from .surrogates import RECT, Surrogate

if TYPE_CHECKING:  # nir is an optional dependency: pip install "mdcsan[nir]"
    import nir


class LIFState(NamedTuple):
    current: Tensor
    v: Tensor
    spikes: Tensor


def lif_step(x: Tensor, state: LIFState, current_decay: float = 0.5, voltage_decay: float = 0.75,
             threshold: float = 0.5, surrogate: Surrogate = RECT,
             gradient: bool = True) -> tuple[Tensor, LIFState]:
    """One LIF timestep (PopSAN): charge, leak with reset, fire.

    ``C = d_c C + x``; ``V = d_v V (1 - O) + C``; ``O = V > V_th``, with ``surrogate``'s gradient
    (none with ``gradient=False``)."""
    c = current_decay * state.current + x
    v = voltage_decay * state.v * (1.0 - state.spikes) + c
    o = surrogate.spike(v, threshold, gradient)
    return o, LIFState(c, v, o)


class LIF(NeuronLayer):
    """Current-based LIF neurons; no trainable parameters."""

    kind = "lif"
    State = LIFState

    def __init__(self, current_decay: float = 0.5, voltage_decay: float = 0.75, threshold: float = 0.5,
                 surrogate: Surrogate = RECT) -> None:
        super().__init__(threshold, surrogate)
        self.current_decay, self.voltage_decay = float(current_decay), float(voltage_decay)

    def step(self, x: Tensor, state: LIFState, gradient: bool = True) -> tuple[Tensor, LIFState]:
        return lif_step(x, state, self.current_decay, self.voltage_decay, self.threshold, self.surrogate, gradient)


class LIFChain(torch.autograd.Function):
    """T steps of :func:`lif_step` from zero state, returning the spikes and V of every step (for
    the backward pass only); backward by the hand-derived reverse-time recursion with the
    surrogate's gradient, and with ``recurrent`` weights as in
    :class:`~mdcsan.neurons.dn.DNChain`."""

    @staticmethod
    def forward(syn, recurrent, neuron, timesteps, constant):
        spikes, states = chain(neuron, syn, timesteps, constant, gradient=False, recurrent=recurrent)
        return spikes, torch.stack([s.v for s in states], dim=1)

    @staticmethod
    def setup_context(ctx, inputs, output):
        _, recurrent, neuron, timesteps, constant = inputs
        ctx.mark_non_differentiable(output[1])
        ctx.save_for_backward(output[1], recurrent)
        ctx.neuron, ctx.timesteps, ctx.constant = neuron, timesteps, constant

    @staticmethod
    def backward(ctx, grad_out, _grad_v):
        v_all, recurrent = ctx.saved_tensors
        n = ctx.neuron
        th, dc, dv = n.threshold, n.current_decay, n.voltage_decay
        gv_next = gc_next = 0.0
        grads, grad_rec = [], None
        for t in reversed(range(ctx.timesteps)):
            v = v_all[:, t]
            o = (v > th).to(v.dtype)
            z = n.surrogate.grad(v - th)
            # step t+1: V' = d_v V (1 - O) + C', C' = d_c C + x' (+ W O)
            go = grad_out[:, t] - gv_next * dv * v
            if recurrent is not None and t + 1 < ctx.timesteps:
                go = go + recurrent_input_t(gc_next, recurrent)
            gv = go * z + gv_next * dv * (1.0 - o)
            gc = gv + dc * gc_next
            grads.append(gc)
            if recurrent is not None and t > 0:
                g = recurrent_weight_grad(gc, (v_all[:, t - 1] > th).to(v.dtype), recurrent.shape[1])
                grad_rec = g if grad_rec is None else grad_rec + g
            gv_next, gc_next = gv, gc
        grad_rec = recurrent_grad(grad_rec, recurrent, ctx.needs_input_grad[1])
        return input_grad(grads, ctx.constant), grad_rec, None, None, None


def _fused(neuron: LIF, syn: Tensor, timesteps: int, constant: bool, recurrent: Tensor | None) -> Tensor:
    return LIFChain.apply(syn, recurrent, neuron, timesteps, constant)[0]


def lif_to_cubalif(neuron: LIF, size: int, dt: float) -> nir.CubaLIF:
    """The ``nir.CubaLIF`` of ``size`` neurons whose forward-Euler step at ``dt`` seconds is
    ``neuron``'s discrete update (:mod:`mdcsan.nir_export`, 'Parameter mapping'): every parameter
    an array ``[size]`` (float64)::

        tau_syn = dt / (1 - d_c),  w_in = tau_syn / dt,  tau_mem = dt / (1 - d_v),  r = tau_mem / dt,
        v_leak = 0,  v_threshold = V_th,  v_reset = 0
    """
    import nir

    dc, dv = float(neuron.current_decay), float(neuron.voltage_decay)
    tau_syn, tau_mem = dt / (1.0 - dc), dt / (1.0 - dv)

    def full(x: float) -> np.ndarray:
        return np.full(size, x, dtype=np.float64)

    return nir.CubaLIF(tau_syn=full(tau_syn), tau_mem=full(tau_mem), r=full(tau_mem / dt), v_leak=full(0.0),
                       v_threshold=full(float(neuron.threshold)), v_reset=full(0.0), w_in=full(tau_syn / dt))


def cubalif_decays(node: nir.CubaLIF, dt: float) -> dict[str, np.ndarray]:
    """The inverse of :func:`lif_to_cubalif`: the discrete ``current_decay``, ``voltage_decay`` and
    the input and membrane gains ``(dt/tau_syn) w_in`` and ``(dt/tau_mem) r`` (1 for an mdcsan
    export), each ``[n]``, of a CubaLIF node stepped by forward Euler at ``dt``."""
    return {"current_decay": 1.0 - dt / node.tau_syn, "voltage_decay": 1.0 - dt / node.tau_mem,
            "input_gain": dt / node.tau_syn * node.w_in, "membrane_gain": dt / node.tau_mem * node.r}


def _nir_problem(neuron: LIF) -> str | None:
    for name in ("current_decay", "voltage_decay"):
        d = float(getattr(neuron, name))
        if not 0.0 <= d < 1.0:
            return f"its LIF {name} is {d}, but NIR's CubaLIF needs a decay in [0, 1) (a finite time constant)"
    return None


def _nir_metadata(layers: Sequence[LIF]) -> dict[str, Any]:
    first = layers[0]
    return {"model": "lif", "current_decay": first.current_decay, "voltage_decay": first.voltage_decay,
            "threshold": first.threshold,
            "update": "C = current_decay C + x; V = voltage_decay V (1 - O) + C; O = V > threshold; "
                      "zero state at t = 1"}


KIND = NeuronKind(
    LIF, "current-based LIF (PopSAN's): C = d_c C + x, V = d_v V (1 - O) + C",
    params={"current_decay": CURRENT_DECAY,
            "voltage_decay": Param(0.75, "d_v, the membrane potential's decay per step", between(0.0, 1.0))},
    ops=Ops(mac=2, ac=0),  # C = d_c C + x; V = d_v V (1 - O) + C, the reset a select
    fused=_fused,
    nir=NIRMapping(node=lambda layer, size, dt: (lif_to_cubalif(layer, size, dt), 1.0), metadata=_nir_metadata,
                   problem=_nir_problem),
)
