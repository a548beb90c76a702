"""`mdcsan report` on synthetic run folders: Table 1 numbers computed by hand, figures, errors, CLI."""

import argparse
import csv
import json
import math

import pytest

from mdcsan.analysis import published, report
from mdcsan.analysis.report import configuration_label, load_run, make_report
from mdcsan.cli import main
from mdcsan.errors import UserError

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def write_run(path, env, actor, seeds, rows, options=None):
    """A run folder as training writes it; ``rows`` are (seed, step, return_mean) with the return
    given as text, so that empty cells and 'nan' can be written."""
    path.mkdir(parents=True)
    config = {"env": env, "actor": actor, "actor_options": options or {}, "seeds": seeds,
              "total_steps": 40000, "eval_every": 10000}
    (path / "config.json").write_text(json.dumps(config))
    with (path / "evaluations.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["seed", "step", "return_mean", "return_std", "length_mean", "wall_s"])
        for seed, step, ret in rows:
            w.writerow([seed, step, ret, "1.0", "1000", "0.5"])
    return path


@pytest.fixture
def runs(tmp_path):
    # mdc-san on Hopper in two folders (seeds 0, 1 and seed 2), merged:
    #   step 10000: seeds 0, 1, 2 -> (100 + 300 + 200) / 3 = 200
    #   step 20000: seed 1 missing (empty cell) -> (300 + 400) / 2 = 350
    #   step 30000: seed 1 stopped early -> (500 + 600) / 2 = 550   <- max, over 2 of 3 seeds
    #   step 40000: seed 2 'nan' -> no value at this step
    # final returns: seed 0 500 @30000, seed 1 300 @10000, seed 2 600 @30000 -> IQM (n=3, no cut) 466.67
    a = write_run(tmp_path / "a", "Hopper-v5", "mdc-san", [0, 1],
                  [(0, 10000, "100"), (0, 20000, "300"), (0, 30000, "500"), (1, 10000, "300"), (1, 20000, "")])
    b = write_run(tmp_path / "b", "Hopper-v5", "mdc-san", [2],
                  [(2, 10000, "200"), (2, 20000, "400"), (2, 30000, "600"), (2, 40000, "nan")])
    # dan on Hopper: averages 60, 70 -> max 70 at 20000; finals 80, 60 -> IQM 70, CI [60, 80]
    c = write_run(tmp_path / "c", "Hopper-v5", "dan", [0, 1],
                  [(0, 10000, "50"), (0, 20000, "80"), (1, 10000, "70"), (1, 20000, "60")])
    # lif-san with a non-default coding on another task
    d = write_run(tmp_path / "d", "Walker2d-v5", "lif-san", [0],
                  [(0, 10000, "10"), (0, 20000, "30"), (0, 30000, "20")], options={"coding": "pop-det"})
    return [a, b, c, d]


def read_table(path):
    with path.open(newline="") as f:
        return {(r["task"], r["configuration"]): r for r in csv.DictReader(f)}


def test_table_one_numbers_by_hand(runs, tmp_path):
    out = tmp_path / "out"
    written = make_report(runs, out, smooth=3)
    table = read_table(written["table_csv"])
    assert set(table) == {("Hopper-v5", "mdc-san"), ("Hopper-v5", "dan"), ("Walker2d-v5", "lif-san (coding=pop-det)")}

    mdc = table[("Hopper-v5", "mdc-san")]
    assert float(mdc["max_avg_return"]) == pytest.approx(550.0)
    assert (mdc["max_avg_step"], mdc["max_avg_seeds"], mdc["n_seeds"]) == ("30000", "2", "3")
    assert float(mdc["final_iqm"]) == pytest.approx(1400 / 3)
    assert float(mdc["final_ci_low"]) <= float(mdc["final_iqm"]) <= float(mdc["final_ci_high"])
    assert (mdc["final_step_min"], mdc["final_step_max"]) == ("10000", "30000")
    assert mdc["runs"].split(";") == [str(runs[0]), str(runs[1])]

    dan = table[("Hopper-v5", "dan")]
    assert float(dan["max_avg_return"]) == 70.0 and dan["max_avg_step"] == "20000"
    assert float(dan["final_iqm"]) == 70.0
    assert (float(dan["final_ci_low"]), float(dan["final_ci_high"])) == (60.0, 80.0)

    lif = table[("Walker2d-v5", "lif-san (coding=pop-det)")]
    assert float(lif["max_avg_return"]) == 30.0 and lif["actor"] == "lif-san"
    assert [r["configuration"] for r in written["rows"]] == ["dan", "mdc-san", "lif-san (coding=pop-det)"]

    md = written["table_md"].read_text()
    assert "| Hopper-v5 | mdc-san | **550.0** | 30000 (2/3) | 466.7 [" in md
    assert "| Hopper-v5 | dan | 70.0 | 20000 (2/2) | 70.0 [60.0, 80.0] | 70.0 [60.0, 80.0] | 2 | 20000 |" in md
    assert "| 10000–30000 |" in md


def test_every_figure_is_written(runs, tmp_path):
    written = make_report(runs, tmp_path / "out")
    assert set(written["figures"]) == {"Hopper-v5", "Walker2d-v5"}
    for path in [*written["figures"].values(), written["table_md"], written["table_csv"]]:
        assert path.is_file() and path.parent == tmp_path / "out"
    for path in written["figures"].values():
        assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 10_000
    assert written["figures"]["Hopper-v5"].name == "curves_Hopper-v5.png"


def test_labels_name_only_options_that_differ_from_the_actor_default():
    assert configuration_label("mdc-san", {"coding": "pop", "neuron": "dn", "timesteps": 5}) == "mdc-san"
    assert configuration_label("lif-san", {"neuron": "lif"}) == "lif-san"
    assert configuration_label("mdc-san", {"timesteps": 8, "neuron": "lif", "coding": "pop-poi"}) == \
        "mdc-san (coding=pop-poi, neuron=lif, timesteps=8)"
    assert configuration_label("mdc-san", {"theta": [-0.172, 0.529, 0.021, 0.132]}) == "mdc-san"
    assert configuration_label("dan", {"hidden_sizes": [64, 64]}) == "dan (hidden_sizes=[64, 64])"


def test_missing_values_are_nan_and_bad_ones_name_the_file(tmp_path):
    run = load_run(write_run(tmp_path / "r", "Hopper-v5", "dan", [0], [(0, 10000, ""), (0, 20000, "5")]))
    assert math.isnan(run.evaluations[0]["return_mean"]) and run.evaluations[1]["return_mean"] == 5.0
    bad = write_run(tmp_path / "bad", "Hopper-v5", "dan", [0], [(0, 10000, "lots")])
    with pytest.raises(UserError, match=r"bad.*evaluations.csv, line 2"):
        load_run(bad)


@pytest.mark.parametrize("problem", ["missing", "file", "no-config", "no-evaluations", "empty", "bad-config",
                                     "foreign-seed", "twice"])
def test_errors_name_the_folder(tmp_path, problem):
    target = tmp_path / "run7"
    if problem == "file":
        target.write_text("x")
    elif problem == "no-config":
        target.mkdir()
    elif problem == "no-evaluations":
        write_run(target, "Hopper-v5", "dan", [0], []).joinpath("evaluations.csv").unlink()
    elif problem == "empty":
        write_run(target, "Hopper-v5", "dan", [0], [])
    elif problem == "bad-config":
        write_run(target, "Hopper-v5", "dan", [0], [(0, 1, "1")]).joinpath("config.json").write_text("[1]")
    elif problem == "foreign-seed":
        write_run(target, "Hopper-v5", "dan", [0], [(5, 1, "1")])
    elif problem == "twice":
        write_run(target, "Hopper-v5", "dan", [0], [(0, 1, "1"), (0, 1, "2")])
    with pytest.raises(UserError, match="run7"):
        make_report([target], tmp_path / "out")


def test_pooled_seeds_must_be_distinct(tmp_path):
    a = write_run(tmp_path / "a", "Hopper-v5", "dan", [0], [(0, 10, "1")])
    b = write_run(tmp_path / "b", "Hopper-v5", "dan", [0], [(0, 10, "2")])
    with pytest.raises(UserError, match=r"seed 0 of Hopper-v5 dan is in both .*a and .*b"):
        make_report([a, b], tmp_path / "out")
    with pytest.raises(UserError, match="given twice"):
        make_report([a, a], tmp_path / "out")
    with pytest.raises(UserError, match="--smooth"):
        make_report([a], tmp_path / "out", smooth=0)


def test_cli_plumbing(runs, tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="mdcsan")
    report.add_parser(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "cli"
    args = parser.parse_args(["report", *map(str, runs), "--out", str(out), "--smooth", "2"])
    assert (args.smooth, args.out, len(args.run_dirs)) == (2, out, 4)
    assert args.func(args) == 0
    assert {p.name for p in out.iterdir()} == {"curves_Hopper-v5.png", "curves_Walker2d-v5.png", "table.md",
                                               "table.csv"}
    assert str(out / "table.md") in capsys.readouterr().out
    with pytest.raises(SystemExit):
        parser.parse_args(["report", str(runs[0])])  # --out is required
    with pytest.raises(SystemExit):
        parser.parse_args(["report", "--out", str(out)])  # at least one RUN_DIR


def test_conventions_make_configurations_and_the_mean_after_the_random_phase(tmp_path):
    """Runs that differ in a training convention (here the observation normalisation) are separate
    configurations; an unknown actor (Stable-Baselines3's TD3) is one of its own. The mean after
    the random phase averages each seed's evaluations after its run's start steps."""
    clip = write_run(tmp_path / "clip", "Hopper-v5", "dan", [0, 1],
                     [(0, 10000, "5"), (0, 20000, "100"), (0, 30000, "300"), (1, 10000, "9"), (1, 20000, "50")])
    none = write_run(tmp_path / "none", "Hopper-v5", "dan", [0], [(0, 10000, "7"), (0, 20000, "40")])
    sb3 = write_run(tmp_path / "sb3", "Hopper-v5", "sb3-td3", [0], [(0, 5000, "1"), (0, 10000, "20")])
    for path, extra in ((clip, {"start_steps": 10000}), (none, {"start_steps": 10000, "obs_norm": "none"}),
                        (sb3, {"start_steps": 5000})):
        config = json.loads((path / "config.json").read_text())
        (path / "config.json").write_text(json.dumps({**config, **extra}))
    table = read_table(make_report([clip, none, sb3], tmp_path / "out")["table_csv"])
    assert set(table) == {("Hopper-v5", "dan"), ("Hopper-v5", "dan (obs_norm=none)"), ("Hopper-v5", "sb3-td3")}
    # seed 0: (100 + 300) / 2 = 200, seed 1: 50 -> IQM of two values is their mean, 125
    dan = table[("Hopper-v5", "dan")]
    assert float(dan["after_start_iqm"]) == 125.0
    assert (float(dan["after_start_ci_low"]), float(dan["after_start_ci_high"])) == (50.0, 200.0)
    assert float(table[("Hopper-v5", "dan (obs_norm=none)")]["after_start_iqm"]) == 40.0
    assert float(table[("Hopper-v5", "sb3-td3")]["after_start_iqm"]) == 20.0
    assert "mean after random phase" in (tmp_path / "out" / "table.md").read_text()


def test_a_protocol_is_named_once_with_what_differs_from_it(tmp_path):
    run = write_run(tmp_path / "p", "Hopper-v5", "lif-san", [0], [(0, 20000, "5")],
                    options={"coding": "pop-det", "det_threshold": 0.999})
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "protocol": "popsan", "update_start": 1000,
                                                 "update_every": 50, "norm_every": 50, "obs_norm": "none"}))
    assert load_run(run).configuration == "lif-san (coding=pop-det, obs_norm=none, protocol=popsan)"


