"""Stable-Baselines3's TD3, SAC or DDPG training throughput on a task, measured like `mdcsan bench`:
steady-state environment steps with one gradient step each, after a warm-up, one seed, with the
hyperparameters of the learning benchmark (`learning.py`'s `SB3_HYPER`). Prints one JSON object.

    python benchmarks/sb3_throughput.py --env Hopper-v5 --steps 3000 --warmup 300      # [--algo sac]
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from learning import SB3_HYPER, sb3_model
from stable_baselines3.common.callbacks import BaseCallback

from mdcsan.envs import make_env


def main() -> None:
    """Train Stable-Baselines3's algorithm on one seed and print its timed steps' throughput as JSON."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--algo", choices=[k for k in SB3_HYPER if k != "common"], default="td3")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--warmup", type=int, default=300)
    p.add_argument("--threads", type=int, default=None)
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    env = make_env(args.env)
    marks: dict[str, float] = {}
    settle = args.warmup + max(args.warmup // 3, 20)

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == settle:
                marks["start"] = time.perf_counter()
            return True

    model = sb3_model(args.algo, env, seed=0, start_steps=args.warmup, buffer_size=settle + args.steps + 10)
    model.learn(settle + args.steps, callback=Clock())
    end = time.perf_counter()
    sps = args.steps / (end - marks["start"])
    # timed_window: the system-wide monotonic clock, as `mdcsan bench` reports it, so that
    # targets_table.py can find the bench lines measured between two of these
    print(json.dumps({"impl": f"stable-baselines3 {args.algo.upper()}", "algo": args.algo, "env": args.env,
                      "actor": "dan (MlpPolicy 256x256)", "seeds": 1, "steps": args.steps,
                      "steps_per_s_per_seed": round(sps, 2), "seed_steps_per_s": round(sps, 2),
                      "threads": torch.get_num_threads(), "timed_window": [marks["start"], end]}))


if __name__ == "__main__":
    main()
