"""``bench robust`` and ``bench run --scenario``: the design never sees the truth, every controller
gets the same draws, reruns and parallel runs are bit-identical, the figures agree with analytic
answers, and bad input exits 2 with nothing written."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.cli import main
from bench.core.config import resolve
from bench.core.metrics import TIMING_COLUMNS
from bench.workflows.robust import resolve_robust, simulate_robust
from controllers import make_controller
from plants import make_plant

QUIET = ["--no-progress"]
ALL = "td3,pid,place,lqr,mpc"


def _robust(tmp_path: Path, name: str, *args: str) -> Path:
    out = tmp_path / name
    assert main(["robust", *args, "--out", str(out), *QUIET]) == 0
    return out


def _metrics(folder: Path) -> pd.DataFrame:
    return pd.read_csv(folder / "metrics.csv", keep_default_na=False, na_values=[""])


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("plant", ["first_order", "pendulum"])
def test_the_nominal_scenario_reproduces_bench_run_exactly(tmp_path, plant):
    common = ["--plant", plant, "--controllers", ALL, "--steps", "60"]
    assert main(["run", *common, "--out", str(tmp_path / "run"), *QUIET]) == 0
    robust = _robust(tmp_path, "robust", *common, "--scenario", "nominal", "--episodes", "1")
    run = pd.read_csv(tmp_path / "run" / "metrics.csv", dtype=str, keep_default_na=False)
    ours = pd.read_csv(robust / "metrics.csv", dtype=str, keep_default_na=False)
    assert list(ours["scenario"]) == ["nominal"] * 5  # no counterparts: the scenario is nominal
    columns = [c for c in run.columns if c not in TIMING_COLUMNS]
    assert list(run["scenario"]) == ["nominal"] * 5 and list(run["episode"]) == ["0"] * 5
    pd.testing.assert_frame_equal(ours[columns], run[columns])  # the text of every value: bit for bit


def test_under_mismatch_the_designs_are_the_nominal_ones(tmp_path):
    out = _robust(
        tmp_path, "m", "--plant", "second_order", "--controllers", "place,lqr,mpc", "--scenario", "mismatch",
        "--episodes", "3", "--steps", "40", "--workers", "1",
    )  # fmt: skip
    config = json.loads((out / "config.json").read_text())
    nominal = make_plant("second_order")
    spec = resolve("second_order", "place").target
    for name in ("place", "lqr", "mpc"):
        built = make_controller(name, nominal, None, spec).design
        assert json.loads(json.dumps(built)) == config["designs"][name]
    truths = [e["params"] for e in config["episodes_drawn"]]
    assert all(p != dict(nominal.params) for p in truths) and len({json.dumps(p) for p in truths}) == 3
    # The designs are what the controllers act on: each first command equals that of a controller
    # built on the nominal plant, and differs from one built on the episode's truth (from x0 = 0.1,
    # where no command saturates; the start is no part of the design).
    config = resolve_robust(
        "second_order", "place,lqr,mpc", scenario="mismatch", episodes=3, overrides=["plant.x0=0.1,0"]
    )
    result = simulate_robust(config)
    nominal = config.run.build_plant()  # the design plant, with the run's overrides (x0)
    for keys, traj in result.trajectories:
        episode = result.drawn[keys["episode"]]
        on_nominal = make_controller(keys["controller"], nominal, None, spec)
        on_truth = make_controller(keys["controller"], episode.truth, None, spec)
        u0 = traj.u_cmd[0]
        assert np.all(np.abs(u0) < 1)
        np.testing.assert_array_equal(u0, on_nominal.make_step(0.0, episode.x0, episode.reference))
        assert not np.allclose(u0, on_truth.make_step(0.0, episode.x0, episode.reference), rtol=1e-6)


def test_controllers_receive_identical_noise_and_reruns_are_bit_identical(tmp_path):
    common = ["--plant", "second_order", "--controllers", "lqr,pid,td3", "--scenario", "combined"]
    common += ["--episodes", "4", "--steps", "120"]  # the load steps in at 5 s
    first = _robust(tmp_path, "a", *common, "--workers", "1")
    second = _robust(tmp_path, "b", *common, "--workers", "2")  # parallel: the same bits as sequential
    config = resolve_robust("second_order", "lqr,pid,td3", scenario="combined", episodes=4, steps=120)
    result = simulate_robust(config)
    noise: dict[str, list[np.ndarray]] = {}
    load: dict[str, list[np.ndarray]] = {}
    for keys, traj in result.trajectories:
        noise.setdefault(keys["controller"], []).append(traj.x_meas - traj.x)
        load.setdefault(keys["controller"], []).append(traj.load)
    assert np.std(noise["lqr"]) > 0.01  # there is noise (std 0.02) ...
    # ... and every controller sees the same (to the rounding of x + n - x, 1e-16; a draw differs by 0.02)
    np.testing.assert_allclose(noise["lqr"], noise["pid"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(noise["lqr"], noise["td3"], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(load["lqr"], load["td3"])
    assert np.max(load["lqr"]) > 0
    for name, drop in (("metrics.csv", TIMING_COLUMNS), ("trajectories.csv.gz", ("step_ms",))):
        a = pd.read_csv(first / name).drop(columns=list(drop))
        b = pd.read_csv(second / name).drop(columns=list(drop))
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    for name in ("episodes.csv", "summary.csv"):
        assert (first / name).read_bytes() == (second / name).read_bytes()
    a, b = (json.loads((f / "config.json").read_text()) for f in (first, second))
    assert a["episodes_drawn"] == b["episodes_drawn"] and a["designs"] == b["designs"]


def test_a_load_step_leaves_lqr_at_its_analytic_offset_and_pid_on_the_reference(tmp_path):
    d = 0.2  # absolute load on the input, from the first sample
    scenario = _write(
        tmp_path,
        "load",
        f'[initial]\ncenter = 0.0\n[reference]\ncenter = 0.5\n[load]\nkind = "step"\nsize = {d}\n'
        "relative = false\ntime = 0.0\n",
    )
    out = _robust(
        tmp_path, "out", "--plant", "first_order", "--controllers", "pid,lqr", "--scenario", str(scenario),
        "--episodes", "1", "--steps", "200",
    )  # fmt: skip
    metrics = _metrics(out)
    metrics = metrics[metrics["scenario"] == "load"].set_index("controller")
    config = json.loads((out / "config.json").read_text())
    traj = pd.read_csv(out / "trajectories.csv.gz")
    assert np.all(traj["d"] == d) and np.all(traj["r"] == 0.5)
    # Euler plant x' = -a x + b (u + d) with u = u_ss - k (x - x_ss): at rest (a + b k)(x - x_ss) = b d.
    a, b = 2.0, 3.0
    (k,) = config["designs"]["lqr"]["gain"][0]
    offset = b * d / (a + b * k)
    lqr = traj[traj["controller"] == "lqr"]
    assert np.all(np.abs(lqr["u"].iloc[100:]) < 1)  # not saturated at rest: the linear answer holds
    final = float(lqr["y"].iloc[-1])
    assert final - 0.5 == pytest.approx(offset, rel=0.01)
    assert metrics.loc["lqr", "SSE"] == pytest.approx(abs(offset) / 0.5 * 100, rel=0.01)
    assert metrics.loc["lqr", "SSE"] > 2 and metrics.loc["lqr", "success"] == 0
    assert metrics.loc["pid", "SSE"] < 0.5 and metrics.loc["pid", "success"] == 1


def test_a_diverging_episode_is_a_failure_with_its_reason_and_the_run_finishes(tmp_path, capsys):
    # x' = 30 x + 3 u: outside a > 0, run because the scenario says so
    scenario = _write(tmp_path, "unstable", "[truth]\na = { value = -30.0, sign_may_change = true }\n")
    out = _robust(
        tmp_path, "out", "--plant", "first_order", "--controllers", "lqr,pid", "--scenario", str(scenario),
        "--episodes", "2", "--steps", "100",
    )  # fmt: skip
    metrics = _metrics(out)
    episodes = metrics[metrics["scenario"] == "unstable"]
    assert len(episodes) == 4 and (episodes["success"] == 0).all()
    assert episodes["failure"].str.startswith("diverged: diverged at").all()
    assert episodes["IAE"].isna().all()
    summary = pd.read_csv(out / "summary.csv")
    iae = summary[summary["metric"] == "IAE"]
    assert (iae["n"] == 0).all() and iae["median"].isna().all()  # never a number in a median
    rate = summary[summary["metric"] == "success"]
    assert (rate["mean"] == 0).all()
    nominal = metrics[metrics["scenario"] == "nominal"]  # the counterparts on the design plant
    assert len(nominal) == 4 and (nominal["success"] == 1).all()
    assert "diverged" in capsys.readouterr().out


def test_the_worst_episode_is_replayed_by_its_command(tmp_path, capsys):
    out = _robust(
        tmp_path, "out", "--plant", "first_order", "--controllers", "lqr,pid", "--scenario", "combined",
        "--episodes", "3", "--steps", "80", "--set", "K=3", "--set", "lqr.R=0.2",
    )  # fmt: skip
    config = json.loads((out / "config.json").read_text())
    metrics = _metrics(out)
    for name in ("lqr", "pid"):
        worst = config["worst_episodes"][name]
        command = shlex.split(worst["command"])
        assert command[:2] == ["bench", "run"] and "K=3" in command and "--episode" in command
        # Each replay keeps its own controller's settings only (a run without lqr refuses lqr.R).
        assert ("lqr.R=0.2" in command) == (name == "lqr")
        replay = tmp_path / f"replay-{name}"
        assert main([*command[1:], "--out", str(replay), *QUIET]) == 0
        again = _metrics(replay).iloc[0]
        row = metrics[(metrics["controller"] == name) & (metrics["scenario"] == "combined")]
        row = row[row["episode"] == worst["episode"]].iloc[0]
        assert again["scenario"] == "combined" and again["episode"] == worst["episode"]
        for column in ("IAE", "CE_abs", "SSE", "Ts", "O"):
            assert again[column] == row[column] or (pd.isna(again[column]) and pd.isna(row[column]))
        traj = pd.read_csv(replay / "trajectories.csv")
        assert {"xm_x", "d"} <= set(traj.columns)
    capsys.readouterr()


def test_a_replay_keeps_its_own_settings_also_when_a_variant_label_holds_dots():
    from bench.workflows.robust import replay_command

    config = resolve_robust(
        "first_order",
        "lqr,lqr@v0.5",
        scenario="nominal",
        episodes=1,
        overrides=["lqr@v0.5.R=0.2", "lqr.R=0.3", "K=3"],
    )
    plain = shlex.split(replay_command(config, "lqr", 0, None))
    variant = shlex.split(replay_command(config, "lqr@v0.5", 0, None))
    assert "lqr.R=0.3" in plain and "lqr@v0.5.R=0.2" not in plain and "K=3" in plain
    assert "lqr@v0.5.R=0.2" in variant and "lqr.R=0.3" not in variant and "K=3" in variant


def test_a_replay_names_a_scenario_file_as_given_and_the_preset(tmp_path):
    """A user's scenario file keeps its path (spaces quoted), and the preset and horizon are repeated."""
    from bench.workflows.robust import replay_command

    folder = tmp_path / "my dir"
    folder.mkdir()
    scenario = folder / "x.toml"
    scenario.write_text((Path(__file__).parents[1] / "scenarios/library/random-start.toml").read_text())
    config = resolve_robust(
        "first_order", "td3", scenario=str(scenario), episodes=2, preset="table1-2", steps=60, seed=9
    )
    assert shlex.split(replay_command(config, "td3", 1, None)) == [
        *("bench", "run", "--plant", "first_order", "--controllers", "td3", "--scenario", str(scenario)),
        *("--seed", "9", "--episode", "1", "--preset", "table1-2", "--steps", "60"),
    ]


