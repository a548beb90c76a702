"""The public-API fallbacks of mdcsan.torch_ops compute what the private fast paths do."""

import os
import subprocess
import sys

import pytest
import torch

from mdcsan import torch_ops
from mdcsan.actors import make_actor
from mdcsan.algorithms.td3 import TD3, TD3Config
from mdcsan.critics import Critics
from mdcsan.replay import Batch, RunningNorm

#: Parameters after Adam steps, fast path against fallback (float32): the fused kernel rounds differently.
ADAM_TOLERANCE = {"rtol": 1e-5, "atol": 1e-7}


@pytest.fixture(params=[False, True], ids=["fast", "public"])
def public(request, monkeypatch):
    monkeypatch.setattr(torch_ops, "public_only", request.param)
    return request.param


def test_the_private_apis_are_there_on_the_tested_torch():
    """On the torch CI installs every fast path is available, so the tests below compare two paths."""
    assert torch_ops.HAS_FUSED_ADAM and torch_ops.HAS_FOREACH_LERP and torch_ops.HAS_CODE_RENAME
    assert torch_ops.public_only is (os.environ.get("MDCSAN_PUBLIC_TORCH", "") == "1")


def test_environment_variable_forces_the_fallbacks():
    code = "import mdcsan.torch_ops as t; print(t.public_only)"
    for value, expected in (("1", "True"), ("0", "False")):
        env = {**os.environ, "MDCSAN_PUBLIC_TORCH": value}
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        assert out.stdout.strip() == expected


def adam_run(public_only, weight_decay, monkeypatch):
    monkeypatch.setattr(torch_ops, "public_only", public_only)
    g = torch.Generator().manual_seed(0)
    params = [torch.randn(64, 32, generator=g), torch.randn(32, generator=g)]
    exp_avgs, exp_avg_sqs = [torch.zeros_like(p) for p in params], [torch.zeros_like(p) for p in params]
    steps = [torch.tensor(0.0) for _ in params]
    for _ in range(5):
        grads = [torch.randn(p.shape, generator=g) for p in params]
        torch_ops.adam_step_(params, grads, exp_avgs, exp_avg_sqs, steps, lr=1e-3, beta1=0.9, beta2=0.999,
                             weight_decay=weight_decay, eps=1e-8)
    return params, exp_avgs, exp_avg_sqs, steps


@pytest.mark.parametrize("weight_decay", [0.0, 0.01])
def test_adam_step_fallback_equals_fused_kernel(weight_decay, monkeypatch):
    """Step counts and moments to the bit; parameters within rounding (the fused kernel's order of
    operations differs from the per-tensor formula's)."""
    fast, public = adam_run(False, weight_decay, monkeypatch), adam_run(True, weight_decay, monkeypatch)
    for a, b in zip(fast[0], public[0], strict=True):
        torch.testing.assert_close(b, a, **ADAM_TOLERANCE)
    for fast_list, public_list in zip(fast[1:], public[1:], strict=True):
        assert all(torch.equal(a, b) for a, b in zip(fast_list, public_list, strict=True))
    assert all(float(s) == 5.0 for s in public[3])


@pytest.mark.parametrize("weight_decay", [0.0, 0.01])
def test_adam_step_fallback_is_torch_adam_to_the_bit(weight_decay, monkeypatch):
    """The fallback is ``torch.optim.Adam``'s per-tensor (``foreach=False, fused=False``) step."""
    params, exp_avgs, exp_avg_sqs, _ = adam_run(True, weight_decay, monkeypatch)
    g = torch.Generator().manual_seed(0)
    ref = [torch.randn(64, 32, generator=g).requires_grad_(), torch.randn(32, generator=g).requires_grad_()]
    opt = torch.optim.Adam(ref, lr=1e-3, weight_decay=weight_decay, foreach=False, fused=False)
    for _ in range(5):
        for p in ref:
            p.grad = torch.randn(p.shape, generator=g)
        opt.step()
    for p, q, m, v in zip(ref, params, exp_avgs, exp_avg_sqs, strict=True):
        assert torch.equal(p.detach(), q)
        assert torch.equal(opt.state[p]["exp_avg"], m) and torch.equal(opt.state[p]["exp_avg_sq"], v)


