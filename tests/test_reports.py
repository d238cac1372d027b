"""The reports package on a synthetic run directory whose files are written here, not by the bench."""

from __future__ import annotations

import ast
import base64
import dataclasses
import json
import math
import re
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

import reports
from reports import ReportError

DT = 0.05
STEPS = 60
RATES = {"place": 2.0, "td3": 1.2}
"""Synthetic controllers: the error of each decays as exp(-rate t), rate in 1/s."""
TD3_NOTE = "did not settle within the 2 % band before the end of the run"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FIGURE_LINKS = {"figures/error.png", "figures/output.png", "figures/input.png"}


def _config() -> dict[str, Any]:
    plant = {
        "name": "first_order",
        "state_names": ["x"],
        "input_names": ["u"],
        "output_names": ["x"],
        "u_low": [-1.0],
        "u_high": [1.0],
        "x0": [0.0],
        "y_ref": [1.0],
        "params": {"a": 1.0},
        "dt": DT,
        "update": "euler",
    }
    provenance = {
        "created": "2026-01-02T03:04:05+00:00",
        "git_revision": "0123abc",
        "python": "3.11.7",
        "platform": "Linux-x86_64",
        "threads": 1,
        "seed": 7,
        "packages": {"numpy": "2.4.6", "pandas": "3.1.2"},
        "command": "bench run first_order --controllers place,td3 --set td3.timesteps=1000",
    }
    controllers = {"place": {"poles": None}, "td3": {"timesteps": 1000, "gamma": 0.98}}
    return {
        "plant": plant,
        "target": {"K": 2.0},
        "steps": STEPS,
        "controllers": controllers,
        "provenance": provenance,
    }


def _trajectories() -> pd.DataFrame:
    frames = []
    for name, rate in RATES.items():
        k = np.arange(STEPS)
        t = k * DT
        y = 1.0 - np.exp(-rate * t)
        u_cmd = 3.0 * (1.0 - y)
        status = ["ok"] * STEPS
        if name == "td3":
            status[5] = "fallback: policy returned NaN"
        frame = {"controller": name, "k": k, "t": t, "y": y, "r": 1.0, "e": 1.0 - y}
        frame |= {"u_cmd": u_cmd, "u": np.clip(u_cmd, -1.0, 1.0), "status": status, "step_ms": 0.02, "x_x": y}
        frames.append(pd.DataFrame(frame))
    return pd.concat(frames, ignore_index=True)


def _metrics() -> pd.DataFrame:
    common = {"plant": "first_order", "O": 0.0, "SSE": 0.25, "step_ms_p99": 0.0456}
    place = {"controller": "place", "Tr": 1.1513, "Tr_10_90": 1.0986, "Ts": 1.956, "CE_abs": 1.234567}
    place |= {"CE_sq": 0.9876, "IAE": 0.4988, "sat_frac": 0.25, "step_ms_median": 0.0123}
    place |= {"failed_steps": 0, "notes": ""}
    td3 = {"controller": "td3", "Tr": 1.9188, "Tr_10_90": 1.831, "Ts": float("nan"), "CE_abs": 2.5}
    td3 |= {"CE_sq": 1.75, "IAE": 0.8313, "sat_frac": 0.4, "step_ms_median": 0.5, "failed_steps": 1}
    td3 |= {"notes": TD3_NOTE}
    return pd.DataFrame([common | place, common | td3])


