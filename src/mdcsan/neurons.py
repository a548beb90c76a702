"""Spiking neurons: the spike function with its pseudo-gradient, LIF, the 2nd-order dynamic
neuron (DN) with fixed or learnable parameters, and `simulate()` for analysis.

Every neuron step is a pure function ``(synaptic input, state) -> (spikes, new state)``; modules
only hold parameters, never state between calls. Shapes: the synaptic input ``x`` and every state
tensor share one shape (``[..., N]``); DN parameters broadcast against it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

#: The names of the dynamic-neuron parameters, in the order of a theta's axis.
THETA_PARAMETERS = ("theta_v", "theta_u", "theta_r", "theta_s")
#: Dynamic-neuron parameters (theta_v, theta_u, theta_r, theta_s) pre-learned on Ant in the paper.
THETA_STAR: tuple[float, float, float, float] = (-0.172, 0.529, 0.021, 0.132)

#: Ranges of the uniform random initialisation of the learnable DN, per parameter (keys: the
#: :data:`THETA_PARAMETERS` in order): our reading of the paper's "We randomly initialize the
#: dynamic parameters". They bracket theta* widely, keep theta_u > 0 (U decays) and theta_s >= 0 (a
#: spike raises U); their midpoints lie within 0.03 of theta* but for theta_s (0.2 against 0.132).
LEARNABLE_THETA_INIT: dict[str, tuple[float, float]] = {
    "theta_v": (-0.5, 0.2),
    "theta_u": (0.2, 0.9),
    "theta_r": (-0.2, 0.2),
    "theta_s": (0.0, 0.4),
}


def spike(v: Tensor, threshold: float = 0.5, window: float = 0.5, surrogate: bool = True) -> Tensor:
    """Spikes ``O = (v > threshold)`` as floats, whose gradient is the paper's rectangular
    pseudo-gradient (Eq. 9): ``dO/dV = 1 if |v - threshold| < window else 0``.

    Written as ``H(v - th) + z(v) * (v - sg(v))``, with ``sg`` stop-gradient: the second term is
    exactly zero in the forward pass and carries ``z(v)`` backward. Plain tensor operations, so
    TorchInductor can fuse it into the neuron chain. ``surrogate=False`` drops the second term
    (the same spikes, no gradient): for the neuron chains whose backward pass is derived by hand.
    """
    o = (v > threshold).to(v.dtype)
    if not surrogate:
        return o
    inside = ((v - threshold).abs() < window).to(v.dtype)
    return o + inside * (v - v.detach())


class LIFState(NamedTuple):
    current: Tensor
    v: Tensor
    spikes: Tensor


class DNState(NamedTuple):
    current: Tensor
    v: Tensor
    u: Tensor
    spikes: Tensor


def lif_step(
    x: Tensor,
    state: LIFState,
    current_decay: float = 0.5,
    voltage_decay: float = 0.75,
    threshold: float = 0.5,
    window: float = 0.5,
    surrogate: bool = True,
) -> tuple[Tensor, LIFState]:
    """One LIF timestep (PopSAN): charge, leak with reset, fire.

    ``C = d_c C + x``; ``V = d_v V (1 - O) + C``; ``O = V > V_th``. ``surrogate``: as in :func:`spike`.
    """
    c = current_decay * state.current + x
    v = voltage_decay * state.v * (1.0 - state.spikes) + c
    o = spike(v, threshold, window, surrogate)
    return o, LIFState(c, v, o)


def dn_step(
    x: Tensor,
    state: DNState,
    theta: Tensor | tuple[float, float, float, float] = THETA_STAR,
    current_decay: float = 0.5,
    threshold: float = 0.5,
    window: float = 0.5,
    surrogate: bool = True,
) -> tuple[Tensor, DNState]:
    """One timestep of the 2nd-order dynamic neuron, Algorithm 1 lines 7-14 in order.

    ``theta`` is the 4-tuple (theta_v, theta_u, theta_r, theta_s), or a tensor of shape
    ``[4, ...]`` whose trailing shape broadcasts against ``x`` (one theta per neuron).
    ``surrogate``: as in :func:`spike`.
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
    o = spike(v, threshold, window, surrogate)  # O_t = V_t > V_th
    return o, DNState(c, v, u, o)


