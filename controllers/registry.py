"""Controllers by name: the built-in ones, those registered in code, and those of installed packages.

A factory has the signature ``make(plant, settings, spec) -> Controller`` (:class:`~controllers.base.
Controller`); ``settings`` is an instance of the controller's frozen settings dataclass, whose every
field is overridable as ``--set <name>.<field>=<value>`` in ``bench run`` and ``bench robust``. A
factory given as an import string is imported only when its controller is built, so ``bench list``
does not load CasADi or torch.

A package adds controllers without editing this project in either of two ways:

- at run time, ``register_controller("mine", make_mine, MineSettings, model_based=True,
  description="...")``, with ``make_mine`` a callable or its import string ``"my_pkg.ctrl:make"``
  (and optionally ``search_space=``: what a tune may change of it, :mod:`controllers.search`);
- at install time, an entry point in the group ``response_shaping_bench.controllers`` whose name is
  the controller's name and whose value is the import string of a :class:`ControllerEntry`, or of a
  function without arguments that returns one, e.g. in ``pyproject.toml``::

      [project.entry-points."response_shaping_bench.controllers"]
      mine = "my_pkg.bench_entry:ENTRY"

  The module it names is imported when the controller is first looked up or listed (its settings
  class and description are needed then), so keep it light and give the entry's factory as an
  import string. The registry names the entry by the entry point's name.

Built-in and run-time registrations take precedence over an entry point of the same name.
:data:`CLASSICAL` is the one list of the classical baselines that ``bench reproduce`` runs beside
TD3 (its report reads the names back from the stored plan).
"""

from __future__ import annotations

import dataclasses
import importlib
import keyword
import re
import typing
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from common import validate
from controllers.base import Controller, DecayTarget
from controllers.search import SearchSpace
from controllers.settings import (
    LQISettings,
    LQRSettings,
    MPCSettings,
    OffsetFreeMPCSettings,
    PIDSettings,
    PlaceSettings,
    TD3Settings,
)
from plants import ConfigError, Plant

ENTRY_POINT_GROUP = "response_shaping_bench.controllers"

Factory = Callable[[Plant, Any, DecayTarget], Controller]
SpaceFactory = Callable[[Plant, DecayTarget], SearchSpace]
"""``space(plant, spec) -> SearchSpace``: a family's search space on a plant (its bands read the
plant; its default point, the family's default design for ``spec``)."""


def _imported(target: str, what: str) -> Any:
    """The object an import string ``"module:name"`` names; ``what`` names it in messages."""
    module, sep, attr = target.partition(":")
    if not sep or not module or not attr:
        raise ConfigError(f"{what} must be 'module:function', got {target!r}")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"cannot load the {what} ({target!r}): {exc}") from None


@dataclass(frozen=True)
class ControllerEntry:
    """One registered controller family."""

    name: str
    """Registry name used on the command line (letters, digits and underscores)."""
    factory: str | Factory
    """The factory, or its import string ``"module:function"`` (imported when first built)."""
    settings: type
    """Frozen dataclass of its settings; every field has a default."""
    model_based: bool
    """Whether it reads the plant's model (TD3 does not)."""
    description: str
    """One line for ``bench list``."""
    variant_field: str | None = None
    """The settings field that a variant ``<name>@<value>`` sets to ``value`` by default (td3:
    ``agent``, so ``td3@table1-1+mismatch`` is the stored agent of that label); ``None``: the value
    only names the variant (its settings are the defaults, changed with ``--set <name>@<value>.<field>``)."""

    search_space: str | SearchSpace | SpaceFactory | None = None
    """What a tune may change of it (:class:`~controllers.search.SearchSpace`): the space itself, a
    factory ``space(plant, spec)`` of one, or the factory's import string (imported when first
    read); ``None``: the controller declares no search space."""

    def load(self) -> Factory:
        """The factory, imported if it was given as an import string.

        Raises
        ------
        ConfigError
            If the import string is malformed, its module cannot be imported or lacks the name.
        """
        if not isinstance(self.factory, str):
            return self.factory
        factory: Factory = _imported(self.factory, f"factory of controller {self.name!r}")
        return factory

    def space(self, plant: Plant, spec: DecayTarget | None = None) -> SearchSpace | None:
        """The controller's search space on ``plant`` (``spec``: ``DecayTarget()``, K = 1, if
        ``None``; it places the default point of a family whose default design reads K), or ``None``
        where it declares none.

        Raises
        ------
        ConfigError
            If the declaration cannot be imported, does not give a
            :class:`~controllers.search.SearchSpace`, or refuses the plant (e.g. PID on a plant with
            several inputs).
        """
        declared = self.search_space
        if declared is None or isinstance(declared, SearchSpace):
            return declared
        what = f"search space of controller {self.name!r}"
        factory = _imported(declared, what) if isinstance(declared, str) else declared
        space = factory(plant, spec or DecayTarget())
        if not isinstance(space, SearchSpace):
            raise ConfigError(
                f"the {what} gives {type(space).__name__}, not a controllers.search.SearchSpace"
            )
        return space


