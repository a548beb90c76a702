"""The TD3 update (Fujimoto et al. 2018) for E seeds at once.

Every loss is the sum over seeds of that seed's mean loss, so no seed's gradient depends on another
seed's data, and Adam (elementwise) keeps the seeds independent (docs/design.md, 'The seed axis').
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from .critics import TwinCritic
from .replay import Batch, RunningNorm
from .torch_ops import adam_step_, compile_static, lerp_, raise_recompile_limit, with_own_code

PRECISIONS = ("fp32", "bf16-mixed")


def _set_grads(params: list[Tensor], grads: tuple[Tensor, ...]) -> None:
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


@dataclass
class TD3Config:
    gamma: float = 0.99
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    #: "fp32", or "bf16-mixed": matrix products in bfloat16 under autocast, but for those too small
    #: to gain (``EnsembleLinear.bf16_min_macs``); weights, optimiser state, neuron state and losses
    #: stay float32
    precision: str = "fp32"


class TD3:
    """Actor, twin critics, their targets and optimisers. Actions live in [-1, 1]."""

    def __init__(self, actor: nn.Module, critic: TwinCritic, norm: RunningNorm, config: TD3Config) -> None:
        self.actor, self.critic, self.norm, self.cfg = actor, critic, norm, config
        self.actor_target = copy.deepcopy(actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(critic).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(actor.parameters(), lr=config.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(critic.parameters(), lr=config.critic_lr, fused=True)
        self._actor_step, self._critic_step = AdamStep(self.actor_opt), AdamStep(self.critic_opt)
        # gathered once: walking the modules for their parameters costs more than the Polyak kernel
        self._critic_params: list[Tensor] = list(critic.parameters())
        self._actor_params: list[Tensor] = list(actor.parameters())
        self._polyak_targets: list[Tensor] = [*self.actor_target.parameters(), *self.critic_target.parameters()]
        self._polyak_sources = [*self._actor_params, *self._critic_params]
        self.updates = 0
        self._critic_grads = autograd_gradients(self.batch_critic_loss)
        self._actor_grads = autograd_gradients(self.actor_loss)
        self._device_type = next(critic.parameters()).device.type
        if config.precision not in PRECISIONS:
            raise ValueError(f"unknown precision {config.precision!r}; allowed: {', '.join(PRECISIONS)}")

    def autocast(self) -> torch.autocast:
        """The matmul precision context of the update (a no-op for fp32)."""
        return torch.autocast(self._device_type, dtype=torch.bfloat16, enabled=self.cfg.precision == "bf16-mixed")

    def compile(self) -> TD3:
        """Compile the gradients of both losses with TorchInductor (static shapes), each as one graph
        of forward and backward pass (:func:`func_gradients`): the target, the actor's neuron
        chains and the critic's layers fuse into a few loops. Same results as the plain update
        (tested); the first update compiles (seconds with a warm cache, minutes cold)."""
        raise_recompile_limit(64)
        self._critic_grads = torch.no_grad()(
            compile_static(func_gradients(self.critic, self.batch_critic_loss), self._device_type))
        self._actor_grads = torch.no_grad()(
            compile_static(func_gradients(self.actor, self.actor_loss), self._device_type))
        return self

    def critic_loss(self, obs: Tensor, next_obs: Tensor, act: Tensor, rew: Tensor, term: Tensor,
                    noise: Tensor) -> tuple[Tensor, Tensor]:
        """Per-seed critic losses ``[E]`` and Q1 ``[E, B]`` (detached) on normalised observations
        ``[E, B, obs_dim]``, actions ``[E, B, act_dim]``, rewards and terminations ``[E, B]`` and the
        target-smoothing noise ``[E, B, act_dim]`` (already clipped)."""
        cfg = self.cfg
        with torch.no_grad(), self.autocast():
            # target policy smoothing: a' = clip(pi'(s') + clip(eps, -c, c), -1, 1)
            next_act = (self.actor_target(next_obs) + noise).clamp(-1.0, 1.0)
            tq1, tq2 = self.critic_target(next_obs, next_act)
            # clipped double-Q target; termination ends bootstrapping, truncation does not
            target = rew + cfg.gamma * (1.0 - term) * torch.minimum(tq1, tq2)
        with self.autocast():
            q1, q2 = self.critic(obs, act)
        loss = ((q1 - target) ** 2).mean(dim=1) + ((q2 - target) ** 2).mean(dim=1)
        return loss, q1.detach()

    def batch_critic_loss(self, obs: Tensor, next_obs: Tensor, count: Tensor, mean: Tensor, m2: Tensor, act: Tensor,
                          rew: Tensor, term: Tensor, eps: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """:meth:`critic_loss` of a replay batch as sampled: raw observations ``[E, B, obs_dim]``,
        normalised with the statistics given (:meth:`~mdcsan.replay.RunningNorm.stats`), and
        standard normal noise ``eps [E, B, act_dim]``, scaled and clipped here into the target
        smoothing noise (TD3: ``clip(N(0, sigma), -c, c)``). Returns the per-seed losses ``[E]``,
        Q1 ``[E, B]`` and the normalised observations, which the actor's loss reads. One function
        of tensors, so that the compiled update does the normalisation in its graph."""
        cfg, scale = self.cfg, self.norm.scale((count, mean, m2))
        obs, next_obs = self.norm.normalize(obs, scale), self.norm.normalize(next_obs, scale)
        noise = (eps * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip)
        loss, q1 = self.critic_loss(obs, next_obs, act, rew, term, noise)
        return loss, q1, obs

    def actor_loss(self, obs: Tensor) -> Tensor:
        """Per-seed actor losses ``-mean Q1(s, pi(s))``, ``[E]``, on normalised observations ``[E, B, obs_dim]``."""
        with self.autocast():
            return -self.critic.q1(obs, self.actor(obs)).mean(dim=1)

    def update(self, batch: Batch) -> dict[str, Tensor]:
        """One gradient step on a batch per seed (:class:`~mdcsan.replay.Batch`, raw observations
        ``[E, B, obs_dim]``).

        Returns per-seed metrics ``[E]``: ``critic_loss``, ``q_mean``, and on policy-update steps
        ``actor_loss``.
        """
        cfg = self.cfg
        grads, (critic_loss, q1, obs) = self._critic_grads(
            self._critic_params, batch.obs, batch.next_obs, *self.norm.stats(), batch.act, batch.rew, batch.term,
            torch.randn_like(batch.act))
        _set_grads(self._critic_params, grads)
        self._critic_step()
        metrics = {"critic_loss": critic_loss.detach(), "q_mean": q1.mean(dim=1)}

        self.updates += 1
        if self.updates % cfg.policy_delay == 0:
            # the actor's loss trains the actor only: the critic's parameters are not differentiated
            grads, actor_loss = self._actor_grads(self._actor_params, obs)
            _set_grads(self._actor_params, grads)
            self._actor_step()
            metrics["actor_loss"] = actor_loss.detach()
            with torch.no_grad():  # Polyak averaging of both targets: theta' = tau theta + (1 - tau) theta'
                lerp_(self._polyak_targets, self._polyak_sources, cfg.tau)
        return metrics

    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "actor_target": self.actor_target.state_dict(), "critic_target": self.critic_target.state_dict(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        self.updates = int(state["updates"])