def test_until_compares_runs_at_one_budget(runs, tmp_path):
    # --until 20000 drops mdc-san's 30000 and 40000: averages 200, 350 -> max 350 at 20000; finals
    # seed 0 300, seed 1 300 (its 20000 cell is empty), seed 2 400 -> IQM (n=3, no cut) 333.33
    table = read_table(make_report(runs, tmp_path / "out", until=20000)["table_csv"])
    mdc = table[("Hopper-v5", "mdc-san")]
    assert float(mdc["max_avg_return"]) == pytest.approx(350.0) and mdc["max_avg_step"] == "20000"
    assert float(mdc["final_iqm"]) == pytest.approx(1000 / 3)
    assert (mdc["final_step_min"], mdc["final_step_max"]) == ("10000", "20000")
    assert float(table[("Walker2d-v5", "lif-san (coding=pop-det)")]["max_avg_return"]) == 30.0
    with pytest.raises(UserError, match="no evaluation at or before step 5000"):
        make_report(runs, tmp_path / "early", until=5000)
    with pytest.raises(UserError, match="--until"):
        make_report(runs, tmp_path / "zero", until=0)
    parser = argparse.ArgumentParser(prog="mdcsan")
    report.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["report", *map(str, runs), "--out", str(tmp_path / "cli"), "--until", "20000"])
    assert args.func(args) == 0
    assert read_table(tmp_path / "cli" / "table.csv")[("Hopper-v5", "mdc-san")]["max_avg_step"] == "20000"


