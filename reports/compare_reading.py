"""Read a comparison folder (``bench tune --controllers``) into a :class:`Comparison` record, checked.

A comparison tunes several controllers to one specification with one budget and one judge
(``bench.tune.compare``). Its folder holds, besides the storage (``study.db``):

``tune.json``
    ``{"comparison": {"format", "plant": {...}, "spec": str, "K": float, "evaluation": {...}},
    "storage": str | None}``: what the comparison is; ``plant`` as a run's ``config.json`` describes
    it, ``evaluation`` the judge (``horizon``, ``min_step``, ``x0``; under a scenario also
    ``scenario``, ``episodes``, ``fraction``).
``verdicts.csv``
    One row per controller, :data:`VERDICT_COLUMNS`: the tuned winner's ``parameters`` (as ``bench
    run --set`` words, or TD3's reward weights), ``met_tuning``, ``heldout`` ("k of n seeds", "k of n
    episodes" or "none (deterministic)"), its metrics, ``trials`` and ``feasible`` (completed and
    feasible trials), the tuning cost (``tune_wall_s``, ``tune_cpu_s``: the controller's
    ``cost.json``) and the untuned default's verdict and effort (``default_met``,
    ``default_CE_abs``; empty where the default lies outside the search space).
``comparison.json``
    ``plant`` (name), ``spec``, ``K`` (the K of the default designs), ``controllers``,
    ``evaluation``, ``controllers_records`` (per controller ``best``: its ``best.json``; ``heldout``:
    its held-out check; ``default``: the default's trial as a row of ``trials.csv``, or null;
    ``cost``: its ``cost.json``), ``provenance`` (as a run's ``config.json``), and, where the writer
    recorded them, ``budget`` and ``batch``.
``<controller>/trials.csv``
    Every trial of the controller's study: at least ``number``, ``state``, ``Tr``, ``CE_abs``,
    ``feasible``; a design tune's also ``refused`` (why the point is no design, else empty).
``best-run/``, ``default-run/``
    Run folders: the tuned winners at the comparison's test condition (TD3's at its K), and the
    untuned defaults of the classical families at the comparison's K.

The reader checks what the report needs (and that the files agree on the controllers), and
recomputes nothing.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from common import paths, stored
from common.errors import PathError, StoredFileError
from reports.errors import ReportError
from reports.reading import Run, read_run

TUNE_FILE, VERDICTS_FILE, COMPARISON_JSON = "tune.json", "verdicts.csv", "comparison.json"
TRIALS_FILE, BEST_RUN_DIR, DEFAULT_RUN_DIR = "trials.csv", "best-run", "default-run"
AGENT = "td3"
"""The learned controller: its default is its plant's paper preset, and it has no ``default-run/``."""
VERDICT_METRICS = ("Tr", "Ts", "O", "SSE", "CE_abs", "IAE", "sat_frac")
"""The metric columns of ``verdicts.csv``."""
VERDICT_TEXT = ("controller", "parameters", "met_tuning", "heldout", "heldout_met", "default_met")
VERDICT_NUMERIC = (
    "heldout_k",
    "heldout_n",
    *VERDICT_METRICS,
    "trials",
    "feasible",
    "tune_wall_s",
    "tune_cpu_s",
    "default_CE_abs",
)
VERDICT_COLUMNS = (*VERDICT_TEXT, *VERDICT_NUMERIC)
_FLAGS = ("met_tuning", "heldout_met", "default_met")
"""The yes/no columns of ``verdicts.csv`` (``True``, ``False``, or empty where there is no verdict)."""
_RECORD_KEYS = ("plant", "spec", "K", "controllers", "evaluation", "controllers_records", "provenance")
_FILES = f"{TUNE_FILE}, {VERDICTS_FILE}, {COMPARISON_JSON}, <controller>/{TRIALS_FILE}, {BEST_RUN_DIR}/"
COMPLETE = "COMPLETE"


