"""The one check of a path a command needs: it says what the path is when it is not what is needed.

Every check of a user-given path (a folder to read, a file to read, a folder to write into) goes
through :func:`require`, so every message has one form: what the path is for, the path, what it is
(missing, a file where a folder is needed, a folder where a file is needed, not readable, not
writable) and what is needed instead.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path
from typing import Literal

from common.errors import PathError

__all__ = ["describe", "not_writable", "require"]

Kind = Literal["file", "folder"]


def describe(path: Path) -> str:
    """What ``path`` is, in words: ``missing``, ``a file``, ``a folder``, or ``something else`` (a
    socket, a device); a path that cannot be examined says why."""
    try:
        if not os.path.lexists(path):
            return "missing"
        if path.is_dir():
            return "a folder"
        if path.is_file():
            return "a file"
        return "a broken link" if path.is_symlink() else "something else (not a file or folder)"
    except OSError as exc:
        return f"not readable ({exc.strerror or exc})"


def require(path: Path, what: str, *, kind: Kind, writable: bool = False) -> Path:
    """``path`` if it is an existing ``kind`` (readable, and writable where asked); else a
    :class:`~common.errors.PathError` saying what it is.

    Parameters
    ----------
    path : Path
        The path to check.
    what : str
        What the path is for, as the message starts (``"tolerances file"``, ``"run folder"``).
    kind : {"file", "folder"}
        What is needed.
    writable : bool
        Also need write permission (a folder that files are written into).

    Raises
    ------
    PathError
        ``<what> <path> is missing``, ``... is a file; a folder is needed``, ``... is a folder; a
        file is needed``, ``... is not readable`` or ``... is not writable``.
    """
    found = describe(path)
    if found != f"a {kind}":
        needed = f"; a {kind} is needed" if found != "missing" else ""
        raise PathError(f"{what} {path} is {found}{needed}")
    mode = os.R_OK | (os.X_OK if kind == "folder" else 0)
    if not os.access(path, mode):
        raise PathError(f"{what} {path} is not readable (permission denied)")
    if writable and not os.access(path, os.W_OK | (os.X_OK if kind == "folder" else 0)):
        raise PathError(not_writable(path, what))
    return path


def not_writable(path: Path, what: str, exc: OSError | None = None) -> str:
    """The message for a ``path`` (for ``what``) that cannot be written, with the system's reason
    where it is not plain permission."""
    plain = exc is None or exc.errno in (errno.EACCES, errno.EPERM)
    reason = "" if plain or exc is None else f" ({exc.strerror or exc})"
    if exc is not None and exc.errno == errno.EROFS:
        reason = " (a read-only file system)"
    return f"{what} {path} is not writable{reason}"
