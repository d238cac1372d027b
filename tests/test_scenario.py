"""Scenarios and their episodes: the library as data, common random numbers, draws inside the stated
boxes, and every bad input refused with the file, the key and what is valid."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from bench.core.harness import simulate
from controllers import DecayTarget, make_controller
from plants import ConfigError, Plant, make_plant
from scenarios.disturbances import Disturbances
from scenarios.episodes import Episode, draw_episodes
from scenarios.library import describe_scenarios, list_scenarios, load_scenario
from scenarios.model import Scenario, parse_scenario

PLANTS = ("first_order", "second_order", "pendulum")
LIBRARY = (
    "nominal",
    "mismatch",
    "sensor-noise",
    "load-step",
    "load-random",
    "random-start",
    "reference-steps",
    "combined",
)
FIELDS = ("noise_z", "noise_abs", "noise_rel", "load", "process")


def draws(scenario: str | Scenario, plant: str | Plant = "first_order", n: int = 20, **kw):
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    nominal = make_plant(plant) if isinstance(plant, str) else plant
    steps = kw.pop("steps", 200)
    return draw_episodes(
        sc, nominal, steps, seed=kw.pop("seed", 0), episodes=kw.pop("episodes", range(n)), **kw
    )


def user_scenario(tmp_path: Path, text: str, name: str = "mine") -> Scenario:
    path = tmp_path / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return load_scenario(str(path))


def same_episode(a: Episode, b: Episode) -> bool:
    arrays = [(a.x0, b.x0), (a.reference, b.reference)]
    arrays += [(getattr(a.disturbances, f), getattr(b.disturbances, f)) for f in FIELDS]
    equal = all(
        (x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))
        for x, y in arrays
    )
    return equal and dict(a.truth.params) == dict(b.truth.params)


# -- the library ----------------------------------------------------------------------------------------


def test_the_library_holds_the_named_scenarios_each_with_a_description():
    assert set(LIBRARY) <= set(list_scenarios())
    assert list_scenarios() == sorted(list_scenarios())
    described = describe_scenarios()
    for name in list_scenarios():
        scenario = load_scenario(name)
        assert scenario.name == name and described[name] == scenario.description
        assert scenario.description and "\n" not in scenario.description
        assert scenario.source.endswith(f"scenarios/library/{name}.toml")


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("name", LIBRARY)
def test_every_library_scenario_draws_twenty_episodes_for_every_plant(name, plant):
    nominal = make_plant(plant)
    episodes = draws(name, plant, 20, steps=150)
    assert [e.index for e in episodes] == list(range(20))
    for e in episodes:
        assert e.x0.shape == (nominal.n_x,) and e.reference.shape == (nominal.n_y,)
        assert np.all(np.isfinite(e.x0)) and np.all(np.isfinite(e.reference))
        e.disturbances.check(nominal, 150)  # shapes and finiteness as the harness demands
        assert not e.x0.flags.writeable  # shared by every controller: nobody may change it
        loaded = load_scenario(name).load is not None  # a step load's times and sizes are recorded
        recorded = {"episode", "seed", "params", "x0", "reference"} | ({"load"} if loaded else set())
        assert set(e.describe()) == recorded
    assert load_scenario(name).randomised == any(not same_episode(episodes[0], e) for e in episodes[1:])


def test_nominal_is_the_plant_itself_with_no_disturbances():
    for plant in PLANTS:
        nominal = make_plant(plant)
        for e in draws("nominal", nominal, 3):
            assert e.truth is nominal
            np.testing.assert_array_equal(e.x0, nominal.x0)
            np.testing.assert_array_equal(e.reference, nominal.y_ref)
            assert e.disturbances == Disturbances() and all(
                getattr(e.disturbances, f) is None for f in FIELDS
            )
    assert not load_scenario("nominal").randomised


@pytest.mark.parametrize("plant", ["first_order", "second_order"])
def test_a_nominal_episode_runs_exactly_as_the_plain_harness(plant):
    nominal = make_plant(plant)
    episode = draws("nominal", nominal, episodes=[0])[0]
    plain = simulate(nominal, make_controller("lqr", nominal, spec=DecayTarget(K=2.0)), 100)
    ran = simulate(
        episode.truth,
        make_controller("lqr", nominal, spec=DecayTarget(K=2.0)),
        100,
        x0=episode.x0,
        reference=episode.reference,
        disturbances=episode.disturbances,
    )
    for name in ("x", "y", "u_cmd", "u"):
        np.testing.assert_array_equal(getattr(ran, name), getattr(plain, name))


def test_mismatch_draws_every_parameter_but_the_pendulum_velocity_clip():
    params = np.array([list(e.truth.params.values()) for e in draws("mismatch", "pendulum", 50)])
    g, m, length, max_speed = params.T
    assert np.all(max_speed == 8.0)
    for values, nominal in ((g, 10.0), (m, 1.0), (length, 1.0)):
        assert np.all(np.abs(values / nominal - 1) <= 0.3) and np.ptp(values) > 0.3 * nominal


def test_reference_steps_start_at_rest_and_the_pendulum_aims_around_pi():
    for plant, center, spread in (
        ("first_order", 0.0, 0.5),
        ("second_order", 0.0, 0.5),
        ("pendulum", math.pi, 0.35),
    ):
        episodes = draws("reference-steps", plant, 40)
        refs = np.array([e.reference[0] for e in episodes])
        assert np.all(np.abs(refs - center) <= spread) and np.ptp(refs) > spread  # spread, not a constant
        assert all(np.array_equal(e.x0, np.zeros_like(e.x0)) for e in episodes)


def test_load_step_is_thirty_percent_of_the_bound_from_five_seconds():
    for plant in PLANTS:
        nominal = make_plant(plant)
        load = draws("load-step", nominal, 1)[0].disturbances.load
        k = round(5.0 / nominal.dt)
        np.testing.assert_array_equal(load[:k], 0.0)
        np.testing.assert_array_equal(load[k:], 0.3 * max(abs(nominal.u_low[0]), abs(nominal.u_high[0])))


# -- common random numbers ------------------------------------------------------------------------------


def test_draws_are_bit_identical_for_one_seed_and_index_and_differ_for_another():
    first, again = draws("combined", "second_order", 5), draws("combined", "second_order", 5)
    assert all(same_episode(a, b) for a, b in zip(first, again, strict=True))
    alone = draws("combined", "second_order", episodes=[3])[0]  # replaying one episode: the same draws
    assert same_episode(alone, first[3])
    assert not any(same_episode(first[0], e) for e in first[1:])
    other_seed = draws("combined", "second_order", 5, seed=1)
    assert not any(same_episode(a, b) for a, b in zip(first, other_seed, strict=True))


def test_enabling_one_component_does_not_change_the_draws_of_another():
    for plant in PLANTS:
        combined = draws("combined", plant, 10)
        parts = {
            name: draws(name, plant, 10)
            for name in ("mismatch", "random-start", "sensor-noise", "load-random")
        }
        for i, e in enumerate(combined):
            assert dict(e.truth.params) == dict(parts["mismatch"][i].truth.params)
            np.testing.assert_array_equal(e.x0, parts["random-start"][i].x0)
            np.testing.assert_array_equal(
                e.disturbances.noise_z, parts["sensor-noise"][i].disturbances.noise_z
            )
            np.testing.assert_array_equal(e.disturbances.load, parts["load-random"][i].disturbances.load)


def test_narrowing_one_parameter_does_not_move_another_parameters_draw(tmp_path):
    both = user_scenario(tmp_path, '[truth]\n"*" = { distribution = "uniform", spread = 0.3 }\n', "both")
    one = user_scenario(
        tmp_path, '[truth]\n"*" = { distribution = "uniform", spread = 0.3 }\nwn = { factor = 0.5 }\n', "one"
    )
    for a, b in zip(draws(both, "second_order", 10), draws(one, "second_order", 10), strict=True):
        assert a.truth.params["zeta"] == b.truth.params["zeta"] and b.truth.params["wn"] == 0.5


def test_truth_overrides_replace_a_draw_and_keep_the_others():
    plain = draws("mismatch", "second_order", 5)
    varied = draws("mismatch", "second_order", 5, truth_overrides={"zeta": 0.2})
    for a, b in zip(plain, varied, strict=True):
        assert b.truth.params["zeta"] == 0.2 and b.truth.params["wn"] == a.truth.params["wn"]
    nominal = make_plant("second_order")
    fixed = draws("nominal", nominal, 1, truth_overrides={"zeta": 0.2})[0].truth
    assert dict(fixed.params) == {"wn": 1.0, "zeta": 0.2} and dict(nominal.params)["zeta"] == 0.5


# -- the distributions --------------------------------------------------------------------------------


def test_uniform_relative_and_absolute_draws_fill_their_stated_box(tmp_path):
    scenario = user_scenario(
        tmp_path,
        '[truth]\na = { distribution = "uniform", spread = 0.3 }\n'
        'b = { distribution = "uniform", spread = 0.5, relative = false }\n',
    )
    n = 2000
    params = np.array([[e.truth.params["a"], e.truth.params["b"]] for e in draws(scenario, n=n)])
    for values, low, high in ((params[:, 0], 1.4, 2.6), (params[:, 1], 2.5, 3.5)):
        assert np.all((values >= low) & (values <= high))
        width = high - low
        # Uniform on [low, high]: mean (low + high) / 2 with standard error width / sqrt(12 n); the
        # extremes of n draws lie within a few width / n of the ends.
        assert abs(values.mean() - (low + high) / 2) < 4 * width / math.sqrt(12 * n)
        assert values.min() < low + 10 * width / n and values.max() > high - 10 * width / n
        assert values.std() == pytest.approx(width / math.sqrt(12), rel=0.05)


def test_normal_draws_have_the_stated_standard_deviation(tmp_path):
    scenario = user_scenario(
        tmp_path,
        '[truth]\nwn = { distribution = "normal", spread = 0.1 }\n'
        'zeta = { distribution = "normal", spread = 0.05, relative = false }\n',
    )
    params = np.array(
        [[e.truth.params["wn"], e.truth.params["zeta"]] for e in draws(scenario, "second_order", 2000)]
    )
    np.testing.assert_allclose(params.mean(axis=0), [1.0, 0.5], atol=4 * 0.1 / math.sqrt(2000))
    np.testing.assert_allclose(params.std(axis=0), [0.1 * 1.0, 0.05], rtol=0.06)


def test_initial_and_reference_boxes_per_component(tmp_path):
    scenario = user_scenario(
        tmp_path,
        "[initial]\ncenter = [0.5, -1.0]\nspread = [0.2, 0.0]\n[reference]\ncenter = 0.3\nspread = 0.1\n",
    )
    episodes = draws(scenario, "second_order", 500)
    x0 = np.array([e.x0 for e in episodes])
    refs = np.array([e.reference[0] for e in episodes])
    assert np.all(np.abs(x0[:, 0] - 0.5) <= 0.2) and np.ptp(x0[:, 0]) > 0.38
    assert np.all(x0[:, 1] == -1.0)
    assert np.all(np.abs(refs - 0.3) <= 0.1) and np.ptp(refs) > 0.19


def test_random_start_centres_on_the_plant_x0():
    x0 = np.array([e.x0 for e in draws("random-start", "second_order", 300)])
    assert np.all(np.abs(x0 - [1.0, 0.0]) <= 0.5)
    np.testing.assert_allclose(x0.mean(axis=0), [1.0, 0.0], atol=4 * 0.5 / math.sqrt(3 * 300))


def test_measurement_and_process_noise_arrays(tmp_path):
    absolute = draws("sensor-noise", "pendulum", 1, steps=50)[0].disturbances
    assert absolute.noise_z.shape == (50, 2) and absolute.noise_rel is None
    np.testing.assert_array_equal(absolute.noise_abs, [0.02, 0.02])
    scenario = user_scenario(tmp_path, "[noise]\nstd = [0.1, 0.0]\nrelative = true\n[process]\nstd = 0.01\n")
    d = draws(scenario, "pendulum", 1, steps=4000)[0].disturbances
    assert d.noise_abs is None
    np.testing.assert_array_equal(d.noise_rel, [0.1, 0.0])
    assert d.process.shape == (4000, 2) and d.process.std() == pytest.approx(0.01, rel=0.05)
    assert d.noise_z.std() == pytest.approx(1.0, rel=0.05)  # standard normals, scaled by the harness


def test_an_impulse_integrates_to_its_area_on_one_sample(tmp_path):
    scenario = user_scenario(tmp_path, '[load]\nkind = "impulse"\nsize = 0.2\ntime = 1.0\n')
    nominal = make_plant("pendulum")
    load = draws(scenario, nominal, 1, steps=100)[0].disturbances.load
    assert np.count_nonzero(load) == 1 and load[20, 0] != 0
    assert load.sum() * nominal.dt == pytest.approx(0.2 * 2.0)  # relative: a fraction of the bound 2


def test_a_step_starts_at_the_sample_whose_time_reaches_its_time(tmp_path):
    # 29 * 0.01 is 0.28999999999999998 in floats: still the sample at t = 0.29.
    scenario = user_scenario(tmp_path, '[load]\nkind = "step"\nsize = -0.5\nrelative = false\ntime = 0.29\n')
    load = draws(scenario, make_plant("first_order").replace(dt=0.01), 1, steps=60)[0].disturbances.load[:, 0]
    assert np.all(load[:29] == 0.0) and np.all(load[29:] == -0.5)


def test_white_load_noise_has_the_stated_std(tmp_path):
    scenario = user_scenario(tmp_path, '[load]\nkind = "white"\nsize = 0.1\n')
    load = draws(scenario, "pendulum", 1, steps=5000)[0].disturbances.load
    assert load.mean() == pytest.approx(0.0, abs=4 * 0.2 / math.sqrt(5000))
    assert load.std() == pytest.approx(0.1 * 2.0, rel=0.05)


def test_the_pendulum_holds_references_within_arcsin_of_the_bound(tmp_path):
    # A steady angle needs u = -(m l^2 / 3)(3 g / 2 l) sin(theta) = -5 sin(theta) with |u| <= 2.
    limit = math.asin(0.4)
    for offset, holds in ((limit - 1e-3, True), (limit + 1e-3, False)):
        scenario = user_scenario(tmp_path, f"[reference]\ncenter = {math.pi + offset!r}\n")
        if holds:
            draws(scenario, "pendulum", 1)
        else:
            with pytest.raises(ConfigError, match=r"outside the bounds \[-2, 2\].*too large for 'pendulum'"):
                draws(scenario, "pendulum", 1)


def test_to_dict_reads_back_to_the_same_scenario():
    for name in LIBRARY:
        scenario = load_scenario(name)
        stored = scenario.to_dict()
        assert stored["source"] == scenario.source
        back = parse_scenario({k: v for k, v in stored.items() if k != "source"}, source=scenario.source)
        assert back == scenario


# -- bad input ----------------------------------------------------------------------------------------


def test_an_unknown_scenario_name_lists_the_valid_ones():
    with pytest.raises(
        ConfigError, match=r"unknown scenario 'mismach'; valid: combined, .*mismatch.*\.toml file"
    ):
        load_scenario("mismach")


def test_a_missing_file_names_the_path(tmp_path):
    with pytest.raises(ConfigError, match=r"scenario file .*nothere\.toml"):
        load_scenario(str(tmp_path / "nothere.toml"))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[noise\nstd = 1\n", r"is not valid TOML: .*line 1"),
        ("[noise]\nstd = 0.1\nsdt = 0.2\n", r"unknown key\(s\) 'sdt' in noise; valid: std, relative"),
        ("colour = 1\n", r"unknown key\(s\) 'colour' in the top level; valid: name, description, min_step"),
        ("[noise]\nstd = -0.1\n", r"noise\.std must be a finite number in \[0, 1000000\], got -0\.1"),
        ("[noise]\nstd = [0.1, -1]\n", r"noise\.std must be a finite number in \[0, 1000000\], got -1"),
        ("[noise]\nrelative = true\n", r"noise needs std"),
        ("[process]\nstd = nan\n", r"process\.std must be a finite number in \[0, 1000000\], got nan"),
        (
            '[truth]\na = { distribution = "lognormal", spread = 0.1 }\n',
            r"truth\.a\.distribution must be one of fixed, uniform, normal",
        ),
        ('[truth]\na = { distribution = "uniform" }\n', r"truth\.a: a uniform draw needs spread"),
        (
            '[truth]\na = { distribution = "uniform", spread = -0.3 }\n',
            r"truth\.a\.spread must be a finite number >= 0",
        ),
        (
            "[truth]\na = { factor = 0.5, value = 1.0 }\n",
            r"truth\.a: a fixed change takes exactly one of factor or value",
        ),
        ("[truth]\na = { factor = 0.5, spread = 0.1 }\n", r"no spread or relative"),
        (
            '[truth]\na = { factor = 0.5, distribution = "normal", spread = 0.1 }\n',
            r"factor is for a fixed change",
        ),
        ("[truth]\na = 0.7\n", r"truth\.a must be a table such as \{ factor = 0\.7 \}"),
        ("[truth]\na = {}\n", r"truth\.a needs factor or value"),
        ("[initial]\nspread = -0.5\n", r"initial\.spread must be a finite number >= 0"),
        ("[initial]\ncenter = 'one'\n", r"initial\.center must be a finite number, got 'one'"),
        (
            '[load]\nkind = "wave"\nsize = 1\n',
            r"load\.kind must be one of step, impulse, ramp, sequence, white, got 'wave'",
        ),
        ('[load]\nkind = "white"\nsize = -1\n', r"load\.size must be a finite number in \[0, 1000000\]"),
        ('[load]\nkind = "white"\nsize = 1\ntime = 2\n', r"load\.time applies to a step or impulse"),
        ('[load]\nkind = "step"\nsize = 1\ntime = -2\n', r"load\.time must be a finite number >= 0 \(s\)"),
        ('[load]\nkind = "step"\nsize = 1\nrelative = "maybe"\n', r"load\.relative must be true or false"),
        ("min_step = -1\n", r"min_step must be a finite number >= 0"),
        (
            "[plants.pendulm]\nnoise = { std = 0.1 }\n",
            r"\[plants\.pendulm\] names no plant; valid plants: .*pendulum",
        ),
        ("[plants.pendulum]\ncolour = 1\n", r"unknown key\(s\) 'colour' in plants\.pendulum; valid: truth"),
        (
            "[plants.pendulum]\nnoise = { std = -1 }\n",
            r"plants\.pendulum\.noise\.std must be a finite number in \[0, 1000000\]",
        ),
        # A std or size too large for float64's draws is refused with the range, not a RuntimeWarning.
        ("[noise]\nstd = 1e308\n", r"noise\.std must be a finite number in \[0, 1000000\], got 1e\+308"),
        ("[process]\nstd = [0, 1e308]\n", r"process\.std must be a finite number in \[0, 1000000\]"),
        ('[load]\nkind = "white"\nsize = 1e308\n', r"load\.size must be a finite number in \[0, 1000000\]"),
        (
            '[load]\nkind = "step"\nsize = -1e9\n',
            r"load\.size must be a finite number in \[-1000000, 1000000\]",
        ),
        ('description = " "\n', r"description must be non-empty text"),
    ],
)
def test_a_bad_file_names_the_file_the_key_and_what_is_valid(tmp_path, text, message):
    with pytest.raises(
        ConfigError, match=r"scenario file .*mine\.toml: |scenario file .*mine\.toml is not"
    ) as info:
        user_scenario(tmp_path, text)
    assert info.match(message), str(info.value)


@pytest.mark.parametrize(
    ("text", "plant", "message"),
    [
        (
            "[truth]\nzeta = { factor = 2 }\n",
            "first_order",
            r"truth\.zeta: plant 'first_order' has no parameter 'zeta'; valid: a, b",
        ),
        (
            "[plants.pendulum]\ntruth = { q = { factor = 2 } }\n",
            "pendulum",
            r"plants\.pendulum\.truth\.q: .*valid: g, m, l, max_speed",
        ),
        (
            "[initial]\nspread = [0.1, 0.2, 0.3]\n",
            "second_order",
            r"initial\.spread has 3 entries; plant 'second_order' has 2 \(y, y_dot\)",
        ),
        (
            "[noise]\nstd = [0.1, 0.2]\n",
            "first_order",
            r"noise\.std has 2 entries; plant 'first_order' has 1 \(x\)",
        ),
        ("[reference]\ncenter = [0, 1]\n", "first_order", r"reference\.center has 2 entries"),
        (
            '[load]\nkind = "step"\nsize = [1, 2]\n',
            "pendulum",
            r"load\.size has 2 entries; plant 'pendulum' has 1 \(torque\)",
        ),
        (
            "[reference]\ncenter = 3.141592653589793\nspread = 1.0\n",
            "pendulum",
            r"reference r = \[.*\] needs the steady input torque = .*outside the bounds \[-2, 2\]: "
            r"the scenario's reference spread \(reference\) is too large for 'pendulum'",
        ),
        (
            "[reference]\ncenter = 5.0\n",
            "first_order",
            r"needs the steady input u = 3\.33333, outside the bounds \[-1, 1\]",
        ),
        (  # allowed to leave m > 0, but the dynamics divide by m
            "[truth]\nm = { value = 0.0, sign_may_change = true }\n",
            "pendulum",
            r"episode 0 \(seed 0\) draws m = 0 \(nominal 1\), which plant 'pendulum' refuses "
            r".*narrow the spread in truth",
        ),
        (
            "[truth]\nm = { value = 0.0 }\n",
            "pendulum",
            r"episode 0 \(seed 0\) sets the truth's m = 0 \(nominal 1\), outside the valid range of "
            r"plant 'pendulum' \(m must be a finite number > 0, got 0\.0; m: mass \(kg\)\): change truth\.m",
        ),
    ],
)
def test_what_needs_the_plant_is_refused_when_the_episodes_are_drawn(tmp_path, text, plant, message):
    scenario = user_scenario(tmp_path, text)  # the file alone is valid
    with pytest.raises(ConfigError, match=r"scenario file .*mine\.toml: ") as info:
        draws(scenario, plant, 20)
    assert info.match(message), str(info.value)


def test_the_library_reference_steps_with_the_linear_spread_is_too_large_for_the_pendulum():
    scenario = dataclasses.replace(load_scenario("reference-steps").for_plant("first_order"), plants={})
    with pytest.raises(
        ConfigError, match=r"reference-steps\.toml: episode \d+'s reference .*too large for 'pendulum'"
    ):
        # centre 0 (upright), spread 0.5: sin of most such angles needs more than the bound
        draws(scenario, "pendulum", 20)


def test_bad_draw_arguments_are_refused():
    scenario = load_scenario("mismatch")
    nominal = make_plant("second_order")
    with pytest.raises(
        ConfigError, match=r"unknown parameter\(s\) 'omega' of plant 'second_order' to vary; valid: wn, zeta"
    ):
        draw_episodes(scenario, nominal, 10, seed=0, episodes=[0], truth_overrides={"omega": 1.0})
    with pytest.raises(ConfigError, match=r"steps must be an integer in \[1, "):
        draw_episodes(scenario, nominal, 0, seed=0, episodes=[0])
    with pytest.raises(ConfigError, match=r"episodes needs at least one episode index"):
        draw_episodes(scenario, nominal, 10, seed=0, episodes=[])
    with pytest.raises(ConfigError, match=r"episodes lists 1 more than once"):
        draw_episodes(scenario, nominal, 10, seed=0, episodes=[1, 1])
    with pytest.raises(ConfigError, match=r"seed must be an integer"):
        draw_episodes(scenario, nominal, 10, seed=-1, episodes=[0])


def test_a_user_file_takes_its_name_from_the_stem_unless_it_names_itself(tmp_path):
    assert user_scenario(tmp_path, "[noise]\nstd = 0.1\n", "my-noise").name == "my-noise"
    named = user_scenario(tmp_path, 'name = "quiet"\ndescription = "a quiet loop"\n', "other")
    assert (named.name, named.description, named.randomised) == ("quiet", "a quiet loop", False)
    assert Path(named.source).name == "other.toml"