def test_lerp_fallback_equals_foreach_to_the_bit(monkeypatch):
    g = torch.Generator().manual_seed(1)
    starts = [torch.randn(3, 7, generator=g), torch.randn(5, generator=g)]
    ends = [torch.randn(3, 7, generator=g), torch.randn(5, generator=g)]
    results = []
    for public_only in (False, True):
        monkeypatch.setattr(torch_ops, "public_only", public_only)
        out = [s.clone() for s in starts]
        torch_ops.lerp_(out, ends, 0.005)
        results.append(out)
    assert all(torch.equal(a, b) for a, b in zip(*results, strict=True))
    assert all(torch.equal(a, s.lerp(e, 0.005)) for a, s, e in zip(results[1], starts, ends, strict=True))


def test_with_own_code(public):
    def make():
        def f(x):
            return x + 1
        return f

    first, second = make(), make()
    assert torch_ops.with_own_code(first, "first_gradients") is first
    assert first(1) == second(1) == 2
    assert (first.__code__ is second.__code__) is public
    assert first.__code__.co_name == ("f" if public else "first_gradients")


def test_raise_recompile_limit(public):
    from torch._dynamo import config

    before = config.recompile_limit
    try:
        config.recompile_limit = 8
        torch_ops.raise_recompile_limit(64)
        assert config.recompile_limit == (8 if public else 64)
        torch_ops.raise_recompile_limit(16)  # never lowered
        assert config.recompile_limit == (8 if public else 64)
    finally:
        config.recompile_limit = before


def td3_run(name, public_only, monkeypatch, updates=3, compiled_public=None):
    """A TD3 of two seeds after ``updates`` updates (the first creates Adam's state by
    ``opt.step()``, the others take :func:`~mdcsan.torch_ops.adam_step_`), and its metrics.
    ``compiled_public``: compile the update, with ``public_only`` set to it while compiling."""
    monkeypatch.setattr(torch_ops, "public_only", public_only if compiled_public is None else compiled_public)
    seeds, options = (0, 1), {"hidden_sizes": (16,), "timesteps": 3, "pop_size": 3, "out_pop_size": 4}
    actor = make_actor(name, 5, 2, seeds=seeds, **(options if name != "dan" else {"hidden_sizes": (16,)}))
    critic = Critics(5, 2, seeds, hidden_sizes=(16, 16))
    norm = RunningNorm(2, 5)
    norm.update(torch.randn(2, 5, generator=torch.Generator().manual_seed(5)))
    td3 = TD3(actor, critic, norm, TD3Config(actor_lr=1e-3, policy_delay=1))
    if compiled_public is not None:
        td3.compile()
        monkeypatch.setattr(torch_ops, "public_only", public_only)
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    metrics = []
    for _ in range(updates):
        batch = Batch(obs=torch.randn(2, 16, 5, generator=g), next_obs=torch.randn(2, 16, 5, generator=g),
                      act=torch.rand(2, 16, 2, generator=g) * 2 - 1, rew=torch.randn(2, 16, generator=g),
                      term=(torch.rand(2, 16, generator=g) < 0.2).float())
        metrics.append(td3.update(batch))
    return td3, metrics


