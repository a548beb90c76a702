"""Export to NIR: the file reads back as the same graph, a second simulator (snnTorch, which imports
the file itself) fires exactly the output spikes of mdcsan's own forward pass on real rollout
observations of a real short lif-san run and of PopSAN's published HalfCheetah actor, and bad
input is refused in one line with nothing written."""

from pathlib import Path

import gymnasium as gym
import nir
import numpy as np
import pytest
import snntorch as snn
import torch
from snntorch.import_nir import import_from_nir

import mdcsan
from mdcsan.actors import ACTORS, make_actor
from mdcsan.cli import main
from mdcsan.coding import CODINGS
from mdcsan.errors import UserError
from mdcsan.neurons import LIF, simulate
from mdcsan.nir_export import (DEFAULT_DT, NIR_FORMAT, NIRHost, check_exportable, cubalif_decays, export_nir,
                               lif_to_cubalif, read_nir, reference_spikes, to_nir)
from mdcsan.popsan import import_popsan
from mdcsan.runs import Policy, policy_path, save_policy

REFERENCE = Path(__file__).parents[1].parent / "shared" / "reference" / "popsan-halfcheetah-v3"
MODEL = REFERENCE / "model0_e100.pt"
MEAN_VAR = REFERENCE / "model0_e100_mean_var.p"


@pytest.fixture(scope="module")
def lif_run(tmp_path_factory):
    """A real two-seed lif-san run (PopSAN's pop-det coding) on Hopper, 300 steps, 200 updates."""
    run_dir = tmp_path_factory.mktemp("runs") / "hopper-lif-san"
    assert main(["train", "--env", "Hopper-v5", "--actor", "lif-san", "--coding", "pop-det", "--seeds", "0", "1",
                 "--total-steps", "300", "--start-steps", "100", "--eval-every", "300", "--eval-episodes", "1",
                 "--batch-size", "32", "--buffer-size", "1000", "--no-fused", "--run-dir", str(run_dir),
                 "--no-progress"]) == 0
    return run_dir


@pytest.fixture(scope="module")
def popsan_run(tmp_path_factory):
    if not (MODEL.is_file() and MEAN_VAR.is_file()):
        pytest.skip(f"the PopSAN reference checkpoint is not at {REFERENCE}")
    return import_popsan(MODEL, MEAN_VAR, "HalfCheetah-v5", tmp_path_factory.mktemp("popsan") / "run")


def rollout(policy: Policy, steps: int = 240, seed: int = 5) -> np.ndarray:
    """Raw observations ``[steps, obs_dim]`` of the policy acting in its own task (reset when an
    episode ends)."""
    env = gym.make(policy.env_id)
    o, _ = env.reset(seed=seed)
    obs = []
    for _ in range(steps):
        obs.append(o)
        o, _, term, trunc, _ = env.step(policy.act(o))
        if term or trunc:
            seed += 1
            o, _ = env.reset(seed=seed)
    env.close()
    return np.array(obs)


def snntorch_spikes(path: Path, inputs: torch.Tensor) -> torch.Tensor:
    """snnTorch's run of the NIR file: its own importer builds the network from the file, which is
    driven with ``inputs`` ``[T, B, K]`` from zero state; returns its output spikes ``[T, B, n_out]``."""
    net = import_from_nir(nir.read(path))
    neurons = [m for m in net.modules() if isinstance(m, snn.Synaptic)]
    assert neurons, "snnTorch built no Synaptic (CubaLIF) neurons"
    out = []
    with torch.no_grad():
        for x in inputs:
            y, _ = net(x)
            out.append(y)
    return torch.stack(out)


def assert_same_value(a, b, where: str) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), where
        for k in a:
            assert_same_value(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, str):
        assert a == b, where
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b), where


