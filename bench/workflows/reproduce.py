"""``bench reproduce``: the paper's Tables I-III from the model store, beside the published values.

For every entry of a table the TD3 agents of all seeds (trained with the population trainer where
the store lacks them) and the classical controllers of :data:`controllers.registry.CLASSICAL`
(pole placement and PID at the entry's K, LQR and MPC with their documented default weights, which
do not depend on K) are run under the paper's test conditions (the preset's plant, initial state,
reference and episode length) through the one harness.
The published metrics are compared with the median across seeds under the tolerances of
:data:`TOLERANCES`, and everything is written to an output folder from which ``bench report``
renders the report again without recomputing anything.

With ``--steps N`` the reproduction trains and evaluates the agents of ``N`` training steps, which
the store keeps apart from the full-length ones (``<trainer>-seed<S>-steps<N>``): a short trial run
never replaces a stored full-length agent. The agents' metadata records the ``bench reproduce``
command that trained them.

Files written (atomically, see :class:`common.atomic.StagedDirectory`):

- ``metrics.csv``: the columns of ``bench run``'s ``metrics.csv`` plus ``preset`` and ``seed`` (empty
  for the classical controllers, which are deterministic and run once per entry);
- ``comparison.csv``: per entry and published metric, the paper's value, our median with its 95 %
  bootstrap interval across seeds, the seed range, the difference, the tolerance and the verdict,
  with a reason where the entry cannot be matched;
- ``trajectories.csv.gz``: ``bench run``'s trajectory columns plus ``preset`` and ``seed``;
- ``training_curves.csv``: return per training episode of every agent, with ``preset`` and ``seed``;
- ``reproduction.json``: the plan, the tolerances, the test conditions and the provenance;
- ``report.md``, ``figures/*.png`` and ``report.html`` (:func:`reports.render_reproduction`).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from bench.core.config import resolve
from bench.core.runner import RunResult, run, trajectory_table
from bench.core.stats import interval
from bench.workflows.sweep import SweepPlan, to_dict, train_missing
from controllers.registry import CLASSICAL
from controllers.td3.presets import Preset, get_preset

MARKER_FILE = "reproduction.json"
"""The file that marks a folder as a reproduction (``bench report`` dispatches on it)."""


@dataclass(frozen=True)
class Tolerance:
    """How far our median may lie from a published value for the verdict ``match``."""

    kind: str
    """``rel``: ``|ours - paper| <= value * |paper|``; ``abs``: ``|ours - paper| <= value``;
    ``at_most``: ``ours <= paper + value`` (no worse than published)."""
    value: float
    text: str
    """The rule in words, for the report."""

    def holds(self, ours: float, paper: float) -> bool:
        """Whether ``ours`` matches ``paper`` under this tolerance."""
        if self.kind == "rel":
            return abs(ours - paper) <= self.value * abs(paper)
        if self.kind == "abs":
            return abs(ours - paper) <= self.value
        return ours <= paper + self.value


TOLERANCES: Mapping[str, Mapping[str, Tolerance]] = {
    # Tr and SSE as the issue states them (Tr +-20 %, SSE +-1 point on the linear plants). The others
    # are ours: Ts is a time like Tr; O and the pendulum's SSE are percentages of a swing of pi, where
    # the paper's own values (6-14 % SSE, 0-60 % O) are far from zero, so "no worse than published + 1
    # point" is what a user of the learned controller would ask of the pendulum's SSE, and 5 points of
    # overshoot is about one sample of a 10 s swing.
    "linear": {
        "Tr": Tolerance("rel", 0.20, "within ±20 %"),
        "Ts": Tolerance("rel", 0.20, "within ±20 %"),
        "O": Tolerance("abs", 5.0, "within ±5 points"),
        "SSE": Tolerance("abs", 1.0, "within ±1 point"),
    },
    "pendulum": {
        "Tr": Tolerance("rel", 0.20, "within ±20 %"),
        "Ts": Tolerance("rel", 0.20, "within ±20 %"),
        "O": Tolerance("abs", 5.0, "within ±5 points"),
        "SSE": Tolerance("at_most", 1.0, "at most the paper's + 1 point"),
    },
}
"""Per plant class and published metric; CE is not judged (the paper does not state its formula)."""

UNSTATED = (
    "The paper does not state the formula of its control effort CE: we report both ∫|u| dt (CE_abs) "
    "and ∫u² dt (CE_sq) and do not judge CE.",
    "The paper does not state its test horizon: we test for one training episode (1000 samples, 50 s, "
    "on the linear plants; 200 samples, 10 s, on the pendulum).",
    "The paper reports one training per entry; we report the median of several seeds, so a favourable "
    "seed in the paper shows up as a paper value outside our interval.",
    "The paper does not state how it measured Tr on a response that never settles or how it treats "
    "the pendulum's angle wrap; we use the definitions of bench run (README, metrics) for every controller.",
)
"""Details the paper leaves open, printed in every reproduction report."""

PAPER_METRICS = ("Tr", "Ts", "O", "SSE", "CE")


@dataclass(frozen=True)
class Reproduction:
    """What a reproduction computed."""

    plan: SweepPlan
    metrics: pd.DataFrame
    trajectories: pd.DataFrame
    curves: pd.DataFrame
    comparison: pd.DataFrame
    trained: int
    """Agents trained because the store lacked them."""


def plant_class(plant: str) -> str:
    """The tolerance class of a plant: ``pendulum`` or ``linear``."""
    return "pendulum" if plant == "pendulum" else "linear"


def reproduce(plan: SweepPlan, *, progress: bool = False) -> Reproduction:
    """Train what is missing, run every entry of ``plan`` and compare with the published values."""
    trained = train_missing(plan, progress=progress)
    metrics, trajectories, curves = [], [], []
    bar = tqdm(plan.presets, desc="entries", unit="entry", disable=not progress, file=sys.stderr)
    for name in bar:
        preset = get_preset(name)
        runs: list[tuple[int | None, RunResult]] = [
            (None, run(resolve(preset.plant, ",".join(CLASSICAL), preset=name)))
        ]
        for seed in plan.seeds:
            td3 = resolve(preset.plant, "td3", preset=name, overrides=plan.td3_overrides(seed))
            runs.append((seed, run(td3)))
        for number, result in runs:
            labels = {"preset": name, "seed": pd.NA if number is None else number}
            metrics.append(result.metrics.assign(**labels))
            table = trajectory_table(result.plant, list(result.trajectories))
            trajectories.append(table.assign(**labels))
            if len(result.training):
                curves.append(result.training.assign(**labels))
    metric_table = _front(pd.concat(metrics, ignore_index=True), ["preset", "seed"])
    curve_table = pd.concat(curves, ignore_index=True) if curves else pd.DataFrame()
    return Reproduction(
        plan,
        metric_table,
        _front(pd.concat(trajectories, ignore_index=True), ["preset", "seed"]),
        _front(curve_table, ["preset", "seed"]) if len(curve_table) else curve_table,
        compare(metric_table, plan.presets, seed=min(plan.seeds)),
        len(trained),
    )


def _front(table: pd.DataFrame, columns: list[str]) -> pd.DataFrame:
    table = table.astype({"seed": "Int64"})
    return table[columns + [c for c in table.columns if c not in columns]]


def compare(metrics: pd.DataFrame, presets: tuple[str, ...], *, seed: int = 0) -> pd.DataFrame:
    """Per entry and published metric: paper, our TD3 median and interval, difference and verdict.

    The classical controllers' values (one per entry) are joined as one column each, named as in
    :data:`~controllers.registry.CLASSICAL` (``place``, ``lqr``, ``mpc``, ``pid``), so that each
    row reads "what the paper got, what TD3 gets here, what a classical design for the same K gets".
    """
    rows = []
    for name in presets:
        preset = get_preset(name)
        here = metrics[metrics["preset"] == name]
        td3 = here[here["controller"] == "td3"]
        for metric in PAPER_METRICS:
            if metric not in preset.published:
                continue
            rows.append(_compare_one(preset, metric, td3, here, seed))
    return pd.DataFrame(rows)


def _compare_one(
    preset: Preset, metric: str, td3: pd.DataFrame, here: pd.DataFrame, seed: int
) -> dict[str, Any]:
    paper = float(preset.published[metric])
    column = "CE_abs" if metric == "CE" else metric
    values = td3[column].to_numpy(dtype=float)
    finite = values[np.isfinite(values)]
    median, low, high = interval(values.tolist(), "median", seed=seed)
    row: dict[str, Any] = {
        "table": preset.table,
        "preset": preset.name,
        "plant": preset.plant,
        "metric": metric,
        "ours_column": column,
        "paper": paper,
        "median": median,
        "low": low,
        "high": high,
        "seed_min": float(finite.min()) if len(finite) else math.nan,
        "seed_max": float(finite.max()) if len(finite) else math.nan,
        "n": len(finite),
        "seeds": len(values),
        "diff": median - paper,
    }
    for name in CLASSICAL:
        value = here.loc[here["controller"] == name, column]
        row[name] = float(value.iloc[0]) if len(value) else math.nan
    if metric == "CE":
        ce_sq = td3["CE_sq"].to_numpy(dtype=float)
        row.update(
            tolerance="not judged",
            verdict="not judged",
            reason=f"formula not stated; ours: median ∫|u|dt {median:.4g}, ∫u²dt {np.nanmedian(ce_sq):.4g}",
        )
        return row
    tolerance = TOLERANCES[plant_class(preset.plant)][metric]
    row["tolerance"] = tolerance.text
    if not np.isfinite(median):
        notes = "; ".join(sorted({n for n in td3["notes"].fillna("") if n}))
        row.update(verdict="not matched", reason=f"{metric} undefined for our agents ({notes or 'no value'})")
        return row
    if tolerance.holds(median, paper):
        row.update(verdict="match", reason="")
        return row
    row.update(verdict="differs", reason=_reason(metric, paper, finite, len(values), td3))
    return row


def _reason(metric: str, paper: float, finite: np.ndarray, seeds: int, td3: pd.DataFrame) -> str:
    reasons = []
    if len(finite) < seeds:
        reasons.append(f"{metric} undefined for {seeds - len(finite)} of {seeds} seeds")
    unsettled = int(td3["Ts"].isna().sum())
    if unsettled:
        reasons.append(f"{unsettled} of {seeds} seeds do not settle within the test horizon")
    if len(finite) and not finite.min() <= paper <= finite.max():
        reasons.append(
            f"the paper's value lies outside our seeds' range {finite.min():.4g}–{finite.max():.4g}"
        )
    else:
        reasons.append("the paper's value lies within our seeds' range: the median differs")
    return "; ".join(reasons)


def write_reproduction(rep: Reproduction, out: Path, *, command: str) -> Path:
    """Write the files listed in the module docstring into ``out`` atomically, then the report."""
    import reports
    from bench.core import provenance
    from common.atomic import StagedDirectory, write_json

    with StagedDirectory(out) as stage:
        tmp = stage.path
        rep.metrics.to_csv(tmp / "metrics.csv", index=False)
        rep.comparison.to_csv(tmp / "comparison.csv", index=False)
        # Seven significant digits (float32's precision, that of the figures) keep the file a few MB.
        rep.trajectories.to_csv(tmp / "trajectories.csv.gz", index=False, float_format="%.7g")
        rep.curves.to_csv(tmp / "training_curves.csv", index=False, float_format="%.7g")
        meta = {
            "kind": "reproduction",
            "plan": to_dict(rep.plan),
            "tolerances": {
                cls: {m: {"kind": t.kind, "value": t.value, "text": t.text} for m, t in table.items()}
                for cls, table in TOLERANCES.items()
            },
            "unstated": list(UNSTATED),
            "conditions": _conditions(rep.plan.presets),
            "trained_now": rep.trained,
            "provenance": provenance.collect(seed=min(rep.plan.seeds), threads=1, command=command),
        }
        write_json(tmp / MARKER_FILE, meta)
        reports.render_reproduction(tmp)
    assert stage.published is not None
    return stage.published


def _conditions(presets: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """The test condition of each entry: plant, K, weights, horizon and the published metrics."""
    out = {}
    for name in presets:
        p = get_preset(name)
        out[name] = {
            "table": p.table,
            "entry": p.entry,
            "plant": p.plant,
            "K": p.K,
            "weights": {"lambda1": p.lambda1, "lambda2": p.lambda2, "w1": p.w1, "w2": p.w2},
            "test_steps": p.episode_steps,
            "published": dict(p.published),
        }
    return out
