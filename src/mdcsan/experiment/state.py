"""Run states: what a run folder needs for a training run, read from the folder as it is (its
``config.json`` and the step of its ``checkpoint.pt``): start, restart, resume, skip, or nothing
because of a conflict."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from ..checkpoint import checkpoint_step
from ..config import TrainConfig, changed_settings, read_config
from ..errors import UserError
from ..runs import worker_dirs

#: What a run folder needs: ``start`` a new run, ``restart`` one that never reached its first
#: checkpoint, ``resume`` from the checkpoint, ``skip`` a finished run, or nothing because of a
#: ``conflict`` (the folder holds something else).
Action = Literal["start", "restart", "resume", "skip", "conflict"]
#: The actions that train.
RUNNABLE: tuple[Action, ...] = ("start", "restart", "resume")


@dataclass(frozen=True)
class RunState:
    """What a run folder needs (``action``), in words (``detail``), and its checkpoint's step when
    it has one."""

    action: Action
    detail: str
    step: int | None = None


def run_state(run_dir: Path, cfg: TrainConfig) -> RunState:
    """What ``run_dir`` needs for the run ``cfg``: read from its ``config.json`` and the step of its
    ``checkpoint.pt`` (memory-mapped, so its replay data is not read). A run is finished when its
    checkpoint has reached ``cfg.total_steps``; settings other than
    :data:`~mdcsan.config.RESUMABLE_CHANGES` must match the stored run."""
    run_dir = Path(run_dir)
    if not run_dir.exists() or (run_dir.is_dir() and not any(run_dir.iterdir())):
        return RunState("start", "start a new run")
    if not (run_dir / "config.json").is_file():
        return RunState("conflict", f"{run_dir} exists but is not a run folder (no config.json); move it away "
                        "or use another --runs-dir")
    try:
        stored = read_config(run_dir)
    except UserError as err:
        return RunState("conflict", str(err))
    changed = changed_settings(stored, cfg)
    if changed:
        diffs = ", ".join(f"{k} (run: {getattr(stored, k)!r}, wanted: {getattr(cfg, k)!r})" for k in changed)
        return RunState("conflict", f"{run_dir} holds a run with other settings: {diffs}; use another --runs-dir, "
                        "or move the folder away")
    # a run of several workers has a checkpoint per block; it stands where its slowest block does
    paths = [d / "checkpoint.pt" for d in worker_dirs(run_dir, stored.workers or 1)] or [run_dir / "checkpoint.pt"]
    if not any(p.is_file() for p in paths):
        return RunState("restart", "start again: the run never reached its first checkpoint")
    steps = []
    for path in paths:
        try:
            steps.append(checkpoint_step(path.parent) or 0)
        except Exception as err:  # any unreadable file: torch raises many kinds
            return RunState("conflict", f"{path} cannot be read ({err.__class__.__name__}); delete {run_dir} to "
                            "start the run again")
    step = min(steps)
    if step >= cfg.total_steps:
        return RunState("skip", f"finished at step {step}", step)
    return RunState("resume", f"resume from step {step} of {cfg.total_steps}", step)