def test_published_numbers_and_the_papers_orderings_beside_ours(runs, tmp_path):
    md = make_report(runs, tmp_path / "out")["table_md"].read_text()
    beside = md.split("## Beside the published numbers")[1].split("## The paper's orderings")[0]
    # ours at the last evaluation's step; the paper (Hopper: DAN 3396, MDC-SAN 3636) and the re-run
    # (TD3 3410, MDC-SAN 3446, PopSAN 3307 on Walker2d; no paper number for the LIF actor)
    assert "| Hopper-v5 | dan | 20k | 70.0 | 70.0 [60.0, 80.0] | 3396 | 3410 |" in beside
    assert "| Hopper-v5 | mdc-san | 30k | 550.0 | 466.7 [" in beside and "| 3636 | 3446 |" in beside
    assert "| Walker2d-v5 | lif-san (coding=pop-det) | 30k | 30.0 | 20.0 [20.0, 20.0] | – | 3307 |" in beside
    # mdc-san's last evaluation is at 30k, dan's at 20k: no ordering compares different budgets
    assert "## The paper's orderings" not in md
    md = make_report(runs, tmp_path / "at-20k", until=20000)["table_md"].read_text()
    orderings = md.split("## The paper's orderings at this budget")[1]
    # at 20k only MDC-SAN above DAN can be checked (no pop-dan; no mdc-san on Walker2d): mdc-san's seed
    # averages 200, 350 and finals 300, 300, 400 against dan's 70 and 60-80; 3 seeds against 2
    rows = [line for line in orderings.splitlines() if line.startswith(("| Hopper", "| Walker"))]
    assert len(rows) == 1
    assert rows[0].startswith("| Hopper-v5 | Fig. 3, Table 1 | mdc-san, 3 seeds | dan, 2 seeds | holds: 350.0 vs 70.0 "
                              "| holds, intervals apart: 333.3 [")


def test_orderings_compare_only_runs_of_the_same_conventions(tmp_path):
    a = write_run(tmp_path / "a", "Hopper-v5", "mdc-san", [0], [(0, 10000, "500")])
    (a / "config.json").write_text(json.dumps({**json.loads((a / "config.json").read_text()), "obs_norm": "clip"}))
    b = write_run(tmp_path / "b", "Hopper-v5", "dan", [0], [(0, 10000, "100")])
    md = make_report([a, b], tmp_path / "out")["table_md"].read_text()
    assert "## Beside the published numbers" in md and "## The paper's orderings" not in md
    c = write_run(tmp_path / "c", "Hopper-v5", "mdc-san", [0], [(0, 10000, "50")])
    md = make_report([a, b, c], tmp_path / "out2")["table_md"].read_text()
    assert "| Hopper-v5 | Fig. 3, Table 1 | mdc-san | dan | reversed: 50.0 vs 100.0 | reversed, intervals apart" in md
    assert "mdc-san (obs_norm=clip) | dan |" not in md


def test_runs_of_another_algorithm_are_not_set_beside_the_published_td3_numbers(tmp_path):
    td3 = write_run(tmp_path / "td3", "Hopper-v5", "dan", [0], [(0, 10000, "100")])
    sac = write_run(tmp_path / "sac", "Hopper-v5", "dan", [0], [(0, 10000, "900")])
    (sac / "config.json").write_text(json.dumps({**json.loads((sac / "config.json").read_text()), "algo": "sac"}))
    md = make_report([td3, sac], tmp_path / "out")["table_md"].read_text()
    beside = md.split("## Beside the published numbers")[1]
    assert "| Hopper-v5 | dan | 10k | 100.0 |" in beside and "dan (algo=sac)" not in beside
    assert "| Hopper-v5 | dan (algo=sac) | **900.0** |" in md  # still in Table 1


