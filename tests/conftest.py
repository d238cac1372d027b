"""Every test runs with a user store of its own: what a command writes where no store is named goes
to a temporary folder, never to the user data folder of whoever runs the tests, nor to another
test's."""

from __future__ import annotations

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