class LIF(nn.Module):
    """Current-based LIF neurons; no trainable parameters."""

    kind = "lif"

    def __init__(
        self,
        current_decay: float = 0.5,
        voltage_decay: float = 0.75,
        threshold: float = 0.5,
        window: float = 0.5,
    ) -> None:
        super().__init__()
        self.current_decay, self.voltage_decay = current_decay, voltage_decay
        self.threshold, self.window = threshold, window

    def initial_state(self, like: Tensor) -> LIFState:
        z = torch.zeros_like(like)
        return LIFState(z, z, z)

    def step(self, x: Tensor, state: LIFState, surrogate: bool = True) -> tuple[Tensor, LIFState]:
        return lif_step(x, state, self.current_decay, self.voltage_decay, self.threshold, self.window, surrogate)


class DN(nn.Module):
    """2nd-order dynamic neurons with one fixed theta for all neurons (the paper's theta*)."""

    kind = "dn"

    def __init__(
        self,
        theta: tuple[float, float, float, float] = THETA_STAR,
        current_decay: float = 0.5,
        threshold: float = 0.5,
        window: float = 0.5,
    ) -> None:
        super().__init__()
        if len(theta) != 4:
            raise ValueError(f"theta must be (theta_v, theta_u, theta_r, theta_s), got {theta!r}")
        # four floats: len(theta) is checked above
        self.theta: tuple[float, float, float, float] = tuple(float(t) for t in theta)  # type: ignore[assignment]
        self.current_decay, self.threshold, self.window = current_decay, threshold, window

    def initial_state(self, like: Tensor) -> DNState:
        z = torch.zeros_like(like)
        return DNState(z, z, z, z)

    def thetas(self) -> Tensor | tuple[float, float, float, float]:
        return self.theta

    def step(self, x: Tensor, state: DNState, surrogate: bool = True) -> tuple[Tensor, DNState]:
        return dn_step(x, state, self.thetas(), self.current_decay, self.threshold, self.window, surrogate)


class LearnableDN(DN):
    """Dynamic neurons with one trainable (theta_v, theta_u, theta_r, theta_s) per neuron, for the
    pre-learning of the paper's section "Pre-learning of the dynamic parameters".

    ``theta_param`` has shape ``[E, 4, N]``: seed, parameter, neuron. It is drawn uniformly in
    :data:`LEARNABLE_THETA_INIT`, from each seed's own generator.
    """

    kind = "dn-learnable"

    def __init__(
        self,
        size: int,
        generators: list[torch.Generator],
        current_decay: float = 0.5,
        threshold: float = 0.5,
        window: float = 0.5,
    ) -> None:
        super().__init__(THETA_STAR, current_decay, threshold, window)
        lo = torch.tensor([r[0] for r in LEARNABLE_THETA_INIT.values()]).unsqueeze(-1)
        hi = torch.tensor([r[1] for r in LEARNABLE_THETA_INIT.values()]).unsqueeze(-1)
        draws = torch.stack([torch.rand(4, size, generator=g) for g in generators])
        self.theta_param = nn.Parameter(lo + (hi - lo) * draws)  # [E, 4, N]

    def thetas(self) -> Tensor:
        """``[4, E, 1, N]``: broadcasts against layer tensors ``[E, B, N]``."""
        return self.theta_param.transpose(0, 1).unsqueeze(2)


@dataclass(frozen=True)
class NeuronKind:
    """What one kind of neuron (a value of the spiking actors' ``neuron`` option) is.

    ``module``: its class, whose ``kind`` attribute is the registry key. ``options``: the
    constructor's parameters, by keyword, that :meth:`build` passes on (the neuron settings, and
    for a learnable theta the layer's ``size`` and the seeds' ``generators``). ``second_order``: a
    2nd-order dynamic neuron (state C, V, U; :func:`dn_step`) rather than a LIF (C, V;
    :func:`lif_step`). ``learnable_theta``: its theta is a trainable parameter per seed and neuron
    (:meth:`DN.thetas` a tensor) rather than one fixed 4-tuple.
    """

    module: type[nn.Module]
    options: tuple[str, ...]
    second_order: bool
    learnable_theta: bool

    def build(self, **settings: Any) -> nn.Module:
        """The neurons of one layer, from ``settings`` holding at least :attr:`options` (the
        others are ignored)."""
        return self.module(**{name: settings[name] for name in self.options})


