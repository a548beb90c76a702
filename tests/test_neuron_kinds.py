"""Neuron kinds as declarations: the surrogate gradients by hand, every fused chain equal to the
reference path (autograd over the kind's step function) with every surrogate, and the settings,
flags, checks and records that follow from what a kind declares (docs/design.md, 'Neuron kinds')."""

import argparse
import json
import math
from pathlib import Path

import pytest
import torch

from mdcsan.actors import default_options, make_actor, recorded_options
from mdcsan.analysis.prelearned import pooled_settings
from mdcsan.analysis.report import configuration_label
from mdcsan.config import TrainConfig, add_flags, changed_settings, given_settings, train_flags
from mdcsan.ensemble import seed_generators
from mdcsan.errors import UserError
from mdcsan.neurons import DN, LIF, NEURONS, SURROGATES, LearnableDN, make_surrogate, run_layer, run_layer_fast


@pytest.mark.parametrize("name, width, formula", [
    ("rect", 0.5, lambda x, w: float(abs(x) < w)),
    ("sigmoid", 4.0, lambda x, a: a * math.exp(-a * x) / (1 + math.exp(-a * x)) ** 2),
    ("atan", 2.0, lambda x, a: (a / 2) / (1 + (math.pi * a * x / 2) ** 2)),
])
def test_each_surrogate_is_its_formula_and_a_unit_step(name, width, formula):
    """dO/dV of the spikes at V_th = 0.5 is the surrogate's formula at V - V_th (docs/design.md);
    at its default width each integrates to 1 (the step it stands for) and peaks at 1."""
    surrogate = make_surrogate(name)
    assert surrogate.width == width and type(surrogate) is SURROGATES[name]
    x = torch.tensor([-0.7, -0.3, -0.05, 0.0, 0.1, 0.45, 0.6], dtype=torch.float64)
    v = (x + 0.5).requires_grad_(True)
    o = surrogate.spike(v, 0.5)
    assert torch.equal(o.detach(), (v > 0.5).double())
    (grad,) = torch.autograd.grad(o.sum(), v)
    torch.testing.assert_close(grad, torch.tensor([formula(float(t), width) for t in x], dtype=torch.float64),
                               rtol=1e-12, atol=1e-12)
    grid = torch.linspace(-200, 200, 4_000_001, dtype=torch.float64)
    area = torch.trapezoid(surrogate.grad(grid), grid).item()
    assert area == pytest.approx(1.0, abs=2e-3) and surrogate.grad(torch.zeros(1)).item() == pytest.approx(1.0)
    assert not surrogate.spike(v, 0.5, gradient=False).requires_grad


def test_a_surrogate_needs_a_known_name_and_a_positive_width():
    assert make_surrogate("atan", 3.0).width == 3.0
    with pytest.raises(ValueError, match="unknown surrogate 'tanh'; allowed: rect, sigmoid, atan"):
        make_surrogate("tanh")
    with pytest.raises(ValueError, match="must be positive"):
        make_surrogate("sigmoid", 0.0)


@pytest.mark.parametrize("surrogate", ["sigmoid", "atan"])
@pytest.mark.parametrize("kind", ["lif", "dn", "dn-learnable"])
def test_every_fused_chain_equals_the_reference_path_with_every_surrogate(kind, surrogate):
    """The fused chains' hand-derived backward passes use the surrogate's gradient as autograd over
    the step function does: spikes exactly, gradients (input, learnable theta) to float64 rounding.
    (The paper's rect: tests/test_neurons.py, tests/test_ilcsan.py.)"""
    torch.manual_seed(1)
    spikes_fn = make_surrogate(surrogate)
    make = {"dn": lambda: DN(surrogate=spikes_fn), "lif": lambda: LIF(surrogate=spikes_fn),
            "dn-learnable": lambda: LearnableDN(16, seed_generators([0, 1], "actor"), surrogate=spikes_fn)}
    assert NEURONS[kind].fused is not None
    syn = (torch.randn(2, 5, 8, 16, dtype=torch.float64) * 0.6 + 0.3).requires_grad_(True)
    outs = []
    for fn in (run_layer, run_layer_fast):
        neuron = make[kind]().double()
        spikes = fn(neuron, syn, 5, False)
        weights = torch.linspace(-1, 1, spikes.numel(), dtype=torch.float64).view_as(spikes)
        outs.append((spikes.detach(), torch.autograd.grad((spikes * weights).sum(), [syn, *neuron.parameters()])))
    (s1, g1), (s2, g2) = outs
    assert 0 < s1.mean() < 1 and torch.equal(s1, s2)
    for a, b in zip(g1, g2, strict=True):
        assert a.abs().sum() > 0
        torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-12)


def parse(argv):
    parser = argparse.ArgumentParser()
    add_flags(parser)
    return given_settings(parser.parse_args(argv))


