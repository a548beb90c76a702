"""`mdcsan bench` measures the real training loop and reports what the speed issue asks for."""

import json

from mdcsan.cli import main


def test_bench_json(capsys):
    assert main(["bench", "--env", "Hopper-v5", "--actor", "mdc-san", "--seeds", "2", "--steps", "30",
                 "--warmup", "100", "--no-fused", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["seeds"] == 2 and r["actor"] == "mdc-san" and r["steps"] == 30
    assert r["seed_steps_per_s"] > 0
    assert abs(r["seed_steps_per_s"] - 2 * r["steps_per_s_per_seed"]) < 0.02
    assert set(r["time_split_s"]) == {"act", "env", "update", "eval"}
    assert r["update_gflop"] > 0.05 and r["peak_rss_mb"] > 100


def test_bench_text(capsys):
    assert main(["bench", "--env", "Pendulum-v1", "--actor", "dan", "--seeds", "1", "--steps", "20",
                 "--warmup", "100"]) == 0
    out = capsys.readouterr().out
    assert "seed-steps/s" in out and "GFLOP/s" in out and "peak RSS" in out
