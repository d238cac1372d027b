"""The robust report on a synthetic ``bench robust`` folder whose files are written here, and on a real one.

The synthetic folder follows the schema of :mod:`reports.schema` (three controllers, five episodes,
one episode that diverged, nominal re-runs that differ from the scenario's rows, and a grid
variant); every expectation is computed from those files here, independently of the renderer.
"""

from __future__ import annotations

import gzip
import json
import re
import shlex
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

import reports
from reports import ReportError, robust_figures
from reports.schema import METRICS

DT = 0.05
STEPS = 40
SEED = 3
EPISODES = 5
CONTROLLERS = {"place": 2.0, "lqr": 1.5, "pid": 1.0}
"""Synthetic controllers: the output of each approaches the reference as 1 - exp(-rate a t)."""
DIVERGED = ("pid", 2, 10)
"""The episode that diverged: controller, episode, the sample at which the harness stopped it."""
GRID = (0.5, 1.0)
COMMAND = (
    "bench robust --plant first_order --controllers place,lqr,pid --scenario combined --episodes 5 "
    "--seed 3 --set plant.a=2 --set lqr.Q=1 --set 'place.poles=-3' --set K=2 --no-progress"
)
PLOTTED = ("Tr", "Ts", "O", "SSE", "IAE", "CE_abs")
PNG = b"\x89PNG\r\n\x1a\n"


def _config(grid: bool) -> dict[str, Any]:
    plant = {
        "name": "first_order",
        "state_names": ["x"],
        "input_names": ["u"],
        "output_names": ["x"],
        "u_low": [-2.0],
        "u_high": [2.0],
        "x0": [0.0],
        "y_ref": [0.5],
        "params": {"a": 2.0},
        "dt": DT,
        "update": "euler",
    }
    scenario = {
        "name": "combined",
        "description": "every parameter drawn, noise and a load step",
        "truth": {"*": {"distribution": "uniform", "spread": 0.3}},
        "initial": {},
        "reference": {"spread": 0.5},
        "noise": {"std": 0.01, "relative": False},
        "load": {"kind": "step", "size": 0.3, "relative": True, "time": 1.0},
        "process": {},
        "min_step": 0.05,
    }
    provenance = {
        "created": "2026-01-02T03:04:05+00:00",
        "git_revision": "0123abc",
        "python": "3.11.7",
        "platform": "Linux-x86_64",
        "threads": 1,
        "seed": SEED,
        "packages": {"numpy": "2.4.6"},
        "command": COMMAND,
    }
    return {
        "kind": "robust",
        "plant": plant,
        "scenario": scenario,
        "spec": {"text": "Ts<=3,SSE<=2"},
        "target": {"K": 2.0},
        "steps": STEPS,
        "episodes": EPISODES,
        "seed": SEED,
        "preset": None,
        "vary": {"parameter": "a", "values": list(GRID)} if grid else None,
        "controllers": {name: {"gain": rate} for name, rate in CONTROLLERS.items()},
        "designs": {"lqr": {"K": [1.2]}},
        "provenance": provenance,
    }


def _keys(grid: bool) -> list[dict[str, float]]:
    """One dict per episode (and grid value): the key columns."""
    values = GRID if grid else (None,)
    return [
        {"episode": i} | ({"vary_value": v} if v is not None else {}) for v in values for i in range(EPISODES)
    ]


def _episodes(grid: bool) -> pd.DataFrame:
    rows = []
    for key in _keys(grid):
        i = key["episode"]
        rows.append(
            key | {"seed": SEED, "p_a": key.get("vary_value", 1.6 + 0.2 * i), "x0_x": 0.0, "r": 0.3 + 0.1 * i}
        )
    return pd.DataFrame(rows)


def _metrics(grid: bool) -> pd.DataFrame:
    rng = np.random.default_rng(11)
    rows = []
    for scenario in ("combined", "nominal"):
        for name in CONTROLLERS:
            for key in _keys(grid):
                row: dict[str, Any] = {"plant": "first_order", "controller": name, "scenario": scenario} | key
                row |= {m.column: float(rng.uniform(0.1, 3.0)) for m in METRICS}
                # The nominal re-runs are much worse here, so a report that used them would name others.
                row["IAE"] = float(rng.uniform(0.2, 1.0)) * (100.0 if scenario == "nominal" else 1.0)
                row |= {"notes": "", "success": 1.0, "failure": ""}
                if row["SSE"] > 2.0:
                    row |= {"success": 0.0, "failure": f"SSE = {row['SSE']:.3g} > 2"}
                if key["episode"] == 4 and name == "place":
                    row |= {"success": np.nan, "failure": "", "Ts": np.nan}  # not judged: a tiny step
                if scenario == "combined" and (name, key["episode"]) == DIVERGED[:2]:
                    row |= dict.fromkeys(
                        ("Tr", "Tr_10_90", "Ts", "O", "SSE", "CE_abs", "CE_sq", "IAE"), np.nan
                    )
                    row |= {"success": 0.0, "failure": "diverged: |x| > 1e6 at t = 0.5 s (sample 10)"}
                    row["notes"] = "diverged at t = 0.5 s (sample 10): |x| > 1e6; response metrics undefined"
                rows.append(row)
    return pd.DataFrame(rows)


