"""``bench tune --controllers``: every controller tuned to one spec with one budget and one judge.

Checked against what can be known without the tune: the least-effort pole of a first-order plant for
a rise-time bound, worked out by hand from the plant's Euler update; the held-out seeds and episodes
recorded beside the tuning ones; a resume that runs nothing; a refused controller that leaves the
others' studies as they were; and bad input that exits 2 with nothing written.
"""

from __future__ import annotations

import dataclasses
import json
import math

import optuna
import pandas as pd
import pytest

from bench.cli import main
from bench.tune.compare import resolve_comparison, spec_k
from bench.tune.comparison import compare
from bench.tune.designs import study_name
from bench.tune.heldout import HELDOUT_FILE
from bench.tune.storage import storage_url
from bench.tune.verdicts import DEFAULT_RUN_DIR, VERDICTS_FILE
from common.errors import ConfigError
from controllers.registry import register_controller, unregister_controller
from plants import make_plant

SPEC = "Tr<=0.35,O<=2,SSE<=0.5"
TINY_TD3 = {"steps_per_candidate": 1000, "overrides": ["learning_starts=500"]}
"""A TD3 candidate's training: 500 random steps, then 500 gradient steps."""


def least_effort_pole(tr: float) -> tuple[float, float]:
    """The real closed-loop pole ``-lam`` of least ``CE_abs`` on first_order whose sampled rise time
    meets ``Tr <= tr``, and that ``CE_abs``, by hand (no bench code).

    The plant's update is Euler's, ``x+ = x + dt (-a x + b u)``, and ``place`` designs the continuous
    gain ``k = (lam - a) / b``, so unsaturated the sampled loop is ``x+ = z x`` with ``z = 1 - lam dt``.
    From ``x0 = 1`` the first input ``-k`` saturates at ``-u_max`` where ``k > u_max`` (lam > a + b
    u_max), giving ``x1 = 1 - dt (a + b u_max)``; for ``lam < a + b u_max / x1`` no later input does.
    The rise time is the first sample with ``x <= 0.1``: at sample ``n = tr / dt``, ``x1 z^(n-1) <=
    0.1``. The effort ``sum |u| dt = dt (u_max + k x1 / (1 - z))`` grows with ``lam``, so the least one
    is at the slowest pole that meets the bound.
    """
    plant = make_plant("first_order")
    a, b, dt, u_max = plant.params["a"], plant.params["b"], plant.dt, plant.u_high[0]
    assert plant.x0 == (1.0,) and plant.y_ref == (0.0,)
    n = round(tr / dt)
    x1 = 1 - dt * (a + b * u_max)
    lam = (1 - (0.1 / x1) ** (1 / (n - 1))) / dt
    k = (lam - a) / b
    assert k > u_max and k * x1 < u_max  # only the first input saturates, as assumed
    z = 1 - lam * dt
    return lam, dt * (u_max + k * x1 / (1 - z))


def test_the_least_effort_pole_by_hand_matches_the_harness():
    """The hand calculation agrees with ``bench run`` at that pole (the test's reference is right)."""
    from bench.core.config import resolve
    from bench.core.runner import run

    lam, ce = least_effort_pole(0.35)
    config = resolve("first_order", "place", overrides=[f"place.poles={-lam * (1 + 1e-9)!r}"], steps=1000)
    row = run(config).metrics.iloc[0]
    assert row["Tr"] == pytest.approx(0.35) and row["O"] == 0 and row["SSE"] < 1e-9
    assert row["CE_abs"] == pytest.approx(ce, rel=1e-6)


@pytest.fixture(scope="module")
def place_tune(tmp_path_factory):
    out = tmp_path_factory.mktemp("place") / "cmp"
    return compare("first_order", SPEC, "place", budget=32, batch=4, seed=0, out=out), out


