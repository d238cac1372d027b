"""The Optuna side of ``bench tune``: the search space, the study in its storage, the sampler.

Search space
------------
K, lambda1, lambda2, w1 and w2 of eq. (5) are searched on log scales (:data:`PARAMETERS`): each range
holds every value of the paper's tables (``controllers/td3/paper_tables.csv``: K 0.01 to 6, lambda1 0
to 3, lambda2 0 to 0.1, w1 0.05 to 1, w2 1e-4 to 1e-3) with room on both sides. K reaches 20 because a
rise time ``Tr`` of the specified decay ``e' + K e = 0`` is ``ln(10) / K``: a spec ``Tr<=0.35`` needs
K >= 6.6. The tables switch lambda1 and lambda2 off (0), which a log scale cannot hold, so their
ranges have an *off decade* at the bottom: a value drawn below ``off_below`` is the weight 0. The
space stays one box of five log-uniform numbers (no conditional parameter, which multivariate TPE
would sample independently), and about a quarter of lambda1's and a third of lambda2's prior mass
is "off". A drawn value is used to :data:`controllers.td3.search.DIGITS` significant digits. The
ranges are defined once, beside the TD3 code (:data:`controllers.td3.search.PARAMETERS`), where
the TD3 family declares them as its search space. A parameter given with
``--set`` (``K=4``, ``lambda1=0``) is pinned: it is not searched.

Study
-----
One study per storage, named :data:`STUDY_NAME`. Its *identity* (what the candidates are: the
plant, the spec, the search space, the objective, the episode rule, hyperparameters, training length,
seed and threads of every candidate) is kept in the study's user attributes; a study of another
identity is refused (:func:`open_study`), so resuming never mixes candidates of two problems. The
number of candidates (``--budget``) and the batch size are not part of it: a rerun with a larger
budget goes on where the study stopped.

One driver at a time drives a study (:func:`held_study`): it holds the study's lease
(:mod:`bench.tune.lease`) while it runs, and a second driver on the same storage is refused until the
first has ended. A trial that was not finished (the process was killed, or a batch was interrupted or
failed) is marked ``FAIL`` and its parameters are enqueued: the next batch asks that candidate again,
under a new trial number (:func:`recover`, by the driver itself or by the next one to take the lease).
Only ``COMPLETE`` trials count toward the budget.

The storage itself (its URL, its checks, its opening) is :mod:`bench.tune.storage`'s.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.tune.storage import open_storage, shown, sqlite_path, storage_errors
from common.errors import ConfigError
from controllers.td3.identity import differences, listed, show
from controllers.td3.search import PARAMETERS, Parameter

if TYPE_CHECKING:
    import optuna

    from bench.tune.lease import StudyLease

STUDY_NAME = "bench-tune"
"""The name of the study in its storage."""
IDENTITY_KEY = "bench_tune_identity"
"""The study's user attribute holding its identity."""
FORMAT = 1
"""Version of the identity's layout."""
MARGIN_CAP = 1000.0
"""Margins handed to Optuna (and summed into the total violation) are capped at this: an unsettled
or diverged candidate has an infinite margin, which Optuna's constraint handling would turn into
``inf - inf``; a capped margin still ranks it behind every candidate that settles."""


@dataclass(frozen=True)
class SearchSpace:
    """The reward parameters a tune searches, and those pinned with ``--set``."""

    pinned: Mapping[str, float] = dataclasses.field(default_factory=dict)
    """Parameters held fixed (name: value), not searched."""

    def __post_init__(self) -> None:
        unknown = sorted(set(self.pinned) - set(PARAMETERS))
        if unknown:
            raise ConfigError(
                f"cannot pin {', '.join(unknown)}; the searched parameters are {', '.join(PARAMETERS)}"
            )
        object.__setattr__(self, "pinned", {k: float(v) for k, v in sorted(self.pinned.items())})

    @property
    def free(self) -> tuple[Parameter, ...]:
        """The searched parameters, in :data:`PARAMETERS` order."""
        return tuple(p for name, p in PARAMETERS.items() if name not in self.pinned)

    def suggest(self, trial: optuna.Trial) -> None:
        """Draw the free parameters of ``trial`` (log-uniform)."""
        for p in self.free:
            trial.suggest_float(p.name, p.low, p.high, log=True)

    def weights(self, params: Mapping[str, float]) -> dict[str, float]:
        """K and the weights of a trial's drawn ``params`` (off decades applied) and the pinned ones."""
        drawn = {p.name: p.effective(params[p.name]) for p in self.free}
        return {name: drawn.get(name, self.pinned.get(name, math.nan)) for name in PARAMETERS}

    def to_dict(self) -> dict[str, Any]:
        """The space as JSON data (part of the study's identity)."""
        return {
            "searched": {
                p.name: {"low": p.low, "high": p.high, "log": True, "off_below": p.off_below}
                for p in self.free
            },
            "pinned": dict(self.pinned),
        }