def test_the_energy_table_of_a_configuration_pools_the_seeds_of_its_folders(tmp_path):
    """Seed blocks (`mdcsan experiment --seeds-per-run`) give one energy table with every seed."""
    options = {"hidden_sizes": [3], "pop_size": 2, "out_pop_size": 2}
    blocks = []
    for name, seeds in (("seeds0-1", [0, 1]), ("seed2", [2])):
        run = write_run(tmp_path / name, "Hopper-v5", "mdc-san", seeds,
                        [(s, 10000, "100") for s in seeds], options)
        config = json.loads((run / "config.json").read_text())
        (run / "config.json").write_text(json.dumps({**config, "obs_dim": 2, "act_dim": 1}))
        with (run / "firing_rates.csv").open("w", newline="") as f:
            csv.writer(f).writerows([("seed", "step", "layer", "rate")] + [
                (s, 10000, layer, 0.1 * (s + 1)) for s in seeds for layer in ("hidden1", "output")])
        blocks.append(run)
    written = make_report(blocks, tmp_path / "out")
    assert len(written["energy"]) == 2  # one configuration: one table and one figure
    table, figure = written["energy"]
    assert table.suffix == ".csv" and figure.read_bytes().startswith(PNG_MAGIC)
    with table.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["seed"], float(r["rate_hidden1"])) for r in rows] == [("0", 0.1), ("1", 0.2), ("2", pytest.approx(0.3))]


def test_an_ordering_names_the_seed_counts_where_they_differ(tmp_path):
    """A cell still training (fewer seeds) is compared, and the row says how many seeds each side pools."""
    dn = write_run(tmp_path / "dn", "Hopper-v5", "mdc-san", [0, 1], [(0, 10000, "500"), (1, 10000, "700")])
    dan = write_run(tmp_path / "dan", "Hopper-v5", "dan", [0], [(0, 10000, "100")])
    md = make_report([dn, dan], tmp_path / "out")["table_md"].read_text()
    assert "| Hopper-v5 | Fig. 3, Table 1 | mdc-san, 2 seeds | dan, 1 seed | holds: 600.0 vs 100.0 |" in md
    dan2 = write_run(tmp_path / "dan2", "Hopper-v5", "dan", [1], [(1, 10000, "300")])
    md = make_report([dn, dan, dan2], tmp_path / "out2")["table_md"].read_text()
    assert "| Hopper-v5 | Fig. 3, Table 1 | mdc-san | dan | holds: 600.0 vs 200.0 |" in md
    assert " seeds |" not in md.split("## The paper's orderings at this budget")[1]


def test_an_ordering_verdict_reads_the_intervals():
    def row(best, final, low, high):
        return {"max_avg_return": best, "final_iqm": final, "final_ci_low": low, "final_ci_high": high}

    verdict = published.ordering_verdict
    assert verdict(row(10, 5, 4, 6), row(8, 2, 1, 3)) == {"table_1": "holds", "final": "holds, intervals apart"}
    assert verdict(row(10, 5, 2, 6), row(8, 3, 1, 4))["final"] == "holds, intervals overlap"
    assert verdict(row(7, 3, 1, 4), row(8, 5, 2, 6)) == {"table_1": "reversed", "final": "reversed, intervals overlap"}
    assert verdict(row(7, 2, 1, 3), row(8, 5, 4, 6))["final"] == "reversed, intervals apart"
    assert verdict(row(8, 5, 4, 6), row(8, 5, 4, 6)) == {"table_1": "tied", "final": "tied"}
    assert verdict(row(math.nan, math.nan, math.nan, math.nan), row(8, 5, 4, 6)) == \
        {"table_1": "no data", "final": "no data"}
    assert published.task_family("HalfCheetah-v5") == "HalfCheetah"
    assert published.task_family("AntNoContactForces-v5") == "Ant"  # mdcsan's variant of Ant-v5


def test_fig6_compares_dynamic_and_lif_neurons_of_the_same_spiking_actor(tmp_path):
    """Fig. 6: MDC-SAN (C_pop, DN) above the same actor with LIF neurons, and only that pair; the LIF
    configuration is no MDC-SAN in Fig. 3's claims, and PopSAN's actor is a baseline of its own."""
    def run(name, actor, returns, options=None):
        rows = [(s, 10000 * (i + 1), str(r)) for s, seq in enumerate(returns) for i, r in enumerate(seq)]
        return write_run(tmp_path / name, "Hopper-v5", actor, [0, 1], rows, options)
    dn = run("dn", "mdc-san", [(100, 900), (200, 1100)])
    lif = run("lif", "mdc-san", [(100, 300), (150, 500)], {"neuron": "lif"})
    lif_t8 = run("lif8", "mdc-san", [(100, 2000), (100, 2000)], {"neuron": "lif", "timesteps": 8})
    popsan = run("popsan", "lif-san", [(50, 100), (60, 110)], {"coding": "pop-det"})
    dan = run("dan", "dan", [(100, 400), (100, 600)])
    written = make_report([dn, lif, lif_t8, popsan, dan], tmp_path / "out")
    lines = [line for line in written["table_md"].read_text().splitlines() if line.startswith("| Hopper-v5 |")]
    fig6 = [line for line in lines if published.FIG6_CLAIM in line]
    # seed averages 150, 1000 against 125, 400: holds; finals 900, 1100 against 300, 500: intervals apart
    assert fig6 == ["| Hopper-v5 | Fig. 6, DN above LIF (C_pop) | mdc-san | mdc-san (neuron=lif) "
                    "| holds: 1000.0 vs 400.0 "
                    "| holds, intervals apart: 1000.0 [900.0, 1100.0] vs 400.0 [300.0, 500.0] |"]
    fig3 = [line for line in lines if "| Fig. 3, Table 1 |" in line]
    assert [line.split(" | ")[2:4] for line in fig3] == [["mdc-san", "dan"]]
    baseline = [line for line in lines if "PopSAN's LIF actor" in line]
    assert [line.split(" | ")[2:4] for line in baseline] == [["mdc-san", "lif-san (coding=pop-det)"]]
    assert "not in the paper" in baseline[0]
    # the paper's and the re-run's MDC-SAN numbers (3636, 3446) are of dynamic neurons: none beside LIF
    beside = written["table_md"].read_text().split("## Beside the published numbers")[1].split("## The paper's")[0]
    assert "| Hopper-v5 | mdc-san | 20k | 1000.0 | 1000.0 [900.0, 1100.0] | 3636 | 3446 |" in beside
    assert "mdc-san (neuron=lif" not in beside
    assert set(written["fig6"]) == {"Hopper-v5"}
    assert written["fig6"]["Hopper-v5"].name == "fig6_Hopper-v5.png"
    assert written["fig6"]["Hopper-v5"].read_bytes().startswith(PNG_MAGIC)
    # without the LIF configuration there is no Fig. 6 pair and no panel
    assert make_report([dn, lif_t8, dan], tmp_path / "out2")["fig6"] == {}


