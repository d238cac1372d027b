"""The HTML report of a real run, opened from disk in headless Chromium with the network cut off.

Driven by Playwright, with Debian's ``chromium`` (``.ci/run`` installs it) rather than a browser of
Playwright's own, which cannot be downloaded here.
"""

from __future__ import annotations

import base64
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import pytest
from playwright.sync_api import Browser, ConsoleMessage, Error, Page, Request, Route, sync_playwright

from bench.cli import main
from reports.schema import LOAD_METRICS

CHROMIUM = shutil.which("chromium")
# CI runs as root, where Chromium refuses its sandbox; no GPU, no first-run or background traffic.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
]
CONTROLLERS = ("td3", "place", "lqr", "mpc")
A4_PRINTABLE_WIDTH_PX = (210 - 2 * 15) / 25.4 * 96
"""A4 portrait less the print stylesheet's 1.5 cm margins, in CSS pixels (96 per inch)."""
SORTED_COLUMNS = (
    "controller",
    *("Tr", "Tr_10_90", "Ts", "O", "SSE", "CE_abs", "CE_sq", "IAE", "sat_frac"),
    *("step_ms_median", "step_ms_p99", "failed_steps"),
)

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium: apt-get install chromium"),
]


@dataclass
class Visit:
    """A page showing ``report.html`` and everything it did that a self-contained report must not."""

    page: Page
    problems: list[str] = field(default_factory=list)
    """Console errors, uncaught exceptions, failed loads and every request that left the disk."""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("browser") / "run"
    args = ["run", "--plant", "first_order", "--controllers", ",".join(CONTROLLERS), "--out", str(out)]
    assert main([*args, "--no-progress"]) == 0
    return out


@pytest.fixture(scope="module")
def metrics(run_dir: Path) -> pd.DataFrame:
    return pd.read_csv(run_dir / "metrics.csv")


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture
def visit(browser: Browser, run_dir: Path) -> Iterator[Visit]:
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()
    visit = Visit(page)

    def offline(route: Route) -> None:
        if route.request.url.startswith("file:"):
            route.continue_()
        else:
            visit.problems.append(f"network request: {route.request.url}")
            route.abort()

    def console(message: ConsoleMessage) -> None:
        if message.type == "error":
            visit.problems.append(f"console error: {message.text}")

    def page_error(error: Error) -> None:
        visit.problems.append(f"page error: {error}")

    def failed(request: Request) -> None:
        visit.problems.append(f"failed to load: {request.url[:80]} ({request.failure})")

    context.route("**/*", offline)
    page.on("console", console)
    page.on("pageerror", page_error)
    page.on("requestfailed", failed)
    page.goto((run_dir / "report.html").as_uri(), wait_until="load")
    yield visit
    context.close()


def _headers(page: Page) -> list[str]:
    """The metric table's column names, without the units the headers add (``"Tr [s]"`` is ``Tr``)."""
    texts = page.locator("#metrics thead th").all_text_contents()
    return [text.strip().split(" [")[0] for text in texts]


def _controllers(page: Page) -> list[str]:
    return [text.strip() for text in page.locator("#metrics tbody tr > :first-child").all_text_contents()]


def test_every_figure_is_embedded_and_loaded(visit: Visit, run_dir: Path) -> None:
    images = visit.page.evaluate(
        "Array.from(document.images, i => ({src: i.src, complete: i.complete, width: i.naturalWidth}))"
    )
    files = sorted((run_dir / "figures").glob("*.png"))
    assert len(files) == 4  # error, output, input and td3's training curve
    assert len(images) == len(files)
    assert all(image["complete"] and image["width"] > 0 for image in images), images
    prefix = "data:image/png;base64,"
    assert all(image["src"].startswith(prefix) for image in images)
    embedded = sorted(base64.b64decode(image["src"][len(prefix) :]) for image in images)
    assert embedded == sorted(path.read_bytes() for path in files)
    assert visit.problems == []


def test_metric_table_has_one_row_per_controller(visit: Visit, metrics: pd.DataFrame) -> None:
    page = visit.page
    assert _controllers(page) == list(metrics["controller"]) == list(CONTROLLERS)
    columns = _headers(page)
    # The plant, and the scenario and episode a run replays, are shown above the table, not in it; so
    # are the load metrics of a run without a load (empty in every row). The outcome is for programs
    # (bench.core.spec reads it); the table's notes say the same in words.
    hidden = (
        "plant",
        "scenario",
        "episode",
        "outcome",
        *(c for c in LOAD_METRICS if metrics[c].isna().all()),
    )
    assert columns == [c for c in metrics.columns if c not in hidden]
    run = page.locator("#run").inner_text()
    assert "scenario\nnominal" in run.replace("\t", "\n") and "episode\n0" in run.replace("\t", "\n")
    # Each numeric cell sorts by the value stored in metrics.csv, exactly.
    for name in columns[1:-1]:
        index = columns.index(name) + 1
        keys = page.locator(f"#metrics tbody tr > :nth-child({index})").evaluate_all(
            "cells => cells.map(c => c.getAttribute('data-sort'))"
        )
        stored = ["" if pd.isna(v) else v for v in metrics[name]]
        assert [float(k) if k else "" for k in keys] == stored, name
    assert visit.problems == []


@pytest.mark.parametrize("column", SORTED_COLUMNS)
def test_clicking_a_header_sorts_the_table(visit: Visit, metrics: pd.DataFrame, column: str) -> None:
    page = visit.page
    header = page.locator("#metrics thead th").nth(_headers(page).index(column))
    for ascending in (True, False):
        header.locator("button").click()
        assert header.get_attribute("aria-sort") == ("ascending" if ascending else "descending")
        # Stable sorts keep ties in file order; NaN stays last in both directions, as in the report.
        expected = metrics.sort_values(column, ascending=ascending, kind="stable", na_position="last")
        assert _controllers(page) == list(expected["controller"]), (column, ascending)
    assert visit.problems == []


