"""The off-policy algorithms a run trains its actor with (``--algo``): TD3 (the paper's), DDPG and
SAC, each for E seeds at once, behind one small protocol, :class:`Algorithm`.

The training loop (:class:`mdcsan.train.Trainer`) is the same for every algorithm: collect
(:mod:`mdcsan.collect`), store, update, evaluate, checkpoint, log. An algorithm supplies what
differs: its networks besides the actor (critics, targets, a log-std head) and their optimisers,
built from the run's settings by :meth:`Algorithm.from_config`; the update of a batch of every
seed (:meth:`Algorithm.update`); exploration (:meth:`Algorithm.behaviour` on the normalised
observations, compiled with the acting step, then :meth:`Algorithm.explore`); and its state for
checkpoints. Evaluation and the saved policies use the actor's own deterministic action. A new
algorithm is one module here and one entry in :data:`ALGORITHMS`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar, Protocol

from torch import Tensor

from ..actors import Actor
from ..replay import Batch, RunningNorm
from .ddpg import DDPG
from .optim import PRECISIONS
from .sac import LOG_STDS, SAC, SACConfig, SquashedGaussian
from .td3 import TD3, TD3Config

if TYPE_CHECKING:
    from ..config import TrainConfig

__all__ = ["ALGORITHMS", "DDPG", "LOG_STDS", "PRECISIONS", "SAC", "TD3", "Algorithm", "SACConfig", "SquashedGaussian",
           "TD3Config"]


class Algorithm(Protocol):
    """An off-policy algorithm training ``actor``, E seeds at once (every tensor with a leading
    seed axis; no seed's update reads another seed's data). Actions live in [-1, 1]."""

    #: its ``--algo`` name, and the key of its state in a checkpoint
    name: ClassVar[str]
    #: the run's settings (:class:`~mdcsan.config.TrainConfig` fields) it takes that not every
    #: algorithm takes (TD3's target smoothing, ...); the others refuse them
    settings: ClassVar[tuple[str, ...]]
    #: per-seed metrics :meth:`update` returns beyond ``critic_loss``, ``actor_loss`` and ``q_mean``
    #: (more columns of progress.csv)
    metrics: ClassVar[tuple[str, ...]]
    actor: Actor
    #: gradient updates made so far
    updates: int

    @classmethod
    def from_config(cls, cfg: TrainConfig, actor: Actor, norm: RunningNorm, actor_lr: float) -> Algorithm:
        """The algorithm of a run's settings (``cfg.precision`` chosen) for ``actor``, whose
        observations ``norm`` normalises, training the actor at ``actor_lr``."""
        ...

    def compile(self) -> Algorithm:
        """Compile the update's gradients (``--fused``): the same results, faster."""
        ...

    def update(self, batch: Batch) -> dict[str, Tensor]:
        """One gradient step on a batch per seed (raw observations ``[E, B, obs_dim]``); per-seed
        metrics ``[E]`` (``critic_loss``, ``q_mean``, ``actor_loss`` when the actor was updated,
        and :attr:`metrics`)."""
        ...

    def behaviour(self, obs: Tensor) -> tuple[Tensor, dict[str, Tensor], tuple[Tensor, ...]]:
        """The policy on normalised observations ``[E, B, obs_dim]``: its own action in [-1, 1]
        ``[E, B, act_dim]`` (what evaluation takes), the actor's firing rates ``{layer: [E, B]}``,
        and what :meth:`explore` needs besides (tensors ``[E, B, ...]``). A function of tensors:
        training compiles it with the acting step."""
        ...

    def explore(self, action: Tensor, aux: tuple[Tensor, ...]) -> Tensor:
        """The action taken in training, ``[E, act_dim]`` in [-1, 1], from :meth:`behaviour`'s
        action and ``aux`` at one observation per seed (batch axis dropped); draws its noise
        from torch's generator."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything a checkpoint needs to continue exactly."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`."""
        ...


#: The algorithms by ``--algo`` name; TD3 is the default, the paper's.
ALGORITHMS: dict[str, type[Algorithm]] = {"td3": TD3, "ddpg": DDPG, "sac": SAC}
