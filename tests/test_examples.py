"""The scripts in examples/ and the Python API page's first snippet run as a user runs them, from a shell, and do
what they say."""

import csv
import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str, *args: str) -> str:
    done = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def test_train_from_python_then_roll_out_the_policy(tmp_path):
    out = run_example("train_and_roll_out.py", str(tmp_path))
    steps, ret = re.search(r"one episode of (\d+) steps, return (-?[\d.]+)", out).groups()
    assert 1 <= int(steps) <= 1000 and float(ret) != 0.0
    run = tmp_path / "example-hopper"
    assert (run / "config.json").is_file() and (run / "policies" / "seed_0.pt").is_file()


def test_the_actor_trains_in_a_users_own_loop():
    out = run_example("actor_in_your_own_loop.py")
    before, after = map(float, re.search(r"Q\(s, pi\(s\)\) (-?[\d.]+) -> (-?[\d.]+)", out).groups())
    assert "actions (4, 1)" in out and after > before


def test_a_trained_lif_actor_goes_to_nir_and_back(tmp_path):
    pytest.importorskip("nir", reason="NIR is not installed (pip install -e '.[nir]')")
    out = run_example("export_to_nir.py", str(tmp_path))
    assert (tmp_path / "example-lif-san.nir").is_file()
    assert "8 nodes (fc_1, fc_2, fc_out, input, lif_1, lif_2, lif_out, output), 7 edges" in out
    assert "pop-det coding, 5 timesteps" in out


def test_the_python_api_pages_first_snippet_runs_as_written(tmp_path):
    """docs/api.md's first snippet, copied as a user copies it, in a fresh folder: it trains, rolls
    out the policy and prints the episode."""
    page = (Path(__file__).resolve().parents[1] / "docs" / "api.md").read_text(encoding="utf-8")
    snippet = re.search(r"```python\n(.*?)```", page, re.S).group(1)
    done = subprocess.run([sys.executable, "-c", snippet], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    steps, ret = re.search(r"one episode of (\d+) steps, return (-?[\d.]+)", done.stdout).groups()
    assert 1 <= int(steps) <= 1000 and float(ret) != 0.0
    with open(tmp_path / "runs" / "hopper" / "evaluations.csv", newline="") as f:
        assert [(r["seed"], r["step"]) for r in csv.DictReader(f)] == [("0", "1000"), ("1", "1000"), ("0", "2000"),
                                                                       ("1", "2000")]
