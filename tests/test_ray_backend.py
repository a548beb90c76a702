"""mdcsan experiment --backend ray: without Ray, a one-line way to install it; with Ray, a real
tiny grid on a local Ray instance, a task's worker frozen (told lost) then killed and another's
training process killed midway, resumed from their checkpoints to the very results the local
backend gives, never more configurations training at once than the instance has CPUs.
``benchmarks/ray_cluster.py`` does the same on a two-node cluster, losing a node and the driver."""

import csv
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from mdcsan.checkpoint import checkpoint_step
from mdcsan.cli import main
from mdcsan.errors import UserError
from mdcsan.experiment import LocalBackend, expand_grid, load_grid, plan, run_grid
from mdcsan.experiment.ray_runner import (
    TRAIN_CHILD,
    marker_problem,
    remove_stale_markers,
    require_ray,
    run_grid_ray,
)

# its tests share one Ray instance of 2 CPUs (module-scoped): one xdist worker runs them all
pytestmark = pytest.mark.xdist_group("test_ray_backend")

GRID = """
tasks = ["Pendulum-v1"]
actors = ["dan", "mdc-san", "pop-dan"]
[train]
seeds = [0, 1]
total_steps = 300
eval_every = 100
eval_episodes = 1
start_steps = 50
batch_size = 32
buffer_size = 1000
log_every = 50
checkpoint_every = 50
progress = false
"""


@pytest.fixture(scope="module")
def ray_instance():
    """A local Ray instance of 2 CPUs, its workers on one thread and at niceness 0 (Ray's 15 starves
    them on a machine busy with other work); the test is skipped without Ray."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[ray]')")
    settings = {"OMP_NUM_THREADS": "1", "RAY_worker_niceness": "0"}
    old = {name: os.environ.get(name) for name in settings}
    os.environ.update(settings)
    ray.init(num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()
    for name, value in old.items():
        if value is None:
            del os.environ[name]
        else:
            os.environ[name] = value


def rows(path, drop):
    """A CSV log's rows, without the columns ``drop`` (timings)."""
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def training_processes():
    """``(pid, parent pid, argv)`` of each process a Ray task trains in (not of their children
    between fork and exec, which show their parent's command line)."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().decode().split("\0")
            with open(f"/proc/{pid}/status") as f:
                parent = next(int(line.split()[1]) for line in f if line.startswith("PPid:"))
        except (OSError, StopIteration):  # the process ended meanwhile
            continue
        if TRAIN_CHILD in argv:
            found.append((int(pid), parent, argv))
    pids = {pid for pid, _, _ in found}
    return [(pid, parent, argv) for pid, parent, argv in found if parent not in pids]


def training_process(run_dir):
    """The PID of the process training into ``run_dir``, and of its parent (None while none is)."""
    return next(((pid, parent) for pid, parent, argv in training_processes() if str(run_dir) in argv), None)


def count_training_processes(done, counts):
    """Append to ``counts`` how many processes train, every 20 ms until ``done`` is set."""
    while not done.wait(0.02):
        counts.append(len(training_processes()))


def kill_after_first_checkpoint(run_dir, worker, killed, errors, lines):
    """SIGKILL the process training ``run_dir`` once its first checkpoint is written, recording
    ``run_dir: checkpoint step`` in ``killed``. ``worker``: its Ray worker instead, first frozen
    with it (SIGSTOP), as a node that stops answering, until the driver has told it lost (a line
    of ``lines``). Any failure into ``errors``."""
    try:
        deadline = time.monotonic() + 300  # generous: a loaded 2-core machine is slow to start tasks
        while not (run_dir / "checkpoint.pt").exists() or (found := training_process(run_dir)) is None:
            assert time.monotonic() < deadline, f"no checkpoint in {run_dir} in 300 s"
            time.sleep(0.01)
        process, parent = found
        if worker:
            for pid in (process, parent):  # the training process first: stopped, it writes nothing more
                os.kill(pid, signal.SIGSTOP)
            killed[run_dir] = checkpoint_step(run_dir)
            while not any(f"{run_dir.name}: no word from its Ray worker" in line for line in lines):
                assert time.monotonic() < deadline, f"{run_dir.name} was not told lost"
                time.sleep(0.05)
            os.kill(parent, signal.SIGKILL)  # the training process dies with it, stopped or not
        else:
            os.kill(process, signal.SIGKILL)
            killed[run_dir] = None
    except (AssertionError, OSError) as err:
        errors.append(err)


def test_without_ray_the_backend_says_how_to_install_it(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(UserError, match=r"needs Ray, which is not installed: pip install -e '\.\[ray\]' in the mdcsan"):
        require_ray()
    (tmp_path / "grid.toml").write_text(GRID)
    assert main(["experiment", str(tmp_path / "grid.toml"), "--runs-dir", str(tmp_path / "runs"),
                 "--backend", "ray"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install -e '.[ray]'" in err
    assert not (tmp_path / "runs").exists()


def test_a_killed_drivers_storage_marker_is_removed_by_the_next_grid(tmp_path):
    """A driver killed outright leaves its marker in RUNS_DIR/.ray; the next grid removes the
    markers of this host's drivers that are gone, and only those."""
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    folder = tmp_path / "runs" / ".ray"
    folder.mkdir(parents=True)
    host = socket.gethostname()
    markers = {"grid-killed": f"{host} {gone.pid}\n", "grid-alive": f"{host} {os.getpid()}\n",
               "grid-elsewhere": f"another-host {gone.pid}\n", "grid-unreadable": "?\n"}
    for name, text in markers.items():
        (folder / name).write_text(text)
    remove_stale_markers(folder)
    assert sorted(p.name for p in folder.iterdir()) == ["grid-alive", "grid-elsewhere", "grid-unreadable"]


