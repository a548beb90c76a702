"""The evaluation protocol: noise-free episodes, vectorised over seeds and episodes.

Episode k of every evaluation is reset with seed ``seed_base + k``: evaluation seeds do not depend
on training, and every seed and evaluation point is judged on the same starting states.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .envs import make_env
from .errors import UserError
from .runs import Policy, load_policy, policy_seeds

#: ``act(obs [E, n, obs_dim], active [E, n]) -> actions [E, n, act_dim]`` in the task's bounds.
ActFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: ``act(obs [E, n, obs_dim], active [E, n]) -> (actions [E, n, act_dim], firing rates {layer: [E, n]})``.
RatedActFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, dict[str, np.ndarray]]]


class Evaluator:
    """E x n evaluation tasks, made once and reused at every evaluation."""

    def __init__(self, env_id: str, n_groups: int, episodes: int, seed_base: int = 0,
                 max_steps: int | None = None) -> None:
        if episodes < 1:
            raise UserError(f"the number of evaluation episodes must be at least 1, got {episodes}")
        self.envs = [[make_env(env_id) for _ in range(episodes)] for _ in range(n_groups)]
        self.n_groups, self.episodes, self.seed_base = n_groups, episodes, seed_base
        limit = self.envs[0][0].spec.max_episode_steps if self.envs[0][0].spec else None
        self.max_steps = max_steps or limit or 1000

    def run(self, act: ActFn) -> dict[str, np.ndarray]:
        """Run one episode in every task; returns ``returns`` and ``lengths`` ``[E, n]``."""
        e, n = self.n_groups, self.episodes
        obs = np.stack([np.stack([env.reset(seed=self.seed_base + k)[0] for k, env in enumerate(row)])
                        for row in self.envs])
        returns = np.zeros((e, n))
        lengths = np.zeros((e, n), dtype=np.int64)
        active = np.ones((e, n), dtype=bool)
        for _ in range(self.max_steps):
            actions = act(obs, active)
            for i, j in zip(*np.nonzero(active), strict=True):
                o, r, term, trunc, _ = self.envs[i][j].step(actions[i, j])
                obs[i, j] = o
                returns[i, j] += r
                lengths[i, j] += 1
                if term or trunc:
                    active[i, j] = False
            if not active.any():
                break
        return {"returns": returns, "lengths": lengths}

    def close(self) -> None:
        for row in self.envs:
            for env in row:
                env.close()


def summarize(result: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-group ``return_mean``, ``return_std`` (population std over episodes), ``length_mean``."""
    r = result["returns"]
    return {"return_mean": r.mean(1), "return_std": r.std(1), "length_mean": result["lengths"].mean(1)}


def evaluate_with_rates(evaluator: Evaluator, act: RatedActFn) -> dict[str, Any]:
    """One evaluation (:meth:`Evaluator.run`) of an actor that reports its layers' firing rates as
    it acts: :func:`summarize`'s per-group figures ``[E]`` and ``rates {layer: [E]}``, each layer's
    rate averaged over the steps of the episodes still running."""
    rate_sum: dict[str, np.ndarray] = {}
    counts = np.zeros(evaluator.n_groups)

    def actions(obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        a, rates = act(obs, active)
        w = active.astype(np.float64)
        for layer, r in rates.items():
            rate_sum[layer] = rate_sum.get(layer, 0.0) + (r * w).sum(1)
        counts[:] += w.sum(1)
        return a

    result = summarize(evaluator.run(actions))
    return {**result, "rates": {layer: s / np.maximum(counts, 1) for layer, s in rate_sum.items()}}


def policies_act(policies: list[Policy]) -> ActFn:
    """Batch every seed's policy into one ``ActFn``."""
    def act(obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        return np.stack([p.act(obs[i]) for i, p in enumerate(policies)])
    return act


def evaluate_run(run_dir: Path, episodes: int = 10, seeds: list[int] | None = None,
                 seed_base: int = 0) -> dict[int, dict[str, float]]:
    """Evaluate the saved policies of a run folder; per seed, return mean/std and mean length."""
    available = policy_seeds(run_dir)
    if not available:
        raise UserError(f"{run_dir} holds no policies: is it a run folder that reached an evaluation?")
    seeds = available if seeds is None else seeds
    policies = [load_policy(run_dir, s) for s in seeds]
    evaluator = Evaluator(policies[0].env_id, len(policies), episodes, seed_base)
    try:
        stats = summarize(evaluator.run(policies_act(policies)))
    finally:
        evaluator.close()
    return {s: {k: float(v[i]) for k, v in stats.items()} for i, s in enumerate(seeds)}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a run folder's saved policies",
                       description="Evaluate each seed's saved policy without exploration noise and print, per "
                       "seed, the mean and standard deviation of the return. Episode k is reset with seed "
                       "SEED_BASE + k.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    p.add_argument("--episodes", type=int, default=10, help="episodes per seed (default 10)")
    p.add_argument("--seed", type=int, nargs="+", default=None, dest="seeds", help="only these seeds")
    p.add_argument("--seed-base", type=int, default=0, help="reset seed of the first episode (default 0)")
    p.add_argument("--video", type=Path, metavar="OUT.mp4",
                   help="instead, render one episode (reset with SEED_BASE) of the first seed given, or the lowest, "
                   "offscreen to an MP4 file")
    p.add_argument("--max-steps", type=int, default=1000, help="longest video episode, in steps (default 1000)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.video is not None:
        from .video import render_episode

        policy = load_policy(args.run_dir, args.seeds[0] if args.seeds else None)
        path = render_episode(policy.env_id, policy.act, args.video, seed=args.seed_base, max_steps=args.max_steps)
        print(f"seed {policy.seed}: wrote {path}")
        return 0
    results = evaluate_run(args.run_dir, args.episodes, args.seeds, args.seed_base)
    print(f"{'seed':>6} {'return_mean':>12} {'return_std':>11} {'length_mean':>12}")
    for s, r in results.items():
        print(f"{s:>6} {r['return_mean']:>12.1f} {r['return_std']:>11.1f} {r['length_mean']:>12.1f}")
    means = np.array([r["return_mean"] for r in results.values()])
    print(f"{'all':>6} {means.mean():>12.1f} {means.std():>11.1f}   ({len(means)} seeds x {args.episodes} episodes)")
    return 0
