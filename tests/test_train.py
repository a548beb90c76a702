"""End-to-end training runs on real MuJoCo and classic-control tasks, through the command line."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mdcsan
from mdcsan.cli import main
from mdcsan.envs import make_env
from mdcsan.runs import typed_command

SHORT = ["--total-steps", "240", "--eval-every", "120", "--eval-episodes", "2", "--start-steps", "80",
         "--batch-size", "32", "--buffer-size", "2000", "--log-every", "60", "--no-progress"]


def train(tmp_path, name, *extra):
    run_dir = tmp_path / name
    assert main(["train", "--run-dir", str(run_dir), *SHORT, *extra]) == 0
    return run_dir


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def strip(rs):
    """CSV rows without their wall-clock column, which differs between identical runs."""
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Pendulum-v1"])
@pytest.mark.parametrize("actor", ["mdc-san", "lif-san", "pop-dan", "dan"])
def test_short_run_writes_complete_folder(tmp_path, capsys, env_id, actor):
    run_dir = train(tmp_path, f"{env_id}-{actor}", "--env", env_id, "--actor", actor, "--seeds", "3", "5")
    for name in ("config.json", "evaluations.csv", "progress.csv", "firing_rates.csv", "checkpoint.pt", "log.txt",
                 "policies/seed_3.pt", "policies/seed_5.pt"):
        assert (run_dir / name).exists(), name
    assert not (run_dir / "thetas.csv").exists(), "only learnable dynamic neurons log their parameters"
    config = json.loads((run_dir / "config.json").read_text())
    assert config["env"] == env_id and config["actor"] == actor and config["seeds"] == [3, 5]
    assert {"torch", "gymnasium", "mujoco", "mdcsan"} <= set(config["versions"])
    evals = rows(run_dir / "evaluations.csv")
    assert list(evals[0]) == ["seed", "step", "return_mean", "return_std", "length_mean", "wall_s"]
    assert [(r["seed"], r["step"]) for r in evals] == [("3", "120"), ("5", "120"), ("3", "240"), ("5", "240")]
    progress = rows(run_dir / "progress.csv")
    assert len(progress) == 8 and all(np.isfinite(float(r["critic_loss"])) for r in progress[2:])
    rates = rows(run_dir / "firing_rates.csv")
    if actor in ("mdc-san", "lif-san"):
        assert {r["layer"] for r in rates} == {"hidden1", "hidden2", "output"}
        assert all(0 <= float(r["rate"]) <= 1 for r in rates)
        assert progress[-1]["fr_output"] != ""
    else:
        assert rates == []

    capsys.readouterr()
    assert main(["eval", str(run_dir), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "return_mean" in out and out.count("\n") == 5
    assert out.endswith("lengths as evaluations.csv at step 240, to the bit\n")
    policy = mdcsan.load_policy(run_dir, seed=5)
    env = make_env(env_id)
    obs, _ = env.reset(seed=0)
    a = policy.act(obs)
    assert a.shape == env.action_space.shape
    assert np.all(a >= env.action_space.low) and np.all(a <= env.action_space.high)
    assert policy.act(np.stack([obs, obs])).shape == (2, *env.action_space.shape)
    # the saved policy is the one evaluated at the last step, and `eval` evaluates it as training did
    # (both seeds in one batch, the run's normalisation): the CSV's numbers to the bit
    saved = [float(r[k]) for r in evals if r["step"] == "240" for k in ("return_mean", "return_std", "length_mean")]
    again = mdcsan.evaluate.evaluate_run(run_dir)
    assert [again[s][k] for s in (3, 5) for k in ("return_mean", "return_std", "length_mean")] == saved
    # each policy file says which evaluation it is; a folder cut before it says so rather than compare
    assert policy.step == 240
    lines = (run_dir / "evaluations.csv").read_text().splitlines()
    (run_dir / "evaluations.csv").write_text("\n".join(line for line in lines if line.split(",")[1] != "240") + "\n")
    assert main(["eval", str(run_dir), "--episodes", "2"]) == 0
    assert capsys.readouterr().out.endswith("has no row for the policies of seeds 3 (step 240), 5 (step 240)\n")


def test_same_command_twice_gives_identical_evaluations(tmp_path):
    args = ["--env", "Hopper-v5", "--actor", "mdc-san", "--seeds", "0", "1"]
    a = rows(train(tmp_path, "a", *args) / "evaluations.csv")
    b = rows(train(tmp_path, "b", *args) / "evaluations.csv")

    assert strip(a) == strip(b)


def test_seed_in_a_group_starts_like_its_own_run(tmp_path):
    import torch

    from mdcsan.actors import make_actor

    one = make_actor("mdc-san", 11, 3, seeds=(1,))
    two = make_actor("mdc-san", 11, 3, seeds=(0, 1))
    assert all(torch.equal(p[0], q[1]) for p, q in zip(one.parameters(), two.parameters(), strict=True))


def test_existing_folder_needs_resume_or_force(tmp_path, capsys):
    run_dir = train(tmp_path, "r", "--env", "Pendulum-v1", "--actor", "dan")
    assert main(["train", "--run-dir", str(run_dir), *SHORT, "--env", "Pendulum-v1", "--actor", "dan"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["train", "--run-dir", str(run_dir), *SHORT, "--env", "Pendulum-v1", "--actor", "dan",
                 "--force"]) == 0


def test_resume_extends_a_finished_run_and_keeps_the_command_that_started_it(tmp_path, monkeypatch):
    """config.json keeps the command that made the run and adds each resuming command after it,
    each as typed in the runs folder (the run folder by its name there)."""
    run_dir = tmp_path / "r"

    def typed(command):
        return ["mdcsan", *("r" if arg == str(run_dir) else arg for arg in command)]

    first = ["train", "--run-dir", str(run_dir), *SHORT, "--env", "Pendulum-v1", "--actor", "dan"]
    monkeypatch.setattr(sys, "argv", ["mdcsan", *first])
    assert main(first) == 0
    record = json.loads((run_dir / "config.json").read_text())
    assert (record["command"], record["resume_commands"]) == (typed(first), [])
    later = [["train", "--resume", str(run_dir), "--total-steps", str(n), "--no-progress"] for n in (360, 480)]
    for command in later:
        monkeypatch.setattr(sys, "argv", ["mdcsan", *command])
        assert main(command) == 0
    steps = [r["step"] for r in rows(run_dir / "evaluations.csv")]
    assert steps == ["120", "240", "360", "480"]
    record = json.loads((run_dir / "config.json").read_text())
    assert record["command"] == typed(first)
    assert record["resume_commands"] == [typed(c) for c in later]


def test_the_recorded_command_holds_no_path_of_the_machine(tmp_path, monkeypatch):
    """A command is recorded as typed in the runs folder: the program as ``mdcsan`` however it was
    started, the run folder by its name there, whether given absolute or from another folder."""
    runs = tmp_path / "runs"
    run_dir = runs / "hopper"
    run_dir.mkdir(parents=True)
    (runs / "theta.json").write_text("{}")
    (tmp_path / "elsewhere.json").write_text("{}")
    monkeypatch.chdir(tmp_path)
    venv_script = str(tmp_path / "venv" / "bin" / "mdcsan")
    module_file = str(Path(mdcsan.__file__).parent / "cli.py")
    for program in (venv_script, module_file, "mdcsan"):
        argv = [program, "train", "--run-dir", "runs/hopper", "--seeds", "0", "--dn-theta=runs/theta.json",
                "--env", "hopper"]
        assert typed_command(argv, run_dir) == ["mdcsan", "train", "--run-dir", "hopper", "--seeds", "0",
                                                "--dn-theta=theta.json", "--env", "hopper"]
    outside = str(tmp_path / "elsewhere.json")
    assert typed_command(["/usr/bin/python3", "--resume", str(run_dir), outside, str(runs)], run_dir) == \
        ["python3", "--resume", "hopper", outside, "."]
    assert typed_command(["benchmarks/learning.py", "x"], run_dir) == ["benchmarks/learning.py", "x"]


def test_help_and_bad_input_from_the_shell(tmp_path):
    out = subprocess.run([sys.executable, "-m", "mdcsan.cli", "train", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--eval-every" in out.stdout and "--resume" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "mdcsan.cli", "train", "--env", "Hopper-v3", "--run-dir",
                          str(tmp_path / "x"), "--total-steps", "100", "--eval-every", "50", "--start-steps", "50"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "Hopper-v5" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.slow
def test_dan_learns_pendulum(tmp_path):
    """The learning check of the TD3 issue: dan on Pendulum-v1 reaches a mean evaluation return of at
    least -300 within 20k steps, for each of 2 seeds, with the compiled update (``--fused``, the
    default for long runs). The run is trained in stretches of 4k steps, each a ``--resume`` of the
    last (exact: tests/test_resume.py), and stops at the first stretch after which both seeds have
    reached -300: the evaluations up to there are those of one 20k-step run, so the verdict is too."""
    run_dir = tmp_path / "pendulum"
    first = ["train", "--env", "Pendulum-v1", "--actor", "dan", "--seeds", "0", "1", "--total-steps", "4000",
             "--eval-every", "2000", "--eval-episodes", "5", "--start-steps", "1000", "--fused",
             "--run-dir", str(run_dir), "--no-progress"]
    best: dict[str, float] = {}
    for total in range(4000, 20001, 4000):
        command = first if total == 4000 else ["train", "--resume", str(run_dir), "--total-steps", str(total)]
        assert main(command) == 0
        for r in rows(run_dir / "evaluations.csv"):
            best[r["seed"]] = max(best.get(r["seed"], -np.inf), float(r["return_mean"]))
        if set(best) == {"0", "1"} and all(v >= -300 for v in best.values()):
            break
    assert set(best) == {"0", "1"}
    assert all(v >= -300 for v in best.values()), best


def test_training_flushes_subnormal_floats(tmp_path):
    """Training runs with subnormal floats flushed to zero (they made Adam's step 10x slower on
    parameters whose gradient is zero)."""
    import torch

    from mdcsan.config import TrainConfig
    from mdcsan.train import prepare_run

    trainer = prepare_run(TrainConfig(env="Pendulum-v1", actor="dan", total_steps=10, eval_every=10,
                                      start_steps=5, batch_size=4, progress=False), tmp_path / "r")
    try:
        tiny = torch.tensor([1e-39], dtype=torch.float32)
        assert float(tiny * 1.0) == 0.0
    finally:
        trainer.close()


def test_a_pop_dan_run_recorded_before_pop_output_was_an_option_stays_linear(tmp_path):
    """Pop-DAN's output units became an option (default relu) after runs with linear ones were
    published: a run folder whose records lack pop_output loads its policies, resumes and is
    labelled in reports as the linear Pop-DAN it trained, and a new run records relu."""
    import torch

    from mdcsan.analysis.report import load_run
    from mdcsan.config import read_config

    new = train(tmp_path, "new", "--env", "Pendulum-v1", "--actor", "pop-dan", "--seeds", "0")
    assert json.loads((new / "config.json").read_text())["actor_options"]["pop_output"] == "relu"
    assert load_run(new).configuration == "pop-dan"
    old = train(tmp_path, "old", "--env", "Pendulum-v1", "--actor", "pop-dan", "--seeds", "0", "--pop-output", "linear")
    expected = mdcsan.load_policy(old, seed=0)
    record = json.loads((old / "config.json").read_text())
    del record["pop_output"], record["actor_options"]["pop_output"]
    (old / "config.json").write_text(json.dumps(record))
    policy_file = old / "policies" / "seed_0.pt"
    data = torch.load(policy_file, weights_only=True)
    del data["actor_config"]["options"]["pop_output"]
    torch.save(data, policy_file)
    policy = mdcsan.load_policy(old, seed=0)
    assert policy.actor.options["pop_output"] == "linear"
    obs = np.linspace(-1, 1, 3, dtype=np.float32)
    assert np.array_equal(policy.act(obs), expected.act(obs))
    assert read_config(old).pop_output == "linear"
    assert load_run(old).configuration == "pop-dan (pop_output=linear)"
    assert main(["train", "--resume", str(old), "--total-steps", "360", "--no-progress"]) == 0
    assert json.loads((old / "config.json").read_text())["actor_options"]["pop_output"] == "linear"


def test_training_from_python_takes_the_clis_settings_and_checks(tmp_path):
    """mdcsan.train_run: a TrainConfig and/or keywords (the flags' names), the same defaults and
    checks as `mdcsan train`; it returns the run folder, resumes it, and refuses what the CLI does."""
    from mdcsan.config import TrainConfig

    base = TrainConfig(env="Pendulum-v1", actor="dan", seeds=[0, 1], total_steps=240, eval_every=120,
                       eval_episodes=2, start_steps=80, batch_size=32, buffer_size=2000, log_every=60, progress=False)
    run = mdcsan.train_run(base, tmp_path / "api", seeds=[3])
    assert run == tmp_path / "api"
    record = json.loads((run / "config.json").read_text())
    assert (record["seeds"], record["total_steps"], record["actor"]) == ([3], 240, "dan")
    cli = train(tmp_path, "cli", "--env", "Pendulum-v1", "--actor", "dan", "--seeds", "3")

    assert strip(rows(run / "evaluations.csv")) == strip(rows(cli / "evaluations.csv"))
    assert mdcsan.train_run(resume=run, total_steps=360) == run
    assert [r["step"] for r in rows(run / "evaluations.csv")] == ["120", "240", "360"]
    with pytest.raises(mdcsan.UserError, match=r"unknown settings \['learning_rate'\]"):
        mdcsan.train_run(base, tmp_path / "x", learning_rate=1e-3)
    with pytest.raises(mdcsan.UserError, match="resume="):
        mdcsan.train_run(base, run)
    with pytest.raises(mdcsan.UserError, match="eval_every=120 is larger than total_steps=60"):
        mdcsan.train_run(base, tmp_path / "y", total_steps=60)
    with pytest.raises(mdcsan.UserError, match="not a config"):
        mdcsan.train_run(base, resume=run)


@pytest.mark.parametrize("algo, actor", [("sac", "mdc-san"), ("ddpg", "dan")])
def test_another_algorithm_is_recorded_evaluated_by_its_mean_action_and_kept_on_resume(tmp_path, capsys, monkeypatch,
                                                                                     algo, actor):
    """``--algo`` is recorded in config.json and the checkpoint (its state under its name); its
    progress rows carry its own metrics; the saved policies are the actor's deterministic (SAC:
    mean) action, which `mdcsan eval` evaluates as training did; the default folder names the
    algorithm; a resume continues it and refuses another algorithm in one line."""
    import torch

    monkeypatch.chdir(tmp_path)
    assert main(["train", *SHORT, "--env", "Pendulum-v1", "--actor", actor, "--algo", algo, "--seeds", "0", "1"]) == 0
    run_dir = tmp_path / "runs" / f"Pendulum-v1-{actor}-{algo}"
    config = json.loads((run_dir / "config.json").read_text())
    assert (config["algo"], config["log_std"]) == (algo, "spiking")
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert state["config"]["algo"] == algo and "td3" not in state
    assert state[algo]["updates"] == sum(1 for s in range(1, 241) if s > 80)
    progress = rows(run_dir / "progress.csv")
    extra = ["ent_coef", "entropy"] if algo == "sac" else []
    assert list(progress[0])[-2:] == (extra or ["act_saturated", "obs_clipped"])
    assert all(np.isfinite(float(r[k])) for r in progress[2:] for k in ["critic_loss", "actor_loss", *extra])
    saved = [float(r[k]) for r in rows(run_dir / "evaluations.csv") if r["step"] == "240"
             for k in ("return_mean", "return_std", "length_mean")]
    again = mdcsan.evaluate.evaluate_run(run_dir)
    assert [again[s][k] for s in (0, 1) for k in ("return_mean", "return_std", "length_mean")] == saved
    capsys.readouterr()
    assert main(["train", "--resume", str(run_dir), "--algo", "td3", "--total-steps", "360"]) == 2
    err = capsys.readouterr().err
    assert f"--algo (run: '{algo}', given: 'td3')" in err and err.count("\n") == 1
    assert main(["train", "--resume", str(run_dir), "--total-steps", "360", "--no-progress"]) == 0
    assert [r["step"] for r in rows(run_dir / "evaluations.csv")][-2:] == ["360", "360"]
