"""Clustering of pre-learned dynamic-neuron parameters (the paper's section "Pre-learning of the
dynamic parameters", Fig. 5): k-means over the per-neuron (theta_v, theta_u, theta_r, theta_s), the
centre of the largest cluster as the "best centre" theta*, stored in ``theta.json``, and the
figures: Fig. 5 with the neurons' start beside their end, and the clusters for several k. The
figures use matplotlib's object API (``Figure``, no pyplot), rendered to PNG by the Agg backend."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from numpy.typing import ArrayLike
from sklearn.cluster import KMeans

from ..errors import UserError
from ..neurons import THETA_PARAMETERS, THETA_STAR

_SYMBOLS = ("θ_v", "θ_u", "θ_r", "θ_s")


def cluster_thetas(thetas: ArrayLike, k: int = 1, seed: int = 0) -> dict[str, Any]:
    """k-means (scikit-learn, ``random_state=seed``, the best of 10 initialisations, or one when
    k = 1, whose centre is the mean whatever the start) over parameter vectors.

    Args:
        thetas: ``[n, 4]``, one (theta_v, theta_u, theta_r, theta_s) per neuron.
        k: number of clusters, 1 <= k <= n.
        seed: seed of the k-means initialisation.

    Returns:
        ``centres`` ``[k, 4]``, ``spread`` ``[k, 4]`` (population std of each parameter within each
        cluster), ``sizes`` ``[k]``, ``labels`` ``[n]`` (each point's cluster), clusters ordered by
        size, largest first; ``best`` (index of the largest cluster, hence 0), ``theta`` (its
        centre, ``[4]``), ``k`` and ``n``.
    """
    x = np.asarray(thetas, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 4:
        raise UserError(f"thetas must have shape [n, 4] (theta_v, theta_u, theta_r, theta_s), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise UserError("thetas contain NaN or infinite values; did the pre-learning run diverge?")
    if not 1 <= k <= x.shape[0]:
        raise UserError(f"k must lie between 1 and the number of parameter vectors ({x.shape[0]}), got {k}")
    km = KMeans(n_clusters=k, n_init=1 if k == 1 else 10, random_state=seed).fit(x)
    sizes = np.bincount(km.labels_, minlength=k)
    order = np.argsort(-sizes, kind="stable")
    rank = np.empty(k, dtype=np.int64)
    rank[order] = np.arange(k)
    labels = rank[km.labels_]
    centres = km.cluster_centers_[order]
    spread = np.stack([x[labels == j].std(axis=0) for j in range(k)])
    return {"centres": centres, "spread": spread, "sizes": sizes[order], "labels": labels, "best": 0,
            "theta": centres[0].copy(), "k": k, "n": int(x.shape[0])}


def write_theta_json(path: Path, result: dict[str, Any], about: dict[str, Any] | None = None) -> Path:
    """Write ``theta.json`` from :func:`cluster_thetas`'s result: ``theta`` (the best centre as
    [theta_v, theta_u, theta_r, theta_s]), ``centres``, ``spread``, ``sizes``, ``k``, ``n`` and
    ``parameters`` (the names, in order), and the entries of ``about`` (what was clustered)."""
    path = Path(path)
    doc = {
        "theta": [float(v) for v in result["centres"][result["best"]]],
        "parameters": list(THETA_PARAMETERS),
        "centres": np.asarray(result["centres"], dtype=float).tolist(),
        "spread": np.asarray(result["spread"], dtype=float).tolist(),
        "sizes": [int(s) for s in result["sizes"]],
        "k": int(result["k"]),
        "n": int(result["n"]),
        **(about or {}),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def load_theta(path: Path) -> tuple[float, float, float, float]:
    """Read ``(theta_v, theta_u, theta_r, theta_s)`` from a ``theta.json``; raises
    :class:`UserError` if the file is missing or its ``theta`` is not four finite numbers."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"no theta file at {path}; write one by clustering pre-learned parameters "
                        "(write_theta_json), or use the paper's theta*")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise UserError(f"{path} is not valid JSON ({err}); rewrite it with write_theta_json") from err
    theta = doc.get("theta") if isinstance(doc, dict) else None
    if (not isinstance(theta, list) or len(theta) != 4
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in theta)):
        raise UserError(f"{path} must hold a key 'theta' with four finite numbers [theta_v, theta_u, theta_r, "
                        f"theta_s], got {theta!r}")
    return tuple(float(v) for v in theta)  # type: ignore[return-value]


