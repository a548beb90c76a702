"""ILC-SAN (described in docs/design.md, 'ILC-SAN'): the intra-layer term by hand, the readouts,
the parameter count, the ablations' gradients and optimiser steps, the seed axis, the fast
(hand-derived, and compiled) chain against the plain step-by-step loop, energy, and the training
flags."""

from __future__ import annotations

import argparse
import csv
import json
import math

import pytest
import torch

import mdcsan
from mdcsan.actors import ACTORS, CONNECTIONS, IntraLayer, actor_options, make_actor, select_member
from mdcsan.algorithms.td3 import TD3, TD3Config
from mdcsan.analysis import energy
from mdcsan.analysis.energy import E_AC_PJ, E_MAC_PJ, actor_ops, energy_table
from mdcsan.analysis.report import configuration_label
from mdcsan.cli import main
from mdcsan.coding import READOUTS, integrator_voltages, voltage_readout
from mdcsan.config import TrainConfig
from mdcsan.critics import Critics
from mdcsan.ensemble import seed_generators
from mdcsan.errors import UserError
from mdcsan.neurons import DN, LIF, LearnableDN, recurrent_input, run_layer, run_layer_fast
from mdcsan.replay import Batch, RunningNorm

OBS, ACT = 5, 2
SMALL = {"hidden_sizes": (16, 12), "pop_size": 3, "out_pop_size": 4}
#: the ablations with weights on the previous step's spikes
WEIGHTED = [k for k, (w, _) in CONNECTIONS.items() if w is not None]


def n_params(actor) -> int:
    return sum(p.numel() for p in actor.parameters())


def hand_actor(connections: str = "intra", readout: str = "last", **options):
    """One obs dim, two populations of two output neurons, no hidden layer, T = 2, and the output
    layer's feed-forward input zero, so that its current is the intra-layer term alone:
    beta = (0.6, 0.2 | 0.2, 0.2), W^(0) = [[0, 0], [1, 0]] (neuron 0 excites neuron 1), W^(1) = 0;
    decoder D = (1, 10 | 100, 1000), d = 0."""
    actor = make_actor("ilc-san", 1, 2, seeds=(0,), hidden_sizes=(), pop_size=2, out_pop_size=2, timesteps=2,
                       connections=connections, readout=readout, **options).double()
    with torch.no_grad():
        for p in actor.layers.parameters():
            p.zero_()
        if actor.intra.weight is not None:
            actor.intra.weight.zero_()
            actor.intra.weight[0, 0, 1, 0] = 1.0
        if actor.intra.bias is not None:
            actor.intra.bias.copy_(torch.tensor([[[0.6, 0.2, 0.2, 0.2]]]))
        actor.decoder.weight.copy_(torch.tensor([[[1.0, 10.0], [100.0, 1000.0]]]))
        actor.decoder.bias.zero_()
    return actor


# ----- the intra-layer term by hand -------------------------------------------------------------
def test_two_step_trace_by_hand():
    """LIF (c = 0.5 c + J, v = 0.75 v (1 - o) + c, o = v > 0.5), J_t = W o_{t-1} + beta, o_0 = 0:
    step 1 sees beta only: c = v = (0.6, 0.2), o_1 = (1, 0) -- neuron 1 is silent although W carries
    neuron 0's spike to it, which it must not do before step 2.
    step 2: J = W o_1 + beta = (0.6, 1.2), c = 0.5 (0.6, 0.2) + J = (0.9, 1.3),
    v = (0 (reset), 0.75 * 0.2 + 1.3) = (0.9, 1.45), o_2 = (1, 1).
    Population 1 (beta 0.2 each, no weights): v = 0.2, then 0.45, never fires.
    Readout (integrators, D = (1, 10), d = 0): u_1 = 1, u_2 = 1 + (1 + 10) = 12."""
    actor = hand_actor()
    obs = torch.zeros(1, 1, 1, dtype=torch.float64)
    z, stats = actor.pre_action(obs)
    torch.testing.assert_close(z, torch.tensor([[[12.0, 0.0]]], dtype=torch.float64), rtol=0, atol=1e-12)
    assert stats["output"].item() == pytest.approx(3 / 8)  # spikes (1, 0, 0, 0) then (1, 1, 0, 0)
    assert stats["output_fed_back"].item() == pytest.approx(1 / 4)  # step 1's spikes only
    torch.testing.assert_close(actor.forward_stepwise(obs), torch.tanh(z), rtol=0, atol=1e-12)
    # the spikes at the neuron level, the bias in the input and W on the previous spikes
    syn = actor.intra.add_bias(torch.zeros(1, 2, 1, 4, dtype=torch.float64), constant=False)
    for run in (run_layer, run_layer_fast):
        spikes = run(LIF().double(), syn, 2, False, actor.intra.matrix())
        assert spikes[0, :, 0].tolist() == [[1, 0, 0, 0], [1, 1, 0, 0]]
    # readouts of the same voltages u = (1, 12): mean 6.5, signed max 12; with decay 0.5, u_2 = 0.5 + 11
    for readout, value in (("mean", 6.5), ("signed-max", 12.0)):
        assert hand_actor(readout=readout).pre_action(obs)[0][0, 0, 0].item() == pytest.approx(value)
    assert hand_actor(readout_decay=0.5).pre_action(obs)[0][0, 0, 0].item() == pytest.approx(11.5)


