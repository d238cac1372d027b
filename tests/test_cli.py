"""The ``bench`` command line: outputs, determinism, and clear errors with exit status 2."""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from bench.core import runner
from bench.core.metrics import TIMING_COLUMNS

FAST = ["--plant", "first_order", "--controllers", "place,lqr", "--steps", "60", "--no-progress"]


def _without(path: Path, columns: tuple[str, ...]) -> str:
    rows = list(csv.DictReader(path.open()))
    keep = [c for c in rows[0] if c not in columns]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, keep, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def test_list_shows_plants_controllers_and_scenarios(capsys):
    from scenarios.library import describe_scenarios

    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("first_order", "second_order", "pendulum", "place", "lqr", "mpc", "pid"):
        assert name in out
    scenarios = out.split("scenarios")[1].splitlines()[1:]
    assert len(scenarios) == len(describe_scenarios()) >= 7
    for line, (name, description) in zip(scenarios, describe_scenarios().items(), strict=True):
        assert line.split()[0] == name and line.endswith(description)


def test_run_writes_the_documented_files(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", *FAST, "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} >= {
        "config.json",
        "metrics.csv",
        "trajectories.csv",
        "report.md",
        "report.html",
        "figures",
    }
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [r["controller"] for r in rows] == ["place", "lqr"]
    for col in (
        "plant",
        "Tr",
        "Tr_10_90",
        "Ts",
        "O",
        "SSE",
        "CE_abs",
        "CE_sq",
        "IAE",
        "sat_frac",
        "step_ms_median",
    ):
        assert col in rows[0]
    assert {(r["scenario"], r["episode"]) for r in rows} == {("nominal", "0")}
    traj = list(csv.DictReader((out / "trajectories.csv").open()))
    assert len(traj) == 2 * 60
    assert {"controller", "t", "x_x", "xm_x", "y", "r", "e", "u_cmd", "u", "d"} <= set(traj[0])
    assert all(r["xm_x"] == r["x_x"] and float(r["d"]) == 0 for r in traj)  # nominal: no noise, no load
    config = json.loads((out / "config.json").read_text())
    prov = config["provenance"]
    assert prov["packages"]["control"] and prov["git_revision"] and prov["threads"] == 1
    assert config["steps"] == 60 and config["target"]["K"] == 4.0 and config["seed"] == 0
    printed = capsys.readouterr().out
    assert "place" in printed and "SSE" in printed


def test_two_runs_with_the_same_settings_write_identical_tables(tmp_path):
    for name in ("a", "b"):
        assert main(["run", *FAST, "--set", "K=2", "--out", str(tmp_path / name)]) == 0
    # Compute-time columns measure the machine, not the loop: everything else is bit-identical.
    a, b = tmp_path / "a", tmp_path / "b"
    assert _without(a / "metrics.csv", TIMING_COLUMNS) == _without(b / "metrics.csv", TIMING_COLUMNS)
    assert _without(a / "trajectories.csv", ("step_ms",)) == _without(b / "trajectories.csv", ("step_ms",))


def test_overrides_reach_the_plant_and_the_controllers(tmp_path):
    out = tmp_path / "run"
    args = ["--set", "plant.dt=0.02", "--set", "plant.b=1.5", "--set", "lqr.Q=3", "--set", "K=1"]
    assert main(["run", *FAST, *args, "--out", str(out)]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["plant"]["dt"] == 0.02 and config["plant"]["params"]["b"] == 1.5
    assert config["controllers"]["lqr"]["Q"] == [3.0] and config["target"]["K"] == 1.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--plant", "cartpole", "--controllers", "lqr"], "valid: first_order, pendulum, second_order"),
        (["--plant", "first_order", "--controllers", "lqr,pd"], "valid: place, lqr, mpc, ofmpc, pid"),
        (["--plant", "first_order", "--controllers", ","], "--controllers has an empty entry"),
        (["--plant", "first_order", "--controllers", "lqr", "--set", "plant.dt=0"], "dt must be"),
        (
            [
                "--plant",
                "first_order",
                "--controllers",
                "lqr",
                "--set",
                "plant.u_low=1",
                "--set",
                "plant.u_high=1",
            ],
            "empty",
        ),
        (["--plant", "first_order", "--controllers", "place", "--set", "K=0"], "K must be"),
        (["--plant", "first_order", "--controllers", "place", "--set", "K=-1"], "K must be"),
        (["--plant", "first_order", "--controllers", "place", "--set", "K=nan"], "finite"),
        (["--plant", "first_order", "--controllers", "lqr", "--set", "lqr.Q=inf"], "finite"),
        (["--plant", "first_order", "--controllers", "lqr", "--set", "lqr.gain=2"], "valid for lqr: Q, R"),
        (["--plant", "first_order", "--controllers", "lqr", "--set", "colour=red"], "unknown setting"),
        (["--plant", "first_order", "--controllers", "lqr", "--set", "plant.mass=2"], "valid: a, b"),
        (["--plant", "first_order", "--controllers", "lqr", "--set", "noequals"], "key=value"),
        (["--plant", "first_order", "--controllers", "lqr", "--steps", "1"], "--steps must be"),
    ],
)
def test_bad_input_exits_2_with_a_clear_message_and_writes_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "run"
    assert main(["run", *args, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_existing_output_directory_is_refused(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "keep.txt").write_text("mine")
    assert main(["run", *FAST, "--out", str(tmp_path / "run")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert [p.name for p in (tmp_path / "run").iterdir()] == ["keep.txt"]


def test_a_failure_while_writing_leaves_no_partial_directory(tmp_path, monkeypatch):
    def broken(run_dir: Path) -> list[Path]:
        raise RuntimeError("disk full")

    monkeypatch.setattr(runner.reports, "render", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        main(["run", *FAST, "--out", str(tmp_path / "run")])
    assert list(tmp_path.iterdir()) == []


def test_console_script_reports_argparse_errors_with_status_2():
    proc = subprocess.run(
        [sys.executable, "-m", "bench.cli", "run", "--plant", "first_order"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "--controllers" in proc.stderr


def test_a_closed_standard_output_ends_quietly_by_sigpipe():
    # A reader that left before anything was written (the read end is closed before the child starts,
    # so every write fails, deterministically): like `bench list | head -1` when head has gone.
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "bench.cli", "list"],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=60,
        )
    finally:
        os.close(write_end)
    assert proc.stderr == ""  # no "bench: error: Broken pipe", no "Exception ignored ..." at exit
    assert proc.returncode == -signal.SIGPIPE  # ended by the signal: the shell shows 141


def test_run_replays_an_episode_of_a_scenario(tmp_path):
    out = tmp_path / "run"
    args = ["--scenario", "sensor-noise", "--seed", "3", "--episode", "2"]
    assert main(["run", *FAST, *args, "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert {(r["scenario"], r["episode"]) for r in rows} == {("sensor-noise", "2")}
    traj = list(csv.DictReader((out / "trajectories.csv").open()))
    noise = [float(r["xm_x"]) - float(r["x_x"]) for r in traj if r["controller"] == "lqr"]
    assert 0.01 < float(np.std(noise)) < 0.03  # the scenario's std 0.02, on what the controller was given
    config = json.loads((out / "config.json").read_text())
    assert config["seed"] == 3 and config["episode"] == 2 and config["scenario"]["name"] == "sensor-noise"
    assert config["episode_drawn"]["episode"] == 2 and config["episode_drawn"]["seed"] == 3
