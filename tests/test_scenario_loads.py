"""Loads drawn per episode and truths outside a plant's valid range.

Against independent facts: the draws of the scenarios that existed before drawn loads, hashed on
that code (bit for bit); load arrays computed by hand; the drawn sizes and times tested against
their stated distributions (Kolmogorov-Smirnov, seeded); the generators of
:func:`scenarios.episodes.episode_generators` to find, without the drawer, the episode whose truth
leaves the range.
"""

from __future__ import annotations

import dataclasses
import gzip
import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from bench.cli import main
from plants import ConfigError, Plant, make_plant
from scenarios import EVALUATION, TRAINING, draw_episodes, episode_generators
from scenarios.library import library_names, library_scenario, load_scenario, scenario_identity

QUIET = ["--no-progress"]


def _file(tmp_path: Path, text: str, name: str = "mine") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _scenario(tmp_path: Path, text: str):
    return load_scenario(str(_file(tmp_path, text)))


def _loads(scenario, plant: Plant, steps: int, n: int, **kw) -> list:
    return draw_episodes(scenario, plant, steps, seed=kw.pop("seed", 0), episodes=range(n), **kw)


def _digest(episodes) -> str:
    h = hashlib.sha256()
    for e in episodes:
        h.update(json.dumps(dict(e.truth.params), sort_keys=True).encode())
        for a in (e.x0, e.reference):
            h.update(np.ascontiguousarray(a, dtype=float).tobytes())
        for name in ("noise_z", "noise_abs", "noise_rel", "load", "process"):
            v = getattr(e.disturbances, name)
            h.update(name.encode() + (b"-" if v is None else np.ascontiguousarray(v, dtype=float).tobytes()))
    return h.hexdigest()[:16]


# -- what existed before is unchanged -------------------------------------------------------------

# Hashed on the code before loads were drawn (commit fd20020): seed 3, episodes 0-3, 120 samples.
BEFORE = {
    "load-step": ("2f5b172042435742", "cae564e7a16d2363", "cdb79df6e038b553", "be9188e7e74dca4e"),
    "mismatch": ("47a02846099c1a8d", "667cbe89d16089a1", "5b3d93b0cb510c63", "e9500f8b362c6158"),
    "nominal": ("746fb5bb280fdd4e", "e6eb51ffb39d5082", "791c1474d1d2348d", "3cfee6e426127c6c"),
    "random-start": ("e5eddd4749ac731d", "745e8d60e04aed42", "5dfbcc6a0b4dfc35", "b3101145231e996e"),
    "reference-steps": ("64d52390324de265", "3e81b5014453bda0", "8b7876542d067ed0", "cd9bf41a6c723e18"),
    "sensor-noise": ("9c4e6c3447b84cc9", "cc2837d42eefc598", "5b2a07d318400393", "b241a97941f40526"),
}
"""Per library scenario: its content digest, then the draws on first_order, second_order, pendulum.
``combined`` is not here: it draws its load per episode since issue 17 (its load is load-random's)."""
USER_BEFORE = {
    ('[load]\nkind = "white"\nsize = 0.1\n', "second_order"): "261a6e2cf7666034",
    ('[load]\nkind = "white"\nsize = 0.1\n', "pendulum"): "f224394a8282c2a0",
    (
        '[load]\nkind = "impulse"\nsize = -0.2\nrelative = false\ntime = 1.0\n',
        "second_order",
    ): "dd28957e931b47a1",
    ('[load]\nkind = "impulse"\nsize = -0.2\nrelative = false\ntime = 1.0\n', "pendulum"): "45da7ac8c71b8a0a",
    (
        '[truth]\nzeta = { distribution = "normal", spread = 0.1, relative = false }\nwn = { factor = 1.2 }\n'
        "[process]\nstd = 0.001\n",
        "second_order",
    ): "88836aa6a80200f4",
}


@pytest.mark.parametrize("name", sorted(BEFORE))
def test_the_existing_library_scenarios_keep_their_content_and_draw_bit_for_bit_as_before(name):
    scenario = library_scenario(name)
    assert scenario is not None and scenario_identity(scenario).digest[:16] == BEFORE[name][0]
    for plant, expected in zip(("first_order", "second_order", "pendulum"), BEFORE[name][1:], strict=True):
        assert _digest(_loads(scenario, make_plant(plant), 120, 4, seed=3)) == expected, plant


