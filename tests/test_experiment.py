"""mdcsan experiment: the shipped grids, grid files, scaling, and real tiny grids run again,
failing, locked, and killed then restarted."""

import csv
import dataclasses
import fcntl
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time

import pytest

from mdcsan.cli import build_parser, main
from mdcsan.config import TrainConfig
from mdcsan.errors import UserError
from mdcsan.experiment import (
    claim_lock,
    expand_grid,
    load_grid,
    lock_owner,
    plan,
    run_name,
    run_state,
    scale,
    shipped_grids,
    split_seeds,
)
from mdcsan.experiment.grid import theta_id

TASKS = ["AntNoContactForces-v5", "HalfCheetah-v5", "Walker2d-v5", "Hopper-v5"]
TINY_TRAIN = """
[train]
seeds = [0]
total_steps = {total}
eval_every = 100
eval_episodes = 1
start_steps = 40
batch_size = 32
buffer_size = 1000
log_every = 50
progress = false
"""


def write_grid(tmp_path, tasks, actors, total):
    path = tmp_path / "grid.toml"
    path.write_text(f"tasks = {tasks!r}\nactors = {actors!r}\n" + TINY_TRAIN.format(total=total))
    return path


def eval_steps(run_dir):
    with open(run_dir / "evaluations.csv", newline="") as f:
        return [int(r["step"]) for r in csv.DictReader(f)]


def summary(out):
    """The summary a grid prints at its end."""
    return out[out.index("experiment summary"):]


def snapshot(run_dir):
    return {name: (run_dir / name).read_bytes() for name in ("evaluations.csv", "log.txt", "config.json")}


# ----- grids, without training ------------------------------------------------------------------
@pytest.mark.parametrize("grid, names", [
    ("paper-main", [f"{t}_{a}" for t in TASKS for a in ("dan", "pop-dan_relu", "mdc-san_pop_dn")]),
    ("paper-coding", [f"{t}_mdc-san_{c}_dn" for t in TASKS for c in ("pop", "pop-det", "pop-uni", "pop-poi", "poi")]),
    ("paper-neuron", [f"{t}_mdc-san_pop_{n}" for t in TASKS for n in ("dn", "lif")]),
    ("ilc-san", [f"{t}_{a}" for t in TASKS for a in ("lif-san_pop_lif", "mdc-san_pop_dn", "ilc-san_pop-det_lif")]),
])
def test_shipped_grids_are_the_papers_experiments(grid, names):
    configurations = expand_grid(load_grid(grid))
    assert [c.name for c in configurations] == names
    assert len(names) == {"paper-main": 12, "paper-coding": 20, "paper-neuron": 8, "ilc-san": 12}[grid]
    for c in configurations:
        cfg = c.train
        assert (cfg.seeds, cfg.total_steps, cfg.eval_every, cfg.eval_episodes, cfg.start_steps) == \
            (list(range(10)), 1_000_000, 10_000, 10, 10_000)
        assert c.name.startswith(f"{cfg.env}_{cfg.actor}")
        if cfg.actor in ("dan", "pop-dan"):
            assert cfg.coding is None and cfg.neuron is None and cfg.pop_output is None
        else:
            assert c.name.endswith(f"_{cfg.coding}_{cfg.neuron}")
    assert sorted(shipped_grids()) == ["ilc-san", "paper-coding", "paper-main", "paper-neuron"]


