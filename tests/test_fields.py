"""``mdcsan fields``: receptive fields of saved policies against their start, on real policy files
written by :func:`mdcsan.runs.save_policy`."""

import csv
import json
import math

import numpy as np
import pytest
import torch

from mdcsan.actors import make_actor
from mdcsan.analysis.receptive_fields import GAP_LEVEL, fields_tables, gap
from mdcsan.cli import main
from mdcsan.errors import UserError
from mdcsan.runs import policy_path, save_policy

TINY = {"hidden_sizes": [4], "pop_size": 10, "out_pop_size": 2}  # 2 obs dims, 1 action
CLIP = 3.0


def write_policy(run, seed, actor, step=None):
    """Save ``actor``'s policy as seed ``seed`` of run folder ``run``, with an evaluation at ``step``."""
    save_policy(policy_path(run, seed), actor, np.zeros(2), np.ones(2), -np.ones(1), np.ones(1),
                "Hopper-v5", CLIP, 1e-8)
    if step is not None:
        path = run / "evaluations.csv"
        new = not path.exists()
        with path.open("a") as f:
            if new:
                f.write("seed,step,return_mean,return_std,length_mean,wall_s\n")
            f.write(f"{seed},{step // 2},1.0,0.0,10.0,1.0\n{seed},{step},2.0,0.0,10.0,2.0\n")


def test_untouched_fields_have_not_moved(tmp_path):
    write_policy(tmp_path / "run", 3, make_actor("mdc-san", 2, 1, seeds=(3,), **TINY), step=5000)
    [row], fields = fields_tables([tmp_path / "run"])
    assert (row["seed"], row["step"]) == (3, 5000)
    assert row["mu_shift_max"] == 0.0 and row["sigma_ratio_min"] == row["sigma_ratio_max"] == pytest.approx(1.0)
    assert row["gap"] == row["gap_start"] == 0.0 and row["outside_clip"] == 0.0
    assert len(fields) == 2 * 10
    assert [f["mu_start"] for f in fields[:10]] == pytest.approx(np.linspace(-3.0, 3.0, 10))
    assert all(f["sigma_start"] == pytest.approx(math.sqrt(0.15)) for f in fields)


def test_moved_and_narrowed_fields_are_measured(tmp_path):
    actor = make_actor("lif-san", 2, 1, **TINY)
    with torch.no_grad():
        actor.encoder.mu[:, 0] += 0.5  # dimension 0: every centre 0.5 to the right, one beyond the clip
        actor.encoder.sigma[:, 1] = -0.01  # dimension 1: narrow fields (the sign does not matter)
    write_policy(tmp_path / "run", 0, actor)
    [row], fields = fields_tables([tmp_path / "run"])
    assert row["step"] == ""  # no evaluations.csv
    assert row["mu_shift_max"] == pytest.approx(0.5) and row["mu_shift_mean"] == pytest.approx(0.25)
    assert row["sigma_ratio_min"] == pytest.approx(0.01 / math.sqrt(0.15))
    assert row["outside_clip"] == pytest.approx(1 / 20)
    # dimension 1: ten fields, each answering above GAP_LEVEL over 2 * 0.01 * sqrt(2 ln(1 / GAP_LEVEL)),
    # the two at -3 and 3 with half of it inside the range; dimension 0 has no gap
    covered = 9 * 2 * 0.01 * math.sqrt(2 * math.log(1 / GAP_LEVEL))
    assert row["gap"] == pytest.approx((1 - covered / (2 * CLIP)) / 2, abs=2e-3)
    assert row["gap_worst_dim"] == 1
    assert [f["sigma"] for f in fields if f["dim"] == 1] == pytest.approx([0.01] * 10)


def test_gap_of_a_field_far_outside_the_range():
    assert gap(np.array([[10.0]]), np.array([[0.5]]), CLIP).tolist() == [1.0]
    assert gap(np.array([[0.0]]), np.array([[100.0]]), CLIP).tolist() == [0.0]


def test_actors_without_population_encoder_are_refused(tmp_path):
    write_policy(tmp_path / "dan", 0, make_actor("dan", 2, 1, hidden_sizes=[4]))
    with pytest.raises(UserError, match="'dan' actor .* no population encoder"):
        fields_tables([tmp_path / "dan"])
    write_policy(tmp_path / "poi", 0, make_actor("mdc-san", 2, 1, coding="poi", hidden_sizes=[4], out_pop_size=2))
    with pytest.raises(UserError, match="coding 'poi'"):
        fields_tables([tmp_path / "poi"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="holds no policies"):
        fields_tables([tmp_path / "empty"])


def test_command_writes_tables_and_figures(tmp_path, capsys):
    for seed in (0, 1):
        write_policy(tmp_path / "run", seed, make_actor("pop-dan", 2, 1, seeds=(seed,), **TINY), step=2000)
    out = tmp_path / "out"
    assert main(["fields", str(tmp_path / "run"), "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "gap end" in lines[0] and len(lines) == 3
    with (out / "fields_summary.csv").open() as f:
        assert [r["seed"] for r in csv.DictReader(f)] == ["0", "1"]
    with (out / "fields.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 2 * 2 * 10
    assert (out / "fields_run_seed0.png").stat().st_size > 0 and (out / "fields_run_seed1.png").exists()
    assert main(["fields", str(tmp_path / "run"), "--json"]) == 0
    assert [r["seed"] for r in json.loads(capsys.readouterr().out)] == [0, 1]


def test_command_reports_a_bad_folder(tmp_path, capsys):
    assert main(["fields", str(tmp_path)]) == 2
    assert "holds no policies" in capsys.readouterr().err
