"""Training: the loop of a multi-seed run, composed of its parts, and ``mdcsan train``.

One off-policy loop for every algorithm (:mod:`mdcsan.algorithms`: TD3, DDPG, SAC). Per environment
step: act (uniform random for the first ``start_steps``, then the algorithm's exploration), step
every seed's task, store the transitions, update the observation statistics (:mod:`mdcsan.collect`);
the algorithm's gradient updates the schedule gives (:meth:`~mdcsan.config.TrainConfig.updates_at`:
one per step by default); every ``log_every`` steps a
progress row, every ``eval_every`` steps an evaluation without noise and the policies written
(:mod:`mdcsan.runlog`); every ``checkpoint_every`` steps (default: at each evaluation) a
checkpoint (:mod:`mdcsan.checkpoint`), from which ``--resume`` continues exactly.
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import os
import random
import shutil
import signal
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from .actors import make_actor, select_member
from .algorithms import ALGORITHMS
from .checkpoint import Checkpointer, read_checkpoint, rng_state, set_rng_state
from .collect import ActingStep, Collector, NonFiniteError
from .config import (
    RESUMABLE_CHANGES,
    SETTINGS,
    TrainConfig,
    add_flags,
    flag_name,
    given_settings,
    keyword_spelling,
    machine_settings,
    resolve_config,
    spell,
)
from .envs import check_task
from .errors import UserError
from .evaluate import Evaluator, actor_act, evaluate_with_rates
from .runlog import RunLogs
from .runs import command_record, policy_path, save_policy, versions, write_json
from .torch_ops import compile_static
from .workers import run_workers

__all__ = ["DiskFullError", "NonFiniteError", "TrainingStopped", "Trainer", "prepare_run", "read_checkpoint",
           "train_folder", "train_run"]


class DiskFullError(UserError):
    """The disk holding the run folder is full; the last complete checkpoint is kept."""


class TrainingStopped(Exception):
    """SIGINT or SIGTERM stopped a run at a checkpoint; ``train_run(resume=run_dir)`` continues it."""

    def __init__(self, run_dir: Path, status: int) -> None:
        super().__init__(f"{signal.Signals(status - 128).name} stopped the run in {run_dir} at a checkpoint; "
                         f"mdcsan.train_run(resume={str(run_dir)!r}) continues it")
        self.run_dir, self.status = run_dir, status


def is_disk_full(err: OSError) -> bool:
    """Whether ``err`` is a full disk or an exhausted quota."""
    return err.errno in (errno.ENOSPC, errno.EDQUOT)


class Trainer:
    """One multi-seed training run bound to its run folder; a context manager whose exit closes
    the tasks and restores what the run changed in the process (the CPU's subnormal flush)."""

    def __init__(self, cfg: TrainConfig, run_dir: Path) -> None:
        cfg.validate()
        if cfg.workers not in (None, 1):
            raise UserError(f"a Trainer trains its seeds in one process, not {spell('workers', cfg.workers)}: "
                            "mdcsan.workers.run_workers splits them among processes")
        # the machine's choices (precision; one worker) are made once and recorded with the run
        cfg, self.choices = machine_settings(dataclasses.replace(cfg, workers=1))
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.device = torch.device(cfg.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise UserError(f"{spell('device', 'cuda')} was asked for but PyTorch sees no CUDA device; use "
                            f"{spell('device', 'cpu')}")
        # CPU arithmetic flushes subnormal floats to zero: Adam's moments of parameters whose
        # gradient is zero (dead ReLUs) decay through the subnormal range, where each operation costs
        # tens of times more; unflushed, a dan update grew 40% slower within 2k steps (measured).
        # PyTorch cannot report the flag, so close() sets it back to its default, off.
        torch.set_flush_denormal(True)
        e = len(cfg.seeds)
        self.checkpoints = Checkpointer(self.run_dir, e)
        self.logs = RunLogs(self.run_dir, cfg.seeds, cfg.tensorboard, ALGORITHMS[cfg.algo].metrics)
        self.collect = Collector(cfg, self.device, self.checkpoints.after_failure)
        self.norm, self.replay, spec = self.collect.norm, self.collect.replay, self.collect.spec
        self.evaluator = Evaluator(cfg.env, e, cfg.eval_episodes, cfg.eval_seed, env_kwargs=cfg.env_kwargs)
        try:
            self.actor = make_actor(cfg.actor, spec.obs_dim, spec.act_dim, 1.0, cfg.seeds,
                                    **cfg.actor_options()).to(self.device)
        except ValueError as err:
            self.close()
            raise UserError(str(err)) from None
        self.actor_lr = cfg.actor_lr or self.actor.default_lr
        self.algorithm = ALGORITHMS[cfg.algo].from_config(cfg, self.actor, self.norm, self.actor_lr)
        # evaluation calls the actor's whole forward pass (its deterministic action, whatever the
        # algorithm) and acting the algorithm's ActingStep, both compiled like the update
        self.policy = self.actor.forward_with_stats
        if cfg.use_fused():
            self.algorithm.compile()
            self.policy = compile_static(self.actor.forward_with_stats, self.device.type)
        self.acting = ActingStep(self.algorithm.behaviour, self.norm, cfg.use_fused(), self.device.type)
        self.step = 0
        self.elapsed = 0.0
        self.last_eval: float | None = None
        self.stop_signal: int | None = None

    def __enter__(self) -> Trainer:
        return self

    def __exit__(self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def log(self, message: str) -> None:
        """Append a line to the run's ``log.txt``."""
        self.logs.line(self.step, message)

    def config_record(self, resumed: bool) -> dict[str, Any]:
        """What ``config.json`` holds: the settings, the task's sizes, the software versions and the
        commands that made the run (:func:`~mdcsan.runs.command_record`, as typed in the runs
        folder; read it before the folder's config.json is
        written again)."""
        spec = self.collect.spec
        return {**dataclasses.asdict(self.cfg), "actor_options": self.actor.options,
                "actor_lr_used": self.actor_lr, "obs_dim": spec.obs_dim, "act_dim": spec.act_dim,
                "act_low": spec.act_low.tolist(), "act_high": spec.act_high.tolist(),
                "max_episode_steps": spec.max_episode_steps, "versions": versions(),
                **command_record(self.run_dir, resumed)}

    def start(self) -> None:
        """Seed the run and reset every task: the state of step 0 of a new run. Numpy's and
        Python's global generators are seeded too, for tasks that draw from them."""
        torch_seed, numpy_seed, python_seed = np.random.SeedSequence(self.cfg.seeds).generate_state(3)
        torch.manual_seed(int(torch_seed))
        np.random.seed(int(numpy_seed))
        random.seed(int(python_seed))
        self.collect.start()

    def save_checkpoint(self) -> None:
        """Write a checkpoint of the run as it stands (:class:`~mdcsan.checkpoint.Checkpointer`)."""
        self.checkpoints.save(self.replay, {
            "config": dataclasses.asdict(self.cfg), "step": self.step, "elapsed": self.elapsed,
            "last_eval": self.last_eval, self.algorithm.name: self.algorithm.state_dict(),
            "norm": self.norm.state_dict(), "rng": rng_state(self.device), **self.collect.state_dict(),
            **self.logs.state_dict()})

    def resume(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint read by :func:`~mdcsan.checkpoint.read_checkpoint`: rebuild
        the replay store, restore everything else, drop the log rows written after it."""
        self.checkpoints.restore_replay(state, self.replay)
        self.algorithm.load_state_dict(state[self.algorithm.name])
        self.norm.load_state_dict(state["norm"])
        set_rng_state(state["rng"], self.device)
        self.step, self.elapsed, self.last_eval = int(state["step"]), float(state["elapsed"]), state["last_eval"]
        self.logs.load_state_dict(state, self.device)
        self.collect.load_state_dict(state, self.step, self.log)
        self.logs.truncate_after(self.step)
        self.checkpoints.remove_strays()

    def evaluate(self) -> dict[str, Any]:
        """Evaluate every seed without noise: per-seed ``return_mean``, ``return_std``,
        ``length_mean`` ``[E]`` and per-layer firing rates ``rates {layer: [E]}``."""
        check, seeds, where = self.collect.check_finite, self.cfg.seeds, " in an evaluation episode"
        spec = self.collect.spec
        policy_act = actor_act(self.policy, self.norm.normalize, spec.act_low, spec.act_high, self.device)

        def act(obs: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
            check(np.where(active[..., None], obs, 0.0), np.zeros(len(obs)), self.step, seeds, where)
            return policy_act(obs, active)

        self.actor.eval()
        result = evaluate_with_rates(self.evaluator, act)
        self.actor.train()
        check(np.zeros((len(seeds), 1)), result["return_mean"], self.step, seeds, where)
        return result

    def record_evaluation(self, result: dict[str, Any]) -> None:
        """Log an evaluation (and the learnable dynamic-neuron parameters' distribution, which
        it only reads) and write every seed's policy file."""
        self.logs.write_evaluation(self.step, self.elapsed, result)
        thetas = self.actor.learnable_thetas()
        if thetas:
            self.logs.write_thetas(self.step, thetas)
        self.last_eval = float(np.mean(result["return_mean"]))
        mean, var, spec = self.norm.mean.cpu().numpy(), self.norm.var.cpu().numpy(), self.collect.spec
        for k, s in enumerate(self.cfg.seeds):
            save_policy(policy_path(self.run_dir, s), select_member(self.actor, k), mean[k], var[k],
                        spec.act_low, spec.act_high, self.cfg.env, self.norm.clip, self.norm.eps, self.norm.mode,
                        step=self.step)

    def train(self) -> int:
        """Train to ``total_steps``. Returns 0, or 128 + the signal number when SIGINT or SIGTERM
        stopped it: the step under way is finished and a checkpoint written first.

        Raises:
            NonFiniteError: a task returned a NaN or an infinity (the last checkpoint is kept).
            DiskFullError: the disk filled up (the last complete checkpoint is kept).
        """
        old_handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return self._loop()
        except OSError as err:
            if not is_disk_full(err):
                raise
            fix = "free some space (or move the run folder to a larger disk)"
            raise DiskFullError(f"the disk holding {self.run_dir} is full ({err.strerror} while writing "
                                f"{err.filename}); the run stopped at step {self.step}. "
                                f"{self.checkpoints.after_failure(fix)}") from None
        finally:
            for s, h in old_handlers.items():
                signal.signal(s, h)

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.stop_signal = signum

    def _loop(self) -> int:
        cfg = self.cfg
        ckpt_every = cfg.checkpoint_every or cfg.eval_every
        t0, s0 = time.perf_counter(), self.step
        t_log, s_log = t0, self.step
        if cfg.use_fused():
            cache = os.environ.get("TORCHINDUCTOR_CACHE_DIR", "TorchInductor's default, /tmp/torchinductor_$USER")
            note = ("--fused: the first update, acting and evaluation steps compile: minutes with a cold "
                    f"compilation cache ({cache}), seconds for any later run of the same actor, precision "
                    "and shapes (observation and action sizes, seeds per process, batch size), whatever "
                    "its task, seeds or length")
            self.log(note)
            if cfg.progress:
                print(note, file=sys.stderr)
        with tqdm(total=cfg.total_steps, initial=self.step, unit="step", disable=not cfg.progress,
                  dynamic_ncols=True, mininterval=1.0, file=sys.stderr) as bar:
            while self.step < cfg.total_steps:
                tick = time.perf_counter()
                a, diag = self.collect.act(self.acting, self.algorithm.explore, self.step)
                self.collect.step(a, self.step + 1)
                self.step += 1
                self.logs.accumulate(diag)
                for _ in range(cfg.updates_at(self.step)):
                    self.logs.accumulate(self.algorithm.update(self.replay.sample(cfg.batch_size)))
                self.elapsed += time.perf_counter() - tick
                bar.update(1)
                if self.step % cfg.log_every == 0:
                    now = time.perf_counter()
                    sps = (self.step - s_log) / max(now - t_log, 1e-9)
                    self.logs.write_progress(self.step, sps)
                    t_log, s_log = now, self.step
                    post = {"steps/s": f"{sps:.0f}"}
                    if self.last_eval is not None:
                        post["eval"] = f"{self.last_eval:.1f}"
                    bar.set_postfix(post, refresh=False)
                if self.step % cfg.eval_every == 0 or self.step == cfg.total_steps:
                    tick = time.perf_counter()
                    self.record_evaluation(self.evaluate())
                    self.elapsed += time.perf_counter() - tick
                    bar.set_postfix({"eval": f"{self.last_eval:.1f}"}, refresh=False)
                if self.step % ckpt_every == 0 or self.step == cfg.total_steps:
                    self.save_checkpoint()
                if self.stop_signal is not None:
                    if self.checkpoints.step != self.step:
                        self.save_checkpoint()
                    name = signal.Signals(self.stop_signal).name
                    self.log(f"stopped by {name}; checkpoint written")
                    bar.close()
                    print(f"mdcsan train: stopped by {name} at step {self.step}; checkpoint written. Resume with:\n"
                          f"  mdcsan train --resume {self.run_dir}", file=sys.stderr)
                    return 128 + self.stop_signal
        sps = (self.step - s0) / max(time.perf_counter() - t0, 1e-9)
        self.log(f"finished: {self.step} steps per seed, {sps:.1f} steps/s in this session")
        return 0

    def close(self) -> None:
        """Close every task and the logs; set the subnormal flush back to PyTorch's default."""
        self.evaluator.close()
        self.collect.close()
        self.logs.close()
        torch.set_flush_denormal(False)


def clear_run_dir(run_dir: Path, force: bool) -> None:
    """Make way for a new run in ``run_dir``: delete what it holds with ``force``, else refuse."""
    if run_dir.exists() and any(run_dir.iterdir()):
        if not force:
            raise UserError(f"{run_dir} already holds a run: pass {spell('resume', run_dir)} to continue it, or "
                            f"{spell('force', True)} to delete it and start again")
        shutil.rmtree(run_dir)


def prepare_run(cfg: TrainConfig, run_dir: Path, resume: bool = False, force: bool = False) -> Trainer:
    """A trainer for a new run folder (refusing to overwrite one without ``force``) or for
    resuming an existing one from its checkpoint. Every setting is checked before anything in the
    folder is changed or deleted.

    Raises:
        UserError: bad settings, a folder that holds a run (without ``force``), a missing,
            damaged or foreign checkpoint (with ``resume``), a full disk.
    """
    run_dir = Path(run_dir)
    state = read_checkpoint(run_dir, cfg) if resume else None
    trainer = Trainer(cfg, run_dir)
    try:
        if state is not None:
            trainer.logs.open()
            trainer.resume(state)
            trainer.log(f"resumed at step {trainer.step}")
            write_json(run_dir / "config.json", trainer.config_record(resumed=True))
            return trainer
        clear_run_dir(run_dir, force)
        trainer.logs.open()
        write_json(run_dir / "config.json", trainer.config_record(resumed=False))
        trainer.log(f"started: {cfg.env}, {cfg.actor}, seeds {cfg.seeds}")
        for note in trainer.choices:
            trainer.log(note)
        trainer.start()
        return trainer
    except BaseException as err:
        trainer.close()
        if isinstance(err, OSError) and is_disk_full(err):
            raise DiskFullError(f"the disk holding {run_dir} is full ({err.strerror} while writing {err.filename}); "
                                "nothing was trained: free some space (or choose a run folder on a larger disk) and "
                                "run the command again") from None
        raise


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train", help="train actors with TD3 (or DDPG, SAC), several seeds at once",
        description="Train an actor of the MDC-SAN paper with TD3 against twin deep critics on a Gymnasium task "
        "(--algo ddpg or sac for those algorithms), "
        "the seeds stacked in one process or, for long runs on the CPU, in blocks in one process per core "
        "(--workers). Defaults are the paper's protocol (1M steps, evaluation every 10k steps over 10 "
        "noise-free episodes, 10k random start steps). Writes a run folder: config.json, evaluations.csv, "
        "firing_rates.csv, progress.csv, checkpoint.pt with the replay buffer saved incrementally in replay/, "
        "policies/seed_K.pt, log.txt (with workers, each block's own folder under workers/ and the CSVs and "
        "policies merged). SIGINT or SIGTERM finish the step, write a checkpoint and exit with 128 + the "
        "signal; --resume continues exactly where the last checkpoint stopped.")
    add_flags(p)
    p.add_argument("--run-dir", type=Path, default=argparse.SUPPRESS,
                   help="run folder to create (default runs/ENV-ACTOR, runs/ENV-ACTOR-ALGO for --algo ddpg or sac)")
    p.add_argument("--resume", type=Path, metavar="RUN_DIR", default=argparse.SUPPRESS,
                   help="continue the run in RUN_DIR exactly from its checkpoint; only "
                   f"{', '.join(flag_name(k) for k in RESUMABLE_CHANGES)} may change")
    p.add_argument("--force", action="store_true", default=argparse.SUPPRESS,
                   help="delete an existing run folder and start again")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``mdcsan train``: start or resume a run; the exit status (0, or 128 + a stopping signal)."""
    status, run_dir = train_folder(given_settings(args), getattr(args, "run_dir", None), getattr(args, "resume", None),
                                   getattr(args, "force", False))
    if status == 0:
        print(f"run folder: {run_dir}")
    return status


def default_run_dir(cfg: TrainConfig) -> Path:
    """Where a run goes unless told: ``runs/ENV-ACTOR``, ``runs/ENV-ACTOR-ALGO`` for an algorithm
    other than TD3."""
    return Path("runs") / "-".join([cfg.env, cfg.actor, *([cfg.algo] if cfg.algo != "td3" else [])])


def train_folder(given: dict[str, Any], run_dir: Path | None = None, resume: Path | None = None,
                 force: bool = False) -> tuple[int, Path]:
    """Start a run in ``run_dir`` (:func:`default_run_dir` if not given) with the settings ``given``
    (:class:`~mdcsan.config.TrainConfig` fields; the others take their defaults), or continue the
    one in ``resume`` from its checkpoint, with the machine's speed choices (worker processes,
    precision) for those left open. What ``mdcsan train`` and :func:`train_run` run. Returns the
    exit status (0, or 128 + the signal that stopped it at a checkpoint) and the run folder.

    Raises:
        UserError: bad settings, a folder that holds a run (without ``force``), a missing or
            damaged checkpoint (with ``resume``), a full disk.
    """
    if resume is not None and force:
        raise UserError(f"{spell('resume')} continues a run and {spell('force')} deletes it: give one of them")
    if resume is not None and run_dir is not None and Path(run_dir).resolve() != Path(resume).resolve():
        raise UserError(f"{spell('resume', resume)} and {spell('run_dir', run_dir)} name different folders: give "
                        f"{spell('resume')} alone")
    cfg = resolve_config(given, None if resume is None else Path(resume))
    folder = Path(resume or run_dir or default_run_dir(cfg))
    layout, notes = machine_settings(cfg)
    if layout.workers and layout.workers > 1:
        # checked here, before any process starts: a worker would find a bad task only after the
        # run folder was made
        layout.validate()
        check_task(layout.env, layout.env_kwargs)
        if resume is None:
            clear_run_dir(folder, force)
        return run_workers(layout, folder, notes), folder
    try:
        trainer = prepare_run(cfg, folder, resume=resume is not None, force=force)
    except KeyboardInterrupt:
        print("mdcsan train: interrupted before training began", file=sys.stderr)
        return 128 + int(signal.SIGINT), folder
    with trainer:
        try:
            status = trainer.train()
        except NonFiniteError as err:
            trainer.log(str(err))
            raise
    return status, folder


def train_run(config: TrainConfig | None = None, run_dir: str | Path | None = None, *,
              resume: str | Path | None = None, force: bool = False, **settings: Any) -> Path:
    """Train a run from Python, as ``mdcsan train`` does from the shell, and return its run folder.

    The settings are `TrainConfig`'s fields, the flags' names with ``_``
    (``total_steps=20_000`` for ``--total-steps 20000``), given as ``config``, as keywords, or both
    (keywords win); those left out take ``mdcsan train``'s defaults, and the same checks apply, their
    messages naming the keywords (``eval_every=10000``) where the command names its flags.
    ``resume`` continues the run in that folder from its checkpoint (keywords may then change only
    what a resume may: ``total_steps``, ``device``, ...). The run folder is ``run_dir``, default
    ``runs/ENV-ACTOR`` (``runs/ENV-ACTOR-ALGO`` for ``algo="ddpg"`` or ``"sac"``); an existing run
    there is refused unless ``force``. ``algo`` picks the algorithm (:mod:`mdcsan.algorithms`).

    Example:
        ```python
        run = mdcsan.train_run(env="Hopper-v5", actor="mdc-san", seeds=[0, 1], total_steps=2000,
                               start_steps=1000, eval_every=1000, eval_episodes=2, run_dir="runs/hopper")
        policy = mdcsan.load_policy(run, seed=0)
        sac = mdcsan.train_run(env="Hopper-v5", actor="mdc-san", algo="sac", total_steps=2000,
                               start_steps=1000, eval_every=1000, eval_episodes=2, run_dir="runs/hopper-sac")
        ```

    Raises:
        UserError: an unknown or bad setting, a folder that holds a run (without ``force``), a
            missing or damaged checkpoint (with ``resume``), a full disk.
        TrainingStopped: SIGINT (Ctrl-C, a notebook's interrupt) or SIGTERM stopped the run; it
            finished the step and wrote a checkpoint first.
    """
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        raise UserError(f"unknown settings {unknown}; the settings are TrainConfig's fields: {', '.join(SETTINGS)}")
    if config is not None and resume is not None:
        raise UserError("resume continues a run with its own settings: give the changes as keywords, not a config")
    # a config gives the fields it sets apart from the defaults, so that a --protocol preset fills the rest
    defaults = dataclasses.asdict(TrainConfig())
    chosen = {k: v for k, v in dataclasses.asdict(config).items() if v != defaults[k]} if config is not None else {}
    given = {**chosen, **settings}
    with keyword_spelling():
        status, folder = train_folder(given, None if run_dir is None else Path(run_dir),
                                      None if resume is None else Path(resume), force)
    if status != 0:
        raise TrainingStopped(folder, status)
    return folder
