"""Keyword arguments of ``gymnasium.make`` for a run's task (``--env-kwargs``, ``env_kwargs``), on
real MuJoCo tasks: read from the command line, refused in one line where they or the task are
wrong, recorded with the run and kept through a resume, a task of their own in grids and reports,
and Walker2d-v5 made with the paper's foot friction."""

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import mdcsan
from mdcsan.analysis.report import make_report
from mdcsan.cli import build_parser, main
from mdcsan.config import TrainConfig, from_record, given_settings, parse_env_kwargs, read_config, train_flags
from mdcsan.envs import make_env
from mdcsan.errors import UserError
from mdcsan.experiment import expand_grid, load_grid
from mdcsan.experiment.grid import env_kwargs_id
from mdcsan.train import prepare_run

ROOT = Path(__file__).resolve().parents[1]
SHORT = ["--env", "Hopper-v5", "--actor", "dan", "--seeds", "0", "--total-steps", "60", "--eval-every", "60",
         "--eval-episodes", "2", "--start-steps", "40", "--batch-size", "16", "--buffer-size", "500",
         "--log-every", "20", "--no-progress"]
#: Hopper-v5 with a smaller reset noise and a narrower healthy angle (a tuple): what the trained run takes.
KWARGS = ["reset_noise_scale=0.001", "healthy_angle_range=(-0.15, 0.15)"]


def foot_frictions(env):
    """The sliding friction of Walker2d's right (``foot_geom``) and left (``foot_left_geom``) foot."""
    model = env.unwrapped.model
    return [float(model.geom_friction[model.geom(name).id][0]) for name in ("foot_geom", "foot_left_geom")]


