"""Run folders: config, metrics, checkpoints and per-seed policy files, and ``load_policy``.

Layout of a run folder::

    config.json          every setting, the task's sizes, package versions
    evaluations.csv      seed,step,return_mean,return_std,length_mean,wall_s
    firing_rates.csv     seed,step,layer,rate   (spiking actors, measured on evaluation episodes)
    progress.csv         training losses, mean Q, steps per second, output firing rate
    checkpoint.pt        everything needed to resume exactly
    policies/seed_K.pt   one deployable policy per seed (actor, normalisation, action bounds)
    log.txt              what happened, in words
"""

from __future__ import annotations

import csv
import json
import os
import platform
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .actors import Actor, make_actor
from .errors import UserError

EVAL_FIELDS = ("seed", "step", "return_mean", "return_std", "length_mean", "wall_s")
RATE_FIELDS = ("seed", "step", "layer", "rate")
PROGRESS_FIELDS = ("seed", "step", "critic_loss", "actor_loss", "q_mean", "steps_per_s", "fr_output")
POLICY_FORMAT = "mdcsan-policy-1"


def versions() -> dict[str, str]:
    """Versions of Python and of the packages a result depends on."""
    import gymnasium
    import mujoco

    from . import __version__

    return {"python": platform.python_version(), "mdcsan": __version__, "torch": torch.__version__,
            "numpy": np.__version__, "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__}


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, write) -> None:
    """Write a file so that a crash leaves either the old or the new complete file: ``write(f)``
    into a temporary file beside it, flush, fsync, rename over the target, fsync the folder."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    fsync_dir(path.parent)


def atomic_torch_save(obj: Any, path: Path) -> None:
    atomic_write(path, lambda f: torch.save(obj, f))


def write_json(path: Path, data: dict) -> None:
    atomic_write(path, lambda f: f.write(json.dumps(data, indent=2, sort_keys=True).encode()))


class CsvLog:
    """An append-only CSV file with a fixed header; every write is flushed."""

    def __init__(self, path: Path, fields: Sequence[str]) -> None:
        self.path, self.fields = Path(path), tuple(fields)
        if not self.path.exists() or self.path.stat().st_size == 0:
            with open(self.path, "w", newline="") as f:
                csv.writer(f).writerow(self.fields)

    def write(self, rows: Iterable[dict[str, Any]]) -> None:
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, self.fields)
            for row in rows:
                w.writerow(row)
            f.flush()

    def truncate_after(self, step: int) -> None:
        """Drop rows written after ``step`` (work a crash lost; it is redone on resume)."""
        if not self.path.exists():
            return
        with open(self.path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
        atomic_write(self.path, lambda f: f.write(_csv_text(self.fields, rows).encode()))


def _csv_text(fields: Sequence[str], rows: list[dict]) -> str:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fields, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def policy_path(run_dir: Path, seed: int) -> Path:
    return Path(run_dir) / "policies" / f"seed_{seed}.pt"


def save_policy(path: Path, actor: Actor, obs_mean: np.ndarray, obs_var: np.ndarray, act_low: np.ndarray,
                act_high: np.ndarray, env_id: str, clip: float, eps: float) -> None:
    """Write one seed's deployable policy (``actor`` must have one member)."""
    if actor.n_seeds != 1:
        raise ValueError("save_policy needs a one-seed actor; use actors.select_member first")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_torch_save({
        "format": POLICY_FORMAT, "env": env_id, "seed": actor.seeds[0], "actor_config": actor.config,
        "state_dict": {k: v.detach().cpu() for k, v in actor.state_dict().items()},
        "obs_mean": torch.as_tensor(obs_mean, dtype=torch.float64),
        "obs_var": torch.as_tensor(obs_var, dtype=torch.float64),
        "act_low": torch.as_tensor(act_low, dtype=torch.float64),
        "act_high": torch.as_tensor(act_high, dtype=torch.float64),
        "clip": float(clip), "eps": float(eps)}, path)


class Policy:
    """A trained actor ready to act on raw observations.

    ``act(obs)``: ``obs`` ``[obs_dim]`` or ``[B, obs_dim]`` -> actions ``[act_dim]`` or
    ``[B, act_dim]`` within the task's bounds. Observation normalisation is applied inside.
    """

    def __init__(self, actor: Actor, obs_mean: np.ndarray, obs_var: np.ndarray, act_low: np.ndarray,
                 act_high: np.ndarray, env_id: str, seed: int, clip: float, eps: float) -> None:
        self.actor = actor.eval()
        self.env_id, self.seed = env_id, seed
        self.obs_dim, self.act_dim = actor.obs_dim, actor.act_dim
        self.mean = np.asarray(obs_mean, dtype=np.float32)
        self.inv_std = (1.0 / np.sqrt(np.asarray(obs_var, dtype=np.float64) + eps)).astype(np.float32)
        self.act_low, self.act_high = np.asarray(act_low), np.asarray(act_high)
        self.clip = clip

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs.astype(np.float32) - self.mean) * self.inv_std, -self.clip, self.clip)

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != self.obs_dim:
            raise ValueError(f"expected an observation of shape [{self.obs_dim}] or [B, {self.obs_dim}], "
                             f"got {list(obs.shape)}")
        with torch.no_grad():
            a = self.actor(torch.from_numpy(self.normalize(batch)).unsqueeze(0))[0].numpy()
        a = self.act_low + (np.clip(a / self.actor.act_limit, -1, 1) + 1.0) * 0.5 * (self.act_high - self.act_low)
        a = a.astype(np.float32)
        return a[0] if single else a


def _load_policy_file(path: Path) -> Policy:
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise UserError(f"{path} is not a readable mdcsan policy file ({err.__class__.__name__}: {err})") from None
    if not isinstance(data, dict) or data.get("format") != POLICY_FORMAT:
        raise UserError(f"{path} is not an mdcsan policy file (format {POLICY_FORMAT} expected)")
    cfg = data["actor_config"]
    actor = make_actor(cfg["name"], cfg["obs_dim"], cfg["act_dim"], cfg["act_limit"], (data["seed"],),
                       **cfg["options"])
    actor.load_state_dict(data["state_dict"])
    return Policy(actor, data["obs_mean"].numpy(), data["obs_var"].numpy(), data["act_low"].numpy(),
                  data["act_high"].numpy(), data["env"], int(data["seed"]), data["clip"], data["eps"])


def policy_seeds(run_dir: Path) -> list[int]:
    folder = Path(run_dir) / "policies"
    return sorted(int(p.stem.split("_", 1)[1]) for p in folder.glob("seed_*.pt")) if folder.is_dir() else []


def load_policy(path: str | os.PathLike, seed: int | None = None) -> Policy:
    """Load a policy from a run folder (``seed``: which seed's policy; default the lowest) or from a
    policy file. Raises :class:`~mdcsan.errors.UserError` when there is none."""
    path = Path(path)
    if path.is_file():
        return _load_policy_file(path)
    if not path.is_dir():
        raise UserError(f"{path} does not exist: give a run folder or a policy file")
    seeds = policy_seeds(path)
    if not seeds:
        raise UserError(f"{path} holds no policies (policies/seed_K.pt); has the run reached its first evaluation?")
    if seed is None:
        seed = seeds[0]
    if seed not in seeds:
        raise UserError(f"{path} has no policy for seed {seed}; seeds with policies: {seeds}")
    return _load_policy_file(policy_path(path, seed))
