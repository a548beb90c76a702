"""The configuration of a training run: one home for its settings, their checks and their flags.

:class:`TrainConfig` holds every setting of ``mdcsan train``; each field's metadata carries the
help text of its flag, so that :func:`add_flags` gives ``mdcsan train``, ``mdcsan prelearn`` and
``mdcsan bench`` the same flags with the same help, written once. :func:`read_config` reads a run
folder's ``config.json`` (one set of error messages for every command), :func:`changed_settings`
is the difference of two configurations that a resume refuses, and :func:`resolve_config` merges
defaults, a stored run and the flags given. Messages name a setting through :func:`spell`: as its
flag (``--eval-every``) from the command line, as its keyword (``eval_every``) from Python
(:func:`keyword_spelling`, which :func:`~mdcsan.train.train_run` enters).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import typing
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch

from .actors import ACTORS, CONNECTIONS, POP_OUTPUTS, RECORDED_BEFORE, SpikingActor, default_options
from .algorithms import ALGORITHMS, LOG_STDS, PRECISIONS
from .coding import CODINGS, READOUTS
from .errors import UserError
from .machine import MIN_BF16_SPEEDUP, Bf16Speed, bf16_speed, cpu_cores
from .neurons import NEURONS, SURROGATES, neuron_kind
from .replay import OBS_NORMS

#: Settings a resumed run may change; every other one must match the stored run.
RESUMABLE_CHANGES = ("total_steps", "device", "tensorboard", "progress", "checkpoint_every", "fused")
#: Runs at least this long take the fast settings unless told otherwise: fused (compiled) updates,
#: whose one-off compilation (up to a few minutes on 2 cores, seconds with a warm cache) then pays
#: for itself, bf16-mixed where the CPU's bf16 products are fast, and seed blocks in worker processes
#: (:func:`machine_settings`). Shorter runs (tests, quick looks) stay plain, fp32 and in one process.
LONG_RUN_STEPS = 100_000
#: Settings passed to the actor as they are (``make_actor``'s options) when given; None is the actor's default.
#: (``neuron_options`` gives the neuron kind's parameters, each an option of its own.)
ACTOR_OPTION_FIELDS = ("coding", "neuron", "timesteps", "surrogate", "surrogate_width", "det_threshold", "connections",
                       "readout", "pop_output")
#: Settings whose default (None) leaves the choice to the machine; a run records what was chosen,
#: and a wish left to the machine matches any recorded choice.
MACHINE_SETTINGS = ("precision", "workers")
#: Settings whose default follows another one (the neuron kind's parameters its kind, the
#: surrogate's width its surrogate): left unset on both sides of a resume they follow it, so that
#: changing the kind or the surrogate is told once, as itself.
FOLLOWING_SETTINGS = ("neuron_options", "surrogate_width")
#: Settings first recorded with a default other than today's: a record without them ran with these.
#: ``obs_norm`` was ``clip`` before it was a flag; every run trained in one process before ``workers``.
RECORD_DEFAULTS: dict[str, Any] = {"obs_norm": "clip", "workers": 1}
#: ``--protocol`` presets: the conventions of another codebase's training loop, applied beneath the
#: flags given. ``popsan``: PopSAN's TD3 (and ILC-SAN's): updates from step 1000 in blocks of 50 after
#: 50 steps, observation statistics of the pre-step observations merged every 50 steps, clipped
#: normalisation, and for spiking actors its pop-det threshold 0.999.
PROTOCOLS: dict[str, dict[str, Any]] = {
    # PopSAN trained in float32; without the preset a long CPU run may take bf16-mixed
    "popsan": {"update_start": 1000, "update_every": 50, "norm_every": 50, "obs_norm": "clip", "precision": "fp32"},
}
#: What a preset sets for spiking actors only.
SPIKING_PROTOCOLS: dict[str, dict[str, Any]] = {"popsan": {"det_threshold": 0.999}}
#: Settings that some algorithms take and others not (:attr:`~mdcsan.algorithms.Algorithm.settings`);
#: an algorithm that does not take one refuses a value other than its default.
ALGORITHM_SETTINGS = tuple(dict.fromkeys(k for a in ALGORITHMS.values() for k in a.settings))
#: Settings that only spiking actors take.
SPIKING_SETTINGS = ("coding", "neuron", "neuron_options", "timesteps", "surrogate", "surrogate_width", "dn_theta",
                    "det_threshold", "connections", "readout")
#: Words of ``--env-kwargs`` that are a Python literal misspelt, and the literal: refused rather
#: than passed on as text (the text ``false`` is true).
MISSPELT_LITERALS = {"true": "True", "false": "False", "none": "None", "null": "None"}


def flag(help: str, **argparse_options: Any) -> dict[str, Any]:
    """A field's metadata: the help text of its flag (``(default X)`` is added for a field whose
    default is not None) and further :meth:`argparse.ArgumentParser.add_argument` options."""
    return {"help": help, "argparse": argparse_options}


def parse_value(text: str) -> Any:
    """A value as a command line gives it (``NAME=VALUE``'s VALUE): an int, a float, a list of
    them for ``a,b,c``, else the text."""
    def one(item: str) -> Any:
        for kind in (int, float):
            try:
                return kind(item)
            except ValueError:
                pass
        return item

    return [one(item) for item in text.split(",")] if "," in text else one(text)


class NameValues(argparse.Action):
    """An argparse action collecting ``NAME=VALUE`` items (:func:`parse_value`) into a dict, the
    flag repeated or not."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        items = dict(getattr(namespace, self.dest, None) or {})
        for item in values:
            name, sep, value = item.partition("=")
            if not sep or not name:
                parser.error(f"{option_string} takes NAME=VALUE items, got {item!r}")
            items[name] = parse_value(value)
        setattr(namespace, self.dest, items)


def neuron_options_help() -> str:
    """The help of ``--neuron-options``, from the parameters the registered neuron kinds declare
    (a parameter that several kinds declare alike listed once, with their names)."""
    def shown(default: Any) -> str:
        return ",".join(map(str, default)) if isinstance(default, tuple) else str(default)

    taken: dict[tuple[str, str, str], list[str]] = {}
    for kind in NEURONS.values():
        for name, p in kind.params.items():
            taken.setdefault((name, p.help, shown(p.default)), []).append(kind.name)
    entries = "; ".join(f"{name} ({', '.join(kinds)}): {text}, default {default}"
                        for (name, text, default), kinds in taken.items())
    return f"parameters of a spiking actor's neuron kind, NAME=VALUE (a tuple as a,b,c), each at its default: {entries}"


@dataclass
class TrainConfig:
    """Every setting of a training run; the fields are the flags of ``mdcsan train``. ``protocol``
    names the preset the settings came from: `with_protocol` fills its values in."""

    env: str = field(default="Hopper-v5", metadata=flag(
        "Gymnasium task id; mdcsan adds AntNoContactForces-v5, Ant-v5 observing no contact forces, as the paper's Ant",
        metavar="ID"))
    env_kwargs: dict[str, Any] = field(default_factory=dict, metadata=flag(
        "keyword arguments of gymnasium.make for the task, KEY=VALUE each; VALUE is read as a Python literal "
        "(0.5, True, None, (0.8, 2.0), 'text'), else as plain text (xml_file=walker2d.xml: Walker2d-v5 with the "
        "paper's foot friction)", nargs="*", metavar="KEY=VALUE", type=str))
    actor: str = field(default="mdc-san", metadata=flag(f"actor network: {', '.join(ACTORS)}", choices=list(ACTORS)))
    seeds: list[int] = field(default_factory=lambda: [0],
                             metadata=flag("seeds, trained together (default 0)", nargs="+", metavar="S"))
    total_steps: int = field(default=1_000_000, metadata=flag("environment steps per seed", metavar="N"))
    eval_every: int = field(default=10_000, metadata=flag("steps between evaluations", metavar="N"))
    eval_episodes: int = field(default=10, metadata=flag("episodes per evaluation", metavar="N"))
    eval_seed: int = field(default=0, metadata=flag("reset seed of evaluation episode 0; episode k gets +k",
                                                    metavar="S"))
    start_steps: int = field(default=10_000, metadata=flag("uniform random steps before the policy acts", metavar="N"))
    update_start: int | None = field(default=None, metadata=flag(
        "gradient updates are made after this step (default: --start-steps; PopSAN: 1000, inside the random phase)",
        metavar="N"))
    update_every: int = field(default=1, metadata=flag(
        "every N steps, N gradient updates (1: one update per step; PopSAN: 50)", metavar="N"))
    obs_norm: str = field(default="running", metadata=flag(
        "observations the actor and critics see: running (running mean and std), clip (the same clipped to "
        "[-3, 3]: PopSAN's convention), none (raw, as Stable-Baselines3)", choices=list(OBS_NORMS)))
    norm_every: int | None = field(default=None, metadata=flag(
        "observation statistics from each step's pre-step observation, merged every K steps (PopSAN: 50; "
        "default: every observation as it arrives, episodes' final ones included)", metavar="K"))
    protocol: str | None = field(default=None, metadata=flag(
        "set another codebase's conventions at once, beneath the flags given: popsan = --update-start 1000 "
        "--update-every 50 --norm-every 50 --obs-norm clip --precision fp32, and --det-threshold 0.999 for spiking "
        "actors",
        choices=list(PROTOCOLS)))
    coding: str | None = field(default=None, metadata=flag(
        f"input coding of a spiking actor: {', '.join(CODINGS)} (default: the actor's)", choices=list(CODINGS)))
    neuron: str | None = field(default=None, metadata=flag(
        f"neuron kind of a spiking actor: {', '.join(NEURONS)}, or MODULE:ATTR, a NeuronKind of your own (default: "
        "the actor's)", metavar="KIND"))
    neuron_options: dict[str, Any] = field(default_factory=dict, metadata=flag(
        neuron_options_help(), nargs="+", metavar="NAME=VALUE", action=NameValues))
    surrogate: str | None = field(default=None, metadata=flag(
        "surrogate gradient of a spiking actor's spikes: " + ", ".join(
            f"{n} ({s.width_help} {s.default_width:g})" for n, s in SURROGATES.items())
        + " (default: rect, the paper's Eq. 9)", choices=list(SURROGATES)))
    surrogate_width: float | None = field(default=None, metadata=flag(
        "the surrogate's width: rect's window, sigmoid's and atan's slope alpha (default: the surrogate's)",
        metavar="W"))
    timesteps: int | None = field(default=None, metadata=flag("spike timesteps T of a spiking actor (default 5)",
                                                              metavar="T"))
    dn_theta: str | None = field(default=None, metadata=flag(
        "theta.json from `mdcsan prelearn`: DN parameters to use instead of theta* (neurons with a theta: dn)",
        metavar="FILE"))
    det_threshold: float | None = field(default=None, metadata=flag(
        "threshold of the pop-det coding's pseudo-neurons (default 1.0, ilc-san 0.999; PopSAN: 0.999)", metavar="X"))
    connections: str | None = field(default=None, metadata=flag(
        "intra-layer connections of a spiking actor's output populations (ILC-SAN's and its ablations): intra "
        "(J x J weights per population and a bias), none, no-bias, no-self and lateral (the diagonal masked), "
        "no-lateral and self (one weight per neuron), bias (default: none, ilc-san intra)", choices=list(CONNECTIONS)))
    readout: str | None = field(default=None, metadata=flag(
        "how a spiking actor reads its output populations: rate (firing rates, group decoder), or the voltage of "
        "non-spiking integrator neurons: last, mean, signed-max (largest magnitude, sign kept) (default: rate, "
        "ilc-san last)", choices=list(READOUTS)))
    pop_output: str | None = field(default=None, metadata=flag(
        "pop-dan's M x J output units, which its group decoder reads: linear, relu (non-negative like firing "
        "rates), sigmoid (in (0, 1) like a rate) (default: relu)", choices=list(POP_OUTPUTS)))
    batch_size: int = field(default=100, metadata=flag("minibatch per seed", metavar="N"))
    buffer_size: int = field(default=1_000_000, metadata=flag("replay capacity per seed", metavar="N"))
    algo: str = field(default="td3", metadata=flag(
        "off-policy algorithm: td3 (the paper's), ddpg (one critic, no target smoothing, the actor updated at every "
        "step, as Stable-Baselines3's), sac (squashed Gaussian policy, twin critics, learned entropy coefficient)",
        choices=list(ALGORITHMS)))
    log_std: str = field(default="spiking", metadata=flag(
        "sac: where the policy's log standard deviation comes from: spiking (a second group decoder on the actor's "
        "own output populations; pop-dan's on its output units, dan's a second linear layer on its last hidden layer, "
        "as Stable-Baselines3's SAC actor), popsan (a separate ReLU network from the observation, as PopSAN's SAC "
        "actor)", choices=list(LOG_STDS)))
    gamma: float = field(default=0.99, metadata=flag("discount"))
    tau: float = field(default=0.005, metadata=flag("Polyak factor"))
    expl_noise: float = field(default=0.1, metadata=flag("exploration noise std (td3, ddpg)"))
    policy_noise: float = field(default=0.2, metadata=flag("target policy noise std (td3)"))
    noise_clip: float = field(default=0.5, metadata=flag("target noise clip (td3)"))
    policy_delay: int = field(default=2, metadata=flag("critic updates per actor update (td3)", metavar="N"))
    actor_lr: float | None = field(default=None, metadata=flag(
        "actor learning rate (default: 1e-3 for dan/pop-dan, 1e-4 spiking)", metavar="LR"))
    critic_lr: float = field(default=1e-3, metadata=flag("critic learning rate", metavar="LR"))
    checkpoint_every: int | None = field(default=None, metadata=flag(
        "steps between checkpoints (default: at each evaluation); each writes only the replay transitions new "
        "since the last", metavar="N"))
    log_every: int = field(default=1000, metadata=flag("steps between progress.csv rows", metavar="N"))
    device: str = field(default="cpu", metadata=flag("cpu or cuda"))
    tensorboard: bool = field(default=False, metadata=flag("also write TensorBoard events", action="store_true"))
    progress: bool = field(default=True, metadata=flag("no progress bar", flags=("--no-progress",),
                                                       action="store_false"))
    precision: str | None = field(default=None, metadata=flag(
        "fp32, or bf16-mixed: the update's larger matrix products in bf16, fp32 weights, optimiser and neuron state "
        f"(default: bf16-mixed for runs of at least {LONG_RUN_STEPS} steps on a CPU with bf16 arithmetic, AMX-BF16, "
        f"AVX-512 BF16 or Arm BF16, whose bf16 products measure at least {MIN_BF16_SPEEDUP:g}x as fast as fp32's; "
        "fp32 otherwise)", choices=list(PRECISIONS)))
    workers: int | None = field(default=None, metadata=flag(
        "train the seeds as N blocks in N processes side by side, one run folder and one --resume (default: for "
        f"runs of at least {LONG_RUN_STEPS} steps on the CPU, one per core and at most one per seed; else 1)",
        metavar="N"))
    fused: bool | None = field(default=None, metadata=flag(
        f"compile the update and the spiking neurons' timesteps (same results up to float rounding, faster, "
        f"minutes of compilation on first use; default: on for runs of at least {LONG_RUN_STEPS} steps)",
        action=argparse.BooleanOptionalAction))

    def __post_init__(self) -> None:
        # one form of the task's keyword arguments, the same before and after config.json: its lists
        # as tuples (JSON reads tuples back as lists)
        if isinstance(self.env_kwargs, dict):
            self.env_kwargs = {k: _tuples(v) for k, v in self.env_kwargs.items()}

    def first_update_step(self) -> int:
        """Gradient updates are made at the steps after this one (``update_start``; default the
        end of the random phase)."""
        return self.start_steps if self.update_start is None else self.update_start

    def updates_at(self, step: int) -> int:
        """How many gradient updates follow environment step ``step`` (1-based): ``update_every``
        of them at every ``update_every``-th step after :meth:`first_update_step`, else none. With
        ``update_every`` 1 (the default) one update per step, Fujimoto et al.'s schedule; PopSAN's is
        50 updates after every 50 steps."""
        if step <= self.first_update_step() and self.first_update_step() > 0:
            return 0
        return self.update_every if step % self.update_every == 0 else 0

    def first_update_at(self) -> int:
        """The first step followed by gradient updates (:meth:`updates_at`): the first multiple of
        ``update_every`` after :meth:`first_update_step`. A run of fewer steps never updates."""
        return (self.first_update_step() // self.update_every + 1) * self.update_every

    def use_fused(self) -> bool:
        """Whether the update and the spiking neurons' timesteps run compiled (``fused``; None:
        auto)."""
        return self.total_steps >= LONG_RUN_STEPS if self.fused is None else self.fused

    def validate(self) -> None:
        """Raise :class:`UserError`, naming the setting as the caller gives it (:func:`spell`) and
        what to do, for settings that cannot run, or whose run would learn or report nothing."""
        for name in ("actor", "algo", "log_std", "obs_norm", "protocol", "coding", "surrogate", "connections",
                     "readout", "pop_output", "precision"):
            choices = SETTINGS[name].metadata["argparse"]["choices"]
            if getattr(self, name) is not None and getattr(self, name) not in choices:
                raise UserError(f"unknown {spell(name)} {getattr(self, name)!r}; "
                                f"choose one of: {', '.join(choices)}")
        for name in ("total_steps", "eval_every", "eval_episodes", "batch_size", "buffer_size", "policy_delay",
                     "log_every", "update_every", "norm_every", "checkpoint_every", "det_threshold", "actor_lr",
                     "critic_lr", "timesteps", "workers", "surrogate_width"):
            if getattr(self, name) is not None and getattr(self, name) <= 0:
                raise UserError(f"{spell(name)} must be a positive number, got {getattr(self, name)}")
        for name in ("start_steps", "update_start", "expl_noise", "policy_noise", "noise_clip"):
            if getattr(self, name) is not None and getattr(self, name) < 0:
                raise UserError(f"{spell(name)} must be zero or positive, got {getattr(self, name)}")
        short = self.too_short()
        if short:
            raise UserError("; and ".join(short))
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise UserError(f"{spell('seeds')} must list distinct seeds, zero or positive, got {self.seeds}")
        if self.workers is not None and self.workers > len(self.seeds):
            raise UserError(f"{spell('workers', self.workers)} is more than the {len(self.seeds)} seeds: each worker "
                            f"trains at least one seed; lower {spell('workers')}")
        if self.buffer_size < 2:
            raise UserError(f"{spell('buffer_size')} must be at least 2 slots, got {self.buffer_size}")
        for name, low, high in (("gamma", 0.0, 1.0), ("tau", 0.0, 1.0)):
            if not low <= getattr(self, name) <= high:
                raise UserError(f"{spell(name)} must lie in [{low}, {high}], got {getattr(self, name)}")
        check_env_kwargs(self.env_kwargs)
        try:
            torch.device(self.device)
        except RuntimeError:
            raise UserError(f"{spell('device')} {self.device!r} is not a device PyTorch knows; use cpu or "
                            "cuda") from None
        spiking = issubclass(ACTORS[self.actor], SpikingActor)
        if not spiking and any(getattr(self, k) not in (None, {}) for k in SPIKING_SETTINGS):
            raise UserError(f"{', '.join(spell(k) for k in SPIKING_SETTINGS)} apply to spiking actors "
                            f"(mdc-san, lif-san, ilc-san), not to {self.actor}")
        if self.pop_output is not None and self.actor != "pop-dan":
            raise UserError(f"{spell('pop_output')} applies to pop-dan, not to {self.actor}")
        foreign = [k for k in ALGORITHM_SETTINGS if k not in ALGORITHMS[self.algo].settings
                   and getattr(self, k) != SETTINGS[k].default]
        if foreign:
            takes = {k: [a for a, algorithm in ALGORITHMS.items() if k in algorithm.settings] for k in foreign}
            raise UserError("; ".join(f"{spell(k)} applies to {spell('algo')} {' or '.join(takes[k])}" for k in foreign)
                            + f", not to {self.algo}: leave {'it' if len(foreign) == 1 else 'them'} out")
        if spiking:
            self.validate_neuron()

    def validate_neuron(self) -> None:
        """Raise :class:`UserError` for a spiking actor's neuron kind that cannot be found, for
        parameters (``neuron_options``) it does not take or refuses, and for a theta given twice."""
        name = self.neuron or default_options(self.actor)["neuron"]
        try:
            kind = neuron_kind(name)
        except ValueError as err:
            raise UserError(f"{spell('neuron')}: {err}") from None
        try:
            kind.resolve(self.neuron_options)
        except ValueError as err:
            raise UserError(f"{spell('neuron_options')}: {err}") from None
        if "theta" in self.neuron_options and self.dn_theta is not None:
            raise UserError(f"{spell('dn_theta')} and theta in {spell('neuron_options')} both give theta: give one")
        if self.dn_theta is not None and "theta" not in kind.params:
            raise UserError(f"{spell('dn_theta')} gives the dynamic neurons' theta; {name} neurons have none: "
                            f"leave it out, or train {spell('neuron')} dn")

    def too_short(self) -> list[str]:
        """What makes ``total_steps`` too short for the other settings, each in a sentence that
        says what to change: a run that ends before one evaluation interval, or before its first
        gradient update (:meth:`first_update_at`; it would end with the networks it started with).
        Empty when the run is long enough."""
        total, problems = self.total_steps, []
        if self.eval_every > total:
            problems.append(f"{spell('eval_every', self.eval_every)} is larger than {spell('total_steps', total)}: "
                            f"the run is shorter than one evaluation interval; lower {spell('eval_every')} to at "
                            f"most {total}, or raise {spell('total_steps')}")
        if self.first_update_at() > total:
            start = "start_steps" if self.update_start is None else "update_start"
            preset = PROTOCOLS.get(self.protocol or "", {}).get(start)
            origin = f" (the {spell('protocol', self.protocol)} preset's)" if preset == getattr(self, start) else ""
            if self.first_update_step() >= total:
                problems.append(f"{spell(start, self.first_update_step())}{origin} is not below "
                                f"{spell('total_steps', total)}: the run would end before its first gradient update "
                                f"and learn nothing; give {spell(start)} below {total}, or raise "
                                f"{spell('total_steps')}")
            else:
                problems.append(f"{spell('update_every', self.update_every)} puts the first gradient updates at step "
                                f"{self.first_update_at()}, past {spell('total_steps', total)}: the run would "
                                f"learn nothing; lower {spell('update_every')}, or raise {spell('total_steps')}")
        return problems

    def actor_options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`~mdcsan.actors.make_actor` that these settings give."""
        opts: dict[str, Any] = {}
        for name in ACTOR_OPTION_FIELDS:
            if getattr(self, name) is not None:
                opts[name] = getattr(self, name)
        opts.update(self.neuron_options)
        if self.dn_theta is not None:
            from .analysis.clustering import load_theta

            opts["theta"] = list(load_theta(Path(self.dn_theta)))
        return opts


#: Every setting's dataclass field by name: its default, and in its metadata its flag's help and
#: argparse options (:func:`flag`).
SETTINGS = {f.name: f for f in dataclasses.fields(TrainConfig)}


#: Each setting's type annotation, resolved (e.g. ``int | None``, ``list[int]``).
HINTS: dict[str, Any] = typing.get_type_hints(TrainConfig)


def scalar_type(name: str) -> type:
    """The type of one value of setting ``name``: ``int`` for ``int | None`` and ``list[int]``."""
    hint = HINTS[name]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if args else hint


def flag_name(name: str) -> str:
    """The command-line flag of setting ``name``, e.g. ``--total-steps``."""
    return SETTINGS[name].metadata["argparse"].get("flags", (f"--{name.replace('_', '-')}",))[0]


#: How messages name a setting: ``"flag"`` (the command line's ``--eval-every``, the default) or
#: ``"keyword"`` (Python's ``eval_every``, within :func:`keyword_spelling`).
SPELLING: ContextVar[str] = ContextVar("mdcsan_setting_spelling", default="flag")
_NO_VALUE = object()


def spell(name: str, value: Any = _NO_VALUE) -> str:
    """Setting ``name`` (a :class:`TrainConfig` field, or ``run_dir``, ``resume``, ``force``: the
    other keywords of :func:`~mdcsan.train.train_run`, each also a flag of ``mdcsan train``) as its
    caller writes it, with ``value`` when one is given: on the command line its flag
    (``--eval-every``, ``--eval-every 10000``, ``--force`` for ``True``), within
    :func:`keyword_spelling` its keyword (``eval_every``, ``eval_every=10000``). The checks of the
    settings and of a run folder spell their messages so: one message serves both callers."""
    if SPELLING.get() == "keyword":
        if value is _NO_VALUE:
            return name
        return f"{name}={str(value)!r}" if isinstance(value, Path) else f"{name}={value!r}"
    flag = flag_name(name) if name in SETTINGS else f"--{name.replace('_', '-')}"
    return flag if value is _NO_VALUE or isinstance(value, bool) else f"{flag} {_as_typed(value)}"


def continue_command(run_dir: Path) -> str:
    """What continues the run in ``run_dir`` from its checkpoint, in the caller's terms
    (:data:`SPELLING`): ``mdcsan train --resume RUN_DIR``, or ``mdcsan.train_run(resume='RUN_DIR')``."""
    if SPELLING.get() == "keyword":
        return f"mdcsan.train_run({spell('resume', Path(run_dir))})"
    return f"mdcsan train {spell('resume', run_dir)}"


@contextmanager
def keyword_spelling() -> Iterator[None]:
    """Within this block, messages name settings as Python keywords (``eval_every=10000``), not
    as flags (:func:`spell`): for errors raised to a caller of the Python API."""
    token = SPELLING.set("keyword")
    try:
        yield
    finally:
        SPELLING.reset(token)


def add_flags(parser: argparse.ArgumentParser, names: list[str] | None = None,
              defaults: dict[str, Any] | None = None, helps: dict[str, str] | None = None) -> None:
    """Add the flags of the settings ``names`` (default: all) to ``parser``, each with its help
    and the default it stands for (``defaults`` override what the help shows, for a command with
    other defaults; ``helps`` replace a help text). A flag not given leaves no attribute on the
    parsed namespace (:func:`given_settings` collects the ones given)."""
    shown = {f.name: f.default for f in SETTINGS.values() if f.default is not dataclasses.MISSING}
    shown.update(defaults or {})
    for name in names or list(SETTINGS):
        meta = SETTINGS[name].metadata
        options = dict(meta["argparse"])
        flags = options.pop("flags", (flag_name(name),))
        text = (helps or {}).get(name, meta["help"])
        if shown.get(name) is not None and options.get("action") not in ("store_true", "store_false"):
            text += f" (default {_as_typed(shown[name])})"
        # choices are checked by TrainConfig.validate, whose error says what to do in one line
        choices = options.pop("choices", None)
        if choices is not None:
            options.setdefault("metavar", "{" + ",".join(choices) + "}")
        if "action" not in options:
            options.setdefault("type", scalar_type(name))
        parser.add_argument(*flags, dest=name, help=text, default=argparse.SUPPRESS, **options)


def _as_typed(value: Any) -> str:
    """A default as a user types or reads it on the command line: ``0 1 2`` for a list, ``on`` or
    ``off`` for a switch, ``a=1 b=0.5,2`` for a dict."""
    return " ".join(_typed_items(value))


def _typed_items(value: Any) -> list[str]:
    """:func:`_as_typed`'s words: one per list item or dict entry (a list in an entry as ``a,b``)."""
    if isinstance(value, bool):
        return ["on" if value else "off"]
    if isinstance(value, list | tuple):
        return [str(v) for v in value]
    if isinstance(value, dict):
        return [f"{k}={','.join(map(str, v)) if isinstance(v, list | tuple) else v}" for k, v in value.items()]
    return [str(value)]


def given_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The settings a parsed command line gave (flags added by :func:`add_flags`), the words of
    ``--env-kwargs`` read into their keyword arguments (:func:`parse_env_kwargs`)."""
    given = {k: v for k, v in vars(args).items() if k in SETTINGS}
    if "env_kwargs" in given:
        given["env_kwargs"] = parse_env_kwargs(given["env_kwargs"])
    return given


def parse_env_kwargs(words: Sequence[str]) -> dict[str, Any]:
    """The keyword arguments of ``gymnasium.make`` that ``--env-kwargs`` words give, each
    ``KEY=VALUE`` (:func:`read_env_value`), checked (:func:`check_env_kwargs`). Raises
    :class:`UserError` naming the word: no ``=``, a KEY that is no Python name or given twice, a
    misspelt literal."""
    kwargs: dict[str, Any] = {}
    for word in words:
        key, eq, text = word.partition("=")
        if not eq or not key.isidentifier():
            raise UserError(f"{spell('env_kwargs')} takes KEY=VALUE words, KEY a Python name, got {word!r}: e.g. "
                            f"{spell('env_kwargs')} xml_file=walker2d.xml reset_noise_scale=0.01")
        if key in kwargs:
            raise UserError(f"{spell('env_kwargs')} gives {key} twice ({key}={env_value_word(kwargs[key])} and "
                            f"{word}): give it once")
        kwargs[key] = read_env_value(key, text)
    check_env_kwargs(kwargs)
    return kwargs


def read_env_value(key: str, text: str) -> Any:
    """The value of ``--env-kwargs KEY=TEXT``: ``TEXT`` read as a Python literal
    (``ast.literal_eval``: ``0.5``, ``True``, ``None``, ``(0.8, 2.0)``, ``'text'``), else ``TEXT``
    itself, so that a file name needs no quotes (``walker2d.xml``). ``true``, ``false``, ``none``
    and ``null`` in any case but Python's are refused (:data:`MISSPELT_LITERALS`): as text they
    would pass for true."""
    try:
        return ast.literal_eval(text)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        pass
    literal = MISSPELT_LITERALS.get(text.strip().lower())
    if literal is not None:
        raise UserError(f"{spell('env_kwargs')} {key}={text}: write {literal} (Python's spelling), or "
                        f"{key}='{text}' for the text")
    return text


def env_value_word(value: Any) -> str:
    """``value`` as ``--env-kwargs KEY=VALUE`` writes it, read back by :func:`read_env_value` as
    itself: text that reads as itself plain (``walker2d.xml``), anything else as Python writes it
    (``0.5``, ``'1'``, ``(0.8, 2.0)``)."""
    if isinstance(value, str) and value:
        try:
            if read_env_value("", value) == value:
                return value
        except UserError:
            pass
    return repr(value)


def env_kwargs_words(kwargs: Mapping[str, Any]) -> list[str]:
    """The ``--env-kwargs`` words giving ``kwargs`` (:func:`env_value_word`), in their order."""
    return [f"{key}={env_value_word(value)}" for key, value in kwargs.items()]


def check_env_kwargs(kwargs: Any) -> None:
    """Raise :class:`UserError` unless ``kwargs`` (``env_kwargs``) is a table of Python names to
    values that config.json records as they are: None, booleans, numbers, text, and tuples, lists
    and tables (text keys) of these. What the task makes of them is checked where it is made
    (:func:`mdcsan.envs.check_task`)."""
    if not isinstance(kwargs, dict):
        raise UserError(f"{spell('env_kwargs')} must be a dict of keyword arguments of gymnasium.make, got "
                        f"{kwargs!r}")
    for key, value in kwargs.items():
        if not isinstance(key, str) or not key.isidentifier():
            raise UserError(f"{spell('env_kwargs')}: {key!r} is not a keyword (a Python name)")
        if not _recordable(value):
            raise UserError(f"{spell('env_kwargs')}: {key}={value!r} cannot be recorded in config.json; give "
                            "None, a boolean, a number, text, or a tuple, list or dict of these")


def _recordable(value: Any) -> bool:
    if value is None or isinstance(value, bool | int | float | str):
        return True
    if isinstance(value, tuple | list):
        return all(_recordable(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _recordable(v) for k, v in value.items())
    return False


def _tuples(value: Any) -> Any:
    """``value`` with every list, also inside tuples and dicts, a tuple."""
    if isinstance(value, list | tuple):
        return tuple(_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    return value


def from_record(record: dict[str, Any]) -> TrainConfig:
    """The settings in a ``config.json`` record (or a checkpoint's); keys that are no setting are
    ignored, and settings added since the record was written count at the values such a run had
    (:data:`RECORD_DEFAULTS`; an actor's option, :data:`~mdcsan.actors.RECORDED_BEFORE`; else the
    defaults)."""
    settings = {k: v for k, v in record.items() if k in SETTINGS}
    before = RECORDED_BEFORE.get(settings.get("actor", TrainConfig.actor), {})
    return TrainConfig(**{**RECORD_DEFAULTS, **{k: v for k, v in before.items() if k in SETTINGS}, **settings})


def read_record(run_dir: Path, required: Sequence[str] = ()) -> dict[str, Any]:
    """Everything a run folder's ``config.json`` holds (the settings, the task's sizes, the actor's
    options, versions), checked to hold the keys ``required``. Raises :class:`UserError` naming the
    folder when it holds no run or its config.json is damaged or foreign; every command reads a run
    folder through this."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise UserError(f"{run_dir} is not a run folder (no config.json): pass a folder written by `mdcsan train`")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise UserError(f"{path} cannot be read ({err}): restore it from the run, or start the run again with "
                        f"{spell('force', True)}") from None
    if not isinstance(data, dict):
        raise UserError(f"{path} is not an mdcsan run's config.json (not a JSON object)")
    missing = [k for k in required if k not in data]
    if missing:
        raise UserError(f"{path} lacks {', '.join(missing)}: pass a folder written by `mdcsan train`")
    return data


def read_config(run_dir: Path) -> TrainConfig:
    """The settings stored in a run folder's ``config.json`` (:func:`read_record`)."""
    return from_record(read_record(run_dir))


def changed_settings(stored: TrainConfig, new: TrainConfig) -> list[str]:
    """The settings in which ``new`` differs from ``stored`` that a resume may not change (all but
    :data:`RESUMABLE_CHANGES`; a :data:`MACHINE_SETTINGS` that ``new`` leaves to the machine
    matches whatever ``stored`` chose; an actor option left unset, None, is the actor's default, so
    ``--coding pop`` matches an mdc-san run that gave no coding; the neuron kind's parameters compare
    at their values, given or defaults, and a :data:`FOLLOWING_SETTINGS` both leave unset matches)."""
    def value(cfg: TrainConfig, name: str) -> Any:
        given = getattr(cfg, name)
        spiking = issubclass(ACTORS[cfg.actor], SpikingActor)
        if name == "neuron_options" and spiking:  # the kind's parameters, given or at their defaults
            try:
                return neuron_kind(cfg.neuron or default_options(cfg.actor)["neuron"]).resolve(given)
            except ValueError:  # validate() says what is wrong
                return given
        if given is None and name in ACTOR_OPTION_FIELDS:
            return default_options(cfg.actor, cfg.neuron, cfg.surrogate if spiking else None).get(name)
        return given

    def unset(cfg: TrainConfig, name: str) -> bool:
        return getattr(cfg, name) in (None, {})

    return [k for k in SETTINGS if k not in RESUMABLE_CHANGES and value(stored, k) != value(new, k)
            and not (k in MACHINE_SETTINGS and getattr(new, k) is None)
            and not (k in FOLLOWING_SETTINGS and unset(stored, k) and unset(new, k))]


def machine_settings(cfg: TrainConfig, cores: int | None = None,
                     bf16: Bf16Speed | None | Literal[False] = False) -> tuple[TrainConfig, list[str]]:
    """``cfg`` with the :data:`MACHINE_SETTINGS` it leaves open chosen, and a line for each choice
    saying why (for log.txt). ``cores`` and ``bf16`` (the CPU's bf16 arithmetic and its measured
    speed, None for none; :func:`~mdcsan.machine.bf16_speed`) default to this machine's.

    A run of at least :data:`LONG_RUN_STEPS` steps on the CPU trains in bf16-mixed where the CPU's
    bf16 products run at least :data:`~mdcsan.machine.MIN_BF16_SPEEDUP` times as fast as its fp32
    ones (it learned like fp32: results/learning/hopper-100k-2seed-probe) and splits its seeds into
    one block per core (at most one per seed): on 2 cores ten seeds in one process reached 1.2-1.6x
    one seed's throughput, two processes of five about twice that. Other runs: fp32, one process."""
    long_cpu = cfg.total_steps >= LONG_RUN_STEPS and torch.device(cfg.device).type == "cpu"
    chosen: dict[str, Any] = {}
    notes = []
    if cfg.precision is None:
        speed = (bf16_speed() if bf16 is False else bf16) if long_cpu else None
        if speed is not None and speed.pays:
            chosen["precision"] = "bf16-mixed"
            notes.append(f"precision bf16-mixed: a run of {cfg.total_steps} steps on a CPU whose bf16 products "
                         f"({speed.flag}) measured {speed.speedup:.1f}x as fast as fp32's; --precision fp32 for "
                         "bitwise-reproducible fp32")
        else:
            chosen["precision"] = "fp32"
            if not long_cpu:
                why = (f"a run under {LONG_RUN_STEPS} steps" if cfg.total_steps < LONG_RUN_STEPS
                       else f"--device {cfg.device}")
            elif speed is None:
                why = "no bf16 arithmetic on this CPU"
            else:
                why = (f"this CPU's bf16 products ({speed.flag}) measured {speed.speedup:.1f}x as fast as fp32's, "
                       f"under the {MIN_BF16_SPEEDUP:g}x that bf16-mixed needs to pay for its casts")
            notes.append(f"precision fp32: {why}")
    if cfg.workers is None:
        n = min(len(cfg.seeds), cores or cpu_cores()) if long_cpu else 1
        chosen["workers"] = n
        if n > 1:
            notes.append(f"workers {n}: {len(cfg.seeds)} seeds on {cores or cpu_cores()} cores as {n} processes side "
                         "by side; --workers 1 for one process")
    return dataclasses.replace(cfg, **chosen), notes


def with_protocol(settings: dict[str, Any]) -> dict[str, Any]:
    """``settings`` (keyword arguments of :class:`TrainConfig`) with the values of its
    ``protocol`` preset (:data:`PROTOCOLS`) filled in where the settings give none."""
    name = settings.get("protocol")
    if name is None:
        return settings
    if name not in PROTOCOLS:
        raise UserError(f"unknown {spell('protocol')} {name!r}; choose one of: {', '.join(PROTOCOLS)}")
    preset = dict(PROTOCOLS[name])
    actor = ACTORS.get(settings.get("actor", TrainConfig.actor))
    if actor is not None and issubclass(actor, SpikingActor):
        preset.update(SPIKING_PROTOCOLS.get(name, {}))
    return {**preset, **settings}


def resolve_config(given: dict[str, Any], resume_dir: Path | None) -> TrainConfig:
    """Defaults, overridden by the run's stored settings when resuming, then by the flags given.
    A resume may only change :data:`RESUMABLE_CHANGES`; other differences are refused by name."""
    if resume_dir is None:
        return TrainConfig(**with_protocol(given))
    base = read_config(resume_dir)
    new = dataclasses.replace(base, **given)
    changed = changed_settings(base, new)
    if changed:
        diffs = ", ".join(f"{spell(k)} (run: {getattr(base, k)!r}, given: {given[k]!r})" for k in changed)
        raise UserError(f"cannot resume {resume_dir} with changed settings: {diffs}; leave these out, or start a "
                        "new run folder")
    return new


def seed_blocks(seeds: Sequence[int], blocks: int) -> list[list[int]]:
    """``seeds`` in order as ``blocks`` consecutive blocks whose sizes differ by at most one."""
    sizes = [len(seeds) // blocks + (i < len(seeds) % blocks) for i in range(blocks)]
    return [list(seeds[sum(sizes[:i]):sum(sizes[:i + 1])]) for i in range(blocks)]


def train_flags(cfg: TrainConfig, names: Sequence[str] | None = None) -> list[str]:
    """``mdcsan train`` flags giving ``cfg``: the task, actor, seeds, total steps and device always
    (a resume must restate the last two), every other setting where it differs from what ``train``
    would take without its flag: the default, or the value of the ``--protocol`` preset given.
    With ``names``, the flags of those settings only (a resume's: :data:`RESUMABLE_CHANGES`)."""
    baseline = dataclasses.replace(TrainConfig(**with_protocol({"actor": cfg.actor, "protocol": cfg.protocol})),
                                   protocol=None)
    always = ("env", "actor", "seeds", "total_steps", "device")
    flags: list[str] = []
    for name in SETTINGS if names is None else names:
        value = getattr(cfg, name)
        if value is None or (name not in always and value == getattr(baseline, name)):
            continue
        flag = flag_name(name)
        if isinstance(value, bool):  # --tensorboard, --no-progress, --fused; --no-fused for fused False
            flags.append(flag if value or flag.startswith("--no-") else f"--no-{flag.removeprefix('--')}")
        elif name == "env_kwargs":
            flags += [flag, *env_kwargs_words(value)]
        elif isinstance(value, list | dict):
            flags += [flag, *_typed_items(value)]
        else:
            flags += [flag, str(value)]
    return flags