def _trajectories(grid: bool) -> pd.DataFrame:
    frames = []
    for name, rate in CONTROLLERS.items():
        for key, drawn in zip(_keys(grid), _episodes(grid).to_dict("records"), strict=True):
            k = np.arange(STEPS)
            t = k * DT
            r = np.full(STEPS, drawn["r"])
            y = r * (1.0 - np.exp(-rate * drawn["p_a"] * t))
            u = np.clip(3.0 * (r - y), -2.0, 2.0)
            status = ["ok"] * STEPS
            d = np.where(t >= 1.0, 0.3, 0.0)
            frame = pd.DataFrame(
                {
                    "controller": name,
                    "scenario": "combined",
                    **key,
                    "k": k,
                    "t": t,
                    "x_x": y,
                    "xm_x": y + 0.01,
                }
                | {"y": y, "r": r, "e": r - y, "u_cmd": u, "u": u, "d": d, "status": status, "step_ms": 0.02}
            )
            if (name, key["episode"]) == DIVERGED[:2]:
                stop = DIVERGED[2]
                frame = frame.iloc[: stop + 1].copy()
                frame.loc[stop, ["u", "u_cmd", "d"]] = np.nan
                frame.loc[stop, "status"] = "stopped: diverged at t = 0.5 s (sample 10): |x| > 1e6"
            frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def _summary(grid: bool) -> pd.DataFrame:
    """Statistics per controller (and grid value) and metric: arbitrary stored numbers, which the report
    must print as they are (they are not computed from metrics.csv here on purpose)."""
    rng = np.random.default_rng(5)
    rows = []
    for name in CONTROLLERS:
        for vary in GRID if grid else (None,):
            for metric in ("success", *PLOTTED):
                values = np.sort(rng.uniform(0.05, 0.95, 3))
                row: dict[str, Any] = {"controller": name} | ({"vary_value": vary} if grid else {})
                row |= {"metric": metric, "n": 4.0, "mean": values[1], "mean_low": values[0]}
                row |= {"mean_high": values[2], "median": values[1] * 2, "median_low": values[0] * 2}
                row |= {"median_high": values[2] * 2, "p90": 1.9, "worst": 2.5, "cvar10": 2.5}
                row |= {"nominal_median": 0.5, "degradation": values[1] - 0.5}
                rows.append(row)
    return pd.DataFrame(rows)


def replay(name: str, episode: int) -> str:
    """The synthetic folder's recorded replay command of ``name``'s worst episode."""
    return f"bench run --plant first_order --controllers {name} --seed {SEED} --episode {episode}"


def write_robust(directory: Path, *, grid: bool = False, worst: bool = True) -> Path:
    """Write a complete synthetic robust folder into ``directory`` and return it; ``worst``: with the
    ``worst_episodes`` bench robust records (chosen by its rule, :func:`_expected_worst`)."""
    directory.mkdir(parents=True, exist_ok=True)
    metrics = _metrics(grid)
    config = _config(grid)
    if worst:
        config["worst_episodes"] = {}
        for name in CONTROLLERS:
            row = _worst_of(metrics, name)
            episode, value = int(row["episode"]), float(row["vary_value"]) if grid else None
            command = replay(name, episode) + ("" if value is None else f" --truth plant.a={value!r}")
            config["worst_episodes"][name] = {"episode": episode, "vary_value": value, "command": command}
    (directory / "config.json").write_text(json.dumps(config, indent=2), encoding="utf-8")
    _episodes(grid).to_csv(directory / "episodes.csv", index=False)
    metrics.to_csv(directory / "metrics.csv", index=False)
    _trajectories(grid).to_csv(directory / "trajectories.csv.gz", index=False)
    _summary(grid).to_csv(directory / "summary.csv", index=False)
    return directory


