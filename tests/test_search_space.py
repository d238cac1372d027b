"""Every controller family's search space (issue 16, part 1): each sampled point gives a design (or a
clear refusal, counted), the default lies inside, a user's controller declares one too; and complex
pole pairs for ``place``, from code and from ``--set place.poles=a+bj,a-bj``."""

from __future__ import annotations

import dataclasses
import json
import math
from importlib.metadata import EntryPoint

import numpy as np
import optuna
import pytest
from test_registry import GainSettings, make_proportional

import controllers.registry as registry
from bench.cli import main
from bench.core.config import default_k, resolve
from bench.tune.study import SearchSpace as RewardSpace
from common import validate
from common.errors import ConfigError
from controllers import (
    ENTRY_POINT_GROUP,
    ControllerEntry,
    DecayTarget,
    get_controller,
    list_controllers,
    make_controller,
    register_controller,
    unregister_controller,
)
from controllers.linear import design_point
from controllers.place import DAMPING, FASTEST_MODE, FASTEST_POLE, SLOWEST, mode_poles
from controllers.search import TRAINING, Categorical, IntRange, LogUniform, SearchSpace, Uniform
from controllers.settings import PlaceSettings
from controllers.td3.reward import RewardWeights
from plants import linearise, make_plant

PLANTS = ("first_order", "second_order", "pendulum")
CLASSICAL = ("place", "lqr", "mpc", "ofmpc", "pid")
SAMPLES = 30
"""Points drawn per family and plant (seeded)."""
MAX_REFUSED = 0.1
"""Largest fraction of drawn points a family may refuse (none is refused today: the bands keep
every pole distinct and every weight inside the range the Riccati equation takes)."""


def _points(space: SearchSpace, seed: int, n: int = SAMPLES) -> list[dict]:
    """``n`` points of ``space`` drawn by Optuna's seeded random sampler, through ``trial.suggest_*``."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=seed))
    points = []
    for _ in range(n):
        trial = study.ask()
        points.append(space.suggest(trial))
        study.tell(trial, 0.0)
    return points


def _space(name: str, plant_name: str) -> tuple[SearchSpace, DecayTarget]:
    spec = DecayTarget(K=default_k(plant_name))
    space = get_controller(name).space(make_plant(plant_name), spec)
    assert space is not None, f"{name} declares no search space"
    return space, spec


@pytest.mark.parametrize("plant_name", PLANTS)
@pytest.mark.parametrize("name", CLASSICAL)
def test_every_sampled_point_gives_a_design_that_commands_a_finite_input(name, plant_name):
    space, spec = _space(name, plant_name)
    plant, defaults = make_plant(plant_name), get_controller(name).settings()
    refused = []
    for point in _points(space, seed=PLANTS.index(plant_name)):
        assert space.contains(point)
        try:
            controller = make_controller(name, plant, space.settings(defaults, point), spec)
        except ConfigError as exc:
            assert str(exc), "a refusal says why"
            refused.append(str(exc))
            continue
        u = controller.make_step(0.0, np.asarray(plant.x0), np.asarray(plant.y_ref))
        assert u.shape == (plant.n_u,) and np.all(np.isfinite(u))
    assert len(refused) <= MAX_REFUSED * SAMPLES, refused


@pytest.mark.parametrize("plant_name", PLANTS)
@pytest.mark.parametrize("name", CLASSICAL)
def test_the_default_is_a_point_of_the_space_that_gives_the_default_design(name, plant_name):
    space, spec = _space(name, plant_name)
    plant = make_plant(plant_name)
    assert space.default is not None and space.contains(space.default)
    default = make_controller(name, plant, None, spec).design
    settings = space.settings(get_controller(name).settings(), space.default)
    pointed = make_controller(name, plant, settings, spec)
    if name == "pid":  # the default's gains come from its rule, the point's are given: same law
        default = {k: default[k] for k in ("kp", "ki", "kd", "tf", "antiwindup", "tt")}
        pointed.design = {k: pointed.design[k] for k in default}
    got, want = _flat(pointed.design), _flat(default)
    numeric = [k for k, v in want.items() if isinstance(v, int | float) and not isinstance(v, bool)]
    assert got.keys() == want.keys()
    assert [got[k] for k in numeric] == pytest.approx([want[k] for k in numeric], rel=1e-12)
    assert {k: got[k] for k in want if k not in numeric} == {k: want[k] for k in want if k not in numeric}


def _flat(design: object, path: str = "") -> dict[str, object]:
    """A design's leaves by path (``gain.0.1``), so that nested numbers compare with a tolerance."""
    if isinstance(design, dict):
        return {k: v for key, item in design.items() for k, v in _flat(item, f"{path}.{key}").items()}
    if isinstance(design, list | tuple):
        return {k: v for i, item in enumerate(design) for k, v in _flat(item, f"{path}.{i}").items()}
    return {path: design}


