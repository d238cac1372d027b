"""A stored folder is checked against its own record of what it holds, and a damaged one is told
what such a folder needs: a ``summary.csv`` cut at a line boundary is refused, not rendered with a
controller missing; a tune folder without a readable ``tune.json`` is read as a tune folder."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from bench.cli import main

RESULTS = Path(__file__).parents[1] / "results"


def _copy(source: Path, target: Path) -> Path:
    shutil.copytree(source, target, ignore=shutil.ignore_patterns("figures", "*.html"))
    return target


def _contents(folder: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize("cut", [1, 10, 11])  # the success row; a whole controller; into the one before
def test_a_summary_cut_at_a_line_boundary_is_refused(tmp_path, capsys, cut):
    folder = _copy(RESULTS / "robustness" / "first_order", tmp_path / "robust")
    summary = folder / "summary.csv"
    lines = summary.read_text().splitlines(keepends=True)
    summary.write_text("".join(lines[:-cut]))
    before = _contents(folder)
    assert main(["report", str(folder)]) == 2
    err = capsys.readouterr().err
    assert f"{summary}:" in err and "cut or damaged" in err and "Traceback" not in err
    assert _contents(folder) == before


def test_the_shipped_robust_folders_pass_the_summary_check(tmp_path):
    from reports.robust_reading import read_robust

    for folder in sorted((RESULTS / "robustness").iterdir()):
        if folder.is_dir():
            assert len(read_robust(folder).summary) > 0


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("missing", "tune.json: file missing; a tune folder holds tune.json, trials.csv"),
        ("damaged", "tune.json: not readable as JSON"),
    ],
)
def test_a_tune_folder_without_a_readable_record_is_told_what_a_tune_folder_needs(
    tmp_path, capsys, damage, message
):
    folder = tmp_path / "tune"
    shutil.copytree(
        RESULTS / "tune" / "first_order" / "td3", folder, ignore=shutil.ignore_patterns("best-run", "figures")
    )
    record = folder / "tune.json"
    if damage == "missing":
        record.unlink()
    else:
        record.write_text(record.read_text()[:40])
    before = _contents(folder)
    assert main(["report", str(folder)]) == 2
    err = capsys.readouterr().err
    assert message in err and "metrics.csv" not in err and "Traceback" not in err
    assert _contents(folder) == before
