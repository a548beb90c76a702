"""The training conventions a user can choose: observation normalisation, when and how often
gradient updates are made, the pop-det threshold, and the diagnostics that show their failures."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

import mdcsan
from mdcsan.cli import main
from mdcsan.config import TrainConfig
from mdcsan.envs import make_env
from mdcsan.replay import RunningNorm

SHORT = ["--env", "Hopper-v5", "--seeds", "0", "1", "--eval-every", "60", "--eval-episodes", "1",
         "--start-steps", "40", "--batch-size", "16", "--buffer-size", "500", "--log-every", "20", "--no-progress"]


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def norm_with_data(mode: str) -> tuple[RunningNorm, torch.Tensor]:
    torch.manual_seed(0)
    data = torch.randn(50, 2, 4, dtype=torch.float64) * torch.tensor([1.0, 10.0, 0.1, 3.0]) + 5.0
    norm = RunningNorm(2, 4, mode=mode)
    for x in data:
        norm.update(x)
    return norm, data


@pytest.mark.parametrize("mode", ["clip", "running", "none"])
def test_normalisation_modes(mode):
    norm, data = norm_with_data(mode)
    mean, std = data.mean(0), data.std(0, unbiased=False)
    obs = torch.tensor([[5.0, 5.0, 5.0, 100.0], [0.0, 6.0, 6.0, -50.0]])  # raw observations are float32
    z = ((obs.double() - mean) / torch.sqrt(std ** 2 + norm.eps)).to(torch.float32)
    expected = {"clip": z.clamp(-3, 3), "running": z, "none": obs}[mode]
    torch.testing.assert_close(norm.normalize(obs), expected, rtol=1e-5, atol=1e-5)
    # the statistics are kept whatever the mode: the clipping diagnostic means the same in each
    torch.testing.assert_close(norm.clipped_fraction(obs), (z.abs() >= 3).float().mean(1))
    assert norm.clipped_fraction(obs)[0] == 0.25 and norm.clipped_fraction(obs)[1] == 0.75


def test_unknown_normalisation_is_refused(capsys):
    with pytest.raises(ValueError, match="clip, running, none"):
        RunningNorm(1, 3, mode="batch")
    assert main(["train", "--obs-norm", "batch", "--total-steps", "10", "--eval-every", "5"]) == 2
    assert "unknown --obs-norm 'batch'; choose one of: clip, running, none" in capsys.readouterr().err


def test_update_schedule():
    default = TrainConfig(start_steps=100)
    assert [default.updates_at(s) for s in (1, 100, 101, 102)] == [0, 0, 1, 1]
    assert [TrainConfig(start_steps=0).updates_at(s) for s in (1, 2)] == [1, 1]
    # PopSAN's: from step 1000 on, inside the 10k random steps, 50 updates after every 50 steps
    popsan = TrainConfig(start_steps=10_000, update_start=1000, update_every=50)
    counts = [popsan.updates_at(s) for s in range(1, 10_001)]
    assert sum(counts) == 9000 and counts[1049] == 50 and counts[999] == 0 and set(counts) == {0, 50}


def test_block_updates_are_made_and_resume_exactly(tmp_path):
    """Updates in blocks of 7 after 7 steps from step 25, a checkpoint at step 60 (inside no
    block): the number of updates is the schedule's, and a run stopped at the checkpoint and
    resumed equals the uninterrupted one to the bit."""
    flags = [*SHORT, "--actor", "dan", "--update-start", "25", "--update-every", "7", "--obs-norm", "none"]
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert main(["train", "--run-dir", str(whole), *flags, "--total-steps", "120"]) == 0
    assert main(["train", "--run-dir", str(parts), *flags, "--total-steps", "60"]) == 0
    assert main(["train", "--resume", str(parts), "--total-steps", "120", "--no-progress"]) == 0
    state = torch.load(whole / "checkpoint.pt", weights_only=True)
    cfg = TrainConfig(start_steps=40, update_start=25, update_every=7)
    assert state["td3"]["updates"] == sum(cfg.updates_at(s) for s in range(1, 121)) == 14 * 7
    def strip(rs, col):
        return [{k: v for k, v in r.items() if k != col} for r in rs]

    assert strip(rows(whole / "evaluations.csv"), "wall_s") == strip(rows(parts / "evaluations.csv"), "wall_s")
    assert strip(rows(whole / "progress.csv"), "steps_per_s") == strip(rows(parts / "progress.csv"), "steps_per_s")
    other = torch.load(parts / "checkpoint.pt", weights_only=True)
    for k, v in state["td3"]["actor"].items():
        assert torch.equal(v, other["td3"]["actor"][k]), k
    config = json.loads((whole / "config.json").read_text())
    assert (config["update_start"], config["update_every"], config["obs_norm"]) == (25, 7, "none")


def test_resume_refuses_another_normalisation(tmp_path, capsys):
    run_dir = tmp_path / "r"
    assert main(["train", "--run-dir", str(run_dir), *SHORT, "--actor", "dan", "--total-steps", "60"]) == 0
    capsys.readouterr()
    assert main(["train", "--resume", str(run_dir), "--obs-norm", "none", "--total-steps", "120"]) == 2
    assert "--obs-norm (run: 'running', given: 'none')" in capsys.readouterr().err


def test_a_run_recorded_before_the_normalisation_flag_resumes_with_the_clip_it_had(tmp_path, capsys):
    """The default became ``running``; a config.json and checkpoint without ``obs_norm`` were written
    when the only normalisation was the clipped one, and a resume must keep it."""
    from mdcsan.config import from_record

    assert TrainConfig().obs_norm == "running" and from_record({}).obs_norm == "clip"
    run_dir = tmp_path / "old"
    assert main(["train", "--run-dir", str(run_dir), *SHORT, "--actor", "dan", "--obs-norm", "clip",
                 "--total-steps", "60"]) == 0
    path = run_dir / "config.json"
    record = json.loads(path.read_text())
    del record["obs_norm"]
    path.write_text(json.dumps(record))
    checkpoint = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    for value in checkpoint.values():
        if isinstance(value, dict):
            value.pop("obs_norm", None)
    torch.save(checkpoint, run_dir / "checkpoint.pt")
    capsys.readouterr()
    assert main(["train", "--resume", str(run_dir), "--total-steps", "120"]) == 0
    assert json.loads(path.read_text())["obs_norm"] == "clip"


@pytest.mark.parametrize("mode", ["running", "none"])
def test_policies_normalise_as_the_run_did(tmp_path, mode):
    """A saved policy applies the run's normalisation: its actions are the actor's on what the
    run's networks saw of the observation."""
    run_dir = tmp_path / mode
    assert main(["train", "--run-dir", str(run_dir), *SHORT, "--actor", "dan", "--obs-norm", mode,
                 "--total-steps", "60"]) == 0
    policy = mdcsan.load_policy(run_dir, seed=1)
    data = torch.load(run_dir / "policies" / "seed_1.pt", weights_only=True)
    assert data["obs_norm"] == mode and policy.obs_norm == mode
    obs = make_env("Hopper-v5").reset(seed=3)[0] * 40.0  # far outside the running statistics
    seen = policy.normalize(obs[None])
    if mode == "none":
        np.testing.assert_array_equal(seen, obs[None].astype(np.float32))
    else:
        z = (obs - data["obs_mean"].numpy()) / np.sqrt(data["obs_var"].numpy() + data["eps"])
        np.testing.assert_allclose(seen[0], z, rtol=1e-4)
        assert np.abs(seen).max() > 3  # not clipped
    with torch.no_grad():
        raw = policy.actor(torch.from_numpy(seen).unsqueeze(0))[0].numpy()
    low, high = policy.act_low, policy.act_high
    np.testing.assert_allclose(policy.act(obs), low + (raw[0] + 1) * (high - low) / 2, rtol=1e-5, atol=1e-6)


