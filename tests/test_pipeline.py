"""A real short training run read by every tool downstream: report, energy, fields, video."""

import json

import imageio.v2 as imageio
import pytest

from mdcsan.cli import main

# its tests share module-scoped runs: one xdist worker runs them all, so each run is made once
pytestmark = pytest.mark.xdist_group("test_pipeline")


@pytest.fixture(scope="module")
def spiking_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("runs") / "hopper-mdc-san"
    assert main(["train", "--env", "Hopper-v5", "--actor", "mdc-san", "--seeds", "0", "1", "--total-steps", "300",
                 "--eval-every", "100", "--eval-episodes", "2", "--start-steps", "100", "--batch-size", "32",
                 "--buffer-size", "1000", "--run-dir", str(run_dir), "--no-progress"]) == 0
    return run_dir


def test_report_on_a_real_run(spiking_run, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["report", str(spiking_run), "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["curves_Hopper-v5.png", "energy_Hopper-v5_mdc-san.csv", "energy_Hopper-v5_mdc-san.png",
                     "rates_Hopper-v5.csv", "rates_Hopper-v5.png", "table.csv", "table.md"]
    table = (out / "table.md").read_text()
    assert "mdc-san" in table and "Hopper-v5" in table


def test_energy_of_a_real_run(spiking_run, capsys):
    capsys.readouterr()
    assert main(["energy", str(spiking_run), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["seed"] for r in rows] == [0, 1] and all(r["step"] == 300 for r in rows)
    assert all(r["dan_energy_pj"] > 0 and r["energy_pj"] > 0 for r in rows)


def test_fields_of_a_real_run(spiking_run, capsys):
    """Training moves the encoder's fields: the actor updates of a 300-step run leave them off their start."""
    capsys.readouterr()
    assert main(["fields", str(spiking_run), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["seed"] for r in rows] == [0, 1] and all(r["step"] == 300 for r in rows)
    assert all(r["mu_shift_max"] > 0 and r["gap_start"] == 0.0 for r in rows)


def test_video_of_a_real_run(spiking_run, tmp_path):
    video = tmp_path / "hopper.mp4"
    assert main(["eval", str(spiking_run), "--video", str(video), "--seed", "1", "--max-steps", "20"]) == 0
    with imageio.get_reader(video, format="FFMPEG") as reader:
        frames = list(reader.iter_data())
    assert 2 <= len(frames) <= 21 and frames[0].ndim == 3
