"""The speed issue's targets from `benchmarks/targets.sh` runs, each figure as a ratio to
Stable-Baselines3's same algorithm (TD3, or `ALGO=sac`'s SAC; one seed) on the same task in the
same run:

    python benchmarks/targets_table.py RUN.jsonl                  # one run: figures, baselines, ratios
    python benchmarks/targets_table.py RUN1.jsonl RUN2.jsonl ...  # runs side by side: each run's ratio

A `mdcsan bench` line is matched to its target by its env, actor, seeds and algo fields (lines of no
target are left out; a line without algo is TD3's). Its baseline is the mean of the
Stable-Baselines3 lines of the same env and algorithm measured just before and just after it,
found by their timed windows (the system-wide monotonic clock both scripts report), or, where a
line has no timed window (runs of the earlier targets.sh), the mean of every Stable-Baselines3 line
of that env in the run. A run with lines of one target in several
precisions (the earlier targets.sh measured fp32 and bf16-mixed) gets a row per precision.
"""

from __future__ import annotations

import json
import statistics
import sys
from dataclasses import dataclass
from typing import Any

#: What Stable-Baselines3's lines (sb3_throughput.py) begin their ``impl`` field with.
SB3 = "stable-baselines3"


@dataclass(frozen=True)
class Target:
    """One of the speed issues' targets: a configuration of ours and the least it must reach, as a
    multiple of Stable-Baselines3's steps/s (``gflop`` False) or in update GFLOP/s (``gflop`` True):
    ``least`` where bench trains in bf16-mixed (a CPU with fast bf16 products), ``least_fp32`` where
    it trains in fp32 (a CPU without them; None: no target there, the ratio is reported)."""

    env: str
    actor: str
    seeds: int
    least: float | None
    least_fp32: float | None = None
    gflop: bool = False
    algo: str = "td3"

    def least_for(self, precision: str) -> float | None:
        """The target for a line of ``precision``."""
        return self.least_fp32 if precision == "fp32" else self.least

    @property
    def name(self) -> str:
        """The configuration and, for the GFLOP/s target, what is measured."""
        what = ": update GFLOP/s" if self.gflop else ""
        algo = f" --algo {self.algo}" if self.algo != "td3" else ""
        return f"{self.actor}{algo} {self.seeds} seed{'s' if self.seeds > 1 else ''}, {self.env}{what}"

    def goal(self, precision: str) -> str:
        """The target for ``precision`` as printed: a ratio or GFLOP/s, or a dash where it has none."""
        least = self.least_for(precision)
        if least is None:
            return "–"
        return f">= {least:g} GFLOP/s" if self.gflop else f">= {least:g}x"

    def matches(self, line: dict[str, Any]) -> bool:
        """Whether ``line`` (one `mdcsan bench --json` object) measured this target's configuration."""
        return ((line.get("env"), line.get("actor"), line.get("seeds"), line.get("algo", "td3"))
                == (self.env, self.actor, self.seeds, self.algo))


TARGETS = (
    Target("Hopper-v5", "mdc-san", 10, 5.0, 4.0),
    Target("Hopper-v5", "dan", 10, 9.0, 7.0),
    Target("Hopper-v5", "mdc-san", 1, 1.6, 1.5),
    Target("HalfCheetah-v5", "mdc-san", 10, 4.0),
    Target("Ant-v5", "mdc-san", 10, 4.0, 2.5),
    Target("Hopper-v5", "mdc-san", 10, 250.0, gflop=True),
    # the algorithms issue's SAC speed check: measured, no target set
    Target("Hopper-v5", "mdc-san", 10, None, algo="sac"),
    Target("Hopper-v5", "dan", 10, None, algo="sac"),
)


@dataclass(frozen=True)
class Figure:
    """What one bench line gives a target: ours, its baseline, and the figure held against the target."""

    line: dict[str, Any]
    baseline: float | None
    value: float | None

    @property
    def layout(self) -> str:
        """Processes and threads as bench reports them."""
        procs, threads = self.line.get("processes", 1), self.line.get("threads", "?")
        return (f"{procs} processes x " if procs > 1 else "") + f"{threads} thread{'' if threads == 1 else 's'}"


