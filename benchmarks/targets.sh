#!/usr/bin/env bash
# The speed issue's targets on 2 CPU cores, side by side in one run: one seed uses both cores as two
# torch threads; ten seeds run as two training processes of five seeds, one thread each (as two
# `mdcsan train` runs of seeds 0-4 and 5-9 side by side would).
# Usage: bash benchmarks/targets.sh [STEPS] > benchmarks/results/targets/targets-DATE.jsonl
# then: python benchmarks/table.py benchmarks/results/targets/targets-DATE.jsonl   (one run in full)
#       python benchmarks/targets_table.py RUN1.jsonl RUN2.jsonl ...        (runs side by side)
set -euo pipefail
steps=${1:-1000}
b="mdcsan bench --env Hopper-v5 --steps $steps --warmup 300 --json"
$b --actor mdc-san --seeds 0 --threads 2
$b --actor mdc-san --seeds 0 --threads 2 --precision bf16-mixed
$b --actor mdc-san --seeds 0 1 2 3 4 5 6 7 8 9 --processes 2
$b --actor mdc-san --seeds 0 1 2 3 4 5 6 7 8 9 --processes 2 --precision bf16-mixed
$b --actor dan --seeds 0 1 2 3 4 5 6 7 8 9 --processes 2
$b --actor dan --seeds 0 1 2 3 4 5 6 7 8 9 --processes 2 --precision bf16-mixed
$b --actor dan --seeds 0 --threads 2
python "$(dirname "$0")/sb3_throughput.py" --env Hopper-v5 --steps "$steps" --warmup 300 --threads 2
