"""Read a tune folder (``bench tune``) into a :class:`Tune` record, checked.

The folder holds ``tune.json`` (the tune's identity), ``trials.csv`` (one row per trial), and, once a
candidate completed, ``best.json``; when the study holds its budget also ``importances.csv`` (or
``importances.txt``, why there is none) and ``best-run/`` (a run folder: the best agent beside pid,
place, lqr and mpc), and for a scenario tune ``best-robust/`` (a robust folder: the same on the tune's
episodes). The reader checks what the report needs and recomputes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from common import paths, stored
from common.errors import PathError, StoredFileError
from reports.errors import ReportError
from reports.reading import Run, default_name, read_run, relabel
from reports.robust_reading import Robust, read_robust
from reports.schema import TARGET_KEY

TUNE_FILE, TRIALS_FILE, BEST_FILE = "tune.json", "trials.csv", "best.json"
IMPORTANCES_FILE, IMPORTANCES_REASON_FILE, BEST_RUN_DIR = "importances.csv", "importances.txt", "best-run"
BEST_ROBUST_DIR = "best-robust"
"""A scenario tune's ``bench robust`` of the best agent beside the others on the tune's episodes."""
PARAMETERS = ("K", "lambda1", "lambda2", "w1", "w2")
"""The searched (or pinned) parameters, the first columns of ``trials.csv`` after the state."""
TRIAL_METRICS = ("Tr", "Tr_10_90", "Ts", "O", "SSE", "CE_abs", "CE_sq", "IAE", "sat_frac")
"""The metric columns of ``trials.csv``."""
TRIAL_TEXT = ("state", "notes", "feasible", "agent_hash", "label")
TRIAL_COLUMNS = ("number", "state", *PARAMETERS, *TRIAL_METRICS, "notes", "violation", "feasible", "label")
COMPLETE = "COMPLETE"
AGENT = "td3"
"""The tuned agent's name in ``best-run/``; the other controllers there are the classical defaults."""
_FILES = f"{TUNE_FILE}, {TRIALS_FILE} (and {BEST_FILE} once a candidate completed)"
_TUNE_ONLY = (TRIALS_FILE, BEST_FILE, "study.db")
"""Files only a tune folder holds besides ``tune.json`` (``study.db``: ``bench.tune.study.DB_FILE``,
named here because ``reports`` imports nothing of ``bench``)."""


@dataclass(frozen=True, eq=False)
class Tune:
    """The stored results of one tune folder, parsed and checked."""

    path: Path
    record: dict[str, Any]
    """``tune.json``: ``{"identity": {...}, "storage": str | None}``."""
    trials: pd.DataFrame
    """``trials.csv``; ``feasible`` as bool (False where the trial did not complete)."""
    best: dict[str, Any] | None
    """``best.json``, or ``None`` before any candidate completed."""
    importances: pd.DataFrame | None
    """``importances.csv`` (``parameter``, ``importance``), or ``None``."""
    importances_reason: str
    """Why there are no importances (``importances.txt``, or that neither file exists)."""
    best_run: Run | None
    """``best-run/`` as a run, or ``None`` where the folder has none."""
    best_robust: Robust | None = None
    """``best-robust/`` (a scenario tune's), or ``None`` where the folder has none."""

    @property
    def identity(self) -> dict[str, Any]:
        identity: dict[str, Any] = self.record["identity"]
        return identity

    @property
    def spec(self) -> str:
        return str(self.identity["spec"])

    @property
    def plant(self) -> str:
        return str(self.identity["agent"]["plant"]["name"])

    def best_run_shown(self) -> Run | None:
        """``best-run/`` with each controller other than the agent named as what it is: its family's
        default design at the agent's K (``"pid, default (from K = 6.58)"``, K from ``best-run/``'s
        ``config.json``), as every table and legend of the report shows it."""
        run = self.best_run
        if run is None:
            return None
        K = float(run.config[TARGET_KEY]["K"])
        return relabel(run, {name: default_name(name, K) for name in run.controllers if name != AGENT})

    def completed(self) -> pd.DataFrame:
        """The rows of completed trials, by trial number."""
        rows = self.trials[self.trials["state"] == COMPLETE]
        return rows.sort_values("number", kind="stable")


