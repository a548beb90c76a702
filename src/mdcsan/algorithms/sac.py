"""SAC (Haarnoja et al. 2018, with the learned entropy coefficient of Haarnoja et al. 2019) for E
seeds at once, as Stable-Baselines3 computes it: a squashed Gaussian policy, twin critics without
a target policy, an entropy coefficient learned towards the target entropy ``-act_dim``.

The policy's mean is the actor's own pre-tanh action (its decoder); its log standard deviation
comes from one of two heads (``--log-std``, :data:`LOG_STDS`): ``spiking``, a second decoder of
the actor's own kind on the same features (for a spiking actor a second group decoder on its
output populations), or ``popsan``, a separate deep ReLU network from the observation, as
PopSAN's SAC actor. Evaluation and the saved policies take the mean action, ``tanh(mu)``: the
actor alone.

Every loss is the sum over seeds of that seed's mean loss, and each seed has its own entropy
coefficient, so no seed's update depends on another seed's data (docs/design.md, 'The seed axis').
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..actors import Actor
from ..critics import Critics, smallest
from ..ensemble import EnsembleMLP, seed_generators
from ..replay import Batch, RunningNorm
from ..torch_ops import lerp_
from .optim import AdamStep, adam, autograd_gradients, check_precision, compiled_gradients, set_grads, update_autocast

if TYPE_CHECKING:
    from ..config import TrainConfig

#: Where the policy's log standard deviation comes from (``--log-std``): ``spiking`` (the default),
#: a second decoder on the actor's own features; ``popsan``, a separate ReLU network on the
#: observation (docs/design.md, 'SAC's stochastic actors').
LOG_STDS = ("spiking", "popsan")
#: The log standard deviation is clamped to this range (Stable-Baselines3's and PopSAN's).
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


def squashed_log_prob(u: Tensor, eps: Tensor, log_std: Tensor) -> Tensor:
    """``log pi(a | s)`` ``[E, B]`` of the action ``a = tanh(u)``, ``u = mu + exp(log_std) * eps``
    (all ``[E, B, act_dim]``): the diagonal Gaussian's log density at ``u`` minus the log
    determinant of tanh's Jacobian, ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2 u))`` per
    component (the exact, stable form; Stable-Baselines3 writes ``log(1 - a^2 + 1e-6)``)."""
    gaussian = (-0.5 * eps.square() - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    return gaussian - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)


class SquashedGaussian(nn.Module):
    """The stochastic policy of SAC around ``actor`` (``act_limit`` 1): ``a = tanh(mu + std * eps)``,
    ``eps ~ N(0, I)``, with ``mu`` the actor's pre-tanh action and ``log std`` from ``log_std``'s head
    (:data:`LOG_STDS`), clamped to [-20, 2]. The head's parameters are drawn from each seed's
    stream ``log_std``, so the actor starts as it would under TD3."""

    def __init__(self, actor: Actor, log_std: str) -> None:
        super().__init__()
        if log_std not in LOG_STDS:
            raise ValueError(f"unknown log_std {log_std!r}; allowed: {', '.join(LOG_STDS)}")
        if actor.act_limit != 1.0:
            raise ValueError(f"SAC trains an actor acting in [-1, 1], not one of act_limit {actor.act_limit}")
        self.actor, self.kind = actor, log_std
        gens = seed_generators(actor.seeds, "log_std")
        self.log_std: nn.Module = (actor.decoder_head(gens) if log_std == "spiking" else
                                   EnsembleMLP([actor.obs_dim, *actor.options["hidden_sizes"], actor.act_dim], gens))

    def mean_and_log_std(self, obs: Tensor,
                         generator: torch.Generator | None = None) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        """``mu`` and the clamped ``log std``, ``[E, B, act_dim]`` each, on normalised observations
        ``[E, B, obs_dim]``, and the actor's firing rates ``{layer: [E, B]}``."""
        features, stats = self.actor.features(obs, generator)
        mu = self.actor.decode(features)
        raw = self.actor.decode(features, self.log_std) if self.kind == "spiking" else self.log_std(obs)
        return mu, raw.clamp(LOG_STD_MIN, LOG_STD_MAX), stats

    def sample(self, obs: Tensor, eps: Tensor) -> tuple[Tensor, Tensor]:
        """Actions ``tanh(mu + std * eps)`` ``[E, B, act_dim]`` (reparameterised: differentiable in
        the policy's parameters) for standard normal ``eps [E, B, act_dim]``, and their
        :func:`squashed_log_prob` ``[E, B]``."""
        mu, log_std, _ = self.mean_and_log_std(obs)
        u = mu + log_std.exp() * eps
        return torch.tanh(u), squashed_log_prob(u, eps, log_std)


