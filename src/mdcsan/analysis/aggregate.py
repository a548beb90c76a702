"""The statistics of Agarwal et al. (NeurIPS 2021, "Deep Reinforcement Learning at the Edge of the
Statistical Precipice") over the rows of :func:`mdcsan.analysis.report.make_report`, for
``mdcsan report``'s ``table.md``:

- per task and claim (:func:`mdcsan.analysis.published.orderings`), the probability of
  improvement P(higher > lower) over the two configurations' final returns per seed, with its
  95% interval (:func:`improvement_rows`); for each pair claimed alike
  (:func:`mdcsan.analysis.published.alike`), P(first > second) likewise (:func:`alike_rows`);
- across tasks, each seed's final return normalised by DAN's final-return IQM on its task, and per
  configuration the IQM of those scores over every task's seeds with a stratified bootstrap
  interval (:func:`aggregate_rows`) and the performance profile, the fraction of runs above each
  normalised score (:func:`profile_rows`).

The numerics are :mod:`mdcsan.analysis.stats`'s; the intervals are percentile bootstraps of
``scipy.stats.bootstrap`` (:func:`~mdcsan.analysis.stats.stratified_bootstrap_ci`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import published
from .stats import (
    improvement_ci,
    pooled_iqm,
    pooled_iqm_ci,
    probability_of_improvement,
    score_profile,
    score_profile_ci,
)

#: The configuration whose final-return IQM on each task normalises that task's scores.
NORMALISER = "dan"
#: Spacing of the performance profile's thresholds, from 0 to the largest score.
PROFILE_STEP = 0.02

IMPROVEMENT_COLUMNS = ("task", "claim", "higher", "lower", "higher_seeds", "lower_seeds", "p_improvement",
                       "p_ci_low", "p_ci_high", "higher_mujoco", "lower_mujoco")
ALIKE_COLUMNS = ("task", "claim", "first", "second", "table_1", "final", "first_seeds", "second_seeds",
                 "p_improvement", "p_ci_low", "p_ci_high", "first_mujoco", "second_mujoco")
AGGREGATE_COLUMNS = ("configuration", "tasks", "n_runs", "normalised_iqm", "normalised_ci_low",
                     "normalised_ci_high", "above_normaliser", "above_ci_low", "above_ci_high")
PROFILE_COLUMNS = ("configuration", "tau", "fraction", "ci_low", "ci_high")


def improvement_rows(rows: list[dict[str, Any]], n_boot: int, seed: int = 0) -> list[dict[str, Any]]:
    """For every claim :func:`~mdcsan.analysis.published.orderings` checks on ``rows``, P(higher >
    lower) over the seeds' final returns (``final_returns`` of each row) with its interval, the
    seed counts and the MuJoCo versions of each side: rows of :data:`IMPROVEMENT_COLUMNS`, claim by
    claim (in :data:`~mdcsan.analysis.published.PAPER_ORDERINGS`' order), each pair of
    configurations over the tasks."""
    by_label = {(r["task"], r["configuration"]): r for r in rows}
    out = []
    checks = published.orderings(rows)
    pairs = list(dict.fromkeys((c["rule"], c["higher"], c["lower"]) for c in checks))
    for c in sorted(checks, key=lambda c: (c["rule"], pairs.index((c["rule"], c["higher"], c["lower"])))):
        hi, lo = by_label[(c["task"], c["higher"])], by_label[(c["task"], c["lower"])]
        out.append({"task": c["task"], "claim": c["claim"], "higher": c["higher"], "lower": c["lower"],
                    **_p_of_improvement(hi, lo, ("higher", "lower"), n_boot, seed)})
    return out


def alike_rows(rows: list[dict[str, Any]], n_boot: int, seed: int = 0) -> list[dict[str, Any]]:
    """For every pair :func:`~mdcsan.analysis.published.alike` checks on ``rows``, in its order, the
    verdicts, P(first > second) over the seeds' final returns with its interval, the seed counts
    and the MuJoCo versions of each side: rows of :data:`ALIKE_COLUMNS`."""
    by_label = {(r["task"], r["configuration"]): r for r in rows}
    return [{**c, **_p_of_improvement(by_label[(c["task"], c["first"])], by_label[(c["task"], c["second"])],
                                 ("first", "second"), n_boot, seed)} for c in published.alike(rows)]


def _p_of_improvement(a: dict[str, Any], b: dict[str, Any], names: tuple[str, str], n_boot: int,
                 seed: int) -> dict[str, Any]:
    """P(a > b) over two rows' final returns with its interval, and each row's seed count and
    MuJoCo versions under the keys ``NAME_seeds`` and ``NAME_mujoco`` of ``names``."""
    low, high = improvement_ci(a["final_returns"], b["final_returns"], n_boot=n_boot, seed=seed)
    return {f"{names[0]}_seeds": a["n_seeds"], f"{names[1]}_seeds": b["n_seeds"],
            "p_improvement": probability_of_improvement(a["final_returns"], b["final_returns"]),
            "p_ci_low": low, "p_ci_high": high, f"{names[0]}_mujoco": a["mujoco"], f"{names[1]}_mujoco": b["mujoco"]}


@dataclass(frozen=True)
class Aggregate:
    """The tasks scored together: ``tasks`` (in the rows' order), ``scores[configuration][task]``
    (each seed's final return over the task's :data:`NORMALISER` IQM, ``normaliser[task]``), the
    configurations on every task (``configurations``, in the rows' order), those left out with
    the tasks they have (``left_out``), and the tasks left out as variants of a task id scored
    with its defaults (``variants``)."""

    tasks: list[str]
    normaliser: dict[str, float]
    scores: dict[str, dict[str, np.ndarray]]
    configurations: list[str]
    left_out: dict[str, list[str]]
    variants: list[str]


def aggregate(rows: list[dict[str, Any]]) -> Aggregate | None:
    """The tasks and configurations to score together, or None where fewer than two tasks qualify.

    A task qualifies with a :data:`NORMALISER` row of positive final IQM and at least one other
    row comparable with it (the same conventions, evaluated last at the same step, as
    :func:`~mdcsan.analysis.published.orderings` compares); only those comparable rows count.
    A configuration is aggregated where it has such a row on every qualifying task. Each task id
    counts once: a task made with other keyword arguments (``env_kwargs``) than those of rows of
    its id with the defaults is a variant of it, left out."""
    defaults = {r["env"] for r in rows if not r["env_kwargs"]}
    variants = list(dict.fromkeys(r["task"] for r in rows if r["env_kwargs"] and r["env"] in defaults))
    normaliser: dict[str, float] = {}
    members: dict[str, list[dict[str, Any]]] = {}
    for task in dict.fromkeys(r["task"] for r in rows if r["task"] not in variants):
        of_task = [r for r in rows if r["task"] == task]
        base = next((r for r in of_task if r["configuration"] == NORMALISER), None)
        if base is None or not base["final_iqm"] > 0:
            continue
        same = [r for r in of_task if r["conventions"] == base["conventions"]
                and r["final_step_max"] == base["final_step_max"]]
        if len(same) > 1:
            normaliser[task] = base["final_iqm"]
            members[task] = same
    if len(normaliser) < 2:
        return None
    tasks = list(normaliser)
    scores: dict[str, dict[str, np.ndarray]] = {}
    for task in tasks:
        for r in members[task]:
            scores.setdefault(r["configuration"], {})[task] = np.asarray(r["final_returns"]) / normaliser[task]
    every = [c for c in scores if len(scores[c]) == len(tasks)]
    return Aggregate(tasks, normaliser, scores, every,
                     {c: [t for t in tasks if t in scores[c]] for c in scores if c not in every}, variants)


def aggregate_rows(agg: Aggregate, n_boot: int, seed: int = 0) -> list[dict[str, Any]]:
    """Per aggregated configuration, the IQM of its normalised scores over all tasks' seeds and the
    fraction of its runs above the normaliser's IQM (the profile at 1), each with its stratified
    interval: rows of :data:`AGGREGATE_COLUMNS`."""
    out = []
    for label in agg.configurations:
        samples = [agg.scores[label][t] for t in agg.tasks]
        low, high = pooled_iqm_ci(samples, n_boot=n_boot, seed=seed)
        above_low, above_high = score_profile_ci(samples, [1.0], n_boot=n_boot, seed=seed)
        out.append({"configuration": label, "tasks": len(agg.tasks), "n_runs": sum(len(s) for s in samples),
                    "normalised_iqm": pooled_iqm(samples), "normalised_ci_low": low, "normalised_ci_high": high,
                    "above_normaliser": float(score_profile(samples, [1.0])[0]),
                    "above_ci_low": float(above_low[0]), "above_ci_high": float(above_high[0])})
    return out


def profile_taus(agg: Aggregate) -> np.ndarray:
    """The profile's thresholds: 0, :data:`PROFILE_STEP`, ... up to the largest aggregated score
    rounded up to a tenth (at least 1, the normaliser's IQM)."""
    top = max([1.0] + [float(np.nanmax(s)) for label in agg.configurations for s in agg.scores[label].values()])
    return np.linspace(0.0, math.ceil(top * 10) / 10, round(math.ceil(top * 10) / 10 / PROFILE_STEP) + 1)


def profile_rows(agg: Aggregate, taus: np.ndarray, n_boot: int, seed: int = 0) -> list[dict[str, Any]]:
    """The performance profile of each aggregated configuration at ``taus`` ``[T]``, with its pointwise
    stratified interval: rows of :data:`PROFILE_COLUMNS`."""
    out = []
    for label in agg.configurations:
        samples = [agg.scores[label][t] for t in agg.tasks]
        fraction = score_profile(samples, taus)
        low, high = score_profile_ci(samples, taus, n_boot=n_boot, seed=seed)
        out += [{"configuration": label, "tau": round(float(t), 6), "fraction": float(f), "ci_low": float(a),
                 "ci_high": float(b)} for t, f, a, b in zip(taus, fraction, low, high, strict=True)]
    return out
