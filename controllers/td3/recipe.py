"""How a stored agent is made, as a typed value: :class:`Recipe`, the arguments of ``bench train``.

The store's and the controller's messages say how to make an agent that is missing or damaged. They
build a :class:`Recipe` and print :meth:`Recipe.command`; no message spells ``bench train``'s options
itself. ``tests/test_recipe.py`` parses every rendered recipe with ``bench``'s own parser, so a change
to the command line that a recipe no longer follows fails there, not in a user's terminal.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass


@dataclass(frozen=True)
class Recipe:
    """The ``bench train`` arguments that make one agent.

    Attributes
    ----------
    plant : str
        ``--plant``.
    seed : int
        ``--seed``.
    trainer : str
        ``--trainer`` (``sb3``, the command's default, is not printed).
    preset : str or None
        ``--preset``.
    scenario : str or None
        ``--scenario`` (a library scenario's name).
    steps : int or None
        ``--steps`` (``None``: the preset's length, not printed).
    label : str or None
        ``--label``.
    settings : tuple of str
        The ``--set`` assignments, in order (``K=...``, ``plant.<field>=...``).
    """

    plant: str
    seed: int
    trainer: str = "sb3"
    preset: str | None = None
    scenario: str | None = None
    steps: int | None = None
    label: str | None = None
    settings: tuple[str, ...] = ()

    def words(self) -> list[str]:
        """The options after ``bench train``, in a fixed order (``--trainer`` last)."""
        words = ["--plant", self.plant]
        if self.preset is not None:
            words += ["--preset", self.preset]
        if self.label is not None:
            words += ["--label", self.label]
        for assignment in self.settings:
            words += ["--set", assignment]
        words += ["--seed", str(self.seed)]
        if self.scenario is not None:
            words += ["--scenario", self.scenario]
        if self.steps is not None:
            words += ["--steps", str(self.steps)]
        return words if self.trainer == "sb3" else [*words, "--trainer", self.trainer]

    def command(self) -> str:
        """``bench train ...``, quoted for a POSIX shell."""
        return shlex.join(["bench", "train", *self.words()])

    def __str__(self) -> str:
        return self.command()
