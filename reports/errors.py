"""The one error the reports package raises for unreadable or incomplete result files."""

from __future__ import annotations

from common.errors import StoredFileError


class ReportError(StoredFileError):
    """A run directory does not follow the documented schema (:mod:`reports.schema`).

    The message names the file, what is missing or malformed in it, and what was expected.
    """
