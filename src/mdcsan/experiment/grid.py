"""Grids: reading a grid file, checking it and expanding it into :class:`Configuration` s, scaling
them, splitting their seeds into blocks, and the ``mdcsan train`` flags of a configuration.

A grid's format and how its configurations are named are described in :mod:`mdcsan.experiment`.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
import re
import tomllib
import types
import typing
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from ..actors import ACTORS, POP_OUTPUTS, SpikingActor, default_options
from ..algorithms import ALGORITHMS
from ..coding import CODINGS
from ..config import ALGORITHM_SETTINGS, HINTS, SPIKING_SETTINGS, TrainConfig, seed_blocks, with_protocol
from ..envs import check_task
from ..errors import UserError
from ..neurons import neuron_kind

#: Top-level keys of a grid file.
GRID_KEYS = ("name", "description", "tasks", "actors", "algos", "codings", "neurons", "pop_outputs", "env_kwargs",
             "train")
#: Training settings that the grid's axes set; they cannot appear in ``[train]``.
AXIS_SETTINGS = ("env", "actor", "algo", "coding", "neuron", "pop_output")


@dataclass(frozen=True)
class Configuration:
    """One training process of a grid: its run folder's name and every ``mdcsan train`` setting."""

    name: str
    train: TrainConfig


def shipped_grids() -> list[str]:
    """Names of the grids shipped with mdcsan."""
    folder = resources.files("mdcsan.grids")
    return sorted(p.name[:-len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_grid(spec: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a grid from a TOML file, or by the name of a shipped grid (:func:`shipped_grids`). The
    result has a ``name``: the file's stem unless the file sets one."""
    path = Path(spec)
    if path.is_file():
        text, name, where = path.read_text(), path.stem, str(path)
    elif str(spec) in shipped_grids():
        text = (resources.files("mdcsan.grids") / f"{spec}.toml").read_text()
        name, where = str(spec), f"shipped grid {spec}"
    else:
        raise UserError(f"{spec} is neither a grid file nor a shipped grid; give a TOML file or one of: "
                        f"{', '.join(shipped_grids())}")
    try:
        grid = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise UserError(f"{where} is not valid TOML: {err}") from None
    grid.setdefault("name", name)
    return grid


def expand_grid(grid: dict[str, Any]) -> list[Configuration]:
    """The grid's configurations (see :mod:`mdcsan.experiment`), checked as ``mdcsan train``
    checks its flags; any mistake raises :class:`UserError` naming the grid and the key. The
    spiking-only settings (:data:`~mdcsan.config.SPIKING_SETTINGS`) are dropped for the other
    actors, an algorithm's own (:data:`~mdcsan.config.ALGORITHM_SETTINGS`) for the algorithms that
    do not take them; ``pop_outputs`` multiplies ``pop-dan`` only."""
    label = f"grid {grid.get('name', '')}".rstrip()
    unknown = sorted(set(grid) - set(GRID_KEYS))
    if unknown:
        raise UserError(f"{label}: unknown keys {unknown}; a grid has: {', '.join(GRID_KEYS)}")
    tasks = _names(grid, "tasks", label, required=True)
    actors = _names(grid, "actors", label, required=True, allowed=ACTORS)
    algos = _names(grid, "algos", label, allowed=ALGORITHMS) or [TrainConfig.algo]
    codings = _names(grid, "codings", label, allowed=CODINGS)
    neurons = _names(grid, "neurons", label)
    for kind in neurons:
        try:
            neuron_kind(kind)
        except ValueError as err:
            raise UserError(f"{label}: 'neurons': {err}") from None
    pop_outputs = _names(grid, "pop_outputs", label, allowed=POP_OUTPUTS)
    task_kwargs = _task_kwargs(grid.get("env_kwargs", {}), tasks, label)
    train = _train_settings(grid.get("train", {}), label)
    configurations = []
    for task in tasks:
        for actor in actors:
            defaults = default_options(actor)
            if issubclass(ACTORS[actor], SpikingActor):
                settings = train
                axes: list[tuple[str | None, str | None, str | None]] = [
                    (c, n, None) for c in codings or [defaults["coding"]] for n in neurons or [defaults["neuron"]]]
            else:
                settings = {k: v for k, v in train.items() if k not in SPIKING_SETTINGS}
                outputs: list[str | None] = [*pop_outputs] if actor == "pop-dan" and pop_outputs else [None]
                axes = [(None, None, o) for o in outputs]
            for algo in algos:
                own = {k: v for k, v in settings.items()
                       if k not in ALGORITHM_SETTINGS or k in ALGORITHMS[algo].settings}
                for coding, neuron, pop_output in axes:
                    # dn_theta sets the dynamic neurons' theta: of a grid's neurons, those that have it take it
                    given = own if neuron is None or "theta" in neuron_kind(neuron).params else {
                        k: v for k, v in own.items() if k != "dn_theta"}
                    cfg = TrainConfig(**with_protocol({
                        "env": task, "env_kwargs": copy.deepcopy(task_kwargs.get(task, {})), "actor": actor,
                        "algo": algo, "coding": coding, "neuron": neuron, "pop_output": pop_output,
                        **copy.deepcopy(given)}))
                    try:
                        name = run_name(cfg)
                    except UserError as err:
                        raise UserError(f"{label}: [train] dn_theta: {err}") from None
                    configurations.append(Configuration(name, cfg))
    names = [c.name for c in configurations]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UserError(f"{label}: several configurations would share the run folders {twice}; "
                        "list each task, actor, algorithm, coding and neuron once")
    for c in configurations:
        _validate(c, label)
    for task, kwargs in task_kwargs.items():
        try:
            check_task(task, kwargs)
        except UserError as err:
            raise UserError(f'{label}: [env_kwargs."{task}"]: {err}') from None
    return configurations


def run_name(cfg: TrainConfig, theta: Sequence[float] | None = None) -> str:
    """The run folder name of a configuration: ``TASK_ACTOR``, plus ``_CODING_NEURON`` for a
    spiking actor, ``_theta-ID`` where ``dn_theta`` replaces the dynamic neurons' theta* (ID:
    :func:`theta_id` of the parameters it gives), ``_OUTPUT`` (its output units) for ``pop-dan``
    ``_ALGO`` for an algorithm other than TD3 (``_sac-popsan`` for SAC with the ``popsan`` log-std
    head), and ``_kw-ID`` where ``env_kwargs`` makes the task otherwise than its defaults (ID:
    :func:`env_kwargs_id`), each part reduced to letters, digits, '.' and '-'. TD3's names are
    those of the runs made before there was a choice of algorithm.

    Args:
        cfg: the configuration's settings.
        theta: the parameters ``dn_theta`` gives, ``[4]``, where they are known (a run record's
            ``actor_options["theta"]``, its file being elsewhere); read from ``cfg.dn_theta``
            otherwise. Unused without ``dn_theta``.
    """
    parts = [cfg.env, cfg.actor]
    defaults = default_options(cfg.actor)
    if issubclass(ACTORS[cfg.actor], SpikingActor):
        parts += [cfg.coding or defaults["coding"], cfg.neuron or defaults["neuron"]]
        if cfg.dn_theta is not None:
            from ..analysis.clustering import load_theta  # scikit-learn and matplotlib: only when a name needs it

            parts.append(f"theta-{theta_id(load_theta(Path(cfg.dn_theta)) if theta is None else theta)}")
    if cfg.actor == "pop-dan":
        parts.append(cfg.pop_output or defaults["pop_output"])
    if cfg.algo != TrainConfig.algo:
        parts.append(cfg.algo if cfg.log_std == TrainConfig.log_std else f"{cfg.algo}-{cfg.log_std}")
    if cfg.env_kwargs:
        parts.append(f"kw-{env_kwargs_id(cfg.env_kwargs)}")
    return "_".join(re.sub(r"[^A-Za-z0-9.-]+", "-", p) for p in parts)


def theta_id(theta: Sequence[float]) -> str:
    """A short name of dynamic-neuron parameters (theta_v, theta_u, theta_r, theta_s) ``[4]``, the
    same on every machine for the same values, wherever their file lies: the first 8 hex digits of
    the SHA-256 of the JSON list of the four floats (as Python writes a float: the shortest text
    that reads back as it)."""
    return hashlib.sha256(json.dumps([float(v) for v in theta]).encode()).hexdigest()[:8]


def env_kwargs_id(kwargs: Mapping[str, Any]) -> str:
    """A short name of a task's keyword arguments, the same on every machine for the same
    arguments in any order: the first 8 hex digits of the SHA-256 of their JSON object, keys
    sorted (tuples written as lists, as config.json records them)."""
    return hashlib.sha256(json.dumps(dict(kwargs), sort_keys=True).encode()).hexdigest()[:8]


def scale(configurations: Sequence[Configuration], total_steps: int | None = None,
          seeds: Sequence[int] | None = None) -> list[Configuration]:
    """The configurations with ``total_steps`` and ``seeds`` replaced where given; the evaluation
    interval shrinks to ``min(eval_every, total_steps)``. Run folder names do not change. A
    ``total_steps`` that ends a configuration before its first gradient update (a shipped grid's
    10k random start steps) is refused, as ``mdcsan train`` refuses such a run."""
    if total_steps is not None and total_steps <= 0:
        raise UserError(f"--total-steps must be a positive number, got {total_steps}")
    out = []
    for c in configurations:
        changes: dict[str, Any] = {}
        if total_steps is not None:
            changes.update(total_steps=total_steps, eval_every=min(c.train.eval_every, total_steps))
            first = c.train.first_update_at()
            if first > total_steps:
                raise UserError(f"--total-steps {total_steps} ends {c.name} before its first gradient update, at "
                                f"step {first} (the grid's start_steps, update_start and update_every): give "
                                f"--total-steps {first} or more, or a grid file whose [train] sets a smaller "
                                "start_steps")
        if seeds is not None:
            changes["seeds"] = list(seeds)
        scaled = Configuration(c.name, dataclasses.replace(c.train, **changes))
        _validate(scaled, "scaled grid")
        out.append(scaled)
    return out


def select_tasks(configurations: Sequence[Configuration], tasks: Sequence[str] | None) -> list[Configuration]:
    """The configurations of the tasks ``tasks`` (all for ``None``), in the grid's order; a task
    the grid does not have raises :class:`UserError` listing those it has."""
    if tasks is None:
        return list(configurations)
    have = list(dict.fromkeys(c.train.env for c in configurations))
    missing = [t for t in tasks if t not in have]
    if missing:
        raise UserError(f"--envs {' '.join(missing)}: the grid has no such task; its tasks: {', '.join(have)}")
    return [c for c in configurations if c.train.env in tasks]


def split_seeds(configurations: Sequence[Configuration], per_run: int | None) -> list[Configuration]:
    """Each configuration as near-equal blocks of at most ``per_run`` seeds, each its own run
    folder ``NAME_seedsA-B`` (first and last seed of the block; ``NAME_seedA`` for one seed) and
    so its own training process, a configuration of no more seeds as one such block; ``None``
    keeps every configuration whole in ``NAME``. The folder names the block's seeds, so runs of
    different seeds of one configuration (``--seeds 0 1 2`` on one core, ``--seeds 3 4`` on the
    other) never share a folder. Smaller processes train faster per seed on a CPU (their tensors
    stay in cache), and ``mdcsan report`` pools the blocks' seeds again."""
    if per_run is None:
        return list(configurations)
    if per_run < 1:
        raise UserError(f"--seeds-per-run must be at least 1, got {per_run}")
    out = []
    for c in configurations:
        seeds = c.train.seeds
        blocks = -(-len(seeds) // per_run)
        for block in seed_blocks(seeds, blocks):
            out.append(Configuration(block_name(c.name, block), dataclasses.replace(c.train, seeds=block)))
    return out


def block_name(name: str, seeds: Sequence[int]) -> str:
    """The run folder of the block ``seeds`` of configuration ``name``: ``NAME_seedsA-B`` (its
    first and last seed), ``NAME_seedA`` for one seed (:func:`split_seeds`)."""
    return f"{name}_seeds{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else f"{name}_seed{seeds[0]}"


def _names(grid: dict[str, Any], key: str, label: str, required: bool = False,
           allowed: Collection[str] | None = None) -> list[str]:
    """The list of names under ``key``, checked: present when ``required``, distinct, and among
    ``allowed`` when given."""
    if key not in grid:
        if required:
            raise UserError(f"{label}: '{key}' is missing; list at least one")
        return []
    values = grid[key]
    if not isinstance(values, list) or not values or not all(isinstance(v, str) for v in values):
        raise UserError(f"{label}: '{key}' must be a non-empty list of names, got {values!r}")
    if len(set(values)) != len(values):
        raise UserError(f"{label}: '{key}' lists a name twice: {values}")
    if allowed is not None:
        bad = [v for v in values if v not in allowed]
        if bad:
            raise UserError(f"{label}: unknown {key} {bad}; choose among: {', '.join(allowed)}")
    return values


def _task_kwargs(table: Any, tasks: Sequence[str], label: str) -> dict[str, dict[str, Any]]:
    """The grid's ``[env_kwargs."TASK"]`` tables: per task of ``tasks`` that has one, the keyword
    arguments of ``gymnasium.make`` that all its configurations train with (checked with the
    configurations' other settings)."""
    if not isinstance(table, dict) or not all(isinstance(v, dict) for v in table.values()):
        raise UserError(f'{label}: \'env_kwargs\' must hold a table per task, e.g. [env_kwargs."Walker2d-v5"] '
                        'with xml_file = "walker2d.xml" under it')
    unknown = [t for t in table if t not in tasks]
    if unknown:
        raise UserError(f"{label}: env_kwargs of {unknown}, which are not among the grid's tasks: {', '.join(tasks)}")
    return {task: kwargs for task, kwargs in table.items() if kwargs}


def _train_settings(table: Any, label: str) -> dict[str, Any]:
    """The grid's ``[train]`` table as :class:`TrainConfig` keyword arguments, each key and type
    checked (an int is taken for a float setting)."""
    if not isinstance(table, dict):
        raise UserError(f"{label}: 'train' must be a table of `mdcsan train` settings")
    settings = {}
    for key, value in table.items():
        if key in AXIS_SETTINGS:
            raise UserError(f"{label}: '{key}' is set by the grid's tasks, actors, algos, codings, neurons and "
                            "pop_outputs, not in [train]")
        if key == "env_kwargs":
            raise UserError(f'{label}: a task\'s env_kwargs are set in a table of their own, [env_kwargs."TASK"], '
                            "not in [train]")
        if key not in HINTS:
            raise UserError(f"{label}: [train] has an unknown setting '{key}'; the settings are the flags of "
                            "`mdcsan train` with '_' for '-' (see mdcsan train --help)")
        hint = HINTS[key]
        if not _matches(value, hint):
            name = hint.__name__ if isinstance(hint, type) else str(hint)
            raise UserError(f"{label}: [train] {key} = {value!r} is not of type {name}")
        settings[key] = float(value) if hint in (float, float | None) else value
    return settings


def _matches(value: Any, hint: Any) -> bool:
    """Whether a TOML value has the type ``hint`` of a setting (no bool for a number)."""
    origin = typing.get_origin(hint)
    if origin is dict:
        return isinstance(value, dict)
    if origin in (types.UnionType, typing.Union):
        return any(_matches(value, h) for h in typing.get_args(hint))
    if origin is list:
        return isinstance(value, list) and all(_matches(v, typing.get_args(hint)[0]) for v in value)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, hint)


def _validate(c: Configuration, label: str) -> None:
    """Check a configuration's settings as ``mdcsan train`` does, the error naming ``label`` and it."""
    try:
        c.train.validate()
    except UserError as err:
        raise UserError(f"{label}, configuration {c.name}: {err}") from None
