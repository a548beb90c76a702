"""Exact resume: a run killed with SIGKILL at a random moment and resumed is the run that was never
interrupted (evaluations, progress and firing-rate rows, and the final state: parameters, targets,
optimisers, statistics, replay contents, generators, tasks), and the replay buffer is saved
incrementally, so a checkpoint costs what is new, not the whole buffer."""

from __future__ import annotations

import csv
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from mdcsan.cli import main
from mdcsan.replay import ReplayStore
from mdcsan.runs import ReplayChunks

#: One thread per process: the same arithmetic in every process, and no thread contention on the
#: small test machines.
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
HOPPER = ["--env", "Hopper-v5", "--actor", "mdc-san", "--seeds", "0", "1", "--total-steps", "200",
          "--eval-every", "100", "--eval-episodes", "1", "--start-steps", "50", "--batch-size", "16",
          "--buffer-size", "120", "--checkpoint-every", "50", "--log-every", "25", "--no-progress"]


def train_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "mdcsan.cli", "train", *map(str, args)]


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def without(table: list[dict[str, str]], column: str) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k != column} for r in table]


def assert_same_logs(a: Path, b: Path) -> None:
    """The CSV logs of two run folders are equal, times aside."""
    assert without(rows(a / "evaluations.csv"), "wall_s") == without(rows(b / "evaluations.csv"), "wall_s")
    assert without(rows(a / "progress.csv"), "steps_per_s") == without(rows(b / "progress.csv"), "steps_per_s")
    assert rows(a / "firing_rates.csv") == rows(b / "firing_rates.csv")


def assert_same(a, b, where: str = "") -> None:
    """Equal to the bit: nested dicts, lists and tuples of tensors, arrays and plain values."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), where
    else:
        assert a == b, where


def replay_contents(run_dir: Path, state: dict) -> dict[str, torch.Tensor]:
    """The replay store a checkpoint of a :data:`HOPPER` run describes, rebuilt from its chunks."""
    store = ReplayStore(2, 11, 3, 120)
    ReplayChunks(run_dir / "replay", 2).restore(state["replay"], store)
    return store.state_dict()


def final_state(run_dir: Path) -> dict:
    """Everything in a run's last checkpoint but the time spent, with its replay contents."""
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    contents = replay_contents(run_dir, state)
    for key in ("elapsed", "replay"):
        state.pop(key)
    return {**state, "replay_contents": contents}


def wait_for(condition, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while not condition():
        assert proc.poll() is None, f"the run ended (status {proc.returncode}) before it could be interrupted"
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)


def steps_logged(run_dir: Path) -> int:
    try:
        return len(rows(run_dir / "progress.csv")) // 2
    except (FileNotFoundError, KeyError):
        return 0


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_sigkill_at_a_random_moment_then_resume_is_the_uninterrupted_run(tmp_path, algo):
    """Hopper-v5 (MuJoCo state), MDC-SAN, 2 seeds, a checkpoint every 50 steps, a ring buffer
    smaller than the run (wrap-around, chunks dropped): killed at a random moment after the first
    checkpoint (during a step, an evaluation, a log row or a checkpoint), then resumed. With TD3
    (the default), and with SAC (its log-std head, entropy coefficients and their optimisers)."""
    ref, victim = tmp_path / "ref", tmp_path / "victim"
    flags = HOPPER + ([] if algo == "td3" else ["--algo", algo])
    reference = subprocess.Popen(train_cmd("--run-dir", ref, *flags), env=ENV, stderr=subprocess.PIPE, text=True)
    proc = subprocess.Popen(train_cmd("--run-dir", victim, *flags), env=ENV, stderr=subprocess.PIPE, text=True)
    rng = random.Random()
    # a random progress row (every 25 steps) from the first checkpoint on, then a random fraction of a row
    row, jitter = rng.randrange(2, 7), rng.uniform(0.0, 0.3)
    print(f"first kill: after progress row {row} + {jitter:.3f} s")
    wait_for(lambda: (victim / "checkpoint.pt").exists() and steps_logged(victim) >= row, proc)
    time.sleep(jitter)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.kill()
    proc.wait()

    assert main(["train", "--resume", str(victim), "--no-progress"]) == 0
    _, err = reference.communicate(timeout=300)
    assert reference.returncode == 0, err

    assert_same_logs(ref, victim)
    assert [r["step"] for r in rows(victim / "evaluations.csv")] == ["100", "100", "200", "200"]
    assert_same(final_state(ref), final_state(victim))
    for seed in (0, 1):
        policy = f"policies/seed_{seed}.pt"
        assert_same(torch.load(ref / policy, weights_only=True), torch.load(victim / policy, weights_only=True))
    assert "resumed at step" in (victim / "log.txt").read_text()
    # no chunk file outlives the checkpoints that need it
    names = {r["name"] for r in torch.load(victim / "checkpoint.pt", weights_only=True)["replay"]["chunks"]}
    assert {p.name for p in (victim / "replay").iterdir()} == names


