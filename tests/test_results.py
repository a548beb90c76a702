"""The committed results (``results/``) as a reviewer reads them: no record names a path of the
machine that made it, the reproduction's run folders are named as ``mdcsan experiment`` names
them, every record of ``mdcsan train`` holds its full settings, the READMEs' tables of how each
cell trained and which folders keep policies are what the records say
(``benchmarks/run_records.py``), and every committed report's tables have today's columns."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mdcsan.actors import ACTORS, default_options, recorded_options
from mdcsan.analysis.aggregate import IMPROVEMENT_COLUMNS
from mdcsan.analysis.energy import TABLE_FIELDS
from mdcsan.analysis.report import RATE_COLUMNS, TABLE_COLUMNS
from mdcsan.config import SETTINGS, from_record
from mdcsan.experiment.grid import block_name, run_name, theta_id

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
REPRODUCTION = [RESULTS / "paper-main-300k", RESULTS / "paper-main-1m"]
#: An absolute path: a '/' that no word, '.', ':' or '~' precedes, then a folder and another '/'
#: (``/work/...``, ``"/tmp/...``, ``/home/u/.venv/bin/...``); a home-relative ``~/``; a drive.
ABSOLUTE = re.compile(r"(?<![\w.:/~-])/[\w.+-]+/|(?<![\w.-])~/|\b[A-Za-z]:\\")


def committed_files(top: Path) -> list[Path]:
    """The tracked and untracked (not ignored) files under ``top``."""
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", str(top.relative_to(ROOT))], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout.split("\n")
    return [ROOT / f for f in out if f and (ROOT / f).is_file()]


def absolute_paths(text: str) -> list[str]:
    """Each absolute path in ``text``, with a little context."""
    return [text[max(0, m.start() - 30):m.end() + 30] for m in ABSOLUTE.finditer(text)]


@pytest.mark.parametrize("text, found", [
    ('"command": ["/work/main/.venv/bin/mdcsan", "train"]', True),
    ('"--popsan-repo", "/tmp/pop-spiking-deep-rl"', True),
    ("--run-dir /home/me/runs/Hopper-v5_dan", True),
    ("cd ~/runs", True),
    ('"command": ["mdcsan", "train", "--run-dir", "Hopper-v5_dan"]', False),
    ("see [the 1M runs](../paper-main-1m/README.md), https://github.com/x/y, bf16/fp32 and 0.5 / 1", False),
])
def test_the_absolute_path_detector(text, found):
    assert bool(absolute_paths(text)) == found


def test_no_committed_result_names_a_path_of_its_machine():
    files = committed_files(RESULTS)
    assert len(files) > 100
    found = {}
    for path in files:
        data = path.read_bytes()
        if b"\0" in data[:8192]:  # a figure
            continue
        if hits := absolute_paths(data.decode("utf-8")):
            found[str(path.relative_to(ROOT))] = hits[:3]
    assert not found, f"absolute paths in committed results: {found}"


def records(top: Path) -> list[tuple[Path, dict]]:
    return [(p.parent, json.loads(p.read_text())) for p in sorted(top.rglob("config.json"))]


def experiment_name(record: dict, grid_seeds: tuple[int, ...]) -> str:
    """The run folder ``mdcsan experiment`` gives the run of ``record``: ``run_name`` (theta from
    the record's values where ``--dn-theta`` gave it: the file stayed behind), plus the block's seeds
    where it trained fewer than the grids' ``grid_seeds``."""
    cfg = from_record(record)
    name = run_name(cfg, record.get("actor_options", {}).get("theta"))
    return name if tuple(cfg.seeds) == grid_seeds else block_name(name, cfg.seeds)


def test_the_reproductions_run_folders_are_named_as_mdcsan_experiment_names_them():
    """``TASK_ACTOR[_CODING_NEURON][_theta-ID][_OUTPUT]`` (``run_name``), plus ``_seedsA-B`` or
    ``_seedA`` for a block of fewer seeds than the grids train (``--seeds-per-run``)."""
    for top in REPRODUCTION:
        grid_seeds = {tuple(tomllib.loads(g.read_text())["train"]["seeds"]) for g in (top / "grids").glob("*.toml")}
        assert len(grid_seeds) == 1, top
        (seeds,) = grid_seeds
        folders = records(top)
        assert folders
        for folder, record in folders:
            name = experiment_name(record, seeds)
            assert folder.name == name, f"{folder.relative_to(ROOT)} holds {name}"


def test_a_cell_trained_with_a_learned_theta_is_named_by_its_values():
    """Fig. 5's cell (``--dn-theta``) beside theta*'s: named by the four values its record holds,
    wherever its theta.json was (here a file that is not on this machine)."""
    star = json.loads((RESULTS / "paper-main-300k" / "Hopper-v5_mdc-san_pop_dn" / "config.json").read_text())
    theta = [-0.2, 0.5, 0.03, 0.1]
    learned = {**star, "dn_theta": "prelearn-ant/theta.json",
               "actor_options": {**star["actor_options"], "theta": theta}}
    seeds = tuple(star["seeds"])
    assert experiment_name(star, seeds) == "Hopper-v5_mdc-san_pop_dn"
    name = f"Hopper-v5_mdc-san_pop_dn_theta-{theta_id(theta)}"
    assert experiment_name(learned, seeds) == name
    assert experiment_name({**learned, "seeds": [3, 4]}, seeds) == f"{name}_seeds3-4"


#: Settings added after these runs were published: a record without them ran with their defaults
#: (the paper's rect surrogate, the neuron kind's own parameters, the task's own keyword
#: arguments, TD3 and so no log-std head), which `from_record` reads in.
LATER_SETTINGS = {"surrogate", "surrogate_width", "neuron_options", "env_kwargs", "algo", "log_std"}


def test_every_record_of_mdcsan_train_holds_its_full_settings():
    """Every setting of ``mdcsan train`` and every option of its actor, at the value it ran with
    (Pop-DAN's ``pop_output`` above all: a record without it would train ReLU units today), the
    options as a record is read (``recorded_options``: the surrogate's width under its earlier name,
    the parameters of its neuron kind only)."""
    trained = [(f, r) for f, r in records(RESULTS) if r.get("actor") in ACTORS and "reconstructed" not in r]
    assert len(trained) > 50
    for folder, record in trained:
        assert set(SETTINGS) - LATER_SETTINGS <= set(record), (folder, sorted(set(SETTINGS) - set(record)))
        assert json.loads(json.dumps(from_record(record).env_kwargs)) == record.get("env_kwargs", {}), folder
        options = recorded_options(record["actor"], record["actor_options"])
        neuron = options.get("neuron")  # and the parameters of its neuron kind
        assert set(default_options(record["actor"], neuron)) - {"surrogate"} <= set(options), folder
        if record["actor"] == "pop-dan":
            assert record["pop_output"] == record["actor_options"]["pop_output"], folder


def run_records(*args: str) -> str:
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run_records.py"), *args], cwd=ROOT,
                          capture_output=True, text=True, check=True)
    return done.stdout.strip()


