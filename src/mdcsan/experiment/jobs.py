"""Jobs and their outcomes, shared by the runners: a :class:`Job` is a configuration bound to its
run folder (:func:`plan`), an :class:`Outcome` is what running it did, a :class:`GridResult` is
every job's outcome, and a :class:`Runner` runs a list of jobs to a :class:`GridResult`."""

from __future__ import annotations

import shlex
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

from ..config import train_flags
from .grid import Configuration
from .process import lock_owner
from .state import RUNNABLE, Action, RunState, run_state

#: What running a job did.
Status = Literal["ran", "skipped", "failed", "interrupted", "not run"]


@dataclass(frozen=True)
class Job:
    """A configuration bound to the folder holding its runs: the run folder is ``runs_dir / name``."""

    configuration: Configuration
    runs_dir: Path

    @property
    def name(self) -> str:
        """The configuration's run folder name."""
        return self.configuration.name

    @property
    def run_dir(self) -> Path:
        """The folder the job trains into."""
        return self.runs_dir / self.configuration.name

    @property
    def lock_path(self) -> Path:
        """The file locked while the job trains, ``RUNS_DIR/.locks/NAME.lock``: it keeps two grids
        from training one configuration at once."""
        return self.runs_dir / ".locks" / f"{self.configuration.name}.lock"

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
class Outcome:
    """What running a job did (``status``), why or how (``detail``), in how many seconds of wall
    time."""

    status: Status
    detail: str
    seconds: float = 0.0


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


class Runner(Protocol):
    """Runs a grid's jobs (on this machine, or as tasks of a cluster), telling each change of state
    through ``echo``, and gives every job's outcome. SIGINT or SIGTERM stops the grid: running jobs
    write a checkpoint and stop, jobs not started do not start."""

    def run_jobs(self, jobs: Sequence[Job], echo: Callable[[str], None] = print) -> GridResult: ...


def plan(configurations: Sequence[Configuration], runs_dir: Path) -> list[Job]:
    """Bind each configuration to its run folder under ``runs_dir``."""
    return [Job(c, Path(runs_dir)) for c in configurations]


def settle(job: Job) -> tuple[RunState, Outcome | None]:
    """The run folder's state (read under the job's lock), and the outcome when there is nothing to
    train: a finished run is skipped, one with conflicting settings fails."""
    state = run_state(job.run_dir, job.configuration.train)
    if state.action == "skip":
        return state, Outcome("skipped", state.detail)
    if state.action == "conflict":
        return state, Outcome("failed", state.detail)
    return state, None


def busy(job: Job) -> Outcome:
    """The outcome of ``job`` when another process holds its lock: it fails, naming the holder."""
    return Outcome("failed", f"busy: another process is training {job.run_dir}: {lock_owner(job.lock_path)} holds "
                   f"its lock {job.lock_path}")


def trained(job: Job, state: RunState, seconds: float) -> Outcome:
    """The outcome of a training process of ``job`` that exited with status 0, started from ``state``."""
    total = job.configuration.train.total_steps
    how = f"resumed at step {state.step}, trained to step {total}" if state.step is not None else \
        f"trained {total} steps"
    return Outcome("ran", how, seconds)


def _duration(seconds: float) -> str:
    """A wall time in words: seconds, minutes and seconds, or hours and minutes."""
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, s = divmod(round(seconds), 60)
    return f"{minutes} min {s} s" if minutes < 60 else f"{minutes // 60} h {minutes % 60} min"
