"""The neuron equations, pinned by hand-computed values (docs/design.md, 'Neurons'; the paper's Algorithm 1)."""

import numpy as np
import pytest
import torch

from mdcsan.ensemble import seed_generators
from mdcsan.neurons import LEARNABLE_THETA_INIT, THETA_STAR, DNState, LearnableDN, dn_step, simulate, spike


def test_lif_hand_computed():
    # x = 0.4, 0.4, 0.0: C = 0.4, 0.6, 0.3; V = 0.4, 0.75*0.4+0.6 = 0.9 (spike), then reset: 0.3
    out = simulate("lif", np.array([0.4, 0.4, 0.0]))
    np.testing.assert_allclose(out["current"], [0.4, 0.6, 0.3])
    np.testing.assert_allclose(out["v"], [0.4, 0.9, 0.3])
    np.testing.assert_array_equal(out["spikes"], [0, 1, 0])
    assert "u" not in out


def test_lif_parameters_are_used():
    out = simulate("lif", np.array([1.0, 0.0]), current_decay=0.2, voltage_decay=0.5, threshold=2.0)
    np.testing.assert_allclose(out["current"], [1.0, 0.2])
    np.testing.assert_allclose(out["v"], [1.0, 0.7])
    np.testing.assert_array_equal(out["spikes"], [0, 0])


def test_dn_hand_computed_with_spike_reset_and_u_jump():
    tv, tu, tr, ts = THETA_STAR
    x = [0.3, 0.3, 0.0]
    # step 1: C=0.3, V=0,U=0 -> dV = 0.3, dU = 0 -> V=0.3, U=0, no spike
    c1, v1, u1 = 0.3, 0.3, 0.0
    # step 2: C=0.45; dV = 0.09-0.3-0+0.45=0.24; dU = tv*0.3 -> V=0.54 (spike), U=0.3*tv
    c2 = 0.45
    dv = v1 * v1 - v1 - u1 + c2
    du = tv * v1 - tu * u1
    v2, u2 = v1 + dv, u1 + du
    # step 3: reset V to theta_r, U jumps by theta_s; C=0.225
    c3 = 0.225
    v3r, u3j = tr, u2 + ts
    dv = v3r * v3r - v3r - u3j + c3
    du = tv * v3r - tu * u3j
    v3, u3 = v3r + dv, u3j + du
    out = simulate("dn", np.array(x))
    np.testing.assert_allclose(out["current"], [c1, c2, c3])
    np.testing.assert_allclose(out["v"], [v1, v2, v3], rtol=1e-12)
    np.testing.assert_allclose(out["u"], [u1, u2, u3], rtol=1e-12)
    np.testing.assert_array_equal(out["spikes"], [0, 1, float(v3 > 0.5)])
    assert v2 > 0.5 and out["u"][2] != out["u"][1]


def test_simulate_shapes_and_custom_theta():
    x = np.random.default_rng(0).normal(size=(7, 4))
    out = simulate("dn", x, theta=(0.1, 0.2, 0.3, 0.4), threshold=0.6)
    assert set(out) == {"current", "v", "u", "spikes"}
    assert all(v.shape == (7, 4) for v in out.values())
    # the first step from zero state: V = C = x
    np.testing.assert_allclose(out["v"][0], x[0])


def test_simulate_bad_input():
    with pytest.raises(ValueError, match="'lif', 'dn'"):
        simulate("izh", np.zeros(3))
    with pytest.raises(ValueError, match="voltage_decay"):
        simulate("dn", np.zeros(3), voltage_decay=0.5)
    with pytest.raises(ValueError, match=r"\[T\] or \[T, N\]"):
        simulate("lif", np.zeros((2, 2, 2)))


def test_spike_pseudo_gradient_rectangular():
    v = torch.tensor([0.5 - 0.49, 0.5 + 0.49, 0.5 - 0.51, 0.5 + 0.51, 0.7], requires_grad=True)
    o = spike(v)
    np.testing.assert_array_equal(o.detach().numpy(), [0, 1, 0, 1, 1])
    o.sum().backward()
    np.testing.assert_array_equal(v.grad.numpy(), [1, 1, 0, 0, 1])