@pytest.mark.parametrize("top", REPRODUCTION, ids=lambda p: p.name)
def test_where_each_cell_trained_is_what_the_records_say(top):
    folders = [str(f.relative_to(ROOT)) for f, _ in records(top)]
    table = run_records("cells", *folders)
    assert table in (top / "README.md").read_text(), \
        f"{top.name}/README.md lacks `python benchmarks/run_records.py cells {top.relative_to(ROOT)}/*-v5_*`'s table"


def test_the_mujoco_versions_of_compared_pairs_are_the_reports():
    improvement = RESULTS / "paper-main-300k" / "report" / "improvement.csv"
    table = run_records("mujoco", str(improvement.relative_to(ROOT)))
    assert table in (RESULTS / "README.md").read_text()


def test_the_folders_said_to_have_policies_are_those_that_have_them():
    listing = run_records("policies", "results")
    assert "`paper-main-300k/`" in listing
    assert listing in (RESULTS / "README.md").read_text(), \
        "results/README.md lacks `python benchmarks/run_records.py policies results`'s list"


def test_the_policies_list_names_each_folder_with_policies_and_joins_seed_ranges(tmp_path):
    for name in ("a_seed0", "a_seed1", "a_seed3", "b_seeds0-2", "no-policies"):
        folder = tmp_path / "top" / name
        (folder / ("policies" if name != "no-policies" else "replay")).mkdir(parents=True)
        (folder / "config.json").write_text("{}")
    assert run_records("policies", str(tmp_path)) == "- `top/`: `a_seed0` ... `_seed1`, `a_seed3`, `b_seeds0-2`"


def test_every_committed_reports_tables_have_the_columns_mdcsan_report_writes_today():
    reports = sorted({f.parent for f in committed_files(RESULTS) if f.name == "table.md"})
    assert len(reports) >= 5
    columns = {"table.csv": TABLE_COLUMNS, "improvement.csv": IMPROVEMENT_COLUMNS,
               "energy_*.csv": TABLE_FIELDS, "rates_*.csv": RATE_COLUMNS}
    for report in reports:
        assert (report / "table.csv").is_file(), f"{report.relative_to(ROOT)} lacks table.csv"
        for pattern, wanted in columns.items():
            for table in sorted(report.glob(pattern)):
                header = table.read_text().split("\n", 1)[0].split(",")
                assert header == list(wanted), \
                    f"{table.relative_to(ROOT)} has other columns than mdcsan report writes: regenerate its report"
