"""Learning benchmark: our actors beside Stable-Baselines3's TD3, SAC and DDPG, same seeds, budget,
hyperparameters and evaluation.

    python benchmarks/learning.py run hopper-100k --runs ../learning-runs          # resumes when stopped
    python benchmarks/learning.py run hopper-100k --runs ../learning-runs --only dan-obs-none sb3-td3
    python benchmarks/learning.py publish hopper-100k --runs ../learning-runs --out results/learning
    mdcsan report results/learning/hopper-100k/* --out results/learning/hopper-100k-report

A suite (``SUITES``) is a task, a budget, an evaluation protocol, seeds and configurations. Each of
ours is one ``mdcsan train`` run of all the suite's seeds (one process, one thread), resumed from
its checkpoint when the suite is run again. A configuration ``sb3-ALGO`` is Stable-Baselines3's
TD3, SAC or DDPG with our hyperparameters (``SB3_HYPER``; its default raw observations): one seed
per process, each writing a run folder of ours, ``sb3-ALGO_seedK`` (config.json and
evaluations.csv, evaluated through the same :class:`mdcsan.evaluate.Evaluator`: noise-free
episodes, SAC's mean action, episode k reset with seed k), which ``mdcsan report`` pools into one
configuration; an unfinished Stable-Baselines3 seed starts again. ``--jobs`` processes run side
by side (default 2: this machine's two cores).

``publish`` copies each finished run's config.json, evaluations.csv, progress.csv,
firing_rates.csv, thetas.csv (learnable dynamic neurons) and the policies of its last evaluation,
``policies/seed_K.pt`` (actor weights and observation normaliser, a few hundred kB per seed: enough
to run, render or export a policy and for ``mdcsan eval`` to give that evaluation again), never
checkpoints or replay, into ``OUT/SUITE/NAME``; ``publish-runs`` does the same for any run folders
given (an experiment grid's), into ``OUT/NAME``.
"""

from __future__ import annotations

import argparse
import csv
import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

PUBLISHED = ("config.json", "evaluations.csv", "progress.csv", "firing_rates.csv", "thetas.csv")


#: The speed settings a suite's runs take unless it says otherwise, whatever the machine would
#: choose: a suite compares learning conventions, so its runs share one precision (fp32, the
#: default before long runs took bf16-mixed on CPUs with fast bf16 products) and one process each
#: (two jobs side by side).
SPEED_SETTINGS = ("--precision", "fp32", "--workers", "1")


@dataclass(frozen=True)
class Suite:
    env: str
    steps: int
    eval_every: int
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    eval_episodes: int = 10
    start_steps: int = 10_000
    #: configuration name -> extra ``mdcsan train`` flags; ``sb3-td3``, ``sb3-sac`` and ``sb3-ddpg``
    #: are Stable-Baselines3's (:data:`SB3_HYPER`)
    configs: dict[str, list[str]] = field(default_factory=dict)
    #: the speed flags every run of ours takes; ``()``: what a long training run takes on the
    #: machine (one worker, since each job has one thread; bf16-mixed where the CPU's bf16
    #: products are fast), as the reproduction grid's runs do
    speed: tuple[str, ...] = SPEED_SETTINGS


