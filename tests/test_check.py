"""``bench check``: metric tables against baselines, per-metric tolerances, exit status 0 / 1 / 2."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from bench.cli import main
from bench.workflows.tolerances import (
    DEFAULT_TOLERANCES,
    METRIC_COLUMNS,
    Tolerance,
    load_tolerances,
    read_tolerances,
)

BASELINES = Path(__file__).resolve().parents[1] / "baselines"
PLANTS = ("first_order", "second_order", "pendulum")
CONTROLLERS = ("td3", "pid", "place", "lqr", "mpc")

ROWS = [
    {
        "plant": "first_order",
        "controller": "place",
        "Tr": 0.55,
        "Tr_10_90": 0.5,
        "Ts": 0.95,
        "O": 0.0,
        "SSE": 0.02,
        "CE_abs": 0.31,
        "CE_sq": 0.12,
        "IAE": 0.26,
        "sat_frac": 0.0,
        "step_ms_median": 0.01,
        "step_ms_p99": 0.03,
        "failed_steps": 0,
        "notes": "",
    },
    {
        "plant": "first_order",
        "controller": "lqr",
        "Tr": 0.4,
        "Tr_10_90": 0.3,
        "Ts": math.nan,
        "O": 1.5,
        "SSE": 3.0,
        "CE_abs": 0.52,
        "CE_sq": 0.41,
        "IAE": 0.2,
        "sat_frac": 0.1,
        "step_ms_median": 0.02,
        "step_ms_p99": 0.05,
        "failed_steps": 0,
        "notes": "not settled: leaves the 2% band in the last 10% of the horizon",
    },
]


def _write(path: Path, rows: list[dict[str, object]] | pd.DataFrame) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


def _changed(controller: str, **values: object) -> list[dict[str, object]]:
    return [{**row, **values} if row["controller"] == controller else dict(row) for row in ROWS]


def _check(tmp_path: Path, rows, *extra: str, baseline=ROWS) -> int:
    run_dir = tmp_path / "run"
    _write(run_dir / "metrics.csv", rows)
    base = _write(tmp_path / "baseline.csv", baseline)
    return main(["check", str(run_dir), "--baseline", str(base), *extra])


def test_identical_tables_pass(tmp_path, capsys):
    assert _check(tmp_path, ROWS) == 0
    out = capsys.readouterr().out
    assert out.startswith("OK: 20 values within tolerance, 0 of them moved")
    assert "REGRESSION" not in out


def test_a_value_moved_beyond_tolerance_exits_1_and_is_listed(tmp_path, capsys):
    assert _check(tmp_path, _changed("lqr", IAE=0.2 * 1.01)) == 1
    out = capsys.readouterr().out
    [line] = [ln for ln in out.splitlines() if "IAE" in ln]
    assert "lqr" in line and "REGRESSION" in line and "0.202" in line
    assert out.splitlines()[-1].startswith("REGRESSION: 1 of 20 values moved beyond tolerance")


def test_an_improvement_is_a_change_too(tmp_path, capsys):
    assert _check(tmp_path, _changed("lqr", SSE=0.0, IAE=0.1)) == 1
    assert "REGRESSION: 2 of 20" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("metric", "value"),
    [("IAE", 0.2 * (1 + 5e-4)), ("Tr", 0.45), ("Tr", 0.35), ("O", 1.59), ("sat_frac", 0.109)],
)
def test_a_move_within_tolerance_passes_and_is_shown(tmp_path, capsys, metric, value):
    assert _check(tmp_path, _changed("lqr", **{metric: value})) == 0
    out = capsys.readouterr().out
    [line] = [ln for ln in out.splitlines() if f" {metric} " in ln]
    assert "within" in line
    assert "1 of them moved" in out.splitlines()[-1]


@pytest.mark.parametrize(
    ("metric", "value"), [("Tr", 0.5), ("O", 1.7), ("failed_steps", 1), ("sat_frac", 0.12)]
)
def test_a_move_just_beyond_tolerance_fails(tmp_path, metric, value):
    assert _check(tmp_path, _changed("lqr", **{metric: value})) == 1


def test_timing_columns_are_checked_only_when_the_tolerances_file_lists_them(tmp_path):
    slower = _changed("lqr", step_ms_median=0.2, step_ms_p99=0.5)
    assert _check(tmp_path, slower) == 0
    tolerances = tmp_path / "tol.json"
    tolerances.write_text(json.dumps({"step_ms_median": {"rel": 2.0}}))
    assert _check(tmp_path, slower, "--tolerances", str(tolerances)) == 1


def test_nan_that_stays_nan_passes(tmp_path):
    assert math.isnan(float(ROWS[1]["Ts"]))
    assert _check(tmp_path, ROWS) == 0


@pytest.mark.parametrize(("controller", "Ts"), [("lqr", 2.0), ("place", math.nan)])
def test_nan_against_a_number_is_a_regression(tmp_path, capsys, controller, Ts):
    assert _check(tmp_path, _changed(controller, Ts=Ts)) == 1
    [line] = [ln for ln in capsys.readouterr().out.splitlines() if " Ts " in ln]
    assert controller in line and "NaN" in line and "REGRESSION" in line


def test_a_tolerances_file_replaces_only_the_metrics_it_lists(tmp_path):
    tolerances = tmp_path / "tol.toml"
    tolerances.write_text('[IAE]\nrel = 0.05\nwhy = "looser"\n')
    loaded = load_tolerances(tolerances)
    assert loaded["IAE"].rel == 0.05 and loaded["IAE"].abs == 0.0
    assert {m: t for m, t in loaded.items() if m != "IAE"} == {
        m: t for m, t in DEFAULT_TOLERANCES.items() if m != "IAE"
    }
    assert _check(tmp_path, _changed("lqr", IAE=0.2 * 1.01), "--tolerances", str(tolerances)) == 0


def test_the_shipped_tolerances_file_holds_the_defaults_with_their_reasons():
    shipped = read_tolerances(BASELINES / "tolerances.json")
    assert shipped == dict(DEFAULT_TOLERANCES)
    assert all(t.why for t in shipped.values())
    assert not {"step_ms_median", "step_ms_p99"} & set(shipped)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ({"Rise": {"abs": 0.1}}, "unknown metric 'Rise'; valid: Tr, Tr_10_90"),
        ({"Tr": {"abs": -0.1}}, "Tr.abs must be a finite number >= 0"),
        ({"IAE": {"rel": "a lot"}}, "IAE.rel must be a finite number >= 0"),
        ({"IAE": {"atol": 0.1}}, "keys abs, rel, why"),
        ({"IAE": 0.1}, "keys abs, rel, why"),
        ([1, 2], "e.g. an object of metrics"),
        ("{not json", "tol.json: not readable as JSON"),
    ],
)
def test_a_bad_tolerances_file_exits_2_with_a_clear_message(tmp_path, capsys, content, message):
    tolerances = tmp_path / "tol.json"
    tolerances.write_text(content if isinstance(content, str) else json.dumps(content))
    assert _check(tmp_path, ROWS, "--tolerances", str(tolerances)) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_a_missing_tolerances_file_exits_2(tmp_path, capsys):
    assert _check(tmp_path, ROWS, "--tolerances", str(tmp_path / "nope.json")) == 2
    assert "tolerances file" in capsys.readouterr().err


def test_a_missing_run_directory_or_metric_table_exits_2(tmp_path, capsys):
    base = _write(tmp_path / "baseline.csv", ROWS)
    assert main(["check", str(tmp_path / "absent"), "--baseline", str(base)]) == 2
    assert f"run folder (or its metrics.csv) {tmp_path / 'absent'} is missing" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["check", str(tmp_path / "empty"), "--baseline", str(base)]) == 2
    assert "holds no metrics.csv" in capsys.readouterr().err


def test_a_missing_baseline_names_the_file(tmp_path, capsys):
    _write(tmp_path / "run" / "metrics.csv", ROWS)
    assert main(["check", str(tmp_path / "run"), "--baseline", str(tmp_path / "nope.csv")]) == 2
    err = capsys.readouterr().err
    assert "baseline" in err and "nope.csv is missing" in err


def test_a_missing_metric_column_exits_2_and_names_it(tmp_path, capsys):
    without = pd.DataFrame(ROWS).drop(columns=["IAE"])
    assert _check(tmp_path, without) == 2
    err = capsys.readouterr().err
    assert "lacks column(s) IAE" in err and "it has: plant, controller" in err


def test_a_non_numeric_metric_exits_2(tmp_path, capsys):
    assert _check(tmp_path, _changed("lqr", Tr="fast")) == 2
    assert "column Tr" in capsys.readouterr().err


def test_different_controllers_exit_2_and_name_the_difference(tmp_path, capsys):
    rows = [*ROWS, {**ROWS[1], "controller": "mpc"}]
    assert _check(tmp_path, rows) == 2
    err = capsys.readouterr().err
    assert "only in" in err and "first_order/mpc" in err and "--controllers" in err


def test_a_duplicated_row_exits_2(tmp_path, capsys):
    assert _check(tmp_path, [*ROWS, ROWS[1]], baseline=[*ROWS, ROWS[1]]) == 2
    assert "first_order/lqr more than once" in capsys.readouterr().err


def test_controllers_restricts_the_comparison_to_rows_in_both_tables(tmp_path, capsys):
    only_lqr = [ROWS[1]]
    assert _check(tmp_path, only_lqr) == 2
    capsys.readouterr()
    assert _check(tmp_path, only_lqr, "--controllers", "lqr") == 0
    assert "OK: 10 values" in capsys.readouterr().out
    assert _check(tmp_path, only_lqr, "--controllers", "lqr,mpc") == 2
    assert "mpc not in" in capsys.readouterr().err
    assert _check(tmp_path, only_lqr, "--controllers", ",") == 2


def _reproduction(rows: list[dict[str, object]], preset: str) -> list[dict[str, object]]:
    return [{"preset": preset, "seed": "" if r["controller"] != "lqr" else 0, **r} for r in rows]


def test_reproduction_tables_are_keyed_by_preset_and_seed(tmp_path, capsys):
    table = _reproduction(ROWS, "table1-1")
    assert _check(tmp_path, table, baseline=table) == 0
    moved = _reproduction(_changed("lqr", CE_sq=0.5), "table1-1")
    assert _check(tmp_path, moved, baseline=table) == 1
    [line] = [ln for ln in capsys.readouterr().out.splitlines() if "CE_sq" in ln]
    assert "table1-1" in line and "REGRESSION" in line


def test_different_presets_or_key_columns_exit_2(tmp_path, capsys):
    table = _reproduction(ROWS, "table1-1")
    assert _check(tmp_path, _reproduction(ROWS, "table1-3"), baseline=table) == 2
    assert "first_order/lqr/table1-3/0" in capsys.readouterr().err
    assert _check(tmp_path, ROWS, baseline=table) == 2
    assert "keyed differently" in capsys.readouterr().err


def test_metric_columns_are_those_of_bench_run_and_robust():
    assert set(DEFAULT_TOLERANCES) <= set(METRIC_COLUMNS)
    assert set(METRIC_COLUMNS) - set(DEFAULT_TOLERANCES) == {"step_ms_median", "step_ms_p99"}
    assert DEFAULT_TOLERANCES["success"] == Tolerance(0.0, 0.0, DEFAULT_TOLERANCES["success"].why)


def _episodes(rows: list[dict[str, object]], episodes: int = 3, **keys: object) -> list[dict[str, object]]:
    """Robustness rows: every row of ``rows`` per episode, judged (success 1) with an empty failure."""
    return [
        {
            "scenario": "mismatch",
            "episode": e,
            **keys,
            **r,
            "IAE": float(r["IAE"]) + e,
            "success": 1.0,
            "failure": "",
        }
        for e in range(episodes)
        for r in rows
    ]


def test_episode_tables_pair_rows_by_episode_in_any_order(tmp_path, capsys):
    base = _episodes(ROWS)
    assert _check(tmp_path, base[::-1], baseline=base) == 0
    assert "OK: 66 values" in capsys.readouterr().out  # 6 rows x (10 metrics + success)
    moved = [{**r, "IAE": 9.0} if (r["controller"], r["episode"]) == ("lqr", 2) else r for r in base]
    assert _check(tmp_path, moved, baseline=base) == 1
    [line] = [ln for ln in capsys.readouterr().out.splitlines() if "REGRESSION" in ln and " IAE " in ln]
    assert line.split()[:4] == ["first_order", "lqr", "mismatch", "2"]


def test_a_changed_verdict_is_a_regression_and_its_reason_is_not_compared(tmp_path, capsys):
    base = _episodes(ROWS)
    failed = [{**r, "success": 0.0, "failure": "SSE = 3 > 2"} if r["episode"] == 1 else r for r in base]
    assert _check(tmp_path, failed, baseline=base) == 1
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "REGRESSION" in ln and "success" in ln]
    assert len(lines) == 2 and all(ln.split()[3] == "1" for ln in lines)  # place and lqr of episode 1
    reworded = [{**r, "failure": "another reason"} for r in base]
    assert _check(tmp_path, reworded, baseline=base) == 0
    not_judged = [{**r, "success": math.nan} if r["episode"] == 0 else r for r in base]
    assert _check(tmp_path, not_judged, baseline=not_judged) == 0  # not judged on both sides
    assert _check(tmp_path, not_judged, baseline=base) == 1


def test_a_verdict_column_in_one_table_only_exits_2(tmp_path, capsys):
    judged = [{**r, "success": 1.0} for r in ROWS]
    assert _check(tmp_path, judged) == 2
    err = capsys.readouterr().err
    assert "column success is in" in err and "run/metrics.csv only" in err


def test_a_key_column_with_a_single_value_in_one_table_only_is_ignored(tmp_path, capsys):
    # bench run now writes scenario and episode; the baselines were written before those columns
    run = [{"scenario": "nominal", "episode": 0, **r} for r in ROWS]
    assert _check(tmp_path, run) == 0
    out = capsys.readouterr().out
    assert (
        "ignored key column(s) that one table holds with a single value: scenario = 'nominal', episode = '0'"
        in out
    )
    assert out.splitlines()[-1].startswith("OK: 20 values")
    assert _check(tmp_path, ROWS, baseline=run) == 0  # either side
    moved = [{**r, "IAE": 1.0} for r in run]
    assert _check(tmp_path, moved) == 1  # ignored as a key, the values are still compared


def test_a_key_column_with_several_values_in_one_table_only_exits_2(tmp_path, capsys):
    assert _check(tmp_path, _episodes(ROWS, 2), baseline=_episodes(ROWS, 2, vary_value=0.5)) == 0
    capsys.readouterr()
    assert _check(tmp_path, _episodes(ROWS, 2, vary_value=0.5), baseline=_episodes(ROWS, 2)) == 0
    capsys.readouterr()
    several = [*_episodes(ROWS, 2, vary_value=0.5), *_episodes(ROWS, 2, vary_value=1.0)]
    assert _check(tmp_path, several, baseline=_episodes(ROWS, 2)) == 2
    err = capsys.readouterr().err
    assert "keyed differently: key column vary_value is in" in err and "holds 2 values ('0.5', '1.0')" in err
    assert "ignored when it holds a single value" in err
    judged = [{**r, "success": 1.0} for r in ROWS]
    several = [{**r, "episode": e} for e in range(2) for r in judged]
    assert _check(tmp_path, judged, baseline=several) == 2
    assert "key column episode is in" in capsys.readouterr().err


def test_episodes_in_one_table_only_are_listed(tmp_path, capsys):
    assert _check(tmp_path, _episodes(ROWS, 3), baseline=_episodes(ROWS, 2)) == 2
    err = capsys.readouterr().err
    assert "only in" in err and "first_order/lqr/mismatch/2" in err and "first_order/place/mismatch/2" in err


@pytest.mark.parametrize("plant", PLANTS)
def test_a_baseline_is_committed_for_every_plant_and_controller(plant):
    table = pd.read_csv(BASELINES / f"{plant}.csv")
    assert list(table["controller"]) == list(CONTROLLERS)
    assert set(table["plant"]) == {plant}


def _run(tmp_path: Path, *args: str) -> Path:
    out = tmp_path / "fresh"
    assert main(["run", "--plant", "first_order", "--out", str(out), "--no-progress", *args]) == 0
    return out


def test_a_fresh_run_passes_its_committed_baseline(tmp_path, capsys):
    out = _run(tmp_path, "--controllers", ",".join(CONTROLLERS))
    capsys.readouterr()
    assert main(["check", str(out), "--baseline", str(BASELINES / "first_order.csv")]) == 0
    assert "OK: 75 values within tolerance" in capsys.readouterr().out


def test_a_perturbed_controller_fails_the_check_against_the_committed_baseline(tmp_path, capsys):
    out = _run(tmp_path, "--controllers", "lqr", "--set", "lqr.R=1")  # a real change of the design
    capsys.readouterr()
    baseline = str(BASELINES / "first_order.csv")
    assert main(["check", str(out), "--baseline", baseline, "--controllers", "lqr"]) == 1
    out_text = capsys.readouterr().out
    regressions = [ln for ln in out_text.splitlines() if ln.endswith("REGRESSION")]
    assert regressions and all(" lqr " in ln for ln in regressions)
    assert {"IAE", "CE_sq"} <= {word for ln in regressions for word in ln.split()}
    assert out_text.splitlines()[-1].startswith("REGRESSION:")
