"""Markdown table of several `targets.sh` runs side by side, against the speed issue's targets:
python benchmarks/targets_table.py RUN1.jsonl RUN2.jsonl ..."""

import json, sys
runs = [[json.loads(l) for l in open(f) if l.startswith("{")] for f in sys.argv[1:]]
def key(r):
    return (r.get("impl", "mdcsan"), r["actor"], r["seeds"], r.get("precision", "fp32"))
rows = {}
for i, run in enumerate(runs):
    for r in run:
        rows.setdefault(key(r), [None] * len(runs))[i] = r["seed_steps_per_s"]
target = {("mdcsan", "mdc-san", 1): ">= 220", ("mdcsan", "mdc-san", 10): ">= 500", ("mdcsan", "dan", 10): ">= 1000",
          ("mdcsan", "dan", 1): "> SB3"}
print("| implementation | actor | seeds | precision | target | " + " | ".join(f"run {i+1}" for i in range(len(runs))) + " |")
print("|---|---|---|---|---|" + "---|" * len(runs))
for (impl, actor, seeds, prec), v in rows.items():
    name = "Stable-Baselines3 TD3" if impl != "mdcsan" else "mdcsan"
    actor = "dan" if impl != "mdcsan" else actor
    t = target.get((impl, actor, seeds), "")
    print(f"| {name} | {actor} | {seeds} | {prec} | {t} | " + " | ".join("" if x is None else f"{x:.1f}" for x in v) + " |")
