"""``mdcsan prelearn``: pre-learn the dynamic-neuron parameters (the paper's section "Pre-learning
of the dynamic parameters in DNs", Fig. 5).

MDC-SAN is trained with one learnable (theta_v, theta_u, theta_r, theta_s) per spiking neuron
(neuron ``dn-learnable``), together with its weights, into ``OUT/run``: an ordinary run folder,
resumed when the command is run again. Then the learned parameters of every neuron of every spiking
layer (hidden and output) of every seed are read from the run's policy files, clustered with
k-means (:func:`~mdcsan.analysis.clustering.cluster_thetas`), and the centre of the largest
cluster is written to ``OUT/theta.json``, for ``mdcsan train --dn-theta OUT/theta.json``, with the
clusters plotted in ``OUT/fig5_theta_clusters.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from .actors import ACTORS
from .config import TrainConfig, add_flags, given_settings, resolve_config
from .errors import UserError
from .experiment import run_state
from .neurons import LearnableDN
from .runs import load_policy, policy_seeds
from .train import NonFiniteError, prepare_run

THETA_FILE = "theta.json"
FIGURE_FILE = "fig5_theta_clusters.png"
#: Settings of a new pre-learning that differ from ``mdcsan train``'s defaults: the paper's task
#: and input coding.
PRELEARN_DEFAULTS: dict[str, Any] = {"env": "AntNoContactForces-v5", "coding": "pop"}
#: The training settings ``mdcsan prelearn`` takes, as flags of ``mdcsan train``.
PRELEARN_FLAGS = ("env", "seeds", "total_steps", "eval_every", "eval_episodes", "start_steps", "coding", "timesteps",
                  "batch_size", "buffer_size", "actor_lr", "device", "precision", "progress")


def learned_thetas(run_dir: Path) -> np.ndarray:
    """Every learned (theta_v, theta_u, theta_r, theta_s) of a ``dn-learnable`` run, ``[n, 4]``,
    read from its policy files: seeds in increasing order, then spiking layers from the first hidden
    to the output, then neurons; n = seeds x spiking neurons per actor."""
    run_dir = Path(run_dir)
    seeds = policy_seeds(run_dir)
    if not seeds:
        raise UserError(f"{run_dir} holds no policies (policies/seed_K.pt); train it to its first evaluation")
    rows = []
    for seed in seeds:
        actor = load_policy(run_dir, seed).actor
        neurons = list(getattr(actor, "neurons", []))
        if not neurons or not all(isinstance(n, LearnableDN) for n in neurons):
            raise UserError(f"{run_dir} is not a run of a spiking actor with learnable dynamic neurons "
                            "(--neuron dn-learnable); it has no per-neuron theta to cluster")
        rows += [n.theta_param.detach()[0].T.numpy() for n in neurons]  # [4, N] -> [N, 4]
    return np.concatenate(rows).astype(np.float64)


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


def cluster_run(run_dir: Path, out: Path, k: int = 1, seed: int = 0) -> dict[str, Any]:
    """Cluster the learned parameters of ``run_dir`` (:func:`learned_thetas`) with k-means
    (``seed``: of its initialisation), write ``out/theta.json`` and ``out/fig5_theta_clusters.png``.

    Returns :func:`~mdcsan.analysis.clustering.cluster_thetas`'s result plus ``thetas`` (the
    clustered points, ``[n, 4]``), ``theta_json`` and ``figure`` (the paths written)."""
    from .analysis.clustering import (  # scikit-learn: slow to import
        cluster_thetas,
        plot_thetas,
        write_theta_json,
    )

    thetas = learned_thetas(run_dir)
    result = cluster_thetas(thetas, k, seed)
    out = Path(out)
    theta_json = write_theta_json(out / THETA_FILE, result)
    figure = plot_thetas(thetas, result, out / FIGURE_FILE)
    return {**result, "thetas": thetas, "theta_json": theta_json, "figure": figure}


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``prelearn`` subcommand."""
    p = sub.add_parser(
        "prelearn", help="pre-learn the dynamic-neuron parameters theta and cluster them (Fig. 5)",
        description="Train MDC-SAN with one learnable (theta_v, theta_u, theta_r, theta_s) per spiking neuron into "
        "OUT/run (an ordinary run folder; run the command again to resume it, with only --total-steps changed), "
        "then cluster the learned parameters of all spiking layers and seeds with k-means and write the centre of "
        "the largest cluster to OUT/theta.json (use it with `mdcsan train --dn-theta OUT/theta.json`) and the "
        "figure OUT/fig5_theta_clusters.png. The paper pre-learned on Ant for 1M steps with k = 1.",
        argument_default=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder: run/, theta.json, figure")
    p.add_argument("--k", type=int, default=1, metavar="K",
                   help="number of k-means clusters (default 1, as in the paper)")
    p.add_argument("--force", action="store_true", default=False, help="delete OUT/run and train again")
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
    run_dir = args.out / "run"
    cfg = prelearn_config(given_settings(args), None if args.force else run_dir)
    cfg.validate()  # before the run folder is read or scikit-learn imported
    status = train_or_resume(cfg, run_dir, args.force)
    if status != 0:
        return status
    from .analysis.clustering import PARAMETERS

    result = cluster_run(run_dir, args.out, args.k)
    per_seed = result["n"] // len(cfg.seeds)
    print(f"k-means with k = {result['k']} over {result['n']} learned parameter vectors ({per_seed} spiking neurons "
          f"x {len(cfg.seeds)} seeds); best centre (largest cluster, {result['sizes'][0]} neurons):")
    print("  " + "  ".join(f"{name} = {value:.4f}" for name, value in zip(PARAMETERS, result["theta"], strict=True)))
    print(f"wrote {result['theta_json']} and {result['figure']}")
    print(f"use it: mdcsan train --dn-theta {result['theta_json']}")
    return 0
