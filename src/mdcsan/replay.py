"""Replay storage, one store per seed in tensors on the training device, and running observation
statistics.

Observations are stored once: the store is a ring of slots per seed, each holding one raw
observation and, if a transition starts there, its action, reward and termination flag. The next
observation of the transition in slot i is the observation in slot i + 1. When an episode ends,
its final observation takes a slot of its own that starts no transition, and the first observation
of the next episode takes the slot after it. So one transition costs one observation, not two.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

#: The normalisation epsilon of PopSAN (float32 machine epsilon).
NORM_EPS = float(np.finfo(np.float32).eps)


#: Observation normalisations (``--obs-norm``): ``clip``, running mean and variance clipped to
#: [-3, 3] (PopSAN's convention); ``running``, the same without the clip; ``none``, raw observations
#: (Stable-Baselines3's and CleanRL's convention). The statistics are kept in every mode.
OBS_NORMS = ("clip", "running", "none")
#: Normalised components beyond this many running standard deviations are what ``clip`` clips.
CLIP_STD = 3.0


class Batch(NamedTuple):
    """``B`` transitions per seed, what :meth:`ReplayStore.sample` returns and an algorithm's update
    (:meth:`~mdcsan.algorithms.Algorithm.update`) takes: E seeds, B transitions, raw (unnormalised)
    observations."""

    #: Observations the transitions start from, ``[E, B, obs_dim]``.
    obs: Tensor
    #: Observations they lead to, ``[E, B, obs_dim]``.
    next_obs: Tensor
    #: Actions taken, in [-1, 1], ``[E, B, act_dim]``.
    act: Tensor
    #: Rewards, ``[E, B]``.
    rew: Tensor
    #: 1 where the transition ended its episode by termination (not truncation), else 0, ``[E, B]``.
    term: Tensor


#: Running observation statistics per seed: ``count [E, 1]``, ``mean [E, obs_dim]`` and ``m2 [E, obs_dim]``
#: (the sum of squared deviations from the mean), float64.
Stats = tuple[Tensor, Tensor, Tensor]
#: What standardising reads of the statistics: ``mean`` and ``1 / sqrt(var + eps)``, ``[E, obs_dim]`` float32.
Scale = tuple[Tensor, Tensor]


def welford_var(count: Tensor, m2: Tensor) -> Tensor:
    """The population variance ``m2 / count`` ``[E, obs_dim]`` of running statistics (:data:`Stats`);
    1 for a seed with no data yet."""
    return torch.where(count > 0, m2 / count.clamp(min=1), torch.ones_like(m2))


class RunningNorm:
    """Per-seed running mean and variance of observations (parallel Welford update, float64).

    ``normalize(obs)`` for ``obs [E, ..., obs_dim]``, by ``mode`` (:data:`OBS_NORMS`):
    ``clip((obs - mean) / sqrt(var + eps), -clip, clip)`` (``clip``), the same unclipped
    (``running``), or ``obs`` itself in float32 (``none``).
    """

    def __init__(self, n_seeds: int, obs_dim: int, device: torch.device | str = "cpu", clip: float = CLIP_STD,
                 eps: float = NORM_EPS, mode: str = "clip") -> None:
        if mode not in OBS_NORMS:
            raise ValueError(f"unknown observation normalisation {mode!r}; allowed: {', '.join(OBS_NORMS)}")
        self.count = torch.zeros(n_seeds, 1, dtype=torch.float64, device=device)
        self.mean = torch.zeros(n_seeds, obs_dim, dtype=torch.float64, device=device)
        self.m2 = torch.zeros(n_seeds, obs_dim, dtype=torch.float64, device=device)
        self.clip, self.eps, self.mode = clip, eps, mode
        self._cache: tuple[Tensor, Tensor] | None = None

    @classmethod
    def with_moments(cls, mean: Tensor, var: Tensor, clip: float = CLIP_STD, eps: float = NORM_EPS,
                     mode: str = "clip") -> RunningNorm:
        """Statistics of mean ``mean`` and variance ``var`` ``[E, obs_dim]`` (float64), as a saved
        policy keeps them: :meth:`normalize` gives to the bit what the run's own statistics gave
        (held as count 1 and m2 = var, whose variance m2 / count is var exactly)."""
        norm = cls(mean.shape[0], mean.shape[1], clip=clip, eps=eps, mode=mode)
        norm.load_state_dict({"count": torch.ones(mean.shape[0], 1, dtype=torch.float64), "mean": mean, "m2": var})
        return norm

    @property
    def var(self) -> Tensor:
        """``[E, obs_dim]``; 1 before any data."""
        return welford_var(self.count, self.m2)

    def stats(self) -> Stats:
        """The statistics as they stand: ``count [E, 1]``, ``mean`` and ``m2 [E, obs_dim]``
        (float64), for :meth:`scale` in a function of tensors."""
        return self.count, self.mean, self.m2

    def update(self, obs: Tensor, mask: Tensor | None = None) -> None:
        """Add one observation per seed, ``[E, obs_dim]``; only for seeds where ``mask [E]`` is
        True when a mask is given."""
        obs = obs.to(torch.float64)
        w = torch.ones_like(self.count) if mask is None else mask.to(torch.float64).unsqueeze(1)
        self.count += w
        delta = (obs - self.mean) * w
        self.mean += delta / self.count.clamp(min=1)
        self.m2 += delta * (obs - self.mean)
        self._cache = None

    def merge(self, block: Tensor) -> None:
        """Add a block of observations per seed, ``[E, n, obs_dim]``, at once (the parallel
        merge of two sets' counts, means and squared deviations; Chan et al. 1979)."""
        block = block.to(torch.float64)
        n_b = block.shape[1]
        mean_b = block.mean(dim=1)
        m2_b = ((block - mean_b.unsqueeze(1)) ** 2).sum(dim=1)
        count = self.count + n_b
        delta = mean_b - self.mean
        self.mean += delta * (n_b / count)
        self.m2 += m2_b + delta ** 2 * (self.count * n_b / count)
        self.count = count
        self._cache = None

    def scale(self, stats: Stats | None = None) -> Scale:
        """The :data:`Scale` of ``stats`` (:meth:`stats`, given as arguments so that a compiled
        function reads them as inputs), or of the statistics held, computed once per change."""
        if stats is not None:
            count, mean, m2 = stats
            return mean.to(torch.float32), torch.rsqrt(welford_var(count, m2) + self.eps).to(torch.float32)
        if self._cache is None:
            self._cache = self.scale(self.stats())
        return self._cache

    def standardize(self, obs: Tensor, scale: Scale | None = None) -> Tensor:
        """``(obs - mean) / sqrt(var + eps)`` in float32, unclipped, whatever the mode; ``obs [E, ..., obs_dim]``.
        ``scale``: :meth:`scale` of given statistics; the held statistics' otherwise."""
        mean, inv_std = self.scale() if scale is None else scale
        shape = (mean.shape[0],) + (1,) * (obs.ndim - 2) + (mean.shape[1],)
        return (obs - mean.view(shape)) * inv_std.view(shape)

    def normalize(self, obs: Tensor, scale: Scale | None = None) -> Tensor:
        """What the networks see of ``obs [E, ..., obs_dim]``, by the mode; ``scale`` as for
        :meth:`standardize`."""
        if self.mode == "none":
            return obs.to(torch.float32)
        return self._seen(obs, self.standardize(obs, scale))

    def clipped_fraction(self, obs: Tensor) -> Tensor:
        """Per seed, the fraction of components of ``obs [E, ..., obs_dim]`` at least ``clip``
        running standard deviations from the mean (what mode ``clip`` clips), ``[E]``."""
        return self.normalize_counting_clipped(obs)[1]

    def normalize_counting_clipped(self, obs: Tensor, scale: Scale | None = None) -> tuple[Tensor, Tensor]:
        """:meth:`normalize` and :meth:`clipped_fraction` of ``obs`` at the cost of one
        standardisation (acting needs both at every step); ``scale`` as for :meth:`standardize`."""
        z = self.standardize(obs, scale)
        return self._seen(obs, z), (z.abs() >= self.clip).to(torch.float32).flatten(1).mean(dim=1)

    def _seen(self, obs: Tensor, z: Tensor) -> Tensor:
        if self.mode == "none":
            return obs.to(torch.float32)
        return z.clamp(-self.clip, self.clip) if self.mode == "clip" else z

    def state_dict(self) -> dict[str, Tensor]:
        return {"count": self.count.cpu(), "mean": self.mean.cpu(), "m2": self.m2.cpu()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        for k in ("count", "mean", "m2"):
            getattr(self, k).copy_(state[k])
        self._cache = None


class ReplayStore:
    """E independent ring stores of ``capacity`` slots each.

    Tensors: ``obs [E, C, obs_dim]`` (raw, float32), ``act [E, C, act_dim]`` (in [-1, 1]),
    ``rew [E, C]``, ``term [E, C]`` (1 where the transition ended by termination), ``starts [E, C]``
    (True where a transition starts). ``head [E]`` is the slot of each seed's current observation.
    """

    def __init__(self, n_seeds: int, obs_dim: int, act_dim: int, capacity: int,
                 device: torch.device | str = "cpu") -> None:
        if capacity < 2:
            raise ValueError(f"capacity must be at least 2 slots, got {capacity}")
        self.n_seeds, self.capacity, self.device = n_seeds, capacity, torch.device(device)
        self.obs = torch.zeros(n_seeds, capacity, obs_dim, dtype=torch.float32, device=device)
        self.act = torch.zeros(n_seeds, capacity, act_dim, dtype=torch.float32, device=device)
        self.rew = torch.zeros(n_seeds, capacity, dtype=torch.float32, device=device)
        self.term = torch.zeros(n_seeds, capacity, dtype=torch.float32, device=device)
        self.starts = torch.zeros(n_seeds, capacity, dtype=torch.bool, device=device)
        self.head = torch.zeros(n_seeds, dtype=torch.long, device=device)
        self.written = torch.zeros(n_seeds, dtype=torch.long, device=device)  # slots ever written
        self._rows = torch.arange(n_seeds, device=device)

    def begin(self, obs: Tensor, seeds_mask: Tensor | None = None) -> None:
        """Store the first observation of an episode ``[E, obs_dim]`` in the next slot of the
        seeds in ``seeds_mask`` (all seeds when None)."""
        rows = self._rows if seeds_mask is None else self._rows[seeds_mask]
        if self.written.sum() > 0:
            self.head[rows] = (self.head[rows] + 1) % self.capacity
        self._put_obs(rows, obs if seeds_mask is None else obs[seeds_mask])

    def _put_obs(self, rows: Tensor, obs: Tensor) -> None:
        h = self.head[rows]
        self.obs[rows, h] = obs.to(torch.float32)
        self.starts[rows, h] = False
        self.written[rows] += 1

    def add(self, act: Tensor, rew: Tensor, term: Tensor, next_obs: Tensor) -> None:
        """One transition per seed from the current slot: actions ``[E, act_dim]``, rewards,
        terminations ``[E]``, next observations ``[E, obs_dim]``."""
        h = self.head
        self.act[self._rows, h] = act.to(torch.float32)
        self.rew[self._rows, h] = rew.to(torch.float32)
        self.term[self._rows, h] = term.to(torch.float32)
        self.starts[self._rows, h] = True
        self.head = (h + 1) % self.capacity
        self._put_obs(self._rows, next_obs)

    def nbytes(self) -> int:
        """Bytes held by the store's tensors."""
        return sum(t.numel() * t.element_size() for t in (self.obs, self.act, self.rew, self.term, self.starts))

    def size(self) -> Tensor:
        """Transitions stored per seed, ``[E]``."""
        return self.starts.sum(dim=1)

    #: Rejection rounds after which :meth:`sample` checks that no seed's store is empty.
    EMPTY_CHECK_ROUNDS = 16

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> Batch:
        """``batch_size`` transitions per seed, uniformly over each seed's stored transitions
        (rejection sampling over slots), as a :class:`Batch` (B = ``batch_size``)."""
        filled = torch.clamp(self.written, max=self.capacity).unsqueeze(1)
        chosen = torch.empty(self.n_seeds, batch_size, dtype=torch.long, device=self.device)
        missing = torch.ones(self.n_seeds, batch_size, dtype=torch.bool, device=self.device)
        rounds = 0
        while bool(missing.any()):
            # counting the stored transitions reads the whole store (22 ms for 10 seeds x 1M slots),
            # so it is only done when draws keep missing: an empty seed would loop for ever
            rounds += 1
            if rounds == self.EMPTY_CHECK_ROUNDS and int(self.size().min()) == 0:
                raise RuntimeError("cannot sample from an empty replay store")
            cand = (torch.rand(self.n_seeds, batch_size, generator=generator, device=self.device) * filled).long()
            ok = self.starts.gather(1, cand) & missing
            chosen = torch.where(ok, cand, chosen)
            missing &= ~ok
        nxt = (chosen + 1) % self.capacity
        rows = self._rows.unsqueeze(1)
        return Batch(obs=self.obs[rows, chosen], next_obs=self.obs[rows, nxt], act=self.act[rows, chosen],
                     rew=self.rew[rows, chosen], term=self.term[rows, chosen])

    # ----- persistence -----------------------------------------------------------------------
    #: The per-slot tensors, in the order chunks store them.
    SLOT_FIELDS = ("obs", "act", "rew", "term", "starts")

    def slots_since(self, written_before: Tensor) -> dict[str, Tensor]:
        """The slots changed since the store had ``written_before [E]`` slots written, for
        incremental saving (on the CPU).

        Writes go round each ring in order, so what changed is, per seed, the run of slots from the
        head at that time (whose action, reward and termination ``add`` has since filled) to the
        current head, at most the whole ring. Returns ``start`` and ``count`` ``[E]`` (the run of
        seed k is slots ``start[k], start[k] + 1, ...`` modulo the capacity), ``written`` ``[E]``
        (the counts now) and each of :attr:`SLOT_FIELDS` with the runs of all seeds concatenated
        (seed 0's first), e.g. ``obs [sum(count), obs_dim]``. Apply it with :meth:`put_slots`.
        """
        before = written_before.to(self.device)
        new = self.written - before
        count = torch.where(new > 0, torch.clamp(new + (before > 0).long(), max=self.capacity), 0)
        start = (self.head - count + 1) % self.capacity
        rows, cols = self._runs(start, count)
        chunk = {name: getattr(self, name)[rows, cols].cpu() for name in self.SLOT_FIELDS}
        return {"start": start.cpu(), "count": count.cpu(), "written": self.written.cpu(), **chunk}

    def put_slots(self, chunk: dict[str, Tensor]) -> None:
        """Write back the slots of a :meth:`slots_since` result (head and counters untouched:
        restore them with :meth:`load_cursor` after the last chunk)."""
        count = chunk["count"].to(self.device)
        start = chunk["start"].to(self.device)
        rows, cols = self._runs(start, count)
        for name in self.SLOT_FIELDS:
            getattr(self, name)[rows, cols] = chunk[name].to(self.device)

    def _runs(self, start: Tensor, count: Tensor) -> tuple[Tensor, Tensor]:
        """Seed and slot indices of the runs ``start[k], ..., start[k] + count[k] - 1`` (modulo
        the capacity), seed 0's first."""
        rows = torch.repeat_interleave(self._rows, count)
        first = torch.cumsum(count, 0) - count
        offset = torch.arange(int(count.sum()), device=self.device) - torch.repeat_interleave(first, count)
        return rows, (start[rows] + offset) % self.capacity

    def cursor(self) -> dict[str, Tensor]:
        """``head`` and ``written`` ``[E]`` (on the CPU): with the slots, the whole store."""
        return {"head": self.head.cpu(), "written": self.written.cpu()}

    def load_cursor(self, cursor: dict[str, Tensor]) -> None:
        self.head.copy_(cursor["head"])
        self.written.copy_(cursor["written"])

    def state_dict(self) -> dict[str, Tensor]:
        """Every tensor of the store, in full (see :meth:`slots_since` for incremental saving)."""
        return {k: getattr(self, k).cpu() for k in ("obs", "act", "rew", "term", "starts", "head", "written")}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        for k, v in state.items():
            getattr(self, k).copy_(v)