def assert_same_graph(a: nir.NIRGraph, b: nir.NIRGraph) -> None:
    """Same nodes (names, types, every parameter's shape, dtype and values), edges and metadata
    (HDF5 lists a group's members by name, so the order of nodes is not compared)."""
    assert sorted(a.nodes) == sorted(b.nodes)
    assert [tuple(e) for e in a.edges] == [tuple(e) for e in b.edges]
    for name, node in a.nodes.items():
        other = b.nodes[name]
        assert type(node) is type(other), name
        fields = {k: v for k, v in node.to_dict().items() if k != "type"}
        assert_same_value(fields, {k: v for k, v in other.to_dict().items() if k != "type"}, name)
    assert_same_value(a.metadata, b.metadata, "metadata")


# ----- the parameter mapping --------------------------------------------------------------------
@pytest.mark.parametrize("dt", [DEFAULT_DT, 1e-3])
def test_cubalif_forward_euler_is_our_lif(dt):
    """NIR's CubaLIF equations, stepped by forward Euler at dt (current first, then the membrane
    with the new current, reset to v_reset), written here from NIR's definition, fire exactly as
    mdcsan's LIF on the same input."""
    neuron = LIF(current_decay=0.5, voltage_decay=0.75, threshold=0.5)
    node = lif_to_cubalif(neuron, 8, dt)
    np.testing.assert_allclose(node.tau_syn, 2 * dt, rtol=1e-12)
    np.testing.assert_allclose(node.tau_mem, 4 * dt, rtol=1e-12)
    np.testing.assert_allclose(node.w_in, 2.0, rtol=1e-12)
    np.testing.assert_allclose(node.r, 4.0, rtol=1e-12)
    d = cubalif_decays(node, dt)
    np.testing.assert_allclose(d["current_decay"], 0.5, rtol=1e-12)
    np.testing.assert_allclose(d["voltage_decay"], 0.75, rtol=1e-12)
    np.testing.assert_allclose(d["input_gain"], 1.0, rtol=1e-12)
    np.testing.assert_allclose(d["membrane_gain"], 1.0, rtol=1e-12)

    x = np.random.default_rng(0).uniform(-0.5, 1.5, (400, 8))
    ours = simulate("lif", x, current_decay=0.5, voltage_decay=0.75, threshold=0.5)
    i = np.zeros(8)
    v = np.zeros(8)
    spikes = []
    for s in x:
        i = i + dt / node.tau_syn * (-i + node.w_in * s)
        v = v + dt / node.tau_mem * (node.v_leak - v + node.r * i)
        z = v > node.v_threshold
        v = np.where(z, node.v_reset, v)
        spikes.append(z)
    spikes = np.array(spikes, dtype=np.float64)
    assert 0.1 < spikes.mean() < 0.9
    np.testing.assert_array_equal(spikes, ours["spikes"])


# ----- 1. round trip inside NIR -------------------------------------------------------------------
def test_file_reads_back_as_the_same_graph(lif_run, tmp_path):
    out = tmp_path / "actor.nir"
    graph = export_nir(lif_run, out, seed=1)
    back = nir.read(out)
    assert_same_graph(graph, back)
    chain = ["input", "fc_1", "lif_1", "fc_2", "lif_2", "fc_out", "lif_out", "output"]
    assert [tuple(e) for e in back.edges] == list(zip(chain[:-1], chain[1:]))
    assert [type(back.nodes[k]).__name__ for k in chain] == [
        "Input", "Affine", "CubaLIF", "Affine", "CubaLIF", "Affine", "CubaLIF", "Output"]
    policy = mdcsan.load_policy(lif_run, seed=1)
    actor = policy.actor
    np.testing.assert_array_equal(back.nodes["fc_1"].weight, actor.layers[0].weight[0].detach().numpy().T)
    np.testing.assert_array_equal(back.nodes["fc_out"].bias, actor.layers[2].bias[0, 0].detach().numpy())
    assert back.nodes["lif_1"].v_threshold.shape == (256,)
    meta = back.metadata
    assert meta["format"] == NIR_FORMAT and meta["dt"] == DEFAULT_DT and meta["timesteps"] == 5
    assert meta["source"]["seed"] == 1 and meta["source"]["env"] == "Hopper-v5"
    norm = meta["host"]["normalization"]
    assert norm["obs_norm"] == policy.obs_norm
    np.testing.assert_array_equal(norm["mean"], policy.mean)
    np.testing.assert_array_equal(norm["inv_std"], policy.inv_std)
    stored = torch.load(policy_path(lif_run, 1), weights_only=True)
    np.testing.assert_array_equal(norm["var"], stored["obs_var"].numpy())
    assert meta["host"]["coding"]["kind"] == "pop-det"