def test_progress_shows_saturated_actions_and_clipped_observations(tmp_path):
    run_dir = tmp_path / "r"
    assert main(["train", "--run-dir", str(run_dir), *SHORT, "--actor", "dan", "--total-steps", "60"]) == 0
    progress = rows(run_dir / "progress.csv")
    assert [r["step"] for r in progress[::2]] == ["20", "40", "60"]
    # random actions before step 40: no policy output to measure
    assert all(r["act_saturated"] == "" for r in progress[:4])
    assert all(0.0 <= float(r["act_saturated"]) <= 1.0 for r in progress[4:])
    fractions = [float(r["obs_clipped"]) for r in progress]
    assert all(0.0 <= f <= 1.0 for f in fractions)
    # the first observations of a run lie far from statistics of a few steps: some are clipped
    assert max(fractions) > 0


def test_det_threshold_reaches_the_actor(tmp_path, capsys):
    run_dir = tmp_path / "r"
    assert main(["train", "--run-dir", str(run_dir), *SHORT, "--actor", "lif-san", "--coding", "pop-det",
                 "--det-threshold", "0.999", "--total-steps", "60"]) == 0
    config = json.loads((run_dir / "config.json").read_text())
    assert config["det_threshold"] == 0.999 and config["actor_options"]["det_threshold"] == 0.999
    assert mdcsan.load_policy(run_dir).actor.det_threshold == 0.999
    capsys.readouterr()
    assert main(["train", "--run-dir", str(tmp_path / "d"), *SHORT, "--actor", "dan", "--det-threshold", "0.9",
                 "--total-steps", "60"]) == 2
    assert "--det-threshold" in capsys.readouterr().err


def test_block_merge_equals_one_at_a_time():
    torch.manual_seed(1)
    data = torch.randn(2, 37, 5, dtype=torch.float64) * 4 + 2
    one, blocks = RunningNorm(2, 5), RunningNorm(2, 5)
    for i in range(37):
        one.update(data[:, i])
    for lo, hi in ((0, 1), (1, 20), (20, 37)):
        blocks.merge(data[:, lo:hi])
    for name in ("count", "mean", "m2"):
        torch.testing.assert_close(getattr(blocks, name), getattr(one, name), rtol=1e-12, atol=1e-10)


