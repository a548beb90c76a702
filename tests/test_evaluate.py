"""The vectorised evaluation (all seeds and episodes stepped together) against the plain protocol."""

import numpy as np

from mdcsan.envs import make_env
from mdcsan.evaluate import Evaluator


def test_vectorised_evaluation_equals_one_episode_at_a_time():
    """Every (seed, episode) task of the batched evaluation gets exactly the return and length of
    the same policy run alone in a fresh task reset with seed SEED_BASE + k, also when episodes end
    at different steps (ended tasks are not stepped again)."""
    rng = np.random.default_rng(0)
    weights = rng.normal(0.0, 0.5, size=(2, 3, 11))  # one linear policy per seed group, Hopper sizes

    def policy(i, obs):
        return np.tanh(weights[i] @ obs)

    evaluator = Evaluator("Hopper-v5", 2, 3, seed_base=5)
    try:
        batched = evaluator.run(lambda obs, active: np.stack(
            [np.stack([policy(i, o) for o in obs[i]]) for i in range(2)]))
    finally:
        evaluator.close()

    env = make_env("Hopper-v5")
    for i in range(2):
        for k in range(3):
            obs, _ = env.reset(seed=5 + k)
            ret, length, done = 0.0, 0, False
            while not done:
                obs, r, term, trunc, _ = env.step(policy(i, obs))
                ret, length, done = ret + r, length + 1, term or trunc
            assert batched["returns"][i, k] == ret and batched["lengths"][i, k] == length
    assert len(np.unique(batched["lengths"])) > 1