@pytest.mark.parametrize("plant_name", PLANTS)
def test_td3_draws_exactly_what_bench_tune_draws_and_its_default_is_the_default_preset(plant_name):
    space, _ = _space("td3", plant_name)
    assert space.target == TRAINING
    drawn, reward = _points(space, seed=7, n=20), RewardSpace()
    tuned = _points_of_reward_space(reward, seed=7, n=20)
    assert drawn == tuned
    for point in drawn:
        weights = space.overrides(point)
        assert weights == reward.weights(point)
        RewardWeights(**weights)  # every point is a valid reward (validated there)
    from controllers.td3.presets import default_preset

    preset = default_preset(plant_name)
    assert preset is not None and space.default is not None
    assert space.overrides(space.default) == {
        n: getattr(preset, n) for n in ("K", "lambda1", "lambda2", "w1", "w2")
    }


def _points_of_reward_space(reward: RewardSpace, seed: int, n: int) -> list[dict]:
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=seed))
    points = []
    for _ in range(n):
        trial = study.ask()
        reward.suggest(trial)
        points.append(dict(trial.params))
        study.tell(trial, 0.0)
    return points


@pytest.mark.parametrize("plant_name", PLANTS)
def test_every_built_in_family_declares_a_space_whose_identity_is_json(plant_name):
    for name in (*CLASSICAL, "td3"):
        space, _ = _space(name, plant_name)
        data = space.to_dict()
        assert json.loads(json.dumps(data)) == data and list(data["parameters"]) == list(space.parameters)
    assert set(CLASSICAL) | {"td3"} <= set(list_controllers())


# -- place: the band the sampling time allows -----------------------------------------------------


@pytest.mark.parametrize("plant_name", PLANTS)
def test_every_sampled_pole_set_is_placed_exactly_and_stable_on_the_sampled_plant(plant_name):
    """The continuous design's ``eig(A - B K)`` are the drawn poles; on the plant's own discrete
    update (Euler; the pendulum's semi-implicit step) the sampled closed loop is stable at every
    drawn point and at the corners of the box (the reasoning of :data:`FASTEST_MODE`)."""
    space, spec = _space("place", plant_name)
    plant = make_plant(plant_name)
    dt = plant.dt
    corners = []
    if plant.n_x == 1:
        corners = [{"rate": r} for r in (SLOWEST / dt, FASTEST_POLE / dt)]
    else:
        corners = [{"wn1": w, "zeta1": z} for w in (SLOWEST / dt, FASTEST_MODE / dt) for z in DAMPING]
    cont, disc = design_point(plant, discrete=False), design_point(plant, discrete=True)
    for point in [*corners, *_points(space, seed=11)]:
        poles = np.asarray(space.overrides(point)["poles"], dtype=complex)
        gain = make_controller("place", plant, PlaceSettings(poles=tuple(poles)), spec).gain
        placed = np.linalg.eigvals(cont.A - cont.B @ gain)
        np.testing.assert_allclose(np.sort_complex(placed), np.sort_complex(poles), rtol=1e-7, atol=1e-9)
        sampled = np.abs(np.linalg.eigvals(disc.A - disc.B @ gain))
        assert np.all(sampled < 1), (point, sampled)


def test_a_mode_below_critical_damping_is_a_conjugate_pair_and_above_it_two_real_poles():
    pair = mode_poles(2.0, 0.5)
    assert pair == (complex(-1.0, 1.73205), complex(-1.0, -1.73205))
    slow, fast = mode_poles(2.0, 1.25)
    assert (slow, fast) == (-1.0, -4.0) and isinstance(slow, float)
    for wn, zeta in ((3.0, 0.3), (0.7, 1.9)):  # s^2 + 2 zeta wn s + wn^2 has these roots
        np.testing.assert_allclose(
            np.sort_complex(np.roots([1, 2 * zeta * wn, wn * wn])),
            np.sort_complex(mode_poles(wn, zeta)),
            rtol=1e-5,
        )


