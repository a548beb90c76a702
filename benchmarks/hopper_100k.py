"""Learning curves of the TD3 issue: dan and mdc-san (ours) against Stable-Baselines3's TD3 with the
same hyperparameters, on Hopper-v5, 2 seeds, 100k steps, evaluation every 5k steps over 10 episodes.

    python benchmarks/hopper_100k.py ours dan      results/hopper_100k/dan
    python benchmarks/hopper_100k.py ours mdc-san  results/hopper_100k/mdc-san
    python benchmarks/hopper_100k.py ours mdc-san  results/hopper_100k/mdc-san-bf16 bf16-mixed
    python benchmarks/hopper_100k.py ours dan      results/hopper_100k/dan-bf16 bf16-mixed
    python benchmarks/hopper_100k.py sb3 SEED      results/hopper_100k/sb3-td3
    python benchmarks/hopper_100k.py plot          results/hopper_100k   (every folder in it)

Each of ours is one `mdcsan train` run (both seeds in one process); SB3 runs one seed per process.
Ours evaluates with episode k reset with seed k; SB3's evaluation uses the same protocol through
the same `mdcsan.evaluate.Evaluator` on its deterministic policy. Only CSVs and the figure are kept.
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

import numpy as np
import torch

STEPS, EVAL_EVERY, EPISODES, START = 100_000, 5_000, 10, 10_000


def ours(actor: str, out: Path, precision: str = "fp32") -> None:
    from mdcsan.train import TrainConfig, prepare_run

    cfg = TrainConfig(env="Hopper-v5", actor=actor, seeds=[0, 1], total_steps=STEPS, eval_every=EVAL_EVERY,
                      eval_episodes=EPISODES, start_steps=START, progress=False, precision=precision)
    resume = (out / "checkpoint.pt").exists()
    trainer = prepare_run(cfg, out, resume=resume, force=not resume)  # compiled: STEPS >= AUTO_FUSE_STEPS
    try:
        trainer.train()
    finally:
        trainer.close()


def sb3(seed: int, out: Path) -> None:
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    from mdcsan.envs import make_env
    from mdcsan.evaluate import Evaluator, summarize

    out.mkdir(parents=True, exist_ok=True)
    env = make_env("Hopper-v5")
    evaluator = Evaluator("Hopper-v5", 1, EPISODES)
    path = out / f"evaluations_seed{seed}.csv"
    with open(path, "w", newline="") as f:
        csv.writer(f).writerow(["seed", "step", "return_mean", "return_std", "length_mean", "wall_s"])
    t0 = time.perf_counter()

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % EVAL_EVERY == 0:
                res = summarize(evaluator.run(lambda obs, active: np.stack(
                    [self.model.predict(obs[0], deterministic=True)[0]])))
                with open(path, "a", newline="") as f:
                    csv.writer(f).writerow([seed, self.num_timesteps, res["return_mean"][0], res["return_std"][0],
                                            res["length_mean"][0], round(time.perf_counter() - t0, 3)])
            return True

    act_dim = env.action_space.shape[0]
    model = TD3("MlpPolicy", env, learning_rate=1e-3, buffer_size=1_000_000, learning_starts=START, batch_size=100,
                tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, policy_delay=2, target_policy_noise=0.2,
                target_noise_clip=0.5, action_noise=NormalActionNoise(np.zeros(act_dim), 0.1 * np.ones(act_dim)),
                policy_kwargs={"net_arch": [256, 256]}, seed=seed, device="cpu")
    model.learn(STEPS, callback=Evaluate())


def plot(root: Path) -> None:
    from matplotlib.figure import Figure

    curves = {}
    for name in sorted(d.name for d in root.iterdir() if d.is_dir()):
        files = sorted((root / name).glob("evaluations*.csv"))
        rows = [r for f in files for r in csv.DictReader(open(f))]
        if not rows:
            continue
        steps = sorted({int(r["step"]) for r in rows})
        by_step = [[float(r["return_mean"]) for r in rows if int(r["step"]) == s] for s in steps]
        # per seed: the mean return over the evaluations after the random-action phase (a curve's
        # area, far less noisy than one evaluation point)
        areas = {seed: np.mean([float(r["return_mean"]) for r in rows if r["seed"] == seed and int(r["step"]) > START])
                 for seed in sorted({r["seed"] for r in rows})}
        curves[name] = (np.array(steps), np.array([np.mean(v) for v in by_step]),
                        np.array([np.std(v) for v in by_step]), len(areas), areas)
    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.subplots()
    for name, (x, m, s, n, _) in curves.items():
        ax.plot(x, m, label=f"{name} ({n} seeds)")
        ax.fill_between(x, m - s / 2, m + s / 2, alpha=0.2)
    ax.set(xlabel="environment steps", ylabel="evaluation return (10 episodes)",
           title="Hopper-v5 TD3, mdcsan and Stable-Baselines3 (band: half a std)")
    ax.legend(fontsize="small")
    fig.savefig(root / "hopper_100k.png", dpi=120)
    with open(root / "summary.md", "w") as f:
        f.write("| actor | seeds | final return (mean over seeds) | best seed-averaged return "
                f"| mean return after step {START}, per seed |\n|---|---|---|---|---|\n")
        for name, (x, m, s, n, areas) in curves.items():
            per_seed = ", ".join(f"{v:.0f}" for v in areas.values())
            f.write(f"| {name} | {n} | {m[-1]:.0f} at {x[-1]} | {m.max():.0f} at {x[m.argmax()]} | {per_seed} |\n")


if __name__ == "__main__":
    torch.set_num_threads(1)
    what = sys.argv[1]
    if what == "ours":
        ours(sys.argv[2], Path(sys.argv[3]), *sys.argv[4:5])
    elif what == "sb3":
        sb3(int(sys.argv[2]), Path(sys.argv[3]))
    else:
        plot(Path(sys.argv[2]))
