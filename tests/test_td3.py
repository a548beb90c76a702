"""The TD3 update for many seeds at once."""

import copy

import pytest
import torch

from mdcsan.actors import make_actor
from mdcsan.algorithms.optim import AdamStep
from mdcsan.algorithms.td3 import TD3, TD3Config
from mdcsan.critics import Critics
from mdcsan.replay import Batch, RunningNorm


def build(name="dan", seeds=(0, 1, 2), obs_dim=5, act_dim=2):
    actor = make_actor(name, obs_dim, act_dim, seeds=seeds)
    critic = Critics(obs_dim, act_dim, seeds)
    norm = RunningNorm(len(seeds), obs_dim)
    norm.update(torch.randn(len(seeds), obs_dim, generator=torch.Generator().manual_seed(5)))
    return TD3(actor, critic, norm, TD3Config(actor_lr=1e-3, policy_delay=1))


def batch(e, b=16, obs_dim=5, act_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return Batch(obs=torch.randn(e, b, obs_dim, generator=g), next_obs=torch.randn(e, b, obs_dim, generator=g),
                 act=torch.rand(e, b, act_dim, generator=g) * 2 - 1, rew=torch.randn(e, b, generator=g),
                 term=(torch.rand(e, b, generator=g) < 0.2).float())


def members(td3, seeds):
    """Parameters of the given seeds: actor members are seeds; critic members are (Q1 seeds, Q2 seeds)."""
    e = td3.critic.n_seeds
    crit = list(seeds) + [e + s for s in seeds]
    out = [p[list(seeds)] for net in (td3.actor, td3.actor_target) for p in net.parameters()]
    return out + [p[crit] for net in (td3.critic, td3.critic_target) for p in net.parameters()]


def test_seeds_are_independent_to_the_bit():
    for name in ("dan", "mdc-san"):
        a, b = build(name), build(name)
        x = batch(3)
        y = Batch(*(v.clone() for v in x))
        y.obs[2] += 1.0  # change seed 2's batch only
        y.next_obs[2] = 7.0
        y.rew[2] *= -3
        for _ in range(3):
            torch.manual_seed(0)
            a.update(x)
            torch.manual_seed(0)
            b.update(y)
        for p, q in zip(members(a, [0, 1]), members(b, [0, 1]), strict=True):
            assert torch.equal(p, q)
        assert any(not torch.equal(p, q) for p, q in zip(members(a, [2]), members(b, [2]), strict=True))


def test_termination_ends_bootstrapping_truncation_does_not():
    td3 = build(seeds=(0,))
    x = batch(1, b=4)._replace(term=torch.tensor([[1.0, 0.0, 1.0, 0.0]]))
    with torch.no_grad():
        nxt = td3.norm.normalize(x.next_obs)
        torch.manual_seed(3)
        noise = (torch.randn_like(x.act) * 0.2).clamp(-0.5, 0.5)
        q1, q2 = td3.critic_target(nxt, (td3.actor_target(nxt) + noise).clamp(-1, 1))
        expected = x.rew + 0.99 * (1 - x.term) * torch.minimum(q1, q2)
    obs = td3.norm.normalize(x.obs)
    before = copy.deepcopy(td3.critic)
    q1_now, q2_now = before(obs, x.act)
    expected_loss = ((q1_now - expected) ** 2).mean() + ((q2_now - expected) ** 2).mean()
    torch.manual_seed(3)
    metrics = td3.update(x)
    torch.testing.assert_close(metrics["critic_loss"], expected_loss.detach().view(1))
    assert torch.equal(expected[0, [0, 2]], x.rew[0, [0, 2]])


def test_policy_delay_and_polyak():
    td3 = build(seeds=(0,))
    td3.cfg.policy_delay = 2
    actor_before = [p.clone() for p in td3.actor.parameters()]
    target_before = [p.clone() for p in td3.actor_target.parameters()]
    m1 = td3.update(batch(1))
    assert "actor_loss" not in m1
    assert all(torch.equal(p, q) for p, q in zip(actor_before, td3.actor.parameters(), strict=True))
    critic_target_before = [p.clone() for p in td3.critic_target.parameters()]
    m2 = td3.update(batch(1, seed=1))
    assert "actor_loss" in m2
    for p_t, p0, p in zip(td3.actor_target.parameters(), target_before, td3.actor.parameters(), strict=True):
        torch.testing.assert_close(p_t, p0 + 0.005 * (p - p0))
    for p_t, p0, p in zip(td3.critic_target.parameters(), critic_target_before, td3.critic.parameters(), strict=True):
        torch.testing.assert_close(p_t, p0 + 0.005 * (p - p0))
    # the actor's loss does not differentiate the critic's parameters and leaves them trainable:
    # the critic trains at the next update
    assert all(p.requires_grad for p in td3.critic.parameters())
    critic_before = [p.clone() for p in td3.critic.parameters()]
    td3.update(batch(1, seed=2))
    assert all(not torch.equal(p, q) for p, q in zip(critic_before, td3.critic.parameters(), strict=True))


def test_bf16_mixed_update_tracks_fp32():
    """bf16 matrix products with fp32 weights, optimiser and neuron state: the first update's
    losses agree with fp32's to bf16 accuracy, and parameters and losses stay fp32."""
    from mdcsan.algorithms.td3 import TD3Config

    results = []
    for precision in ("fp32", "bf16-mixed"):
        td3 = build("mdc-san", seeds=(0, 1))
        td3.cfg = TD3Config(actor_lr=1e-3, policy_delay=1, precision=precision)
        torch.manual_seed(0)
        results.append(td3.update(batch(2, b=64)))
        assert all(p.dtype == torch.float32 for p in td3.actor.parameters())
    assert all(v.dtype == torch.float32 for v in results[1].values())  # layers add an fp32 bias
    torch.testing.assert_close(results[1]["critic_loss"], results[0]["critic_loss"], rtol=0.05, atol=1e-3)
    torch.testing.assert_close(results[1]["actor_loss"], results[0]["actor_loss"], rtol=0.05, atol=1e-2)


@pytest.mark.slow
def test_compiled_bf16_mixed_update_tracks_the_plain_fp32_one_on_this_cpu():
    """The update that long CPU runs train with, compiled and in bf16-mixed, with Hopper's sizes
    and the default networks (so the critic's and the hidden layers' products are large enough to
    run in bf16), against the plain fp32 update: its first losses agree to bf16 accuracy, within
    the tolerances of the eager check above, whatever bf16 arithmetic this CPU has (AMX tiles,
    AVX-512 BF16 dot products, or oneDNN's emulation), and parameters stay fp32."""
    from mdcsan.algorithms.td3 import TD3Config

    results = []
    for precision, compiled in (("fp32", False), ("bf16-mixed", True)):
        td3 = build("mdc-san", seeds=(0, 1), obs_dim=11, act_dim=3)
        td3.cfg = TD3Config(actor_lr=1e-3, policy_delay=1, precision=precision)
        if compiled:
            td3.compile()
        torch.manual_seed(0)
        results.append(td3.update(batch(2, b=100, obs_dim=11, act_dim=3)))
        assert all(p.dtype == torch.float32 for net in (td3.actor, td3.critic) for p in net.parameters())
    plain, fast = results
    for k in ("critic_loss", "q_mean", "actor_loss"):
        assert fast[k].dtype == torch.float32
        torch.testing.assert_close(fast[k], plain[k], rtol=0.05, atol=1e-2)


def test_unknown_precision():
    import pytest

    from mdcsan.algorithms.td3 import TD3Config

    b = build()
    with pytest.raises(ValueError, match="fp32, bf16-mixed"):
        TD3(b.actor, b.critic, b.norm, TD3Config(precision="fp16"))


@pytest.mark.parametrize("name, neuron", [("mdc-san", "dn"), ("mdc-san", "dn-learnable"), ("lif-san", "lif"),
                                          ("dan", None)])
def test_compiled_update_equals_plain(name, neuron):
    """The compiled update (the gradients of both losses as torch.func graphs through TorchInductor)
    moves every parameter, target and optimiser state exactly as the plain update does (float64,
    1e-10), for every neuron chain."""
    seeds = (0, 1)
    options = {"hidden_sizes": (16,), "timesteps": 3, "pop_size": 3, "out_pop_size": 4, "neuron": neuron} \
        if neuron else {}
    runs = []
    for compiled in (False, True):
        actor = make_actor(name, 5, 2, seeds=seeds, **options).double()
        critic = Critics(5, 2, seeds, hidden_sizes=(16, 16)).double()
        norm = RunningNorm(2, 5)
        norm.update(torch.randn(2, 5, generator=torch.Generator().manual_seed(5)))
        td3 = TD3(actor, critic, norm, TD3Config(actor_lr=1e-3, policy_delay=1))
        if compiled:
            td3.compile()
        torch.manual_seed(0)
        metrics = [td3.update(Batch(*(v.double() for v in batch(2, seed=s)))) for s in range(3)]
        runs.append((metrics, td3))
    (m_plain, plain), (m_comp, comp) = runs
    for a, b in zip(m_plain, m_comp, strict=True):
        assert a.keys() == b.keys() == {"critic_loss", "q_mean", "actor_loss"}
        for k in a:
            torch.testing.assert_close(b[k], a[k], rtol=1e-10, atol=1e-12)
    start = make_actor(name, 5, 2, seeds=seeds, **options).double()
    assert any(not torch.equal(p, q) for p, q in zip(plain.actor.parameters(), start.parameters(), strict=True))
    for net in ("actor", "critic", "actor_target", "critic_target"):
        for p, q in zip(getattr(plain, net).parameters(), getattr(comp, net).parameters(), strict=True):
            torch.testing.assert_close(q, p, rtol=1e-10, atol=1e-12)
    for opt in ("actor_opt", "critic_opt"):
        for sa, sb in zip(getattr(plain, opt).state.values(), getattr(comp, opt).state.values(), strict=True):
            torch.testing.assert_close(sb["exp_avg_sq"], sa["exp_avg_sq"], rtol=1e-10, atol=1e-14)


def test_adam_step_equals_adam_step_of_torch():
    """AdamStep moves parameters and optimiser state exactly as Adam.step does: before the state
    exists, when a parameter has no gradient (Adam skips it), and after loading a state dict
    (with its own learning rate)."""
    torch.manual_seed(0)
    nets = [torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2)) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    opts = [torch.optim.Adam(net.parameters(), lr=1e-2, fused=True) for net in nets]
    fast = AdamStep(opts[1])
    for step in range(8):
        x = torch.randn(16, 4)
        for net in nets:
            net.zero_grad(set_to_none=True)
            net(x).square().mean().backward()
            if step == 4:  # the first layer gets no gradient this step
                net[0].weight.grad = net[0].bias.grad = None
        opts[0].step()
        fast()
        for p, q in zip(nets[0].parameters(), nets[1].parameters(), strict=True):
            assert torch.equal(p, q)
        if step == 5:  # both resume from a checkpoint whose learning rate differs
            net_state, opt_state = copy.deepcopy(nets[0].state_dict()), copy.deepcopy(opts[0].state_dict())
            opt_state["param_groups"][0]["lr"] = 3e-3
            nets[1][0].weight.data.fill_(1.0)  # overwritten by the load below
            for net, opt in zip(nets, opts, strict=True):
                net.load_state_dict(net_state)
                opt.load_state_dict(copy.deepcopy(opt_state))
    for p, q in zip(nets[0].parameters(), nets[1].parameters(), strict=True):
        s0, s1 = opts[0].state[p], opts[1].state[q]
        assert all(torch.equal(s0[k], s1[k]) for k in ("exp_avg", "exp_avg_sq", "step"))
    with pytest.raises(ValueError, match="one parameter group of fused Adam"):
        AdamStep(torch.optim.Adam(nets[0].parameters(), amsgrad=True, fused=True))
