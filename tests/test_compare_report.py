"""The comparison report (``reports.render_comparison``), rendered by a real tiny comparison (place and
lqr, four trials each): its verdict table is ``verdicts.csv``'s, every default is named "default (from
K = ...)", its Pareto fronts are the non-dominated feasible trials, a missing or damaged file is
refused by name, and the HTML opens offline with every figure loaded."""

from __future__ import annotations

import base64
import json
import math
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest
from playwright.sync_api import Route, sync_playwright

import reports
from bench.cli import main
from bench.tune.comparison import compare
from reports.compare_figures import fronts
from reports.compare_reading import read_comparison

SPEC = "Tr<=0.5,SSE<=2"
CONTROLLERS = ("place", "lqr")
CHROMIUM = shutil.which("chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
]
METRICS = ("Tr", "Ts", "O", "SSE", "CE_abs", "IAE", "sat_frac")
"""verdicts.csv's metric columns, in the verdict table's order (after design and the two verdicts)."""


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("compare") / "cmp"
    compare("first_order", SPEC, ",".join(CONTROLLERS), budget=4, batch=2, out=out)
    return out


class _Rows(HTMLParser):
    """The rows of ``table#<id>``: per row its class, controller, and cells as (text, data-value)."""

    def __init__(self, table: str) -> None:
        super().__init__()
        self.table, self.inside, self.cell = table, False, False
        self.rows: list[dict] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        found = dict(attrs)
        if tag == "table":
            self.inside = found.get("id") == self.table
        elif self.inside and tag == "tr" and found.get("data-controller"):
            self.rows.append({"kind": found["class"], "controller": found["data-controller"], "cells": []})
        elif self.inside and self.rows and tag in ("td", "th"):
            self.rows[-1]["cells"].append(["", found.get("data-value")])
            self.cell = True
        elif self.inside and self.cell and tag == "br":
            self.rows[-1]["cells"][-1][0] += "\n"

    def handle_endtag(self, tag: str) -> None:
        if tag == "table":
            self.inside = False
        elif tag in ("td", "th"):
            self.cell = False

    def handle_data(self, data: str) -> None:
        if self.inside and self.cell and self.rows:
            self.rows[-1]["cells"][-1][0] += data


def _table(folder: Path) -> list[dict]:
    parser = _Rows("verdicts")
    parser.feed((folder / "report.html").read_text())
    return parser.rows


def _same(shown: str | None, stored: float) -> bool:
    """A cell's exact stored value (``data-value``) is the CSV's number; an empty one is NaN."""
    if not shown:
        return math.isnan(stored)
    return float(shown) == stored


def test_the_comparison_renders_its_report_and_bench_report_renders_it_again(folder: Path) -> None:
    for name in ("report.md", "report.html", "figures/fronts.png", "figures/response-output.png"):
        assert (folder / name).is_file(), name  # written by finish_comparison
    assert reports.is_comparison(folder) and reports.is_tune(folder)  # a comparison holds tune.json
    before = (folder / "report.md").read_text()
    assert main(["report", str(folder)]) == 0
    assert (folder / "report.md").read_text() == before
    assert before.startswith(f"# Comparison: first_order, {SPEC.replace('<', '&lt;')}")
    data = json.loads((folder / "comparison.json").read_text())
    assert (data["budget"], data["batch"]) == (4, 2)
    assert "4 trials per controller, asked in batches of 2" in before
    assert "the same judge: one run of 1000 samples" in before


def test_the_verdict_table_holds_verdicts_csv(folder: Path) -> None:
    verdicts = pd.read_csv(folder / "verdicts.csv")
    rows = _table(folder)
    tuned = [r for r in rows if r["kind"] == "tuned"]
    assert [r["controller"] for r in tuned] == list(verdicts["controller"]) == list(CONTROLLERS)
    assert [r["kind"] for r in rows] == ["tuned", "default"] * len(CONTROLLERS)
    for row, stored in zip(tuned, verdicts.to_dict("records"), strict=True):
        cells = row["cells"]
        name, parameters = cells[0][0].split("\n")
        assert name.startswith(f"{stored['controller']}, tuned (trial ")
        assert parameters == stored["parameters"]
        assert cells[1][0] == ("yes" if stored["met_tuning"] else "no")
        assert cells[2][0] == stored["heldout"] == "none (deterministic)"  # a nominal classical design
        values = [c[1] for c in cells[3:]]
        columns = [*METRICS, "trials", "feasible", "tune_wall_s", "tune_cpu_s"]
        assert len(values) == len(columns)
        for column, value in zip(columns, values, strict=True):
            assert _same(value, float(stored[column])), (stored["controller"], column, value)


def test_every_default_is_named_default_from_k_beside_its_winner(folder: Path) -> None:
    K = json.loads((folder / "comparison.json").read_text())["K"]
    verdicts = pd.read_csv(folder / "verdicts.csv").set_index("controller")
    defaults = [r for r in _table(folder) if r["kind"] == "default"]
    for row in defaults:
        name = row["controller"]
        design = row["cells"][0][0].split("\n")[0]
        assert design == f"{name}, default (from K = {K:g})"
        assert row["cells"][1][0] == ("yes" if verdicts.at[name, "default_met"] else "no")
        assert _same(row["cells"][3 + METRICS.index("CE_abs")][1], float(verdicts.at[name, "default_CE_abs"]))
    markdown = (folder / "report.md").read_text()
    for name in CONTROLLERS:
        assert f"| {name}, default (from K = {K:g}) |" in markdown
        assert f"| {name} |" not in markdown  # a design is never shown as its bare family name


