"""Checkpoints: everything a stopped run needs to continue exactly as if it had not stopped.

A checkpoint (``checkpoint.pt``, written atomically: the previous one stays valid until the new one
is complete) holds parameters, targets, optimiser states (the algorithm's state, under its name:
``"td3"``, ``"ddpg"``, ``"sac"``), observation statistics, every random generator, the counters,
the tasks' own state and the partial sums of the progress log. The replay contents are saved
incrementally beside it (``replay/``, :class:`~mdcsan.runs.ReplayChunks`), so a checkpoint costs
what is new since the last one, not the whole buffer.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .config import TrainConfig, changed_settings, continue_command, from_record, spell
from .errors import UserError
from .replay import ReplayStore
from .runs import ReplayChunks, atomic_torch_save

CHECKPOINT_FORMAT = "mdcsan-checkpoint-2"


def rng_state(device: torch.device) -> dict[str, Any]:
    """Every global random generator: torch's (CPU, and CUDA when training on ``device`` cuda),
    numpy's and Python's. The tasks' own generators are part of their state."""
    np_state = np.random.get_state(legacy=False)
    return {"torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if device.type == "cuda" else None,
            "numpy": {**np_state, "state": {"key": np_state["state"]["key"].tolist(),
                                            "pos": int(np_state["state"]["pos"])}},
            "python": random.getstate()}


def set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    """Restore what :func:`rng_state` returned. A CUDA run resumed on the CPU leaves its CUDA
    generators unused; a run written where more GPUs were visible (resumed under
    ``CUDA_VISIBLE_DEVICES`` or by Ray, which shows a task one GPU) restores the generators of the
    devices this process sees, by index (setting one it does not see raises). A CPU run resumed on
    a GPU seeds the GPU's generators from its CPU generator's state: left at their fixed default,
    every run so resumed would draw the same noise there."""
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and state["cuda"] is not None:
        torch.cuda.set_rng_state_all(state["cuda"][:torch.cuda.device_count()])
    elif device.type == "cuda":
        g = torch.Generator()
        g.set_state(state["torch"])  # a copy: the CPU's own stream goes on where it stopped
        torch.cuda.manual_seed_all(int(torch.randint(2 ** 62, (), generator=g)))
    np_state = state["numpy"]
    np.random.set_state({**np_state, "state": {"key": np.array(np_state["state"]["key"], dtype=np.uint32),
                                               "pos": np_state["state"]["pos"]}})
    random.setstate(state["python"])


class Checkpointer:
    """The checkpoints of the run in ``run_dir`` with E seeds: writes them, restores the replay
    store from one, and says what survives a failure (``step``: that of the last complete
    checkpoint, None before the first)."""

    def __init__(self, run_dir: Path, seeds: int) -> None:
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / "checkpoint.pt"
        self.chunks = ReplayChunks(self.run_dir / "replay", seeds)
        self.step: int | None = None

    def save(self, replay: ReplayStore, state: dict[str, Any]) -> None:
        """Write the replay slots new since the last checkpoint, then ``checkpoint.pt`` holding
        ``state`` (which must hold ``step``), each atomically; only then forget the replay chunks
        the new checkpoint no longer needs."""
        saved = self.chunks.write(replay)
        atomic_torch_save({"format": CHECKPOINT_FORMAT, **state, "replay": saved}, self.path)
        self.chunks.commit(saved)
        self.step = int(state["step"])

    def restore_replay(self, state: dict[str, Any], replay: ReplayStore) -> None:
        """Rebuild ``replay`` from the chunks checkpoint ``state`` records; the checkpoint's step
        becomes the last complete one."""
        self.chunks.restore(state["replay"], replay)
        self.step = int(state["step"])

    def remove_strays(self) -> None:
        """Delete replay chunks no checkpoint records (a crash between a chunk and its checkpoint)."""
        self.chunks.remove_strays()

    def after_failure(self, fix: str) -> str:
        """What survives a failure and what to do: ``fix`` (e.g. ``"fix the task"``), then resume
        from the last complete checkpoint, or start again when there is none."""
        if self.step is None:
            return f"No checkpoint had been written yet: {fix}, then start the run again with {spell('force', True)}"
        return (f"The last complete checkpoint (step {self.step}) is kept: {fix}, then continue with "
                f"`{continue_command(self.run_dir)}`")


def checkpoint_step(run_dir: Path) -> int | None:
    """The step of ``run_dir``'s checkpoint, where a resume starts, read memory-mapped (its tensors
    are not read); None where it has none. An unreadable file raises what ``torch.load`` raises
    (:func:`read_checkpoint` says what to do)."""
    path = Path(run_dir) / "checkpoint.pt"
    if not path.is_file():
        return None
    return int(torch.load(path, map_location="cpu", weights_only=True, mmap=True)["step"])


def read_checkpoint(run_dir: Path, cfg: TrainConfig) -> dict[str, Any]:
    """The checkpoint of ``run_dir``, checked to be a complete mdcsan checkpoint of the run ``cfg``
    describes (settings other than :data:`~mdcsan.config.RESUMABLE_CHANGES` equal). Raises
    :class:`UserError` saying what to do when it is missing, cut short, foreign or of another run."""
    path = Path(run_dir) / "checkpoint.pt"
    again = f"start the run again in {run_dir} with {spell('force', True)}"
    if not path.is_file():
        raise UserError(f"{path} is missing: the run has no checkpoint to resume from; {again}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds for a damaged file
        raise UserError(f"{path} cannot be read ({err.__class__.__name__}): it is truncated or not an mdcsan "
                        f"checkpoint; {again}") from None
    if not isinstance(state, dict) or not str(state.get("format", "")).startswith("mdcsan-checkpoint-"):
        raise UserError(f"{path} is not an mdcsan checkpoint; {again}")
    if state["format"] != CHECKPOINT_FORMAT:
        raise UserError(f"{path} was written by another version of mdcsan ({state['format']}; this one reads "
                        f"{CHECKPOINT_FORMAT}); resume it with that version, or {again}")
    differ = changed_settings(from_record(state.get("config", {})), cfg)
    if differ:
        raise UserError(f"{path} belongs to a run with other settings than {Path(run_dir) / 'config.json'} "
                        f"({', '.join(differ)}): it was copied from another run; put back this run's checkpoint, or "
                        f"{again}")
    if state["step"] > cfg.total_steps:
        raise UserError(f"the run in {run_dir} has already reached step {state['step']}, beyond "
                        f"{spell('total_steps', cfg.total_steps)}; give a larger {spell('total_steps')}")
    return state
