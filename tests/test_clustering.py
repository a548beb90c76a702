"""k-means over pre-learned dynamic-neuron parameters, theta.json, Fig. 5."""

import json

import numpy as np
import pytest

from mdcsan.analysis.clustering import (
    cluster_thetas,
    load_theta,
    plot_cluster_choices,
    plot_thetas,
    write_theta_json,
)
from mdcsan.errors import UserError
from mdcsan.neurons import THETA_STAR

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
OTHER = (0.1, 0.3, -0.1, 0.3)


def planted(n=500, centre=THETA_STAR, noise=0.005, seed=0):
    return np.random.default_rng(seed).normal(centre, noise, size=(n, 4))


def test_kmeans_recovers_a_planted_centre():
    result = cluster_thetas(planted(), k=1)
    np.testing.assert_allclose(result["theta"], THETA_STAR, atol=0.01)
    assert result["centres"].shape == (1, 4) and result["spread"].shape == (1, 4)
    np.testing.assert_allclose(result["spread"], 0.005, rtol=0.2)
    assert list(result["sizes"]) == [500] and (result["k"], result["n"], result["best"]) == (1, 500, 0)


def test_best_centre_is_the_largest_cluster():
    x = np.concatenate([planted(200, OTHER, seed=1), planted(300, THETA_STAR, seed=2)])
    result = cluster_thetas(x, k=2, seed=0)
    assert list(result["sizes"]) == [300, 200]
    np.testing.assert_allclose(result["theta"], THETA_STAR, atol=0.01)
    np.testing.assert_allclose(result["centres"][1], OTHER, atol=0.01)
    np.testing.assert_array_equal(result["labels"], [1] * 200 + [0] * 300)


def test_theta_json_round_trips(tmp_path):
    result = cluster_thetas(planted(), k=1)
    path = write_theta_json(tmp_path / "sub" / "theta.json", result)
    doc = json.loads(path.read_text())
    assert {"theta", "centres", "spread", "sizes", "k", "n"} <= set(doc)
    assert (doc["k"], doc["n"], doc["sizes"]) == (1, 500, [500])
    theta = load_theta(path)
    assert isinstance(theta, tuple) and len(theta) == 4 and all(isinstance(v, float) for v in theta)
    np.testing.assert_allclose(theta, result["theta"], rtol=0, atol=1e-15)


@pytest.mark.parametrize("text, match", [
    (None, "no theta file"),
    ("{not json", "not valid JSON"),
    ('{"centres": []}', "four finite numbers"),
    ('{"theta": [1, 2, 3]}', "four finite numbers"),
    ('{"theta": [1, 2, 3, "x"]}', "four finite numbers"),
    ('{"theta": [1, 2, 3, NaN]}', "four finite numbers"),
    ('[1, 2, 3, 4]', "four finite numbers"),
])
def test_load_theta_rejects_bad_files(tmp_path, text, match):
    path = tmp_path / "theta.json"
    if text is not None:
        path.write_text(text)
    with pytest.raises(UserError, match=match):
        load_theta(path)


def test_bad_inputs_are_user_errors():
    with pytest.raises(UserError, match=r"\[n, 4\]"):
        cluster_thetas(np.zeros((10, 3)))
    with pytest.raises(UserError, match="k must"):
        cluster_thetas(np.zeros((3, 4)), k=4)
    with pytest.raises(UserError, match="NaN"):
        cluster_thetas(np.full((3, 4), np.nan))


def test_plot_thetas_writes_fig5(tmp_path):
    x = np.concatenate([planted(200, OTHER, seed=1), planted(300, THETA_STAR, seed=2)])
    path = plot_thetas(x, cluster_thetas(x, k=2), tmp_path / "fig5_thetas.png")
    assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 20_000
    start = np.random.default_rng(3).uniform(-0.5, 0.9, size=x.shape)
    with_start = plot_thetas(x, cluster_thetas(x, k=2), tmp_path / "with_start.png", start)
    assert with_start.read_bytes()[:8] == PNG_MAGIC and with_start.stat().st_size > path.stat().st_size
    choices = plot_cluster_choices(x, [cluster_thetas(x, k) for k in (1, 2, 3)], tmp_path / "k.png")
    assert choices.read_bytes()[:8] == PNG_MAGIC and choices.stat().st_size > 20_000


def test_theta_json_keeps_what_was_clustered(tmp_path):
    about = {"step": 300000, "runs": [{"run": "a/run", "seeds": [0, 1, 2]}], "start_mean": [-0.15, 0.55, 0.0, 0.2]}
    path = write_theta_json(tmp_path / "theta.json", cluster_thetas(planted(), k=1), about)
    doc = json.loads(path.read_text())
    assert {k: doc[k] for k in about} == about and doc["k"] == 1
    assert load_theta(path) == tuple(doc["theta"])
