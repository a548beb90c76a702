"""The actors the paper compares: ``dan``, ``pop-dan``, ``mdc-san`` and ``lif-san``; and
``ilc-san`` (Chen et al., IEEE TNNLS 2024), the spiking actor with intra-layer connections in its
output populations and non-spiking output neurons.

Every actor maps normalised observations ``[E, B, obs_dim]`` to actions ``[E, B, act_dim]`` in
``[-act_limit, act_limit]``, E = number of seeds (docs/design.md, 'The seed axis'). Build them with
:func:`make_actor`; each actor's options and their defaults are data (:attr:`Actor.defaults`,
:data:`SPIKING_DEFAULTS`), read by :func:`default_options` and :func:`actor_options`.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from .coding import (
    GroupDecoder,
    PopEncoder,
    check_coding,
    check_readout,
    integrator_voltages,
    poisson_probability,
    spike_trains,
    voltage_readout,
)
from .ensemble import EnsembleLinear, EnsembleMLP, count_ops, layer_sizes, normal_, seed_generators, uniform_
from .errors import UserError
from .neurons import NEURONS, LearnableDN, make_surrogate, neuron_kind, recurrent_input, run_layer_fast


class Actor(nn.Module, abc.ABC):
    """Common surface: ``name``, ``config`` (to rebuild it), ``seeds``, ``default_lr``, and
    ``defaults``: the options the constructor takes after ``seeds``, with their defaults (the
    constructor's defaults are read from it)."""

    name: str = ""
    default_lr: float = 1e-3
    defaults: ClassVar[dict[str, Any]] = {}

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
            one = f" (or [B, {self.obs_dim}] for a one-seed actor)" if self.n_seeds == 1 else ""
            raise ValueError(
                f"{self.name} expects observations of shape [E, B, obs_dim] = "
                f"[{self.n_seeds}, B, {self.obs_dim}]{one}, got {list(obs.shape)}"
            )

    def forward(self, obs: Tensor) -> Tensor:
        return self.forward_with_stats(obs)[0]

    def forward_with_stats(self, obs: Tensor,
                           generator: torch.Generator | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """Actions ``[E, B, act_dim]``, ``act_limit * tanh`` of :meth:`pre_action`, and firing rates
        ``{layer: [E, B]}`` (spikes per neuron and timestep, per sample; empty for non-spiking
        actors). ``generator``: where random input spikes are drawn from (torch's global generator
        when ``None``); deterministic actors ignore it. A one-seed actor also takes ``[B, obs_dim]``
        and then returns ``[B, act_dim]`` and ``{layer: [B]}``, for use as a plain module."""
        plain = obs.ndim == 2 and self.n_seeds == 1
        z, stats = self.pre_action(obs.unsqueeze(0) if plain else obs, generator)
        a = self.act_limit * torch.tanh(z)
        if plain:
            return a[0], {k: r[0] for k, r in stats.items()}
        return a, stats

    def learnable_thetas(self) -> dict[str, Tensor]:
        """The trainable dynamic-neuron parameters per spiking layer, ``{layer: theta_param}``
        with ``theta_param [E, 4, N]`` (seed; theta_v, theta_u, theta_r, theta_s; neuron), from the
        first hidden layer to the output; empty for an actor without learnable neurons."""
        return {}

    @abc.abstractmethod
    def operations(self, rates: Mapping[str, float] | None = None) -> dict[str, float]:
        """The operations of one action (one forward pass of one observation), by part
        (docs/design.md, 'Energy accounting'): ``timesteps`` (1 for an MLP), ``encoder_mac``,
        ``synaptic_ac``, ``synaptic_mac``, ``synaptic_mac_naive``, ``intra_ac``, ``decoder_ac``,
        ``decoder_mac``, ``neuron_mac``, ``neuron_ac``. ``rates``: the firing rates a spiking actor's
        counts come from (:func:`mdcsan.analysis.energy.actor_ops`)."""

    def pre_action(self, obs: Tensor,
                   generator: torch.Generator | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """The pre-tanh action ``[E, B, act_dim]`` for normalised observations ``[E, B, obs_dim]``,
        and the firing rates of :meth:`forward_with_stats`: the actor's :meth:`decode` of its
        :meth:`features`."""
        features, stats = self.features(obs, generator)
        return self.decode(features), stats

    @abc.abstractmethod
    def features(self, obs: Tensor,
                 generator: torch.Generator | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """What the actor's decoder reads, for normalised observations ``[E, B, obs_dim]``: the
        last hidden layer ``[E, B, H]`` (``dan``), the output units ``[E, B, M * J_out]``
        (``pop-dan``), the output populations' spikes ``[E, T, B, M * J_out]`` (spiking actors);
        and the firing rates of :meth:`forward_with_stats`."""

    @abc.abstractmethod
    def decode(self, features: Tensor, head: nn.Module | None = None) -> Tensor:
        """The pre-tanh action ``[E, B, act_dim]`` from :meth:`features`, by the actor's own readout,
        or by ``head``, another decoder of the same kind (:meth:`decoder_head`)."""

    @abc.abstractmethod
    def decoder_head(self, generators: Sequence[torch.Generator]) -> nn.Module:
        """A second decoder of :meth:`features` of the actor's kind, with parameters of its own
        (member k drawn from ``generators[k]``), for :meth:`decode`: a linear layer on the last
        hidden layer (``dan``), a group decoder on the output units or populations (``pop-dan``,
        spiking actors). SAC's ``spiking`` log-std reads the actor through one."""


class DAN(Actor):
    """Deep actor network: MLP 256 relu, 256 relu, M, tanh."""

    name = "dan"
    default_lr = 1e-3
    defaults = {"hidden_sizes": (256, 256)}

    def __init__(self, obs_dim: int, act_dim: int, act_limit: float = 1.0, seeds: Sequence[int] = (0,),
                 hidden_sizes: Sequence[int] = defaults["hidden_sizes"]) -> None:
        super().__init__(obs_dim, act_dim, act_limit, seeds, {"hidden_sizes": list(hidden_sizes)})
        gens = seed_generators(self.seeds, "actor")
        self.mlp = EnsembleMLP([obs_dim, *hidden_sizes, act_dim], gens)

    def features(self, obs, generator=None):
        self.check_obs(obs)
        return self.mlp.hidden(obs), {}

    def decode(self, features, head=None):
        return (self.mlp.layers[-1] if head is None else head)(features)

    def decoder_head(self, generators):
        return EnsembleLinear(self.mlp.layers[-1].in_features, self.act_dim, generators)

    def operations(self, rates=None):
        return mlp_operations(self.mlp, encoder=0, decoder=0)


def mlp_operations(mlp: EnsembleMLP, encoder: int, decoder: int) -> dict[str, float]:
    """:meth:`Actor.operations` of an actor whose products are all analog: the MLP's layers, and
    ``encoder`` and ``decoder`` multiply-accumulates around them."""
    synaptic = count_ops(layer_sizes(mlp.layers), [None] * len(mlp.layers))
    return {"timesteps": 1, "encoder_mac": float(encoder), "synaptic_ac": synaptic["ac"],
            "synaptic_mac": synaptic["mac"], "synaptic_mac_naive": synaptic["mac_naive"], "intra_ac": 0.0,
            "decoder_ac": 0.0, "decoder_mac": float(decoder), "neuron_mac": 0.0, "neuron_ac": 0.0}


#: Readings of Pop-DAN's M x J output units, the layer the group decoder reads (docs/design.md,
#: 'Pop-DAN's output units'): ``relu`` units (the default: the unit of every layer but the decoder,
#: as MDC-SAN's output populations are its neurons), ``linear`` units or ``sigmoid`` units (in
#: (0, 1) like a firing rate).
POP_OUTPUTS: dict[str, Callable[[Tensor], Tensor]] = {"relu": torch.relu, "linear": lambda x: x,
                                                      "sigmoid": torch.sigmoid}
#: Options that records of an actor (config.json's ``actor_options``, policy files) written before
#: the option existed do not hold, with the value those runs had: Pop-DAN's output units were linear.
RECORDED_BEFORE: dict[str, dict[str, Any]] = {"pop-dan": {"pop_output": "linear"}}
#: Options of the spiking actors that records hold under an earlier name: earlier name -> name.
RENAMED_OPTIONS: dict[str, str] = {"window": "surrogate_width"}
#: Neuron parameters that records of a spiking actor hold whatever their neuron, written when every
#: spiking actor took every built-in neuron's parameters; the kind that does not declare one never
#: used it, and reading the record drops it.
EVERY_NEURONS_OPTIONS = ("current_decay", "voltage_decay", "theta")


def recorded_options(name: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """The options of actor ``name`` as a run recorded them (``options``), as :func:`make_actor`
    takes them today: the value of each option the record predates filled in
    (:data:`RECORDED_BEFORE`), options renamed since under their name (:data:`RENAMED_OPTIONS`),
    and the parameters the record's neuron never had dropped (:data:`EVERY_NEURONS_OPTIONS`)."""
    options = {**RECORDED_BEFORE.get(name, {}), **options}
    cls = ACTORS.get(name)
    if cls is None or not issubclass(cls, SpikingActor):
        return options
    options = {RENAMED_OPTIONS.get(k, k): v for k, v in options.items()}
    try:
        declared = neuron_kind(options.get("neuron", cls.defaults["neuron"])).params
    except ValueError:  # make_actor says what is wrong with the record
        return options
    return {k: v for k, v in options.items() if k not in EVERY_NEURONS_OPTIONS or k in declared}


class PopDAN(Actor):
    """Population encoder, 256 relu, 256 relu, M*J_out output units (``pop_output``: relu, linear
    or sigmoid, :data:`POP_OUTPUTS`), group decoder, tanh. It has exactly the parameters of a
    fixed-theta spiking actor of the same sizes, whatever ``pop_output``."""

    name = "pop-dan"
    default_lr = 1e-3
    defaults = {"hidden_sizes": (256, 256), "pop_size": 10, "out_pop_size": 10, "sigma_init": math.sqrt(0.15),
                "mu_range": (-3.0, 3.0), "pop_output": "relu"}

    def __init__(self, obs_dim: int, act_dim: int, act_limit: float = 1.0, seeds: Sequence[int] = (0,),
                 hidden_sizes: Sequence[int] = defaults["hidden_sizes"], pop_size: int = defaults["pop_size"],
                 out_pop_size: int = defaults["out_pop_size"], sigma_init: float = defaults["sigma_init"],
                 mu_range: Sequence[float] = defaults["mu_range"], pop_output: str = defaults["pop_output"]) -> None:
        if pop_output not in POP_OUTPUTS:
            raise ValueError(f"unknown pop_output {pop_output!r}; allowed: {', '.join(POP_OUTPUTS)}")
        super().__init__(obs_dim, act_dim, act_limit, seeds,
                         {"hidden_sizes": list(hidden_sizes), "pop_size": pop_size, "out_pop_size": out_pop_size,
                          "sigma_init": sigma_init, "mu_range": list(mu_range), "pop_output": pop_output})
        gens = seed_generators(self.seeds, "actor")
        self.encoder = PopEncoder(self.n_seeds, obs_dim, pop_size, tuple(mu_range), sigma_init)
        self.mlp = EnsembleMLP([obs_dim * pop_size, *hidden_sizes, act_dim * out_pop_size], gens)
        self.output_units = POP_OUTPUTS[pop_output]
        self.decoder = GroupDecoder(act_dim, out_pop_size, gens)

    def features(self, obs, generator=None):
        self.check_obs(obs)
        return self.output_units(self.mlp(self.encoder(obs))), {}

    def decode(self, features, head=None):
        return (self.decoder if head is None else head)(features)

    def decoder_head(self, generators):
        return GroupDecoder(self.act_dim, self.decoder.group_size, generators)

    def operations(self, rates=None):
        return mlp_operations(self.mlp, encoder=self.obs_dim * self.encoder.pop_size,
                              decoder=self.act_dim * self.decoder.group_size)


#: ILC-SAN's intra-layer connections of the output populations and its ablations (docs/design.md,
#: 'ILC-SAN: intra-layer connections'; popsan.py:228-257): name -> (weights, bias). Weights:
#: ``full``, a J x J matrix per population (self and lateral connections); ``lateral``, the same
#: with its diagonal fixed at zero by a mask; ``self``, one weight per neuron on its own previous
#: spike; ``None``. Bias: the initialisation of the per-neuron bias beta, ``uniform`` (Conv1d's
#: U(-1/sqrt(J), 1/sqrt(J))) or ``normal`` (N(0, 1), as the original's vector ablations); ``None``.
CONNECTIONS: dict[str, tuple[str | None, str | None]] = {
    "none": (None, None),
    "intra": ("full", "uniform"),
    "no-bias": ("full", None),
    "no-self": ("lateral", "uniform"),
    "lateral": ("lateral", None),
    "no-lateral": ("self", "normal"),
    "self": ("self", None),
    "bias": (None, "normal"),
}


class IntraLayer(nn.Module):
    """Intra-layer connections of M output populations of J neurons (ILC-SAN; docs/design.md,
    'ILC-SAN: intra-layer connections'): the term

        ``J_t = blockdiag(W) O_{t-1} + beta``,   ``O_0 = 0``,

    added to the output layer's synaptic current at every step t = 1..T (at t = 1 only beta; the
    spikes of step T are never fed back). Nothing crosses populations.

    Parameters, by :data:`CONNECTIONS` kind, each with the seed axis first: ``weight``
    ``[E, M, J, J]`` (``weight[e, m, j, k]``: from neuron k to neuron j of population m; PopSAN's
    grouped-Conv1d weight ``[m * J + j, 0, k]``), U(-1/sqrt(J), 1/sqrt(J)), for ``full`` and
    ``lateral`` weights; ``self_weight`` ``[E, 1, M * J]``, N(0, 1), for ``self``; ``bias``
    ``[E, 1, M * J]``. ``lateral`` keeps the diagonal of ``weight`` at zero with a fixed mask
    (a non-persistent buffer), applied at initialisation and in every pass, so the diagonal's
    gradient is zero and the off-diagonal weights train. (The original code re-creates the masked
    weight as a new parameter on every pass, which its optimiser never sees, so its ``no-self``
    and ``lateral`` weights never train: docs/design.md, 'ILC-SAN: intra-layer connections'.)
    """

    mask: Tensor | None  # a buffer

    def __init__(self, kind: str, groups: int, size: int, generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        if kind not in CONNECTIONS or kind == "none":
            raise ValueError(f"unknown intra-layer connections {kind!r}; allowed: "
                             f"{', '.join(k for k in CONNECTIONS if k != 'none')}")
        weights, bias = CONNECTIONS[kind]
        self.kind, self.groups, self.size = kind, groups, size
        n, bound = groups * size, 1.0 / math.sqrt(size)
        self.weight = self.self_weight = self.bias = None
        mask = None
        if weights in ("full", "lateral"):
            w = uniform_((groups, size, size), bound, generators)
            if weights == "lateral":
                mask = 1.0 - torch.eye(size)
                w = w * mask
            self.weight = nn.Parameter(w)
        elif weights == "self":
            self.self_weight = nn.Parameter(normal_((1, n), 1.0, generators))
        self.register_buffer("mask", mask, persistent=False)
        if bias == "uniform":
            self.bias = nn.Parameter(uniform_((1, n), bound, generators))
        elif bias == "normal":
            self.bias = nn.Parameter(normal_((1, n), 1.0, generators))

    @property
    def fan_out(self) -> int:
        """Synapses one fed-back spike drives: J (full), J - 1 (lateral), 1 (self), 0 (bias only)."""
        return {"full": self.size, "lateral": self.size - 1, "self": 1, None: 0}[CONNECTIONS[self.kind][0]]

    def matrix(self) -> Tensor | None:
        """The block-diagonal weights on the previous step's spikes, ``[E, M, J, J]`` (masked;
        a diagonal for ``self``), or ``None`` when only the bias is there."""
        if self.weight is not None:
            return self.weight if self.mask is None else self.weight * self.mask
        if self.self_weight is not None:
            return torch.diag_embed(self.self_weight.reshape(-1, self.groups, self.size))
        return None

    def add_bias(self, syn: Tensor, constant: bool) -> Tensor:
        """The synaptic input of every step (``[E, B, n]`` when ``constant``, else ``[E, T, B, n]``)
        plus beta: the bias part of ``J_t``, the same at every step."""
        if self.bias is None:
            return syn
        return syn + (self.bias if constant else self.bias.unsqueeze(1))

    def current(self, spikes_prev: Tensor) -> Tensor:
        """``J_t`` ``[E, B, n]`` from the previous step's spikes ``[E, B, n]``, term by term: the
        step-by-step reference."""
        out = torch.zeros_like(spikes_prev)
        if self.weight is not None:
            out = out + recurrent_input(spikes_prev, self.matrix())  # type: ignore[arg-type]  # a tensor with weight
        if self.self_weight is not None:
            out = out + self.self_weight * spikes_prev
        if self.bias is not None:
            out = out + self.bias
        return out


#: The options of a spiking actor and their defaults, MDC-SAN's: ``pop``
#: coding with ``pop_size`` Gaussian receptive fields per observation dimension (Eq. 1), 2nd-order
#: dynamic neurons with theta* (Eqs. 7-8), T = 5 timesteps, two hidden layers of 256, an output
#: population of ``out_pop_size`` neurons per action dimension read by its firing rate, spikes at
#: ``threshold`` with the rectangular pseudo-gradient (Eq. 9) of window ``surrogate_width`` (None:
#: the surrogate's own default, :mod:`mdcsan.neurons.surrogates`). Besides these, a spiking actor
#: takes its neuron kind's parameters (:attr:`~mdcsan.neurons.NeuronKind.params`).
#: :class:`LIFSAN` and :class:`ILCSAN` override some (their ``defaults``).
SPIKING_DEFAULTS: dict[str, Any] = {
    "coding": "pop", "neuron": "dn", "timesteps": 5, "pop_size": 10, "out_pop_size": 10,
    "hidden_sizes": (256, 256), "threshold": 0.5, "surrogate": "rect", "surrogate_width": None,
    "det_threshold": 1.0, "sigma_init": math.sqrt(0.15), "mu_range": (-3.0, 3.0),
    "connections": "none", "readout": "rate", "readout_decay": 1.0,
}


class SpikingActor(Actor):
    """Population-coded spiking actor (MDC-SAN with DNs, PopSAN with LIF, ILC-SAN): encoder, input
    coding, hidden spiking layers, an output population of ``act_dim * out_pop_size`` spiking
    neurons, optionally with intra-layer connections (``connections``, :class:`IntraLayer`), whose
    spikes feed the group decoder (``readout``, :data:`~mdcsan.coding.READOUTS`: their firing rates
    over T, or each step's spikes into non-spiking integrator neurons whose voltage is read), then
    ``act_limit * tanh``.

    The network is evaluated layer by layer over all T timesteps: layer l's synaptic input for all
    T steps is one batched matmul of layer l-1's spikes ``[E, T*B, n]``. This computes exactly the
    time-major loop of Algorithm 1 (:meth:`forward_stepwise`), since layer l at step t depends only
    on layer l-1 at step t and on its own state at t-1. With the ``pop`` coding the input is the same
    at every step, so layer 1's synaptic input ``W1 A + b1`` is computed once. The intra-layer term
    makes the output layer depend on its own spikes of step t-1: its bias beta, the same at every
    step, is added to the layer's synaptic input of all T steps, and its weights act inside the
    neuron chain (:func:`~mdcsan.neurons.run_layer_fast` with ``recurrent``).
    """

    name = "spiking"
    default_lr = 1e-4
    defaults = SPIKING_DEFAULTS

    def __init__(self, obs_dim: int, act_dim: int, act_limit: float = 1.0, seeds: Sequence[int] = (0,),
                 coding: str = defaults["coding"], neuron: str = defaults["neuron"],
                 timesteps: int = defaults["timesteps"], pop_size: int = defaults["pop_size"],
                 out_pop_size: int = defaults["out_pop_size"], hidden_sizes: Sequence[int] = defaults["hidden_sizes"],
                 threshold: float = defaults["threshold"], surrogate: str = defaults["surrogate"],
                 surrogate_width: float | None = defaults["surrogate_width"],
                 det_threshold: float = defaults["det_threshold"], sigma_init: float = defaults["sigma_init"],
                 mu_range: Sequence[float] = defaults["mu_range"], connections: str = defaults["connections"],
                 readout: str = defaults["readout"], readout_decay: float = defaults["readout_decay"],
                 **neuron_options: Any) -> None:
        check_coding(coding)
        check_readout(readout)
        if connections not in CONNECTIONS:
            raise ValueError(f"unknown connections {connections!r}; allowed: {', '.join(CONNECTIONS)}")
        kind = neuron_kind(neuron)
        params = kind.resolve(neuron_options)
        spikes = make_surrogate(surrogate, surrogate_width)
        if timesteps < 1:
            raise ValueError(f"timesteps must be at least 1, got {timesteps}")
        super().__init__(obs_dim, act_dim, act_limit, seeds, {
            "coding": coding, "neuron": neuron, "timesteps": timesteps, "pop_size": pop_size,
            "out_pop_size": out_pop_size, "hidden_sizes": list(hidden_sizes), "threshold": threshold,
            "surrogate": surrogate, "surrogate_width": spikes.width,
            **{k: list(v) if isinstance(v, tuple) else v for k, v in params.items()},
            "det_threshold": det_threshold, "sigma_init": sigma_init, "mu_range": list(mu_range),
            "connections": connections, "readout": readout, "readout_decay": readout_decay})
        self.coding, self.timesteps, self.det_threshold = coding, timesteps, det_threshold
        self.readout, self.readout_decay = readout, float(readout_decay)
        self.kind = kind
        gens = seed_generators(self.seeds, "actor")
        if coding == "poi":
            self.encoder = None
            in_size = obs_dim
        else:
            self.encoder = PopEncoder(self.n_seeds, obs_dim, pop_size, tuple(mu_range), sigma_init)
            in_size = obs_dim * pop_size
        sizes = [in_size, *hidden_sizes, act_dim * out_pop_size]
        self.layers = nn.ModuleList(EnsembleLinear(a, b, gens) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        self.decoder = GroupDecoder(act_dim, out_pop_size, gens)
        self.neurons = nn.ModuleList(kind.build(n, gens, threshold, spikes, params) for n in sizes[1:])
        self.layer_names = [f"hidden{i + 1}" for i in range(len(hidden_sizes))] + ["output"]
        # drawn after every other parameter, so an actor without connections keeps its draws
        self.intra = None if connections == "none" else IntraLayer(connections, act_dim, out_pop_size, gens)

    def learnable_thetas(self) -> dict[str, Tensor]:
        return {name: n.theta_param for name, n in zip(self.layer_names, self.neurons, strict=True)
                if isinstance(n, LearnableDN)}

    @property
    def feeds_back(self) -> bool:
        """Whether output spikes are fed back through intra-layer weights (not just a bias)."""
        return self.intra is not None and self.intra.fan_out > 0

    def stimulation(self, obs: Tensor) -> Tensor:
        """Encoder output ``[E, B, K]``: population activity, or firing probabilities for ``poi``."""
        return poisson_probability(obs) if self.encoder is None else self.encoder(obs)

    def input_spikes(self, a: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``I_t`` for every step, ``[E, T, B, K]`` (for ``pop``, ``a`` repeated T times)."""
        if self.coding == "pop":
            return a.unsqueeze(1).expand(a.shape[0], self.timesteps, *a.shape[1:])
        return spike_trains(a, self.coding, self.timesteps, self.det_threshold, generator)

    def features(self, obs: Tensor,
                 generator: torch.Generator | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """The output populations' spikes ``[E, T, B, M * J_out]`` and the firing rates
        ``{layer: [E, B]}`` of :meth:`forward_with_stats`; with intra-layer weights and T > 1 also
        ``output_fed_back``, the output rate over steps 1..T-1, whose spikes the weights feed back."""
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
        recurrent = None
        for i, neuron in enumerate(self.neurons):
            if i + 1 == len(self.neurons) and self.intra is not None:
                # J_t = W O_{t-1} + beta: beta joins the input of every step, W acts in the chain
                syn, recurrent = self.intra.add_bias(syn, constant), self.intra.matrix()
            spikes = run_layer_fast(neuron, syn, t, constant, recurrent)  # type: ignore[arg-type]  # a NeuronLayer
            stats[self.layer_names[i]] = spikes.detach().mean(dim=(1, 3))
            if i + 1 < len(self.layers):
                syn = self.layers[i + 1](spikes.reshape(e, t * b, -1)).view(e, t, b, -1)
                constant = False
        if recurrent is not None and t > 1:
            stats["output_fed_back"] = spikes[:, :-1].detach().mean(dim=(1, 3))
        return spikes, stats

    def operations(self, rates: Mapping[str, float] | None = None) -> dict[str, float]:
        """:meth:`Actor.operations` from ``rates``, each layer's firing rate (spikes per neuron and
        timestep) whose spikes feed a dense layer: ``"input"`` (spiking codings, not ``pop``) and
        every hidden layer (``"hidden1"``, ``"hidden2"``); with a voltage readout also ``"output"``,
        with intra-layer weights (and T > 1) ``"output_fed_back"``; other entries are ignored. A
        layer of n neurons at rate r emits ``r * n * T`` spikes per action. The neurons' updates
        are the neuron kind's :meth:`~mdcsan.neurons.NeuronKind.update_ops` for each spiking neuron
        and step.

        Raises:
            UserError: a rate is missing or outside [0, 1].
        """
        t = self.timesteps
        sizes = layer_sizes(self.layers)
        presynaptic = ["input", *self.layer_names[:-1]]
        analog = {"input"} if self.coding == "pop" else set()
        rates = dict(rates or {})
        needed = [name for name in presynaptic if name not in analog]
        voltage = self.readout != "rate"
        fed_back = self.feeds_back and t > 1
        needed += ["output"] * voltage + ["output_fed_back"] * fed_back
        missing = [name for name in needed if name not in rates]
        if missing:
            raise UserError(f"{self.name} with the {self.coding!r} coding"
                            f"{' and a voltage readout' if voltage else ''}"
                            f"{' and intra-layer weights' if fed_back else ''} needs the firing rates of "
                            f"{', '.join(missing)}; give a rate for each of {', '.join(needed)}")
        for name in needed:
            rate = float(rates[name])
            if not 0.0 <= rate <= 1.0:
                raise UserError(f"firing rate of {name} must lie in [0, 1] (spikes per neuron and "
                                f"timestep), got {rate}")
        spikes = [None if name in analog else float(rates[name]) * n_in * t
                  for name, (n_in, _) in zip(presynaptic, sizes, strict=True)]
        synaptic = count_ops(sizes, spikes, t)
        n_out = self.act_dim * self.decoder.group_size
        intra_ac = decoder_ac = 0.0
        if fed_back:  # spikes of steps 1..T-1 to fan_out neurons of their population each
            intra_ac = (float(rates["output_fed_back"]) * n_out * (t - 1)
                        * self.intra.fan_out)  # type: ignore[union-attr]  # fed_back: intra is set
        if voltage:  # one accumulate into its integrator neuron per output spike
            decoder_ac, decoder = float(rates["output"]) * n_out * t, 0
        else:
            decoder = n_out
        updates = sum(n for _, n in sizes) * t  # every spiking neuron at every step
        ops = self.kind.update_ops(self.neurons[0])
        return {"timesteps": t, "encoder_mac": float(self.obs_dim if self.encoder is None
                                                     else self.obs_dim * self.encoder.pop_size),
                "synaptic_ac": synaptic["ac"], "synaptic_mac": synaptic["mac"],
                "synaptic_mac_naive": synaptic["mac_naive"], "intra_ac": intra_ac, "decoder_ac": decoder_ac,
                "decoder_mac": float(decoder), "neuron_mac": float(ops.mac * updates),
                "neuron_ac": float(ops.ac * updates)}

    def decode(self, features: Tensor, head: nn.Module | None = None) -> Tensor:
        """The pre-tanh action ``[E, B, M]`` from the output spikes ``[E, T, B, M * J_out]``
        through the group decoder (``head`` in place of the actor's own, when given): ``rate``,
        the decoder of the firing rates; otherwise the decoder of each step's spikes,
        ``I_t = D_m . O_t,m + d_m``, integrated by non-spiking neurons whose voltage statistic is
        read (docs/design.md, 'ILC-SAN: non-spiking readout'). With ``readout_decay`` 1 and
        ``last`` this is exactly T times ``rate``'s value, computed from spike counts."""
        decoder = self.decoder if head is None else head
        if self.readout == "rate":
            return decoder(features.mean(dim=1))  # firing rate over T: [E, B, M * J_out]
        e, t, b, n = features.shape
        currents = decoder(features.reshape(e, t * b, n)).view(e, t, b, -1)
        return voltage_readout(integrator_voltages(currents, self.readout_decay), self.readout)

    def decoder_head(self, generators: Sequence[torch.Generator]) -> nn.Module:
        return GroupDecoder(self.act_dim, self.decoder.group_size, generators)

    def trace(self, obs: Tensor, generator: torch.Generator | None = None) -> list[list[Any]]:
        """Algorithm 1 literally (for ILC-SAN, docs/design.md, 'ILC-SAN: order of operations in a
        timestep'): for each timestep, for each layer, ``W O + b`` (the output layer plus ``J_t``
        of its own spikes of step t-1) then the neuron step. Returns ``states[l][t]``, the state
        of layer l's neurons after step t (:class:`~mdcsan.neurons.LIFState` or ``DNState``: its
        ``spikes`` and ``v`` are ``[E, B, n]``), for analyses that need more than the spikes."""
        self.check_obs(obs)
        inputs = self.input_spikes(self.stimulation(obs), generator)
        states: list[list[Any]] = [[] for _ in self.layers]
        for t in range(self.timesteps):
            o = inputs[:, t]
            for i, (layer, neuron) in enumerate(zip(self.layers, self.neurons, strict=True)):
                x = layer(o)
                if i + 1 == len(self.layers) and self.intra is not None:
                    x = x + self.intra.current(states[i][-1].spikes if t else torch.zeros_like(x))
                previous = states[i][-1] if t else neuron.initial_state(x)  # type: ignore[operator]  # nn.Module attribute
                o, state = neuron.step(x, previous)  # type: ignore[operator]  # nn.Module attribute
                states[i].append(state)
        return states

    def forward_stepwise(self, obs: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """The actions of :meth:`trace`'s output spikes: their firing rates into the group
        decoder, or each step's spikes into the integrator neurons, ``u = decay u + D . O + d``.
        The plain reference that :meth:`forward` is tested equal to."""
        spikes = [state.spikes for state in self.trace(obs, generator)[-1]]
        if self.readout == "rate":
            z = self.decoder(torch.stack(spikes).sum(0) / self.timesteps)
        else:
            voltages = [self.decoder(spikes[0])]
            for o in spikes[1:]:
                voltages.append(self.readout_decay * voltages[-1] + self.decoder(o))
            z = voltage_readout(torch.stack(voltages, dim=1), self.readout)
        return self.act_limit * torch.tanh(z)


class MDCSAN(SpikingActor):
    """MDC-SAN: ``pop`` coding, 2nd-order dynamic neurons with theta*, group decoder."""

    name = "mdc-san"


class LIFSAN(SpikingActor):
    """The spiking actor with LIF neurons (PopSAN's neuron), ``pop`` coding by default."""

    name = "lif-san"
    defaults = {**SPIKING_DEFAULTS, "neuron": "lif"}

    def __init__(self, obs_dim: int, act_dim: int, act_limit: float = 1.0, seeds: Sequence[int] = (0,),
                 neuron: str = defaults["neuron"], **options: Any) -> None:
        super().__init__(obs_dim, act_dim, act_limit, seeds, neuron=neuron, **options)


class ILCSAN(SpikingActor):
    """ILC-SAN (Chen et al., IEEE TNNLS 2024; docs/design.md, 'ILC-SAN'): the spiking actor with its
    defaults, ``pop-det`` coding with threshold 0.999, LIF neurons, intra-layer connections in the
    output populations (``connections="intra"``, :class:`IntraLayer`) and the last voltage of
    non-spiking integrator neurons as the pre-tanh action (``readout="last"``). Every other option
    is the spiking actor's; ``connections`` takes the paper's ablations (:data:`CONNECTIONS`),
    ``readout`` the others of :data:`~mdcsan.coding.READOUTS`, ``readout_decay`` the integrators'
    leak (the original's ``v_decay``, 1 by default), ``neuron`` also ``dn``.

    The encoder's spikes pass gradients straight through, ``dI_t/dA = 1`` at every step. The
    original, whose pseudo-neurons' reset is not detached, gives ``1 + 0.001 (1 + ... + 0.001^(t-2))``
    at step t, within 0.1% of it; the SpikingJelly port detaches the reset, which with the same
    straight-through spike would give ``t`` (docs/design.md, 'ILC-SAN: encoder').

    With ``pop-det`` coding no layer multiplies a float by a weight at inference: every layer,
    the intra-layer term and the readout are driven by spikes; the encoder's Gaussians are the only
    multiply-accumulates (``mdcsan energy``)."""

    name = "ilc-san"
    defaults = {**SPIKING_DEFAULTS, "coding": "pop-det", "neuron": "lif", "det_threshold": 0.999,
                "connections": "intra", "readout": "last"}

    def __init__(self, obs_dim: int, act_dim: int, act_limit: float = 1.0, seeds: Sequence[int] = (0,),
                 coding: str = defaults["coding"], neuron: str = defaults["neuron"],
                 det_threshold: float = defaults["det_threshold"], connections: str = defaults["connections"],
                 readout: str = defaults["readout"], **options: Any) -> None:
        super().__init__(obs_dim, act_dim, act_limit, seeds, coding=coding, neuron=neuron,
                         det_threshold=det_threshold, connections=connections, readout=readout, **options)


ACTORS: dict[str, type[Actor]] = {"dan": DAN, "pop-dan": PopDAN, "mdc-san": MDCSAN, "lif-san": LIFSAN,
                                  "ilc-san": ILCSAN}


def actor_options(name: str) -> set[str]:
    """The option names ``make_actor(name, ...)`` accepts (those of its :attr:`Actor.defaults`;
    for a spiking actor, those of :data:`SPIKING_DEFAULTS` and the parameters of every registered
    neuron kind, each taken with the kind that declares it)."""
    names = set(ACTORS[name].defaults)
    if issubclass(ACTORS[name], SpikingActor):
        names.update(p for kind in NEURONS.values() for p in kind.params)
    return names


def default_options(name: str, neuron: str | None = None, surrogate: str | None = None) -> dict[str, Any]:
    """The options an actor ``name`` is built with when ``make_actor`` is given none (a new dict),
    e.g. ``{"hidden_sizes": (256, 256)}`` for ``dan``. For a spiking actor, with its neuron kind
    (or ``neuron``) and surrogate (or ``surrogate``): its :attr:`Actor.defaults` with the kind's
    parameters at their defaults and the surrogate's width, e.g. ``{"coding": "pop", "neuron":
    "dn", ..., "surrogate_width": 0.5, "current_decay": 0.5, "theta": (-0.172, ...)}`` for
    ``mdc-san``.

    Raises:
        ValueError: an unknown neuron kind or surrogate.
    """
    options = dict(ACTORS[name].defaults)
    if not issubclass(ACTORS[name], SpikingActor):
        return options
    options["neuron"] = neuron or options["neuron"]
    options["surrogate"] = surrogate or options["surrogate"]
    options["surrogate_width"] = make_surrogate(options["surrogate"], options["surrogate_width"]).width
    return {**options, **neuron_kind(options["neuron"]).defaults()}


def make_actor(name: str, obs_dim: int, act_dim: int, act_limit: float = 1.0, seeds: Sequence[int] = (0,),
               **options: Any) -> Actor:
    """Build an actor by name with one member per seed.

    Member k of an E-seed actor has exactly the initial parameters of a one-seed actor built with
    ``seeds=(seeds[k],)``. ``options`` are the actor's constructor arguments (for spiking actors:
    ``coding``, ``neuron`` (a registered kind, or ``MODULE:ATTR``:
    :func:`~mdcsan.neurons.neuron_kind`), ``timesteps``, ``pop_size``, ``out_pop_size``,
    ``hidden_sizes``, ``threshold``, ``surrogate``, ``surrogate_width``, ``det_threshold``,
    ``connections``, ``readout``, ``readout_decay``, and the neuron kind's parameters, e.g.
    ``current_decay`` and ``voltage_decay`` for ``lif``, ``theta`` for ``dn``).
    """
    if name not in ACTORS:
        raise ValueError(f"unknown actor {name!r}; allowed: {', '.join(ACTORS)}")
    if len(seeds) == 0:
        raise ValueError("seeds must name at least one seed")
    cls = ACTORS[name]
    if issubclass(cls, SpikingActor):  # a MODULE:ATTR kind's parameters are known once it is imported
        neuron_kind(options.get("neuron", cls.defaults["neuron"]))
    allowed = actor_options(name)
    unknown = set(options) - allowed
    if unknown:
        raise ValueError(f"unknown options {sorted(unknown)} for actor {name!r}; allowed: {', '.join(sorted(allowed))}")
    return cls(obs_dim, act_dim, act_limit, tuple(seeds), **options)


def initial_actor(actor: Actor) -> Actor:
    """A new actor of ``actor``'s configuration and seeds: exactly the parameters its training
    started from (each is fixed or drawn from its seed's own generator,
    :func:`~mdcsan.ensemble.seed_generators`, so a policy's one-seed actor gets its seed's start)."""
    return make_actor(actor.name, actor.obs_dim, actor.act_dim, actor.act_limit, actor.seeds, **actor.options)


def select_member(actor: Actor, k: int) -> Actor:
    """A one-seed actor holding member k's current parameters (every parameter's axis 0 is the
    seed axis)."""
    one = make_actor(actor.name, actor.obs_dim, actor.act_dim, actor.act_limit, (actor.seeds[k],), **actor.options)
    one.load_state_dict({n: p[k:k + 1].clone() for n, p in actor.state_dict().items()})
    return one


def stack_members(actors: Sequence[Actor]) -> Actor:
    """One actor whose member k holds ``actors[k]``'s parameters: the inverse of
    :func:`select_member`, for actors of one configuration (every parameter's axis 0 is the seed
    axis), so that seeds trained together are evaluated together again."""
    first = actors[0]
    if any(a.config != first.config for a in actors):
        raise ValueError("stack_members needs actors of one configuration (name, sizes and options)")
    seeds = [s for a in actors for s in a.seeds]
    stacked = make_actor(first.name, first.obs_dim, first.act_dim, first.act_limit, seeds, **first.options)
    states = [a.state_dict() for a in actors]
    stacked.load_state_dict({n: torch.cat([s[n] for s in states]) for n in states[0]})
    return stacked