def test_firing_rates_over_training_pool_the_seeds_of_a_configuration(tmp_path):
    """rates_TASK.csv: per layer and evaluation step, the mean and std over the seeds of all of a
    configuration's folders; runs without firing rates (dan) are left out; --until cuts the steps."""
    def rates(run, values):
        config = json.loads((run / "config.json").read_text())  # the sizes the energy table needs
        (run / "config.json").write_text(json.dumps({**config, "obs_dim": 2, "act_dim": 1}))
        with (run / "firing_rates.csv").open("w", newline="") as f:
            csv.writer(f).writerows([("seed", "step", "layer", "rate"), *values])

    tiny = {"hidden_sizes": [3], "pop_size": 2, "out_pop_size": 2}
    a = write_run(tmp_path / "a", "Hopper-v5", "mdc-san", [0, 1],
                  [(s, t, "100") for s in (0, 1) for t in (10000, 20000)], tiny)
    rates(a, [(0, 10000, "output", 0.2), (0, 10000, "hidden1", 0.1), (1, 10000, "hidden1", 0.3),
              (0, 20000, "hidden1", 0.5), (1, 20000, "hidden1", 0.7)])
    b = write_run(tmp_path / "b", "Hopper-v5", "mdc-san", [2], [(2, 10000, "100")], tiny)
    rates(b, [(2, 10000, "hidden1", 0.8), (2, 10000, "output", 0.2)])
    dan = write_run(tmp_path / "dan", "Hopper-v5", "dan", [0], [(0, 10000, "50")])
    written = make_report([a, b, dan], tmp_path / "out")
    assert written["rates"]["Hopper-v5"].read_bytes().startswith(PNG_MAGIC)
    with (tmp_path / "out" / "rates_Hopper-v5.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert {r["configuration"] for r in rows} == {configuration_label("mdc-san", tiny)}
    assert [(r["layer"], int(r["step"]), float(r["rate_mean"]), float(r["rate_std"]), int(r["n_seeds"]))
            for r in rows] == [  # hidden1 before output, as the layers run
        ("hidden1", 10000, pytest.approx(0.4), pytest.approx(math.sqrt((0.3**2 + 0.1**2 + 0.4**2) / 3)), 3),
        ("hidden1", 20000, pytest.approx(0.6), pytest.approx(0.1), 2),
        ("output", 10000, pytest.approx(0.2), pytest.approx(0.0), 2)]
    make_report([a, b, dan], tmp_path / "out1", until=10000)
    with (tmp_path / "out1" / "rates_Hopper-v5.csv").open(newline="") as f:
        assert {int(r["step"]) for r in csv.DictReader(f)} == {10000}
    assert make_report([dan], tmp_path / "out2")["rates"] == {}
    assert not (tmp_path / "out2" / "rates_Hopper-v5.csv").exists()


def test_the_probability_of_improvement_of_each_ordering(tmp_path):
    """P(higher > lower) over the seeds' final returns, with the MuJoCo versions of each side.
    Hopper: mdc-san 300, 500, 700 against dan 400, 600: 3 of the 6 pairs above -> 0.50; Walker2d:
    mdc-san 100, 200 against dan 150, 300: 1 of 4 -> 0.25."""
    runs = [write_run(tmp_path / "h-mdc", "Hopper-v5", "mdc-san", [0, 1, 2],
                      [(0, 10000, "300"), (1, 10000, "500"), (2, 10000, "700")]),
            write_run(tmp_path / "h-dan", "Hopper-v5", "dan", [0, 1], [(0, 10000, "400"), (1, 10000, "600")]),
            write_run(tmp_path / "w-mdc", "Walker2d-v5", "mdc-san", [0, 1], [(0, 10000, "100"), (1, 10000, "200")]),
            write_run(tmp_path / "w-dan", "Walker2d-v5", "dan", [0, 1], [(0, 10000, "150"), (1, 10000, "300")])]
    for run, version in zip(runs[:2], ("4.1.0", "4.2.0"), strict=True):
        config = json.loads((run / "config.json").read_text())
        (run / "config.json").write_text(json.dumps({**config, "versions": {"mujoco": version}}))
    written = make_report(runs, tmp_path / "out")
    section = written["table_md"].read_text().split("## Probability of improvement")[1].split("## Across")[0]
    assert "| Fig. 3, Table 1 | Hopper-v5 | mdc-san, 3 seeds | dan, 2 seeds | 0.50 [" in section
    assert "| 4.1.0; 4.2.0 |" in section
    # mdc-san resampled to 200, 200 and dan to 150, 150: 1
    assert "| Fig. 3, Table 1 | Walker2d-v5 | mdc-san | dan | 0.25 [0.00, 1.00] | –; – |" in section
    with written["improvement"].open(newline="") as f:
        rows = {r["task"]: r for r in csv.DictReader(f)}
    assert float(rows["Hopper-v5"]["p_improvement"]) == 0.5
    low, high = float(rows["Hopper-v5"]["p_ci_low"]), float(rows["Hopper-v5"]["p_ci_high"])
    assert 0.0 <= low < 0.5 < high <= 1.0
    assert (rows["Hopper-v5"]["higher_mujoco"], rows["Hopper-v5"]["lower_mujoco"]) == ("4.1.0", "4.2.0")


def test_final_returns_normalised_by_dans_across_tasks(tmp_path):
    """Each seed's final return over dan's final IQM on its task (Hopper 500, Walker2d 225), pooled
    over the tasks: mdc-san 0.6, 1.0, 1.4 and 0.44, 0.89 -> IQM mean(0.6, 0.89, 1.0) = 0.83; runs
    above 1: a third on Hopper, none on Walker2d -> 0.17. dan: 0.8, 1.2, 0.67, 1.33 -> IQM 1.0,
    half above 1. pop-dan (its record predates --pop-output: linear units), on Hopper alone, is
    left out."""
    runs = [write_run(tmp_path / "h-mdc", "Hopper-v5", "mdc-san", [0, 1, 2],
                      [(0, 10000, "300"), (1, 10000, "500"), (2, 10000, "700")]),
            write_run(tmp_path / "h-dan", "Hopper-v5", "dan", [0, 1], [(0, 10000, "400"), (1, 10000, "600")]),
            write_run(tmp_path / "h-pop", "Hopper-v5", "pop-dan", [0], [(0, 10000, "50")]),
            write_run(tmp_path / "w-mdc", "Walker2d-v5", "mdc-san", [0, 1], [(0, 10000, "100"), (1, 10000, "200")]),
            write_run(tmp_path / "w-dan", "Walker2d-v5", "dan", [0, 1], [(0, 10000, "150"), (1, 10000, "300")])]
    written = make_report(runs, tmp_path / "out")
    section = written["table_md"].read_text().split("## Across tasks")[1]
    assert "Hopper-v5 500.0, Walker2d-v5 225.0" in section
    assert "left out: pop-dan (pop_output=linear) on Hopper-v5." in section
    assert "| dan | 2 | 4 | 1.00 [" in section and "| 0.50 [" in section
    assert "| mdc-san | 2 | 5 | 0.83 [" in section and "| 0.17 [" in section
    aggregate_csv, profiles_csv, figure = written["aggregate"]
    with aggregate_csv.open(newline="") as f:
        rows = {r["configuration"]: r for r in csv.DictReader(f)}
    assert set(rows) == {"dan", "mdc-san"}
    assert float(rows["mdc-san"]["normalised_iqm"]) == pytest.approx((0.6 + 200 / 225 + 1.0) / 3)
    assert float(rows["mdc-san"]["normalised_ci_low"]) <= float(rows["mdc-san"]["normalised_iqm"]) \
        <= float(rows["mdc-san"]["normalised_ci_high"])
    with profiles_csv.open(newline="") as f:
        profile = [r for r in csv.DictReader(f) if r["configuration"] == "mdc-san"]
    # from 0 to the largest score, 1.4; at 0 every run is above
    assert float(profile[0]["tau"]) == 0.0 and float(profile[-1]["tau"]) == pytest.approx(1.4)
    assert float(profile[0]["fraction"]) == 1.0 and float(profile[-1]["fraction"]) == 0.0
    assert figure.read_bytes().startswith(PNG_MAGIC)
    # one task with dan is no aggregate
    alone = make_report(runs[:3], tmp_path / "one")
    assert alone["aggregate"] == [] and "## Across tasks" not in alone["table_md"].read_text()
    assert not (tmp_path / "one" / "profiles.png").exists()


def test_curves_put_fig3s_actors_in_one_panel_and_the_rest_in_others():
    labels = ["dan", "pop-dan", "pop-dan (pop_output=linear)", "mdc-san", "mdc-san (neuron=lif)",
              "lif-san (coding=pop-det)", "ilc-san", "sb3-td3"]
    assert report.curve_panels(labels) == [
        ("Fig. 3's actors", ["dan", "pop-dan", "mdc-san"]),
        ("pop-dan: other settings", ["pop-dan (pop_output=linear)"]),
        ("mdc-san: other settings", ["mdc-san (neuron=lif)"]),
        ("other actors", ["lif-san (coding=pop-det)", "ilc-san", "sb3-td3"])]
    assert report.curve_panels(["dan", "mdc-san"]) == [("Fig. 3's actors", ["dan", "mdc-san"])]


def test_a_small_comparison_shares_one_panel():
    # an algorithm beside Stable-Baselines3's, one actor under two algorithms: the curves compared
    sac = ["dan (algo=sac)", "dan (algo=sac, obs_norm=none)", "sb3-sac"]
    assert report.curve_panels(sac) == [("all configurations", sac)]
    spiking = ["mdc-san", "mdc-san (algo=sac)", "mdc-san (algo=sac, log_std=popsan)", "lif-san (algo=sac)"]
    assert report.curve_panels(spiking) == [("all configurations", spiking)]
    assert len(report.curve_panels([*spiking, "dan"])) == 3


def test_an_energy_file_is_named_by_its_configuration_without_a_stray_underscore(tmp_path):
    run = write_run(tmp_path / "lif", "Hopper-v5", "mdc-san", [0], [(0, 10000, "100")], {"neuron": "lif"})
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "obs_dim": 2, "act_dim": 1}))
    with (run / "firing_rates.csv").open("w", newline="") as f:
        csv.writer(f).writerows([("seed", "step", "layer", "rate"), (0, 10000, "hidden1", 0.1),
                                  (0, 10000, "hidden2", 0.1)])
    written = make_report([run], tmp_path / "out")
    assert [p.name for p in written["energy"]] == ["energy_Hopper-v5_mdc-san_neuron_lif.csv",
                                                  "energy_Hopper-v5_mdc-san_neuron_lif.png"]