#: The neuron kinds by name: fixed-theta DN (the paper's theta*), LIF, and the learnable DN.
NEURONS: dict[str, NeuronKind] = {
    DN.kind: NeuronKind(DN, ("theta", "current_decay", "threshold", "window"), second_order=True,
                        learnable_theta=False),
    LIF.kind: NeuronKind(LIF, ("current_decay", "voltage_decay", "threshold", "window"), second_order=False,
                         learnable_theta=False),
    LearnableDN.kind: NeuronKind(LearnableDN, ("size", "generators", "current_decay", "threshold", "window"),
                                 second_order=True, learnable_theta=True),
}
#: The names of :data:`NEURONS`, in its order.
NEURON_KINDS: tuple[str, ...] = tuple(NEURONS)


def recurrent_input(spikes: Tensor, weight: Tensor) -> Tensor:
    """The intra-layer term of block-diagonal recurrent weights on a layer's spikes: populations of
    J neurons, each connected only within itself (ILC-SAN's intra-layer connections; docs/design.md,
    'ILC-SAN: intra-layer connections').

    ``spikes [E, B, n]`` with ``n = G * J`` (neuron ``g * J + k`` is neuron k of population g),
    ``weight [E, G, J, J]`` with ``weight[e, g, j, k]`` the connection from neuron k to neuron j
    of population g. Returns ``[E, B, n]``: ``sum_k weight[e, g, j, k] * spikes[e, b, g * J + k]``.
    """
    e, b, n = spikes.shape
    g, j = weight.shape[1], weight.shape[2]
    # a product and a sum rather than einsum: they stay in the weights' precision under bf16
    # autocast (neuron state is fp32) and TorchInductor fuses them into the neuron step's loop
    return (spikes.reshape(e, b, g, 1, j) * weight.unsqueeze(1)).sum(-1).reshape(e, b, n)


def _recurrent_input_t(grad: Tensor, weight: Tensor) -> Tensor:
    """The adjoint of :func:`recurrent_input` with respect to its spikes: ``weight^T grad``,
    ``grad [E, B, n]`` -> ``[E, B, n]``."""
    e, b, n = grad.shape
    g, j = weight.shape[1], weight.shape[2]
    return (grad.reshape(e, b, g, j, 1) * weight.unsqueeze(1)).sum(-2).reshape(e, b, n)


def _recurrent_weight_grad(grad: Tensor, spikes: Tensor, groups: int) -> Tensor:
    """The adjoint of :func:`recurrent_input` with respect to its weight, summed over the batch:
    ``grad [E, B, n]`` (of the term), ``spikes [E, B, n]`` (its input) -> ``[E, G, J, J]``."""
    e, b, n = grad.shape
    j = n // groups
    return (grad.reshape(e, b, groups, j, 1) * spikes.reshape(e, b, groups, 1, j)).sum(1)


def run_layer(neuron: nn.Module, syn: Tensor, timesteps: int, constant: bool,
              recurrent: Tensor | None = None) -> Tensor:
    """Spikes ``[E, T, B, n]`` of one layer of neurons over ``timesteps`` steps from zero state,
    given its synaptic input: ``[E, B, n]`` (the same at every step) when ``constant``, else
    ``[E, T, B, n]``. ``recurrent`` (``[E, G, J, J]``, optional): block-diagonal weights through
    which the layer's own spikes of step t-1 add :func:`recurrent_input` to the input of step t
    (nothing at the first step, whose previous spikes are zero; the spikes of the last step are
    never fed back). Autograd through every step: the plain reference that :func:`run_layer_fast`
    is tested equal to."""
    return _chain(neuron, syn, timesteps, constant, recurrent=recurrent)[0]


def _chain(neuron: nn.Module, syn: Tensor, timesteps: int, constant: bool,
           surrogate: bool = True, recurrent: Tensor | None = None) -> tuple[Tensor, list]:
    """:func:`run_layer`'s spikes ``[E, T, B, n]`` and the neuron state after every step
    (``surrogate``: as in :func:`spike`)."""
    state = neuron.initial_state(syn if constant else syn[:, 0])  # type: ignore[operator]  # nn.Module attribute
    out, states = [], []
    for t in range(timesteps):
        x = syn if constant else syn[:, t]
        if recurrent is not None and t > 0:
            x = x + recurrent_input(state.spikes, recurrent)
        o, state = neuron.step(x, state, surrogate)  # type: ignore[operator]  # nn.Module attribute
        out.append(o)
        states.append(state)
    return torch.stack(out, dim=1), states