@pytest.mark.parametrize("plant_name", ["second_order", "pendulum"])
def test_a_complex_pair_from_code_puts_eig_a_minus_bk_on_it(plant_name):
    plant = make_plant(plant_name)
    ctrl = make_controller("place", plant, PlaceSettings(poles=(-2 + 3j, -2 - 3j)))
    lin = linearise(plant, *_steady(plant))
    eig = np.linalg.eigvals(lin.A - lin.B @ ctrl.gain)
    np.testing.assert_allclose(np.sort_complex(eig), [-2 - 3j, -2 + 3j], rtol=1e-10)
    assert ctrl.design["poles"] == ["-2.0+3.0j", "-2.0-3.0j"]


def _steady(plant):
    from plants import equilibrium

    return equilibrium(plant)


# -- the command line ------------------------------------------------------------------------------


def test_a_complex_pair_on_the_command_line_is_placed_and_recorded_as_given(tmp_path):
    out = tmp_path / "run"
    args = ["run", "--plant", "second_order", "--controllers", "place", "--no-progress", "--out", str(out)]
    assert main([*args, "--set", "place.poles=-1.5+2j,-1.5-2j"]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["controllers"]["place"]["poles"] == ["-1.5+2.0j", "-1.5-2.0j"]
    recorded = [complex(p) for p in config["designs"]["place"]["poles"]]
    lin = design_point(make_plant("second_order"), discrete=False)
    eig = np.linalg.eigvals(lin.A - lin.B @ np.asarray(config["designs"]["place"]["gain"]))
    np.testing.assert_allclose(np.sort_complex(eig), np.sort_complex(recorded), rtol=1e-10)
    # what is recorded reads back, through the same --set, to the same settings
    again = resolve(
        "second_order",
        "place",
        overrides=[f"place.poles={','.join(config['controllers']['place']['poles'])}"],
    )
    assert again.settings["place"] == PlaceSettings(poles=(-1.5 + 2j, -1.5 - 2j))


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (
            "-2+3j,-1",
            "place.poles has -2+3j without its conjugate -2-3j: complex poles come in conjugate pairs",
        ),
        ("-2+3j,-2+3j", "place.poles has -2+3j without its conjugate -2-3j"),
        ("1+2j,1-2j", "place.poles must have real parts < 0 (1/s; negative: stable), got 1+2j"),
        ("-2+3i,-2-3i", "place.poles takes real numbers and complex ones written a+bj, in conjugate pairs"),
        ("-2 + 3j,-2 - 3j", "place.poles takes real numbers and complex ones written a+bj"),
        ("nanj,-nanj", "place.poles must be finite"),
        ("0,-1", "place.poles must be a finite number < 0 (1/s; negative: stable), got 0.0"),
        ("-2+3j,-2-3j,-1", "place.poles needs 2 poles for 'second_order', got 3"),
    ],
)
def test_a_bad_pole_list_exits_2_with_one_line_and_writes_nothing(capsys, tmp_path, value, message):
    out = tmp_path / "run"
    args = ["run", "--plant", "second_order", "--controllers", "place", "--no-progress", "--out", str(out)]
    assert main([*args, "--set", f"place.poles={value}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench: error: ") and message in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_sampled_pole_sets_read_back_through_set_to_the_same_settings():
    space, _ = _space("place", "second_order")
    for point in _points(space, seed=3, n=10):
        poles = space.overrides(point)["poles"]
        text = ",".join(validate.pole_text(p) for p in poles)
        resolved = resolve("second_order", "place", overrides=[f"place.poles={text}"]).settings["place"]
        assert resolved == space.settings(PlaceSettings(), point)


# -- a user's controller ------------------------------------------------------------------------------


def _gain_space(plant, spec) -> SearchSpace:
    """``gain`` log-uniform up to the input bound over the initial error, ``offset`` pinned at 0."""
    return SearchSpace(
        {"gain": LogUniform(0.01, float(plant.u_high[0]) * 10)},
        lambda values: {"gain": values["gain"], "offset": (0.0,) * plant.n_u},
        default={"gain": 1.0},
    )


@pytest.fixture
def user_controller():
    register_controller(
        "user_p",
        make_proportional,
        GainSettings,
        model_based=False,
        description="proportional (test)",
        search_space=_gain_space,
    )
    yield "user_p"
    unregister_controller("user_p")


def test_a_registered_controller_s_declared_space_is_read_back_and_builds(user_controller):
    plant = make_plant("first_order")
    entry = get_controller(user_controller)
    space = entry.space(plant)
    assert space is not None and space.to_dict()["parameters"]["gain"]["high"] == 10.0
    settings = space.settings(entry.settings(), {"gain": 0.5})
    assert settings == GainSettings(gain=0.5, offset=(0.0,))
    assert (
        make_controller(user_controller, plant, settings).make_step(0.0, np.array([1.0]), np.array([0.0]))
        == -0.5
    )
    register_controller(  # an import string, as an entry point's ControllerEntry would give it
        user_controller,
        make_proportional,
        GainSettings,
        model_based=False,
        description="lazy space",
        search_space=f"{__name__}:_gain_space",
        overwrite=True,
    )
    assert get_controller(user_controller).space(plant).default == {"gain": 1.0}


ENTRY = ControllerEntry(
    "ignored", make_proportional, GainSettings, False, "entry-point P", search_space=f"{__name__}:_gain_space"
)
"""An installed package's entry, with its search space as an import string."""


def test_an_entry_point_s_space_is_read_back(monkeypatch):
    ep = EntryPoint(name="ep_space", value=f"{__name__}:ENTRY", group=ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points", lambda group: [ep] if group == ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(registry, "_entry_points_loaded", False)
    try:
        space = get_controller("ep_space").space(make_plant("pendulum"))
        assert space is not None and space.parameters["gain"] == LogUniform(0.01, 20.0)
    finally:
        unregister_controller("ep_space")


def test_a_controller_without_a_space_and_bad_declarations_are_told_apart():
    common = {"model_based": False, "description": "x"}
    register_controller("no_space", make_proportional, GainSettings, **common)
    try:
        assert get_controller("no_space").space(make_plant("first_order")) is None
        with pytest.raises(ConfigError, match="search_space of controller 'bad_space' must be a SearchSpace"):
            register_controller("bad_space", make_proportional, GainSettings, search_space=42, **common)
        register_controller(
            "no_space",
            make_proportional,
            GainSettings,
            search_space=lambda p, s: {},
            overwrite=True,
            **common,
        )
        with pytest.raises(ConfigError, match=r"gives dict, not a controllers\.search\.SearchSpace"):
            get_controller("no_space").space(make_plant("first_order"))
        register_controller(
            "no_space",
            make_proportional,
            GainSettings,
            search_space="nowhere_xyz:f",
            overwrite=True,
            **common,
        )
        with pytest.raises(ConfigError, match="cannot load the search space of controller 'no_space'"):
            get_controller("no_space").space(make_plant("first_order"))
    finally:
        unregister_controller("no_space")


# -- the declaration itself ---------------------------------------------------------------------------


def test_a_point_outside_or_incomplete_is_refused_naming_the_parameter():
    space = SearchSpace(
        {
            "q": LogUniform(0.1, 10.0, off_below=0.2),
            "n": IntRange(1, 9, log=True),
            "w": Uniform(0.3, 2.0),
            "c": Categorical(("a", "b")),
        },
        dict,
    )
    good = {"q": 0.15, "n": 3, "w": 1.0, "c": "a"}
    assert space.values(good) == {"q": 0.0, "n": 3, "w": 1.0, "c": "a"}  # q in the off decade: 0
    with pytest.raises(ConfigError, match=r"lies outside the search space: q=20\.0"):
        space.values(good | {"q": 20.0})
    with pytest.raises(ConfigError, match="missing: n; unknown: m"):
        space.values({"q": 1.0, "m": 3, "w": 1.0, "c": "a"})
    assert not space.contains(good | {"n": 2.5}) and not space.contains(good | {"c": True})
    with pytest.raises(ConfigError, match="sets no controller settings"):
        dataclasses.replace(space, target=TRAINING).settings(PlaceSettings(), good)
    with pytest.raises(ConfigError, match="at least two distinct choices"):
        Categorical(("a",))
    assert LogUniform(0.1, 10.0, off_below=0.2).drawn(0.0) == 0.1
    assert LogUniform(0.1, 10.0, off_below=0.2).drawn(0.15) is None  # inside the off decade: no point
    assert math.isclose(LogUniform(0.1, 10.0, digits=2).value(1.234), 1.2)
