"""Training: collect, update, evaluate, checkpoint, resume. E seeds in one process.

Per environment step (one gradient step each, Fujimoto et al. 2018): act (uniform random for the
first ``start_steps``, then the policy plus Gaussian noise), step every seed's task, store the
transitions, update the observation statistics, one TD3 update; every ``eval_every`` steps evaluate
without noise and write the policies; every ``checkpoint_every`` steps (default: at each evaluation)
write a checkpoint.

A checkpoint (``checkpoint.pt``, written atomically: the previous one stays valid until the new one
is complete) holds everything a resumed run needs to continue exactly as if it had not stopped:
parameters, targets, optimiser states, observation statistics, every random generator, the
counters, the tasks' own state and the partial sums of the progress log. The replay contents are
saved incrementally beside it (``replay/``, :class:`~mdcsan.runs.ReplayChunks`), so a checkpoint
costs what is new since the last one, not the whole buffer. Rows of the CSV logs written after the
checkpoint are dropped on resume and written again.
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import random
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from .actors import make_actor, select_member
from .config import (RESUMABLE_CHANGES, TrainConfig, add_flags, changed_settings, flag_name, from_record,
                     given_settings, resolve_config)
from .critics import TwinCritic
from .envs import get_env_state, make_envs, reset_all, set_env_state
from .errors import UserError
from .evaluate import Evaluator, summarize
from .replay import ReplayStore, RunningNorm
from .runs import (EVAL_FIELDS, PROGRESS_FIELDS, RATE_FIELDS, CsvLog, ReplayChunks, atomic_torch_save,
                   policy_path, save_policy, versions, write_json)
from .td3 import TD3, TD3Config

CHECKPOINT_FORMAT = "mdcsan-checkpoint-2"
#: An action component beyond this magnitude counts as saturated (``act_saturated`` in progress.csv).
SATURATED = 0.99
#: The per-seed metrics of a progress.csv row besides seed, step and steps/s, averaged over the row's steps.
LOGGED_METRICS = ("critic_loss", "actor_loss", "q_mean", "fr_output", "act_saturated", "obs_clipped")


class NonFiniteError(UserError):
    """A task returned a NaN or infinite observation or reward."""


class DiskFullError(UserError):
    """The disk holding the run folder is full; the last complete checkpoint is kept."""


def is_disk_full(err: OSError) -> bool:
    """Whether ``err`` is a full disk or an exhausted quota."""
    return err.errno in (errno.ENOSPC, errno.EDQUOT)


class Trainer:
    """One multi-seed training run bound to its run folder."""

    def __init__(self, cfg: TrainConfig, run_dir: Path) -> None:
        cfg.validate()
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.device = torch.device(cfg.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise UserError("--device cuda was asked for but PyTorch sees no CUDA device; use --device cpu")
        # CPU arithmetic flushes subnormal floats to zero: Adam's moments of parameters whose
        # gradient is zero (dead ReLUs) decay through the subnormal range, where each operation costs
        # tens of times more; unflushed, a dan update grew 40% slower within 2k steps (measured)
        torch.set_flush_denormal(True)
        e = len(cfg.seeds)
        self.envs, self.spec = make_envs(cfg.env, e)
        try:
            self.actor = make_actor(cfg.actor, self.spec.obs_dim, self.spec.act_dim, 1.0, cfg.seeds,
                                    **cfg.actor_options()).to(self.device)
        except ValueError as err:
            raise UserError(str(err)) from None
        critic = TwinCritic(self.spec.obs_dim, self.spec.act_dim, cfg.seeds).to(self.device)
        self.norm = RunningNorm(e, self.spec.obs_dim, self.device, mode=cfg.obs_norm)
        # with --norm-every K: each step's pre-step observations, merged into the statistics by K
        self.norm_block = (None if cfg.norm_every is None else
                           torch.zeros(e, cfg.norm_every, self.spec.obs_dim, dtype=torch.float64, device=self.device))
        self.norm_fill = 0
        self.replay = ReplayStore(e, self.spec.obs_dim, self.spec.act_dim, cfg.buffer_size, self.device)
        td3_cfg = TD3Config(cfg.gamma, cfg.tau, cfg.policy_noise, cfg.noise_clip, cfg.policy_delay,
                            cfg.actor_lr or self.actor.default_lr, cfg.critic_lr, cfg.precision)
        self.td3 = TD3(self.actor, critic, self.norm, td3_cfg)
        # acting and evaluation call the actor's whole forward pass, compiled like the update
        self.policy = self.actor.forward_with_stats
        if cfg.use_fused():
            self.td3.compile()
            self.policy = torch.compile(self.actor.forward_with_stats, dynamic=False)
        self.evaluator = Evaluator(cfg.env, e, cfg.eval_episodes, cfg.eval_seed)
        self.chunks = ReplayChunks(self.run_dir / "replay", e)
        self.step = 0
        self.elapsed = 0.0
        self.last_eval: float | None = None
        self.checkpoint_step: int | None = None  # step of the last complete checkpoint
        self.ep_return = np.zeros(e)
        self.ep_len = np.zeros(e, dtype=np.int64)
        self.obs = np.zeros((e, self.spec.obs_dim))
        # partial sums of the progress log since its last row: per-seed metrics [E] and counts
        self.acc: dict[str, torch.Tensor] = {}
        self.n: dict[str, int] = {}
        self.stop_signal: int | None = None
        self.writer = None

    # ----- run folder -------------------------------------------------------------------------
    def config_record(self) -> dict[str, Any]:
        """What ``config.json`` holds: the settings, the task's sizes and the software versions."""
        return {**dataclasses.asdict(self.cfg), "actor_options": self.actor.options,
                "actor_lr_used": self.td3.cfg.actor_lr, "obs_dim": self.spec.obs_dim, "act_dim": self.spec.act_dim,
                "act_low": self.spec.act_low.tolist(), "act_high": self.spec.act_high.tolist(),
                "max_episode_steps": self.spec.max_episode_steps, "versions": versions(),
                "command": sys.argv}

    def open_logs(self) -> None:
        """Open (create when missing) the CSV logs, and TensorBoard when asked for."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.eval_log = CsvLog(self.run_dir / "evaluations.csv", EVAL_FIELDS)
        self.rate_log = CsvLog(self.run_dir / "firing_rates.csv", RATE_FIELDS)
        self.progress_log = CsvLog(self.run_dir / "progress.csv", PROGRESS_FIELDS)
        if self.cfg.tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise UserError("--tensorboard needs the tensorboard package: pip install 'mdcsan[tensorboard]'") from None
            self.writer = SummaryWriter(str(self.run_dir / "tensorboard"))

    def log(self, message: str) -> None:
        """Append a line to ``log.txt``."""
        with open(self.run_dir / "log.txt", "a") as f:
            f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} step {self.step}: {message}\n")

    # ----- checkpoints ------------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        """Write the replay slots new since the last checkpoint, then ``checkpoint.pt``, each
        atomically; only then forget the replay chunks the new checkpoint no longer needs."""
        replay = self.chunks.write(self.replay)
        state = {
            "format": CHECKPOINT_FORMAT, "config": dataclasses.asdict(self.cfg), "step": self.step,
            "elapsed": self.elapsed, "last_eval": self.last_eval, "td3": self.td3.state_dict(),
            "norm": self.norm.state_dict(), "replay": replay, "rng": self.rng_state(),
            "norm_block": None if self.norm_block is None else self.norm_block[:, :self.norm_fill].cpu(),
            "env_states": [get_env_state(env) for env in self.envs], "obs": torch.from_numpy(self.obs.copy()),
            "ep_return": torch.from_numpy(self.ep_return.copy()), "ep_len": torch.from_numpy(self.ep_len.copy()),
            "progress_acc": {k: v.cpu() for k, v in self.acc.items()}, "progress_n": dict(self.n),
        }
        atomic_torch_save(state, self.run_dir / "checkpoint.pt")
        self.chunks.commit(replay)
        self.checkpoint_step = self.step

    def rng_state(self) -> dict[str, Any]:
        """Every global random generator: torch's (CPU, and CUDA when training there), numpy's and
        Python's. The tasks' own generators are part of their state."""
        np_state = np.random.get_state(legacy=False)
        return {"torch": torch.get_rng_state(),
                "cuda": torch.cuda.get_rng_state_all() if self.device.type == "cuda" else None,
                "numpy": {**np_state, "state": {"key": np_state["state"]["key"].tolist(),
                                                "pos": int(np_state["state"]["pos"])}},
                "python": random.getstate()}

    def set_rng_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`rng_state` returned. A CUDA run resumed on the CPU leaves its CUDA
        generators unused; a run written where more GPUs were visible (resumed under
        ``CUDA_VISIBLE_DEVICES`` or by Ray, which shows a task one GPU) restores the generators of
        the devices this process sees, by index (setting one it does not see raises). A CPU run
        resumed on a GPU seeds the GPU's generators from its CPU generator's state: left at their
        fixed default, every run so resumed would draw the same noise there."""
        torch.set_rng_state(state["torch"])
        if self.device.type == "cuda" and state["cuda"] is not None:
            torch.cuda.set_rng_state_all(state["cuda"][:torch.cuda.device_count()])
        elif self.device.type == "cuda":
            g = torch.Generator()
            g.set_state(state["torch"])  # a copy: the CPU's own stream goes on where it stopped
            torch.cuda.manual_seed_all(int(torch.randint(2 ** 62, (), generator=g)))
        np_state = state["numpy"]
        np.random.set_state({**np_state, "state": {"key": np.array(np_state["state"]["key"], dtype=np.uint32),
                                                   "pos": np_state["state"]["pos"]}})
        random.setstate(state["python"])

    def resume(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint read by :func:`read_checkpoint`: rebuild the replay store from
        its chunks, restore everything else, drop log rows written after it.

        A task whose state cannot be saved (:func:`~mdcsan.envs.get_env_state` gave ``None``)
        starts a new episode instead, as if the interrupted one had been truncated; ``log.txt``
        says so, as this resume is then not exact.
        """
        self.chunks.restore(state["replay"], self.replay)
        self.td3.load_state_dict(state["td3"])
        self.norm.load_state_dict(state["norm"])
        if self.norm_block is not None:
            self.norm_fill = state["norm_block"].shape[1]
            self.norm_block[:, :self.norm_fill] = state["norm_block"].to(self.device)
        self.set_rng_state(state["rng"])
        self.step, self.elapsed, self.last_eval = int(state["step"]), float(state["elapsed"]), state["last_eval"]
        self.checkpoint_step = self.step
        self.acc = {k: v.to(self.device) for k, v in state["progress_acc"].items()}
        self.n = dict(state["progress_n"])
        self.obs = state["obs"].numpy().copy()
        self.ep_return, self.ep_len = state["ep_return"].numpy().copy(), state["ep_len"].numpy().copy()
        reset_all(self.envs, self.cfg.seeds)
        for k, (env, env_state) in enumerate(zip(self.envs, state["env_states"])):
            if env_state is not None:
                set_env_state(env, env_state)
                continue
            seed = self.cfg.seeds[k]
            message = (f"seed {seed}: the state of task {self.cfg.env} cannot be saved, so this resume is not exact: "
                       "the interrupted episode ends here (as if truncated) and a new one starts")
            self.log(message)
            print(f"mdcsan train: warning: {message}", file=sys.stderr)
            # a reset seed of its own for each resume point, so no earlier episode start repeats
            self.obs[k] = env.reset(seed=int(np.random.SeedSequence([seed, self.step]).generate_state(1)[0]))[0]
            self.check_finite(self.obs[k:k + 1], np.zeros(1), self.step, [seed], " at a reset")
            self.ep_return[k], self.ep_len[k] = 0.0, 0
            obs_t = torch.as_tensor(self.obs, device=self.device)
            mask = torch.arange(len(self.envs), device=self.device) == k
            self.replay.begin(obs_t, mask)
            self.observe(obs_t, mask)
        for log in (self.eval_log, self.rate_log, self.progress_log):
            log.truncate_after(self.step)
        self.chunks.remove_strays()

    def after_failure(self, fix: str) -> str:
        """What survives a failure and what to do: ``fix`` (e.g. ``"fix the task"``), then resume
        from the last complete checkpoint, or start again when there is none."""
        if self.checkpoint_step is None:
            return f"No checkpoint had been written yet: {fix}, then start the run again with --force"
        return (f"The last complete checkpoint (step {self.checkpoint_step}) is kept: {fix}, then continue with "
                f"`mdcsan train --resume {self.run_dir}`")

    # ----- the loop ---------------------------------------------------------------------------
    def start(self) -> None:
        """Seed the run and reset every task: the state of step 0 of a new run. Numpy's and
        Python's global generators are seeded too, for tasks that draw from them."""
        torch_seed, numpy_seed, python_seed = np.random.SeedSequence(self.cfg.seeds).generate_state(3)
        torch.manual_seed(int(torch_seed))
        np.random.seed(int(numpy_seed))
        random.seed(int(python_seed))
        self.obs = reset_all(self.envs, self.cfg.seeds)
        self.check_finite(self.obs, np.zeros(len(self.envs)), 0, self.cfg.seeds, " at a reset")
        obs_t = torch.as_tensor(self.obs, device=self.device)
        self.replay.begin(obs_t)
        self.observe(obs_t)

    def observe(self, obs: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """Observations ``[E, obs_dim]`` just arrived (after a reset or a step; only the seeds in
        ``mask [E]`` when given) enter the statistics, unless ``norm_every`` is set: then
        :meth:`env_step` adds each step's pre-step observation instead, in blocks (PopSAN's)."""
        if self.norm_block is None:
            self.norm.update(obs, mask)

    def observe_pre_step(self) -> None:
        """With ``norm_every`` K: keep the observation this step acts on; every K steps merge the
        kept ones into the statistics."""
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
                f"task {self.cfg.env} returned a NaN or infinite {'observation' if bad_obs[k] else 'reward'}{where} at "
                f"step {step} for seed {seeds[k]}; the run stopped before using it. {self.after_failure('fix the task')}")

    def act(self) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Actions in [-1, 1] ``[E, act_dim]`` for the current observations, and per-seed
        diagnostics ``[E]``: ``obs_clipped``, the fraction of observation components at least 3
        running standard deviations out (clipped under ``--obs-norm clip``); once the policy acts,
        ``act_saturated``, the fraction of its action components (before the exploration noise)
        with ``|a| > 0.99``, and the actor's output firing rate ``output`` (spiking actors)."""
        e, cfg = len(self.envs), self.cfg
        raw = torch.as_tensor(self.obs, dtype=torch.float32, device=self.device)
        diag = {"obs_clipped": self.norm.clipped_fraction(raw)}
        if self.step < cfg.start_steps:
            return torch.rand(e, self.spec.act_dim, device=self.device) * 2 - 1, diag
        with torch.no_grad():
            a, stats = self.policy(self.norm.normalize(raw).unsqueeze(1))
            a = a[:, 0]
            diag["act_saturated"] = (a.abs() > SATURATED).to(torch.float32).mean(dim=1)
            if "output" in stats:
                diag["fr_output"] = stats["output"][:, 0]
            a = a + cfg.expl_noise * torch.randn(e, self.spec.act_dim, device=self.device)
        return a.clamp(-1.0, 1.0), diag

    def env_step(self, a: torch.Tensor) -> None:
        """Step every task with actions ``a [E, act_dim]``, store the transitions, start new
        episodes where they ended."""
        if self.norm_block is not None:
            self.observe_pre_step()
        actions = self.spec.to_env_action(a.cpu().numpy())
        results = [env.step(actions[k]) for k, env in enumerate(self.envs)]
        next_obs = np.stack([r[0] for r in results]).astype(np.float64)
        rew = np.array([r[1] for r in results], dtype=np.float64)
        term = np.array([r[2] for r in results])
        trunc = np.array([r[3] for r in results])
        seeds = self.cfg.seeds
        self.check_finite(next_obs, rew, self.step + 1, seeds)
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
                self.check_finite(next_obs[k:k + 1], np.zeros(1), self.step + 1, [seeds[k]], " at a reset")
                self.ep_return[k], self.ep_len[k] = 0.0, 0
            mask = torch.as_tensor(done, device=dev)
            reset_t = torch.as_tensor(next_obs, device=dev)
            self.replay.begin(reset_t, mask)
            self.observe(reset_t, mask)
        self.obs = next_obs

    def evaluate(self) -> dict[str, np.ndarray]:
        """Evaluate every seed without noise: per-seed returns and lengths, and firing rates."""
        rate_sum: dict[str, np.ndarray] = {}
        counts = np.zeros(len(self.envs))

        def act(obs: np.ndarray, active: np.ndarray) -> np.ndarray:
            self.check_finite(np.where(active[..., None], obs, 0.0), np.zeros(len(obs)), self.step, self.cfg.seeds,
                              " in an evaluation episode")
            with torch.no_grad():
                o = self.norm.normalize(torch.as_tensor(obs, dtype=torch.float32, device=self.device))
                a, stats = self.policy(o)
            w = active.astype(np.float64)
            for layer, r in stats.items():
                rate_sum[layer] = rate_sum.get(layer, 0.0) + (r.cpu().numpy() * w).sum(1)
            counts[:] += w.sum(1)
            return self.spec.to_env_action(a.cpu().numpy())

        self.actor.eval()
        result = summarize(self.evaluator.run(act))
        self.actor.train()
        self.check_finite(np.zeros((len(self.envs), 1)), result["return_mean"], self.step, self.cfg.seeds,
                          " in an evaluation episode")
        rates = {layer: s / np.maximum(counts, 1) for layer, s in rate_sum.items()}
        return {**result, "rates": rates}

    def record_evaluation(self, result: dict) -> None:
        wall = round(self.elapsed, 3)
        seeds = self.cfg.seeds
        self.eval_log.write({"seed": s, "step": self.step, "return_mean": float(result["return_mean"][k]),
                             "return_std": float(result["return_std"][k]),
                             "length_mean": float(result["length_mean"][k]), "wall_s": wall}
                            for k, s in enumerate(seeds))
        self.rate_log.write({"seed": s, "step": self.step, "layer": layer, "rate": float(r[k])}
                            for layer, r in result["rates"].items() for k, s in enumerate(seeds))
        self.last_eval = float(np.mean(result["return_mean"]))
        if self.writer is not None:
            for k, s in enumerate(seeds):
                self.writer.add_scalar(f"seed{s}/eval_return", result["return_mean"][k], self.step)
                for layer, r in result["rates"].items():
                    self.writer.add_scalar(f"seed{s}/firing_rate_{layer}", r[k], self.step)
        var = self.norm.var.cpu().numpy()
        mean = self.norm.mean.cpu().numpy()
        for k, s in enumerate(seeds):
            save_policy(policy_path(self.run_dir, s), select_member(self.actor, k), mean[k], var[k],
                        self.spec.act_low, self.spec.act_high, self.cfg.env, self.norm.clip, self.norm.eps,
                        self.norm.mode)

    def record_progress(self, sps: float) -> None:
        """Write the progress rows of the steps since the last row, and start new sums."""
        vals = {k: (v / max(self.n[k], 1)).cpu().numpy() for k, v in self.acc.items()}
        rows = []
        for k, s in enumerate(self.cfg.seeds):
            row = {"seed": s, "step": self.step, "steps_per_s": round(sps, 2)}
            for name in LOGGED_METRICS:
                row[name] = float(vals[name][k]) if name in vals and self.n[name] else ""
            rows.append(row)
            if self.writer is not None:
                for name in LOGGED_METRICS:
                    if row[name] != "":
                        self.writer.add_scalar(f"seed{s}/{name}", row[name], self.step)
        self.progress_log.write(rows)
        self.acc, self.n = {}, {}

    def accumulate(self, metrics: dict[str, torch.Tensor]) -> None:
        """Add per-seed metrics ``[E]`` to the sums of the next progress row."""
        for k, v in metrics.items():
            self.acc[k] = self.acc.get(k, 0) + v
            self.n[k] = self.n.get(k, 0) + 1

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.stop_signal = signum

    def train(self) -> int:
        """Train to ``total_steps``. Returns 0, or 128 + the signal number when SIGINT or SIGTERM
        stopped it: the step under way is finished and a checkpoint written first.

        Raises:
            NonFiniteError: a task returned a NaN or an infinity (the last checkpoint is kept).
            DiskFullError: the disk filled up (the last complete checkpoint is kept).
        """
        old_handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return self._train()
        except OSError as err:
            if not is_disk_full(err):
                raise
            fix = "free some space (or move the run folder to a larger disk)"
            raise DiskFullError(f"the disk holding {self.run_dir} is full ({err.strerror} while writing "
                                f"{err.filename}); the run stopped at step {self.step}. {self.after_failure(fix)}") from None
        finally:
            for s, h in old_handlers.items():
                signal.signal(s, h)
            if self.writer is not None:
                self.writer.close()

    def _train(self) -> int:
        cfg = self.cfg
        ckpt_every = cfg.checkpoint_every or cfg.eval_every
        t0, s0 = time.perf_counter(), self.step
        t_log, s_log = t0, self.step
        if cfg.use_fused():
            note = ("--fused: the first update, acting and evaluation steps compile (minutes with a cold "
                    "compilation cache, seconds after)")
            self.log(note)
            if cfg.progress:
                print(note, file=sys.stderr)
        with tqdm(total=cfg.total_steps, initial=self.step, unit="step", disable=not cfg.progress,
                  dynamic_ncols=True, mininterval=1.0, file=sys.stderr) as bar:
            while self.step < cfg.total_steps:
                tick = time.perf_counter()
                a, diag = self.act()
                self.env_step(a)
                self.step += 1
                self.accumulate(diag)
                for _ in range(cfg.updates_at(self.step)):
                    self.accumulate(self.td3.update(self.replay.sample(cfg.batch_size)))
                self.elapsed += time.perf_counter() - tick
                bar.update(1)
                if self.step % cfg.log_every == 0:
                    now = time.perf_counter()
                    sps = (self.step - s_log) / max(now - t_log, 1e-9)
                    self.record_progress(sps)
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
                    if self.checkpoint_step != self.step:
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
        """Close every task."""
        self.evaluator.close()
        for env in self.envs:
            env.close()


def read_checkpoint(run_dir: Path, cfg: TrainConfig) -> dict[str, Any]:
    """The checkpoint of ``run_dir``, checked to be a complete mdcsan checkpoint of the run ``cfg``
    describes (settings other than :data:`RESUMABLE_CHANGES` equal). Raises :class:`UserError`
    saying what to do when it is missing, cut short, foreign or of another run."""
    path = Path(run_dir) / "checkpoint.pt"
    again = f"start the run again with `mdcsan train --force --run-dir {run_dir} ...`"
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
        raise UserError(f"the run in {run_dir} has already reached step {state['step']}, beyond --total-steps "
                        f"{cfg.total_steps}; give a larger --total-steps")
    return state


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
            trainer.open_logs()
            trainer.resume(state)
            trainer.log(f"resumed at step {trainer.step}")
            write_json(run_dir / "config.json", trainer.config_record())
            return trainer
        if run_dir.exists() and any(run_dir.iterdir()):
            if not force:
                raise UserError(f"{run_dir} already holds a run: pass --resume {run_dir} to continue it, or --force "
                                "to delete it and start again")
            shutil.rmtree(run_dir)
        trainer.open_logs()
        write_json(run_dir / "config.json", trainer.config_record())
        trainer.log(f"started: {cfg.env}, {cfg.actor}, seeds {cfg.seeds}")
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
        "train", help="train actors with TD3, several seeds in one process",
        description="Train an actor of the MDC-SAN paper with TD3 against twin deep critics on a Gymnasium task, "
        "all seeds in one process. Defaults are the paper's protocol (1M steps, evaluation every 10k steps over 10 "
        "noise-free episodes, 10k random start steps). Writes a run folder: config.json, evaluations.csv, "
        "firing_rates.csv, progress.csv, checkpoint.pt with the replay buffer saved incrementally in replay/, "
        "policies/seed_K.pt, log.txt. SIGINT or SIGTERM finish the step, write a checkpoint and exit with 128 + the "
        "signal; --resume continues exactly where the last checkpoint stopped.")
    add_flags(p)
    p.add_argument("--run-dir", type=Path, default=argparse.SUPPRESS, help="run folder to create (default runs/ENV-ACTOR)")
    p.add_argument("--resume", type=Path, metavar="RUN_DIR", default=argparse.SUPPRESS,
                   help="continue the run in RUN_DIR exactly from its checkpoint; only "
                   f"{', '.join(flag_name(k) for k in RESUMABLE_CHANGES)} may change")
    p.add_argument("--force", action="store_true", default=argparse.SUPPRESS,
                   help="delete an existing run folder and start again")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``mdcsan train``: start or resume a run; the exit status (0, or 128 + a stopping signal)."""
    given = given_settings(args)
    resume = getattr(args, "resume", None)
    run_dir = getattr(args, "run_dir", None)
    if resume is not None and getattr(args, "force", False):
        raise UserError("--resume continues a run and --force deletes it: give one of them")
    if resume is not None and run_dir is not None and Path(run_dir).resolve() != Path(resume).resolve():
        raise UserError(f"--resume {resume} and --run-dir {run_dir} name different folders: give --resume alone")
    cfg = resolve_config(given, resume)
    run_dir = resume or run_dir or Path("runs") / f"{cfg.env}-{cfg.actor}"
    try:
        trainer = prepare_run(cfg, run_dir, resume=resume is not None, force=getattr(args, "force", False))
    except KeyboardInterrupt:
        print("mdcsan train: interrupted before training began", file=sys.stderr)
        return 128 + int(signal.SIGINT)
    try:
        status = trainer.train()
    except NonFiniteError as err:
        trainer.log(str(err))
        raise
    finally:
        trainer.close()
    if status == 0:
        print(f"run folder: {run_dir}")
    return status