def test_a_small_place_tune_finds_the_least_effort_pole_within_2_percent(place_tune):
    result, out = place_tune
    (design,) = result.designs
    best = design.best
    _, least = least_effort_pole(0.35)
    assert best is not None and best["met"]
    effort = best["metrics"]["CE_abs"]
    assert least * (1 - 1e-9) <= effort <= 1.02 * least, (best["set"], effort, least)
    trials = pd.read_csv(out / "place" / "trials.csv")
    assert (trials["state"] == "COMPLETE").sum() == 32
    # the first trial is the default design at the spec's K (poles at -K for a first-order plant)
    assert spec_k(result_spec(), "first_order") == pytest.approx(math.log(10) / 0.35, rel=1e-3)
    assert trials.loc[trials["number"] == 0, "rate"].iloc[0] == pytest.approx(
        spec_k(result_spec(), "first_order")
    )


def result_spec():
    from bench.core.spec import parse_spec

    return parse_spec(SPEC)


def test_the_verdicts_name_the_default_and_the_tuning_cost(place_tune):
    _, out = place_tune
    verdicts = pd.read_csv(out / VERDICTS_FILE)
    row = verdicts.set_index("controller").loc["place"]
    assert bool(row["met_tuning"]) and row["heldout"] == "none (deterministic)"
    assert row["trials"] == 32 and row["tune_wall_s"] > 0 and row["tune_cpu_s"] > 0
    default = pd.read_csv(out / DEFAULT_RUN_DIR / "metrics.csv").set_index("controller").loc["place"]
    assert row["default_CE_abs"] == pytest.approx(default["CE_abs"], rel=1e-9)  # trial 0 is the default


def test_a_resumed_comparison_evaluates_nothing_that_completed(place_tune, monkeypatch):
    result, out = place_tune
    from bench.tune import judge

    def refuse(*args, **kwargs):
        raise AssertionError("a completed trial was evaluated again")

    monkeypatch.setattr(judge.Judge, "judge", refuse)
    again = compare("first_order", SPEC, "place", budget=32, batch=4, seed=0, out=out)
    assert again.designs[0].new == 0
    assert again.designs[0].best == result.designs[0].best


@pytest.fixture(scope="module")
def scenario_tune(tmp_path_factory):
    """TD3 (tiny, 2 training seeds per candidate), place and lqr judged on 4 episodes of mismatch."""
    tmp = tmp_path_factory.mktemp("scenario")
    out = tmp / "cmp"
    result = compare(
        "first_order",
        "Tr<=0.6,SSE<=5",
        "td3,place,lqr",
        budget=4,
        batch=2,
        seed=3,
        out=out,
        store=tmp / "store",
        scenario="mismatch",
        episodes=4,
        fraction=0.5,
        seeds=2,
        **TINY_TD3,
    )
    return result, out


def test_held_out_checks_use_seeds_and_episodes_the_tune_did_not(scenario_tune):
    _, out = scenario_tune
    checks = json.loads((out / HELDOUT_FILE).read_text())
    td3 = checks["td3"]
    best = json.loads((out / "td3" / "best.json").read_text())
    tuning_seeds = set(best["seeds"])
    assert tuning_seeds == {3, 4}  # --seed 3, --seeds 2
    trials = pd.read_csv(out / "td3" / "trials.csv")
    assert len(trials) == 4
    assert td3["kind"] == "seeds" and len(td3["seeds"]) == 3 and td3["n"] == 3
    assert not set(td3["seeds"]) & tuning_seeds and set(td3["tuning_seeds"]) == tuning_seeds
    assert td3["episode_seed"] != td3["tuning_episode_seed"] == 3
    for name in ("place", "lqr"):
        check = checks[name]
        assert check["kind"] == "episodes" and check["episode_seed"] != check["tuning_episode_seed"] == 3
        assert 0 <= check["k"] <= check["n"] == 4
    verdicts = pd.read_csv(out / VERDICTS_FILE).set_index("controller")
    assert verdicts.loc["td3", "heldout"] == f"{td3['k']} of 3 seeds"
    assert verdicts.loc["place", "heldout"] == f"{checks['place']['k']} of 4 episodes"


