"""Operation counts and energy: hand-computed counts on tiny networks, counts from real spikes, and
the ``energy`` subcommand on synthetic run folders."""

import argparse
import csv
import json

import pytest
import torch

from mdcsan.actors import make_actor
from mdcsan.analysis import energy
from mdcsan.analysis.energy import E_AC_PJ, E_MAC_PJ, actor_ops, energy_table
from mdcsan.ensemble import count_ops
from mdcsan.errors import UserError

TINY = {"hidden_sizes": [3], "pop_size": 2, "out_pop_size": 2}  # 2 obs dims, 1 action: 4 -> 3 -> 2


def test_count_ops_spikes_and_analog():
    # layer 0 analog (4 x 3, computed once), layer 1 fed by 7 spikes, fan-out 2
    ops = count_ops([(4, 3), (3, 2)], [None, 7.0], timesteps=5)
    assert ops == {"ac": 14.0, "mac": 12.0, "mac_naive": 60.0}
    assert count_ops([(4, 3)], [0.0], timesteps=5) == {"ac": 0.0, "mac": 0.0, "mac_naive": 0.0}


def test_count_ops_rejects_impossible_input():
    with pytest.raises(ValueError, match="one input spike count per layer"):
        count_ops([(4, 3)], [1.0, 2.0], timesteps=5)
    with pytest.raises(ValueError, match="between 0 and 20"):
        count_ops([(4, 3)], [21.0], timesteps=5)


def test_energy_constants():
    assert energy.energy_pj(10, 2) == pytest.approx(10 * 0.9 + 2 * 4.6)


def test_tiny_pop_det_actor_by_hand():
    actor = make_actor("mdc-san", 2, 1, coding="pop-det", **TINY)
    ops = actor_ops(actor, {"input": 0.4, "hidden1": 0.2, "output": 0.9})
    # input: 0.4 * 4 neurons * 5 steps = 8 spikes, fan-out 3 -> 24 AC
    # hidden1: 0.2 * 3 * 5 = 3 spikes, fan-out 2 -> 6 AC; output rate unused (decoder is MAC)
    # encoder 2 * 2 Gaussians + decoder 1 * 2 = 6 MAC
    assert ops["synaptic_ac"] == pytest.approx(30.0)
    assert ops["synaptic_mac"] == 0.0
    assert (ops["encoder_mac"], ops["decoder_mac"], ops["mac"], ops["mac_naive"]) == (4.0, 2.0, 6.0, 6.0)
    assert ops["energy_pj"] == pytest.approx(30 * E_AC_PJ + 6 * E_MAC_PJ)
    assert ops["timesteps"] == 5


def test_tiny_pop_actor_hoists_layer_one():
    actor = make_actor("lif-san", 2, 1, timesteps=4, **TINY)  # coding "pop": analog layer 1
    ops = actor_ops(actor, {"hidden1": 0.5})
    # layer 1: 4 * 3 = 12 MAC once (naive 4 steps * 12 = 48); hidden1: 0.5 * 3 * 4 = 6 spikes * 2 = 12 AC
    assert ops["synaptic_mac"] == 12.0 and ops["synaptic_mac_naive"] == 48.0
    assert ops["ac"] == pytest.approx(12.0)
    assert ops["mac"] == 4 + 12 + 2 and ops["mac_naive"] == 4 + 48 + 2
    assert ops["energy_naive_pj"] == pytest.approx(12 * E_AC_PJ + 54 * E_MAC_PJ)


def test_poi_encoder_is_one_mac_per_dimension():
    ops = actor_ops(make_actor("mdc-san", 2, 1, coding="poi", **TINY), {"input": 0.5, "hidden1": 0.0})
    # input: 0.5 * 2 dims * 5 = 5 spikes * 3 = 15 AC; encoder 2 MAC, decoder 2 MAC
    assert (ops["ac"], ops["encoder_mac"], ops["mac"]) == (15.0, 2.0, 4.0)


def test_mlps_count_every_product():
    dan = actor_ops(make_actor("dan", 2, 1, hidden_sizes=[3]))
    assert (dan["ac"], dan["mac"], dan["timesteps"]) == (0.0, 2 * 3 + 3 * 1, 1)
    pop_dan = actor_ops(make_actor("pop-dan", 2, 1, **TINY))
    assert (pop_dan["encoder_mac"], pop_dan["synaptic_mac"], pop_dan["decoder_mac"]) == (4.0, 4 * 3 + 3 * 2, 2.0)
    assert pop_dan["energy_pj"] == pytest.approx(24 * E_MAC_PJ)


def test_counts_match_real_spikes():
    """Rates from ``forward_with_stats`` give the ACs counted directly from the spike trains."""
    torch.manual_seed(0)
    actor = make_actor("mdc-san", 3, 2, coding="pop-det", hidden_sizes=[8, 6], pop_size=4, out_pop_size=3)
    obs = torch.randn(1, 1, 3)
    with torch.no_grad():
        _, stats = actor.forward_with_stats(obs)
        o = actor.input_spikes(actor.stimulation(obs))  # [1, T, 1, 12]
        direct = o.sum().item() * actor.layers[0].out_features
        spikes_per_layer = [sum(s.spikes.sum().item() for s in states) for states in actor.trace(obs)]
    for i in range(len(actor.layers) - 1):
        direct += spikes_per_layer[i] * actor.layers[i + 1].out_features
    assert direct > 0
    rates = {name: value.mean().item() for name, value in stats.items()}
    assert actor_ops(actor, rates)["ac"] == pytest.approx(direct)