@pytest.mark.parametrize(("text", "plant"), sorted(USER_BEFORE))
def test_white_impulse_and_truth_files_draw_bit_for_bit_as_before(tmp_path, text, plant):
    scenario = _scenario(tmp_path, text)
    assert _digest(_loads(scenario, make_plant(plant), 120, 4, seed=3)) == USER_BEFORE[(text, plant)]


@pytest.mark.parametrize("plant", ["first_order", "second_order", "pendulum"])
def test_combined_draws_its_load_per_episode_as_load_random_does(plant):
    # The parts of a scenario are drawn from generators of their own, so combined's loads are exactly
    # load-random's; the other parts are those of the scenarios it combines.
    system = make_plant(plant)
    combined = _loads(load_scenario("combined"), system, 200, 20, seed=3)
    alone = _loads(load_scenario("load-random"), system, 200, 20, seed=3)
    for a, b in zip(combined, alone, strict=True):
        assert np.array_equal(a.disturbances.load, b.disturbances.load)
    sizes = {float(e.disturbances.load[-1, 0]) for e in combined}
    assert len(sizes) == 20  # one load per episode, not one for all
    mismatch = _loads(load_scenario("mismatch"), system, 200, 20, seed=3)
    assert [e.truth.params for e in mismatch] == [e.truth.params for e in combined]
    start = _loads(load_scenario("random-start"), system, 200, 20, seed=3)
    assert all(np.array_equal(a.x0, b.x0) for a, b in zip(start, combined, strict=True))


def test_load_random_is_in_the_library_and_reads_back_from_its_stored_form():
    assert "load-random" in library_names()
    scenario = load_scenario("load-random")
    assert scenario.randomised and scenario.load is not None and scenario.load.drawn
    assert scenario_identity(scenario).library
    load = scenario.to_dict()["load"]
    assert load["size"] == {"distribution": "uniform", "center": [0.0], "spread": [0.3]}
    assert load["time_unit"] == "horizon" and load["time"]["center"] == 0.5


# -- load-random: the stated distributions ---------------------------------------------------------


@pytest.mark.parametrize(("plant", "steps"), [("first_order", 1000), ("pendulum", 200)])
def test_load_random_draws_sizes_in_30_percent_of_the_bound_at_times_in_the_middle_third(plant, steps):
    nominal = make_plant(plant)
    bound = max(abs(nominal.u_low[0]), abs(nominal.u_high[0]))
    horizon = steps * nominal.dt
    episodes = _loads(load_scenario("load-random"), nominal, steps, 400, seed=11)
    sizes = np.array([e.load.sizes[0][0] for e in episodes])
    times = np.array([e.load.times[0] for e in episodes])
    assert np.all(np.abs(sizes) <= 0.3 * bound) and (sizes > 0).any() and (sizes < 0).any()
    assert np.all((times >= horizon / 3 - 1e-9) & (times <= 2 * horizon / 3 + 1e-9))
    # The seed is fixed, so these p-values are fixed numbers: a test of the stated law, not a flaky one.
    assert stats.kstest(sizes, stats.uniform(-0.3 * bound, 0.6 * bound).cdf).pvalue > 0.01
    assert stats.kstest(times, stats.uniform(horizon / 3, horizon / 3).cdf).pvalue > 0.01
    for e, size, time in zip(episodes[:20], sizes, times, strict=False):
        load = e.disturbances.load[:, 0]
        k = int(np.ceil(time / nominal.dt - 1e-9))  # the first sample with t >= time
        assert np.all(load[:k] == 0.0) and np.all(load[k:] == size)


def test_a_normal_size_with_a_random_sign_follows_its_law(tmp_path):
    scenario = _scenario(
        tmp_path,
        '[load]\nkind = "step"\nrelative = false\ntime = 1.0\n'
        'size = { distribution = "normal", center = 0.5, spread = 0.1, sign = "random" }\n',
    )
    episodes = _loads(scenario, make_plant("first_order"), 40, 400, seed=5)
    sizes = np.array([e.load.sizes[0][0] for e in episodes])
    positive = int((sizes > 0).sum())
    assert stats.binomtest(positive, len(sizes), 0.5).pvalue > 0.01
    assert stats.kstest(np.abs(sizes), stats.norm(0.5, 0.1).cdf).pvalue > 0.01


# -- common random numbers ---------------------------------------------------------------------------


