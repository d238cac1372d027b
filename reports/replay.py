"""The ``bench run`` command that replays one episode of a robust folder, from what the folder records."""

from __future__ import annotations

import shlex
from typing import Any

_KEPT_RUN_KEYS = ("K", "threads")
"""``--set`` keys of the run itself that a replay repeats (the seed is given by ``--seed``)."""
_OPTIONS = ("--scenario", "--preset", "--set")
"""The options of the recorded command line that a replay reads."""


def replay_command(
    config: dict[str, Any], controller: str, episode: int, seed: int, vary_value: float | None = None
) -> str:
    """The ``bench run`` command line that replays one episode of one controller of a robust folder
    that does not record one (``bench robust`` writes it into ``worst_episodes``).

    It names the plant, the controller, the scenario as it was given (``scenario_arg``, or the
    recorded command's ``--scenario``: a user's ``.toml`` path stays a path; else the scenario's
    name), the episode's seed and index, the horizon, the preset, the recorded ``--set`` overrides of
    the plant, of this controller and of the run (``K``, ``threads``; another controller's would be
    refused by ``bench run``), and a grid value as ``--truth plant.<parameter>=<value>`` (the
    simulated plant only, as the grid set it).
    """
    recorded = _recorded_options(str(config["provenance"]["command"]))
    scenario = config.get("scenario_arg") or recorded.get("--scenario", [str(config["scenario"]["name"])])[-1]
    args = ["bench", "run", "--plant", str(config["plant"]["name"]), "--controllers", controller]
    args += ["--scenario", str(scenario), "--seed", str(seed), "--episode", str(episode)]
    args += ["--steps", str(config["steps"])]
    preset = config.get("preset") or next(reversed(recorded.get("--preset", [])), None)
    if preset:
        args += ["--preset", str(preset)]
    for assignment in recorded.get("--set", []):
        key = assignment.partition("=")[0].strip()
        head, dot, _ = key.partition(".")
        if (dot and head in ("plant", controller)) or key in _KEPT_RUN_KEYS:
            args += ["--set", assignment]
    if vary_value is not None and config["vary"] is not None:
        args += ["--truth", f"plant.{config['vary']['parameter']}={vary_value!r}"]
    return shlex.join(args)


def _recorded_options(command: str) -> dict[str, list[str]]:
    """The values of ``--scenario``, ``--preset`` and ``--set`` in a recorded command line, in order."""
    try:
        tokens = shlex.split(command)
    except ValueError:  # an unbalanced quote: nothing can be read from it
        return {}
    options: dict[str, list[str]] = {}
    for i, token in enumerate(tokens):
        name, eq, value = token.partition("=")
        if name in _OPTIONS and eq:
            options.setdefault(name, []).append(value)
        elif token in _OPTIONS and i + 1 < len(tokens):
            options.setdefault(token, []).append(tokens[i + 1])
    return options
