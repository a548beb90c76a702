"""Importing PopSAN's published HalfCheetah actor: actions equal to an independent numpy
reimplementation of the forward pass in the checkpoint's README, the published score, and safe,
clear refusal of wrong or tampered files."""

import argparse
import builtins
import json
import os
import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import mdcsan
from mdcsan import popsan_import as popsan
from mdcsan.cli import main
from mdcsan.errors import UserError
from mdcsan.evaluate import evaluate_run
from mdcsan.popsan_import import import_popsan, read_checkpoint, read_mean_var
from mdcsan.replay import NORM_EPS

# its tests share module-scoped runs: one xdist worker runs them all, so each run is made once
pytestmark = pytest.mark.xdist_group("test_popsan")

REFERENCE = Path(__file__).parents[1].parent / "shared" / "reference" / "popsan-halfcheetah-v3"
MODEL = REFERENCE / "model0_e100.pt"
MEAN_VAR = REFERENCE / "model0_e100_mean_var.p"
PUBLISHED_MEAN = 9910.7  # README: PopSAN's own code, HalfCheetah-v5, 10 episodes, episode k reset with seed k

needs_reference = pytest.mark.skipif(
    not (MODEL.is_file() and MEAN_VAR.is_file()),
    reason=f"the PopSAN reference checkpoint is not at {REFERENCE} (shared/reference beside the repository)",
)


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    if not (MODEL.is_file() and MEAN_VAR.is_file()):
        pytest.skip(f"the PopSAN reference checkpoint is not at {REFERENCE}")
    return import_popsan(MODEL, MEAN_VAR, "HalfCheetah-v5", tmp_path_factory.mktemp("popsan") / "run")


def reference_actions(obs: np.ndarray) -> np.ndarray:
    """The README's forward pass, steps 1-6, in float32 numpy, straight from the PopSAN files.
    ``obs`` ``[B, 17]`` raw -> actions ``[B, 6]``."""
    f32 = np.float32
    sd = {k: v.numpy() for k, v in torch.load(MODEL, map_location="cpu", weights_only=True).items()}
    mean, var = (a.astype(f32) for a in read_mean_var(MEAN_VAR))
    s = np.clip((obs.astype(f32) - mean) / np.sqrt(var + np.finfo(f32).eps), f32(-3), f32(3))  # 1.
    mu, std = sd["encoder.mean"][0], sd["encoder.std"][0]  # (17, 10)
    act = np.exp(f32(-0.5) * (s[:, :, None] - mu) ** 2 / std ** 2).reshape(len(obs), -1)  # 2. (B, 170)
    layers = [(sd[f"snn.hidden_layers.{i}.weight"], sd[f"snn.hidden_layers.{i}.bias"]) for i in range(2)]
    layers.append((sd["snn.out_pop_layer.weight"], sd["snn.out_pop_layer.bias"]))
    pseudo = np.zeros_like(act)
    state = [None] * len(layers)
    count = 0
    for _ in range(5):
        pseudo = pseudo + act  # 3.
        x = (pseudo > f32(0.999)).astype(f32)
        pseudo = pseudo - x * f32(0.999)
        for i, (w, b) in enumerate(layers):  # 4.
            syn = x @ w.T + b
            c, v, o = state[i] if state[i] is not None else (np.zeros_like(syn),) * 3
            c = f32(0.5) * c + syn
            v = f32(0.75) * v * (1 - o) + c
            o = (v > f32(0.5)).astype(f32)
            state[i] = (c, v, o)
            x = o
        count = count + x
    fr = (count / f32(5)).reshape(len(obs), 6, 10)  # 5.
    a = (sd["decoder.decoder.weight"][:, 0] * fr).sum(-1) + sd["decoder.decoder.bias"]
    return np.tanh(a)  # 6. act_limit = 1


def halfcheetah_observations(policy: mdcsan.runs.Policy) -> np.ndarray:
    """200 observations from 4 episodes of random actions, then 200 from the policy's own rollout."""
    env = gym.make("HalfCheetah-v5")
    rng = np.random.default_rng(0)
    obs = []
    for episode in range(4):
        o, _ = env.reset(seed=100 + episode)
        for _ in range(50):
            obs.append(o)
            o, *_ = env.step(rng.uniform(-1, 1, 6))
    o, _ = env.reset(seed=7)
    for _ in range(200):
        obs.append(o)
        o, *_ = env.step(policy.act(o))
    env.close()
    return np.array(obs)


