"""Where the model stores are: the shipped store (read-only, :func:`shipped_root`), the user store
new agents go to (:func:`user_root`), the default store (:func:`default_root`), and which stores a
store reads through (:func:`read_through`).

The shipped store is part of the installed project (a checkout's ``models/``, or package data in
site-packages): shared, possibly read-only, removed by an uninstall. So, by default, new agents are
written to the user store, in the platform's user data folder, and lookups read the user store
first, then the shipped store. A store named explicitly (``--store DIR``, ``td3.store=DIR`` or
``$BENCH_MODEL_STORE``) is read alone; naming the shipped store so is how its maintainers add
agents to it.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

STORE_ENV = "BENCH_MODEL_STORE"
"""Environment variable naming the model store (``--store`` and ``td3.store`` take precedence)."""
USER_STORE_ENV = "BENCH_USER_STORE"
"""Environment variable naming the user store's folder (default: ``models`` in the platform's user
data folder of :data:`APP`); the tests point it at a temporary folder."""
PACKAGE = "response_shaping_bench_models"
"""The package that holds the shipped store (the project's ``models/`` folder)."""
APP = "response-shaping-bench"
"""The application name of the user data folder (``platformdirs.user_data_dir``)."""


def shipped_root() -> Path:
    """The shipped store: where :data:`PACKAGE` is installed (the source folder in a checkout or an
    editable install), or the checkout's ``models/`` where the package is not installed."""
    spec = importlib.util.find_spec(PACKAGE)
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations))).resolve()
    return Path(__file__).resolve().parents[2] / "models"


def user_root() -> Path:
    """The user store: ``$BENCH_USER_STORE`` if set (and not empty), else ``models`` in the
    platform's user data folder (``platformdirs.user_data_dir("response-shaping-bench")``)."""
    chosen = os.environ.get(USER_STORE_ENV, "")
    if chosen:
        return Path(chosen)
    import platformdirs

    return Path(platformdirs.user_data_dir(APP, appauthor=False)) / "models"


def default_root() -> Path:
    """The store written to where none is named: ``$BENCH_MODEL_STORE`` if set (and not empty), else
    :func:`user_root`."""
    chosen = os.environ.get(STORE_ENV, "")
    return Path(chosen) if chosen else user_root()


def read_through(root: Path) -> tuple[Path, ...]:
    """The stores a store at ``root`` reads, in order: the user store reads itself, then the shipped
    store (read-only); any other store reads itself alone."""
    shipped = shipped_root()
    own = Path(root).resolve()
    if own == user_root().resolve() and own != shipped:
        return (Path(root), shipped)
    return (Path(root),)
