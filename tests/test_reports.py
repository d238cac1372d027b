"""The reports package on a synthetic run directory whose files are written here, not by the bench."""

from __future__ import annotations

import ast
import base64
import dataclasses
import json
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
        "spec": {"K": 2.0},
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


def test_read_run_gives_a_frozen_tidy_record(tmp_path: Path) -> None:
    run = reports.read_run(write_run(tmp_path / "run"))
    assert run.controllers == ("place", "td3")
    assert run.config["spec"]["K"] == 2.0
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
