"""Directives that build documentation from the code and the shipped files, so that nothing there is
typed twice by hand:

- ``bench-cli``: every subcommand of ``bench`` with its usage, description and options, walked from
  the parser that the command line itself runs (:func:`bench.cli.parser`);
- ``bench-metrics``: the metric catalogue of ``metrics.csv`` (:data:`reports.schema.METRICS`);
- ``bench-verdicts FOLDER``: a comparison's ``verdicts.csv`` (``bench tune --controllers``);
- ``bench-tests``: the map of the test suite, each file with the first sentence of its docstring;
- ``bench-robustness``: per plant, the success rates and medians of the shipped
  ``results/robustness/<plant>-load-random/`` and ``<plant>/`` folders, read from their CSV files.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles

ROOT = Path(__file__).resolve().parents[2]


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:  # argparse has no public accessor for its subparsers
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _walk(parser: argparse.ArgumentParser, prefix: str) -> list[tuple[str, argparse.ArgumentParser]]:
    """``(command, parser)`` of every subcommand below ``parser``, depth first, nested ones included."""
    found = []
    for name, sub in _subcommands(parser).items():
        found.append((f"{prefix} {name}", sub))
        found += _walk(sub, f"{prefix} {name}")
    return found


def _escape(text: str) -> str:
    return text.replace("\\", "\\\\").replace("*", "\\*").replace("`", "\\`").replace("|", "\\|")


def cli_rst() -> list[str]:
    """The command-line reference as reStructuredText lines."""
    from bench.cli import parser as bench_parser

    parser = bench_parser()
    lines = [".. code-block:: text", "", *("   " + ln for ln in parser.format_usage().splitlines()), ""]
    for name, sub in _walk(parser, "bench"):
        lines += [name, "-" * len(name), "", ".. code-block:: text", ""]
        lines += ["   " + ln for ln in sub.format_usage().splitlines()] + [""]
        if sub.description:
            lines += [_escape(sub.description), ""]
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            flags = ", ".join(action.option_strings) or action.dest
            if action.metavar or (action.option_strings and action.nargs != 0):
                flags += f" {action.metavar or action.dest.upper()}"
            help_text = "" if action.help in (None, argparse.SUPPRESS) else action.help
            if help_text and "%(default)" in help_text:
                help_text = help_text % {"default": action.default}
            lines += [f"``{flags}``", f"   {_escape(help_text) or '(no help)'}", ""]
    return lines


def metrics_rst() -> list[str]:
    from reports.schema import METRICS

    lines = [".. list-table::", "   :header-rows: 1", "", "   * - column", "     - unit", "     - definition"]
    for m in METRICS:
        lines += [
            f"   * - ``{m.column}``",
            f"     - {_escape(m.unit) or '—'}",
            f"     - {_escape(m.definition)}",
        ]
    return [*lines, ""]


def robustness_rst() -> list[str]:
    import pandas as pd

    def short(name: str) -> str:
        if "+combined" in name:
            return "td3, trained: combined"
        if "+load-random" in name:
            return "td3 integral, trained: load-random"
        if name.startswith("td3@"):
            return "td3, trained: nominal"
        return "td3 (default)" if name == "td3" else name

    lines: list[str] = []
    for plant in ("first_order", "second_order", "pendulum"):
        folder = ROOT / "results" / "robustness"
        loads = pd.read_csv(folder / f"{plant}-load-random" / "metrics.csv")
        combined = pd.read_csv(folder / plant / "summary.csv")
        loads = loads[loads["scenario"] == "load-random"]
        lines += [f"**{plant}**", "", ".. list-table::", "   :header-rows: 1", ""]
        header = (
            "controller",
            "load-random: SSE<=0.5",
            "median SSE [%]",
            "median IAE_load",
            "recovered (median T_rec [s])",
            "median dev_peak [%]",
            "median CE_abs",
            "median TV_u [u/s]",
            "combined: SSE<=2",
        )
        lines += ["   * - " + header[0], *(f"     - {h}" for h in header[1:])]
        for name in dict.fromkeys(loads["controller"]):
            rows = loads[loads["controller"] == name]
            rate = combined[(combined["controller"] == name) & (combined["metric"] == "success")]["mean"]
            cells = (
                f"{100 * rows['success'].mean():.0f} %",
                f"{rows['SSE'].median():.3g}",
                f"{rows['IAE_load'].median():.3g}",
                f"{rows['T_rec'].notna().sum()} ({rows['T_rec'].median():.2f})",
                f"{rows['dev_peak'].median():.3g}",
                f"{rows['CE_abs'].median():.4g}",
                f"{rows['TV_u'].median():.3g}",
                f"{100 * rate.iloc[0]:.0f} %",
            )
            lines += [f"   * - {short(name)}", *(f"     - {c}" for c in cells)]
        lines.append("")
    return lines


def tests_rst() -> list[str]:
    """The map of the test suite: every ``tests/test_*.py`` with the first sentence of its docstring."""
    import ast

    lines = [".. list-table::", "   :header-rows: 1", "", "   * - file", "     - what it checks"]
    for path in sorted((ROOT / "tests").glob("test_*.py")):
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
        first = " ".join(doc.split("\n\n")[0].split())
        lines += [f"   * - ``tests/{path.name}``", f"     - {_escape(first) or '—'}"]
    return [*lines, ""]


def verdicts_rst(folder: str) -> list[str]:
    """One comparison's ``verdicts.csv`` as a table, by effort among the designs that met the spec."""
    import pandas as pd

    table = pd.read_csv(ROOT / folder / "verdicts.csv", keep_default_na=False, na_values=[""])
    table = table.sort_values(["met_tuning", "CE_abs"], ascending=[False, True], na_position="last")
    header = (
        "controller",
        "met (tuning)",
        "held out",
        "Tr [s]",
        "Ts [s]",
        "O [%]",
        "SSE [%]",
        "CE_abs",
        "feasible / trials",
        "tuning CPU [s]",
        "parameters",
    )
    lines = [
        ".. list-table::",
        "   :header-rows: 1",
        "",
        "   * - " + header[0],
        *(f"     - {h}" for h in header[1:]),
    ]

    def number(value: object, fmt: str) -> str:
        return "—" if pd.isna(value) else format(float(value), fmt)

    for row in table.to_dict("records"):
        cells = (
            "yes" if row["met_tuning"] else "no",
            _escape(str(row["heldout"])) if not pd.isna(row["heldout"]) else "—",
            number(row["Tr"], ".2f"),
            number(row["Ts"], ".2f"),
            number(row["O"], ".2f"),
            number(row["SSE"], ".3f"),
            number(row["CE_abs"], ".4f"),
            f"{int(row['feasible'])} / {int(row['trials'])}",
            number(row["tune_cpu_s"], ".1f"),
            f"``{row['parameters']}``" if not pd.isna(row["parameters"]) else "—",
        )
        lines += [f"   * - {row['controller']}", *(f"     - {c}" for c in cells)]
    return [*lines, ""]


class _Generated(SphinxDirective):
    has_content = False
    optional_arguments = 1
    make: Any = None

    def run(self) -> list[nodes.Node]:
        container = nodes.section()
        lines = type(self).make(*self.arguments)
        nested_parse_with_titles(self.state, StringList(lines), container)
        return list(container.children)


def _directive(make: Any) -> type[_Generated]:
    return type(f"Generated_{make.__name__}", (_Generated,), {"make": staticmethod(make)})


def setup(app: Any) -> dict[str, Any]:
    app.add_directive("bench-cli", _directive(cli_rst))
    app.add_directive("bench-metrics", _directive(metrics_rst))
    app.add_directive("bench-robustness", _directive(robustness_rst))
    app.add_directive("bench-tests", _directive(tests_rst))
    app.add_directive("bench-verdicts", _directive(verdicts_rst))
    return {"parallel_read_safe": True, "parallel_write_safe": True}
