"""What every algorithm's update is made of: the gradients of a loss of E seeds (plain, or one
compiled graph of forward and backward pass), the Adam step on tensor lists gathered once, the
matrix-product precision of an update, and the Polyak average of target networks.

Every loss is the sum over seeds of that seed's mean loss, so no seed's gradient depends on another
seed's data, and Adam and the Polyak average (elementwise) keep the seeds independent
(docs/design.md, 'The seed axis').
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn

from ..torch_ops import adam_step_, compile_static, raise_recompile_limit, with_own_code

#: Matrix-product precisions of an update (``--precision``): ``fp32``, or ``bf16-mixed``: matrix
#: products in bfloat16 under autocast, but for those too small to gain
#: (``EnsembleLinear.bf16_min_macs``); weights, optimiser state, neuron state and losses stay float32.
PRECISIONS = ("fp32", "bf16-mixed")


def check_precision(precision: str) -> None:
    """Raise ``ValueError`` for a precision not in :data:`PRECISIONS`."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; allowed: {', '.join(PRECISIONS)}")


def update_autocast(device_type: str, precision: str) -> torch.autocast:
    """The matrix-product precision context of an update on ``device_type`` (a no-op for fp32)."""
    return torch.autocast(device_type, dtype=torch.bfloat16, enabled=precision == "bf16-mixed")


def set_grads(params: list[Tensor], grads: tuple[Tensor, ...]) -> None:
    """Give each parameter its gradient (what Adam reads)."""
    for p, g in zip(params, grads, strict=True):
        p.grad = g


class AdamStep:
    """``opt.step()`` of a ``torch.optim.Adam(fused=True)`` with one parameter group on one device,
    calling the fused kernel on tensor lists gathered once (:func:`~mdcsan.torch_ops.adam_step_`).
    Adam's own step sorts its tensors by device and dtype on every call, which at one seed costs
    more than the kernel does. Takes Adam's own step while the optimiser state is not yet created
    and whenever a parameter has no gradient (Adam skips such parameters).
    ``opt.load_state_dict`` replaces the optimiser's state (and its group, so the group's settings
    are read on every call); the lists are gathered again when the state they came from is no
    longer the optimiser's. Bitwise equal to ``opt.step()`` (tested); within float rounding of it
    on ``adam_step_``'s public-API fallback."""

    def __init__(self, opt: torch.optim.Adam) -> None:
        group = opt.param_groups[0]
        if len(opt.param_groups) != 1 or not group["fused"] or group["amsgrad"] or group["maximize"]:
            raise ValueError("AdamStep needs one parameter group of fused Adam without amsgrad or maximize")
        self.opt = opt
        self.lists: tuple[list[Tensor], list[Tensor], list[Tensor]] | None = None
        self.source: dict | None = None  # the optimiser state the lists were gathered from

    @torch.no_grad()
    def __call__(self) -> None:
        group = self.opt.param_groups[0]
        params = group["params"]
        grads = [p.grad for p in params]
        if self.source is not self.opt.state or any(g is None for g in grads):
            self.opt.step()
            if all(p in self.opt.state for p in params):
                states = [self.opt.state[p] for p in params]
                self.lists = ([s["exp_avg"] for s in states], [s["exp_avg_sq"] for s in states],
                              [s["step"] for s in states])
                self.source = self.opt.state
            return
        exp_avgs, exp_avg_sqs, steps = self.lists  # type: ignore[misc]  # set with self.source above
        adam_step_(params, grads, exp_avgs, exp_avg_sqs, steps, lr=group["lr"], beta1=group["betas"][0],
                   beta2=group["betas"][1], weight_decay=group["weight_decay"], eps=group["eps"])


def adam(params: list[Tensor], lr: float) -> tuple[torch.optim.Adam, AdamStep]:
    """A fused Adam over ``params`` at learning rate ``lr`` and its :class:`AdamStep`."""
    opt = torch.optim.Adam(params, lr=lr, fused=True)
    return opt, AdamStep(opt)


Gradients = Callable[..., tuple[tuple[Tensor, ...], Any]]


def _summed(out: Tensor | tuple[Tensor, ...]) -> Tensor:
    """The scalar a loss function's output is differentiated as: its per-seed losses ``[E]``
    (the output, or its first element) summed."""
    return (out[0] if isinstance(out, tuple) else out).sum()


def autograd_gradients(loss: Callable[..., Any]) -> Gradients:
    """``grads(params, *args) -> (gradients, loss(*args))``: the gradients of the summed per-seed
    losses with respect to ``params`` (a list of tensors), by ``torch.autograd.grad``. The plain
    path; :func:`func_gradients` computes the same."""

    def grads(params: list[Tensor], *args: Any) -> tuple[tuple[Tensor, ...], Any]:
        out = loss(*args)
        return torch.autograd.grad(_summed(out), params), out

    return grads


class _Bound(nn.Module):
    """``fn`` as the forward pass of a module holding ``module``, so that
    ``torch.func.functional_call`` can put other tensors in place of ``module``'s parameters
    while any function of it runs."""

    def __init__(self, module: nn.Module, fn: Callable[..., Any]) -> None:
        super().__init__()
        self.module, self.fn = module, fn

    def forward(self, *args: Any) -> Any:
        return self.fn(*args)


def func_gradients(module: nn.Module, loss: Callable[..., Any]) -> Gradients:
    """:func:`autograd_gradients` for ``params = list(module.parameters())``, written as one
    function of tensors with ``torch.func.grad_and_value``. Called under ``torch.no_grad()`` and
    compiled, forward and backward pass become one inference graph: no autograd graph is built, no
    backward pass is called, and TorchInductor fuses across the two (10-15% of a one-seed update;
    docs/design.md, 'Fast paths'). Only ``params`` are differentiated; other parameters the loss
    reads (the critic's, in the actor's loss) are constants, as they are to
    :func:`autograd_gradients`."""
    names = [name for name, _ in module.named_parameters()]
    bound = _Bound(module, loss)

    def grads(params: list[Tensor], *args: Any) -> tuple[tuple[Tensor, ...], Any]:
        def summed(params: list[Tensor]) -> tuple[Tensor, Any]:
            out = torch.func.functional_call(bound, {f"module.{n}": p for n, p in zip(names, params, strict=True)},
                                             args)
            return _summed(out), out

        g, (_, out) = torch.func.grad_and_value(summed, has_aux=True)(params)
        return tuple(g), out

    # a code object of its own for each loss: Dynamo keeps compiled graphs per code object, and two
    # losses sharing one would check each other's guards on every call
    return with_own_code(grads, f"{getattr(loss, '__name__', 'loss')}_gradients")


def compiled_gradients(module: nn.Module, loss: Callable[..., Any], device_type: str) -> Gradients:
    """:func:`func_gradients` of ``loss`` in ``module``'s parameters compiled by TorchInductor with
    static shapes (:func:`~mdcsan.torch_ops.compile_static`) and called under ``torch.no_grad()``:
    forward and backward pass one graph. Each algorithm keeps a few such graphs per process; the
    recompile limit is raised so that Dynamo does not fall back to eager code."""
    raise_recompile_limit(64)
    return torch.no_grad()(compile_static(func_gradients(module, loss), device_type))
