"""Statistics of evaluation returns over seeds: the paper's Table 1 number, the interquartile mean
(IQM) with a bootstrap confidence interval (Agarwal et al. 2021, "Deep RL at the edge of the
statistical precipice", the ``rliable`` library), final returns and curve smoothing.

Data are in long format, one value per (seed, evaluation step), as in a run's ``evaluations.csv``.
Conventions shared by every function here:

- a missing return (NaN) is dropped before anything is computed: it is an evaluation that did not
  happen, not a return of zero;
- seeds need not share evaluation steps (one seed may have stopped early, or be evaluated at other
  steps): the seed average at a step is the mean over the seeds that have a return at that step,
  and the number of those seeds is always reported beside it;
- a (seed, step) pair may occur only once.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

#: Fraction cut from each end by the interquartile mean.
IQM_CUT = 0.25


def iqm(values: ArrayLike) -> float:
    """Interquartile mean: the mean of the middle 50% of the values.

    The semantics of ``scipy.stats.trim_mean(values, 0.25)``, which ``rliable`` uses: ``int(0.25 *
    n)`` values are cut from each end of the sorted values (so for n < 4 nothing is cut and the IQM
    is the mean). NaN values are dropped first; with no value left the result is NaN.
    """
    x = _finite(values)
    if x.size == 0:
        return float("nan")
    return float(_trim_mean(x[None, :])[0])


def iqm_bootstrap_ci(
    values: ArrayLike, n_boot: int = 10_000, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of the IQM over seeds.

    The values (one per seed, NaN dropped) are resampled with replacement ``n_boot`` times with
    ``numpy.random.default_rng(seed)``; the interval is the ``(1 - confidence) / 2`` and
    ``(1 + confidence) / 2`` quantiles of the resampled IQMs. The same inputs and seed give the same
    interval. One value gives a zero-width interval; no value gives ``(nan, nan)``.
    """
    if n_boot < 1:
        raise ValueError(f"n_boot must be at least 1, got {n_boot}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie strictly between 0 and 1, got {confidence}")
    x = _finite(values)
    if x.size == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    samples = x[rng.integers(0, x.size, size=(n_boot, x.size))]
    boot = _trim_mean(samples)
    low, high = np.percentile(boot, [50.0 * (1.0 - confidence), 50.0 * (1.0 + confidence)])
    return float(low), float(high)


@dataclass(frozen=True)
class SeedAverage:
    """A learning curve averaged over seeds, one entry per evaluation step that has a return.

    ``steps`` ascending ``[S]`` (int); ``mean`` and ``std`` (population std, ddof=0, over the seeds
    present) ``[S]``; ``n_seeds`` ``[S]``: how many seeds the entry averages.
    """

    steps: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    n_seeds: np.ndarray


def seed_average(seeds: ArrayLike, steps: ArrayLike, returns: ArrayLike) -> SeedAverage:
    """Average returns over seeds at each evaluation step.

    Args:
        seeds, steps, returns: one entry per evaluation (long format), equal lengths ``[R]``.

    At each step the mean is over the seeds that have a (non-NaN) return at that step; steps where
    no seed has one are left out. Raises ``ValueError`` when a (seed, step) pair occurs twice.
    """
    _, step_arr, ret_arr = _columns(seeds, steps, returns)
    keep = np.isfinite(ret_arr)
    uniq, inverse = np.unique(step_arr[keep], return_inverse=True)
    r = ret_arr[keep]
    n = np.bincount(inverse, minlength=uniq.size)
    mean = np.bincount(inverse, weights=r, minlength=uniq.size) / np.maximum(n, 1)
    var = np.bincount(inverse, weights=(r - mean[inverse]) ** 2, minlength=uniq.size) / np.maximum(n, 1)
    return SeedAverage(uniq.astype(np.int64), mean, np.sqrt(var), n.astype(np.int64))


def final_returns(seeds: ArrayLike, steps: ArrayLike, returns: ArrayLike) -> dict[int, tuple[int, float]]:
    """Each seed's final return: ``{seed: (step, return)}`` at the seed's last evaluation step.

    NaN returns are dropped first, so this is the seed's last evaluation that has a return; a seed
    without any is left out. Seeds may end at different steps: the step is returned with the value.
    """
    seed_arr, step_arr, ret_arr = _columns(seeds, steps, returns)
    out: dict[int, tuple[int, float]] = {}
    for s, t, r in zip(seed_arr.tolist(), step_arr.tolist(), ret_arr.tolist(), strict=True):
        if np.isfinite(r) and (s not in out or t > out[s][0]):
            out[s] = (t, r)
    return dict(sorted(out.items()))


def mean_after(seeds: ArrayLike, steps: ArrayLike, returns: ArrayLike, after: int) -> dict[int, float]:
    """Each seed's mean return over its evaluations at steps strictly after ``after`` (e.g. the
    random phase): ``{seed: mean}``, the area under its learning curve there, far less noisy than
    one evaluation. NaN returns are dropped; a seed without any evaluation there is left out."""
    seed_arr, step_arr, ret_arr = _columns(seeds, steps, returns)
    keep = (step_arr > after) & np.isfinite(ret_arr)
    out: dict[int, list[float]] = {}
    for s, r in zip(seed_arr[keep].tolist(), ret_arr[keep].tolist(), strict=True):
        out.setdefault(s, []).append(r)
    return {s: float(np.mean(v)) for s, v in sorted(out.items())}


