"""Whole-command reliability: signals at random moments, concurrent commands, damaged inputs, bad
paths, and a property test of random ``--set`` values over every known key.

What must hold (issue: "no data loss, no silent wrong numbers, no tracebacks"): every command ends
with exit status 0 or 2 (or 130/143 after a signal), never prints a traceback, and leaves either its
complete result or nothing: no partial and no hidden folder.
"""

from __future__ import annotations

import math
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.cli import main
from bench.core.metrics import Metrics
from controllers.td3.store import ModelStore
from reports import read_run

BENCH = [sys.executable, "-m", "bench.cli"]
RUN = ["run", "--plant", "second_order", "--controllers", "place,lqr", "--steps", "200", "--no-progress"]
NUMERIC = [f for f in Metrics.__dataclass_fields__ if f not in ("plant", "controller", "outcome", "notes")]


def _hidden(root: Path) -> list[Path]:
    """Hidden entries anywhere under ``root`` (what an interrupted write would leave)."""
    return [p for p in root.rglob(".*")]


def _complete_run(out: Path) -> None:
    """``out`` is a whole run folder: its files read back through the checked reader."""
    run = read_run(out)
    assert len(run.metrics) == 2
    for name in ("report.md", "report.html", "figures/input.png"):
        assert (out / name).is_file()


