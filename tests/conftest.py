"""Shared fixtures and markers of the suite.

- Every test runs with a user store of its own: what a command writes where no store is named goes to
  a temporary folder, never to the user data folder of whoever runs the tests, nor to another test's.
- ``leaky_tank`` registers, for one test, a plant that no registry or entry point knows.
- ``constant_load`` writes a scenario file of one constant load from the start, for one test.
- A test that runs the command line end to end (its body calls ``main(`` of :mod:`bench.cli`, or the
  ``bench`` script) is marked ``cli``, so that ``pytest -m "not cli and not slow"`` is the fast unit
  tier (a ``-m`` on the command line replaces the default ``-m 'not slow'``).
"""

from __future__ import annotations

import dataclasses
import inspect
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from controllers.td3.store_roots import STORE_ENV, USER_STORE_ENV
from plants import Plant, register_plant, unregister_plant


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


def _tank(name: str) -> Plant:
    return Plant(
        name=name,
        rhs=lambda x, u, p, ops: [-p["c"] * x[0] + u[0]],
        output_map=lambda x, p, ops: [x[0]],
        state_names=("h",),
        input_names=("q",),
        output_names=("h",),
        u_low=(-1.0,),
        u_high=(1.0,),
        x0=(0.0,),
        y_ref=(0.5,),
        params={"c": 0.5},
        description="h' = -0.5 h + q",
    )


CONSTANT_LOAD = """name = "load-constant"
description = "a constant load of -30 % of the input bound on the plant input from the start"

[load]
kind = "step"
size = -0.3
relative = true
time = 0.0
"""


@pytest.fixture
def constant_load(tmp_path: Path) -> str:
    """The path (as text) of a scenario file, ``load-constant``: a load of -30 % of the input bound on
    the plant input from the start, and nothing else."""
    path = tmp_path / "load-constant.toml"
    path.write_text(CONSTANT_LOAD)
    return str(path)


@pytest.fixture
def leaky_tank() -> Iterator[Callable[..., str]]:
    """``register(name, rhs=None)``: registers a leaky tank ``h' = -c h + q`` (``c = 0.5``, ``q`` in
    ``[-1, 1]``, from 0 to 0.5) under ``name`` for the test, with its dynamics replaced by ``rhs``
    where given (a plant that fails), and returns the name; unregistered after the test. Its
    functions are lambdas no other process can import: a worker gets it only by value."""
    names: list[str] = []

    def register(name: str, rhs: Callable[..., Any] | None = None) -> str:
        plant = _tank(name) if rhs is None else dataclasses.replace(_tank(name), rhs=rhs)
        register_plant(name, lambda: plant)
        names.append(name)
        return name

    yield register
    for name in names:
        unregister_plant(name)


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
