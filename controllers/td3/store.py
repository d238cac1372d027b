"""The model store: trained policies on disk with their metadata and training curves.

Layout
------
``<root>/<plant>/<preset>/<trainer>-seed<seed>/`` holds the agent trained for the preset's full
length, ``<root>/<plant>/<preset>/<trainer>-seed<seed>-steps<N>/`` one trained for ``N`` steps
otherwise (``--steps`` of ``bench train``, ``sweep`` and ``reproduce``; ``td3.steps`` selects it): a
shorter or longer training is another agent, never a replacement of the full-length one. Each entry
holds ``model.zip`` (an SB3 archive), ``metadata.json`` (configuration and its hash, seed, thread
count, versions, training time and throughput, and the archive's SHA-256) and ``curve.csv`` (return
per training episode).

Writing
-------
An entry is built under a temporary name beside its destination (:func:`common.atomic.temporary_path`,
after :func:`common.atomic.clean_stale` has removed the temporaries of processes that died) and
published under an exclusive lock on the preset's folder (:func:`common.atomic.directory_lock`), so
that concurrent savers (sweep workers, two commands) never interleave. At publication:

- no entry there: the new one is renamed into place;
- a verified entry with the same configuration hash: the stored one is **kept** and the new one
  discarded. The hash covers everything that determines a training (plant, preset, trainer, steps,
  seed, threads, hyperparameters), so both are the same agent (bit-identical with SB3); keeping the
  first one means that an entry a run is reading, or that results were computed from, never changes
  under it, and that two savers of one key end with one entry whatever their order;
- a verified entry with a different hash: refused with :class:`ModelStoreError`, naming what differs;
  the stored agent is untouched (store the new one in another store, or remove the old one first);
- a damaged entry (one that fails :meth:`ModelStore.verify`): replaced
  (:func:`common.atomic.replace_directory`).

Reading
-------
Every file is read through :mod:`common.stored`. :meth:`ModelStore.metadata` verifies that the
metadata is of this format and names the asked agent, that its configuration hashes to its recorded
``config_hash`` (an edited configuration is refused) and that the archive matches its recorded
SHA-256. :func:`check_run` verifies that the agent was trained for what a run asks: the plant's name,
parameters, sample time, input bounds and update rule, and the preset's K and reward weights
(``lambda1``, ``lambda2``, ``w1``, ``w2``); trainer, seed and steps are part of the key. The initial
state and reference (``x0``, ``y_ref``) need not match: they are the episode condition a run tests
the agent under, not what the agent learned to control.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from common import stored
from common.atomic import (
    clean_stale,
    directory_lock,
    make_directories,
    replace_directory,
    require_fresh,
    temporary_path,
    write_atomic,
    write_json,
)
from common.errors import PathError, StoredFileError
from common.signals import shielded
from controllers.settings import TD3_TRAINERS
from controllers.td3.identity import (
    config_hash,
    differences,
    listed,
    plant_differences,
    plant_overrides,
    preset_differences,
    recorded_identity,
    show,
)
from controllers.td3.presets import get_preset
from plants import ConfigError

if TYPE_CHECKING:
    from controllers.td3.presets import Preset
    from plants import Plant

DEFAULT_STORE = Path(__file__).resolve().parents[2] / "models"
"""The store shipped with the project (the policies of the default presets)."""
MODEL_FILE, METADATA_FILE, CURVE_FILE = "model.zip", "metadata.json", "curve.csv"
CURVE_COLUMNS = ("episode", "steps", "return")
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
    steps: int | None = None
    """Training steps where they differ from the preset's full length; ``None``: the full length
    (make keys with :func:`model_key`, which maps the full length to ``None``)."""

    @property
    def folder(self) -> str:
        """The entry's folder name: ``<trainer>-seed<seed>[-steps<N>]``."""
        name = f"{self.trainer}-seed{self.seed}"
        return name if self.steps is None else f"{name}-steps{self.steps}"

    def total_steps(self) -> int:
        """The training steps of this agent."""
        return self.steps if self.steps is not None else get_preset(self.preset).total_steps

    def train_command(self) -> str:
        """The command that makes this model."""
        command = f"bench train --plant {self.plant} --preset {self.preset} --seed {self.seed}"
        if self.steps is not None:
            command += f" --steps {self.steps}"
        return command if self.trainer == "sb3" else f"{command} --trainer {self.trainer}"

    def identity(self) -> dict[str, Any]:
        """The fields metadata must carry for this key."""
        return {
            "plant": self.plant,
            "preset": self.preset,
            "seed": self.seed,
            "trainer": self.trainer,
            "steps": self.total_steps(),
        }