def group_columns(
    records: Iterable[Mapping[str, Any]], by: Sequence[str], columns: Sequence[str]
) -> dict[tuple[Any, ...], dict[str, np.ndarray]]:
    """Split records (mappings, e.g. rows of a csv.DictReader or a data frame's records) into groups
    by the values of the keys ``by``; each group maps every name in ``columns`` to an array of that
    column's values, in record order. Groups come in order of first appearance."""
    groups: dict[tuple[Any, ...], dict[str, list[Any]]] = {}
    for rec in records:
        key = tuple(rec[k] for k in by)
        group = groups.setdefault(key, {c: [] for c in columns})
        for c in columns:
            group[c].append(rec[c])
    return {key: {c: np.asarray(v) for c, v in group.items()} for key, group in groups.items()}


def max_of_seed_average(
    records: Iterable[Mapping[str, Any]],
    by: Sequence[str] = ("task", "config"),
    value: str = "return_mean",
    min_seeds: int = 1,
) -> list[dict[str, Any]]:
    """The paper's Table 1 number: per group (task and actor configuration), the maximum over
    evaluation steps of the seed-averaged return.

    Args:
        records: one mapping per evaluation with the keys in ``by``, ``"seed"``, ``"step"`` and
            ``value``.
        by: the keys that define a group.
        value: the key of the return.
        min_seeds: only steps averaging at least this many seeds compete for the maximum (with the
            default 1, a step that only one seed reached counts, averaged over that one seed).

    Returns:
        One dict per group, in order of first appearance, with the ``by`` keys and
        ``max_return`` (NaN if no step qualifies), ``step`` (the earliest step attaining the
        maximum; None if none), ``n_seeds`` (seeds averaged at that step), ``n_seeds_total`` (seeds
        with at least one return in the group).
    """
    if min_seeds < 1:
        raise ValueError(f"min_seeds must be at least 1, got {min_seeds}")
    out = []
    for key, col in group_columns(records, by, ("seed", "step", value)).items():
        avg = seed_average(col["seed"], col["step"], col[value])
        total = int(np.unique(col["seed"][np.isfinite(col[value].astype(np.float64))]).size)
        row: dict[str, Any] = dict(zip(by, key, strict=True))
        ok = np.flatnonzero(avg.n_seeds >= min_seeds)
        if ok.size == 0:
            row.update(max_return=float("nan"), step=None, n_seeds=0, n_seeds_total=total)
        else:
            best = ok[np.argmax(avg.mean[ok])]
            row.update(max_return=float(avg.mean[best]), step=int(avg.steps[best]),
                       n_seeds=int(avg.n_seeds[best]), n_seeds_total=total)
        out.append(row)
    return out


def smooth(y: ArrayLike, window: int) -> np.ndarray:
    """Centred moving average over ``window`` consecutive points, same length as ``y``.

    The window holds ``(window - 1) // 2`` points before and ``window // 2`` after each point and
    shrinks at the ends (each output is the mean of the points that exist). NaN points are ignored
    inside a window; a window with no finite point gives NaN. ``window=1`` returns a copy.
    """
    if window < 1:
        raise ValueError(f"window must be at least 1, got {window}")
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 1:
        raise ValueError(f"y must be 1-D, got shape {y.shape}")
    finite = np.isfinite(y)
    sums = np.concatenate([[0.0], np.cumsum(np.where(finite, y, 0.0))])
    counts = np.concatenate([[0], np.cumsum(finite)])
    idx = np.arange(y.size)
    lo = np.clip(idx - (window - 1) // 2, 0, y.size)
    hi = np.clip(idx + window // 2 + 1, 0, y.size)
    n = counts[hi] - counts[lo]
    return np.where(n > 0, (sums[hi] - sums[lo]) / np.maximum(n, 1), np.nan)


def _trim_mean(x: np.ndarray) -> np.ndarray:
    """Mean of each row of ``x`` ``[R, n]`` after cutting ``int(IQM_CUT * n)`` values from each end."""
    cut = int(IQM_CUT * x.shape[1])
    return np.sort(x, axis=1)[:, cut:x.shape[1] - cut].mean(axis=1)


def _finite(values: ArrayLike) -> np.ndarray:
    x = np.asarray(values, dtype=np.float64).ravel()
    return x[np.isfinite(x)]


def _columns(seeds: ArrayLike, steps: ArrayLike, returns: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    seed_arr = np.asarray(seeds).astype(np.int64).ravel()
    step_arr = np.asarray(steps).astype(np.int64).ravel()
    ret_arr = np.asarray(returns, dtype=np.float64).ravel()
    if not seed_arr.size == step_arr.size == ret_arr.size:
        raise ValueError(f"seeds, steps and returns must have equal lengths, got "
                         f"{seed_arr.size}, {step_arr.size}, {ret_arr.size}")
    pairs = np.stack([seed_arr, step_arr], axis=1)
    uniq, counts = np.unique(pairs, axis=0, return_counts=True)
    if np.any(counts > 1):
        seed, step = uniq[np.argmax(counts > 1)]
        raise ValueError(f"seed {seed} has more than one evaluation at step {step}")
    return seed_arr, step_arr, ret_arr
