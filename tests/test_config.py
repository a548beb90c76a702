"""The settings' one home (`mdcsan.config`): a run too short to learn or to be evaluated is refused
in one line that says what to change, and every message names a setting as its caller wrote it,
a keyword from Python, a flag from the command line."""

import pytest

import mdcsan
from mdcsan.cli import main
from mdcsan.config import TrainConfig, with_protocol
from mdcsan.errors import UserError

#: A run of Pendulum's size that trains and is evaluated: what the tests' short runs look like.
VALID = {"env": "Pendulum-v1", "actor": "dan", "total_steps": 100, "eval_every": 100, "start_steps": 50}


@pytest.mark.parametrize("settings, expected", [
    ({"total_steps": 5000, "eval_every": 1000, "start_steps": 10_000},
     ["--start-steps 10000 is not below --total-steps 5000", "give --start-steps below 5000, or raise --total-steps"]),
    ({"start_steps": 100}, ["--start-steps 100 is not below --total-steps 100", "learn nothing"]),
    ({"update_start": 100}, ["--update-start 100 is not below --total-steps 100", "give --update-start below 100"]),
    ({"protocol": "popsan"}, ["--update-start 1000 (the --protocol popsan preset's) is not below "
                                              "--total-steps 100"]),
    ({"update_every": 150}, ["--update-every 150 puts the first gradient updates at step 150, past --total-steps 100",
                             "lower --update-every"]),
    ({"eval_every": 200}, ["--eval-every 200 is larger than --total-steps 100",
                           "lower --eval-every to at most 100, or raise --total-steps"]),
    ({"total_steps": 1000, "eval_every": 10_000, "start_steps": 10_000},
     ["--eval-every 10000 is larger than --total-steps 1000", "; and --start-steps 10000 is not below"]),
])
def test_a_run_too_short_to_learn_or_be_evaluated_is_refused_saying_what_to_change(settings, expected):
    with pytest.raises(UserError) as refused:
        TrainConfig(**with_protocol({**VALID, **settings})).validate()
    message = str(refused.value)
    assert "\n" not in message
    for text in expected:
        assert text in message, message


def test_the_shortest_runs_that_learn_are_valid_and_the_first_update_is_where_the_schedule_puts_it():
    TrainConfig(**VALID).validate()
    TrainConfig(**{**VALID, "start_steps": 99}).validate()  # one update, after step 100
    TrainConfig(**{**VALID, "start_steps": 0, "update_every": 100}).validate()
    # PopSAN's schedule from step 20: 50 updates after step 50
    TrainConfig(**with_protocol({**VALID, "protocol": "popsan", "update_start": 20})).validate()
    for cfg in (TrainConfig(**VALID), TrainConfig(start_steps=0), TrainConfig(start_steps=0, update_every=50),
                TrainConfig(start_steps=10_000, update_start=1000, update_every=50),
                TrainConfig(start_steps=40, update_start=25, update_every=7)):
        first = next(step for step in range(1, 20_000) if cfg.updates_at(step))
        assert cfg.first_update_at() == first


def test_errors_name_keywords_from_python_and_flags_from_the_command_line(tmp_path, capsys):
    """The newcomer's case: `docs/api.md`'s call with a 1000-step budget. From Python the one
    message names the keywords passed, from the shell the flags; nothing is made either way."""
    short = {"env": "Pendulum-v1", "actor": "dan", "total_steps": 1000}
    with pytest.raises(mdcsan.UserError) as refused:
        mdcsan.train_run(**short, run_dir=tmp_path / "py")
    message = str(refused.value)
    assert "eval_every=10000 is larger than total_steps=1000" in message
    assert "start_steps=10000 is not below total_steps=1000" in message and "give start_steps below 1000" in message
    assert "--" not in message

    assert main(["train", "--env", "Pendulum-v1", "--actor", "dan", "--total-steps", "1000",
                 "--run-dir", str(tmp_path / "cli")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mdcsan train: error: --eval-every 10000 is larger than "
                                                   "--total-steps 1000")
    assert "--start-steps 10000 is not below --total-steps 1000" in err and "start_steps=" not in err
    assert not (tmp_path / "py").exists() and not (tmp_path / "cli").exists()

    # a refusal made deeper down, once the task and the actor are built, speaks the caller's terms too
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "notes.txt").write_text("a run lives here\n")
    with pytest.raises(mdcsan.UserError, match=f"pass resume='{tmp_path / 'taken'}' to continue it, or force=True"):
        mdcsan.train_run(**{**short, **VALID}, run_dir=tmp_path / "taken")
    assert main(["train", "--env", "Pendulum-v1", "--actor", "dan", "--total-steps", "100", "--eval-every", "100",
                 "--start-steps", "50", "--run-dir", str(tmp_path / "taken")]) == 2
    assert f"pass --resume {tmp_path / 'taken'} to continue it, or --force" in capsys.readouterr().err

    # the Python spelling ends with the call
    with pytest.raises(UserError, match="--total-steps must be a positive number"):
        TrainConfig(total_steps=0).validate()


def test_a_setting_of_another_algorithm_is_refused_naming_the_algorithms_that_take_it(capsys):
    """TD3's target smoothing and delay, DDPG's and TD3's exploration noise, SAC's log-std head: a
    value other than the default given to an algorithm that does not take it is refused in one
    line; the defaults pass (they are recorded for every run)."""
    for algo in ("td3", "ddpg", "sac"):
        TrainConfig(**VALID, algo=algo).validate()
    TrainConfig(**VALID, algo="ddpg", expl_noise=0.2).validate()
    TrainConfig(**VALID, algo="sac", log_std="popsan").validate()
    for settings, message in (
            ({"algo": "sac", "policy_delay": 3}, "--policy-delay applies to --algo td3, not to sac: leave it out"),
            ({"algo": "ddpg", "policy_noise": 0.1, "noise_clip": 0.2},
             "--policy-noise applies to --algo td3; --noise-clip applies to --algo td3, not to ddpg: leave them out"),
            ({"algo": "sac", "expl_noise": 0.3}, "--expl-noise applies to --algo td3 or ddpg, not to sac"),
            ({"log_std": "popsan"}, "--log-std applies to --algo sac, not to td3")):
        with pytest.raises(UserError) as refused:
            TrainConfig(**VALID, **settings).validate()
        assert message in str(refused.value) and "\n" not in str(refused.value)
    assert main(["train", "--algo", "ppo", "--total-steps", "10", "--eval-every", "5"]) == 2
    assert "unknown --algo 'ppo'; choose one of: td3, ddpg, sac" in capsys.readouterr().err
