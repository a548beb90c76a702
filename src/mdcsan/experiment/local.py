"""The local runner: a grid's jobs one after another on this machine, each a ``mdcsan train``
subprocess (:class:`LocalBackend`), driven by :func:`run_grid` so that one failing configuration
does not stop the others."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
import types
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

from .jobs import GridResult, Job, Outcome, busy, settle, trained
from .process import claim_lock, exit_reason, relay
from .state import RUNNABLE, run_state


class Backend(Protocol):
    """Runs one job to its end (``run``), and stops the running one on request (``interrupt``,
    with the signal the grid received; the job should stop at a checkpoint)."""

    def run(self, job: Job) -> Outcome: ...

    def interrupt(self, signum: int) -> None: ...


class LocalBackend:
    """Runs each job as a ``python -m mdcsan.cli train`` subprocess on this machine, its output
    passed through. A lock on ``RUNS_DIR/.locks/NAME.lock``, held by the subprocess for its whole
    life, keeps two grids from training one configuration at once."""

    def __init__(self) -> None:
        self._proc: subprocess.Popen[bytes] | None = None

    def run(self, job: Job) -> Outcome:
        """Start, resume or skip ``job`` as its run folder needs (inspected under the lock)."""
        lock = claim_lock(job.lock_path)
        if lock is None:
            return busy(job)
        try:
            state, settled = settle(job)
            if settled is not None:
                return settled
            start = time.monotonic()
            self._proc = subprocess.Popen([sys.executable, "-m", "mdcsan.cli", "train", *job.train_args(state.action)],
                                          stderr=subprocess.PIPE, pass_fds=() if lock < 0 else (lock,))
            assert self._proc.stderr is not None
            tail = relay(self._proc.stderr, sys.stderr)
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


@dataclass(frozen=True)
class LocalRunner:
    """The :class:`~mdcsan.experiment.jobs.Runner` of ``--backend local``: :func:`run_grid` with a
    :class:`LocalBackend`."""

    def run_jobs(self, jobs: Sequence[Job], echo: Callable[[str], None] = print) -> GridResult:
        """Run the jobs one after another on this machine (see :func:`run_grid`)."""
        return run_grid(jobs, LocalBackend(), echo)
