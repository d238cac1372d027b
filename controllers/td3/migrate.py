"""Migrate a model store of format 1 to format 2 in place, without retraining.

``python -m controllers.td3.migrate [STORE]`` (default: the shipped store) converts every entry's
``metadata.json`` (:func:`controllers.td3.store.migrate`) and prints how many changed; ``model.zip``
and ``curve.csv`` are not touched. Running it again changes nothing.
"""

from __future__ import annotations

import sys
from pathlib import Path

from controllers.td3.store import migrate
from controllers.td3.store_roots import shipped_root


def main(argv: list[str] | None = None) -> int:
    """Migrate the store named in ``argv`` (or the shipped one); returns the exit status."""
    args = sys.argv[1:] if argv is None else argv
    root = Path(args[0]) if args else shipped_root()
    changed = migrate(root)
    print(f"{root}: {len(changed)} entries migrated to format 2")
    return 0


if __name__ == "__main__":
    sys.exit(main())