def test_grid_defaults_and_spiking_only_settings(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text('tasks = ["Hopper-v5"]\nactors = ["dan", "mdc-san", "lif-san"]\n'
                    '[train]\ntimesteps = 8\ngamma = 1\nseeds = [1, 2]\n')
    dan, mdc, lif = expand_grid(load_grid(path))
    assert [c.name for c in (dan, mdc, lif)] == ["Hopper-v5_dan", "Hopper-v5_mdc-san_pop_dn",
                                                 "Hopper-v5_lif-san_pop_lif"]
    assert dan.train.timesteps is None and mdc.train.timesteps == 8 and lif.train.neuron == "lif"
    assert isinstance(dan.train.gamma, float) and dan.train.seeds == [1, 2]
    dan.train.seeds.append(3)
    assert mdc.train.seeds == [1, 2], "configurations must not share mutable settings"


@pytest.mark.parametrize("text, message", [
    ('tasks = ["Hopper-v5"]\nactors = ["dan"]\nactor = "dan"', "unknown keys ['actor']"),
    ('actors = ["dan"]', "'tasks' is missing"),
    ('tasks = ["Hopper-v5"]\nactors = ["dqn"]', "unknown actors ['dqn']"),
    ('tasks = ["Hopper-v5"]\nactors = ["mdc-san"]\ncodings = ["pop", "pop"]', "lists a name twice"),
    ('tasks = ["Hopper-v5"]\nactors = ["dan"]\n[train]\ntotal_steps = "1M"', "total_steps = '1M' is not of type int"),
    ('tasks = ["Hopper-v5"]\nactors = ["dan"]\n[train]\nenv = "Ant-v5"', "'env' is set by the grid's tasks"),
    ('tasks = ["Hopper-v5"]\nactors = ["dan"]\n[train]\nlearning_rate = 1', "unknown setting 'learning_rate'"),
    ('tasks = ["Hopper-v5"]\nactors = ["dan"]\n[train]\ntotal_steps = 10', "--eval-every 10000 is larger"),
    ('tasks = ["Hopper/v5", "Hopper:v5"]\nactors = ["dan"]', "share the run folders ['Hopper-v5_dan']"),
    ('tasks = ["Hopper-v5"\n', "not valid TOML"),
])
def test_grid_mistakes_are_explained(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(UserError, match="bad") as err:
        expand_grid(load_grid(path))
    assert message in str(err.value)


def test_unknown_grid_name_lists_the_shipped_ones(tmp_path, capsys):
    assert main(["experiment", str(tmp_path / "paper-mian"), "--dry-run"]) == 2
    assert "ilc-san, paper-coding, paper-main, paper-neuron" in capsys.readouterr().err


def test_scaling_flags(tmp_path, capsys):
    full = expand_grid(load_grid("paper-main"))
    small = scale(full, total_steps=20_000, seeds=[3, 4])
    assert [c.name for c in small] == [c.name for c in full]
    assert all((c.train.total_steps, c.train.eval_every, c.train.seeds) == (20_000, 10_000, [3, 4]) for c in small)
    assert all(c.train.total_steps == 1_000_000 and c.train.seeds == list(range(10)) for c in full)
    assert {c.train.eval_every for c in scale(full, total_steps=25_000)} == {10_000}
    with pytest.raises(UserError, match="positive"):
        scale(full, total_steps=0)

    runs = tmp_path / "runs"
    assert main(["experiment", "paper-main", "--total-steps", "20000", "--seeds", "3", "4", "--runs-dir", str(runs),
                 "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.count("start a new run") == 12
    assert f"mdcsan train --run-dir {runs}/Walker2d-v5_pop-dan_relu --env Walker2d-v5 --actor pop-dan --seeds 3 4 " \
           "--total-steps 20000 --device cpu" in out
    assert not runs.exists(), "a dry run creates nothing"


def test_a_budget_that_ends_before_the_first_update_is_refused_before_anything_runs(tmp_path, capsys,
                                                                                   fresh_command):
    """The shipped grids take 10k random start steps: `--total-steps 5000` would train nothing, so
    the command refuses it in one line, in its own flag's terms, before a run folder or a process
    exists; so is a bad Ray flag, before Ray is imported."""
    with pytest.raises(UserError, match="ends AntNoContactForces-v5_dan before its first gradient update, at step "
                                        "10001"):
        scale(expand_grid(load_grid("paper-main")), total_steps=5000)
    runs = tmp_path / "runs"
    assert main(["experiment", "paper-main", "--envs", "Hopper-v5", "--total-steps", "5000", "--runs-dir",
                 str(runs)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert "--total-steps 5000 ends Hopper-v5_dan before its first gradient update" in err
    assert "give --total-steps 10001 or more, or a grid file whose [train] sets a smaller start_steps" in err
    assert not runs.exists()
    status, err, imported = fresh_command(["experiment", "paper-main", "--backend", "ray", "--cpus-per-task", "0",
                                           "--runs-dir", str(runs)], ["ray"])
    assert status == 2 and err.strip() == "mdcsan experiment: error: --cpus-per-task must be at least 1, got 0"
    assert imported == [] and not runs.exists()


def test_one_task_of_a_shipped_grid_with_envs(tmp_path, capsys):
    """`--envs` keeps the configurations of the tasks named, so one task of a grid reproduces with
    one command; a task the grid lacks is refused, listing the grid's tasks."""
    runs = tmp_path / "runs"
    assert main(["experiment", "paper-main", "--envs", "Hopper-v5", "--seeds", "0", "1", "--runs-dir", str(runs),
                 "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "experiment paper-main: 3 configurations" in out
    assert [line.split(": ")[0].split("] ")[1] for line in out.splitlines() if line.startswith("[")] == \
        ["Hopper-v5_dan", "Hopper-v5_pop-dan_relu", "Hopper-v5_mdc-san_pop_dn"]
    assert "--seeds 0 1 --total-steps 1000000" in out
    assert main(["experiment", "paper-main", "--envs", "Hopper-v5", "Swimmer-v5", "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "--envs Swimmer-v5: the grid has no such task" in err and "Walker2d-v5" in err and err.count("\n") == 1


def test_train_flags_give_back_the_configuration(tmp_path):
    """The command a job runs parses, through `mdcsan train`'s own parser, to its configuration."""
    configurations = [c for g in shipped_grids() for c in scale(expand_grid(load_grid(g)), 20_000, [2])]
    odd = dataclasses.replace(configurations[2].train, tensorboard=True, progress=False, actor_lr=3e-4, timesteps=7,
                              dn_theta="t.json", gamma=0.95)
    configurations.append(dataclasses.replace(configurations[2], train=odd))
    parser = build_parser()
    for job in plan(configurations, tmp_path):
        args = vars(parser.parse_args(["train", *job.train_args("start")]))
        assert args.pop("run_dir") == job.run_dir
        given = {k: v for k, v in args.items() if k not in ("func", "command")}
        assert TrainConfig(**given) == job.configuration.train
    assert "--resume" in plan(configurations, tmp_path)[0].train_args("resume")
    with pytest.raises(ValueError):
        plan(configurations, tmp_path)[0].train_args("skip")


# ----- real grids ---------------------------------------------------------------------------------
def test_killed_grid_restarted_runs_only_what_is_missing_and_a_rerun_skips_everything(tmp_path, capsys):
    grid = write_grid(tmp_path, ["Pendulum-v1"], ["dan", "mdc-san"], total=200)
    runs = tmp_path / "runs"
    first, second = runs / "Pendulum-v1_dan", runs / "Pendulum-v1_mdc-san_pop_dn"
    with open(tmp_path / "grid.out", "wb") as out, open(tmp_path / "grid.err", "wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "mdcsan.cli", "experiment", str(grid), "--runs-dir", str(runs)],
                                stdout=out, stderr=err)
        try:
            deadline = time.monotonic() + 240
            while not (second / "checkpoint.pt").exists():  # the first configuration is done, the second under way
                assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "grid.err").read_text()
                time.sleep(0.05)
            os.kill(proc.pid, signal.SIGTERM)
            assert proc.wait(timeout=120) == 128 + signal.SIGTERM
        finally:
            if proc.poll() is None:
                proc.kill()
    assert "ran 1, skipped 0, failed 0, interrupted 1, not run 0" in (tmp_path / "grid.out").read_text()
    configurations = expand_grid(load_grid(grid))
    assert run_state(first, configurations[0].train).action == "skip"
    assert "stopped by SIGTERM" in (second / "log.txt").read_text(), "the grid passed its signal on"
    assert eval_steps(second)[-1] < 200
    done = snapshot(first)

    assert main(["experiment", str(grid), "--runs-dir", str(runs)]) == 0
    out = capsys.readouterr().out
    assert "ran 1, skipped 1, failed 0" in out and "Pendulum-v1_dan: skipped, finished at step 200" in out
    assert snapshot(first) == done, "the finished configuration was not run again"
    assert eval_steps(second) == [100, 200]
    assert "resumed at step" in (second / "log.txt").read_text()
    both = [snapshot(first), snapshot(second)]

    assert main(["experiment", str(grid), "--runs-dir", str(runs)]) == 0
    out = summary(capsys.readouterr().out)
    assert "ran 0, skipped 2, failed 0" in out and out.count("finished at step 200") == 2
    assert [snapshot(first), snapshot(second)] == both
    assert f"mdcsan report {first} {second} --out {tmp_path}/report" in out

    # More steps resume the finished runs; other settings in the same runs folder are refused.
    longer = scale(configurations, total_steps=600)
    assert [run_state(j.run_dir, j.configuration.train).detail for j in plan(longer, runs)] == \
        ["resume from step 200 of 600"] * 2
    assert main(["experiment", str(grid), "--runs-dir", str(runs), "--total-steps", "600", "--dry-run"]) == 0
    assert f"mdcsan train --resume {first} --env Pendulum-v1 --actor dan --seeds 0 --total-steps 600 " \
           in capsys.readouterr().out
    assert main(["experiment", str(grid), "--runs-dir", str(runs), "--total-steps", "50"]) == 1
    out = summary(capsys.readouterr().out)
    assert "failed 2" in out and out.count("holds a run with other settings: eval_every (run: 100, wanted: 50)") == 2
    assert [snapshot(first), snapshot(second)] == both


def test_failing_configuration_is_reported_and_the_others_run(tmp_path, capsys):
    grid = write_grid(tmp_path, ["NoSuchTask-v0", "Pendulum-v1"], ["dan"], total=100)
    runs = tmp_path / "runs"
    assert main(["experiment", str(grid), "--runs-dir", str(runs)]) == 1
    captured = capsys.readouterr()
    out = summary(captured.out)
    assert "ran 1, skipped 0, failed 1, interrupted 0, not run 0" in out
    failed = next(line for line in out.splitlines() if "NoSuchTask-v0_dan" in line)
    assert failed.split()[0] == "failed" and "exit status 2: mdcsan train: error:" in failed
    assert "NoSuchTask" in failed
    assert "mdcsan train: error:" in captured.err, "the training's own output is passed through"
    assert eval_steps(runs / "Pendulum-v1_dan") == [100]


def test_configuration_locked_by_another_process_is_not_run(tmp_path, capsys):
    grid = write_grid(tmp_path, ["Pendulum-v1"], ["dan"], total=100)
    runs = tmp_path / "runs"
    (runs / ".locks").mkdir(parents=True)
    with open(runs / ".locks" / "Pendulum-v1_dan.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        assert main(["experiment", str(grid), "--runs-dir", str(runs)]) == 1
    assert "busy: another process is training" in capsys.readouterr().out
    assert not (runs / "Pendulum-v1_dan").exists()


def test_a_lock_names_its_holder_and_ends_with_it(tmp_path, capsys):
    """A configuration locked by another grid's process fails, naming that process (host, pid,
    since when); once the holder is killed outright, nothing is left locked."""
    grid = write_grid(tmp_path, ["Pendulum-v1"], ["dan"], total=100)
    runs = tmp_path / "runs"
    lock = plan(expand_grid(load_grid(grid)), runs)[0].lock_path
    hold = "import sys, time; from pathlib import Path; from mdcsan.experiment import claim_lock\n" \
        "print(claim_lock(Path(sys.argv[1])), flush=True); time.sleep(600)"
    holder = subprocess.Popen([sys.executable, "-c", hold, str(lock)], stdout=subprocess.PIPE, text=True)
    try:
        assert int(holder.stdout.readline()) >= 0, "the holder took the lock"
        assert claim_lock(lock) is None
        owner = lock_owner(lock)
        assert re.fullmatch(rf"{re.escape(socket.gethostname())} pid {holder.pid} since \d{{4}}-\d\d-\d\d [\d:]{{8}}",
                            owner)
        assert main(["experiment", str(grid), "--runs-dir", str(runs)]) == 1
        out = capsys.readouterr().out
        assert f"busy: another process is training {runs / 'Pendulum-v1_dan'}: {owner} holds its lock {lock}" in out
    finally:
        holder.kill()
        holder.wait()
    fd = claim_lock(lock)
    assert fd is not None and fd >= 0, "a killed holder leaves no lock behind"
    os.close(fd)
    assert not (runs / "Pendulum-v1_dan").exists()


def test_seeds_per_run_splits_configurations_into_seed_blocks(tmp_path, capsys):
    """--seeds-per-run K: each configuration trains as near-equal runs of at most K seeds, each in
    its own folder and process, every seed exactly once; the folder names its block's seeds even
    when there is one block, so that runs of a configuration's other seeds never share it."""
    full = expand_grid(load_grid("paper-main"))
    blocks = split_seeds(full, 4)
    assert len(blocks) == 3 * len(full)
    first = [c for c in blocks if c.name.startswith(full[0].name)]
    assert [(c.name.removeprefix(full[0].name), c.train.seeds) for c in first] == \
        [("_seeds0-3", [0, 1, 2, 3]), ("_seeds4-6", [4, 5, 6]), ("_seeds7-9", [7, 8, 9])]
    assert all(dataclasses.replace(c.train, seeds=full[0].train.seeds) == full[0].train for c in first)
    assert [c.name for c in split_seeds(full, 10)] == [f"{c.name}_seeds0-9" for c in full]
    assert [c.name for c in split_seeds(full, None)] == [c.name for c in full]
    core0, core1 = (split_seeds(scale(full[:1], seeds=s), 3) for s in ([0, 1, 2], [3, 4]))
    assert [c.name for c in core0 + core1] == [f"{full[0].name}_seeds0-2", f"{full[0].name}_seeds3-4"]
    names = [c.name for c in split_seeds(scale(full[:1], seeds=[3, 7]), 1)]
    assert names == [f"{full[0].name}_seed{s}" for s in (3, 7)]
    with pytest.raises(UserError, match="at least 1"):
        split_seeds(full, 0)

    runs = tmp_path / "runs"
    assert main(["experiment", "paper-main", "--total-steps", "20000", "--seeds-per-run", "5", "--runs-dir", str(runs),
                 "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "12 configurations as 24 runs" in out and out.count("start a new run") == 24
    assert f"--run-dir {runs}/Hopper-v5_dan_seeds5-9 --env Hopper-v5 --actor dan --seeds 5 6 7 8 9 " in out


def test_a_learned_theta_names_a_folder_of_its_own_by_its_values(tmp_path, monkeypatch):
    """`dn_theta` in [train] adds `_theta-ID` to the names of the configurations with dynamic
    neurons (the ones it applies to), ID from the file's four values, never its path: another file
    of the same values gives the same name, other values another; theta*'s, LIF's and the other
    actors' names do not change; a block names its seeds after it; a missing file is refused, naming
    the grid."""
    monkeypatch.chdir(tmp_path)
    for name, theta in (("a.json", [-0.2, 0.5, 0.03, 0.1]), ("b/theta.json", [-0.2, 0.5, 0.03, 0.1]),
                        ("c.json", [-0.2, 0.5, 0.03, 0.11])):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text(json.dumps({"theta": theta}))
    path = tmp_path / "g.toml"

    def names(theta_file):
        path.write_text('tasks = ["Hopper-v5"]\nactors = ["dan", "mdc-san"]\nneurons = ["dn", "lif"]\n'
                        + (f'[train]\ndn_theta = "{theta_file}"\n' if theta_file else ""))
        return [c.name for c in expand_grid(load_grid(path))]

    assert names(None) == ["Hopper-v5_dan", "Hopper-v5_mdc-san_pop_dn", "Hopper-v5_mdc-san_pop_lif"]
    learned = names("a.json")
    ident = theta_id([-0.2, 0.5, 0.03, 0.1])
    assert re.fullmatch(r"[0-9a-f]{8}", ident)
    # LIF neurons have no theta: the file does not apply to them, their cell is LIF's own
    assert learned == ["Hopper-v5_dan", f"Hopper-v5_mdc-san_pop_dn_theta-{ident}", "Hopper-v5_mdc-san_pop_lif"]
    assert [c.train.dn_theta for c in expand_grid(load_grid(path))] == [None, "a.json", None]
    assert names("b/theta.json") == learned
    assert names(str(tmp_path / "a.json")) == learned
    assert names("c.json")[1] == f"Hopper-v5_mdc-san_pop_dn_theta-{theta_id([-0.2, 0.5, 0.03, 0.11])}" != learned[1]
    names("a.json")
    (dn,) = scale([c for c in expand_grid(load_grid(path)) if c.train.neuron == "dn"], seeds=[0, 1, 2, 3, 4])
    assert [c.name for c in split_seeds([dn], 3)] == [f"{learned[1]}_seeds0-2", f"{learned[1]}_seeds3-4"]
    # a run's record holds the values, so its name needs no file
    (tmp_path / "a.json").unlink()
    assert run_name(dn.train, [-0.2, 0.5, 0.03, 0.1]) == learned[1]
    with pytest.raises(UserError, match=r"grid g: \[train\] dn_theta: no theta file at gone.json"):
        names("gone.json")


def test_pop_outputs_multiply_pop_dan_only_and_name_its_folders(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text('tasks = ["Hopper-v5"]\nactors = ["dan", "pop-dan", "mdc-san"]\npop_outputs = ["relu", "linear"]\n')
    names = [(c.name, c.train.pop_output) for c in expand_grid(load_grid(path))]
    assert names == [("Hopper-v5_dan", None), ("Hopper-v5_pop-dan_relu", "relu"),
                     ("Hopper-v5_pop-dan_linear", "linear"), ("Hopper-v5_mdc-san_pop_dn", None)]
    path.write_text('tasks = ["Hopper-v5"]\nactors = ["pop-dan"]\npop_outputs = ["tanh"]\n')
    with pytest.raises(UserError, match=r"unknown pop_outputs \['tanh'\]; choose among: relu, linear, sigmoid"):
        expand_grid(load_grid(path))
    path.write_text('tasks = ["Hopper-v5"]\nactors = ["pop-dan"]\n[train]\npop_output = "linear"\n')
    with pytest.raises(UserError, match="'pop_output' is set by the grid's"):
        expand_grid(load_grid(path))


def test_algos_multiply_the_configurations_and_name_their_folders_past_td3(tmp_path):
    """``algos`` multiplies every configuration; TD3's run folders keep the names they had, the
    others end in the algorithm (and SAC's non-default log-std head); a setting of some algorithms
    only is dropped for the others, and ``algo`` is the grid's, not [train]'s."""
    path = tmp_path / "g.toml"
    path.write_text('tasks = ["Hopper-v5"]\nactors = ["dan", "mdc-san"]\nalgos = ["td3", "sac", "ddpg"]\n'
                    '[train]\npolicy_delay = 3\nlog_std = "popsan"\n')
    configurations = expand_grid(load_grid(path))
    assert [(c.name, c.train.algo, c.train.policy_delay, c.train.log_std) for c in configurations] == [
        ("Hopper-v5_dan", "td3", 3, "spiking"), ("Hopper-v5_dan_sac-popsan", "sac", 2, "popsan"),
        ("Hopper-v5_dan_ddpg", "ddpg", 2, "spiking"), ("Hopper-v5_mdc-san_pop_dn", "td3", 3, "spiking"),
        ("Hopper-v5_mdc-san_pop_dn_sac-popsan", "sac", 2, "popsan"),
        ("Hopper-v5_mdc-san_pop_dn_ddpg", "ddpg", 2, "spiking")]
    assert run_name(TrainConfig(actor="dan", algo="sac")) == "Hopper-v5_dan_sac"
    assert [c.name for c in expand_grid({"name": "g", "tasks": ["Hopper-v5"], "actors": ["dan"]})] == ["Hopper-v5_dan"]
    for text, message in (('algos = ["ppo"]', r"unknown algos \['ppo'\]; choose among: td3, ddpg, sac"),
                          ('[train]\nalgo = "sac"', "'algo' is set by the grid's tasks, actors, algos")):
        path.write_text(f'tasks = ["Hopper-v5"]\nactors = ["dan"]\n{text}\n')
        with pytest.raises(UserError, match=message):
            expand_grid(load_grid(path))