def refusal(url: str, stored: Any, identity: Mapping[str, Any], name: str = STUDY_NAME) -> ConfigError:
    """The error for a storage (or tune folder) whose study has another identity than ``identity``."""
    if not isinstance(stored, dict) or stored.get("format") != FORMAT:
        return ConfigError(
            f"the storage {shown(url)} holds a study {name!r} that bench tune did not create (or of "
            "another format); give another --storage or --out"
        )
    said = [f"{k} (stored: {show(a)}, now: {show(b)})" for k, a, b in differences(stored, dict(identity))]
    return ConfigError(
        f"the study {name!r} in {shown(url)} was created for another tune: {listed(said)}. Rerun the "
        "command that created it to resume it, or give another --out (or --storage) for this one"
    )


@contextlib.contextmanager
def held_study(
    url: str, out: Path, identity: Mapping[str, Any], seed: int, name: str = STUDY_NAME
) -> Iterator[tuple[optuna.Study, StudyLease]]:
    """The study of ``identity`` in the storage at ``url`` (:func:`open_study`), driven by this process
    alone for the block: its lease (:class:`bench.tune.lease.StudyLease`) is held, and renewed, until
    the block ends. A failure of the storage in the block is a :class:`~common.errors.ConfigError` that
    names it (:func:`bench.tune.storage.storage_errors`).

    Raises
    ------
    ConfigError
        If another driver holds the study, the storage holds a study of another identity, or the
        storage cannot be opened or fails.
    """
    from bench.tune.lease import StudyLease

    with storage_errors(url):
        storage = open_storage(url)
        with StudyLease(storage, url, out, name) as lease:
            sampler = make_sampler(seed, trial_count(storage, name))
            yield open_study(lease, identity, sampler), lease


def open_study(
    lease: StudyLease, identity: Mapping[str, Any], sampler: optuna.samplers.BaseSampler
) -> optuna.Study:
    """The study of ``identity`` in the storage of ``lease`` (held): created there, or loaded if its
    identity is the same; the trials its gone drivers left running are recovered (:func:`recover`).

    Raises
    ------
    ConfigError
        If the storage holds a study of another identity (the message lists the differences).
    """
    import optuna

    study = optuna.create_study(
        storage=lease.storage,
        sampler=sampler,
        study_name=lease.study_name,
        direction="minimize",
        load_if_exists=True,
    )
    stored = study.user_attrs.get(IDENTITY_KEY)
    if stored is None and not study.trials:
        study.set_user_attr(IDENTITY_KEY, dict(identity))
    elif stored != identity:
        raise refusal(lease.url, stored, identity, lease.study_name)
    recover(study)
    return study


def recover(study: optuna.Study) -> list[int]:
    """Mark every ``RUNNING`` trial ``FAIL`` and enqueue its parameters; returns their numbers.

    Called with the study's lease held (:func:`open_study`): one driver at a time drives a study and
    its output folder is locked, so a running trial is one whose driver ended without telling it.
    """
    from optuna.trial import TrialState

    stale = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    abandon(study, [t.number for t in stale], [t.params for t in stale])
    return [t.number for t in stale]


def abandon(study: optuna.Study, numbers: Sequence[int], params: Sequence[Mapping[str, float]]) -> None:
    """Mark the trials ``numbers`` ``FAIL`` and enqueue their ``params``, so that they are asked again."""
    from optuna.trial import TrialState

    for number, drawn in zip(numbers, params, strict=True):
        study.tell(number, state=TrialState.FAIL, skip_if_finished=True)
        if drawn:
            study.enqueue_trial(dict(drawn))


def draft(study: optuna.Study) -> optuna.Study:
    """An in-memory copy of ``study``: its trials (copied), its sampler and direction.

    A design tune asks, tells and records a batch on the draft and then adds the finished trials to
    ``study`` (``Study.add_trials``: one transaction each), where asking and telling on a stored
    study costs a transaction per call (the ask, each parameter, each attribute and constraint, the
    tell: 10 to 15 per trial, each a file sync on SQLite) and a read of every running trial per ask
    (TPE's constant liar). The sampler sees the same trials either way, so it draws the same points.
    """
    import optuna

    copy = optuna.create_study(
        storage=optuna.storages.InMemoryStorage(), sampler=study.sampler, directions=study.directions
    )
    copy.add_trials(study.get_trials(deepcopy=False))
    return copy