def _draw_clusters(axes: Any, x: np.ndarray, result: dict[str, Any], start: np.ndarray | None) -> None:
    """Onto two axes, theta_v against theta_u and theta_r against theta_s: the start of each neuron
    (grey, where given) and its end coloured by cluster, the centres as red stars (the best largest),
    the start's mean and the paper's theta*."""
    cmap = colormaps["tab10"]
    ax: Axes
    for ax, (i, j) in zip(axes, ((0, 1), (2, 3)), strict=True):
        if start is not None:
            ax.scatter(start[:, i], start[:, j], s=4, alpha=0.25, color="0.6", lw=0,
                       label=f"start: the random initial theta ({len(start)})")
        for c in range(result["k"]):
            members = x[result["labels"] == c]
            ax.scatter(members[:, i], members[:, j], s=6, alpha=0.35, color=cmap(c % 10), lw=0,
                       label=f"end, cluster {c + 1} ({result['sizes'][c]} neurons)" if result["k"] > 1 else
                       f"end: the learned theta ({result['n']})")
        centres = np.asarray(result["centres"])
        best = result["best"]
        others = [c for c in range(result["k"]) if c != best]
        if others:
            ax.scatter(centres[others, i], centres[others, j], marker="*", s=160, color="red", edgecolor="black",
                       lw=0.6, zorder=3, label="other centres")
        ax.scatter(centres[best, i], centres[best, j], marker="*", s=320, color="red", edgecolor="black", lw=0.8,
                   zorder=4, label=f"best centre{' (largest cluster)' if result['k'] > 1 else ''}: "
                   f"{_SYMBOLS[i]} = {centres[best, i]:.3f}, {_SYMBOLS[j]} = {centres[best, j]:.3f}")
        if start is not None:
            mean = start.mean(axis=0)
            ax.scatter(mean[i], mean[j], marker="D", s=40, color="0.35", edgecolor="white", lw=0.6, zorder=5,
                       label=f"start's mean: {mean[i]:.3f}, {mean[j]:.3f}")
        ax.scatter(THETA_STAR[i], THETA_STAR[j], marker="X", s=110, color="black", zorder=6,
                   label=f"paper's theta*: {THETA_STAR[i]:.3f}, {THETA_STAR[j]:.3f}")
        ax.set_xlabel(f"{_SYMBOLS[i]} ({'conductivity of V' if i == 0 else 'reset potential'})")
        ax.set_ylabel(f"{_SYMBOLS[j]} ({'conductivity of U' if j == 1 else 'spike increment of U'})")
        ax.xaxis.set_major_locator(MaxNLocator(6))
        ax.yaxis.set_major_locator(MaxNLocator(6))
        ax.grid(alpha=0.3)
        legend = ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, markerscale=0.7, frameon=False)
        for handle in legend.legend_handles:
            handle.set_alpha(1.0)


def plot_thetas(thetas: ArrayLike, result: dict[str, Any], path: Path, start: ArrayLike | None = None) -> Path:
    """Write the paper's Fig. 5: theta_v against theta_u and theta_r against theta_s, one point per
    neuron coloured by cluster (``thetas [n, 4]``, ``result`` of :func:`cluster_thetas`), the
    cluster centres as red stars (the best centre largest), the paper's theta*, and, with
    ``start`` (``[n, 4]``, the same neurons' initial theta), the start in grey with its mean."""
    fig = Figure(figsize=(12.0, 8.4), dpi=120, layout="constrained")
    axes = fig.subplots(2, 1)
    _draw_clusters(axes, np.asarray(thetas, dtype=np.float64), result,
                   None if start is None else np.asarray(start, dtype=np.float64))
    for ax, title in zip(axes, (f"(a) {_SYMBOLS[0]} against {_SYMBOLS[1]}", f"(b) {_SYMBOLS[2]} against {_SYMBOLS[3]}"),
                         strict=True):
        ax.set_title(title)
    fig.suptitle(f"Pre-learned dynamic-neuron parameters, k-means with k = {result['k']}", fontsize=11)
    return _save(fig, path)


def plot_cluster_choices(thetas: ArrayLike, results: list[dict[str, Any]], path: Path) -> Path:
    """The clusters of several k (``results`` of :func:`cluster_thetas` over the same ``thetas
    [n, 4]``), one row of Fig. 5's two panels per k."""
    fig = Figure(figsize=(12.0, 4.2 * len(results)), dpi=100, layout="constrained")
    rows = fig.subplots(len(results), 2, squeeze=False)
    x = np.asarray(thetas, dtype=np.float64)
    for axes, result in zip(rows, results, strict=True):
        _draw_clusters(axes, x, result, None)
        axes[0].set_title(f"k = {result['k']}", loc="left")
    fig.suptitle("Pre-learned dynamic-neuron parameters clustered with k-means for each k", fontsize=11)
    return _save(fig, path)


def _save(fig: Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path
