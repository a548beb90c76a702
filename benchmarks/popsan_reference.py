"""PopSAN's own TD3 (combra-lab/pop-spiking-deep-rl, unmodified) on a Gymnasium task, as a run folder
of ours, so that `mdcsan report` draws it beside our lif-san runs.

    git clone https://github.com/combra-lab/pop-spiking-deep-rl ../pop-spiking-deep-rl
    python benchmarks/popsan_reference.py train --popsan-repo ../pop-spiking-deep-rl --env Hopper-v5 \\
        --seed 0 --coding det --epochs 10 --out ../learning-runs/popsan-ref/popsan-det_seed0
    python benchmarks/popsan_reference.py evaluate ../learning-runs/popsan-ref/popsan-det_seed0

`train` runs `popsan_drl/popsan_td3/td3_cuda_norm.py`'s `spike_td3` in this process with its
defaults (update after 1000 steps, 50 updates every 50 steps, observation statistics merged every
50 steps, clipped normalisation, actor lr 1e-4) and its Hopper settings (10 neurons per population,
std sqrt(0.15), T = 5, hidden 256 x 256), on the CPU, saving the actor after every epoch of 10k
steps. Its own gym calls go through an old-API adapter over Gymnasium (``reset`` returns the
observation, ``step`` four values, ``done`` = terminated or truncated, the first reset seeded);
its TensorBoard writer is replaced by one that writes nothing. `--coding` picks its encoder:
``det`` (deterministic, what it uses on HalfCheetah and Ant, and on any task name it does not
know) or ``poi`` (Poisson, what it uses on Hopper-v3 and Walker2d-v3).

`evaluate` imports each saved epoch with `mdcsan import-popsan --coding pop-det|pop-poi` (the
encoder it was trained with) and evaluates it with our protocol
(10 noise-free episodes, episode k reset with seed k), writing ``evaluations.csv`` and
``config.json`` (actor ``popsan-ref``): PopSAN's own test returns, from unseeded episodes, are kept
in ``popsan_log.txt`` only.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import types
from pathlib import Path

import gymnasium
import numpy as np

from mdcsan.evaluate import Evaluator, policies_act, summarize
from mdcsan.popsan_import import import_popsan
from mdcsan.runs import EVAL_FIELDS, CsvLog, load_policy, typed_command, versions, write_json

EPOCH_STEPS = 10_000
MODEL = re.compile(r"model(\d+)_e(\d+)\.pt")


class OldGymEnv:
    """A Gymnasium task behind the gym API PopSAN's code calls: ``reset() -> obs``,
    ``step(a) -> (obs, reward, done, info)``; the first reset is seeded with ``seed``."""

    def __init__(self, env_id: str, seed: int) -> None:
        self.env = gymnasium.make(env_id)
        self.observation_space, self.action_space = self.env.observation_space, self.env.action_space
        self.action_space.seed(seed)
        self.seed: int | None = seed

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=self.seed)
        self.seed = None
        return obs

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(np.reshape(action, self.action_space.shape))
        return obs, float(reward), terminated or truncated, info


class SilentWriter:
    """Stands in for ``torch.utils.tensorboard.SummaryWriter``: writes nothing."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        pass

    def add_scalar(self, *args: object, **kwargs: object) -> None:
        pass


