"""The model store: trained policies on disk with their metadata and training curves.

Layout: ``<root>/<plant>/<preset>/<trainer>-seed<seed>/`` holding ``model.zip`` (an SB3 archive),
``metadata.json`` (configuration and its hash, seed, thread count, versions, training time and
throughput, and the archive's SHA-256) and ``curve.csv`` (return per training episode). A model
directory is written into a temporary folder and renamed into place, so a store never holds half a
model. Loading verifies the archive against its recorded hash and the metadata against what was
asked for: a corrupted, truncated or mismatched model is reported, never silently used.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from controllers.settings import TD3_TRAINERS
from plants import ConfigError

DEFAULT_STORE = Path(__file__).resolve().parents[2] / "models"
"""The store shipped with the project (the policies of the default presets)."""
MODEL_FILE, METADATA_FILE, CURVE_FILE = "model.zip", "metadata.json", "curve.csv"
DEFAULTS_FILE = "defaults.json"
"""At the store's root: ``{preset: {"trainer": ..., "why": ...}}``, the trainer whose policy
``td3.trainer=auto`` evaluates for a preset where the store holds both (optional)."""
FORMAT = 1
"""Version of the metadata layout."""


class ModelStoreError(ConfigError):
    """A stored model is missing, corrupted or does not match what was asked for."""


@dataclass(frozen=True)
class ModelKey:
    """What identifies a stored agent."""

    plant: str
    preset: str
    seed: int = 0
    trainer: str = "sb3"
    """Which trainer made it (``sb3``, the reference, or ``population``)."""

    def train_command(self) -> str:
        """The command that makes this model."""
        command = f"bench train --plant {self.plant} --preset {self.preset} --seed {self.seed}"
        return command if self.trainer == "sb3" else f"{command} --trainer {self.trainer}"


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def config_hash(config: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of a training configuration (sorted keys, no whitespace)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class ModelStore:
    """A directory of trained agents."""

    root: Path = DEFAULT_STORE

    def preferred_trainer(self, plant: str, preset: str, seed: int) -> str:
        """The trainer ``td3.trainer=auto`` takes for this agent: the one :data:`DEFAULTS_FILE` names
        for the preset if its model is stored, else ``sb3`` (the reference) if stored, else
        ``population``."""
        defaults_file = self.root / DEFAULTS_FILE
        if defaults_file.is_file():
            try:
                defaults = json.loads(defaults_file.read_text())
                named = defaults.get(preset, {}).get("trainer")  # AttributeError: not an object
            except (json.JSONDecodeError, AttributeError):
                raise ModelStoreError(
                    f"{defaults_file} is not a JSON object of {{preset: {{trainer}}}}"
                ) from None
            if named in TD3_TRAINERS and self.directory(ModelKey(plant, preset, seed, named)).exists():
                return str(named)
        return "sb3" if self.directory(ModelKey(plant, preset, seed, "sb3")).exists() else "population"

    def directory(self, key: ModelKey) -> Path:
        """Where the model of ``key`` lives (whether or not it exists)."""
        return self.root / key.plant / key.preset / f"{key.trainer}-seed{key.seed}"

    def save(self, key: ModelKey, model: Any, metadata: dict[str, Any], curve: pd.DataFrame) -> Path:
        """Store ``model`` (anything with SB3's ``save(path)``) atomically, replacing an older one."""
        target = self.directory(key)
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
        try:
            model.save(tmp / MODEL_FILE)
            meta = {
                **metadata,
                "format": FORMAT,
                **{"plant": key.plant, "preset": key.preset, "seed": key.seed, "trainer": key.trainer},
                "model_file": MODEL_FILE,
                "model_sha256": sha256(tmp / MODEL_FILE),
                "model_bytes": (tmp / MODEL_FILE).stat().st_size,
            }
            (tmp / METADATA_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
            curve.to_csv(tmp / CURVE_FILE, index=False)
            if target.exists():
                old = target.with_name(f".{target.name}.old")
                shutil.rmtree(old, ignore_errors=True)
                os.replace(target, old)
                os.replace(tmp, target)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return target

    def metadata(self, key: ModelKey) -> dict[str, Any]:
        """The verified metadata of a stored model.

        Raises
        ------
        ModelStoreError
            If there is no model, its metadata is unreadable or names another model, or the archive
            does not match its recorded SHA-256 (corrupted or truncated).
        """
        where = self.directory(key)
        if not (where / MODEL_FILE).exists():
            raise ModelStoreError(
                f"no trained TD3 policy for plant {key.plant!r}, preset {key.preset!r}, seed {key.seed} "
                f"(trainer {key.trainer}) in {self.root}; make one with: {key.train_command()}"
            )
        try:
            meta: dict[str, Any] = json.loads((where / METADATA_FILE).read_text())
        except (OSError, ValueError) as exc:
            raise ModelStoreError(
                f"metadata of the model in {where} is missing or unreadable: {exc}"
            ) from None
        asked = {"plant": key.plant, "preset": key.preset, "seed": key.seed, "trainer": key.trainer}
        found = {k: meta.get(k) for k in asked}
        if found != asked or meta.get("format") != FORMAT:
            raise ModelStoreError(
                f"model in {where} is mismatched: its metadata says {found}, expected {asked}"
            )
        if sha256(where / MODEL_FILE) != meta.get("model_sha256"):
            raise ModelStoreError(
                f"model file {where / MODEL_FILE} is corrupted or truncated (its SHA-256 differs from the "
                f"one recorded at training); retrain with: {key.train_command()}"
            )
        return meta

    def load(self, key: ModelKey) -> tuple[Any, dict[str, Any]]:
        """Load a verified model (SB3, on the CPU) and its metadata."""
        from controllers.td3.sb3 import SplitLRTD3

        meta = self.metadata(key)
        path = self.directory(key) / MODEL_FILE
        try:
            model = SplitLRTD3.load(path, device="cpu")
        except Exception as exc:  # any failure to unpack the archive means it is unusable
            raise ModelStoreError(f"model file {path} cannot be loaded: {exc}") from None
        return model, meta

    def curve(self, key: ModelKey) -> pd.DataFrame:
        """The training curve (one row per episode) of a stored model."""
        return pd.read_csv(self.directory(key) / CURVE_FILE)
