"""A grid on a real two-node Ray cluster on this machine, first a node and then the driver lost
midway, checked against the local backend and timed.

    python benchmarks/ray_cluster.py > benchmarks/results/ray/ray-cluster-DATE.txt

Two ``ray start`` nodes of 1 CPU each (two raylets, their own temporary folders and ports, nothing
shared with another Ray instance of this machine) make the cluster; the runs folder is a local
folder, which both nodes see. The grid (``GRID``: four Pendulum-v1 configurations, two seeds,
``--total-steps`` steps, a checkpoint every ``--checkpoint-every``) runs three times, each time
through ``mdcsan experiment GRID --backend ray --address auto`` (``RAY_ADDRESS`` naming the head):

1. with the local backend, for the results every other run must give;
2. node loss: once a configuration training on the second node has passed a checkpoint, every
   process of that node (its ``ray start``, raylet, agents, workers and their training processes)
   is killed at once, as a machine that dies;
3. driver loss: on a new second node, the driver (the ``mdcsan experiment`` process on the head)
   is killed with SIGKILL once a configuration has passed a checkpoint, and the same command is
   started again.

It checks that each grid finishes; that every run folder's evaluations and progress logs equal the
local backend's, value for value (times aside); that the runs killed resumed from their
checkpoints (their ``log.txt``); that no configuration ever had two training processes at once
(the machine's processes are sampled every 0.25 s); that no lock is left held and no storage marker left
behind; and that no training process outlives its grid. It prints what each driver said, then the
figures: how long the cluster took to start, to tell the loss, to declare the node dead and to
resume the configuration elsewhere, the steps trained again, and each grid's wall time. The exit
status is 1 when a check failed. Every process it starts is its own, and stopped at the end.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from mdcsan.checkpoint import checkpoint_step
from mdcsan.experiment import claim_lock, expand_grid, load_grid
from mdcsan.experiment.ray_runner import TRAIN_CHILD
from mdcsan.runs import read_csv

GRID = """\
description = "benchmarks/ray_cluster.py: four short Pendulum-v1 configurations"
tasks = ["Pendulum-v1"]
actors = ["dan", "pop-dan"]
pop_outputs = ["relu", "linear", "sigmoid"]

