"""The library of named scenarios, a scenario by name or path (:func:`load_scenario`), and what
identifies a scenario: its content, not its ``name``.

The library is the TOML files beside this module (``scenarios/library/*.toml``, package data). A
library name stands for that file's content. A user's file may carry any
``name``, a library one included; what it does is its content, so every place that names a scenario
(a store label ``<design>+<scenario>``, the ``scenario`` column and title of a robust folder, the name
a report shows for an agent trained under it, a tune's scenario) names it by
:func:`scenario_identity`: a library name where the content is that library scenario's; a library
name on other content followed by the first 8 hex digits of the content's digest
(``combined-1a2b3c4d``, never a library name); any other name as it is, since it stands for no
shipped content (two user files of one such name and other contents are two designs, which a store
folder refuses to mix).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from common import paths, validate
from common.errors import ConfigError, PathError
from plants import Plant
from scenarios.model import Scenario, parse_scenario

__all__ = [
    "NOMINAL",
    "ScenarioIdentity",
    "check_fixed_truth",
    "describe_scenarios",
    "identified",
    "library_names",
    "library_scenario",
    "list_scenarios",
    "load_scenario",
    "parse_toml",
    "scenario_identity",
]

NOMINAL = "nominal"
"""The library scenario without any difference from the design (the paper's test condition)."""
DIGEST_DIGITS = 8
"""Hex digits of the content digest in the identity of a scenario that is not the library's."""
_NOT_CONTENT = ("name", "description", "source")
"""Keys of :meth:`~scenarios.model.Scenario.to_dict` that say nothing about what a scenario does."""


def _entries() -> dict[str, Any]:
    folder = resources.files(__name__)
    return {entry.name[: -len(".toml")]: entry for entry in folder.iterdir() if entry.name.endswith(".toml")}


def library_names() -> list[str]:
    """Names of the library's scenarios, sorted."""
    return sorted(_entries())


@functools.cache
def library_scenario(name: str) -> Scenario | None:
    """The library scenario ``name`` (parsed once), or ``None`` where the library has none of it."""
    entry = _entries().get(name)
    if entry is None:
        return None
    return parse_toml(entry.read_text(encoding="utf-8"), f"scenarios/library/{entry.name}", name)


def parse_toml(content: str, source: str, default_name: str) -> Scenario:
    """The scenario of a TOML file's text (``source`` names the file in messages; ``default_name`` is
    the name when the file gives none), checked to read back from its stored form.

    Every command reads a scenario back from :meth:`~scenarios.model.Scenario.to_dict` later (an
    agent's configuration, a tune's plan, a Ray worker): checked here, once, before any work, so that
    none fails half-way (a file without ``description``, a white load).

    Raises
    ------
    ConfigError
        Malformed TOML, a key or value the schema refuses, or a form that does not read back (named
        with the file).
    """
    try:
        data = tomllib.loads(content)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scenario file {source} is not valid TOML: {exc}") from None
    scenario = parse_scenario(data, source=source, default_name=default_name)
    stored = {key: value for key, value in scenario.to_dict().items() if key != "source"}
    if parse_scenario(stored, source=source) != scenario:
        raise ConfigError(f"scenario file {source}: does not read back from its stored form")
    return scenario


def _content(scenario: Scenario, plant_name: str | None) -> dict[str, Any]:
    resolved = scenario if plant_name is None else scenario.for_plant(plant_name)
    data = resolved.to_dict()
    return {key: value for key, value in data.items() if key not in _NOT_CONTENT}


@dataclass(frozen=True)
class ScenarioIdentity:
    """What names a scenario wherever it is shown or stored (:func:`scenario_identity`)."""

    name: str
    """The scenario's own ``name``."""
    digest: str
    """SHA-256 (hex) of its content: every section, ``min_step`` and the overrides, not ``name``,
    ``description`` or the file it was read from."""
    library: bool
    """Whether the content is that of the library scenario of the same name."""
    library_name: bool
    """Whether the library has a scenario of this name (with this content or not)."""

    def __str__(self) -> str:
        """The name, or ``<name>-<first 8 digits of the digest>`` for a library name on other content."""
        if self.library_name and not self.library:
            return f"{self.name}-{self.digest[:DIGEST_DIGITS]}"
        return self.name

    @property
    def nominal(self) -> bool:
        """Whether this is the library's ``nominal``: no difference from the design."""
        return self.library and self.name == NOMINAL


def scenario_identity(scenario: Scenario, plant_name: str | None = None) -> ScenarioIdentity:
    """The identity of ``scenario``, compared with the library's scenario of its name.

    Parameters
    ----------
    scenario : Scenario
        A library or user scenario, or one already resolved for a plant (an agent's training
        scenario, a run's scenario).
    plant_name : str, optional
        Compare the two as they apply to this plant (:meth:`~scenarios.model.Scenario.for_plant`):
        a scenario resolved for a plant is the library's where it equals the library scenario
        resolved for that plant. Without it, the whole content (every plant's overrides) is compared.

    Returns
    -------
    ScenarioIdentity
        ``library`` true only where the content equals the library scenario of that name; its text
        is the name, with the digest added where the name is the library's and the content is not.
    """
    content = _content(scenario, plant_name)
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), allow_nan=True)
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    shipped = library_scenario(scenario.name)
    same = shipped is not None and _content(shipped, plant_name) == content
    return ScenarioIdentity(scenario.name, digest, same, shipped is not None)


