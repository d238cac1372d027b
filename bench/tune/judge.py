"""How a tune judges a candidate controller: one :class:`Judge` for every controller of a tune.

Every candidate of every family, a trained TD3 agent or a classical design, runs through the same
harness (:func:`bench.core.harness.simulate`) on the same nominal plant, for the same horizon, from the
same test condition (or on the same episodes of ``--scenario``, drawn from the same seed), and is
scored by the same metrics (:func:`bench.core.metrics.evaluate`) and margins of the same specification
(:meth:`bench.core.spec.Spec.margins`). A comparison is fair only where that is so, so it is written once,
here, and each tune holds a :class:`Judge` instead of its own copy of these steps.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from bench.core.spec import SETTLED, Spec

if TYPE_CHECKING:
    from bench.tune.scenario import TuneScenario
    from controllers import Controller
    from plants import Plant
    from scenarios.episodes import Episode

OBJECTIVE = "CE_abs"
"""The metric minimised among the feasible candidates."""
RESULT_METRICS = ("Tr", "Tr_10_90", "Ts", "O", "SSE", "CE_abs", "CE_sq", "IAE", "sat_frac")
"""The metric columns of ``trials.csv`` (those a spec may bound, :data:`bench.core.spec.METRICS`)."""


@dataclass(frozen=True)
class Evaluation:
    """One candidate's result on the nominal test condition, or on a scenario's episodes."""

    metrics: dict[str, Any]
    """The row of :func:`bench.core.metrics.evaluate` (``metrics.csv``'s columns); under a scenario the
    means over the judged episodes (:class:`bench.tune.scenario.Judged`)."""
    margins: dict[str, float]
    """:meth:`bench.core.spec.Spec.margins` of that row; under a scenario
    :func:`bench.tune.scenario.scenario_margins`."""
    scenario: dict[str, Any] | None = None
    """Under a scenario: ``success`` (share of the judged episodes meeting the spec), ``judged``
    (episodes judged) and ``verdicts`` (per episode 1, 0 or ``None``); ``None`` for a nominal tune."""
    refused: str | None = None
    """Why the candidate is no design (the family refused its parameters), or ``None``."""

    @property
    def value(self) -> float:
        """The objective: ``CE_abs``, or ``inf`` where it is undefined (a stopped episode)."""
        ce = float(self.metrics[OBJECTIVE])
        return ce if math.isfinite(ce) else math.inf

    @property
    def rank(self) -> tuple[float, float]:
        """Sort key of "better": less total violation, then less effort."""
        from bench.tune.study import violation

        return violation(self.margins), self.value


@dataclass(frozen=True)
class Judge:
    """What every candidate of a tune is judged on (plain data: it is pickled to workers)."""

    plant: Plant
    """The nominal plant: every design is made for it, and (without a scenario) run on it."""
    spec: Spec
    horizon: int
    """Closed-loop samples of an evaluation (one training episode of the plant's TD3 preset)."""
    min_step: float
    """Smallest step with step metrics (the nominal scenario's, or ``scenario``'s)."""
    scenario: TuneScenario | None = None
    """``--scenario``: judged on its episodes; ``None``: on the nominal plant at its test condition."""
    seed: int = 0
    """The seed the scenario's episodes are drawn from (``bench robust --seed``)."""

    def identity(self) -> dict[str, Any]:
        """The evaluation part of a tune's identity (compared on resume)."""
        evaluation: dict[str, Any] = {
            "horizon": self.horizon,
            "min_step": self.min_step,
            "x0": list(self.plant.x0),
        }
        if self.scenario is not None:  # a nominal tune's identity is the one it always was
            evaluation |= self.scenario.identity()
        return evaluation

    def with_seed(self, seed: int) -> Judge:
        """The same judge on the episodes drawn from another ``seed`` (held-out episodes)."""
        return dataclasses.replace(self, seed=seed)

    def loops(self) -> list[Episode] | None:
        """The scenario's episodes (:func:`bench.tune.scenario.scenario_loops`), drawn once so that every
        candidate runs the same ones; ``None`` for a nominal judge."""
        if self.scenario is None:
            return None
        from bench.tune.scenario import scenario_loops

        return scenario_loops(self.scenario, self.plant, self.horizon, self.seed)

    def margin_names(self) -> list[str]:
        """The names of a candidate's margins, in order (``settled``, the constraints, ``success``)."""
        from bench.tune.scenario import SUCCESS

        names = [SETTLED, *(str(c) for c in self.spec.constraints)]
        return [*names, SUCCESS] if self.scenario is not None else names

    def rows(self, controller: Controller, loops: Sequence[Episode] | None = None) -> list[dict[str, Any]]:
        """Run ``controller`` (designed on :attr:`plant`) and score it: the one metric row on the nominal
        plant at its test condition, or one row per episode of ``loops`` (the scenario's, drawn here if
        not given) through the robust runner, as ``bench run`` and ``bench robust`` do."""
        from bench.core.harness import simulate
        from bench.core.metrics import evaluate

        if self.scenario is not None:
            from bench.tune.scenario import episode_rows

            if loops is None:
                loops = self.loops()
            assert loops is not None
            return episode_rows(controller, loops, self.plant, self.horizon, self.min_step)
        traj = simulate(self.plant, controller, self.horizon)
        angle = self.plant.angle_outputs[0]
        return [dataclasses.asdict(evaluate(traj, self.plant.name, angle=angle, min_step=self.min_step))]

    def summarise(self, rows: Sequence[Mapping[str, Any]]) -> Evaluation:
        """The evaluation of one controller's :meth:`rows`: the nominal row and its margins, or the
        scenario's episodes judged (:func:`bench.tune.scenario.judge_episodes`)."""
        if self.scenario is not None:
            from bench.tune.scenario import judge_episodes

            judged = judge_episodes(self.spec, rows, self.scenario.fraction, RESULT_METRICS)
            found = {"success": judged.success, "judged": judged.judged, "verdicts": list(judged.verdicts)}
            return Evaluation(judged.metrics, judged.margins, found)
        (row,) = rows
        return Evaluation(dict(row), self.spec.margins(row))

    def judge(self, controller: Controller, loops: Sequence[Episode] | None = None) -> Evaluation:
        """Run ``controller`` and judge it: :meth:`summarise` of its :meth:`rows`."""
        return self.summarise(self.rows(controller, loops))

    def refused(self, reason: str) -> Evaluation:
        """The evaluation of a candidate that is no design: every margin infinite (capped when told,
        :func:`bench.tune.study.set_constraints`), every metric undefined, the reason kept."""
        metrics: dict[str, Any] = {m: math.nan for m in RESULT_METRICS} | {"notes": f"refused: {reason}"}
        margins = {name: math.inf for name in self.margin_names()}
        found = None
        if self.scenario is not None:
            found = {"success": math.nan, "judged": 0, "verdicts": []}
        return Evaluation(metrics, margins, found, refused=reason)


def finite(value: Any) -> Any:
    """JSON has no infinity or NaN: ``None`` in their place (in mappings too)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: finite(v) for k, v in value.items()}
    return value
