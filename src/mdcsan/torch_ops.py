"""Every call mdcsan makes into PyTorch's private API (or Python's internals) for speed, each behind a
public function with a fallback built only on public API.

Each private API is looked for once, by feature (whether the function or attribute is there), not
by version number: at import for those in the ``torch`` namespace, on first use for Dynamo's
configuration (importing Dynamo costs about a second). The fallback runs where the private API is
missing, and wherever :data:`public_only` is true: set at import from the environment variable
``MDCSAN_PUBLIC_TORCH=1``; tests may set it. The fast paths and the fallbacks compute the same, to
the bit or within the tolerance each function states (tests/test_torch_ops.py).

``pyproject.toml`` declares ``torch>=2.13,<2.14``, the range CI installs (``torch==2.13.0``),
because the private calls here are checked against that range only; the fallbacks keep other
versions working if the range is widened.
"""

from __future__ import annotations

import functools
import os
import sysconfig
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import Tensor

#: Use only the public-API fallbacks, even where the private API is there: ``MDCSAN_PUBLIC_TORCH=1``
#: at import; tests may set it.
public_only: bool = os.environ.get("MDCSAN_PUBLIC_TORCH", "") == "1"

#: Whether ``torch._fused_adam_`` and ``torch._foreach_add_`` are there (the fused Adam kernel and
#: the list add that counts its steps).
HAS_FUSED_ADAM: bool = callable(getattr(torch, "_fused_adam_", None)) and callable(
    getattr(torch, "_foreach_add_", None))
#: Whether ``torch._foreach_lerp_`` is there.
HAS_FOREACH_LERP: bool = callable(getattr(torch, "_foreach_lerp_", None))
#: Whether code objects take a new name and qualified name (``CodeType.replace`` with
#: ``co_qualname``, Python 3.11+).
HAS_CODE_RENAME: bool = hasattr(types.CodeType, "replace") and hasattr(types.CodeType, "co_qualname")

F = TypeVar("F", bound=Callable[..., Any])


def adam_step_(params: list[Tensor], grads: list[Tensor], exp_avgs: list[Tensor],
               exp_avg_sqs: list[Tensor], steps: list[Tensor], *, lr: float, beta1: float,
               beta2: float, weight_decay: float, eps: float) -> None:
    """One Adam step (Kingma and Ba 2015, Algorithm 1; ``torch.optim.Adam`` without amsgrad or
    maximize) on lists of tensors, in place: each step count (a float scalar tensor, as Adam keeps
    it) goes up by one, then for each parameter ``p`` of any shape, with its gradient ``g``, first
    and second moments ``m`` and ``v`` (``p``'s shape) and step count ``t``::

        g = g + weight_decay * p
        m = m + (1 - beta1) (g - m);   v = beta2 v + (1 - beta2) g^2
        p = p - lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)

    Fast path: ``torch._foreach_add_`` on the step counts and the fused kernel
    ``torch._fused_adam_`` (what ``torch.optim.Adam(fused=True)`` runs), one call for all tensors.
    Fallback: a Python loop over the tensors with ``torch.optim.Adam``'s per-tensor formula (its
    ``foreach=False, fused=False`` path, to the bit). Against the fast path: the same step counts
    and moments to the bit, parameters within float rounding (rtol 1e-5, atol 1e-7 in float32
    over five steps, tested), since the fused kernel orders the update's operations differently."""
    if HAS_FUSED_ADAM and not public_only:
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=lr, beta1=beta1,
                           beta2=beta2, weight_decay=weight_decay, eps=eps, maximize=False)
        return
    for p, g, m, v, t in zip(params, grads, exp_avgs, exp_avg_sqs, steps, strict=True):
        t += 1
        if weight_decay != 0:
            g = g.add(p, alpha=weight_decay)
        m.lerp_(g, 1 - beta1)
        v.mul_(beta2).addcmul_(g, g, value=1 - beta2)
        step = float(t)
        step_size = lr / (1 - beta1 ** step)
        bias_correction2_sqrt = (1 - beta2 ** step) ** 0.5
        p.addcdiv_(m, (v.sqrt() / bias_correction2_sqrt).add_(eps), value=-step_size)


