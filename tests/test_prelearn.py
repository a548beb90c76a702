"""mdcsan prelearn: learnable dynamic neurons trained for real, their parameters clustered into
theta.json and Fig. 5 beside their exactly rebuilt start, run folders pooled as one run, theta's
trajectory from the run's thetas.csv and from policy snapshots, a rerun that reuses the run, and
theta.json driving `mdcsan train`."""

import csv
import json
import shutil

import numpy as np
import pytest
import torch

from mdcsan.analysis.prelearned import pool_runs, pooled_thetas, trajectory_rows
from mdcsan.cli import main
from mdcsan.config import read_config
from mdcsan.errors import UserError
from mdcsan.neurons import LEARNABLE_THETA_INIT, THETA_STAR
from mdcsan.prelearn import cluster_runs, learned_thetas
from mdcsan.train import Trainer

# its tests share module-scoped runs: one xdist worker runs them all, so each run is made once
pytestmark = pytest.mark.xdist_group("test_prelearn")

SHORT = ["--env", "Pendulum-v1", "--eval-every", "100", "--eval-episodes", "1", "--start-steps", "50",
         "--batch-size", "32", "--buffer-size", "1000", "--no-progress"]
SPIKING_NEURONS = 256 + 256 + 1 * 10  # Pendulum: hidden 256, 256, output 10 per action dimension
LAYERS = {"hidden1": 256, "hidden2": 256, "output": 10}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
OUTPUTS = ("theta.json", "fig5_theta_clusters.png", "fig5_theta_k.png", "theta_quartiles.csv", "theta_clusters.csv",
           "theta_trajectory.csv", "fig5_theta_trajectory.png", "fig5_summary.md")


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def prelearned(tmp_path_factory):
    """A two-seed pre-learning trained to step 100, its policies copied then (a snapshot, as a
    script watching a long run keeps them), and resumed to step 200."""
    out = tmp_path_factory.mktemp("prelearn")
    assert main(["prelearn", *SHORT, "--total-steps", "100", "--seeds", "0", "1", "--out", str(out)]) == 0
    shutil.copytree(out / "run" / "policies", out / "snapshots" / "100")
    assert main(["prelearn", *SHORT, "--total-steps", "200", "--seeds", "0", "1", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def blocks(tmp_path_factory):
    """The same pre-learning settings trained by `mdcsan train` as two one-seed blocks side by side
    (--workers 2): the run folder holds both seeds, each block folder one."""
    run = tmp_path_factory.mktemp("blocks") / "run"
    assert main(["train", *SHORT, "--total-steps", "200", "--seeds", "0", "1", "--actor", "mdc-san", "--neuron",
                 "dn-learnable", "--coding", "pop", "--actor-lr", "1e-4", "--workers", "2", "--run-dir", str(run)]) == 0
    return run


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

    theta = json.loads((prelearned / "theta.json").read_text())
    assert (theta["k"], theta["n"], theta["sizes"], theta["step"]) == (1, 2 * SPIKING_NEURONS, [2 * SPIKING_NEURONS],
                                                                       200)
    np.testing.assert_allclose(theta["theta"], points.mean(axis=0), rtol=1e-9)
    assert theta["paper_theta"] == list(THETA_STAR) and theta["runs"] == [{"run": str(run_dir), "seeds": [0, 1]}]
    for name in OUTPUTS:
        assert (prelearned / name).is_file(), name
    for name in ("fig5_theta_clusters.png", "fig5_theta_k.png", "fig5_theta_trajectory.png"):
        figure = (prelearned / name).read_bytes()
        assert figure.startswith(PNG_MAGIC) and len(figure) > 20_000, name


def test_the_start_is_the_training_start_to_the_bit(prelearned, tmp_path):
    """The start rebuilt from each policy's actor configuration and seed is, bit for bit, what a
    trainer of the run's settings holds before its first update; training moved every seed."""
    pooled = pool_runs([prelearned / "run"])
    end, start = pooled_thetas(pooled)
    with Trainer(read_config(prelearned / "run"), tmp_path / "fresh") as trainer:
        initial = trainer.actor.learnable_thetas()
    assert list(initial) == list(LAYERS)
    expected = np.concatenate([initial[layer].detach()[k].T.double().numpy() for k in (0, 1) for layer in LAYERS])
    np.testing.assert_array_equal(start.values, expected)
    for i, (low, high) in enumerate(LEARNABLE_THETA_INIT.values()):
        assert low <= start.values[:, i].min() and start.values[:, i].max() <= high
    for seed in (0, 1):
        assert np.abs(end.values[end.seeds == seed] - start.values[start.seeds == seed]).max() > 0

    theta = json.loads((prelearned / "theta.json").read_text())
    np.testing.assert_allclose(theta["start_mean"], start.values.mean(axis=0), rtol=1e-12)
    table = {(r["seed"], r["layer"], r["parameter"]): r for r in rows(prelearned / "theta_quartiles.csv")}
    assert len(table) == 3 * 4 * 4  # seeds 0, 1, all x layers hidden1, hidden2, output, all x parameters
    for seed in ("0", "1", "all"):
        for layer in [*LAYERS, "all"]:
            mask = np.ones(len(end.values), bool)
            mask &= end.seeds == int(seed) if seed != "all" else mask
            mask &= end.layers == layer if layer != "all" else mask
            for i, name in enumerate(LEARNABLE_THETA_INIT):
                r = table[(seed, layer, name)]
                x, x0 = end.values[mask, i], start.values[mask, i]
                assert int(r["n"]) == len(x) == (LAYERS.get(layer, SPIKING_NEURONS) * (2 if seed == "all" else 1))
                columns = ("start_q1", "start_median", "start_q3", "q1", "median", "q3", "abs_change_median")
                np.testing.assert_allclose([float(r[c]) for c in columns],
                                           [*np.percentile(x0, (25, 50, 75)), *np.percentile(x, (25, 50, 75)),
                                            np.median(np.abs(x - x0))], rtol=1e-12)
    summary = (prelearned / "fig5_summary.md").read_text()
    assert "| theta_v | -0.172 |" in summary and "## Clusters for each k" in summary


def test_the_trajectory_is_what_each_evaluation_saved(prelearned, tmp_path):
    """thetas.csv holds, at each evaluation, each seed's and layer's quartiles of the policy saved
    then: at step 100 those of the snapshot kept then, at step 200 those of the final policy. A
    run without thetas.csv (trained before it existed) gets the same trajectory from snapshots."""
    run_dir = prelearned / "run"
    logged = rows(run_dir / "thetas.csv")
    assert [int(r["step"]) for r in logged] == [100] * 24 + [200] * 24  # resumed once, no row twice
    pooled = pool_runs([run_dir])
    end, start = pooled_thetas(pooled)
    from_log = trajectory_rows(pooled, start, end)
    assert [(r["step"], r["source"]) for r in from_log[::24]] == [(0, "start"), (100, "thetas.csv"),
                                                                   (200, "thetas.csv")]

    bare = tmp_path / "run"
    shutil.copytree(run_dir, bare, ignore=shutil.ignore_patterns("thetas.csv", "replay", "checkpoint.pt"))
    from_snapshots = trajectory_rows(pool_runs([bare]), start, end, [prelearned / "snapshots"])
    assert [r["source"] for r in from_snapshots[::24]] == ["start", str(prelearned / "snapshots"), "policy"]
    numbers = ("n", "mean", "q1", "median", "q3")
    for a, b in zip(from_log, from_snapshots, strict=True):
        assert [a[k] for k in ("step", "seed", "layer", "parameter")] == [b[k] for k in ("step", "seed", "layer",
                                                                                        "parameter")]
        np.testing.assert_allclose([a[k] for k in numbers], [b[k] for k in numbers], rtol=1e-12)
    written = rows(prelearned / "theta_trajectory.csv")
    assert [int(r["step"]) for r in written[::24]] == [0, 100, 200]


def test_seed_blocks_pool_as_one_run(blocks, tmp_path, capsys):
    """Clustering the two one-seed block folders of a run, given in either order, gives exactly the
    points, centres and tables of clustering the run folder holding both seeds."""
    whole = cluster_runs([blocks], tmp_path / "whole", k=2)
    pooled = cluster_runs([blocks / "workers" / "1", blocks / "workers" / "0"], tmp_path / "pooled", k=2)
    assert whole["seeds"] == pooled["seeds"] == [0, 1]
    np.testing.assert_array_equal(whole["thetas"], pooled["thetas"])
    np.testing.assert_array_equal(whole["start"], pooled["start"])
    np.testing.assert_array_equal(whole["centres"], pooled["centres"])
    np.testing.assert_array_equal(whole["theta"], pooled["theta"])
    for name in ("theta_quartiles.csv", "theta_clusters.csv"):
        assert rows(tmp_path / "whole" / name) == rows(tmp_path / "pooled" / name)
    strip = [{k: v for k, v in r.items() if k != "source"} for r in rows(tmp_path / "whole" / "theta_trajectory.csv")]
    assert strip == [{k: v for k, v in r.items() if k != "source"}
                     for r in rows(tmp_path / "pooled" / "theta_trajectory.csv")]
    a, b = (json.loads((tmp_path / d / "theta.json").read_text()) for d in ("whole", "pooled"))
    assert {k: v for k, v in a.items() if k != "runs"} == {k: v for k, v in b.items() if k != "runs"}
    assert [r["seeds"] for r in b["runs"]] == [[0], [1]]

    out = tmp_path / "cli"
    assert main(["prelearn", "--cluster", str(blocks / "workers" / "0"), str(blocks / "workers" / "1"),
                 "--out", str(out)]) == 0
    assert f"over {2 * SPIKING_NEURONS} learned parameter vectors ({SPIKING_NEURONS} spiking neurons x 2 seeds, " \
           "step 200)" in capsys.readouterr().out
    assert not (out / "run").exists()
    for name in OUTPUTS:
        assert (out / name).is_file(), name


def test_cluster_refuses_what_is_not_one_run(prelearned, blocks, tmp_path, capsys):
    def refused(*argv):
        assert main(["prelearn", *argv, "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1
        return err

    # the prelearn run and the blocks agree in every setting but the seeds: seed 1 is in both
    assert "seed 1 is in both" in refused("--cluster", str(prelearned / "run"), str(blocks / "workers" / "1"))
    assert "seed 0 is in both" in refused("--cluster", str(blocks), str(blocks / "workers" / "0"))
    assert "drop --env, --seeds" in refused("--cluster", str(blocks), "--env", "Hopper-v5", "--seeds", "3")
    assert "not a run folder" in refused("--cluster", str(tmp_path))
    assert not (tmp_path / "out").exists()


def test_prelearn_again_reuses_the_run_and_refuses_other_settings(prelearned, tmp_path, capsys):
    log = (prelearned / "run" / "log.txt").read_text()
    theta = (prelearned / "theta.json").read_bytes()
    assert main(["prelearn", *SHORT, "--total-steps", "200", "--seeds", "0", "1", "--out", str(prelearned)]) == 0
    out = capsys.readouterr().out
    assert "finished at step 200" in out
    assert f"over {2 * SPIKING_NEURONS} learned parameter vectors ({SPIKING_NEURONS} spiking neurons x 2 seeds" in out
    assert "theta_v = " in out and f"mdcsan train --dn-theta {prelearned / 'theta.json'}" in out
    assert (prelearned / "run" / "log.txt").read_text() == log, "no training the second time"
    assert (prelearned / "theta.json").read_bytes() == theta

    assert main(["prelearn", *SHORT, "--total-steps", "200", "--seeds", "0", "1", "--coding", "poi",
                 "--out", str(prelearned)]) == 2
    assert "cannot resume" in capsys.readouterr().err

    two = cluster_runs([prelearned / "run"], tmp_path, k=2)
    assert sum(two["sizes"]) == 2 * SPIKING_NEURONS and two["sizes"][0] >= two["sizes"][1]
    assert json.loads((tmp_path / "theta.json").read_text())["k"] == 2
    ks = [(int(r["k"]), int(r["size"])) for r in rows(tmp_path / "theta_clusters.csv")]
    assert [k for k, _ in ks] == [1, 2, 2, 3, 3, 3]
    assert all(sum(s for j, s in ks if j == k) == 2 * SPIKING_NEURONS for k in (1, 2, 3))


def test_theta_json_drives_mdcsan_train(prelearned, tmp_path, capsys):
    theta_path = prelearned / "theta.json"
    run_dir = tmp_path / "with-theta"
    assert main(["train", "--env", "Pendulum-v1", "--dn-theta", str(theta_path), "--total-steps", "100",
                 "--eval-every", "100", "--eval-episodes", "1", "--start-steps", "50", "--batch-size", "32",
                 "--buffer-size", "1000", "--no-progress", "--run-dir", str(run_dir)]) == 0
    config = json.loads((run_dir / "config.json").read_text())
    assert config["dn_theta"] == str(theta_path)
    assert config["actor_options"]["theta"] == json.loads(theta_path.read_text())["theta"]
    assert not (run_dir / "thetas.csv").exists(), "a fixed theta logs no distribution"
    with pytest.raises(UserError, match="learnable dynamic neurons"):
        learned_thetas(run_dir)
    assert main(["prelearn", "--cluster", str(run_dir), "--out", str(tmp_path / "out")]) == 2
    assert "not a run of learnable dynamic neurons" in capsys.readouterr().err


def test_prelearn_takes_the_speed_settings_of_train(prelearned, tmp_path, capsys):
    """--precision reaches the pre-learning run as it reaches `mdcsan train`'s, recorded in its
    config.json: a long pre-learning can pick the faster precision. A run of another precision is
    another experiment: it does not pool with the fp32 one."""
    out = tmp_path / "fast"
    assert main(["prelearn", *SHORT, "--total-steps", "200", "--seeds", "2", "--precision", "bf16-mixed",
                 "--out", str(out)]) == 0
    config = json.loads((out / "run" / "config.json").read_text())
    assert (config["precision"], config["neuron"]) == ("bf16-mixed", "dn-learnable")
    assert learned_thetas(out / "run").shape == (SPIKING_NEURONS, 4)
    capsys.readouterr()
    assert main(["prelearn", "--cluster", str(prelearned / "run"), str(out / "run"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "they differ in --precision" in err and "'fp32'" in err and "'bf16-mixed'" in err


def test_prelearn_refuses_a_run_that_would_not_learn_before_reading_or_importing_anything(tmp_path, fresh_command):
    """5000 steps under the default 10k random start steps would train nothing to cluster: refused
    in one line naming the flag, before the output folder is touched and scikit-learn imported."""
    out = tmp_path / "prelearn"
    status, err, imported = fresh_command(["prelearn", "--env", "Pendulum-v1", "--total-steps", "5000", "--out",
                                           str(out)], ["sklearn"])
    assert status == 2 and err.count("\n") == 1, err
    assert "--start-steps 10000 is not below --total-steps 5000" in err and "give --start-steps below 5000" in err
    assert imported == [] and not out.exists()
