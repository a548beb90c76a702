"""The scripts in examples/ run as a user runs them, from a shell, and do what they say."""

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
    pytest.importorskip("nir", reason="NIR is not installed (pip install 'mdcsan[nir]')")
    out = run_example("export_to_nir.py", str(tmp_path))
    assert (tmp_path / "example-lif-san.nir").is_file()
    assert "8 nodes (fc_1, fc_2, fc_out, input, lif_1, lif_2, lif_out, output), 7 edges" in out
    assert "pop-det coding, 5 timesteps" in out
