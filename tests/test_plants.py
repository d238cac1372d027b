"""Plants: the one dynamics definition agrees with itself (numpy, CasADi, linearisation) and with
Gymnasium's Pendulum-v1."""

from __future__ import annotations

import math
import pickle

import gymnasium as gym
import numpy as np
import pytest

from plants import ConfigError, equilibrium, linearise, list_plants, make_plant, saturate, wrap_angle

PLANTS = list_plants()


def _random_points(plant, rng, n=5):
    x = rng.uniform(-2, 2, size=(n, plant.n_x))
    u = rng.uniform(plant.u_low, plant.u_high, size=(n, plant.n_u))
    return x, u


@pytest.mark.parametrize("name", PLANTS)
def test_batched_numpy_matches_single_samples(name):
    plant = make_plant(name)
    x, u = _random_points(plant, np.random.default_rng(0))
    batched = plant.step(x, u)
    single = np.array([plant.step(xi, ui) for xi, ui in zip(x, u, strict=True)])
    # Arithmetic is correctly rounded whatever the array's shape, but numpy may evaluate sin and cos
    # of a batch with SIMD kernels (accurate to a few ulps, not correctly rounded) and of one sample
    # with another loop: equal within a few float64 ulps of the state, not bit for bit.
    np.testing.assert_allclose(batched, single, rtol=8 * np.finfo(np.float64).eps, atol=1e-15)
    assert plant.f(x[None], u[None]).shape == (1, len(x), plant.n_x)


@pytest.mark.parametrize("name", PLANTS)
def test_casadi_and_numpy_evaluations_agree(name):
    import casadi as ca

    plant = make_plant(name)
    m = plant.symbolic()
    fun = ca.Function("model", [m.x, m.u], [m.f, m.x_next, m.y])
    for xi, ui in zip(*_random_points(plant, np.random.default_rng(1)), strict=True):
        f, x_next, y = (np.array(v).ravel() for v in fun(xi, ui))
        np.testing.assert_allclose(f, plant.f(xi, ui), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(x_next, plant.step(xi, ui), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(y, plant.output(xi), rtol=1e-12, atol=1e-12)


def _central_difference(fun, z, h=1e-6):
    cols = []
    for i in range(len(z)):
        dz = np.zeros_like(z)
        dz[i] = h
        cols.append((fun(z + dz) - fun(z - dz)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("name", PLANTS)
@pytest.mark.parametrize("discrete", [False, True])
def test_linearisation_matches_finite_differences(name, discrete):
    plant = make_plant(name)
    dyn = plant.step if discrete else plant.f
    # Away from the pendulum's velocity clip, where the discrete rule is smooth.
    x, u = np.array([0.3, -0.4][: plant.n_x]), np.array([0.2])
    lin = linearise(plant, x, u, discrete=discrete)
    np.testing.assert_allclose(lin.A, _central_difference(lambda z: dyn(z, u), x), atol=1e-7)
    np.testing.assert_allclose(lin.B, _central_difference(lambda v: dyn(x, v), u), atol=1e-7)
    np.testing.assert_allclose(lin.C, _central_difference(plant.output, x), atol=1e-7)


def test_linear_plants_match_the_paper_matrices():
    fo = linearise(make_plant("first_order"))
    np.testing.assert_array_equal(fo.A, [[-2.0]])
    np.testing.assert_array_equal(fo.B, [[3.0]])
    so = linearise(make_plant("second_order"))  # eq. (10)
    np.testing.assert_array_equal(so.A, [[0.0, 1.0], [-1.0, -1.0]])
    np.testing.assert_array_equal(so.B, [[0.0], [1.0]])
    np.testing.assert_array_equal(so.C, [[1.0, 0.0]])


def test_euler_step_is_the_papers_update():
    plant = make_plant("first_order")
    np.testing.assert_allclose(plant.step([1.0], [0.5]), [1.0 + 0.05 * (-2.0 + 1.5)])


def test_rk4_is_more_accurate_than_euler_on_the_first_order_plant():
    exact = math.exp(-2 * 0.05)  # x' = -2x from x = 1, u = 0
    euler = make_plant("first_order").step([1.0], [0.0])[0]
    rk4 = make_plant("first_order").replace(integrator="rk4").step([1.0], [0.0])[0]
    assert abs(rk4 - exact) < 1e-6 < abs(euler - exact)


def test_pendulum_steps_like_gymnasium():
    plant = make_plant("pendulum")
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    x = np.array([0.0, 0.0])
    env.state = x.copy()
    speeds = []
    for k in range(300):
        # Spin up first so that the velocity clip acts, then random torques beyond the bounds.
        u = np.array([3.0]) if k < 100 else rng.uniform(-3, 3, size=1)
        env.step(u)  # float64 actions, so that Gymnasium computes in float64 as we do
        x = plant.step(x, plant.saturate(u))
        np.testing.assert_allclose(x, env.state, rtol=1e-12, atol=1e-12)
        speeds.append(abs(x[1]))
    assert max(speeds) == 8.0


def test_pendulum_equilibrium_hangs_at_pi():
    x_ss, u_ss = equilibrium(make_plant("pendulum"))
    np.testing.assert_allclose(x_ss, [math.pi, 0.0], atol=1e-12)
    np.testing.assert_allclose(u_ss, [0.0], atol=1e-12)
    lin = linearise(make_plant("pendulum"), x_ss, u_ss)
    np.testing.assert_allclose(lin.A, [[0, 1], [-15, 0]], atol=1e-12)  # 3g/(2l) cos(pi)


def test_equilibrium_of_a_nonzero_reference():
    plant = make_plant("first_order")
    x_ss, u_ss = equilibrium(plant, np.array([0.6]))
    np.testing.assert_allclose(plant.f(x_ss, u_ss), [0.0], atol=1e-12)
    np.testing.assert_allclose(x_ss, [0.6])
    np.testing.assert_allclose(u_ss, [0.4])  # 2 * 0.6 / 3


def test_saturate_clips_to_bounds_and_keeps_nan():
    out = saturate(np.array([-3.0, 0.5, 3.0, np.nan]), np.array(-1.0), np.array(1.0))
    np.testing.assert_array_equal(out[:3], [-1.0, 0.5, 1.0])
    assert np.isnan(out[3])


def test_wrap_angle_is_shortest_signed_angle():
    np.testing.assert_allclose(
        wrap_angle(np.array([0.1, 2 * math.pi + 0.1, -math.pi - 0.1])), [0.1, 0.1, math.pi - 0.1]
    )
    np.testing.assert_allclose(make_plant("pendulum").error([math.pi], [-math.pi + 0.2]), [-0.2])


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"dt": 0.0}, "dt must be"),
        ({"dt": -0.1}, "dt must be"),
        ({"dt": float("nan")}, "dt must be"),
        ({"u_low": (1.0,), "u_high": (1.0,)}, "empty"),
        ({"u_low": (2.0,), "u_high": (-2.0,)}, "empty"),
        ({"x0": (float("inf"),)}, "finite"),
        ({"x0": (1.0, 2.0)}, "x0 must have 1 entry, got 2"),
        ({"integrator": "leapfrog"}, "valid: euler, rk4"),
        ({"colour": "red"}, "unknown plant field"),
    ],
)
def test_invalid_plant_settings_are_refused(changes, message):
    with pytest.raises(ConfigError, match=message):
        make_plant("first_order").replace(**changes)