def model_key(
    plant: str, preset: str, seed: int = 0, trainer: str = "sb3", steps: int | None = None
) -> ModelKey:
    """The key of an agent trained for ``steps`` (``None`` or the preset's full length: the full one)."""
    full = get_preset(preset, plant).total_steps
    return ModelKey(plant, preset, seed, trainer, None if steps in (None, full) else steps)


def check_run(where: Path, meta: dict[str, Any], plant: Plant, preset: Preset) -> None:
    """Refuse an agent not trained for ``plant`` and ``preset`` (:data:`~controllers.td3.identity.
    PLANT_IDENTITY`, :data:`~controllers.td3.identity.PRESET_IDENTITY`; see the module docstring)."""
    found = plant_differences(meta["config"], plant)
    if found:
        said = [f"{k} = {show(a)} (the run: {show(b)})" for k, a, b in found]
        hint = plant_overrides(found)
        raise ModelStoreError(
            f"model in {where} was trained on a different plant: {listed(said)}; evaluate it on the plant "
            f"it was trained on{f' ({hint})' if hint else ''}, or train one for this plant into another "
            "store (bench train ... --store DIR)"
        )
    found = preset_differences(meta["config"], preset)
    if found:
        said = [f"{k} = {show(a)} (preset {preset.name}: {show(b)})" for k, a, b in found]
        raise ModelStoreError(
            f"model in {where} was trained with other settings than preset {preset.name}: {listed(said)}; "
            f"train one for the preset (bench train --preset {preset.name} ...) into another store"
        )