def _non_dominated(trials: pd.DataFrame) -> set[int]:
    """Brute force: the feasible completed trials no other feasible one is at least as good as in both
    Tr and CE_abs and better in one."""
    done = trials[(trials["state"] == "COMPLETE") & (trials["feasible"].astype(str) == "True")]
    done = done[done["Tr"].notna() & done["CE_abs"].notna()]
    points = list(zip(done["number"], done["Tr"], done["CE_abs"], strict=True))
    return {
        n for n, tr, ce in points if not any(t <= tr and c <= ce and (t < tr or c < ce) for _, t, c in points)
    }


def test_the_pareto_fronts_are_the_non_dominated_feasible_trials(folder: Path) -> None:
    markdown = (folder / "report.md").read_text()
    drawn = {f.controller: f for f in fronts(read_comparison(folder))}
    for name in CONTROLLERS:
        expected = _non_dominated(pd.read_csv(folder / name / "trials.csv"))
        assert expected  # the default designs meet this spec: there is a front to check
        assert set(drawn[name].front) == expected
        line = next(line for line in markdown.splitlines() if line.startswith(f"- **{name}**: trials "))
        assert {int(n) for n in re.findall(r"(\d+) \(Tr ", line)} == expected
        assert drawn[name].winner == json.loads((folder / name / "best.json").read_text())["trial"]


def test_refused_trials_are_left_out_of_the_front_and_counted(folder: Path, tmp_path: Path) -> None:
    copy = tmp_path / "cmp"
    shutil.copytree(folder, copy)
    trials = pd.read_csv(copy / "place" / "trials.csv", keep_default_na=False)
    best = json.loads((copy / "place" / "best.json").read_text())["trial"]
    refused = int(trials.loc[trials["number"] != best, "number"].iloc[0])
    trials.loc[trials["number"] == refused, "refused"] = "repeated pole"
    trials.to_csv(copy / "place" / "trials.csv", index=False)
    panel = next(f for f in fronts(read_comparison(copy)) if f.controller == "place")
    assert panel.refused == 1 and refused not in set(panel.drawn["number"])
    assert panel.completed == len(trials)


@pytest.mark.parametrize("damage", ["missing", "cut"])
def test_a_missing_or_damaged_verdicts_csv_is_refused_by_name(
    folder: Path, tmp_path: Path, damage: str
) -> None:
    copy = tmp_path / "cmp"
    shutil.copytree(folder, copy)
    (copy / "report.html").unlink()
    text = (copy / "verdicts.csv").read_text()
    if damage == "missing":
        (copy / "verdicts.csv").unlink()
    else:
        (copy / "verdicts.csv").write_text(text[: len(text) - 5])
    with pytest.raises(reports.ReportError, match=r"verdicts\.csv"):
        reports.render_comparison(copy)
    assert not (copy / "report.html").exists()
    assert reports.is_comparison(copy)  # still told what a comparison needs, not a TD3 tune


def test_a_missing_trials_csv_or_default_run_is_refused_by_name(folder: Path, tmp_path: Path) -> None:
    copy = tmp_path / "cmp"
    shutil.copytree(folder, copy)
    (copy / "lqr" / "trials.csv").unlink()
    with pytest.raises(reports.ReportError, match=r"lqr/trials\.csv: file missing"):
        reports.render_comparison(copy)
    shutil.copy(folder / "lqr" / "trials.csv", copy / "lqr" / "trials.csv")
    shutil.rmtree(copy / "default-run")
    with pytest.raises(reports.ReportError, match=r"default-run: folder missing"):
        reports.render_comparison(copy)


def test_the_html_is_self_contained(folder: Path) -> None:
    html = (folder / "report.html").read_text()
    links = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)""", html)
    assert links and all(link.startswith("data:") for link in links)
    embedded = sorted(base64.b64decode(link.split(",", 1)[1]) for link in links)
    assert embedded == sorted(p.read_bytes() for p in (folder / "figures").glob("*.png"))


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium: apt-get install chromium")
def test_the_html_opens_offline_with_every_image_loaded(folder: Path) -> None:
    problems: list[str] = []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        context = browser.new_context(viewport={"width": 1280, "height": 900})

        def offline(route: Route) -> None:
            if route.request.url.startswith("file:"):
                route.continue_()
            else:
                problems.append(f"network request: {route.request.url}")
                route.abort()

        context.route("**/*", offline)
        page = context.new_page()
        page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: problems.append(str(e)))
        page.on("requestfailed", lambda r: problems.append(f"failed to load: {r.url[:80]}"))
        page.goto((folder / "report.html").as_uri(), wait_until="load")
        images = page.evaluate("Array.from(document.images, i => i.complete && i.naturalWidth > 0)")
        rows = page.locator("#verdicts tbody tr").count()
        context.close()
        browser.close()
    assert len(images) == len(list((folder / "figures").glob("*.png"))) == 3 and all(images)
    assert rows == 2 * len(CONTROLLERS)
    assert problems == []
