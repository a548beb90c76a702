"""The MDC-SAN actor as a plain PyTorch module in your own training code.

    python examples/actor_in_your_own_loop.py      # about 5 s on a 2-core machine

A one-seed actor maps observations [B, obs_dim] to actions [B, act_dim] in [-act_limit,
act_limit], and trains like any module: here a few deterministic policy-gradient steps against a
small critic fitted to random Pendulum transitions (illustration, not a full algorithm). The
actor expects normalised observations; mdcsan's own training standardises them by running
statistics, this example by the batch's.
"""

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import mdcsan

torch.manual_seed(0)
env = gym.make("Pendulum-v1")
obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
actor = mdcsan.make_actor("mdc-san", obs_dim, act_dim, act_limit=1.0)  # seeds=(0,): one member
critic = nn.Sequential(nn.Linear(obs_dim + act_dim, 64), nn.ReLU(), nn.Linear(64, 1))

# random transitions: observation, action in [-1, 1], reward
obs, _ = env.reset(seed=0)
env.action_space.seed(0)
rows = []
for _ in range(256):
    a = env.action_space.sample() / env.action_space.high
    nxt, r, terminated, truncated, _ = env.step(a * env.action_space.high)
    rows.append((obs, a, r))
    obs = env.reset()[0] if terminated or truncated else nxt
o = torch.as_tensor(np.array([x[0] for x in rows]), dtype=torch.float32)
a = torch.as_tensor(np.array([x[1] for x in rows]), dtype=torch.float32)
r = torch.as_tensor(np.array([x[2] for x in rows]), dtype=torch.float32).unsqueeze(1)
o = (o - o.mean(0)) / (o.std(0) + 1e-8)

critic_opt = torch.optim.Adam(critic.parameters(), lr=1e-3)
for _ in range(200):  # Q(s, a) ~ r
    loss = ((critic(torch.cat([o, a], 1)) - r) ** 2).mean()
    critic_opt.zero_grad()
    loss.backward()
    critic_opt.step()

actor_opt = torch.optim.Adam(actor.parameters(), lr=1e-4)
before = critic(torch.cat([o, actor(o)], 1)).mean().item()
for _ in range(20):  # ascend Q(s, pi(s)) through the spiking actor's pseudo-gradient
    loss = -critic(torch.cat([o, actor(o)], 1)).mean()
    actor_opt.zero_grad()
    loss.backward()
    actor_opt.step()
after = critic(torch.cat([o, actor(o)], 1)).mean().item()
actions, rates = actor.forward_with_stats(o[:4])
print(f"actions {tuple(actions.shape)}, output firing rate {rates['output'].mean():.2f}; "
      f"Q(s, pi(s)) {before:.3f} -> {after:.3f}")
