"""Provenance stored with every result: versions, git revision, machine, seed, threads, command."""

from __future__ import annotations

import datetime as dt
import platform
import subprocess
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

PACKAGES = (
    "numpy",
    "scipy",
    "control",
    "casadi",
    "pandas",
    "matplotlib",
    "jinja2",
    "gymnasium",
    "torch",
    "stable-baselines3",
)
"""Packages whose versions can change a metric table."""

_ROOT = Path(__file__).resolve().parents[1]


def git_revision(root: Path = _ROOT) -> str:
    """``git rev-parse HEAD`` of the project, with ``-dirty`` if the work tree has changes to tracked
    files; ``"unknown"`` outside a git checkout."""
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{rev}-dirty" if dirty else rev


def package_versions() -> dict[str, str]:
    """Installed version of each of :data:`PACKAGES` (``"not installed"`` where absent)."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def collect(*, seed: int, threads: int, command: str) -> dict[str, Any]:
    """The provenance record written into ``config.json``."""
    return {
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "git_revision": git_revision(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "threads": threads,
        "seed": seed,
        "packages": package_versions(),
        "command": command,
    }