SUITES = {
    "hopper-100k": Suite("Hopper-v5", 100_000, 5_000, configs={
        "dan-obs-none": ["--actor", "dan", "--obs-norm", "none"],
        "sb3-td3": [],
        "dan-obs-clip": ["--actor", "dan", "--obs-norm", "clip"],
        "dan-obs-running": ["--actor", "dan", "--obs-norm", "running"],
        "mdc-san-obs-running": ["--actor", "mdc-san", "--obs-norm", "running"],
        "mdc-san-obs-clip": ["--actor", "mdc-san", "--obs-norm", "clip"],
    }),
    # the second task of the learning-quality check: the chosen defaults against Stable-Baselines3
    "halfcheetah-200k": Suite("HalfCheetah-v5", 200_000, 5_000, configs={
        "dan-obs-clip": ["--actor", "dan", "--obs-norm", "clip"],
        "sb3-td3": [],
        "mdc-san": ["--actor", "mdc-san"],
        "dan": ["--actor", "dan"],
    }),
    # PopSAN's actor with our defaults and with PopSAN's training conventions; MDC-SAN beside it.
    # PopSAN's own script codes Hopper and Walker2d with Poisson spikes (pop-poi), HalfCheetah and
    # Ant deterministically (pop-det): both codings are here
    "popsan-hopper-100k": Suite("Hopper-v5", 100_000, 10_000, configs={
        "lif-san-pop-poi-protocol-popsan": ["--actor", "lif-san", "--coding", "pop-poi", "--protocol", "popsan"],
        "lif-san-pop-poi": ["--actor", "lif-san", "--coding", "pop-poi"],
        "lif-san-pop-det-obs-clip": ["--actor", "lif-san", "--coding", "pop-det", "--obs-norm", "clip"],
        "lif-san-pop-det-protocol-popsan": ["--actor", "lif-san", "--coding", "pop-det", "--protocol", "popsan"],
        "mdc-san-obs-clip": ["--actor", "mdc-san", "--obs-norm", "clip"],
        "mdc-san-protocol-popsan": ["--actor", "mdc-san", "--protocol", "popsan"],
        "lif-san-pop-det": ["--actor", "lif-san", "--coding", "pop-det"],
        "mdc-san": ["--actor", "mdc-san"],
    }),
    # the ILC-SAN issue's learning check: the three spiking actors under one protocol, with the
    # machine's speed settings, so that the lif-san and mdc-san runs are also the reproduction's
    # Hopper-v5 cells (the paper-main grid's protocol at 300k steps)
    "ilc-san-hopper-300k": Suite("Hopper-v5", 300_000, 10_000, speed=(), configs={
        "ilc-san": ["--actor", "ilc-san"],
        "lif-san-pop-det": ["--actor", "lif-san", "--coding", "pop-det"],
        "mdc-san": ["--actor", "mdc-san"],
    }),
    # Ant-v5 under the reproduction's protocol, beside its dan cell (results/paper-main-300k/Ant-v5_dan):
    # is a slow start on Ant-v5 the task's or our TD3's? Stable-Baselines3's TD3 (raw observations),
    # and dan with raw observations and the machine's speed settings, as the reproduction's
    "ant-300k": Suite("Ant-v5", 300_000, 10_000, seeds=(0, 1), speed=(), configs={
        "sb3-td3": [],
        "dan-obs-none": ["--actor", "dan", "--obs-norm", "none"],
    }),
    # the same task without the contact forces in its observation (mdcsan.envs.VARIANTS): dan with
    # the default standardised observations
    "ant-no-contact-300k": Suite("AntNoContactForces-v5", 300_000, 10_000, seeds=(0, 1), speed=(),
                                 configs={"dan": ["--actor", "dan"]}),
    # the algorithms issue's learning parity, the protocol of hopper-100k: our SAC and DDPG with the
    # MLP actor beside Stable-Baselines3's, with the same hyperparameters (SB3_HYPER), ours with our
    # default observations and with raw ones as Stable-Baselines3's
    "sac-hopper-100k": Suite("Hopper-v5", 100_000, 5_000, configs={
        "dan-sac": ["--actor", "dan", "--algo", "sac"],
        "sb3-sac": [],
        "dan-sac-obs-none": ["--actor", "dan", "--algo", "sac", "--obs-norm", "none"],
    }),
    "ddpg-hopper-100k": Suite("Hopper-v5", 100_000, 5_000, configs={
        "dan-ddpg": ["--actor", "dan", "--algo", "ddpg"],
        "sb3-ddpg": [],
        "dan-ddpg-obs-none": ["--actor", "dan", "--algo", "ddpg", "--obs-norm", "none"],
    }),
    # spiking actors under SAC, and the other log-std head, at the budget and protocol of hopper-100k,
    # whose mdc-san-obs-running is MDC-SAN under TD3 with today's defaults (TD3 computes the same
    # since the algorithm seam): the report puts it beside them
    "spiking-sac-hopper-100k": Suite("Hopper-v5", 100_000, 5_000, configs={
        "mdc-san-sac": ["--actor", "mdc-san", "--algo", "sac"],
        "lif-san-sac": ["--actor", "lif-san", "--algo", "sac"],
        "mdc-san-sac-popsan": ["--actor", "mdc-san", "--algo", "sac", "--log-std", "popsan"],
    }),
}