def cli_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mdcsan")
    popsan.add_parser(parser.add_subparsers(dest="command", required=True))
    return parser


# ----- the imported folder ----------------------------------------------------------------------
def test_import_writes_a_run_folder(imported):
    config = json.loads((imported / "config.json").read_text())
    assert config["env"] == "HalfCheetah-v5" and config["actor"] == "lif-san" and config["seeds"] == [0]
    assert (config["obs_dim"], config["act_dim"]) == (17, 6)
    opts = config["actor_options"]
    assert (opts["coding"], opts["neuron"], opts["timesteps"], opts["det_threshold"]) == ("pop-det", "lif", 5, 0.999)
    assert (opts["threshold"], opts["current_decay"], opts["voltage_decay"]) == (0.5, 0.5, 0.75)
    assert (opts["pop_size"], opts["out_pop_size"], opts["hidden_sizes"]) == (10, 10, [256, 256])
    assert config["source"]["model"] == str(MODEL.resolve())
    assert config["source"]["mean_var"] == str(MEAN_VAR.resolve())
    policy = mdcsan.load_policy(imported)
    assert policy.env_id == "HalfCheetah-v5" and policy.clip == 3.0
    stored = torch.load(imported / "policies" / "seed_0.pt", weights_only=True)
    assert stored["eps"] == NORM_EPS == float(np.finfo(np.float32).eps)
    np.testing.assert_array_equal(stored["obs_var"].numpy(), read_mean_var(MEAN_VAR)[1])


def test_actions_equal_the_readme_forward_pass(imported):
    policy = mdcsan.load_policy(imported)
    obs = halfcheetah_observations(policy)
    assert obs.shape == (400, 17)
    np.testing.assert_allclose(policy.act(obs), reference_actions(obs), rtol=0, atol=1e-5)


@pytest.mark.slow
def test_eval_reaches_the_published_score(imported):
    result = evaluate_run(imported, episodes=10)[0]
    assert result["length_mean"] == 1000
    assert abs(result["return_mean"] - PUBLISHED_MEAN) <= 0.03 * PUBLISHED_MEAN, result


@needs_reference
def test_cli_imports_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["import-popsan", str(MODEL), str(MEAN_VAR), "--env", "HalfCheetah-v5", "--out", str(out)]
    args = cli_parser().parse_args(argv)
    assert args.func(args) == 0
    assert f"mdcsan eval {out}" in capsys.readouterr().out
    assert mdcsan.load_policy(out).obs_dim == 17
    with pytest.raises(UserError, match="--force"):
        args.func(cli_parser().parse_args(argv))
    args = cli_parser().parse_args([*argv, "--force"])
    assert args.func(args) == 0


# ----- refusals ---------------------------------------------------------------------------------
class RunsShell:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


class RunsEval:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return builtins.eval, (f"open({str(self.marker)!r}, 'w').close()",)


@pytest.mark.parametrize("payload", [RunsShell, RunsEval])
def test_statistics_pickle_that_imports_code_is_refused(tmp_path, payload):
    marker = tmp_path / "pwned"
    path = tmp_path / "mean_var.p"
    path.write_bytes(pickle.dumps([np.zeros(17, np.float32), payload(marker)]))
    with pytest.raises(UserError, match="only numpy arrays are allowed"):
        read_mean_var(path)
    assert not marker.exists()


def test_checkpoint_pickle_that_imports_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "model.pt"
    torch.save({"encoder.mean": RunsShell(marker)}, path)
    with pytest.raises(UserError, match="holds objects other than tensors"):
        read_checkpoint(path)
    assert not marker.exists()


def test_statistics_of_numpy_arrays_round_trip(tmp_path):
    mean, var = np.linspace(-1, 1, 5, dtype=np.float32), np.linspace(1, 2, 5, dtype=np.float32)
    path = tmp_path / "mean_var.p"
    path.write_bytes(pickle.dumps([mean, var]))
    got_mean, got_var = read_mean_var(path)
    np.testing.assert_array_equal(got_mean, mean)
    np.testing.assert_array_equal(got_var, var)


