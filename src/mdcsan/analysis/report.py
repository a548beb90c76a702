"""``mdcsan report``: run folders to the paper's learning curves (Fig. 3, 4, 6) and Table 1.

A configuration is the actor plus every actor option that differs from that actor's default (so
``mdc-san`` with the ``pop-det`` coding is ``mdc-san (coding=pop-det)``), and the algorithm and
training conventions where they are not the defaults (``dan (algo=sac)``). A task is the Gymnasium
id and the keyword arguments of ``gymnasium.make`` its runs made it with (``--env-kwargs``), named
beside the id where there are any (:func:`task_label`: ``Walker2d-v5 (xml_file=walker2d.xml)``,
a task of its own). Runs of the same task and configuration in several folders are merged: their
seeds are pooled (a seed may appear in only one of them). Other settings of the runs (the
algorithm's hyper-parameters, total steps) are not compared.

Statistics (see :mod:`mdcsan.analysis.stats`): the curve and the Table 1 number at each evaluation
step average the seeds evaluated at that step; NaN returns are dropped; the table number is the
maximum of the raw (unsmoothed) seed average; the final return of a seed is its return at its last
evaluation, summarised by the IQM over seeds with a 95% percentile-bootstrap interval.
Below Table 1, ``table.md`` sets our rows beside the published tables (the paper's Table 1 and an
independent re-run, :mod:`mdcsan.analysis.published`), checks the paper's orderings (MDC-SAN
above Pop-DAN above DAN; Fig. 4's C_poi below and C_pop above the other codings; a learned theta
not below theta*; DN above LIF) and Fig. 4's codings claimed alike task by task on the rows
present, and gives Agarwal et al.'s statistics (:mod:`mdcsan.analysis.aggregate`): each
claim's probability of improvement, and across tasks the IQM of the final returns normalised by
DAN's, with performance profiles.
``until`` (``--until``) keeps only the evaluations at steps up to it, so that runs of different
lengths compare at one budget (the first 100k steps of a 300k run beside 100k runs): every number,
the energy table's firing rates included, is then what a run stopped at that step would give.

Figures use matplotlib's object API (``Figure``, no pyplot), rendered to PNG by the Agg backend.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import re
import textwrap
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from ..actors import ACTORS, default_options, recorded_options
from ..config import TrainConfig, env_value_word, from_record, read_record, with_protocol
from ..errors import UserError
from . import aggregate, energy, published
from .stats import (
    final_returns,
    iqm,
    iqm_bootstrap_ci,
    max_of_seed_average,
    mean_after,
    seed_average,
    smooth,
)
from .tables import write_rows

#: Default width, in evaluations, of the centred moving average applied to the curves.
DEFAULT_SMOOTH = 5
#: Bootstrap resamples behind the final-return interval.
N_BOOT = 10_000
#: Options named first in a configuration's label, in this order; the others follow sorted.
LEADING_OPTIONS = ("coding", "neuron")
#: The algorithm and the training conventions that make a configuration of their own (in its
#: label, e.g. ``dan (algo=sac)``) where a run's config.json has a value other than ``mdcsan
#: train``'s default.
CONVENTIONS = ("algo", "log_std", "protocol", "obs_norm", "update_start", "update_every", "norm_every")
#: Actor options a ``--protocol`` preset may set (not named in the label when they are the preset's).
PROTOCOL_SETTINGS = ("det_threshold",)

TABLE_COLUMNS = (
    "task", "configuration", "actor", "max_avg_return", "max_avg_step", "max_avg_seeds", "final_iqm",
    "final_ci_low", "final_ci_high", "after_start_iqm", "after_start_ci_low", "after_start_ci_high", "n_seeds",
    "final_step_min", "final_step_max", "runs",
)

#: The configurations of the paper's Fig. 3 (its three actors as it trains them): the first panel
#: of a task's curves; the panels after it draw them again, dashed, for reference.
FIG3_CONFIGURATIONS = ("dan", "pop-dan", "mdc-san")

#: The most configurations whose curves share one panel: a small comparison (an algorithm against
#: Stable-Baselines3's, one actor under two algorithms) reads best on one set of axes.
ONE_PANEL = 4
#: The titles of a curve panel of Fig. 3's configurations, and of one holding every configuration:
#: a figure of that one panel is titled by its task alone.
FIG3_PANEL, ALL_PANEL = "Fig. 3's actors", "all configurations"

#: Columns of ``rates_TASK.csv``: each spiking configuration's firing rate per layer (spikes per
#: neuron and timestep) at each evaluation step, averaged over the seeds evaluated there.
RATE_COLUMNS = ("task", "configuration", "layer", "step", "rate_mean", "rate_std", "n_seeds")


@dataclass(frozen=True)
class Run:
    """One run folder: its task (:func:`task_label`), configuration label, evaluations (one dict
    per row, keys ``seed`` (int), ``step`` (int), ``return_mean`` (float, NaN when missing)), the
    steps of its random phase, the training conventions that differ from the defaults (as in the
    label, e.g. ``"obs_norm=clip"``; empty for none), every actor option, defaults filled in, as
    JSON stores them, the MuJoCo version it trained with (empty where the record has none), and
    the task's Gymnasium id (``env``) and keyword arguments (``env_kwargs``; empty for the
    defaults), and the algorithm that trained it (``algo``)."""

    path: Path
    task: str
    actor: str
    configuration: str
    evaluations: list[dict[str, Any]]
    start_steps: int
    conventions: str = ""
    options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    mujoco: str = ""
    env: str = ""
    env_kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    algo: str = "td3"


def configuration_label(actor: str, options: Mapping[str, Any]) -> str:
    """``actor`` followed by the options whose values differ from the actor's defaults, e.g.
    ``"lif-san (coding=pop-det)"``; an unknown actor shows all its options."""
    defaults = _actor_defaults(actor, options)
    differ = {k: v for k, v in options.items() if k not in defaults or _plain(v) != defaults[k]}
    if not differ:
        return actor
    names = [k for k in LEADING_OPTIONS if k in differ] + sorted(k for k in differ if k not in LEADING_OPTIONS)
    return f"{actor} ({', '.join(f'{k}={_format_option(differ[k])}' for k in names)})"


def task_label(env: str, env_kwargs: Mapping[str, Any]) -> str:
    """A task as the report names it: its Gymnasium id ``env``, followed by the keyword arguments
    of ``gymnasium.make`` its runs gave, sorted, where there are any (``Walker2d-v5
    (xml_file=walker2d.xml)``)."""
    if not env_kwargs:
        return env
    return f"{env} ({', '.join(f'{k}={env_value_word(env_kwargs[k])}' for k in sorted(env_kwargs))})"


def load_run(run_dir: Path, until: int | None = None) -> Run:
    """Read a run folder's ``config.json`` and ``evaluations.csv`` (only the evaluations at steps
    up to ``until`` when given); any problem raises :class:`UserError` naming the folder."""
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise UserError(f"run folder {run_dir} does not exist")
    if not run_dir.is_dir():
        raise UserError(f"{run_dir} is not a folder; pass run folders written by `mdcsan train`")
    config_path = run_dir / "config.json"
    config = read_record(run_dir, ("env", "actor"))
    if not all(isinstance(config[k], str) for k in ("env", "actor")):
        raise UserError(f"{config_path} must hold strings 'env' and 'actor'")
    options = config.get("actor_options") or {}
    if not isinstance(options, dict):
        raise UserError(f"'actor_options' in {config_path} must be a JSON object")
    options = recorded_options(config["actor"], options)
    if not isinstance(config.get("env_kwargs", {}), dict):
        raise UserError(f"'env_kwargs' in {config_path} must be a JSON object")
    env_kwargs = from_record({"env_kwargs": config.get("env_kwargs", {})}).env_kwargs
    evaluations = _read_evaluations(run_dir, config.get("seeds"))
    if until is not None:
        evaluations = [e for e in evaluations if e["step"] <= until]
        if not evaluations:
            raise UserError(f"{run_dir} has no evaluation at or before step {until} (--until); "
                            f"raise --until or leave the folder out")
    # a --protocol's preset counts as the default of the conventions it sets: the label names the
    # protocol and only what differs from it
    baseline = {**dataclasses.asdict(TrainConfig()),
                **with_protocol({"actor": config["actor"], "protocol": config.get("protocol")}), "protocol": None}
    conventions = {k: config[k] for k in CONVENTIONS if k in config and config[k] != baseline[k]}
    options = {k: v for k, v in options.items() if not (k in PROTOCOL_SETTINGS and v == baseline.get(k))}
    defaults = TrainConfig()
    start_steps = config.get("start_steps", defaults.start_steps)
    if not isinstance(start_steps, int):
        raise UserError(f"'start_steps' in {config_path} must be a whole number")
    label = configuration_label(config["actor"], {**options, **conventions})
    versions = config.get("versions")
    return Run(run_dir, task_label(config["env"], env_kwargs), config["actor"], label, evaluations, start_steps,
               ", ".join(f"{k}={_format_option(conventions[k])}" for k in sorted(conventions)),
               {**_actor_defaults(config["actor"], options), **_plain(options)},
               str(versions.get("mujoco", "")) if isinstance(versions, dict) else "", config["env"], env_kwargs,
               str(config.get("algo", defaults.algo)))


def make_report(run_dirs: list[Path], out: Path, smooth: int = DEFAULT_SMOOTH,
                until: int | None = None) -> dict[str, Any]:
    """Write learning curves (one PNG per task, ``curves_TASK.png``), ``table.md`` (Table 1, then the
    published numbers beside ours and the paper's orderings checked, where the runs' actors and
    tasks have them), ``table.csv`` (Table 1) and, for each task with both of Fig. 6's
    configurations (MDC-SAN with dynamic and with LIF neurons, C_pop), their curves alone
    (``fig6_TASK.png``), and for each task with two or more of Fig. 4's codings of MDC-SAN, their
    curves beside their Table 1 numbers and final IQMs (``fig4_TASK.png``) into ``out``; for each
    task with spiking runs, their firing rates per layer over training (``rates_TASK.csv``,
    ``rates_TASK.png``). Where the paper's orderings are checked, their probabilities of
    improvement (``improvement.csv``); where Fig. 4's codings claimed alike are, their verdicts
    and probabilities of improvement (``alike.csv``); where two tasks or more
    have DAN and another configuration at its budget, the IQM of the final returns normalised by
    DAN's (``aggregate.csv``) and the performance profiles (``profiles.csv``, ``profiles.png``).

    Args:
        run_dirs: run folders; those of the same task and configuration are merged (seeds pooled).
        out: output folder, created if needed.
        smooth: width, in evaluations, of the centred moving average applied to each curve (1: none).
        until: when given, only the evaluations (and firing rates) at steps up to it count.

    Returns:
        ``{"figures": {task: path}, "fig6": {task: path}, "fig4": {task: path}, "rates": {task: figure path},
        "table_md": path, "table_csv": path,
        "rows": [table row dicts],
        "energy": [paths], "improvement": path or None, "alike": path or None, "aggregate": [paths]}``;
        the energy table and figure (``mdcsan energy``) of every spiking run whose evaluations
        recorded firing rates; the aggregate's CSVs and figure, none where fewer than two tasks
        have DAN and another configuration.
    """
    if smooth < 1:
        raise UserError(f"--smooth must be at least 1 (1 means no smoothing), got {smooth}")
    if not run_dirs:
        raise UserError("give at least one run folder")
    if until is not None and until < 1:
        raise UserError(f"--until must be a step count of at least 1, got {until}")
    resolved = [Path(d).resolve() for d in run_dirs]
    for i, d in enumerate(resolved):
        if d in resolved[:i]:
            raise UserError(f"run folder {run_dirs[i]} is given twice")
    groups = _merge([load_run(Path(d), until) for d in run_dirs])
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)

    rows = [_table_row(task, label, runs) for (task, label), runs in groups.items()]
    colours = _colours(sorted({label for _, label in groups}, key=_configuration_order))
    figures, neuron_figures, coding_figures, rate_figures = {}, {}, {}, {}
    # the folders of each configuration whose evaluations recorded firing rates (spiking runs)
    spiking = {key: [r.path for r in runs if _has_firing_rates(r.path)] for key, runs in groups.items()}
    for task in sorted({task for task, _ in groups}):
        task_groups = {label: runs for (t, label), runs in groups.items() if t == task}
        figures[task] = _plot_task(task, curve_panels(list(task_groups)), task_groups, colours, smooth,
                                   out / f"curves_{_file_safe(task)}.png")
        rates = [row for label in task_groups for row in rate_rows(task, label, spiking[task, label], until)]
        if rates:
            stem = out / f"rates_{_file_safe(task)}"
            write_rows(rates, RATE_COLUMNS, stem.with_suffix(".csv"))
            rate_figures[task] = _plot_rates(task, rates, colours, stem.with_suffix(".png"))
        fig6 = {label for c in published.orderings([r for r in rows if r["task"] == task])
                if c["claim"] == published.FIG6_CLAIM for label in (c["higher"], c["lower"])}
        if fig6:
            pair = [label for label in task_groups if label in fig6]
            neuron_figures[task] = _plot_task(task, [(published.FIG6_COMPARISON, pair)], task_groups, colours,
                                              smooth, out / f"fig6_{_file_safe(task)}.png")
        of_task = [r for r in rows if r["task"] == task]
        codings = fig4_configurations(of_task)
        if codings:
            coding_figures[task] = _plot_fig4(task, codings, task_groups, {r["configuration"]: r for r in of_task},
                                              colours, smooth, out / f"fig4_{_file_safe(task)}.png")
    table_csv = out / "table.csv"
    table_md = out / "table.md"
    _write_csv(rows, table_csv)
    improvement = aggregate.improvement_rows(rows, N_BOOT)
    alike = aggregate.alike_rows(rows, N_BOOT)
    agg = aggregate.aggregate(rows)
    scored = aggregate.aggregate_rows(agg, N_BOOT) if agg is not None else []
    table_md.write_text(_markdown(rows) + _improvement_markdown(improvement) + _alike_markdown(rows, alike)
                        + _aggregate_markdown(agg, scored))
    written: dict[str, Any] = {"figures": figures, "fig6": neuron_figures, "fig4": coding_figures,
                               "rates": rate_figures, "table_md": table_md, "table_csv": table_csv, "rows": rows,
                               "improvement": None, "alike": None, "aggregate": []}
    if improvement:
        written["improvement"] = out / "improvement.csv"
        write_rows(improvement, aggregate.IMPROVEMENT_COLUMNS, written["improvement"])
    if alike:
        written["alike"] = out / "alike.csv"
        write_rows(alike, aggregate.ALIKE_COLUMNS, written["alike"])
    if agg is not None:
        profile = aggregate.profile_rows(agg, aggregate.profile_taus(agg), N_BOOT)
        paths = [out / "aggregate.csv", out / "profiles.csv", out / "profiles.png"]
        write_rows(scored, aggregate.AGGREGATE_COLUMNS, paths[0])
        write_rows(profile, aggregate.PROFILE_COLUMNS, paths[1])
        _plot_profiles(agg, profile, colours, paths[2])
        written["aggregate"] = paths
    written["energy"] = []
    for (task, label), dirs in spiking.items():
        if dirs:
            # one table per configuration: the seeds of all its folders, as in Table 1
            rows_e = sorted((row for d in dirs for row in energy.energy_table(d, until)), key=lambda r: r["seed"])
            stem = out / f"energy_{_file_safe(task)}_{_file_safe(label)}"
            energy.write_csv(rows_e, stem.with_suffix(".csv"))
            energy.plot(rows_e, stem.with_suffix(".png"))
            written["energy"] += [stem.with_suffix(".csv"), stem.with_suffix(".png")]
    return written


def _has_firing_rates(run_dir: Path) -> bool:
    """A spiking run whose evaluations recorded firing rates (energy needs them)."""
    path = run_dir / "firing_rates.csv"
    return path.exists() and len(path.read_text().splitlines()) > 1


def rate_rows(task: str, label: str, run_dirs: list[Path], until: int | None = None) -> list[dict[str, Any]]:
    """The firing rates of one configuration's spiking run folders (their seeds pooled), per layer
    and evaluation step: rows of :data:`RATE_COLUMNS`, the mean and standard deviation over the
    seeds with a rate at that step; with ``until``, only the steps at or before it. Empty for no
    folders."""
    by_layer: dict[str, tuple[list[int], list[int], list[float]]] = {}
    for run_dir in run_dirs:
        for seed, steps in energy.read_firing_rates(run_dir / "firing_rates.csv", until).items():
            for step, rates in steps.items():
                for layer, rate in rates.items():
                    seeds, layer_steps, values = by_layer.setdefault(layer, ([], [], []))
                    seeds.append(seed)
                    layer_steps.append(step)
                    values.append(rate)
    rows = []
    for layer in _layer_order(set(by_layer)):
        avg = seed_average(*by_layer[layer])
        rows += [{"task": task, "configuration": label, "layer": layer, "step": int(step), "rate_mean": float(m),
                  "rate_std": float(s), "n_seeds": int(n)}
                 for step, m, s, n in zip(avg.steps, avg.mean, avg.std, avg.n_seeds, strict=True)]
    return rows


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the ``report`` subcommand."""
    parser = subparsers.add_parser(
        "report",
        help="learning curves and Table 1 from run folders",
        description="Learning curves per task (mean over seeds with a band of half a standard deviation) and "
        "the paper's Table 1 (max over evaluations of the seed-averaged return, with the final return's IQM and "
        "95% bootstrap CI), set beside the paper's Table 1 and an independent re-run (both at 1M steps), with the "
        "paper's claims (MDC-SAN above Pop-DAN above DAN; Fig. 4's input codings, with a figure per task; a "
        "learned theta not below theta*; DN above LIF) checked task by task, each with its "
        "probability of improvement, and across tasks the final returns normalised by DAN's (IQM and performance "
        "profiles; Agarwal et al., NeurIPS 2021); for spiking runs, their firing rates per layer over training and "
        "their energy per action. Folders of the same task and configuration are merged.",
    )
    parser.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR",
                        help="run folders written by `mdcsan train`")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for the figures and tables")
    parser.add_argument("--smooth", type=int, default=DEFAULT_SMOOTH, metavar="N",
                        help=f"centred moving average over N evaluations for the curves, 1 for none "
                        f"(default {DEFAULT_SMOOTH}); the table is never smoothed")
    parser.add_argument("--until", type=int, metavar="STEP",
                        help="use only the evaluations at steps up to STEP, to compare runs of different lengths "
                        "at one budget (e.g. the first 100000 steps of 300000-step runs); default: all")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Run ``mdcsan report`` from parsed arguments; prints what it wrote."""
    written = make_report(args.run_dirs, args.out, args.smooth, args.until)
    for path in [*written["figures"].values(), *written["fig4"].values(), *written["fig6"].values(),
                 *written["rates"].values()]:
        print(path)
    print(written["table_md"])
    print(written["table_csv"])
    for path in written["energy"]:
        print(path)
    return 0


def _read_evaluations(run_dir: Path, seeds: Any) -> list[dict[str, Any]]:
    path = run_dir / "evaluations.csv"
    if not path.is_file():
        raise UserError(f"{run_dir} has no evaluations.csv: the run has not been evaluated yet; wait for its first "
                        f"evaluation or leave the folder out")
    rows: list[dict[str, Any]] = []
    seen: set[tuple[int, int]] = set()
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = {"seed", "step", "return_mean"} - set(reader.fieldnames or ())
        if missing:
            raise UserError(f"{path} lacks the columns {', '.join(sorted(missing))}; is it an mdcsan evaluations.csv?")
        for line, rec in enumerate(reader, start=2):
            try:
                seed, step = _integer(rec["seed"]), _integer(rec["step"])
                ret = float(rec["return_mean"]) if (rec["return_mean"] or "").strip() else math.nan
            except (TypeError, ValueError) as err:
                raise UserError(f"{path}, line {line}: cannot read seed, step or return_mean ({err})") from err
            if isinstance(seeds, list) and seed not in seeds:
                raise UserError(f"{path}, line {line}: seed {seed} is not among the run's seeds {seeds} in config.json")
            if (seed, step) in seen:
                raise UserError(f"{path}, line {line}: seed {seed} is evaluated twice at step {step}")
            seen.add((seed, step))
            rows.append({"seed": seed, "step": step, "return_mean": ret})
    if not rows:
        raise UserError(f"{path} has no evaluations yet; wait for the run's first evaluation or leave {run_dir} out")
    return rows


def _integer(text: str | None) -> int:
    value = float(text)  # type: ignore[arg-type]
    if not value.is_integer():
        raise ValueError(f"{text!r} is not a whole number")
    return int(value)


def _merge(runs: list[Run]) -> dict[tuple[str, str], list[Run]]:
    groups: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        groups.setdefault((r.task, r.configuration), []).append(r)
    for (task, label), members in groups.items():
        owner: dict[int, Path] = {}
        for r in members:
            for seed in sorted({e["seed"] for e in r.evaluations}):
                if seed in owner:
                    raise UserError(f"seed {seed} of {task} {label} is in both {owner[seed]} and {r.path}; pooled "
                                    f"seeds must be distinct, so leave one of the folders out")
                owner[seed] = r.path
    return dict(sorted(groups.items(), key=lambda kv: (kv[0][0], _configuration_order(kv[0][1]))))


def _columns(runs: list[Run]) -> tuple[list[int], list[int], list[float]]:
    rows = [e for r in runs for e in r.evaluations]
    return [e["seed"] for e in rows], [e["step"] for e in rows], [e["return_mean"] for e in rows]


def _table_row(task: str, label: str, runs: list[Run]) -> dict[str, Any]:
    seeds, steps, returns = _columns(runs)
    records = [{"task": task, "config": label, "seed": s, "step": t, "return_mean": r}
               for s, t, r in zip(seeds, steps, returns, strict=True)]
    (best,) = max_of_seed_average(records)
    final = final_returns(seeds, steps, returns)
    values = [v for _, v in final.values()]
    final_steps = [t for t, _ in final.values()]
    low, high = iqm_bootstrap_ci(values, n_boot=N_BOOT, seed=0)
    # each run's own random phase: pooled runs may differ in it
    after = {s: v for r in runs for s, v in mean_after(*_columns([r]), r.start_steps).items()}
    area = list(after.values())
    area_low, area_high = iqm_bootstrap_ci(area, n_boot=N_BOOT, seed=0)
    return {
        "task": task, "env": runs[0].env, "env_kwargs": dict(runs[0].env_kwargs), "configuration": label,
        "actor": runs[0].actor, "algo": runs[0].algo,
        "max_avg_return": best["max_return"], "max_avg_step": best["step"], "max_avg_seeds": best["n_seeds"],
        "final_iqm": iqm(values), "final_ci_low": low, "final_ci_high": high,
        "after_start_iqm": iqm(area), "after_start_ci_low": area_low, "after_start_ci_high": area_high,
        "n_seeds": len(final),
        "final_step_min": min(final_steps, default=None), "final_step_max": max(final_steps, default=None),
        "runs": ";".join(str(r.path) for r in runs), "conventions": runs[0].conventions,
        "options": dict(runs[0].options), "final_returns": values,
        "mujoco": ", ".join(sorted({r.mujoco for r in runs if r.mujoco})) or "–",
    }


def curve_panels(labels: list[str]) -> list[tuple[str, list[str]]]:
    """A task's curves as panels ``(title, labels)``: one panel for a comparison of at most
    :data:`ONE_PANEL` configurations (titled "Fig. 3's actors" where they all are, else "all
    configurations"); for more, Fig. 3's configurations present (:data:`FIG3_CONFIGURATIONS`),
    then each of their actors' other configurations, then the other actors' together."""
    fig3 = [label for label in labels if label in FIG3_CONFIGURATIONS]
    if len(labels) <= ONE_PANEL:
        return [(FIG3_PANEL if len(fig3) == len(labels) else ALL_PANEL, labels)]
    groups: dict[str, list[str]] = {}
    for label in labels:
        if label not in fig3:
            actor = label.split(" ", 1)[0]
            groups.setdefault(f"{actor}: other settings" if actor in FIG3_CONFIGURATIONS else "other actors",
                              []).append(label)
    panels = ([(FIG3_PANEL, fig3)] if fig3 else []) + sorted(
        groups.items(), key=lambda kv: (kv[0] == "other actors", _configuration_order(kv[1][0])))
    return panels


def fig4_configurations(rows: list[dict[str, Any]]) -> list[str]:
    """The configurations of one task's rows (``make_report``'s) that Fig. 4's claims compare, in
    the order of their codings in :data:`~mdcsan.analysis.published.FIG4_CODINGS`: MDC-SAN with
    dynamic neurons and theta*, its codings differing alone. Empty where fewer than two of them
    are comparable (the same conventions, last evaluated at the same step)."""
    labels = {label for c in published.orderings(rows) if c["claim"] in published.FIG4_CLAIMS
              for label in (c["higher"], c["lower"])}
    labels |= {label for c in published.alike(rows) if c["claim"] in published.FIG4_CLAIMS
               for label in (c["first"], c["second"])}
    coding = {r["configuration"]: r["options"]["coding"] for r in rows if r["configuration"] in labels}
    return sorted(labels, key=lambda label: (published.FIG4_CODINGS.index(coding[label]), label))


def _plot_fig4(task: str, labels: list[str], groups: dict[str, list[Run]], rows: dict[str, dict[str, Any]],
               colours: dict[str, Any], width: int, path: Path) -> Path:
    """Fig. 4 on one task: the codings' curves (left, as :func:`_plot_task` draws them) and, coding
    by coding on the same returns axis (right), its Table 1 number beside its final-return IQM with
    the 95% interval."""
    fig = Figure(figsize=(13.0, 4.8), dpi=120)
    curves, stats = fig.subplots(1, 2, sharey=True, gridspec_kw={"width_ratios": (3, 2)})
    for label in labels:
        _draw_curve(curves, label, groups[label], colours[label], width, band=True)
    curves.set_title("learning curves", fontsize=10)
    curves.set_xlabel("environment steps")
    curves.set_ylabel("evaluation return (mean over episodes)")
    curves.xaxis.set_major_formatter(FuncFormatter(_format_steps))
    curves.legend(loc="best", fontsize=8, frameon=False)
    for i, label in enumerate(labels):
        row = rows[label]
        stats.plot([i - 0.15], [row["max_avg_return"]], marker="D", ls="none", color=colours[label])
        stats.errorbar([i + 0.15], [row["final_iqm"]], yerr=[[row["final_iqm"] - row["final_ci_low"]],
                                                             [row["final_ci_high"] - row["final_iqm"]]],
                       fmt="o", color=colours[label], capsize=4)
    stats.set_xticks(range(len(labels)), [rows[label]["options"]["coding"] for label in labels])
    stats.set_xlim(-0.6, len(labels) - 0.4)
    stats.set_title("Table 1 statistic and final return", fontsize=10)
    stats.set_xlabel("input coding")
    stats.yaxis.set_tick_params(labelleft=True)
    stats.legend([Line2D([], [], marker="D", ls="none", color="0.3"),
                  Line2D([], [], marker="o", ls="none", color="0.3")],
                 ["Table 1: max avg return", "final return IQM, 95% CI"], loc="best", fontsize=8, frameon=False)
    for ax in (curves, stats):
        ax.grid(alpha=0.3)
    fig.suptitle(f"{task}: {published.FIG4_COMPARISON}")
    _caption(fig, f"Curves: mean over the seeds evaluated at each step, band ±½ std over those seeds, "
             f"{_smoothing(width)}. "
             "Right: the maximum over evaluations of the seed-averaged return (diamond) and the interquartile mean "
             "of the seeds' final returns with its 95% bootstrap interval (dot and bar).", 12.0)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path)
    return path


def _plot_task(task: str, panels: list[tuple[str, list[str]]], groups: dict[str, list[Run]],
               colours: dict[str, Any], width: int, path: Path) -> Path:
    """One panel per ``(title, labels)`` of ``panels``, sharing their axes; in every panel after a
    first of Fig. 3's actors, those configurations again as dashed lines without a band. One
    panel is titled by the task (and its title, unless it is Fig. 3's actors or all
    configurations), several by theirs under the task."""
    fig3 = panels[0][1] if panels[0][0] == FIG3_PANEL and len(panels) > 1 else []
    ncols = 1 if len(panels) == 1 else 2
    nrows = -(-len(panels) // ncols)
    fig = Figure(figsize=(7.0 * ncols, 4.5 if nrows == 1 else 4.0 * nrows), dpi=120)
    axes = fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False).ravel()
    for k, (ax, (title, labels)) in enumerate(zip(axes, panels, strict=False)):
        for label in labels:
            _draw_curve(ax, label, groups[label], colours[label], width, band=True)
        for label in fig3 if k > 0 else []:
            _draw_curve(ax, label, groups[label], colours[label], width, band=False)
        if len(panels) > 1:
            ax.set_title(title, fontsize=10)
        else:
            ax.set_title(task if title in (FIG3_PANEL, ALL_PANEL) else f"{task}: {title}")
        ax.set_xlabel("environment steps")
        if k % ncols == 0:
            ax.set_ylabel("evaluation return (mean over episodes)")
        ax.xaxis.set_major_formatter(FuncFormatter(_format_steps))
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8, frameon=False)
    for ax in axes[len(panels):]:
        ax.set_axis_off()
    if len(panels) > 1:
        fig.suptitle(task)
    reference = "; dashed: Fig. 3's actors again, for reference" if fig3 else ""
    _caption(fig, f"Line: mean over the seeds evaluated at each step; band: ±½ std over those seeds{reference}; "
             f"{_smoothing(width)}.", 7.0 * ncols)
    fig.tight_layout(rect=(0, 0.05 if ncols == 1 else 0.02, 1, 1))
    fig.savefig(path)
    return path


def _smoothing(width: int) -> str:
    """How the curves are smoothed, for a caption."""
    return f"centred moving average over {width} evaluations, fewer near the ends" if width > 1 else "not smoothed"


def _draw_curve(ax: Any, label: str, runs: list[Run], colour: Any, width: int, band: bool) -> None:
    """One configuration's seed-averaged curve, smoothed; with ``band`` solid with its ±½ std band
    and the seed count in the legend, else dashed and thin (a reference)."""
    avg = seed_average(*_columns(runs))
    if avg.steps.size == 0:
        return
    mean = smooth(avg.mean, width)
    if not band:
        ax.plot(avg.steps, mean, color=colour, lw=1.0, ls="--", label=label)
        return
    half_std = 0.5 * smooth(avg.std, width)
    n = len(final_returns(*_columns(runs)))
    ax.plot(avg.steps, mean, color=colour, lw=1.8, label=f"{label}: {n} seed{'s' if n != 1 else ''}")
    ax.fill_between(avg.steps, mean - half_std, mean + half_std, color=colour, alpha=0.2, lw=0)


def _plot_profiles(agg: aggregate.Aggregate, rows: list[dict[str, Any]], colours: dict[str, Any],
                   path: Path) -> Path:
    """The performance profiles (Agarwal et al. 2021, Fig. 5's kind): per configuration the fraction
    of runs above each normalised score, with its pointwise 95% band."""
    fig = Figure(figsize=(7.5, 5.0), dpi=120)
    ax = fig.subplots()
    for label in agg.configurations:
        mine = [r for r in rows if r["configuration"] == label]
        taus = [r["tau"] for r in mine]
        ax.plot(taus, [r["fraction"] for r in mine], color=colours[label], lw=1.8, label=label)
        ax.fill_between(taus, [r["ci_low"] for r in mine], [r["ci_high"] for r in mine], color=colours[label],
                        alpha=0.15, lw=0)
    ax.axvline(1.0, color="0.5", lw=0.8, ls=":")
    ax.set_title(f"Performance profiles over {len(agg.tasks)} tasks\n{', '.join(agg.tasks)}", fontsize=10)
    ax.set_xlabel(f"normalised final return τ (final return / {aggregate.NORMALISER}'s final-return IQM "
                  "on its task)")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, frameon=False)
    _caption(fig, "Runs: the seeds of every task, each task weighing alike; band: 95% stratified bootstrap "
             "interval at each τ; dotted: the normaliser's IQM.", 7.5)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path)
    return path


def _plot_rates(task: str, rows: list[dict[str, Any]], colours: dict[str, Any], path: Path) -> Path:
    layers = _layer_order({r["layer"] for r in rows})
    labels = list(dict.fromkeys(r["configuration"] for r in rows))
    fig = Figure(figsize=(3.4 * len(layers) + 0.6, 3.6 + 0.25 * -(-len(labels) // 3)), dpi=120, layout="constrained")
    axes = fig.subplots(1, len(layers), sharey=True, squeeze=False)[0]
    for ax, layer in zip(axes, layers, strict=True):
        for label in dict.fromkeys(r["configuration"] for r in rows):
            mine = [r for r in rows if r["configuration"] == label and r["layer"] == layer]
            if not mine:
                continue
            steps = [r["step"] for r in mine]
            mean = [r["rate_mean"] for r in mine]
            ax.plot(steps, mean, color=colours[label], lw=1.5, label=label)
            ax.fill_between(steps, [m - 0.5 * r["rate_std"] for m, r in zip(mean, mine, strict=True)],
                            [m + 0.5 * r["rate_std"] for m, r in zip(mean, mine, strict=True)],
                            color=colours[label], alpha=0.2, lw=0)
        ax.set_title(layer, fontsize=9)
        ax.set_xlabel("environment steps")
        ax.xaxis.set_major_formatter(FuncFormatter(_format_steps))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("spikes per neuron and timestep")
    # one legend for all panels, beneath them: a configuration may lack a layer (only some codings
    # spike at the input)
    handles = [Line2D([], [], color=colours[label], lw=2.0) for label in labels]
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 3), fontsize=9, frameon=False)
    fig.suptitle(f"{task}: firing rates at each evaluation (line: mean over seeds; band: ±½ std)", fontsize=10)
    fig.savefig(path)
    return path


def _caption(fig: Figure, text: str, width_in: float) -> None:
    """A small grey note at the bottom left of ``fig``, wrapped to its width (``width_in`` inches)."""
    fig.text(0.01, 0.01, "\n".join(textwrap.wrap(text, int(19 * width_in))), fontsize=7, color="0.35")


def _layer_order(layers: set[str]) -> list[str]:
    """``layers`` from input to output (:data:`energy.LAYERS`), any other name after them, sorted."""
    return [k for k in energy.LAYERS if k in layers] + sorted(layers - set(energy.LAYERS))


def _colours(labels: list[str]) -> dict[str, Any]:
    cmap = colormaps["tab10" if len(labels) <= 10 else "tab20"]
    return {label: cmap(i % cmap.N) for i, label in enumerate(labels)}


def _write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=TABLE_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_cell(row[k]) for k in TABLE_COLUMNS})


def _csv_cell(value: Any) -> Any:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return value


def _markdown(rows: list[dict[str, Any]]) -> str:
    best_per_task: dict[str, float] = {}
    for row in rows:
        if not math.isnan(row["max_avg_return"]):
            best_per_task[row["task"]] = max(best_per_task.get(row["task"], -math.inf), row["max_avg_return"])
    several = {t for t in best_per_task if sum(r["task"] == t for r in rows) > 1}
    lines = [
        "# Table 1: maximum of the seed-averaged return",
        "",
        ("**max avg return**: the maximum over evaluation steps of the return averaged over the seeds evaluated at "
         "that step (the paper's Table 1; bold: best of the task); **at step (seeds)**: where it was reached and over "
         "how many of the configuration's seeds. **final return IQM [95% CI]**: interquartile mean over seeds of each "
         f"seed's return at its last evaluation, with a percentile-bootstrap interval ({N_BOOT} resamples); "
         "**mean after random phase IQM [95% CI]**: the same statistics of each seed's mean return over its "
         "evaluations after the uniform random start steps (the area under its curve there); "
         "**final steps**: the steps of those last evaluations. Returns are means over each evaluation's episodes; "
         "missing evaluations are left out."),
        "",
        "| task | configuration | max avg return | at step (seeds) | final return IQM [95% CI] "
        "| mean after random phase IQM [95% CI] | seeds | final steps |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        best = _fmt(r["max_avg_return"])
        if r["task"] in several and r["max_avg_return"] == best_per_task[r["task"]]:
            best = f"**{best}**"
        at = "–" if r["max_avg_step"] is None else f"{r['max_avg_step']} ({r['max_avg_seeds']}/{r['n_seeds']})"
        area = f"{_fmt(r['after_start_iqm'])} [{_fmt(r['after_start_ci_low'])}, {_fmt(r['after_start_ci_high'])}]"
        if r["final_step_min"] is None:
            steps = "–"
        elif r["final_step_min"] == r["final_step_max"]:
            steps = str(r["final_step_min"])
        else:
            steps = f"{r['final_step_min']}–{r['final_step_max']}"
        lines.append(f"| {r['task']} | {r['configuration']} | {best} | {at} | {_fmt_final(r)} | {area} "
                     f"| {r['n_seeds']} | {steps} |")
    return "\n".join(lines + _published_markdown(rows) + _orderings_markdown(rows)) + "\n"


def _fmt_final(row: Mapping[str, Any]) -> str:
    return f"{_fmt(row['final_iqm'])} [{_fmt(row['final_ci_low'])}, {_fmt(row['final_ci_high'])}]"


def _published_markdown(rows: list[dict[str, Any]]) -> list[str]:
    """The section setting our rows beside the published tables (none when no row's actor and task
    has a published number)."""
    beside = published.published_rows(rows)
    if not beside:
        return []
    sources = published.PUBLISHED
    lines = [
        "",
        "## Beside the published numbers",
        "",
        ("Ours are at the budget in **our steps** (the step of the last evaluation), the published ones at theirs. "
         "Published: " + "; ".join(f"**{t.source}**: {t.setting}" for t in sources) + ". Their actor names: "
         + "; ".join(f"{t.source}: " + ", ".join(f"{ours} = {theirs}" for ours, theirs in t.names.items())
                     for t in sources) + "."),
        "",
        "| task | configuration | our steps | ours: max avg return | ours: final return IQM [95% CI] | "
        + " | ".join(t.source for t in sources) + " |",
        "| --- | --- | ---: | ---: | ---: | " + " | ".join("---:" for _ in sources) + " |",
    ]
    for r in beside:
        steps = "–" if r["final_step_max"] is None else _format_steps(r["final_step_max"], 0)
        theirs = " | ".join("–" if math.isnan(r[t.source]) else f"{r[t.source]:.0f}" for t in sources)
        lines.append(f"| {r['task']} | {r['configuration']} | {steps} | {_fmt(r['max_avg_return'])} "
                     f"| {_fmt_final(r)} | {theirs} |")
    return lines


def _orderings_markdown(rows: list[dict[str, Any]]) -> list[str]:
    """The section checking the paper's orderings on our rows (none when no pair is present)."""
    checks = published.orderings(rows)
    if not checks:
        return []
    by_label = {(r["task"], r["configuration"]): r for r in rows}
    lines = [
        "",
        "## The paper's orderings at this budget",
        "",
        ("Each claim \"higher above lower\", task by task, between configurations trained with the same conventions "
         "and evaluated last at the same step: on Table 1's number (a point estimate) and on the final return's IQM, "
         "whose 95% intervals are *apart* when the higher's lower bound exceeds the lower's upper bound (or the "
         "reverse); overlapping intervals do not settle the order. Where the two pool different numbers of seeds, "
         "each names its count: the one with fewer seeds is the less certain."),
        "",
        "| task | claim | higher | lower | Table 1: max avg return | final return IQM [95% CI] |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for c in checks:
        hi, lo = by_label[(c["task"], c["higher"])], by_label[(c["task"], c["lower"])]
        table_1 = f"{c['table_1']}: {_fmt(hi['max_avg_return'])} vs {_fmt(lo['max_avg_return'])}"
        final = f"{c['final']}: {_fmt_final(hi)} vs {_fmt_final(lo)}"
        higher, lower = _sides(c["higher"], c["lower"], hi["n_seeds"], lo["n_seeds"])
        lines.append(f"| {c['task']} | {c['claim']} | {higher} | {lower} | {table_1} | {final} |")
    return lines


def _improvement_markdown(improvement: list[dict[str, Any]]) -> str:
    """The section of each ordering's probability of improvement ("" for no ordering)."""
    if not improvement:
        return ""
    lines = [
        "",
        "## Probability of improvement",
        "",
        ("For each claim above, **P(higher > lower)** (Agarwal et al., NeurIPS 2021): the probability that a seed of "
         "the higher configuration, drawn at random, ends above a seed of the lower one drawn at random, over the "
         "seeds' final returns, a tie counting one half. 0.5 is no difference; 1 (or 0) means every seed of one ends "
         "above every seed of the other. 95% percentile-bootstrap interval (`scipy.stats.bootstrap`, "
         f"{N_BOOT} resamples, the seeds of each configuration resampled on their own): an interval that holds "
         "0.5 does not settle the order. **MuJoCo**: the versions each side trained with."),
        "",
        "| claim | task | higher | lower | P(higher > lower) [95% CI] | MuJoCo: higher; lower |",
        "| --- | --- | --- | --- | ---: | --- |",
    ]
    for r in improvement:
        higher, lower = _sides(r["higher"], r["lower"], r["higher_seeds"], r["lower_seeds"])
        lines.append(f"| {r['claim']} | {r['task']} | {higher} | {lower} | {_fmt_p(r['p_improvement'])} "
                     f"[{_fmt_p(r['p_ci_low'])}, {_fmt_p(r['p_ci_high'])}] | {r['higher_mujoco']}; "
                     f"{r['lower_mujoco']} |")
    return "\n".join(lines) + "\n"


def _alike_markdown(rows: list[dict[str, Any]], alike: list[dict[str, Any]]) -> str:
    """The section of the configurations claimed alike, pair by pair (Fig. 4's third claim; "" for
    no pair), from :func:`mdcsan.analysis.aggregate.alike_rows`."""
    if not alike:
        return ""
    by_label = {(r["task"], r["configuration"]): r for r in rows}
    lines = [
        "",
        "## Fig. 4: the population codings with rate coding, pairwise",
        "",
        ("Fig. 4's third claim, that the three population codings followed by a rate coding (`pop-det`, `pop-uni`, "
         "`pop-poi`) had \"little difference in performance\", pair by pair, between configurations compared as "
         "the orderings are. On Table 1's number, how far apart the two are, as a share of the larger: a point "
         "estimate, which cannot tell a little difference from a large one. On the final return's IQM, the claim "
         "**holds** where the two 95% intervals overlap (no difference found; with few seeds the intervals are "
         "wide, and an overlap does not show the two equal) and **does not hold** where they are apart. "
         "**P(first > second)**, as in the probability of improvement above: an interval that leaves out 0.5 finds "
         "one ahead on the seeds' ranks."),
        "",
        "| task | claim | first | second | Table 1: max avg return | final return IQM [95% CI] "
        "| P(first > second) [95% CI] | MuJoCo: first; second |",
        "| --- | --- | --- | --- | --- | --- | ---: | --- |",
    ]
    for c in alike:
        a, b = by_label[(c["task"], c["first"])], by_label[(c["task"], c["second"])]
        first, second = _sides(c["first"], c["second"], c["first_seeds"], c["second_seeds"])
        lines.append(f"| {c['task']} | {c['claim']} | {first} | {second} "
                     f"| {c['table_1']}: {_fmt(a['max_avg_return'])} vs {_fmt(b['max_avg_return'])} "
                     f"| {c['final']}: {_fmt_final(a)} vs {_fmt_final(b)} "
                     f"| {_fmt_p(c['p_improvement'])} [{_fmt_p(c['p_ci_low'])}, {_fmt_p(c['p_ci_high'])}] "
                     f"| {c['first_mujoco']}; {c['second_mujoco']} |")
    return "\n".join(lines) + "\n"


def _aggregate_markdown(agg: aggregate.Aggregate | None, scored: list[dict[str, Any]]) -> str:
    """The section of the normalised scores across tasks ("" where fewer than two tasks qualify)."""
    if agg is None:
        return ""
    name = aggregate.NORMALISER
    left = "; ".join(f"{label} on {', '.join(tasks)}" for label, tasks in agg.left_out.items())
    lines = [
        "",
        f"## Across tasks: final returns normalised by {name}'s",
        "",
        (f"Each seed's final return divided by **{name}'s final-return IQM on its task** (Table 1 above: "
         + ", ".join(f"{t} {_fmt(agg.normaliser[t])}" for t in agg.tasks)
         + f"), so that {name}'s IQM is 1 on every task. Per configuration, over all its seeds on these "
         f"{len(agg.tasks)} tasks (each of {name}'s comparable configurations evaluated last at {name}'s step "
         f"with its conventions): the **IQM of the normalised scores** and the **fraction of runs above 1**, the "
         f"performance profile at {name}'s IQM, each with a 95% stratified-bootstrap interval (Agarwal et al., "
         f"NeurIPS 2021: each task's seeds resampled on their own, {N_BOOT} resamples, `scipy.stats.bootstrap`). "
         "Only configurations with a row on every one of these tasks are scored"
         + (f"; left out: {left}." if left else ".")
         + (" Each task id counts once: left out as variants of a task above with its defaults: "
            + ", ".join(agg.variants) + "." if agg.variants else "")
         + " `profiles.png`: each configuration's performance profile, the fraction of runs above each "
         "normalised score, averaged over the tasks, with its pointwise 95% band."),
        "",
        "| configuration | tasks | seeds | normalised final return IQM [95% CI] | runs above 1 [95% CI] |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for r in scored:
        lines.append(f"| {r['configuration']} | {r['tasks']} | {r['n_runs']} | {_fmt_p(r['normalised_iqm'])} "
                     f"[{_fmt_p(r['normalised_ci_low'])}, {_fmt_p(r['normalised_ci_high'])}] "
                     f"| {_fmt_p(r['above_normaliser'])} [{_fmt_p(r['above_ci_low'])}, {_fmt_p(r['above_ci_high'])}] |")
    return "\n".join(lines) + "\n"


def _fmt_p(value: float) -> str:
    """A probability, a fraction or a normalised score, to two decimals."""
    return "–" if math.isnan(value) else f"{value:.2f}"


def _sides(a: str, b: str, n_a: int, n_b: int) -> tuple[str, str]:
    """Two compared configurations' labels, each with its seed count where the counts differ."""
    return (a, b) if n_a == n_b else (f"{a}, {_seeds(n_a)}", f"{b}, {_seeds(n_b)}")


def _seeds(n: int) -> str:
    return "1 seed" if n == 1 else f"{n} seeds"


def _fmt(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:.1f}"


def _format_steps(x: float, _pos: int) -> str:
    if abs(x) >= 1e6:
        return f"{x / 1e6:g}M"
    if abs(x) >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


def _file_safe(name: str) -> str:
    """``name`` in a file name: each run of other characters than letters, digits, '.', '_' and '-'
    as one '_', none at the ends (``mdc-san (neuron=lif)`` -> ``mdc-san_neuron_lif``)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_")


def _configuration_order(label: str) -> tuple[int, str]:
    actor = label.split(" ", 1)[0]
    order = list(ACTORS)
    return (order.index(actor) if actor in order else len(order), label)


def _actor_defaults(actor: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """The defaults of ``actor``, its neuron kind's parameters and its surrogate's width those of the
    kind and surrogate ``options`` give (of the actor's own where the kind is not found here)."""
    if actor not in ACTORS:
        return {}
    own = default_options(actor)
    try:
        chosen = default_options(actor, options.get("neuron"), options.get("surrogate"))
    except ValueError:
        chosen = own
    defaults: dict[str, Any] = {**chosen, **{k: own[k] for k in ("neuron", "surrogate") if k in own}}
    return {k: _plain(v) for k, v in defaults.items()}


def _plain(value: Any) -> Any:
    """The value as JSON would store it (tuples become lists), for comparing with a config."""
    return json.loads(json.dumps(value))


def _format_option(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(_format_option(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)
