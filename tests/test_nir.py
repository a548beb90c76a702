"""Export to NIR: the file reads back as the same graph, a second simulator (snnTorch, which imports
the file itself) fires exactly the output spikes of mdcsan's own forward pass on real rollout
observations of a real short lif-san run and of PopSAN's published HalfCheetah actor, and bad
input is refused in one line with nothing written.

ILC-SAN (intra-layer connections as a recurrent edge, the voltage readout as integrator nodes):
snnTorch's importer reads neither (section 4), so the file is run by a small interpreter of NIR's
documented continuous equations, stepped by forward Euler at the file's dt and written here
without mdcsan's actor code (:func:`nir_simulate`), on real rollout observations of a real short
ilc-san run and on every ablation; the spiking part (the cycle included) also runs in snnTorch's
neurons wired by nirtorch's interpreter."""

import sys
from pathlib import Path

import gymnasium as gym
import nir
import nirtorch
import numpy as np
import pytest
import snntorch as snn
import torch
from snntorch.import_nir import _nir_to_snntorch_module, import_from_nir

import mdcsan
from mdcsan.actors import ACTORS, CONNECTIONS, make_actor
from mdcsan.cli import main
from mdcsan.coding import CODINGS, integrator_voltages
from mdcsan.errors import UserError
from mdcsan.neurons import LIF, simulate
from mdcsan.neurons.lif import cubalif_decays, lif_to_cubalif
from mdcsan.nir_export import (
    DEFAULT_DT,
    NIR_FORMAT,
    NIRHost,
    check_exportable,
    export_nir,
    integrator_decay,
    integrator_node,
    read_nir,
    reference_spikes,
    to_nir,
)
from mdcsan.popsan_import import import_popsan
from mdcsan.runs import Policy, policy_path, save_policy

# its tests share module-scoped runs: one xdist worker runs them all, so each run is made once
pytestmark = pytest.mark.xdist_group("test_nir")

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
def ilc_run(tmp_path_factory):
    """A real one-seed ilc-san run (pop-det coding, intra-layer connections ``intra``, the last
    voltage of the integrators as the readout) on Hopper, 300 steps, 200 updates."""
    run_dir = tmp_path_factory.mktemp("runs") / "hopper-ilc-san"
    assert main(["train", "--env", "Hopper-v5", "--actor", "ilc-san", "--seeds", "0", "--total-steps", "300",
                 "--start-steps", "100", "--eval-every", "300", "--eval-episodes", "1", "--batch-size", "16",
                 "--buffer-size", "1000", "--no-fused", "--run-dir", str(run_dir), "--no-progress"]) == 0
    return run_dir


@pytest.fixture(scope="module")
def random_obs() -> np.ndarray:
    """Raw observations ``[200, 11]`` of a random-action Hopper rollout."""
    env = gym.make("Hopper-v5")
    o, _ = env.reset(seed=0)
    obs = []
    rng = np.random.default_rng(0)
    for _ in range(200):
        obs.append(o)
        o, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 3))
        if term or trunc:
            o, _ = env.reset()
    env.close()
    return np.array(obs)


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
    assert [tuple(e) for e in back.edges] == list(zip(chain[:-1], chain[1:], strict=True))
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
def test_every_coding_runs_the_same_in_snntorch(coding, tmp_path, random_obs):
    """The graded input of ``pop`` and the random spikes of the stochastic codings (one generator
    seed for both sides) drive snnTorch to mdcsan's spikes too; observations from a random-action
    Hopper rollout."""
    actor = make_actor("lif-san", 11, 3, 1.0, (4,), coding=coding, hidden_sizes=[64, 64])
    obs = random_obs[:60]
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