def test_two_step_trace_without_weights_or_without_bias():
    obs = torch.zeros(1, 1, 1, dtype=torch.float64)
    # bias only: neuron 1 gets 0.2 then 0.45 (no spike); neuron 0 fires twice: u = 1 + 1
    assert hand_actor("bias").pre_action(obs)[0][0, 0].tolist() == pytest.approx([2.0, 0.0])
    # weights only: no current at all, so nothing ever fires
    assert hand_actor("no-bias").pre_action(obs)[0][0, 0].tolist() == [0.0, 0.0]
    # no-self masks the diagonal only: the lateral 0 -> 1 weight still acts
    assert hand_actor("no-self").pre_action(obs)[0][0, 0].tolist() == pytest.approx([12.0, 0.0])


def test_recurrent_input_is_block_diagonal():
    """recurrent_input(o, W)[g*J + j] = sum_k W[g, j, k] o[g*J + k], nothing across populations."""
    w = torch.arange(2 * 3 * 3, dtype=torch.float64).view(1, 2, 3, 3)
    o = torch.tensor([[[1.0, 0.0, 1.0, 0.0, 1.0, 0.0]]], dtype=torch.float64)
    expected = torch.block_diag(w[0, 0], w[0, 1]) @ o[0, 0]
    torch.testing.assert_close(recurrent_input(o, w)[0, 0], expected)


# ----- parameters ---------------------------------------------------------------------------------
def test_parameter_count_halfcheetah_is_the_specs():
    """mu, sigma 340; L1 43,776; L2 65,792; output 15,420; intra 660; decoder 66 (docs/design.md,
    'ILC-SAN: parameter counts')."""
    actor = make_actor("ilc-san", 17, 6)
    assert n_params(actor) == 126_054
    assert actor.intra.weight.shape == (1, 6, 10, 10) and actor.intra.bias.shape == (1, 1, 60)
    assert (actor.coding, actor.det_threshold, actor.options["neuron"], actor.readout, actor.timesteps) == \
        ("pop-det", 0.999, "lif", "last", 5)
    base = 126_054 - 660
    counts = {"none": base, "intra": base + 660, "no-bias": base + 600, "no-self": base + 660,
              "lateral": base + 600, "no-lateral": base + 120, "self": base + 60, "bias": base + 60}
    assert {c: n_params(make_actor("ilc-san", 17, 6, connections=c)) for c in CONNECTIONS} == counts


def test_initialisation():
    actor = make_actor("ilc-san", 17, 6, seeds=(0, 1), connections="intra")
    bound = 1 / math.sqrt(10)
    for p in (actor.intra.weight, actor.intra.bias):
        assert p.abs().max() <= bound and p.std() > bound / 3
    lateral = make_actor("ilc-san", 17, 6, connections="lateral").intra.weight
    assert torch.equal(torch.diagonal(lateral, dim1=-2, dim2=-1), torch.zeros(1, 6, 10))
    vec = make_actor("ilc-san", 17, 6, seeds=(0, 1), connections="no-lateral").intra
    assert vec.self_weight.shape == vec.bias.shape == (2, 1, 60) and vec.self_weight.abs().max() > 1  # N(0, 1)


