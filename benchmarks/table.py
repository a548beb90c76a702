"""Markdown table of `benchmarks/throughput.sh` output (one JSON object per line)."""

import json
import sys

rows = [json.loads(line) for line in open(sys.argv[1]) if line.startswith("{")]
print("| implementation | actor | seeds | precision | fused | steps/s per seed | seed-steps/s | update ms | GFLOP/s | peak RSS MB |")
print("|---|---|---|---|---|---|---|---|---|---|")
for r in rows:
    impl = r.get("impl", "mdcsan")
    print(f"| {impl} | {r['actor']} | {r['seeds']} | {r.get('precision', 'fp32')} | {r.get('fused', '')} | "
          f"{r['steps_per_s_per_seed']:.1f} | {r['seed_steps_per_s']:.1f} | {r.get('update_ms', '')} | "
          f"{r.get('achieved_gflop_per_s', '')} | {r.get('peak_rss_mb', '')} |")