def lerp_(starts: list[Tensor], ends: list[Tensor], weight: float) -> None:
    """``starts[i] += weight * (ends[i] - starts[i])`` in place for every i, tensors of any shape
    (``starts[i]`` and ``ends[i]`` alike): ``Tensor.lerp_`` over two lists.

    Fast path: ``torch._foreach_lerp_``, one call for all tensors. Fallback: a Python loop of
    ``Tensor.lerp_``; the same formula, so the same results to the bit (tested on the CPU)."""
    if HAS_FOREACH_LERP and not public_only:
        torch._foreach_lerp_(starts, ends, weight)
        return
    for start, end in zip(starts, ends, strict=True):
        start.lerp_(end, weight)


@functools.cache
def _dynamo_config() -> Any:
    """Dynamo's configuration module if it has ``recompile_limit``, else ``None`` (looked for once)."""
    try:
        from torch._dynamo import config
    except ImportError:
        return None
    return config if isinstance(getattr(config, "recompile_limit", None), int) else None


@functools.cache
def cpp_wrapper_available() -> bool:
    """Whether TorchInductor can build its C++ wrapper here (looked for once): its configuration
    has the ``cpp_wrapper`` switch, and Python's headers (``Python.h``, in Debian's
    ``python3-dev``) are where Inductor looks for them, since the wrapper is a Python extension
    module. Inductor's kernels themselves need no Python headers."""
    try:
        from torch._inductor import config
    except ImportError:
        return False
    headers = Path(sysconfig.get_path("include")) / "Python.h"
    return isinstance(getattr(config, "cpp_wrapper", None), bool) and headers.exists()


def compile_static(fn: Callable[..., Any], device_type: str) -> Callable[..., Any]:
    """``fn`` compiled by ``torch.compile`` with static shapes, for tensors on ``device_type``.

    Fast path, on the CPU where :func:`cpp_wrapper_available`: TorchInductor's ``cpp_wrapper``
    option, which writes the code that calls a graph's kernels and matrix products in C++ rather
    than Python. The kernels are the same, so the results are the same to the bit (tested); each
    call of a graph costs less (1-4% of an update on the quiet 2-core machine, up to 16% on a
    loaded one: benchmarks/README.md, `ab_commits.sh`, and its history). Fallback (and on other
    devices, where the option is untested here): ``torch.compile(fn, dynamic=False)``."""
    if device_type == "cpu" and not public_only and cpp_wrapper_available():
        return torch.compile(fn, dynamic=False, options={"cpp_wrapper": True})
    return torch.compile(fn, dynamic=False)


def raise_recompile_limit(at_least: int) -> None:
    """Let ``torch.compile`` keep at least ``at_least`` compiled graphs per function before it
    stops compiling it and runs it eagerly.

    Fast path: raises ``torch._dynamo.config.recompile_limit`` (never lowers it). Fallback: nothing;
    Dynamo's own limit stays, so a function recompiled past it runs eagerly: the same results,
    slower."""
    config = None if public_only else _dynamo_config()
    if config is not None:
        config.recompile_limit = max(config.recompile_limit, at_least)


def with_own_code(fn: F, name: str) -> F:
    """``fn`` with a code object of its own, named ``name``: Dynamo keeps compiled graphs per code
    object, so two closures of one function (sharing its code object) would check each other's
    guards on every call. Returns ``fn`` itself, whose behaviour is unchanged.

    Fast path: replaces ``fn.__code__`` by a copy with ``co_name`` and ``co_qualname`` set to
    ``name`` (``CodeType.replace``). Fallback: ``fn`` untouched; the closures share their code
    object: the same results, each compiled call a little slower."""
    if HAS_CODE_RENAME and not public_only:
        fn.__code__ = fn.__code__.replace(co_name=name, co_qualname=name)
    return fn
