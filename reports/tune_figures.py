"""The figures of a tune report: optimisation history, feasible region and Pareto front, parameter
importances, and the best agent's response beside the classical designs.

What a figure shows is gathered first (:func:`history`, :func:`pareto_front`, :func:`bounds`) from the
stored tables; these are choices and orderings over stored values (a running minimum, the
non-dominated set), no metric is recomputed. Drawn without ``pyplot``, as in :mod:`reports.figures`.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from reports.figures import FigureFile, _png, draw_figures
from reports.reading import Run
from reports.schema import TARGET_KEY
from reports.tune_reading import Tune

_SIZE_IN = (8.0, 3.8)
_DPI = 100
_FEASIBLE, _INFEASIBLE, _FRONT, _BEST = "C2", "C3", "C0", "black"
_BOUND = re.compile(r"^\s*([A-Za-z_0-9]+)\s*(<=|<|>=|>)\s*([-+0-9.eE]+)\s*$")


def history(tune: Tune) -> pd.DataFrame:
    """Per completed trial, by number: ``number``, ``feasible``, ``value`` (its ``CE_abs`` if feasible,
    its total violation otherwise) and ``best`` (the least ``CE_abs`` of the feasible trials so far;
    NaN before the first)."""
    rows = tune.completed()
    feasible = rows["feasible"].to_numpy(dtype=bool)
    ce = rows["CE_abs"].to_numpy(dtype=float)
    value = np.where(feasible, ce, rows["violation"].to_numpy(dtype=float))
    candidates = np.where(feasible & np.isfinite(ce), ce, np.inf)
    best = np.minimum.accumulate(candidates) if len(candidates) else candidates
    return pd.DataFrame(
        {
            "number": rows["number"].to_numpy(dtype=int),
            "feasible": feasible,
            "value": value,
            "best": np.where(np.isfinite(best), best, np.nan),
        }
    )


def pareto_front(tune: Tune) -> tuple[int, ...]:
    """The trial numbers of the non-dominated feasible candidates in (Tr, CE_abs), both minimised:
    none other is at most as large in both and smaller in one. Ordered by Tr (then CE)."""
    rows = tune.completed()
    return non_dominated(rows[rows["feasible"]])


def non_dominated(rows: pd.DataFrame) -> tuple[int, ...]:
    """The ``number`` of each row of ``rows`` (columns ``number``, ``Tr``, ``CE_abs``) whose finite
    (Tr, CE_abs) no other row's dominates (at most as large in both, smaller in one), by Tr (then CE);
    rows without a finite Tr or CE_abs take no part."""
    points = [
        (float(r.Tr), float(r.CE_abs), int(r.number))
        for r in rows.itertuples()
        if math.isfinite(float(r.Tr)) and math.isfinite(float(r.CE_abs))
    ]
    front = [
        p
        for p in points
        if not any(q[0] <= p[0] and q[1] <= p[1] and (q[0] < p[0] or q[1] < p[1]) for q in points)
    ]
    return tuple(n for _, _, n in sorted(front))


def bounds(spec: str) -> dict[str, tuple[str, float]]:
    """The spec's constraints by metric (``{"Tr": ("<=", 0.35)}``), from its text."""
    found: dict[str, tuple[str, float]] = {}
    for part in spec.split(","):
        match = _BOUND.match(part)
        if match:
            found[match.group(1)] = (match.group(2), float(match.group(3)))
    return found


def draw_tune_figures(tune: Tune) -> tuple[FigureFile, ...]:
    """History, front, importances (where stored) and the best run's output and input (where stored)."""
    figures = [
        FigureFile(
            "history",
            "Optimisation history: CE_abs of each feasible candidate (green) and the least so far (line); "
            "total violation of each infeasible candidate (red), by trial number.",
            _history(tune),
        ),
        FigureFile(
            "front",
            "Feasible region and Pareto front: rise time Tr against control effort CE_abs per completed "
            "candidate (log axes where the values span more than a decade); the non-dominated feasible "
            "candidates are joined.",
            _front(tune),
        ),
    ]
    if tune.importances is not None and len(tune.importances):
        figures.append(
            FigureFile(
                "importances",
                "Parameter importances (PED-ANOVA, importances.csv): what it takes to be among the "
                "tune's best 10 %.",
                _importances(tune.importances),
            )
        )
    shown = tune.best_run_shown()
    if shown is not None:
        span = response_span(shown)
        figures.append(
            FigureFile(
                "best-response",
                "The best agent (td3) beside the classical designs with their default settings for its K, "
                "from best-run/: output y and reference r (dashed, top), applied input u (bottom), over "
                f"the first {span:g} s (three times the longest stored settling time Ts; the whole run is "
                "in the two figures below).",
                _response(shown, span),
            )
        )
        drawn = {f.name: f for f in draw_figures(shown)}
        for name in ("output", "input"):
            figure = drawn[name]
            figures.append(FigureFile(f"best-{name}", f"Whole run: {figure.caption}", figure.png))
    return tuple(figures)


def _figure(rows: int = 1) -> tuple[Figure, list]:
    fig = Figure(
        figsize=(_SIZE_IN[0], _SIZE_IN[1] * (1 if rows == 1 else 1.4)), dpi=_DPI, layout="constrained"
    )
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(rows, 1, 1)]
    axes += [fig.add_subplot(rows, 1, i + 1, sharex=axes[0]) for i in range(1, rows)]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, axes


