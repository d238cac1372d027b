"""The one atomic writer: files, run folders, model-store entries and reports are written here.

Everything is written under a temporary name beside its destination and renamed into place at the
end, so a reader sees the old state or the new one, never half of one, and an interrupted or failed
write leaves nothing behind.

- Temporary names are ``.<name>.tmp-<pid>-<random>``: hidden, unique per process and call, and they
  say which process owns them.
- A temporary whose process no longer exists (killed with SIGKILL, a power cut) is *stale*: every
  write (a file, a staged folder, a store entry) removes the stale temporaries beside its
  destination before it starts (:func:`clean_stale`). A temporary of a live process is never
  touched. Process ids are those of this machine: do not share one output folder between machines.
- The final rename never replaces another process's result: if the destination appeared meanwhile,
  a run folder is published under the next free name (``<name>-2``, ...), and a model-store entry is
  published under a lock (:func:`directory_lock`) by the store's own rule.
- Folders and files get the permissions the process umask gives (as ``mkdir`` and ``open`` do).
- Every ``OSError`` is turned into a :class:`~common.errors.PathError` naming the path and the reason.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import shutil
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from types import TracebackType

from common.errors import ConfigError, PathError
from common.paths import describe, not_writable
from common.signals import shielded

_TEMPORARY = re.compile(r"^\..*\.tmp-(?P<pid>\d+)-[0-9a-f]{8}$")
_NAME_MAX = 255
"""Bytes of one file name on the file systems this runs on (ext4, xfs, btrfs, tmpfs)."""
_STEM = 80
"""Characters of the destination's name kept in a temporary's name (names are limited to 255 bytes)."""


def temporary_path(final: Path) -> Path:
    """A fresh temporary name beside ``final`` (see the module docstring)."""
    return final.parent / f".{final.name[:_STEM]}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def is_temporary(name: str) -> bool:
    """Whether ``name`` is a temporary of this module (readers skip them)."""
    return _TEMPORARY.match(name) is not None


def process_alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this machine (one of another user counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by someone else
        return True
    return True


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def clean_stale(directory: Path) -> list[Path]:
    """Remove the temporaries in ``directory`` whose writing process has exited; returns them."""
    removed: list[Path] = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    for entry in entries:
        match = _TEMPORARY.match(entry.name)
        if match and not process_alive(int(match["pid"])):
            _remove(Path(entry.path))
            removed.append(Path(entry.path))
    return removed


def make_directories(path: Path) -> None:
    """``mkdir -p path``, with a :class:`PathError` that names the path if it cannot be done."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):  # the path, or a folder on the way, is a file
        base, _ = _first_existing(path)
        raise PathError(f"cannot create {path}: {base} is {describe(base)}; a folder is needed") from None
    except PermissionError as exc:
        raise PathError(
            not_writable(_first_existing(path)[0], f"cannot create {path}: folder", exc)
        ) from None
    except OSError as exc:
        raise PathError.from_os(exc, path, "create directory") from None


def _first_existing(path: Path) -> tuple[Path, list[str]]:
    """The nearest ancestor of ``path`` that exists, and the names below it that do not (top first)."""
    missing: list[str] = []
    while not os.path.lexists(path) and path != path.parent:
        missing.insert(0, path.name)
        path = path.parent
    return path, missing


def require_fresh(out: Path) -> None:
    """Refuse ``out`` as a destination unless it is absent or an empty directory, and check that it
    could be created (every name short enough, the nearest existing folder writable), so that a long
    computation fails before it starts. Nothing is created."""
    try:
        exists, is_dir = out.exists(), out.is_dir()
        occupied = exists and (not is_dir or any(out.iterdir()))
    except OSError as exc:
        raise PathError.from_os(exc, out, "use output directory") from None
    if occupied:
        raise ConfigError(f"output directory {out} already exists and is not empty; choose another --out")
    base, missing = _first_existing(out.parent if exists else out)
    if not base.is_dir():
        raise PathError(f"cannot create {out}: {base} is {describe(base)}; a folder is needed")
    for name in missing:
        if len(os.fsencode(name)) > _NAME_MAX:
            raise PathError(
                f"cannot use output directory {out}: File name too long "
                f"({name[:20]}... has {len(os.fsencode(name))} bytes, at most {_NAME_MAX})"
            )
    probe = temporary_path(base / (missing[0] if missing else out.name))
    with shielded():  # an interrupt between the two would leave the probe behind
        try:
            probe.mkdir()
        except PermissionError as exc:
            raise PathError(not_writable(base, f"cannot create {out}: folder", exc)) from None
        except OSError as exc:
            raise PathError.from_os(
                exc, base / (missing[0] if missing else out.name), "create directory"
            ) from None
        probe.rmdir()