def coding_runs(tmp_path, codings, env="Hopper-v5"):
    """MDC-SAN (DN, theta*) with each coding of ``codings`` ({coding: (seed 0's returns, seed 1's)}),
    two seeds at 10k and 20k each."""
    out = {}
    for coding, returns in codings.items():
        rows = [(s, 10000 * (i + 1), str(r)) for s, seq in enumerate(returns) for i, r in enumerate(seq)]
        out[coding] = write_run(tmp_path / f"{env}-{coding}", env, "mdc-san", [0, 1], rows,
                                None if coding == "pop" else {"coding": coding})
    return out


#: Fig. 4's five codings on one task, each seed (first evaluation, final): Table 1 numbers (the
#: seed averages' maximum, at 20k) and final IQMs (two seeds: their mean, interval [lower, higher])
#: pop 1000 [900, 1100]; pop-det 770 [720, 820]; pop-uni 1050 [800, 1300]; pop-poi 400 [350, 450];
#: poi 100 [50, 150].
FIG4_RETURNS = {"pop": ((100, 900), (200, 1100)), "pop-det": ((100, 720), (100, 820)),
                "pop-uni": ((100, 800), (100, 1300)), "pop-poi": ((100, 350), (100, 450)),
                "poi": ((10, 50), (10, 150))}


