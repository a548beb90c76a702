"""Fault injection, for real: bad input, broken and foreign checkpoints, tasks that return NaN,
tasks whose state cannot be saved, SIGINT and SIGTERM, and a disk that fills up during a
checkpoint. Each must end in a one-line error that says what to do (exit status 2, no traceback)
or in a checkpoint, and lose nothing that was complete."""

from __future__ import annotations

import csv
import dataclasses
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from mdcsan.cli import main
from mdcsan.config import read_config
from mdcsan.runs import EVAL_FIELDS, CsvLog
from mdcsan.train import prepare_run, read_checkpoint

# its tests share module-scoped runs: one xdist worker runs them all, so each run is made once
pytestmark = pytest.mark.xdist_group("test_faults")

TESTS = Path(__file__).resolve().parent
#: One thread per process (the same arithmetic in every process, no contention on small
#: machines), and this folder importable, so that `test_faults:ID` tasks register themselves.
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
       "PYTHONPATH": os.pathsep.join(filter(None, [str(TESTS), os.environ.get("PYTHONPATH")]))}
PENDULUM = ["--env", "Pendulum-v1", "--actor", "dan", "--seeds", "3", "7", "--eval-every", "100",
            "--eval-episodes", "1", "--start-steps", "50", "--batch-size", "32", "--buffer-size", "300",
            "--log-every", "10", "--no-progress"]


