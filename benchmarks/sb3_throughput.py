"""Stable-Baselines3 TD3 training throughput on a task, measured like `mdcsan bench`: steady-state
environment steps with one gradient step each, after a warm-up. Prints one JSON object.

    python benchmarks/sb3_throughput.py --env Hopper-v5 --steps 3000 --warmup 300
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise

from mdcsan.envs import make_env


def main() -> None:
    """Train Stable-Baselines3's TD3 on one seed and print its timed steps' throughput as JSON."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--warmup", type=int, default=300)
    p.add_argument("--threads", type=int, default=None)
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    env = make_env(args.env)
    act_dim = env.action_space.shape[0]
    marks: dict[str, float] = {}
    settle = args.warmup + max(args.warmup // 3, 20)

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == settle:
                marks["start"] = time.perf_counter()
            return True

    model = TD3("MlpPolicy", env, learning_rate=1e-3, buffer_size=settle + args.steps + 10, learning_starts=args.warmup,
                batch_size=100, tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, policy_delay=2,
                target_policy_noise=0.2, target_noise_clip=0.5,
                action_noise=NormalActionNoise(np.zeros(act_dim), 0.1 * np.ones(act_dim)),
                policy_kwargs={"net_arch": [256, 256]}, seed=0, device="cpu")
    model.learn(settle + args.steps, callback=Clock())
    end = time.perf_counter()
    sps = args.steps / (end - marks["start"])
    # timed_window: the system-wide monotonic clock, as `mdcsan bench` reports it, so that
    # targets_table.py can find the bench lines measured between two of these
    print(json.dumps({"impl": "stable-baselines3 TD3", "env": args.env, "actor": "dan (MlpPolicy 256x256)",
                      "seeds": 1, "steps": args.steps, "steps_per_s_per_seed": round(sps, 2),
                      "seed_steps_per_s": round(sps, 2), "threads": torch.get_num_threads(),
                      "timed_window": [marks["start"], end]}))


if __name__ == "__main__":
    main()
