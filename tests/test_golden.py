"""Fixed-seed training runs give bitwise the evaluations and progress logs recorded in
tests/golden/ (written by the code of commit 140d2e6, one thread): a refactor of the training loop,
the configuration or the command line must not change what a run computes. Only the timing
columns (``wall_s``, ``steps_per_s``) may differ."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).parent / "golden"
COMMON = ["--env", "Hopper-v5", "--total-steps", "400", "--start-steps", "100", "--eval-every", "200",
          "--eval-episodes", "2", "--batch-size", "32", "--buffer-size", "1000", "--no-progress"]
RUNS = {
    "mdc-san": ["--actor", "mdc-san", "--seeds", "0", "1", "--obs-norm", "clip"],
    "dan-popsan": ["--actor", "dan", "--seeds", "3", "--protocol", "popsan", "--update-start", "50",
                   "--update-every", "10", "--norm-every", "20", "--obs-norm", "running", "--log-every", "100"],
}
TIMING = {"wall_s", "steps_per_s"}


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


@pytest.mark.slow
@pytest.mark.parametrize("name", list(RUNS))
def test_training_run_matches_golden_logs(name: str, tmp_path: Path) -> None:
    run_dir = tmp_path / name
    # one thread: a reduction split over threads sums in another order
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "mdcsan.cli", "train", *COMMON, *RUNS[name], "--run-dir",
                           str(run_dir)], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    for log in ("evaluations.csv", "progress.csv"):
        assert rows(run_dir / log) == rows(GOLDEN / name / log), f"{name}: {log} differs from tests/golden"
