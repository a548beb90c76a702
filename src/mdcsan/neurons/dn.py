"""The 2nd-order dynamic neuron (DN) of MDC-SAN with one fixed theta for all neurons (the paper's
theta*, Eqs. 7-8), and its fused chain, which :mod:`~mdcsan.neurons.dn_learnable` shares.

Per step, state C, V, U, O from zero, in the order of Algorithm 1 lines 7-14 (docs/design.md,
'Neurons'). NIR cannot express it: the ``V^2`` term has no NIR primitive.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from .chain import chain, input_grad, recurrent_grad, recurrent_input_t, recurrent_weight_grad
from .kind import CURRENT_DECAY, NeuronKind, NeuronLayer, Ops, Param
from .surrogates import RECT, Surrogate

#: The names of the dynamic-neuron parameters, in the order of a theta's axis.
THETA_PARAMETERS = ("theta_v", "theta_u", "theta_r", "theta_s")
#: Dynamic-neuron parameters (theta_v, theta_u, theta_r, theta_s) pre-learned on Ant in the paper.
THETA_STAR: tuple[float, float, float, float] = (-0.172, 0.529, 0.021, 0.132)


class DNState(NamedTuple):
    current: Tensor
    v: Tensor
    u: Tensor
    spikes: Tensor


def dn_step(x: Tensor, state: DNState, theta: Tensor | tuple[float, float, float, float] = THETA_STAR,
            current_decay: float = 0.5, threshold: float = 0.5, surrogate: Surrogate = RECT,
            gradient: bool = True) -> tuple[Tensor, DNState]:
    """One timestep of the 2nd-order dynamic neuron, Algorithm 1 lines 7-14 in order.

    ``theta`` is the 4-tuple (theta_v, theta_u, theta_r, theta_s), or a tensor of shape
    ``[4, ...]`` whose trailing shape broadcasts against ``x`` (one theta per neuron). Spikes carry
    ``surrogate``'s gradient (none with ``gradient=False``).
    """
    theta_v, theta_u, theta_r, theta_s = theta[0], theta[1], theta[2], theta[3]
    o_prev = state.spikes
    c = current_decay * state.current + x  # C_t = d_c C_{t-1} + W O^{l-1}_t + b
    v = state.v * (1.0 - o_prev) + o_prev * theta_r  # reset to theta_r after a spike
    u = state.u + o_prev * theta_s  # U jumps by theta_s after a spike
    dv = v * v - v - u + c  # V_delta = V^2 - V - U + C   (Eq. 7)
    du = theta_v * v - theta_u * u  # U_delta = theta_v V - theta_u U   (Eq. 8)
    v = v + dv
    u = u + du
    o = surrogate.spike(v, threshold, gradient)  # O_t = V_t > V_th
    return o, DNState(c, v, u, o)


class DN(NeuronLayer):
    """2nd-order dynamic neurons with one fixed theta for all neurons (the paper's theta*)."""

    kind = "dn"
    State = DNState

    def __init__(self, theta: tuple[float, float, float, float] = THETA_STAR, current_decay: float = 0.5,
                 threshold: float = 0.5, surrogate: Surrogate = RECT) -> None:
        super().__init__(threshold, surrogate)
        if len(theta) != 4:
            raise ValueError(f"theta must be (theta_v, theta_u, theta_r, theta_s), got {theta!r}")
        # four floats: len(theta) is checked above
        self.theta: tuple[float, float, float, float] = tuple(float(t) for t in theta)  # type: ignore[assignment]
        self.current_decay = float(current_decay)

    def thetas(self) -> Tensor | tuple[float, float, float, float]:
        return self.theta

    def step(self, x: Tensor, state: DNState, gradient: bool = True) -> tuple[Tensor, DNState]:
        return dn_step(x, state, self.thetas(), self.current_decay, self.threshold, self.surrogate, gradient)


class DNChain(torch.autograd.Function):
    """T steps of :func:`dn_step` from zero state. Forward: the same step function without autograd
    (and without the surrogate term), keeping only V of every step (and U for a learnable theta).
    Backward: the reverse-time adjoint recursion of Algorithm 1 lines 7-14 with the surrogate's
    gradient ``g(V - V_th)`` (Eq. 9 for ``rect``), derived by hand, so that nothing else is stored
    or re-read (the autograd version saves a dozen tensors per step).

    With ``recurrent`` weights (:func:`~mdcsan.neurons.chain.run_layer`), the spikes O_t also
    enter step t+1's input through :func:`~mdcsan.neurons.chain.recurrent_input`, so their
    adjoint gains ``W^T dL/dC_{t+1}``, and the weights' gradient is ``sum_t dL/dC_t O_{t-1}^T``
    (per population, summed over the batch); the spikes of step t-1 are recomputed from its V.

    Forward returns ``(spikes, V of every step, U of every step or None)``, the last two only for
    the backward pass (non-differentiable): saving them in ``setup_context`` rather than in
    ``forward`` is what lets ``torch.func`` transform the chain (an algorithm's ``compile()``)."""

    @staticmethod
    def forward(syn, theta_t, recurrent, neuron, timesteps, constant):
        spikes, states = chain(neuron, syn, timesteps, constant, gradient=False, recurrent=recurrent)
        # U enters the backward pass only through the gradients of a learnable theta
        u_all = torch.stack([s.u for s in states], dim=1) if theta_t is not None else None
        return spikes, torch.stack([s.v for s in states], dim=1), u_all

    @staticmethod
    def setup_context(ctx, inputs, output):
        _, theta_t, recurrent, neuron, timesteps, constant = inputs
        _, v_all, u_all = output
        ctx.mark_non_differentiable(*(x for x in (v_all, u_all) if x is not None))
        ctx.save_for_backward(v_all, u_all, theta_t, recurrent)
        ctx.neuron, ctx.timesteps, ctx.constant = neuron, timesteps, constant

    @staticmethod
    def backward(ctx, grad_out, _grad_v, _grad_u):
        v_all, u_all, theta_t, recurrent = ctx.saved_tensors
        neuron, constant = ctx.neuron, ctx.constant
        tv, tu, tr, ts = neuron.thetas() if theta_t is None else theta_t
        th, d = neuron.threshold, neuron.current_decay
        gvr_next = gur_next = gc_next = 0.0  # adjoints of step t+1's vr, ur and c
        grads, dtheta, grad_rec = [], [0.0, 0.0, 0.0, 0.0], None
        for t in reversed(range(ctx.timesteps)):
            v = v_all[:, t]
            o = (v > th).to(v.dtype)
            z = neuron.surrogate.grad(v - th)
            # O_t, V_t, U_t feed step t+1's reset: vr' = V (1 - O) + O theta_r, ur' = U + O theta_s
            go = grad_out[:, t] + gvr_next * (tr - v) + gur_next * ts
            if recurrent is not None and t + 1 < ctx.timesteps:
                go = go + recurrent_input_t(gc_next, recurrent)  # O_t enters C_{t+1}
            gv = go * z + gvr_next * (1.0 - o)
            gu = gur_next
            if t > 0:
                v_prev = v_all[:, t - 1]
                o_prev = (v_prev > th).to(v.dtype)
                vr = v_prev * (1.0 - o_prev) + o_prev * tr
            else:
                o_prev = vr = torch.zeros_like(v)
            # V = vr + (vr^2 - vr - ur + C), U = ur + (theta_v vr - theta_u ur)   (Eqs. 7-8)
            gvr = gv * (2.0 * vr) + gu * tv
            gur = gu * (1.0 - tu) - gv
            gc = gv + d * gc_next  # C_t = d_c C_{t-1} + x_t (+ W O_{t-1})
            grads.append(gc)
            if recurrent is not None and t > 0:
                g = recurrent_weight_grad(gc, o_prev, recurrent.shape[1])
                grad_rec = g if grad_rec is None else grad_rec + g
            if theta_t is not None:
                ur = u_all[:, t - 1] + o_prev * ts if t > 0 else torch.zeros_like(v)
                for i, g in enumerate((gu * vr, -gu * ur, gvr * o_prev, gur * o_prev)):
                    dtheta[i] = dtheta[i] + g
            gvr_next, gur_next, gc_next = gvr, gur, gc
        grad_theta = None
        if theta_t is not None and ctx.needs_input_grad[1]:
            grad_theta = torch.stack([g.sum_to_size(theta_t.shape[1:]) for g in dtheta])
        grad_rec = recurrent_grad(grad_rec, recurrent, ctx.needs_input_grad[2])
        return input_grad(grads, constant), grad_theta, grad_rec, None, None, None


def _fused(neuron: DN, syn: Tensor, timesteps: int, constant: bool, recurrent: Tensor | None) -> Tensor:
    return DNChain.apply(syn, None, recurrent, neuron, timesteps, constant)[0]


#: Why NIR cannot express a DN.
NO_NIR = "its neurons are 2nd-order dynamic neurons (DN), whose V^2 term has no NIR primitive"

KIND = NeuronKind(
    DN, "2nd-order dynamic neuron (MDC-SAN's), one fixed theta for all neurons (theta*, or --dn-theta)",
    params={"current_decay": CURRENT_DECAY,
            "theta": Param(THETA_STAR, "(theta_v, theta_u, theta_r, theta_s), one for every neuron")},
    # C = d_c C + x; V = V'^2 + (C - U'); U = (1 - theta_u) U' + theta_v V'; resets and jumps selected by spikes
    ops=Ops(mac=4, ac=1),
    fused=_fused,
    nir_reason=NO_NIR,
)
