import pytest
import torch
from torch._inductor.utils import run_and_get_code

from mdcsan.critics import Critics
from mdcsan.ensemble import EnsembleLinear, _ReLU, seed_generators


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.float64])
def test_relu_equals_torch_relu_forward_and_backward(dtype):
    """The ReLU that compiled MLPs use gives torch.relu's output and gradient, at exact zeros too."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 50, 7, generator=g).to(dtype)
    x[0, :10] = 0.0
    w = torch.randn(3, 50, 7, generator=g).to(dtype)
    grads = []
    for fn in (_ReLU.apply, torch.relu):
        xi = x.clone().requires_grad_(True)
        y = fn(xi)
        (y * w).sum().backward()
        grads.append((y.detach(), xi.grad))
    (y, gx), (y_ref, gx_ref) = grads
    assert torch.equal(y, y_ref)
    assert torch.equal(gx, gx_ref)
    assert (gx[0, :10] == 0).all() and (gx_ref[x > 0] != 0).all()


def test_compiled_frozen_critic_keeps_relu_masks_in_float():
    """In the actor's loss the critic is frozen, so its ReLU backward needs only the masks. The
    compiled forward and backward must not store or load them as bool tensors (TorchInductor's CPU
    code moves bool tensors several times slower than the layer's matrix product, as measured in
    ``benchmarks/results/history/2026-12-13.md``)."""
    critic = Critics(5, 2, (0, 1), hidden_sizes=(32, 32)).requires_grad_(False)
    obs, act = torch.randn(2, 8, 5), torch.randn(2, 8, 2, requires_grad=True)
    q1 = torch.compile(critic.q1, dynamic=False)

    def action_gradient():
        return torch.autograd.grad(q1(obs, act).sum(), act)[0]

    grad, code = run_and_get_code(action_gradient)
    assert len(code) == 2  # forward and backward
    assert not any("bool*" in c for c in code)
    act_ref = act.detach().clone().requires_grad_(True)
    critic.q1(obs, act_ref).sum().backward()
    torch.testing.assert_close(grad, act_ref.grad)


def test_bf16_autocast_keeps_small_products_in_fp32():
    """Under bf16 autocast a layer's product (forward and backward) runs in bf16 from
    ``bf16_min_macs`` multiply-adds up, and in fp32 below, where oneDNN's bf16 call is the slower:
    the small layer gives the fp32 layer's output and gradients exactly, from fp32 or bf16 input,
    eager and compiled; the large one is the bf16 product plus the fp32 bias."""
    gens = seed_generators((0, 1), "test")
    small, large = EnsembleLinear(14, 256, gens), EnsembleLinear(256, 256, gens)
    assert 2 * 100 * 14 * 256 < EnsembleLinear.bf16_min_macs <= 2 * 100 * 256 * 256
    x, h = torch.randn(2, 100, 14), torch.randn(2, 100, 256)

    def under_autocast(layer, inp):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return layer(inp)

    y_ref = small(x)
    (w_grad_ref,) = torch.autograd.grad(y_ref.sum(), small.weight)
    for fn in (under_autocast, torch.compile(under_autocast, dynamic=False)):
        y = fn(small, x)
        assert torch.equal(y, y_ref)
        (w_grad,) = torch.autograd.grad(y.sum(), small.weight)
        torch.testing.assert_close(w_grad, w_grad_ref, rtol=1e-6, atol=1e-5)
    x16 = x.bfloat16()
    assert torch.equal(under_autocast(small, x16), small(x16.float()))
    y = under_autocast(large, h)
    assert not torch.equal(y, large(h))
    torch.testing.assert_close(y, large(h), rtol=0.05, atol=0.05)
    torch.testing.assert_close(y, torch.bmm(h.bfloat16(), large.weight.bfloat16()).float() + large.bias)