def test_load_draws_are_reproducible_and_differ_between_seeds():
    scenario, plant = load_scenario("load-random"), make_plant("second_order")
    first, again = (_loads(scenario, plant, 300, 10, seed=4) for _ in range(2))
    for a, b in zip(first, again, strict=True):
        assert a.load == b.load and np.array_equal(a.disturbances.load, b.disturbances.load)
    other = _loads(scenario, plant, 300, 10, seed=5)
    assert all(a.load != b.load for a, b in zip(first, other, strict=True))


def test_training_and_evaluation_draw_disjoint_loads():
    scenario, plant = load_scenario("load-random"), make_plant("first_order")
    evaluation = _loads(scenario, plant, 1000, 200, seed=0, stream=EVALUATION)
    training = _loads(scenario, plant, 1000, 200, seed=0, stream=TRAINING)
    drawn = ({(e.load.times, e.load.sizes) for e in group} for group in (evaluation, training))
    assert not set.intersection(*drawn)


def test_the_load_comes_from_the_load_generator_alone():
    """Episode i's load is the documented arithmetic on the first variates of its own load generator
    (uniform size, normal size, sign uniform, uniform time, normal time), whatever the other parts."""
    nominal = make_plant("pendulum")
    for e in _loads(load_scenario("load-random"), nominal, 200, 5, seed=9):
        rng = episode_generators(9, e.index)["load"]
        u_size, _, _ = rng.uniform(-1, 1, 1), rng.standard_normal(1), rng.random(1)
        u_time = rng.uniform(-1, 1, 1)
        assert e.load.sizes[0][0] == pytest.approx(0.3 * u_size[0] * 2.0, rel=1e-12)
        assert e.load.times[0] == pytest.approx((0.5 + 0.16666666666666666 * u_time[0]) * 10.0, rel=1e-12)
    mismatch = load_scenario("mismatch")
    loaded = dataclasses.replace(mismatch, load=load_scenario("load-random").load)
    truths = [e.truth.params for e in _loads(mismatch, nominal, 200, 5, seed=9)]
    assert [e.truth.params for e in _loads(loaded, nominal, 200, 5, seed=9)] == truths  # no truth moves


def test_every_controller_meets_the_same_drawn_load_and_the_record_holds_it(tmp_path):
    """``bench robust --scenario load-random`` end to end on first_order: the applied load ``d`` of
    every controller is the same per episode, equals the drawn record, and the record is written to
    ``config.json`` and ``episodes.csv``."""
    out = tmp_path / "robust"
    args = ["robust", "--plant", "first_order", "--controllers", "pid,lqr", "--scenario", "load-random"]
    args += ["--episodes", "3", "--steps", "300", "--workers", "1", "--out", str(out), *QUIET]
    assert main(args) == 0
    config = json.loads((out / "config.json").read_text(encoding="utf-8"))
    episodes = pd.read_csv(out / "episodes.csv")
    with gzip.open(out / "trajectories.csv.gz", "rt") as handle:
        trajectories = pd.read_csv(handle)
    expected = _loads(load_scenario("load-random"), make_plant("first_order"), 300, 3, seed=config["seed"])
    for drawn, row, e in zip(config["episodes_drawn"], episodes.to_dict("records"), expected, strict=True):
        assert drawn["load"] == {"kind": "step", "time": e.load.times[0], "size": [e.load.sizes[0][0]]}
        assert (row["load_time"], row["load_u"]) == pytest.approx((e.load.times[0], e.load.sizes[0][0]))
        mine = trajectories[
            (trajectories["episode"] == e.index) & (trajectories["scenario"] == "load-random")
        ]
        d = {name: group["d"].to_numpy() for name, group in mine.groupby("controller")}
        assert set(d) == {"pid", "lqr"}
        np.testing.assert_array_equal(d["pid"], d["lqr"])
        np.testing.assert_allclose(d["pid"], e.disturbances.load[:, 0], rtol=1e-6)  # 7 digits stored
    report = (out / "report.md").read_text(encoding="utf-8")
    worst = config["worst_episodes"]["lqr"]["episode"]
    assert f"load_time = {expected[worst].load.times[0]:.6g}" in report  # the worst episode's draw


