"""Render a run directory's stored results to figures, ``report.md`` and a self-contained ``report.html``."""

from __future__ import annotations

import functools
from pathlib import Path

import jinja2

from common.atomic import write_atomic
from reports.context import build_report
from reports.figures import draw_figures
from reports.filters import FILTERS
from reports.reading import read_run

MARKDOWN_FILE = "report.md"
HTML_FILE = "report.html"


def render(run_dir: str | Path, *, title: str | None = None) -> list[Path]:
    """Write the figures and the Markdown and HTML reports of one run, inside its directory.

    Parameters
    ----------
    run_dir : str or Path
        Run directory with ``config.json``, ``metrics.csv`` and ``trajectories.csv`` in the schema of
        :mod:`reports.schema`.
    title : str, optional
        Report title; by default ``"Benchmark report: <plant name>"``.

    Returns
    -------
    list of Path
        The files written: ``figures/error.png``, ``figures/output.png``, ``figures/input.png``,
        ``report.md`` and ``report.html``, in that order, each inside ``run_dir``.

    Raises
    ------
    ReportError
        If the run directory does not follow the schema (see :func:`reports.read_run`); nothing is
        written then.

    Notes
    -----
    Everything shown is read from the stored files; no metric is recomputed, and a metric stored as
    NaN prints as "—" beside its row's notes. The output depends only on those files (the only time
    in it is the ``created`` time of ``config.json``), so rendering twice gives identical reports.

    Only single-input single-output runs are supported, as the trajectory schema holds one output
    and one input column. ``report.md`` links the figures relatively; ``report.html`` embeds them as
    PNG data URIs with inline CSS (including a print stylesheet) and a small script that sorts a table
    by the clicked column, so it is one file that needs no network. Every file is replaced atomically
    (written beside its target, then renamed over it), after all of them have been rendered in memory.
    """
    run = read_run(run_dir)
    figures = draw_figures(run)
    report = build_report(run, figures, title)
    environment = _environment()
    markdown = environment.get_template("report.md.j2").render(report=report)
    html = environment.get_template("report.html.j2").render(report=report)
    written = [write_atomic(run.path / figure.relpath, figure.png) for figure in figures]
    written.append(write_atomic(run.path / MARKDOWN_FILE, markdown.encode("utf-8")))
    written.append(write_atomic(run.path / HTML_FILE, html.encode("utf-8")))
    return written


@functools.cache
def _environment() -> jinja2.Environment:
    environment = jinja2.Environment(
        loader=jinja2.PackageLoader("reports", "templates"),
        autoescape=jinja2.select_autoescape(enabled_extensions=("html.j2",), default_for_string=True),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    environment.filters.update(FILTERS)
    return environment
