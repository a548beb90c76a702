"""PLIF (Fang et al., ICCV 2021; docs/design.md, 'PLIF'), the first neuron kind without a fused
chain: its equations by hand, its time constant learned per seed and layer through autograd over
its step function, in mdc-san's and lif-san's actors, in the energy estimate, and exported to NIR
as LIF nodes that snnTorch runs to mdcsan's spikes."""

import math

import nir
import numpy as np
import pytest
import snntorch as snn
import torch
from snntorch.import_nir import import_from_nir

from mdcsan.actors import make_actor, select_member
from mdcsan.analysis.energy import actor_ops
from mdcsan.ensemble import seed_generators
from mdcsan.errors import UserError
from mdcsan.neurons import NEURONS, run_layer, run_layer_fast
from mdcsan.neurons.chain import chain
from mdcsan.neurons.plif import PLIF
from mdcsan.nir_export import DEFAULT_DT, check_exportable, export_nir, read_nir, reference_spikes
from mdcsan.runs import load_policy, policy_path, save_policy

TINY = {"hidden_sizes": [3], "pop_size": 2, "out_pop_size": 2}  # 2 obs dims, 1 action: 4 -> 3 -> 2


def test_plif_by_hand():
    """tau = 2: H = V' + (x - V') / 2 from V' = 0 after a spike; x = 0.8, 0.8, 0.2 at V_th = 0.5
    gives H = 0.4, 0.6 (a spike), then 0.1 from the reset."""
    neuron = PLIF(seed_generators([0], "actor")).double()
    spikes, states = chain(neuron, torch.tensor([[[0.8]], [[0.8]], [[0.2]]], dtype=torch.float64).view(1, 3, 1, 1),
                           3, False)
    torch.testing.assert_close(torch.stack([s.v for s in states]).flatten(),
                               torch.tensor([0.4, 0.6, 0.1], dtype=torch.float64), rtol=1e-15, atol=1e-15)
    assert spikes.flatten().tolist() == [0.0, 1.0, 0.0]
    assert NEURONS["plif"].fused is None and NEURONS["plif"].per_seed
    # the input entering whole (decay_input 0): H = V' / 2 + x = 0.8 (a spike), 0.8 after the reset, 0.2
    whole = PLIF(seed_generators([0], "actor"), decay_input=0).double()
    spikes, states = chain(whole, torch.tensor([0.8, 0.8, 0.2], dtype=torch.float64).view(1, 3, 1, 1), 3, False)
    assert [s.v.item() for s in states] == pytest.approx([0.8, 0.8, 0.2], abs=1e-15)
    assert spikes.flatten().tolist() == [1.0, 1.0, 0.0]


def test_tau_is_learned_per_seed_and_layer_through_autograd():
    """Without a fused chain the training path is the reference path; the gradient reaches every
    layer's w, and member k of a two-seed actor is the one-seed actor of seed k."""
    neuron = PLIF(seed_generators([0, 1], "actor"), tau_init=3.0)
    assert neuron.w.shape == (2, 1, 1) and neuron.inverse_tau()[0].item() == pytest.approx(1 / 3)
    syn = torch.randn(2, 4, 6, generator=torch.Generator().manual_seed(0))
    assert torch.equal(run_layer_fast(neuron, syn, 5, True), run_layer(neuron, syn, 5, True))
    for name in ("mdc-san", "lif-san"):
        actor = make_actor(name, 3, 2, 1.0, (0, 1), neuron="plif", tau_init=4.0, hidden_sizes=[16, 8])
        assert actor.options["neuron"] == "plif" and actor.options["tau_init"] == 4.0
        obs = torch.randn(2, 32, 3, generator=torch.Generator().manual_seed(1))
        actor(obs).sum().backward()
        assert all(n.w.grad is not None and (n.w.grad != 0).all() for n in actor.neurons)
        one = make_actor(name, 3, 2, 1.0, (1,), neuron="plif", tau_init=4.0, hidden_sizes=[16, 8])
        for a, b in zip(select_member(actor, 1).parameters(), one.parameters(), strict=True):
            assert torch.equal(a, b)
    with pytest.raises(ValueError, match="tau_init must be above 1, got 1.0"):
        make_actor("lif-san", 3, 2, neuron="plif", tau_init=1.0)


@pytest.mark.parametrize("coding", ["pop", "pop-poi"])
def test_layer_by_layer_equals_algorithm_1(coding):
    """The actor's forward pass, layer by layer over all T steps, is Algorithm 1's time-major loop
    with PLIF neurons too."""
    actor = make_actor("mdc-san", 5, 2, 1.0, (0, 1), neuron="plif", coding=coding, hidden_sizes=[32, 16])
    with torch.no_grad():
        for layer in actor.layers:
            layer.weight.mul_(4.0)
    obs = torch.randn(2, 8, 5, generator=torch.Generator().manual_seed(2))
    fast, rates = actor.forward_with_stats(obs, generator=torch.Generator().manual_seed(3))
    plain = actor.forward_stepwise(obs, generator=torch.Generator().manual_seed(3))
    assert rates["hidden2"].mean() > 0.01
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-6)


