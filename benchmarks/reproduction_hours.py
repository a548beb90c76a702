"""Expected hours of experiment grids on this machine, from `mdcsan bench` of each configuration.

    python benchmarks/reproduction_hours.py measure results/paper-main-300k/grids/*.toml \
        --out benchmarks/results/hours/hours-DATE.jsonl      # one bench per configuration
    python benchmarks/reproduction_hours.py table benchmarks/results/hours/hours-DATE.jsonl

With `--seeds-per-run K`, `measure` benches the blocks of at most K seeds that `mdcsan experiment
--seeds-per-run K` trains as processes of their own (run folders `NAME_seedsA-B`), one block of
each size, and `table` gives the hours of one such run and how many runs there are. Under
`taskset -c CORE` the bench sees one core, as a grid run pinned to that core does.

`measure` runs, for every configuration of the grids, `mdcsan bench` with the configuration's
task, actor, coding, neuron, seeds and evaluation episodes and bench's own speed choices (those a
training run of the grid takes: the machine's layout of worker processes and precision), and
appends its JSON line, with the configuration's name and step counts, to --out. Run it on a quiet
machine: a benchmark beside a training run measures nothing.

`table` turns the lines into hours per configuration, as `mdcsan experiment` runs a grid on one
machine (one configuration after another, each on all its workers):

    hours = max over worker processes of (training + evaluation) / 3600
    training   = total_steps / (that process's steps per second per seed)
    evaluation = (total_steps / eval_every) * 1000 steps * (eval_episodes * env + act)

with ``env`` the process's environment time per environment step of one seed and ``act`` its
acting time per step, both measured by bench's timed training steps. Upper bounds on both parts:
the random start steps are counted as training steps (they make no update), and every evaluation
episode is counted at the 1000 steps of a time limit (a falling Hopper ends sooner).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from mdcsan.config import train_flags
from mdcsan.experiment import Configuration, expand_grid, load_grid, select_tasks, split_seeds

#: Steps of an evaluation episode counted per evaluation (Gymnasium's MuJoCo time limit).
EPISODE_STEPS = 1000


def bench_command(c: Configuration, steps: int, warmup: int) -> list[str]:
    """The `mdcsan bench` command measuring configuration ``c`` with bench's speed choices."""
    # bench's own default evaluation is 2 episodes, so the grid's count is always given
    return ["mdcsan", "bench", *train_flags(c.train, ["env", "actor", "coding", "neuron", "seeds"]),
            "--eval-episodes", str(c.train.eval_episodes), "--steps", str(steps), "--warmup", str(warmup), "--json"]


def measure(args: argparse.Namespace) -> int:
    configurations = []
    for c in select_tasks([c for g in args.grids for c in expand_grid(load_grid(g))], args.envs):
        # blocks of the same size train at the same speed: bench the first, count the others
        sizes: dict[int, list[Configuration]] = {}
        for block in split_seeds([c], args.seeds_per_run):
            sizes.setdefault(len(block.train.seeds), []).append(block)
        configurations += [(same[0], len(same)) for same in sizes.values()]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for i, (c, blocks) in enumerate(configurations, 1):
        cmd = bench_command(c, args.steps, args.warmup)
        print(f"[{i}/{len(configurations)}] {c.name}: {' '.join(cmd)}", file=sys.stderr, flush=True)
        # this interpreter's mdcsan, so that the script runs without the environment activated
        done = subprocess.run([str(Path(sys.executable).with_name("mdcsan")), *cmd[1:]], capture_output=True, text=True)
        if done.returncode != 0:
            print(f"  failed (exit {done.returncode}): {done.stderr.strip()[-500:]}", file=sys.stderr)
            continue
        result = json.loads(done.stdout.strip().splitlines()[-1])
        t = c.train
        result.update(configuration=c.name, blocks=blocks, total_steps=t.total_steps, eval_every=t.eval_every,
                      eval_episodes=t.eval_episodes)
        with args.out.open("a") as f:
            f.write(json.dumps(result) + "\n")
    return 0


def hours(r: dict[str, Any]) -> tuple[float, float]:
    """(training hours, evaluation hours) of the slowest worker process of bench line ``r``."""
    worst = (0.0, 0.0)
    for p in r.get("per_process") or [r]:
        split = p["time_split_s"]
        env = split["env"] / (p["steps"] * p["seeds"])
        act = split["act"] / p["steps"]
        train_s = r["total_steps"] / p["steps_per_s_per_seed"]
        eval_s = r["total_steps"] / r["eval_every"] * EPISODE_STEPS * (r["eval_episodes"] * p["seeds"] * env + act)
        if train_s + eval_s > sum(worst) * 3600:
            worst = (train_s / 3600, eval_s / 3600)
    return worst


def table(args: argparse.Namespace) -> int:
    lines = [json.loads(line) for path in args.files for line in path.read_text().splitlines() if line.strip()]
    print("| configuration | runs | layout | precision | steps/s per seed | training h | evaluation h "
          "| hours per run |")
    print("|---|---:|---|---|---:|---:|---:|---:|")
    total = 0.0
    for r in lines:
        train_h, eval_h = hours(r)
        runs = r.get("blocks", 1)
        total += runs * (train_h + eval_h)
        per_process = " + ".join(str(p["seeds"]) for p in r.get("per_process") or [r])
        layout = f"{r['processes']} process{'es' if r['processes'] != 1 else ''} ({per_process} seeds), " \
                 f"{r['threads']} thread{'s' if r['threads'] != 1 else ''} each"
        print(f"| {r['configuration']} | {runs} | {layout} | {r['precision']} | {r['steps_per_s_per_seed']:.1f} | "
              f"{train_h:.2f} | {eval_h:.2f} | {train_h + eval_h:.2f} |")
    print(f"| all, one after another | | | | | | | {total:.1f} |")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    m = sub.add_parser("measure", help="bench every configuration of the grids")
    m.add_argument("grids", nargs="+", help="grid TOML files or shipped grid names")
    m.add_argument("--out", type=Path, required=True, help="JSON lines file to append to")
    m.add_argument("--steps", type=int, default=1000, help="bench's measured steps (default 1000)")
    m.add_argument("--warmup", type=int, default=300, help="bench's random steps first (default 300)")
    m.add_argument("--envs", nargs="+", metavar="TASK", help="only the configurations of these tasks (default: all)")
    m.add_argument("--seeds-per-run", type=int, metavar="K",
                   help="bench each block of at most K seeds, as mdcsan experiment --seeds-per-run K runs them "
                   "(default: each configuration's seeds together)")
    m.set_defaults(func=measure)
    t = sub.add_parser("table", help="expected hours from measured lines")
    t.add_argument("files", nargs="+", type=Path)
    t.set_defaults(func=table)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