#: Stable-Baselines3's hyperparameters in the ``sb3-ALGO`` runs: our defaults (the paper's TD3
#: protocol; ``dan``'s learning rate, 1e-3, for actor, critics and SAC's entropy coefficient alike),
#: and each algorithm's own as Stable-Baselines3 and ours take them.
SB3_HYPER = {
    "common": {"learning_rate": 1e-3, "buffer_size": 1_000_000, "batch_size": 100, "tau": 0.005, "gamma": 0.99,
               "train_freq": 1, "gradient_steps": 1, "net_arch": [256, 256], "observations": "raw"},
    "td3": {"policy_delay": 2, "target_policy_noise": 0.2, "target_noise_clip": 0.5, "action_noise_std": 0.1},
    "ddpg": {"action_noise_std": 0.1},
    "sac": {"ent_coef": "auto", "target_entropy": "auto"},
}


def read_json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def finished(run_dir: Path, seeds: tuple[int, ...], steps: int) -> bool:
    """Whether every seed of the run folder has its evaluation at the last step."""
    path = run_dir / "evaluations.csv"
    if not path.is_file():
        return False
    with open(path, newline="") as f:
        done = {int(r["seed"]) for r in csv.DictReader(f) if int(float(r["step"])) == steps}
    return set(seeds) <= done


@dataclass(frozen=True)
class Job:
    """One run of a suite: a configuration of ours (all seeds), or one Stable-Baselines3 seed."""

    suite: str
    config: str
    run_dir: Path
    seed: int | None = None  # Stable-Baselines3's

    @property
    def name(self) -> str:
        return self.run_dir.name

    def done(self) -> bool:
        suite = SUITES[self.suite]
        return finished(self.run_dir, suite.seeds if self.seed is None else (self.seed,), suite.steps)

    def command(self) -> list[str]:
        """The command that runs or resumes it, as the folder is now."""
        suite = SUITES[self.suite]
        if self.seed is not None:
            return [sys.executable, __file__, "sb3", "--algo", self.config.removeprefix("sb3-"), "--env", suite.env,
                    "--seed", str(self.seed), "--steps",
                    str(suite.steps), "--eval-every", str(suite.eval_every), "--eval-episodes",
                    str(suite.eval_episodes), "--start-steps", str(suite.start_steps), "--run-dir", str(self.run_dir)]
        mdcsan = str(Path(sys.executable).with_name("mdcsan"))
        if (self.run_dir / "checkpoint.pt").is_file():
            return [mdcsan, "train", "--resume", str(self.run_dir), "--no-progress"]
        return [mdcsan, "train", "--env", suite.env, "--seeds", *map(str, suite.seeds), "--total-steps",
                str(suite.steps), "--eval-every", str(suite.eval_every), "--eval-episodes", str(suite.eval_episodes),
                "--start-steps", str(suite.start_steps), "--no-progress", "--force", "--run-dir", str(self.run_dir),
                *suite.speed, *suite.configs[self.config]]


def jobs(name: str, root: Path, only: list[str] | None) -> list[Job]:
    """Every unfinished run of suite ``name`` under ``root / name``, in the suite's order,
    Stable-Baselines3's seeds interleaved with ours so that both kinds finish early."""
    suite = SUITES[name]
    ours: list[Job] = []
    sb3: list[Job] = []
    for config in suite.configs:
        if only and config not in only:
            continue
        if config.startswith("sb3-"):
            sb3 += [Job(name, config, root / name / f"{config}_seed{s}", s) for s in suite.seeds]
        else:
            ours.append(Job(name, config, root / name / config))
    order = []
    while ours or sb3:
        for queue in (ours, sb3):
            if queue:
                order.append(queue.pop(0))
    return [job for job in order if not job.done()]


