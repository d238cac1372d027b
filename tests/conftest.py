"""Shared fixtures and markers of the suite.

- Every test runs with a user store of its own: what a command writes where no store is named goes to
  a temporary folder, never to the user data folder of whoever runs the tests, nor to another test's.
- A test that runs the command line end to end (its body calls ``main(`` of :mod:`bench.cli`, or the
  ``bench`` script) is marked ``cli``, so that ``pytest -m "not cli and not slow"`` is the fast unit
  tier (a ``-m`` on the command line replaces the default ``-m 'not slow'``).
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Iterator

import pytest

from controllers.td3.store_roots import STORE_ENV, USER_STORE_ENV


def _isolate(patch: pytest.MonkeyPatch, factory: pytest.TempPathFactory) -> None:
    patch.setenv(USER_STORE_ENV, str(factory.mktemp("user") / "models"))
    patch.delenv(STORE_ENV, raising=False)


@pytest.fixture(scope="session", autouse=True)
def session_user_store(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """The user store (``$BENCH_USER_STORE``) of module and session fixtures that train, set before
    them; no ``$BENCH_MODEL_STORE`` of the environment is read."""
    with pytest.MonkeyPatch.context() as patch:
        _isolate(patch, tmp_path_factory)
        yield


@pytest.fixture(autouse=True)
def user_store(monkeypatch: pytest.MonkeyPatch, tmp_path_factory: pytest.TempPathFactory) -> None:
    """Each test's own, empty user store."""
    _isolate(monkeypatch, tmp_path_factory)


_RUNS_THE_CLI = re.compile(r"\bmain\(\[|\bmain\(\*?args|\bmain\(\w+\)|\"bench\",|bin/bench")
"""How a test body runs the command line: ``main([...])``, ``main(args)``, a ``bench`` subprocess."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        function = getattr(item, "function", None)
        if function is None:
            continue
        try:
            source = inspect.getsource(function)
        except (OSError, TypeError):
            continue
        if _RUNS_THE_CLI.search(source):
            item.add_marker(pytest.mark.cli)
