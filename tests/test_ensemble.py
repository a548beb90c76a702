import pytest
import torch
from torch._inductor.utils import run_and_get_code

from mdcsan.critics import TwinCritic
from mdcsan.ensemble import _ReLU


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
    code moves bool tensors several times slower than the layer's matrix product: the fast path
    ``benchmarks/relu_mask.py`` measures)."""
    critic = TwinCritic(5, 2, (0, 1), hidden_sizes=(32, 32)).requires_grad_(False)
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
