"""What a pre-learning of the dynamic neurons' parameters learned (the paper's section "Pre-learning
of the dynamic parameters in DNs", Fig. 5), read from ``dn-learnable`` run folders.

- :func:`pool_runs`: several run folders (seed blocks of one experiment) pooled as one run of all
  their seeds would be, refused where they are no ``dn-learnable`` runs, differ in a setting other
  than :data:`POOLED_MAY_DIFFER`, share a seed, or hold policies of different steps.
- :func:`pooled_thetas`: every spiking neuron's theta at the end (the policies of the last
  evaluation) and at the start, rebuilt exactly from each policy's actor configuration and seed
  (:func:`~mdcsan.actors.initial_actor`: the initial draw is from each seed's own generator).
- :func:`distribution_rows`, :func:`centre_rows`, :func:`cluster_rows`: each parameter's
  distribution per seed and layer at the start and the end, the learned centre beside the paper's
  theta* and the start's mean, the clusters for several k.
- :func:`trajectory_rows`: theta's distribution per seed and layer over training, from the runs'
  ``thetas.csv`` (written at each evaluation of a ``dn-learnable`` run), from folders of policy
  snapshots (``DIR/STEP/seed_K.pt``), and from the start and the final policies.
- :func:`write_summary`: all of it as ``fig5_summary.md``; :func:`plot_trajectory` the figure of
  the trajectory. Figures use matplotlib's object API (``Figure``, no pyplot).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from torch import Tensor

from ..actors import default_options, initial_actor, recorded_options
from ..config import ACTOR_OPTION_FIELDS, SETTINGS, flag_name, from_record, read_record
from ..errors import UserError
from ..neurons import LEARNABLE_THETA_INIT, THETA_PARAMETERS, THETA_STAR
from ..runlog import theta_rows
from ..runs import last_eval_steps, load_policy, policy_seeds, read_csv
from .tables import markdown_table

#: Settings in which run folders pooled as one run may differ: the seeds, how the seeds were split
#: among processes, and what changes where and how fast a run computes, not what it learns.
POOLED_MAY_DIFFER = ("seeds", "workers", "device", "progress", "tensorboard", "checkpoint_every", "fused")
#: Columns of ``theta_quartiles.csv``: one row per seed (or ``all``), layer (or ``all``) and parameter.
DISTRIBUTION_COLUMNS = ("seed", "layer", "parameter", "n", "start_q1", "start_median", "start_q3", "start_mean",
                        "q1", "median", "q3", "mean", "mean_change", "abs_change_median", "abs_change_p90")
#: Columns of ``theta_clusters.csv``: one row per number of clusters k and cluster.
CLUSTER_COLUMNS = ("k", "cluster", "size", "share", *(f"centre_{p}" for p in THETA_PARAMETERS),
                   *(f"spread_{p}" for p in THETA_PARAMETERS))
#: Columns of ``theta_trajectory.csv`` (those of a run's ``thetas.csv``), and ``source``.
TRAJECTORY_COLUMNS = ("seed", "step", "layer", "parameter", "n", "mean", "q1", "median", "q3", "source")


@dataclass(frozen=True)
class NeuronThetas:
    """The thetas of spiking neurons, one row per neuron: ``values [n, 4]`` (theta_v, theta_u,
    theta_r, theta_s; float64), each row's ``seeds [n]`` and ``layers [n]`` (layer names), rows in
    the order seeds, then layers (``layer_names``: first hidden to output), then neurons."""

    values: np.ndarray
    seeds: np.ndarray
    layers: np.ndarray
    layer_names: tuple[str, ...]

    @classmethod
    def of_layers(cls, seed: int, layers: Mapping[str, Tensor]) -> NeuronThetas:
        """The neurons of one seed's ``{layer: theta_param [1, 4, N]}`` (a one-seed actor's
        :meth:`~mdcsan.actors.Actor.learnable_thetas`)."""
        values = [v.detach().cpu().double().numpy()[0].T for v in layers.values()]  # [N, 4] each
        names = [np.full(len(v), name, dtype=object) for name, v in zip(layers, values, strict=True)]
        return cls(np.concatenate(values), np.full(sum(len(v) for v in values), seed), np.concatenate(names),
                   tuple(layers))

    @classmethod
    def concatenate(cls, parts: Sequence[NeuronThetas]) -> NeuronThetas:
        return cls(np.concatenate([p.values for p in parts]), np.concatenate([p.seeds for p in parts]),
                   np.concatenate([p.layers for p in parts]), parts[0].layer_names)


@dataclass(frozen=True)
class PooledRuns:
    """Run folders pooled as one run: ``folders`` (seed -> its folder, seeds in increasing order),
    ``step`` (the step of every policy: each seed's last evaluation) and ``record`` (the first
    folder's ``config.json``)."""

    folders: dict[int, Path]
    step: int
    record: dict[str, Any]

    @property
    def seeds(self) -> list[int]:
        return list(self.folders)


def pooled_settings(record: Mapping[str, Any]) -> dict[str, Any]:
    """The settings of a run that folders pooled as one run must share: every setting but
    :data:`POOLED_MAY_DIFFER`, the actor's options as the run resolved them (``actor_options``, read
    as :func:`~mdcsan.actors.recorded_options` reads them, the defaults filled in) and the actor
    learning rate it used, so that an option left to its default matches the same value given."""
    cfg = from_record(dict(record))
    settings = {k: getattr(cfg, k) for k in SETTINGS if k not in POOLED_MAY_DIFFER and k not in ACTOR_OPTION_FIELDS}
    settings["actor_lr"] = record.get("actor_lr_used", cfg.actor_lr)
    options = record.get("actor_options")
    if isinstance(options, dict):  # as read today, each default filled in: records before and after an option agree
        options = recorded_options(cfg.actor, options)
        try:
            options = {**default_options(cfg.actor, options.get("neuron"), options.get("surrogate")), **options}
        except ValueError:  # a neuron kind not found here: compared as recorded
            pass
    settings["actor_options"] = options
    return settings


def _label(setting: str) -> str:
    return "the actor's options" if setting == "actor_options" else flag_name(setting)


def pool_runs(run_dirs: Sequence[Path]) -> PooledRuns:
    """Check that ``run_dirs`` can be pooled as one run of all their seeds and pool them.

    Raises:
        UserError: a folder is no run of learnable dynamic neurons, or lacks a policy of one of its
            seeds; two folders differ in a setting (:func:`pooled_settings`) or share a seed; the
            policies are of different steps.
    """
    folders: dict[int, Path] = {}
    steps: dict[int, int] = {}
    first: tuple[Path, dict[str, Any], dict[str, Any]] | None = None
    for run_dir in map(Path, run_dirs):
        record = read_record(run_dir, required=("seeds", "actor_options"))
        if record["actor_options"].get("neuron") != "dn-learnable":
            raise UserError(f"{run_dir} is not a run of learnable dynamic neurons (--neuron dn-learnable): it has no "
                            "per-neuron theta to cluster; pass `mdcsan prelearn` run folders (OUT/run)")
        settings = pooled_settings(record)
        if first is None:
            first = (run_dir, record, settings)
        diffs = [k for k in settings if settings[k] != first[2][k]]
        if diffs:
            shown = ", ".join(f"{_label(k)} ({first[0]}: {first[2][k]!r}, {run_dir}: {settings[k]!r})" for k in diffs)
            raise UserError(f"cannot pool {run_dir} with {first[0]} as one run: they differ in {shown}; pool only seed "
                            "blocks of one experiment")
        have = policy_seeds(run_dir)
        missing = [s for s in record["seeds"] if s not in have]
        if missing:
            raise UserError(f"{run_dir} holds no policy of seeds {missing} (policies/seed_K.pt): train it to its "
                            "first evaluation")
        last = last_eval_steps(run_dir)
        for seed in record["seeds"]:
            if seed in folders:
                raise UserError(f"seed {seed} is in both {folders[seed]} and {run_dir}: pool each seed once")
            folders[seed], steps[seed] = run_dir, last.get(seed, -1)
    if first is None:
        raise UserError("give at least one run folder to cluster")
    if len(set(steps.values())) > 1:
        shown = ", ".join(f"seed {s} at {'no evaluation' if t < 0 else f'step {t}'} ({folders[s]})"
                          for s, t in sorted(steps.items()))
        raise UserError(f"the policies are of different steps: {shown}; cluster them once every folder has reached "
                        "the same evaluation")
    return PooledRuns(dict(sorted(folders.items())), next(iter(steps.values())), first[1])


def pooled_thetas(pooled: PooledRuns) -> tuple[NeuronThetas, NeuronThetas]:
    """Every spiking neuron's theta, ``(end, start)``: at the end, read from each seed's policy
    (that of its last evaluation); at the start, that of a new actor of the policy's configuration
    and seed (:func:`~mdcsan.actors.initial_actor`), which is exactly what its training started
    from. Rows as :class:`NeuronThetas` orders them, seeds increasing."""
    end, start = [], []
    for seed, run_dir in pooled.folders.items():
        actor = load_policy(run_dir, seed).actor
        end.append(NeuronThetas.of_layers(seed, actor.learnable_thetas()))
        start.append(NeuronThetas.of_layers(seed, initial_actor(actor).learnable_thetas()))
    return NeuronThetas.concatenate(end), NeuronThetas.concatenate(start)


def _quartiles(x: np.ndarray) -> tuple[float, float, float]:
    q1, median, q3 = np.percentile(x, (25, 50, 75))
    return float(q1), float(median), float(q3)


def distribution_rows(end: NeuronThetas, start: NeuronThetas) -> list[dict[str, Any]]:
    """Each parameter's distribution over neurons at the start and at the end
    (:data:`DISTRIBUTION_COLUMNS`), per seed and over all seeds (``all``), per layer and over all
    layers (``all``): quartiles and means, the change of the mean, and the median and 90th
    percentile over neurons of each neuron's own change ``|end - start|``."""
    rows = []
    for seed in [*(int(s) for s in np.unique(end.seeds)), "all"]:
        for layer in [*end.layer_names, "all"]:
            mask = (end.seeds == seed if seed != "all" else np.ones(len(end.seeds), bool)) & (
                end.layers == layer if layer != "all" else True)
            for i, name in enumerate(THETA_PARAMETERS):
                x, x0 = end.values[mask, i], start.values[mask, i]
                change = np.abs(x - x0)
                s_q1, s_median, s_q3 = _quartiles(x0)
                q1, median, q3 = _quartiles(x)
                rows.append({"seed": seed, "layer": layer, "parameter": name, "n": int(mask.sum()),
                             "start_q1": s_q1, "start_median": s_median, "start_q3": s_q3,
                             "start_mean": float(x0.mean()), "q1": q1, "median": median, "q3": q3,
                             "mean": float(x.mean()), "mean_change": float(x.mean() - x0.mean()),
                             "abs_change_median": float(np.median(change)),
                             "abs_change_p90": float(np.percentile(change, 90))})
    return rows


def centre_rows(result: Mapping[str, Any], start: NeuronThetas) -> list[dict[str, Any]]:
    """Per parameter: the paper's theta*, the learned centre (``result``: of
    :func:`~mdcsan.analysis.clustering.cluster_thetas`) and its cluster's spread, the start's mean,
    the initial range (:data:`~mdcsan.neurons.LEARNABLE_THETA_INIT`) and its midpoint."""
    rows = []
    for i, name in enumerate(THETA_PARAMETERS):
        low, high = LEARNABLE_THETA_INIT[name]
        centre, start_mean = float(result["theta"][i]), float(start.values[:, i].mean())
        rows.append({"parameter": name, "paper": THETA_STAR[i], "centre": centre,
                     "spread": float(result["spread"][result["best"]][i]), "start_mean": start_mean,
                     "init_low": low, "init_high": high, "init_mid": (low + high) / 2,
                     "centre_minus_paper": centre - THETA_STAR[i], "centre_minus_start": centre - start_mean})
    return rows


def cluster_rows(results: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The clusters of several k-means results (:func:`~mdcsan.analysis.clustering.cluster_thetas`),
    largest first within each (:data:`CLUSTER_COLUMNS`)."""
    rows = []
    for r in results:
        for c in range(r["k"]):
            rows.append({"k": r["k"], "cluster": c + 1, "size": int(r["sizes"][c]), "share": r["sizes"][c] / r["n"],
                         **{f"centre_{p}": float(r["centres"][c][i]) for i, p in enumerate(THETA_PARAMETERS)},
                         **{f"spread_{p}": float(r["spread"][c][i]) for i, p in enumerate(THETA_PARAMETERS)}})
    return rows


def snapshot_files(folder: Path, seeds: Sequence[int]) -> dict[int, dict[int, Path]]:
    """The policy snapshots in ``folder``: ``{step: {seed: FOLDER/STEP/seed_K.pt}}`` for the
    ``seeds`` asked for, steps increasing; sub-folders whose name is no step are passed over."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"{folder} is not a folder of policy snapshots (STEP/seed_K.pt)")
    found: dict[int, dict[int, Path]] = {}
    for sub in sorted((p for p in folder.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name)):
        files = {s: sub / f"seed_{s}.pt" for s in seeds if (sub / f"seed_{s}.pt").is_file()}
        if files:
            found[int(sub.name)] = files
    return found


def trajectory_rows(pooled: PooledRuns, start: NeuronThetas, end: NeuronThetas,
                    snapshots: Sequence[Path] = ()) -> list[dict[str, Any]]:
    """theta's distribution per seed, layer and parameter over training (:data:`TRAJECTORY_COLUMNS`,
    each row a :func:`~mdcsan.runlog.theta_rows` row): the start at step 0, the rows of each run's
    ``thetas.csv`` up to the pooled step, the policy snapshots in ``snapshots`` for the (step,
    seed) those lack, and the final policies at the pooled step where nothing else gave it.
    ``source`` says where each row came from: ``start``, ``thetas.csv``, the snapshot folder, or
    ``policy``. Rows ordered by step, seed, layer and parameter.

    Raises:
        UserError: a snapshot holds a policy of another configuration than the run's.
    """
    rows: dict[tuple[int, int], list[dict[str, Any]]] = {}

    def add(step: int, seed: int, thetas: NeuronThetas, source: str) -> None:
        layers = {name: thetas.values[(thetas.seeds == seed) & (thetas.layers == name)].T[None]
                  for name in thetas.layer_names}
        rows[(step, seed)] = [{**r, "source": source} for r in theta_rows(step, [seed], layers)]

    for seed in pooled.seeds:
        add(0, seed, start, "start")
    for run_dir in dict.fromkeys(pooled.folders.values()):
        path = run_dir / "thetas.csv"
        logged = [r for r in read_csv(path) if int(r["step"]) <= pooled.step] if path.is_file() else []
        for r in logged:
            row: dict[str, Any] = {**r, **{k: int(r[k]) for k in ("seed", "step", "n")},
                                   **{k: float(r[k]) for k in ("mean", "q1", "median", "q3")}, "source": "thetas.csv"}
            rows.setdefault((int(r["step"]), int(r["seed"])), []).append(row)
    config = load_policy(next(iter(pooled.folders.values())), pooled.seeds[0]).actor.config
    for folder in snapshots:
        for step, files in snapshot_files(folder, pooled.seeds).items():
            for seed, path in files.items():
                if step > pooled.step or (step, seed) in rows:
                    continue
                actor = load_policy(path).actor
                if actor.config != config:
                    raise UserError(f"{path} is a policy of another actor than the runs' ({actor.config} against "
                                    f"{config}): give the snapshots of these runs")
                add(step, seed, NeuronThetas.of_layers(seed, actor.learnable_thetas()), str(folder))
    for seed in pooled.seeds:
        if (pooled.step, seed) not in rows:
            add(pooled.step, seed, end, "policy")
    order = {name: i for i, name in enumerate(end.layer_names)}
    return sorted((r for part in rows.values() for r in part), key=lambda r: (
        r["step"], r["seed"], order[r["layer"]], THETA_PARAMETERS.index(r["parameter"])))


def centre_trajectory(rows: Sequence[Mapping[str, Any]], seeds: Sequence[int]) -> list[dict[str, Any]]:
    """The centre of k = 1 (the mean over every neuron of every seed) at each step where
    :func:`trajectory_rows` has all ``seeds``: ``step`` and one value per parameter, weighting each
    (seed, layer)'s mean by its neurons."""
    sums: dict[int, dict[str, list[float]]] = {}
    present: dict[int, set[int]] = {}
    for r in rows:
        step = int(r["step"])
        total = sums.setdefault(step, {p: [0.0, 0.0] for p in THETA_PARAMETERS})[r["parameter"]]
        total[0] += float(r["mean"]) * int(r["n"])
        total[1] += int(r["n"])
        present.setdefault(step, set()).add(int(r["seed"]))
    return [{"step": step, **{p: s / n for p, (s, n) in sums[step].items()}}
            for step in sorted(sums) if present[step] >= set(seeds)]


def _fmt(x: float) -> str:
    return f"{x:+.3f}" if x != 0 else "0.000"


def write_summary(path: Path, pooled: PooledRuns, end: NeuronThetas, centres: Sequence[Mapping[str, Any]],
                  distribution: Sequence[Mapping[str, Any]], clusters: Sequence[Mapping[str, Any]],
                  trajectory: Sequence[Mapping[str, Any]], k: int) -> Path:
    """Write ``fig5_summary.md``: the runs pooled, the learned centre beside theta* and the start,
    how far the parameters moved, their distribution per layer and seed, the clusters for each k
    and the centre's trajectory (the rows of :func:`centre_rows`, :func:`distribution_rows`,
    :func:`cluster_rows` and :func:`centre_trajectory`)."""
    runs: dict[str, list[str]] = {}
    for seed, folder in pooled.folders.items():
        runs.setdefault(str(folder), []).append(str(seed))
    pooled_as = "; ".join(f"`{folder}` (seeds {', '.join(seeds)})" for folder, seeds in runs.items())
    per_layer = ", ".join(f"{name} {int(((end.layers == name) & (end.seeds == end.seeds[0])).sum())}"
                          for name in end.layer_names)
    lines = ["# Pre-learned dynamic-neuron parameters (Fig. 5)", "",
             f"Pooled as one run: {pooled_as}; every policy "
             f"at step {pooled.step}, on {pooled.record.get('env')}. {len(end.values)} neurons: "
             f"{len(pooled.seeds)} seeds x ({per_layer}). theta.json holds the centre of the largest of k = {k} "
             "clusters.", "",
             "## The learned centre beside the paper's theta*", "",
             "The start is each neuron's random initial theta, rebuilt from its policy's actor configuration and "
             "seed; the initial range is the uniform one it was drawn from. A centre at the start's mean says "
             "nothing about learning.", ""]
    lines += markdown_table(
        ["parameter", "paper theta*", "learned centre (k = 1)", "spread (std)", "start mean", "initial range",
         "centre - theta*", "centre - start mean"],
        [[c["parameter"], f"{c['paper']:.3f}", f"{c['centre']:.3f}", f"{c['spread']:.3f}", f"{c['start_mean']:.3f}",
          f"[{c['init_low']:.1f}, {c['init_high']:.1f}]", _fmt(c["centre_minus_paper"]), _fmt(c["centre_minus_start"])]
         for c in centres])
    lines += ["", "## How far the parameters moved from their start", "",
              "Over all seeds and layers; |change| is each neuron's own |end - start|.", ""]
    everything = [r for r in distribution if r["seed"] == "all" and r["layer"] == "all"]
    lines += markdown_table(
        ["parameter", "start quartiles", "end quartiles", "mean change", "median |change|", "90th pct |change|"],
        [[r["parameter"], f"{r['start_q1']:.3f} / {r['start_median']:.3f} / {r['start_q3']:.3f}",
          f"{r['q1']:.3f} / {r['median']:.3f} / {r['q3']:.3f}", _fmt(r["mean_change"]),
          f"{r['abs_change_median']:.4f}", f"{r['abs_change_p90']:.4f}"] for r in everything])
    lines += ["", "## Distribution over neurons per seed and layer", "",
              "Quartiles (q1 / median / q3) at the start and at the end; `theta_quartiles.csv` has the same rows.", ""]
    lines += markdown_table(
        ["seed", "layer", "parameter", "n", "start", "end", "mean change", "median |change|"],
        [[str(r["seed"]), r["layer"], r["parameter"], str(r["n"]),
          f"{r['start_q1']:.3f} / {r['start_median']:.3f} / {r['start_q3']:.3f}",
          f"{r['q1']:.3f} / {r['median']:.3f} / {r['q3']:.3f}", _fmt(r["mean_change"]), f"{r['abs_change_median']:.4f}"]
         for r in distribution])
    lines += ["", "## Clusters for each k", "", "k-means over all neurons; clusters largest first.", ""]
    lines += markdown_table(
        ["k", "cluster", "neurons", "share", *THETA_PARAMETERS],
        [[str(c["k"]), str(c["cluster"]), str(c["size"]), f"{c['share']:.0%}",
          *(f"{c[f'centre_{p}']:.3f} ± {c[f'spread_{p}']:.3f}" for p in THETA_PARAMETERS)] for c in clusters])
    lines += ["", "## The centre over training", "",
              "The mean over all neurons (the centre of k = 1) at each step where every seed's theta is known "
              "(`theta_trajectory.csv`: per seed and layer, with where each row came from).", ""]
    lines += markdown_table(["step", *THETA_PARAMETERS],
                            [[str(t["step"]), *(f"{t[p]:.4f}" for p in THETA_PARAMETERS)] for t in trajectory])
    if len(trajectory) >= 3:
        last = trajectory[-1]
        since = next(t for t in trajectory if t["step"] >= 2 * last["step"] / 3)
        if since is not last:
            first = trajectory[0]
            moved = ", ".join(f"{p} {_fmt(last[p] - since[p])} (whole run {_fmt(last[p] - first[p])})"
                              for p in THETA_PARAMETERS)
            lines += ["", f"From step {since['step']} to step {last['step']} the centre moved {moved}."]
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def plot_trajectory(rows: Sequence[Mapping[str, Any]], layer_names: Sequence[str],
                    centre: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """One panel per parameter against the training step: per layer the median over seeds of each
    seed's median (line) between the means over seeds of the quartiles (band), the centre of k = 1
    (black) and the paper's theta* (dashed); saved to ``path``."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 6.4), dpi=110, layout="constrained")
    axes = fig.subplots(2, 2, sharex=True).ravel()
    cmap = colormaps["tab10"]
    for ax, (i, name) in zip(axes, enumerate(THETA_PARAMETERS), strict=True):
        for j, layer in enumerate(layer_names):
            mine = [r for r in rows if r["parameter"] == name and r["layer"] == layer]
            steps = sorted({int(r["step"]) for r in mine})
            at = [[r for r in mine if int(r["step"]) == s] for s in steps]
            median = [np.median([float(r["median"]) for r in a]) for a in at]
            q1 = [np.mean([float(r["q1"]) for r in a]) for a in at]
            q3 = [np.mean([float(r["q3"]) for r in a]) for a in at]
            ax.fill_between(steps, q1, q3, color=cmap(j), alpha=0.15, lw=0)
            ax.plot(steps, median, color=cmap(j), lw=1.2, marker=".", ms=3, label=f"{layer}: median, quartiles")
        ax.plot([t["step"] for t in centre], [t[name] for t in centre], color="black", lw=1.4,
                label="centre (k = 1, all neurons)")
        ax.axhline(THETA_STAR[i], color="red", ls="--", lw=1.0, label="paper's theta*")
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
    for ax in axes[2:]:
        ax.set_xlabel("training step")
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle("Dynamic-neuron parameters over training (step 0: the random start)", fontsize=11)
    path = Path(path)
    fig.savefig(path)
    return path

