"""Ant-v5 without the contact forces in its observation: ``--env ant_no_contact:AntNoContactForces-v5``.

Gymnasium's Ant-v5 observes the clipped contact forces of every body by default (105 values);
Ant-v4 leaves them out by default (27 values: positions without x and y, and velocities), and so
did the runs the paper is compared with. Importing this module registers the task with
``include_cfrc_ext_in_observation=False``; the reward is Ant-v5's, contact cost included. The
learning benchmark's jobs find the module on their ``PYTHONPATH``.
"""

from __future__ import annotations

import gymnasium as gym

ID = "AntNoContactForces-v5"

gym.register(id=ID, entry_point="gymnasium.envs.mujoco.ant_v5:AntEnv", max_episode_steps=1000,
             kwargs={"include_cfrc_ext_in_observation": False})