@pytest.mark.parametrize("name", ["dan", "mdc-san"])
def test_td3_update_on_both_paths(name, monkeypatch):
    """The TD3 update on the public-API fallbacks moves every parameter, target and optimiser
    state as on the fast paths: the first update (Adam's own step, and the Polyak average) to the
    bit; after three, within Adam's rounding (:data:`ADAM_TOLERANCE`, float32), and the metrics,
    computed from parameters that differ by it, within rtol 1e-4, atol 1e-6."""
    first_fast, first_public = (td3_run(name, p, monkeypatch, updates=1)[0] for p in (False, True))
    for net in ("actor", "critic", "actor_target", "critic_target"):
        pairs = zip(getattr(first_fast, net).parameters(), getattr(first_public, net).parameters(), strict=True)
        assert all(torch.equal(p, q) for p, q in pairs)
    (fast, m_fast), (public, m_public) = (td3_run(name, p, monkeypatch) for p in (False, True))
    assert m_fast[0].keys() == {"critic_loss", "q_mean", "actor_loss"}
    for a, b in zip(m_fast, m_public, strict=True):
        for k in a:
            torch.testing.assert_close(b[k], a[k], rtol=1e-4, atol=1e-6)
    for net in ("actor", "critic", "actor_target", "critic_target"):
        for p, q in zip(getattr(fast, net).parameters(), getattr(public, net).parameters(), strict=True):
            torch.testing.assert_close(q, p, **ADAM_TOLERANCE)
    for opt in ("actor_opt", "critic_opt"):
        for sa, sb in zip(getattr(fast, opt).state.values(), getattr(public, opt).state.values(), strict=True):
            assert torch.equal(sa["step"], sb["step"])
            torch.testing.assert_close(sb["exp_avg"], sa["exp_avg"], **ADAM_TOLERANCE)
            torch.testing.assert_close(sb["exp_avg_sq"], sa["exp_avg_sq"], **ADAM_TOLERANCE)


@pytest.mark.parametrize("available", [True, False])
def test_compile_static_uses_the_cpp_wrapper_on_the_cpu_only(available, public, monkeypatch):
    """The fast path passes TorchInductor's ``cpp_wrapper`` option on the CPU where it can be
    built; the fallback, other devices and a machine without Python's headers compile with static
    shapes and nothing else."""
    calls = []
    monkeypatch.setattr(torch, "compile", lambda fn, **kwargs: calls.append(kwargs) or fn)
    monkeypatch.setattr(torch_ops, "cpp_wrapper_available", lambda: available)
    for device_type in ("cpu", "cuda"):
        torch_ops.compile_static(torch.relu, device_type)
    plain = {"dynamic": False}
    assert calls == [plain if public or not available else {**plain, "options": {"cpp_wrapper": True}}, plain]


def test_cpp_wrapper_needs_pythons_headers(tmp_path, monkeypatch):
    """Without ``Python.h`` where TorchInductor looks for it (a Python without its -dev package),
    the C++ wrapper is not used, rather than failing to build at the first compiled call."""
    torch_ops.cpp_wrapper_available()  # TorchInductor imported before sysconfig is patched
    monkeypatch.setattr(torch_ops.sysconfig, "get_path", lambda name: str(tmp_path))
    found = []
    for headers in (False, True):
        if headers:
            (tmp_path / "Python.h").write_text("")
        torch_ops.cpp_wrapper_available.cache_clear()
        found.append(torch_ops.cpp_wrapper_available())
    torch_ops.cpp_wrapper_available.cache_clear()
    assert found == [False, True]


@pytest.mark.skipif(not torch_ops.cpp_wrapper_available(), reason="TorchInductor's C++ wrapper cannot be built here")
@pytest.mark.parametrize("name", ["dan", "mdc-san"])
def test_compiled_update_with_cpp_wrapper_is_the_python_wrappers_to_the_bit(name, monkeypatch):
    """The update compiled on the fast path (TorchInductor's C++ wrapper) moves every parameter,
    target and optimiser state to the bit as compiled on the fallback (its Python wrapper), in
    float32: the same kernels, called from other code."""
    (cpp, m_cpp), (python, m_python) = (td3_run(name, False, monkeypatch, compiled_public=p) for p in (False, True))
    assert all(torch.equal(a[k], b[k]) for a, b in zip(m_cpp, m_python, strict=True) for k in a)
    for net in ("actor", "critic", "actor_target", "critic_target"):
        pairs = zip(getattr(cpp, net).parameters(), getattr(python, net).parameters(), strict=True)
        assert all(torch.equal(p, q) for p, q in pairs)
    for opt in ("actor_opt", "critic_opt"):
        for sa, sb in zip(getattr(cpp, opt).state.values(), getattr(python, opt).state.values(), strict=True):
            assert all(torch.equal(sa[k], sb[k]) for k in ("step", "exp_avg", "exp_avg_sq"))
