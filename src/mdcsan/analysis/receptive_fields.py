"""``mdcsan fields``: the population encoder's receptive fields of trained policies against their start.

The encoder of a population actor (``mdc-san``, ``lif-san``, ``ilc-san`` with a ``pop*`` coding, and
``pop-dan``) turns each normalised state dimension ``s_i`` into J stimulation strengths
``A_ij = exp(-(s_i - mu_ij)^2 / (2 sigma_ij^2))`` (Eq. 1), with ``mu`` and ``sigma`` learnt by
the actor's gradient. Every seed starts from the same fields (``mu`` evenly spaced over
``mu_range``, ``sigma = sigma_init``), so the start is rebuilt from the policy's own actor
configuration, and the end is the policy a run saved at its last evaluation (``policies/seed_K.pt``).

Per seed it reports how far the centres moved (``|mu - mu_start|``, in units of the normalised
state), how the widths changed (``|sigma| / sigma_start``; the sign of sigma does not matter in
Eq. 1), the share of centres that left ``[-clip, clip]`` (where the clipped normalised state never
goes, so such a field only ever answers with its tail), and the *gap*: the share of
``[-clip, clip]`` where no field of a dimension answers above :data:`GAP_LEVEL`, averaged over
dimensions, at the start and at the end. A gap is a range of states the actor cannot tell apart
through its encoder; the start's fields leave none.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..actors import Actor, initial_actor
from ..coding import PopEncoder
from ..errors import UserError
from ..runs import last_eval_steps, load_policy, policy_seeds
from .tables import aligned, write_rows

#: A state is in a dimension's gap where every field of that dimension answers below this level.
GAP_LEVEL = 0.05
#: Points of ``[-clip, clip]`` the gap is measured on, per dimension.
GAP_POINTS = 1201

#: Columns of ``fields.csv``: one row per receptive field.
FIELD_COLUMNS = ("run", "seed", "step", "dim", "field", "mu_start", "mu", "sigma_start", "sigma")
#: Columns of ``fields_summary.csv``: one row per seed.
SUMMARY_COLUMNS = ("run", "seed", "step", "clip", "mu_shift_mean", "mu_shift_max", "sigma_ratio_median",
                   "sigma_ratio_min", "sigma_ratio_max", "outside_clip", "gap_start", "gap", "gap_worst_dim")


def encoder_of(actor: Actor) -> PopEncoder:
    """The population encoder of ``actor``.

    Raises:
        UserError: the actor has no population encoder (``dan``, or the ``poi`` coding).
    """
    encoder = getattr(actor, "encoder", None)
    if not isinstance(encoder, PopEncoder):
        coding = actor.options.get("coding")
        what = f"{actor.name!r}" + (f" with coding {coding!r}" if coding else "")
        raise UserError(f"the {what} actor of this policy has no population encoder, so no receptive fields: "
                        "pass a run of pop-dan, or of mdc-san, lif-san or ilc-san with a pop* coding")
    return encoder


def start_encoder(actor: Actor) -> PopEncoder:
    """The encoder ``actor``'s run started from: that of a fresh actor of the same configuration."""
    return encoder_of(initial_actor(actor))


def fields_of(encoder: PopEncoder) -> tuple[np.ndarray, np.ndarray]:
    """``(mu, |sigma|)`` of a one-seed encoder, each ``[N, J]`` (float64)."""
    mu = encoder.mu.detach().cpu().double().numpy()
    sigma = encoder.sigma.detach().cpu().double().numpy()
    if mu.shape[0] != 1:
        raise ValueError(f"expected a one-seed encoder, got {mu.shape[0]} seeds")
    return mu[0], np.abs(sigma[0])


def gap(mu: np.ndarray, sigma: np.ndarray, clip: float, level: float = GAP_LEVEL,
        points: int = GAP_POINTS) -> np.ndarray:
    """Per dimension ``[N]``: the share of ``[-clip, clip]`` where every one of the J fields
    ``exp(-(s - mu)^2 / (2 sigma^2))`` (``mu``, ``sigma`` ``[N, J]``) answers below ``level``."""
    s = np.linspace(-clip, clip, points)
    d = s[None, None, :] - mu[:, :, None]  # [N, J, P]
    with np.errstate(divide="ignore", under="ignore"):
        a = np.exp(-0.5 * d * d / (sigma * sigma)[:, :, None])
    return (a.max(axis=1) < level).mean(axis=1)


