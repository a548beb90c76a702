"""The acting step of training: the compiled fast path against the plain one."""

import pytest
import torch

from mdcsan.actors import make_actor
from mdcsan.collect import SATURATED, ActingStep
from mdcsan.replay import RunningNorm

OBS, ACT, SEEDS = 6, 2, (0, 1, 2)


def _norm(mode: str = "clip") -> RunningNorm:
    norm = RunningNorm(len(SEEDS), OBS, mode=mode)
    g = torch.Generator().manual_seed(1)
    for _ in range(20):
        norm.update(torch.randn(len(SEEDS), OBS, generator=g, dtype=torch.float64) * 2 + 1)
    return norm


@pytest.mark.parametrize("mode", ["clip", "running", "none"])
def test_statistics_given_as_inputs_normalize_as_the_held_ones(mode):
    norm = _norm(mode)
    raw = torch.randn(len(SEEDS), OBS) * 8
    held = norm.normalize_counting_clipped(raw)
    given = norm.normalize_counting_clipped(raw, norm.scale(norm.stats()))
    assert torch.equal(held[0], given[0]) and torch.equal(held[1], given[1])
    assert held[1].sum() > 0  # some components lie 3 standard deviations out


@pytest.mark.parametrize("name, neuron", [("mdc-san", "dn"), ("mdc-san", "lif"), ("dan", None)])
def test_compiled_acting_step_equals_plain(name, neuron):
    """Training acts through the compiled step in long runs: its actions, saturation, clipped
    fraction and output firing rate equal the plain step's, which is the actor's forward pass on
    the normalised observations."""
    options = {"neuron": neuron, "hidden_sizes": (16, 16)} if neuron else {"hidden_sizes": (16, 16)}
    actor = make_actor(name, OBS, ACT, seeds=SEEDS, **options)
    norm = _norm()

    def behaviour(obs):  # TD3's and DDPG's: the actor's action, nothing else for exploration
        return (*actor.forward_with_stats(obs), ())

    plain = ActingStep(behaviour, norm, compiled=False, device_type="cpu")
    compiled = ActingStep(behaviour, norm, compiled=True, device_type="cpu")
    for scale in (1.0, 8.0):
        raw = torch.randn(len(SEEDS), OBS, generator=torch.Generator().manual_seed(int(scale))) * scale
        (a, diag, _), (b, diag_c, _) = plain(raw), compiled(raw)
        with torch.no_grad():
            expected, stats = actor.forward_with_stats(norm.normalize(raw).unsqueeze(1))
        torch.testing.assert_close(a, expected[:, 0], rtol=0, atol=0)
        torch.testing.assert_close(b, a, rtol=1e-6, atol=1e-6)
        assert a.shape == (len(SEEDS), ACT)
        assert diag.keys() == diag_c.keys() == ({"obs_clipped", "act_saturated", "fr_output"} if neuron
                                                else {"obs_clipped", "act_saturated"})
        torch.testing.assert_close(diag["act_saturated"], (a.abs() > SATURATED).float().mean(dim=1))
        for k in diag:
            assert diag[k].shape == (len(SEEDS),)
            torch.testing.assert_close(diag_c[k], diag[k], rtol=1e-6, atol=1e-6)
        if neuron:
            assert torch.equal(diag["fr_output"], stats["output"][:, 0])
    raw = torch.ones(len(SEEDS), OBS)
    before = compiled(raw)[0]
    norm.update(torch.full((len(SEEDS), OBS), 50.0, dtype=torch.float64))  # the statistics move: read anew
    after = compiled(raw)[0]
    torch.testing.assert_close(after, plain(raw)[0], rtol=1e-6, atol=1e-6)
    assert not torch.equal(after, before)
