"""Run configuration: frozen, typed, resolved once and written into every result.

``--set key=value`` overrides reach three places:

- ``K=4``, ``seed=1``, ``threads=1``: the run itself (the specification ``e' + K e = 0``, the seed
  recorded with it, and the thread count);
- ``plant.dt=0.01``, ``plant.x0=0.5,0``, ``plant.y_ref=1``, ``plant.u_low=-2``, ``plant.u_high=2``,
  ``plant.integrator=rk4``, and any named parameter such as ``plant.wn=2``: the plant;
- ``<controller>.<field>=value``, e.g. ``lqr.Q=1,0.1`` or ``mpc.horizon=20``: a controller's settings.

The plant these build is the *nominal* one: every controller is designed on it. What the harness
simulates is an episode of a scenario (:mod:`bench.scenario`): ``bench run --scenario S --seed N
--episode I`` runs episode ``I`` of seed ``N`` (the default, the ``nominal`` scenario's episode 0, is
the nominal plant from its ``x0`` to its ``y_ref`` without disturbances), and ``--truth
plant.<parameter>=value`` sets a parameter of that episode's simulated plant only (the replay of a
robustness grid's episode).

Values are parsed by the type of the field they set; tuples are comma-separated, ``none`` restores a
derived default; every value goes through :mod:`common.validate` (non-finite numbers, empty list
entries and out-of-range sizes are refused).
"""

from __future__ import annotations

import dataclasses
import shlex
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from common import validate
from common.limits import MAX_SEED, MAX_STEPS, MAX_THREADS, MIN_STEPS
from controllers import DecayTarget, get_controller, list_controllers
from controllers.registry import VARIANT, ControllerName
from controllers.td3.presets import default_preset, get_preset
from plants import ConfigError, Plant, make_plant
from scenarios.library import check_fixed_truth, identified, load_scenario
from scenarios.model import Scenario

PLANT_STEPS: Mapping[str, int] = types.MappingProxyType(
    {"first_order": 200, "second_order": 400, "pendulum": 200}
)
"""Closed-loop horizon in samples of a run without ``--preset`` (long enough to settle at the
default K); with a preset, the preset's episode length (the paper's test condition)."""
FALLBACK_STEPS = 200
"""Horizon for a plant registered by a user."""
FALLBACK_K = 1.0
"""K for a plant without a default preset."""


def default_k(plant: str) -> float:
    """K of the plant's default preset (Table I-1, II-2, III-3), or :data:`FALLBACK_K`."""
    preset = default_preset(plant)
    return FALLBACK_K if preset is None else preset.K


_PLANT_FIELDS = ("dt", "x0", "y_ref", "u_low", "u_high", "integrator")