def test_the_held_out_episodes_differ_from_the_tuning_episodes(scenario_tune):
    """Another seed stream draws other truths: the held-out judge's episodes are not the tuning ones."""
    _, out = scenario_tune
    plan = resolve_comparison(
        "first_order",
        "Tr<=0.6,SSE<=5",
        "place",
        budget=4,
        batch=2,
        seed=3,
        out=out,
        scenario="mismatch",
        episodes=4,
        fraction=0.5,
    )
    from bench.tune.heldout import heldout_episode_seed

    tuning = plan.judge.loops()
    held = plan.judge.with_seed(heldout_episode_seed(3)).loops()
    assert tuning is not None and held is not None
    assert [dict(loop.truth.params) for loop in tuning] != [dict(loop.truth.params) for loop in held]


def test_a_changed_space_refuses_that_controller_only_naming_what_differs(place_tune, monkeypatch, tmp_path):
    _, out = place_tune
    from controllers import place
    from controllers.search import LogUniform

    real = place.search_space

    def narrower(plant, spec):
        space = real(plant, spec)
        parameters = dict(space.parameters) | {"rate": LogUniform(1.0, 20.0)}
        return dataclasses.replace(space, parameters=parameters)

    storage = storage_url(None, out)
    before = len(optuna.load_study(study_name=study_name("place"), storage=storage).trials)
    monkeypatch.setattr(place, "search_space", narrower)  # the registry imports it by name when asked
    with pytest.raises(ConfigError, match=r"^place: .*space\.parameters\.rate\.low"):
        resolve_comparison("first_order", SPEC, "place", budget=32, batch=4, seed=0, out=out)
    assert len(optuna.load_study(study_name=study_name("place"), storage=storage).trials) == before


def _cli(tmp_path, *extra):
    out = tmp_path / "cmp"
    args = [
        "tune",
        "--plant",
        "first_order",
        "--spec",
        SPEC,
        "--budget",
        "2",
        "--out",
        str(out),
        "--no-progress",
    ]
    return main([*args, *extra]), out


def test_an_unknown_controller_exits_2_with_nothing_written(tmp_path, capsys):
    status, out = _cli(tmp_path, "--controllers", "place,nope")
    assert status == 2 and not out.exists()
    assert "unknown controller(s) nope" in capsys.readouterr().err


def test_a_controller_without_a_search_space_exits_2_with_nothing_written(tmp_path, capsys):
    from controllers.settings import PlaceSettings

    def make(plant, settings, spec):
        raise AssertionError("not built")

    register_controller("spaceless", make, PlaceSettings, model_based=True, description="no space (test)")
    try:
        status, out = _cli(tmp_path, "--controllers", "place,spaceless")
    finally:
        unregister_controller("spaceless")
    err = capsys.readouterr().err
    assert status == 2 and not out.exists()
    assert "spaceless in --controllers declare no search space" in err and "tunable: place, lqr" in err


@pytest.mark.parametrize("fraction", ["0", "1.5", "-1"])
def test_a_fraction_outside_0_1_exits_2_with_nothing_written(tmp_path, capsys, fraction):
    status, out = _cli(tmp_path, "--controllers", "place", "--scenario", "mismatch", "--fraction", fraction)
    assert status == 2 and not out.exists()
    assert "--fraction" in capsys.readouterr().err


def test_a_tune_folder_of_td3_alone_is_not_resumed_as_a_comparison(tmp_path, capsys):
    out = tmp_path / "cmp"
    out.mkdir()
    (out / "tune.json").write_text(json.dumps({"identity": {}, "storage": None}))
    status, _ = _cli(tmp_path, "--controllers", "place")
    assert status == 2
    assert "TD3 alone" in capsys.readouterr().err


def test_a_variant_is_refused_naming_its_family(tmp_path, capsys):
    status, out = _cli(tmp_path, "--controllers", "place,td3@table1-1")
    assert status == 2 and not out.exists()
    assert "not a variant: td3@table1-1; give td3" in capsys.readouterr().err