def test_other_spiking_actors_are_unchanged_by_the_new_options():
    """mdc-san and lif-san keep their parameters and outputs: no connections, rate readout."""
    for name in ("mdc-san", "lif-san"):
        actor = make_actor(name, OBS, ACT, seeds=(3,))
        assert actor.intra is None and actor.readout == "rate"
        assert "intra" not in dict(actor.named_modules())
    assert {"connections", "readout", "readout_decay", "coding", "neuron"} <= actor_options("ilc-san")
    assert actor_options("lif-san") == actor_options("mdc-san") == actor_options("ilc-san")
    assert configuration_label("ilc-san", make_actor("ilc-san", OBS, ACT).options) == "ilc-san"
    assert configuration_label("ilc-san", make_actor("ilc-san", OBS, ACT, connections="self").options) == \
        "ilc-san (connections=self)"


def test_bad_options():
    with pytest.raises(ValueError, match="intra, no-bias"):
        make_actor("ilc-san", OBS, ACT, connections="all")
    with pytest.raises(ValueError, match="rate, last, mean, signed-max"):
        make_actor("ilc-san", OBS, ACT, readout="max")
    with pytest.raises(ValueError, match="unknown intra-layer"):
        IntraLayer("none", 2, 3, seed_generators([0], "actor"))
    with pytest.raises(ValueError, match="not a voltage readout"):
        voltage_readout(torch.zeros(1, 2, 1, 1), "rate")


def test_readouts():
    currents = torch.tensor([1.0, -4.0, 2.0]).view(1, 3, 1, 1)
    u = integrator_voltages(currents)  # 1, -3, -1
    assert u.flatten().tolist() == [1.0, -3.0, -1.0]
    assert integrator_voltages(currents, 0.5).flatten().tolist() == [1.0, -3.5, 0.25]
    got = {r: voltage_readout(u, r).item() for r in READOUTS if r != "rate"}
    assert got == {"last": -1.0, "mean": -1.0, "signed-max": -3.0}


def test_last_voltage_is_t_times_the_rate_readout_without_intra_layer_term():
    """Spec 1.4: with decay 1, u_T = sum_t (D o_t + d) = T (D r + d), r the firing rate."""
    obs = torch.randn(2, 7, OBS, dtype=torch.float64)
    z = {}
    for readout in ("last", "rate"):
        actor = make_actor("ilc-san", OBS, ACT, seeds=(0, 1), connections="none", readout=readout, timesteps=4,
                           **SMALL).double()
        z[readout] = actor.pre_action(obs)[0]
    assert z["rate"].abs().sum() > 0
    torch.testing.assert_close(z["last"], 4 * z["rate"], rtol=1e-12, atol=1e-12)


# ----- gradients and optimiser steps --------------------------------------------------------------
@pytest.mark.parametrize("connections", list(CONNECTIONS))
@pytest.mark.parametrize("neuron", ["lif", "dn"])
def test_gradients_reach_every_parameter(connections, neuron):
    obs = torch.randn(2, 64, OBS, generator=torch.Generator().manual_seed(0))
    actor = make_actor("ilc-san", OBS, ACT, seeds=(0, 1), connections=connections, neuron=neuron, **SMALL)
    actor(obs).pow(2).sum().backward()
    for n, p in actor.named_parameters():
        assert p.grad is not None and (p.grad.flatten(1).abs().sum(1) > 0).all(), f"{n}: a seed got no gradient"
    if CONNECTIONS[connections][0] == "lateral":
        # the masked matrix gets the gradient a free matrix holding the same weights gets, off
        # its diagonal, and none on it
        free = make_actor("ilc-san", OBS, ACT, seeds=(0, 1), connections="intra" if connections == "no-self"
                          else "no-bias", neuron=neuron, **SMALL)
        free.load_state_dict(actor.state_dict())
        free(obs).pow(2).sum().backward()
        torch.testing.assert_close(actor.intra.weight.grad, free.intra.weight.grad * (1 - torch.eye(4)))
        assert torch.diagonal(free.intra.weight.grad, dim1=-2, dim2=-1).abs().sum() > 0


