"""Markdown and self-contained HTML reports rendered only from stored result files.

The package is a pure function of the files in a folder: a run directory (``config.json``,
``metrics.csv``, ``trajectories.csv``), a robust folder (``bench robust``: ``config.json`` with
``"kind": "robust"``, ``episodes.csv``, ``metrics.csv``, ``trajectories.csv.gz``, ``summary.csv``),
a tune folder (``bench tune``: ``tune.json``, ``trials.csv``, ``best.json``, ``importances.csv``,
``best-run/``), a comparison folder (``bench tune --controllers``: ``tune.json`` with a
``"comparison"`` key, ``verdicts.csv``, ``comparison.json``, one tune folder per controller,
``best-run/``, ``default-run/``; :mod:`reports.compare_reading`) or a reproduction folder; the
schemas are documented in :mod:`reports.schema` and the readers' modules. It recomputes nothing and
imports nothing from ``bench``, ``plants`` or ``controllers``, so the command line can call it without
an import cycle.

>>> import reports
>>> run = reports.read_run("runs/example")  # doctest: +SKIP
>>> reports.render("runs/example", title="Pendulum swing-up")  # doctest: +SKIP
[PosixPath('runs/example/figures/error.png'), ..., PosixPath('runs/example/report.html')]
>>> reports.is_robust("runs/robust-example")  # doctest: +SKIP
True
>>> reports.render_robust("runs/robust-example")  # doctest: +SKIP
[PosixPath('runs/robust-example/figures/metric-Tr.png'), ..., PosixPath('runs/robust-example/report.html')]

Only single-input single-output runs are supported: the trajectory schema has one output column
``y`` and one input column ``u``, and :func:`read_run` rejects a configuration with more.
"""

from reports.compare import is_comparison, render_comparison
from reports.compare_reading import Comparison, read_comparison
from reports.errors import ReportError
from reports.reading import Run, read_run
from reports.render import render
from reports.reproduction import is_reproduction, render_reproduction
from reports.robust import is_robust, render_robust
from reports.robust_reading import Robust, read_robust
from reports.tune import is_tune, render_tune
from reports.tune_reading import Tune, read_tune

__all__ = [
    "Comparison",
    "ReportError",
    "Robust",
    "Run",
    "Tune",
    "is_comparison",
    "is_reproduction",
    "is_robust",
    "is_tune",
    "read_comparison",
    "read_robust",
    "read_run",
    "read_tune",
    "render",
    "render_comparison",
    "render_reproduction",
    "render_robust",
    "render_tune",
]
