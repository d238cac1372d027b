"""The episodes of a scenario: each episode's truth, initial state, reference and disturbances,
drawn before any controller runs.

Common random numbers: episode ``i`` of seed ``s`` draws from ``SeedSequence([s, i]).spawn(6)``, one
generator per part of the scenario in the order truth, initial, reference, noise, load, process. A
part draws only from its own generator, and the truth draws one uniform and one normal variate for
every parameter of the plant whatever the scenario does with them. So enabling noise does not change
the truths, narrowing one parameter's spread does not change another's draw, every controller gets
the same :class:`Episode`, and a rerun is bit-identical.

What needs the plant is checked here, before anything is drawn (parameter names, vector lengths) or
on the first episode that shows it (a drawn truth outside the plant's valid range of a parameter,
:attr:`plants.Plant.ranges`, unless the scenario's ``sign_may_change`` allows it; a truth the
:class:`~plants.Plant` refuses; a reference no steady input inside the bounds can hold); the error
names the scenario's file and key, the episode and the drawn value. Every command that draws
episodes (``bench run``, ``bench robust``, ``bench train --scenario``, ``bench tune --scenario``)
draws them here, so each gets the same checks.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from common import validate
from common.errors import ConfigError
from common.limits import MAX_SEED, MAX_STEPS
from plants import Plant, equilibrium
from scenarios.disturbances import Disturbances
from scenarios.loads import DrawnLoad, check_load, draw_load
from scenarios.parsing import broadcast

if TYPE_CHECKING:
    from scenarios.model import Box, ParameterChange, Scenario

__all__ = [
    "COMPONENTS",
    "EVALUATION",
    "TRAINING",
    "Episode",
    "draw_episodes",
    "episode_generators",
]

COMPONENTS = ("truth", "initial", "reference", "noise", "load", "process")
"""The parts of an episode with their own generator, in the order they are spawned."""
EVALUATION = 0
"""The stream of evaluation episodes (``bench run``, ``bench robust``): ``SeedSequence([s, i])``."""
ALL_PARAMETERS_KEY = '"*"'
"""The ``[truth]`` entry for every parameter as a key of the file (quoted: ``truth."*"``)."""
TRAINING = 1
"""The stream of training episodes (``bench train --scenario``): episode ``e`` of an agent of seed
``s`` draws from ``SeedSequence([s, e, 1])``. SeedSequence mixes a missing entropy word as 0, so
``[s, i]`` is ``[s, i, 0]``: the two streams differ in their entropy for every seed and index, and a
training episode never repeats an evaluation episode."""


@dataclass(frozen=True)
class Episode:
    """One episode of a scenario, shared by every controller (its arrays are read-only)."""

    index: int
    """Episode index ``i`` (with ``seed``, what the draws are derived from)."""
    seed: int
    """The run's seed ``s``; ``bench run --seed s --episode i`` replays the episode."""
    truth: Plant
    """The simulated plant: the nominal one with the drawn parameters (the nominal object itself
    when the scenario changes no parameter)."""
    x0: np.ndarray
    """Initial state, shape (n_x,)."""
    reference: np.ndarray
    """Output reference, shape (n_y,)."""
    disturbances: Disturbances
    """Measurement noise, load and process noise (all fields None when the scenario has none)."""
    load: DrawnLoad | None = None
    """The step, impulse, ramp or sequence load the episode drew (times and sizes); None without a
    load or for white noise (whose draws are :attr:`Disturbances.load` itself)."""
    vary_value: float | None = None
    """The value a robustness grid fixed in the truth (``bench robust --vary``), ``None`` without a
    grid; not part of :meth:`describe`, which records what was drawn."""

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable record: episode, seed, the truth's params, x0 and reference, and the
        drawn load (:meth:`DrawnLoad.describe`) where the episode has one."""
        out = {
            "episode": self.index,
            "seed": self.seed,
            "params": dict(self.truth.params),
            "x0": self.x0.tolist(),
            "reference": self.reference.tolist(),
        }
        return out | ({} if self.load is None else {"load": self.load.describe()})


def episode_generators(seed: int, index: int, stream: int = EVALUATION) -> dict[str, np.random.Generator]:
    """One generator per component (:data:`COMPONENTS`) for episode ``index`` of ``seed`` in
    ``stream`` (:data:`EVALUATION` or :data:`TRAINING`)."""
    entropy = [seed, index] if stream == EVALUATION else [seed, index, stream]
    children = np.random.SeedSequence(entropy).spawn(len(COMPONENTS))
    return {name: np.random.default_rng(child) for name, child in zip(COMPONENTS, children, strict=True)}


def draw_episodes(
    scenario: Scenario,
    nominal: Plant,
    steps: int,
    *,
    seed: int,
    episodes: Sequence[int],
    truth_overrides: Mapping[str, float] | None = None,
    stream: int = EVALUATION,
) -> list[Episode]:
    """The episodes ``episodes`` of ``scenario`` on the plant ``nominal``.

    Parameters
    ----------
    scenario : Scenario
        The scenario; its override for ``nominal.name`` is applied here.
    nominal : Plant
        The nominal plant (with the run's overrides): the truth is derived from it, and the
        initial state and reference default to its ``x0`` and ``y_ref``.
    steps : int
        Samples per episode: the length of the noise and load arrays, shape (steps, ...).
    seed : int
        The run's seed.
    episodes : sequence of int
        Distinct episode indices (>= 0), e.g. ``range(20)`` or ``[7]`` to replay one.
    truth_overrides : mapping of str to float, optional
        Parameters of the truth set to fixed values after the scenario's draws (a robustness grid).
    stream : int
        :data:`EVALUATION` (default) or :data:`TRAINING`: which family of episodes is drawn.

    Returns
    -------
    list of Episode
        In the order of ``episodes``.

    Raises
    ------
    ConfigError
        An unknown parameter, a vector whose length fits neither one nor the plant's components, a
        drawn truth the plant refuses, or a drawn reference that no steady input inside the bounds
        can hold (the scenario's reference spread is too large for this plant).
    """
    steps = validate.integer(steps, "steps", low=1, high=MAX_STEPS)
    seed = validate.seed(seed)
    indices = _indices(episodes)
    overrides = _truth_overrides(truth_overrides or {}, nominal)
    if stream not in (EVALUATION, TRAINING):
        raise ConfigError(
            f"stream must be EVALUATION ({EVALUATION}) or TRAINING ({TRAINING}), got {stream!r}"
        )
    drawer = _Drawer(scenario, nominal, steps, seed, overrides, stream)
    return [drawer.episode(index) for index in indices]


def _indices(episodes: Sequence[int]) -> list[int]:
    # Not validate.integer_list: its cap is for lists typed on a command line, not for range(N).
    indices = [validate.integer(i, "episode index", low=0, high=MAX_SEED) for i in episodes]
    if not indices:
        raise ConfigError("episodes needs at least one episode index, got none")
    repeated = sorted(i for i, count in Counter(indices).items() if count > 1)
    if repeated:
        raise ConfigError(f"episodes lists {', '.join(map(str, repeated))} more than once; give each once")
    return indices


def _truth_overrides(overrides: Mapping[str, float], nominal: Plant) -> dict[str, float]:
    unknown = [name for name in overrides if name not in nominal.params]
    if unknown:
        raise ConfigError(
            f"unknown parameter(s) {', '.join(map(repr, unknown))} of plant {nominal.name!r} to vary; "
            f"valid: {', '.join(nominal.params) or '(none)'}"
        )
    return {name: validate.number(value, f"parameter {name}") for name, value in overrides.items()}


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


class _Drawer:
    """The scenario resolved for one plant and checked against it, ready to draw episodes."""

    def __init__(
        self,
        scenario: Scenario,
        nominal: Plant,
        steps: int,
        seed: int,
        overrides: Mapping[str, float],
        stream: int = EVALUATION,
    ) -> None:
        self.nominal, self.steps, self.seed, self.overrides = nominal, steps, seed, overrides
        self.stream = stream
        self.plan = scenario.for_plant(nominal.name)
        # A key in messages says where it was set: in the section itself or in the plant's override
        # (also where the scenario was resolved for the plant before it came here).
        self.keys = {name: self.plan.key(name) for name in COMPONENTS}
        self.where = f"scenario file {scenario.source}" if scenario.source else f"scenario {scenario.name!r}"
        self.feasible: set[tuple[float, ...]] = set()
        try:
            self.changes = self._changes()
            self._check_lengths()
        except ConfigError as exc:
            raise ConfigError(f"{self.where}: {exc}") from None

    # -- checks against the plant ---------------------------------------------------------------
    def _changes(self) -> dict[str, ParameterChange]:
        """The change of each plant parameter ("*" filled in; a named entry wins)."""
        params, truth = list(self.nominal.params), self.plan.truth
        unknown = [name for name in truth if name != "*" and name not in params]
        if unknown:
            raise ConfigError(
                f"{self.keys['truth']}.{unknown[0]}: plant {self.nominal.name!r} has no parameter "
                f'{unknown[0]!r}; valid: {", ".join(params) or "(none)"}, or "*" for every one'
            )
        wildcard = truth.get("*")
        picked = {name: truth.get(name, wildcard) for name in params}
        return {name: change for name, change in picked.items() if change is not None}

    def _check_lengths(self) -> None:
        plant, plan = self.nominal, self.plan
        vectors: list[tuple[tuple[float, ...] | None, str, tuple[str, ...]]] = []
        for name, box in (("initial", plan.initial), ("reference", plan.reference)):
            names = plant.state_names if name == "initial" else plant.output_names
            if box is not None:
                vectors += [(box.center, f"{self.keys[name]}.center", names)]
                vectors += [(box.spread, f"{self.keys[name]}.spread", names)]
        if plan.noise is not None:
            vectors.append((plan.noise.std, f"{self.keys['noise']}.std", plant.state_names))
        if plan.process is not None:
            vectors.append((plan.process.std, f"{self.keys['process']}.std", plant.state_names))
        if plan.load is not None:
            check_load(plan.load, self.keys["load"], plant)
        for values, key, names in vectors:
            if values is not None:
                self._broadcast(values, key, names)

    def _broadcast(self, values: tuple[float, ...], key: str, names: tuple[str, ...]) -> np.ndarray:
        return broadcast(values, key, names, self.nominal.name)

    # -- one episode ------------------------------------------------------------------------------
    def episode(self, index: int) -> Episode:
        rng = episode_generators(self.seed, index, self.stream)
        plant, plan = self.nominal, self.plan
        truth = self._truth(rng["truth"], index)
        x0 = self._vector(plan.initial, plant.x0, plant.state_names, rng["initial"], "initial")
        reference = self._vector(
            plan.reference, plant.y_ref, plant.output_names, rng["reference"], "reference"
        )
        if plan.reference is not None:
            self._check_reference(reference, index)
        load, drawn_load = draw_load(plan.load, plant, self.steps, rng["load"])
        fields = {**self._noise(rng["noise"]), "load": load}
        if plan.process is not None and plan.process.drawn:
            std = self._broadcast(plan.process.std, "", plant.state_names)
            fields["process"] = std * rng["process"].standard_normal((self.steps, plant.n_x))
        disturbances = Disturbances(**{k: v if v is None else _read_only(v) for k, v in fields.items()})
        try:
            disturbances.check(plant, self.steps)
        except ValueError as exc:  # sizes that overflow float64 when scaled
            raise ConfigError(f"{self.where}: episode {index}: disturbances not finite ({exc})") from None
        return Episode(
            index, self.seed, truth, _read_only(x0), _read_only(reference), disturbances, drawn_load
        )

    def _truth(self, rng: np.random.Generator, index: int) -> Plant:
        params = self.nominal.params
        u, z = rng.uniform(-1.0, 1.0, len(params)), rng.standard_normal(len(params))
        position = {name: j for j, name in enumerate(params)}
        values = {
            name: change.apply(params[name], float(u[position[name]]), float(z[position[name]]))
            for name, change in self.changes.items()
        }
        self._check_ranges(values, index)
        values.update(self.overrides)
        if not values:
            return self.nominal
        try:
            return self.nominal.with_params(**values)
        except ConfigError as exc:
            raise ConfigError(self._bad_truth(values, index, exc)) from None

    def _check_ranges(self, values: Mapping[str, float], index: int) -> None:
        """Refuse a truth the scenario sets outside the plant's valid range of a parameter
        (:attr:`plants.Plant.ranges`), unless its entry says ``sign_may_change``. Values fixed by
        the caller (``truth_overrides``: ``--vary``, ``--truth``) are the caller's own and not checked."""
        ranges, nominal = self.nominal.ranges, self.nominal.params
        for name, value in values.items():
            valid, change = ranges.get(name), self.changes[name]
            if valid is None or change.sign_may_change or name in self.overrides:
                continue
            try:
                valid.check(value, name)
            except ConfigError as exc:
                entry = f"{self.keys['truth']}.{name if name in self.plan.truth else ALL_PARAMETERS_KEY}"
                what, fix = ("draws", "narrow the spread in") if change.drawn else ("sets", "change")
                raise ConfigError(
                    f"{self.where}: episode {index} (seed {self.seed}) {what} the truth's {name} = "
                    f"{value:.6g} (nominal {nominal[name]:.6g}), outside the valid range of plant "
                    f"{self.nominal.name!r} ({exc}; {name}: {valid.meaning}): {fix} {entry}, or set "
                    f"sign_may_change = true in {entry} if the sign may change"
                ) from None

    def _bad_truth(self, values: Mapping[str, float], index: int, exc: ConfigError) -> str:
        nominal = self.nominal.params
        flipped = [n for n, v in values.items() if v == 0 or np.sign(v) != np.sign(nominal[n])]
        culprits = flipped or list(values)
        fixed = [n for n in culprits if n in self.overrides]
        if fixed:  # a value the caller fixed (truth_overrides), not the scenario's draw: name it
            given = ", ".join(f"{n} = {values[n]:.6g} (nominal {nominal[n]:.6g})" for n in fixed)
            return (
                f"the truth's fixed value {given} is refused by plant {self.nominal.name!r} in episode "
                f"{index} (seed {self.seed}) of {self.where} ({exc})"
            )
        drawn = ", ".join(f"{n} = {values[n]:.6g} (nominal {nominal[n]:.6g})" for n in culprits)
        return (
            f"{self.where}: episode {index} (seed {self.seed}) draws {drawn}, which plant "
            f"{self.nominal.name!r} refuses ({exc}); narrow the spread in {self.keys['truth']}"
        )

    def _vector(
        self,
        box: Box | None,
        default: tuple[float, ...],
        names: tuple[str, ...],
        rng: np.random.Generator,
        part: str,
    ) -> np.ndarray:
        if box is None:
            return np.asarray(default, dtype=float)
        center = np.asarray(default if box.center is None else self._broadcast(box.center, "", names), float)
        spread = self._broadcast(box.spread, "", names)
        with np.errstate(over="ignore"):
            drawn = center + spread * rng.uniform(-1.0, 1.0, len(names))
        if not np.all(np.isfinite(drawn)):
            raise ConfigError(f"{self.where}: {self.keys[part]}: center + spread overflows: {drawn.tolist()}")
        return drawn

    def _check_reference(self, reference: np.ndarray, index: int) -> None:
        """Refuse a reference the nominal plant cannot hold with an input inside its bounds."""
        key = tuple(reference.tolist())
        if key in self.feasible:
            return
        plant, (low, high) = self.nominal, self.nominal.bounds
        too_far = (
            f"the scenario's reference spread ({self.keys['reference']}) is too large for {plant.name!r}"
        )
        try:
            _, u_ss = equilibrium(plant, reference)
        except ConfigError as exc:
            raise ConfigError(
                f"{self.where}: episode {index}'s reference r = {list(key)} has no steady state ({exc}): "
                f"{too_far}"
            ) from None
        outside = (u_ss < low) | (u_ss > high)
        if np.any(outside):
            j = int(np.argmax(outside))
            raise ConfigError(
                f"{self.where}: episode {index}'s reference r = {list(key)} needs the steady input "
                f"{plant.input_names[j]} = {u_ss[j]:.6g}, outside the bounds [{low[j]:g}, {high[j]:g}]: "
                f"{too_far}"
            )
        self.feasible.add(key)

    def _noise(self, rng: np.random.Generator) -> dict[str, np.ndarray | None]:
        noise = self.plan.noise
        if noise is None or not noise.drawn:
            return {}
        std = self._broadcast(noise.std, "", self.nominal.state_names)
        z = rng.standard_normal((self.steps, self.nominal.n_x))
        return {"noise_z": z, "noise_rel" if noise.relative else "noise_abs": std}