def test_fig4_checks_the_three_claims_on_the_codings_of_mdc_san(tmp_path):
    """Claim 1, C_poi below each of the four population codings; claim 2, C_pop above each of the
    other four; claim 3, the three C_pop + rate codings alike pairwise. Only MDC-SAN's codings with
    dynamic neurons are compared, the coding differing alone; each ordering has its probability of
    improvement, each alike pair too, and the task its Fig. 4 figure."""
    codings = coding_runs(tmp_path, FIG4_RETURNS)
    lif_poi = write_run(tmp_path / "lif-poi", "Hopper-v5", "mdc-san", [0, 1],
                        [(s, t, "5000") for s in (0, 1) for t in (10000, 20000)], {"coding": "poi", "neuron": "lif"})
    dan = write_run(tmp_path / "dan", "Hopper-v5", "dan", [0, 1],
                    [(s, t, "500") for s in (0, 1) for t in (10000, 20000)])
    written = make_report([*codings.values(), lif_poi, dan], tmp_path / "out")
    md = written["table_md"].read_text()
    lines = [line for line in md.split("## The paper's orderings")[1].split("## Probability")[0].splitlines()
             if line.startswith("| Hopper-v5 |")]
    claim1 = [line for line in lines if published.FIG4_CLAIMS[0] in line]
    assert [line.split(" | ")[2:4] for line in claim1] == [
        ["mdc-san", "mdc-san (coding=poi)"], ["mdc-san (coding=pop-det)", "mdc-san (coding=poi)"],
        ["mdc-san (coding=pop-uni)", "mdc-san (coding=poi)"], ["mdc-san (coding=pop-poi)", "mdc-san (coding=poi)"]]
    assert claim1[3].endswith("| holds: 400.0 vs 100.0 "
                              "| holds, intervals apart: 400.0 [350.0, 450.0] vs 100.0 [50.0, 150.0] |")
    claim2 = [line for line in lines if published.FIG4_CLAIMS[1] in line]
    assert [line.split(" | ")[3] for line in claim2] == [
        "mdc-san (coding=pop-det)", "mdc-san (coding=pop-uni)", "mdc-san (coding=pop-poi)", "mdc-san (coding=poi)"]
    assert claim2[0].endswith("| holds: 1000.0 vs 770.0 "
                              "| holds, intervals apart: 1000.0 [900.0, 1100.0] vs 770.0 [720.0, 820.0] |")
    assert claim2[1].endswith("| reversed: 1000.0 vs 1050.0 "
                              "| reversed, intervals overlap: 1000.0 [900.0, 1100.0] vs 1050.0 [800.0, 1300.0] |")
    # Fig. 3's MDC-SAN is C_pop's alone; the LIF poi cell is in no claim
    fig3 = [line.split(" | ")[2:4] for line in lines if "| Fig. 3, Table 1 |" in line]
    assert fig3 == [["mdc-san", "dan"]]
    assert "neuron=lif" not in md.split("## The paper's orderings")[1]

    alike = md.split("## Fig. 4: the population codings with rate coding, pairwise")[1].split("## Across")[0]
    pairs = [line for line in alike.splitlines() if line.startswith("| Hopper-v5 |")]
    assert pairs == [
        "| Hopper-v5 | Fig. 4, C_pop + rate codings alike | mdc-san (coding=pop-det) | mdc-san (coding=pop-uni) "
        "| 26.7% apart: 770.0 vs 1050.0 "
        "| holds, intervals overlap: 770.0 [720.0, 820.0] vs 1050.0 [800.0, 1300.0] | 0.25 [0.00, 1.00] | –; – |",
        "| Hopper-v5 | Fig. 4, C_pop + rate codings alike | mdc-san (coding=pop-det) | mdc-san (coding=pop-poi) "
        "| 48.1% apart: 770.0 vs 400.0 "
        "| does not hold, intervals apart: 770.0 [720.0, 820.0] vs 400.0 [350.0, 450.0] | 1.00 [1.00, 1.00] | –; – |",
        "| Hopper-v5 | Fig. 4, C_pop + rate codings alike | mdc-san (coding=pop-uni) | mdc-san (coding=pop-poi) "
        "| 61.9% apart: 1050.0 vs 400.0 "
        "| does not hold, intervals apart: 1050.0 [800.0, 1300.0] vs 400.0 [350.0, 450.0] | 1.00 [1.00, 1.00] | –; – |"]
    with written["alike"].open(newline="") as f:
        assert [(r["first"], r["second"], r["final"]) for r in csv.DictReader(f)] == [
            ("mdc-san (coding=pop-det)", "mdc-san (coding=pop-uni)", "holds, intervals overlap"),
            ("mdc-san (coding=pop-det)", "mdc-san (coding=pop-poi)", "does not hold, intervals apart"),
            ("mdc-san (coding=pop-uni)", "mdc-san (coding=pop-poi)", "does not hold, intervals apart")]
    # P(pop > pop-uni): 900 and 1100 against 800 and 1300, 2 of 4 pairs above
    improvement = md.split("## Probability of improvement")[1].split("## Fig. 4")[0]
    assert (f"| {published.FIG4_CLAIMS[1]} | Hopper-v5 | mdc-san | mdc-san (coding=pop-uni) | 0.50 ["
            in improvement)
    assert sum(published.FIG4_CLAIMS[0] in line for line in improvement.splitlines()) == 4

    assert report.fig4_configurations([r for r in written["rows"] if r["task"] == "Hopper-v5"]) == [
        "mdc-san", "mdc-san (coding=pop-det)", "mdc-san (coding=pop-uni)", "mdc-san (coding=pop-poi)",
        "mdc-san (coding=poi)"]
    assert set(written["fig4"]) == {"Hopper-v5"}
    assert written["fig4"]["Hopper-v5"].name == "fig4_Hopper-v5.png"
    assert written["fig4"]["Hopper-v5"].read_bytes().startswith(PNG_MAGIC)


