#!/usr/bin/env bash
# `mdcsan bench` of an earlier commit and of the working tree, interleaved (old, new, old, new, ...)
# so that both see the same phases of a machine whose speed drifts. Each bench starts with an empty
# TorchInductor cache of its own, so its warm-up is a cold run's: the random steps, the first
# updates and every compilation (its `warmup_s`); then its steady throughput.
# Usage: [AB_CONFIGS='--actor mdc-san --seeds 0;...'] bash benchmarks/ab_commits.sh OLD_COMMIT [ROUNDS] \
#            > benchmarks/results/ab/ab-OLD-vs-NEW-DATE.txt
# Run from the repository root in the environment that has mdcsan installed; the old commit is
# checked out into a temporary worktree and imported through PYTHONPATH (which the worker
# processes of a 10-seed bench inherit). Every configuration takes bench's defaults, which are what
# a long training run takes on this machine (its workers and precision); the old commit must have
# `mdcsan bench --seeds` as a list (from 5b26d52 on).
set -euo pipefail
old=${1:?usage: bash benchmarks/ab_commits.sh OLD_COMMIT [ROUNDS]}
rounds=${2:-2}
# AB_CONFIGS: the configurations' flags, separated by ";" (default: these four)
IFS=';' read -r -a configs <<< "${AB_CONFIGS:---actor mdc-san --seeds 0 1 2 3 4 5 6 7 8 9;--actor mdc-san --seeds 0;--actor ilc-san --seeds 0;--actor dan --seeds 0 1 2 3 4 5 6 7 8 9}"
tree=$(mktemp -d)
caches=$(mktemp -d)
trap 'git worktree remove --force "$tree"; rm -rf "$caches"' EXIT
git worktree add --detach --force "$tree" "$old" -q
echo "# old = $(git rev-parse --short "$old"), new = working tree at $(git rev-parse --short HEAD); $(date -u +%F), $(nproc) cores"
echo "# version actor seeds workers precision | cold warm-up s | seed-steps/s | update ms | split s"
for ((r = 1; r <= rounds; r++)); do
  for cfg in "${configs[@]}"; do
    for v in old new; do
      src=$PWD/src; [ "$v" = old ] && src=$tree/src
      cache=$caches/$r-$v-$RANDOM
      # shellcheck disable=SC2086  # $cfg is a list of flags
      TORCHINDUCTOR_CACHE_DIR=$cache PYTHONPATH=$src python -m mdcsan.cli bench --env Hopper-v5 --steps 1000 \
        --warmup 300 --json $cfg 2>/dev/null | tail -1 | python -c "import json, sys; r = json.loads(sys.stdin.read()); \
print('$v', r['actor'], r['seeds'], r['processes'], r['precision'], '|', r['warmup_s'], '|', r['seed_steps_per_s'], \
'|', r['update_ms'], '|', r['time_split_s'], flush=True)"
      rm -rf "$cache"
    done
  done
done
