"""The one atomic writer and the one checked reader (``common.atomic``, ``common.stored``)."""

from __future__ import annotations

import errno
import multiprocessing
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from common import stored
from common.atomic import (
    StagedDirectory,
    clean_stale,
    is_temporary,
    require_fresh,
    temporary_path,
    write_atomic,
)
from common.errors import ConfigError, PathError, StoredFileError


def _dead_pid() -> int:
    """The id of a process that has exited (and been reaped)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_staged_directory_is_published_whole_or_not_at_all(tmp_path):
    out = tmp_path / "run"
    with StagedDirectory(out) as stage:
        (stage.path / "a.txt").write_text("a")
        assert not out.exists() and is_temporary(stage.path.name)
    assert stage.published == out and (out / "a.txt").read_text() == "a"
    with pytest.raises(RuntimeError), StagedDirectory(tmp_path / "failed") as stage:
        (stage.path / "a.txt").write_text("a")
        raise RuntimeError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_missing_parents_are_created_when_the_folder_is_published_not_before(tmp_path):
    out = tmp_path / "runs" / "deep" / "run"
    require_fresh(out)
    assert list(tmp_path.iterdir()) == []  # a refused or failed command leaves no empty folders
    with StagedDirectory(out) as stage:
        (stage.path / "a.txt").write_text("a")
    assert (out / "a.txt").read_text() == "a"


def test_an_interrupt_inside_the_block_leaves_nothing(tmp_path):
    with pytest.raises(KeyboardInterrupt), StagedDirectory(tmp_path / "run") as stage:
        (stage.path / "a.txt").write_text("a")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_a_destination_taken_meanwhile_is_kept_and_the_result_goes_to_the_next_name(tmp_path):
    out = tmp_path / "run"
    with StagedDirectory(out) as stage:
        (stage.path / "mine.txt").write_text("mine")
        out.mkdir()  # another process publishes first
        (out / "theirs.txt").write_text("theirs")
    assert stage.published == tmp_path / "run-2"
    assert (out / "theirs.txt").read_text() == "theirs"
    assert (tmp_path / "run-2" / "mine.txt").read_text() == "mine"


def _publish(out: str, tag: str, barrier) -> None:
    from pathlib import Path

    with StagedDirectory(Path(out)) as stage:
        barrier.wait()  # every writer has checked the destination before any publishes
        (stage.path / "tag.txt").write_text(tag)


def test_concurrent_writers_to_one_name_never_lose_a_result(tmp_path):
    context = multiprocessing.get_context("fork")
    tags = [str(i) for i in range(6)]
    barrier = context.Barrier(len(tags))
    writers = [context.Process(target=_publish, args=(str(tmp_path / "run"), t, barrier)) for t in tags]
    for writer in writers:
        writer.start()
    for writer in writers:
        writer.join(30)
    assert [w.exitcode for w in writers] == [0] * len(tags)
    folders = list(tmp_path.iterdir())
    assert sorted((p / "tag.txt").read_text() for p in folders) == tags
    assert sorted(p.name for p in folders) == ["run", *(f"run-{n}" for n in range(2, len(tags) + 1))]


def test_stale_temporaries_of_dead_processes_are_removed_and_live_ones_kept(tmp_path):
    dead = tmp_path / f".run.tmp-{_dead_pid()}-0123abcd"
    live = tmp_path / f".run.tmp-{os.getpid()}-0123abcd"
    other = tmp_path / ".hidden-but-not-ours"
    for folder in (dead, live, other):
        folder.mkdir()
        (folder / "metrics.csv").write_text("partial")
    assert clean_stale(tmp_path) == [dead]
    with StagedDirectory(tmp_path / "next"):
        pass
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, other.name, "next"])


def test_a_file_write_removes_a_stale_temporary_beside_it(tmp_path):
    stale = tmp_path / f".report.md.tmp-{_dead_pid()}-0123abcd"
    stale.write_text("half a report")
    write_atomic(tmp_path / "report.md", "whole")
    assert [p.name for p in tmp_path.iterdir()] == ["report.md"]


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_permissions_follow_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        with StagedDirectory(tmp_path / "run") as stage:
            (stage.path / "a.txt").write_text("a")
        write_atomic(tmp_path / "run" / "b.txt", "b")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "run").stat().st_mode) == 0o777 & ~mask
    for name in ("a.txt", "b.txt"):
        assert stat.S_IMODE((tmp_path / "run" / name).stat().st_mode) == 0o666 & ~mask


def test_path_problems_are_path_errors_naming_the_path(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cases = {
        blocker / "run": "is a file; a folder is needed",
        tmp_path / ("x" * 300): "File name too long",
        tmp_path / "missing" / ".." / "x" / ("y" * 300): "File name too long",
    }
    for out, reason in cases.items():
        with pytest.raises(PathError, match=reason) as caught:
            require_fresh(out)
        assert str(out.parent)[:40] in str(caught.value) or str(out)[:40] in str(caught.value)
    with pytest.raises(ConfigError, match="already exists and is not empty"):
        require_fresh(tmp_path)
    with pytest.raises(PathError, match="is a file; a folder is needed"):
        write_atomic(blocker / "x.txt", "x")


def test_an_interrupt_while_a_destination_is_probed_leaves_no_probe(tmp_path, monkeypatch):
    """``bench sweep`` probes its store just before it starts its workers; a Ctrl-C there left the
    probe folder (``.store.tmp-<pid>-...``) behind."""
    mkdir = Path.mkdir

    def mkdir_then_interrupt(self, *args, **kwargs):
        mkdir(self, *args, **kwargs)
        signal.raise_signal(signal.SIGINT)

    monkeypatch.setattr(Path, "mkdir", mkdir_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        require_fresh(tmp_path / "store" / "probe")
    assert list(tmp_path.iterdir()) == []


def test_a_refused_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "report.md"
    target.write_text("old")

    def read_only(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", str(args[0]))

    monkeypatch.setattr("common.atomic.os.replace", read_only)
    with pytest.raises(PathError, match=r"report\.md is not writable"):
        write_atomic(target, "new")
    assert [p.name for p in tmp_path.iterdir()] == ["report.md"] and target.read_text() == "old"


def test_temporary_names_fit_the_file_system_limit(tmp_path):
    name = "r" * 250
    assert len(temporary_path(tmp_path / name).name) < 255
    with StagedDirectory(tmp_path / name) as stage:
        (stage.path / "a").write_text("a")
    assert (tmp_path / name / "a").exists()


# -- the checked reader ---------------------------------------------------------------------------


def _table(tmp_path):
    path = tmp_path / "t.csv"
    pd.DataFrame({"name": ["a", "b"], "x": [1.5, float("nan")], "notes": ["", "why, with a comma"]}).to_csv(
        path, index=False
    )
    return path


def test_read_csv_reads_what_to_csv_wrote(tmp_path):
    frame = stored.read_csv(_table(tmp_path), required=("name", "x"), text=("name", "notes"))
    assert list(frame["name"]) == ["a", "b"] and frame["x"].iloc[0] == 1.5 and pd.isna(frame["x"].iloc[1])
    assert list(frame["notes"]) == ["", "why, with a comma"]


@pytest.mark.parametrize(
    ("cut", "message"),
    [
        (lambda text: text[:-3], "no final newline"),
        (lambda text: text.rsplit("\n", 2)[0] + "\nb,2\n", "line 3 has 2 field"),
        (lambda text: "", "empty"),
        (lambda text: text.replace("1.5", "fast"), "not a number in column(s) x (line 2: 'fast')"),
    ],
)
def test_read_csv_refuses_a_cut_or_damaged_table(tmp_path, cut, message):
    path = _table(tmp_path)
    path.write_text(cut(path.read_text()))
    with pytest.raises(StoredFileError) as caught:
        stored.read_csv(path, required=("name", "x"), text=("name", "notes"))
    assert message in str(caught.value) and str(path) in str(caught.value)


def test_read_json_checks_the_top_level_and_the_file_kind(tmp_path):
    path = tmp_path / "m.json"
    path.write_text("[]")
    with pytest.raises(StoredFileError, match=r"expected an object at the top.*got list"):
        stored.read_json(path)
    path.write_text('{"a": 1')
    with pytest.raises(StoredFileError, match="not readable as JSON"):
        stored.read_json(path)
    folder = tmp_path / "dir.json"
    folder.mkdir()
    with pytest.raises(StoredFileError, match="found a directory"):
        stored.read_json(folder)
    with pytest.raises(StoredFileError, match="found a directory"):
        stored.sha256(folder)
    with pytest.raises(StoredFileError, match="missing"):
        stored.read_json(tmp_path / "absent.json")


def test_a_cut_gzip_file_is_refused(tmp_path):
    import gzip

    path = tmp_path / "t.csv.gz"
    path.write_bytes(gzip.compress(b"a,b\n1,2\n" * 1000)[:-20])
    with pytest.raises(StoredFileError, match="not a complete gzip file"):
        stored.read_csv(path)
