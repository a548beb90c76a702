"""Train a tiny MDC-SAN run from Python, load its policy and roll out one Hopper episode.

    python examples/train_and_roll_out.py [RUNS_DIR]      # about 15 s on a 2-core machine

A real run, kept short (1500 steps, the first 1000 random): its return is that of a policy that
has barely started learning. For the paper's budget, leave out the keywords that shorten it.
"""

import sys
from pathlib import Path

import gymnasium as gym

import mdcsan

runs = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs")
run = mdcsan.train_run(env="Hopper-v5", actor="mdc-san", seeds=[0], total_steps=1500, start_steps=1000,
                       eval_every=1500, eval_episodes=2, run_dir=runs / "example-hopper", force=True)

# the policy normalises observations as its run did and returns actions within the task's bounds
policy = mdcsan.load_policy(run, seed=0)
env = gym.make("Hopper-v5")
obs, _ = env.reset(seed=0)
episode_return, done, steps = 0.0, False, 0
while not done:
    action = policy.act(obs)
    assert env.action_space.contains(action)
    obs, reward, terminated, truncated, _ = env.step(action)
    episode_return += float(reward)
    done, steps = terminated or truncated, steps + 1
print(f"run folder {run}: one episode of {steps} steps, return {episode_return:.1f}")
