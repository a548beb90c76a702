"""The paper's actors: shapes, bounds, parameter counts, seeds, gradients, the fast paths."""

import pytest
import torch

from mdcsan.actors import ACTORS, POP_OUTPUTS, make_actor, select_member
from mdcsan.coding import CODINGS

OBS, ACT = 11, 3


def n_params(actor):
    return sum(p.numel() for p in actor.parameters())


@pytest.mark.parametrize("name", list(ACTORS))
def test_shapes_and_bounds(name):
    actor = make_actor(name, OBS, ACT, act_limit=2.0, seeds=(0, 1))
    obs = torch.randn(2, 6, OBS) * 3
    act = actor(obs)
    assert act.shape == (2, 6, ACT)
    assert act.abs().max() <= 2.0


def test_sizes_follow_design():
    # docs/design.md, 'Actors and critics': hidden 256, 256; J = 10 per state dim; M * 10 output neurons
    dan = make_actor("dan", OBS, ACT)
    assert n_params(dan) == (OBS * 256 + 256) + (256 * 256 + 256) + (256 * ACT + ACT)
    san = make_actor("mdc-san", OBS, ACT)
    enc = 2 * OBS * 10
    layers = (OBS * 10 * 256 + 256) + (256 * 256 + 256) + (256 * ACT * 10 + ACT * 10)
    assert n_params(san) == enc + layers + (ACT * 10 + ACT)
    assert san.timesteps == 5
    assert make_actor("pop-dan", OBS, ACT).default_lr == 1e-3 and san.default_lr == 1e-4


@pytest.mark.parametrize("obs_dim,act_dim", [(11, 3), (105, 8), (17, 6)])
@pytest.mark.parametrize("pop_output", list(POP_OUTPUTS))
def test_pop_dan_has_exactly_mdc_san_parameters(obs_dim, act_dim, pop_output):
    pop_dan = make_actor("pop-dan", obs_dim, act_dim, pop_output=pop_output)
    assert n_params(pop_dan) == n_params(make_actor("mdc-san", obs_dim, act_dim))


@pytest.mark.parametrize("pop_output,low,high", [("linear", -float("inf"), float("inf")), ("relu", 0.0, float("inf")),
                                                 ("sigmoid", 0.0, 1.0)])
def test_pop_dan_output_units_are_what_the_group_decoder_reads(pop_output, low, high):
    """The readings of Pop-DAN's output populations: the decoder reads linear units, ReLU units
    (never negative, as firing rates) or sigmoid units (in [0, 1], as firing rates); the action is
    act_limit * tanh of the decoder's weighted sum of them, a_m = w_m . u_m + b_m."""
    actor = make_actor("pop-dan", OBS, ACT, act_limit=2.0, seeds=(0, 1), pop_output=pop_output)
    read = []
    actor.decoder.register_forward_hook(lambda m, i, o: read.append(i[0]))
    obs = torch.randn(2, 64, OBS) * 3
    act = actor(obs)
    units = read[0]
    assert units.shape == (2, 64, ACT * 10)
    assert units.min() >= low and units.max() <= high
    raw = actor.mlp(actor.encoder(obs))
    assert (raw < 0).any()  # the units' nonlinearity is what bounds them, not the layer below
    if pop_output == "linear":
        assert torch.equal(units, raw)
    groups = units.reshape(2, 64, ACT, 10)
    z = (groups * actor.decoder.weight.unsqueeze(1)).sum(-1) + actor.decoder.bias
    torch.testing.assert_close(act, 2.0 * torch.tanh(z))
    assert actor.pre_action(obs)[0].shape == (2, 64, ACT)


@pytest.mark.parametrize("name,options", [("dan", {}), ("pop-dan", {}), ("pop-dan", {"pop_output": "relu"}),
                                          ("mdc-san", {}), ("lif-san", {}), ("mdc-san", {"neuron": "dn-learnable"})])
def test_member_k_equals_one_seed_actor(name, options):
    many = make_actor(name, OBS, ACT, seeds=(4, 7, 9), **options)
    obs = torch.randn(3, 5, OBS)
    out = many(obs)
    for k, seed in enumerate((4, 7, 9)):
        one = make_actor(name, OBS, ACT, seeds=(seed,), **options)
        for (n1, p1), (n2, p2) in zip(one.named_parameters(), many.named_parameters(), strict=True):
            assert n1 == n2
            assert torch.equal(p1[0], p2[k]), n1
        assert torch.equal(one(obs[k:k + 1])[0], out[k])
        sel = select_member(many, k)
        assert torch.equal(sel(obs[k:k + 1])[0], out[k])
    assert not torch.equal(out[0], out[1])


@pytest.mark.parametrize("coding", CODINGS)
@pytest.mark.parametrize("neuron", ["dn", "lif", "dn-learnable"])
def test_layer_major_forward_equals_algorithm_1(coding, neuron):
    actor = make_actor("mdc-san", OBS, ACT, seeds=(0, 1), coding=coding, neuron=neuron)
    obs = torch.randn(2, 8, OBS)
    fast = actor.forward_with_stats(obs, generator=torch.Generator().manual_seed(3))[0]
    plain = actor.forward_stepwise(obs, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("neuron", ["dn", "lif", "dn-learnable"])
def test_compiled_forward_equals_plain(neuron):
    """Acting and evaluation in long runs call the whole forward pass compiled by TorchInductor
    (neuron chains fused): actions and firing rates equal the plain forward pass (float64)."""
    actor = make_actor("mdc-san", OBS, ACT, seeds=(0, 1), neuron=neuron, hidden_sizes=(16, 16)).double()
    obs = torch.randn(2, 6, OBS, dtype=torch.float64)
    compiled = torch.compile(actor.forward_with_stats, dynamic=False)
    with torch.no_grad():
        (a, rates), (b, rates_c) = actor.forward_with_stats(obs), compiled(obs)
    torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-12)
    assert rates.keys() == rates_c.keys() and rates["hidden1"].sum() > 0
    for k in rates:
        assert torch.equal(rates[k], rates_c[k]), k