def fields_tables(run_dirs: Sequence[Path]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The per-seed summary rows (:data:`SUMMARY_COLUMNS`) and per-field rows (:data:`FIELD_COLUMNS`)
    of every seed's policy in ``run_dirs``; ``step`` is the seed's last evaluation (the one its
    policy was saved at), empty where the run has no ``evaluations.csv``; ``clip`` the bound of the
    normalised state the gap is measured within.

    Raises:
        UserError: a folder holds no policies, or a policy has no population encoder.
    """
    summary: list[dict[str, Any]] = []
    fields: list[dict[str, Any]] = []
    for run_dir in map(Path, run_dirs):
        seeds = policy_seeds(run_dir)
        if not seeds:
            raise UserError(f"{run_dir} holds no policies (policies/seed_K.pt): give a run folder that reached "
                            "an evaluation (results/README.md lists the published ones that keep theirs)")
        steps = last_eval_steps(run_dir)
        for seed in seeds:
            policy = load_policy(run_dir, seed)
            mu, sigma = fields_of(encoder_of(policy.actor))
            mu0, sigma0 = fields_of(start_encoder(policy.actor))
            step = steps.get(seed, "")
            shift, ratio = np.abs(mu - mu0), sigma / sigma0
            dim_gap = gap(mu, sigma, policy.clip)
            summary.append({
                "run": str(run_dir), "seed": seed, "step": step, "clip": policy.clip,
                "mu_shift_mean": float(shift.mean()), "mu_shift_max": float(shift.max()),
                "sigma_ratio_median": float(np.median(ratio)), "sigma_ratio_min": float(ratio.min()),
                "sigma_ratio_max": float(ratio.max()), "outside_clip": float((np.abs(mu) > policy.clip).mean()),
                "gap_start": float(gap(mu0, sigma0, policy.clip).mean()), "gap": float(dim_gap.mean()),
                "gap_worst_dim": int(dim_gap.argmax())})
            fields.extend({"run": str(run_dir), "seed": seed, "step": step, "dim": i, "field": j,
                           "mu_start": mu0[i, j], "mu": mu[i, j], "sigma_start": sigma0[i, j], "sigma": sigma[i, j]}
                          for i in range(mu.shape[0]) for j in range(mu.shape[1]))
    return summary, fields


def plot_seed(fields: Sequence[Mapping[str, Any]], clip: float, path: Path) -> None:
    """One panel per state dimension: the J fields at the start (grey, dashed) and at the end
    (coloured) over ``[-clip, clip]``, from one seed's rows of ``fields.csv``; saved to ``path``."""
    from matplotlib.figure import Figure

    dims = sorted({int(r["dim"]) for r in fields})
    cols = min(len(dims), 6)
    rows = math.ceil(len(dims) / cols)
    fig = Figure(figsize=(2.4 * cols, 1.7 * rows + 0.6), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False).ravel()
    s = np.linspace(-clip, clip, 400)
    for ax, dim in zip(axes, dims, strict=False):
        for r in (r for r in fields if int(r["dim"]) == dim):
            for mu, sigma, style in ((r["mu_start"], r["sigma_start"], {"color": "0.6", "ls": "--", "lw": 0.7}),
                                     (r["mu"], r["sigma"], {"lw": 1.0})):
                ax.plot(s, np.exp(-0.5 * (s - mu) ** 2 / sigma ** 2), **style)
        ax.axhline(GAP_LEVEL, color="k", lw=0.5, ls=":")
        ax.set_title(f"state dim {dim}", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[len(dims):]:
        ax.set_visible(False)
    first = fields[0]
    step = f" at step {first['step']}" if first["step"] != "" else ""
    fig.suptitle(f"Receptive fields of seed {first['seed']}{step} (dashed: start; dotted: gap level {GAP_LEVEL})",
                 fontsize=10)
    fig.savefig(path, dpi=110)


def format_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The summary as aligned text, one line per seed."""
    header = ["run", "seed", "step", "|dmu| mean", "|dmu| max", "sigma ratio med [min, max]", "mu outside clip",
              "gap start", "gap end", "worst dim"]
    body = [[Path(r["run"]).name, str(r["seed"]), str(r["step"]), f"{r['mu_shift_mean']:.3f}",
             f"{r['mu_shift_max']:.3f}",
             f"{r['sigma_ratio_median']:.2f} [{r['sigma_ratio_min']:.2f}, {r['sigma_ratio_max']:.2f}]",
             f"{r['outside_clip']:.1%}", f"{r['gap_start']:.1%}", f"{r['gap']:.1%}", str(r["gap_worst_dim"])]
            for r in rows]
    return aligned(header, body)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``mdcsan fields RUN_DIR... [--out DIR] [--json]``."""
    p = subparsers.add_parser(
        "fields", help="the population encoder's receptive fields of a run's policies against their start",
        description="Compare each seed's learnt receptive fields (Eq. 1: the centres mu and widths sigma of "
                    "the population encoder, from the policy saved at the run's last evaluation) with the "
                    "fields every seed starts from: how far the centres moved, how the widths changed, how "
                    f"many centres left the clipped state range, and the gap: the share of that range where "
                    f"no field of a dimension answers above {GAP_LEVEL}.")
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", type=Path,
                   help="run folders written by `mdcsan train` (with their policies/)")
    p.add_argument("--out", metavar="DIR", type=Path,
                   help="write fields_summary.csv, fields.csv and one figure per seed (fields_RUN_seedK.png) into DIR")
    p.add_argument("--json", action="store_true", help="print the summary rows as JSON instead of a text table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """The ``fields`` subcommand: print the summary, and write CSVs and figures with ``--out``."""
    summary, fields = fields_tables(args.run_dirs)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_rows(summary, SUMMARY_COLUMNS, args.out / "fields_summary.csv")
        write_rows(fields, FIELD_COLUMNS, args.out / "fields.csv")
        for row in summary:
            rows = [f for f in fields if f["run"] == row["run"] and f["seed"] == row["seed"]]
            plot_seed(rows, row["clip"], args.out / f"fields_{Path(row['run']).name}_seed{row['seed']}.png")
    print(json.dumps(summary, indent=2) if args.json else format_table(summary))
    return 0