@dataclass(frozen=True, eq=False)
class Comparison:
    """The stored results of one comparison folder, parsed and checked."""

    path: Path
    record: dict[str, Any]
    """``tune.json``'s ``comparison``."""
    storage: str | None
    """``tune.json``'s ``storage``: the ``--storage`` given (``None``: ``study.db`` in the folder)."""
    data: dict[str, Any]
    """``comparison.json``."""
    verdicts: pd.DataFrame
    """``verdicts.csv``, in its order; the yes/no columns as ``True``, ``False`` or ``None``."""
    trials: Mapping[str, pd.DataFrame]
    """Per controller its ``trials.csv``: ``feasible`` as bool (False where the trial did not
    complete), ``refused`` as text (``""`` where it was a design, or where the file has no column)."""
    best_run: Run | None
    """``best-run/``; ``None`` only where no winner was run (no verdict row)."""
    default_run: Run | None
    """``default-run/``; ``None`` where no classical controller was compared."""

    @property
    def controllers(self) -> tuple[str, ...]:
        """The compared controllers, in the order of ``verdicts.csv``."""
        return tuple(self.verdicts["controller"])

    @property
    def default_k(self) -> float:
        """The K of the classical default designs (``comparison.json``)."""
        return float(self.data["K"])

    def records(self, controller: str) -> dict[str, Any]:
        """``comparison.json``'s record of ``controller``: ``best``, ``heldout``, ``default``, ``cost``."""
        found: dict[str, Any] = self.data["controllers_records"][controller]
        return found

    def verdict(self, controller: str) -> dict[str, Any]:
        """``controller``'s row of ``verdicts.csv``."""
        row: dict[str, Any] = self.verdicts[self.verdicts["controller"] == controller].iloc[0].to_dict()
        return row


def is_comparison(folder: str | Path) -> bool:
    """Whether ``folder`` is a comparison folder: its ``tune.json`` has a ``"comparison"`` key, or it
    holds ``comparison.json`` or ``verdicts.csv`` (so that a comparison whose record is damaged is told
    what a comparison folder needs, not what a TD3 tune folder needs)."""
    path = Path(folder)
    if (path / COMPARISON_JSON).exists() or (path / VERDICTS_FILE).exists():
        return True
    try:
        record = stored.read_json(path / TUNE_FILE)
    except (StoredFileError, PathError):
        return False
    return "comparison" in record


def read_comparison(folder: str | Path) -> Comparison:
    """Read and check the files of one comparison folder.

    Raises
    ------
    ReportError
        Naming the file, if ``tune.json``, ``verdicts.csv``, ``comparison.json``, a compared
        controller's ``trials.csv``, ``best-run/`` or ``default-run/`` is missing, unreadable or lacks
        what the report needs, or the files disagree on the controllers or a winner's trial.
    """
    path = Path(folder)
    try:
        paths.require(path, "comparison folder", kind="folder")
    except PathError as exc:
        raise ReportError(str(exc)) from None
    tune = _json(path / TUNE_FILE)
    record, storage = tune.get("comparison"), tune.get("storage")
    if not isinstance(record, dict) or not {"spec", "plant", "K", "evaluation"} <= set(record):
        raise ReportError(
            f"{path / TUNE_FILE}: not a comparison's record (no comparison with spec, plant, K, evaluation)"
        )
    verdicts = _verdicts(path / VERDICTS_FILE)
    data = _json(path / COMPARISON_JSON)
    missing = [key for key in _RECORD_KEYS if key not in data]
    if missing:
        raise ReportError(f"{path / COMPARISON_JSON}: missing key(s) {', '.join(missing)}")
    names = list(verdicts["controller"])
    records = data["controllers_records"]
    if not isinstance(records, dict) or sorted(records) != sorted(names):
        found = ", ".join(sorted(records)) if isinstance(records, dict) else "none"
        raise ReportError(
            f"{path / COMPARISON_JSON}: controllers_records has {found}, but {VERDICTS_FILE} has "
            f"{', '.join(names) or 'none'}"
        )
    trials = {
        name: _trials(path / name / TRIALS_FILE, records[name], path / COMPARISON_JSON) for name in names
    }
    tuned = [n for n in names if n != AGENT or (records[n].get("best") or {}).get("label")]
    classical = [n for n in names if n != AGENT]
    best_run = _run(path / BEST_RUN_DIR, tuned, "the tuned winners")
    default_run = _run(path / DEFAULT_RUN_DIR, classical, "the classical defaults")
    storage = None if storage is None else str(storage)
    return Comparison(path, record, storage, data, verdicts, trials, best_run, default_run)