def test_norm_every_counts_the_pre_step_observations_in_blocks(tmp_path):
    """With --norm-every 8 the statistics hold the observation of every step, merged by 8: after
    60 steps, the 56 of the first seven blocks, equal to those observations' own mean and variance;
    a run stopped at step 60 (four held back) and resumed equals the uninterrupted one."""
    flags = [*SHORT, "--actor", "dan", "--norm-every", "8"]
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert main(["train", "--run-dir", str(whole), *flags, "--total-steps", "120"]) == 0
    assert main(["train", "--run-dir", str(parts), *flags, "--total-steps", "60"]) == 0
    state = torch.load(parts / "checkpoint.pt", weights_only=True)
    assert state["norm"]["count"].flatten().tolist() == [56.0, 56.0] and state["norm_block"].shape[1] == 4
    # the observations each step acted on are the stored ones, in order, with episode ends' final
    # observations left out: rebuild them from the replay store
    from mdcsan.replay import ReplayStore
    from mdcsan.runs import ReplayChunks

    store = ReplayStore(2, 11, 3, 500)
    ReplayChunks(parts / "replay", 2).restore(state["replay"], store)
    for k in range(2):
        acted = store.obs[k, :int(store.written[k])][store.starts[k, :int(store.written[k])]][:56].double()
        torch.testing.assert_close(state["norm"]["mean"][k], acted.mean(0))
        torch.testing.assert_close(state["norm"]["m2"][k], ((acted - acted.mean(0)) ** 2).sum(0))
    assert main(["train", "--resume", str(parts), "--total-steps", "120", "--no-progress"]) == 0
    def strip(rs, col):
        return [{k: v for k, v in r.items() if k != col} for r in rs]

    assert strip(rows(whole / "progress.csv"), "steps_per_s") == strip(rows(parts / "progress.csv"), "steps_per_s")
    a, b = (torch.load(d / "checkpoint.pt", weights_only=True) for d in (whole, parts))
    assert all(torch.equal(a["norm"][k], b["norm"][k]) for k in ("count", "mean", "m2"))


def test_popsan_protocol_sets_its_conventions_beneath_the_flags_given(tmp_path):
    lif = tmp_path / "lif"
    assert main(["train", "--run-dir", str(lif), *SHORT, "--actor", "lif-san", "--coding", "pop-det",
                 "--protocol", "popsan", "--update-start", "20", "--total-steps", "60"]) == 0
    config = json.loads((lif / "config.json").read_text())
    assert {k: config[k] for k in ("protocol", "update_start", "update_every", "norm_every", "obs_norm",
                                   "det_threshold")} == {"protocol": "popsan", "update_start": 20, "update_every": 50,
                                                         "norm_every": 50, "obs_norm": "clip", "det_threshold": 0.999}
    dan = tmp_path / "dan"  # no spiking coding: no det threshold
    assert main(["train", "--run-dir", str(dan), *SHORT, "--actor", "dan", "--protocol", "popsan",
                 "--total-steps", "1050", "--eval-every", "525"]) == 0
    config = json.loads((dan / "config.json").read_text())
    assert config["det_threshold"] is None and config["update_every"] == 50
    # a resume keeps the run's settings
    assert main(["train", "--resume", str(dan), "--total-steps", "1100", "--no-progress"]) == 0
    assert json.loads((dan / "config.json").read_text())["update_start"] == 1000


def test_popsan_protocol_trains_in_fp32_where_a_long_run_would_take_bf16():
    from mdcsan.config import LONG_RUN_STEPS, machine_settings, resolve_config
    from mdcsan.machine import Bf16Speed
    amx = Bf16Speed("amx_bf16", 8.0)
    given = {"actor": "lif-san", "seeds": [0, 1], "total_steps": LONG_RUN_STEPS}
    plain, _ = machine_settings(resolve_config(given, None), cores=2, bf16=amx)
    popsan, _ = machine_settings(resolve_config({**given, "protocol": "popsan"}, None), cores=2, bf16=amx)
    assert (plain.precision, popsan.precision) == ("bf16-mixed", "fp32")
    asked, _ = machine_settings(resolve_config({**given, "protocol": "popsan", "precision": "bf16-mixed"}, None),
                                cores=2, bf16=amx)
    assert asked.precision == "bf16-mixed"  # beneath any flag given


def test_grids_take_the_protocol_and_the_conventions():
    from mdcsan.config import train_flags
    from mdcsan.experiment import expand_grid

    grid = {"description": "x", "tasks": ["Hopper-v5"], "actors": ["dan", "lif-san"], "codings": ["pop-det"],
            "train": {"protocol": "popsan", "obs_norm": "running", "seeds": [0, 1]}}
    dan, lif = (c.train for c in expand_grid(grid))
    assert (dan.update_every, dan.norm_every, dan.obs_norm, dan.det_threshold) == (50, 50, "running", None)
    assert (lif.update_start, lif.det_threshold, lif.coding) == (1000, 0.999, "pop-det")
    flags = train_flags(lif)
    assert flags[flags.index("--protocol") + 1] == "popsan" and flags[flags.index("--obs-norm") + 1] == "running"
