"""``summary.csv`` of robust folders computed again from their stored ``metrics.csv``, without
running a loop.

``python -m bench.workflows.resummarise FOLDER...`` reads each folder written by ``bench robust`` (checked by
:func:`reports.robust_reading.read_robust`), recomputes its ``summary.csv`` from the stored
per-episode metrics and verdicts with the current statistics (:func:`bench.workflows.robust.summary_table`,
the function ``bench robust`` itself uses, with the folder's scenario, grid and seed), records when,
at which revision, by which command and with which packages in ``config.json``
(:data:`reports.schema.SUMMARY_PROVENANCE`), and renders the reports again. Every other file stays
as it was.

It is for a change of the statistics alone (issue 16: success rates got Wilson score intervals). The
metrics are stored at full precision, so what depends only on them (the medians, the bootstrap
intervals with the folder's seed) comes out as stored; a change of a plant, a controller or a
metric needs the loops run again (``results/robustness/update.sh``).
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Any

from bench.core import provenance
from bench.workflows.robust import summary_table
from common.atomic import write_atomic, write_json
from common.errors import ConfigError


def resummarise(folder: Path, *, record: dict[str, Any]) -> list[Path]:
    """Recompute ``summary.csv`` of the robust folder ``folder`` from its ``metrics.csv``, record how in
    its ``config.json`` and render its reports again; returns the files written.

    ``record`` is the provenance of the recomputation (:func:`bench.core.provenance.collect` with its
    command; its ``seed`` is set to the folder's, the seed of the bootstrap). :func:`main` collects it
    once, before the first folder is written, so that it names the revision the command ran at: one
    collected later would find the work tree changed by the folders already written.

    Raises
    ------
    ReportError
        If the folder does not follow the schema of a robust folder (:mod:`reports.schema`); nothing
        is written then.
    """
    import reports
    from reports.robust_reading import read_robust
    from reports.schema import CONFIG_FILE, SUMMARY_FILE, SUMMARY_PROVENANCE

    robust = read_robust(folder)
    config = robust.config
    seed = int(config["seed"])
    table = summary_table(
        robust.metrics, scenario=robust.scenario, grid=config["vary"] is not None, seed=seed
    )
    written = [write_atomic(robust.path / SUMMARY_FILE, table.to_csv(index=False))]
    written.append(
        write_json(robust.path / CONFIG_FILE, config | {SUMMARY_PROVENANCE: record | {"seed": seed}})
    )
    return [*written, *reports.render_robust(robust.path)]


def main(argv: list[str] | None = None) -> int:
    """Resummarise every folder named in ``argv``; returns the exit status (2: a folder is refused)."""
    args = sys.argv[1:] if argv is None else argv
    if not args:
        print(
            "usage: python -m bench.workflows.resummarise FOLDER...  (folders written by bench robust)",
            file=sys.stderr,
        )
        return 2
    command = shlex.join(["python", "-m", "bench.workflows.resummarise", *args])
    record = provenance.collect(seed=0, threads=1, command=command)
    for folder in args:
        try:
            written = resummarise(Path(folder), record=record)
        except ConfigError as exc:
            print(f"bench.workflows.resummarise: error: {exc}", file=sys.stderr)
            return 2
        print(f"{folder}: {len(written)} files written")
    return 0


if __name__ == "__main__":
    sys.exit(main())
