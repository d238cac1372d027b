"""The one checked reader of stored files: result tables, configurations, metadata, model archives.

Every reader here refuses what it cannot trust, with :class:`~common.errors.StoredFileError` (a
damaged or malformed file) or :class:`~common.errors.PathError` (a path that cannot be read), naming
the file, what is wrong and what was expected. In particular a CSV file must be complete: it ends
with a newline and every line has the header's number of fields, so a file cut mid-line (a copy or
a write that was interrupted) is refused rather than read as a shorter table.
"""

from __future__ import annotations

import csv
import gzip
import hashlib
import io
import json
import tomllib
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import pandas as pd

from common.errors import PathError, StoredFileError

_NAN_TEXT = frozenset({"nan", "-nan", "+nan"})


def read_bytes(path: Path, *, what: str = "file") -> bytes:
    """The bytes of the regular file ``path`` (a ``.gz`` file is decompressed)."""
    if path.is_dir():
        raise StoredFileError(f"{path}: expected a {what}, found a directory")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise StoredFileError(f"{path}: {what} missing") from None
    except OSError as exc:
        raise PathError.from_os(exc, path, "read") from None
    if path.suffix == ".gz":
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError, zlib.error) as exc:
            raise StoredFileError(f"{path}: not a complete gzip file ({exc})") from None
    return data


def read_text(path: Path, *, what: str = "file") -> str:
    """The UTF-8 text of ``path`` (see :func:`read_bytes`)."""
    try:
        return read_bytes(path, what=what).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StoredFileError(f"{path}: not UTF-8 text ({exc})") from None


def sha256(path: Path) -> str:
    """Hex SHA-256 of the bytes of the file ``path`` (not decompressed)."""
    if path.is_dir():
        raise StoredFileError(f"{path}: expected a file, found a directory")
    digest = hashlib.sha256()
    try:
        with path.open("rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    except FileNotFoundError:
        raise StoredFileError(f"{path}: file missing") from None
    except OSError as exc:
        raise PathError.from_os(exc, path, "read") from None
    return digest.hexdigest()


def read_json(path: Path, *, expect: type = dict, what: str = "JSON file", example: str = "") -> Any:
    """Parse ``path`` as JSON (TOML if it ends in ``.toml``) whose top level is an ``expect``
    (``example`` shows one in the message if it is not)."""
    text = read_text(path, what=what)
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        kind = "TOML" if path.suffix == ".toml" else "JSON"
        raise StoredFileError(f"{path}: not readable as {kind} ({exc})") from None
    if not isinstance(data, expect):
        names: dict[type, str] = {dict: "an object", list: "a list"}
        raise StoredFileError(
            f"{path}: expected {names.get(expect, expect.__name__)} at the top"
            + (f", e.g. {example}" if example else "")
            + f"; got {type(data).__name__}"
        )
    return data


def _check_complete(path: Path, text: str) -> None:
    if not text.strip():
        raise StoredFileError(f"{path}: empty; expected a CSV header and rows")
    if not text.endswith("\n"):
        raise StoredFileError(f"{path}: the last line is incomplete (no final newline): the file is cut")
    rows = csv.reader(io.StringIO(text))
    width = len(next(rows))
    for number, row in enumerate(rows, start=2):
        if len(row) != width:
            raise StoredFileError(
                f"{path}: line {number} has {len(row)} field(s) but the header has {width}: "
                "the file is cut or damaged"
            )


def read_csv(
    path: Path,
    *,
    required: Sequence[str] = (),
    text: Sequence[str] = (),
    numeric: Sequence[str] | Literal["others"] | None = None,
    what: str = "CSV file",
) -> pd.DataFrame:
    """A complete CSV table with the ``required`` columns, checked cell by cell.

    Parameters
    ----------
    path : Path
        The file (``.gz`` is decompressed).
    required : sequence of str
        Columns that must be present.
    text : sequence of str
        Columns read as text (empty cells as ``""``) where the file has them.
    numeric : sequence of str, or "others", optional
        Columns that must hold numbers (empty or spelled ``nan`` is NaN); ``"others"``: every column
        of the file that is not text; default: every required column that is not text.

    Returns
    -------
    DataFrame
        All columns of the file; ``text`` columns as ``str``, ``numeric`` ones as floats.
    """
    content = read_text(path, what=what)
    _check_complete(path, content)
    try:
        frame = pd.read_csv(
            io.StringIO(content),
            keep_default_na=False,
            na_values=[""],
            dtype=dict.fromkeys(text, str),
        )
    except (pd.errors.EmptyDataError, pd.errors.ParserError, ValueError) as exc:
        raise StoredFileError(f"{path}: not readable as CSV ({exc})") from None
    missing = [column for column in required if column not in frame.columns]
    if missing:
        raise StoredFileError(
            f"{path}: missing column(s) {', '.join(missing)}; expected columns {', '.join(required)}"
        )
    for column in text:
        if column in frame.columns:
            frame[column] = frame[column].fillna("").astype(str)
    if numeric == "others":
        checked = [str(c) for c in frame.columns if c not in text]
    else:
        checked = [c for c in required if c not in text] if numeric is None else list(numeric)
    bad = [problem for column in checked if (problem := _to_numeric(frame, column))]
    if bad:
        raise StoredFileError(f"{path}: not a number in column(s) {', '.join(bad)}")
    return frame


def _to_numeric(frame: pd.DataFrame, column: str) -> str:
    """Convert ``frame[column]`` to floats in place; describe the first bad cell, or return ``""``."""
    raw = frame[column]
    values = pd.to_numeric(raw, errors="coerce").astype(float)
    spelled_nan = raw.astype(str).str.strip().str.lower().isin(_NAN_TEXT)
    wrong = values.isna() & raw.notna() & ~spelled_nan
    frame[column] = values
    if not wrong.any():
        return ""
    row = int(wrong.to_numpy().argmax())
    return f"{column} (line {row + 2}: {raw.iloc[row]!r})"
