"""The algorithms beside TD3 (``mdcsan.algorithms``): each one's update of E seeds is E one-seed
updates to the bit; DDPG and SAC compute what Stable-Baselines3's do (the losses written out here
directly); SAC's log-probability is the squashed Gaussian's of torch.distributions; every actor
runs under SAC with either log-std head, and its mean action is the actor's own."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from torch.distributions import Normal, TanhTransform, TransformedDistribution

from mdcsan.actors import ACTORS, make_actor
from mdcsan.algorithms import ALGORITHMS, DDPG, SAC, TD3, SACConfig, SquashedGaussian, TD3Config
from mdcsan.algorithms.sac import LOG_STD_MAX, LOG_STD_MIN, squashed_log_prob
from mdcsan.critics import Critics
from mdcsan.replay import Batch, RunningNorm

OBS, ACT, B = 8, 2, 16
#: Small networks: two hidden layers of 16 for dan and the critics, one of 16 for the population
#: actors. Every parameter holds a multiple of 16 numbers per seed, or fewer than 8 for all seeds:
#: the fused Adam kernel runs the first multiple of its vector width (8 or 16 floats) of a tensor
#: vectorised and the rest one by one, which rounds the second moment differently in its last bit,
#: so a member would otherwise be computed vectorised in one tensor and one by one in the other.
SMALL = {"dan": {"hidden_sizes": (16, 16)}}
POPULATION = {"hidden_sizes": (16,), "pop_size": 2, "out_pop_size": 8}
SPIKING = {**POPULATION, "timesteps": 3}


def small_actor(name: str, seeds: tuple[int, ...]):
    options = SMALL.get(name, POPULATION if name == "pop-dan" else SPIKING)
    return make_actor(name, OBS, ACT, seeds=seeds, **options)


def norm_of(seeds: tuple[int, ...]) -> RunningNorm:
    """Observation statistics whose member k is seed k's of one set for seeds 0, 1, 2."""
    x = torch.randn(3, OBS, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    norm = RunningNorm(len(seeds), OBS)
    norm.update(x[list(seeds)])
    return norm


def build(algo: str, actor_name: str, seeds: tuple[int, ...], log_std: str = "spiking"):
    actor = small_actor(actor_name, seeds)
    if algo == "sac":
        return SAC(SquashedGaussian(actor, log_std), Critics(OBS, ACT, seeds, hidden_sizes=(16, 16)), norm_of(seeds),
                   SACConfig(actor_lr=1e-3, target_entropy=-ACT))
    critic = Critics(OBS, ACT, seeds, hidden_sizes=(16, 16), n_critics=1 if algo == "ddpg" else 2)
    config = (TD3Config(actor_lr=1e-3, policy_delay=1) if algo == "td3" else
              TD3Config(actor_lr=1e-3, policy_noise=0.0, noise_clip=0.0, policy_delay=1))
    return ALGORITHMS[algo](actor, critic, norm_of(seeds), config)


def batch(e: int, seed: int) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(obs=torch.randn(e, B, OBS, generator=g), next_obs=torch.randn(e, B, OBS, generator=g),
                 act=torch.rand(e, B, ACT, generator=g) * 2 - 1, rew=torch.randn(e, B, generator=g),
                 term=(torch.rand(e, B, generator=g) < 0.2).float())


def noise(algo: str, e: int, seed: int):
    g = torch.Generator().manual_seed(100 + seed)
    eps = torch.randn(e, B, ACT, generator=g), torch.randn(e, B, ACT, generator=g)
    return eps if algo == "sac" else eps[0]


def member(x, k: int):
    return tuple(v[k:k + 1] for v in x) if isinstance(x, tuple) else x[k:k + 1]


def everything(algorithm) -> list[torch.Tensor]:
    """Every trained tensor and optimiser moment of an algorithm, seed axis first."""
    nets = [algorithm.actor, algorithm.critic, algorithm.critic_target]
    nets += [algorithm.policy.log_std] if isinstance(algorithm, SAC) else [algorithm.actor_target]
    tensors = [p for net in nets for p in net.parameters()]
    if isinstance(algorithm, SAC):
        tensors.append(algorithm.log_ent_coef)
    opts = [algorithm.actor_opt, algorithm.critic_opt]
    return tensors + [s[k] for opt in opts for s in opt.state.values() for k in ("exp_avg", "exp_avg_sq")]


def critic_member(t: torch.Tensor, k: int, e: int, critics: int) -> torch.Tensor:
    """Seed k's rows of a critic tensor (member i * E + k of critic i), or of any other tensor."""
    if t.shape[0] == e * critics and critics > 1:
        return t[[i * e + k for i in range(critics)]]
    return t[k:k + 1]


@pytest.mark.parametrize("algo, actor, log_std", [
    ("td3", "dan", None), ("ddpg", "dan", None), ("ddpg", "mdc-san", None), ("sac", "dan", "spiking"),
    ("sac", "mdc-san", "spiking"), ("sac", "lif-san", "popsan")])
def test_an_update_of_three_seeds_is_three_one_seed_updates_to_the_bit(algo, actor, log_std):
    """Seeds are a batch dimension: three updates of a three-seed algorithm move every parameter,
    target, optimiser moment (and SAC's entropy coefficients) exactly as three one-seed
    algorithms of the same seeds, given each its seed's batch and noise, and report their
    metrics."""
    seeds = (0, 1, 2)
    together = build(algo, actor, seeds, log_std or "spiking")
    alone = [build(algo, actor, (s,), log_std or "spiking") for s in seeds]
    for u in range(3):
        x, eps = batch(3, u), noise(algo, 3, u)
        metrics = together.update(x, eps)
        for k, one in enumerate(alone):
            own = one.update(Batch(*member(tuple(x), k)), member(eps, k))
            assert own.keys() == metrics.keys()
            for name, value in own.items():
                assert torch.equal(metrics[name][k:k + 1], value), (u, name)
    critics = together.critic.n_critics
    for k, one in enumerate(alone):
        for t, s in zip(everything(together), everything(one), strict=True):
            assert torch.equal(critic_member(t, k, 3, critics), s)
    start = small_actor(actor, seeds)
    assert any(not torch.equal(p, q) for p, q in zip(together.actor.parameters(), start.parameters(), strict=True))


def test_sac_log_prob_with_the_tanh_correction_is_the_squashed_gaussians():
    """``squashed_log_prob`` is torch.distributions' log-density of ``tanh(N(mu, std))`` at the
    sampled action, far into tanh's tails too, where ``log(1 - a^2)`` cannot be computed from
    ``a`` in float32."""
    g = torch.Generator().manual_seed(0)
    mu = torch.randn(2, 64, 3, generator=g, dtype=torch.float64) * 3
    log_std = torch.rand(2, 64, 3, generator=g, dtype=torch.float64) * 3 - 2
    eps = torch.randn(2, 64, 3, generator=g, dtype=torch.float64)
    u = mu + log_std.exp() * eps
    ours = squashed_log_prob(u, eps, log_std)
    gaussian = Normal(mu, log_std.exp())
    direct = (gaussian.log_prob(u) - TanhTransform().log_abs_det_jacobian(u, None)).sum(-1)
    torch.testing.assert_close(ours, direct, rtol=1e-12, atol=1e-12)
    squashed = TransformedDistribution(gaussian, [TanhTransform(cache_size=1)])
    a = squashed.rsample()  # cached, so log_prob inverts tanh exactly
    mid = a.abs().amax(-1) < 0.99
    assert mid.sum() > 10 and (~mid).sum() > 10
    sampled = squashed.transforms[0].inv(a)  # the pre-tanh sample, from the cache
    torch.testing.assert_close(squashed_log_prob(sampled, (sampled - mu) / log_std.exp(), log_std),
                               squashed.log_prob(a).sum(-1), rtol=1e-9, atol=1e-9)
    # the Jacobian term is log(1 - tanh(u)^2) where that can be computed
    plain = (gaussian.log_prob(u) - torch.log1p(-torch.tanh(u) ** 2)).sum(-1)
    torch.testing.assert_close(ours[mid], plain[mid], rtol=1e-9, atol=1e-9)


def test_sac_update_computes_stable_baselines3s_losses():
    """One SAC update written out as Stable-Baselines3's ``SAC.train`` computes it: the entropy
    coefficient from its log (1 at the start), the soft target from the current policy on s' and
    the target critics, half the sum of the critics' squared errors, the policy's loss on the
    critics just updated, the coefficient's step towards the target entropy -act_dim, the
    Polyak average of the critics' target only."""
    sac = build("sac", "dan", (0,))
    before = copy.deepcopy(sac)
    x, (eps, next_eps) = batch(1, 0), noise("sac", 1, 0)
    metrics = sac.update(x, (eps, next_eps))
    obs, nxt = before.norm.normalize(x.obs), before.norm.normalize(x.next_obs)
    with torch.no_grad():
        mu, log_std, _ = before.policy.mean_and_log_std(nxt)
        u = mu + log_std.exp() * next_eps
        logp = (Normal(mu, log_std.exp()).log_prob(u) - TanhTransform().log_abs_det_jacobian(u, None)).sum(-1)
        q1_t, q2_t = before.critic_target(nxt, torch.tanh(u))
        target = x.rew + 0.99 * (1 - x.term) * (torch.minimum(q1_t, q2_t) - 1.0 * logp)
        q1, q2 = before.critic(obs, x.act)
    critic_loss = 0.5 * (((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean())
    torch.testing.assert_close(metrics["critic_loss"], critic_loss.view(1), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(metrics["q_mean"], q1.mean().view(1))
    assert metrics["ent_coef"].item() == 1.0
    # the policy's loss reads the updated critics: rebuild them by the same step
    critic = copy.deepcopy(before.critic)
    opt = torch.optim.Adam(critic.parameters(), lr=1e-3)
    q1, q2 = critic(obs, x.act)
    (0.5 * (((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean())).backward()
    opt.step()
    mu, log_std, _ = before.policy.mean_and_log_std(obs)
    u = mu + log_std.exp() * eps
    logp = (Normal(mu, log_std.exp()).log_prob(u) - TanhTransform().log_abs_det_jacobian(u, None)).sum(-1)
    with torch.no_grad():
        q = torch.minimum(*critic(obs, torch.tanh(u)))
        actor_loss = (1.0 * logp - q).mean()
    torch.testing.assert_close(metrics["actor_loss"], actor_loss.view(1), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(metrics["entropy"], -logp.mean().detach().view(1))
    for p, q in zip(sac.critic.parameters(), critic.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-7)
    # Adam's first step moves log alpha by -lr * sign(gradient), the gradient -(mean logp - act_dim)
    step = sac.log_ent_coef.detach() - before.log_ent_coef.detach()
    torch.testing.assert_close(step, -1e-3 * torch.sign(-(logp.mean() - ACT)).detach().view(1), rtol=1e-4, atol=0)
    for t, t0, c in zip(sac.critic_target.parameters(), before.critic_target.parameters(), sac.critic.parameters(),
                        strict=True):
        torch.testing.assert_close(t, t0 + 0.005 * (c - t0))


def test_ddpg_is_td3_with_one_critic_no_target_smoothing_and_no_policy_delay():
    """DDPG (Stable-Baselines3's: its TD3 with ``n_critics=1``, ``policy_delay=1`` and no target
    noise): the target is the one target critic at the target actor's action, the actor and both
    targets move at every update, and its Q is TD3's Q1 at the start."""
    ddpg, td3 = build("ddpg", "dan", (0,)), build("td3", "dan", (0,))
    assert isinstance(ddpg, DDPG) and ddpg.critic.n_critics == 1 and isinstance(td3, TD3)
    for p, q in zip(ddpg.critic.parameters(), td3.critic.parameters(), strict=True):
        assert torch.equal(p[0], q[0])  # Q1 of the twin critics
    before = copy.deepcopy(ddpg)
    x = batch(1, 0)
    metrics = ddpg.update(x, noise("ddpg", 1, 0))
    obs, nxt = before.norm.normalize(x.obs), before.norm.normalize(x.next_obs)
    with torch.no_grad():
        (q_t,) = before.critic_target(nxt, before.actor_target(nxt))
        target = x.rew + 0.99 * (1 - x.term) * q_t
        (q,) = before.critic(obs, x.act)
    torch.testing.assert_close(metrics["critic_loss"], ((q - target) ** 2).mean().view(1))
    assert "actor_loss" in metrics and ddpg.updates == 1
    for net in ("actor", "critic"):
        for t, t0, p in zip(getattr(ddpg, f"{net}_target").parameters(), getattr(before, f"{net}_target").parameters(),
                            getattr(ddpg, net).parameters(), strict=True):
            torch.testing.assert_close(t, t0 + 0.005 * (p - t0))


@pytest.mark.parametrize("actor", list(ACTORS))
@pytest.mark.parametrize("log_std", ["spiking", "popsan"])
def test_every_actor_runs_under_sac_with_either_log_std_head(actor, log_std):
    """Every actor is a SAC policy: its mean action is the actor's own (what evaluation and the
    saved policies take), the log-std head draws from a stream of its own (the actor starts as under
    TD3), samples lie in [-1, 1] with finite log-probabilities, the log std is clamped to [-20, 2],
    and an update trains the actor and the head."""
    sac = build("sac", actor, (0, 1), log_std)
    start = small_actor(actor, (0, 1))
    for p, q in zip(sac.actor.parameters(), start.parameters(), strict=True):
        assert torch.equal(p, q)
    obs = torch.randn(2, 8, OBS, generator=torch.Generator().manual_seed(1))
    generator = torch.Generator()
    mean, stats, (mu, log_std_values) = sac.behaviour(obs)
    generator.manual_seed(2)
    mu_again, _, _ = sac.policy.mean_and_log_std(obs, generator)
    generator.manual_seed(2)
    expected = sac.actor.forward_with_stats(obs, generator)[0]
    torch.testing.assert_close(torch.tanh(mu_again), expected, rtol=0, atol=0)
    assert mean.shape == mu.shape == log_std_values.shape == (2, 8, ACT)
    assert LOG_STD_MIN <= log_std_values.min() and log_std_values.max() <= LOG_STD_MAX
    assert (stats.keys() >= {"output"}) == (actor not in ("dan", "pop-dan"))
    a, logp = sac.policy.sample(obs, torch.randn(2, 8, ACT))
    assert a.abs().max() <= 1 and torch.isfinite(logp).all() and logp.shape == (2, 8)
    head = [p.clone() for p in sac.policy.log_std.parameters()]
    sac.update(batch(2, 0), noise("sac", 2, 0))
    assert all(not torch.equal(p, q) for p, q in zip(head, sac.policy.log_std.parameters(), strict=True))
    assert any(not torch.equal(p, q) for p, q in zip(sac.actor.parameters(), start.parameters(), strict=True))


def test_sac_explores_by_sampling_its_policy_and_keeps_its_entropy_coefficient_per_seed():
    sac = build("sac", "dan", (0, 1))
    mu = torch.tensor([[0.3, -2.0], [1.0, 0.0]])
    log_std = torch.tensor([[-1.0, 0.0], [math.log(2.0), -20.0]])
    torch.manual_seed(4)
    a = sac.explore(torch.tanh(mu), (mu, log_std))
    torch.manual_seed(4)
    torch.testing.assert_close(a, torch.tanh(mu + log_std.exp() * torch.randn(2, 2)))
    assert sac.log_ent_coef.shape == (2,) and torch.equal(sac.log_ent_coef.detach(), torch.zeros(2))


@pytest.mark.slow
def test_compiled_sac_update_equals_plain():
    """Long runs train SAC compiled (``--fused``): the critics' and the policy's gradients, each one
    graph of forward and backward pass, the log-std head and the squashed log-probability inside,
    move every parameter, target, Adam moment and entropy coefficient as the plain update does
    (float64, 1e-10). With ``dan``, whose graphs compile fastest; the spiking chains' compiled
    gradients are TD3's tests'."""
    runs = []
    for compiled in (False, True):
        sac = build("sac", "dan", (0, 1))
        for net in (sac.policy, sac.critic, sac.critic_target):
            net.double()
        with torch.no_grad():
            sac.log_ent_coef.data = sac.log_ent_coef.data.double()
        if compiled:
            sac.compile()
        metrics = [sac.update(Batch(*(v.double() for v in batch(2, s))), tuple(n.double() for n in noise("sac", 2, s)))
                   for s in range(3)]
        runs.append((metrics, sac))
    (m_plain, plain), (m_comp, comp) = runs
    for a, b in zip(m_plain, m_comp, strict=True):
        for k in a:
            torch.testing.assert_close(b[k], a[k], rtol=1e-10, atol=1e-12)
    for t, s in zip(everything(plain), everything(comp), strict=True):
        torch.testing.assert_close(s, t, rtol=1e-10, atol=1e-14)