def one_constraint(trial: optuna.trial.FrozenTrial) -> optuna.trial.FrozenTrial:
    """A copy of ``trial`` whose constraints (one system attribute each, as ``Trial.set_constraint``
    sets them) are one system attribute, the list that Optuna reads as well (``FrozenTrial.constraints``
    then names them ``"0"``, ``"1"``, ..., in order; a sampler's ``constraints_func`` writes it): one
    row to store instead of one per margin. The samplers use the values only; the margins' names
    are in the trial's record."""
    import copy

    # Optuna's key of a trial's constraints (no public name; pinned by the tests of design tunes)
    from optuna.study._constrained_optimization import _CONSTRAINTS_KEY

    named = f"{_CONSTRAINTS_KEY}:"
    stored = copy.copy(trial)
    stored.system_attrs = {k: v for k, v in trial.system_attrs.items() if not k.startswith(named)} | {
        _CONSTRAINTS_KEY: list(trial.constraints.values())
    }
    return stored


def set_constraints(trial: optuna.Trial, margins: Mapping[str, float]) -> None:
    """Give ``trial`` the spec's margins as its Optuna constraints (``Trial.set_constraint``: feasible
    when every value is <= 0), each capped at :data:`MARGIN_CAP`."""
    for name, margin in margins.items():
        trial.set_constraint(name, min(float(margin), MARGIN_CAP))


def violation(margins: Mapping[str, float]) -> float:
    """Total violation: the sum of the positive margins, each capped at :data:`MARGIN_CAP`."""
    return float(sum(min(max(float(m), 0.0), MARGIN_CAP) for m in margins.values()))


def make_sampler(seed: int, history: int) -> optuna.samplers.TPESampler:
    """Multivariate TPE, seeded from ``seed`` and the number of trials already in the study
    (``history``), so that a resumed tune does not draw its start-up candidates again.

    TPE reads the constraints each trial carries (:func:`set_constraints`; Optuna 5 deprecates the
    sampler's ``constraints_func`` for them): it models the feasible trials by their objective and
    ranks infeasible ones by total violation. ``constant_liar`` keeps the candidates of one batch,
    asked before any is told, apart from each other.
    """
    import optuna

    state = int(np.random.SeedSequence([seed, history]).generate_state(1)[0])
    return optuna.samplers.TPESampler(seed=state, multivariate=True, constant_liar=True)


def trial_count(storage: optuna.storages.RDBStorage, name: str = STUDY_NAME) -> int:
    """Trials of the study ``name`` in ``storage`` (0 where there is none yet)."""
    try:
        study_id = storage.get_study_id_from_name(name)
    except KeyError:
        return 0
    return len(storage.get_all_trials(study_id, deepcopy=False))


def stored_agents(url: str) -> list[tuple[int, str, dict[str, Any]]]:
    """The agents the tune's study in the storage at ``url`` put in its model store: ``(trial number,
    label, configuration)`` of each completed trial that records a label (the candidates that were the
    best when their batch ended), one per training seed where the tune has several (its ``labels``,
    the configuration of each seed's agent). Empty where there is no study; a SQLite file that does
    not exist is not created."""
    from optuna.trial import TrialState

    path = sqlite_path(url)
    if path is not None and not path.is_file():
        return []
    with storage_errors(url):
        storage = open_storage(url)
        try:
            study_id = storage.get_study_id_from_name(STUDY_NAME)
        except KeyError:
            return []
        trials = storage.get_all_trials(study_id, deepcopy=False, states=(TrialState.COMPLETE,))
    found = []
    for t in trials:
        attrs = t.user_attrs
        if "labels" in attrs:
            found += [
                (t.number, label, agent)
                for label, agent in zip(attrs["labels"], _seed_agents(attrs), strict=True)
            ]
        elif "label" in attrs:
            found.append((t.number, attrs["label"], attrs["agent"]))
    return found


def _seed_agents(attrs: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The configuration of each seed's agent of a trial of several seeds: its recorded (first seed's)
    configuration with the seed of each of its ``seeds``."""
    from controllers.td3.agent import from_dict

    first = from_dict(attrs["agent"])
    return [dataclasses.replace(first, seed=s).to_dict() for s in attrs["seeds"]]


def quiet_optuna() -> None:
    """Keep Optuna's per-trial log lines off stderr (the progress bar says what they would)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)


def trial_value(trial: optuna.trial.FrozenTrial) -> float:
    """A completed trial's objective value (``inf`` stands for an undefined effort)."""
    return math.inf if trial.value is None else float(trial.value)


def completed(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    """The study's COMPLETE trials (those that count toward the budget)."""
    from optuna.trial import TrialState

    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
