"""Markdown table of several `targets.sh` runs side by side, against the speed issue's targets:
python benchmarks/targets_table.py RUN1.jsonl RUN2.jsonl ..."""

import json
import statistics
import sys

TARGETS = {("mdc-san", 1): ">= 220", ("mdc-san", 10): ">= 500", ("dan", 10): ">= 1000", ("dan", 1): "> SB3"}

runs = [[json.loads(line) for line in open(path) if line.startswith("{")] for path in sys.argv[1:]]
rows: dict[tuple, list] = {}
for i, run in enumerate(runs):
    for r in run:
        ours = r.get("impl", "mdcsan") == "mdcsan"
        key = ("mdcsan" if ours else "Stable-Baselines3 TD3", r["actor"] if ours else "dan", r["seeds"],
               r.get("precision", "fp32"), TARGETS.get((r["actor"], r["seeds"]), "") if ours else "")
        rows.setdefault(key, [None] * len(runs))[i] = r["seed_steps_per_s"]
print("| implementation | actor | seeds | precision | target | " + " | ".join(f"run {i + 1}" for i in range(len(runs)))
      + " | median |")
print("|---|---|---|---|---|" + "---|" * (len(runs) + 1))
for key, values in rows.items():
    cells = " | ".join("" if v is None else f"{v:.1f}" for v in values)
    median = statistics.median(v for v in values if v is not None)
    print("| " + " | ".join(map(str, key)) + f" | {cells} | {median:.1f} |")
