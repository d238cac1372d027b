"""``python -m bench.cli``: the ``bench`` console script."""

from bench.cli import console

console()
