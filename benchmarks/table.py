"""Markdown table of `benchmarks/throughput.sh` or `benchmarks/targets.sh` output (one JSON object per
line), every line in full."""

import json
import sys

rows = [json.loads(line) for line in open(sys.argv[1]) if line.startswith("{")]
print("| implementation | env | actor | seeds | threads | precision | compiled | steps/s per seed | seed-steps/s "
      "| act ms | env ms | update ms | GFLOP/s | peak RSS MB |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
for r in rows:
    impl = r.get("impl", "mdcsan")
    split = r.get("time_split_s")
    procs = r.get("processes", 1)
    # act and env ms per step and process (bench sums the time split over its processes)
    act, env = (f"{split[k] / r['steps'] / procs * 1e3:.2f}" for k in ("act", "env")) if split else ("", "")
    fused = {True: "yes", False: "no"}.get(r.get("fused"), "")
    threads = f"{r.get('threads', '')}" + (f" x {procs} processes" if procs > 1 else "")
    print(f"| {impl} | {r.get('env', '')} | {r['actor']} | {r['seeds']} | {threads} | {r.get('precision', 'fp32')} | "
          f"{fused} | {r['steps_per_s_per_seed']:.1f} | {r['seed_steps_per_s']:.1f} | {act} | {env} | "
          f"{r.get('update_ms', '')} | {r.get('achieved_gflop_per_s', '')} | {r.get('peak_rss_mb', '')} |")