def train(repo: Path, env_id: str, seed: int, coding: str, epochs: int, out: Path) -> None:
    """Run PopSAN's ``spike_td3`` for ``epochs`` epochs; its files go to ``out/popsan``."""
    import torch

    torch.set_num_threads(1)
    sys.modules["torch.utils.tensorboard"] = types.SimpleNamespace(SummaryWriter=SilentWriter)  # type: ignore[assignment]
    sys.modules["gym"] = types.SimpleNamespace(make=lambda name: OldGymEnv(name, seed))  # type: ignore[assignment]
    sys.path.insert(0, str(repo.resolve()))
    from popsan_drl.popsan_td3.td3_cuda_norm import SpikeActorDeepCritic, spike_td3

    commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
    work = out / "popsan"
    work.mkdir(parents=True, exist_ok=True)
    write_json(out / "config.json", reference_record(env_id, seed, coding, epochs, commit.strip(), out))
    kwargs = dict(hidden_sizes=[256, 256], encoder_pop_dim=10, decoder_pop_dim=10, mean_range=(-3, 3),
                  std=math.sqrt(0.15), spike_ts=5, device=torch.device("cpu"), use_poisson=coding == "poi")
    os.chdir(work)
    with open("popsan_log.txt", "a") as log, contextlib.redirect_stdout(log):
        spike_td3(lambda: sys.modules["gym"].make(env_id), actor_critic=SpikeActorDeepCritic, ac_kwargs=kwargs,
                  popsan_lr=1e-4, gamma=0.99, seed=seed, epochs=epochs, norm_clip_limit=3.0,
                  tb_comment=f"{env_id}-{coding}", model_idx=seed, use_cuda=False, save_freq=1)


def reference_record(env_id: str, seed: int, coding: str, epochs: int, commit: str, out: Path) -> dict:
    """config.json of the reference run in ``out``: enough for `mdcsan report` (env, actor, seeds,
    start steps), and the command as typed in the runs folder (`mdcsan.runs.typed_command`)."""
    return {"env": env_id, "actor": "popsan-ref", "seeds": [seed], "total_steps": epochs * EPOCH_STEPS,
            "eval_every": EPOCH_STEPS, "eval_episodes": 10, "start_steps": 10_000, "coding": coding,
            "actor_options": {"coding": f"pop-{coding}"},  # tells the two encoders apart in `mdcsan report`
            "implementation": "combra-lab/pop-spiking-deep-rl popsan_td3/td3_cuda_norm.py", "popsan_commit": commit,
            "versions": versions(), "command": typed_command(sys.argv, out)}


def evaluate(run: Path, episodes: int) -> None:
    """Evaluate every saved epoch of ``run/popsan`` with our protocol into ``run/evaluations.csv``."""
    record = json.loads((run / "config.json").read_text())
    models = sorted((int(m.group(2)), p) for p in (run / "popsan").rglob("model*_e*.pt")
                    if (m := MODEL.fullmatch(p.name)))
    log = CsvLog(run / "evaluations.csv", EVAL_FIELDS)
    if log.path.exists():
        log.path.unlink()
    log.create()
    for epoch, model in models:
        with tempfile.TemporaryDirectory() as tmp:
            imported = import_popsan(model, model.with_name(model.stem + "_mean_var.p"), record["env"], Path(tmp) / "r",
                                     coding=f"pop-{record['coding']}")
            policy = load_policy(imported, 0)
            res = summarize(Evaluator(record["env"], 1, episodes).run(policies_act([policy])))
        row = {"seed": record["seeds"][0], "step": epoch * EPOCH_STEPS, "return_mean": float(res["return_mean"][0]),
               "return_std": float(res["return_std"][0]), "length_mean": float(res["length_mean"][0]), "wall_s": ""}
        log.write([row])
        print(f"epoch {epoch}: {row['return_mean']:.1f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    t = sub.add_parser("train", help="run PopSAN's TD3")
    t.add_argument("--popsan-repo", type=Path, required=True, help="a clone of combra-lab/pop-spiking-deep-rl")
    t.add_argument("--env", default="Hopper-v5")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--coding", choices=("det", "poi"), required=True)
    t.add_argument("--epochs", type=int, default=10, help="epochs of 10k steps (default 10)")
    t.add_argument("--out", type=Path, required=True, help="the run folder to write")
    e = sub.add_parser("evaluate", help="evaluate the saved epochs with our protocol")
    e.add_argument("run", type=Path)
    e.add_argument("--episodes", type=int, default=10)
    args = p.parse_args()
    if args.what == "train":
        train(args.popsan_repo, args.env, args.seed, args.coding, args.epochs, args.out.resolve())
    else:
        evaluate(args.run, args.episodes)


if __name__ == "__main__":
    main()
