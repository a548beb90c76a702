"""Where a trained spiking actor's surrogate gradient can still flow.

For each seed's saved policy of a run folder, on the states its own noise-free rollouts visit:
per layer, the fraction of neuron-steps whose membrane potential lies inside the pseudo-gradient
window (|V - V_th| < window, Eq. 9: elsewhere dO/dV = 0), the fraction of neurons whose spike
count is the same on every state (they make the actor's output independent of its input), the mean
firing rate; and the fraction of saturated actions (|a| > 0.99, where tanh passes no gradient
either). A layer with no neuron-step in the window passes no gradient to the layers below it: the
actor can then only move its decoder.

    python benchmarks/surrogate_window.py RUN_DIR [--steps 1500]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

from mdcsan.runs import Policy, load_policy, policy_seeds


def visited_states(policy: Policy, steps: int, seed: int = 0) -> np.ndarray:
    """``[steps, obs_dim]`` raw observations of noise-free rollouts of ``policy`` from a reset with
    ``seed`` (a Poisson-coded actor draws its spikes from the policy's own seeded generator, so the
    rollouts repeat)."""
    env = gym.make(policy.env_id)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        out.append(obs)
        obs, _, terminated, truncated, _ = env.step(policy.act(obs[None])[0])
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return np.array(out)


def window_figures(policy: Policy, states: np.ndarray) -> tuple[list[dict[str, float]], float]:
    """Per layer ``{"in_window", "constant", "rate"}`` on ``states``, and the saturated fraction."""
    actor = policy.actor
    obs = torch.from_numpy(policy.normalize(states)).float().unsqueeze(0)  # [1, B, obs_dim]
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        trace = actor.trace(obs, generator)  # trace[l][t]: layer l's neuron state after step t
        figures = []
        for neuron, states in zip(actor.neurons, trace, strict=True):
            window = neuron.surrogate.width  # rect's
            inside = sum(((s.v - neuron.threshold).abs() < window).float().mean().item() for s in states)
            counts = torch.stack([s.spikes for s in states]).sum(0)[0]  # [B, n]
            figures.append({"in_window": inside / actor.timesteps,
                            "constant": (counts == counts[:1]).all(0).float().mean().item(),
                            "rate": counts.mean().item() / actor.timesteps})
        actions = torch.tanh(actor.pre_action(obs, generator)[0])
    return figures, (actions.abs() > 0.99).float().mean().item()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", help="a run folder of a spiking actor (with policies/)")
    p.add_argument("--steps", type=int, default=1500, help="states visited per seed (default 1500)")
    args = p.parse_args()
    for seed in policy_seeds(args.run_dir):
        policy = load_policy(args.run_dir, seed)
        figures, saturated = window_figures(policy, visited_states(policy, args.steps))
        names = [f"hidden{i + 1}" for i in range(len(figures) - 1)] + ["output"]
        cells = [f"{n}: in window {f['in_window']:.2f}, constant {f['constant']:.2f}, rate {f['rate']:.2f}"
                 for n, f in zip(names, figures, strict=True)]
        print(f"seed {seed} | " + " | ".join(cells) + f" | saturated actions {saturated:.2f}")


if __name__ == "__main__":
    main()
