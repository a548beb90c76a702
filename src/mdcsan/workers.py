"""One run folder trained by several processes: the seeds as ``--workers`` blocks side by side.

On a CPU, seeds stacked in one process scale badly (ten seeds gave 1.2-1.6x one seed's throughput
on 2 cores) while blocks in separate processes scale with the cores. :func:`run_workers` starts
one ``mdcsan train`` per block of seeds (:func:`~mdcsan.config.seed_blocks`) in the block folders
``RUN/workers/K`` (:func:`~mdcsan.runs.worker_dirs`), each with the cores divided among them as its
threads, shows one progress bar, and merges the blocks' CSVs and policies into ``RUN`` as they
come (:func:`~mdcsan.runs.merge_worker_folders`). ``--resume RUN`` resumes every block from its own
checkpoint (a block that never reached one starts again), so exact resume holds per block.

SIGINT or SIGTERM stop every block at its next step with a checkpoint. A block that fails stops
the others the same way, and the error names it and its log.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

from tqdm import tqdm

from .checkpoint import checkpoint_step
from .config import (
    RESUMABLE_CHANGES,
    TrainConfig,
    continue_command,
    read_record,
    seed_blocks,
    train_flags,
)
from .errors import UserError
from .experiment import exit_reason
from .machine import cpu_cores
from .runlog import RunLogs
from .runs import command_record, merge_worker_folders, read_csv, versions, worker_dirs, write_json

#: Seconds between two merges of the blocks' logs into the run folder (and progress bar updates).
MERGE_EVERY_S = 10.0


#: The signals that stop a run at a checkpoint.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def output_path(block_dir: Path) -> Path:
    """Where a block's process writes its stdout and stderr: beside its folder (``workers/K.out``),
    which a new block's ``--force`` clears."""
    return block_dir.with_name(block_dir.name + ".out")


def tail(path: Path, chars: int = 4000) -> str:
    """The last ``chars`` characters of a text file ("" when it is missing)."""
    return path.read_text(errors="replace")[-chars:] if path.is_file() else ""


def worker_commands(cfg: TrainConfig, run_dir: Path) -> list[list[str]]:
    """The ``mdcsan train`` command of each block of ``cfg``'s run in ``run_dir``: ``--resume``
    for a block folder that holds a checkpoint (with the settings a resume may change), a new
    run otherwise."""
    blocks = seed_blocks(cfg.seeds, cfg.workers or 1)
    base = [sys.executable, "-m", "mdcsan.cli", "train"]
    commands = []
    for seeds, block_dir in zip(blocks, worker_dirs(run_dir, len(blocks)), strict=True):
        block = dataclasses.replace(cfg, seeds=seeds, workers=1, progress=False)
        if (block_dir / "checkpoint.pt").is_file():
            commands.append([*base, "--resume", str(block_dir), *train_flags(block, RESUMABLE_CHANGES)])
        else:
            commands.append([*base, *train_flags(block), "--run-dir", str(block_dir), "--force"])
    return commands


def run_record(cfg: TrainConfig, run_dir: Path, commands: dict[str, list[Any]]) -> dict[str, Any]:
    """The run's ``config.json``: the first block's record (the task's sizes, the actor's options)
    with the whole run's settings, seed blocks and ``commands`` (:func:`~mdcsan.runs.command_record`
    of the run folder); the settings alone until that block wrote one."""
    blocks = worker_dirs(run_dir, cfg.workers or 1)
    first = read_record(blocks[0]) if (blocks[0] / "config.json").is_file() else {}
    return {**first, **dataclasses.asdict(cfg), "worker_seeds": seed_blocks(cfg.seeds, len(blocks)),
            "versions": versions(), **commands}


def slowest_step(blocks: list[Path]) -> int:
    """The step of the block furthest behind, from the last row of its progress log."""
    steps = []
    for b in blocks:
        rows = read_csv(b / "progress.csv") if (b / "progress.csv").is_file() else []
        steps.append(int(rows[-1]["step"]) if rows else 0)
    return min(steps)


def drop_rows_past_checkpoints(blocks: list[Path], seeds: list[list[int]]) -> None:
    """Drop the CSV rows each block wrote after its checkpoint (a kill leaves them), as its resume
    would: the run's progress bar and merged logs then never show work that is to be redone. A
    block with an unreadable checkpoint is left as it is; its worker fails and says why."""
    for block_dir, block_seeds in zip(blocks, seeds, strict=True):
        try:
            step = checkpoint_step(block_dir)
        except Exception:  # torch raises many kinds for a damaged file
            continue
        if step is not None:
            RunLogs(block_dir, block_seeds, tensorboard=False).truncate_after(step)


