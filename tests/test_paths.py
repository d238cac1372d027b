"""The one check of a path (:mod:`common.paths`): every message says what the path is when it is not
what a command needs: missing, a file where a folder is needed, a folder where a file is needed, not
writable."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from bench.cli import main
from common import paths
from common.atomic import require_fresh
from common.errors import PathError


def test_require_says_what_the_path_is(tmp_path):
    (tmp_path / "file").write_text("x")
    (tmp_path / "folder").mkdir()
    assert paths.require(tmp_path / "file", "f", kind="file") == tmp_path / "file"
    cases = [
        (tmp_path / "absent", "folder", f"run folder {tmp_path / 'absent'} is missing"),
        (tmp_path / "file", "folder", f"run folder {tmp_path / 'file'} is a file; a folder is needed"),
        (tmp_path / "folder", "file", f"run folder {tmp_path / 'folder'} is a folder; a file is needed"),
    ]
    for path, kind, message in cases:
        with pytest.raises(PathError) as caught:
            paths.require(path, "run folder", kind=kind)  # type: ignore[arg-type]
        assert str(caught.value) == message


def test_a_folder_that_cannot_be_written_is_named_not_writable(tmp_path, monkeypatch):
    def refused(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", str(args[0]))

    monkeypatch.setattr(Path, "mkdir", refused)  # root ignores chmod: refuse as a read-only mount would
    with pytest.raises(PathError, match=f"folder {tmp_path} is not writable"):
        require_fresh(tmp_path / "out")
    monkeypatch.setattr(paths.os, "access", lambda *a, **k: False)
    with pytest.raises(PathError, match="is not readable"):
        paths.require(tmp_path, "store", kind="folder", writable=True)


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (["report", "{tmp}/absent"], "folder {tmp}/absent is missing; give a folder written by"),
        (["report", "{tmp}/file"], "folder {tmp}/file is a file; a folder is needed"),
        (["check", "{tmp}/absent", "--baseline", "{tmp}/file"], "is missing"),
        (
            ["robust", "--plant", "first_order", "--controllers", "pid", "--scenario", "{tmp}/folder.toml"],
            "scenario file {tmp}/folder.toml is a folder; a file is needed",
        ),
        (
            ["run", "--plant", "first_order", "--controllers", "pid", "--out", "{tmp}/file/run"],
            "{tmp}/file is a file; a folder is needed",
        ),
    ],
)
def test_every_command_says_what_a_path_is(tmp_path, capsys, command, message):
    (tmp_path / "file").write_text("x")
    (tmp_path / "folder.toml").mkdir()
    assert main([part.format(tmp=tmp_path) for part in command]) == 2
    err = capsys.readouterr().err
    assert message.format(tmp=tmp_path) in err and "Traceback" not in err
