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


def test_a_policy_with_random_input_spikes_repeats_its_evaluation():
    """`mdcsan eval` of a Poisson-coded run gives the same numbers every time: each loaded policy
    draws its input spikes from its own generator, seeded with its seed, not from torch's global
    one; its draws still differ from step to step."""
    import torch

    from mdcsan.actors import make_actor
    from mdcsan.evaluate import policies_act, summarize
    from mdcsan.runs import Policy

    def policy(seed):
        torch.manual_seed(0)  # the same weights for both seeds; only the generators differ
        actor = make_actor("lif-san", 11, 3, 1.0, (seed,), coding="pop-poi", hidden_sizes=[16])
        return Policy(actor, np.zeros(11), np.ones(11), -np.ones(3), np.ones(3), "Hopper-v5", seed, 3.0, 1e-8)

    obs = np.random.default_rng(1).normal(size=(64, 11))
    first, again = policy(0), policy(0)
    torch.manual_seed(123)
    a = [first.act(obs) for _ in range(2)]
    torch.manual_seed(456)  # the global generator plays no part
    assert all(np.array_equal(x, again.act(obs)) for x in a)
    assert not np.array_equal(a[0], a[1]) and not np.array_equal(a[0], policy(1).act(obs))

    def evaluate():
        evaluator = Evaluator("Hopper-v5", 1, 2)
        try:
            return summarize(evaluator.run(policies_act([policy(0)])))["return_mean"]
        finally:
            evaluator.close()

    assert np.array_equal(evaluate(), evaluate())


def test_a_published_run_gives_its_last_evaluation_again(capsys):
    """A committed run folder (results/learning/pendulum-2k-policy: a short real mdc-san run,
    published with its policy) needs no training to be evaluated: `mdcsan eval RUN --episodes 10`
    gives each seed's last row of its evaluations.csv, to the bit on the kind of CPU and the
    PyTorch that trained it (its config.json's versions), elsewhere within float32 rounding (the
    kernels round differently: tests/test_golden.py)."""
    import json
    from pathlib import Path

    import torch

    from mdcsan.cli import main
    from mdcsan.evaluate import evaluate_run
    from mdcsan.runs import last_evaluations, versions

    run = Path(__file__).resolve().parent.parent / "results" / "learning" / "pendulum-2k-policy"
    assert sorted(p.name for p in run.iterdir()) == ["config.json", "evaluations.csv", "firing_rates.csv",
                                                     "policies", "progress.csv"]
    assert (run / "policies" / "seed_0.pt").stat().st_size < 400_000
    assert main(["eval", str(run), "--episodes", "10"]) == 0
    out = capsys.readouterr().out
    recorded = last_evaluations(run)
    assert recorded[0]["step"] == "2000" and f"{float(recorded[0]['return_mean']):.1f}" in out
    again = evaluate_run(run, episodes=10)
    keys = ("return_mean", "return_std", "length_mean")
    ours, theirs = [again[0][k] for k in keys], [float(recorded[0][k]) for k in keys]
    made = json.loads((run / "config.json").read_text())["versions"]
    here = versions()
    if all(made[k] == here[k] for k in ("cpu", "cpu_capability", "torch")) and torch.get_num_threads() == 1:
        assert ours == theirs
        assert out.endswith("as evaluations.csv at step 2000, to the bit\n")
    else:
        np.testing.assert_allclose(ours, theirs, rtol=1e-4)
