"""Population encoder, input codings and group decoder (paper Eqs. 1-5, Algorithm 1)."""

import math

import numpy as np
import pytest
import torch

from mdcsan.coding import CODINGS, GroupDecoder, PopEncoder, check_coding, poisson_probability, spike_trains
from mdcsan.ensemble import seed_generators


def test_encoder_initialisation_and_activity():
    enc = PopEncoder(2, 3, pop_size=10)
    np.testing.assert_allclose(enc.mu[0, 0].detach().numpy(), np.linspace(-3, 3, 10), atol=1e-6)
    np.testing.assert_allclose(enc.sigma.detach().numpy(), math.sqrt(0.15), rtol=1e-6)
    s = torch.tensor([[[0.0, 1.0, -3.0]], [[3.0, 0.5, 0.2]]])
    a = enc(s)
    assert a.shape == (2, 1, 30)
    mu = np.linspace(-3, 3, 10)
    expected = np.exp(-((1.0 - mu) ** 2) / (2 * 0.15))
    np.testing.assert_allclose(a[0, 0, 10:20].detach().numpy(), expected, rtol=1e-5)
    assert a[0, 0, 20].item() == pytest.approx(1.0)  # s = -3 sits on the first centre


def test_pop_det_spike_count_follows_pseudo_voltage():
    a = torch.tensor([[[0.0, 0.2, 0.35, 0.5, 0.999, 1.0]]])
    spikes = spike_trains(a, "pop-det", 5, det_threshold=0.999)
    counts = spikes.sum(dim=1)[0, 0].numpy()
    # P after t steps is t*a minus the spikes already emitted: count = #{t : t*a - k*th > th}
    expected = []
    for x in a[0, 0].tolist():
        p, c, x, th = np.float32(0), 0, np.float32(x), np.float32(0.999)
        for _ in range(5):
            p = np.float32(p + x)
            if p > th:
                c += 1
                p = np.float32(p - th)
        expected.append(c)
    np.testing.assert_array_equal(counts, expected)
    assert expected == [0, 1, 1, 2, 4, 5]
    # with threshold 1: exactly floor(T * a) spikes while no rounding hits the threshold
    a2 = torch.tensor([[[0.1, 0.3, 0.7]]])
    np.testing.assert_array_equal(spike_trains(a2, "pop-det", 9).sum(1)[0, 0].numpy(), [0, 2, 6])


@pytest.mark.parametrize("coding", ["pop-uni", "pop-poi", "poi"])
def test_stochastic_codings_fire_with_probability_a(coding):
    a = torch.linspace(0, 1, 11).view(1, 1, 11).expand(1, 4000, 11).contiguous()
    g = torch.Generator().manual_seed(0)
    rate = spike_trains(a, coding, 5, generator=g).mean(dim=(0, 1, 2))
    np.testing.assert_allclose(rate.numpy(), np.linspace(0, 1, 11), atol=0.015)


def test_poisson_probability_map():
    s = torch.tensor([-4.0, -3.0, 0.0, 1.5, 3.0, 5.0])
    np.testing.assert_allclose(poisson_probability(s).numpy(), [0, 0, 0.5, 0.75, 1, 1])


@pytest.mark.parametrize("coding", ["pop-det", "pop-uni", "pop-poi"])
def test_straight_through_gradient_to_encoder(coding):
    enc = PopEncoder(1, 2, pop_size=4)
    s = torch.tensor([[[0.3, -0.7]]])
    spikes = spike_trains(enc(s), coding, 5, generator=torch.Generator().manual_seed(0))
    assert set(spikes.detach().unique().tolist()) <= {0.0, 1.0}
    spikes.sum().backward()
    assert enc.mu.grad.abs().sum() > 0 and enc.sigma.grad.abs().sum() > 0
    # dI_t/dA = 1 per step: the gradient equals T * dA/dmu
    enc2 = PopEncoder(1, 2, pop_size=4)
    (5 * enc2(s)).sum().backward()
    torch.testing.assert_close(enc.mu.grad, enc2.mu.grad)


def test_group_decoder():
    gens = seed_generators([0, 1], "actor")
    dec = GroupDecoder(3, 4, gens)
    assert dec.weight.shape == (2, 3, 4) and dec.bias.shape == (2, 1, 3)
    fr = torch.rand(2, 5, 12)
    out = dec(fr)
    w, b = dec.weight.detach(), dec.bias.detach()
    for e in range(2):
        for m in range(3):
            ref = fr[e, :, 4 * m:4 * m + 4] @ w[e, m] + b[e, 0, m]
            torch.testing.assert_close(out[e, :, m].detach(), ref)
    assert dec.weight.abs().max() <= 0.5  # U(-1/sqrt(J), 1/sqrt(J))


def test_unknown_coding():
    with pytest.raises(ValueError, match="pop, pop-det, pop-uni, pop-poi, poi"):
        check_coding("rate")
    assert len(CODINGS) == 5
