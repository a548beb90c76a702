"""What a kind of neuron declares (:class:`NeuronKind`), the module one layer of it is
(:class:`NeuronLayer`), and the registry of kinds by name.

A kind declares, in one file: its parameters with defaults and help (:class:`Param`), its state
(a ``NamedTuple`` with at least ``v`` and ``spikes``, zero at the start of every pass), its step
function (:meth:`NeuronLayer.step`: synaptic input and state to spikes and new state), optionally
a fused chain (T steps with a hand-derived backward pass, else autograd over the step function
trains it), the operations of one neuron's update for the energy estimate (:class:`Ops`), and
whether and how NIR expresses it (:class:`NIRMapping`). Every setting, flag, check, help text and
record follows from that declaration (docs/contributing.md, 'A new neuron').
"""

from __future__ import annotations

import abc
import importlib
import inspect
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import torch
from torch import Tensor, nn

from .surrogates import RECT, Surrogate

if TYPE_CHECKING:  # nir is an optional dependency: pip install "mdcsan[nir]"
    import nir

#: Options of the spiking actors that a neuron kind's parameters may not be named (the actor
#: passes them itself, or they mean something else there).
RESERVED = ("size", "generators", "threshold", "surrogate", "surrogate_width", "coding", "neuron", "timesteps",
            "pop_size", "out_pop_size", "hidden_sizes", "det_threshold", "sigma_init", "mu_range", "connections",
            "readout", "readout_decay")


@dataclass(frozen=True)
class Param:
    """One parameter of a neuron kind: its ``default`` (a float, an int, or a tuple of floats of
    fixed length; values given are converted to its type), a one-line ``help``, and optionally a
    ``check`` that returns what is wrong with a value (``None`` when nothing is)."""

    default: float | int | tuple[float, ...]
    help: str
    check: Callable[[Any], str | None] | None = None

    def convert(self, name: str, value: Any) -> Any:
        """``value`` as this parameter's type (a tuple's items as floats; ``"a,b,c"`` from a
        command line as a tuple), checked.

        Raises:
            ValueError: a value of another type or length, or one its ``check`` refuses.
        """
        default = self.default
        try:
            if isinstance(value, bool):
                raise TypeError
            if isinstance(default, tuple):
                items = value.split(",") if isinstance(value, str) else list(value)
                out: Any = tuple(float(v) for v in items)
                if len(out) != len(default):
                    raise TypeError
            elif isinstance(default, int):
                if isinstance(value, float) and not value.is_integer():
                    raise TypeError
                out = int(value)
            else:
                out = float(value)
        except (TypeError, ValueError):
            kind = (f"{len(default)} numbers" if isinstance(default, tuple)
                    else "a whole number" if isinstance(default, int) else "a number")
            raise ValueError(f"{name} must be {kind}, got {value!r}") from None
        problem = self.check(out) if self.check is not None else None
        if problem:
            raise ValueError(f"{name} {problem}, got {value!r}")
        return out


def between(low: float, high: float) -> Callable[[float], str | None]:
    """A :class:`Param` check: the value must lie in ``[low, high]``."""
    return lambda value: None if low <= value <= high else f"must lie in [{low:g}, {high:g}]"


#: d_c, the decay of a synaptic current state per step: a parameter of the current-based kinds.
CURRENT_DECAY = Param(0.5, "d_c, the synaptic current's decay per step", between(0.0, 1.0))


@dataclass(frozen=True)
class Ops:
    """Arithmetic of one neuron's state update per timestep, as few operations as the update can be
    written in: ``mac`` multiply-accumulates (a lone multiplication counts as one), ``ac``
    additions. Resets and jumps selected by a spike, and the threshold comparison, are not counted."""

    mac: float
    ac: float