class FaultyPendulum(gym.Env):
    """Pendulum-v1 behind a class of its own, so mdcsan cannot save its state; in the episodes
    of reset seed ``bad_seed``, its ``fault_at``-th step (counted over its life) returns a NaN
    observation (``what="obs"``) or an infinite reward (``what="reward"``)."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, fault_at: int = 0, what: str = "obs", bad_seed: int = 7, render_mode: str | None = None):
        self.inner = PendulumEnv()
        self.observation_space, self.action_space = self.inner.observation_space, self.inner.action_space
        self.fault_at, self.what, self.bad_seed = fault_at, what, bad_seed
        self.steps, self.first_seed = 0, None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self.first_seed is None:
            self.first_seed = seed
        return self.inner.reset(seed=seed)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.inner.step(action)
        self.steps += 1
        if self.steps == self.fault_at and self.first_seed == self.bad_seed:
            if self.what == "obs":
                obs = obs.copy()
                obs[1] = np.nan
            else:
                reward = np.inf
        return obs, reward, terminated, truncated, info


gym.register("mdcsan-faults/NaNObs-v0", entry_point=FaultyPendulum, max_episode_steps=200,
             kwargs={"fault_at": 130, "what": "obs"})
gym.register("mdcsan-faults/InfReward-v0", entry_point=FaultyPendulum, max_episode_steps=200,
             kwargs={"fault_at": 130, "what": "reward"})
gym.register("mdcsan-faults/Opaque-v0", entry_point=FaultyPendulum, max_episode_steps=200)


def train_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "mdcsan.cli", "train", *map(str, args)]


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def same_logs(a: Path, b: Path) -> bool:
    """The CSV logs of two run folders are equal, times aside."""
    def strip(table, column):
        return [{k: v for k, v in r.items() if k != column} for r in table]
    return (strip(rows(a / "evaluations.csv"), "wall_s") == strip(rows(b / "evaluations.csv"), "wall_s")
            and strip(rows(a / "progress.csv"), "steps_per_s") == strip(rows(b / "progress.csv"), "steps_per_s")
            and rows(a / "firing_rates.csv") == rows(b / "firing_rates.csv"))


def train(run_dir: Path, *args: str) -> None:
    assert main(["train", "--run-dir", str(run_dir), *PENDULUM, *args]) == 0


def one_line_error(err: str) -> str:
    """The error a user sees: exactly one line, from mdcsan, with no traceback."""
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mdcsan train: error: "), err
    return lines[0]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """A finished run (100 steps, checkpoint at 100), and one with other seeds."""
    base = tmp_path_factory.mktemp("runs")
    for name, seeds in (("run", ["3", "7"]), ("other", ["4", "7"])):
        train(base / name, "--total-steps", "100", "--seeds", *seeds)
    return {"run": base / "run", "other": base / "other"}


def damaged_copies(runs: dict[str, Path], tmp: Path) -> dict[str, Path]:
    """Copies of the finished run, each broken in one way."""
    made = {}
    for name in ("no-checkpoint", "truncated", "foreign", "other-run", "no-chunk", "altered-chunk"):
        made[name] = tmp / name
        shutil.copytree(runs["run"], made[name])
    (made["no-checkpoint"] / "checkpoint.pt").unlink()
    ckpt = made["truncated"] / "checkpoint.pt"
    ckpt.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])
    torch.save({"weights": torch.zeros(3)}, made["foreign"] / "checkpoint.pt")
    shutil.copy(runs["other"] / "checkpoint.pt", made["other-run"] / "checkpoint.pt")
    min((made["no-chunk"] / "replay").iterdir()).unlink()
    chunk = min((made["altered-chunk"] / "replay").iterdir())
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunk.write_bytes(bytes(data))
    return made


def bad_inputs(runs: dict[str, Path], tmp: Path) -> list[tuple[list[str], list[str]]]:
    """(arguments of `mdcsan train`, what the error must say) for every user mistake."""
    new = ["--run-dir", str(tmp / "new")]
    made = damaged_copies(runs, tmp)
    run = str(runs["run"])
    return [
        ([*new, "--actor", "snn"], ["unknown --actor 'snn'", "mdc-san"]),
        ([*new, "--env", "Hoper-v5"], ["Hoper-v5", "Hopper"]),
        ([*new, "--env", "CartPole-v1"], ["Discrete(2)", "continuous"]),
        ([*new, "--env", "test_faults:mdcsan-faults/NoSuchTask-v0"], ["NoSuchTask"]),
        ([*new, "--total-steps", "0"], ["--total-steps must be a positive number, got 0"]),
        ([*new, "--eval-every", "-100"], ["--eval-every must be a positive number"]),
        ([*new, "--start-steps", "-1"], ["--start-steps must be zero or positive"]),
        ([*new, "--checkpoint-every", "0"], ["--checkpoint-every must be a positive number"]),
        ([*new, "--total-steps", "50", "--eval-every", "100"], ["larger than --total-steps", "lower --eval-every"]),
        (["--run-dir", run, *PENDULUM], ["already holds a run", f"--resume {run}", "--force"]),
        (["--resume", run, "--force"], ["give one of them"]),
        (["--resume", str(tmp / "nowhere")], ["not a run folder"]),
        (["--resume", str(made["no-checkpoint"])], ["checkpoint.pt is missing", "--force"]),
        (["--resume", str(made["truncated"])], ["cannot be read", "truncated", "--force"]),
        (["--resume", str(made["foreign"])], ["not an mdcsan checkpoint", "--force"]),
        (["--resume", str(made["other-run"])], ["other settings", "(seeds)", "--force"]),
        (["--resume", str(made["no-chunk"])], ["chunk_000000.pt is missing", "--force"]),
        (["--resume", str(made["altered-chunk"])], ["not the chunk the checkpoint recorded", "--force"]),
        (["--resume", run, "--batch-size", "64", "--gamma", "0.5"],
         ["changed settings", "--batch-size (run: 32, given: 64)", "--gamma (run: 0.99, given: 0.5)"]),
        (["--resume", run, "--total-steps", "50"], ["already reached step 100", "larger --total-steps"]),
    ]


def test_every_user_mistake_is_one_line_that_says_what_to_do(runs, tmp_path, capsys):
    for args, expected in bad_inputs(runs, tmp_path):
        capsys.readouterr()
        assert main(["train", *args]) == 2, args
        line = one_line_error(capsys.readouterr().err)
        for text in expected:
            assert text in line, (args, line)
    # a refused command changes nothing: no folder made, the finished run's checkpoint intact
    assert not (tmp_path / "new").exists()
    assert read_checkpoint(runs["run"], read_config(runs["run"]))["step"] == 100


#: The cases of :func:`bad_inputs` also run through the shell (each process costs seconds here).
SHELL_CASES = (0, 18)


def test_mistakes_from_the_shell(runs, tmp_path):
    """Through `python -m mdcsan.cli train`, at once: status 2, one line, no traceback, for a bad
    flag and for a resume with changed settings (the tests below make tasks and disks fail through
    the shell too)."""
    cases = [case for i, case in enumerate(bad_inputs(runs, tmp_path)) if i in SHELL_CASES]
    procs = [subprocess.Popen(train_cmd(*args), env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for args, _ in cases]
    for (args, expected), proc in zip(cases, procs, strict=True):
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 2, (args, err)
        line = one_line_error(err)
        for text in expected:
            assert text in line, (args, line)


def test_a_task_returning_nan_stops_the_run_naming_step_and_seed(tmp_path):
    """Seed 7's task goes bad at its 130th step (a NaN observation; an infinite reward): the run
    stops there, names step and seed, keeps the checkpoint of step 100, which holds nothing bad,
    and logs why."""
    tasks = {"observation": "mdcsan-faults/NaNObs-v0", "reward": "mdcsan-faults/InfReward-v0"}
    procs = {kind: subprocess.Popen(train_cmd("--run-dir", tmp_path / kind, *PENDULUM, "--env", f"test_faults:{task}",
                                              "--total-steps", "200"),
                                    env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for kind, task in tasks.items()}
    for kind, proc in procs.items():
        run_dir = tmp_path / kind
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 2
        line = one_line_error(err)
        for text in (f"NaN or infinite {kind}", "at step 130 for seed 7", "checkpoint (step 100) is kept",
                     f"mdcsan train --resume {run_dir}"):
            assert text in line, line
        assert line.removeprefix("mdcsan train: error: ") in (run_dir / "log.txt").read_text()
        trainer = prepare_run(read_config(run_dir), run_dir, resume=True)
        try:
            assert trainer.step == 100
            assert all(torch.isfinite(t).all() for t in trainer.replay.state_dict().values() if t.is_floating_point())
            assert [r["step"] for r in rows(run_dir / "evaluations.csv")] == ["100", "100"]
        finally:
            trainer.close()


def test_a_task_whose_state_cannot_be_saved_resumes_from_an_episode_boundary(tmp_path, capsys):
    """The interrupted episode ends at the checkpoint (its transitions kept, as if truncated), a
    new one starts, log.txt says the resume is not exact, and the run goes on to the end."""
    run_dir = tmp_path / "run"
    train(run_dir, "--env", "mdcsan-faults/Opaque-v0", "--total-steps", "100")
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert state["env_states"] == [None, None] and state["ep_len"].tolist() == [100, 100]
    capsys.readouterr()
    trainer = prepare_run(dataclasses.replace(read_config(run_dir), total_steps=200), run_dir, resume=True)
    try:
        assert "cannot be saved" in capsys.readouterr().err
        head = state["replay"]["head"]
        assert trainer.replay.head.tolist() == ((head + 1) % 300).tolist()  # a slot for the new first observation
        assert trainer.replay.written.tolist() == (state["replay"]["written"] + 1).tolist()
        assert trainer.replay.starts[[0, 1], head].tolist() == [False, False]  # the old episode ends there
        assert trainer.replay.size().tolist() == [100, 100]  # and keeps its 100 transitions
        assert trainer.collect.ep_len.tolist() == [0, 0]
        assert trainer.train() == 0
    finally:
        trainer.close()
    log = (run_dir / "log.txt").read_text()
    assert log.count("cannot be saved, so this resume is not exact") == 2
    assert [r["step"] for r in rows(run_dir / "evaluations.csv")] == ["100", "100", "200", "200"]


def test_sigint_and_sigterm_finish_the_step_checkpoint_and_resume_exactly(tmp_path):
    """Both signals, at a random step: status 128 + signal, a checkpoint of that step, how to
    resume on stderr; resumed, the run equals one never stopped."""
    reference = tmp_path / "reference"
    rng = np.random.default_rng()
    procs = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        run_dir = tmp_path / sig.name
        procs[sig] = (run_dir, subprocess.Popen(train_cmd("--run-dir", run_dir, *PENDULUM, "--total-steps", "300"),
                                                env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    targets = {}
    for sig, (run_dir, proc) in procs.items():
        targets[sig] = int(rng.integers(2, 12))  # a progress row, every 10 steps
        end = time.monotonic() + 300
        while not (run_dir / "progress.csv").exists() or len(rows(run_dir / "progress.csv")) < 2 * targets[sig]:
            assert proc.poll() is None and time.monotonic() < end, "the run ended before the signal"
            time.sleep(0.005)
        proc.send_signal(sig)
    train(reference, "--total-steps", "300")
    for sig, (run_dir, proc) in procs.items():
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 128 + sig, err
        assert "Traceback" not in err
        step = int(re.search(rf"stopped by {sig.name} at step (\d+)", err).group(1))
        assert f"mdcsan train --resume {run_dir}" in err and 10 * targets[sig] <= step < 300
        assert torch.load(run_dir / "checkpoint.pt", weights_only=True)["step"] == step
        assert f"stopped by {sig.name}" in (run_dir / "log.txt").read_text()
        assert main(["train", "--resume", str(run_dir), "--no-progress"]) == 0
        assert same_logs(reference, run_dir), sig.name


def test_a_full_disk_during_a_checkpoint_keeps_the_previous_one(tmp_path):
    """A 16 MB filesystem, filled up but for a little: the next checkpoint cannot be written. The
    run stops with a one-line error that says the disk is full and how to go on; the previous
    checkpoint is untouched and no temporary file is left. Once space is freed, the run resumes
    and ends exactly as a run that never failed."""
    small = tmp_path / "small"
    small.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(small)], check=False,
                             capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here, which this test needs (root and mount): "
                    f"{mounted.stderr.strip()}")
    try:
        run_dir = small / "run"
        train(run_dir, "--total-steps", "100")
        before = (run_dir / "checkpoint.pt").read_bytes()
        ballast = small / "ballast"
        with open(ballast, "wb") as f:  # leave 64 kB: room for a replay chunk, not for a checkpoint
            f.write(bytes(os.statvfs(small).f_bavail * os.statvfs(small).f_frsize - 64 * 1024))
        proc = subprocess.run(train_cmd("--resume", run_dir, "--total-steps", "200", "--checkpoint-every", "30",
                                        "--no-progress"), check=False, env=ENV, capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 2
        line = one_line_error(proc.stderr)
        for text in ("is full", "No space left on device", "checkpoint.pt", "the run stopped at step 120",
                     "checkpoint (step 100) is kept", "free some space", f"mdcsan train --resume {run_dir}"):
            assert text in line, line
        assert (run_dir / "checkpoint.pt").read_bytes() == before
        assert not [p for p in run_dir.rglob("*.tmp")]
        ballast.unlink()
        assert main(["train", "--resume", str(run_dir), "--total-steps", "200", "--no-progress"]) == 0
        reference = tmp_path / "reference"
        train(reference, "--total-steps", "200")
        assert same_logs(reference, run_dir)
    finally:
        subprocess.run(["umount", str(small)], check=False)


def test_a_log_row_cut_short_is_dropped_on_resume(tmp_path):
    """A crash or a full disk in the middle of a CSV row leaves no line end: the row goes, with the
    rows after the checkpoint's step, and appending goes on cleanly."""
    log = CsvLog(tmp_path / "evaluations.csv", EVAL_FIELDS)
    log.create()
    log.write([{"seed": 3, "step": s, "return_mean": -1.5, "return_std": 0.0, "length_mean": 200, "wall_s": 1.0}
               for s in (100, 200)])
    with open(log.path, "a") as f:
        f.write("3,1")  # the start of a row for step 1xx: a prefix that could pass for step 1
    log.truncate_after(100)
    assert [r["step"] for r in rows(log.path)] == ["100"]
    log.write([{"seed": 3, "step": 200, "return_mean": -1.0, "return_std": 0.0, "length_mean": 200, "wall_s": 2.0}])
    assert [r["step"] for r in rows(log.path)] == ["100", "200"]