def _interrupt(command: list[str], delay: float, signum: int, cwd: Path) -> subprocess.CompletedProcess:
    process = subprocess.Popen(command, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    process.send_signal(signum)
    out, err = process.communicate(timeout=120)
    return subprocess.CompletedProcess(command, process.returncode, out, err)


def _signal_trials(n: int, seed: int, low: float, high: float) -> list[tuple[float, int]]:
    rng = random.Random(seed)
    return [(rng.uniform(low, high), (signal.SIGINT, signal.SIGTERM)[i % 2]) for i in range(n)]


# -- signals ----------------------------------------------------------------------------------------


SIGNAL_TRIALS = int(os.environ.get("BENCH_SIGNAL_TRIALS", "8"))
"""Signals sent at random moments into ``bench run`` (default 8; raise it for a long hunt)."""


@pytest.mark.parametrize(("delay", "signum"), _signal_trials(SIGNAL_TRIALS, seed=1, low=0.3, high=2.6))
def test_a_signal_during_bench_run_leaves_the_whole_run_or_nothing(tmp_path, delay, signum):
    out = tmp_path / "runs" / "r"
    done = _interrupt([*BENCH, *RUN, "--out", str(out)], delay, signum, tmp_path)
    assert "Traceback" not in done.stderr, done.stderr
    assert done.returncode in (0, -signum), done.stderr  # -signum: ended by the signal, after clean-up
    if done.returncode == 0:
        _complete_run(out)
    else:
        assert f"interrupted ({signal.Signals(signum).name})" in done.stderr
        assert not out.exists()
    assert _hidden(tmp_path) == []


@pytest.mark.parametrize("delay", [1.2, 1.6, 2.0])
def test_a_run_killed_outright_leaves_at_most_a_temporary_that_the_next_run_removes(tmp_path, delay):
    runs = tmp_path / "runs"
    done = _interrupt([*BENCH, *RUN, "--out", str(runs / "killed")], delay, signal.SIGKILL, tmp_path)
    assert done.returncode in (0, -signal.SIGKILL)
    if (runs / "killed").exists():  # published before the kill (or not killed at all)
        _complete_run(runs / "killed")
    assert main([*RUN, "--out", str(runs / "next")]) == 0
    assert _hidden(runs) == []


STOP_BOUND_S = 10.0
"""Seconds within which an interrupted sweep must have ended (see the test's comment)."""
SWEEP = ["sweep", "--presets", "table1-1,table1-2", "--seeds", "3,4", "--steps", "1100", "--no-progress"]


@pytest.mark.parametrize(
    ("trainer", "delay", "signum"),
    [("sb3", 6.0, signal.SIGINT), ("population", 5.0, signal.SIGTERM), ("sb3", 9.0, signal.SIGTERM)],
)
def test_a_signal_during_a_sweep_stops_it_promptly_and_keeps_only_whole_agents(
    tmp_path, trainer, delay, signum
):
    store, out = tmp_path / "store", tmp_path / "sweep"
    command = [*BENCH, *SWEEP, "--trainer", trainer, "--store", str(store), "--out", str(out)]
    process = subprocess.Popen(
        command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    time.sleep(delay)
    process.send_signal(signum)
    sent = time.perf_counter()
    _, err = process.communicate(timeout=120)
    # Usually well under 1 s. The whole sweep takes about 23 s here, so one that ends late has most
    # likely missed the signal and trained to its end, as an interrupt that came while the sweep
    # forked its manager or a worker did (issue 15's closing note; common.signals holds it back now).
    stopped = time.perf_counter() - sent
    assert stopped < STOP_BOUND_S, f"stopped after {stopped:.1f} s, status {process.returncode}: {err}"
    assert "Traceback" not in err, err
    assert process.returncode == -signum, err
    time.sleep(0.5)  # terminated workers are gone: nothing may appear after the command ended
    entries = sorted(store.glob("*/*/*")) if store.exists() else []
    for entry in entries:  # every stored agent is whole and verifies
        _, preset, folder = entry.relative_to(store).parts
        key = next(k for k in _sweep_keys(trainer) if k.folder == folder and k.name == preset)
        ModelStore(store).metadata(key)
    assert _hidden(tmp_path) == []
    assert not out.exists()


def _sweep_keys(trainer: str) -> list:
    from controllers.td3.store_keys import ModelKey

    return [ModelKey("first_order", p, s, trainer, 1100) for p in ("table1-1", "table1-2") for s in (3, 4)]


# -- concurrency -----------------------------------------------------------------------------------


def test_two_runs_into_one_folder_at_once_keep_both_results(tmp_path):
    out = tmp_path / "runs" / "same"
    processes = [
        subprocess.Popen([*BENCH, *RUN, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        for _ in range(2)
    ]
    codes = [p.wait(timeout=120) for p in processes]
    folders = sorted((tmp_path / "runs").iterdir())
    # Each run either published (under "same" or "same-2") or, started after the other had
    # published, was refused before it computed anything: no result is lost or overwritten.
    assert sorted(codes) in ([0, 0], [0, 2])
    assert len(folders) == codes.count(0)
    for folder in folders:
        _complete_run(folder)


def test_concurrent_bench_report_on_one_folder_leaves_complete_reports(tmp_path):
    out = tmp_path / "run"
    assert main([*RUN, "--out", str(out)]) == 0
    before = (out / "report.md").read_text()
    processes = [
        subprocess.Popen([*BENCH, "report", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        for _ in range(3)
    ]
    assert [p.wait(timeout=120) for p in processes] == [0, 0, 0]
    assert (out / "report.md").read_text() == before
    assert _hidden(out) == []


# -- damaged inputs and bad paths ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("file", "damage", "message"),
    [
        ("trajectories.csv", lambda text: text[:-7], "the last line is incomplete"),
        ("trajectories.csv", lambda text: text.rstrip("\n").rsplit("\n", 1)[0] + "\nlqr,3\n", "field(s)"),
        ("metrics.csv", lambda text: text[: len(text) // 2], "metrics.csv"),
        ("config.json", lambda text: text[:-10], "not readable as JSON"),
    ],
)
def test_bench_report_refuses_a_damaged_file(tmp_path, capsys, file, damage, message):
    out = tmp_path / "run"
    assert main([*RUN, "--out", str(out)]) == 0
    path = out / file
    path.write_text(damage(path.read_text()))
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and str(path) in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("file", "column"),
    [("comparison.csv", "median"), ("training_curves.csv", "return"), ("metrics.csv", "Tr")],
)
def test_bench_report_refuses_a_reproduction_with_a_non_number(tmp_path, capsys, file, column):
    out = tmp_path / "reproduction"
    shutil.copytree(Path(__file__).resolve().parents[1] / "results" / "reproduction", out)
    table = pd.read_csv(out / file, dtype=str, keep_default_na=False)
    table.loc[0, column] = "fast"
    table.to_csv(out / file, index=False)
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"not a number in column(s) {column} (line 2: 'fast')" in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("where", "reason"),
    [
        (lambda tmp: tmp / ("n" * 300), "File name too long"),
        (lambda tmp: tmp / "file" / "run", "file is a file; a folder is needed"),
        (lambda tmp: Path("/proc/version/run"), "/proc/version"),
        (lambda tmp: Path("/proc/sys/run"), "/proc/sys/run"),
    ],
)
def test_a_bad_output_path_is_exit_2_with_the_path_and_reason_before_any_work(
    tmp_path, capsys, monkeypatch, where, reason
):
    (tmp_path / "file").write_text("x")
    monkeypatch.setattr("bench.core.runner.simulate_all", lambda *a, **k: pytest.fail("ran before the check"))
    assert main([*RUN, "--out", str(where(tmp_path))]) == 2
    err = capsys.readouterr().err
    assert reason in err and "Traceback" not in err
    assert _hidden(tmp_path) == []


@pytest.mark.parametrize("option", ["--out", "--store"])
def test_a_path_with_a_nul_byte_is_refused_by_the_parser(capsys, option):
    command = RUN if option == "--out" else ["train", "--plant", "first_order", "--preset", "table1-1"]
    with pytest.raises(SystemExit) as caught:
        main([*command, option, "runs/a\x00b"])
    assert caught.value.code == 2
    assert "without NUL bytes" in capsys.readouterr().err


def test_bench_report_on_a_folder_it_cannot_write_is_exit_2(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    assert main([*RUN, "--out", str(out)]) == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def read_only(path, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr("common.atomic.os.open", read_only)  # root ignores chmod: refuse as a mount would
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert "is not writable" in err and str(out) in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize("command", ["sweep", "train"])
def test_a_model_store_that_is_a_file_is_exit_2_before_training(tmp_path, capsys, command):
    store = tmp_path / "store"
    store.write_text("not a folder")
    args = {
        "sweep": ["sweep", "--presets", "table1-1", "--seeds", "0", "--out", str(tmp_path / "o")],
        "train": ["train", "--plant", "first_order", "--preset", "table1-1"],
    }[command]
    started = time.perf_counter()
    assert main([*args, "--store", str(store), "--no-progress"]) == 2
    assert time.perf_counter() - started < 10
    assert f"model store {store} is a file; a folder (or a new name) is needed" in capsys.readouterr().err


# -- every option of the other commands with extreme values -----------------------------------------

OPTION_VALUES = (
    *("1e308", "-1e308", "0", "-1", "nan", "inf", "", "x" * 300, "1,2", "none", "true"),
    *("5e-324", "99999999999999999999", ",", "-0", "1e-308", "3", "a,,b"),
)
TRAIN_SETTINGS = (
    *("actor_lr", "critic_lr", "hidden", "batch_size", "buffer_size", "gamma", "tau"),
    *("exploration_noise", "policy_delay", "target_noise", "target_noise_clip", "learning_starts"),
    *("gradient_steps", "plant.dt", "plant.a", "plant.x0", "nonsense"),
)
BASELINE = str(Path(__file__).resolve().parents[1] / "baselines" / "first_order.csv")


def _argv(head: list[str], options: dict[str, str]) -> list[str]:
    return [*head, *(part for option, value in options.items() for part in (option, value))]


def _commands(tmp: Path) -> list[list[str]]:
    """Each option of train, sweep, perf and reproduce set to each extreme value (the others valid;
    900 training steps, refused as below learning_starts unless that is what changes), each
    ``--set`` of train, and report and check on extreme paths and controller lists."""
    store = str(tmp / "store")
    train = {"--plant": "first_order", "--preset": "table1-1", "--seed": "0", "--steps": "900"}
    train |= {"--threads": "1", "--trainer": "sb3", "--store": store}
    sweep = {"--presets": "table1-1", "--seeds": "0", "--steps": "900", "--trainer": "population"}
    sweep |= {"--executor": "local", "--controllers": "lqr", "--store": store, "--out": str(tmp / "o")}
    perf = {"--population": "2", "--steps": "100", "--rounds": "1", "--threads": "1"}
    perf |= {"--plant": "first_order", "--preset": "table1-1"}
    reproduce = {"--table": "I", "--seeds": "0", "--steps": "900", "--store": store, "--out": str(tmp / "r")}
    heads = {"train": ["train", "--no-progress"], "sweep": ["sweep", "--no-progress"]}
    heads |= {"perf": ["perf", "training"], "reproduce": ["reproduce", "--no-progress"]}
    commands = []
    for name, options in {"train": train, "sweep": sweep, "perf": perf, "reproduce": reproduce}.items():
        for option in options:
            commands += [_argv(heads[name], {**options, option: value}) for value in OPTION_VALUES]
    for key in TRAIN_SETTINGS:
        commands += [[*_argv(heads["train"], train), "--set", f"{key}={v}"] for v in OPTION_VALUES]
    for value in OPTION_VALUES:
        commands += [["report", value], ["check", value, "--baseline", BASELINE]]
        commands += [["check", BASELINE, "--baseline", value]]
        commands += [["check", BASELINE, "--baseline", BASELINE, "--controllers", value]]
    return commands


def test_every_option_of_the_other_commands_with_extreme_values_exits_cleanly(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # relative paths among the values land here
    commands = _commands(tmp_path)
    for argv in commands:
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse refused it
            code = exc.code
        err = capsys.readouterr().err
        assert code in (0, 1, 2) and "Traceback" not in err, (argv, err)
        assert code != 1 or argv[0] == "check", (argv, err)  # 1 only for a regression found
    assert len(commands) > 700
    assert _hidden(tmp_path) == []


# -- the property test -------------------------------------------------------------------------------

PLANT_KEYS = {
    "first_order": ("plant.a", "plant.b"),
    "second_order": ("plant.wn", "plant.zeta"),
    "pendulum": ("plant.g", "plant.m", "plant.l", "plant.max_speed"),
}
KEYS = (
    "K",
    "seed",
    "threads",
    "plant.dt",
    "plant.x0",
    "plant.y_ref",
    "plant.u_low",
    "plant.u_high",
    "plant.integrator",
    "place.poles",
    "lqr.Q",
    "lqr.R",
    "lqr.discrete",
    "mpc.horizon",
    "mpc.Q",
    "mpc.R",
    "mpc.terminal",
    "mpc.solver",
    "td3.preset",
    "td3.seed",
    "td3.trainer",
    "td3.store",
    "td3.steps",
    "nonsense",
    "plant.nonsense",
    "lqr.nonsense",
)
EXTREMES = (
    "1e308",
    "-1e308",
    "1e-308",
    "5e-324",
    "0",
    "-0",
    "1",
    "-1",
    "2",
    "-2,-3",
    "1,2",
    "1,2,3,4,5",
    "nan",
    "inf",
    "-inf",
    "",
    " ",
    ",",
    "none",
    "true",
    "euler",
    "rk4",
    "daqp",
    "ipopt",
    "sb3",
    "table1-1",
    "10000000000000000000000",
    "x" * 300,
    "/proc/x",
    "\x00",
)
values = st.one_of(
    st.sampled_from(EXTREMES),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10**6), max_value=10**6).map(str),
    st.lists(st.floats(-10, 10, allow_nan=False), min_size=1, max_size=3).map(
        lambda xs: ",".join(f"{x:g}" for x in xs)
    ),
)


PLAUSIBLE = {
    "K": ("0.5", "2", "8"),
    "seed": ("0", "3"),
    "threads": ("1", "2"),
    "plant.dt": ("0.01", "0.1", "0.5"),
    "plant.x0": ("0.5", "0,0", "3,0"),
    "plant.y_ref": ("0.2", "-1", "3"),
    "plant.u_low": ("-2", "-0.5"),
    "plant.u_high": ("2", "0.5"),
    "plant.integrator": ("euler", "rk4"),
    "place.poles": ("-1", "-2,-3", "-0.5,-4"),
    "lqr.Q": ("1", "10,1", "0,5"),
    "lqr.R": ("0.01", "1"),
    "lqr.discrete": ("true", "false"),
    "mpc.horizon": ("5", "20"),
    "mpc.Q": ("1", "10,1"),
    "mpc.R": ("0.5",),
    "mpc.terminal": ("none", "riccati"),
    "mpc.solver": ("qrqp", "sqp", "osqp"),
    "td3.seed": ("0", "1"),
    "td3.trainer": ("auto", "population", "sb3"),
}
"""Valid values per key, drawn half of the time, so that the runs also get past validation."""


@st.composite
def invocations(draw: st.DrawFn) -> tuple[str, str, list[str]]:
    plant = draw(st.sampled_from(sorted(PLANT_KEYS)))
    names = st.sampled_from(["place", "lqr", "mpc", "td3"])
    controllers = draw(st.lists(names, min_size=1, max_size=3, unique=True))
    assignments = []
    for key in draw(st.lists(st.sampled_from(KEYS + PLANT_KEYS[plant]), max_size=4)):
        plausible = PLAUSIBLE.get(key, ("0.5", "2", "1.5"))
        assignments.append(f"{key}={draw(st.one_of(st.sampled_from(plausible), values))}")
    return plant, ",".join(controllers), assignments


EXAMPLES = int(os.environ.get("BENCH_PROPERTY_EXAMPLES", "60"))
"""Inputs the property test tries (default 60 for the default suite; raise it for a long hunt)."""
TRIED: list[int] = []
"""Exit status of each input the property test tried."""


@settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(invocations())
def test_random_settings_exit_0_or_2_and_leave_a_whole_run_or_nothing(capsys, invocation):
    plant, controllers, assignments = invocation
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "runs" / "r"
        argv = ["run", "--plant", plant, "--controllers", controllers, "--steps", "40", "--no-progress"]
        for assignment in assignments:
            argv += ["--set", assignment]
        code = main([*argv, "--out", str(out)])
        err = capsys.readouterr().err
        TRIED.append(code)
        assert code in (0, 2), (argv, err)
        assert "Traceback" not in err
        runs = Path(tmp) / "runs"
        assert not runs.exists() or _hidden(runs) == []
        if code == 2:
            assert not out.exists() and err.startswith("bench: error: ")
            return
        metrics = pd.read_csv(out / "metrics.csv", keep_default_na=False, na_values=[""])
        for _, row in metrics.iterrows():
            for column in NUMERIC:
                value = float(row[column])
                assert math.isfinite(value) or (math.isnan(value) and row["notes"]), (argv, column, row)


@pytest.mark.cli  # it checks the property test, a cli one: selected and deselected with it
def test_the_property_test_tried_its_inputs():
    """Runs after the property test (file order): it really tried ``EXAMPLES`` invocations, and
    they reached both outcomes (a run that completed and one refused), so it tested both paths."""
    ran, refused = TRIED.count(0), TRIED.count(2)
    print(f"property test: {len(TRIED)} inputs, {ran} ran (exit 0), {refused} refused (exit 2)")
    assert len(TRIED) >= EXAMPLES
    assert TRIED.count(0) >= EXAMPLES // 10 and TRIED.count(2) >= EXAMPLES // 10, TRIED
