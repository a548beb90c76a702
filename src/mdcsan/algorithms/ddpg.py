"""DDPG (Lillicrap et al. 2016) as Stable-Baselines3 defines it: TD3 with one critic, no target
policy smoothing and the actor updated at every critic update (``policy_delay`` 1), with TD3's
Gaussian exploration noise.

Stable-Baselines3's ``DDPG`` is its ``TD3`` with ``n_critics=1``, ``policy_delay=1``,
``target_policy_noise=0`` and ``target_noise_clip=0``; so is this one, for E seeds at once.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

from ..actors import Actor
from ..critics import Critics
from ..replay import RunningNorm
from .td3 import TD3, TD3Config

if TYPE_CHECKING:
    from ..config import TrainConfig


class DDPG(TD3):
    """One Q network per seed; per update on a batch per seed:

        a'  = pi_targ(s')                         (no smoothing noise)
        y   = r + gamma * (1 - terminated) * Q_targ(s', a')
        L_Q = mean (Q(s, a) - y)^2;   L_pi = -mean Q(s, pi(s))

    then the Polyak average of both targets."""

    name: ClassVar[str] = "ddpg"
    #: the settings of a run (:class:`~mdcsan.config.TrainConfig` fields) it takes that not every algorithm takes
    settings: ClassVar[tuple[str, ...]] = ("expl_noise",)

    @classmethod
    def from_config(cls, cfg: TrainConfig, actor: Actor, norm: RunningNorm, actor_lr: float) -> DDPG:
        """DDPG for ``actor`` with a training run's settings (``cfg.precision`` chosen)."""
        critic = Critics(actor.obs_dim, actor.act_dim, cfg.seeds, n_critics=1).to(next(actor.parameters()).device)
        assert cfg.precision is not None  # chosen by machine_settings
        return cls(actor, critic, norm, TD3Config(cfg.gamma, cfg.tau, policy_noise=0.0, noise_clip=0.0, policy_delay=1,
                                                  actor_lr=actor_lr, critic_lr=cfg.critic_lr,
                                                  precision=cfg.precision, expl_noise=cfg.expl_noise))
