"""Scenarios below the controllers: the data model (:mod:`scenarios.model`), the episodes a scenario
draws (:mod:`scenarios.episodes`) and their disturbances (:mod:`scenarios.disturbances`).

Imports run ``plants`` -> ``scenarios`` -> ``controllers`` -> ``bench``: evaluation (``bench robust``,
``bench run --scenario``) and training under a scenario (``bench train --scenario``, the TD3
trainers) draw episodes through the one :func:`draw_episodes`. The library of named scenarios and
what identifies a scenario (its content, not its name) are :mod:`scenarios.library`;
:mod:`bench.scenario` loads a name or a user's file.
"""

from scenarios.disturbances import NO_DISTURBANCES, Disturbances
from scenarios.episodes import COMPONENTS, EVALUATION, TRAINING, Episode, draw_episodes, episode_generators
from scenarios.library import ScenarioIdentity, identified, scenario_identity
from scenarios.model import Scenario, parse_scenario

__all__ = [
    "COMPONENTS",
    "EVALUATION",
    "NO_DISTURBANCES",
    "TRAINING",
    "Disturbances",
    "Episode",
    "Scenario",
    "ScenarioIdentity",
    "draw_episodes",
    "episode_generators",
    "identified",
    "parse_scenario",
    "scenario_identity",
]