@dataclass(frozen=True)
class ModelStore:
    """A directory of trained agents."""

    root: Path = DEFAULT_STORE

    def __post_init__(self) -> None:
        root = Path(self.root)
        if root.exists() and not root.is_dir():
            raise PathError(f"model store {root} is not a directory; give a folder (or a new name)")
        object.__setattr__(self, "root", root)

    def require_writable(self) -> None:
        """Create the store's folder if needed and check that entries can be written into it, so that
        a training fails before it starts rather than when it saves."""
        require_fresh(self.root / f"probe-{os.getpid()}")

    def preferred_trainer(self, plant: str, preset: str, seed: int, steps: int | None = None) -> str:
        """The trainer ``td3.trainer=auto`` takes for this agent: the one :data:`DEFAULTS_FILE` names
        for the preset if its model is stored, else ``sb3`` (the reference) if stored, else
        ``population``."""
        defaults_file = self.root / DEFAULTS_FILE
        if defaults_file.exists():
            defaults = stored.read_json(defaults_file, what="store defaults (JSON object)")
            named = defaults.get(preset, {})
            if not isinstance(named, dict):
                raise ModelStoreError(
                    f"{defaults_file}: entry {preset!r} is not an object; expected {{preset: {{trainer}}}}"
                )
            trainer = named.get("trainer")
            if (
                trainer in TD3_TRAINERS
                and self.directory(ModelKey(plant, preset, seed, trainer, steps)).exists()
            ):
                return str(trainer)
        return "sb3" if self.directory(ModelKey(plant, preset, seed, "sb3", steps)).exists() else "population"

    def directory(self, key: ModelKey) -> Path:
        """Where the model of ``key`` lives (whether or not it exists)."""
        return self.root / key.plant / key.preset / key.folder

    def save(self, key: ModelKey, model: Any, metadata: dict[str, Any], curve: pd.DataFrame) -> Path:
        """Store ``model`` (anything with SB3's ``save(path)``) as the entry of ``key``; returns where.

        ``metadata`` must hold the training ``config`` (its hash is recorded). Publication follows the
        rules of the module docstring: an entry of the same configuration is kept, one of another
        configuration is refused, a damaged one is replaced.

        Raises
        ------
        ModelStoreError
            If the configuration is not that of ``key`` (another plant, preset, seed, trainer or
            number of steps), or a verified entry of another configuration is stored at ``key``.
        """
        target = self.directory(key)
        make_directories(target.parent)
        clean_stale(target.parent)
        staging = temporary_path(target)
        try:
            meta = _stage(key, target, staging, model, metadata, curve)
            with directory_lock(target.parent):
                self._publish(key, staging, meta)
        finally:
            with shielded():
                shutil.rmtree(staging, ignore_errors=True)
        return target

    def _publish(self, key: ModelKey, staging: Path, meta: dict[str, Any]) -> None:
        """Put the staged entry at ``key`` (hold the preset folder's lock)."""
        target = self.directory(key)
        if not os.path.lexists(target):
            with shielded():
                try:
                    os.rename(staging, target)
                except OSError as exc:
                    raise PathError.from_os(exc, target, "store model in") from None
        elif not self.holds(key, meta["config"]):  # what is there is damaged: nothing worth keeping
            replace_directory(staging, target)
        # else the same training is stored: keep it (module docstring)

    def holds(self, key: ModelKey, config: dict[str, Any]) -> bool:
        """Whether a verified agent of ``config`` is stored at ``key``; ``False`` if none or a damaged one.

        Raises
        ------
        ModelStoreError
            If a verified agent of another configuration is stored there (the message lists the
            differences): training ``config`` for ``key`` could never be stored.
        """
        try:
            existing = self.verify(key)
        except ModelStoreError:
            return False
        if existing["config_hash"] == config_hash(config):
            return True
        target = self.directory(key)
        said = [
            f"{k} (stored: {show(a)}, new: {show(b)})" for k, a, b in differences(existing["config"], config)
        ]
        raise ModelStoreError(
            f"{target} already holds an agent for plant {key.plant}, preset {key.preset}, seed {key.seed}, "
            f"trainer {key.trainer} trained under another configuration: {listed(said)}; a stored agent "
            f"is never replaced by another training. Store this one in another store (--store DIR), or "
            f"remove {target} first"
        )

    def _damaged(self, key: ModelKey, what: str) -> ModelStoreError:
        return ModelStoreError(
            f"model in {self.directory(key)} is damaged: {what}; retrain with: {key.train_command()}"
        )

    def metadata(self, key: ModelKey) -> dict[str, Any]:
        """The verified metadata of a stored model.

        Raises
        ------
        ModelStoreError
            If there is no model; its metadata is unreadable, of another format, names another model
            or does not hash to its recorded ``config_hash``; or the archive does not match its
            recorded SHA-256 (corrupted or truncated).
        """
        where = self.directory(key)
        if not os.path.lexists(where):
            raise ModelStoreError(
                f"no trained TD3 policy for plant {key.plant!r}, preset {key.preset!r}, seed {key.seed} "
                f"(trainer {key.trainer}{'' if key.steps is None else f', {key.steps} steps'}) in "
                f"{self.root}; make one with: {key.train_command()}"
            )
        try:
            meta: dict[str, Any] = stored.read_json(where / METADATA_FILE, what="model metadata")
        except StoredFileError as exc:
            raise self._damaged(key, f"its metadata cannot be used ({exc})") from None
        _check_metadata(key, where, meta)
        try:
            digest = stored.sha256(where / MODEL_FILE)
        except StoredFileError as exc:
            raise self._damaged(key, str(exc)) from None
        if digest != meta.get("model_sha256"):
            raise ModelStoreError(
                f"model file {where / MODEL_FILE} is corrupted or truncated (its SHA-256 differs from the "
                f"one recorded at training); retrain with: {key.train_command()}"
            )
        return meta

    def verify(self, key: ModelKey) -> dict[str, Any]:
        """The verified metadata of a complete entry (:meth:`metadata`, and a readable curve)."""
        meta = self.metadata(key)
        self.curve(key)
        return meta

    def load(
        self, key: ModelKey, *, plant: Plant | None = None, preset: Preset | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Load a verified model (SB3, on the CPU) and its metadata; with ``plant`` and ``preset``,
        refuse one not trained for them (:func:`check_run`)."""
        from controllers.td3.sb3 import SplitLRTD3

        meta = self.metadata(key)
        if plant is not None and preset is not None:
            check_run(self.directory(key), meta, plant, preset)
        path = self.directory(key) / MODEL_FILE
        try:
            model = SplitLRTD3.load(path, device="cpu")
        except Exception as exc:  # any failure to unpack the archive means it is unusable
            raise ModelStoreError(f"model file {path} cannot be loaded: {exc}") from None
        return model, meta

    def curve(self, key: ModelKey) -> pd.DataFrame:
        """The training curve (one row per episode) of a stored model."""
        path = self.directory(key) / CURVE_FILE
        try:
            frame = stored.read_csv(path, required=CURVE_COLUMNS, what="training curve")
            counts = frame[["episode", "steps"]]
            if counts.isna().any().any():
                raise StoredFileError(f"{path}: an empty episode or steps cell")
        except StoredFileError as exc:
            raise self._damaged(key, f"its training curve cannot be used ({exc})") from None
        return frame.astype({"episode": int, "steps": int})


def _check_metadata(key: ModelKey, where: Path, meta: dict[str, Any]) -> None:
    """Refuse metadata of another format or agent, or whose configuration was altered."""
    if meta.get("format") != FORMAT:
        raise ModelStoreError(
            f"{where / METADATA_FILE}: metadata format {json.dumps(meta.get('format'))}, this version "
            f"reads format {FORMAT}; retrain with: {key.train_command()}"
        )
    asked = key.identity()
    found = {k: meta.get(k) for k in asked}
    if found != asked:
        raise ModelStoreError(f"model in {where} is mismatched: its metadata says {found}, expected {asked}")
    config = meta.get("config")
    if not isinstance(config, dict) or config_hash(config) != meta.get("config_hash"):
        raise ModelStoreError(
            f"metadata of the model in {where} was altered or damaged: its recorded configuration does "
            f"not hash to its recorded config_hash; retrain with: {key.train_command()}"
        )
    recorded = recorded_identity(meta)
    if recorded != asked:
        raise ModelStoreError(
            f"model in {where} is mismatched: its configuration says {recorded}, expected {asked}"
        )


def _stage(
    key: ModelKey, target: Path, staging: Path, model: Any, metadata: dict[str, Any], curve: pd.DataFrame
) -> dict[str, Any]:
    """Write the entry into ``staging``; returns its metadata."""
    config = metadata.get("config")
    if not isinstance(config, dict):
        raise ValueError("the metadata of a stored agent must hold its training 'config'")
    digest = config_hash(config)
    if metadata.get("config_hash", digest) != digest:
        raise ValueError("metadata['config_hash'] is not the hash of metadata['config']")
    try:
        staging.mkdir()
        model.save(staging / MODEL_FILE)
    except OSError as exc:
        raise PathError.from_os(exc, target, "store model in") from None
    meta = {
        **metadata,
        "config_hash": digest,
        "format": FORMAT,
        **{"plant": key.plant, "preset": key.preset, "seed": key.seed, "trainer": key.trainer},
        "model_file": MODEL_FILE,
        "model_sha256": stored.sha256(staging / MODEL_FILE),
        "model_bytes": (staging / MODEL_FILE).stat().st_size,
    }
    asked, recorded = key.identity(), recorded_identity(meta)
    if recorded != asked or meta.get("steps") != asked["steps"]:
        raise ModelStoreError(
            f"refusing to store under {target}: the agent's configuration says {recorded} "
            f"(steps {meta.get('steps')}), but the key is {asked}"
        )
    write_json(staging / METADATA_FILE, meta)
    write_atomic(staging / CURVE_FILE, curve.to_csv(index=False))
    return meta
