"""mdcsan prelearn: learnable dynamic neurons trained for real, their parameters clustered into
theta.json and Fig. 5, a rerun that reuses the run, and theta.json driving `mdcsan train`."""

import json

import numpy as np
import pytest
import torch

from mdcsan.actors import make_actor
from mdcsan.cli import main
from mdcsan.errors import UserError
from mdcsan.prelearn import cluster_run, learned_thetas

# its tests share module-scoped runs: one xdist worker runs them all, so each run is made once
pytestmark = pytest.mark.xdist_group("test_prelearn")

SHORT = ["--env", "Pendulum-v1", "--total-steps", "200", "--eval-every", "100", "--eval-episodes", "1",
         "--start-steps", "50", "--batch-size", "32", "--buffer-size", "1000", "--no-progress"]
SPIKING_NEURONS = 256 + 256 + 1 * 10  # Pendulum: hidden 256, 256, output 10 per action dimension
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def prelearned(tmp_path_factory):
    out = tmp_path_factory.mktemp("prelearn")
    assert main(["prelearn", *SHORT, "--seeds", "0", "1", "--out", str(out)]) == 0
    return out


def test_clustered_points_are_exactly_the_learned_parameters(prelearned):
    run_dir = prelearned / "run"
    config = json.loads((run_dir / "config.json").read_text())
    assert (config["actor"], config["neuron"], config["coding"], config["seeds"]) == ("mdc-san", "dn-learnable", "pop",
                                                                                      [0, 1])
    points = learned_thetas(run_dir)
    assert points.shape == (2 * SPIKING_NEURONS, 4)
    stored = []
    for seed in (0, 1):
        state = torch.load(run_dir / "policies" / f"seed_{seed}.pt", weights_only=True)["state_dict"]
        stored += [state[f"neurons.{i}.theta_param"][0].T.numpy() for i in range(3)]
    np.testing.assert_array_equal(points, np.concatenate(stored))
    initial = make_actor("mdc-san", 3, 1, 1.0, (0,), neuron="dn-learnable")
    before = np.concatenate([n.theta_param.detach()[0].T.numpy() for n in initial.neurons])
    assert np.abs(points[:SPIKING_NEURONS] - before).max() > 0, "the parameters were trained, not the initial ones"

    theta = json.loads((prelearned / "theta.json").read_text())
    assert (theta["k"], theta["n"], theta["sizes"]) == (1, 2 * SPIKING_NEURONS, [2 * SPIKING_NEURONS])
    np.testing.assert_allclose(theta["theta"], points.mean(axis=0), rtol=1e-9)
    figure = (prelearned / "fig5_theta_clusters.png").read_bytes()
    assert figure.startswith(PNG_MAGIC) and len(figure) > 20_000


def test_prelearn_again_reuses_the_run_and_refuses_other_settings(prelearned, tmp_path, capsys):
    log = (prelearned / "run" / "log.txt").read_text()
    theta = (prelearned / "theta.json").read_bytes()
    assert main(["prelearn", *SHORT, "--seeds", "0", "1", "--out", str(prelearned)]) == 0
    out = capsys.readouterr().out
    assert "finished at step 200" in out
    assert f"over {2 * SPIKING_NEURONS} learned parameter vectors ({SPIKING_NEURONS} spiking neurons x 2 seeds)" in out
    assert "theta_v = " in out and f"mdcsan train --dn-theta {prelearned / 'theta.json'}" in out
    assert (prelearned / "run" / "log.txt").read_text() == log, "no training the second time"
    assert (prelearned / "theta.json").read_bytes() == theta

    assert main(["prelearn", *SHORT, "--seeds", "0", "1", "--coding", "poi", "--out", str(prelearned)]) == 2
    assert "cannot resume" in capsys.readouterr().err

    two = cluster_run(prelearned / "run", tmp_path, k=2)
    assert sum(two["sizes"]) == 2 * SPIKING_NEURONS and two["sizes"][0] >= two["sizes"][1]
    assert json.loads((tmp_path / "theta.json").read_text())["k"] == 2


def test_theta_json_drives_mdcsan_train(prelearned, tmp_path):
    theta_path = prelearned / "theta.json"
    run_dir = tmp_path / "with-theta"
    assert main(["train", "--env", "Pendulum-v1", "--dn-theta", str(theta_path), "--total-steps", "100",
                 "--eval-every", "100", "--eval-episodes", "1", "--start-steps", "50", "--batch-size", "32",
                 "--buffer-size", "1000", "--no-progress", "--run-dir", str(run_dir)]) == 0
    config = json.loads((run_dir / "config.json").read_text())
    assert config["dn_theta"] == str(theta_path)
    assert config["actor_options"]["theta"] == json.loads(theta_path.read_text())["theta"]
    with pytest.raises(UserError, match="learnable dynamic neurons"):
        learned_thetas(run_dir)


def test_prelearn_takes_the_speed_settings_of_train(tmp_path):
    """--precision reaches the pre-learning run as it reaches `mdcsan train`'s, recorded in its
    config.json: a long pre-learning can pick the faster precision."""
    out = tmp_path / "fast"
    assert main(["prelearn", *SHORT, "--seeds", "0", "1", "--precision", "bf16-mixed", "--out", str(out)]) == 0
    config = json.loads((out / "run" / "config.json").read_text())
    assert (config["precision"], config["neuron"]) == ("bf16-mixed", "dn-learnable")
    assert learned_thetas(out / "run").shape == (2 * SPIKING_NEURONS, 4)


def test_prelearn_refuses_a_run_that_would_not_learn_before_reading_or_importing_anything(tmp_path, fresh_command):
    """5000 steps under the default 10k random start steps would train nothing to cluster: refused
    in one line naming the flag, before the output folder is touched and scikit-learn imported."""
    out = tmp_path / "prelearn"
    status, err, imported = fresh_command(["prelearn", "--env", "Pendulum-v1", "--total-steps", "5000", "--out",
                                           str(out)], ["sklearn"])
    assert status == 2 and err.count("\n") == 1, err
    assert "--start-steps 10000 is not below --total-steps 5000" in err and "give --start-steps below 5000" in err
    assert imported == [] and not out.exists()