def test_fig4_needs_two_codings_and_claim_3_two_rate_codings(tmp_path):
    """One coding makes no Fig. 4; C_pop and C_poi make its figure and claims 1 and 2 (their one
    pair) without claim 3; codings evaluated last at other steps are not compared."""
    runs = coding_runs(tmp_path, {k: FIG4_RETURNS[k] for k in ("pop", "poi", "pop-det")})
    alone = make_report([runs["pop"]], tmp_path / "alone")
    assert alone["fig4"] == {} and "Fig. 4" not in alone["table_md"].read_text()
    two = make_report([runs["pop"], runs["poi"]], tmp_path / "two")
    md = two["table_md"].read_text()
    assert [line.split(" | ")[1:4] for line in md.splitlines() if "| Fig. 4" in line and line.startswith("| Hop")] \
        == [[published.FIG4_CLAIMS[0], "mdc-san", "mdc-san (coding=poi)"],
            [published.FIG4_CLAIMS[1], "mdc-san", "mdc-san (coding=poi)"]]
    assert "## Fig. 4: the population codings" not in md and two["alike"] is None
    assert set(two["fig4"]) == {"Hopper-v5"}
    early = write_run(tmp_path / "early", "Hopper-v5", "mdc-san", [0, 1], [(0, 10000, "50"), (1, 10000, "60")],
                      {"coding": "pop-uni"})
    written = make_report([runs["pop-det"], early], tmp_path / "steps")
    assert written["fig4"] == {} and written["alike"] is None


def test_a_learned_theta_is_a_configuration_checked_against_theta_star(tmp_path):
    """Fig. 5: MDC-SAN (C_pop) trained with a learned theta (`--dn-theta`) is labelled by its theta
    and checked not below the theta* cell, only theta differing; it is not the paper's MDC-SAN, so
    no Fig. 3 claim nor published number is set beside it."""
    theta = [-0.2, 0.5, 0.03, 0.1]
    rows = [(s, 10000 * (i + 1), str(r)) for s, seq in enumerate(((100, 800), (100, 1000))) for i, r in enumerate(seq)]
    learned = write_run(tmp_path / "learned", "Hopper-v5", "mdc-san", [0, 1], rows, {"theta": theta})
    star = coding_runs(tmp_path, {"pop": FIG4_RETURNS["pop"]})["pop"]
    dan = write_run(tmp_path / "dan", "Hopper-v5", "dan", [0, 1],
                    [(s, t, "500") for s in (0, 1) for t in (10000, 20000)])
    label = "mdc-san (theta=[-0.2, 0.5, 0.03, 0.1])"
    assert load_run(learned).configuration == label
    written = make_report([learned, star, dan], tmp_path / "out")
    md = written["table_md"].read_text()
    lines = [line for line in md.split("## The paper's orderings")[1].splitlines() if line.startswith("| Hopper-v5 |")]
    # seed averages 100, 900 against 150, 1000; finals 800, 1000 against 900, 1100
    assert [line for line in lines if published.FIG5_CLAIM in line] == [
        f"| Hopper-v5 | {published.FIG5_CLAIM} | {label} | mdc-san | reversed: 900.0 vs 1000.0 "
        "| reversed, intervals overlap: 900.0 [800.0, 1000.0] vs 1000.0 [900.0, 1100.0] |"]
    assert [line.split(" | ")[2:4] for line in lines if "| Fig. 3, Table 1 |" in line] == [["mdc-san", "dan"]]
    beside = md.split("## Beside the published numbers")[1].split("## The paper's")[0]
    assert label not in beside and "| Hopper-v5 | mdc-san | 20k |" in beside
    # P(learned > theta*): 800 and 1000 against 900 and 1100, 1 of 4 pairs above
    assert f"| {published.FIG5_CLAIM} | Hopper-v5 | {label} | mdc-san | 0.25 [" in md
    # a second learned theta is checked against theta* alone, never against the first
    other = write_run(tmp_path / "other", "Hopper-v5", "mdc-san", [0, 1], rows, {"theta": [-0.1, 0.4, 0.02, 0.1]})
    md = make_report([learned, other, star], tmp_path / "two")["table_md"].read_text()
    assert [line.split(" | ")[2:4] for line in md.splitlines() if f"| Hopper-v5 | {published.FIG5_CLAIM} |" in line] \
        == [["mdc-san (theta=[-0.1, 0.4, 0.02, 0.1])", "mdc-san"], [label, "mdc-san"]]


def test_a_run_trained_with_dn_theta_reports_its_theta(tmp_path):
    """The label comes from what `mdcsan train --dn-theta` records: the four values of theta.json."""
    theta_file = tmp_path / "theta.json"
    theta_file.write_text(json.dumps({"theta": [-0.25, 0.6, 0.015, 0.125]}))
    run_dir = tmp_path / "run"
    assert main(["train", "--env", "Pendulum-v1", "--actor", "mdc-san", "--dn-theta", str(theta_file),
                 "--total-steps", "100", "--eval-every", "100", "--eval-episodes", "1", "--start-steps", "50",
                 "--batch-size", "32", "--buffer-size", "1000", "--no-progress", "--run-dir", str(run_dir)]) == 0
    assert load_run(run_dir).configuration == "mdc-san (theta=[-0.25, 0.6, 0.015, 0.125])"