def test_pop_coding_computes_layer_one_once():
    actor = make_actor("mdc-san", OBS, ACT)
    calls = []
    actor.layers[0].register_forward_hook(lambda m, i, o: calls.append(i[0].shape))
    actor(torch.randn(1, 4, OBS))
    assert calls == [torch.Size([1, 4, OBS * 10])]
    calls.clear()
    actor.forward_stepwise(torch.randn(1, 4, OBS))
    assert len(calls) == 5


@pytest.mark.parametrize("name,options", [("dan", {}), ("pop-dan", {}), ("mdc-san", {}), ("lif-san", {}),
                                          *[("pop-dan", {"pop_output": o}) for o in ("relu", "sigmoid")],
                                          *[("mdc-san", {"coding": c}) for c in CODINGS[1:]],
                                          ("mdc-san", {"neuron": "dn-learnable"})])
def test_gradients_reach_every_parameter(name, options):
    torch.manual_seed(0)
    actor = make_actor(name, OBS, ACT, seeds=(0, 1), **options)
    obs = torch.randn(2, 64, OBS)
    actor(obs).pow(2).sum().backward()
    for n, p in actor.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, n
        assert (p.grad.flatten(1).abs().sum(1) > 0).all(), f"{n}: some seed got no gradient"
    if options.get("coding", "pop") != "poi" and name != "dan":
        assert actor.encoder.mu.grad.abs().sum() > 0 and actor.encoder.sigma.grad.abs().sum() > 0


def test_bad_input_names_allowed_values():
    with pytest.raises(ValueError, match="dan, pop-dan, mdc-san, lif-san"):
        make_actor("sac", OBS, ACT)
    with pytest.raises(ValueError, match="pop, pop-det"):
        make_actor("mdc-san", OBS, ACT, coding="rate")
    with pytest.raises(ValueError, match="dn, lif"):
        make_actor("mdc-san", OBS, ACT, neuron="izhikevich")
    with pytest.raises(ValueError, match="relu, linear, sigmoid"):
        make_actor("pop-dan", OBS, ACT, pop_output="tanh")
    with pytest.raises(ValueError, match="timestep"):
        make_actor("mdc-san", OBS, ACT, timestepz=4)
    actor = make_actor("mdc-san", OBS, ACT, seeds=(0, 1))
    with pytest.raises(ValueError, match=r"\[2, B, 11\]"):
        actor(torch.zeros(2, 4, 12))
    with pytest.raises(ValueError, match=r"\[2, B, 11\]"):
        actor(torch.zeros(4, 11))


def test_options_are_used():
    actor = make_actor("lif-san", OBS, ACT, timesteps=3, pop_size=4, out_pop_size=6, hidden_sizes=(32,),
                       coding="pop-det", det_threshold=0.999)
    assert actor.encoder.mu.shape == (1, OBS, 4)
    assert [layer.weight.shape[1:] for layer in actor.layers] == [(OBS * 4, 32), (32, ACT * 6)]
    assert actor.timesteps == 3 and actor.options["neuron"] == "lif"
    rebuilt = make_actor(actor.name, OBS, ACT, **actor.options)
    assert n_params(rebuilt) == n_params(actor)


def test_pop_output_flag_reaches_pop_dan_only():
    from mdcsan.config import TrainConfig
    from mdcsan.errors import UserError

    cfg = TrainConfig(actor="pop-dan", pop_output="relu")
    cfg.validate()
    assert cfg.actor_options() == {"pop_output": "relu"}
    for bad, message in ((dict(actor="dan", pop_output="relu"), "--pop-output applies to pop-dan, not to dan"),
                         (dict(actor="mdc-san", pop_output="relu"), "not to mdc-san"),
                         (dict(actor="pop-dan", pop_output="tanh"), "unknown --pop-output 'tanh'")):
        with pytest.raises(UserError, match=message):
            TrainConfig(**bad).validate()


@pytest.mark.parametrize("name", list(ACTORS))
def test_a_one_seed_actor_is_a_plain_module_of_b_by_obs_dim(name):
    """For use in one's own training code: a one-seed actor maps [B, obs_dim] to [B, act_dim], the
    same actions as its [1, B, obs_dim] call, and its gradients reach every parameter."""
    actor = make_actor(name, OBS, ACT, act_limit=2.0)
    obs = torch.randn(6, OBS)
    act = actor(obs)
    assert act.shape == (6, ACT) and act.abs().max() <= 2.0
    torch.manual_seed(1)
    a, rates = actor.forward_with_stats(obs)
    torch.manual_seed(1)
    b, rates_e = actor.forward_with_stats(obs.unsqueeze(0))
    assert torch.equal(a, b[0]) and all(torch.equal(rates[k], rates_e[k][0]) for k in rates_e)
    actor(obs).sum().backward()
    assert all(p.grad is not None for p in actor.parameters())
    two = make_actor(name, OBS, ACT, seeds=(0, 1))
    with pytest.raises(ValueError, match=r"\[2, B, 11\]"):
        two(obs)