def test_print_layout_fits_the_page_and_keeps_the_figures(visit: Visit) -> None:
    page = visit.page
    width = int(A4_PRINTABLE_WIDTH_PX)
    page.set_viewport_size({"width": width, "height": 1100})
    page.emulate_media(media="print")
    assert page.locator(".hint").is_hidden()  # the print stylesheet is in force
    for image in page.locator("figure img").all():
        box = image.bounding_box()
        assert image.is_visible() and box is not None and box["width"] > 0 and box["height"] > 0
    # Nothing may stick out past the right margin, where the printed page would cut it off.
    widest = page.evaluate(
        "Math.max(...Array.from(document.querySelectorAll('main *'), e => e.getBoundingClientRect().right))"
    )
    assert widest <= width + 0.5
    assert page.pdf(format="A4", print_background=True).startswith(b"%PDF-")
    assert visit.problems == []


def test_shipped_reproduction_report_loads_offline_with_every_table_and_figure(browser: Browser) -> None:
    """``results/reproduction/report.html``: one comparison table per paper table with the rows of
    ``comparison.csv``, every figure of ``figures/`` loaded, no console errors, no network."""
    folder = Path(__file__).resolve().parents[1] / "results" / "reproduction"
    comparison = pd.read_csv(folder / "comparison.csv")
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    problems: list[str] = []

    def offline(route: Route) -> None:
        if not route.request.url.startswith("file:"):
            problems.append(f"network request: {route.request.url}")
            route.abort()
        else:
            route.continue_()

    context.route("**/*", offline)
    page = context.new_page()
    page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(str(e)))
    page.goto((folder / "report.html").as_uri(), wait_until="load")
    images = page.evaluate("Array.from(document.images, i => i.complete && i.naturalWidth > 0)")
    assert len(images) == len(list((folder / "figures").glob("*.png"))) and all(images)
    for table, rows in comparison.groupby("table"):
        entries = page.locator(f"#comparison-{table} tbody tr > th").all_text_contents()
        assert [e.strip() for e in entries] == rows["preset"].tolist()
    page.locator("#comparison-I thead th").nth(2).locator("button").click()  # sort by the paper's value
    paper = [float(v) for v in page.locator("#comparison-I tbody tr > td:nth-of-type(2)").all_text_contents()]
    assert paper == sorted(paper)
    context.close()
    assert problems == []


# -- the robust report (bench robust) ---------------------------------------------------------------------

ROBUST_SORTED = ("n", "mean", "median", "p90", "worst", "degradation")
"""Numeric columns of the robust report's summary table whose sorting is checked."""


@pytest.fixture(scope="module")
def robust_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("browser-robust") / "robust"
    args = ["robust", "--plant", "first_order", "--controllers", "place,lqr", "--scenario", "combined"]
    assert main([*args, "--episodes", "4", "--out", str(out), "--no-progress"]) == 0
    return out


@pytest.fixture
def robust_page(browser: Browser, robust_dir: Path) -> Iterator[Visit]:
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()
    visit = Visit(page)

    def offline(route: Route) -> None:
        if route.request.url.startswith("file:"):
            route.continue_()
        else:
            visit.problems.append(f"network request: {route.request.url}")
            route.abort()

    context.route("**/*", offline)
    page.on("console", lambda m: visit.problems.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: visit.problems.append(str(e)))
    page.on("requestfailed", lambda r: visit.problems.append(f"failed to load: {r.url[:80]}"))
    page.goto((robust_dir / "report.html").as_uri(), wait_until="load")
    yield visit
    context.close()


def _summary_keys(page: Page) -> list[tuple[str, str]]:
    """(controller, metric) of each row of the summary table, in the order shown."""
    cells = page.locator("#summary-table tbody tr").evaluate_all(
        "rows => rows.map(r => [r.cells[0].textContent.trim(), r.cells[1].textContent.trim()])"
    )
    return [(c, m) for c, m in cells]


def test_robust_report_opens_offline_with_every_figure(robust_page: Visit, robust_dir: Path) -> None:
    page = robust_page.page
    images = page.evaluate("Array.from(document.images, i => i.complete && i.naturalWidth > 0)")
    assert len(images) == len(list((robust_dir / "figures").glob("*.png"))) and all(images)
    summary = pd.read_csv(robust_dir / "summary.csv")
    assert _summary_keys(page) == list(zip(summary["controller"], summary["metric"], strict=True))
    rates = page.locator("#success-rate tbody tr > td:nth-of-type(1)").evaluate_all(
        "cells => cells.map(c => parseFloat(c.getAttribute('data-sort')))"
    )
    assert rates == list(summary.loc[summary["metric"] == "success", "mean"])
    assert page.locator("code.replay").count() == 2
    assert robust_page.problems == []


@pytest.mark.parametrize("column", ROBUST_SORTED)
def test_robust_summary_table_sorts_by_a_clicked_column(
    robust_page: Visit, robust_dir: Path, column: str
) -> None:
    page = robust_page.page
    summary = pd.read_csv(robust_dir / "summary.csv")
    headers = [t.strip().split(" ")[0] for t in page.locator("#summary-table thead th").all_text_contents()]
    header = page.locator("#summary-table thead th").nth(headers.index(column))
    for ascending in (True, False):
        header.locator("button").click()
        assert header.get_attribute("aria-sort") == ("ascending" if ascending else "descending")
        expected = summary.sort_values(column, ascending=ascending, kind="stable", na_position="last")
        assert _summary_keys(page) == list(zip(expected["controller"], expected["metric"], strict=True))
    assert robust_page.problems == []