def test_the_grid_gives_one_row_per_value_and_controller(tmp_path):
    out = _robust(
        tmp_path, "out", "--plant", "second_order", "--controllers", "lqr,pid", "--scenario", "random-start",
        "--episodes", "2", "--steps", "60", "--vary", "plant.zeta=0.2:1.0:3",
    )  # fmt: skip
    summary = pd.read_csv(out / "summary.csv")
    success = summary[summary["metric"] == "success"]
    values = np.linspace(0.2, 1.0, 3).tolist()
    assert sorted(zip(success["controller"], success["vary_value"], strict=True)) == [
        (c, v) for c in ("lqr", "pid") for v in values
    ]
    iae = summary[summary["metric"] == "IAE"]
    assert len(iae) == 6 and (iae["episodes"] == 2).all() and iae["degradation"].notna().all()
    episodes = pd.read_csv(out / "episodes.csv")
    assert list(episodes["p_zeta"]) == list(episodes["vary_value"]) == [v for v in values for _ in "ab"]
    assert episodes.groupby("episode")["x0_y"].nunique().eq(1).all()  # same starts at every value
    metrics = _metrics(out)
    assert len(metrics[metrics["scenario"] == "random-start"]) == 12
    assert len(metrics[metrics["scenario"] == "nominal"]) == 4  # one counterpart per episode
    config = json.loads((out / "config.json").read_text())
    assert config["vary"] == {"parameter": "zeta", "values": values}
    assert config["designs"]["lqr"] == json.loads(
        json.dumps(make_controller("lqr", make_plant("second_order")).design)
    )
    lqr = iae[iae["controller"] == "lqr"]["median"]
    assert lqr.nunique() == 3  # the truth changed with the value
    # A grid episode replays with its truth set by --truth.
    worst = config["worst_episodes"]["lqr"]
    assert "--truth" in worst["command"]
    replay = tmp_path / "replay"
    assert main([*shlex.split(worst["command"])[1:], "--out", str(replay), *QUIET]) == 0
    row = metrics[(metrics["controller"] == "lqr") & (metrics["scenario"] == "random-start")]
    row = row[(row["episode"] == worst["episode"]) & (row["vary_value"] == worst["vary_value"])]
    assert _metrics(replay)["IAE"].iloc[0] == row["IAE"].iloc[0]


