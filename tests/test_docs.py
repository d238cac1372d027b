"""The documentation site builds with no warning, and its command-line reference, generated from the
parser, lists every subcommand and every option that ``bench`` accepts."""

from __future__ import annotations

import argparse
import html
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("docs")
    done = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-E", "-b", "html", "docs", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr  # -W: any warning fails the build
    return out


def _commands(parser: argparse.ArgumentParser, prefix: str = "bench") -> dict[str, argparse.ArgumentParser]:
    found = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found[f"{prefix} {name}"] = sub
                found |= _commands(sub, f"{prefix} {name}")
    return found


def test_the_cli_reference_lists_every_subcommand_and_option(site: Path) -> None:
    from bench.cli import parser as bench_parser

    page = html.unescape((site / "cli.html").read_text(encoding="utf-8"))
    commands = _commands(bench_parser())
    assert {"bench run", "bench robust", "bench train", "bench tune", "bench check"} <= set(commands)
    for command, parser in commands.items():
        assert f">{command}<" in page, command
        section = page.split(f">{command}<", 1)[1]
        options = [o for a in parser._actions for o in a.option_strings if o not in ("-h", "--help")]
        for option in options:
            assert option in section.split('<section id="bench-', 1)[0], (command, option)


def test_the_pages_made_from_the_shipped_files_hold_their_figures(site: Path) -> None:
    import pandas as pd

    page = html.unescape((site / "results" / "robustness.html").read_text(encoding="utf-8"))
    metrics = pd.read_csv(ROOT / "results" / "robustness" / "first_order-load-random" / "metrics.csv")
    lqi = metrics[(metrics["scenario"] == "load-random") & (metrics["controller"] == "lqi")]
    assert f"{lqi['IAE_load'].median():.3g}" in page
    formats = html.unescape((site / "formats.html").read_text(encoding="utf-8"))
    from reports.schema import METRICS

    assert all(m.column in formats for m in METRICS)