def _input_grad(grads: list[Tensor], constant: bool) -> Tensor:
    """The adjoints of the step inputs (collected from the last step to the first) as the
    gradient of the synaptic input: summed over steps when it was constant, else ``[E, T, B, n]``."""
    return torch.stack(grads).sum(0) if constant else torch.stack(grads[::-1], dim=1)


class _DNChain(torch.autograd.Function):
    """T steps of :func:`dn_step` from zero state. Forward: the same step function without autograd
    (and without the surrogate term), keeping only V of every step (and U for a learnable theta).
    Backward: the reverse-time adjoint recursion of Algorithm 1 lines 7-14 with the pseudo-gradient
    ``z(V) = 1[|V - V_th| < window]`` (Eq. 9), derived by hand, so that nothing else is stored or
    re-read (the autograd version saves a dozen tensors per step).

    With ``recurrent`` weights (:func:`run_layer`), the spikes O_t also enter step t+1's input
    through :func:`recurrent_input`, so their adjoint gains ``W^T dL/dC_{t+1}``, and the weights'
    gradient is ``sum_t dL/dC_t O_{t-1}^T`` (per population, summed over the batch); the spikes of
    step t-1 are recomputed from its V.

    Forward returns ``(spikes, V of every step, U of every step or None)``, the last two only for
    the backward pass (non-differentiable): saving them in ``setup_context`` rather than in
    ``forward`` is what lets ``torch.func`` transform the chain (an algorithm's ``compile()``)."""

    @staticmethod
    def forward(syn, theta_t, recurrent, neuron, timesteps, constant):
        spikes, states = _chain(neuron, syn, timesteps, constant, surrogate=False, recurrent=recurrent)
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
        th, win, d = neuron.threshold, neuron.window, neuron.current_decay
        gvr_next = gur_next = gc_next = 0.0  # adjoints of step t+1's vr, ur and c
        grads, dtheta, grad_rec = [], [0.0, 0.0, 0.0, 0.0], None
        for t in reversed(range(ctx.timesteps)):
            v = v_all[:, t]
            o = (v > th).to(v.dtype)
            z = ((v - th).abs() < win).to(v.dtype)
            # O_t, V_t, U_t feed step t+1's reset: vr' = V (1 - O) + O theta_r, ur' = U + O theta_s
            go = grad_out[:, t] + gvr_next * (tr - v) + gur_next * ts
            if recurrent is not None and t + 1 < ctx.timesteps:
                go = go + _recurrent_input_t(gc_next, recurrent)  # O_t enters C_{t+1}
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
                g = _recurrent_weight_grad(gc, o_prev, recurrent.shape[1])
                grad_rec = g if grad_rec is None else grad_rec + g
            if theta_t is not None:
                ur = u_all[:, t - 1] + o_prev * ts if t > 0 else torch.zeros_like(v)
                for i, g in enumerate((gu * vr, -gu * ur, gvr * o_prev, gur * o_prev)):
                    dtheta[i] = dtheta[i] + g
            gvr_next, gur_next, gc_next = gvr, gur, gc
        grad_theta = None
        if theta_t is not None and ctx.needs_input_grad[1]:
            grad_theta = torch.stack([g.sum_to_size(theta_t.shape[1:]) for g in dtheta])
        grad_rec = _recurrent_grad(grad_rec, recurrent, ctx.needs_input_grad[2])
        return _input_grad(grads, constant), grad_theta, grad_rec, None, None, None


