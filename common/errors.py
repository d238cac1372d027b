"""The errors that mean *bad input*: the command line reports them with exit status 2."""

from __future__ import annotations

import os
from pathlib import Path


class ConfigError(ValueError):
    """A plant, controller or run setting is invalid. The message says what is valid."""


class PathError(ConfigError):
    """A path cannot be read or written (missing, not a directory, too long, no permission, ...).

    The message names the path and the reason.
    """

    @classmethod
    def from_os(cls, exc: OSError, path: str | Path | None = None, doing: str = "") -> PathError:
        """The error for an ``OSError`` raised while ``doing`` something with ``path``."""
        where = path if path is not None else exc.filename
        reason = exc.strerror or (os.strerror(exc.errno) if exc.errno else str(exc))
        prefix = f"cannot {doing} " if doing else ""
        return cls(f"{prefix}{where}: {reason}")


class StoredFileError(ConfigError):
    """A stored file (result table, configuration, model archive, metadata) is damaged or does not
    follow its schema. The message names the file, what is wrong and what was expected."""
