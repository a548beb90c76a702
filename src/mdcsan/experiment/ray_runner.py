"""``mdcsan experiment GRID --backend ray``: run a grid's configurations as tasks of a Ray cluster.

Each configuration is one Ray task asking for ``cpus_per_task`` CPUs (default 1), and one GPU when
its device is cuda; the tasks run concurrently, as many as the cluster has room for. A task runs
the command :class:`~mdcsan.experiment.local.LocalBackend` runs, ``mdcsan train`` in a subprocess
holding the configuration's lock in ``RUNS_DIR/.locks``, into the same run folder, so a grid may
be run by either backend, in turn, and ``mdcsan report`` cannot tell which ran it. Training
output is passed on through Ray's log forwarding, progress bars off; instead a status line, each
time a configuration changes state, says which are pending, running, done or failed.

Shared storage: every Ray node must see the runs folder at the same absolute path (one machine,
or a shared filesystem such as NFS), and have mdcsan installed. The driver writes a marker file
into ``RUNS_DIR/.ray`` before submitting any task; a task whose node cannot see it fails, saying
so, without training. Tasks run in the driver's working directory when their node has it, so
relative paths in the settings (``dn_theta``) mean what they mean locally.

Retries: the task itself decides, from its run folder as it finds it when it starts
(:func:`~mdcsan.experiment.state.run_state`), whether to start, resume or skip. A task whose Ray
worker dies (node lost, worker killed) is retried by Ray; one whose training process is killed by
a signal the grid did not send (the OOM killer, a preemption) raises :class:`Preempted`, which Ray
retries too. Either way the retry resumes from the last checkpoint, up to ``max_retries`` times.
A task that fails otherwise (its training process exits with an error, or the task raises) is not
retried: its configuration fails, the reason's last line in its outcome.
The training process dies with its worker (Linux: ``PR_SET_PDEATHSIG``), and a retry takes the
configuration's lock before it reads the run folder, so a retry never races an orphan for it: no
configuration trains twice at once.

Lost tasks and nodes: a running task that has not been heard from in :data:`LOST_S` seconds is
shown as pending again, in one line that names the configuration and the step its retry resumes
from (its checkpoint's, read from the run folder): its worker is gone, and Ray retries it when
there is room. When Ray declares a node dead (its raylet missed its health checks), a line says
so, and each configuration that was training there and not yet told lost is told so the same way.
The grid's own actor (:class:`GridControl`) lives on the driver's node, so that losing any other
node loses only the tasks running there. A grid that lost nodes or retried configurations ends
with a line counting them.

SIGINT or SIGTERM to the driver is passed to every running training process, which writes a
checkpoint and stops; tasks that had not started yet do nothing. Killing the driver outright
kills its tasks too (Ray ties them to it); running the grid again resumes them, and removes the
storage marker the killed driver left behind (:func:`remove_stale_markers`).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import types
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch

from ..errors import UserError
from .jobs import GridResult, Job, Outcome, busy, settle, trained
from .process import claim_lock, exit_reason, last_line, relay
from .state import run_state

#: How to get Ray.
INSTALL = "pip install -e '.[ray]' in the mdcsan checkout"
#: Retries of a configuration whose worker or training process was killed.
MAX_RETRIES = 3
#: The states the status lines count.
PROGRESS = ("pending", "running", "done", "failed")
#: Seconds between the driver's (and each task's) looks at the others.
POLL_S = 0.5
#: Seconds without word from a running task after which it is taken for lost.
LOST_S = 10.0
#: Seconds a task waits for its configuration's lock: a killed predecessor may still be exiting.
LOCK_WAIT_S = 30.0
#: The program of a task's training process (``python -c TRAIN_CHILD WORKER_PID ARGS...``):
#: ``mdcsan train ARGS``, first made to die with its parent, the task's Ray worker (Linux:
#: ``prctl(PR_SET_PDEATHSIG)``), before anything slow is imported.
TRAIN_CHILD = """\
import os, signal, sys
if sys.platform.startswith("linux"):
    import ctypes
    ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    if os.getppid() != int(sys.argv[1]):  # the worker died before that took effect
        sys.exit(128 + signal.SIGKILL)
