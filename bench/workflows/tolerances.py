"""Tolerances of the regression check (``bench check``, :mod:`bench.workflows.check`): how far each
metric may move from its baseline, the defaults and their reasons, and the file that replaces them.

Why tolerances at all: on one machine, with the versions pinned in ``constraints.txt`` and a fixed
thread count, two runs write identical tables except for the timing columns. Another CPU, BLAS build or
thread count can shift floating-point results in the last bits, and such a shift can move a threshold
crossing by one sample. The defaults (:data:`DEFAULT_TOLERANCES`; ``baselines/tolerances.json`` holds
the same values with the same reasons, a test keeps them equal) are:

- ``Tr``, ``Tr_10_90``, ``Ts``: abs 0.05 s, rel 1e-9. They are quantised to the sample time, and a
  last-bit shift can move a threshold crossing by one sample (``dt = 0.05`` s); ``rel`` absorbs the
  rounding of the sample times.
- ``O``, ``SSE``: abs 0.1, rel 1e-3. Percent of the step: 0.1 percentage point near zero, 0.1 % of the
  value otherwise.
- ``CE_abs``, ``CE_sq``, ``IAE``, and ``IAE_load``, ``TV_u``, ``du_std``: abs 1e-9, rel 1e-3. Sums
  over the horizon: 0.1 % of the value; ``abs`` only keeps a zero comparable.
- ``dev_peak`` as ``O`` (percent of the step), ``T_rec`` as ``Ts`` (quantised to the sample time).
  These five load and noise metrics are compared where both tables have them; a table written before
  them leaves them uncompared, and the report says so.
- ``sat_frac``: abs 0.01, rel 0. A fraction of steps: 1 % of them (2 of 200) may change side of the
  bound.
- ``failed_steps``: abs 0, rel 0. A count: one more or one fewer failed solve is a change.
- ``success``: abs 0, rel 0. The verdict against the spec (1, 0, empty = not judged), compared where
  both tables have it (``bench robust``); the reason beside it, ``failure``, is text and not compared.

The timing columns (``step_ms_median``, ``step_ms_p99``) measure the machine, not the loop: they are
not checked unless a tolerances file lists them.

A tolerances file (JSON, or TOML if its name ends in ``.toml``) maps metric names to
``{"abs": ..., "rel": ..., "why": "..."}``; an omitted ``abs`` or ``rel`` is 0. The metrics it lists
replace the defaults; the others keep them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from bench.core.metrics import Metrics
from common import paths, stored, validate
from plants import ConfigError

KEY_COLUMNS = ("plant", "controller")
"""Columns that identify a row in every metric table."""
TEXT_COLUMNS = ("outcome", "notes", "failure")
"""Columns of text: read as text, never compared (a changed ``outcome`` moves the metrics it explains)."""
OPTIONAL_METRICS = ("success",)
"""Checked columns that only some tables have (``bench robust``'s verdicts): compared where both have them."""
METRIC_COLUMNS = (
    *(f.name for f in dataclasses.fields(Metrics) if f.name not in (*KEY_COLUMNS, *TEXT_COLUMNS)),
    *OPTIONAL_METRICS,
)
"""Every numeric column of a metric table: what a tolerance may be given for."""


@dataclass(frozen=True)
class Tolerance:
    """How far one metric may move from its baseline: ``|new - base| <= abs + rel * |base|``."""

    abs: float
    """Absolute tolerance, in the metric's unit."""
    rel: float
    """Relative tolerance, a fraction of ``|base|``."""
    why: str = ""
    """The reason for these values."""


_SAMPLE = Tolerance(
    0.05,
    1e-9,
    "quantised to the sample time: a last-bit shift may move a threshold crossing by one sample "
    "(dt = 0.05 s); rel absorbs the rounding of the sample times",
)
_PERCENT = Tolerance(
    0.1, 1e-3, "percent of the step: 0.1 percentage point near zero, 0.1 % of the value otherwise"
)
_SUM = Tolerance(1e-9, 1e-3, "a sum over the horizon: 0.1 % of the value; abs only keeps a zero comparable")

DEFAULT_TOLERANCES: Mapping[str, Tolerance] = {
    "Tr": _SAMPLE,
    "Tr_10_90": _SAMPLE,
    "Ts": _SAMPLE,
    "O": _PERCENT,
    "SSE": _PERCENT,
    "CE_abs": _SUM,
    "CE_sq": _SUM,
    "IAE": _SUM,
    "IAE_load": _SUM,
    "dev_peak": _PERCENT,
    "T_rec": _SAMPLE,
    "TV_u": _SUM,
    "du_std": _SUM,
    "sat_frac": Tolerance(
        0.01, 0.0, "a fraction of steps: 1 % of them (2 of 200) may change side of the bound"
    ),
    "failed_steps": Tolerance(0.0, 0.0, "a count: one more or one fewer failed solve is a change"),
    "success": Tolerance(0.0, 0.0, "a verdict on the spec (1, 0, empty = not judged): any change counts"),
}
"""Tolerance per checked metric; the timing columns are left out on purpose (they measure the machine)."""


def _number(value: object, where: str) -> float:
    # A tolerance file holds JSON/TOML numbers: text such as "0.1" is a mistake in the file, not a number.
    if not isinstance(value, int | float):
        raise ConfigError(f"{where} must be a finite number >= 0, got {value!r}")
    return validate.number(value, where, low=0)


def _tolerance(name: str, entry: object, path: Path) -> Tolerance:
    if name not in METRIC_COLUMNS:
        raise ConfigError(f"{path}: unknown metric {name!r}; valid: {', '.join(METRIC_COLUMNS)}")
    fields = {"abs", "rel", "why"}
    if not isinstance(entry, dict) or not entry.keys() <= fields or not entry.keys() & {"abs", "rel"}:
        raise ConfigError(
            f'{path}: {name} must be an object like {{"abs": 0.05, "rel": 0.0}} '
            f"(keys abs, rel, why), got {entry!r}"
        )
    why = entry.get("why", "")
    if not isinstance(why, str):
        raise ConfigError(f"{path}: {name}.why must be a string, got {why!r}")
    return Tolerance(
        _number(entry.get("abs", 0.0), f"{path}: {name}.abs"),
        _number(entry.get("rel", 0.0), f"{path}: {name}.rel"),
        why,
    )


def read_tolerances(path: Path) -> dict[str, Tolerance]:
    """The tolerances listed in a JSON (or ``.toml``) file, by metric name.

    Raises
    ------
    ConfigError
        If the file is missing or unreadable, names an unknown metric, or gives a negative or
        non-finite tolerance.
    """
    paths.require(path, "tolerances file", kind="file")
    data = stored.read_json(
        path, what="tolerances file", example='an object of metrics {"Tr": {"abs": 0.05}}'
    )
    return {name: _tolerance(name, entry, path) for name, entry in data.items()}


def load_tolerances(path: Path | None = None) -> dict[str, Tolerance]:
    """:data:`DEFAULT_TOLERANCES`, with the metrics listed in the file at ``path`` (if any) replaced."""
    tolerances = dict(DEFAULT_TOLERANCES)
    if path is not None:
        tolerances.update(read_tolerances(path))
    return tolerances
