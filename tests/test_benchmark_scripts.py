"""The benchmark scripts that call the library's training internals still run against them: each
at the smallest settings that exercise its whole path, checking what it reports."""

import json
import os
import subprocess
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def run_script(name: str, *args: str) -> subprocess.CompletedProcess[str]:
    done = subprocess.run([sys.executable, str(BENCHMARKS / name), *args], capture_output=True, text=True,
                          timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def test_profile_update_splits_a_training_step_into_its_phases(tmp_path):
    out = tmp_path / "profile.json"
    run_script("profile_update.py", "--seeds", "0", "--no-fused", "--warmup", "120", "--warmup-updates", "2",
               "--updates", "4", "--batch-size", "16", "--buffer-size", "1000", "--threads", "1", "--json", str(out))
    summary = json.loads(out.read_text())["summary"]
    assert summary["phase_counts"] == {"step": 4, "act": 4, "env": 4, "update": 4, "sample": 4}
    for phase in ("act", "env", "sample"):
        assert summary["phase_splits"][phase]["wall_ms"] > 0
    # the categories account for the profiled step's whole time
    assert abs(summary["share_total"] - 1.0) < 1e-3


def test_reproduction_hours_counts_every_block_of_a_split_configuration(tmp_path):
    # one bench line of a one-seed block run 5 times: 1M steps at 100 steps/s per seed
    line = {"configuration": "Walker2d-v5_dan_seed0", "blocks": 5, "total_steps": 1_000_000, "eval_every": 10_000,
            "eval_episodes": 10, "processes": 1, "threads": 1, "precision": "fp32", "seeds": 1, "steps": 1000,
            "steps_per_s_per_seed": 100.0, "time_split_s": {"env": 0.0, "act": 0.0, "update": 10.0}}
    path = tmp_path / "hours.jsonl"
    path.write_text(json.dumps(line) + "\n")
    table = run_script("reproduction_hours.py", "table", str(path)).stdout
    row = next(r for r in table.splitlines() if r.startswith("| Walker2d-v5_dan_seed0 "))
    assert row.split("|")[2].strip() == "5"
    hours_per_run = 1_000_000 / 100.0 / 3600
    assert row.split("|")[-2].strip() == f"{hours_per_run:.2f}"
    total = next(r for r in table.splitlines() if r.startswith("| all, one after another"))
    assert total.split("|")[-2].strip() == f"{5 * hours_per_run:.1f}"


def test_publish_runs_keeps_the_final_policies(tmp_path):
    """A published run folder holds the CSVs, config.json and the policies of the last evaluation,
    never the checkpoint or the replay, and `mdcsan eval` on it gives that evaluation again."""
    from mdcsan.cli import main
    from mdcsan.evaluate import evaluate_run
    from mdcsan.runs import last_evaluations

    run = tmp_path / "runs" / "short"
    assert main(["train", "--env", "Pendulum-v1", "--actor", "dan", "--seeds", "0", "1", "--total-steps", "100",
                 "--eval-every", "100", "--eval-episodes", "2", "--start-steps", "50", "--batch-size", "16",
                 "--buffer-size", "500", "--no-progress", "--run-dir", str(run)]) == 0
    out = run_script("learning.py", "publish-runs", str(run), "--out", str(tmp_path / "published")).stdout
    assert "(2 policies)" in out
    published = tmp_path / "published" / "short"
    assert sorted(p.name for p in published.iterdir()) == ["config.json", "evaluations.csv", "firing_rates.csv",
                                                           "policies", "progress.csv"]
    assert sorted(p.name for p in (published / "policies").iterdir()) == ["seed_0.pt", "seed_1.pt"]
    again = evaluate_run(published)
    assert {s: [again[s][k] for k in ("return_mean", "return_std", "length_mean")] for s in (0, 1)} == {
        s: [float(r[k]) for k in ("return_mean", "return_std", "length_mean")]
        for s, r in last_evaluations(published).items()}