def test_actor_ops_needs_the_presynaptic_rates():
    actor = make_actor("mdc-san", 2, 1, coding="pop-uni", **TINY)
    with pytest.raises(UserError, match="needs the firing rates of input"):
        actor_ops(actor, {"hidden1": 0.1})
    with pytest.raises(UserError, match=r"must lie in \[0, 1\]"):
        actor_ops(actor, {"input": 1.5, "hidden1": 0.1})


def write_run(path, actor="mdc-san", options=None, seeds=(0, 1), rows=None):
    path.mkdir()
    config = {"env": "Hopper-v5", "actor": actor, "actor_options": {**TINY, "coding": "pop-det"} if options is None
              else options, "seeds": list(seeds), "obs_dim": 2, "act_dim": 1}
    (path / "config.json").write_text(json.dumps(config))
    if rows is None:
        rows = []
        for seed in seeds:
            rows += [(seed, 1000, "input", 0.9), (seed, 1000, "hidden1", 0.9), (seed, 1000, "output", 0.9)]
            rows += [(seed, 2000, "input", 0.4), (seed, 2000, "hidden1", 0.2 * (seed + 1)), (seed, 2000, "output", 0.1)]
    with (path / "firing_rates.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["seed", "step", "layer", "rate"])
        writer.writerows(rows)
    return path


def test_energy_table_uses_last_evaluation(tmp_path):
    rows = energy_table(write_run(tmp_path / "run"))
    assert [(r["seed"], r["step"]) for r in rows] == [(0, 2000), (1, 2000)]
    # seed 0: 8 input spikes * 3 + 3 hidden spikes * 2 = 30 AC; seed 1: 24 + 6 * 2 = 36 AC
    assert [r["ac"] for r in rows] == pytest.approx([30.0, 36.0])
    r = rows[0]
    assert (r["rate_input"], r["rate_hidden1"], r["rate_hidden2"], r["rate_output"]) == (0.4, 0.2, None, 0.1)
    assert (r["actor"], r["coding"], r["mac"]) == ("mdc-san", "pop-det", 6.0)
    assert (r["dan_mac"], r["pop_dan_mac"]) == (9.0, 24.0)
    assert r["dan_over_actor"] == pytest.approx(9 * E_MAC_PJ / (30 * E_AC_PJ + 6 * E_MAC_PJ))
    assert r["pop_dan_over_actor"] == pytest.approx(24 * E_MAC_PJ / (30 * E_AC_PJ + 6 * E_MAC_PJ))
    assert list(r) == list(energy.TABLE_FIELDS)


def test_energy_table_until_takes_the_last_evaluation_before_it(tmp_path):
    run = write_run(tmp_path / "run")
    rows = energy_table(run, until=1999)
    # every rate 0.9 at step 1000: 18 input spikes * 3 + 13.5 hidden spikes * 2 = 81 AC per seed
    assert [(r["seed"], r["step"]) for r in rows] == [(0, 1000), (1, 1000)]
    assert [r["ac"] for r in rows] == pytest.approx([81.0, 81.0])
    with pytest.raises(UserError, match="at or before step 999"):
        energy_table(run, until=999)


def parse(argv):
    parser = argparse.ArgumentParser(prog="mdcsan")
    energy.add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)


def test_energy_command_writes_csv_and_figure(tmp_path, capsys):
    run_dir, out = write_run(tmp_path / "run"), tmp_path / "out"
    args = parse(["energy", str(run_dir), "--out", str(out)])
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    assert "dan/actor" in printed and len(printed.strip().splitlines()) == 3
    with (out / "energy.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [float(r["ac"]) for r in table] == pytest.approx([30.0, 36.0])
    assert (out / "energy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_energy_command_json(tmp_path, capsys):
    args = parse(["energy", str(write_run(tmp_path / "run")), "--json"])
    assert args.func(args) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["seed"] for r in rows] == [0, 1]
    args = parse(["energy", str(tmp_path / "run"), "--json", "--until", "1500"])
    assert args.func(args) == 0
    assert [r["step"] for r in json.loads(capsys.readouterr().out)] == [1000, 1000]


@pytest.mark.parametrize("make, message", [
    (lambda p: p.mkdir(), "no config.json"),
    (lambda p: write_run(p, actor="dan", options={"hidden_sizes": [3]}), "does not spike"),
    (lambda p: write_run(p, options={"hidden_sizes": [3], "colour": 1}), "cannot rebuild the actor"),
    (lambda p: write_run(p, seeds=(0, 7), rows=[(0, 5, "input", 0.1), (0, 5, "hidden1", 0.1)]),
     "no firing rates for seed"),
    (lambda p: write_run(p, rows=[(0, "x", "input", 0.1)]), "line 2"),
    (lambda p: write_run(p, rows=[(s, 5, "hidden1", 0.1) for s in (0, 1)]), "needs the firing rates of input"),
])
def test_energy_table_user_errors(tmp_path, make, message):
    run_dir = tmp_path / "run"
    make(run_dir)
    with pytest.raises(UserError, match=message):
        energy_table(run_dir)


def test_missing_firing_rates(tmp_path):
    run_dir = write_run(tmp_path / "run")
    (run_dir / "firing_rates.csv").unlink()
    with pytest.raises(UserError, match="no firing_rates.csv"):
        energy_table(run_dir)