_BUILT_IN = (
    ControllerEntry(
        "place",
        "controllers.place:make",
        PlaceSettings,
        True,
        "pole placement (python-control place), poles from K",
        search_space="controllers.place:search_space",
    ),
    ControllerEntry(
        "lqr",
        "controllers.lqr:make",
        LQRSettings,
        True,
        "LQR (python-control dlqr/lqr) with reference feed-forward",
        search_space="controllers.lqr:search_space",
    ),
    ControllerEntry(
        "mpc",
        "controllers.mpc:make",
        MPCSettings,
        True,
        "MPC (CasADi), input bounds as constraints, Riccati terminal cost",
        search_space="controllers.mpc:search_space",
    ),
    ControllerEntry(
        "ofmpc",
        "controllers.ofmpc:make",
        OffsetFreeMPCSettings,
        True,
        "offset-free MPC (CasADi): input-disturbance model, Kalman filter or EKF on the output",
        search_space="controllers.ofmpc:search_space",
    ),
    ControllerEntry(
        "pid",
        "controllers.pid:make",
        PIDSettings,
        True,
        "PID with anti-windup; default gains from the model's linearisation and K (IMC or poles)",
        search_space="controllers.pid:search_space",
    ),
    ControllerEntry(
        "td3",
        "controllers.td3.controller:make",
        TD3Settings,
        False,
        "the paper's TD3 response-shaping agent, from the model store",
        "agent",
        search_space="controllers.td3.search:search_space",
    ),
    ControllerEntry(
        "lqi",
        "controllers.lqi:make",
        LQISettings,
        True,
        "LQR with integral action on the output error (python-control dlqr/lqr), anti-windup",
        search_space="controllers.lqi:search_space",
    ),
)

CLASSICAL: tuple[str, ...] = ("place", "lqr", "mpc", "pid")
"""The classical baselines ``bench reproduce`` runs beside TD3, each designed for the entry's K."""

_REGISTRY: dict[str, ControllerEntry] = {e.name: e for e in _BUILT_IN}
_PENDING: dict[str, EntryPoint] = {}
"""Entry points found but not yet imported, by name."""
_entry_points_loaded = False


def _find_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in _REGISTRY:
            _PENDING.setdefault(ep.name, ep)


def _resolve(name: str) -> ControllerEntry:
    """The entry of ``name``, importing its entry point on first use."""
    ep = _PENDING.pop(name, None)
    if ep is None:
        return _REGISTRY[name]
    where = f"entry point {name} = {ep.value!r} (group {ENTRY_POINT_GROUP})"
    try:
        loaded = ep.load()
        entry = loaded() if callable(loaded) and not isinstance(loaded, ControllerEntry) else loaded
    except Exception as exc:  # a broken third-party package: say which entry point, whatever failed
        raise ConfigError(f"cannot load the {where}: {type(exc).__name__}: {exc}") from None
    if not isinstance(entry, ControllerEntry):
        raise ConfigError(f"the {where} gives {type(entry).__name__}, not a ControllerEntry")
    entry = dataclasses.replace(entry, name=name)
    _check(entry)
    _REGISTRY[name] = entry
    return entry


