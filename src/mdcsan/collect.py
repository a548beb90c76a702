"""Collecting experience: E tasks stepped together, one per seed.

:class:`Collector` acts (uniform random for the first ``start_steps``, then the algorithm's
exploration: TD3's and DDPG's the actor's action plus Gaussian noise, Fujimoto et al. 2018; SAC's a
sample of its policy), steps every seed's task, stores the transitions in the replay store, feeds
the observation statistics and starts new episodes where they ended.
Its state (the tasks' own state, the current observations, the episodes' partial returns) goes into
the run's checkpoint.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from .config import TrainConfig
from .envs import get_env_state, make_envs, reset_all, set_env_state
from .errors import UserError
from .replay import ReplayStore, RunningNorm
from .torch_ops import compile_static

#: An action component beyond this magnitude counts as saturated (``act_saturated`` in progress.csv).
SATURATED = 0.99
#: An algorithm's behaviour (:meth:`~mdcsan.algorithms.Algorithm.behaviour`): normalised
#: observations ``[E, B, obs_dim]`` -> actions in [-1, 1] ``[E, B, act_dim]``, the actor's
#: per-layer firing rates ``{layer: [E, B]}`` and what its exploration needs, tensors ``[E, B, ...]``.
Behaviour = Callable[[torch.Tensor], tuple[torch.Tensor, dict[str, torch.Tensor], tuple[torch.Tensor, ...]]]
#: An algorithm's exploration (:meth:`~mdcsan.algorithms.Algorithm.explore`): the behaviour's
#: action ``[E, act_dim]`` and the rest of its output -> the action taken, ``[E, act_dim]``.
Explore = Callable[[torch.Tensor, tuple[torch.Tensor, ...]], torch.Tensor]


class ActingStep:
    """The policy's part of a training step as one function of tensors: raw observations
    ``[E, obs_dim]`` (float32) -> the behaviour's actions in [-1, 1] ``[E, act_dim]`` before
    exploration, per-seed diagnostics ``[E]``: ``obs_clipped``, ``act_saturated`` and (spiking actors)
    ``fr_output`` (see :meth:`Collector.act`), and what the exploration needs besides (``[E, ...]``
    each).

    ``behaviour`` is the algorithm's policy (:data:`Behaviour`: for TD3 and DDPG the actor's
    forward pass), ``norm`` the run's observation statistics, read as
    inputs at every call. Fast path (``compiled``): the whole step compiled by
    :func:`~mdcsan.torch_ops.compile_static`, the normalisation and the diagnostics fused with the
    actor's forward pass, which saves their dispatch (about 0.25 of 0.5 ms a step at one seed);
    equal to the plain step to float rounding (tested). Plain: the same function run eagerly."""

    def __init__(self, behaviour: Behaviour, norm: RunningNorm, compiled: bool, device_type: str) -> None:
        self.behaviour, self.norm = behaviour, norm
        self._step = compile_static(self.pure, device_type) if compiled else self.pure

    def pure(self, raw: torch.Tensor, count: torch.Tensor, mean: torch.Tensor,
             m2: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor], tuple[torch.Tensor, ...]]:
        """The step on ``raw [E, obs_dim]`` with the statistics given (:meth:`RunningNorm.stats`)."""
        seen, clipped = self.norm.normalize_counting_clipped(raw, self.norm.scale((count, mean, m2)))
        a, stats, aux = self.behaviour(seen.unsqueeze(1))
        a = a[:, 0]
        diag = {"obs_clipped": clipped, "act_saturated": (a.abs() > SATURATED).to(torch.float32).mean(dim=1)}
        if "output" in stats:
            diag["fr_output"] = stats["output"][:, 0]
        return a, diag, tuple(x[:, 0] for x in aux)

    def __call__(self, raw: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor], tuple[torch.Tensor, ...]]:
        with torch.no_grad():
            return self._step(raw, *self.norm.stats())


class NonFiniteError(UserError):
    """A task returned a NaN or infinite observation or reward."""


class Collector:
    """The E tasks of a run (``envs``, their ``spec``), their current observations ``obs [E, obs_dim]``
    and episodes, feeding the replay store ``replay`` and the observation statistics ``norm``.

    ``failure_hint(fix)`` completes an error message with what survives a failure and what to do
    (the run's last checkpoint)."""

    def __init__(self, cfg: TrainConfig, device: torch.device, failure_hint: Callable[[str], str]) -> None:
        e = len(cfg.seeds)
        self.cfg, self.device, self.failure_hint = cfg, device, failure_hint
        self.envs, self.spec = make_envs(cfg.env, e, cfg.env_kwargs)
        self.norm = RunningNorm(e, self.spec.obs_dim, device, mode=cfg.obs_norm)
        self.replay = ReplayStore(e, self.spec.obs_dim, self.spec.act_dim, cfg.buffer_size, device)
        # with --norm-every K: each step's pre-step observations, merged into the statistics by K
        self.norm_block = (None if cfg.norm_every is None else
                           torch.zeros(e, cfg.norm_every, self.spec.obs_dim, dtype=torch.float64, device=device))
        self.norm_fill = 0
        self.obs = np.zeros((e, self.spec.obs_dim))
        self.ep_return = np.zeros(e)
        self.ep_len = np.zeros(e, dtype=np.int64)

    def start(self) -> None:
        """Reset every task with its seed: the first observations of a new run."""
        self.obs = reset_all(self.envs, self.cfg.seeds)
        self.check_finite(self.obs, np.zeros(len(self.envs)), 0, self.cfg.seeds, " at a reset")
        obs_t = torch.as_tensor(self.obs, device=self.device)
        self.replay.begin(obs_t)
        self.observe(obs_t)

    def observe(self, obs: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """Observations ``[E, obs_dim]`` just arrived (after a reset or a step; only the seeds in
        ``mask [E]`` when given) enter the statistics, unless ``norm_every`` is set: then
        :meth:`step` adds each step's pre-step observation instead, in blocks (PopSAN's)."""
        if self.norm_block is None:
            self.norm.update(obs, mask)

    def observe_pre_step(self) -> None:
        """With ``norm_every`` K: keep the observation this step acts on; every K steps merge the
        kept ones into the statistics."""
        assert self.norm_block is not None
        self.norm_block[:, self.norm_fill] = torch.as_tensor(self.obs, device=self.device)
        self.norm_fill += 1
        if self.norm_fill == self.cfg.norm_every:
            self.norm.merge(self.norm_block)
            self.norm_fill = 0

    def check_finite(self, obs: np.ndarray, rew: np.ndarray, step: int, seeds: list[int], where: str = "") -> None:
        """Raise :class:`NonFiniteError` naming the step and the first seed whose observations
        (``obs [n, ...]``) or reward (``rew [n]``) hold a NaN or an infinity; ``seeds`` names the
        n rows, ``where`` says where they come from (e.g. ``" at a reset"``)."""
        bad_obs = ~np.isfinite(obs.reshape(len(obs), -1)).all(axis=1)
        bad = bad_obs | ~np.isfinite(rew)
        if bad.any():
            k = int(np.nonzero(bad)[0][0])
            raise NonFiniteError(
                f"task {self.cfg.env} returned a NaN or infinite {'observation' if bad_obs[k] else 'reward'}"
                f"{where} at step {step} for seed {seeds[k]}; the run stopped before using it. "
                f"{self.failure_hint('fix the task')}")

    def act(self, acting: ActingStep, explore: Explore, step: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Actions in [-1, 1] ``[E, act_dim]`` for the current observations at step ``step`` (steps
        done so far), and per-seed diagnostics ``[E]``: ``obs_clipped``, the fraction of
        observation components at least 3 running standard deviations out (clipped under
        ``--obs-norm clip``); once the policy acts (``acting``, then ``explore``: the algorithm's),
        ``act_saturated``, the fraction of its action components (before exploration: TD3's action,
        SAC's mean action) with ``|a| > 0.99``, and the actor's output firing rate ``fr_output``
        (spiking actors)."""
        e, cfg = len(self.envs), self.cfg
        raw = torch.as_tensor(self.obs, dtype=torch.float32, device=self.device)
        if step < cfg.start_steps:
            diag = {"obs_clipped": self.norm.clipped_fraction(raw)}
            return torch.rand(e, self.spec.act_dim, device=self.device) * 2 - 1, diag
        a, diag, aux = acting(raw)
        return explore(a, aux), diag

    def step(self, a: torch.Tensor, step: int) -> None:
        """Step every task with actions ``a [E, act_dim]`` (environment step ``step``, 1-based),
        store the transitions, start new episodes where they ended."""
        if self.norm_block is not None:
            self.observe_pre_step()
        actions = self.spec.to_env_action(a.cpu().numpy())
        results = [env.step(actions[k]) for k, env in enumerate(self.envs)]
        next_obs = np.stack([r[0] for r in results]).astype(np.float64)
        rew = np.array([r[1] for r in results], dtype=np.float64)
        term = np.array([r[2] for r in results])
        trunc = np.array([r[3] for r in results])
        seeds = self.cfg.seeds
        self.check_finite(next_obs, rew, step, seeds)
        dev = self.device
        next_t = torch.as_tensor(next_obs, device=dev)
        self.replay.add(a, torch.as_tensor(rew, device=dev), torch.as_tensor(term, device=dev), next_t)
        self.observe(next_t)
        self.ep_return += rew
        self.ep_len += 1
        done = term | trunc
        if done.any():
            for k in np.nonzero(done)[0]:
                next_obs[k] = self.envs[k].reset()[0]
                self.check_finite(next_obs[k:k + 1], np.zeros(1), step, [seeds[k]], " at a reset")
                self.ep_return[k], self.ep_len[k] = 0.0, 0
            mask = torch.as_tensor(done, device=dev)
            reset_t = torch.as_tensor(next_obs, device=dev)
            self.replay.begin(reset_t, mask)
            self.observe(reset_t, mask)
        self.obs = next_obs

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint keeps of the tasks: their own state, the current observations, the
        episodes' partial returns and lengths, the pre-step observations not yet merged."""
        return {"env_states": [get_env_state(env) for env in self.envs], "obs": torch.from_numpy(self.obs.copy()),
                "ep_return": torch.from_numpy(self.ep_return.copy()), "ep_len": torch.from_numpy(self.ep_len.copy()),
                "norm_block": None if self.norm_block is None else self.norm_block[:, :self.norm_fill].cpu()}

    def load_state_dict(self, state: dict[str, Any], step: int, log: Callable[[str], None]) -> None:
        """Continue from :meth:`state_dict` at step ``step``. A task whose state could not be saved
        (:func:`~mdcsan.envs.get_env_state` gave ``None``) starts a new episode instead, as if the
        interrupted one had been truncated; ``log`` and stderr say so, as the resume is then not
        exact."""
        if self.norm_block is not None:
            self.norm_fill = state["norm_block"].shape[1]
            self.norm_block[:, :self.norm_fill] = state["norm_block"].to(self.device)
        self.obs = state["obs"].numpy().copy()
        self.ep_return, self.ep_len = state["ep_return"].numpy().copy(), state["ep_len"].numpy().copy()
        reset_all(self.envs, self.cfg.seeds)
        for k, (env, env_state) in enumerate(zip(self.envs, state["env_states"], strict=True)):
            if env_state is not None:
                set_env_state(env, env_state)
                continue
            seed = self.cfg.seeds[k]
            message = (f"seed {seed}: the state of task {self.cfg.env} cannot be saved, so this resume is not exact: "
                       "the interrupted episode ends here (as if truncated) and a new one starts")
            log(message)
            print(f"mdcsan train: warning: {message}", file=sys.stderr)
            # a reset seed of its own for each resume point, so no earlier episode start repeats
            self.obs[k] = env.reset(seed=int(np.random.SeedSequence([seed, step]).generate_state(1)[0]))[0]
            self.check_finite(self.obs[k:k + 1], np.zeros(1), step, [seed], " at a reset")
            self.ep_return[k], self.ep_len[k] = 0.0, 0
            obs_t = torch.as_tensor(self.obs, device=self.device)
            mask = torch.arange(len(self.envs), device=self.device) == k
            self.replay.begin(obs_t, mask)
            self.observe(obs_t, mask)

    def close(self) -> None:
        """Close every task."""
        for env in self.envs:
            env.close()