[train]
seeds = [0, 1]
total_steps = {total_steps}
eval_every = {checkpoint_every}
eval_episodes = 1
start_steps = 50
batch_size = 32
buffer_size = 1000
log_every = 20
checkpoint_every = {checkpoint_every}
progress = false
"""
#: Ray's terminal colour codes, dropped from the drivers' output.
COLOURS = r"\x1b\[[0-9;]*m"
#: Seconds between two looks at the machine's processes: a configuration trained twice at once
#: would show for many of them.
SAMPLE_S = 0.25
#: The niceness of the Ray workers, and so of the training processes (Ray's default, 15, would leave
#: them next to nothing beside the machine's other work).
WORKER_NICENESS = 0
#: Columns of the logs that hold times, the only ones that may differ between two runs.
TIMES = {"evaluations.csv": "wall_s", "progress.csv": "steps_per_s"}


def free_port() -> int:
    """A TCP port free on this machine now."""
    with socket.socket() as s:
        s.bind(("", 0))
        return s.getsockname()[1]


def processes() -> dict[int, tuple[int, list[str]]]:
    """Every process of this machine: ``{pid: (parent pid, argv)}``."""
    found = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().decode(errors="replace").split("\0")
            with open(f"/proc/{pid}/status") as f:
                parent = next(int(line.split()[1]) for line in f if line.startswith("PPid:"))
        except (OSError, StopIteration):  # ended meanwhile
            continue
        found[int(pid)] = (parent, argv)
    return found


def descendants(root: int, table: dict[int, tuple[int, list[str]]]) -> set[int]:
    """The processes below ``root`` in ``table`` (:func:`processes`)."""
    children: dict[int, list[int]] = {}
    for pid, (parent, _) in table.items():
        children.setdefault(parent, []).append(pid)
    out, todo = set(), [root]
    while todo:
        for child in children.get(todo.pop(), []):
            out.add(child)
            todo.append(child)
    return out


def training(table: dict[int, tuple[int, list[str]]]) -> dict[int, str]:
    """``{pid: run folder}`` of each process a Ray task trains in (not of their children between
    fork and exec, which show their parent's command line)."""
    found = {pid: argv for pid, (_, argv) in table.items() if TRAIN_CHILD in argv}
    out = {}
    for pid, argv in found.items():
        if table[pid][0] in found:
            continue
        flag = "--resume" if "--resume" in argv else "--run-dir"
        out[pid] = argv[argv.index(flag) + 1]
    return out


class Node:
    """One ``ray start --block`` of 1 CPU, in its own session, its own temporary folder and ports."""

    def __init__(self, name: str, temp: Path, address: str | None, log: Path) -> None:
        ports = ["--dashboard-agent-listen-port", str(free_port()), "--metrics-export-port", str(free_port()),
                 "--runtime-env-agent-port", str(free_port()), "--node-manager-port", str(free_port()),
                 "--object-manager-port", str(free_port())]
        if address is None:
            self.port = free_port()
            where = ["--head", "--port", str(self.port), "--include-dashboard", "false",
                     "--dashboard-port", str(free_port())]
        else:
            where = ["--address", address]
        self.name = name
        self.started = time.monotonic()
        ray = str(Path(sys.executable).with_name("ray"))
        self.proc = subprocess.Popen(
            [ray, "start", "--block", *where, "--num-cpus", "1", "--object-store-memory", str(100 * 2**20),
             "--temp-dir", str(temp / name), "--disable-usage-stats", *ports],
            stdout=open(log, "w"), stderr=subprocess.STDOUT, start_new_session=True,
            env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_worker_niceness": str(WORKER_NICENESS)})

    def kill(self) -> int:
        """Kill every process of the node at once (frozen first, so that none reacts to the
        others' deaths); how many there were."""
        frozen: set[int] = set()
        while True:  # until no process forked between two looks
            table = processes()
            now = ({self.proc.pid} | descendants(self.proc.pid, table)) - frozen
            if not now:
                break
            for pid in now:
                try:
                    os.kill(pid, signal.SIGSTOP)
                except ProcessLookupError:
                    pass
            frozen |= now
        for pid in frozen:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.proc.wait()
        return len(frozen)


@dataclass
class Driver:
    """One ``mdcsan experiment`` process; its output lines with the time each came."""

    argv: list[str]
    env: dict[str, str]
    lines: list[tuple[float, str]] = field(default_factory=list)

    def start(self) -> None:
        self.started = time.monotonic()
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env=self.env, bufsize=1)
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append((time.monotonic(), line.rstrip("\n")))

    def wait(self, timeout: float) -> int:
        code = self.proc.wait(timeout=timeout)
        self.reader.join()
        self.ended = time.monotonic()
        return code

    def first(self, text: str, after: float = 0.0) -> float | None:
        """When the first line holding ``text`` came, from ``after`` on."""
        return next((t for t, line in self.lines if t >= after and text in line), None)


class Watch(threading.Thread):
    """Samples the training processes every :data:`SAMPLE_S`: each run folder's processes at once
    (``overlaps``: a folder seen with two), and which ran below the node ``node``'s process."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.done = threading.Event()
        self.overlaps: list[tuple[str, list[int]]] = []
        self.now: dict[int, str] = {}
        self.table: dict[int, tuple[int, list[str]]] = {}

    def run(self) -> None:
        while not self.done.wait(SAMPLE_S):
            self.table = processes()
            self.now = training(self.table)
            folders: dict[str, list[int]] = {}
            for pid, folder in self.now.items():
                folders.setdefault(folder, []).append(pid)
            self.overlaps += [(f, pids) for f, pids in folders.items() if len(pids) > 1]

    def on(self, node: Node) -> dict[int, str]:
        """The training processes running on ``node`` at the last look."""
        below = descendants(node.proc.pid, self.table)
        return {pid: folder for pid, folder in self.now.items() if pid in below}


def last_step(run_dir: Path) -> int:
    """The step of the last row of the run's progress log (0 before the first)."""
    rows = read_csv(run_dir / "progress.csv") if (run_dir / "progress.csv").is_file() else []
    return max((int(r["step"]) for r in rows), default=0)


def resume_step(run_dir: Path) -> int:
    """The step of the run's checkpoint (0 before the first): where a resume starts."""
    try:
        return checkpoint_step(run_dir) or 0
    except (OSError, RuntimeError):  # replaced while read: the next look reads the new one
        return 0


def note(text: str) -> None:
    """Say how far the script has come, on stderr."""
    print(f"{time.strftime('%H:%M:%S')} {text}", file=sys.stderr, flush=True)


def wait_for(what: str, test, timeout: float) -> object:
    """Poll ``test()`` every :data:`SAMPLE_S` until it gives something true; raise after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not (value := test()):
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {what} in {timeout:g} s")
        time.sleep(SAMPLE_S)
    return value


def compare(runs: Path, local: Path, names: list[str], failures: list[str]) -> None:
    """Each run's logs equal the local backend's, times aside; no lock held, no marker left."""
    for name in names:
        for log, times in TIMES.items():
            ours = [{k: v for k, v in r.items() if k != times} for r in read_csv(runs / name / log)]
            theirs = [{k: v for k, v in r.items() if k != times} for r in read_csv(local / name / log)]
            if ours != theirs:
                failures.append(f"{runs.name}/{name}/{log} differs from the local backend's")
        fd = claim_lock(runs / ".locks" / f"{name}.lock")
        if fd is None:
            failures.append(f"{runs.name}: the lock of {name} is still held")
        elif fd >= 0:
            os.close(fd)
    left = sorted(p.name for p in (runs / ".ray").iterdir())
    if left:
        failures.append(f"{runs.name}: storage markers left behind: {left}")
    running = sorted(f for f in training(processes()).values() if Path(f).parent == runs)
    if running:
        failures.append(f"{runs.name}: training processes outlived their grid: {running}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--total-steps", type=int, default=800, help="steps per seed (default 800)")
    parser.add_argument("--checkpoint-every", type=int, default=200,
                        help="steps between checkpoints and evaluations (default 200)")
    parser.add_argument("--out", type=Path, help="folder for the grid, runs and logs (default: a temporary "
                        "folder, removed at the end)")
    args = parser.parse_args()
    import ray  # the ray extra

    # stdout is the report alone: what else writes there (Ray's own messages to this process) goes to stderr
    report = os.fdopen(os.dup(sys.stdout.fileno()), "w")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False,
                            cwd=Path(__file__).parent).stdout.strip() or "unknown"
    when = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
    header = (f"# benchmarks/ray_cluster.py, {when} UTC, commit {commit}, Ray {ray.__version__}, "
              f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the start, Ray workers at niceness "
              f"{WORKER_NICENESS}; --total-steps {args.total_steps} --checkpoint-every {args.checkpoint_every}; "
              "OUT: the folder of the grid and its runs")
    # short: Ray's socket paths under the temporary folders must stay under 108 characters
    temp = Path(tempfile.mkdtemp(prefix="mdcsan-ray-", dir="/tmp"))
    out = (args.out or temp).absolute()
    out.mkdir(parents=True, exist_ok=True)
    grid = out / "grid.toml"
    grid.write_text(GRID.format(total_steps=args.total_steps, checkpoint_every=args.checkpoint_every))
    names = [c.name for c in expand_grid(load_grid(grid))]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    figures: list[str] = []
    failures: list[str] = []
    drivers: list[tuple[str, Driver]] = []
    nodes: list[Node] = []
    watch = Watch()

    def experiment(title: str, runs: str, *extra: str) -> Driver:
        """Start ``mdcsan experiment`` on the grid into ``out/runs``, its output shown as ``title``."""
        driver = Driver([sys.executable, "-m", "mdcsan.cli", "experiment", str(grid), "--runs-dir", str(out / runs),
                         *extra], dict(env))
        driver.start()
        drivers.append((title, driver))
        return driver

    try:
        note("the local backend's grid")
        local = experiment("local backend", "local")
        if local.wait(timeout=3600) != 0:
            failures.append("the local backend's grid failed")
        figures.append(f"local backend, the 4 configurations one after another: {local.ended - local.started:.0f} s")

        head = Node("head", temp, None, out / "head.log")
        nodes.append(head)
        address = f"{ray.util.get_node_ip_address()}:{head.port}"
        env["RAY_ADDRESS"] = address
        second = Node("node2", temp, address, out / "node2.log")
        nodes.append(second)
        wait_for("head node", lambda: connect(ray, address), 300)
        wait_for("two-node cluster", lambda: sum(n["Alive"] for n in ray.nodes()) >= 2, 300)
        figures.append(f"cluster of 2 nodes up (two `ray start`): {time.monotonic() - head.started:.1f} s")
        watch.start()
        note("the cluster is up; the grid that loses a node")

        # 2. node loss
        ray_args = ("--backend", "ray", "--address", "auto")
        grid_a = experiment("node loss", "node-loss", *ray_args)
        runs_a = out / "node-loss"

        def passed_checkpoint() -> tuple[int, Path] | None:
            for pid, folder in watch.on(second).items():
                run = Path(folder)
                if last_step(run) > args.checkpoint_every and last_step(run) > resume_step(run) > 0:
                    return pid, run
            return None

        _, victim = wait_for("configuration past a checkpoint on the second node", passed_checkpoint, 1800)
        killed_at = time.monotonic()
        count = second.kill()
        # read once its processes are dead: the rows and the checkpoint it left
        at_kill, resume_at = last_step(victim), resume_step(victim)
        note(f"the second node killed, {victim.name} at step {at_kill}")
        code = grid_a.wait(timeout=3600)
        if code != 0:
            failures.append(f"the grid that lost a node exited with status {code}")
        name = victim.name
        told = grid_a.first(f"{name}: no word from", killed_at) or grid_a.first(f"{name}: lost with", killed_at)
        ray_knew = grid_a.first("Task train_task failed", killed_at)
        dead = grid_a.first("ray: node ", killed_at)
        again = grid_a.first(f"{name}: running again", killed_at)
        if f"resumed at step {resume_at}" not in (victim / "log.txt").read_text():
            failures.append(f"{name} did not resume from its checkpoint at step {resume_at}")
        if not grid_a.first("ran 4, skipped 0, failed 0, interrupted 0, not run 0"):
            failures.append("the grid that lost a node did not run all 4 configurations")
        compare(runs_a, out / "local", names, failures)

        def after(t: float | None) -> str:
            return f"{t - killed_at:.1f} s after the kill" if t is not None else "never"

        figures += [
            f"node loss: {count} processes of the second node killed at once while {name} trained there: its last "
            f"progress row at step {at_kill}, its checkpoint at step {resume_at}",
            f"  Ray's own message that the task failed (Ray retries it): {after(ray_knew)}",
            f"  the driver's line that the configuration is lost, and where it resumes: {after(told)}",
            f"  the driver's line that Ray declared the node dead: {after(dead)}",
            f"  the configuration training again, on the head: {after(again)} (Ray queues the retry behind the "
            "configurations pending before it)",
            f"  runs resumed: 1 ({name}, from step {resume_at}); steps trained again: {at_kill - resume_at} per seed "
            f"(at least: the kill came after the row of step {at_kill}, before the next)",
            f"  grid wall time: {grid_a.ended - grid_a.started:.0f} s",
        ]

        # 3. driver loss, on a new second node
        third = Node("node3", temp, address, out / "node3.log")
        nodes.append(third)
        wait_for("new second node", lambda: sum(n["Alive"] for n in ray.nodes()) >= 2, 300)
        runs_b = out / "driver-loss"
        note("the grid that loses its driver")
        grid_b = experiment("driver loss, the driver killed", "driver-loss", *ray_args)

        def mine() -> set[Path]:
            return {Path(f) for f in watch.now.values() if Path(f).parent == runs_b}

        wait_for("configuration past a checkpoint",
                 lambda: any(last_step(r) > resume_step(r) > 0 for r in mine()), 1800)
        killed_runs = mine()
        grid_b.proc.kill()
        killed_at = time.monotonic()
        note("the driver killed")
        grid_b.wait(timeout=60)
        wait_for("end of the killed driver's training processes",
                 lambda: not any(Path(f).parent == runs_b for f in training(processes()).values()), 300)
        gone = time.monotonic() - killed_at
        steps_at_kill = {r: last_step(r) for r in killed_runs}
        checkpoints = {r: resume_step(r) for r in killed_runs}
        note("the driver's training processes are gone; the command again")
        again_b = experiment("driver loss, the command started again", "driver-loss", *ray_args)
        code = again_b.wait(timeout=3600)
        if code != 0:
            failures.append(f"the grid started again after its driver's loss exited with status {code}")
        resumed = sorted(r for r in killed_runs if checkpoints[r])
        for run in resumed:
            if f"resumed at step {checkpoints[run]}" not in (run / "log.txt").read_text():
                failures.append(f"{run.name} did not resume from its checkpoint at step {checkpoints[run]}")
        compare(runs_b, out / "local", names, failures)
        summary = next((line for _, line in again_b.lines if line.startswith("experiment summary")), "none")
        figures += [
            f"driver loss: SIGKILL to `mdcsan experiment` while {len(killed_runs)} configurations trained",
            f"  their training processes all gone {gone:.1f} s after the kill (Ray ends a dead driver's tasks)",
            f"  the command started again: {summary.removeprefix('experiment summary: ')}",
            f"  runs resumed: {len(resumed)} (" + ", ".join(f"{r.name} from step {checkpoints[r]}" for r in resumed)
            + "); steps trained again per seed (at least): "
            + ", ".join(f"{r.name} {steps_at_kill[r] - checkpoints[r]}" for r in sorted(killed_runs)),
            f"  the restarted grid's wall time: {again_b.ended - again_b.started:.0f} s",
        ]
    except (TimeoutError, subprocess.TimeoutExpired) as err:
        failures.append(f"{err.__class__.__name__}: {err}")
    finally:
        watch.done.set()
        for _, driver in drivers:
            if driver.proc.poll() is None:
                driver.proc.kill()
        if ray.is_initialized():
            ray.shutdown()
        for node in nodes:
            if node.proc.poll() is None:
                node.kill()
        if watch.overlaps:
            failures.append(f"a configuration trained in two processes at once: {watch.overlaps[:3]}")
        shutil.rmtree(temp, ignore_errors=True)  # the nodes' temporary folders, and the runs without --out

    lines = [header, ""]
    for title, driver in drivers:
        lines.append(f"## {title}: {shlex_join(driver.argv)}")
        lines += [f"{t - driver.started:7.1f} s  {re.sub(COLOURS, '', line)}" for t, line in driver.lines]
        lines.append("")
    lines += [f"## figures (load average {os.getloadavg()[0]:.1f} at the end)", *figures, ""]
    lines.append("## checks: " + ("all passed" if not failures else f"{len(failures)} failed"))
    lines += [f"  FAILED {failure}" for failure in failures]
    report.write("\n".join(line.replace(str(out), "OUT") for line in lines) + "\n")
    report.close()
    return 1 if failures else 0


def connect(ray, address: str) -> bool:
    """Whether this process could connect to the Ray cluster at ``address`` (as a driver: it reads
    the cluster's nodes)."""
    try:
        ray.init(address=address, logging_level="ERROR", log_to_driver=False)
    except ConnectionError:
        return False
    return True


def shlex_join(argv: list[str]) -> str:
    """``argv`` as a shell command, the interpreter as ``python``."""
    return shlex.join(["python", *argv[1:]])


if __name__ == "__main__":
    sys.exit(main())