def _check(entry: ControllerEntry) -> None:
    """Refuse an entry the CLI could not use; the message says what is valid."""
    if not entry.name.isidentifier() or keyword.iskeyword(entry.name):
        raise ConfigError(f"controller name must be letters, digits and underscores, got {entry.name!r}")
    settings = entry.settings
    if not (isinstance(settings, type) and dataclasses.is_dataclass(settings)):
        raise ConfigError(f"settings of controller {entry.name!r} must be a dataclass type, got {settings!r}")
    if not settings.__dataclass_params__.frozen:  # type: ignore[attr-defined]
        raise ConfigError(
            f"settings {settings.__name__} of controller {entry.name!r} must be frozen "
            "(@dataclass(frozen=True)): they are recorded with every result"
        )
    if not (callable(entry.factory) or isinstance(entry.factory, str)):
        raise ConfigError(
            f"factory of controller {entry.name!r} must be a callable or a 'module:function' string, "
            f"got {entry.factory!r}"
        )
    if not isinstance(entry.model_based, bool):
        raise ConfigError(f"model_based of controller {entry.name!r} must be True or False")
    validate.text(entry.description, f"description of controller {entry.name!r}")
    space = entry.search_space
    if not (space is None or isinstance(space, SearchSpace | str) or callable(space)):
        raise ConfigError(
            f"search_space of controller {entry.name!r} must be a SearchSpace, a factory "
            f"space(plant, spec), its 'module:function' string or None, got {space!r}"
        )


def register_controller(
    name: str,
    factory: str | Factory,
    settings: type,
    *,
    model_based: bool,
    description: str,
    search_space: str | SearchSpace | SpaceFactory | None = None,
    overwrite: bool = False,
) -> ControllerEntry:
    """Make a controller available by ``name`` to :func:`make_controller`, the harness and ``bench``.

    Parameters
    ----------
    name : str
        Registry name (letters, digits and underscores).
    factory : callable or str
        ``make(plant, settings, spec) -> Controller``, or its import string ``"module:function"``.
    settings : type
        Frozen dataclass of the controller's settings; every field needs a default.
    model_based : bool
        Whether the controller reads the plant's model.
    description : str
        One line for ``bench list``.
    search_space : SearchSpace, callable, str or None
        What a tune may change of it: a :class:`~controllers.search.SearchSpace`, a factory
        ``space(plant, spec) -> SearchSpace`` (bands that depend on the plant), or the factory's
        import string; ``None``: none (the controller cannot be tuned).
    overwrite : bool
        Replace an existing registration instead of raising.

    Returns
    -------
    ControllerEntry
        The registered entry.
    """
    entry = ControllerEntry(name, factory, settings, model_based, description, search_space=search_space)
    _check(entry)
    _find_entry_points()
    if name in list_controllers() and not overwrite:
        raise ConfigError(f"controller {name!r} is already registered (pass overwrite=True to replace it)")
    _PENDING.pop(name, None)
    _REGISTRY[name] = entry
    return entry


def unregister_controller(name: str) -> None:
    """Remove a registration (tests use it to clean up); an unknown name is ignored."""
    _REGISTRY.pop(name, None)
    _PENDING.pop(name, None)


def list_controllers() -> list[str]:
    """Names of every registered controller: built-in and run-time ones in registration order, then
    those of entry points."""
    _find_entry_points()
    return [*_REGISTRY, *(n for n in _PENDING if n not in _REGISTRY)]


def get_controller(name: str) -> ControllerEntry:
    """The entry registered as ``name``.

    Raises
    ------
    ConfigError
        If no controller has that name (the message lists the valid ones), or its entry point
        cannot be loaded.
    """
    parsed = ControllerName.parse(name)
    if parsed.base not in list_controllers():
        raise ConfigError(f"unknown controller {parsed.base!r}; valid: {', '.join(list_controllers())}")
    if VARIANT in name:
        return _variant(_resolve(parsed.base), name, parsed.variant)
    return _resolve(name)


SHOWN = "td3,pid,place,lqr,mpc"
"""The controllers a printed or recorded command runs beside an agent, and the example of the help
texts: the paper's TD3 and the four classical families (one list, read wherever a command is made)."""
VARIANT = "@"
"""Separates a controller's name from a variant: ``td3@LABEL`` is a second TD3 controller in the same
run (its results are labelled ``td3@LABEL``), whose settings default to the entry's
:attr:`ControllerEntry.variant_field` set to ``LABEL``."""
VARIANT_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+/-]{0,127}")
"""What may follow ``@``: a label (letters, digits, ``. _ + - /``), 1 to 128 characters."""