def test_bench_run_records_and_reports_the_replayed_episodes_load(tmp_path):
    out = tmp_path / "run"
    args = ["run", "--plant", "first_order", "--controllers", "pid", "--scenario", "load-random"]
    assert main([*args, "--episode", "1", "--steps", "300", "--out", str(out), *QUIET]) == 0
    drawn = json.loads((out / "config.json").read_text(encoding="utf-8"))["episode_drawn"]
    (e,) = draw_episodes(load_scenario("load-random"), make_plant("first_order"), 300, seed=0, episodes=[1])
    assert drawn["load"] == {"kind": "step", "time": e.load.times[0], "size": [e.load.sizes[0][0]]}
    report = (out / "report.md").read_text(encoding="utf-8")
    assert (
        f"**episode load**: kind = step; size = {e.load.sizes[0][0]!r}; time = {e.load.times[0]!r}" in report
    )


# -- ramps and sequences, by hand ------------------------------------------------------------------


def test_a_ramp_rises_linearly_from_its_time_over_its_duration(tmp_path):
    scenario = _scenario(
        tmp_path, '[load]\nkind = "ramp"\nsize = 0.5\nrelative = false\ntime = 0.2\nduration = 0.4\n'
    )
    (e,) = _loads(scenario, make_plant("first_order").replace(dt=0.1), 10, 1)
    # t = 0, 0.1, ..., 0.9: zero until 0.2, then 0.5 (t - 0.2) / 0.4, held at 0.5 from 0.6 on
    expected = [0, 0, 0, 0.125, 0.25, 0.375, 0.5, 0.5, 0.5, 0.5]
    np.testing.assert_allclose(e.disturbances.load[:, 0], expected, atol=1e-12)
    assert e.describe()["load"] == {"kind": "ramp", "time": 0.2, "size": [0.5], "duration": 0.4}


def test_a_sequence_is_the_sum_of_its_steps_relative_to_the_bound_at_horizon_times(tmp_path):
    text = (
        '[load]\nkind = "sequence"\nrelative = true\ntime_unit = "horizon"\n'
        "[[load.sequence]]\nsize = 0.2\ntime = 0.2\n"
        "[[load.sequence]]\nsize = -0.5\ntime = 0.5\n"
    )
    plant = make_plant("pendulum").replace(dt=0.1)  # bound 2; 10 samples: a horizon of 1 s
    (e,) = _loads(_scenario(tmp_path, text), plant, 10, 1)
    expected = [0, 0, 0.4, 0.4, 0.4, -0.6, -0.6, -0.6, -0.6, -0.6]
    np.testing.assert_allclose(e.disturbances.load[:, 0], expected, atol=1e-12)
    assert e.describe()["load"] == {
        "kind": "sequence",
        "steps": [{"time": 0.2, "size": [0.4]}, {"time": 0.5, "size": [-1.0]}],
    }
    assert e.load.columns(("torque",)) == {
        "load1_time": 0.2,
        "load1_torque": 0.4,
        "load2_time": 0.5,
        "load2_torque": -1.0,
    }


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[load]\nkind = "ramp"\nsize = 0.1\n', r"load: a ramp load needs duration"),
        ('[load]\nkind = "step"\nsize = 0.1\nduration = 1\n', r"load\.duration does not apply to a step"),
        ('[load]\nkind = "sequence"\nsize = 0.1\n', r"load\.size does not apply to a sequence"),
        ('[load]\nkind = "sequence"\nsequence = []\n', r"load\.sequence must be a list of steps"),
        ('[load]\nkind = "white"\nsize = { distribution = "uniform", spread = 1 }\n', r"is its std"),
        ('[load]\nkind = "step"\nsize = { distribution = "uniform" }\n', r"load\.size: a uniform draw needs"),
        ('[load]\nkind = "step"\nsize = { spread = 0.1 }\n', r"load\.size: a fixed value takes no spread"),
        (
            '[load]\nkind = "step"\nsize = 0.1\ntime = { distribution = "normal", spread = 1 }\n',
            r"time needs center",
        ),
        (
            '[load]\nkind = "step"\nsize = { center = 0.1, sign = "maybe" }\n',
            r"load\.size\.sign must be one of",
        ),
        (
            '[load]\nkind = "step"\nsize = 0.1\ntime_unit = "min"\n',
            r"load\.time_unit must be one of s, horizon",
        ),
        (
            '[load]\nkind = "step"\nsize = 0.1\ntime = { center = 1, distribution = "normal", spread = -1}\n',
            r"load\.time\.spread must be a finite number >= 0",
        ),
    ],
)
def test_a_bad_load_names_its_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=r"mine\.toml: .*" + message):
        _scenario(tmp_path, text)


