"""TD3 (Fujimoto et al. 2018) for E seeds at once: twin critics, target policy smoothing, a
delayed actor update.

Every loss is the sum over seeds of that seed's mean loss, so no seed's gradient depends on another
seed's data, and Adam (elementwise) keeps the seeds independent (docs/design.md, 'The seed axis').
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import torch
from torch import Tensor

from ..actors import Actor
from ..critics import Critics, smallest
from ..replay import Batch, RunningNorm
from ..torch_ops import lerp_
from .optim import adam, autograd_gradients, check_precision, compiled_gradients, set_grads, update_autocast

if TYPE_CHECKING:
    from ..config import TrainConfig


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
    #: standard deviation of the Gaussian exploration noise added to the actor's action
    expl_noise: float = 0.1


class TD3:
    """Actor, critics, their targets and optimisers. Actions live in [-1, 1]. ``critic`` holds two Q
    networks (TD3's clipped double-Q; DDPG's subclass, one)."""

    name: ClassVar[str] = "td3"
    #: the settings of a run (:class:`~mdcsan.config.TrainConfig` fields) it takes that not every algorithm takes
    settings: ClassVar[tuple[str, ...]] = ("expl_noise", "policy_noise", "noise_clip", "policy_delay")
    #: per-seed metrics of :meth:`update` beyond every algorithm's (progress.csv's columns)
    metrics: ClassVar[tuple[str, ...]] = ()

    def __init__(self, actor: Actor, critic: Critics, norm: RunningNorm, config: TD3Config) -> None:
        check_precision(config.precision)
        self.actor, self.critic, self.norm, self.cfg = actor, critic, norm, config
        self.actor_target = copy.deepcopy(actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(critic).requires_grad_(False)
        self.actor_opt, self._actor_step = adam(list(actor.parameters()), config.actor_lr)
        self.critic_opt, self._critic_step = adam(list(critic.parameters()), config.critic_lr)
        # gathered once: walking the modules for their parameters costs more than the Polyak kernel
        self._critic_params: list[Tensor] = list(critic.parameters())
        self._actor_params: list[Tensor] = list(actor.parameters())
        self._polyak_targets: list[Tensor] = [*self.actor_target.parameters(), *self.critic_target.parameters()]
        self._polyak_sources = [*self._actor_params, *self._critic_params]
        self.updates = 0
        self._critic_grads = autograd_gradients(self.batch_critic_loss)
        self._actor_grads = autograd_gradients(self.actor_loss)
        self._device_type = next(critic.parameters()).device.type

    @classmethod
    def from_config(cls, cfg: TrainConfig, actor: Actor, norm: RunningNorm, actor_lr: float) -> TD3:
        """The algorithm of a training run's settings (``cfg.precision`` chosen) for ``actor``,
        with twin critics of the actor's sizes on its device."""
        critic = Critics(actor.obs_dim, actor.act_dim, cfg.seeds).to(next(actor.parameters()).device)
        assert cfg.precision is not None  # chosen by machine_settings
        return cls(actor, critic, norm, TD3Config(cfg.gamma, cfg.tau, cfg.policy_noise, cfg.noise_clip,
                                                  cfg.policy_delay, actor_lr, cfg.critic_lr, cfg.precision,
                                                  cfg.expl_noise))

    def autocast(self) -> torch.autocast:
        """The matmul precision context of the update (a no-op for fp32)."""
        return update_autocast(self._device_type, self.cfg.precision)

    def compile(self) -> TD3:
        """Compile the gradients of both losses with TorchInductor (static shapes), each as one graph
        of forward and backward pass (:func:`~mdcsan.algorithms.optim.compiled_gradients`): the target,
        the actor's neuron chains and the critic's layers fuse into a few loops. Same results as the
        plain update (tested); the first update compiles (seconds with a warm cache, minutes cold)."""
        self._critic_grads = compiled_gradients(self.critic, self.batch_critic_loss, self._device_type)
        self._actor_grads = compiled_gradients(self.actor, self.actor_loss, self._device_type)
        return self

    def behaviour(self, obs: Tensor) -> tuple[Tensor, dict[str, Tensor], tuple[Tensor, ...]]:
        """The actor's action in [-1, 1] ``[E, B, act_dim]`` on normalised observations
        ``[E, B, obs_dim]`` and its firing rates; exploration needs nothing more (``()``)."""
        a, stats = self.actor.forward_with_stats(obs)
        return a, stats, ()

    def explore(self, action: Tensor, aux: tuple[Tensor, ...]) -> Tensor:
        """The action taken, ``[E, act_dim]``: the actor's plus Gaussian noise of std
        ``expl_noise``, clipped to [-1, 1] (Fujimoto et al. 2018)."""
        noise = torch.randn(action.shape, device=action.device)
        return (action + self.cfg.expl_noise * noise).clamp(-1.0, 1.0)

    def critic_loss(self, obs: Tensor, next_obs: Tensor, act: Tensor, rew: Tensor, term: Tensor,
                    noise: Tensor) -> tuple[Tensor, Tensor]:
        """Per-seed critic losses ``[E]`` and Q1 ``[E, B]`` (detached) on normalised observations
        ``[E, B, obs_dim]``, actions ``[E, B, act_dim]``, rewards and terminations ``[E, B]`` and the
        target-smoothing noise ``[E, B, act_dim]`` (already clipped)."""
        cfg = self.cfg
        with torch.no_grad(), self.autocast():
            # target policy smoothing: a' = clip(pi'(s') + clip(eps, -c, c), -1, 1)
            next_act = (self.actor_target(next_obs) + noise).clamp(-1.0, 1.0)
            # clipped double-Q target; termination ends bootstrapping, truncation does not
            target = rew + cfg.gamma * (1.0 - term) * smallest(self.critic_target(next_obs, next_act))
        with self.autocast():
            qs = self.critic(obs, act)
        loss = ((qs[0] - target) ** 2).mean(dim=1)
        for q in qs[1:]:
            loss = loss + ((q - target) ** 2).mean(dim=1)
        return loss, qs[0].detach()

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

    def update(self, batch: Batch, noise: Tensor | None = None) -> dict[str, Tensor]:
        """One gradient step on a batch per seed (:class:`~mdcsan.replay.Batch`, raw observations
        ``[E, B, obs_dim]``), with the target smoothing's standard normal noise ``noise [E, B,
        act_dim]`` (drawn here from torch's generator when not given).

        Returns per-seed metrics ``[E]``: ``critic_loss``, ``q_mean``, and on policy-update steps
        ``actor_loss``.
        """
        cfg = self.cfg
        eps = torch.randn_like(batch.act) if noise is None else noise
        grads, (critic_loss, q1, obs) = self._critic_grads(
            self._critic_params, batch.obs, batch.next_obs, *self.norm.stats(), batch.act, batch.rew, batch.term,
            eps)
        set_grads(self._critic_params, grads)
        self._critic_step()
        metrics = {"critic_loss": critic_loss.detach(), "q_mean": q1.mean(dim=1)}

        self.updates += 1
        if self.updates % cfg.policy_delay == 0:
            # the actor's loss trains the actor only: the critic's parameters are not differentiated
            grads, actor_loss = self._actor_grads(self._actor_params, obs)
            set_grads(self._actor_params, grads)
            self._actor_step()
            metrics["actor_loss"] = actor_loss.detach()
            with torch.no_grad():  # Polyak averaging of both targets: theta' = tau theta + (1 - tau) theta'
                lerp_(self._polyak_targets, self._polyak_sources, cfg.tau)
        return metrics

    def state_dict(self) -> dict[str, Any]:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "actor_target": self.actor_target.state_dict(), "critic_target": self.critic_target.state_dict(),
                "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                "updates": self.updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        self.updates = int(state["updates"])