# ----- 2. a second simulator ---------------------------------------------------------------------
@pytest.mark.parametrize("which", ["lif_run", "popsan_run"])
def test_snntorch_fires_the_same_spikes(which, request, tmp_path):
    run_dir = request.getfixturevalue(which)
    out = tmp_path / "actor.nir"
    assert main(["export-nir", str(run_dir), "--seed", "0", "--out", str(out)]) == 0
    graph, host = read_nir(out)  # everything below uses the file, not the run folder
    policy = mdcsan.load_policy(run_dir, seed=0)
    obs = rollout(policy)
    assert obs.shape[0] >= 200

    # mdcsan's forward pass: its input spikes and output spikes, tied to the actor's own actions
    s = torch.from_numpy(policy.normalize(obs))
    ref_in, ref_out = reference_spikes(policy.actor, s)
    actor = policy.actor
    with torch.no_grad():
        actions, stats = actor.forward_with_stats(s.unsqueeze(0))
        decoded = actor.act_limit * torch.tanh(actor.decoder(ref_out.mean(0).unsqueeze(0)))
    assert torch.equal(decoded, actions)
    assert torch.equal(stats["output"][0], ref_out.mean(dim=(0, 2)))

    # the host side, from the file's metadata alone, makes the same input spikes
    host_in = host.input_spikes(obs)
    assert torch.equal(host_in, ref_in)
    assert set(host_in.unique().tolist()) == {0.0, 1.0}

    sim = snntorch_spikes(out, host_in)
    assert sim.shape == ref_out.shape == (5, len(obs), graph.nodes["output"].output_type["output"][0])
    assert 0.05 < ref_out.mean() < 0.95 and ref_out.sum(0).std() > 0  # the spikes carry information
    assert torch.equal(sim, ref_out)
    np.testing.assert_allclose(host.decode(sim), policy.act(obs), rtol=0, atol=1e-5)


@pytest.mark.parametrize("coding", CODINGS)
def test_every_coding_runs_the_same_in_snntorch(coding, tmp_path):
    """The graded input of ``pop`` and the random spikes of the stochastic codings (one generator
    seed for both sides) drive snnTorch to mdcsan's spikes too; observations from a random-action
    Hopper rollout."""
    actor = make_actor("lif-san", 11, 3, 1.0, (4,), coding=coding, hidden_sizes=[64, 64])
    env = gym.make("Hopper-v5")
    o, _ = env.reset(seed=0)
    obs = []
    rng = np.random.default_rng(0)
    for _ in range(60):
        obs.append(o)
        o, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 3))
        if term or trunc:
            o, _ = env.reset()
    env.close()
    obs = np.array(obs)
    mean, var = obs.mean(0), obs.var(0)
    policy = Policy(actor, mean, var, -np.ones(3), np.ones(3), "Hopper-v5", 4, 3.0, 1e-8, "clip")
    path = tmp_path / "a.nir"
    nir.write(path, to_nir(policy))
    host = NIRHost.from_metadata(nir.read(path).metadata)
    ref_in, ref_out = reference_spikes(actor, torch.from_numpy(policy.normalize(obs)), torch.Generator().manual_seed(1))
    host_in = host.input_spikes(obs, torch.Generator().manual_seed(1))
    assert torch.equal(host_in, ref_in)
    sim = snntorch_spikes(path, host_in)
    assert ref_out.sum() > 0
    assert torch.equal(sim, ref_out)
    with torch.no_grad():
        expected = actor.act_limit * torch.tanh(actor.decoder(ref_out.mean(0).unsqueeze(0)))[0]
    np.testing.assert_allclose(host.decode(sim), expected.numpy(), rtol=0, atol=1e-5)
    if coding in ("pop", "pop-det"):  # deterministic: the policy's own actions
        np.testing.assert_allclose(host.decode(sim), policy.act(obs), rtol=0, atol=1e-5)


