"""Degenerate designs and resource bounds: bad input, exit 2 with what is wrong, before any work.

A plant its input cannot steer, poles ``place`` cannot give, weights the Riccati equation cannot take
in double precision (#10), and sizes beyond the documented bounds (#14, #15).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pytest

from bench.cli import main
from common.errors import ConfigError
from common.limits import MAX_HORIZON, MAX_POPULATION, MAX_ROUNDS, MAX_STEPS, MAX_THREADS, MAX_TRAIN_STEPS
from controllers import make_controller
from plants import Plant
from plants.ops import Ops


def _run(capsys: pytest.CaptureFixture[str], tmp_path, *args: str) -> str:
    """``bench run ...``: asserts exit 2, no traceback, no output folder; returns stderr."""
    out = tmp_path / "run"
    assert main(["run", *args, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.startswith("bench: error: ")
    assert not out.exists()
    return err


def test_a_pole_repeated_beyond_rank_b_is_refused_with_distinct_poles_suggested(capsys, tmp_path):
    err = _run(
        capsys, tmp_path, "--plant", "second_order", "--controllers", "place", "--set", "place.poles=-2,-2"
    )
    assert "place.poles repeats -2 (2 times)" in err
    assert "1 independent input(s) (rank of B)" in err and "place.poles=-2,-3" in err


@pytest.mark.parametrize("controller", ["place", "lqr", "mpc"])
def test_an_input_gain_of_zero_is_not_controllable(capsys, tmp_path, controller):
    """``plant.b=0``: CasADi's Newton refused the steady-state equations with a traceback."""
    err = _run(capsys, tmp_path, "--plant", "first_order", "--controllers", controller, "--set", "plant.b=0")
    assert "the plant 'first_order' is not controllable from u at this operating point" in err
    assert "controllability matrix rank 0 of 1" in err


def test_the_pendulum_with_no_speed_left_is_not_controllable(capsys, tmp_path):
    err = _run(capsys, tmp_path, "--plant", "pendulum", "--controllers", "lqr", "--set", "plant.max_speed=0")
    assert "not controllable from torque" in err and "rank 0 of 2" in err