class _Facts(HTMLParser):
    """Resource attributes, and the cells (text, data-sort) of the tables by id."""

    def __init__(self) -> None:
        super().__init__()
        self.resources: list[str] = []
        self.images: list[str] = []
        self.tables: dict[str, list[list[tuple[str, str | None]]]] = {}
        self.codes: list[str] = []
        self._table = ""
        self._body = self._code = False
        self._cell: list[str] | None = None
        self._sort: str | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = dict(attrs)
        self.resources += [v or "" for k, v in attrs if k in ("src", "href")]
        if tag == "img":
            self.images.append(values.get("src") or "")
        elif tag == "table":
            self._table = values.get("id") or ""
            self.tables[self._table] = []
        elif tag == "tbody":
            self._body = True
        elif tag == "tr" and self._body:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._body:
            self._cell, self._sort = [], values.get("data-sort")
        elif tag == "code" and "replay" in (values.get("class") or ""):
            self._code = True
            self.codes.append("")

    def handle_endtag(self, tag: str) -> None:
        if tag == "tbody":
            self._body = False
        elif tag in ("td", "th") and self._cell is not None:
            self.tables[self._table][-1].append(("".join(self._cell).strip(), self._sort))
            self._cell = None
        elif tag == "code":
            self._code = False

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)
        if self._code:
            self.codes[-1] += data


def _read_metrics(folder: Path) -> pd.DataFrame:
    metrics = pd.read_csv(folder / "metrics.csv", dtype={"failure": str, "notes": str})
    return metrics.fillna({"failure": "", "notes": ""})


def _facts(folder: Path) -> _Facts:
    facts = _Facts()
    facts.feed((folder / "report.html").read_text(encoding="utf-8"))
    return facts


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path], dict[str, list[Any]]]:
    """A rendered synthetic folder, its written files, and the data handed to the drawing functions."""
    folder = write_robust(tmp_path_factory.mktemp("robust") / "robust")
    seen: dict[str, list[Any]] = {"metric": [], "envelope": []}
    patch = pytest.MonkeyPatch()
    draw_metric, draw_envelope = robust_figures.draw_metric, robust_figures.draw_envelope
    patch.setattr(robust_figures, "draw_metric", lambda s: seen["metric"].append(s) or draw_metric(s))
    patch.setattr(
        robust_figures, "draw_envelope", lambda e, i: seen["envelope"].append(e) or draw_envelope(e, i)
    )
    try:
        written = reports.render_robust(folder)
    finally:
        patch.undo()
    return folder, written, seen


def test_is_robust_tells_the_folder_kinds_apart(tmp_path: Path) -> None:
    folder = write_robust(tmp_path / "robust")
    assert reports.is_robust(folder)
    config = json.loads((folder / "config.json").read_text())
    config["kind"] = "run"
    (folder / "config.json").write_text(json.dumps(config))
    assert not reports.is_robust(folder)
    assert not reports.is_robust(tmp_path / "missing")
    with pytest.raises(ReportError, match=r"config\.json: kind is 'run'; a robust folder has kind 'robust'"):
        reports.render_robust(folder)


def test_render_writes_every_figure_and_both_reports(rendered: tuple[Path, list[Path], Any]) -> None:
    folder, written, _ = rendered
    figures = [f"figures/metric-{m}.png" for m in PLOTTED]
    figures += [f"figures/envelope-{i + 1}-{name}.png" for i, name in enumerate(CONTROLLERS)]
    assert written == [folder / name for name in [*figures, "report.md", "report.html"]]
    assert all(path.read_bytes().startswith(PNG) for path in written[:-2])
    assert not (folder / "figures" / "grid.png").exists()  # no grid: no grid figure


def test_html_is_self_contained(rendered: tuple[Path, list[Path], Any]) -> None:
    folder, written, _ = rendered
    html = (folder / "report.html").read_text(encoding="utf-8")
    assert "http://" not in html and "https://" not in html
    facts = _facts(folder)
    assert facts.resources and all(resource.startswith("data:") for resource in facts.resources)
    prefix = "data:image/png;base64,"
    import base64

    embedded = sorted(base64.b64decode(src[len(prefix) :]) for src in facts.images)
    assert embedded == sorted(path.read_bytes() for path in written if path.suffix == ".png")
    assert "<script>" in html and "@media print" in html


