"""``mdcsan experiment``: run a grid of configurations, each one multi-seed training run.

A grid is a TOML file (the shipped ones are in ``mdcsan/grids``)::

    description = "what the grid reproduces"   # optional
    tasks = ["Hopper-v5", "Ant-v5"]             # Gymnasium task ids
    actors = ["dan", "mdc-san"]                 # `mdcsan train --actor` names
    codings = ["pop", "poi"]                    # optional, spiking actors only (default: the actor's)
    neurons = ["dn", "lif"]                     # optional, spiking actors only (default: the actor's)

    [train]                                     # optional: any other `mdcsan train` setting
    seeds = [0, 1, 2]                           # (flag name with '_' for '-'), shared by all
    total_steps = 1_000_000

The configurations are the product tasks x actors x codings x neurons, in that order; codings,
neurons and the spiking-only settings (:data:`SPIKING_SETTINGS`) do not apply to, nor multiply,
the non-spiking actors (``dan``, ``pop-dan``). Each configuration is one ``mdcsan train`` process
training all seeds, in its own run folder ``RUNS_DIR/NAME``, NAME being ``TASK_ACTOR`` or
``TASK_ACTOR_CODING_NEURON`` (e.g. ``Hopper-v5_mdc-san_pop_dn``). Grids that share a configuration
with the same settings share its run folder.

Running a grid again does only what is missing: a run whose checkpoint has reached its total steps
is skipped, an unfinished one is resumed from its checkpoint (``total_steps`` may have grown), a
missing one is started. A folder holding a run with other settings is reported, never overwritten.

What to run is kept apart from how: :func:`expand_grid` and :func:`scale` give
:class:`Configuration` s, :func:`plan` binds them to run folders as :class:`Job` s and
:func:`run_state` says what a job's folder needs; a :class:`Backend` runs one job
(:class:`LocalBackend`: a ``mdcsan train`` subprocess on this machine) and :func:`run_grid` drives
a backend over the jobs, one after another, so that one failing configuration does not stop the
others.
"""

from __future__ import annotations

import argparse
import codecs
import copy
import dataclasses
import inspect
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
import tomllib
import types
import typing
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import IO, Any, Literal, Protocol

import torch

from .actors import ACTORS, SpikingActor
from .coding import CODINGS
from .errors import UserError
from .neurons import NEURON_KINDS
from .config import RESUMABLE_CHANGES, TrainConfig, read_config, with_protocol

try:
    import fcntl
except ImportError:  # Windows: configurations are not locked against concurrent grids
    fcntl = None  # type: ignore[assignment]

#: Top-level keys of a grid file.
GRID_KEYS = ("name", "description", "tasks", "actors", "codings", "neurons", "train")
#: Training settings that the grid's axes set; they cannot appear in ``[train]``.
AXIS_SETTINGS = ("env", "actor", "coding", "neuron")
#: Training settings of spiking actors only; dropped for the other actors.
SPIKING_SETTINGS = ("timesteps", "dn_theta", "det_threshold", "connections", "readout")
#: What a run folder needs: ``start`` a new run, ``restart`` one that never reached its first
#: checkpoint, ``resume`` from the checkpoint, ``skip`` a finished run, or nothing because of a
#: ``conflict`` (the folder holds something else).
Action = Literal["start", "restart", "resume", "skip", "conflict"]
#: The actions that train.
RUNNABLE: tuple[Action, ...] = ("start", "restart", "resume")
#: What running a job did.
Status = Literal["ran", "skipped", "failed", "interrupted", "not run"]


@dataclass(frozen=True)
class Configuration:
    """One training process of a grid: its run folder's name and every ``mdcsan train`` setting."""

    name: str
    train: TrainConfig


@dataclass(frozen=True)
class Job:
    """A configuration bound to the folder holding its runs: the run folder is ``runs_dir / name``."""

    configuration: Configuration
    runs_dir: Path

    @property
    def name(self) -> str:
        return self.configuration.name

    @property
    def run_dir(self) -> Path:
        return self.runs_dir / self.configuration.name

    def train_args(self, action: Action) -> list[str]:
        """The ``mdcsan train`` arguments that perform ``action`` (one of :data:`RUNNABLE`)."""
        if action == "resume":
            where = ["--resume", str(self.run_dir)]
        elif action in ("start", "restart"):
            where = ["--run-dir", str(self.run_dir)] + (["--force"] if action == "restart" else [])
        else:
            raise ValueError(f"action {action!r} runs nothing; runnable actions: {', '.join(RUNNABLE)}")
        return where + train_flags(self.configuration.train)


