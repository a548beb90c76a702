"""Spiking neurons: one kind per module of this package, the registry of kinds, the surrogate
gradients, the T-step chains and :func:`simulate` for analysis.

Every module of this package that defines ``KIND`` (a :class:`NeuronKind`) is a built-in kind,
registered when the package is imported (:func:`_built_in`); adding a kind is adding its module. A
kind of the user's is registered with :func:`register_neuron`, or named ``"MODULE:ATTR"``
(:func:`neuron_kind`).

Every neuron step is a pure function ``(synaptic input, state) -> (spikes, new state)``; modules
only hold parameters, never state between calls. Shapes: the synaptic input ``x`` and every state
tensor share one shape (``[..., N]``); parameters broadcast against it.
"""

from __future__ import annotations

import importlib
import pkgutil

import numpy as np
import torch
from torch import Tensor

from .chain import recurrent_input, run_layer, run_layer_fast
from .dn import DN, THETA_PARAMETERS, THETA_STAR, DNState, dn_step
from .dn_learnable import LEARNABLE_THETA_INIT, LearnableDN
from .kind import NEURONS, NeuronKind, NeuronLayer, NIRMapping, Ops, Param, neuron_kind, register_neuron
from .lif import LIF, LIFState, lif_step
from .surrogates import SURROGATES, Surrogate, make_surrogate, spike

__all__ = ["DN", "LEARNABLE_THETA_INIT", "LIF", "NEURONS", "SURROGATES", "THETA_PARAMETERS", "THETA_STAR", "DNState",
           "LIFState", "LearnableDN", "NIRMapping", "NeuronKind", "NeuronLayer", "Ops", "Param", "Surrogate", "dn_step",
           "lif_step", "make_surrogate", "neuron_kind", "recurrent_input", "register_neuron",
           "run_layer", "run_layer_fast", "simulate", "spike"]


def _built_in() -> list[NeuronKind]:
    """The ``KIND`` of every module of this package that has one: first the kinds with fixed
    parameters (dn, lif), then those with trainable ones per seed, each in the order of their
    modules' names."""
    modules = [importlib.import_module(f"{__name__}.{m.name}") for m in pkgutil.iter_modules(__path__)]
    found = [getattr(m, "KIND", None) for m in modules]
    return sorted((k for k in found if isinstance(k, NeuronKind)), key=lambda k: k.per_seed)


for _kind in _built_in():
    register_neuron(_kind)


def simulate(kind: str, x: np.ndarray, **params) -> dict[str, np.ndarray]:
    """Run one neuron kind on a given synaptic input, for analysis and figures.

    Args:
        kind: a registered kind without trainable parameters per seed (``"lif"``, ``"dn"``).
        x: synaptic input ``W x + b`` per timestep, shape ``[T]`` or ``[T, N]``.
        params: ``threshold``, and the kind's parameters (:attr:`NeuronKind.params`: e.g.
            ``current_decay``; ``voltage_decay`` for lif; ``theta``, a 4-tuple, for dn).

    Returns:
        The kind's state after each step, by field (``"v"`` after the step's update, before the
        next reset; ``"spikes"``; for lif and dn ``"current"``, and ``"u"`` for dn), each shaped
        like ``x``. State starts at zero.
    """
    # the simplest state first: lif, then dn
    fixed = sorted((k for k in NEURONS.values() if not k.per_seed), key=lambda k: len(k.state._fields))
    if kind not in [k.name for k in fixed]:
        raise ValueError(f"unknown neuron kind {kind!r}; allowed: {', '.join(repr(k.name) for k in fixed)}")
    found = NEURONS[kind]
    allowed = {"threshold", *found.params}
    unknown = set(params) - allowed
    if unknown:
        raise ValueError(f"unknown parameters {sorted(unknown)} for {kind!r}; allowed: {sorted(allowed)}")
    xs = torch.as_tensor(np.asarray(x, dtype=np.float64))
    if xs.ndim not in (1, 2):
        raise ValueError(f"x must have shape [T] or [T, N], got {tuple(xs.shape)}")
    threshold = params.pop("threshold", 0.5)
    neuron = found.build(xs.shape[-1], [], threshold, make_surrogate(), found.resolve(params))
    state = neuron.initial_state(xs[0])
    fields = state._fields
    trace: dict[str, list[Tensor]] = {f: [] for f in fields}
    with torch.no_grad():
        for t in range(xs.shape[0]):
            _, state = neuron.step(xs[t], state)
            for f in fields:
                trace[f].append(getattr(state, f))
    return {f: torch.stack(v).numpy() for f, v in trace.items()}