def test_success_table_shows_summary_rates_and_counts_failures(
    rendered: tuple[Path, list[Path], Any],
) -> None:
    folder, _, _ = rendered
    summary = pd.read_csv(folder / "summary.csv")
    metrics = _read_metrics(folder)
    episodes = metrics[metrics["scenario"] == "combined"]
    rows = _facts(folder).tables["success-rate"]
    assert [row[0][0] for row in rows] == list(CONTROLLERS)
    for row, (_, stored) in zip(rows, summary[summary["metric"] == "success"].iterrows(), strict=True):
        (rate, rate_key), (interval, _), (judged, _), (failures, _), (unjudged, _) = row[1:6]
        assert float(rate_key or "nan") == stored["mean"] and rate == f"{stored['mean'] * 100:.1f}"
        assert interval == f"[{stored['mean_low'] * 100:.1f}, {stored['mean_high'] * 100:.1f}]"
        assert judged == f"{stored['n']:.0f}"
        mine = episodes[episodes["controller"] == stored["controller"]]
        assert (
            int(failures) == int((mine["success"] == 0).sum())
            and int(unjudged) == mine["success"].isna().sum()
        )
        iae = summary[(summary["metric"] == "IAE") & (summary["controller"] == stored["controller"])]
        assert float(row[7][1] or "nan") == iae["median"].iloc[0]
    pid = rows[2][-1][0]
    kinds = [
        "diverged" if f.startswith("diverged") else "SSE > 2"
        for f in episodes.loc[episodes["controller"] == "pid", "failure"]
        if f
    ]
    common = max(dict.fromkeys(kinds), key=kinds.count)  # a tie goes to the kind met first
    assert pid.startswith(f"{common} ({kinds.count(common)} of {len(kinds)})")


def _expected_worst(folder: Path, controller: str) -> pd.Series:
    return _worst_of(_read_metrics(folder), controller)


def _worst_of(metrics: pd.DataFrame, controller: str) -> pd.Series:
    """bench robust's rule, written out: the failures if any, of them an undefined IAE, else the largest."""
    rows = metrics[(metrics["scenario"] == "combined") & (metrics["controller"] == controller)]
    failed = rows[rows["success"] == 0]
    rows = failed if len(failed) else rows
    undefined = rows[rows["IAE"].isna()]
    return undefined.iloc[0] if len(undefined) else rows.loc[rows["IAE"].idxmax()]


def test_the_recorded_worst_episodes_are_shown_with_their_draw_and_replay(
    rendered: tuple[Path, list[Path], Any],
) -> None:
    """The report shows config.json's worst episodes (its seed, why it failed, the recorded command)."""
    folder, _, _ = rendered
    markdown = (folder / "report.md").read_text(encoding="utf-8")
    facts = _facts(folder)
    for name, command in zip(CONTROLLERS, facts.codes, strict=True):
        worst = _expected_worst(folder, name)
        episode = int(worst["episode"])
        if name == DIVERGED[0]:
            assert episode == DIVERGED[1]
        line = next(line for line in markdown.splitlines() if line.startswith(f"- **{name}**"))
        assert f"episode {episode}, seed {SEED};" in line
        assert worst["failure"].replace("|", "\\|") in line  # as Markdown escapes it
        assert command == replay(name, episode)
        assert f"`{replay(name, episode)}`" in markdown
    assert "Not recorded" not in markdown


def test_a_folder_without_recorded_worst_episodes_says_so_and_chooses_none(tmp_path: Path) -> None:
    """The report does not choose a worst episode itself (bench robust's rule is bench's)."""
    folder = write_robust(tmp_path / "robust", worst=False)
    reports.render_robust(folder)
    markdown = (folder / "report.md").read_text(encoding="utf-8")
    assert f"Not recorded in `config.json` for {', '.join(CONTROLLERS)}: the folder was written" in markdown
    assert "Replay:" not in markdown and _facts(folder).codes == []
    assert "Not recorded in <code>config.json</code>" in (folder / "report.html").read_text(encoding="utf-8")


def test_a_folder_written_before_the_target_key_reads_k_from_spec_k(tmp_path: Path) -> None:
    """Robust folders written before the rename hold the decay target as ``spec_K``: rendered as a new
    folder is."""
    new, old = write_robust(tmp_path / "new" / "robust"), write_robust(tmp_path / "old" / "robust")
    config = json.loads((old / "config.json").read_text())
    config["spec_K"] = config.pop("target")
    (old / "config.json").write_text(json.dumps(config))
    reports.render_robust(new)
    reports.render_robust(old)
    markdown = (new / "report.md").read_text(encoding="utf-8")
    assert markdown == (old / "report.md").read_text(encoding="utf-8")
    assert "- **specification K**: 2.0 1/s" in markdown