@pytest.mark.parametrize("name", sorted(set(ACTORS) - {"lif-san", "mdc-san", "ilc-san"}))
def test_other_actors_are_refused_and_lif_neurons_are_what_counts(name):
    with pytest.raises(UserError, match=r"^policy X \(" + name + r"\) cannot be exported to NIR: .*lif-san"):
        check_exportable(make_actor(name, 11, 3), "policy X")
    assert check_exportable(make_actor("mdc-san", 11, 3, neuron="lif")).name == "mdc-san"
    with pytest.raises(UserError, match="voltage_decay is 1.0"):
        check_exportable(make_actor("lif-san", 11, 3, voltage_decay=1.0))
    # intra-layer connections and voltage readouts export with LIF neurons, not with DNs
    assert check_exportable(make_actor("ilc-san", 11, 3)).name == "ilc-san"
    assert check_exportable(make_actor("lif-san", 11, 3, connections="lateral", readout="mean")).name == "lif-san"
    with pytest.raises(UserError, match=r"^policy X \(ilc-san\) cannot be exported to NIR: .*V\^2 term"):
        check_exportable(make_actor("ilc-san", 11, 3, neuron="dn"), "policy X")
    # an integrator decay without a finite positive time constant; with the rate readout it is unused
    for decay in (1.5, -0.1):
        with pytest.raises(UserError, match=f"readout_decay is {decay}, but NIR's integrators need a decay in"):
            check_exportable(make_actor("ilc-san", 11, 3, readout_decay=decay))
    assert check_exportable(make_actor("lif-san", 11, 3, readout_decay=1.5)).readout == "rate"


def test_an_integrator_without_a_time_constant_is_refused_in_one_line(tmp_path, capsys):
    run_dir = tmp_path / "ilc-san"
    actor = make_actor("ilc-san", 11, 3, 1.0, (0,), readout_decay=1.5)
    save_policy(policy_path(run_dir, 0), actor, np.zeros(11), np.ones(11), -np.ones(3), np.ones(3), "Hopper-v5",
                3.0, 1e-8)
    assert "readout_decay is 1.5" in refused(capsys, [str(run_dir)], tmp_path / "actor.nir")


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


def test_the_time_step_and_the_nir_package_are_checked_before_the_run_is_read(tmp_path, capsys, monkeypatch):
    """A bad --dt, or no nir package, is what the command says even where the run folder cannot be
    read: both are checked before the policy is loaded."""
    missing = tmp_path / "no-such-run"
    for dt in ("0", "-1e-4", "nan"):
        err = refused(capsys, [str(missing), f"--dt={dt}"], tmp_path / "actor.nir")
        assert "the NIR time step must be a positive number of seconds" in err and "not a run folder" not in err
    monkeypatch.setitem(sys.modules, "nir", None)  # `import nir` raises ImportError
    err = refused(capsys, [str(missing)], tmp_path / "actor.nir")
    assert "exporting to NIR needs the nir package" in err


# ----- 4. ILC-SAN: the intra-layer term as a recurrent edge, the readout as integrators ----------
def nir_order(graph: nir.NIRGraph) -> list[str]:
    """The nodes in the order one timestep evaluates them: depth first from ``input`` along the
    edges, reverse post-order, so that every edge goes forward except those that close a cycle."""
    succ: dict[str, list[str]] = {}
    for a, b in graph.edges:
        succ.setdefault(a, []).append(b)
    order: list[str] = []
    seen: set[str] = set()

    def visit(n: str) -> None:
        seen.add(n)
        for m in succ.get(n, []):
            if m not in seen:
                visit(m)
        order.append(n)

    visit("input")
    assert seen == set(graph.nodes), "every node is reachable from the input"
    return order[::-1]