# ----- 3. bad input ------------------------------------------------------------------------------
def refused(capsys, args: list[str], out: Path) -> str:
    assert main(["export-nir", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mdcsan export-nir: error: ") and err.count("\n") == 1, err
    assert not out.exists()
    if out.parent.is_dir():
        assert not [p for p in out.parent.iterdir() if p.name.startswith(out.name)]
    return err


def test_a_dn_actor_is_refused(tmp_path, capsys):
    run_dir = tmp_path / "mdc-san"
    actor = make_actor("mdc-san", 11, 3, 1.0, (0,))
    save_policy(policy_path(run_dir, 0), actor, np.zeros(11), np.ones(11), -np.ones(3), np.ones(3), "Hopper-v5",
                3.0, 1e-8)
    err = refused(capsys, [str(run_dir)], tmp_path / "actor.nir")
    assert "V^2 term has no NIR primitive" in err and "lif-san" in err
    # an existing file at --out is left as it was
    keep = tmp_path / "old.nir"
    keep.write_bytes(b"old")
    assert main(["export-nir", str(run_dir), "--out", str(keep)]) == 2
    assert keep.read_bytes() == b"old"


@pytest.mark.parametrize("name", sorted(set(ACTORS) - {"lif-san", "mdc-san"}))
def test_other_actors_are_refused_and_lif_neurons_are_what_counts(name):
    with pytest.raises(UserError, match=r"^policy X \(" + name + r"\) cannot be exported to NIR: .*lif-san"):
        check_exportable(make_actor(name, 11, 3), "policy X")
    assert check_exportable(make_actor("mdc-san", 11, 3, neuron="lif")).name == "mdc-san"
    with pytest.raises(UserError, match="voltage_decay is 1.0"):
        check_exportable(make_actor("lif-san", 11, 3, voltage_decay=1.0))
    # LIF neurons with what the export does not cover: intra-layer connections, a voltage readout
    for options in ({"connections": "intra"}, {"readout": "last"}):
        with pytest.raises(UserError, match="intra-layer connections .* or a voltage readout"):
            check_exportable(make_actor("lif-san", 11, 3, **options))


def test_a_missing_seed_is_refused(lif_run, tmp_path, capsys):
    err = refused(capsys, [str(lif_run), "--seed", "7"], tmp_path / "actor.nir")
    assert "no policy for seed 7" in err and "[0, 1]" in err


def test_a_run_folder_without_policies_is_refused(lif_run, tmp_path, capsys):
    run_dir = tmp_path / "fresh"
    run_dir.mkdir()
    (run_dir / "config.json").write_bytes((lif_run / "config.json").read_bytes())
    err = refused(capsys, [str(run_dir)], tmp_path / "actor.nir")
    assert "holds no policies" in err


def test_an_unwritable_output_path_is_refused(lif_run, tmp_path, capsys):
    assert "cannot write /proc/actor.nir" in refused(capsys, [str(lif_run)], Path("/proc/actor.nir"))
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert "is not a folder" in refused(capsys, [str(lif_run)], blocker / "actor.nir")
    assert "does not exist" in refused(capsys, [str(lif_run)], tmp_path / "missing" / "actor.nir")
    assert main(["export-nir", str(lif_run), "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