def test_stored_worst_episodes_are_shown_as_stored(tmp_path: Path) -> None:
    folder = write_robust(tmp_path / "robust")
    config = json.loads((folder / "config.json").read_text())
    config["worst_episodes"] = {
        name: {"episode": 1, "vary_value": None, "command": f"bench run --controllers {name} --episode 1"}
        for name in CONTROLLERS
    }
    (folder / "config.json").write_text(json.dumps(config))
    reports.render_robust(folder)
    assert _facts(folder).codes == [f"bench run --controllers {name} --episode 1" for name in CONTROLLERS]
    config["worst_episodes"]["lqr"]["episode"] = 99
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(ReportError, match=r"config\.json: worst_episodes names episode 99 of lqr"):
        reports.render_robust(folder)
    config["worst_episodes"]["lqr"] = {"episode": "one"}
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(ReportError, match=r"config\.json: worst_episodes must map each controller"):
        reports.render_robust(folder)


def test_envelope_is_the_percentiles_of_the_stored_trajectories(
    rendered: tuple[Path, list[Path], Any],
) -> None:
    folder, _, seen = rendered
    trajectories = pd.read_csv(folder / "trajectories.csv.gz")
    assert [env.controller for env in seen["envelope"]] == list(CONTROLLERS)
    for env in seen["envelope"]:
        rows = trajectories[trajectories["controller"] == env.controller]
        assert env.episodes == EPISODES
        assert env.stopped == (1 if env.controller == DIVERGED[0] else 0)
        for k in (0, 5, 25, STEPS - 1):
            at = rows[rows["k"] == k]
            for column, band in (("y", env.y), ("u", env.u), ("r", env.r)):
                values = at[column].dropna().to_numpy()
                assert band[1][k] == pytest.approx(np.median(values), rel=1e-12, abs=1e-15)
                assert band[0][k] == pytest.approx(np.percentile(values, 10), rel=1e-12, abs=1e-15)
                assert band[2][k] == pytest.approx(np.percentile(values, 90), rel=1e-12, abs=1e-15)
            assert env.t[k] == pytest.approx(k * DT)
        # After the stop, the diverged episode no longer counts: 4 of 5 episodes remain.
        if env.controller == DIVERGED[0]:
            late = rows[rows["k"] == DIVERGED[2] + 1]
            assert len(late) == EPISODES - 1


def test_metric_plots_hold_finite_values_and_count_the_undefined(
    rendered: tuple[Path, list[Path], Any],
) -> None:
    folder, _, seen = rendered
    metrics = _read_metrics(folder)
    rows = metrics[metrics["scenario"] == "combined"]
    markdown = (folder / "report.md").read_text(encoding="utf-8")
    assert [samples.metric.column for samples in seen["metric"]] == list(PLOTTED)
    for samples in seen["metric"]:
        column = samples.metric.column
        for name, values, undefined in zip(
            samples.controllers, samples.values, samples.undefined, strict=True
        ):
            stored = rows.loc[rows["controller"] == name, column]
            assert list(values) == list(stored.dropna()) and undefined == stored.isna().sum()
        caption = next(line for line in markdown.splitlines() if f"figures/metric-{column}.png" in line)
        if column == "Ts":  # pid's diverged episode and place's unjudged one have no Ts
            assert "counted, not drawn: 1 of place, 1 of pid." in caption, caption


def test_summary_table_is_summary_csv(rendered: tuple[Path, list[Path], Any]) -> None:
    folder, _, _ = rendered
    summary = pd.read_csv(folder / "summary.csv")
    rows = _facts(folder).tables["summary-table"]
    assert len(rows) == len(summary)
    for row, (_, stored) in zip(rows, summary.iterrows(), strict=True):
        assert row[0][0] == stored["controller"] and row[1][0] == stored["metric"]
        assert [float(key) for _, key in row[2:] if key] == list(stored.iloc[2:].astype(float))


def test_scenario_spec_and_provenance_are_shown(rendered: tuple[Path, list[Path], Any]) -> None:
    folder, _, _ = rendered
    markdown = (folder / "report.md").read_text(encoding="utf-8")
    for text in (
        "**description**: every parameter drawn, noise and a load step",
        "**noise**: std = 0.01; relative = false",
        "**initial**: off",
        "`Ts<=3,SSE<=2`",
        "**specification K**: 2.0 1/s",
        "**episodes per controller**: 5",
        "0123abc",
    ):
        assert text in markdown, text
    assert not re.search(r"\bnan\b", markdown, flags=re.IGNORECASE)