def fill_episodes(store: ReplayStore, rng: np.random.Generator, steps: int) -> None:
    """``steps`` transitions per seed, with episodes ending at random, in some seeds only."""
    e, obs_dim = store.n_seeds, store.obs.shape[2]
    for _ in range(steps):
        store.add(torch.tensor(rng.uniform(-1, 1, (e, store.act.shape[2]))), torch.tensor(rng.normal(size=e)),
                  torch.tensor((rng.random(e) < 0.05).astype(float)), torch.tensor(rng.normal(size=(e, obs_dim))))
        done = torch.tensor(rng.random(e) < 0.15)
        if done.any():
            store.begin(torch.tensor(rng.normal(size=(e, obs_dim))), done)


def test_replay_chunks_rebuild_the_ring_exactly(tmp_path):
    """Chunks replayed in order give every tensor of the store back, to the bit, through
    wrap-around, checkpoints with nothing new, dropped chunks and chunks a crash left behind."""
    rng = np.random.default_rng(0)
    store = ReplayStore(3, 4, 2, capacity=17)
    store.begin(torch.tensor(rng.normal(size=(3, 4))))
    chunks = ReplayChunks(tmp_path / "replay", 3)
    for checkpoint in range(14):
        fill_episodes(store, rng, int(rng.integers(0, 12)))
        if checkpoint % 5 == 4:  # a crash after the chunk, before its checkpoint: the chunk is a stray
            chunks.write(store)
            fill_episodes(store, rng, 3)
        saved = chunks.write(store)
        chunks.commit(saved)
        rebuilt = ReplayStore(3, 4, 2, capacity=17)
        resumed = ReplayChunks(tmp_path / "replay", 3)
        resumed.restore(saved, rebuilt)
        resumed.remove_strays()
        assert_same(store.state_dict(), rebuilt.state_dict(), f"checkpoint {checkpoint}")
        # only the chunks this checkpoint needs are on disk; the ring went round, so some were dropped
        assert sorted(p.name for p in (tmp_path / "replay").iterdir()) == [r["name"] for r in saved["chunks"]]
    assert int(store.written.min()) > 3 * 17 and saved["next_id"] > len(saved["chunks"])


def test_a_checkpoint_writes_only_what_is_new(tmp_path):
    """The bytes a checkpoint writes do not depend on the size of the replay buffer: 400,000 slots
    per seed cost what 1,000 do (the whole store would be 20 MB)."""
    sizes = {}
    for buffer in (1_000, 400_000):
        run_dir = tmp_path / str(buffer)
        assert main(["train", "--run-dir", str(run_dir), "--env", "Pendulum-v1", "--actor", "dan", "--seeds", "0", "1",
                     "--total-steps", "60", "--eval-every", "60", "--eval-episodes", "1", "--start-steps", "30",
                     "--batch-size", "16", "--buffer-size", str(buffer), "--checkpoint-every", "20",
                     "--no-progress"]) == 0
        state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
        sizes[buffer] = ((run_dir / "checkpoint.pt").stat().st_size, state["replay"]["chunks"][-1]["bytes"])
    (small_ckpt, small_chunk), (big_ckpt, big_chunk) = sizes[1_000], sizes[400_000]
    assert abs(big_ckpt - small_ckpt) < 1_000 and big_chunk == small_chunk
    assert big_chunk < 5_000  # 20 new slots for each of 2 seeds