def write_atomic(path: Path, data: bytes | str) -> Path:
    """Write ``data`` (text is UTF-8 encoded) to ``path`` through a temporary file and a rename."""
    make_directories(path.parent)
    clean_stale(path.parent)
    payload = data.encode() if isinstance(data, str) else data
    temporary = temporary_path(path)
    try:
        fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        try:
            with os.fdopen(fd, "wb") as handle:
                handle.write(payload)
                handle.flush()
                os.fsync(handle.fileno())
            with shielded():
                os.replace(temporary, path)
        except BaseException:
            with shielded():
                _remove(temporary)
            raise
    except PermissionError as exc:
        raise PathError(not_writable(path, "cannot write: file", exc)) from None
    except OSError as exc:
        raise PathError.from_os(exc, path, "write") from None
    return path


def write_json(path: Path, data: object) -> Path:
    """``data`` as indented JSON with sorted keys (stable text for identical content), through
    :func:`write_atomic`."""
    return write_atomic(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def _next_free(final: Path) -> Path:
    n = 2
    while True:
        candidate = final.with_name(f"{final.name}-{n}")
        if not candidate.exists():
            return candidate
        n += 1


class StagedDirectory:
    """Write a folder under a temporary name; publish it at ``final`` when the block succeeds.

    >>> with StagedDirectory(Path("runs/x")) as stage:  # doctest: +SKIP
    ...     (stage.path / "metrics.csv").write_text("...")
    >>> stage.published  # doctest: +SKIP
    PosixPath('runs/x')

    Parameters
    ----------
    final : Path
        Destination; it must be absent or an empty directory when the block starts.
    collision : {"rename", "error"}
        What to do if another process publishes ``final`` while the block runs: publish under the
        next free name ``<final>-N`` (the result is kept, and :attr:`published` says where), or
        raise :class:`~common.errors.PathError` (the result is discarded).
    """

    def __init__(self, final: Path, *, collision: str = "rename") -> None:
        self.final = final
        self.collision = collision
        self.path = temporary_path(final)
        """The temporary folder to write into."""
        self.published: Path | None = None
        """Where the folder was published (``final``, or ``final-N`` after a collision)."""

    def __enter__(self) -> StagedDirectory:
        require_fresh(self.final)
        make_directories(self.final.parent)
        clean_stale(self.final.parent)
        try:
            self.path.mkdir()
        except OSError as exc:
            raise PathError.from_os(exc, self.final, "write output directory") from None
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        with shielded():
            if kind is None:
                try:
                    self.published = self._publish()
                except BaseException:
                    _remove(self.path)
                    raise
            else:
                _remove(self.path)

    def _publish(self) -> Path:
        target = self.final
        while True:
            try:
                os.rename(self.path, target)  # replaces an empty directory, never a non-empty one
                return target
            except OSError as exc:
                taken = exc.errno in (errno.ENOTEMPTY, errno.EEXIST) or (
                    isinstance(exc, NotADirectoryError) and target.exists()
                )
                if not taken:
                    raise PathError.from_os(exc, target, "write output directory") from None
                if self.collision != "rename":
                    raise PathError(f"{target} was created by another process meanwhile") from None
                target = _next_free(self.final)


@contextlib.contextmanager
def directory_lock(directory: Path) -> Iterator[None]:
    """An exclusive ``flock`` on ``directory`` (created if missing) for the block: processes that
    publish into one folder (a model store's entries) take it around their check-and-rename."""
    make_directories(directory)
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError as exc:
        raise PathError.from_os(exc, directory, "lock") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def replace_directory(source: Path, target: Path) -> None:
    """Put the folder ``source`` at ``target``, replacing what is there (hold :func:`directory_lock`
    on the parent). The old folder is renamed aside first, then removed."""
    with shielded():
        old = temporary_path(target)
        try:
            if target.exists() or target.is_symlink():
                os.rename(target, old)
            os.rename(source, target)
        except OSError as exc:
            raise PathError.from_os(exc, target, "replace") from None
        _remove(old)


def replace_folder(target: Path, write: Callable[[Path], Path]) -> None:
    """Write a result folder with ``write(staged)`` (which returns where it published it) beside
    ``target``, then put it at ``target`` in place of the previous one (:func:`replace_directory`): a
    reader finds the old folder or the new one, whole. A staging folder left by an interrupted call is
    removed first."""
    staged = target.with_name(f"{target.name}.new")
    if staged.exists():
        shutil.rmtree(staged)
    replace_directory(write(staged), target)