@dataclass
class SACConfig:
    gamma: float = 0.99
    tau: float = 0.005
    #: the actor's learning rate (the mean's, and the ``spiking`` log-std head's)
    actor_lr: float = 1e-4
    #: the critics' learning rate, also the entropy coefficient's and the ``popsan`` log-std network's
    critic_lr: float = 1e-3
    precision: str = "fp32"
    #: the entropy the coefficient is tuned towards; Stable-Baselines3's ``auto``: ``-act_dim``
    target_entropy: float = -1.0
    #: the entropy coefficient's initial value (Stable-Baselines3's ``auto``: 1)
    init_ent_coef: float = 1.0


class SAC:
    """Policy (:class:`SquashedGaussian`), twin critics and their target, optimisers and each seed's
    entropy coefficient. Per update, on a batch of every seed (Stable-Baselines3's order):

        alpha = exp(log_alpha)                       (this update's coefficient, per seed)
        a', logp' = pi(s'), eps' ~ N(0, I)           (the current policy: SAC has no target policy)
        y   = r + gamma * (1 - terminated) * (min(Q1_targ, Q2_targ)(s', a') - alpha * logp')
        L_Q = 0.5 * (mean (Q1(s, a) - y)^2 + mean (Q2(s, a) - y)^2)
        L_pi = mean (alpha * logp - min(Q1, Q2)(s, a~)),  a~, logp = pi(s), eps ~ N(0, I),
               with the critics just updated
        L_alpha = -mean log_alpha * (logp + target_entropy)
        Polyak average of the critics' target

    ``log_alpha`` gets its gradient directly, ``-mean(logp + target_entropy)``."""

    name: ClassVar[str] = "sac"
    settings: ClassVar[tuple[str, ...]] = ("log_std",)
    metrics: ClassVar[tuple[str, ...]] = ("ent_coef", "entropy")

    def __init__(self, policy: SquashedGaussian, critic: Critics, norm: RunningNorm, config: SACConfig) -> None:
        check_precision(config.precision)
        if critic.n_critics != 2:
            raise ValueError(f"SAC has twin critics, not {critic.n_critics}")
        self.policy, self.actor, self.critic, self.norm, self.cfg = policy, policy.actor, critic, norm, config
        self.critic_target = copy.deepcopy(critic).requires_grad_(False)
        device = next(critic.parameters()).device
        self._actor_params: list[Tensor] = list(self.actor.parameters())
        self._head_params: list[Tensor] = list(policy.log_std.parameters())
        self._policy_params = [*self._actor_params, *self._head_params]  # the order of policy.parameters()
        # the popsan network trains at the critic's rate, as PopSAN's own SAC trains it
        together = policy.kind == "spiking"
        self.actor_opt, self._actor_step = adam(self._policy_params if together else self._actor_params,
                                                config.actor_lr)
        self.log_std_opt: torch.optim.Adam | None = None
        self._log_std_step: AdamStep | None = None
        if not together:
            self.log_std_opt, self._log_std_step = adam(self._head_params, config.critic_lr)
        self.critic_opt, self._critic_step = adam(list(critic.parameters()), config.critic_lr)
        self.log_ent_coef = torch.full((self.actor.n_seeds,), math.log(config.init_ent_coef), device=device,
                                       requires_grad=True)
        self.ent_coef_opt, self._ent_coef_step = adam([self.log_ent_coef], config.critic_lr)
        self._critic_params: list[Tensor] = list(critic.parameters())
        self._polyak_targets: list[Tensor] = list(self.critic_target.parameters())
        self.updates = 0
        self._critic_grads = autograd_gradients(self.batch_critic_loss)
        self._actor_grads = autograd_gradients(self.actor_loss)
        self._device_type = device.type

    @classmethod
    def from_config(cls, cfg: TrainConfig, actor: Actor, norm: RunningNorm, actor_lr: float) -> SAC:
        """SAC for ``actor`` with a training run's settings (``cfg.precision`` chosen): the log-std
        head ``cfg.log_std``, target entropy ``-act_dim``, the entropy coefficient starting at 1."""
        device = next(actor.parameters()).device
        critic = Critics(actor.obs_dim, actor.act_dim, cfg.seeds).to(device)
        assert cfg.precision is not None  # chosen by machine_settings
        return cls(SquashedGaussian(actor, cfg.log_std).to(device), critic, norm,
                   SACConfig(cfg.gamma, cfg.tau, actor_lr, cfg.critic_lr, cfg.precision,
                             target_entropy=-float(actor.act_dim)))

    def autocast(self) -> torch.autocast:
        """The matmul precision context of the update (a no-op for fp32)."""
        return update_autocast(self._device_type, self.cfg.precision)

    def compile(self) -> SAC:
        """Compile the gradients of the critics' and the policy's losses, each one graph of forward
        and backward pass (as :meth:`TD3.compile <mdcsan.algorithms.td3.TD3.compile>`)."""
        self._critic_grads = compiled_gradients(self.critic, self.batch_critic_loss, self._device_type)
        self._actor_grads = compiled_gradients(self.policy, self.actor_loss, self._device_type)
        return self

    def behaviour(self, obs: Tensor) -> tuple[Tensor, dict[str, Tensor], tuple[Tensor, ...]]:
        """The mean action ``tanh(mu)`` ``[E, B, act_dim]`` on normalised observations, the actor's
        firing rates, and ``(mu, log std)`` for :meth:`explore`."""
        mu, log_std, stats = self.policy.mean_and_log_std(obs)
        return torch.tanh(mu), stats, (mu, log_std)

    def explore(self, action: Tensor, aux: tuple[Tensor, ...]) -> Tensor:
        """A sample of the policy, ``tanh(mu + std * eps)`` ``[E, act_dim]``, ``eps ~ N(0, I)``."""
        mu, log_std = aux
        return torch.tanh(mu + log_std.exp() * torch.randn(mu.shape, device=mu.device))

    def critic_loss(self, obs: Tensor, next_obs: Tensor, act: Tensor, rew: Tensor, term: Tensor,
                    eps: Tensor, ent_coef: Tensor) -> tuple[Tensor, Tensor]:
        """Per-seed critic losses ``[E]`` and Q1 ``[E, B]`` (detached) on normalised observations
        ``[E, B, obs_dim]``, actions ``[E, B, act_dim]``, rewards and terminations ``[E, B]``, the
        next actions' standard normal noise ``eps [E, B, act_dim]`` and each seed's entropy
        coefficient ``[E]``."""
        with torch.no_grad(), self.autocast():
            next_act, next_log_prob = self.policy.sample(next_obs, eps)
            soft = smallest(self.critic_target(next_obs, next_act)) - ent_coef.unsqueeze(1) * next_log_prob
            # termination ends bootstrapping, truncation does not
            target = rew + self.cfg.gamma * (1.0 - term) * soft
        with self.autocast():
            q1, q2 = self.critic(obs, act)
        loss = 0.5 * (((q1 - target) ** 2).mean(dim=1) + ((q2 - target) ** 2).mean(dim=1))
        return loss, q1.detach()

    def batch_critic_loss(self, obs: Tensor, next_obs: Tensor, count: Tensor, mean: Tensor, m2: Tensor, act: Tensor,
                          rew: Tensor, term: Tensor, eps: Tensor, ent_coef: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """:meth:`critic_loss` of a replay batch as sampled (raw observations, normalised here with
        the statistics given, as :meth:`TD3.batch_critic_loss
        <mdcsan.algorithms.td3.TD3.batch_critic_loss>`); also returns the normalised observations."""
        scale = self.norm.scale((count, mean, m2))
        obs, next_obs = self.norm.normalize(obs, scale), self.norm.normalize(next_obs, scale)
        loss, q1 = self.critic_loss(obs, next_obs, act, rew, term, eps, ent_coef)
        return loss, q1, obs

    def actor_loss(self, obs: Tensor, eps: Tensor, ent_coef: Tensor) -> tuple[Tensor, Tensor]:
        """Per-seed policy losses ``mean(alpha * logp - min(Q1, Q2)(s, a))`` ``[E]`` on normalised
        observations ``[E, B, obs_dim]`` with the actions' standard normal noise ``eps``, and the
        log-probabilities ``logp [E, B]`` (detached)."""
        with self.autocast():
            act, log_prob = self.policy.sample(obs, eps)
            q = smallest(self.critic(obs, act))
        return (ent_coef.unsqueeze(1) * log_prob - q).mean(dim=1), log_prob.detach()

    def update(self, batch: Batch, noise: tuple[Tensor, Tensor] | None = None) -> dict[str, Tensor]:
        """One gradient step on a batch per seed (raw observations ``[E, B, obs_dim]``), with the
        standard normal noise ``noise = (eps, eps')`` ``[E, B, act_dim]`` each of the actions on
        ``obs`` and on ``next_obs`` (drawn here from torch's generator, in that order, when not
        given).

        Returns per-seed metrics ``[E]``: ``critic_loss``, ``q_mean`` (of Q1), ``actor_loss``,
        ``ent_coef`` (the coefficient this update used) and ``entropy`` (``-mean logp`` of the
        policy's actions on ``obs``)."""
        eps, next_eps = (torch.randn_like(batch.act), torch.randn_like(batch.act)) if noise is None else noise
        ent_coef = self.log_ent_coef.detach().exp()
        grads, (critic_loss, q1, obs) = self._critic_grads(
            self._critic_params, batch.obs, batch.next_obs, *self.norm.stats(), batch.act, batch.rew, batch.term,
            next_eps, ent_coef)
        set_grads(self._critic_params, grads)
        self._critic_step()
        # the policy's loss reads the critics just updated, and trains the policy only
        grads, (actor_loss, log_prob) = self._actor_grads(self._policy_params, obs, eps, ent_coef)
        set_grads(self._policy_params, grads)
        self._actor_step()
        if self._log_std_step is not None:
            self._log_std_step()
        # L_alpha = -mean(log_alpha * (logp + target)): its gradient in log_alpha, per seed
        self.log_ent_coef.grad = -(log_prob + self.cfg.target_entropy).mean(dim=1)
        self._ent_coef_step()
        with torch.no_grad():  # Polyak averaging of the critics' target: theta' = tau theta + (1 - tau) theta'
            lerp_(self._polyak_targets, self._critic_params, self.cfg.tau)
        self.updates += 1
        return {"critic_loss": critic_loss.detach(), "q_mean": q1.mean(dim=1), "actor_loss": actor_loss.detach(),
                "ent_coef": ent_coef, "entropy": -log_prob.mean(dim=1)}

    def state_dict(self) -> dict[str, Any]:
        state = {"actor": self.actor.state_dict(), "log_std": self.policy.log_std.state_dict(),
                 "critic": self.critic.state_dict(), "critic_target": self.critic_target.state_dict(),
                 "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
                 "log_ent_coef": self.log_ent_coef.detach().clone(), "ent_coef_opt": self.ent_coef_opt.state_dict(),
                 "updates": self.updates}
        if self.log_std_opt is not None:
            state["log_std_opt"] = self.log_std_opt.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.policy.log_std.load_state_dict(state["log_std"])
        for name in ("critic", "critic_target", "actor_opt", "critic_opt", "ent_coef_opt"):
            getattr(self, name).load_state_dict(state[name])
        if self.log_std_opt is not None:
            self.log_std_opt.load_state_dict(state["log_std_opt"])
        with torch.no_grad():
            self.log_ent_coef.copy_(state["log_ent_coef"])
        self.updates = int(state["updates"])