def nir_simulate(graph: nir.NIRGraph, inputs: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """A reference interpreter of a NIR graph, written from NIR's documented continuous equations
    (nir.ir.neuron, nir.ir.linear) and nothing of mdcsan's: each node stepped by forward Euler at
    ``dt``, in float64, from zero state, driven by ``inputs`` ``[T, B, K]``. A node's input is the
    sum of its incoming edges; an edge that closes a cycle carries its source's output of the
    previous step (zeros at the first step), the only causal reading. Returns every node's output
    at every step, ``{name: [T, B, size]}``.

    Equations: ``Affine`` ``W x + b``; ``Linear`` ``W x``; ``CubaLIF`` ``I += dt/tau_syn (-I + w_in x)``,
    then ``v += dt/tau_mem (v_leak - v + r I)``, ``z = v > v_threshold``, ``v = v_reset`` where z;
    ``I`` (integrator) ``v += dt r x``; ``LI`` ``v += dt/tau (v_leak - v + r x)``; ``Output`` x."""
    order = nir_order(graph)
    pos = {n: i for i, n in enumerate(order)}
    preds = {n: [a for a, b in graph.edges if b == n] for n in order}
    prev: dict[str, np.ndarray] = {}
    state: dict[str, tuple] = {}
    trace: dict[str, list[np.ndarray]] = {n: [] for n in order}
    for x_t in np.asarray(inputs, np.float64):
        cur: dict[str, np.ndarray] = {}
        for n in order:
            node = graph.nodes[n]
            if isinstance(node, nir.Input):
                y = x_t
            else:
                x = sum(cur[a] if pos[a] < pos[n] else prev.get(a, 0.0) for a in preds[n])
                if isinstance(node, nir.Affine):
                    y = x @ np.asarray(node.weight, np.float64).T + node.bias
                elif isinstance(node, nir.Linear):
                    y = x @ np.asarray(node.weight, np.float64).T
                elif isinstance(node, nir.CubaLIF):
                    i, v = state.get(n, (0.0, 0.0))
                    i = i + dt / node.tau_syn * (-i + node.w_in * x)
                    v = v + dt / node.tau_mem * (node.v_leak - v + node.r * i)
                    z = v > node.v_threshold
                    state[n] = (i, np.where(z, node.v_reset, v))
                    y = z.astype(np.float64)
                elif isinstance(node, nir.I):
                    y = state.get(n, (0.0,))[0] + dt * node.r * x
                    state[n] = (y,)
                elif isinstance(node, nir.LI):
                    v = state.get(n, (0.0,))[0]
                    y = v + dt / node.tau * (node.v_leak - v + node.r * x)
                    state[n] = (y,)
                elif isinstance(node, nir.Output):
                    y = x
                else:
                    raise TypeError(f"no equations here for {type(node).__name__}")
            cur[n] = y
            trace[n].append(y)
        prev = cur
    return {n: np.stack(v) for n, v in trace.items()}


def without_recurrence(graph: nir.NIRGraph) -> nir.NIRGraph:
    """``graph`` with the intra-layer cycle cut (no ``rec_out``)."""
    return nir.NIRGraph(nodes={k: v for k, v in graph.nodes.items() if k != "rec_out"},
                        edges=[e for e in graph.edges if "rec_out" not in e], type_check=False)


def spiking_part(graph: nir.NIRGraph) -> nir.NIRGraph:
    """``graph`` up to ``lif_out`` (its recurrent edge included), whose spikes are the output: the
    part that snnTorch's neurons can run."""
    drop = {"fc_readout", "readout", "output"}
    nodes = {k: v for k, v in graph.nodes.items() if k not in drop}
    nodes["output"] = nir.Output(output_type={"output": np.array(graph.nodes["lif_out"].v_threshold.shape)})
    edges = [e for e in graph.edges if not set(e) & drop] + [("lif_out", "output")]
    return nir.NIRGraph(nodes=nodes, edges=edges)


def snntorch_modules_spikes(graph: nir.NIRGraph, inputs: torch.Tensor) -> torch.Tensor:
    """``graph`` run by snnTorch's own conversion of each node (``snn.Synaptic`` for CubaLIF,
    ``nn.Linear`` for Affine and Linear, as ``import_from_nir`` makes them) wired by nirtorch's
    interpreter (``nirtorch.nir_to_torch``, which ``import_from_nir`` calls after its RNN rewrite,
    left out here because it fails: :func:`test_snntorch_import_from_nir_reads_an_ilcsan_file`);
    ``inputs`` ``[T, B, K]`` -> output spikes ``[T, B, n]``."""
    convert = {t: (lambda n: _nir_to_snntorch_module(n, init_hidden=True)) for t in (nir.Affine, nir.Linear,
                                                                                     nir.CubaLIF)}
    net = nirtorch.nir_to_torch(graph, convert)
    assert [m for m in net.modules() if isinstance(m, snn.Synaptic)]
    out, state = [], None
    with torch.no_grad():
        for x in inputs:
            y, state = net(x, state)
            out.append(y)
    return torch.stack(out)


def mdcsan_voltages(actor, spikes: torch.Tensor) -> torch.Tensor:
    """mdcsan's integrator voltages ``[T, B, M]`` of a one-seed actor's output spikes ``[T, B, n]``
    (:meth:`SpikingActor.decode` before the statistic)."""
    t, b, n = spikes.shape
    with torch.no_grad():
        currents = actor.decoder(spikes.reshape(1, t * b, n)).view(1, t, b, -1)
        return integrator_voltages(currents, actor.readout_decay)[0]


@pytest.mark.parametrize("decay", [1.0, 0.8, 0.0])
def test_integrator_forward_euler_is_our_readout(decay):
    """NIR's I / LI equation stepped by forward Euler at dt is mdcsan's integrator
    ``u_t = decay u_(t-1) + I_t`` (docs/design.md, 'ILC-SAN: non-spiking readout')."""
    dt = 1e-3
    node = integrator_node(decay, 4, dt)
    assert type(node) is (nir.I if decay == 1.0 else nir.LI)
    back = integrator_decay(node, dt)
    np.testing.assert_allclose(back["decay"], decay, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back["input_gain"], 1.0, rtol=1e-12)
    x = np.random.default_rng(1).normal(size=(7, 1, 4))
    graph = nir.NIRGraph(nodes={"input": nir.Input({"input": np.array([4])}), "readout": node,
                                "output": nir.Output({"output": np.array([4])})},
                         edges=[("input", "readout"), ("readout", "output")])
    ours = integrator_voltages(torch.from_numpy(x).unsqueeze(0), decay)[0].numpy()
    np.testing.assert_allclose(nir_simulate(graph, x, dt)["output"], ours, rtol=1e-12, atol=1e-12)


def test_ilcsan_file_reads_back_as_the_same_graph(ilc_run, tmp_path):
    out = tmp_path / "actor.nir"
    graph = export_nir(ilc_run, out)
    back = nir.read(out)
    assert_same_graph(graph, back)
    chain = ["input", "fc_1", "lif_1", "fc_2", "lif_2", "fc_out", "lif_out"]
    assert [tuple(e) for e in back.edges] == [*zip(chain[:-1], chain[1:], strict=True), ("lif_out", "rec_out"),
                                               ("rec_out", "lif_out"), ("lif_out", "fc_readout"),
                                               ("fc_readout", "readout"), ("readout", "output")]
    assert {k: type(v).__name__ for k, v in back.nodes.items()} == {
        "input": "Input", "fc_1": "Affine", "lif_1": "CubaLIF", "fc_2": "Affine", "lif_2": "CubaLIF",
        "fc_out": "Affine", "lif_out": "CubaLIF", "rec_out": "Linear", "fc_readout": "Affine", "readout": "I",
        "output": "Output"}
    actor = mdcsan.load_policy(ilc_run).actor
    m, j = actor.act_dim, actor.decoder.group_size
    n = m * j
    # the intra-layer weights, trained, block-diagonal in NIR's [out, in] layout
    w = actor.intra.weight[0].detach().numpy()  # [M, J, J]: [m, j, k] from k to j
    rec = back.nodes["rec_out"].weight
    assert rec.shape == (n, n) and rec.dtype == np.float32
    for a in range(m):
        for b in range(m):
            block = rec[a * j:(a + 1) * j, b * j:(b + 1) * j]
            np.testing.assert_array_equal(block, w[a] if a == b else np.zeros((j, j), np.float32))
    # beta folded into fc_out's bias, added at every step; the decoder and the integrators
    beta = actor.intra.bias[0, 0].detach().numpy()
    np.testing.assert_array_equal(back.nodes["fc_out"].bias, actor.layers[2].bias[0, 0].detach().numpy() + beta)
    dec = back.nodes["fc_readout"]
    assert dec.weight.shape == (m, n)
    for a in range(m):
        np.testing.assert_array_equal(dec.weight[a, a * j:(a + 1) * j], actor.decoder.weight[0, a].detach().numpy())
        assert np.count_nonzero(dec.weight[a]) == np.count_nonzero(actor.decoder.weight[0, a].detach().numpy())
    np.testing.assert_array_equal(dec.bias, actor.decoder.bias[0, 0].detach().numpy())
    np.testing.assert_allclose(back.nodes["readout"].r, np.full(m, 1 / DEFAULT_DT), rtol=1e-12)
    meta = back.metadata
    assert meta["source"]["actor"] == "ilc-san" and meta["host"]["coding"]["kind"] == "pop-det"
    assert meta["connections"]["kind"] == "intra" and meta["connections"]["recurrent_edge"] == "rec_out"
    dec_meta = meta["host"]["decoder"]
    assert dec_meta["readout"] == "last" and dec_meta["readout_decay"] == 1.0 and "weight" not in dec_meta
    host = NIRHost.from_metadata(meta)
    assert host.readout == "last" and host.weight is None


@pytest.mark.parametrize("readout", ["rate", "last"])
@pytest.mark.parametrize("connections", list(CONNECTIONS))
def test_every_ablation_exports_its_effective_weights(connections, readout, random_obs, tmp_path):
    """Each CONNECTIONS kind writes its weights as the actor uses them (masks applied) and its beta
    into fc_out's bias, and the file, run by the reference interpreter, fires mdcsan's spikes and
    gives its actions (untrained lif-san actors, random-action Hopper observations)."""
    actor = make_actor("lif-san", 11, 3, 1.0, (4,), coding="pop-det", hidden_sizes=[64, 64], connections=connections,
                       readout=readout)
    weights, bias = CONNECTIONS[connections]
    policy = Policy(actor, random_obs.mean(0), random_obs.var(0), -np.ones(3), np.ones(3), "Hopper-v5", 4, 3.0, 1e-8,
                    "clip")
    path = tmp_path / "a.nir"
    nir.write(path, to_nir(policy))
    graph = nir.read(path)
    assert_same_graph(to_nir(policy), graph)
    assert ("rec_out" in graph.nodes) == (weights is not None)
    assert (("lif_out", "rec_out") in graph.edges) == (("rec_out", "lif_out") in graph.edges) == (weights is not None)
    assert ("readout" in graph.nodes) == (readout != "rate")
    fc_bias = actor.layers[-1].bias[0, 0].detach().numpy()
    if bias is None:
        np.testing.assert_array_equal(graph.nodes["fc_out"].bias, fc_bias)
    else:
        np.testing.assert_array_equal(graph.nodes["fc_out"].bias, fc_bias + actor.intra.bias[0, 0].detach().numpy())
    if weights is not None:
        rec = graph.nodes["rec_out"].weight.reshape(3, 10, 3, 10)
        for a in range(3):
            block = rec[a, :, a, :]
            if weights == "self":
                np.testing.assert_array_equal(block, np.diag(actor.intra.self_weight[0, 0, a * 10:(a + 1) * 10]
                                                             .detach().numpy()))
            else:
                raw = actor.intra.weight[0, a].detach().numpy()
                mask = 1 - np.eye(10) if weights == "lateral" else np.ones((10, 10))
                np.testing.assert_array_equal(block, raw * mask)
                assert (np.diag(block) == 0).all() == (weights == "lateral")
            others = np.delete(rec[a], a, axis=1)
            assert not others.any(), "nothing crosses populations"
    host = NIRHost.from_metadata(graph.metadata)
    s = torch.from_numpy(policy.normalize(random_obs))
    _, ref_out = reference_spikes(actor, s)
    with torch.no_grad():
        z, _ = actor.pre_action(s.unsqueeze(0))
        assert torch.equal(actor.decode(ref_out.unsqueeze(0)), z)  # reference_spikes is the actor's forward
    sim = nir_simulate(graph, host.input_spikes(random_obs).numpy(), graph.metadata["dt"])
    assert ref_out.sum() > 0
    np.testing.assert_array_equal(sim["lif_out"], ref_out.numpy())
    np.testing.assert_allclose(host.decode(sim["output"]), policy.act(random_obs), rtol=0, atol=1e-5)


@pytest.mark.parametrize(("readout", "decay"), [("mean", 0.8), ("signed-max", 0.0), ("last", 0.5), ("signed-max", 1.0)])
def test_every_voltage_readout_and_decay_runs_the_same(readout, decay, random_obs, tmp_path):
    """The other readouts and leaky integrators (``nir.LI``), with intra-layer connections."""
    actor = make_actor("ilc-san", 11, 3, 1.0, (5,), hidden_sizes=[64, 64], readout=readout, readout_decay=decay)
    policy = Policy(actor, random_obs.mean(0), random_obs.var(0), -np.ones(3), np.ones(3), "Hopper-v5", 5, 3.0, 1e-8,
                    "clip")
    path = tmp_path / "a.nir"
    nir.write(path, to_nir(policy))
    graph, host = read_nir(path)
    node = graph.nodes["readout"]
    assert type(node) is (nir.I if decay == 1.0 else nir.LI)
    np.testing.assert_allclose(integrator_decay(node, graph.metadata["dt"])["decay"], decay, rtol=0, atol=1e-12)
    _, ref_out = reference_spikes(actor, torch.from_numpy(policy.normalize(random_obs)))
    sim = nir_simulate(graph, host.input_spikes(random_obs).numpy(), graph.metadata["dt"])
    np.testing.assert_array_equal(sim["lif_out"], ref_out.numpy())
    np.testing.assert_allclose(sim["output"], mdcsan_voltages(actor, ref_out).numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(host.decode(sim["output"]), policy.act(random_obs), rtol=0, atol=1e-5)


def test_the_interpreter_runs_a_trained_ilcsan_actor_as_mdcsan(ilc_run, tmp_path):
    """The file of a trained ilc-san run, simulated by the reference interpreter on 240 real rollout
    observations of its own policy: the output spikes are mdcsan's exactly, the integrators'
    voltages and the actions agree within 1e-5, and the recurrent edge is what makes them agree."""
    out = tmp_path / "actor.nir"
    assert main(["export-nir", str(ilc_run), "--out", str(out)]) == 0
    graph, host = read_nir(out)  # everything below uses the file, not the run folder
    policy = mdcsan.load_policy(ilc_run)
    actor = policy.actor
    obs = rollout(policy)
    assert obs.shape[0] >= 200
    s = torch.from_numpy(policy.normalize(obs))
    ref_in, ref_out = reference_spikes(actor, s)
    with torch.no_grad():
        z, stats = actor.pre_action(s.unsqueeze(0))
        assert torch.equal(actor.decode(ref_out.unsqueeze(0)), z)
        assert torch.equal(stats["output"][0], ref_out.mean(dim=(0, 2)))
    host_in = host.input_spikes(obs)
    assert torch.equal(host_in, ref_in)

    dt = graph.metadata["dt"]
    sim = nir_simulate(graph, host_in.numpy(), dt)
    assert sim["lif_out"].shape == tuple(ref_out.shape) == (5, len(obs), 30)
    assert 0.02 < ref_out.mean() < 0.95 and ref_out.sum(0).std() > 0  # the spikes carry information
    assert ref_out[:-1].sum() > 0  # spikes that the intra-layer weights feed back
    np.testing.assert_array_equal(sim["lif_out"], ref_out.numpy())
    voltages = mdcsan_voltages(actor, ref_out)
    np.testing.assert_allclose(sim["output"], voltages.numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(host.decode(sim["output"]), policy.act(obs), rtol=0, atol=1e-5)
    # cutting the cycle changes the spikes: the recurrent edge carries the intra-layer term
    cut = nir_simulate(without_recurrence(graph), host_in.numpy(), dt)
    assert (cut["lif_out"] != ref_out.numpy()).any()


def test_snntorch_neurons_fire_the_ilcsan_spikes_through_the_recurrent_edge(ilc_run, tmp_path):
    """The spiking part of the trained ilc-san file (up to lif_out, its cycle included) run by
    snnTorch's Synaptic neurons and nirtorch's interpreter, which feeds the cycle rec_out's output
    of the previous step (zeros at the first): exactly mdcsan's output spikes on 240 rollout
    observations."""
    out = tmp_path / "actor.nir"
    export_nir(ilc_run, out)
    graph, host = read_nir(out)
    policy = mdcsan.load_policy(ilc_run)
    obs = rollout(policy)
    _, ref_out = reference_spikes(policy.actor, torch.from_numpy(policy.normalize(obs)))
    sim = snntorch_modules_spikes(spiking_part(graph), host.input_spikes(obs))
    assert torch.equal(sim, ref_out)
    assert not torch.equal(snntorch_modules_spikes(spiking_part(without_recurrence(graph)), host.input_spikes(obs)),
                           ref_out)


@pytest.mark.parametrize("readout", [
    pytest.param("last", marks=pytest.mark.xfail(raises=ValueError, strict=True, reason=(
        "snnTorch 1.0.0's import_from_nir maps no integrator node (nir.I, LI, CubaLI): 'Unknown node type'"))),
    pytest.param("rate", marks=pytest.mark.xfail(raises=AttributeError, strict=True, reason=(
        "snnTorch 1.0.0's import_from_nir rewrites a LIF <-> Linear cycle into a subgraph that nirtorch 2.6 cannot "
        "build: 'GraphModule' object has no attribute 'items'"))),
])
def test_snntorch_import_from_nir_reads_an_ilcsan_file(readout, tmp_path):
    """Pins what snnTorch's own importer cannot read today; when it can, this test fails (strict
    xfail), and the file should then be checked in snnTorch directly."""
    actor = make_actor("ilc-san", 11, 3, 1.0, (0,), hidden_sizes=[16, 16], readout=readout)
    path = tmp_path / "a.nir"
    nir.write(path, to_nir(Policy(actor, np.zeros(11), np.ones(11), -np.ones(3), np.ones(3), "Hopper-v5", 0, 3.0,
                                  1e-8, "clip")))
    import_from_nir(nir.read(path))