class _LIFChain(torch.autograd.Function):
    """T steps of :func:`lif_step` from zero state, returning the spikes and V of every step (for
    the backward pass only); backward by the hand-derived reverse-time recursion, with the
    ``recurrent`` weights as in :class:`_DNChain`."""

    @staticmethod
    def forward(syn, recurrent, neuron, timesteps, constant):
        spikes, states = _chain(neuron, syn, timesteps, constant, surrogate=False, recurrent=recurrent)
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
        th, win, dc, dv = n.threshold, n.window, n.current_decay, n.voltage_decay
        gv_next = gc_next = 0.0
        grads, grad_rec = [], None
        for t in reversed(range(ctx.timesteps)):
            v = v_all[:, t]
            o = (v > th).to(v.dtype)
            z = ((v - th).abs() < win).to(v.dtype)
            # step t+1: V' = d_v V (1 - O) + C', C' = d_c C + x' (+ W O)
            go = grad_out[:, t] - gv_next * dv * v
            if recurrent is not None and t + 1 < ctx.timesteps:
                go = go + _recurrent_input_t(gc_next, recurrent)
            gv = go * z + gv_next * dv * (1.0 - o)
            gc = gv + dc * gc_next
            grads.append(gc)
            if recurrent is not None and t > 0:
                g = _recurrent_weight_grad(gc, (v_all[:, t - 1] > th).to(v.dtype), recurrent.shape[1])
                grad_rec = g if grad_rec is None else grad_rec + g
            gv_next, gc_next = gv, gc
        grad_rec = _recurrent_grad(grad_rec, recurrent, ctx.needs_input_grad[1])
        return _input_grad(grads, ctx.constant), grad_rec, None, None, None


def _recurrent_grad(grad: Tensor | None, recurrent: Tensor | None, needed: bool) -> Tensor | None:
    """The recurrent weights' gradient as a chain's backward returns it: ``None`` where there are
    no such weights or no gradient is asked for; zeros for a one-step chain (nothing fed back)."""
    if recurrent is None or not needed:
        return None
    return torch.zeros_like(recurrent) if grad is None else grad


def run_layer_fast(neuron: nn.Module, syn: Tensor, timesteps: int, constant: bool,
                   recurrent: Tensor | None = None) -> Tensor:
    """:func:`run_layer` with a hand-derived backward pass that stores only the membrane potential
    V of each step (and U for learnable DNs): the same spikes, the same gradients (tested, with
    and without ``recurrent`` weights, whose gradient it returns too), a fraction of the memory
    traffic. The training path of the spiking actors."""
    kind = NEURONS[neuron.kind]  # type: ignore[index]  # nn.Module attribute
    if not kind.second_order:
        return _LIFChain.apply(syn, recurrent, neuron, timesteps, constant)[0]
    theta = neuron.thetas() if kind.learnable_theta else None  # type: ignore[operator]  # nn.Module attribute
    return _DNChain.apply(syn, theta, recurrent, neuron, timesteps, constant)[0]


def simulate(kind: str, x: np.ndarray, **params) -> dict[str, np.ndarray]:
    """Run one neuron type on a given synaptic input, for analysis and figures.

    Args:
        kind: ``"lif"`` or ``"dn"``: a kind of :data:`NEURONS` with a fixed theta.
        x: synaptic input ``W x + b`` per timestep, shape ``[T]`` or ``[T, N]``.
        params: ``current_decay``, ``threshold``, ``window`` (both); ``voltage_decay`` (lif);
            ``theta`` (dn, a 4-tuple).

    Returns:
        ``"current"``, ``"v"`` (after the step's update, before the next reset), ``"spikes"``, and
        ``"u"`` for dn; each shaped like ``x``. State starts at zero.
    """
    if kind not in NEURONS or NEURONS[kind].learnable_theta:
        raise ValueError(f"unknown neuron kind {kind!r}; allowed: 'lif', 'dn'")
    allowed = set(NEURONS[kind].options)
    unknown = set(params) - allowed
    if unknown:
        raise ValueError(f"unknown parameters {sorted(unknown)} for {kind!r}; allowed: {sorted(allowed)}")
    xs = torch.as_tensor(np.asarray(x, dtype=np.float64))
    if xs.ndim not in (1, 2):
        raise ValueError(f"x must have shape [T] or [T, N], got {tuple(xs.shape)}")
    neuron = NEURONS[kind].module(**params)
    state = neuron.initial_state(xs[0])  # type: ignore[operator]  # nn.Module attribute
    fields = state._fields
    trace: dict[str, list[Tensor]] = {f: [] for f in fields}
    with torch.no_grad():
        for t in range(xs.shape[0]):
            _, state = neuron.step(xs[t], state)  # type: ignore[operator]  # nn.Module attribute
            for f in fields:
                trace[f].append(getattr(state, f))
    return {f: torch.stack(v).numpy() for f, v in trace.items()}