@dataclass(frozen=True)
class RunState:
    """What a run folder needs (``action``), in words (``detail``), and its checkpoint's step when
    it has one."""

    action: Action
    detail: str
    step: int | None = None


@dataclass(frozen=True)
class Outcome:
    """What running a job did (``status``), why or how (``detail``), in how many seconds of wall
    time."""

    status: Status
    detail: str
    seconds: float = 0.0


class Backend(Protocol):
    """Runs one job to its end (``run``), and stops the running one on request (``interrupt``,
    with the signal the grid received; the job should stop at a checkpoint)."""

    def run(self, job: Job) -> Outcome: ...

    def interrupt(self, signum: int) -> None: ...


# ----- grids ----------------------------------------------------------------------------------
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
    """The grid's configurations (see the module's documentation), checked as ``mdcsan train``
    checks its flags; any mistake raises :class:`UserError` naming the grid and the key."""
    label = f"grid {grid.get('name', '')}".rstrip()
    unknown = sorted(set(grid) - set(GRID_KEYS))
    if unknown:
        raise UserError(f"{label}: unknown keys {unknown}; a grid has: {', '.join(GRID_KEYS)}")
    tasks = _names(grid, "tasks", label, required=True)
    actors = _names(grid, "actors", label, required=True, allowed=ACTORS)
    codings = _names(grid, "codings", label, allowed=CODINGS)
    neurons = _names(grid, "neurons", label, allowed=NEURON_KINDS)
    train = _train_settings(grid.get("train", {}), label)
    configurations = []
    for task in tasks:
        for actor in actors:
            if issubclass(ACTORS[actor], SpikingActor):
                settings = train
                pairs = [(c, n) for c in codings or [_default_option(actor, "coding")]
                         for n in neurons or [_default_option(actor, "neuron")]]
            else:
                settings = {k: v for k, v in train.items() if k not in SPIKING_SETTINGS}
                pairs = [(None, None)]
            for coding, neuron in pairs:
                cfg = TrainConfig(**with_protocol({"env": task, "actor": actor, "coding": coding, "neuron": neuron,
                                                   **copy.deepcopy(settings)}))
                configurations.append(Configuration(run_name(cfg), cfg))
    names = [c.name for c in configurations]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UserError(f"{label}: several configurations would share the run folders {twice}; "
                        "list each task, actor, coding and neuron once")
    for c in configurations:
        _validate(c, label)
    return configurations


def run_name(cfg: TrainConfig) -> str:
    """The run folder name of a configuration: ``TASK_ACTOR``, plus ``_CODING_NEURON`` for a
    spiking actor, each part reduced to letters, digits, '.' and '-'."""
    parts = [cfg.env, cfg.actor]
    if issubclass(ACTORS[cfg.actor], SpikingActor):
        parts += [cfg.coding or _default_option(cfg.actor, "coding"),
                  cfg.neuron or _default_option(cfg.actor, "neuron")]
    return "_".join(re.sub(r"[^A-Za-z0-9.-]+", "-", p) for p in parts)


def scale(configurations: Sequence[Configuration], total_steps: int | None = None,
          seeds: Sequence[int] | None = None) -> list[Configuration]:
    """The configurations with ``total_steps`` and ``seeds`` replaced where given; the evaluation
    interval shrinks to ``min(eval_every, total_steps)``. Run folder names do not change."""
    if total_steps is not None and total_steps <= 0:
        raise UserError(f"--total-steps must be a positive number, got {total_steps}")
    out = []
    for c in configurations:
        changes: dict[str, Any] = {}
        if total_steps is not None:
            changes.update(total_steps=total_steps, eval_every=min(c.train.eval_every, total_steps))
        if seeds is not None:
            changes["seeds"] = list(seeds)
        scaled = Configuration(c.name, dataclasses.replace(c.train, **changes))
        _validate(scaled, "scaled grid")
        out.append(scaled)
    return out