# -- a truth outside the plant's valid range ---------------------------------------------------------

WIDE = '[truth]\na = { distribution = "uniform", spread = 1.5 }\n'


def _first_negative(seed: int, n: int) -> tuple[int, float]:
    """The first episode whose uniform spread of 1.5 on a = 2 draws a <= 0, from the truth generators
    (the truth draws one uniform per parameter, a first, in the plant's order)."""
    for i in range(n):
        u = episode_generators(seed, i)["truth"].uniform(-1.0, 1.0, 2)[0]
        a = 2.0 * (1 + 1.5 * u)
        if a <= 0:
            return i, a
    raise AssertionError("no episode draws a <= 0")


def test_a_drawn_truth_outside_the_range_is_refused_naming_parameter_episode_and_value(tmp_path):
    index, value = _first_negative(0, 50)
    with pytest.raises(ConfigError) as info:
        _loads(_scenario(tmp_path, WIDE), make_plant("first_order"), 20, 50)
    message = str(info.value)
    assert f"episode {index} (seed 0) draws the truth's a = {value:.6g} (nominal 2)" in message
    assert "outside the valid range of plant 'first_order' (a must be a finite number > 0" in message
    assert "narrow the spread in truth.a, or set sign_may_change = true in truth.a" in message


def test_the_wildcard_entry_is_named_and_every_plant_declares_its_ranges(tmp_path):
    wide = _scenario(tmp_path, '[truth]\n"*" = { distribution = "uniform", spread = 2.5 }\n')
    with pytest.raises(
        ConfigError, match=r"draws the truth's (wn|zeta) = -.*narrow the spread in truth\.\"\*\""
    ):
        _loads(wide, make_plant("second_order"), 20, 50)
    for name in ("first_order", "second_order", "pendulum"):
        plant = make_plant(name)
        assert set(plant.ranges) == set(plant.params)
        for parameter, valid in plant.ranges.items():
            assert (
                valid.check(plant.params[parameter], parameter) == plant.params[parameter]
            )  # nominal inside


def test_sign_may_change_lets_the_draw_leave_the_range(tmp_path):
    text = '[truth]\na = { distribution = "uniform", spread = 1.5, sign_may_change = true }\n'
    scenario = _scenario(tmp_path, text)
    assert scenario.to_dict()["truth"]["a"]["sign_may_change"] is True
    episodes = _loads(scenario, make_plant("first_order"), 20, 50)
    index, value = _first_negative(0, 50)
    assert episodes[index].truth.params["a"] == pytest.approx(value, rel=1e-12) and value < 0


def test_a_fixed_truth_outside_the_range_is_refused_and_a_command_line_truth_is_the_users(tmp_path):
    with pytest.raises(
        ConfigError, match=r"episode 0 \(seed 0\) sets the truth's zeta = -0\.5 .*change truth\.zeta"
    ):
        _loads(_scenario(tmp_path, "[truth]\nzeta = { factor = -1.0 }\n"), make_plant("second_order"), 20, 1)
    (e,) = _loads(load_scenario("nominal"), make_plant("second_order"), 20, 1, truth_overrides={"zeta": -0.1})
    assert e.truth.params["zeta"] == -0.1


@pytest.mark.parametrize("command", ["robust", "train", "tune"])
def test_every_command_refuses_the_scenario_with_exit_2(tmp_path, capsys, command):
    bad = str(_file(tmp_path, "[truth]\na = { factor = -1.0 }\n"))
    out = tmp_path / "out"
    argv = {
        "robust": ["robust", "--controllers", "pid", "--episodes", "2", "--steps", "40", "--out", str(out)],
        "train": [
            "train",
            "--steps",
            "200",
            "--set",
            "learning_starts=100",
            "--store",
            str(tmp_path / "store"),
        ],
        "tune": [
            "tune",
            "--spec",
            "SSE<=2",
            "--budget",
            "1",
            "--out",
            str(out),
            "--store",
            str(tmp_path / "s"),
        ],
    }[command]
    assert main([*argv, "--plant", "first_order", "--scenario", bad, *QUIET]) == 2
    err = capsys.readouterr().err
    assert "sets the truth's a = -2 (nominal 2), outside the valid range of plant 'first_order'" in err
    assert not out.exists() and not (tmp_path / "store").exists()