def _json(file: Path) -> dict[str, Any]:
    if not file.is_file():
        raise ReportError(f"{file}: file missing; a comparison folder holds {_FILES}")
    try:
        found: dict[str, Any] = stored.read_json(file)
    except StoredFileError as exc:
        raise ReportError(str(exc)) from None
    return found


def _verdicts(file: Path) -> pd.DataFrame:
    if not file.is_file():
        raise ReportError(
            f"{file}: file missing; a comparison folder holds {_FILES} ({VERDICTS_FILE} is written once "
            "every controller's study holds its budget: rerun the comparison's command)"
        )
    try:
        frame = stored.read_csv(file, required=VERDICT_COLUMNS, text=VERDICT_TEXT, what="verdict table")
    except StoredFileError as exc:
        raise ReportError(str(exc)) from None
    if frame.empty:
        raise ReportError(f"{file}: no controller rows")
    repeated = sorted({n for n in frame["controller"] if list(frame["controller"]).count(n) > 1})
    if repeated:
        raise ReportError(f"{file}: more than one row for controller(s) {', '.join(repeated)}")
    for column in _FLAGS:
        values = frame[column].str.strip()
        wrong = sorted(set(values) - {"True", "False", ""})
        if wrong or (column == "met_tuning" and "" in set(values)):
            allowed = "True or False" if column == "met_tuning" else "True, False or empty"
            raise ReportError(
                f"{file}: column {column} holds {', '.join(wrong) or 'an empty cell'}; expected {allowed}"
            )
        frame[column] = values.map({"True": True, "False": False, "": None})
    return frame


def _trials(file: Path, record: Any, source: Path) -> pd.DataFrame:
    if not file.is_file():
        raise ReportError(f"{file}: file missing; every compared controller's folder holds {TRIALS_FILE}")
    required = ("number", "state", "Tr", "CE_abs", "feasible")
    try:
        frame = stored.read_csv(file, required=required, text=("state", "feasible", "refused", "notes"))
    except StoredFileError as exc:
        raise ReportError(str(exc)) from None
    flags = frame["feasible"].str.strip()
    wrong = sorted(set(flags) - {"True", "False", ""})
    if wrong:
        raise ReportError(f"{file}: column feasible holds {', '.join(wrong)}; expected True, False or empty")
    frame["feasible"] = (flags == "True") & (frame["state"] == COMPLETE)
    if "refused" not in frame:
        frame["refused"] = ""
    numbers = frame["number"]
    if numbers.isna().any() or numbers.duplicated().any() or not (numbers == numbers.round()).all():
        raise ReportError(f"{file}: column number must hold one distinct trial number per row")
    frame["number"] = numbers.astype(int)
    best = record.get("best") if isinstance(record, dict) else None
    if not isinstance(best, dict) or "trial" not in best or "metrics" not in best:
        raise ReportError(f"{source}: the record of {file.parent.name} has no best with trial and metrics")
    if int(best["trial"]) not in set(frame["number"]):
        raise ReportError(f"{source}: {file.parent.name}'s winner, trial {best['trial']}, is not in {file}")
    return frame


def _run(folder: Path, expected: list[str], what: str) -> Run | None:
    """The run folder of ``expected`` controllers (``None`` where none is expected)."""
    if not expected:
        return None
    if not folder.is_dir():
        raise ReportError(
            f"{folder}: folder missing; a comparison folder holds the run of {what} ({', '.join(expected)})"
        )
    run = read_run(folder)
    if sorted(run.controllers) != sorted(expected):
        raise ReportError(
            f"{folder}: the run of {what} has {', '.join(run.controllers)}; expected {', '.join(expected)}"
        )
    return run
