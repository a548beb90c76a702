"""The actors the paper compares: ``dan``, ``pop-dan``, ``mdc-san`` and ``lif-san``.

Every actor maps normalised observations ``[E, B, obs_dim]`` to actions ``[E, B, act_dim]`` in
``[-act_limit, act_limit]``, E = number of seeds (DESIGN.md section 4). Build them with
:func:`make_actor`.
"""

from __future__ import annotations

import abc
import inspect
import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .coding import GroupDecoder, PopEncoder, check_coding, poisson_probability, spike_trains
from .ensemble import EnsembleLinear, EnsembleMLP, seed_generators
from .neurons import DN, LIF, NEURON_KINDS, THETA_STAR, LearnableDN, run_layer_fast


class Actor(nn.Module, abc.ABC):
    """Common surface: ``name``, ``config`` (to rebuild it), ``seeds``, ``default_lr``."""

    name: str = ""
    default_lr: float = 1e-3

    def __init__(self, obs_dim: int, act_dim: int, act_limit: float, seeds: Sequence[int], options: dict) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.act_limit = int(obs_dim), int(act_dim), float(act_limit)
        self.seeds = tuple(int(s) for s in seeds)
        self.options = dict(options)

    @property
    def n_seeds(self) -> int:
        return len(self.seeds)

    @property
    def config(self) -> dict[str, Any]:
        return {"name": self.name, "obs_dim": self.obs_dim, "act_dim": self.act_dim,
                "act_limit": self.act_limit, "options": self.options}

    def check_obs(self, obs: Tensor) -> None:
        if obs.ndim != 3 or obs.shape[0] != self.n_seeds or obs.shape[2] != self.obs_dim:
            raise ValueError(
                f"{self.name} expects observations of shape [E, B, obs_dim] = "
                f"[{self.n_seeds}, B, {self.obs_dim}], got {list(obs.shape)}"
            )

    def forward(self, obs: Tensor) -> Tensor:
        return self.forward_with_stats(obs)[0]

    @abc.abstractmethod
    def forward_with_stats(self, obs: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """Actions ``[E, B, act_dim]`` and firing rates ``{layer: [E, B]}`` (spikes per neuron and
        timestep, per sample; empty for non-spiking actors)."""


class DAN(Actor):
    """Deep actor network: MLP 256 relu, 256 relu, M, tanh."""

    name = "dan"
    default_lr = 1e-3

    def __init__(self, obs_dim, act_dim, act_limit=1.0, seeds=(0,), hidden_sizes: Sequence[int] = (256, 256)):
        super().__init__(obs_dim, act_dim, act_limit, seeds, {"hidden_sizes": list(hidden_sizes)})
        gens = seed_generators(self.seeds, "actor")
        self.mlp = EnsembleMLP([obs_dim, *hidden_sizes, act_dim], gens)

    def forward_with_stats(self, obs):
        self.check_obs(obs)
        return self.act_limit * torch.tanh(self.mlp(obs)), {}


class PopDAN(Actor):
    """Population encoder, 256 relu, 256 relu, M*J_out linear, group decoder, tanh. It has exactly
    the parameters of a fixed-theta spiking actor of the same sizes."""

    name = "pop-dan"
    default_lr = 1e-3

    def __init__(self, obs_dim, act_dim, act_limit=1.0, seeds=(0,), hidden_sizes: Sequence[int] = (256, 256),
                 pop_size: int = 10, out_pop_size: int = 10, sigma_init: float = math.sqrt(0.15),
                 mu_range: Sequence[float] = (-3.0, 3.0)):
        super().__init__(obs_dim, act_dim, act_limit, seeds,
                         {"hidden_sizes": list(hidden_sizes), "pop_size": pop_size, "out_pop_size": out_pop_size,
                          "sigma_init": sigma_init, "mu_range": list(mu_range)})
        gens = seed_generators(self.seeds, "actor")
        self.encoder = PopEncoder(self.n_seeds, obs_dim, pop_size, tuple(mu_range), sigma_init)
        self.mlp = EnsembleMLP([obs_dim * pop_size, *hidden_sizes, act_dim * out_pop_size], gens)
        self.decoder = GroupDecoder(act_dim, out_pop_size, gens)

    def forward_with_stats(self, obs):
        self.check_obs(obs)
        return self.act_limit * torch.tanh(self.decoder(self.mlp(self.encoder(obs)))), {}


def _make_neuron(kind: str, size: int, gens, threshold, window, current_decay, voltage_decay, theta) -> nn.Module:
    if kind == "dn":
        return DN(theta, current_decay, threshold, window)
    if kind == "lif":
        return LIF(current_decay, voltage_decay, threshold, window)
    return LearnableDN(size, gens, current_decay, threshold, window)


class SpikingActor(Actor):
    """Population-coded spiking actor (MDC-SAN with DNs, PopSAN with LIF): encoder, input coding,
    hidden spiking layers, an output population of ``act_dim * out_pop_size`` spiking neurons whose
    firing rates over T steps feed the group decoder, then ``act_limit * tanh``.

    The network is evaluated layer by layer over all T timesteps: layer l's synaptic input for all
    T steps is one batched matmul of layer l-1's spikes ``[E, T*B, n]``. This computes exactly the
    time-major loop of Algorithm 1 (:meth:`forward_stepwise`), since layer l at step t depends only
    on layer l-1 at step t and on its own state at t-1. With the ``pop`` coding the input is the same
    at every step, so layer 1's synaptic input ``W1 A + b1`` is computed once.
    """

    name = "spiking"
    default_lr = 1e-4

    def __init__(self, obs_dim, act_dim, act_limit=1.0, seeds=(0,), coding: str = "pop", neuron: str = "dn",
                 timesteps: int = 5, pop_size: int = 10, out_pop_size: int = 10,
                 hidden_sizes: Sequence[int] = (256, 256), threshold: float = 0.5, window: float = 0.5,
                 current_decay: float = 0.5, voltage_decay: float = 0.75,
                 theta: Sequence[float] = THETA_STAR, det_threshold: float = 1.0,
                 sigma_init: float = math.sqrt(0.15), mu_range: Sequence[float] = (-3.0, 3.0)):
        check_coding(coding)
        if neuron not in NEURON_KINDS:
            raise ValueError(f"unknown neuron {neuron!r}; allowed: {', '.join(NEURON_KINDS)}")
        if timesteps < 1:
            raise ValueError(f"timesteps must be at least 1, got {timesteps}")
        super().__init__(obs_dim, act_dim, act_limit, seeds, {
            "coding": coding, "neuron": neuron, "timesteps": timesteps, "pop_size": pop_size,
            "out_pop_size": out_pop_size, "hidden_sizes": list(hidden_sizes), "threshold": threshold,
            "window": window, "current_decay": current_decay, "voltage_decay": voltage_decay,
            "theta": [float(t) for t in theta], "det_threshold": det_threshold, "sigma_init": sigma_init,
            "mu_range": list(mu_range)})
        self.coding, self.timesteps, self.det_threshold = coding, timesteps, det_threshold
        gens = seed_generators(self.seeds, "actor")
        if coding == "poi":
            self.encoder = None
            in_size = obs_dim
        else:
            self.encoder = PopEncoder(self.n_seeds, obs_dim, pop_size, tuple(mu_range), sigma_init)
            in_size = obs_dim * pop_size
        sizes = [in_size, *hidden_sizes, act_dim * out_pop_size]
        self.layers = nn.ModuleList(EnsembleLinear(a, b, gens) for a, b in zip(sizes[:-1], sizes[1:]))
        self.decoder = GroupDecoder(act_dim, out_pop_size, gens)
        self.neurons = nn.ModuleList(
            _make_neuron(neuron, n, gens, threshold, window, current_decay, voltage_decay, tuple(theta))
            for n in sizes[1:]
        )
        self.layer_names = [f"hidden{i + 1}" for i in range(len(hidden_sizes))] + ["output"]

    def stimulation(self, obs: Tensor) -> Tensor:
        """Encoder output ``[E, B, K]``: population activity, or firing probabilities for ``poi``."""
        return poisson_probability(obs) if self.encoder is None else self.encoder(obs)

    def input_spikes(self, a: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``I_t`` for every step, ``[E, T, B, K]`` (for ``pop``, ``a`` repeated T times)."""
        if self.coding == "pop":
            return a.unsqueeze(1).expand(a.shape[0], self.timesteps, *a.shape[1:])
        return spike_trains(a, self.coding, self.timesteps, self.det_threshold, generator)

    def forward_with_stats(self, obs, generator: torch.Generator | None = None):
        self.check_obs(obs)
        e, b, _ = obs.shape
        t = self.timesteps
        a = self.stimulation(obs)
        stats: dict[str, Tensor] = {}
        # the layers add their bias in the parameters' precision after the product, so synaptic
        # inputs and neuron state stay in it under bf16 autocast too
        if self.coding == "pop":
            syn, constant = self.layers[0](a), True
        else:
            spikes = spike_trains(a, self.coding, t, self.det_threshold, generator)
            stats["input"] = spikes.detach().mean(dim=(1, 3))
            syn = self.layers[0](spikes.reshape(e, t * b, -1)).view(e, t, b, -1)
            constant = False
        for i, neuron in enumerate(self.neurons):
            spikes = run_layer_fast(neuron, syn, t, constant)
            stats[self.layer_names[i]] = spikes.detach().mean(dim=(1, 3))
            if i + 1 < len(self.layers):
                syn = self.layers[i + 1](spikes.reshape(e, t * b, -1)).view(e, t, b, -1)
                constant = False
        fr = spikes.mean(dim=1)  # firing rate over T: [E, B, M * J_out]
        return self.act_limit * torch.tanh(self.decoder(fr)), stats

    def forward_stepwise(self, obs: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Algorithm 1 literally: for each timestep, for each layer, ``W O + b`` then the neuron
        step. The plain reference that :meth:`forward` is tested equal to."""
        self.check_obs(obs)
        inputs = self.input_spikes(self.stimulation(obs), generator)
        states = [None] * len(self.layers)
        count = 0.0
        for t in range(self.timesteps):
            o = inputs[:, t]
            for i, (layer, neuron) in enumerate(zip(self.layers, self.neurons)):
                x = layer(o)
                if states[i] is None:
                    states[i] = neuron.initial_state(x)
                o, states[i] = neuron.step(x, states[i])
            count = count + o
        return self.act_limit * torch.tanh(self.decoder(count / self.timesteps))


class MDCSAN(SpikingActor):
    """MDC-SAN: ``pop`` coding, 2nd-order dynamic neurons with theta*, group decoder."""

    name = "mdc-san"


class LIFSAN(SpikingActor):
    """The spiking actor with LIF neurons (PopSAN's neuron), ``pop`` coding by default."""

    name = "lif-san"

    def __init__(self, obs_dim, act_dim, act_limit=1.0, seeds=(0,), neuron: str = "lif", **options):
        super().__init__(obs_dim, act_dim, act_limit, seeds, neuron=neuron, **options)


ACTORS: dict[str, type[Actor]] = {"dan": DAN, "pop-dan": PopDAN, "mdc-san": MDCSAN, "lif-san": LIFSAN}


def actor_options(name: str) -> set[str]:
    """The option names ``make_actor(name, ...)`` accepts."""
    cls = ACTORS[name]
    target = SpikingActor if issubclass(cls, SpikingActor) else cls
    fixed = {"self", "obs_dim", "act_dim", "act_limit", "seeds"}
    return set(inspect.signature(target.__init__).parameters) - fixed


def make_actor(name: str, obs_dim: int, act_dim: int, act_limit: float = 1.0, seeds: Sequence[int] = (0,),
               **options: Any) -> Actor:
    """Build an actor by name with one member per seed.

    Member k of an E-seed actor has exactly the initial parameters of a one-seed actor built with
    ``seeds=(seeds[k],)``. ``options`` are the actor's constructor arguments (for spiking actors:
    ``coding``, ``neuron``, ``timesteps``, ``pop_size``, ``out_pop_size``, ``hidden_sizes``,
    ``threshold``, ``window``, ``current_decay``, ``voltage_decay``, ``theta``, ``det_threshold``).
    """
    if name not in ACTORS:
        raise ValueError(f"unknown actor {name!r}; allowed: {', '.join(ACTORS)}")
    if len(seeds) == 0:
        raise ValueError("seeds must name at least one seed")
    cls = ACTORS[name]
    allowed = actor_options(name)
    unknown = set(options) - allowed
    if unknown:
        raise ValueError(f"unknown options {sorted(unknown)} for actor {name!r}; allowed: {', '.join(sorted(allowed))}")
    return cls(obs_dim, act_dim, act_limit, tuple(seeds), **options)


def select_member(actor: Actor, k: int) -> Actor:
    """A one-seed actor holding member k's current parameters (every parameter's axis 0 is the
    seed axis)."""
    one = make_actor(actor.name, actor.obs_dim, actor.act_dim, actor.act_limit, (actor.seeds[k],), **actor.options)
    one.load_state_dict({n: p[k:k + 1].clone() for n, p in actor.state_dict().items()})
    return one