def test_energy_counts_a_plif_update_as_one_mac_and_one_ac():
    actor = make_actor("lif-san", 2, 1, neuron="plif", **TINY)
    ops = actor_ops(actor, {"hidden1": 0.5})
    # 3 hidden and 2 output neurons, 5 steps: 25 updates of 1 MAC and 1 AC each
    assert (ops["neuron_mac"], ops["neuron_ac"]) == (25.0, 25.0)
    assert ops["energy_with_updates_pj"] == pytest.approx(ops["energy_pj"] + 25 * (0.9 + 4.6))
    # the input entering whole, (1 - k) V' + x: one MAC alone
    whole = actor_ops(make_actor("lif-san", 2, 1, neuron="plif", decay_input=0, **TINY), {"hidden1": 0.5})
    assert (whole["neuron_mac"], whole["neuron_ac"]) == (25.0, 0.0)


def snntorch_output(path, inputs: torch.Tensor) -> torch.Tensor:
    """snnTorch's own import of the NIR file, driven with ``inputs [T, B, K]`` from zero state:
    its output spikes ``[T, B, n]``."""
    net = import_from_nir(nir.read(path))
    assert [m for m in net.modules() if isinstance(m, snn.Leaky)], "snnTorch built no Leaky (LIF) neurons"
    with torch.no_grad():
        return torch.stack([net(x)[0] for x in inputs])


@pytest.mark.parametrize("taus, decay_input", [((2.0, 2.0, 2.0), 1), ((1.7, 3.1, 5.3), 1), ((2.0, 2.0, 2.0), 0)])
def test_nir_export_as_lif_nodes_runs_in_snntorch(tmp_path, taus, decay_input):
    """A one-seed lif-san actor with PLIF neurons, each layer's tau its own, as NIR LIF nodes (one
    time constant per neuron, the layer's 1 / tau folded into the edges into it where the input
    decays): snnTorch fires mdcsan's output spikes, exactly at tau = 2 (1 / tau = 0.5 scales
    without rounding), and but for spikes within float rounding of the threshold at other taus."""
    actor = make_actor("lif-san", 11, 3, 1.0, (0,), neuron="plif", decay_input=decay_input)
    with torch.no_grad():
        for layer, neuron, tau in zip(actor.layers, actor.neurons, taus, strict=True):
            neuron.w.fill_(-math.log(tau - 1.0))
            layer.weight.mul_(4.0)  # an untrained PLIF actor fires rarely: V approaches x, not 8 x as a LIF's
            layer.bias.mul_(4.0)
    run_dir = tmp_path / "run"
    save_policy(policy_path(run_dir, 0), actor, np.zeros(11), np.ones(11), -np.ones(3), np.ones(3), "Hopper-v5",
                3.0, 1e-8, "running")
    graph = export_nir(run_dir, tmp_path / "plif.nir")
    for i, tau in enumerate(taus):
        node = graph.nodes["lif_out" if i == 2 else f"lif_{i + 1}"]
        assert isinstance(node, nir.LIF) and node.tau.shape == (actor.layers[i].out_features,)
        np.testing.assert_allclose(node.tau, DEFAULT_DT * tau, rtol=1e-6)
        np.testing.assert_allclose(node.r * DEFAULT_DT / node.tau, 1.0, rtol=1e-12)
    assert graph.metadata["neuron"]["model"] == "plif"
    _, host = read_nir(tmp_path / "plif.nir")
    obs = np.random.default_rng(0).normal(size=(256, 11))
    ours = reference_spikes(load_policy(run_dir).actor, torch.from_numpy(host.normalize(obs)))[1]
    theirs = snntorch_output(tmp_path / "plif.nir", host.input_spikes(obs))
    assert 0.005 < ours.mean() < 0.5
    if taus == (2.0, 2.0, 2.0):
        assert torch.equal(theirs, ours) and graph.metadata["neuron"]["decay_input"] == decay_input
    else:
        assert (theirs == ours).float().mean() > 0.999


def test_a_dn_actor_says_which_neurons_export():
    with pytest.raises(UserError, match=r"V\^2 term has no NIR primitive; export a spiking actor whose neurons NIR "
                                        r"expresses, lif, plif \(lif-san, or --neuron lif\)"):
        check_exportable(make_actor("mdc-san", 11, 3))