@pytest.mark.parametrize("connections", [c for c in CONNECTIONS if c != "none"])
def test_each_ablation_trains_its_weights(connections):
    """The trap of no-self and lateral (docs/design.md, 'ILC-SAN: intra-layer connections'): the
    original re-creates their masked weights as new parameters on every pass, so its optimiser
    never updates them. Here the optimiser holds the actor's parameters after forward passes, and
    an Adam step moves every intra-layer weight that received a gradient, in every seed (the masked
    diagonal gets none and stays zero)."""
    torch.manual_seed(1)
    actor = make_actor("ilc-san", OBS, ACT, seeds=(0, 1), connections=connections, **SMALL)
    opt = torch.optim.Adam(actor.parameters(), lr=1e-2)
    actor(torch.randn(2, 64, OBS))
    before = {n: p.detach().clone() for n, p in actor.named_parameters()}
    actor(torch.randn(2, 64, OBS)).pow(2).sum().backward()
    opt.step()
    held = {id(p) for group in opt.param_groups for p in group["params"]}
    intra = dict(actor.intra.named_parameters())
    assert intra and all(id(p) in held for p in actor.parameters())
    for name, p in intra.items():
        changed = p.detach() != before[f"intra.{name}"]
        assert torch.equal(changed, p.grad != 0), f"intra.{name}: moved where it got no gradient, or not where it did"
        assert changed.flatten(1).any(1).all(), f"intra.{name} did not move in some seed"
        if name == "weight" and CONNECTIONS[connections][0] == "lateral":
            assert torch.equal(torch.diagonal(p.detach(), dim1=-2, dim2=-1), torch.zeros(2, ACT, 4))


# ----- seeds, the fast path and the plain loop ------------------------------------------------------
@pytest.mark.parametrize("options", [{}, {"connections": "no-self", "neuron": "dn"},
                                     {"connections": "no-lateral", "readout": "signed-max"},
                                     {"neuron": "dn-learnable", "coding": "pop"}])
def test_member_k_equals_one_seed_actor(options):
    many = make_actor("ilc-san", OBS, ACT, seeds=(4, 7, 9), **SMALL, **options)
    obs = torch.randn(3, 5, OBS)
    out = many(obs)
    for k, seed in enumerate((4, 7, 9)):
        one = make_actor("ilc-san", OBS, ACT, seeds=(seed,), **SMALL, **options)
        for (n1, p1), (n2, p2) in zip(one.named_parameters(), many.named_parameters(), strict=True):
            assert n1 == n2 and torch.equal(p1[0], p2[k]), n1
        assert torch.equal(one(obs[k:k + 1])[0], out[k])
        assert torch.equal(select_member(many, k)(obs[k:k + 1])[0], out[k])
    assert not torch.equal(out[0], out[1])


@pytest.mark.parametrize("kind", ["lif", "dn", "dn-learnable"])
@pytest.mark.parametrize("constant", [True, False])
def test_recurrent_chain_hand_derived_backward_equals_autograd(kind, constant):
    """The neuron chain with block-diagonal recurrent weights: the hand-derived backward gives the
    plain loop's spikes exactly and its gradients (input, weights, learnable theta) to 1e-10."""
    torch.manual_seed(0)
    make = {"dn": DN, "lif": LIF, "dn-learnable": lambda: LearnableDN(12, seed_generators([0, 1], "actor"))}
    syn = (torch.randn(*((2, 8, 12) if constant else (2, 5, 8, 12)), dtype=torch.float64) * 0.6 + 0.3)
    syn.requires_grad_(True)
    weight = (torch.randn(2, 3, 4, 4, dtype=torch.float64) * 0.5).requires_grad_(True)
    outs = []
    for run in (run_layer, run_layer_fast):
        neuron = make[kind]().double()
        spikes = run(neuron, syn, 5, constant, weight)
        w = torch.linspace(-1, 1, spikes.numel(), dtype=torch.float64).view_as(spikes)
        outs.append((spikes.detach(), torch.autograd.grad((spikes * w).sum(), [syn, weight, *neuron.parameters()])))
    (s1, g1), (s2, g2) = outs
    assert 0 < s1.mean() < 1 and torch.equal(s1, s2)
    assert not torch.equal(s1, run_layer(make[kind]().double(), syn, 5, constant).detach())  # feedback acts
    for a, b in zip(g1, g2, strict=True):
        assert a.abs().sum() > 0
        torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("connections", list(CONNECTIONS))
