"""Controllers registered like plants: in code, by import string, and by an installed entry point,
then run through ``bench run`` with ``--set`` overrides of their own settings."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from importlib.metadata import EntryPoint

import numpy as np
import pandas as pd
import pytest

import controllers.registry as registry
from bench.cli import main
from controllers import (
    CLASSICAL,
    CONTROLLERS,
    ENTRY_POINT_GROUP,
    STATUS_OK,
    ControllerEntry,
    DecayTarget,
    get_controller,
    list_controllers,
    make_controller,
    register_controller,
    unregister_controller,
)
from plants import ConfigError, Plant, make_plant


@dataclass(frozen=True)
class GainSettings:
    """Settings of a proportional controller defined only in this file."""

    gain: float = 1.0
    """u = gain * e."""
    offset: tuple[float, ...] = (0.0,)
    """Added to the command, one per input."""


class Proportional:
    """``u = gain (r - y) + offset``: known command for every state."""

    def __init__(self, plant: Plant, settings: GainSettings) -> None:
        self.name, self.status, self.plant = "user_p", STATUS_OK, plant
        self.gain, self.offset = settings.gain, np.asarray(settings.offset)
        self.design = {"gain": settings.gain, "offset": list(settings.offset)}

    def reset(self) -> None:
        """Stateless."""

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        return self.gain * self.plant.error(r, self.plant.output(x)) + self.offset


def make_proportional(plant: Plant, settings: GainSettings, spec: DecayTarget) -> Proportional:
    return Proportional(plant, settings)


ENTRY = ControllerEntry("ignored", f"{__name__}:make_proportional", GainSettings, False, "entry-point P")
"""What an installed package's entry point names (the registry renames it to the entry point's name)."""


def entry_function() -> ControllerEntry:
    return ENTRY


@pytest.fixture
def user_controller():
    register_controller(
        "user_p", make_proportional, GainSettings, model_based=False, description="proportional (test)"
    )
    yield "user_p"
    unregister_controller("user_p")


def _run(tmp_path, name: str, *extra: str) -> tuple[int, object]:
    out = tmp_path / "run"
    args = ["run", "--plant", "first_order", "--controllers", name, "--out", str(out), "--no-progress"]
    return main([*args, *extra]), out


def test_a_registered_controller_runs_through_bench_run_with_a_set_override(tmp_path, user_controller):
    assert user_controller in list_controllers() and CONTROLLERS[user_controller].description
    status, out = _run(tmp_path, user_controller, "--set", "user_p.gain=0.4", "--set", "user_p.offset=0.1")
    assert status == 0
    config = json.loads((out / "config.json").read_text())
    assert config["controllers"]["user_p"] == {"gain": 0.4, "offset": [0.1]}
    assert config["designs"]["user_p"] == {"gain": 0.4, "offset": [0.1]}
    traj = pd.read_csv(out / "trajectories.csv")
    # the command is 0.4 e + 0.1 at every sample (|u| stays inside the bound: x0 = 1, y_r = 0)
    np.testing.assert_allclose(traj["u_cmd"], 0.4 * (traj["r"] - traj["y"]) + 0.1, rtol=1e-12, atol=1e-15)
    # and the plant followed it: x' = -2 x + 3 u settles where 0 = -2 x + 3 (0.1 - 0.4 x)
    assert traj["y"].iloc[-1] == pytest.approx(0.3 / 3.2, rel=1e-6)


def test_an_unknown_controller_or_setting_exits_2_listing_the_valid_ones(tmp_path, user_controller, capsys):
    status, out = _run(tmp_path, "nope")
    assert status == 2 and not out.exists()
    assert "valid: place, lqr, mpc, ofmpc, pid, td3, lqi, user_p" in capsys.readouterr().err
    status, _ = _run(tmp_path, user_controller, "--set", "user_p.gian=2")
    assert status == 2
    assert "unknown setting 'user_p.gian'; valid for user_p: gain, offset" in capsys.readouterr().err


def test_an_import_string_factory_is_imported_when_built(user_controller):
    register_controller(
        "user_p",
        f"{__name__}:make_proportional",
        GainSettings,
        model_based=False,
        description="lazy",
        overwrite=True,
    )
    ctrl = make_controller("user_p", make_plant("first_order"), GainSettings(gain=2.0))
    assert ctrl.make_step(0.0, np.array([1.0]), np.array([0.0]))[0] == -2.0


@pytest.mark.parametrize("value", ["ENTRY", "entry_function"])
def test_an_installed_entry_point_is_found_listed_and_run(monkeypatch, tmp_path, value):
    ep = EntryPoint(name="ep_p", value=f"{__name__}:{value}", group=ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points", lambda group: [ep] if group == ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(registry, "_entry_points_loaded", False)
    try:
        assert list_controllers()[-1] == "ep_p"
        entry = get_controller("ep_p")
        assert entry.name == "ep_p" and entry.description == "entry-point P" and not entry.model_based
        status, out = _run(tmp_path, "ep_p", "--set", "ep_p.gain=0.5")
        assert status == 0
        assert json.loads((out / "config.json").read_text())["controllers"]["ep_p"]["gain"] == 0.5
    finally:
        unregister_controller("ep_p")


def test_a_broken_entry_point_names_itself(monkeypatch):
    ep = EntryPoint(name="ep_broken", value="no_such_module_xyz:ENTRY", group=ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points", lambda group: [ep])
    monkeypatch.setattr(registry, "_entry_points_loaded", False)
    try:
        with pytest.raises(
            ConfigError, match="cannot load the entry point ep_broken = 'no_such_module_xyz:ENTRY'"
        ):
            get_controller("ep_broken")
    finally:
        unregister_controller("ep_broken")


def test_a_built_in_name_wins_over_an_entry_point(monkeypatch):
    ep = EntryPoint(name="lqr", value=f"{__name__}:ENTRY", group=ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "entry_points", lambda group: [ep])
    monkeypatch.setattr(registry, "_entry_points_loaded", False)
    assert get_controller("lqr").factory == "controllers.lqr:make"
    assert list_controllers().count("lqr") == 1


@dataclass
class _Mutable:
    gain: float = 1.0


def test_bad_registrations_are_refused(user_controller):
    common = {"model_based": False, "description": "x"}
    with pytest.raises(ConfigError, match="already registered"):
        register_controller("user_p", make_proportional, GainSettings, **common)
    with pytest.raises(ConfigError, match="letters, digits and underscores"):
        register_controller("my-p", make_proportional, GainSettings, **common)
    with pytest.raises(ConfigError, match=re.escape("must be frozen (@dataclass(frozen=True))")):
        register_controller("mutable", make_proportional, _Mutable, **common)
    with pytest.raises(ConfigError, match="must be a dataclass type"):
        register_controller("no_dataclass", make_proportional, dict, **common)
    register_controller("bad_factory", lambda p, s, k: object(), GainSettings, **common)
    try:
        with pytest.raises(ConfigError, match="returned object, which lacks"):
            make_controller("bad_factory", make_plant("first_order"))
    finally:
        unregister_controller("bad_factory")
    register_controller("bad_import", "no_colon_here", GainSettings, **common)
    try:
        with pytest.raises(ConfigError, match="must be 'module:function'"):
            make_controller("bad_import", make_plant("first_order"))
    finally:
        unregister_controller("bad_import")


def test_the_classical_list_names_registered_model_based_controllers():
    assert CLASSICAL == ("place", "lqr", "mpc", "pid")
    assert all(get_controller(n).model_based for n in CLASSICAL)


@pytest.mark.parametrize(
    ("text", "base", "variant"),
    [
        ("lqr", "lqr", ""),
        ("td3@table1-1/population-seed0", "td3", "table1-1/population-seed0"),
        ("td3@a@b", "td3", "a@b"),
    ],
)
def test_a_controller_name_parses_into_its_base_and_variant_and_back(text, base, variant):
    from controllers.registry import ControllerName

    name = ControllerName.parse(text)
    assert (name.base, name.variant) == (base, variant) and str(name) == text
