"""The one validation layer (:mod:`common.validate`) and its use for every number and name a user gives.

Unit tests of the validator (ranges, non-finite values, booleans, empty and duplicated list entries,
long text, the messages), then the settings classes and command-line options that go through it.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from bench.cli import main
from common import validate
from common.errors import ConfigError
from common.limits import MAX_LIST, MAX_SEED, MAX_TEXT, MAX_VECTOR

# -- common.validate -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "kwargs", "expected"),
    [
        ("2.5", {}, 2.5),
        (" -1e-3 ", {}, -1e-3),
        (3, {"low": 3}, 3.0),
        (1e308, {}, 1e308),
        (0.5, {"low": 0, "high": 1, "low_open": True, "high_open": True}, 0.5),
    ],
)
def test_number_accepts_finite_numbers_in_range(value, kwargs, expected):
    assert validate.number(value, "x", **kwargs) == expected


@pytest.mark.parametrize(
    ("value", "kwargs", "message"),
    [
        ("nan", {}, "x must be a finite number, got 'nan'"),
        (math.inf, {}, "x must be a finite number, got inf"),
        ("-inf", {}, "x must be a finite number, got '-inf'"),
        ("1e309", {}, "x must be a finite number, got '1e309'"),  # overflows to inf when parsed
        ("", {}, "x must be a finite number, got ''"),
        ("one", {}, "x must be a finite number, got 'one'"),
        (True, {}, "x must be a finite number, got True"),  # a bool is not a number here
        (None, {}, "x must be a finite number, got None"),
        (0.0, {"low": 0, "low_open": True, "unit": "s"}, "x must be a finite number > 0 (s), got 0.0"),
        (-0.1, {"low": 0}, "x must be a finite number >= 0, got -0.1"),
        (1.0, {"high": 1, "high_open": True}, "x must be a finite number < 1, got 1.0"),
        (2.0, {"low": 0, "high": 1, "low_open": True}, "x must be a finite number in (0, 1], got 2.0"),
    ],
)
def test_number_refuses_with_key_value_and_range(value, kwargs, message):
    with pytest.raises(ConfigError) as info:
        validate.number(value, "x", **kwargs)
    assert str(info.value) == message


@pytest.mark.parametrize("text", ["1_0", "\u0661", "\u0663.5", "1e1_0", "0x10", "\uff11", "1 0"])
def test_number_and_integer_read_plain_ascii_decimal_literals_only(text):
    # float() and int() read 1_0 as 10 and an Arabic-Indic one as 1: a typed value means what it shows.
    with pytest.raises(ConfigError, match="must be a finite number"):
        validate.number(text, "x")
    with pytest.raises(ConfigError, match="must be an integer"):
        validate.integer(text, "n")


def test_a_long_bad_value_is_shortened_in_the_message():
    with pytest.raises(ConfigError) as info:
        validate.number("9" * 5000 + "x", "plant.a")
    assert len(str(info.value)) < 150 and str(info.value).endswith("...")


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("3.0", "n must be an integer in [1, 10], got '3.0'"),
        ("1e3", "n must be an integer in [1, 10], got '1e3'"),
        (2.5, "n must be an integer in [1, 10], got 2.5"),
        (False, "n must be an integer in [1, 10], got False"),
        ("0", "n must be an integer in [1, 10], got '0'"),
        (11, "n must be an integer in [1, 10], got 11"),
        ("1" * 200, "n must be an integer in [1, 10], got '111"),  # no 200-digit int parsing
    ],
)
def test_integer_refuses_non_integers_and_values_out_of_range(value, message):
    with pytest.raises(ConfigError) as info:
        validate.integer(value, "n", low=1, high=10)
    assert str(info.value).startswith(message)


def test_integer_accepts_text_ints_and_integral_floats():
    assert validate.integer(" 7 ", "n") == 7 and validate.integer(4.0, "n") == 4


def test_seed_range_is_numpys_32_bit_seeds():
    assert validate.seed(0) == 0 and validate.seed(str(MAX_SEED)) == MAX_SEED
    for bad in (-1, MAX_SEED + 1):
        with pytest.raises(ConfigError, match=rf"seed must be an integer in \[0, {MAX_SEED}\], got {bad}"):
            validate.seed(bad)


def test_boolean_takes_the_usual_spellings_and_nothing_else():
    assert [validate.boolean(v, "b") for v in ("TRUE", " yes", "1", "false", "No", "0", True)] == [
        True,
        True,
        True,
        False,
        False,
        False,
        True,
    ]
    for bad in ("maybe", "", 1, None):
        with pytest.raises(ConfigError, match="b must be true or false, got"):
            validate.boolean(bad, "b")


def test_text_refuses_empty_long_and_control_characters():
    assert validate.text("  models  ", "td3.store") == "models"
    for bad in ("", "   ", "a" * (MAX_TEXT + 1), "two\nlines", "bell\x07"):
        with pytest.raises(ConfigError, match=f"td3.store must be non-empty text of at most {MAX_TEXT}"):
            validate.text(bad, "td3.store")
    with pytest.raises(ConfigError, match=r"td3\.store must be text, got 3"):
        validate.text(3, "td3.store")


def test_choice_lists_the_valid_ones():
    assert validate.choice(" sqp ", "mpc.solver", ("qrqp", "sqp")) == "sqp"
    with pytest.raises(ConfigError, match=r"mpc\.solver must be one of qrqp, sqp, got 'SQP'"):
        validate.choice("SQP", "mpc.solver", ("qrqp", "sqp"))


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("", "--controllers needs at least one controller, got an empty value"),
        ("lqr,,mpc", "--controllers has an empty entry (two commas, or one at an end): 'lqr,,mpc'"),
        ("lqr,", "--controllers has an empty entry"),
        (",lqr", "--controllers has an empty entry"),
        ("lqr, mpc ,lqr", "--controllers lists lqr more than once; give each once"),
        ("lqr,pid,dqn", "unknown controller(s) pid, dqn in --controllers; valid: place, lqr, mpc"),
        ([], "--controllers needs at least one controller, got an empty list"),
        (",".join(["lqr"] * (MAX_LIST + 1)), f"--controllers takes at most {MAX_LIST} controllers"),
        (42, "--controllers must be a comma-separated list of controllers, got 42"),
    ],
)
def test_name_list_is_strict(value, message):
    with pytest.raises(ConfigError) as info:
        validate.name_list(value, "--controllers", valid=("place", "lqr", "mpc"), what="controller")
    assert str(info.value).startswith(message)


def test_name_list_keeps_the_order_and_strips():
    assert validate.name_list(" mpc, lqr", "--controllers", valid=("lqr", "mpc")) == ("mpc", "lqr")


def test_integer_list_checks_each_entry_and_duplicates():
    assert validate.integer_list("3, 1,2", "--seeds") == (3, 1, 2)
    assert validate.integer_list((16, 16), "hidden", low=1, distinct=False) == (16, 16)
    for value, message in (
        ("0,1,1", "--seeds lists 1 more than once"),
        ("0,-1", r"--seeds must be an integer in \[0, 4294967295\], got '-1'"),
        ("0,1.5", r"--seeds must be an integer in \[0, 4294967295\], got '1.5'"),
        ("0,,1", "--seeds has an empty entry"),
    ):
        with pytest.raises(ConfigError, match=message):
            validate.integer_list(value, "--seeds")


def test_numbers_checks_length_entries_and_size():
    assert validate.numbers("1, 0.5", "lqr.Q", n=2, low=0) == (1.0, 0.5)
    assert validate.numbers((1, 2), "x0") == (1.0, 2.0)
    for value, kwargs, message in (
        ("1,2,3", {"n": 2}, "lqr.Q must have 2 entries, got 3: '1,2,3'"),
        ("1", {"n": 2}, "lqr.Q must have 2 entries, got 1"),
        ("1,nan", {}, "lqr.Q must be a finite number, got 'nan'"),
        ("1,-1", {"low": 0}, "lqr.Q must be a finite number >= 0, got '-1'"),
        ("1,,2", {}, "lqr.Q has an empty entry"),
        (",".join(["1"] * (MAX_VECTOR + 1)), {}, f"lqr.Q takes at most {MAX_VECTOR} numbers"),
    ):
        with pytest.raises(ConfigError) as info:
            validate.numbers(value, "lqr.Q", **kwargs)
        assert str(info.value).startswith(message)


# -- settings classes ------------------------------------------------------------------------------


def test_controller_settings_validate_through_the_one_validator():
    from controllers.settings import LQRSettings, MPCSettings, PlaceSettings, TD3Settings

    assert LQRSettings(Q=(1, 2)).Q == (1.0, 2.0)  # stored as floats
    cases = [
        (lambda: PlaceSettings(poles=(-1.0, 0.0)), "place.poles must be a finite number < 0"),
        (lambda: LQRSettings(Q=(math.nan,)), "lqr.Q must be a finite number >= 0, got nan"),
        (lambda: LQRSettings(R=(0.0,)), "lqr.R must be a finite number > 0, got 0.0"),
        (lambda: LQRSettings(R=()), "lqr.R needs at least one number"),
        (lambda: LQRSettings(discrete="perhaps"), "lqr.discrete must be true or false"),
        (lambda: MPCSettings(horizon=True), r"mpc.horizon must be an integer in \[1, 200\]"),
        (lambda: MPCSettings(horizon=201), r"mpc.horizon must be an integer in \[1, 200\] \(samples\)"),
        (lambda: MPCSettings(solver="cplex"), "mpc.solver must be one of auto, qrqp"),
        (lambda: TD3Settings(seed=-1), "td3.seed must be an integer"),
        (lambda: TD3Settings(trainer="dqn"), "td3.trainer must be one of auto, population, sb3"),
    ]
    for make, message in cases:
        with pytest.raises(ConfigError, match=message):
            make()


def test_td3_hyperparameters_are_bounded():
    from common.limits import MAX_BATCH, MAX_BUFFER, MAX_WIDTH
    from controllers.td3.settings import TD3Hyperparameters

    assert TD3Hyperparameters(hidden=(8.0, 4)).hidden == (8, 4)
    cases = [
        ({"buffer_size": MAX_BUFFER + 1}, f"buffer_size must be an integer in [1, {MAX_BUFFER}]"),
        ({"batch_size": 0}, f"batch_size must be an integer in [1, {MAX_BATCH}]"),
        ({"hidden": (16, MAX_WIDTH + 1)}, f"hidden must be an integer in [1, {MAX_WIDTH}]"),
        ({"hidden": ()}, "hidden needs at least one integer"),
        ({"hidden": (4,) * 17}, "hidden takes at most 16 layer widths"),
        ({"gamma": 0.0}, "gamma must be a finite number in (0, 1]"),
        ({"actor_lr": math.inf}, "actor_lr must be a finite number > 0"),
        ({"target_noise": -1.0}, "target_noise must be a finite number >= 0"),
        ({"learning_starts": -1}, "learning_starts must be an integer in [0, 10000000]"),
    ]
    for kwargs, message in cases:
        with pytest.raises(ConfigError) as info:
            TD3Hyperparameters(**kwargs)
        assert str(info.value).startswith(message)


def test_a_training_that_never_passes_learning_starts_is_refused():
    """#9: SB3 makes no gradient step in its first ``learning_starts`` steps; such an agent is the
    untrained initialisation and must not be stored as a policy."""
    from controllers.td3.settings import TD3Hyperparameters, TrainSettings

    for steps in (300, 1000):
        with pytest.raises(ConfigError) as info:
            TrainSettings("table1-1", total_steps=steps)
        message = str(info.value)
        assert f"a training of {steps} steps learns nothing" in message
        assert "give --steps 1001 or more" in message
        assert f"--set learning_starts=N (N < {steps})" in message
    assert TrainSettings("table1-1", total_steps=1001).total_steps == 1001
    assert TrainSettings("table1-1", total_steps=300, hyper=TD3Hyperparameters(learning_starts=100))
    with pytest.raises(ConfigError, match=r"--steps must be an integer in \[1, 10000000\]"):
        TrainSettings("table1-1", total_steps=10**9)
    with pytest.raises(ConfigError, match=r"threads must be an integer in \[1, 256\]"):
        TrainSettings("table1-1", threads=1000)


def test_bench_train_refuses_steps_below_learning_starts_and_stores_nothing(tmp_path, capsys):
    args = ["train", "--plant", "first_order", "--preset", "table1-1", "--store", str(tmp_path / "s")]
    assert main([*args, "--steps", "300", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "learns nothing" in err and "--set learning_starts=N" in err and "Traceback" not in err
    assert not (tmp_path / "s").exists()
    # A learning_starts above the preset's full length is refused the same way, without --steps.
    assert main([*args, "--set", "learning_starts=200000", "--no-progress"]) == 2
    assert "a training of 150000 steps learns nothing" in capsys.readouterr().err


def test_bench_train_accepts_a_short_training_with_a_lower_learning_starts():
    from bench.workflows.training import resolve_training

    request = resolve_training("first_order", "table1-1", steps=300, overrides=["learning_starts=100"])
    assert request.config.total_steps == 300 and request.config.hyper.learning_starts == 100
    assert request.config.hyper.hidden == (16, 32, 16)
    wide = resolve_training("first_order", "table1-1", overrides=["hidden=64,64"])
    assert wide.config.hyper.hidden == (64, 64) and all(type(w) is int for w in wide.config.hyper.hidden)


def test_the_environment_validates_through_the_one_validator():
    from controllers.td3.env import EnvSettings, ResponseShapingEnv
    from controllers.td3.reward import RewardWeights

    with pytest.raises(ConfigError, match="reward weight K must be a finite number > 0"):
        RewardWeights(K="1e309")
    with pytest.raises(ConfigError, match=r"episode_steps must be an integer in \[2, 100000\]"):
        EnvSettings(episode_steps=10**9)
    env = ResponseShapingEnv("first_order")
    with pytest.raises(ConfigError, match="x0 must be a finite number, got nan"):
        env.reset(options={"x0": [math.nan]})
    with pytest.raises(ConfigError, match=r"x0 must be 1 finite number\(s\)"):
        env.reset(options={"x0": [[1.0]]})


def test_sweep_lists_are_strict_and_duplicates_refused():
    """#6: a duplicated preset or seed would train one agent twice in parallel."""
    from bench.workflows.sweep import make_plan, parse_seeds, select_presets

    assert parse_seeds("4,2") == (4, 2)
    with pytest.raises(ConfigError, match="--seeds lists 7 more than once; give each once"):
        parse_seeds("7,7")
    with pytest.raises(ConfigError, match="--seed has an empty entry"):
        parse_seeds("0,,1", "--seed")
    with pytest.raises(ConfigError, match="--presets lists table1-1 more than once"):
        select_presets("table1-1,table1-1", None)
    with pytest.raises(ConfigError, match=r"unknown preset\(s\) table9-9 in --presets; valid: table1-1"):
        select_presets("table1-1,table9-9", None)
    plan = {"presets_arg": "table1-1", "table": None, "seeds": "0", "trainer": "population"}
    with pytest.raises(ConfigError, match="a training of 500 steps learns nothing"):
        make_plan(**plan, controllers="td3", steps=500)
    with pytest.raises(ConfigError, match=r"--steps must be an integer in \[1, 10000000\]"):
        make_plan(**plan, controllers="td3", steps=10**9)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--presets", "table1-1,table1-1", "--seeds", "7"], "--presets lists table1-1 more than once"),
        (["--presets", "table1-1", "--seeds", "7,7"], "--seeds lists 7 more than once"),
        (["--presets", "table1-1,", "--seeds", "7"], "--presets has an empty entry"),
        (["--presets", "table1-1", "--seeds", "7", "--steps", "300"], "learns nothing"),
    ],
)
def test_bad_sweep_lists_exit_2_before_any_training(tmp_path, capsys, args, message):
    store = tmp_path / "store"
    assert main(["sweep", *args, "--store", str(store), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not store.exists() and not (tmp_path / "o").exists()


# -- bench run --set ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["lqr.Q=1e309"], "lqr.Q must be a finite number, got '1e309'"),
        (["lqr.Q=-1"], "lqr.Q must be a finite number >= 0, got -1.0"),
        (["plant.x0=1,,2"], "plant.x0 has an empty entry"),
        (["plant.x0="], "plant.x0 needs at least one number"),
        (["plant.a=nan"], "plant.a must be a finite number, got 'nan'"),
        (["plant.dt=0"], "plant.dt must be a finite number > 0 (seconds)"),
        (["seed=-1"], "seed must be an integer in [0, 4294967295], got '-1'"),
        (["seed=1.5"], "seed must be an integer"),
        (["threads=100000"], "threads must be an integer in [1, 256]"),
        (["K=1e309"], "K must be a finite number > 0 (1/s), got '1e309'"),
        (["lqr.discrete=maybe"], "lqr.discrete must be true or false, got 'maybe'"),
        (["lqr.Q=" + "1," * 2000 + "1"], "lqr.Q takes at most 1000 numbers"),
        (["mpc.solver=" + "x" * 5000], "mpc.solver must be"),
    ],
)
def test_bad_set_values_exit_2_with_key_value_and_range(tmp_path, capsys, overrides, message):
    sets = [arg for o in overrides for arg in ("--set", o)]
    out = tmp_path / "run"
    args = ["run", "--plant", "first_order", "--controllers", "lqr,mpc", *sets, "--out", str(out)]
    assert main([*args, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("plant", "override", "message"),
    [
        ("pendulum", "plant.m=0", "the dynamics of 'pendulum' cannot be evaluated"),
        ("pendulum", "plant.l=0", "ZeroDivisionError"),
        ("second_order", "plant.wn=1e300", "OverflowError"),
        ("pendulum", "plant.g=1e308", "the dynamics of 'pendulum' are not finite at x0"),
        ("first_order", "plant.dt=1e308", "a parameter, dt or an input bound is too large"),
    ],
)
def test_finite_parameters_that_break_the_dynamics_exit_2(tmp_path, capsys, plant, override, message):
    out = tmp_path / "run"
    args = ["run", "--plant", plant, "--controllers", "lqr", "--set", override, "--out", str(out)]
    assert main([*args, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_controller_lists_are_strict(tmp_path: Path, capsys):
    for names, message in (
        ("lqr,lqr", "--controllers lists lqr more than once"),
        ("lqr,,place", "--controllers has an empty entry"),
        ("lqr,pd", "unknown controller(s) pd in --controllers; valid: place, lqr, mpc, ofmpc, pid, td3"),
    ):
        args = ["run", "--plant", "first_order", "--controllers", names, "--out", str(tmp_path / "r")]
        assert main([*args, "--no-progress"]) == 2
        assert message in capsys.readouterr().err


def test_a_population_whose_replay_would_not_fit_is_refused_before_allocating():
    from common.limits import MAX_REPLAY
    from controllers.td3.population import train_population
    from controllers.td3.settings import TD3Hyperparameters
    from plants import make_plant

    plant = make_plant("first_order")
    specs = [(plant, "table1-1", seed) for seed in range(11)]
    hyper = TD3Hyperparameters(buffer_size=MAX_REPLAY // 10)
    with pytest.raises(ConfigError, match=r"11 agents trained together with buffer_size 10000000"):
        train_population(specs, hyper, total_steps=2000)


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (["--set", "K=2", "--set", "K=3"], "--set gives K twice ('K=2' and 'K=3'); give each key once"),
        (["--truth", "plant.a=1", "--truth", "plant.a=2"], "--truth gives plant.a twice"),
        (["--set", "lqr.R=1", "--set", " lqr.R =2"], "--set gives lqr.R twice"),
    ],
)
def test_a_key_given_twice_is_refused_not_overwritten(tmp_path, capsys, command, message):
    out = tmp_path / "run"
    args = ["run", "--plant", "first_order", "--controllers", "lqr", *command, "--out", str(out)]
    assert main([*args, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_a_training_reward_weight_given_twice_is_refused_under_either_name():
    from bench.workflows.training import parse_changes

    with pytest.raises(ConfigError, match="--set gives K twice"):
        parse_changes(["K=2", "K=3"])
    with pytest.raises(ConfigError, match="the reward weight lambda1 twice"):
        parse_changes(["lambda1=1", "reward.lambda1=2"])


def test_a_repeated_vary_is_refused(tmp_path, capsys):
    out = tmp_path / "robust"
    args = ["robust", "--plant", "first_order", "--controllers", "lqr", "--scenario", "nominal"]
    args += ["--vary", "plant.a=0.5:1:2", "--vary", "plant.a=1:2:2", "--out", str(out), "--no-progress"]
    assert main(args) == 2
    assert "--vary is given 2 times" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (["--vary", "plant.m=-1:1:3"], "--vary plant.m=-1:1:3: the value plant.m=0: plant 'pendulum'"),
        (["--vary", "plant.m=0:1:2"], "--vary plant.m=0:1:2: the value plant.m=0"),
    ],
)
def test_a_vary_value_the_plant_refuses_is_named_not_the_scenario(tmp_path, capsys, command, message):
    out = tmp_path / "robust"
    args = ["robust", "--plant", "pendulum", "--controllers", "lqr", "--scenario", "mismatch", *command]
    assert main([*args, "--episodes", "1", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "narrow the spread" not in err and "mismatch.toml" not in err
    assert not out.exists()


def test_a_truth_value_the_plant_refuses_is_named(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", "--plant", "pendulum", "--controllers", "lqr", "--truth", "plant.m=0", "--out", str(out)]
    assert main([*args, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--truth plant.m=0: plant 'pendulum' refuses it" in err and "nominal.toml" not in err
    assert not out.exists()


@pytest.mark.parametrize("value", ["0", "1", "100001"])
@pytest.mark.parametrize("command", ["train", "tune"])
def test_episode_steps_has_one_name_and_one_range(tmp_path, capsys, command, value):
    args = [command, "--plant", "first_order", "--set", f"episode.steps={value}", "--steps", "3000"]
    args += ["--store", str(tmp_path / "store")]
    if command == "tune":
        args += ["--spec", "SSE<=2", "--out", str(tmp_path / "tune")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert f"episode.steps must be an integer in [2, 100000], got '{value}'" in err
    assert "episode_steps" not in err and not (tmp_path / "tune").exists()


@pytest.mark.parametrize("value", ["1_00", "\u0661\u0660\u0660"])
def test_integer_options_read_plain_ascii_digits_only(tmp_path, capsys, value):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as caught:
        main(["run", "--plant", "first_order", "--controllers", "pid", "--steps", value, "--out", str(out)])
    assert caught.value.code == 2
    assert f"argument --steps: the value must be an integer, got '{value}'" in capsys.readouterr().err
    assert not out.exists()
