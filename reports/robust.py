"""Render a robust folder (``bench robust``) to figures, ``report.md`` and a self-contained ``report.html``.

Like :func:`reports.render` for a run, this reads only the stored files (their schema is in
:mod:`reports.schema`) and recomputes nothing they hold: the success rates, intervals, medians and
degradations are ``summary.csv``'s. What the report adds is presentation: the box plots and envelope
bands over the stored per-episode values, the count of failures and of episodes without a value, the
choice of each controller's worst episode and the ``bench run`` command that replays it.
"""

from __future__ import annotations

from pathlib import Path

from common.atomic import write_atomic
from reports.render import HTML_FILE, MARKDOWN_FILE, _environment
from reports.robust_context import build_robust_report
from reports.robust_figures import draw_robust_figures
from reports.robust_reading import is_robust, read_robust

__all__ = ["is_robust", "render_robust"]


def render_robust(folder: str | Path, title: str | None = None) -> list[Path]:
    """Write the figures and the Markdown and HTML reports of one robust folder, inside it.

    Parameters
    ----------
    folder : str or Path
        A folder written by ``bench robust`` (``config.json`` with ``"kind": "robust"``,
        ``episodes.csv``, ``metrics.csv``, ``trajectories.csv.gz``, ``summary.csv``).
    title : str, optional
        Report title; by default ``"Robustness report: <plant>, <scenario>"``.

    Returns
    -------
    list of Path
        The files written: ``figures/metric-<metric>.png`` per metric of
        :data:`~reports.robust_figures.PLOTTED_METRICS`, ``figures/envelope-<i>-<controller>.png`` per
        controller, ``figures/grid.png`` for a robustness grid, then ``report.md`` and ``report.html``.

    Raises
    ------
    ReportError
        If the folder does not follow the schema (see :func:`reports.robust_reading.read_robust`);
        nothing is written then.

    Notes
    -----
    The report shows the scenario and the specification; the success rate per controller with its
    95 % interval, the judged episodes, the failures and their most common reason, and the change
    against the nominal re-runs; a box plot per metric; the envelope (median and 10–90 % band) of
    output and input per controller; each controller's worst episode with the command that replays
    it; the robustness grid's curves; ``summary.csv`` as a sortable table; the provenance. As for a
    run, ``report.html`` embeds its figures as PNG data URIs, so it is one file that needs no network,
    and every file is replaced atomically after all of them have been rendered in memory.
    """
    robust = read_robust(folder)
    figures = draw_robust_figures(robust)
    report = build_robust_report(robust, figures, title)
    environment = _environment()
    markdown = environment.get_template("robust.md.j2").render(report=report)
    html = environment.get_template("robust.html.j2").render(report=report)
    written = [write_atomic(robust.path / figure.relpath, figure.png) for figure in figures]
    written.append(write_atomic(robust.path / MARKDOWN_FILE, markdown.encode("utf-8")))
    written.append(write_atomic(robust.path / HTML_FILE, html.encode("utf-8")))
    return written