def _decoupled_rhs(x: list, u: list, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
    return [-x[0] + u[0], -p["c"] * x[1]]  # the input reaches x1 only


def _decoupled() -> Plant:
    return Plant(
        name="decoupled",
        rhs=_decoupled_rhs,
        output_map=lambda x, p, ops: [x[0]],
        state_names=("x1", "x2"),
        input_names=("u",),
        output_names=("y",),
        u_low=(-1.0,),
        u_high=(1.0,),
        x0=(1.0, 1.0),
        y_ref=(0.5,),
        params={"c": 1.0},
    )


@pytest.mark.parametrize("controller", ["place", "lqr", "mpc"])
def test_a_state_the_input_cannot_reach_is_refused_where_a_steady_state_exists(controller):
    """The plant has a steady state (x = [0.5, 0], u = 0.5), so the check is the controllability one."""
    with pytest.raises(ConfigError) as info:
        make_controller(controller, _decoupled())
    message = str(info.value)
    assert "the plant 'decoupled' is not controllable from u" in message
    assert "rank 1 of 2" in message and "at x = [0.5, 0.0], u = [0.5]" in message


@pytest.mark.parametrize(
    ("controller", "prefix"), [("lqr", "LQR design"), ("mpc", "the MPC's terminal design")]
)
def test_numerically_singular_weights_are_named(capsys, tmp_path, controller, prefix):
    sets = ["--set", f"{controller}.Q=1e308", "--set", f"{controller}.R=1e-308"]
    err = _run(capsys, tmp_path, "--plant", "first_order", "--controllers", controller, *sets)
    assert f"{prefix}" in err and "failed for 'first_order'" in err
    assert "the weights are numerically singular (Q up to 1e+308, R down to 1e-308)" in err
    assert "only their ratio sets the gain" in err


def test_singular_weights_on_two_states_and_weights_too_large(capsys, tmp_path):
    sets = ["--set", "lqr.Q=1e308,1e308", "--set", "lqr.R=1e-308"]
    err = _run(capsys, tmp_path, "--plant", "second_order", "--controllers", "lqr", *sets)
    assert "LQR design failed" in err and "numerically singular" in err
    sets = ["--set", "mpc.Q=1e307,1e307", "--set", "mpc.R=1e307"]
    err = _run(capsys, tmp_path, "--plant", "second_order", "--controllers", "mpc", *sets)
    assert "the weights are too large for double precision (up to 1e+307)" in err


def test_poles_too_fast_to_place_are_refused(capsys, tmp_path):
    err = _run(capsys, tmp_path, "--plant", "second_order", "--controllers", "place", "--set", "K=1e308")
    assert "pole placement failed for 'second_order' at poles [-1e+308, -1.5e+308]" in err


def test_a_design_that_is_fine_is_unchanged():
    """The checks add nothing to a regular design: dlqr's gain on the paper's first-order plant."""
    from plants import make_plant

    plant = make_plant("first_order")
    lqr = make_controller("lqr", plant)
    a, b, dt, q, r = 2.0, 3.0, plant.dt, 10.0, 0.1
    A, B = 1 - a * dt, b * dt  # forward Euler
    P = q
    for _ in range(10_000):  # the scalar discrete Riccati equation, iterated to its fixed point
        P = q + A * P * A - (A * P * B) ** 2 / (r + B * P * B)
    np.testing.assert_allclose(lqr.gain, [[B * P * A / (r + B * P * B)]], rtol=1e-9)


# -- resource bounds (#14, #15) -------------------------------------------------------------------


def test_steps_beyond_the_bound_exit_2_before_anything_runs(capsys, tmp_path, monkeypatch):
    from bench.core import runner

    def no_run(*args: object, **kwargs: object) -> None:
        raise AssertionError("the run started")

    monkeypatch.setattr(runner, "run", no_run)
    err = _run(capsys, tmp_path, "--plant", "first_order", "--controllers", "lqr", "--steps", "1000000000")
    assert f"--steps must be an integer in [2, {MAX_STEPS}], got 1000000000" in err


def test_a_horizon_beyond_the_bound_exits_2_at_once(capsys, tmp_path):
    start = time.perf_counter()
    err = _run(
        capsys, tmp_path, "--plant", "first_order", "--controllers", "mpc", "--set", "mpc.horizon=100000"
    )
    assert f"mpc.horizon must be an integer in [1, {MAX_HORIZON}] (samples), got 100000" in err
    assert time.perf_counter() - start < 10  # CasADi's set-up of such a horizon took minutes


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        (
            "--population",
            "100000000",
            f"--population must be an integer in [1, {MAX_POPULATION}], got 100000000",
        ),
        ("--rounds", "1000000", f"--rounds must be an integer in [1, {MAX_ROUNDS}]"),
        ("--threads", "100000", f"--threads must be an integer in [1, {MAX_THREADS}]"),
        ("--steps", "1000000000", f"--steps must be an integer in [1, {MAX_TRAIN_STEPS}]"),
    ],
)
def test_perf_training_sizes_are_bounded(capsys, monkeypatch, option, value, message):
    """``--population 100000000`` was a MemoryError traceback."""
    import controllers.td3.population as population
    import controllers.td3.train as train

    def no_training(*args: object, **kwargs: object) -> None:
        raise AssertionError("training started")

    monkeypatch.setattr(population, "train_population", no_training)
    monkeypatch.setattr(train, "train", no_training)
    assert main(["perf", "training", option, value]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--steps", "1000000000", f"--steps must be an integer in [1, {MAX_TRAIN_STEPS}]"),
        ("--threads", "100000", f"--threads must be an integer in [1, {MAX_THREADS}]"),
        ("--seed", "-1", "--seed must be an integer in [0, 4294967295], got '-1'"),
        ("--seed", "1,1", "--seed lists 1 more than once"),
    ],
)
def test_train_sizes_are_bounded(tmp_path, capsys, option, value, message):
    args = ["train", "--plant", "first_order", "--preset", "table1-1", "--store", str(tmp_path / "s")]
    assert main([*args, option, value, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "s").exists()


def test_a_shooting_nlp_beyond_its_horizon_bound_is_refused_before_its_set_up(capsys):
    from common.limits import MAX_NLP_HORIZON

    started = time.perf_counter()
    argv = ["run", "--plant", "pendulum", "--controllers", "mpc", "--no-progress"]
    assert main([*argv, "--set", f"mpc.horizon={MAX_NLP_HORIZON + 50}"]) == 2
    assert time.perf_counter() - started < 10  # CasADi's set-up at 150 takes about 110 s
    err = capsys.readouterr().err
    assert f"mpc.horizon={MAX_NLP_HORIZON + 50} is beyond {MAX_NLP_HORIZON}" in err and "Traceback" not in err