def test_bench_report_renders_a_robust_folder_again(tmp_path):
    out = _robust(
        tmp_path, "out", "--plant", "first_order", "--controllers", "lqr", "--scenario", "sensor-noise",
        "--episodes", "2", "--steps", "40",
    )  # fmt: skip
    (out / "report.md").unlink()
    assert main(["report", str(out)]) == 0
    assert (out / "report.md").is_file()


_BAD_SCENARIOS = {
    "malformed": ("[noise]\nstd = 0.1\ncolour = 1\n", "colour"),
    "negative": ("[noise]\nstd = -0.1\n", "std"),
    "syntax": ("[noise\nstd = 0.1\n", "syntax.toml"),
    "unholdable": ("[reference]\ncenter = 0.0\nspread = 5.0\n", "reference"),
}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "nosuch"], "combined"),
        (["--scenario", "nominal", "--episodes", "0"], "--episodes must be"),
        (["--scenario", "nominal", "--episodes", "100000000"], "--episodes must be"),
        (["--scenario", "nominal", "--episodes", "2.5"], "--episodes must be"),
        (["--scenario", "nominal", "--seed", "-1"], "--seed must be"),
        (["--scenario", "nominal", "--seed", "1", "--set", "seed=2"], "give the seed once"),
        (["--scenario", "nominal", "--workers", "0"], "--workers must be"),
        (["--scenario", "nominal", "--spec", "Speed<=3"], "valid metrics: Tr"),
        (["--scenario", "nominal", "--spec", "SSE=>2"], "valid operators"),
        (["--scenario", "nominal", "--vary", "plant.mass=0:1:5"], "valid: plant.a, plant.b"),
        (["--scenario", "nominal", "--vary", "plant.a=1:2:1"], "n (plant.a) must be"),
        (["--scenario", "nominal", "--vary", "plant.a=1:2:100000"], "n (plant.a) must be"),
        (["--scenario", "nominal", "--vary", "plant.a=2:1:5"], "lo < hi"),
        (["--scenario", "nominal", "--vary", "plant.a=nan:1:5"], "finite"),
        (["--scenario", "nominal", "--vary", "a=1:2:3"], "plant.<parameter>=<lo>:<hi>:<n>"),
        (["--scenario", "nominal", "--episodes", "5000", "--vary", "plant.a=1:2:3"], "at most"),
        *((["--scenario", f"@{name}"], message) for name, (_, message) in _BAD_SCENARIOS.items()),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, args, message):
    paths = {f"@{name}": str(_write(tmp_path, name, text)) for name, (text, _) in _BAD_SCENARIOS.items()}
    args = [paths.get(a, a) for a in args]
    before = set(tmp_path.iterdir())
    out = tmp_path / "out"
    status = main(
        ["robust", "--plant", "first_order", "--controllers", "lqr", *args, "--out", str(out), *QUIET]
    )
    err = capsys.readouterr().err
    assert status == 2 and message in err and "Traceback" not in err
    assert set(tmp_path.iterdir()) == before


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "nosuch"], "or a path to a .toml file"),
        (["--episode", "-1"], "--episode must be"),
        (["--episode", "x"], "--episode must be"),
        (["--truth", "plant.mass=1"], "valid: plant.a, plant.b"),
        (["--truth", "plant.a=inf"], "finite"),
        (["--seed", "2**40"], "--seed must be"),
    ],
)
def test_bad_run_input_exits_2_and_writes_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    assert (
        main(["run", "--plant", "first_order", "--controllers", "lqr", *args, "--out", str(out), *QUIET]) == 2
    )
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