@dataclass(frozen=True)
class ControllerName:
    """A name of ``--controllers``: a registered controller, or a variant of one (``td3@LABEL``)."""

    base: str
    """The registered controller's name."""
    variant: str = ""
    """What follows :data:`VARIANT` (``""``: the controller itself)."""

    @classmethod
    def parse(cls, text: str) -> ControllerName:
        """``"td3@table1-1/population-seed0"`` -> base ``td3``, variant ``table1-1/population-seed0``."""
        base, _, variant = text.partition(VARIANT)
        return cls(base, variant)

    def __str__(self) -> str:
        return f"{self.base}{VARIANT}{self.variant}" if self.variant else self.base


_VARIANTS: dict[str, ControllerEntry] = {}
"""Variants made so far, by full name (one settings class each, so that isinstance checks hold)."""


def _variant(entry: ControllerEntry, name: str, value: str) -> ControllerEntry:
    """The entry of ``<entry.name>@<value>``: the same factory, settings whose ``variant_field``
    defaults to ``value`` (validated by the settings class)."""
    made = _VARIANTS.get(name)
    if made is not None and made.factory == entry.factory:
        return made
    if not VARIANT_PATTERN.fullmatch(value):
        raise ConfigError(
            f"controller {name!r}: after {VARIANT!r} give a label of letters, digits, '.', '_', '+', '-' or "
            f"'/' (e.g. td3@table1-1+mismatch), got {value!r}"
        )
    settings = entry.settings
    if entry.variant_field is not None:
        hints = typing.get_type_hints(settings)
        fields = [(entry.variant_field, hints[entry.variant_field], dataclasses.field(default=value))]
        settings = dataclasses.make_dataclass(settings.__name__, fields, bases=(settings,), frozen=True)
        settings.__doc__ = entry.settings.__doc__
        settings()  # the value is checked by the settings' own validation, now
    made = dataclasses.replace(entry, name=name, settings=settings)
    _VARIANTS[name] = made
    return made


class _Controllers(Mapping[str, ControllerEntry]):
    """Read-only live view of the registry (register with :func:`register_controller`)."""

    def __getitem__(self, name: str) -> ControllerEntry:
        if name not in list_controllers():
            raise KeyError(name)
        return _resolve(name)

    def __iter__(self) -> Iterator[str]:
        return iter(list_controllers())

    def __len__(self) -> int:
        return len(list_controllers())


CONTROLLERS: Mapping[str, ControllerEntry] = _Controllers()
"""Every registered controller by name, in the order of :func:`list_controllers` (a live view)."""


def make_controller(
    name: str, plant: Plant, settings: Any = None, spec: DecayTarget | None = None
) -> Controller:
    """Build controller ``name`` for ``plant`` with ``settings`` (defaults if ``None``).

    Raises
    ------
    ConfigError
        For an unknown name, settings of the wrong class, a design the controller refuses, or a
        factory that does not return a :class:`~controllers.base.Controller`. The controller's
        ``name`` is set to ``name`` (results are labelled by it).
    """
    entry = get_controller(name)
    settings = entry.settings() if settings is None else settings
    if not isinstance(settings, entry.settings):
        raise ConfigError(f"{name} needs {entry.settings.__name__}, got {type(settings).__name__}")
    controller = entry.load()(plant, settings, spec or DecayTarget())
    if not isinstance(controller, Controller):
        raise ConfigError(
            f"the factory of controller {name!r} returned {type(controller).__name__}, which lacks "
            "name, status, design, reset() or make_step() (see controllers.base.Controller)"
        )
    if controller.name != name:
        # Results are labelled by the name the controller was asked for, also when one factory
        # serves several registrations (as plants are).
        try:
            controller.name = name
        except AttributeError:
            raise ConfigError(
                f"controller {name!r} built a controller named {controller.name!r} whose name cannot be "
                f"set: name it {name!r}"
            ) from None
    return controller
