"""``bench tune``: reward weights found from a design specification, with Optuna.

The paper names its open problem: "a mapping between the performance parameters and the reward
parameters to directly achieve the control system design specifications". A tune searches that
mapping for one plant and one specification (:func:`bench.core.spec.parse_spec`, e.g.
``"Tr<=0.35,O<=2,SSE<=0.5"``):

1. Optuna asks for a batch of B candidates (K, lambda1, lambda2, w1, w2; the space is
   :mod:`bench.tune.study`'s);
2. the B candidates are trained together as one population
   (:func:`controllers.td3.population.train_population`), each an
   :class:`~controllers.td3.agent.AgentConfig` of the documented defaults
   (:func:`~controllers.td3.agent.default_config`) that differs from the others in its reward only:
   the same episode rule (the plant's paper preset's where it has one), hyperparameters, training
   length and seed, so the batch is one group and its agents start from the same initial weights;
   with ``--seeds N`` each candidate is trained on the seeds ``--seed`` to ``--seed + N - 1``, the
   batch's B x N agents one population (:mod:`bench.tune.seeds`);
3. each agent runs through the harness (:func:`bench.core.harness.simulate`) on the nominal plant at
   its test condition (``x0`` to ``y_ref``, one training episode long), is scored by
   :func:`bench.core.metrics.evaluate` and judged by the spec's margins
   (:meth:`bench.core.spec.Spec.margins`);
   with ``--scenario S`` it runs instead on the episodes of ``S`` that ``bench robust`` draws from
   ``--seed``, and is feasible when at least ``--fraction`` of them meet the spec
   (:mod:`bench.tune.scenario`: the constraints, the metrics and the objective of that case);
4. the margins become the trial's Optuna constraints (feasible when every margin <= 0), the
   objective is the control effort ``CE_abs``, and the trials are told. A candidate of several seeds
   is judged on its runs pooled (its N agents, or its (seed, episode) runs under a scenario): feasible
   when at least ``--fraction`` of them meet the spec, its constraints the F-quantiles of the margins
   over the runs and a ``success`` margin, its objective the mean ``CE_abs`` (:mod:`bench.tune.seeds`).

Why minimise ``CE_abs`` among the feasible: the specification says what the response must do, and
of the agents that do it the one that spends least input is the better design (the paper reports CE
beside every entry for that reason). One objective keeps TPE with constraints simple: the feasible
trials are ranked by one number, the infeasible ones by their total violation. Why TPE: it reads
the constraints of every trial, it proposes a whole batch through ask/tell (with ``constant_liar``,
the pending candidates of a batch are kept apart), and one proposal costs milliseconds; a Gaussian
process sampler costs much more per trial and gains little when every trial is a noisy training.

Outputs in ``out`` (the study's SQLite file ``study.db`` is the resume state, unless ``--storage``
names another database): ``tune.json`` (the tune's identity and storage), ``trials.csv`` (one row per
trial: number, state, the weights, metrics, margins, total violation, feasible, agent hash and, for
the trials that were best when they were found, the label of their stored agent) and ``best.json``
(the best feasible candidate, lowest CE; where none is feasible, the one of least total violation,
with ``"met": false``), both rewritten atomically after every batch. When the study holds its budget,
:func:`finish` writes ``importances.csv`` (PED-ANOVA, or ``importances.txt`` saying why not),
``best-run/`` (the best agent beside pid, place, lqr and mpc: best.json's ``bench run``), for a scenario
tune ``best-robust/`` (the same on the scenario's episodes: best.json's ``bench robust``) and the report
(``report.md``, ``report.html``); rerunning a finished tune's command does only these. Each candidate
that is the best so far when its batch ends is put in the model store at once (``tune-<spec>-<id>-t<trial>/
population-seed<S>``, one per training seed), so an interrupted tune loses at most its running batch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from bench.tune.judge import OBJECTIVE, RESULT_METRICS
    from bench.tune.outputs import write_outputs
    from bench.tune.plan import (
        API_COMMAND,
        BEST_FILE,
        MAX_BUDGET,
        TRIALS_FILE,
        TUNE_FILE,
        TunePlan,
        TuneResult,
        resolve_tune,
        spec_slug,
    )
    from bench.tune.run import finish, run_tune, tune

_HOMES = {
    "OBJECTIVE": "judge",
    "RESULT_METRICS": "judge",
    "write_outputs": "outputs",
    "finish": "run",
    "run_tune": "run",
    "tune": "run",
}
"""Where the names of the package's API live (the rest: :mod:`bench.tune.plan`). They are imported
on first use, so that ``bench --help`` (which imports :mod:`bench.cli.tune`) loads neither pandas
nor torch."""


def __getattr__(name: str) -> Any:
    if name not in __all__:
        raise AttributeError(f"module 'bench.tune' has no attribute {name!r}")
    module = importlib.import_module(f"bench.tune.{_HOMES.get(name, 'plan')}")
    return getattr(module, name)


__all__ = [
    "API_COMMAND",
    "BEST_FILE",
    "MAX_BUDGET",
    "OBJECTIVE",
    "RESULT_METRICS",
    "TRIALS_FILE",
    "TUNE_FILE",
    "TunePlan",
    "TuneResult",
    "finish",
    "resolve_tune",
    "run_tune",
    "spec_slug",
    "tune",
    "write_outputs",
]
