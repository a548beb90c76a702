"""Making and checking real Gymnasium tasks, and saving their state."""

import gymnasium as gym
import numpy as np
import pytest

from mdcsan.cli import main
from mdcsan.envs import get_env_state, make_env, make_envs, set_env_state
from mdcsan.errors import UserError
from mdcsan.video import select_gl_backend


def test_retired_version_names_maintained_one():
    with pytest.raises(UserError, match="use the maintained Hopper-v5"):
        make_env("Hopper-v3")


def test_unknown_task():
    with pytest.raises(UserError, match="Hoper"):
        make_env("Hoper-v5")


def test_discrete_actions_refused():
    with pytest.raises(UserError, match="Box"):
        make_env("CartPole-v1")


def inverted_pendulum_pixels(render_mode=None):
    """InvertedPendulum-v5 observing its own rendered frame, 32 x 32 RGB: an image observation."""
    env = gym.make("InvertedPendulum-v5", render_mode="rgb_array", width=32, height=32)
    return gym.wrappers.AddRenderObservation(env, render_only=True)


def refused_task(env_id, tmp_path, capsys):
    """The error `mdcsan train --env ENV_ID` prints, checked to be one line with nothing made."""
    run_dir = tmp_path / "run"
    assert main(["train", "--env", env_id, "--total-steps", "100", "--eval-every", "100", "--start-steps", "50",
                 "--run-dir", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mdcsan train: error: ") and err.count("\n") == 1, err
    assert not run_dir.exists()
    return err


@pytest.mark.parametrize("env_id, space, expected", [
    ("FrozenLake-v1", "observation space Discrete(16)", "needs a 1-D Box observation, a vector of numbers"),
    ("Blackjack-v1", "observation space Tuple(Discrete(32), Discrete(11), Discrete(2))", "not an image, nor a "
     "discrete or composite space"),
    ("CartPole-v1", "action space Discrete(2)", "needs a 1-D Box (continuous) action"),
])
def test_an_unsupported_space_is_refused_in_one_line(env_id, space, expected, tmp_path, capsys):
    err = refused_task(env_id, tmp_path, capsys)
    assert f"{env_id} has {space}" in err and expected in err


def test_an_image_observation_is_refused_in_one_line(tmp_path, capsys):
    try:
        select_gl_backend()  # rendering the frame that sets the space's shape needs an OpenGL backend
    except UserError as err:
        pytest.skip(str(err))
    gym.register("mdcsan-test/InvertedPendulumPixels-v0", entry_point=inverted_pendulum_pixels)
    err = refused_task("mdcsan-test/InvertedPendulumPixels-v0", tmp_path, capsys)
    assert "has observation space Box(0, 255, (32, 32, 3), uint8)" in err and "not an image" in err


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