def write_run(directory: Path, metrics: pd.DataFrame | None = None) -> Path:
    """Write a complete synthetic run into ``directory`` and return it."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "config.json").write_text(json.dumps(_config(), indent=2), encoding="utf-8")
    (_metrics() if metrics is None else metrics).to_csv(directory / "metrics.csv", index=False)
    _trajectories().to_csv(directory / "trajectories.csv", index=False)
    return directory


class _HTMLFacts(HTMLParser):
    """Collects what the tests check of report.html: resource attributes and metric-table rows."""

    def __init__(self) -> None:
        super().__init__()
        self.resources: list[str] = []
        self.images: list[str] = []
        self.metric_rows: list[list[str]] = []
        self._in_metrics = self._in_body = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = dict(attrs)
        self.resources += [v or "" for k, v in attrs if k in ("src", "href")]
        if tag == "img":
            self.images.append(values.get("src") or "")
        if tag == "table":
            self._in_metrics = values.get("id") == "metrics"
        elif tag == "tbody" and self._in_metrics:
            self._in_body = True
        elif tag == "tr" and self._in_body:
            self.metric_rows.append([])

    def handle_endtag(self, tag: str) -> None:
        if tag == "tbody":
            self._in_body = False
        elif tag == "table":
            self._in_metrics = False

    def handle_data(self, data: str) -> None:
        if self._in_body and data.strip():
            self.metric_rows[-1].append(data.strip())


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    run_dir = write_run(tmp_path_factory.mktemp("run"))
    return run_dir, reports.render(run_dir, title="Synthetic first-order run")


def _md_row(markdown: str, controller: str) -> str:
    return next(line for line in markdown.splitlines() if line.startswith(f"| {controller} |"))


def test_render_writes_every_file(rendered: tuple[Path, list[Path]]) -> None:
    run_dir, written = rendered
    names = ["figures/error.png", "figures/output.png", "figures/input.png", "report.md", "report.html"]
    assert written == [run_dir / name for name in names]
    assert all(path.is_file() and path.stat().st_size > 0 for path in written)
    assert not list(run_dir.rglob("*.tmp")), "atomic writes left temporary files behind"


def test_markdown_has_formatted_metrics_and_dash_for_nan(rendered: tuple[Path, list[Path]]) -> None:
    run_dir, _ = rendered
    markdown = (run_dir / "report.md").read_text(encoding="utf-8")
    assert markdown.startswith("# Synthetic first-order run\n")
    assert "| Tr [s] |" in markdown and "| O [%] |" in markdown and "| step_ms_median [ms] |" in markdown
    place = [cell.strip() for cell in _md_row(markdown, "place").strip("|").split("|")]
    assert place == [
        *("place", "1.151", "1.099", "1.956", "0.00", "0.25", "1.235", "0.9876", "0.4988"),
        *("0.250", "0.0123", "0.0456", "0", ""),
    ]
    td3 = [cell.strip() for cell in _md_row(markdown, "td3").strip("|").split("|")]
    assert td3[3] == "—" and td3[-1] == TD3_NOTE
    assert not re.search(r"\bnan\b", markdown, flags=re.IGNORECASE)
    for text in ("first_order", "**specification K**: 2.0 1/s", "60 (3 s)", "x = 0.0", "0123abc"):
        assert text in markdown


def test_markdown_figure_links_resolve(rendered: tuple[Path, list[Path]]) -> None:
    run_dir, _ = rendered
    markdown = (run_dir / "report.md").read_text(encoding="utf-8")
    links = re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", markdown)
    assert set(links) == FIGURE_LINKS and len(links) == 3
    for link in links:
        assert (run_dir / link).read_bytes().startswith(PNG_SIGNATURE)


def test_html_is_self_contained_with_three_png_images(rendered: tuple[Path, list[Path]]) -> None:
    run_dir, _ = rendered
    html = (run_dir / "report.html").read_text(encoding="utf-8")
    assert "http://" not in html and "https://" not in html
    facts = _HTMLFacts()
    facts.feed(html)
    assert all(resource.startswith("data:") for resource in facts.resources)
    assert len(facts.images) == 3
    prefix = "data:image/png;base64,"
    for src in facts.images:
        assert src.startswith(prefix)
        assert base64.b64decode(src[len(prefix) :], validate=True).startswith(PNG_SIGNATURE)
    assert [row[0] for row in facts.metric_rows] == ["place", "td3"]
    assert "—" in facts.metric_rows[1] and TD3_NOTE in facts.metric_rows[1]
    assert "<script>" in html and "@media print" in html


def test_rendering_twice_is_identical(rendered: tuple[Path, list[Path]]) -> None:
    run_dir, _ = rendered
    before = {name: (run_dir / name).read_bytes() for name in ("report.md", "report.html")}
    reports.render(run_dir, title="Synthetic first-order run")
    assert {name: (run_dir / name).read_bytes() for name in before} == before


def test_missing_metric_column_is_named(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run", metrics=_metrics().drop(columns=["IAE"]))
    with pytest.raises(ReportError, match=r"metrics\.csv: missing column\(s\) IAE;"):
        reports.render(run_dir)
    assert not (run_dir / "report.md").exists()


@pytest.mark.parametrize("name", ["config.json", "metrics.csv", "trajectories.csv"])
def test_missing_file_is_named(tmp_path: Path, name: str) -> None:
    run_dir = write_run(tmp_path / "run")
    (run_dir / name).unlink()
    with pytest.raises(ReportError, match=rf"{re.escape(name)}: file missing"):
        reports.read_run(run_dir)


def test_missing_config_key_and_multi_output_plant_are_rejected(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run")
    config = _config()
    del config["plant"]["dt"], config["provenance"]["seed"]
    (run_dir / "config.json").write_text(json.dumps(config), encoding="utf-8")
    with pytest.raises(ReportError, match=r"missing key\(s\) plant\.dt, provenance\.seed"):
        reports.read_run(run_dir)
    config = _config()
    config["plant"] |= {"output_names": ["x", "v"], "y_ref": [1.0, 0.0]}
    (run_dir / "config.json").write_text(json.dumps(config), encoding="utf-8")
    with pytest.raises(ReportError, match="one input and one output"):
        reports.read_run(run_dir)


def test_a_folder_written_before_the_target_key_reads_its_decay_target_from_spec(tmp_path: Path) -> None:
    """Run folders written before the rename hold the decay target as ``spec`` ({"K": ...}): read as
    ``target``, and rendered as a new folder is."""
    new, old = write_run(tmp_path / "new" / "run"), write_run(tmp_path / "old" / "run")
    config = json.loads((old / "config.json").read_text())
    config["spec"] = config.pop("target")
    (old / "config.json").write_text(json.dumps(config), encoding="utf-8")
    assert reports.read_run(old).config["target"] == {"K": 2.0}
    reports.render(new)
    reports.render(old)
    assert (new / "report.md").read_text() == (old / "report.md").read_text()


def test_read_run_gives_a_frozen_tidy_record(tmp_path: Path) -> None:
    run = reports.read_run(write_run(tmp_path / "run"))
    assert run.controllers == ("place", "td3")
    assert run.config["target"]["K"] == 2.0
    assert np.isnan(run.metrics.loc[1, "Ts"]) and run.metrics.loc[0, "notes"] == ""
    assert len(run.trajectory("td3")) == STEPS and run.trajectory("td3")["k"].is_monotonic_increasing
    with pytest.raises(dataclasses.FrozenInstanceError):
        run.path = tmp_path  # type: ignore[misc]


def test_reports_imports_nothing_from_the_other_packages() -> None:
    package = Path(reports.__file__).parent
    imported: set[str] = set()
    for module in package.glob("*.py"):
        for node in ast.walk(ast.parse(module.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                imported |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                imported.add(node.module.split(".")[0])
    assert not imported & {"bench", "plants", "controllers"}


def test_stored_training_curves_add_a_training_figure(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run")
    episodes = np.arange(1, 21)
    curve = pd.DataFrame(
        {"controller": "td3", "episode": episodes, "steps": episodes * 1000, "return": -100.0 / episodes}
    )
    curve.to_csv(run_dir / "training_curves.csv", index=False)
    written = reports.render(run_dir)
    assert run_dir / "figures" / "training.png" in written
    facts = _HTMLFacts()
    facts.feed((run_dir / "report.html").read_text(encoding="utf-8"))
    assert len(facts.images) == 4
    assert "figures/training.png" in (run_dir / "report.md").read_text(encoding="utf-8")
    curve.drop(columns="return").to_csv(run_dir / "training_curves.csv", index=False)
    with pytest.raises(ReportError, match="return"):
        reports.render(run_dir)


# -- figures from extreme but finite data (and from the record of a diverged episode) ----------------

BIG = 1.7e308
"""Near the float maximum (1.797e308): the range of two such values overflows."""


def _extreme(trajectories: pd.DataFrame, case: str) -> pd.DataFrame:
    """``trajectories`` with the place rows changed as ``case`` says."""
    frame = trajectories.copy()
    place = frame["controller"] == "place"
    if case == "near the float maximum":
        frame.loc[place, ["y", "e", "u_cmd", "u", "x_x"]] = [BIG, -BIG, -BIG, BIG, BIG]
        frame.loc[place & (frame["k"] % 2 == 0), ["y", "u"]] = [-BIG, -BIG]
        frame["t"] = frame["k"] * 2.9e306  # times up to 1.7e308
    elif case == "flat":
        frame[["y", "e", "u_cmd", "u", "r", "x_x"]] = 0.0
    elif case == "flat and tiny":
        frame[["y", "e", "u_cmd", "u", "r", "x_x"]] = 1e-320
    elif case == "all NaN after a divergence":
        frame.loc[place, ["y", "e", "u_cmd", "u", "x_x", "step_ms"]] = np.nan
    elif case == "one sample":  # a controller stopped at its first sample: the state, no input
        frame = frame[~place | (frame["k"] == 0)].copy()
        frame.loc[place, ["u_cmd", "u"]] = np.nan
        frame.loc[place, "status"] = "stopped: controller returned the non-finite command [nan]"
    return frame


@pytest.mark.parametrize(
    "case", ["near the float maximum", "flat", "flat and tiny", "all NaN after a divergence", "one sample"]
)
@pytest.mark.parametrize("bounds", [(-1.0, 1.0), (-1e308, 1e308), (-BIG, BIG), (-1e-300, 1e-300)])
def test_figures_are_drawn_from_any_finite_data(
    tmp_path: Path, case: str, bounds: tuple[float, float]
) -> None:
    run_dir = write_run(tmp_path / "run")
    config = _config()
    config["plant"] |= {"u_low": [bounds[0]], "u_high": [bounds[1]]}
    (run_dir / "config.json").write_text(json.dumps(config), encoding="utf-8")
    _extreme(_trajectories(), case).to_csv(run_dir / "trajectories.csv", index=False)
    written = reports.render(run_dir)
    pngs = [path for path in written if path.suffix == ".png"]
    assert len(pngs) == 3 and all(path.read_bytes().startswith(PNG_SIGNATURE) for path in pngs)


def _input_caption(run_dir: Path) -> str:
    markdown = (run_dir / "report.md").read_text(encoding="utf-8")
    return next(line for line in markdown.splitlines() if "figures/input.png" in line)


@pytest.mark.parametrize(
    ("bounds", "drawn"), [((-1.0, 1.0), True), ((-1e308, 1e308), False), ((-1e9, 1e9), False)]
)
def test_input_bounds_far_outside_the_inputs_are_named_not_drawn(
    tmp_path: Path, bounds: tuple[float, float], drawn: bool
) -> None:
    run_dir = write_run(tmp_path / "run")
    config = _config()
    config["plant"] |= {"u_low": [bounds[0]], "u_high": [bounds[1]]}
    (run_dir / "config.json").write_text(json.dumps(config), encoding="utf-8")
    reports.render(run_dir)
    caption = _input_caption(run_dir)
    assert ("and the input bounds." in caption) is drawn
    assert (f"The input bounds [{bounds[0]:.3g}, {bounds[1]:.3g}] lie far outside" in caption) is not drawn


def test_views_of_extreme_data_are_finite_and_drawn_in_a_power_of_ten() -> None:
    from reports.figures import _bounds_drawn, _view

    view = _view(np.array([-BIG, BIG, np.nan, np.inf]))
    assert math.isfinite(view.low) and math.isfinite(view.high) and view.low < -BIG and view.high > BIG
    assert view.unit == 1e308 and view.label("u") == "u (× 1e+308)"
    assert np.isfinite(view.draw(np.array([-BIG, BIG]))).all()
    assert _view(np.array([5.0, 5.0])) == _view(np.array([5.0])) and _view(np.array([5.0])).low < 5.0
    assert _view(np.array([np.nan])).low == -1.0 and _view(np.array([np.nan])).high == 1.0
    assert not _bounds_drawn(-1e308, 1e308, np.array([0.5]))  # their range overflows
    assert _bounds_drawn(-1.0, 1.0, np.array([0.0, 0.0])) and _bounds_drawn(-1.0, 1.0, np.array([np.nan]))


@pytest.mark.parametrize(
    "settings",
    [
        ["--set", "plant.u_low=-1e308", "--set", "plant.u_high=1e308"],
        ["--set", "plant.u_low=-1.7e308", "--set", "plant.u_high=1.7e308", "--set", "K=1e300"],
        ["--set", "plant.x0=1e150"],
        ["--set", "plant.dt=10", "--steps", "300"],
        ["--set", "plant.x0=0", "--set", "plant.y_ref=0"],
    ],
)
def test_bench_run_renders_reports_of_extreme_runs(tmp_path: Path, settings: list[str]) -> None:
    from bench.cli import main

    out = tmp_path / "run"
    args = ["run", "--plant", "first_order", "--controllers", "place,lqr", *settings]
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    assert {"report.md", "report.html"} <= {path.name for path in out.iterdir()}
    assert (out / "figures" / "input.png").read_bytes().startswith(PNG_SIGNATURE)
    for name in ("metrics.csv", "trajectories.csv"):
        assert "inf" not in (out / name).read_text(encoding="utf-8").lower()


# -- run folders of newer runs: the scenario, the episode, the measured state and the load ----------------


def _with_scenario_columns(run_dir: Path, load: float) -> pd.DataFrame:
    """Add what ``bench run --scenario`` writes: ``scenario`` and ``episode`` in metrics.csv, ``xm_x``
    and ``d`` (a load step of ``load`` from t = 1 s) in trajectories.csv; returns the trajectories."""
    metrics = _metrics()
    metrics.insert(2, "scenario", "load-step")
    metrics.insert(3, "episode", 3)
    metrics.to_csv(run_dir / "metrics.csv", index=False)
    trajectories = _trajectories()
    trajectories["xm_x"] = trajectories["x_x"] + 0.01
    trajectories["d"] = np.where(trajectories["t"] >= 1.0, load, 0.0)
    trajectories.to_csv(run_dir / "trajectories.csv", index=False)
    return trajectories


def test_new_run_columns_are_read_and_shown(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run")
    trajectories = _with_scenario_columns(run_dir, load=0.3)
    run = reports.read_run(run_dir)
    assert list(run.metrics["scenario"]) == ["load-step"] * 2 and list(run.metrics["episode"]) == [3.0, 3.0]
    assert np.array_equal(run.trajectories["d"].to_numpy(), trajectories["d"].to_numpy())
    assert np.array_equal(run.trajectories["xm_x"].to_numpy(), trajectories["xm_x"].to_numpy())
    reports.render(run_dir)
    markdown = (run_dir / "report.md").read_text(encoding="utf-8")
    assert "- **scenario**: load-step\n" in markdown and "- **episode**: 3\n" in markdown
    assert "the load disturbance d (dotted)" in _input_caption(run_dir)


def test_a_run_without_load_or_new_columns_draws_no_load(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run")
    _with_scenario_columns(run_dir, load=0.0)
    reports.render(run_dir)
    assert "load disturbance" not in _input_caption(run_dir)
    old = write_run(tmp_path / "old")  # a folder from before scenarios: no scenario, episode, xm_x or d
    reports.render(old)
    markdown = (old / "report.md").read_text(encoding="utf-8")
    assert "**scenario**" not in markdown and "load disturbance" not in _input_caption(old)


def test_a_non_number_in_a_new_column_is_named(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run")
    trajectories = _with_scenario_columns(run_dir, load=0.3)
    trajectories["d"] = trajectories["d"].astype(object)
    trajectories.loc[4, "d"] = "load"
    trajectories.to_csv(run_dir / "trajectories.csv", index=False)
    with pytest.raises(ReportError, match=r"trajectories\.csv: not a number in column\(s\) d"):
        reports.render(run_dir)


def test_the_drawn_episode_of_a_scenario_run_is_shown(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run")
    config = _config()
    config["episode_drawn"] = {
        "episode": 3,
        "seed": 7,
        "params": {"a": 1.3},
        "x0": [0.25],
        "reference": [0.8],
    }
    (run_dir / "config.json").write_text(json.dumps(config), encoding="utf-8")
    reports.render(run_dir)
    markdown = (run_dir / "report.md").read_text(encoding="utf-8")
    for text in ("**episode seed**: 7", "**simulated plant (truth)**: a = 1.3", "**episode x0**: 0.25"):
        assert text in markdown
    assert "**episode reference**: 0.8" in markdown