@dataclass(frozen=True)
class NIRMapping:
    """How NIR expresses a kind (:mod:`mdcsan.nir_export`).

    ``node(layer, size, dt)``: the NIR node of ``size`` neurons whose forward-Euler step at ``dt``
    seconds is the layer's update, and the gain by which the weights and biases of every edge into
    it are multiplied (1 where NIR's node takes the input as it is). ``problem(layer)``: why this
    layer's parameters cannot be exported (``None`` when they can). ``metadata(layer)``: the
    discrete update and its constants, for the graph's metadata (simulators that discretise
    otherwise)."""

    node: Callable[[Any, int, float], tuple[nir.NIRNode, float]]
    metadata: Callable[[Any], dict[str, Any]]
    problem: Callable[[Any], str | None] = lambda layer: None


class NeuronLayer(nn.Module, abc.ABC):
    """One layer of neurons of one kind (``kind``, its :class:`NeuronKind`'s name).

    Holds parameters only, never state between calls: ``State`` is the kind's state (a
    ``NamedTuple`` whose fields include ``v``, the membrane potential, and ``spikes``), every field
    ``[..., N]`` like the synaptic input, zero at the first step. Spikes fire at ``threshold``
    with the gradient of ``surrogate`` (:meth:`fire`)."""

    kind: ClassVar[str] = ""
    State: ClassVar[type[Any]]

    def __init__(self, threshold: float = 0.5, surrogate: Surrogate = RECT) -> None:
        super().__init__()
        self.threshold, self.surrogate = float(threshold), surrogate

    def initial_state(self, like: Tensor) -> Any:
        """The state before the first step: every field zeros shaped like ``like``."""
        z = torch.zeros_like(like)
        return self.State(*(z for _ in self.State._fields))

    def fire(self, v: Tensor, gradient: bool = True) -> Tensor:
        """``O = 1[v > threshold]`` with the surrogate's gradient (none with ``gradient=False``)."""
        return self.surrogate.spike(v, self.threshold, gradient)

    @abc.abstractmethod
    def step(self, x: Tensor, state: Any, gradient: bool = True) -> tuple[Tensor, Any]:
        """One timestep: synaptic input ``x [..., N]`` and the state after the previous step to
        this step's spikes ``[..., N]`` and state. ``gradient=False``: spikes without their
        surrogate term (:meth:`fire`), for a fused chain's forward pass."""


#: A fused chain: ``(layer, syn, timesteps, constant, recurrent) -> spikes [E, T, B, n]``, the same
#: spikes and gradients as :func:`~mdcsan.neurons.chain.run_layer` (tested), faster.
FusedChain = Callable[[Any, Tensor, int, bool, "Tensor | None"], Tensor]


@dataclass(frozen=True)
class NeuronKind:
    """A kind of neuron, a value of the spiking actors' ``neuron`` option (module docstring).

    ``layer``: the :class:`NeuronLayer` class (its ``kind`` is the kind's name, its ``State`` the
    state, its ``step`` the step function); its constructor takes ``threshold``, ``surrogate``,
    each of ``params`` by keyword, and, where it declares them, the layer's ``size`` and the seeds'
    ``generators`` (for trainable parameters with a seed axis). ``help``: one line. ``params``: the
    kind's own parameters. ``fused``: its fused chain, if any. ``ops``: one neuron's update, or a
    function of a layer to it where the layer's parameters change the count (:meth:`update_ops`).
    ``nir``: its NIR mapping, or ``None`` with ``nir_reason``, why NIR cannot express it."""

    layer: type[NeuronLayer]
    help: str
    params: Mapping[str, Param]
    ops: Ops | Callable[[Any], Ops]
    fused: FusedChain | None = None
    nir: NIRMapping | None = None
    nir_reason: str = "its kind declares no NIR mapping"
    #: Constructor parameters the actor passes besides ``params``: ``size``, ``generators``.
    extras: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        taken = inspect.signature(self.layer).parameters
        object.__setattr__(self, "extras", tuple(n for n in ("size", "generators") if n in taken))

    @property
    def name(self) -> str:
        return self.layer.kind

    @property
    def state(self) -> type[NamedTuple]:
        return self.layer.State

    @property
    def per_seed(self) -> bool:
        """Whether the layer holds trainable parameters with a seed axis (it takes the seeds'
        generators)."""
        return "generators" in self.extras

    def update_ops(self, layer: nn.Module) -> Ops:
        """The operations of one neuron's update in ``layer``, a layer of this kind."""
        return self.ops if isinstance(self.ops, Ops) else self.ops(layer)

    def defaults(self) -> dict[str, Any]:
        """Each parameter's default, by name."""
        return {name: p.default for name, p in self.params.items()}

    def resolve(self, given: Mapping[str, Any]) -> dict[str, Any]:
        """Every parameter's value: ``given`` (converted and checked, :meth:`Param.convert`) over
        the defaults.

        Raises:
            ValueError: a name the kind does not declare, or a bad value.
        """
        unknown = sorted(set(given) - set(self.params))
        if unknown:
            has = f"its parameters: {', '.join(self.params)}" if self.params else "it has no parameters"
            raise ValueError(f"neuron {self.name} takes no {', '.join(unknown)}; {has}")
        return {**self.defaults(), **{k: self.params[k].convert(k, v) for k, v in given.items()}}

    def build(self, size: int, generators: Sequence[torch.Generator], threshold: float, surrogate: Surrogate,
              params: Mapping[str, Any]) -> NeuronLayer:
        """One layer of ``size`` neurons, with the parameters ``params`` (:meth:`resolve`)."""
        extras = {"size": size, "generators": list(generators)}
        return self.layer(threshold=threshold, surrogate=surrogate, **params,
                          **{k: extras[k] for k in self.extras})