def test_walker2d_v5_with_gymnasiums_walker2d_xml_has_v3s_foot_friction_and_no_other_change():
    """Gymnasium's walker2d.xml (Walker2d-v4's model, kept from v2 and v3) gives the right foot 0.9
    and the left 1.9; Walker2d-v5's own walker2d_v5.xml gives both 1.9. Nothing else of the model
    differs."""
    v5, v3_friction = make_env("Walker2d-v5"), make_env("Walker2d-v5", env_kwargs={"xml_file": "walker2d.xml"})
    try:
        assert foot_frictions(v5) == [1.9, 1.9]
        assert foot_frictions(v3_friction) == [0.9, 1.9]
        a, b = v5.unwrapped.model, v3_friction.unwrapped.model
        differ = np.argwhere(a.geom_friction != b.geom_friction)
        assert [a.geom(int(i)).name for i in np.unique(differ[:, 0])] == ["foot_geom"]
        for name in ("body_mass", "body_inertia", "geom_size", "geom_pos", "jnt_range", "dof_damping",
                     "actuator_gear", "actuator_ctrlrange"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert a.opt.timestep == b.opt.timestep and v5.unwrapped.frame_skip == v3_friction.unwrapped.frame_skip
    finally:
        v5.close()
        v3_friction.close()


def test_values_are_python_literals_else_text_and_the_flags_give_them_back():
    words = ["xml_file=walker2d.xml", "reset_noise_scale=0.01", "healthy_z_range=(0.8, 2.0)",
             "terminate_when_unhealthy=False", "name='1'", "path=./my model.xml"]
    kwargs = parse_env_kwargs(words)
    assert kwargs == {"xml_file": "walker2d.xml", "reset_noise_scale": 0.01, "healthy_z_range": (0.8, 2.0),
                      "terminate_when_unhealthy": False, "name": "1", "path": "./my model.xml"}
    flags = train_flags(TrainConfig(env="Walker2d-v5", env_kwargs=kwargs))
    at = flags.index("--env-kwargs")
    assert flags[at + 1:at + 7] == ["xml_file=walker2d.xml", "reset_noise_scale=0.01", "healthy_z_range=(0.8, 2.0)",
                                    "terminate_when_unhealthy=False", "name='1'", "path=./my model.xml"]
    args = build_parser().parse_args(["train", *flags])
    assert given_settings(args)["env_kwargs"] == kwargs
    # lists and tuples are one form, as config.json reads them back
    assert TrainConfig(env_kwargs={"r": [0.8, [1, 2]]}) == TrainConfig(env_kwargs={"r": (0.8, (1, 2))})
    assert "--env-kwargs" not in train_flags(TrainConfig())


def refusal(argv, capsys):
    """The one line ``mdcsan ARGV`` prints as it refuses."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("words, expected", [
    (["reset_noise_scale"], "--env-kwargs takes KEY=VALUE words, KEY a Python name, got 'reset_noise_scale'"),
    (["2x=1"], "got '2x=1'"),
    (["a=1", "a=2"], "--env-kwargs gives a twice (a=1 and a=2): give it once"),
    (["terminate_when_unhealthy=false"], "terminate_when_unhealthy=false: write False (Python's spelling)"),
    (["weights={1, 2}"], "--env-kwargs: weights={1, 2} cannot be recorded in config.json"),
])
def test_words_that_give_no_keyword_arguments_are_refused_in_one_line(words, expected, tmp_path, capsys):
    err = refusal(["train", *SHORT, "--run-dir", str(tmp_path / "r"), "--env-kwargs", *words], capsys)
    assert err.startswith("mdcsan train: error: ") and expected in err, err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("env, words, said", [
    ("Hopper-v5", ["reset_noise_scale=0.01", "frobnicate=1"],
     "--env-kwargs frobnicate=1: Hopper-v5 refused it (TypeError: MujocoEnv.__init__() got an unexpected keyword "
     "argument 'frobnicate'"),
    ("Walker2d-v5", ["xml_file=3"], "--env-kwargs xml_file=3: Walker2d-v5 refused it (AttributeError: 'int' object "
                                    "has no attribute 'startswith')"),
    # Gymnasium keeps a weight unchecked until the first step: the check steps the task once
    ("Hopper-v5", ["ctrl_cost_weight=heavy", "reset_noise_scale=0.01"],
     "--env-kwargs ctrl_cost_weight=heavy: Hopper-v5 refused it (TypeError: can't multiply sequence"),
    ("Walker2d-v5", ["xml_file=./no/such/walker.xml"],
     "--env-kwargs xml_file=./no/such/walker.xml: Walker2d-v5 refused it (OSError: File ./no/such/walker.xml does "
     "not exist); give a file that exists"),
])
@pytest.mark.parametrize("command", ["train", "train --workers 2 --seeds 0 1", "bench", "prelearn"])
def test_what_the_task_refuses_is_named_in_one_line_before_anything_starts(env, words, said, command, tmp_path,
                                                                           capsys):
    out = tmp_path / "r"
    argv = {"train": ["train", *SHORT, "--run-dir", str(out)],
            "train --workers 2 --seeds 0 1": ["train", *SHORT, "--workers", "2", "--seeds", "0", "1", "--run-dir",
                                              str(out)],
            "bench": ["bench", "--actor", "dan", "--seeds", "0", "--steps", "10", "--warmup", "100"],
            "prelearn": ["prelearn", "--out", str(out), "--total-steps", "60", "--eval-every", "60",
                         "--start-steps", "40", "--no-progress"]}[command]
    err = refusal([*argv, "--env", env, "--env-kwargs", *words], capsys)
    assert err.startswith(f"mdcsan {command.split()[0]}: error: {said}"), err
    assert not out.exists() or not any(out.rglob("*.json"))


def test_from_python_the_messages_name_the_keyword(tmp_path):
    with pytest.raises(UserError) as refused:
        mdcsan.train_run(env="Hopper-v5", actor="dan", total_steps=60, eval_every=60, start_steps=40,
                         env_kwargs={"frobnicate": 1}, run_dir=tmp_path / "r")
    assert str(refused.value).startswith("env_kwargs={'frobnicate': 1}: Hopper-v5 refused it (TypeError: ")
    with pytest.raises(UserError, match=r"^env_kwargs must be a dict of keyword arguments of gymnasium.make, got"):
        mdcsan.train_run(env="Hopper-v5", env_kwargs="xml_file=walker2d.xml", run_dir=tmp_path / "r")
    assert not (tmp_path / "r").exists()


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A short dan run on Hopper-v5 made with :data:`KWARGS`."""
    run_dir = tmp_path_factory.mktemp("kw") / "run"
    assert main(["train", *SHORT, "--run-dir", str(run_dir), "--env-kwargs", *KWARGS]) == 0
    return run_dir


def test_the_arguments_are_recorded_made_with_and_kept_through_a_resume(trained, tmp_path, capsys):
    expected = {"reset_noise_scale": 0.001, "healthy_angle_range": [-0.15, 0.15]}
    assert json.loads((trained / "config.json").read_text())["env_kwargs"] == expected
    assert torch.load(trained / "checkpoint.pt", weights_only=True)["config"]["env_kwargs"] == \
        {"reset_noise_scale": 0.001, "healthy_angle_range": (-0.15, 0.15)}
    run_dir = tmp_path / "run"
    shutil.copytree(trained, run_dir)
    err = refusal(["train", "--resume", str(run_dir), "--total-steps", "80", "--env-kwargs",
                   "reset_noise_scale=0.01"], capsys)
    assert (f"mdcsan train: error: cannot resume {run_dir} with changed settings: --env-kwargs (run: "
            "{'healthy_angle_range': (-0.15, 0.15), 'reset_noise_scale': 0.001}, given: {'reset_noise_scale': 0.01})"
            in err), err
    refusal(["train", "--resume", str(run_dir), "--total-steps", "80", "--env-kwargs"], capsys)  # the defaults
    # the same arguments, or none, resume the run, whose tasks are made with its arguments
    cfg = read_config(run_dir)
    trainer = prepare_run(TrainConfig(**{**vars(cfg), "total_steps": 80}), run_dir, resume=True)
    try:
        for env in [*trainer.collect.envs, *trainer.evaluator.envs[0]]:
            assert env.unwrapped._reset_noise_scale == 0.001
            assert env.unwrapped._healthy_angle_range == (-0.15, 0.15)
    finally:
        trainer.close()
    assert main(["train", "--resume", str(run_dir), "--total-steps", "80", "--env-kwargs", *KWARGS]) == 0
    assert main(["train", "--resume", str(run_dir), "--total-steps", "100"]) == 0
    assert json.loads((run_dir / "config.json").read_text())["env_kwargs"] == expected


def test_a_run_recorded_before_env_kwargs_is_a_run_of_the_tasks_defaults(tmp_path):
    """The committed runs predate the setting: they load with no keyword arguments, and a folder
    (config.json and checkpoint) without it resumes."""
    record = json.loads((ROOT / "results" / "paper-main-300k" / "Walker2d-v5_dan" / "config.json").read_text())
    assert "env_kwargs" not in record and from_record(record).env_kwargs == {}
    run_dir = tmp_path / "old"
    assert main(["train", *SHORT, "--run-dir", str(run_dir)]) == 0
    config = json.loads((run_dir / "config.json").read_text())
    del config["env_kwargs"]
    (run_dir / "config.json").write_text(json.dumps(config))
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    del state["config"]["env_kwargs"]
    torch.save(state, run_dir / "checkpoint.pt")
    assert main(["train", "--resume", str(run_dir), "--total-steps", "80"]) == 0
    assert json.loads((run_dir / "config.json").read_text())["env_kwargs"] == {}


def test_eval_makes_the_task_as_the_run_did_unless_told_otherwise(trained, capsys):
    capsys.readouterr()
    assert main(["eval", str(trained)]) == 0
    out = capsys.readouterr().out
    assert "to the bit" in out and "not as the run trained" not in out
    assert main(["eval", str(trained), "--env-kwargs"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("on Hopper-v5 made with its defaults, not as the run trained\n")
    assert "evaluations.csv" not in out
    err = refusal(["eval", str(trained), "--env-kwargs", "frobnicate=1"], capsys)
    assert err.startswith("mdcsan eval: error: --env-kwargs frobnicate=1: Hopper-v5 refused it (TypeError: ")


GRID = """
tasks = ["Hopper-v5", "Walker2d-v5"]
actors = ["dan", "mdc-san"]

[train]
seeds = [0, 1]
total_steps = 300
eval_every = 100
start_steps = 40
"""


def test_a_grid_gives_a_task_its_keyword_arguments_and_its_cells_folders_of_their_own(tmp_path, capsys):
    path = tmp_path / "friction.toml"
    path.write_text(GRID + '\n[env_kwargs."Walker2d-v5"]\nxml_file = "walker2d.xml"\nhealthy_z_range = [0.8, 2.0]\n')
    configurations = expand_grid(load_grid(path))
    kwargs = {"xml_file": "walker2d.xml", "healthy_z_range": (0.8, 2.0)}
    ident = env_kwargs_id(kwargs)
    assert ident == env_kwargs_id({"healthy_z_range": [0.8, 2.0], "xml_file": "walker2d.xml"})
    assert [c.name for c in configurations] == ["Hopper-v5_dan", "Hopper-v5_mdc-san_pop_dn",
                                                f"Walker2d-v5_dan_kw-{ident}", f"Walker2d-v5_mdc-san_pop_dn_kw-{ident}"]
    assert [c.train.env_kwargs for c in configurations] == [{}, {}, kwargs, kwargs]
    assert main(["experiment", str(path), "--dry-run", "--runs-dir", str(tmp_path / "runs")]) == 0
    out = capsys.readouterr().out
    assert (f"Walker2d-v5_dan_kw-{ident}: start a new run\n    mdcsan train --run-dir "
            f"{tmp_path / 'runs' / f'Walker2d-v5_dan_kw-{ident}'} --env Walker2d-v5 --env-kwargs xml_file=walker2d.xml "
            "'healthy_z_range=(0.8, 2.0)' --actor dan") in out


@pytest.mark.parametrize("top, tables, message", [
    ("", '[env_kwargs."Ant-v5"]\nx = 1\n', "env_kwargs of ['Ant-v5'], which are not among the grid's tasks"),
    ('env_kwargs = {xml_file = "walker2d.xml"}\n', "", "'env_kwargs' must hold a table per task"),
    ("", '[env_kwargs."Walker2d-v5"]\nxml_file = "no-such-walker.xml"\n',
     '[env_kwargs."Walker2d-v5"]: --env-kwargs xml_file=no-such-walker.xml: Walker2d-v5 refused it (OSError: File'),
    ("", '[train.env_kwargs]\nx = 1\n', 'env_kwargs are set in a table of their own, [env_kwargs."TASK"], not in '
     "[train]"),
])
def test_a_grids_keyword_arguments_are_checked_when_it_is_read(top, tables, message, tmp_path):
    path = tmp_path / "g.toml"
    path.write_text(top + GRID + tables)
    with pytest.raises(UserError) as refused:
        expand_grid(load_grid(path))
    assert message in str(refused.value) and "\n" not in str(refused.value), str(refused.value)


def write_run(path, env, actor, returns, env_kwargs=None):
    """A run folder as training writes it, seed K's one evaluation at step 10000 returning returns[K]."""
    path.mkdir(parents=True)
    config = {"env": env, "actor": actor, "seeds": list(range(len(returns))), "total_steps": 10000,
              "eval_every": 10000, **({"env_kwargs": env_kwargs} if env_kwargs is not None else {})}
    (path / "config.json").write_text(json.dumps(config))
    with (path / "evaluations.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["seed", "step", "return_mean", "return_std", "length_mean", "wall_s"])
        w.writerows([seed, 10000, ret, 1.0, 1000, 0.5] for seed, ret in enumerate(returns))
    return path


def test_a_report_keeps_cells_of_other_keyword_arguments_apart_and_names_them(tmp_path):
    """Walker2d-v5 with the paper's friction is a task of its own: its seeds 0 and 1 are not pooled
    with the default Walker2d's seeds 0 and 1, the paper's orderings are checked on it, its rows
    stand beside the paper's Walker2d numbers, and the scores across tasks count Walker2d once."""
    friction = {"xml_file": "walker2d.xml"}
    runs = [write_run(tmp_path / "h-dan", "Hopper-v5", "dan", [100, 200]),
            write_run(tmp_path / "h-mdc", "Hopper-v5", "mdc-san", [300, 400]),
            write_run(tmp_path / "w-dan", "Walker2d-v5", "dan", [100, 300], env_kwargs={}),
            write_run(tmp_path / "w-mdc", "Walker2d-v5", "mdc-san", [200, 400]),
            write_run(tmp_path / "f-dan", "Walker2d-v5", "dan", [500, 700], env_kwargs=friction),
            write_run(tmp_path / "f-mdc", "Walker2d-v5", "mdc-san", [50, 60], env_kwargs=friction)]
    written = make_report(runs, tmp_path / "out")
    label = "Walker2d-v5 (xml_file=walker2d.xml)"
    rows = {(r["task"], r["configuration"]): r for r in written["rows"]}
    assert rows[(label, "dan")]["final_iqm"] == 600 and rows[("Walker2d-v5", "dan")]["final_iqm"] == 200
    assert rows[(label, "dan")]["n_seeds"] == 2 and rows[(label, "dan")]["runs"] == str(tmp_path / "f-dan")
    table = written["table_md"].read_text()
    assert f"| {label} | dan | **600.0** |" in table
    (beside,) = [line for line in table.splitlines() if line.startswith(f"| {label} | dan | 10k | 600.0 |")]
    assert beside.endswith("| 4139 | 4340 |")  # the paper's Walker2d and Xu et al.'s
    assert f"| {label} | Fig. 3, Table 1 | mdc-san | dan | reversed: 55.0 vs 600.0 |" in table
    across = table.split("## Across tasks")[1]
    assert "Hopper-v5 150.0, Walker2d-v5 200.0)" in across
    assert f"left out as variants of a task above with its defaults: {label}." in across
    assert "| dan | 2 | 4 |" in across
    assert (tmp_path / "out" / "curves_Walker2d-v5_xml_file_walker2d.xml.png").is_file()
