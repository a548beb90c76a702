"""The speed settings left to the machine, and runs whose seeds train as blocks in worker processes.

A long run on the CPU takes bf16-mixed where the CPU's bf16 products measure fast and one worker process
per core; short runs stay fp32 in one process. A run of several workers is one run folder: its
CSVs and policies are those of one process per block, merged, and it resumes exactly."""

from __future__ import annotations

import csv
import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from mdcsan.cli import main
from mdcsan.config import LONG_RUN_STEPS, TrainConfig, changed_settings, machine_settings
from mdcsan.experiment import run_state
from mdcsan.machine import MIN_BF16_SPEEDUP, Bf16Speed, bf16_hardware, bf16_speed, cpu_cores, cpu_flags
from mdcsan.runs import load_policy

SHORT = ["--env", "Hopper-v5", "--eval-every", "100", "--eval-episodes", "1", "--start-steps", "60",
         "--batch-size", "16", "--buffer-size", "500", "--log-every", "50", "--no-progress", "--actor", "dan"]
TIMING = {"wall_s", "steps_per_s"}


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def by_step(parts: list[list[dict[str, str]]]) -> list[dict[str, str]]:
    return sorted((r for p in parts for r in p), key=lambda r: int(r["step"]))


AMX = Bf16Speed("amx_bf16", 8.0)


def test_a_long_cpu_run_takes_bf16_and_a_worker_per_core_where_the_machine_has_them():
    seeds = list(range(10))
    long = TrainConfig(seeds=seeds, total_steps=LONG_RUN_STEPS)
    chosen, notes = machine_settings(long, cores=2, bf16=AMX)
    assert (chosen.precision, chosen.workers) == ("bf16-mixed", 2)
    assert any("amx_bf16" in n for n in notes) and any("workers 2" in n for n in notes)
    chosen, notes = machine_settings(long, cores=2, bf16=None)
    assert (chosen.precision, chosen.workers) == ("fp32", 2)
    assert any("no bf16 arithmetic" in n for n in notes)
    assert machine_settings(TrainConfig(seeds=[0, 1, 2], total_steps=LONG_RUN_STEPS), cores=16,
                            bf16=None)[0].workers == 3  # at most one worker per seed


def test_short_runs_cuda_runs_and_explicit_choices_are_left_as_they_are():
    short, _ = machine_settings(TrainConfig(seeds=list(range(10)), total_steps=LONG_RUN_STEPS - 1), cores=2,
                                bf16=AMX)
    assert (short.precision, short.workers) == ("fp32", 1)
    cuda, _ = machine_settings(TrainConfig(seeds=[0, 1], device="cuda"), cores=2, bf16=AMX)
    assert (cuda.precision, cuda.workers) == ("fp32", 1)
    given = TrainConfig(seeds=[0, 1], precision="fp32", workers=1)
    chosen, notes = machine_settings(given, cores=2, bf16=AMX)
    assert chosen == given and notes == []


def test_a_choice_left_to_the_machine_matches_any_recorded_choice():
    stored = TrainConfig(precision="bf16-mixed", workers=2)
    assert changed_settings(stored, TrainConfig()) == []
    assert changed_settings(stored, TrainConfig(precision="fp32", workers=1)) == ["precision", "workers"]


def test_an_actor_option_left_unset_matches_the_actors_default_when_resuming():
    """A grid naming mdc-san's default coding and neuron resumes a run that named neither."""
    assert changed_settings(TrainConfig(actor="mdc-san"), TrainConfig(actor="mdc-san", coding="pop", neuron="dn")) == []
    assert changed_settings(TrainConfig(actor="ilc-san", coding="pop-det"), TrainConfig(actor="ilc-san")) == []
    assert changed_settings(TrainConfig(actor="lif-san", coding="pop-det"), TrainConfig(actor="lif-san")) == ["coding"]
    assert changed_settings(TrainConfig(actor="mdc-san"), TrainConfig(actor="mdc-san", coding="poi")) == ["coding"]
    assert changed_settings(TrainConfig(actor="mdc-san"), TrainConfig(actor="lif-san")) == ["actor", "neuron"]


