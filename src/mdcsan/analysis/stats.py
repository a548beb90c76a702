"""Statistics of evaluation returns over seeds: the paper's Table 1 number, the interquartile mean
(IQM) with a bootstrap confidence interval, final returns and curve smoothing; and the statistics
of Agarwal et al. (NeurIPS 2021, "Deep Reinforcement Learning at the Edge of the Statistical
Precipice", the ``rliable`` library) for few runs: the probability of improvement P(X > Y), the
IQM of scores pooled over tasks and the performance profile, each with a stratified bootstrap
interval (:func:`stratified_bootstrap_ci`, ``scipy.stats.bootstrap``).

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
from scipy.stats import bootstrap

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

    The window holds ``(window - 1) // 2`` points before and ``window // 2`` after each point.
    Near the ends it uses only the points it has and stays centred: where one side lacks points,
    the other side gives up as many, so the first and last points are their own average (a
    window cut on one side only would pull an end point towards its neighbours, the first
    evaluation of a learning curve towards the later ones). NaN points are ignored inside a
    window; a window with no finite point gives NaN. ``window=1`` returns a copy.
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
    before, after = (window - 1) // 2, window // 2
    # the points the window lacks on the side with fewer, given up on both sides
    cut = np.maximum(0, np.maximum(before - idx, after - (y.size - 1 - idx)))
    lo = idx - np.maximum(before - cut, 0)
    hi = idx + np.maximum(after - cut, 0) + 1
    n = counts[hi] - counts[lo]
    return np.where(n > 0, (sums[hi] - sums[lo]) / np.maximum(n, 1), np.nan)


def probability_of_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """P(X > Y) of Agarwal et al. (2021, Sec. 4.3; ``rliable``'s ``probability_of_improvement``):
    the probability that a run of X, drawn at random, scores above a run of Y drawn at random, a
    tie counting one half, over every pair of one value of ``x`` and one of ``y`` (the
    Mann-Whitney U statistic divided by the number of pairs). NaN dropped; NaN with no pair."""
    a, b = _finite(x), _finite(y)
    if a.size == 0 or b.size == 0:
        return float("nan")
    return float(_improvement(a, b))


def pooled_iqm(samples: Sequence[ArrayLike]) -> float:
    """The IQM (:func:`iqm`) of the values of all ``samples`` pooled, e.g. the normalised scores of
    every run on every task (Agarwal et al. 2021, Sec. 4.2, aggregate IQM)."""
    values = [_finite(s) for s in samples]
    return iqm(np.concatenate(values)) if values else float("nan")


def score_profile(samples: Sequence[ArrayLike], taus: ArrayLike) -> np.ndarray:
    """The performance profile of Agarwal et al. (2021, Sec. 4.1, score distribution): for each
    threshold of ``taus`` ``[T]``, the fraction of runs scoring above it, averaged over the
    ``samples`` (one per task, so that every task counts alike). Returns ``[T]``; NaN dropped."""
    values = [_finite(s) for s in samples]
    return _profile(values, np.asarray(taus, dtype=np.float64))


def stratified_bootstrap_ci(
    samples: Sequence[ArrayLike], statistic: Any, n_boot: int = 10_000, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap interval of ``statistic(*samples)`` with ``scipy.stats.bootstrap``, each
    sample resampled with replacement on its own (the strata of Agarwal et al.'s stratified
    bootstrap: the runs of each task, or of each of two configurations), ``n_boot`` times with
    ``numpy.random.default_rng(seed)``.

    ``statistic`` takes one array per sample, its values along the last axis, and returns the
    statistic over the leading axes (vectorised, as ``scipy.stats.bootstrap`` calls it). NaN values
    are dropped first; a sample left with one value is not resampled (every resample would be that
    value); a sample left with none gives ``(nan, nan)``.
    """
    if n_boot < 1:
        raise ValueError(f"n_boot must be at least 1, got {n_boot}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie strictly between 0 and 1, got {confidence}")
    arrays = [_finite(s) for s in samples]
    if not arrays or any(a.size == 0 for a in arrays):
        return float("nan"), float("nan")
    free = [i for i, a in enumerate(arrays) if a.size > 1]
    if not free:
        value = float(statistic(*arrays))
        return value, value

    def resampled(*drawn: np.ndarray, axis: int = -1) -> np.ndarray:
        full = list(arrays)
        for i, d in zip(free, drawn, strict=True):
            full[i] = np.moveaxis(d, axis, -1)
        lead = np.broadcast_shapes(*(a.shape[:-1] for a in full))
        return statistic(*(np.broadcast_to(a, (*lead, a.shape[-1])) for a in full))

    result = bootstrap([arrays[i] for i in free], resampled, n_resamples=n_boot, confidence_level=confidence,
                       method="percentile", vectorized=True, random_state=np.random.default_rng(seed))
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def improvement_ci(x: ArrayLike, y: ArrayLike, n_boot: int = 10_000, confidence: float = 0.95,
                   seed: int = 0) -> tuple[float, float]:
    """The interval of :func:`probability_of_improvement`: the runs of X and those of Y resampled
    apart (:func:`stratified_bootstrap_ci`)."""
    return stratified_bootstrap_ci([x, y], _improvement, n_boot, confidence, seed)


def pooled_iqm_ci(samples: Sequence[ArrayLike], n_boot: int = 10_000, confidence: float = 0.95,
                  seed: int = 0) -> tuple[float, float]:
    """The interval of :func:`pooled_iqm`, each sample (task) resampled on its own."""
    return stratified_bootstrap_ci(samples, _pooled_trim_mean, n_boot, confidence, seed)


def score_profile_ci(samples: Sequence[ArrayLike], taus: ArrayLike, n_boot: int = 10_000,
                     confidence: float = 0.95, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The pointwise interval of :func:`score_profile` at each threshold, ``(low [T], high [T])``,
    each sample (task) resampled on its own; every threshold is drawn from the same resamples (the
    same ``seed``), so the band is one bootstrap's."""
    bounds = [stratified_bootstrap_ci(samples, lambda *a, t=t: _profile(list(a), np.array([t]))[..., 0],
                                      n_boot, confidence, seed)
              for t in np.asarray(taus, dtype=np.float64).ravel()]
    return np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) over the last axes of ``x`` ``[..., n]`` and ``y`` ``[..., m]``: ``[...]``."""
    above = x[..., :, None] > y[..., None, :]
    tied = x[..., :, None] == y[..., None, :]
    return (above + 0.5 * tied).mean(axis=(-2, -1))


def _pooled_trim_mean(*samples: np.ndarray) -> np.ndarray:
    """The IQM over the last axis of the samples ``[..., n_k]`` concatenated: ``[...]``."""
    pooled = np.concatenate(samples, axis=-1)
    lead = pooled.shape[:-1]
    return _trim_mean(pooled.reshape(-1, pooled.shape[-1])).reshape(lead)


def _profile(samples: list[np.ndarray], taus: np.ndarray) -> np.ndarray:
    """The fraction of each sample's values ``[..., n_k]`` above each of ``taus`` ``[T]``, averaged
    over the samples: ``[..., T]``."""
    return np.mean([(s[..., None, :] > taus[:, None]).mean(axis=-1) for s in samples], axis=0)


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
