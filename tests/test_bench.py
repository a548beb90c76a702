"""`mdcsan bench` measures the real training loop and reports what the speed issue asks for."""

import json

from mdcsan.cli import main


def test_bench_json(capsys):
    assert main(["bench", "--env", "Hopper-v5", "--actor", "mdc-san", "--seeds", "0", "1", "--steps", "30",
                 "--warmup", "100", "--no-fused", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["seeds"] == 2 and r["actor"] == "mdc-san" and r["steps"] == 30
    assert r["seed_steps_per_s"] > 0
    assert abs(r["seed_steps_per_s"] - 2 * r["steps_per_s_per_seed"]) < 0.02
    assert set(r["time_split_s"]) == {"act", "env", "update", "eval"}
    assert r["update_gflop"] > 0.05 and r["peak_rss_mb"] > 100
    assert r["buffer_size"] == 1_000_000  # training's replay capacity: costs that grow with it show


def test_bench_text(capsys):
    assert main(["bench", "--env", "Pendulum-v1", "--actor", "dan", "--seeds", "0", "--steps", "20",
                 "--warmup", "100", "--buffer-size", "5000"]) == 0
    out = capsys.readouterr().out
    assert "seed-steps/s" in out and "GFLOP/s" in out and "peak RSS" in out


def test_bench_processes_split_the_seeds(capsys):
    """--workers runs disjoint blocks of seeds at once; the aggregate counts every timed seed-step
    over the span of all timed windows, so it is at most the sum of the processes' own rates."""
    assert main(["bench", "--env", "Pendulum-v1", "--actor", "dan", "--seeds", "0", "1", "2", "--workers", "2",
                 "--steps", "20", "--warmup", "100", "--no-fused", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    parts = r["per_process"]
    assert r["processes"] == 2 and r["seeds"] == 3 and r["threads"] == 1
    assert [(p["first_seed"], p["seeds"]) for p in parts] == [(0, 2), (2, 1)]
    span = r["timed_window"][1] - r["timed_window"][0]
    assert abs(r["seed_steps_per_s"] - 3 * 20 / span) < 0.02
    assert 0 < r["seed_steps_per_s"] <= sum(p["seed_steps_per_s"] for p in parts) + 0.02
    assert r["peak_rss_mb"] == round(sum(p["peak_rss_mb"] for p in parts), 1)


def test_bench_processes_need_a_seed_each(capsys):
    assert main(["bench", "--env", "Pendulum-v1", "--actor", "dan", "--seeds", "0", "1", "--workers", "3"]) != 0
    assert "--workers must be between 1 and the number of seeds (2)" in capsys.readouterr().err


def test_bench_takes_a_spiking_actors_coding_and_neuron(capsys):
    assert main(["bench", "--env", "Hopper-v5", "--actor", "lif-san", "--coding", "pop-det", "--seeds", "0",
                 "--steps", "10", "--warmup", "100", "--no-fused", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert (r["actor"], r["coding"], r["neuron"]) == ("lif-san", "pop-det", "lif")
    assert main(["bench", "--env", "Hopper-v5", "--actor", "mdc-san", "--neuron", "lif", "--seeds", "0",
                 "--steps", "10", "--warmup", "100", "--no-fused", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert (r["coding"], r["neuron"]) == ("pop", "lif")
    assert main(["bench", "--env", "Pendulum-v1", "--actor", "dan", "--seeds", "0", "--steps", "10",
                 "--warmup", "100", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["coding"] is None


def test_bench_checks_its_settings_and_task_before_it_prints_or_starts_a_process(capsys, fresh_command):
    """A bad setting or task is the one-line error itself, before the machine's choices are
    printed and before any worker process starts (it once came back as a worker's failure)."""
    for args, expected in ((["--coding", "xx"], "unknown --coding 'xx'; choose one of: pop, "),
                           (["--env", "Hoper-v5"], "cannot make task 'Hoper-v5'"),
                           (["--warmup", "10"], "--warmup >= the batch size (100)")):
        assert main(["bench", "--seeds", "0", "1", "--workers", "2", *args]) == 2
        out, err = capsys.readouterr()
        assert out == "" and err.count("\n") == 1 and expected in err, err
        assert "benchmark process" not in err
    status, err, imported = fresh_command(["bench", "--coding", "xx"], ["multiprocessing.popen_spawn_posix"])
    assert status == 2 and "unknown --coding 'xx'" in err and imported == []


def test_bench_times_the_algorithm_asked_for(capsys):
    assert main(["bench", "--env", "Pendulum-v1", "--actor", "dan", "--algo", "sac", "--seeds", "0", "1", "--steps",
                 "10", "--warmup", "100", "--no-fused", "--workers", "1", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert (r["algo"], r["seeds"]) == ("sac", 2) and r["update_gflop"] > 0