def test_the_cores_a_run_may_use_are_its_schedulers_share(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    every = cpu_cores()
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert cpu_cores() == 1  # one of several trainings side by side: one worker, one thread
    monkeypatch.setenv("OMP_NUM_THREADS", str(every + 8))
    assert cpu_cores() == every  # never more than the process may run on


def test_bf16_mixed_is_chosen_by_the_measured_speed_of_the_cpus_bf16_products():
    long = TrainConfig(seeds=[0, 1], total_steps=LONG_RUN_STEPS)
    fast = Bf16Speed("avx512_bf16", MIN_BF16_SPEEDUP)
    chosen, notes = machine_settings(long, cores=2, bf16=fast)
    assert chosen.precision == "bf16-mixed" and any("avx512_bf16" in n and "2.0x" in n for n in notes)
    slow = Bf16Speed("avx512_bf16", 0.8)  # dot-product instructions that measure slower than fp32
    chosen, notes = machine_settings(long, cores=2, bf16=slow)
    assert chosen.precision == "fp32" and any("0.8x" in n and "under the 2x" in n for n in notes)
    # this machine: the choice follows its own measurement, whatever its CPU
    speed = bf16_speed()
    mine, _ = machine_settings(long, cores=2)
    assert mine.precision == ("bf16-mixed" if speed is not None and speed.pays else "fp32")
    assert speed is None or (speed.flag == bf16_hardware() and speed.speedup > 0)


def test_bf16_arithmetic_is_read_from_the_cpu_flags(tmp_path):
    x86 = tmp_path / "x86"
    x86.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx512f avx512_bf16 amx_tile amx_bf16\n\nprocessor\t: 1\n")
    arm = tmp_path / "arm"
    arm.write_text("processor\t: 0\nFeatures\t: fp asimd sve bf16 i8mm\n")
    old = tmp_path / "old"
    old.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16\n")
    avx2 = tmp_path / "avx2"
    avx2.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 fma\n")
    assert bf16_hardware(cpu_flags(x86), "x86_64") == "amx_bf16"  # matrix tiles named before dot products
    assert bf16_hardware(cpu_flags(arm), "aarch64") == "bf16"
    assert bf16_hardware(cpu_flags(old), "x86_64") == "avx512_bf16"  # bf16 dot products, no matrix tiles
    assert bf16_hardware(cpu_flags(avx2), "x86_64") is None
    assert bf16_hardware(cpu_flags(tmp_path / "missing"), "x86_64") is None


def test_bench_measures_what_a_long_training_run_would_take(capsys):
    assert main(["bench", "--env", "Pendulum-v1", "--actor", "dan", "--seeds", "0", "1", "--steps", "20",
                 "--warmup", "100", "--no-fused", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    chosen, _ = machine_settings(TrainConfig(env="Pendulum-v1", actor="dan", seeds=[0, 1],
                                             total_steps=LONG_RUN_STEPS))
    assert (r["processes"], r["precision"]) == (chosen.workers, chosen.precision)


@pytest.mark.slow
def test_a_run_of_two_workers_is_two_one_process_runs_merged(tmp_path):
    run = tmp_path / "both"
    assert main(["train", *SHORT, "--seeds", "0", "3", "--workers", "2", "--total-steps", "200",
                 "--run-dir", str(run)]) == 0
    alone = []
    for seed in (0, 3):
        assert main(["train", *SHORT, "--seeds", str(seed), "--total-steps", "200",
                     "--run-dir", str(tmp_path / f"seed{seed}")]) == 0
        alone.append(tmp_path / f"seed{seed}")
    for name in ("evaluations.csv", "progress.csv"):
        assert rows(run / name) == by_step([rows(a / name) for a in alone])
    record = json.loads((run / "config.json").read_text())
    assert (record["seeds"], record["workers"], record["worker_seeds"]) == ([0, 3], 2, [[0], [3]])
    assert record["obs_dim"] == 11  # the task's sizes, read from the first block
    policy = load_policy(run, 3)
    expected = load_policy(alone[1], 3)
    obs = torch.zeros(1, 11).numpy()
    assert (policy.act(obs) == expected.act(obs)).all()
    assert "as 2 workers" in (run / "log.txt").read_text()


@pytest.mark.slow
def test_a_run_of_two_workers_resumes_exactly_and_refuses_another_layout(tmp_path, capsys, monkeypatch):
    run, straight = tmp_path / "resumed", tmp_path / "straight"
    flags = [*SHORT, "--seeds", "0", "1", "--workers", "2"]
    first = ["train", *flags, "--total-steps", "100", "--run-dir", str(run)]
    monkeypatch.setattr(sys, "argv", ["mdcsan", *first])
    assert main(first) == 0
    cfg = TrainConfig(env="Hopper-v5", actor="dan", seeds=[0, 1], total_steps=200, eval_every=100,
                      eval_episodes=1, start_steps=60, batch_size=16, buffer_size=500, log_every=50, progress=False)
    state = run_state(run, cfg)
    assert (state.action, state.step) == ("resume", 100)
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--workers", "1", "--total-steps", "200"]) == 2
    assert "--workers (run: 2, given: 1)" in capsys.readouterr().err
    resume = ["train", "--resume", str(run), "--total-steps", "200"]
    monkeypatch.setattr(sys, "argv", ["mdcsan", *resume])
    assert main(resume) == 0
    record = json.loads((run / "config.json").read_text())
    # the refused resume left no trace; the one that ran follows the command that started the run,
    # each as typed in the runs folder
    typed = [["mdcsan", *("resumed" if arg == str(run) else arg for arg in c)] for c in (first, resume)]
    assert (record["command"], record["resume_commands"]) == (typed[0], [typed[1]])
    assert main(["train", *flags, "--total-steps", "200", "--run-dir", str(straight)]) == 0
    for name in ("evaluations.csv", "progress.csv"):
        assert rows(run / name) == rows(straight / name)
    assert run_state(run, cfg).action == "skip"


def test_a_bad_task_is_refused_before_any_worker_starts(tmp_path, capsys):
    """A run of two workers with a task that does not exist: one line naming the task, and no run
    folder made (a worker used to find out, and the message offered a --resume that could not help)."""
    run = tmp_path / "r"
    assert main(["train", *SHORT, "--env", "Hoper-v5", "--seeds", "0", "1", "--workers", "2", "--total-steps", "100",
                 "--run-dir", str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot make task 'Hoper-v5'" in err and "worker" not in err
    assert not run.exists()


@pytest.mark.slow
def test_a_failing_worker_stops_the_others_and_is_named(tmp_path, capsys):
    run = tmp_path / "r"
    assert main(["train", *SHORT, "--seeds", "0", "1", "--workers", "2", "--total-steps", "100",
                 "--run-dir", str(run)]) == 0
    (run / "workers" / "1" / "checkpoint.pt").write_bytes(b"not a checkpoint")
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--total-steps", "200"]) == 2
    err = capsys.readouterr().err
    assert "worker 1 (seeds [1]) failed" in err and f"mdcsan train --resume {run}" in err
    assert "worker 1 (seeds [1]) failed" in (run / "log.txt").read_text()
    # the healthy block stopped at a checkpoint or finished: nothing it trained is lost
    assert int(torch.load(run / "workers" / "0" / "checkpoint.pt", weights_only=False)["step"]) >= 100


@pytest.mark.slow
def test_a_stopped_run_of_workers_loses_nothing(tmp_path):
    """SIGTERM to the run stops every block at a checkpoint; the resumed run ends as one that was
    never stopped."""
    run, straight = tmp_path / "stopped", tmp_path / "straight"
    flags = [*SHORT, "--seeds", "0", "1", "--workers", "2", "--total-steps", "300", "--checkpoint-every", "20"]
    proc = subprocess.Popen([sys.executable, "-m", "mdcsan.cli", "train", *flags, "--run-dir", str(run)],
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not all((run / "workers" / k / "checkpoint.pt").is_file() for k in ("0", "1")):
        assert proc.poll() is None and time.monotonic() < deadline, "the run ended before its first checkpoints"
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signal.SIGTERM and f"mdcsan train --resume {run}" in err
    assert "stopped by SIGTERM" in (run / "log.txt").read_text()
    assert main(["train", "--resume", str(run)]) == 0
    assert main(["train", *flags, "--run-dir", str(straight)]) == 0
    for name in ("evaluations.csv", "progress.csv"):
        assert rows(run / name) == rows(straight / name)


@pytest.mark.slow
def test_a_killed_run_of_workers_shows_its_progress_from_the_checkpoint_it_resumes(tmp_path, capsys):
    """A run killed rather than stopped leaves progress rows past its last checkpoint, which the
    resume drops and trains again: its bar starts at the checkpoint and never goes back."""
    run = tmp_path / "killed"
    with_bar = [f for f in SHORT if f != "--no-progress"]
    assert main(["train", *with_bar, "--seeds", "0", "1", "--workers", "2", "--total-steps", "100",
                 "--run-dir", str(run)]) == 0
    saved = tmp_path / "at-100"
    for k in ("0", "1"):
        shutil.copytree(run / "workers" / k, saved / k, ignore=shutil.ignore_patterns("*.csv", "log.txt"))
    assert main(["train", "--resume", str(run), "--total-steps", "200"]) == 0
    for k in ("0", "1"):  # the state a kill just after the checkpoint at step 100 leaves behind
        shutil.rmtree(run / "workers" / k / "replay")
        shutil.copytree(saved / k, run / "workers" / k, dirs_exist_ok=True)
        assert rows(run / "workers" / k / "progress.csv")[-1]["step"] == "200"
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--total-steps", "300"]) == 0
    shown = [int(n) for n in re.findall(r"(\d+)/300 \[", capsys.readouterr().err)]
    assert shown[0] == 100 and shown[-1] == 300 and shown == sorted(shown), shown
