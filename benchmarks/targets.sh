#!/usr/bin/env bash
# The speed issue's targets, each as a ratio to Stable-Baselines3's TD3 (one seed) measured in the
# same run: absolute figures on these shared machines drift by 1.5x and more between runs, so each
# figure is divided by a baseline measured next to it, in the same phase of the machine. Ours:
# mdc-san 10 seeds, dan 10 seeds and mdc-san 1 seed on Hopper-v5; mdc-san 10 seeds on HalfCheetah-v5
# and on Ant-v5.
#
# Every `mdcsan bench` line runs with bench's default flags (its layout of processes and threads, its
# precision, its compilation): only the task, actor, seeds, steps and warm-up are given. The targets
# are for the defaults, so whatever bench picks by default is what is measured.
#
# Stable-Baselines3 (sb3_throughput.py, one seed, torch's default threads) runs on the same task just
# before and just after each of ours, so every configuration is bracketed by two baseline
# measurements (on Hopper-v5 neighbouring configurations share the one between them); its baseline
# is the mean of those two. targets_table.py pairs them by their timed windows and prints the ratios.
#
# With ALGO=sac (or ddpg) it measures that algorithm instead, ours (`--algo sac`) against
# Stable-Baselines3's (`sb3_throughput.py --algo sac`), the same way: mdc-san and dan, 10 seeds,
# Hopper-v5.
#
# Needs the project's virtual environment activated (or its bin/ first on PATH): `mdcsan` and
# `python` are taken from PATH.
# Usage: bash benchmarks/targets.sh [STEPS [WARMUP]] > benchmarks/results/targets/targets-DATE.jsonl
#        ALGO=sac bash benchmarks/targets.sh [STEPS [WARMUP]] > benchmarks/results/targets/targets-sac-DATE.jsonl
#   STEPS measured steps (default 1000), WARMUP random steps before them (default 300; bench needs
#   at least the batch size, 100)
# then: python benchmarks/targets_table.py benchmarks/results/targets/targets-DATE.jsonl   (one run)
#       python benchmarks/targets_table.py RUN1.jsonl RUN2.jsonl ...   (runs side by side)
#       python benchmarks/table.py benchmarks/results/targets/targets-DATE.jsonl   (one run in full)
set -euo pipefail
steps=${1:-1000}
warmup=${2:-300}
algo=${ALGO:-td3}
here=$(dirname "$0")
ten=(0 1 2 3 4 5 6 7 8 9)

sb3() {
    python "$here/sb3_throughput.py" --algo "$algo" --env "$1" --steps "$steps" --warmup "$warmup"
}

ours() {
    local env=$1 actor=$2
    shift 2
    mdcsan bench --algo "$algo" --env "$env" --actor "$actor" --seeds "$@" --steps "$steps" --warmup "$warmup" --json
}

if [ "$algo" != td3 ]; then
    sb3 Hopper-v5
    ours Hopper-v5 mdc-san "${ten[@]}"
    sb3 Hopper-v5
    ours Hopper-v5 dan "${ten[@]}"
    sb3 Hopper-v5
    exit 0
fi

sb3 Hopper-v5
ours Hopper-v5 mdc-san "${ten[@]}"
sb3 Hopper-v5
ours Hopper-v5 dan "${ten[@]}"
sb3 Hopper-v5
ours Hopper-v5 mdc-san 0
sb3 Hopper-v5

sb3 HalfCheetah-v5
ours HalfCheetah-v5 mdc-san "${ten[@]}"
sb3 HalfCheetah-v5

sb3 Ant-v5
ours Ant-v5 mdc-san "${ten[@]}"
sb3 Ant-v5
