"""Markdown and self-contained HTML reports rendered only from a run's stored result files.

The package is a pure function of the files in a run directory (``config.json``, ``metrics.csv``,
``trajectories.csv``; their schema is documented in :mod:`reports.schema`). It recomputes nothing and
imports nothing from ``bench``, ``plants`` or ``controllers``, so the command line can call it
without an import cycle.

>>> import reports
>>> run = reports.read_run("runs/example")  # doctest: +SKIP
>>> reports.render("runs/example", title="Pendulum swing-up")  # doctest: +SKIP
[PosixPath('runs/example/figures/error.png'), ..., PosixPath('runs/example/report.html')]

Only single-input single-output runs are supported: the trajectory schema has one output column
``y`` and one input column ``u``, and :func:`read_run` rejects a configuration with more.
"""

from reports.errors import ReportError
from reports.reading import Run, read_run
from reports.render import render
from reports.reproduction import is_reproduction, render_reproduction

__all__ = ["ReportError", "Run", "is_reproduction", "read_run", "render", "render_reproduction"]