def claim(lock: Path) -> IO[str] | None:
    """An exclusive lock on ``lock`` (held while the returned file is open), or None when another
    runner holds it: two runners of the same suites share the work without running a job twice."""
    f = open(lock, "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        return None
    return f


def run_suites(names: list[str], root: Path, n_jobs: int, only: list[str] | None) -> int:
    """Run the unfinished jobs of the suites in order, ``n_jobs`` at a time, skipping those
    another runner is running."""
    todo = []
    for name in names:
        (root / name / "logs").mkdir(parents=True, exist_ok=True)
        found = jobs(name, root, only)
        print(f"{name}: {len(found)} runs to do in {root / name}", flush=True)
        todo += found
    print(f"{n_jobs} at a time", flush=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    running: dict[subprocess.Popen, tuple[str, float, IO[str], str]] = {}  # job, start time, lock, log
    failed = []

    def stop(signum: int, frame) -> None:
        todo.clear()  # start nothing more
        for proc in running:
            proc.send_signal(signal.SIGTERM)  # ours checkpoint and exit; an SB3 seed starts again later

    signal.signal(signal.SIGTERM, stop)
    try:
        while todo or running:
            while todo and len(running) < n_jobs:
                job = todo.pop(0)
                lock = claim(root / job.suite / "logs" / f"{job.name}.lock")
                if lock is None:
                    continue
                if job.done():  # by another runner since this one looked
                    lock.close()
                    continue
                log = open(root / job.suite / "logs" / f"{job.name}.txt", "a")
                proc = subprocess.Popen(job.command(), stdout=log, stderr=subprocess.STDOUT, env=env)
                label = f"{job.suite}/{job.name}"
                running[proc] = (label, time.time(), lock, log.name)
                print(f"  started {label}", flush=True)
            time.sleep(2)
            for proc in [p for p in running if p.poll() is not None]:
                job, t0, lock, log_path = running.pop(proc)
                lock.close()
                status = "finished" if proc.returncode == 0 else f"failed (exit {proc.returncode}, see {log_path})"
                if proc.returncode != 0:
                    failed.append(job)
                print(f"  {job} {status} after {(time.time() - t0) / 60:.1f} min", flush=True)
    except KeyboardInterrupt:
        stop(signal.SIGINT, None)
        for proc in running:
            proc.wait()
        print("stopped; run the same command again to continue", file=sys.stderr)
        return 130
    return 1 if failed else 0


def sb3_model(algo: str, env, seed: int, start_steps: int, buffer_size: int | None = None):
    """Stable-Baselines3's ``algo`` (td3, sac, ddpg) on ``env`` with :data:`SB3_HYPER`, uniform
    random actions and no update for the first ``start_steps`` steps (``learning_starts``)."""
    import numpy as np
    from stable_baselines3 import DDPG, SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    common, own = SB3_HYPER["common"], SB3_HYPER[algo]
    act_dim = env.action_space.shape[0]
    kwargs = {"learning_rate": common["learning_rate"], "buffer_size": buffer_size or common["buffer_size"],
              "learning_starts": start_steps, "batch_size": common["batch_size"], "tau": common["tau"],
              "gamma": common["gamma"], "train_freq": common["train_freq"], "gradient_steps": common["gradient_steps"],
              "policy_kwargs": {"net_arch": common["net_arch"]}, "seed": seed, "device": "cpu"}
    if "action_noise_std" in own:
        kwargs["action_noise"] = NormalActionNoise(np.zeros(act_dim), own["action_noise_std"] * np.ones(act_dim))
    if algo == "td3":
        kwargs.update(policy_delay=own["policy_delay"], target_policy_noise=own["target_policy_noise"],
                      target_noise_clip=own["target_noise_clip"])
    if algo == "sac":
        kwargs.update(ent_coef=own["ent_coef"], target_entropy=own["target_entropy"])
    return {"td3": TD3, "sac": SAC, "ddpg": DDPG}[algo]("MlpPolicy", env, **kwargs)


def sb3_run(algo: str, env_id: str, seed: int, steps: int, eval_every: int, eval_episodes: int, start_steps: int,
            run_dir: Path) -> None:
    """One Stable-Baselines3 seed of ``algo`` with :data:`SB3_HYPER`, as a run folder of ours."""
    import numpy as np
    import stable_baselines3
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from mdcsan.envs import make_env
    from mdcsan.evaluate import Evaluator, summarize
    from mdcsan.runs import EVAL_FIELDS, CsvLog, typed_command, versions, write_json

    torch.set_num_threads(1)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    hyper = {**SB3_HYPER["common"], "learning_starts": start_steps, **SB3_HYPER[algo]}
    write_json(run_dir / "config.json", {
        "env": env_id, "actor": f"sb3-{algo}", "seeds": [seed], "total_steps": steps, "eval_every": eval_every,
        "eval_episodes": eval_episodes, "start_steps": start_steps, "implementation": "stable-baselines3",
        "sb3": hyper, "versions": {**versions(), "stable_baselines3": stable_baselines3.__version__},
        "command": ["benchmarks/learning.py", *typed_command(sys.argv, run_dir)[1:]]})
    env = make_env(env_id)
    evaluator = Evaluator(env_id, 1, eval_episodes)
    log = CsvLog(run_dir / "evaluations.csv", EVAL_FIELDS)
    log.create()
    t0 = time.perf_counter()

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % eval_every == 0:
                res = summarize(evaluator.run(lambda obs, active: np.stack(
                    [self.model.predict(obs[0], deterministic=True)[0]])))
                log.write([{"seed": seed, "step": self.num_timesteps, "return_mean": float(res["return_mean"][0]),
                            "return_std": float(res["return_std"][0]), "length_mean": float(res["length_mean"][0]),
                            "wall_s": round(time.perf_counter() - t0, 3)}])
            return True

    model = sb3_model(algo, env, seed, start_steps)
    model.learn(steps, callback=Evaluate())
    evaluator.close()


def publish(name: str, root: Path, out: Path) -> None:
    suite = SUITES[name]
    for run_dir in sorted(p for p in (root / name).iterdir() if (p / "config.json").is_file()):
        cfg = read_json(run_dir / "config.json")
        if not finished(run_dir, tuple(cfg.get("seeds", suite.seeds)), suite.steps):
            print(f"  {run_dir.name}: not finished, left out")
            continue
        copy_published(run_dir, out / name / run_dir.name)


def publish_runs(run_dirs: list[Path], out: Path) -> None:
    """`publish` for any `mdcsan train` or `mdcsan experiment` run folders: each one whose seeds
    all reached its `total_steps` goes to `out / NAME`."""
    for run_dir in run_dirs:
        cfg = read_json(run_dir / "config.json")
        if not cfg or not finished(run_dir, tuple(cfg["seeds"]), cfg["total_steps"]):
            print(f"  {run_dir}: not a finished run, left out")
            continue
        copy_published(run_dir, out / run_dir.name)


def copy_published(run_dir: Path, dest: Path) -> None:
    """Copy a run folder's :data:`PUBLISHED` files and its policies (``policies/seed_K.pt``) into ``dest``."""
    dest.mkdir(parents=True, exist_ok=True)
    for f in PUBLISHED:
        if (run_dir / f).is_file():
            shutil.copy2(run_dir / f, dest / f)
    policies = sorted((run_dir / "policies").glob("seed_*.pt"))
    if policies:
        (dest / "policies").mkdir(exist_ok=True)
    for policy in policies:
        shutil.copy2(policy, dest / "policies" / policy.name)
    print(f"  {run_dir.name} -> {dest} ({len(policies)} policies)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("run", help="run (or resume) the suites' unfinished runs, in order")
    r.add_argument("suites", nargs="+", choices=SUITES)
    r.add_argument("--runs", type=Path, required=True, help="folder of the run folders (beside the checkout)")
    r.add_argument("--jobs", type=int, default=2, help="processes side by side, one thread each (default 2)")
    r.add_argument("--only", nargs="+", metavar="NAME", help="only these configurations")
    pub = sub.add_parser("publish", help="copy finished runs' CSVs, config.json and final policies for committing")
    pub.add_argument("suite", choices=SUITES)
    pub.add_argument("--runs", type=Path, required=True)
    pub.add_argument("--out", type=Path, required=True)
    pr = sub.add_parser("publish-runs", help="the same for any finished run folders (e.g. an experiment grid's)")
    pr.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    pr.add_argument("--out", type=Path, required=True)
    s = sub.add_parser("sb3", help="one Stable-Baselines3 TD3, SAC or DDPG seed (what `run` starts)")
    s.add_argument("--algo", choices=[k for k in SB3_HYPER if k != "common"], default="td3")
    s.add_argument("--env", required=True)
    s.add_argument("--seed", type=int, required=True)
    s.add_argument("--steps", type=int, required=True)
    s.add_argument("--eval-every", type=int, required=True)
    s.add_argument("--eval-episodes", type=int, required=True)
    s.add_argument("--start-steps", type=int, required=True)
    s.add_argument("--run-dir", type=Path, required=True)
    args = p.parse_args()
    if args.what == "run":
        return run_suites(args.suites, args.runs, args.jobs, args.only)
    if args.what == "publish":
        publish(args.suite, args.runs, args.out)
        return 0
    if args.what == "publish-runs":
        publish_runs(args.run_dirs, args.out)
        return 0
    sb3_run(args.algo, args.env, args.seed, args.steps, args.eval_every, args.eval_episodes, args.start_steps,
            args.run_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
