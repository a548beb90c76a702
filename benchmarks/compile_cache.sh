#!/usr/bin/env bash
# Which configurations share compiled code: `mdcsan bench` (mdc-san, bench's defaults) one after
# the other on ONE empty TorchInductor cache, so each warm-up (`warmup_s`: 300 random steps, 100
# updates and every compilation) shows whether the runs before it left code it can use.
#   1. HalfCheetah-v5, seed 0: cold, everything compiles.
#   2. Walker2d-v5, seed 0: another task with the same observation and action sizes (17, 6).
#   3. Walker2d-v5, seed 3: another seed too.
#   4. Hopper-v5, seed 0: other sizes (11, 3).
#   5. HalfCheetah-v5, seeds 0-4: other seeds per worker process (bench's default layout).
# Usage: bash benchmarks/compile_cache.sh > benchmarks/results/ab/compile-cache-DATE.txt
# Run from the repository root in the environment that has mdcsan installed.
set -euo pipefail
cache=$(mktemp -d)
trap 'rm -rf "$cache"' EXIT
echo "# $(git rev-parse --short HEAD), $(date -u +%F), $(nproc) cores; one cache for all, empty at the start"
echo "# task seeds workers precision | warm-up s | seed-steps/s | update ms"
for cfg in "HalfCheetah-v5 0" "Walker2d-v5 0" "Walker2d-v5 3" "Hopper-v5 0" "HalfCheetah-v5 0 1 2 3 4"; do
  read -r env seeds <<< "$cfg"
  # shellcheck disable=SC2086  # $seeds is a list
  TORCHINDUCTOR_CACHE_DIR=$cache python -m mdcsan.cli bench --env "$env" --actor mdc-san --seeds $seeds \
    --steps 300 --warmup 300 --json 2>/dev/null | tail -1 | python -c "import json, sys; \
r = json.loads(sys.stdin.read()); print('$env', '$seeds', r['processes'], r['precision'], '|', r['warmup_s'], '|', \
r['seed_steps_per_s'], '|', r['update_ms'], flush=True)"
done