@pytest.mark.parametrize("neuron,readout", [("lif", "last"), ("dn", "mean"), ("dn-learnable", "signed-max"),
                                            ("lif", "rate")])
def test_fast_forward_and_gradients_equal_the_plain_loop(connections, neuron, readout):
    """forward (layer by layer, beta in the input of every step, W inside the hand-derived chain)
    equals forward_stepwise (time-major, J_t = W o_{t-1} + beta term by term) in float64: actions
    and every parameter's gradient to 1e-10."""
    kwargs = {"connections": connections, "neuron": neuron, "readout": readout, **SMALL}
    outs = []
    for stepwise in (False, True):
        actor = make_actor("ilc-san", OBS, ACT, seeds=(0, 1), **kwargs).double()
        obs = torch.randn(2, 16, OBS, dtype=torch.float64, generator=torch.Generator().manual_seed(2)) * 1.5
        a = actor.forward_stepwise(obs) if stepwise else actor(obs)
        params = list(actor.parameters())
        outs.append((a.detach(), torch.autograd.grad(a.sin().sum(), params)))
    (a1, g1), (a2, g2) = outs
    torch.testing.assert_close(a1, a2, rtol=1e-10, atol=1e-12)
    for x, y in zip(g1, g2, strict=True):
        torch.testing.assert_close(x, y, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("coding", ["pop", "pop-uni"])
def test_fast_forward_equals_plain_loop_other_codings(coding):
    actor = make_actor("ilc-san", OBS, ACT, seeds=(0, 1), coding=coding, **SMALL).double()
    obs = torch.randn(2, 8, OBS, dtype=torch.float64)
    fast = actor.forward_with_stats(obs, generator=torch.Generator().manual_seed(3))[0]
    plain = actor.forward_stepwise(obs, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(fast, plain, rtol=1e-10, atol=1e-12)


def test_compiled_update_equals_plain():
    """The update of `--fused`: the gradients of both losses as one compiled torch.func graph each,
    through the recurrent chain; parameters and targets move as in the plain update (float64)."""
    seeds = (0, 1)
    options = {"hidden_sizes": (16,), "timesteps": 3, "pop_size": 3, "out_pop_size": 4, "connections": "no-self"}
    runs = []
    for compiled in (False, True):
        actor = make_actor("ilc-san", OBS, ACT, seeds=seeds, **options).double()
        critic = Critics(OBS, ACT, seeds, hidden_sizes=(16, 16)).double()
        norm = RunningNorm(2, OBS)
        norm.update(torch.randn(2, OBS, generator=torch.Generator().manual_seed(5)))
        td3 = TD3(actor, critic, norm, TD3Config(actor_lr=1e-3, policy_delay=1))
        if compiled:
            td3.compile()
        torch.manual_seed(0)
        g = torch.Generator().manual_seed(1)
        for _ in range(2):
            td3.update(Batch(obs=torch.randn(2, 16, OBS, generator=g, dtype=torch.float64) * 2,
                             next_obs=torch.randn(2, 16, OBS, generator=g, dtype=torch.float64) * 2,
                             act=torch.rand(2, 16, ACT, generator=g, dtype=torch.float64) * 2 - 1,
                             rew=torch.randn(2, 16, generator=g, dtype=torch.float64),
                             term=torch.zeros(2, 16, dtype=torch.float64)))
        runs.append(td3)
    plain, comp = runs
    start = make_actor("ilc-san", OBS, ACT, seeds=seeds, **options).double()
    assert not torch.equal(plain.actor.intra.weight, start.intra.weight)
    for net in ("actor", "actor_target", "critic"):
        for p, q in zip(getattr(plain, net).parameters(), getattr(comp, net).parameters(), strict=True):
            torch.testing.assert_close(q, p, rtol=1e-10, atol=1e-12)


def test_compiled_forward_equals_plain():
    actor = make_actor("ilc-san", OBS, ACT, seeds=(0, 1), **SMALL).double()
    obs = torch.randn(2, 6, OBS, dtype=torch.float64)
    compiled = torch.compile(actor.forward_with_stats, dynamic=False)
    with torch.no_grad():
        (a, rates), (b, rates_c) = actor.forward_with_stats(obs), compiled(obs)
    torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-12)
    assert rates.keys() == rates_c.keys() >= {"input", "hidden1", "output", "output_fed_back"}
    for k in rates:
        assert torch.equal(rates[k], rates_c[k]), k


# ----- energy -------------------------------------------------------------------------------------
TINY = {"hidden_sizes": [3], "pop_size": 2, "out_pop_size": 2}  # 2 obs dims, 1 action: 4 -> 3 -> 2


def test_energy_by_hand_no_mac_but_the_encoders():
    actor = make_actor("ilc-san", 2, 1, **TINY)
    ops = actor_ops(actor, {"input": 0.4, "hidden1": 0.2, "output": 0.5, "output_fed_back": 0.25})
    # input: 0.4 * 4 * 5 = 8 spikes * 3 = 24 AC; hidden1: 0.2 * 3 * 5 = 3 spikes * 2 = 6 AC
    # intra: 0.25 * 2 neurons * 4 fed-back steps = 2 spikes * fan-out 2 = 4 AC
    # readout: 0.5 * 2 * 5 = 5 output spikes, one AC each into the integrator
    assert (ops["synaptic_ac"], ops["intra_ac"], ops["decoder_ac"]) == pytest.approx((30.0, 4.0, 5.0))
    assert (ops["encoder_mac"], ops["synaptic_mac"], ops["decoder_mac"], ops["mac"]) == (4.0, 0.0, 0.0, 4.0)
    assert ops["ac"] == pytest.approx(39.0)
    assert ops["energy_pj"] == pytest.approx(39 * E_AC_PJ + 4 * E_MAC_PJ)
    lateral = actor_ops(make_actor("ilc-san", 2, 1, connections="lateral", **TINY),
                        {"input": 0.4, "hidden1": 0.2, "output": 0.5, "output_fed_back": 0.25})
    assert lateral["intra_ac"] == pytest.approx(2.0)  # fan-out J - 1 = 1
    rate = actor_ops(make_actor("ilc-san", 2, 1, connections="bias", readout="rate", **TINY),
                     {"input": 0.4, "hidden1": 0.2})
    assert (rate["intra_ac"], rate["decoder_ac"], rate["decoder_mac"]) == (0.0, 0.0, 2.0)
    with pytest.raises(UserError, match="needs the firing rates of output_fed_back"):
        actor_ops(actor, {"input": 0.4, "hidden1": 0.2, "output": 0.5})


def test_energy_counts_match_real_spikes():
    """The counts from forward_with_stats's rates equal the ACs counted on the spike trains of the
    step-by-step loop: spike-fed layers, fed-back output spikes, readout accumulates."""
    torch.manual_seed(0)
    actor = make_actor("ilc-san", 3, 2, hidden_sizes=[8, 6], pop_size=4, out_pop_size=3)
    obs = torch.randn(1, 1, 3)
    with torch.no_grad():
        _, stats = actor.forward_with_stats(obs)
        o = actor.input_spikes(actor.stimulation(obs))
        direct = o.sum().item() * actor.layers[0].out_features
        states, counts, o_out = [None] * 3, [0.0] * 3, None
        for t in range(actor.timesteps):
            x = o[:, t]
            for i, (layer, neuron) in enumerate(zip(actor.layers, actor.neurons, strict=True)):
                syn = layer(x)
                if i == 2:
                    syn = syn + actor.intra.current(torch.zeros_like(syn) if o_out is None else o_out)
                    if o_out is not None:
                        direct += o_out.sum().item() * 3  # each fed-back spike reaches its 3 neurons
                if states[i] is None:
                    states[i] = neuron.initial_state(syn)
                x, states[i] = neuron.step(syn, states[i])
                counts[i] += x.sum().item()
            o_out = x
    direct += counts[0] * 6 + counts[1] * 6 + counts[2]  # layers 2, 3 and the readout
    assert counts[2] > 0
    ops = actor_ops(actor, {name: value.mean().item() for name, value in stats.items()})
    assert ops["ac"] == pytest.approx(direct) and ops["mac"] == 3 * 4


def test_energy_table_of_an_ilc_san_run(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"env": "Hopper-v5", "actor": "ilc-san", "actor_options": TINY,
                                                 "seeds": [0], "obs_dim": 2, "act_dim": 1}))
    with (run / "firing_rates.csv").open("w", newline="") as f:
        csv.writer(f).writerows([("seed", "step", "layer", "rate"), (0, 100, "input", 0.4), (0, 100, "hidden1", 0.2),
                                 (0, 100, "output", 0.5), (0, 100, "output_fed_back", 0.25)])
    (row,) = energy_table(run)
    assert (row["mac"], row["encoder_mac"], row["ac"], row["rate_output_fed_back"]) == (4.0, 4.0, 39.0, 0.25)
    assert list(row) == list(energy.TABLE_FIELDS)
    parser = argparse.ArgumentParser()
    energy.add_parser(parser.add_subparsers())
    args = parser.parse_args(["energy", str(run)])
    assert args.func(args) == 0
    header, line = capsys.readouterr().out.strip().splitlines()
    assert "of which encoder" in header and line.split()[2:5] == ["39", "4", "4"]


