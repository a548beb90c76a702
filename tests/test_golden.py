"""Fixed-seed training runs give the evaluations and progress logs recorded in tests/golden/
(written by the code of commit 140d2e6, one thread, on an x86-64 CPU with AVX-512): a refactor of
the training loop, the configuration or the command line must not change what a run computes.

Counts and labels must be equal; numbers to a relative 1e-3. On the CPU that wrote them the logs
are bitwise equal; on another, PyTorch's float32 kernels round differently (AVX2 against AVX-512,
an AMD CPU's dispatch), which moves the 7th significant digit and, through 300 updates, a return's
standard deviation by about 4e-5 relative. A change of what a run computes (another random draw, a
different update) moves them by far more. The timing columns (``wall_s``, ``steps_per_s``) are not
compared."""

from __future__ import annotations

import csv
import math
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


def same_value(ours: str, golden: str) -> bool:
    """Equal text (counts, labels, integers), or floats within a relative 1e-3 (module docstring)."""
    if ours == golden:
        return True
    try:
        return math.isclose(float(ours), float(golden), rel_tol=1e-3, abs_tol=1e-9)
    except ValueError:
        return False


def assert_same_log(ours: list[dict[str, str]], golden: list[dict[str, str]], what: str) -> None:
    assert len(ours) == len(golden), f"{what}: {len(ours)} rows, golden {len(golden)}"
    for i, (a, b) in enumerate(zip(ours, golden, strict=True)):
        assert a.keys() == b.keys(), f"{what}: columns {list(a)}, golden {list(b)}"
        differ = {k: (a[k], b[k]) for k in a if not same_value(a[k], b[k])}
        assert not differ, f"{what} row {i} differs from tests/golden (ours, golden): {differ}"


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
        assert_same_log(rows(run_dir / log), rows(GOLDEN / name / log), f"{name}: {log}")
