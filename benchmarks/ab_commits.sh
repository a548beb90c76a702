#!/usr/bin/env bash
# `mdcsan bench` of an earlier commit and of the working tree, interleaved (old, new, old, new, ...)
# so that both see the same phases of a machine whose speed drifts.
# Usage: bash benchmarks/ab_commits.sh OLD_COMMIT [ROUNDS] > benchmarks/results/ab/ab-OLD-vs-NEW-DATE.txt
# Run from the repository root in the environment that has mdcsan installed; the old commit is
# checked out into a temporary worktree and imported through PYTHONPATH.
set -euo pipefail
old=${1:?usage: bash benchmarks/ab_commits.sh OLD_COMMIT [ROUNDS]}
rounds=${2:-2}
tree=$(mktemp -d)
trap 'git worktree remove --force "$tree"' EXIT
git worktree add --detach --force "$tree" "$old" -q
echo "# old = $(git rev-parse --short "$old"), new = working tree at $(git rev-parse --short HEAD); $(date -u +%F), $(nproc) cores"
for ((r = 1; r <= rounds; r++)); do
  for cfg in "--actor mdc-san --seeds 10 --processes 2 --precision bf16-mixed" \
             "--actor dan --seeds 10 --processes 2 --precision bf16-mixed" \
             "--actor mdc-san --seeds 1 --threads 2" \
             "--actor mdc-san --seeds 1 --threads 2 --precision bf16-mixed"; do
    for v in old new; do
      src=$PWD/src; [ "$v" = old ] && src=$tree/src
      PYTHONPATH=$src python -m mdcsan.cli bench --env Hopper-v5 --steps 1000 --warmup 300 --json $cfg 2>/dev/null \
        | tail -1 | python -c "import json, sys; r = json.loads(sys.stdin.read()); print('$v', r['actor'], r['seeds'], \
r['precision'], r['seed_steps_per_s'], 'seed-steps/s', 'split s', r['time_split_s'], flush=True)"
    done
  done
done
