"""``bench tune --controllers td3,pid,place,lqr,mpc``: every controller tuned to one specification, with
one budget, by one machinery, and every winner checked on data it was not tuned on.

A *comparison* tunes each named controller in its own study of one storage (the comparison's
``study.db`` unless ``--storage`` names another database): TD3's reward weights by the TD3 tune
(:mod:`bench.tune`, study ``bench-tune``), every other family's declared search space by a design
tune (:mod:`bench.tune.designs`, study ``bench-tune-<controller>``). All of them

* are judged by one :class:`~bench.tune.judge.Judge`: the same nominal plant, horizon (one training
  episode of the plant's TD3 preset) and test condition, or the same episodes of ``--scenario``
  drawn from ``--seed``; the same spec margins as constraints; the same objective (least ``CE_abs``
  among the designs that meet the spec);
* get the same budget in trials (``--budget``), asked in batches of the same size (``--batch``),
  from the same sampler (multivariate TPE with the spec's constraints), the family's default first.

Each controller's study is resumable and has its own identity: a rerun goes on where each stopped,
and a study whose identity differs refuses that controller, naming what differs, before anything is
written. The folder ``out`` holds ``tune.json`` (the comparison's record), the storage, one folder per
controller (a TD3 tune folder for ``td3``, a design tune folder for the others) and, once every study
holds its budget, the held-out check (:mod:`bench.tune.heldout`), ``verdicts.csv``, ``comparison.json``
and the report.

The default designs (from K)
----------------------------
A family's default design is made for the target decay ``e' + K e = 0``; a comparison gives it the K
of the specification (:func:`spec_k`: the slowest decay whose rise and settling times meet the spec's
``Tr`` and ``Ts`` bounds; the plant's paper K where the spec bounds neither). It is trial 0 of its
family's study, and the report shows it beside the tuned winner as "default (from K)".
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.core.spec import Spec
from bench.tune.designs import DesignPlan, check_folder
from bench.tune.judge import Judge
from bench.tune.plan import TD3, TunePlan, parse_overrides, resolve_tune
from common import stored, validate
from common.atomic import require_fresh
from common.errors import ConfigError

if TYPE_CHECKING:
    pass

COMPARISON_FILE = "tune.json"
"""The comparison's record in ``out`` (its evaluation, spec, plant and storage)."""
COMPARISON_FORMAT = 1


def spec_k(spec: Spec, plant: str) -> float:
    """The K of the specification's target response ``e' + K e = 0``: the slowest decay that meets
    every upper bound on ``Tr`` (reached at ``ln 10 / K``, 90 % of the way) and ``Ts`` (the 2 % band
    at ``ln 50 / K``); the plant's paper K (:func:`bench.core.config.default_k`) where the spec bounds
    neither."""
    from bench.core.config import default_k

    needed = [
        math.log(10) / c.bound if c.metric == "Tr" else math.log(50) / c.bound
        for c in spec.constraints
        if c.metric in ("Tr", "Ts") and c.upper and c.bound > 0
    ]
    return float(f"{max(needed):.4g}") if needed else default_k(plant)


@dataclass(frozen=True)
class ComparisonPlan:
    """A resolved comparison: every controller's tune resolved, nothing written."""

    out: Path
    controllers: tuple[str, ...]
    """In the order they are tuned and reported."""
    judge: Judge
    K: float
    """The K of the default designs (:func:`spec_k`)."""
    storage: str
    storage_option: str | None
    seed: int
    td3: TunePlan | None
    """The TD3 tune, where ``td3`` is compared."""
    designs: tuple[DesignPlan, ...]
    """The design tunes of the other controllers, in :attr:`controllers` order."""
    plant_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """``--set plant.*``: the plant every controller is designed for and judged on."""

    def record(self) -> dict[str, Any]:
        """``tune.json``: what the comparison is (compared on resume; the controllers may change)."""
        return _record(self.judge, self.K, self.storage_option)


def _record(judge: Judge, K: float, option: str | None) -> dict[str, Any]:
    import json

    comparison = {
        "format": COMPARISON_FORMAT,
        "plant": judge.plant.describe(),
        "spec": judge.spec.text,
        "K": K,
        "evaluation": judge.identity(),
    }
    from bench.tune.storage import recorded

    return {"comparison": json.loads(json.dumps(comparison)), "storage": recorded(option)}


def _check_out(out: Path, record: dict[str, Any]) -> None:
    """``out`` must be new (and creatable), or this very comparison's folder."""
    path = out / COMPARISON_FILE
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        require_fresh(out)
        return
    if not path.is_file():
        raise ConfigError(
            f"{out} exists and is not a bench tune folder (no {COMPARISON_FILE}); choose another --out"
        )
    found = stored.read_json(path, what="tune record")
    if "comparison" not in found:
        raise ConfigError(
            f"{out} holds a bench tune of TD3 alone (run without --controllers), not a comparison; give "
            "another --out"
        )
    if found.get("storage") != record["storage"]:
        where = found.get("storage") or f"study.db in {out}"
        raise ConfigError(
            f"{out} holds the comparison whose studies are in {where}, not "
            f"{record['storage'] or f'study.db in {out}'}; give that --storage to resume it, or another --out"
        )
    if found["comparison"] != record["comparison"]:
        from controllers.td3.identity import differences, listed, show

        said = [
            f"{k} (stored: {show(a)}, now: {show(b)})"
            for k, a, b in differences(found["comparison"], record["comparison"])
        ]
        raise ConfigError(f"{out} holds another comparison: {listed(said)}; give another --out")