def identified(scenario: Scenario, plant_name: str) -> Scenario:
    """``scenario`` resolved for the plant and named by its identity (:func:`scenario_identity`), so
    that a run, a robust folder or a tune that reads its ``name`` never shows a user's scenario as the
    library's."""
    resolved = scenario.for_plant(plant_name)
    return dataclasses.replace(resolved, name=str(scenario_identity(resolved, plant_name)))


def list_scenarios() -> list[str]:
    """Names of the library's scenarios, sorted."""
    return library_names()


def describe_scenarios() -> dict[str, str]:
    """Library name -> one-line description, sorted by name (``bench list``)."""
    return {name: load_scenario(name).description for name in list_scenarios()}


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A library scenario by name, or a user's scenario from a ``.toml`` file.

    Parameters
    ----------
    name_or_path : str or Path
        A name from :func:`list_scenarios`, or a path (anything ending in ``.toml`` or holding a
        path separator is read as a path).

    Raises
    ------
    ConfigError
        Unknown name (the message lists the valid ones), unreadable file (:class:`PathError`),
        malformed TOML, or a key or value the schema refuses (named with the file).
    """
    text_value = str(name_or_path)
    shipped = None if isinstance(name_or_path, Path) else library_scenario(text_value)
    if shipped is not None:
        return shipped
    path = validate.path(name_or_path, "scenario")
    if not (isinstance(name_or_path, Path) or path.suffix == ".toml" or len(path.parts) > 1):
        raise ConfigError(
            f"unknown scenario {text_value!r}; valid: {', '.join(library_names())}, or a path to a .toml file"
        )
    paths.require(path, "scenario file", kind="file")
    try:
        content = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise PathError.from_os(exc, path, "read the scenario file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"scenario file {path} is not UTF-8 text ({exc.reason})") from None
    return parse_toml(content, str(path), path.stem)


def check_fixed_truth(nominal: Plant, values: Mapping[str, float], option: str) -> dict[str, float]:
    """``values`` (parameters of the truth fixed by ``option``: ``--truth``, a ``--vary`` value), if
    the plant takes them on their own; else the error names the option and the value.

    Raises
    ------
    ConfigError
        If the nominal plant with ``values`` is refused (a mass of 0, a negative time constant).
    """
    if not values:
        return dict(values)
    try:
        nominal.with_params(**values)
    except ConfigError as exc:
        given = ", ".join(f"plant.{name}={value:g}" for name, value in values.items())
        raise ConfigError(f"{option} {given}: plant {nominal.name!r} refuses it ({exc})") from None
    return dict(values)