def is_tune(folder: str | Path) -> bool:
    """Whether ``folder`` is a tune folder: it holds ``tune.json`` (readable or not) or a file only a
    tune writes (``trials.csv``, ``best.json``, the study's default ``study.db``), so that a tune folder
    whose record is missing or damaged is read as a tune and told what a tune folder needs
    (:func:`read_tune`), not what a run folder needs."""
    path = Path(folder)
    return any((path / name).exists() for name in (TUNE_FILE, *_TUNE_ONLY))


def read_tune(folder: str | Path) -> Tune:
    """Read and check the files of one tune folder.

    Raises
    ------
    ReportError
        If ``tune.json`` or ``trials.csv`` is missing, unreadable or lacks what the report needs, a
        present ``best.json``, ``importances.csv`` or ``best-run/`` is damaged, or best.json names a
        trial that trials.csv does not hold.
    """
    path = Path(folder)
    try:
        paths.require(path, "tune folder", kind="folder")
    except PathError as exc:
        raise ReportError(str(exc)) from None
    record = _json(path / TUNE_FILE, required=True)
    assert record is not None
    identity = record.get("identity")
    if not isinstance(identity, dict) or not {"spec", "space", "agent"} <= set(identity):
        raise ReportError(
            f"{path / TUNE_FILE}: not a bench tune record (no identity with spec, space, agent)"
        )
    trials = _trials(path / TRIALS_FILE)
    best = _json(path / BEST_FILE, required=False)
    if best is not None:
        missing = [k for k in ("met", "trial", "weights", "metrics", "run_command") if k not in best]
        if missing:
            raise ReportError(f"{path / BEST_FILE}: missing key(s) {', '.join(missing)}")
        if int(best["trial"]) not in set(trials["number"].astype(int)):
            raise ReportError(f"{path / BEST_FILE}: trial {best['trial']} is not in {TRIALS_FILE}")
    importances, reason = _importances(path)
    best_run = read_run(path / BEST_RUN_DIR) if (path / BEST_RUN_DIR).is_dir() else None
    best_robust = read_robust(path / BEST_ROBUST_DIR) if (path / BEST_ROBUST_DIR).is_dir() else None
    return Tune(path, record, trials, best, importances, reason, best_run, best_robust)


def _json(file: Path, *, required: bool) -> dict[str, Any] | None:
    if not file.is_file():
        if required:
            raise ReportError(f"{file}: file missing; a tune folder holds {_FILES}")
        return None
    try:
        found: dict[str, Any] = stored.read_json(file)
    except StoredFileError as exc:
        raise ReportError(str(exc)) from None
    return found


def _trials(file: Path) -> pd.DataFrame:
    if not file.is_file():
        raise ReportError(f"{file}: file missing; a tune folder holds {_FILES}")
    try:
        frame = stored.read_csv(file, required=TRIAL_COLUMNS, text=TRIAL_TEXT, numeric="others")
    except StoredFileError as exc:
        raise ReportError(str(exc)) from None
    flags = frame["feasible"].str.strip()
    wrong = sorted(set(flags) - {"True", "False", ""})
    if wrong:
        raise ReportError(f"{file}: column feasible holds {', '.join(wrong)}; expected True, False or empty")
    frame["feasible"] = (flags == "True") & (frame["state"] == COMPLETE)
    numbers = frame["number"].to_numpy(dtype=float)
    if not np.isfinite(numbers).all() or len(set(numbers)) != len(numbers):
        raise ReportError(f"{file}: column number must hold one distinct trial number per row")
    frame["number"] = numbers.astype(int)
    return frame


def _importances(path: Path) -> tuple[pd.DataFrame | None, str]:
    file, why = path / IMPORTANCES_FILE, path / IMPORTANCES_REASON_FILE
    if file.is_file():
        try:
            frame = stored.read_csv(file, required=("parameter", "importance"), text=("parameter",))
        except StoredFileError as exc:
            raise ReportError(str(exc)) from None
        return frame, ""
    if why.is_file():
        try:
            return None, stored.read_text(why).strip()
        except StoredFileError as exc:
            raise ReportError(str(exc)) from None
    return None, f"the folder has no {IMPORTANCES_FILE} (written when the study holds its budget)"
