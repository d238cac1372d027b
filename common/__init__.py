"""What every layer shares: the errors, the one validator of user-given values, the one atomic writer,
the one checked reader of stored files, and signal handling.

This package sits below ``plants/`` and imports nothing of ours, so that ``plants/``,
``controllers/``, ``bench/`` and ``reports/`` can all use the same mechanisms without a cycle.
"""

from common.errors import ConfigError, PathError, StoredFileError

__all__ = ["ConfigError", "PathError", "StoredFileError"]
