"""The held-out check of a comparison's winners: each best design judged again on data it was not
tuned on.

A tuned winner is the best of B candidates on the tuning data, so its figures there are biased toward
luck (rl-baselines3-zoo's best trials, evaluated on one seed, often fail to reproduce). After every
study holds its budget, each controller's best is judged once more:

* **TD3**: the winner's configuration retrained on :data:`HELDOUT_SEEDS` fresh training seeds
  (:func:`heldout_seeds`: ``HELDOUT_OFFSET + seed + i``, never a tuning seed), trained together as one
  population, each agent judged by the tune's judge (under a scenario, on its held-out episodes); the
  check reports k of n seeds that meet the spec;
* **every winner under a scenario**: judged on episodes drawn from another seed stream
  (:func:`heldout_episode_seed`), so that no episode is one it was tuned on; the verdict is the
  tune's (at least ``--fraction`` of the judged episodes), and k of n counts the episodes that meet
  the spec;
* a classical winner of a nominal tune has nothing held out: the plant and the design are
  deterministic, so the tuning data is all there is (said so, not counted).

The results are kept in ``heldout.json`` in the comparison's folder, keyed by each winner (its
controller, trial and parameters): a rerun recomputes only a winner that changed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.tune.judge import RESULT_METRICS, finite
from bench.tune.study import violation
from common import stored
from common.atomic import write_json

if TYPE_CHECKING:
    from bench.tune.designs import DesignPlan
    from bench.tune.judge import Evaluation
    from bench.tune.plan import TunePlan

HELDOUT_FILE = "heldout.json"
HELDOUT_SEEDS = 3
"""Fresh training seeds of the TD3 winner's held-out check."""
HELDOUT_OFFSET = 1_000_000
"""Held-out seeds start here (plus ``--seed``): far above any tuning seed, which are ``--seed`` and
the few after it."""


def heldout_seeds(seed: int, tuning: tuple[int, ...] = ()) -> tuple[int, ...]:
    """The TD3 winner's held-out training seeds: :data:`HELDOUT_SEEDS` seeds from
    ``HELDOUT_OFFSET + seed``, disjoint from the ``tuning`` seeds (asserted)."""
    seeds = tuple(HELDOUT_OFFSET + seed + i for i in range(HELDOUT_SEEDS))
    assert not set(seeds) & set(tuning), (seeds, tuning)
    return seeds


def heldout_episode_seed(seed: int) -> int:
    """The seed of the held-out episodes of a scenario tune whose episodes are drawn from ``seed``."""
    return HELDOUT_OFFSET + seed


def _key(controller: str, best: Mapping[str, Any]) -> dict[str, Any]:
    """What identifies a winner: a rerun whose winner has this key reuses its check."""
    chosen = best.get("point") if "point" in best else best.get("agent_hash")
    return {"controller": controller, "trial": best.get("trial"), "chosen": chosen}


def _summary(evaluation: Evaluation) -> dict[str, Any]:
    summary: dict[str, Any] = {
        "met": violation(evaluation.margins) == 0,
        "metrics": {k: evaluation.metrics[k] for k in (*RESULT_METRICS, "notes")},
        "margins": evaluation.margins,
    }
    if evaluation.scenario is not None:
        summary |= {"success": evaluation.scenario["success"], "judged": evaluation.scenario["judged"]}
    return finite(summary)


def check_design(plan: DesignPlan, best: Mapping[str, Any]) -> dict[str, Any]:
    """A design winner's held-out check: its scenario's held-out episodes, or nothing (nominal)."""
    judge = plan.judge
    if judge.scenario is None:
        return {
            "kind": "none",
            "why": "nominal tune: plant and design are deterministic, the tuning data is all there is",
        }
    seed = heldout_episode_seed(judge.seed)
    held = dataclasses.replace(plan, judge=judge.with_seed(seed))
    evaluation = held.evaluate(best["point"])
    verdicts = [] if evaluation.scenario is None else evaluation.scenario["verdicts"]
    judged = [v for v in verdicts if v is not None]
    return {
        "kind": "episodes",
        "episode_seed": seed,
        "tuning_episode_seed": judge.seed,
        "met": violation(evaluation.margins) == 0,
        "k": sum(1 for v in judged if v == 1.0),
        "n": len(judged),
        "result": _summary(evaluation),
    }


def check_td3(plan: TunePlan, best: Mapping[str, Any]) -> dict[str, Any]:
    """The TD3 winner retrained on held-out seeds (one population) and judged (under a scenario, on
    held-out episodes): k of n seeds meet the spec."""
    import torch

    from controllers.td3.agent import from_dict
    from controllers.td3.population import train_population

    config = from_dict(best["agent"])
    tuning = tuple(best.get("seeds") or (config.seed,))
    seeds = heldout_seeds(plan.template.seed, tuning)
    configs = [dataclasses.replace(config, seed=s) for s in seeds]
    agents = train_population(configs)
    judge = plan.judge
    if judge.scenario is not None:
        judge = judge.with_seed(heldout_episode_seed(judge.seed))
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(config.threads)
        loops = judge.loops()
        from bench.tune.loop import _controller

        results = [_summary(judge.judge(_controller(plan, agent), loops)) for agent in agents]
    finally:
        torch.set_num_threads(threads)
    k = sum(1 for r in results if r["met"])
    record: dict[str, Any] = {
        "kind": "seeds",
        "seeds": list(seeds),
        "tuning_seeds": list(tuning),
        "met": k == len(seeds),
        "k": k,
        "n": len(seeds),
        "per_seed": results,
    }
    if judge.scenario is not None:
        record |= {"episode_seed": judge.seed, "tuning_episode_seed": plan.judge.seed}
    return record


def held_out(out: Path, winners: Mapping[str, tuple[Mapping[str, Any], Any]]) -> dict[str, Any]:
    """The held-out check of every winner (``controller: (best.json, check)``, ``check(best)`` giving
    its record), reusing ``heldout.json``'s record of a winner that did not change; the file is
    rewritten (atomically) after every new check, so an interrupted call keeps the finished ones."""
    path = out / HELDOUT_FILE
    found: dict[str, Any] = stored.read_json(path, what="held-out checks") if path.is_file() else {}
    for controller, (best, check) in winners.items():
        key = _key(controller, best)
        previous = found.get(controller)
        if isinstance(previous, dict) and previous.get("key") == finite(key):
            continue
        found[controller] = finite({"key": key} | check(best))
        write_json(path, found)
    return {c: found[c] for c in winners}