sys.argv = ["mdcsan", "train", *sys.argv[2:]]
from mdcsan.cli import main
sys.exit(main(sys.argv[1:]))
"""

#: What a task reports: it started training (on the Ray node of the given ID), or its training
#: process was killed.
Event = tuple[int, Literal["running", "killed"], str, str]


class Preempted(Exception):
    """A training process killed by a signal that the grid did not send; Ray retries its task."""


class GridControl:
    """The Ray actor (asynchronous) shared by a grid's driver and its tasks: the tasks report
    (:meth:`report`) and show they are alive (:meth:`beat`), the driver reads both
    (:meth:`news`) and asks every task to stop (:meth:`stop`), which ends :meth:`stopped`.

    A task never waits on this actor: a task blocked in ``ray.get`` or ``ray.wait`` lends its CPUs
    to the next pending task, which would train two configurations on one CPU. So a task calls it
    without waiting for an answer, and learns of a stop from the future of the one ``stopped()``
    call the driver made (``ObjectRef.future()``, which does not block)."""

    def __init__(self) -> None:
        self._events: list[Event] = []
        self._beats: dict[int, float] = {}
        self._stop = asyncio.Event()
        self._signum = 0

    async def report(self, index: int, kind: Literal["running", "killed"], detail: str, node: str) -> None:
        """Task ``index``, on the Ray node ``node`` (its ID), started training (``running``:
        ``detail`` says where and how), or its training process was killed (``killed``: ``detail``
        says how)."""
        self._events.append((index, kind, detail, node))
        if kind == "running":
            self._beats[index] = time.monotonic()
        else:
            self._beats.pop(index, None)

    async def beat(self, index: int) -> None:
        """Task ``index`` is still training."""
        self._beats[index] = time.monotonic()

    async def news(self, start: int) -> tuple[list[Event], list[int]]:
        """The reports from the ``start``-th on, and the training tasks not heard from in
        :data:`LOST_S` seconds."""
        now = time.monotonic()
        return self._events[start:], [i for i, t in self._beats.items() if now - t > LOST_S]

    async def stop(self, signum: int) -> None:
        """Ask every task to stop with ``signum`` (the first request stands)."""
        if not self._stop.is_set():
            self._signum = signum
            self._stop.set()

    async def stopped(self) -> int:
        """The signal the tasks are to stop with, once :meth:`stop` gives one."""
        await self._stop.wait()
        return self._signum


def require_ray() -> types.ModuleType:
    """The ``ray`` module; :class:`UserError` saying how to install it when it is missing."""
    try:
        import ray
    except ImportError:
        raise UserError(f"--backend ray needs Ray, which is not installed: {INSTALL}") from None
    return ray


def task_resources(job: Job, cpus_per_task: int) -> dict[str, int]:
    """What the task of ``job`` asks Ray for: ``cpus_per_task`` CPUs, and a GPU on cuda."""
    cuda = torch.device(job.configuration.train.device).type == "cuda"
    return {"num_cpus": cpus_per_task, "num_gpus": int(cuda)}


def marker_problem(marker: Path) -> str | None:
    """Why this node cannot train into the runs folder holding ``marker`` (the file the driver
    wrote in ``RUNS_DIR/.ray``), or None when it sees it."""
    if marker.is_file():
        return None
    runs_dir = marker.parent.parent
    return (f"the Ray node {socket.gethostname()} cannot see {marker}, which the grid wrote: the ray backend "
            f"needs the runs folder {runs_dir} on storage that every Ray node sees at that path (one machine, or "
            "a shared filesystem such as NFS); give --runs-dir such a folder")


def train_task(job: Job, index: int, control: Any, stopped: list[Any], marker: Path, cwd: str) -> Outcome:
    """The Ray task of the ``index``-th configuration: start, resume or skip ``job`` as its run
    folder needs when the task starts, in a ``mdcsan train`` subprocess run in ``cwd`` (when this
    node has it) that stops, with a checkpoint, once ``stopped[0]`` (the reference of the driver's
    :meth:`GridControl.stopped` call; in a list, so that Ray passes it on rather than waiting for
    it) is ready. Tells the ``control`` actor when it trains.

    Raises:
        Preempted: the training process was killed by a signal the grid did not send.
    """
    stop = stopped[0].future()
    node = require_ray().get_runtime_context().get_node_id()
    problem = marker_problem(marker)
    if problem is not None:
        return Outcome("failed", problem)
    if concurrent.futures.wait([stop], timeout=POLL_S).done:  # a stop made before: known in milliseconds
        return Outcome("not run", "the grid was stopped before it")
    deadline = time.monotonic() + LOCK_WAIT_S
    while (lock := claim_lock(job.lock_path)) is None and time.monotonic() < deadline:
        time.sleep(POLL_S)
    if lock is None:
        return busy(job)
    try:
        state, settled = settle(job)
        if settled is not None:
            return settled
        where = f"on {socket.gethostname()} (node {node[:8]}, pid {os.getpid()}): {state.detail} in {job.run_dir}"
        control.report.remote(index, "running", where, node)
        start = time.monotonic()
        proc = subprocess.Popen([sys.executable, "-c", TRAIN_CHILD, str(os.getpid()), *job.train_args(state.action)],
                                stderr=subprocess.PIPE, pass_fds=() if lock < 0 else (lock,),
                                cwd=cwd if os.path.isdir(cwd) else None)
        stderr = proc.stderr
        assert stderr is not None
        tail: list[str] = []
        relaying = threading.Thread(target=lambda: tail.append(relay(stderr, sys.stderr)), daemon=True)
        relaying.start()
        sent = None
        while True:
            try:
                code = proc.wait(timeout=POLL_S)
                break
            except subprocess.TimeoutExpired:
                control.beat.remote(index)
                if sent is None and stop.done():
                    sent = stop.result()
                    proc.send_signal(sent)
        relaying.join()
    finally:
        if lock >= 0:
            os.close(lock)
    seconds = time.monotonic() - start
    if code == 0:
        return trained(job, state, seconds)
    why = exit_reason(code, tail[0] if tail else "")
    if sent is not None:
        return Outcome("interrupted", why, seconds)
    if code < 0 or code >= 128:
        why = f"the training process was killed ({why})"
        control.report.remote(index, "killed", why, node)
        raise Preempted(why)
    return Outcome("failed", why, seconds)


def check_cpus_per_task(cpus_per_task: int) -> None:
    """Raise :class:`UserError` unless each configuration may ask for ``cpus_per_task`` CPUs (at least 1)."""
    if cpus_per_task < 1:
        raise UserError(f"--cpus-per-task must be at least 1, got {cpus_per_task}")


def run_grid_ray(jobs: Sequence[Job], address: str | None = None, cpus_per_task: int = 1,
                 max_retries: int = MAX_RETRIES, echo: Callable[[str], None] = print) -> GridResult:
    """Run the jobs as concurrent Ray tasks (see the module's documentation), reporting each change
    of state through ``echo``. Uses the Ray instance this process is connected to, else connects
    to ``address`` (default: ``RAY_ADDRESS``, else a new local instance, shut down at the end).

    Raises:
        UserError: Ray is not installed, the cluster cannot be reached, or ``cpus_per_task < 1``.
    """
    check_cpus_per_task(cpus_per_task)
    ray = require_ray()
    connect = not ray.is_initialized()
    if connect:
        try:
            ray.init(address=address)
        except ConnectionError as err:
            raise UserError(f"cannot reach the Ray cluster at {address}: {err}") from None
    try:
        return _drive(ray, jobs, cpus_per_task, max_retries, echo)
    finally:
        if connect:
            ray.shutdown()


@dataclass(frozen=True)
class RayRunner:
    """The :class:`~mdcsan.experiment.jobs.Runner` of ``--backend ray``: :func:`run_grid_ray` on
    the cluster at ``address``, each task asking for ``cpus_per_task`` CPUs."""

    address: str | None = None
    cpus_per_task: int = 1
    max_retries: int = MAX_RETRIES

    def __post_init__(self) -> None:
        check_cpus_per_task(self.cpus_per_task)  # before Ray is imported or any job planned

    def run_jobs(self, jobs: Sequence[Job], echo: Callable[[str], None] = print) -> GridResult:
        """Run the jobs as concurrent Ray tasks (see :func:`run_grid_ray`)."""
        return run_grid_ray(jobs, self.address, self.cpus_per_task, self.max_retries, echo)


class _Progress:
    """What the driver knows of each job: its state (one of :data:`PROGRESS`), how many times it
    started training and on which Ray node last, its outcome once it has one; every change is told
    through ``echo``."""

    def __init__(self, jobs: Sequence[Job], max_retries: int, echo: Callable[[str], None]) -> None:
        self.jobs, self.max_retries, self.echo = jobs, max_retries, echo
        self.states = ["pending"] * len(jobs)
        self.attempts = [0] * len(jobs)
        self.nodes = [""] * len(jobs)
        self.outcomes: list[Outcome | None] = [None] * len(jobs)
        self.lost: set[int] = set()
        self.dead: set[str] = set()

    def counts(self) -> str:
        """How many jobs are in each state, e.g. ``pending 1, running 2, done 0, failed 0``."""
        return ", ".join(f"{s} {self.states.count(s)}" for s in PROGRESS)

    def tell(self, i: int, state: str, what: str) -> None:
        """Job ``i`` is now in ``state``: say so, ``what`` happened, and the counts."""
        self.states[i] = state
        self.echo(f"[{i + 1}/{len(self.jobs)}] {self.jobs[i].name}: {what}  ({self.counts()})")

    def resumes_from(self, i: int) -> str:
        """Where the next attempt of job ``i`` starts, read from its run folder: the step of its
        checkpoint."""
        job = self.jobs[i]
        step = run_state(job.run_dir, job.configuration.train).step
        if step is None:
            return "starts again from step 0 (no checkpoint yet)"
        return f"resumes from step {step} of {job.configuration.train.total_steps}"

    def event(self, i: int, kind: str, detail: str, node: str) -> None:
        """Task ``i`` reported ``kind`` from the Ray node ``node`` (see :meth:`GridControl.report`)."""
        if self.outcomes[i] is not None:  # a report that came after the task's end
            return
        self.lost.discard(i)
        if kind == "running":
            self.attempts[i] += 1
            self.nodes[i] = node
            again = f" again (attempt {self.attempts[i]})" if self.attempts[i] > 1 else ""
            self.tell(i, "running", f"running{again} {detail}")
        else:
            retry = "pending a retry from its checkpoint" if self.attempts[i] <= self.max_retries else "no retry left"
            self.tell(i, "pending", f"{detail}; {retry}")

    def quiet(self, silent: Sequence[int]) -> None:
        """The training tasks ``silent`` have not been heard from in :data:`LOST_S` seconds."""
        for i in set(silent) - self.lost:
            if self.outcomes[i] is None and self.states[i] == "running":
                self.lost.add(i)
                self.tell(i, "pending", f"no word from its Ray worker (node {self.nodes[i][:8]}) in {LOST_S:g} s: "
                          f"lost; {self.resumes_from(i)} when Ray retries it")
        for i in self.lost - set(silent):
            if self.nodes[i] in self.dead:  # silent no more because its node's death ended its beats
                continue
            self.lost.discard(i)
            if self.outcomes[i] is None:
                self.tell(i, "running", "running: heard from again")

    def node_lost(self, node: str, address: str, why: str) -> None:
        """The Ray node ``node`` (its ID, at ``address``) is dead, for the reason ``why``: the jobs
        training there are lost, each told once with where it resumes."""
        self.dead.add(node)
        self.echo(f"ray: node {node[:8]} ({address}) is dead: {why}; Ray retries its tasks on the other nodes")
        for i in range(len(self.jobs)):
            if self.nodes[i] == node and self.outcomes[i] is None and self.states[i] == "running":
                self.lost.add(i)
                self.tell(i, "pending", f"lost with its Ray node {node[:8]}: {self.resumes_from(i)} when Ray "
                          "retries it")

    def finish(self, i: int, outcome: Outcome) -> None:
        """Job ``i`` ended with ``outcome``; one that trained more than once says on which attempt."""
        if self.attempts[i] > 1 and outcome.status == "ran":
            outcome = dataclasses.replace(outcome, detail=f"{outcome.detail} (attempt {self.attempts[i]})")
        self.outcomes[i] = outcome
        state = "done" if outcome.status in ("ran", "skipped") else "failed"
        self.tell(i, state, f"{outcome.status}, {outcome.detail}")

    def faults(self) -> str | None:
        """The nodes lost and the jobs that trained more than once, in one line; None when neither."""
        parts = []
        if self.dead:
            parts.append(f"Ray nodes lost: {len(self.dead)} ({', '.join(sorted(n[:8] for n in self.dead))})")
        again = sum(a > 1 for a in self.attempts)
        if again:
            parts.append(f"configurations that trained again from their checkpoints: {again}")
        return "ray: during the grid, " + "; ".join(parts) if parts else None


def remove_stale_markers(folder: Path) -> None:
    """Remove the storage markers in ``folder`` (``RUNS_DIR/.ray``) of grids whose driver ran on
    this host and is gone: a driver killed outright cannot remove its own."""
    host = socket.gethostname()
    for marker in folder.glob("grid-*"):
        try:
            owner, pid = marker.read_text().split()
            if owner == host:
                os.kill(int(pid), 0)
        except ProcessLookupError:
            marker.unlink(missing_ok=True)
        except (OSError, ValueError):  # unreadable, or a driver of another user: not ours to judge
            continue


def _drive(ray: types.ModuleType, jobs: Sequence[Job], cpus_per_task: int, max_retries: int,
           echo: Callable[[str], None]) -> GridResult:
    """Submit one task per job, tell each change of state (a node's death included), gather the
    outcomes."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    progress = _Progress(jobs, max_retries, echo)
    markers = {}
    for runs_dir in {job.runs_dir.absolute() for job in jobs}:
        markers[runs_dir] = runs_dir / ".ray" / f"grid-{uuid.uuid4().hex}"
        markers[runs_dir].parent.mkdir(parents=True, exist_ok=True)
        remove_stale_markers(markers[runs_dir].parent)
        markers[runs_dir].write_text(f"{socket.gethostname()} {os.getpid()}\n")
    stopped: list[int] = []

    def on_signal(signum: int, frame: types.FrameType | None) -> None:
        stopped.append(signum)

    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        resources = ray.cluster_resources()
        each = f"{cpus_per_task} CPU" + "s" * (cpus_per_task > 1)
        nodes = ray.nodes()
        dead_before = {node["NodeID"] for node in nodes if not node["Alive"]}
        alive = len(nodes) - len(dead_before)
        echo(f"ray: {len(jobs)} configurations, {each} each (and a GPU on cuda), on a cluster of "
             f"{resources.get('CPU', 0):g} CPUs and {resources.get('GPU', 0):g} GPUs on {alive} node"
             + "s" * (alive != 1))
        # on the driver's node, so that losing another node loses none of the grid's own state
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        control = ray.remote(num_cpus=0, scheduling_strategy=here)(GridControl).remote()
        stopped_ref = control.stopped.remote()
        task = ray.remote(train_task)
        waiting = {}
        for i, job in enumerate(jobs):
            asks = task_resources(job, cpus_per_task)
            missing = _no_room(ray, asks)
            if missing:
                progress.finish(i, Outcome("failed", missing))
                continue
            train = job.configuration.train
            # no progress bars through Ray's log forwarding; on cuda, Ray shows the task only its own GPU
            train = dataclasses.replace(train, progress=False, device="cuda" if asks["num_gpus"] else train.device)
            there = Job(dataclasses.replace(job.configuration, train=train), job.runs_dir.absolute())
            ref = task.options(**asks, max_retries=max_retries, retry_exceptions=[Preempted], name=job.name).remote(
                there, i, control, [stopped_ref], markers[there.runs_dir], os.getcwd())
            waiting[ref] = i
        echo(f"ray: {len(waiting)} tasks submitted  ({progress.counts()})")
        cursor, stop_sent = 0, False
        while waiting:
            ray.wait(list(waiting), num_returns=1, timeout=POLL_S)
            if stopped and not stop_sent:
                control.stop.remote(stopped[0])
                stop_sent = True
                echo(f"ray: stopping on {signal.Signals(stopped[0]).name}: running configurations write a "
                     "checkpoint and stop, pending ones do not start")
            events, silent = ray.get(control.news.remote(cursor))
            cursor += len(events)
            # the tasks that ended before these reports first: a task starts on the CPUs another freed
            ready, _ = ray.wait(list(waiting), num_returns=len(waiting), timeout=0)
            for ref in ready:
                i = waiting.pop(ref)
                outcome = _outcome(ray, ref, progress.attempts[i])
                if stopped and outcome.status == "failed":
                    outcome = dataclasses.replace(outcome, status="interrupted")
                progress.finish(i, outcome)
            for event in events:
                progress.event(*event)
            for node in ray.nodes():
                if not node["Alive"] and node["NodeID"] not in dead_before | progress.dead:
                    progress.node_lost(node["NodeID"], node.get("NodeManagerAddress", "?"),
                                       node.get("DeathReasonMessage") or "no reason given")
            progress.quiet(silent)
        faults = progress.faults()
        if faults:
            echo(faults)
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
        for marker in markers.values():
            marker.unlink(missing_ok=True)
    outcomes = [(job, o) for job, o in zip(jobs, progress.outcomes, strict=True) if o is not None]  # all, by now
    return GridResult(outcomes, stopped[0] if stopped else None)


def _no_room(ray: types.ModuleType, asks: dict[str, int]) -> str | None:
    """Why no node of the cluster (as it is now) can ever run a task asking for ``asks``, or None."""
    nodes = [node["Resources"] for node in ray.nodes() if node["Alive"]]
    if any(r.get("CPU", 0) >= asks["num_cpus"] and r.get("GPU", 0) >= asks["num_gpus"] for r in nodes):
        return None
    cpus = f"{asks['num_cpus']} CPU" + "s" * (asks["num_cpus"] > 1)
    if asks["num_gpus"]:
        return f"no node of the Ray cluster has a GPU and {cpus}: use device cpu, or a cluster with GPUs"
    return f"no node of the Ray cluster has {cpus}: lower --cpus-per-task"


def _outcome(ray: types.ModuleType, ref: Any, attempts: int) -> Outcome:
    """The outcome of a finished task: what it returned, or what its last attempt died of."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as err:
        if isinstance(err.cause, Preempted):
            return Outcome("interrupted", f"{err.cause}, {attempts} times; its checkpoint is kept: run the grid again")
        return Outcome("failed", f"the task raised {last_line(str(err))}")
    except ray.exceptions.RayError as err:
        return Outcome("interrupted", f"the Ray worker was lost, {attempts} times ({err.__class__.__name__}); its "
                       "checkpoint is kept: run the grid again")