def parse_compared(text: object) -> tuple[str, ...]:
    """``--controllers``: distinct registered controllers, each declaring a search space.

    Raises
    ------
    ConfigError
        For an unknown controller (listing the valid ones) or one without a search space (listing
        those with one).
    """
    from bench.core.config import parse_controllers
    from controllers.registry import VARIANT, ControllerName, get_controller, list_controllers

    names = parse_controllers(validate.text(text, "--controllers"))
    variants = [n for n in names if VARIANT in n]
    if variants:
        raise ConfigError(
            f"--controllers names a family to tune, not a variant: {', '.join(variants)}; give "
            f"{', '.join(sorted({ControllerName.parse(n).base for n in variants}))}"
        )
    tunable = [n for n in list_controllers() if get_controller(n).search_space is not None]
    lacking = [n for n in names if n not in tunable]
    if lacking:
        raise ConfigError(
            f"controller(s) {', '.join(lacking)} in --controllers declare no search space, so a tune cannot "
            f"search them; tunable: {', '.join(tunable)} (a registered controller declares one with "
            "search_space=, see controllers.search)"
        )
    return names


def resolve_comparison(
    plant: str,
    spec: str,
    controllers: object,
    *,
    budget: int = 64,
    batch: int = 16,
    storage: str | None = None,
    seed: int = 0,
    out: Path | str | None = None,
    overrides: Sequence[str] = (),
    steps_per_candidate: int | None = None,
    threads: int = 1,
    store: Path | str | None = None,
    scenario: str | None = None,
    episodes: object = None,
    fraction: object = None,
    train_scenario: str | None = None,
    seeds: object = 1,
) -> ComparisonPlan:
    """Validate a comparison (see :func:`compare`); nothing is written.

    The TD3 tune is resolved whether or not ``td3`` is compared: its judge (horizon, test condition,
    scenario episodes) is every controller's, and its checks validate ``--set``, ``--steps`` and the
    scenario options.

    Raises
    ------
    ConfigError
        As :func:`bench.tune.plan.resolve_tune`; for an unknown controller or one without a search space;
        for an ``out`` that holds another comparison; and, naming the controller and what differs, for
        a controller whose study (or folder) was created for another tune.
    """
    from bench.core.spec import parse_spec
    from bench.tune.plan import spec_slug
    from bench.tune.storage import storage_url
    from controllers.base import DecayTarget
    from controllers.registry import get_controller
    from controllers.search import SETTINGS

    names = parse_compared(controllers)
    parsed = parse_spec(spec)
    folder = (
        validate.path(out, "--out") if out is not None else Path("runs", "tune", plant, spec_slug(parsed))
    )
    td3 = resolve_tune(
        plant,
        spec,
        budget=budget,
        batch=batch,
        storage=storage,
        seed=seed,
        out=folder / TD3,
        overrides=overrides,
        steps_per_candidate=steps_per_candidate,
        threads=threads,
        store=store,
        scenario=scenario,
        episodes=episodes,
        fraction=fraction,
        train_scenario=train_scenario,
        seeds=seeds,
        study_folder=folder,
        check_state=TD3 in names,
    )
    option = td3.storage_option
    url = storage_url(option, folder)
    judge = td3.judge
    K = spec_k(parsed, plant)
    _check_out(folder, _record(judge, K, option))
    designs = []
    for name in names:
        if name == TD3:
            continue
        space = get_controller(name).space(judge.plant, DecayTarget(K=K))
        assert space is not None  # parse_compared kept the controllers that declare one
        if space.target != SETTINGS:
            raise ConfigError(
                f"controller {name!r} declares a search space of its {space.target}, which only td3's "
                "tune can search; a tuned controller's space must set its settings (controllers.search)"
            )
        design = DesignPlan(
            name, judge, space, K, td3.budget, td3.batch, url, option, folder / name, td3.template.seed
        )
        try:
            check_folder(design)
        except ConfigError as exc:
            raise ConfigError(f"{name}: {exc}") from None
        designs.append(design)
    plan = ComparisonPlan(
        folder,
        names,
        judge,
        K,
        url,
        option,
        td3.template.seed,
        td3 if TD3 in names else None,
        tuple(designs),
        parse_overrides(overrides).plant,
    )
    _check_studies(plan)
    return plan


def _check_studies(plan: ComparisonPlan) -> None:
    """Each design tune's study in the storage must be new or of its identity (the TD3 study is checked
    when it is opened, by :func:`bench.tune.study.open_study`, and its folder by
    :func:`bench.tune.plan.resolve_tune`)."""
    from bench.tune.storage import open_storage, sqlite_path, storage_errors
    from bench.tune.study import IDENTITY_KEY, refusal

    path = sqlite_path(plan.storage)
    if path is not None and not path.is_file():
        return
    with storage_errors(plan.storage):
        storage = open_storage(plan.storage)
        for design in plan.designs:
            try:
                study_id = storage.get_study_id_from_name(design.study_name)
            except KeyError:
                continue
            found = storage.get_study_user_attrs(study_id).get(IDENTITY_KEY)
            if found is not None and found != design.identity():
                why = refusal(plan.storage, found, design.identity(), design.study_name)
                raise ConfigError(f"{design.controller}: {why}")