@dataclass(frozen=True)
class RunConfig:
    """Everything that determines a ``bench run``; the resolved form is stored with its results."""

    plant: str
    """Registry name of the plant."""
    controllers: tuple[str, ...]
    """Registry names of the controllers, in the order they run and are reported."""
    steps: int
    """Closed-loop horizon in samples."""
    target: DecayTarget
    """The decay target (K) the controllers are designed for (the success constraints are a robust
    run's ``spec``, :class:`bench.core.spec.Spec`)."""
    preset: str | None = None
    """Paper preset named with ``--preset``: it sets K, the horizon and the TD3 policy."""
    seed: int = 0
    """The seed of the scenario's episodes (``--seed``, or ``--set seed=``): episode ``i`` draws its
    truth, start, reference and disturbances from ``SeedSequence([seed, i])``. Nothing else draws from
    it (the nominal scenario draws nothing): the classical controllers are deterministic, and the
    stored TD3 policy is chosen by its own training seed, ``td3.seed``."""
    threads: int = 1
    """Threads the numerical libraries may use during the run (BLAS through threadpoolctl; torch's
    ``set_num_threads`` for learned controllers): the count can change results, so it is fixed and
    recorded."""
    plant_overrides: Mapping[str, Any] = field(default_factory=dict)
    """Plant fields and parameters changed from the plant's defaults."""
    settings: Mapping[str, Any] = field(default_factory=dict)
    """Settings dataclass per controller name."""
    scenario: Scenario = field(default_factory=lambda: load_scenario("nominal"))
    """The scenario whose episode runs, resolved for the plant and named by its identity
    (:func:`scenarios.library.identified`: a user's file named like a library scenario but with other
    content is ``<name>-<digest>``); the library's ``nominal`` by default."""
    episode: int = 0
    """The index of the episode that runs (``--episode``)."""
    truth: Mapping[str, float] = field(default_factory=dict)
    """Parameters of the episode's simulated plant set to fixed values (``--truth``); the design
    (:meth:`build_plant`) does not see them."""

    def build_plant(self) -> Plant:
        """The plant with the overrides applied (validated)."""
        return apply_plant_overrides(make_plant(self.plant), self.plant_overrides)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (settings as field dicts)."""
        return {
            "preset": self.preset,
            "steps": self.steps,
            "target": dataclasses.asdict(self.target),
            "seed": self.seed,
            "threads": self.threads,
            "plant_overrides": dict(self.plant_overrides),
            "controllers": {n: _recorded(dataclasses.asdict(s)) for n, s in self.settings.items()},
            "scenario": self.scenario.to_dict(),
            "episode": self.episode,
            "truth_overrides": dict(self.truth),
        }


def _recorded(value: Any) -> Any:
    """Settings as JSON data: a complex number (a pole of a conjugate pair) as its text ``a+bj``
    (:func:`common.validate.pole_text`, which ``--set`` reads back), everything else as it is."""
    if isinstance(value, complex):
        return validate.pole_text(value)
    if isinstance(value, dict):
        return {k: _recorded(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_recorded(v) for v in value]
    return value


def apply_plant_overrides(plant: Plant, overrides: Mapping[str, Any]) -> Plant:
    """A validated copy of ``plant`` with fields (``dt``, ``x0``, ...) and named parameters changed."""
    fields = {k: v for k, v in overrides.items() if k in _PLANT_FIELDS}
    params = {k: v for k, v in overrides.items() if k not in _PLANT_FIELDS}
    return plant.replace(**fields).with_params(**params)


def parse_controllers(text: str) -> tuple[str, ...]:
    """``"place,lqr"`` -> ``("place", "lqr")``: distinct registered names, no empty entry.

    A name may carry a variant, ``td3@LABEL`` (:data:`controllers.registry.VARIANT`): another
    instance of the controller, labelled so in the results, whose settings default to the variant's
    (for td3: the agent ``LABEL``), so that two agents run side by side (``td3,td3@LABEL``).
    """
    names = validate.name_list(text, "--controllers", what="controller")
    valid = list_controllers()
    unknown = [name for name in names if ControllerName.parse(name).base not in valid]
    if unknown:
        raise ConfigError(
            f"unknown controller(s) {', '.join(unknown)} in --controllers; valid: {', '.join(valid)} "
            f"(each also as <name>{VARIANT}<label>, e.g. td3{VARIANT}table1-1+mismatch)"
        )
    for name in names:
        get_controller(name)  # a variant's value is checked by its settings
    return names


def _tuple(text: str, hint: Any, key: str) -> tuple[Any, ...]:
    (item, *_) = typing.get_args(hint) or (float,)
    if item is int:
        return validate.integer_list(text, key, low=None, high=None, distinct=False)
    if item is complex:
        return validate.poles(text, key)
    return validate.numbers(text, key)


def parse_value(text: str, hint: Any, key: str) -> Any:
    """Parse ``text`` as the type ``hint`` (float, int, bool, str, tuple of floats or ints, optional).

    The range of a value is checked by the settings class it goes into; here only its type.
    """
    args = typing.get_args(hint)
    if type(None) in args:
        if text.strip().lower() == "none":
            return None
        hint = next(a for a in args if a is not type(None))
    if typing.get_origin(hint) is tuple:
        return _tuple(text, hint, key)
    parsers: dict[Any, Callable[[str, str], Any]] = {
        float: validate.number,
        int: validate.integer,
        bool: validate.boolean,
    }
    if hint in parsers:
        return parsers[hint](text, key)
    return validate.text(text, key)


def _positive_int(text: str, key: str) -> int:
    return validate.integer(text, key, low=1, high=MAX_THREADS)


def _rate(text: str, key: str) -> float:
    return validate.number(text, key, low=0, low_open=True, unit="1/s")


_RUN_KEYS: dict[str, Callable[[str, str], float | int]] = {
    "K": _rate,
    "seed": validate.seed,
    "threads": _positive_int,
}
"""Run-level ``--set`` keys and their parsers."""


def setting_owner(key: str, controllers: Iterable[str]) -> tuple[str, str]:
    """``(head, field)`` of a ``--set`` key: the controller among ``controllers`` it sets, else the
    part before the first dot (``plant``, or an unknown name).

    A variant's label may hold dots (``td3@k0.5-1a2b3c4d.seed=1``): the longest controller name that
    prefixes the key wins.
    """
    named = [n for n in controllers if key.startswith(f"{n}.") and len(key) > len(n) + 1]
    if named:
        head = max(named, key=len)
        return head, key[len(head) + 1 :]
    head, _, tail = key.partition(".")
    return head, tail


def split_assignments(assignments: Sequence[str], option: str = "--set") -> list[tuple[str, str]]:
    """``["key=value", ...]`` -> ``[("key", "value"), ...]``: the keys stripped, the values as given.

    The one reader of repeatable ``key=value`` options (``--set``, ``--truth``): a key given twice is
    refused, since taking one of the two values would silently drop the other.
    """
    pairs: dict[str, tuple[str, str]] = {}
    for assignment in assignments:
        key, sep, value = assignment.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{option} takes key=value, got {assignment!r}")
        key = validate.text(key, f"{option} key")
        if key in pairs:
            raise ConfigError(
                f"{option} gives {key} twice ({pairs[key][1]!r} and {assignment!r}); give each key once"
            )
        pairs[key] = (value, assignment)
    return [(key, value) for key, (value, _) in pairs.items()]


def parse_plant_override(name: str, value: str, key: str) -> Any:
    """The value of ``--set plant.<name>=value``: a field (``dt``, ``x0``, ...) or a parameter."""
    if name == "integrator":
        return validate.text(value, key)
    if name == "dt":
        return validate.number(value, key, low=0, low_open=True, unit="seconds")
    if name in _PLANT_FIELDS:
        return validate.numbers(value, key)
    return validate.number(value, key)


def _settings_override(current: Any, field_name: str, value: str, key: str) -> Any:
    hints = typing.get_type_hints(type(current))
    if field_name not in hints:
        valid = ", ".join(f.name for f in dataclasses.fields(current))
        raise ConfigError(f"unknown setting {key!r}; valid for {key.split('.')[0]}: {valid}")
    return dataclasses.replace(current, **{field_name: parse_value(value, hints[field_name], key)})


def parse_truth(assignments: Sequence[str], nominal: Plant) -> dict[str, float]:
    """``["plant.zeta=0.3"]`` (``--truth``) -> ``{"zeta": 0.3}``: named parameters of the plant."""
    truth: dict[str, float] = {}
    valid = ", ".join(f"plant.{p}" for p in nominal.params) or "none (the plant has no parameters)"
    for assignment in assignments:
        if not assignment.strip().startswith("plant.") or "=" not in assignment:
            raise ConfigError(f"--truth takes plant.<parameter>=value, got {assignment!r}; valid: {valid}")
    for key, value in split_assignments(assignments, "--truth"):
        name = key.removeprefix("plant.")
        if name not in nominal.params:
            raise ConfigError(f"--truth takes plant.<parameter>=value, got {key}={value}; valid: {valid}")
        truth[name] = validate.number(value, f"--truth {key}")
    return check_fixed_truth(nominal, truth, "--truth")


def _episode_fields(
    nominal: Plant, run_seed: int | None, seed: object, scenario: str, episode: object, truth: Sequence[str]
) -> dict[str, Any]:
    """The seed, scenario, episode and truth overrides of a run, validated."""
    chosen = 0 if run_seed is None else run_seed
    if seed is not None:
        chosen = validate.seed(seed, "--seed")
        if run_seed is not None and run_seed != chosen:
            raise ConfigError(f"--seed {chosen} and --set seed={run_seed} disagree; give the seed once")
    return {
        "seed": chosen,
        "scenario": identified(load_scenario(validate.text(scenario, "--scenario")), nominal.name),
        "episode": validate.integer(episode, "--episode", low=0, high=MAX_SEED),
        "truth": parse_truth(truth, nominal),
    }


def resolve(
    plant: str,
    controllers: str,
    *,
    steps: int | None = None,
    preset: str | None = None,
    overrides: Sequence[str] = (),
    scenario: str = "nominal",
    seed: object = None,
    episode: object = 0,
    truth: Sequence[str] = (),
) -> RunConfig:
    """Build a validated :class:`RunConfig` from command-line style inputs.

    ``seed`` (``--seed``) and ``--set seed=`` name the same seed: giving both with different values
    is refused.

    Raises
    ------
    ConfigError
        On any unknown name or invalid value; the message says what is valid.
    """
    names = parse_controllers(controllers)
    make_plant(plant)  # unknown plant names fail here, listing the valid ones
    K, default_steps = default_k(plant), PLANT_STEPS.get(plant, FALLBACK_STEPS)
    settings = {n: get_controller(n).settings() for n in names}
    if preset is not None:
        chosen = get_preset(preset, plant)
        K, default_steps = chosen.K, chosen.episode_steps
        if "td3" in settings:
            settings["td3"] = dataclasses.replace(settings["td3"], preset=preset)
    run: dict[str, Any] = {"K": K, "seed": None, "threads": 1}
    plant_overrides: dict[str, Any] = {}
    for key, value in split_assignments(overrides):
        head, tail = setting_owner(key, settings)
        if key in _RUN_KEYS:
            run[key] = _RUN_KEYS[key](value, key)
        elif head == "plant" and tail:
            plant_overrides[tail] = parse_plant_override(tail, value, key)
        elif head in settings and tail:
            settings[head] = _settings_override(settings[head], tail, value, key)
        else:
            groups = ", ".join(
                ["K", "seed", "threads", "plant.<field or parameter>", *(f"{n}.<field>" for n in names)]
            )
            raise ConfigError(f"unknown setting {key!r}; valid: {groups}")
    steps = validate.integer(
        default_steps if steps is None else steps, "--steps", low=MIN_STEPS, high=MAX_STEPS
    )
    target = DecayTarget(K=run["K"])
    config = RunConfig(plant, names, steps, target, preset, 0, run["threads"], plant_overrides, settings)
    nominal = config.build_plant()  # validate the overrides now, before anything runs
    fields = _episode_fields(nominal, run["seed"], seed, scenario, episode, truth)
    return dataclasses.replace(config, **fields)


@dataclass(frozen=True)
class RunArguments:
    """The arguments of one ``bench run`` as typed values: :meth:`config` resolves the run from them
    (no command line is parsed back), :meth:`command` prints the same run for a user."""

    plant: str
    """``--plant``."""
    controllers: str
    """``--controllers``, comma-separated."""
    overrides: tuple[str, ...] = ()
    """The ``--set`` assignments, in order."""
    steps: int | None = None
    """``--steps`` (``None``: the plant's or preset's horizon, not printed)."""

    def config(self) -> RunConfig:
        """The run, resolved (:func:`resolve`)."""
        return resolve(self.plant, self.controllers, steps=self.steps, overrides=self.overrides)

    def words(self) -> list[str]:
        """The options of the command line: ``--plant``, ``--controllers``, every ``--set``, ``--steps``."""
        words = ["--plant", self.plant, "--controllers", self.controllers]
        for assignment in self.overrides:
            words += ["--set", assignment]
        return words if self.steps is None else [*words, "--steps", str(self.steps)]

    def command(self) -> str:
        """``bench run ...``, quoted for a POSIX shell."""
        return shlex.join(["bench", "run", *self.words()])


def agent_run(agent: Any, label: str, *, steps: int | None = None, store: str | None = None) -> RunArguments:
    """The ``bench run`` that evaluates the stored agent of ``agent`` (an
    :class:`~controllers.td3.agent.AgentConfig`) under ``label``: on its plant (its ``--set plant.*``),
    at its K, beside the classical designs a printed command shows (:data:`controllers.registry.SHOWN`),
    from ``store`` where the default store does not find it."""
    from controllers.registry import SHOWN
    from controllers.td3.agent import plant_identity
    from controllers.td3.identity import differences, plant_override_words

    found = differences(agent.plant, plant_identity(make_plant(agent.plant_name)))
    overrides = [f"K={agent.K!r}", *plant_override_words(found), f"td3.agent={label}"]
    if store is not None:
        overrides.append(f"td3.store={store}")
    return RunArguments(agent.plant_name, SHOWN, tuple(overrides), steps)