def test_a_node_that_cannot_see_the_runs_folder_says_so(tmp_path):
    marker = tmp_path / "runs" / ".ray" / "grid-x"
    assert "cannot see" in marker_problem(marker) and "shared filesystem" in marker_problem(marker)
    marker.parent.mkdir(parents=True)
    marker.touch()
    assert marker_problem(marker) is None


@pytest.mark.slow
def test_killed_tasks_resume_to_the_local_backends_results(ray_instance, tmp_path):
    (tmp_path / "grid.toml").write_text(GRID)
    configurations = expand_grid(load_grid(tmp_path / "grid.toml"))
    local = run_grid(plan(configurations, tmp_path / "local"), LocalBackend(), echo=lambda line: None)
    assert local.exit_status == 0

    runs = tmp_path / "ray"
    jobs = plan(configurations, runs)
    killed: dict = {}
    errors: list = []
    lines: list[str] = []
    # killed: the Ray worker of dan, the training process of mdc-san; pop-dan, pending until a CPU frees, is not
    killers = [threading.Thread(target=kill_after_first_checkpoint, args=(job.run_dir, worker, killed, errors, lines))
               for job, worker in zip(jobs[:2], (True, False), strict=True)]
    for killer in killers:
        killer.start()
    done, counts = threading.Event(), []
    counter = threading.Thread(target=count_training_processes, args=(done, counts))
    counter.start()
    try:
        result = run_grid_ray(jobs, echo=lambda line: (lines.append(line), print(line)))
    finally:
        done.set()
        counter.join()
    for killer in killers:
        killer.join()
    assert not errors, errors
    assert len(killed) == 2
    print(result.summary())
    assert result.exit_status == 0 and [o.status for _, o in result.outcomes] == ["ran"] * 3
    for job in jobs:
        assert training_process(job.run_dir) is None, "no orphan training process is left"
        name = job.name
        assert any(f"{name}: running on " in line and "start a new run" in line for line in lines)
        if job.run_dir in killed:
            assert any(f"{name}: the training process was killed (exit status -9); pending a retry" in line
                       for line in lines) == (name == "Pendulum-v1_mdc-san_pop_dn")
            assert any(f"{name}: running again (attempt 2)" in line and "resume from step" in line for line in lines)
            assert any(f"{name}: ran, resumed at step" in line and line.endswith("failed 0)") for line in lines)
            assert "resumed at step" in (job.run_dir / "log.txt").read_text(), "retried from the checkpoint"
            assert next(o for j, o in result.outcomes if j.name == name).detail.endswith("(attempt 2)")
            step = killed[job.run_dir]
            if step is not None:  # the frozen worker: told lost in one line, where it resumes included
                told = [line for line in lines if f"{name}: no word from its Ray worker" in line]
                assert len(told) == 1 and f"lost; resumes from step {step} of 300 when Ray retries it" in told[0]
                assert any(f"{name}: running again (attempt 2)" in line and f"resume from step {step} of 300" in line
                           for line in lines)
        there = tmp_path / "local" / name
        assert rows(job.run_dir / "evaluations.csv", {"wall_s"}) == rows(there / "evaluations.csv", {"wall_s"})
        assert rows(job.run_dir / "progress.csv", {"steps_per_s"}) == rows(there / "progress.csv", {"steps_per_s"})
        assert rows(job.run_dir / "firing_rates.csv", ()) == rows(there / "firing_rates.csv", ())
        assert len(rows(job.run_dir / "evaluations.csv", ())) == 6
    assert lines[1] == "ray: 3 tasks submitted  (pending 3, running 0, done 0, failed 0)"
    assert lines[-2].endswith("(pending 0, running 0, done 3, failed 0)")
    assert lines[-1] == "ray: during the grid, configurations that trained again from their checkpoints: 2"
    assert max(counts) == 2, "2 CPUs train 2 configurations at a time, never more"
    assert not list((runs / ".ray").iterdir()), "the storage marker is removed"

    # Another driver, through the command line, connects to the instance: everything is done.
    address = ray_instance.get_runtime_context().gcs_address
    again = subprocess.run([sys.executable, "-m", "mdcsan.cli", "experiment", str(tmp_path / "grid.toml"),
                            "--runs-dir", str(runs), "--backend", "ray", "--address", address],
                           capture_output=True, text=True, timeout=300, check=False)
    assert again.returncode == 0, again.stderr
    assert "ran 0, skipped 3, failed 0, interrupted 0, not run 0" in again.stdout
    assert again.stdout.count("skipped, finished at step 300") == 3