def test_spike_without_surrogate_same_spikes_no_gradient():
    """The hand-derived chains fire through ``surrogate=False``: the same spikes, no autograd path."""
    v = torch.linspace(-1, 2, 301, requires_grad=True)
    o = spike(v, 0.5, 0.5, surrogate=False)
    assert torch.equal(o, spike(v).detach()) and 0 < o.mean() < 1
    assert not o.requires_grad


def test_spike_threshold_and_window_configurable():
    v = torch.tensor([1.0, 1.15, 1.3], requires_grad=True)
    o = spike(v, threshold=1.1, window=0.1)
    np.testing.assert_array_equal(o.detach().numpy(), [0, 1, 1])
    o.sum().backward()
    np.testing.assert_array_equal(v.grad.numpy(), [0, 1, 0])


def test_learnable_dn_ranges_seeds_and_gradients():
    gens = seed_generators([0, 1], "actor")
    neuron = LearnableDN(50, gens)
    theta = neuron.theta_param.detach()
    assert theta.shape == (2, 4, 50)
    for i, (lo, hi) in enumerate(LEARNABLE_THETA_INIT.values()):
        assert theta[:, i].min() >= lo and theta[:, i].max() <= hi
    assert not torch.equal(theta[0], theta[1])
    one = LearnableDN(50, seed_generators([1], "actor"))
    torch.testing.assert_close(one.theta_param.detach()[0], theta[1], rtol=0, atol=0)
    x = torch.full((2, 3, 50), 0.4)
    state = neuron.initial_state(x)
    total = 0
    for _ in range(4):
        o, state = neuron.step(x, state)
        total = total + o.sum() + state.v.sum()
    total.backward()
    assert (neuron.theta_param.grad.abs().sum(dim=(0, 2)) > 0).all()


def test_dn_step_tensor_theta_matches_tuple():
    x = torch.randn(3, 5)
    z = torch.zeros_like(x)
    state = DNState(z, z, z, z)
    a, sa = dn_step(x, state, THETA_STAR)
    b, sb = dn_step(x, state, torch.tensor(THETA_STAR).view(4, 1, 1).expand(4, 3, 5))
    torch.testing.assert_close(sa.v, sb.v)
    torch.testing.assert_close(a, b)


@pytest.mark.parametrize("kind", ["dn", "lif", "dn-learnable"])
@pytest.mark.parametrize("constant", [True, False])
def test_hand_derived_backward_equals_autograd(kind, constant):
    """The training path's neuron chain (forward without autograd, hand-derived backward) gives
    the plain per-step autograd loop's spikes exactly and its gradients (input and learnable theta)
    to 1e-10 in float64, with spikes, resets and pseudo-gradient windows all exercised."""
    from mdcsan.neurons import DN, LIF, run_layer, run_layer_fast

    torch.manual_seed(0)
    make = {"dn": lambda: DN(), "lif": lambda: LIF(),
            "dn-learnable": lambda: LearnableDN(16, seed_generators([0, 1], "actor"))}
    shape = (2, 8, 16) if constant else (2, 5, 8, 16)
    syn = (torch.randn(*shape, dtype=torch.float64) * 0.6 + 0.3).requires_grad_(True)
    outs = []
    for fn in (run_layer, run_layer_fast):
        neuron = make[kind]().double()
        spikes = fn(neuron, syn, 5, constant)
        weights = torch.linspace(-1, 1, spikes.numel(), dtype=torch.float64).view_as(spikes)
        params = [syn, *neuron.parameters()]
        grads = torch.autograd.grad((spikes * weights).sum(), params)
        outs.append((spikes.detach(), grads))
    (s1, g1), (s2, g2) = outs
    assert 0 < s1.mean() < 1 and torch.equal(s1, s2)
    assert len(g1) == (2 if kind == "dn-learnable" else 1)
    for a, b in zip(g1, g2, strict=True):
        assert a.abs().sum() > 0
        torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-12)
