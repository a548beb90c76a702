#!/usr/bin/env bash
# The speed issue's target table, measured side by side in one run on this machine.
# Usage: bash benchmarks/throughput.sh [STEPS] [THREADS] > benchmarks/results/throughput/throughput-DATE.jsonl
# then: python benchmarks/table.py benchmarks/results/throughput/throughput-DATE.jsonl
# The compiled configurations compile on first use (minutes per shape with a cold cache; the
# warm-up absorbs it and the JSON reports it as warmup_s).
set -euo pipefail
steps=${1:-1000}
threads=${2:-2}
b="mdcsan bench --env Hopper-v5 --steps $steps --warmup 300 --threads $threads --json"
$b --actor mdc-san --seeds 0
$b --actor mdc-san --seeds 0 --precision bf16-mixed
$b --actor mdc-san --seeds 0 --no-fused
$b --actor mdc-san --seeds 0 1 2 3 4 5 6 7 8 9
$b --actor mdc-san --seeds 0 1 2 3 4 5 6 7 8 9 --precision bf16-mixed
$b --actor mdc-san --seeds 0 1 2 3 4 5 6 7 8 9 --no-fused
$b --actor dan --seeds 0 1 2 3 4 5 6 7 8 9
$b --actor dan --seeds 0 1 2 3 4 5 6 7 8 9 --precision bf16-mixed
$b --actor dan --seeds 0
$b --actor dan --seeds 0 --no-fused
python "$(dirname "$0")/sb3_throughput.py" --env Hopper-v5 --steps "$steps" --warmup 300 --threads "$threads"