def test_rendering_twice_is_identical(rendered: tuple[Path, list[Path], Any]) -> None:
    folder, written, _ = rendered
    before = {path: path.read_bytes() for path in written}
    reports.render_robust(folder)
    assert {path: path.read_bytes() for path in written} == before


def test_grid_folder_draws_the_summary_against_the_parameter(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = write_robust(tmp_path / "grid", grid=True)
    seen: list[Any] = []
    draw_grid = robust_figures.draw_grid
    monkeypatch.setattr(robust_figures, "draw_grid", lambda p, *a: seen.append(p) or draw_grid(p, *a))
    written = reports.render_robust(folder)
    assert folder / "figures" / "grid.png" in written
    (panels,) = seen
    summary = pd.read_csv(folder / "summary.csv")
    assert [(p.metric, p.statistic) for p in panels] == [
        ("success", "mean"),
        ("IAE", "median"),
        ("Ts", "median"),
    ]
    for panel in panels:
        for name, x, (estimate, low, high) in panel.curves:
            rows = summary[(summary["metric"] == panel.metric) & (summary["controller"] == name)]
            rows = rows.sort_values("vary_value")
            assert list(x) == list(GRID) and list(estimate) == list(rows[panel.statistic])
            assert list(low) == list(rows[f"{panel.statistic}_low"]) and list(high) == list(
                rows[f"{panel.statistic}_high"]
            )
    rows = _facts(folder).tables["success-rate"]
    assert len(rows) == len(CONTROLLERS) * len(GRID) and rows[0][1][0] == "0.5"
    markdown = (folder / "report.md").read_text(encoding="utf-8")
    config = json.loads((folder / "config.json").read_text())
    for name in CONTROLLERS:  # the recorded worst episode at its grid value
        stored = config["worst_episodes"][name]
        line = next(line for line in markdown.splitlines() if line.startswith(f"- **{name}**"))
        assert f"episode {stored['episode']}, seed {SEED}, a = {stored['vary_value']:g};" in line


def _name_methods(folder: Path) -> None:
    """Give the folder's summary.csv the interval column bench robust writes: Wilson for the rates."""
    summary = pd.read_csv(folder / "summary.csv")
    summary["interval"] = np.where(summary["metric"] == "success", "wilson", "bootstrap-percentile")
    summary.to_csv(folder / "summary.csv", index=False)


def test_the_reports_name_the_method_of_the_stored_intervals(tmp_path: Path) -> None:
    """A summary.csv that names its methods is shown with them; one written before the column existed
    (every interval a percentile bootstrap) is shown as that."""
    named = write_robust(tmp_path / "named", grid=True)
    _name_methods(named)
    unnamed = write_robust(tmp_path / "unnamed")
    for folder in (named, unnamed):
        reports.render_robust(folder)
    markdown = (named / "report.md").read_text(encoding="utf-8")
    html = (named / "report.html").read_text(encoding="utf-8")
    assert "| Wilson 95 % interval [%] |" in markdown and ">Wilson 95 % interval [%]</button>" in html
    assert "Rates and their Wilson 95 % intervals are `summary.csv`'s `success` rows" in markdown
    assert "Rates and their Wilson 95 % intervals are summary.csv's success rows" in html
    for text in (markdown, html):
        assert "(percentile bootstrap for the metrics, Wilson for the success rate)" in text
        assert (
            "bands are the 95 % intervals (Wilson for the success rate, percentile bootstrap for the" in text
        )
    rows = _facts(named).tables["summary-table"]
    summary = pd.read_csv(named / "summary.csv")
    assert [row[-1][0] for row in rows] == list(summary["interval"])  # the text column, as stored
    old = (unnamed / "report.md").read_text(encoding="utf-8")
    assert "| percentile bootstrap 95 % interval [%] |" in old and "Wilson" not in old


def test_a_summary_computed_again_says_so_in_the_provenance(tmp_path: Path) -> None:
    folder = write_robust(tmp_path / "robust")
    config = json.loads((folder / "config.json").read_text())
    config["summary_provenance"] = {
        "created": "2030-01-02T03:04:05+00:00",
        "git_revision": "4567def",
        "command": "python -m bench.workflows.resummarise robust",
    }
    (folder / "config.json").write_text(json.dumps(config))
    reports.render_robust(folder)
    markdown = (folder / "report.md").read_text(encoding="utf-8")
    assert (
        "- **summary.csv**: computed again from metrics.csv (created 2030-01-02T03:04:05+00:00, "
        "git_revision 4567def): python -m bench.workflows.resummarise robust\n"
    ) in markdown


@pytest.mark.parametrize(
    ("file", "damage", "message"),
    [
        ("trajectories.csv.gz", "cut", r"trajectories\.csv\.gz: not a complete gzip file"),
        ("metrics.csv", "text in IAE", r"metrics\.csv: not a number in column\(s\) IAE"),
        ("summary.csv", "drop degradation", r"summary\.csv: missing column\(s\) degradation"),
        ("episodes.csv", "missing", r"episodes\.csv: file missing"),
        ("config.json", "drop spec.text", r"config\.json: missing key\(s\) spec\.text"),
        ("trajectories.csv.gz", "text in d", r"trajectories\.csv\.gz: not a number in column\(s\) d"),
    ],
)
def test_a_damaged_file_is_named_and_nothing_is_written(
    tmp_path: Path, file: str, damage: str, message: str
) -> None:
    folder = write_robust(tmp_path / "robust")
    path = folder / file
    if damage == "cut":
        path.write_bytes(path.read_bytes()[:-40])
    elif damage == "text in IAE":
        frame = pd.read_csv(path)
        frame["IAE"] = frame["IAE"].astype(object)
        frame.loc[3, "IAE"] = "big"
        frame.to_csv(path, index=False)
    elif damage == "drop degradation":
        pd.read_csv(path).drop(columns="degradation").to_csv(path, index=False)
    elif damage == "missing":
        path.unlink()
    elif damage == "drop spec.text":
        config = json.loads(path.read_text())
        del config["spec"]["text"]
        path.write_text(json.dumps(config))
    elif damage == "text in d":
        frame = pd.read_csv(path)
        frame["d"] = frame["d"].astype(object)
        frame.loc[2, "d"] = "load"
        path.write_bytes(gzip.compress(frame.to_csv(index=False).encode()))
    with pytest.raises(ReportError, match=message):
        reports.render_robust(folder)
    assert not (folder / "report.md").exists() and not (folder / "figures").exists()


def test_a_real_bench_robust_folder_reports_what_its_files_hold(tmp_path: Path) -> None:
    """``bench robust`` on first_order (place, lqr, 3 episodes of ``combined``): the report's rates are
    summary.csv's, its worst episodes are the rule's, and a replay command reproduces its episode."""
    from bench.cli import main

    out = tmp_path / "robust"
    args = ["robust", "--plant", "first_order", "--controllers", "place,lqr", "--scenario", "combined"]
    assert main([*args, "--episodes", "3", "--out", str(out), "--no-progress"]) == 0
    assert reports.is_robust(out)
    facts = _facts(out)
    summary = pd.read_csv(out / "summary.csv")
    success = summary[summary["metric"] == "success"]
    rows = facts.tables["success-rate"]
    assert [row[0][0] for row in rows] == ["place", "lqr"] == list(success["controller"])
    assert [float(row[1][1] or "nan") for row in rows] == list(success["mean"])
    # The rates' intervals are Wilson's, and the report says so; the metrics' are bootstrapped.
    assert set(success["interval"]) == {"wilson"}
    assert set(summary.loc[summary["metric"] != "success", "interval"]) == {"bootstrap-percentile"}
    assert "| Wilson 95 % interval [%] |" in (out / "report.md").read_text(encoding="utf-8")
    assert all(resource.startswith("data:") for resource in facts.resources)
    assert len(facts.images) == len(PLOTTED) + 2
    config = json.loads((out / "config.json").read_text())
    metrics = _read_metrics(out)
    for name, command in zip(("place", "lqr"), facts.codes, strict=True):
        assert command == config["worst_episodes"][name]["command"]
        assert config["worst_episodes"][name]["episode"] == int(_expected_worst(out, name)["episode"])
    # The replay of place's worst episode gives the very metrics of that episode.
    words = shlex.split(facts.codes[0])
    episode = int(words[words.index("--episode") + 1])
    assert main([*words[1:], "--out", str(tmp_path / "replay"), "--no-progress"]) == 0
    replay = pd.read_csv(tmp_path / "replay" / "metrics.csv")
    stored = metrics[(metrics["controller"] == "place") & (metrics["scenario"] == "combined")]
    stored = stored[stored["episode"] == episode]
    assert list(replay["IAE"]) == list(stored["IAE"]) and list(replay["SSE"]) == list(stored["SSE"])
    # The replayed run folder, with its scenario and episode columns, renders too.
    markdown = (tmp_path / "replay" / "report.md").read_text(encoding="utf-8")
    assert "- **scenario**: combined\n" in markdown and f"- **episode**: {episode}\n" in markdown


NOMINAL_AGENT = "td3@table1-1/population-seed0"
TRAINED_AGENT = "td3@table1-1+combined/population-seed0"


def _td3_design(label: str, scenario: str | None, trainer: str = "population") -> dict[str, Any]:
    """A TD3 design record as ``bench robust`` writes it (the fields the report reads)."""
    return {
        "label": label,
        "agent_hash": "0123456789abcdef" * 4,
        "trainer": trainer,
        "seed": 0,
        "training_steps": 150000,
        "training_scenario": scenario,
    }


def test_shown_names_say_what_each_agent_was_trained_on() -> None:
    from reports.robust_reading import shown_names

    designs = {
        "td3": _td3_design("table1-1/sb3-seed0", None, trainer="sb3"),
        NOMINAL_AGENT: _td3_design("table1-1/population-seed0", None),
        TRAINED_AGENT: _td3_design("table1-1+combined/population-seed0", "combined"),
        "lqr": {"K": [1.2]},
    }
    names = ("td3", NOMINAL_AGENT, TRAINED_AGENT, "lqr", "pid")
    assert shown_names({"designs": designs}, names) == {
        "td3": "td3 (trained: nominal, sb3 seed 0)",
        NOMINAL_AGENT: "td3 (trained: nominal, population seed 0)",
        TRAINED_AGENT: "td3 (trained: combined)",
        "lqr": "lqr",
        "pid": "pid",
    }
    # Two agents alike in trainer and seed keep their full names; a design without the field (a folder
    # written before designs named their training scenario) keeps its own.
    twin = {"td3": designs[NOMINAL_AGENT], NOMINAL_AGENT: designs[NOMINAL_AGENT], "pid": {}}
    assert shown_names({"designs": twin}, ("td3", NOMINAL_AGENT, "pid")) == {
        "td3": "td3",
        NOMINAL_AGENT: NOMINAL_AGENT,
        "pid": "pid",
    }
    assert shown_names({"designs": {"td3": {"label": "x"}}}, ("td3",)) == {"td3": "td3"}
    # Two agents trained under one scenario, of one trainer and seed, told apart by what they observe.
    loaded = {
        f"td3@{kind}": _td3_design(f"{kind}/population-seed0", "load-random") | {"observation": kind}
        for kind in ("integral", "increment")
    }
    assert shown_names({"designs": loaded}, tuple(loaded)) == {
        "td3@integral": "td3 (trained: load-random, integral)",
        "td3@increment": "td3 (trained: load-random, increment)",
    }


def test_nominal_and_scenario_trained_agents_are_told_apart_in_the_report(tmp_path: Path) -> None:
    """The synthetic folder with place and lqr renamed to two TD3 agents: the tables, captions and
    the run's list show what each was trained on, and name the agent behind each."""
    folder = write_robust(tmp_path / "robust")
    rename = {"place": NOMINAL_AGENT, "lqr": TRAINED_AGENT}
    for file in ("metrics.csv", "trajectories.csv.gz", "summary.csv"):
        table = pd.read_csv(folder / file)
        table["controller"] = table["controller"].replace(rename)
        table.to_csv(folder / file, index=False)
    config = json.loads((folder / "config.json").read_text())
    config["controllers"] = {rename.get(k, k): v for k, v in config["controllers"].items()}
    config["worst_episodes"] = {rename.get(k, k): v for k, v in config["worst_episodes"].items()}
    config["designs"] = {
        NOMINAL_AGENT: _td3_design("table1-1/population-seed0", None),
        TRAINED_AGENT: _td3_design("table1-1+combined/population-seed0", "combined"),
    }
    (folder / "config.json").write_text(json.dumps(config))
    reports.render_robust(folder)
    facts = _facts(folder)
    shown = ["td3 (trained: nominal)", "td3 (trained: combined)", "pid"]
    assert [row[0][0] for row in facts.tables["success-rate"]] == shown
    markdown = (folder / "report.md").read_text(encoding="utf-8")
    assert f"- **controllers**: {', '.join(shown)}\n" in markdown
    assert f"- **td3 (trained: combined)**: {TRAINED_AGENT}: agent table1-1+combined/population-seed0" in (
        markdown
    )
    assert "*td3 (trained: nominal): median (line)" in markdown
    assert "- **td3 (trained: combined)**: episode" in markdown  # the worst episodes
    # summary.csv's table and the replay commands keep the stored names.
    assert {row[0][0] for row in facts.tables["summary-table"]} == {NOMINAL_AGENT, TRAINED_AGENT, "pid"}
