"""Robustness scenarios by name: the library (``bench/scenarios/*.toml``) and a user's TOML files.

A scenario is data (:mod:`scenarios.model`: its file format, every key, is documented there) and
draws its episodes through :func:`scenarios.episodes.draw_episodes`; both live below
``controllers`` so that training under a scenario uses the same definitions as evaluation. This
module adds what only the bench needs: the list of named scenarios (:func:`list_scenarios`,
:func:`describe_scenarios`; the library itself and what identifies a scenario are
:mod:`scenarios.library`), :func:`load_scenario` (a name or a path) and :func:`check_fixed_truth`
(a truth value fixed on the command line). The data model and the
episode draws are re-exported here, so ``from bench.scenario import Scenario, draw_episodes`` keeps
working.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from common import paths, validate
from common.errors import ConfigError, PathError
from plants import Plant
from scenarios.episodes import Episode, draw_episodes
from scenarios.library import library_names, library_scenario, parse_toml
from scenarios.model import (
    ALL_PARAMETERS,
    DEFAULT_MIN_STEP,
    DISTRIBUTIONS,
    LOAD_KINDS,
    SECTIONS,
    Box,
    LoadDisturbance,
    MeasurementNoise,
    ParameterChange,
    PlantOverride,
    ProcessNoise,
    Scenario,
    parse_scenario,
)

__all__ = [
    "ALL_PARAMETERS",
    "DEFAULT_MIN_STEP",
    "DISTRIBUTIONS",
    "LOAD_KINDS",
    "SECTIONS",
    "Box",
    "Episode",
    "LoadDisturbance",
    "MeasurementNoise",
    "ParameterChange",
    "PlantOverride",
    "ProcessNoise",
    "Scenario",
    "check_fixed_truth",
    "describe_scenarios",
    "draw_episodes",
    "list_scenarios",
    "load_scenario",
    "parse_scenario",
]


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
