"""``mdcsan prelearn``: pre-learn the dynamic-neuron parameters (the paper's section "Pre-learning
of the dynamic parameters in DNs", Fig. 5).

MDC-SAN is trained with one learnable (theta_v, theta_u, theta_r, theta_s) per spiking neuron
(neuron ``dn-learnable``), together with its weights, into ``OUT/run``: an ordinary run folder,
resumed when the command is run again. Then the learned parameters of every neuron of every spiking
layer (hidden and output) of every seed are read from the run's policy files, clustered with
k-means (:func:`~mdcsan.analysis.clustering.cluster_thetas`), and the centre of the largest
cluster is written to ``OUT/theta.json``, for ``mdcsan train --dn-theta OUT/theta.json``, with the
clusters plotted in ``OUT/fig5_theta_clusters.png`` beside the neurons' random start.

``--cluster RUN_DIR...`` only clusters, pooling run folders (seed blocks of one pre-learning) as one
run of all their seeds (:func:`~mdcsan.analysis.prelearned.pool_runs`). Beside theta.json go what
shows whether and how far the parameters learned (:mod:`mdcsan.analysis.prelearned`): the centre
beside the paper's theta* and the start's mean, each parameter's quartiles per seed and layer at
the start and the end, the clusters for k = 1, 2 and 3, and theta's trajectory over training.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .actors import ACTORS
from .analysis.prelearned import (
    CLUSTER_COLUMNS,
    DISTRIBUTION_COLUMNS,
    TRAJECTORY_COLUMNS,
    centre_rows,
    centre_trajectory,
    cluster_rows,
    distribution_rows,
    plot_trajectory,
    pool_runs,
    pooled_thetas,
    trajectory_rows,
    write_summary,
)
from .analysis.tables import write_rows
from .config import TrainConfig, add_flags, flag_name, given_settings, resolve_config
from .errors import UserError
from .experiment import run_state
from .neurons import LEARNABLE_THETA_INIT, THETA_PARAMETERS, THETA_STAR
from .train import NonFiniteError, prepare_run

THETA_FILE = "theta.json"
FIGURE_FILE = "fig5_theta_clusters.png"
#: The files written beside theta.json: the clusters of each k of :data:`SHOWN_K` (figure and
#: table), each parameter's distribution per seed and layer, theta's trajectory (table and
#: figure), and all of it in words and tables.
CHOICES_FIGURE_FILE = "fig5_theta_k.png"
CLUSTERS_FILE = "theta_clusters.csv"
DISTRIBUTION_FILE = "theta_quartiles.csv"
TRAJECTORY_FILE = "theta_trajectory.csv"
TRAJECTORY_FIGURE_FILE = "fig5_theta_trajectory.png"
SUMMARY_FILE = "fig5_summary.md"
#: The numbers of clusters shown beside ``--k``'s: whether one centre (the paper's k = 1) sums the
#: neurons up.
SHOWN_K = (1, 2, 3)
#: Settings of a new pre-learning that differ from ``mdcsan train``'s defaults: the paper's task
#: and input coding.
PRELEARN_DEFAULTS: dict[str, Any] = {"env": "AntNoContactForces-v5", "coding": "pop"}
#: The training settings ``mdcsan prelearn`` takes, as flags of ``mdcsan train``.
PRELEARN_FLAGS = ("env", "env_kwargs", "seeds", "total_steps", "eval_every", "eval_episodes", "start_steps", "coding",
                  "timesteps", "algo", "log_std", "batch_size", "buffer_size", "actor_lr", "device", "precision",
                  "progress")


def learned_thetas(run_dir: Path) -> np.ndarray:
    """Every learned (theta_v, theta_u, theta_r, theta_s) of a ``dn-learnable`` run, ``[n, 4]``,
    read from its policy files: seeds in increasing order, then spiking layers from the first hidden
    to the output, then neurons; n = seeds x spiking neurons per actor."""
    return pooled_thetas(pool_runs([Path(run_dir)]))[0].values


def train_or_resume(cfg: TrainConfig, run_dir: Path, force: bool = False) -> int:
    """Train ``cfg`` into ``run_dir`` in this process: start it, or resume it from its checkpoint,
    or nothing when it has reached ``cfg.total_steps`` (``force``: delete it and start again).
    Returns the exit status of the training (0, or 128 + a signal that stopped it)."""
    run_dir = Path(run_dir)
    state = run_state(run_dir, cfg)
    if state.action == "conflict" and not force:
        raise UserError(f"{state.detail}; or pass --force to delete it and start again")
    if state.action == "skip" and not force:
        print(f"{run_dir}: {state.detail}")
        return 0
    resume = state.action == "resume" and not force
    if resume:
        print(f"{run_dir}: {state.detail}")
    trainer = prepare_run(cfg, run_dir, resume=resume, force=force or state.action == "restart")
    try:
        return trainer.train()
    except NonFiniteError as err:
        trainer.log(str(err))
        raise
    finally:
        trainer.close()


def cluster_runs(run_dirs: Sequence[Path], out: Path, k: int = 1, seed: int = 0,
                 snapshots: Sequence[Path] = ()) -> dict[str, Any]:
    """Cluster the learned parameters of ``run_dirs`` pooled as one run
    (:func:`~mdcsan.analysis.prelearned.pool_runs`, :func:`~mdcsan.analysis.prelearned.pooled_thetas`)
    with k-means (``seed``: of its initialisation) and write into ``out``: ``theta.json`` (the
    centre of the largest of ``k`` clusters, with the runs, the step, the paper's theta* and the
    start's mean), Fig. 5 (``fig5_theta_clusters.png``, start and end), the clusters of each k of
    :data:`SHOWN_K` (``fig5_theta_k.png``, ``theta_clusters.csv``), each parameter's distribution per
    seed and layer (``theta_quartiles.csv``), theta's trajectory (``theta_trajectory.csv``,
    ``fig5_theta_trajectory.png``; ``snapshots``: folders of policy snapshots ``STEP/seed_K.pt``
    adding steps that the runs' ``thetas.csv`` lacks) and ``fig5_summary.md``.

    Returns :func:`~mdcsan.analysis.clustering.cluster_thetas`'s result plus ``thetas`` and
    ``start`` (the clustered points and their initial values, ``[n, 4]``), ``seeds``, ``step`` and
    ``files`` (the paths written, theta.json first)."""
    from .analysis.clustering import (  # scikit-learn: slow to import
        cluster_thetas,
        plot_cluster_choices,
        plot_thetas,
        write_theta_json,
    )

    pooled = pool_runs(run_dirs)
    end, start = pooled_thetas(pooled)
    result = cluster_thetas(end.values, k, seed)
    choices = [result if j == k else cluster_thetas(end.values, j, seed)
               for j in sorted({*SHOWN_K, k}) if j <= len(end.values)]
    out = Path(out)
    about = {"env": pooled.record.get("env"), "step": pooled.step,
             "runs": [{"run": str(folder), "seeds": [s for s, f in pooled.folders.items() if f == folder]}
                      for folder in dict.fromkeys(pooled.folders.values())],
             "paper_theta": list(THETA_STAR), "start_mean": start.values.mean(axis=0).tolist(),
             "initial_ranges": {name: list(r) for name, r in LEARNABLE_THETA_INIT.items()}}
    files = [write_theta_json(out / THETA_FILE, result, about),
             plot_thetas(end.values, result, out / FIGURE_FILE, start.values),
             plot_cluster_choices(end.values, choices, out / CHOICES_FIGURE_FILE)]
    distribution = distribution_rows(end, start)
    clusters = cluster_rows(choices)
    trajectory = trajectory_rows(pooled, start, end, snapshots)
    centre = centre_trajectory(trajectory, pooled.seeds)
    for rows, columns, name in ((distribution, DISTRIBUTION_COLUMNS, DISTRIBUTION_FILE),
                                (clusters, CLUSTER_COLUMNS, CLUSTERS_FILE),
                                (trajectory, TRAJECTORY_COLUMNS, TRAJECTORY_FILE)):
        write_rows(rows, columns, out / name)
        files.append(out / name)
    files.append(plot_trajectory(trajectory, end.layer_names, centre, out / TRAJECTORY_FIGURE_FILE))
    files.append(write_summary(out / SUMMARY_FILE, pooled, end, centre_rows(choices[0], start), distribution,
                               clusters, centre, k))
    return {**result, "thetas": end.values, "start": start.values, "seeds": pooled.seeds, "step": pooled.step,
            "files": files}


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``prelearn`` subcommand."""
    p = sub.add_parser(
        "prelearn", help="pre-learn the dynamic-neuron parameters theta and cluster them (Fig. 5)",
        description="Train MDC-SAN with one learnable (theta_v, theta_u, theta_r, theta_s) per spiking neuron into "
        "OUT/run (an ordinary run folder; run the command again to resume it, with only --total-steps changed), "
        "then cluster the learned parameters of all spiking layers and seeds with k-means and write the centre of "
        "the largest cluster to OUT/theta.json (use it with `mdcsan train --dn-theta OUT/theta.json`), the figure "
        "OUT/fig5_theta_clusters.png (the neurons' random start and their end), and beside them what shows "
        f"whether theta learned: {SUMMARY_FILE} (the centre beside the paper's theta* and the start's mean, each "
        "parameter's quartiles per seed and layer, the clusters for k = 1, 2, 3 and the centre over training), "
        f"{DISTRIBUTION_FILE}, {CLUSTERS_FILE}, {CHOICES_FIGURE_FILE}, {TRAJECTORY_FILE} and "
        f"{TRAJECTORY_FIGURE_FILE}. --cluster RUN_DIR... only clusters, pooling run folders (seed blocks of one "
        "pre-learning) as one run of all their seeds. The paper pre-learned on Ant for 1M steps with k = 1.",
        argument_default=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output folder: run/ (unless --cluster), theta.json, figures and tables")
    p.add_argument("--k", type=int, default=1, metavar="K",
                   help="number of k-means clusters (default 1, as in the paper)")
    p.add_argument("--force", action="store_true", default=False, help="delete OUT/run and train again")
    p.add_argument("--cluster", type=Path, nargs="+", metavar="RUN_DIR",
                   help="train nothing: cluster these dn-learnable run folders, pooled as one run of all their seeds "
                   "(they must share every setting but the seeds and speed settings, hold different seeds and "
                   "policies of the same step)")
    p.add_argument("--snapshots", type=Path, nargs="+", default=[], metavar="DIR",
                   help="folders of the runs' policies copied during training, DIR/STEP/seed_K.pt: theta's "
                   "trajectory at the steps that the runs' thetas.csv lacks")
    add_flags(p, list(PRELEARN_FLAGS), defaults={**PRELEARN_DEFAULTS, "actor_lr": ACTORS["mdc-san"].default_lr},
              helps={"env": "Gymnasium task to pre-learn on (the paper's: Ant, as AntNoContactForces-v5 observes it)",
                     "eval_every": "steps between evaluations, or --total-steps if smaller",
                     "coding": "input coding of the spiking actor",
                     "actor_lr": "learning rate of the actor, theta included"})
    p.set_defaults(func=run)


def prelearn_config(given: dict[str, Any], run_dir: Path | None = None) -> TrainConfig:
    """The training settings of a pre-learning: ``actor="mdc-san"``, ``neuron="dn-learnable"``, the
    ``given`` settings, and for the others those of the run in ``run_dir`` when it holds one (a
    resume may change only :data:`~mdcsan.config.RESUMABLE_CHANGES`), else
    :data:`PRELEARN_DEFAULTS` and :class:`~mdcsan.config.TrainConfig`'s defaults, with evaluations
    every ``min(10000, total_steps)`` steps."""
    given = {**given, "actor": "mdc-san", "neuron": "dn-learnable"}
    if run_dir is not None and (Path(run_dir) / "config.json").is_file():
        return resolve_config(given, Path(run_dir))
    d = TrainConfig()
    settings = {**PRELEARN_DEFAULTS, **given}
    settings.setdefault("eval_every", min(d.eval_every, settings.get("total_steps", d.total_steps)))
    return TrainConfig(**settings)


def run(args: argparse.Namespace) -> int:
    """Run ``mdcsan prelearn`` from parsed arguments; prints the centre and the files written."""
    if args.k < 1:
        raise UserError(f"--k must be at least 1, got {args.k}")
    if "cluster" in args:
        given = [flag_name(k) for k in given_settings(args)] + (["--force"] if args.force else [])
        if given:
            raise UserError(f"--cluster clusters run folders that exist and trains nothing: drop {', '.join(given)}")
        run_dirs = list(args.cluster)
    else:
        run_dir = args.out / "run"
        cfg = prelearn_config(given_settings(args), None if args.force else run_dir)
        cfg.validate()  # before the run folder is read or scikit-learn imported
        status = train_or_resume(cfg, run_dir, args.force)
        if status != 0:
            return status
        run_dirs = [run_dir]
    result = cluster_runs(run_dirs, args.out, args.k, snapshots=args.snapshots)
    seeds = len(result["seeds"])
    print(f"k-means with k = {result['k']} over {result['n']} learned parameter vectors ({result['n'] // seeds} "
          f"spiking neurons x {seeds} seeds, step {result['step']}); best centre (largest cluster, "
          f"{result['sizes'][0]} neurons):")
    print("  " + "  ".join(f"{name} = {value:.4f}" for name, value in zip(THETA_PARAMETERS, result["theta"],
                                                                          strict=True)))
    print("  the paper's theta*: " + "  ".join(f"{v:.3f}" for v in THETA_STAR) + "; the start's mean: "
          + "  ".join(f"{v:.3f}" for v in result["start"].mean(axis=0)))
    print("wrote " + ", ".join(str(f) for f in result["files"]))
    print(f"use it: mdcsan train --dn-theta {result['files'][0]}")
    return 0
