"""The episodes of a scenario: re-exported from :mod:`scenarios.episodes`, where they are drawn (below
``controllers``, so that training under a scenario draws them as evaluation does)."""

from scenarios.episodes import COMPONENTS, Episode, draw_episodes, episode_generators

__all__ = ["COMPONENTS", "Episode", "draw_episodes", "episode_generators"]