@pytest.mark.parametrize("content, match", [
    (b"\x00not a pickle at all", "is not a pickle"),
    (pickle.dumps({"mean": 0.0, "var": 1.0}), r"does not hold PopSAN's \[mean, var\]"),
    (pickle.dumps([np.zeros(17, np.float32)]), r"does not hold PopSAN's \[mean, var\]"),
    (pickle.dumps([np.zeros((17, 2), np.float32), np.ones((17, 2), np.float32)]), "1-D float array"),
    (pickle.dumps([np.array(["a"] * 17, dtype=object), np.ones(17)]), "1-D float array"),
    (pickle.dumps([np.zeros(17), -np.ones(17)]), "negative"),
])
def test_wrong_statistics_file_is_refused(tmp_path, content, match):
    path = tmp_path / "mean_var.p"
    path.write_bytes(content)
    with pytest.raises(UserError, match=match):
        read_mean_var(path)


@needs_reference
def test_truncated_checkpoint_is_refused(tmp_path):
    path = tmp_path / "model.pt"
    data = MODEL.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError, match="not a readable PyTorch file"):
        read_checkpoint(path)


@needs_reference
def test_checkpoint_with_missing_or_misshapen_keys_is_refused(tmp_path):
    sd = torch.load(MODEL, weights_only=True)
    path = tmp_path / "model.pt"
    torch.save({k: v for k, v in sd.items() if not k.startswith("decoder.")}, path)
    with pytest.raises(UserError, match="missing decoder.decoder.bias, decoder.decoder.weight"):
        import_popsan(path, MEAN_VAR, "HalfCheetah-v5", tmp_path / "run")
    torch.save({**sd, "snn.hidden_layers.1.weight": torch.zeros(256, 128)}, path)
    with pytest.raises(UserError, match=r"snn.hidden_layers.1.weight has shape \(256, 128\), expected \(H, 256\)"):
        import_popsan(path, MEAN_VAR, "HalfCheetah-v5", tmp_path / "run")
    torch.save(sd["encoder.mean"], path)
    with pytest.raises(UserError, match="holds a Tensor, not a state_dict"):
        import_popsan(path, MEAN_VAR, "HalfCheetah-v5", tmp_path / "run")
    assert not (tmp_path / "run").exists()


@needs_reference
def test_task_of_another_size_is_refused_and_nothing_is_deleted(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("an earlier run")
    with pytest.raises(UserError) as err:
        import_popsan(MODEL, MEAN_VAR, "Hopper-v5", out, force=True)
    message = str(err.value)
    assert "observations of size 17, but Hopper-v5's have size 11" in message
    assert "actions of size 6, but Hopper-v5's have size 3" in message
    assert (out / "keep.txt").read_text() == "an earlier run"


@needs_reference
def test_statistics_of_another_size_are_refused(tmp_path):
    path = tmp_path / "mean_var.p"
    path.write_bytes(pickle.dumps([np.zeros(11, np.float32), np.ones(11, np.float32)]))
    with pytest.raises(UserError, match="statistics of 11-dimensional observations, but the checkpoint .* takes 17"):
        import_popsan(MODEL, path, "HalfCheetah-v5", tmp_path / "run")


@needs_reference
def test_an_actor_trained_with_poisson_spikes_imports_with_that_encoder(tmp_path, capsys):
    """PopSAN's script trains Hopper and Walker2d with its Poisson encoder; --coding pop-poi keeps it,
    and the default stays its deterministic one."""
    out = tmp_path / "poi"
    assert main(["import-popsan", str(MODEL), str(MEAN_VAR), "--env", "HalfCheetah-v5", "--out", str(out),
                 "--coding", "pop-poi"]) == 0
    assert json.loads((out / "config.json").read_text())["actor_options"]["coding"] == "pop-poi"
    assert mdcsan.load_policy(out).actor.coding == "pop-poi"
    with pytest.raises(UserError, match="pop-det or pop-poi"):
        import_popsan(MODEL, MEAN_VAR, "HalfCheetah-v5", tmp_path / "uni", coding="pop-uni")