# ----- training flags -----------------------------------------------------------------------------
def test_flags_reach_the_actor_and_are_checked():
    cfg = TrainConfig(actor="ilc-san", connections="no-self", readout="mean", neuron="dn")
    cfg.validate()
    assert cfg.actor_options() == {"connections": "no-self", "readout": "mean", "neuron": "dn"}
    for bad, message in ((dict(actor="dan", readout="last"), "--readout apply to spiking actors"),
                         (dict(actor="pop-dan", connections="intra"), "not to pop-dan"),
                         (dict(actor="ilc-san", connections="full"), "unknown --connections 'full'"),
                         (dict(actor="ilc-san", readout="max"), "unknown --readout 'max'")):
        with pytest.raises(UserError, match=message):
            TrainConfig(**bad).validate()
    assert "ilc-san" in ACTORS


def test_short_training_run(tmp_path):
    """`mdcsan train --actor ilc-san` with an ablation and the DN neuron, end to end: config,
    firing rates with the fed-back output, a policy that rebuilds the same actor."""
    run_dir = tmp_path / "run"
    assert main(["train", "--run-dir", str(run_dir), "--env", "Pendulum-v1", "--actor", "ilc-san", "--seeds", "0", "1",
                 "--neuron", "dn", "--connections", "lateral", "--readout", "signed-max", "--total-steps", "40",
                 "--start-steps", "20", "--eval-every", "40", "--eval-episodes", "1", "--batch-size", "8",
                 "--buffer-size", "100", "--log-every", "20", "--no-progress", "--no-fused"]) == 0
    config = json.loads((run_dir / "config.json").read_text())
    assert (config["connections"], config["readout"]) == ("lateral", "signed-max")
    opts = config["actor_options"]
    assert (opts["connections"], opts["readout"], opts["neuron"], opts["coding"]) == \
        ("lateral", "signed-max", "dn", "pop-det")
    with (run_dir / "firing_rates.csv").open() as f:
        layers = {r["layer"] for r in csv.DictReader(f)}
    assert layers == {"input", "hidden1", "hidden2", "output", "output_fed_back"}
    policy = mdcsan.load_policy(run_dir, seed=1)
    assert policy.actor.name == "ilc-san" and policy.actor.intra.kind == "lateral"
    assert policy.act([0.1, 0.2, 0.3]).shape == (1,)
    assert energy_table(run_dir)[0]["synaptic_mac"] == 0.0