def test_with_params_builds_a_perturbed_copy_and_checks_names():
    plant = make_plant("second_order")
    stiff = plant.with_params(wn=2.0)
    assert stiff.params["wn"] == 2.0 and plant.params["wn"] == 1.0
    np.testing.assert_allclose(linearise(stiff).A, [[0, 1], [-4, -2]])
    with pytest.raises(ConfigError, match="valid: wn, zeta"):
        plant.with_params(omega=2.0)
    with pytest.raises(ConfigError, match="finite"):
        plant.with_params(wn=float("nan"))


@pytest.mark.parametrize("name", PLANTS)
def test_a_plant_pickles_to_an_equal_plant_that_steps_alike(name):
    """Worker processes get the plant pickled (a design tune's judge); its params are a mapping proxy."""
    plant = make_plant(name).with_params(**{k: v * 1.1 for k, v in make_plant(name).params.items()})
    copy = pickle.loads(pickle.dumps(plant))
    assert copy == plant and type(copy.params) is type(plant.params)
    with pytest.raises(TypeError):
        copy.params["x"] = 1.0  # still read-only
    x, u = np.asarray(plant.x0) + 0.3, np.asarray(plant.u_high) / 3
    assert np.array_equal(copy.step(x, u), plant.step(x, u))


def test_unknown_plant_lists_valid_names():
    with pytest.raises(ConfigError, match="valid: first_order, pendulum, second_order"):
        make_plant("cartpole")


def test_plants_of_installed_packages_load_through_the_entry_point_group(monkeypatch):
    from importlib.metadata import EntryPoint

    from plants import ENTRY_POINT_GROUP, registry

    ep = EntryPoint(name="ep_plant", value="plants.second_order:make", group=ENTRY_POINT_GROUP)
    seen = []

    def fake_entry_points(*, group):
        seen.append(group)
        return [ep]

    monkeypatch.setattr(registry, "entry_points", fake_entry_points)
    monkeypatch.setattr(registry, "_entry_points_loaded", False)
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    assert "ep_plant" in list_plants() and seen == [ENTRY_POINT_GROUP]
    plant = make_plant("ep_plant")
    assert plant.name == "ep_plant" and plant.params == {"wn": 1.0, "zeta": 0.5}


def test_registering_twice_needs_overwrite():
    from plants import register_plant, unregister_plant

    register_plant("twice", "plants.first_order:make")
    try:
        with pytest.raises(ConfigError, match="already registered"):
            register_plant("twice", "plants.first_order:make")
        register_plant("twice", "plants.pendulum:make", overwrite=True)
        plant = make_plant("twice")
        assert plant.name == "twice" and plant.params["g"] == 10.0  # the pendulum, by its new name
    finally:
        unregister_plant("twice")
