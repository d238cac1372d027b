"""The closed-loop harness: one saturation for all, honest records, diverging loops stopped."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import pytest

import reports
from bench.cli import main
from bench.core.harness import DIVERGENCE_CEILING, DIVERGENCE_FACTOR, divergence_limit, simulate
from controllers import STATUS_OK, DecayTarget, make_controller
from plants import Plant, make_plant
from plants.ops import Ops
from reports.schema import LOAD_METRICS
from scenarios.disturbances import Disturbances


class Constant:
    """A controller that always commands the same input (and may misbehave on purpose)."""

    def __init__(self, u: float, *, nan_at: int | None = None, bad: float = math.nan) -> None:
        self.name, self.status, self.u, self.nan_at, self.calls = "constant", STATUS_OK, u, nan_at, 0
        self.bad = bad

    def reset(self) -> None:
        self.calls = 0

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        self.calls += 1
        return np.array([self.bad if self.calls - 1 == self.nan_at else self.u])


def test_commands_are_saturated_by_the_harness_and_both_are_logged():
    plant = make_plant("first_order")
    traj = simulate(plant, Constant(5.0), 20)
    np.testing.assert_array_equal(traj.u_cmd, 5.0)
    np.testing.assert_array_equal(traj.u, 1.0)
    assert traj.saturated.all()
    # The plant advanced with the applied input: x_{k+1} = x_k + dt (-2 x_k + 3 * 1).
    np.testing.assert_allclose(traj.x[1], traj.x[0] + 0.05 * (-2 * traj.x[0] + 3.0))


def test_record_shapes_times_and_errors():
    plant = make_plant("pendulum")
    traj = simulate(plant, Constant(0.0), 30)
    assert traj.x.shape == (30, 2) and traj.u.shape == (30, 1) and traj.y.shape == (30, 1)
    np.testing.assert_allclose(traj.t, np.arange(30) * 0.05)
    np.testing.assert_allclose(traj.e, plant.error(traj.r, traj.y))
    assert np.all(traj.step_s > 0) and traj.status == ("ok",) * 30


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_command_ends_the_episode_and_is_never_applied(bad):
    plant = make_plant("first_order")
    ctrl = Constant(0.5, nan_at=3, bad=bad)
    traj = simulate(plant, ctrl, 10)
    assert traj.stop == (
        f"controller returned the non-finite command [{bad}] at t = 0.15 s (step 3 of 10); "
        "it was not applied (controller status: ok)"
    )
    assert len(traj.t) == 4 and traj.applied == 3 and ctrl.calls == 4
    x = 1.0  # three Euler steps with u = 0.5, then the state at which the command was refused
    for k in range(4):
        assert traj.x[k, 0] == pytest.approx(x, rel=1e-15)
        x += 0.05 * (-2 * x + 3 * 0.5)
    np.testing.assert_array_equal(traj.u[:3, 0], 0.5)
    assert np.isnan(traj.u_cmd[3, 0]) and np.isnan(traj.u[3, 0])  # recorded as NaN, never inf
    assert traj.status == ("ok",) * 3 + (f"stopped: {traj.stop}",) and traj.failed_steps == 0


def test_a_controller_that_never_returns_a_number_leaves_the_initial_sample():
    traj = simulate(make_plant("first_order"), Constant(0.5, nan_at=0), 10)
    assert traj.applied == 0 and len(traj.t) == 1 and traj.x[0, 0] == 1.0
    assert "at t = 0 s (step 0 of 10)" in traj.stop


def _place_at_dt_10() -> tuple[Plant, Any]:
    plant = make_plant("first_order").replace(dt=10.0)
    return plant, make_controller("place", plant, spec=DecayTarget(K=4.0))


def test_place_at_dt_10_diverges_and_is_stopped_at_the_analytic_sample():
    # x' = -2x + 3u with u = -k x, k = (K - 2) / 3 = 2/3 places the pole at -K = -4. Forward Euler at
    # dt = 10 multiplies x by 1 - dt K = -39 while |u| <= 1; beyond |x| = 1.5 the input saturates at
    # -sign(x) and x+ = x + dt (-2x - 3 sign x) = -19 x - 30 sign x: the loop diverges geometrically.
    plant, ctrl = _place_at_dt_10()
    limit = DIVERGENCE_FACTOR * 1.0  # the scale max(1, |x0| = 1, |y_ref| = 0, |u| <= 1) is 1
    xs = [1.0, 1.0 * (1 - 10 * 4.0)]
    while abs(xs[-1]) <= limit:
        xs.append(-19 * xs[-1] - 30 * math.copysign(1.0, xs[-1]))
    assert xs == [1.0, -39.0, 771.0, -14679.0, 278931.0, -5299719.0]  # stops at sample 5, t = 50 s
    traj = simulate(plant, ctrl, 30)
    np.testing.assert_array_equal(traj.x[:, 0], xs)
    assert (
        traj.stop == "diverged at t = 50 s (step 5 of 30): |x| = 5.3e+06 exceeded the divergence limit 1e+06"
    )
    assert traj.applied == 5 and np.isnan(traj.u[-1, 0]) and traj.saturated[1:5].all()
    assert np.isfinite(traj.x).all() and np.isfinite(traj.u[:5]).all()


def test_divergence_limit_scales_with_the_test_condition_and_is_capped():
    plant = make_plant("first_order")
    assert divergence_limit(plant, np.array([1.0]), np.array([0.0])) == DIVERGENCE_FACTOR
    assert divergence_limit(plant, np.array([-250.0]), np.array([3.0])) == 250 * DIVERGENCE_FACTOR
    wide = plant.replace(u_low=(-1e308,), u_high=(1e308,))
    assert divergence_limit(wide, np.array([1.0]), np.array([0.0])) == DIVERGENCE_CEILING
    # A test condition beyond the ceiling is not itself a divergence: twice its magnitude (inf: finite only).
    assert divergence_limit(plant, np.array([1e200]), np.array([0.0])) == 2e200
    assert divergence_limit(plant, np.array([1e308]), np.array([0.0])) == math.inf


def test_a_state_that_overflows_to_inf_is_stopped_and_stored_as_nan():
    plant = make_plant("first_order").replace(u_low=(-1e308,), u_high=(1e308,))
    traj = simulate(plant, Constant(1e308), 10)  # x1 = 1 + 0.05 (-2 + 3e308): inf
    assert traj.stop == "diverged at t = 0.05 s (step 1 of 10): the state x became inf"
    assert traj.applied == 1 and np.isnan(traj.x[1, 0]) and np.isnan(traj.y[1, 0])
    traj = simulate(plant, Constant(1e200), 10)  # finite, but far beyond the capped limit
    assert traj.stop.endswith(f"|x| = 1.5e+199 exceeded the divergence limit {DIVERGENCE_CEILING:.3g}")


def _integrator(angle: bool) -> Plant:
    def rhs(x: list, u: list, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
        return [u[0]]

    flags = (angle,)
    return Plant(
        "integrator",
        rhs,
        lambda x, p, ops: [x[0]],
        ("th",),
        ("u",),
        ("th",),
        (-1.0,),
        (1.0,),
        (0.0,),
        (0.0,),
        dt=1e5,
        angle_states=flags,
        angle_outputs=flags,
    )


def test_only_non_angle_states_are_held_to_the_divergence_limit():
    # x_k = k dt = k 1e5 exactly; the limit is 1e6 (scale 1), so x_11 = 1.1e6 is the first beyond it.
    traj = simulate(_integrator(angle=False), Constant(1.0), 30)
    assert traj.applied == 11 and traj.x[-1, 0] == 1.1e6 and "step 11 of 30" in traj.stop
    winding = simulate(_integrator(angle=True), Constant(1.0), 30)  # an angle that winds up is no divergence
    assert winding.stop == "" and winding.applied == 30 and winding.x[-1, 0] == 2.9e6


def test_a_diverging_controller_keeps_the_other_rows_and_the_run_exits_0(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", "--plant", "first_order", "--controllers", "place,lqr", "--set", "plant.dt=10"]
    assert main([*args, "--steps", "300", "--out", str(out), "--no-progress"]) == 0
    assert "place: diverged at t = 50 s (step 5 of 300)" in capsys.readouterr().out
    metrics = pd.read_csv(out / "metrics.csv", keep_default_na=False, na_values=[""]).set_index("controller")
    response = ["Tr", "Tr_10_90", "Ts", "O", "SSE", "CE_abs", "CE_sq", "IAE"]
    assert metrics.loc["place", response].isna().all()
    assert metrics.loc["place", "notes"].startswith("diverged at t = 50 s (step 5 of 300): |x| = 5.3e+06")
    assert dict(metrics["outcome"]) == {"place": "diverged", "lqr": "completed"}
    numbers = metrics.drop(columns=["plant", "scenario", "outcome", "notes", *LOAD_METRICS])  # no load: NaN
    assert np.isfinite(numbers.drop(index="place").to_numpy(dtype=float)).all()
    assert np.isfinite(
        numbers.loc["place", ["sat_frac", "step_ms_median", "failed_steps"]].to_numpy(float)
    ).all()
    assert metrics.loc["place", "sat_frac"] == pytest.approx(4 / 5)  # steps 1-4 of the 5 applied
    assert "inf" not in (out / "trajectories.csv").read_text().lower()
    run = reports.read_run(out)
    assert len(run.trajectory("place")) == 6 and len(run.trajectory("lqr")) == 300


def test_reference_per_step_and_reset_between_episodes():
    plant = make_plant("first_order")
    ctrl = Constant(0.0)
    r = np.linspace(0, 1, 15)[:, None]
    traj = simulate(plant, ctrl, 15, reference=r, x0=np.array([0.5]))
    np.testing.assert_array_equal(traj.r, r)
    assert traj.x[0, 0] == 0.5 and ctrl.calls == 15
    simulate(plant, ctrl, 5)
    assert ctrl.calls == 5
    with pytest.raises(ValueError, match="reference must have shape"):
        simulate(plant, ctrl, 5, reference=np.zeros((4, 1)))


class Recorder:
    """A proportional controller that keeps every state it was given."""

    def __init__(self, gain: float = 0.5) -> None:
        self.name, self.status, self.gain, self.seen = "recorder", STATUS_OK, gain, []

    def reset(self) -> None:
        self.seen = []

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        self.seen.append(np.array(x))
        return np.array([-self.gain * x[0]])


def test_measurement_noise_reaches_the_controller_and_not_the_plant():
    plant, steps = make_plant("second_order"), 50
    z = np.random.default_rng(3).standard_normal((steps, 2))
    dist = Disturbances(noise_z=z, noise_abs=np.array([0.01, 0.0]), noise_rel=np.array([0.0, 0.1]))
    ctrl = Recorder()
    traj = simulate(plant, ctrl, steps, disturbances=dist)
    seen = np.array(ctrl.seen)
    # What the controller was given is the true state plus (abs + rel |x|) z, state by state.
    np.testing.assert_array_equal(seen, traj.x_meas)
    np.testing.assert_allclose(seen[:, 0] - traj.x[:, 0], 0.01 * z[:, 0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(seen[:, 1] - traj.x[:, 1], 0.1 * np.abs(traj.x[:, 1]) * z[:, 1], atol=1e-15)
    # The plant moved with the commands computed from the noisy states; outputs are the true ones.
    for k in range(steps - 1):
        u = plant.saturate(np.array([-0.5 * seen[k, 0]]))
        np.testing.assert_array_equal(traj.x[k + 1], plant.step(traj.x[k], u))
    np.testing.assert_array_equal(traj.y[:, 0], traj.x[:, 0])


def test_a_load_acts_after_the_saturation_and_is_recorded_apart():
    plant, steps = make_plant("first_order"), 20
    load = np.full((steps, 1), 0.2)
    traj = simulate(plant, Constant(5.0), steps, disturbances=Disturbances(load=load))
    np.testing.assert_array_equal(traj.u_cmd, 5.0)
    np.testing.assert_array_equal(traj.u, 1.0)  # the command is saturated; the load is not
    np.testing.assert_array_equal(traj.d, 0.2)
    x = 1.0
    for k in range(steps):
        assert traj.x[k, 0] == pytest.approx(x, rel=1e-14)
        x = x + 0.05 * (-2 * x + 3 * (1.0 + 0.2))  # the plant receives u + d = 1.2


def test_process_noise_is_added_after_each_update():
    plant, steps = make_plant("first_order"), 10
    w = np.random.default_rng(0).normal(0, 0.01, (steps, 1))
    traj = simulate(plant, Constant(0.0), steps, disturbances=Disturbances(process=w))
    for k in range(steps - 1):
        assert traj.x[k + 1, 0] == traj.x[k, 0] + 0.05 * (-2 * traj.x[k, 0]) + w[k, 0]


def test_no_disturbances_is_bit_identical_to_the_plain_loop():
    plant = make_plant("pendulum")
    ctrl = make_controller("lqr", plant, spec=DecayTarget(K=1.0))
    plain = simulate(plant, ctrl, 100)
    off = simulate(plant, ctrl, 100, disturbances=Disturbances())
    for name in ("x", "y", "e", "u_cmd", "u"):
        np.testing.assert_array_equal(getattr(plain, name), getattr(off, name))
    np.testing.assert_array_equal(off.measured, off.x)
    np.testing.assert_array_equal(off.load, 0.0)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("load", np.zeros((3, 1)), "load must have shape (10, 1)"),
        ("process", np.full((10, 1), math.nan), "process holds non-finite"),
        ("noise_z", np.zeros((10, 1)), "needs noise_abs or noise_rel"),
    ],
)
def test_disturbances_of_the_wrong_shape_or_value_are_refused(field, value, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        simulate(make_plant("first_order"), Constant(0.0), 10, disturbances=Disturbances(**{field: value}))
