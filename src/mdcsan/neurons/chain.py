"""A layer of neurons over T timesteps: the reference path (autograd through every step of the
kind's step function, :func:`run_layer`), the training path (the kind's fused chain where it has
one, :func:`run_layer_fast`), the intra-layer term of block-diagonal recurrent weights, and the
helpers the hand-derived backward passes of fused chains share.

Shapes: E seeds, T timesteps, B batch, n neurons; G populations of J neurons with ``n = G * J``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from .kind import NEURONS, NeuronLayer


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


def recurrent_input_t(grad: Tensor, weight: Tensor) -> Tensor:
    """The adjoint of :func:`recurrent_input` with respect to its spikes: ``weight^T grad``,
    ``grad [E, B, n]`` -> ``[E, B, n]``."""
    e, b, n = grad.shape
    g, j = weight.shape[1], weight.shape[2]
    return (grad.reshape(e, b, g, j, 1) * weight.unsqueeze(1)).sum(-2).reshape(e, b, n)


def recurrent_weight_grad(grad: Tensor, spikes: Tensor, groups: int) -> Tensor:
    """The adjoint of :func:`recurrent_input` with respect to its weight, summed over the batch:
    ``grad [E, B, n]`` (of the term), ``spikes [E, B, n]`` (its input) -> ``[E, G, J, J]``."""
    e, b, n = grad.shape
    j = n // groups
    return (grad.reshape(e, b, groups, j, 1) * spikes.reshape(e, b, groups, 1, j)).sum(1)


def chain(neuron: NeuronLayer, syn: Tensor, timesteps: int, constant: bool, gradient: bool = True,
          recurrent: Tensor | None = None) -> tuple[Tensor, list[Any]]:
    """:func:`run_layer`'s spikes ``[E, T, B, n]`` and the neuron state after every step
    (``gradient``: as in :meth:`~mdcsan.neurons.NeuronLayer.step`)."""
    state = neuron.initial_state(syn if constant else syn[:, 0])
    out, states = [], []
    for t in range(timesteps):
        x = syn if constant else syn[:, t]
        if recurrent is not None and t > 0:
            x = x + recurrent_input(state.spikes, recurrent)
        o, state = neuron.step(x, state, gradient)
        out.append(o)
        states.append(state)
    return torch.stack(out, dim=1), states


def run_layer(neuron: NeuronLayer, syn: Tensor, timesteps: int, constant: bool,
              recurrent: Tensor | None = None) -> Tensor:
    """Spikes ``[E, T, B, n]`` of one layer of neurons over ``timesteps`` steps from zero state,
    given its synaptic input: ``[E, B, n]`` (the same at every step) when ``constant``, else
    ``[E, T, B, n]``. ``recurrent`` (``[E, G, J, J]``, optional): block-diagonal weights through
    which the layer's own spikes of step t-1 add :func:`recurrent_input` to the input of step t
    (nothing at the first step, whose previous spikes are zero; the spikes of the last step are
    never fed back). Autograd through every step of the kind's step function: the reference path,
    which trains a kind without a fused chain and which every fused chain is tested equal to."""
    return chain(neuron, syn, timesteps, constant, recurrent=recurrent)[0]


def run_layer_fast(neuron: NeuronLayer, syn: Tensor, timesteps: int, constant: bool,
                   recurrent: Tensor | None = None) -> Tensor:
    """:func:`run_layer` through the kind's fused chain, where it has one (a hand-derived backward
    pass that stores a fraction of the state: the same spikes, the same gradients, tested, with
    and without ``recurrent`` weights, whose gradient it returns too), else :func:`run_layer`. The
    training path of the spiking actors."""
    fused = NEURONS[neuron.kind].fused
    if fused is None:
        return run_layer(neuron, syn, timesteps, constant, recurrent)
    return fused(neuron, syn, timesteps, constant, recurrent)


def input_grad(grads: list[Tensor], constant: bool) -> Tensor:
    """The adjoints of the step inputs (collected from the last step to the first) as the
    gradient of the synaptic input: summed over steps when it was constant, else ``[E, T, B, n]``."""
    return torch.stack(grads).sum(0) if constant else torch.stack(grads[::-1], dim=1)


def recurrent_grad(grad: Tensor | None, recurrent: Tensor | None, needed: bool) -> Tensor | None:
    """The recurrent weights' gradient as a chain's backward returns it: ``None`` where there are
    no such weights or no gradient is asked for; zeros for a one-step chain (nothing fed back)."""
    if recurrent is None or not needed:
        return None
    return torch.zeros_like(recurrent) if grad is None else grad