def test_a_kinds_parameters_are_settings_flags_checks_and_actor_options():
    """--neuron-options takes the parameters the kind declares, converted to their types; other
    names, bad values and parameters of another kind are refused naming the setting; the flags a
    configuration gives parse back to it."""
    given = parse(["--actor", "lif-san", "--neuron-options", "voltage_decay=0.8", "current_decay=0.25",
                   "--surrogate", "atan", "--surrogate-width", "3"])
    cfg = TrainConfig(**given)
    cfg.validate()
    assert cfg.neuron_options == {"voltage_decay": 0.8, "current_decay": 0.25}
    assert parse(train_flags(cfg)) == {**given, "env": "Hopper-v5", "seeds": [0], "total_steps": 1_000_000,
                                       "device": "cpu"}
    actor = make_actor("lif-san", 3, 1, **cfg.actor_options())
    assert (actor.neurons[0].voltage_decay, actor.neurons[0].current_decay) == (0.8, 0.25)
    assert (actor.options["surrogate"], actor.options["surrogate_width"]) == ("atan", 3.0)
    assert parse(["--neuron", "dn", "--neuron-options", "theta=-0.1,0.5,0,0.1"])["neuron_options"] == \
        {"theta": [-0.1, 0.5, 0, 0.1]}
    for settings, message in (
            ({"neuron": "dn", "neuron_options": {"voltage_decay": 0.8}},
             "--neuron-options: neuron dn takes no voltage_decay; its parameters: current_decay, theta"),
            ({"neuron": "lif", "neuron_options": {"voltage_decay": "fast"}}, "voltage_decay must be a number"),
            ({"neuron": "lif", "neuron_options": {"current_decay": 1.5}}, r"current_decay must lie in \[0, 1\]"),
            ({"neuron": "dn", "neuron_options": {"theta": [0.1, 0.2]}}, "theta must be 4 numbers"),
            ({"neuron": "izhikevich"}, "--neuron: unknown neuron 'izhikevich'; allowed: dn, lif"),
            ({"neuron": "dn", "dn_theta": "theta.json", "neuron_options": {"theta": [0, 0, 0, 0]}},
             "--dn-theta and theta in --neuron-options both give theta"),
            ({"neuron": "lif", "dn_theta": "theta.json"},
             "--dn-theta gives the dynamic neurons' theta; lif neurons have none: leave it out, or train --neuron dn"),
            ({"actor": "lif-san", "dn_theta": "theta.json"}, "lif neurons have none"),
            ({"surrogate": "tanh"}, "unknown --surrogate 'tanh'; choose one of: rect, sigmoid, atan"),
            ({"surrogate_width": -1.0}, "--surrogate-width must be a positive number"),
            ({"actor": "dan", "neuron_options": {"current_decay": 0.4}}, "apply to spiking actors")):
        with pytest.raises(UserError, match=message):
            TrainConfig(**settings).validate()


def test_help_lists_each_kinds_parameters_with_their_defaults():
    parser = argparse.ArgumentParser()
    add_flags(parser, ["neuron", "neuron_options", "surrogate", "surrogate_width"])
    text = " ".join(parser.format_help().split())
    assert "current_decay (dn, lif, dn-learnable): d_c, the synaptic current's decay per step, default 0.5;" in text
    assert "theta (dn): (theta_v, theta_u, theta_r, theta_s), one for every neuron, default -0.172,0.529,0.021,0.132" \
        in text and "voltage_decay (lif): d_v" in text
    assert "rect (the window w 0.5), sigmoid (the slope alpha 4), atan (the slope alpha 2)" in text


def test_a_resume_compares_what_the_actor_gets():
    """A setting left to the actor's default matches its value given; a changed surrogate does not."""
    stored = TrainConfig(actor="lif-san")
    assert changed_settings(stored, TrainConfig(actor="lif-san", surrogate="rect", surrogate_width=0.5,
                                                neuron_options={"voltage_decay": 0.75})) == []
    assert changed_settings(stored, TrainConfig(actor="lif-san", surrogate="sigmoid")) == ["surrogate"]
    assert changed_settings(TrainConfig(surrogate="sigmoid"), TrainConfig(surrogate="sigmoid", surrogate_width=4.0)) \
        == []
    assert changed_settings(stored, TrainConfig(actor="lif-san", neuron_options={"voltage_decay": 0.7})) == \
        ["neuron_options"]


def test_a_record_from_before_kinds_declared_their_parameters_reads_as_today():
    """Records of spiking actors held every built-in neuron's parameters and ``window`` for the
    surrogate's width: read, a kind keeps its own, the surrogate is the rect it was, and the actor
    they rebuild is labelled as the default one."""
    old = {"coding": "pop", "neuron": "dn", "timesteps": 5, "pop_size": 10, "out_pop_size": 10,
           "hidden_sizes": [256, 256], "threshold": 0.5, "window": 0.5, "current_decay": 0.5, "voltage_decay": 0.75,
           "theta": [-0.172, 0.529, 0.021, 0.132], "det_threshold": 1.0, "sigma_init": math.sqrt(0.15),
           "mu_range": [-3.0, 3.0], "connections": "none", "readout": "rate", "readout_decay": 1.0}
    read = recorded_options("mdc-san", old)
    assert "voltage_decay" not in read and "window" not in read and read["surrogate_width"] == 0.5
    assert make_actor("mdc-san", 3, 1, **read).options == {**read, "surrogate": "rect"}
    assert configuration_label("mdc-san", read) == "mdc-san"
    lif = recorded_options("lif-san", {**old, "neuron": "lif"})
    assert "theta" not in lif and lif["voltage_decay"] == 0.75
    assert configuration_label("mdc-san", {**lif}) == "mdc-san (neuron=lif)"
    assert set(default_options("lif-san")) == set(make_actor("lif-san", 3, 1).options)


def test_a_pre_learning_recorded_before_pools_with_one_recorded_today():
    """`mdcsan prelearn --cluster` pools run folders whose settings agree: a committed Fig. 5 block,
    recorded before kinds declared their parameters, agrees with the same run recorded today."""
    path = Path(__file__).parents[1] / "results" / "paper-main-300k" / \
        "AntNoContactForces-v5_mdc-san_pop_dn-learnable_seeds0-2" / "config.json"
    old = json.loads(path.read_text())
    today = {**old, "surrogate": None, "surrogate_width": None, "neuron_options": {},
             "actor_options": make_actor("mdc-san", old["obs_dim"], old["act_dim"], neuron="dn-learnable").options}
    assert "window" in old["actor_options"] and "surrogate" in today["actor_options"]
    assert pooled_settings(old) == pooled_settings(today)
