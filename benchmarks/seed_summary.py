"""Per seed of each run folder: the best and the last evaluation, and how often the policy's actions
sat at the tanh bounds (the share of logged updates with ``act_saturated`` above a threshold).

    python benchmarks/seed_summary.py results/paper-main-300k/Hopper-v5_pop-dan_relu [RUN ...] [--until STEP]

A seed whose actions stick at the bounds returns the same score at every evaluation: its
``act_saturated`` stays near 1 (``progress.csv``: the fraction of action components with |a| > 0.99
before exploration noise, empty during the random phase). Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path


def seed_rows(run_dir: Path, threshold: float, until: int | None) -> list[dict[str, float | int | str]]:
    """One dict per seed: ``seed``, ``best`` (return) and its ``best_step``, ``last`` and its
    ``last_step``, ``saturated`` (share of the logged updates with act_saturated > threshold) and
    ``logged`` (their number)."""
    evals: dict[int, list[tuple[int, float]]] = {}
    with (run_dir / "evaluations.csv").open(newline="") as f:
        for r in csv.DictReader(f):
            step = int(r["step"])
            if r["return_mean"] and (until is None or step <= until):
                evals.setdefault(int(r["seed"]), []).append((step, float(r["return_mean"])))
    sat: dict[int, list[float]] = {}
    progress = run_dir / "progress.csv"
    if progress.exists():
        with progress.open(newline="") as f:
            for r in csv.DictReader(f):
                if r.get("act_saturated") and (until is None or int(r["step"]) <= until):
                    sat.setdefault(int(r["seed"]), []).append(float(r["act_saturated"]))
    out: list[dict[str, float | int | str]] = []
    for seed in sorted(evals):
        best_step, best = max(evals[seed], key=lambda e: e[1])
        last_step, last = max(evals[seed])
        values = sat.get(seed, [])
        share = sum(v > threshold for v in values) / len(values) if values else math.nan
        out.append({"run": run_dir.name, "seed": seed, "best": best, "best_step": best_step, "last": last,
                    "last_step": last_step, "saturated": share, "logged": len(values)})
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="run folders (evaluations.csv, progress.csv)")
    p.add_argument("--threshold", type=float, default=0.9, help="act_saturated above this counts (default 0.9)")
    p.add_argument("--until", type=int, default=None, help="only evaluations and updates up to this step")
    args = p.parse_args()
    print(f"| run | seed | best return (step) | last return (step) | updates with act_saturated > {args.threshold:g} |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for run in args.runs:
        for r in seed_rows(run, args.threshold, args.until):
            print(f"| {r['run']} | {r['seed']} | {r['best']:.0f} ({r['best_step']}) "
                  f"| {r['last']:.0f} ({r['last_step']}) | {100 * float(r['saturated']):.0f}% of {r['logged']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