#: The registered kinds by name, in the order of registration.
NEURONS: dict[str, NeuronKind] = {}


def register_neuron(kind: NeuronKind) -> NeuronKind:
    """Make ``kind`` a value of the spiking actors' ``neuron`` option, in this process, under
    ``kind.name``; returns it. Registering the same kind again does nothing.

    Raises:
        ValueError: the name is taken by another kind or is not a plain name, a parameter is
            named like an option of the spiking actors, or the state lacks ``v`` or ``spikes``.
    """
    name = kind.name
    if not name or ":" in name or name != name.strip():
        raise ValueError(f"a neuron kind's name (its layer's kind) must be a plain name, got {name!r}")
    if NEURONS.get(name, kind) is not kind:
        raise ValueError(f"another neuron kind is registered as {name!r}; give yours another name")
    clash = sorted(set(kind.params) & set(RESERVED))
    if clash:
        raise ValueError(f"neuron {name}'s parameters {clash} are named like options of the spiking actors; rename "
                         "them")
    missing = {"v", "spikes"} - set(getattr(kind.state, "_fields", ()))
    if missing:
        raise ValueError(f"neuron {name}'s State must be a NamedTuple with the fields v and spikes; it lacks "
                         f"{', '.join(sorted(missing))}")
    NEURONS[name] = kind
    return kind


def neuron_kind(name: str) -> NeuronKind:
    """The kind named ``name``: a registered one (:func:`register_neuron`), or ``"MODULE:ATTR"``,
    the :class:`NeuronKind` ``ATTR`` of the importable module ``MODULE``, imported and registered
    under its own name. The second spelling reaches a user's kind from any process (a grid's,
    a worker's): it is what config.json and policy files record.

    Raises:
        ValueError: an unknown name, a module that cannot be imported, or an attribute that is no
            :class:`NeuronKind`.
    """
    if name in NEURONS:
        return NEURONS[name]
    module, sep, attr = name.partition(":")
    if not sep:
        raise ValueError(f"unknown neuron {name!r}; allowed: {', '.join(NEURONS)}, or MODULE:ATTR for a "
                         "NeuronKind of yours")
    try:
        found = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"neuron {name!r}: cannot import {attr} from {module} ({err}); put {module} on the "
                         "Python path") from None
    if not isinstance(found, NeuronKind):
        raise ValueError(f"neuron {name!r}: {module}.{attr} is a {type(found).__name__}, not a "
                         "mdcsan.neurons.NeuronKind")
    return register_neuron(found)