def log_line(run_dir: Path, message: str) -> None:
    """Append a timestamped line to the run folder's ``log.txt``."""
    with open(Path(run_dir) / "log.txt", "a") as f:
        f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {message}\n")


def run_workers(cfg: TrainConfig, run_dir: Path, notes: Sequence[str] = ()) -> int:
    """Train ``cfg``'s seeds as ``cfg.workers`` blocks in as many processes, into ``run_dir``
    (created, or resumed where it holds blocks); ``notes`` go to log.txt. Returns 0, or 128 + the
    signal that stopped it.

    Raises:
        UserError: a block failed (the others stopped at a checkpoint); it names the block and
            where its log is.
    """
    run_dir = Path(run_dir)
    blocks = worker_dirs(run_dir, cfg.workers or 1)
    threads = max(1, cpu_cores() // len(blocks))
    run_dir.mkdir(parents=True, exist_ok=True)
    commands = worker_commands(cfg, run_dir)
    drop_rows_past_checkpoints(blocks, seed_blocks(cfg.seeds, len(blocks)))
    resumed = sum("--resume" in c for c in commands)
    record = command_record(run_dir, resumed=resumed > 0)
    write_json(run_dir / "config.json", run_record(cfg, run_dir, record))
    for note in notes:
        log_line(run_dir, note)
    log_line(run_dir, f"{'resumed' if resumed else 'started'}: {cfg.env}, {cfg.actor}, seeds {cfg.seeds} as "
             f"{len(blocks)} workers of {threads} thread(s) each: {seed_blocks(cfg.seeds, len(blocks))}")
    env = {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    outputs: list[IO[str]] = []
    procs: list[subprocess.Popen] = []
    stop: list[int] = []

    def stop_all() -> None:  # every block still running checkpoints and exits
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)

    def on_signal(signum: int, frame: Any) -> None:
        stop.append(signum)
        stop_all()

    old = {s: signal.signal(s, on_signal) for s in STOP_SIGNALS}
    failed: tuple[int, str] | None = None
    try:
        for block_dir, command in zip(blocks, commands, strict=True):
            block_dir.parent.mkdir(parents=True, exist_ok=True)
            out = open(output_path(block_dir), "a")
            outputs.append(out)
            procs.append(subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT,
                                          env={**os.environ, **env}))
        with tqdm(total=cfg.total_steps, initial=slowest_step(blocks), unit="step", disable=not cfg.progress,
                  dynamic_ncols=True, file=sys.stderr) as bar:
            last_merge = time.monotonic()
            while any(p.poll() is None for p in procs):
                time.sleep(0.5)
                for k, p in enumerate(procs):
                    code = p.poll()
                    if code in (None, 0) or failed is not None or stop:
                        continue
                    if code - 128 in STOP_SIGNALS:  # stopped at a checkpoint (a signal sent to it alone)
                        on_signal(code - 128, None)
                    else:
                        failed = (k, exit_reason(code, tail(output_path(blocks[k]))))
                        stop_all()
                if time.monotonic() - last_merge >= MERGE_EVERY_S:
                    merge_worker_folders(run_dir, blocks)
                    bar.update(slowest_step(blocks) - bar.n)
                    last_merge = time.monotonic()
            merge_worker_folders(run_dir, blocks)
            bar.update(slowest_step(blocks) - bar.n)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for f in outputs:
            f.close()
    write_json(run_dir / "config.json", run_record(cfg, run_dir, record))
    codes = [p.returncode for p in procs]
    if failed is None and not stop:
        failed = next(((k, exit_reason(c, tail(output_path(blocks[k])))) for k, c in enumerate(codes) if c != 0),
                      None)
    if failed is not None:
        k, reason = failed
        message = (f"worker {k} (seeds {seed_blocks(cfg.seeds, len(blocks))[k]}) failed: {reason}; the other "
                   f"workers stopped at a checkpoint. Its log: {blocks[k] / 'log.txt'}, its output: "
                   f"{output_path(blocks[k])}. Once fixed, continue with: {continue_command(run_dir)}")
        log_line(run_dir, message)
        raise UserError(message)
    if stop:
        name = signal.Signals(stop[0]).name
        log_line(run_dir, f"stopped by {name}; every worker wrote a checkpoint")
        print(f"mdcsan train: stopped by {name}; every worker wrote a checkpoint. Resume with:\n"
              f"  mdcsan train --resume {run_dir}", file=sys.stderr)
        return 128 + stop[0]
    log_line(run_dir, f"finished: {cfg.total_steps} steps per seed")
    return 0
