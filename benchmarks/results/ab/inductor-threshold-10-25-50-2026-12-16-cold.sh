#!/usr/bin/env bash
# threshold A/B: 10 (HEAD), 25 (HEAD edited), 50 (fdbc882, Inductor's default), mdc-san 10 seeds bench defaults, cold caches
export PATH=/work/main/.venv/bin:$PATH
for r in 1 2; do
  for v in 10:/work/main/src 25:/tmp/wt20/src 50:/tmp/wt50/src; do
    th=${v%%:*}; src=${v#*:}; cache=$(mktemp -d)
    TORCHINDUCTOR_CACHE_DIR=$cache PYTHONPATH=$src python -m mdcsan.cli bench --env Hopper-v5 --steps 1000 --warmup 300 --json \
      --actor mdc-san --seeds 0 1 2 3 4 5 6 7 8 9 2>/dev/null | tail -1 | python -c "import json, sys; r = json.loads(sys.stdin.read()); \
print('threshold $th', r['seeds'], r['processes'], r['precision'], '|', r['warmup_s'], '|', r['seed_steps_per_s'], '|', r['update_ms'], '|', r['time_split_s'], flush=True)"
    rm -rf $cache
  done
done
