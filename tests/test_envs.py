"""Making and checking real Gymnasium tasks, and saving their state."""

import gymnasium as gym
import numpy as np
import pytest

from mdcsan.envs import get_env_state, make_env, make_envs, set_env_state
from mdcsan.errors import UserError


def test_retired_version_names_maintained_one():
    with pytest.raises(UserError, match="use the maintained Hopper-v5"):
        make_env("Hopper-v3")


def test_unknown_task():
    with pytest.raises(UserError, match="Hoper"):
        make_env("Hoper-v5")


def test_discrete_actions_refused():
    with pytest.raises(UserError, match="Box"):
        make_env("CartPole-v1")


class UnboundedActions(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (2,))
    action_space = gym.spaces.Box(-np.inf, np.inf, (1,))

    def __init__(self, render_mode=None):
        self.render_mode = render_mode

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(2, dtype=np.float32), 0.0, False, False, {}


def test_unbounded_actions_refused():
    gym.register("mdcsan-test/Unbounded-v0", entry_point=UnboundedActions)
    with pytest.raises(UserError, match="unbounded"):
        make_env("mdcsan-test/Unbounded-v0")


def test_spec_and_action_mapping():
    envs, spec = make_envs("Pendulum-v1", 2)
    assert len(envs) == 2 and spec.obs_dim == 3 and spec.act_dim == 1 and spec.max_episode_steps == 200
    np.testing.assert_allclose(spec.to_env_action(np.array([[-1.0], [0.0], [1.0], [5.0]]))[:, 0], [-2, 0, 2, 2])


def test_ant_without_contact_forces_is_ant_v5_observing_positions_and_velocities_only():
    """The paper's Ant observed 27 values; Ant-v5 by default appends 78 contact forces. The variant
    moves and rewards exactly as Ant-v5 does, and observes Ant-v5's first 27 values."""
    ant, variant = make_env("Ant-v5"), make_env("AntNoContactForces-v5")
    assert variant.observation_space.shape == (27,) and ant.observation_space.shape == (105,)
    assert variant.spec.max_episode_steps == ant.spec.max_episode_steps == 1000
    o_ant, o_var = ant.reset(seed=5)[0], variant.reset(seed=5)[0]
    np.testing.assert_array_equal(o_var, o_ant[:27])
    rng = np.random.default_rng(1)
    contact_cost = 0.0
    for _ in range(200):
        act = rng.uniform(-1, 1, 8).astype(np.float32)
        (o_ant, r_ant, term_ant, _, info), (o_var, r_var, term_var, _, _) = ant.step(act), variant.step(act)
        np.testing.assert_array_equal(o_var, o_ant[:27])
        assert r_var == r_ant and term_var == term_ant
        contact_cost -= info["reward_contact"]
        if term_ant:
            break
    assert contact_cost > 0  # the reward the variant shares includes Ant-v5's contact cost


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Pendulum-v1"])
def test_state_round_trip_continues_identically(env_id):
    a, b = make_env(env_id), make_env(env_id)
    a.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(15):
        a.step(a.action_space.sample())
    state = get_env_state(a)
    b.reset(seed=99)
    set_env_state(b, state)
    for _ in range(40):
        act = rng.uniform(-1, 1, a.action_space.shape).astype(np.float32)
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1:4] == rb[1:4]
        if ra[2] or ra[3]:
            np.testing.assert_array_equal(a.reset()[0], b.reset()[0])  # same generator state too