def read_run(path: str) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The `mdcsan bench` lines and the Stable-Baselines3 lines of one targets.sh output file."""
    with open(path) as f:
        lines = [json.loads(line) for line in f if line.startswith("{")]
    sb3 = [r for r in lines if str(r.get("impl", "")).startswith(SB3)]
    ours = [r for r in lines if r.get("impl", "mdcsan") == "mdcsan"]
    return ours, sb3


def baseline(line: dict[str, Any], sb3: list[dict[str, Any]]) -> float | None:
    """Stable-Baselines3's steps/s against which ``line`` is measured: the mean of the same env's
    lines just before and just after it, or of all of them where timed windows are missing."""
    same = [s for s in sb3 if (s.get("env"), s.get("algo", "td3")) == (line.get("env"), line.get("algo", "td3"))]
    window = line.get("timed_window")
    if window and same and all("timed_window" in s for s in same):
        before = [s for s in same if s["timed_window"][1] <= window[0]]
        after = [s for s in same if s["timed_window"][0] >= window[1]]
        same = ([max(before, key=lambda s: s["timed_window"][1])] if before else []) + (
            [min(after, key=lambda s: s["timed_window"][0])] if after else [])
    return statistics.mean(s["seed_steps_per_s"] for s in same) if same else None


def figures(path: str) -> dict[tuple[Target, str], Figure]:
    """Each target's figure in one run, keyed by the target and the line's precision."""
    ours, sb3 = read_run(path)
    found: dict[tuple[Target, str], Figure] = {}
    for target in TARGETS:
        for line in filter(target.matches, ours):
            key = (target, line.get("precision", "fp32"))
            if key in found:
                sys.exit(f"{path}: more than one line for {target.name} in {key[1]}")
            base = baseline(line, sb3)
            if target.gflop:
                value = line.get("achieved_gflop_per_s")
            else:
                value = line["seed_steps_per_s"] / base if base else None
            found[key] = Figure(line, base, value)
    return found


def row_keys(runs: list[dict[tuple[Target, str], Figure]]) -> list[tuple[Target, str]]:
    """Every target of the algorithms the runs measured, once per precision it was measured in (in
    the order of TARGETS), or once with no precision where no run measured it."""
    algos = {k[0].algo for run in runs for k in run} or {t.algo for t in TARGETS}
    keys = []
    for target in (t for t in TARGETS if t.algo in algos):
        seen = [k for run in runs for k in run if k[0] == target]
        keys += list(dict.fromkeys(seen)) or [(target, "")]
    return keys


def fmt(target: Target, value: float | None) -> str:
    """A ratio or GFLOP/s figure for a cell; empty when not measured."""
    if value is None:
        return ""
    return f"{value:.1f}" if target.gflop else f"{value:.2f}x"


def met(target: Target, value: float | None, precision: str) -> str:
    """Whether ``value`` (of a line of ``precision``) reaches the target."""
    least = target.least_for(precision)
    if value is None:
        return "not measured"
    return "no target" if least is None else "yes" if value >= least else "no"


def one_run(path: str) -> None:
    """Print one run's figures: ours, the baseline, the ratio and the target, per target."""
    run = figures(path)
    print("| target | precision | layout | ours, seed-steps/s | Stable-Baselines3, steps/s (same algorithm and task, "
          "same run) | achieved | target | met |")
    print("|---|---|---|---|---|---|---|---|")
    for key in row_keys([run]):
        target, precision = key
        fig = run.get(key)
        ours = "" if fig is None or target.gflop else f"{fig.line['seed_steps_per_s']:.1f}"
        base = "" if fig is None or fig.baseline is None or target.gflop else f"{fig.baseline:.1f}"
        value = None if fig is None else fig.value
        print(f"| {target.name} | {precision} | {'' if fig is None else fig.layout} | {ours} | {base} | "
              f"{fmt(target, value)} | {target.goal(precision)} | {met(target, value, precision)} |")


def side_by_side(paths: list[str]) -> None:
    """Print each run's ratio (or GFLOP/s) per target, their median and how many runs met it, then
    each run's Stable-Baselines3 steps/s per task (the mean of its lines of that task)."""
    runs = [figures(path) for path in paths]
    print("| target | precision | goal | " + " | ".join(f"run {i + 1}" for i in range(len(runs)))
          + " | median | met in |")
    print("|---|---|---|" + "---|" * (len(runs) + 2))
    for key in row_keys(runs):
        target, precision = key
        values = [None if key not in run else run[key].value for run in runs]
        measured = [v for v in values if v is not None]
        median = fmt(target, statistics.median(measured)) if measured else ""
        least = target.least_for(precision)
        hits = f"{sum(v >= least for v in measured)} of {len(measured)}" if measured and least is not None else ""
        cells = " | ".join(fmt(target, v) for v in values)
        print(f"| {target.name} | {precision} | {target.goal(precision)} | {cells} | {median} | {hits} |")
    sb3_runs = [read_run(path)[1] for path in paths]
    for impl, env in dict.fromkeys((s.get("impl"), s.get("env")) for run in sb3_runs for s in run):
        means = [statistics.mean(s["seed_steps_per_s"] for s in same) if same else None
                 for same in ([s for s in run if (s.get("impl"), s.get("env")) == (impl, env)] for run in sb3_runs)]
        cells = " | ".join("" if m is None else f"{m:.1f}" for m in means)
        median = statistics.median(m for m in means if m is not None)
        print(f"| {impl}, {env}: steps/s |  |  | {cells} | {median:.1f} |  |")


def main(paths: list[str]) -> None:
    """One run in detail, or several side by side."""
    if not paths:
        sys.exit(__doc__)
    if len(paths) == 1:
        one_run(paths[0])
    else:
        side_by_side(paths)


if __name__ == "__main__":
    main(sys.argv[1:])