def _finite(frame: pd.DataFrame) -> pd.DataFrame:
    """Infinities as NaN: drawn as nothing rather than breaking the axis limits."""
    return frame.replace([np.inf, -np.inf], np.nan)


def _history(tune: Tune) -> bytes:
    data = _finite(history(tune))
    fig, (top, bottom) = _figure(2)
    good, bad = data[data["feasible"]], data[~data["feasible"]]
    top.scatter(good["number"], good["value"], color=_FEASIBLE, s=18, label="feasible: CE_abs")
    top.step(
        data["number"], data["best"], where="post", color=_BEST, linewidth=1.4, label="least CE_abs so far"
    )
    top.set_ylabel("CE_abs")
    top.set_title("Optimisation history")
    if not len(good):
        top.text(0.5, 0.5, "no feasible candidate", transform=top.transAxes, ha="center", va="center")
    top.xaxis.set_major_locator(MaxNLocator(integer=True))
    top.legend(loc="upper right", fontsize="small")
    bottom.scatter(bad["number"], bad["value"], color=_INFEASIBLE, s=18, marker="x", label="infeasible")
    values = bad["value"].to_numpy(dtype=float)
    if len(values) and np.all(values[np.isfinite(values)] > 0) and np.isfinite(values).any():
        bottom.set_yscale("log")
    bottom.set_ylabel("total violation")
    bottom.set_xlabel("trial")
    if not len(bad):
        bottom.text(0.5, 0.5, "no infeasible candidate", transform=bottom.transAxes, ha="center", va="center")
    return _png(fig)


def _front(tune: Tune) -> bytes:
    rows = _finite(tune.completed().loc[:, ["number", "feasible", "Tr", "CE_abs"]])
    fig, (ax,) = _figure()
    for feasible, color, marker, label in (
        (False, _INFEASIBLE, "x", "infeasible"),
        (True, _FEASIBLE, "o", "feasible"),
    ):
        part = rows[rows["feasible"] == feasible]
        ax.scatter(part["Tr"], part["CE_abs"], color=color, marker=marker, s=20, label=label)
    front = pareto_front(tune)
    if front:
        by_number = rows.set_index("number")
        points = by_number.loc[list(front), ["Tr", "CE_abs"]]
        ax.plot(points["Tr"], points["CE_abs"], color=_FRONT, linewidth=1.4, marker="o", label="Pareto front")
    bound = bounds(tune.spec).get("Tr")
    if bound is not None:
        ax.axvline(bound[1], color="0.35", linestyle=(0, (4, 3)), label=f"spec Tr {bound[0]} {bound[1]:g}")
    for values, scale in ((rows["Tr"], ax.set_xscale), (rows["CE_abs"], ax.set_yscale)):
        finite = values.to_numpy(dtype=float)
        finite = finite[np.isfinite(finite)]
        if finite.size and finite.min() > 0 and finite.max() > 10 * finite.min():
            scale("log")  # candidates far from the spec would squash the feasible corner
    ax.set_xlabel("rise time Tr [s]")
    ax.set_ylabel("control effort CE_abs")
    ax.set_title("Feasible region and Pareto front")
    fig.legend(loc="outside right upper", fontsize="small")
    return _png(fig)


def _importances(table: pd.DataFrame) -> bytes:
    fig, (ax,) = _figure()
    ordered = table.iloc[::-1]
    ax.barh(ordered["parameter"], ordered["importance"], color="C0")
    ax.set_xlabel("importance (sums to 1)")
    ax.set_title("Parameter importances")
    return _png(fig)


def response_span(run: Run) -> float:
    """The time shown by the response figure: three times the longest finite stored ``Ts`` of
    ``best-run/metrics.csv``, at least ten samples, at most the run."""
    t = run.trajectories["t"].to_numpy(dtype=float)
    t = t[np.isfinite(t)]
    end = float(t.max()) if t.size else 1.0
    dt = float(run.config["plant"]["dt"])
    ts = run.metrics["Ts"].to_numpy(dtype=float)
    ts = ts[np.isfinite(ts)]
    if not ts.size:
        return end
    return float(min(end, max(3.0 * float(ts.max()), 10 * dt)))


def _response(run: Run, span: float) -> bytes:
    fig, (top, bottom) = _figure(2)
    for i, name in enumerate(run.controllers):
        rows = run.trajectory(name)
        rows = rows[rows["t"] <= span]
        t = rows["t"].to_numpy(dtype=float)
        width = 2.2 if name == "td3" else 1.3
        top.plot(t, _clean(rows["y"]), color=f"C{i % 10}", linewidth=width, label=name)
        bottom.plot(t, _clean(rows["u"]), color=f"C{i % 10}", linewidth=width)
    longest = max(run.controllers, key=lambda name: len(run.trajectory(name)))
    rows = run.trajectory(longest)
    rows = rows[rows["t"] <= span]
    top.plot(rows["t"], _clean(rows["r"]), color="black", linestyle="--", label="reference r")
    top.set_title(f"Best agent beside the classical defaults at its K = {run.config[TARGET_KEY]['K']:g}")
    top.set_ylabel(f"output {run.config['plant']['output_names'][0]}")
    bottom.set_ylabel(f"input {run.config['plant']['input_names'][0]}")
    bottom.set_xlabel("time t [s]")
    fig.legend(loc="outside right upper", fontsize="small")
    return _png(fig)


def _clean(values: pd.Series) -> np.ndarray:
    array = values.to_numpy(dtype=float)
    return np.where(np.isfinite(array), array, np.nan)