def seed_blocks(seeds: Sequence[int], blocks: int) -> list[list[int]]:
    """``seeds`` in order as ``blocks`` consecutive blocks whose sizes differ by at most one."""
    sizes = [len(seeds) // blocks + (i < len(seeds) % blocks) for i in range(blocks)]
    return [list(seeds[sum(sizes[:i]):sum(sizes[:i + 1])]) for i in range(blocks)]


def split_seeds(configurations: Sequence[Configuration], per_run: int | None) -> list[Configuration]:
    """Each configuration with more than ``per_run`` seeds as near-equal blocks of at most
    ``per_run`` seeds, each its own run folder ``NAME_seedsA-B`` (first and last seed of the
    block; ``NAME_seedA`` for one seed) and so its own training process; ``None`` keeps every
    configuration whole. Smaller processes train faster per seed on a CPU (their tensors stay in
    cache), and ``mdcsan report`` pools the blocks' seeds again."""
    if per_run is None:
        return list(configurations)
    if per_run < 1:
        raise UserError(f"--seeds-per-run must be at least 1, got {per_run}")
    out = []
    for c in configurations:
        seeds = c.train.seeds
        blocks = -(-len(seeds) // per_run)
        if blocks == 1:
            out.append(c)
            continue
        for block in seed_blocks(seeds, blocks):
            suffix = f"_seeds{block[0]}-{block[-1]}" if len(block) > 1 else f"_seed{block[0]}"
            out.append(Configuration(c.name + suffix, dataclasses.replace(c.train, seeds=block)))
    return out


def plan(configurations: Sequence[Configuration], runs_dir: Path) -> list[Job]:
    """Bind each configuration to its run folder under ``runs_dir``."""
    return [Job(c, Path(runs_dir)) for c in configurations]


def train_flags(cfg: TrainConfig) -> list[str]:
    """``mdcsan train`` flags giving ``cfg``: the task, actor, seeds, total steps and device always
    (a resume must restate the last two), every other setting where it differs from the default."""
    default = TrainConfig()
    always = ("env", "actor", "seeds", "total_steps", "device")
    flags: list[str] = []
    for f in dataclasses.fields(TrainConfig):
        value = getattr(cfg, f.name)
        if value is None or (f.name not in always and value == getattr(default, f.name)):
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            flags.append(flag if value else f"--no-{f.name.replace('_', '-')}")
        elif isinstance(value, list):
            flags += [flag, *map(str, value)]
        else:
            flags += [flag, str(value)]
    return flags


def run_state(run_dir: Path, cfg: TrainConfig) -> RunState:
    """What ``run_dir`` needs for the run ``cfg``: read from its ``config.json`` and the step of its
    ``checkpoint.pt`` (memory-mapped, so its replay data is not read). A run is finished when its
    checkpoint has reached ``cfg.total_steps``; settings other than
    :data:`~mdcsan.train.RESUMABLE_CHANGES` must match the stored run."""
    run_dir = Path(run_dir)
    if not run_dir.exists() or (run_dir.is_dir() and not any(run_dir.iterdir())):
        return RunState("start", "start a new run")
    if not (run_dir / "config.json").is_file():
        return RunState("conflict", f"{run_dir} exists but is not a run folder (no config.json); move it away "
                        "or use another --runs-dir")
    try:
        stored = read_config(run_dir)
    except UserError as err:
        return RunState("conflict", str(err))
    changed = [f.name for f in dataclasses.fields(TrainConfig)
               if f.name not in RESUMABLE_CHANGES and getattr(stored, f.name) != getattr(cfg, f.name)]
    if changed:
        diffs = ", ".join(f"{k} (run: {getattr(stored, k)!r}, wanted: {getattr(cfg, k)!r})" for k in changed)
        return RunState("conflict", f"{run_dir} holds a run with other settings: {diffs}; use another --runs-dir, "
                        "or move the folder away")
    path = run_dir / "checkpoint.pt"
    if not path.is_file():
        return RunState("restart", "start again: the run never reached its first checkpoint")
    try:
        step = int(torch.load(path, map_location="cpu", weights_only=True, mmap=True)["step"])
    except Exception as err:  # any unreadable file: torch raises many kinds
        return RunState("conflict", f"{path} cannot be read ({err.__class__.__name__}); delete {run_dir} to "
                        "start the run again")
    if step >= cfg.total_steps:
        return RunState("skip", f"finished at step {step}", step)
    return RunState("resume", f"resume from step {step} of {cfg.total_steps}", step)


# ----- running --------------------------------------------------------------------------------
def settle(job: Job) -> tuple[RunState, Outcome | None]:
    """The run folder's state (read under the job's lock), and the outcome when there is nothing to
    train: a finished run is skipped, one with conflicting settings fails."""
    state = run_state(job.run_dir, job.configuration.train)
    if state.action == "skip":
        return state, Outcome("skipped", state.detail)
    if state.action == "conflict":
        return state, Outcome("failed", state.detail)
    return state, None


class LocalBackend:
    """Runs each job as a ``python -m mdcsan.cli train`` subprocess on this machine, its output
    passed through. A lock on ``RUNS_DIR/.locks/NAME.lock``, held by the subprocess for its whole
    life, keeps two grids from training one configuration at once."""

    def __init__(self) -> None:
        self._proc: subprocess.Popen[bytes] | None = None

    def run(self, job: Job) -> Outcome:
        """Start, resume or skip ``job`` as its run folder needs (inspected under the lock)."""
        lock = _claim(job.runs_dir / ".locks" / f"{job.name}.lock")
        if lock is None:
            return Outcome("failed", f"busy: another process is training {job.run_dir}")
        try:
            state, settled = settle(job)
            if settled is not None:
                return settled
            start = time.monotonic()
            self._proc = subprocess.Popen([sys.executable, "-m", "mdcsan.cli", "train", *job.train_args(state.action)],
                                          stderr=subprocess.PIPE, pass_fds=() if lock < 0 else (lock,))
            assert self._proc.stderr is not None
            tail = _relay(self._proc.stderr, sys.stderr)
            code = self._proc.wait()
        finally:
            self._proc = None
            if lock >= 0:
                os.close(lock)
        seconds = time.monotonic() - start
        if code == 0:
            return trained(job, state, seconds)
        return Outcome("interrupted" if code < 0 or code >= 128 else "failed", exit_reason(code, tail), seconds)

    def interrupt(self, signum: int) -> None:
        """Pass ``signum`` to the running training process, which then writes a checkpoint and stops."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signum)


@dataclass(frozen=True)
class GridResult:
    """Each job with its outcome, and the signal that stopped the grid, if one did."""

    outcomes: list[tuple[Job, Outcome]]
    signal: int | None = None

    @property
    def exit_status(self) -> int:
        """128 + the signal when stopped by one, else 1 when a configuration failed or was
        interrupted, else 0."""
        if self.signal is not None:
            return 128 + self.signal
        return int(any(o.status in ("failed", "interrupted") for _, o in self.outcomes))

    def summary(self) -> str:
        """Counts per status, then one line per configuration: status, name, wall time, detail."""
        statuses = typing.get_args(Status)
        counts = ", ".join(f"{s} {sum(o.status == s for _, o in self.outcomes)}" for s in statuses)
        width = max((len(j.name) for j, _ in self.outcomes), default=0)
        lines = [f"experiment summary: {counts}"]
        for job, o in self.outcomes:
            took = _duration(o.seconds) if o.seconds else ""
            lines.append(f"  {o.status:<11} {job.name:<{width}}  {took:>12}  {o.detail}")
        done = [str(j.run_dir) for j, o in self.outcomes if o.status in ("ran", "skipped")]
        if done:
            report = ["mdcsan", "report", *done, "--out", str(self.outcomes[0][0].runs_dir.parent / "report")]
            lines.append(f"figures and tables of these runs: {shlex.join(report)}")
        return "\n".join(lines)


def run_grid(jobs: Sequence[Job], backend: Backend | None = None,
             echo: Callable[[str], None] = print) -> GridResult:
    """Run the jobs one after another with ``backend`` (default :class:`LocalBackend`), reporting
    each through ``echo``. A failing job (or an ``OSError`` from the backend) does not stop the
    others. SIGINT or SIGTERM (received by the main thread) is passed to the running job, and no
    further job starts."""
    backend = backend or LocalBackend()
    stopped: list[int] = []

    def on_signal(signum: int, frame: types.FrameType | None) -> None:
        stopped.append(signum)
        backend.interrupt(signum)

    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    outcomes: list[tuple[Job, Outcome]] = []
    try:
        for i, job in enumerate(jobs, 1):
            if stopped:
                outcomes.append((job, Outcome("not run", "the grid was stopped before it")))
                continue
            state = run_state(job.run_dir, job.configuration.train)
            if state.action in RUNNABLE:
                echo(f"[{i}/{len(jobs)}] {job.name}: {state.detail} in {job.run_dir}")
            try:
                outcome = backend.run(job)
            except OSError as err:  # e.g. a run folder that cannot be written: this job fails, not the grid
                outcome = Outcome("failed", f"{err.__class__.__name__}: {err}")
            if stopped and outcome.status == "failed":
                outcome = dataclasses.replace(outcome, status="interrupted")
            outcomes.append((job, outcome))
            echo(f"[{i}/{len(jobs)}] {job.name}: {outcome.status}, {outcome.detail}")
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    return GridResult(outcomes, stopped[0] if stopped else None)


# ----- command line ---------------------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``experiment`` subcommand."""
    shipped = []
    for name in shipped_grids():
        shipped.append(f"{name}: {load_grid(name).get('description', '')}")
    p = sub.add_parser(
        "experiment", help="run a grid of training configurations (the paper's experiments)",
        description="Run every configuration of a grid (tasks x actors x codings x neurons), each as one "
        "`mdcsan train` process training all seeds into RUNS_DIR/NAME, e.g. runs/Hopper-v5_mdc-san_pop_dn. Run "
        "again, it skips finished runs, resumes unfinished ones and starts missing ones; a failing configuration "
        "does not stop the others. Ends with a summary; the exit status is 1 when a configuration failed.",
        epilog="Shipped grids (the paper's protocol: seeds 0-9, 1M steps, evaluation every 10k steps over 10 "
        "episodes, 10k random start steps): " + "; ".join(shipped) + ". A grid file is TOML: tasks = [...], "
        "actors = [...], optional codings = [...] and neurons = [...] (spiking actors only), and a [train] table "
        "of other `mdcsan train` settings (seeds, total_steps, eval_every, ...).")
    p.add_argument("grid", metavar="GRID", help=f"grid TOML file, or a shipped grid: {', '.join(shipped_grids())}")
    p.add_argument("--total-steps", type=int, metavar="N",
                   help="steps per seed instead of the grid's; evaluation every min(eval_every, N) steps")
    p.add_argument("--seeds", type=int, nargs="+", metavar="S", help="seeds instead of the grid's")
    p.add_argument("--seeds-per-run", type=int, metavar="K",
                   help="train each configuration's seeds as runs of at most K seeds (folders NAME_seedsA-B), one "
                   "process each; smaller processes train faster per seed on a CPU, and with --backend ray they run "
                   "side by side (on 2 cores: K = 5 for 10 seeds). mdcsan report pools the seeds again (default: "
                   "all seeds in one run)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), metavar="DIR",
                   help="folder of the run folders (default: runs)")
    p.add_argument("--dry-run", action="store_true",
                   help="print what each configuration needs and its `mdcsan train` command; run nothing")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: one configuration after another on this machine (default); ray: every configuration "
                   "as a task of a Ray cluster, concurrently (pip install 'mdcsan[ray]'; the runs folder must be on "
                   "storage every node sees)")
    p.add_argument("--address", metavar="ADDRESS",
                   help="with --backend ray: the Ray cluster to connect to (default: RAY_ADDRESS, else a new local "
                   "Ray instance)")
    p.add_argument("--cpus-per-task", type=int, default=1, metavar="N",
                   help="with --backend ray: CPUs each configuration asks for (default 1); cuda ones also get a GPU")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``mdcsan experiment`` from parsed arguments; returns the exit status."""
    grid = load_grid(args.grid)
    configurations = scale(expand_grid(grid), args.total_steps, args.seeds)
    jobs = plan(split_seeds(configurations, args.seeds_per_run), args.runs_dir)
    runs = f" as {len(jobs)} runs" if len(jobs) != len(configurations) else ""
    print(f"experiment {grid['name']}: {len(configurations)} configurations{runs} in {args.runs_dir}")
    if args.dry_run:
        for i, job in enumerate(jobs, 1):
            state = run_state(job.run_dir, job.configuration.train)
            print(f"[{i}/{len(jobs)}] {job.name}: {state.detail}")
            if state.action in RUNNABLE:
                print("    " + shlex.join(["mdcsan", "train", *job.train_args(state.action)]))
        return 0
    if args.backend == "ray":
        from .ray_backend import run_grid_ray

        result = run_grid_ray(jobs, args.address, args.cpus_per_task)
    else:
        result = run_grid(jobs)
    print(result.summary())
    return result.exit_status


# ----- helpers --------------------------------------------------------------------------------
def _names(grid: dict[str, Any], key: str, label: str, required: bool = False,
           allowed: Collection[str] | None = None) -> list[str]:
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


def _train_settings(table: Any, label: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise UserError(f"{label}: 'train' must be a table of `mdcsan train` settings")
    hints = typing.get_type_hints(TrainConfig)
    settings = {}
    for key, value in table.items():
        if key in AXIS_SETTINGS:
            raise UserError(f"{label}: '{key}' is set by the grid's tasks, actors, codings and neurons, not in [train]")
        if key not in hints:
            raise UserError(f"{label}: [train] has an unknown setting '{key}'; the settings are the flags of "
                            "`mdcsan train` with '_' for '-' (see mdcsan train --help)")
        hint = hints[key]
        if not _matches(value, hint):
            name = hint.__name__ if isinstance(hint, type) else str(hint)
            raise UserError(f"{label}: [train] {key} = {value!r} is not of type {name}")
        settings[key] = float(value) if hint in (float, float | None) else value
    return settings


def _matches(value: Any, hint: Any) -> bool:
    origin = typing.get_origin(hint)
    if origin in (types.UnionType, typing.Union):
        return any(_matches(value, h) for h in typing.get_args(hint))
    if origin is list:
        return isinstance(value, list) and all(_matches(v, typing.get_args(hint)[0]) for v in value)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, hint)


def _default_option(actor: str, option: str) -> str:
    """A spiking actor's default ``coding`` or ``neuron``: the first constructor in its class
    hierarchy that declares one."""
    for klass in ACTORS[actor].__mro__:
        if "__init__" in vars(klass):
            p = inspect.signature(klass.__init__).parameters.get(option)
            if p is not None and p.default is not inspect.Parameter.empty:
                return p.default
    raise ValueError(f"actor {actor} has no default {option}")


def _validate(c: Configuration, label: str) -> None:
    try:
        c.train.validate()
    except UserError as err:
        raise UserError(f"{label}, configuration {c.name}: {err}") from None


def _claim(path: Path) -> int | None:
    """An open file descriptor holding an exclusive lock on ``path`` (-1 where locks are not
    available), or None when another process holds it."""
    if fcntl is None:
        return -1
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def _relay(source: IO[bytes], target: IO[str]) -> str:
    """Copy ``source`` to ``target`` as it comes (progress bars included); the last 4000 characters."""
    decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")
    tail = ""
    while chunk := source.read1(4096):  # type: ignore[attr-defined]
        text = decoder.decode(chunk)
        target.write(text)
        target.flush()
        tail = (tail + text)[-4000:]
    return tail


def _last_line(text: str) -> str:
    lines = [line.strip() for line in re.split(r"[\r\n]+", text) if line.strip()]
    return lines[-1] if lines else ""


def trained(job: Job, state: RunState, seconds: float) -> Outcome:
    """The outcome of a training process of ``job`` that exited with status 0, started from ``state``."""
    total = job.configuration.train.total_steps
    how = f"resumed at step {state.step}, trained to step {total}" if state.step is not None else \
        f"trained {total} steps"
    return Outcome("ran", how, seconds)


def exit_reason(code: int, stderr_tail: str) -> str:
    """Why a training process failed: its exit status and the last line it wrote to stderr."""
    last = _last_line(stderr_tail)
    return f"exit status {code}" + (f": {last}" if last else "")


def _duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, s = divmod(round(seconds), 60)
    return f"{minutes} min {s} s" if minutes < 60 else f"{minutes // 60} h {minutes % 60} min"