def test_a_configuration_no_node_can_run_fails_without_waiting(ray_instance, tmp_path):
    (tmp_path / "grid.toml").write_text(GRID.replace("[train]", "[train]\ndevice = \"cuda\""))
    jobs = plan(expand_grid(load_grid(tmp_path / "grid.toml"))[:1], tmp_path / "runs")
    result = run_grid_ray(jobs, echo=lambda line: None)
    assert [(o.status, o.detail) for _, o in result.outcomes] == \
        [("failed", "no node of the Ray cluster has a GPU and 1 CPU: use device cpu, or a cluster with GPUs")]
    with pytest.raises(UserError, match="at least 1"):
        run_grid_ray(jobs, cpus_per_task=0)


def test_a_task_that_fails_without_being_killed_fails_saying_why(ray_instance, tmp_path):
    """A training process that exits with an error (an unknown task id) and a task that raises (its
    lock file cannot be opened) each fail, not retried, the reason's last line in the outcome."""
    (tmp_path / "grid.toml").write_text(GRID.replace('"Pendulum-v1"', '"NoSuchTask-v0"'))
    runs = tmp_path / "runs"
    jobs = plan(expand_grid(load_grid(tmp_path / "grid.toml"))[:2], runs)
    jobs[1].lock_path.mkdir(parents=True)  # a folder: opening it raises IsADirectoryError in the task
    lines: list[str] = []
    result = run_grid_ray(jobs, echo=lines.append)
    (_, exited), (_, raised) = result.outcomes
    assert exited.status == "failed" and exited.detail.startswith("exit status 2: mdcsan train: error:")
    assert "NoSuchTask-v0" in exited.detail and "\n" not in exited.detail
    assert (raised.status, raised.detail) == \
        ("failed", f"the task raised IsADirectoryError: [Errno 21] Is a directory: '{jobs[1].lock_path}'")
    assert result.exit_status == 1 and lines[-1].endswith("(pending 0, running 0, done 0, failed 2)")
    assert not any("again (attempt 2)" in line for line in lines), "no retry"
