"""The model store: trained agents on disk, each under a label, identified by its configuration.

Layout
------
``<root>/<plant>/<name>/<trainer>-seed<seed>[-steps<N>]/`` is the entry of the agent labelled
``<name>/<trainer>-seed<seed>[-steps<N>]`` (:class:`ModelKey`). ``<name>`` names a design
(:func:`controllers.td3.agent.design_name`): a paper preset's name (``table1-1``) where the reward and
episode rule are the preset's, a name given with ``bench train --label``, or ``k<K>-<8 hex digits of
the design hash>``. ``-steps<N>`` marks a training length other than the design's default (the
preset's budget, or :data:`~controllers.td3.agent.DEFAULT_TOTAL_STEPS`): a shorter or longer training
is another agent, never a replacement. Each entry holds ``model.zip`` (an SB3 archive),
``metadata.json`` and ``curve.csv`` (return per training episode).

Identity
--------
``metadata.json`` (format 2) holds the agent's configuration (``agent``,
:meth:`~controllers.td3.agent.AgentConfig.to_dict`), its hash (``agent_hash``, the identity), its
``label``, the archive's SHA-256, and provenance. Agents trained before configurations existed
(format 1, the shipped ones) were migrated without retraining (:func:`migrate`): their
format-1 training configuration and its hash stay as they were (``config``, ``config_hash``), and
the configuration they convert to (:func:`~controllers.td3.agent.from_legacy`) is recorded beside
them. Loading verifies both: the old configuration still hashes to the old hash, and still converts
to the recorded configuration, which hashes to ``agent_hash``.

Writing
-------
An entry is built under a temporary name beside its destination (:func:`common.atomic.temporary_path`,
after :func:`common.atomic.clean_stale` has removed the temporaries of processes that died) and
published under an exclusive lock on its design's folder (:func:`common.atomic.directory_lock`). At
publication: no entry there: renamed into place; a verified entry of the same configuration hash: the
stored one is **kept** (both are the same agent; an entry being read never changes under a reader);
a verified entry of another hash: refused with :class:`ModelStoreError`, naming what differs; a
damaged entry: replaced (:func:`common.atomic.replace_directory`).

Location
--------
:func:`default_root`: ``$BENCH_MODEL_STORE`` if set, else the shipped store, the package
``response_shaping_bench_models`` (the project's ``models/``: in a checkout or an editable install the
source folder itself, in a non-editable install the copy installed as package data).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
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
from controllers.td3.agent import AgentConfig, close, default_length, from_dict, from_legacy
from controllers.td3.identity import (
    config_hash,
    differences,
    listed,
    plant_overrides,
    show,
)
from plants import ConfigError

if TYPE_CHECKING:
    from plants import Plant

STORE_ENV = "BENCH_MODEL_STORE"
"""Environment variable naming the model store (``--store`` and ``td3.store`` take precedence)."""
PACKAGE = "response_shaping_bench_models"
"""The package that holds the shipped store (the project's ``models/`` folder)."""


def shipped_root() -> Path:
    """The shipped store: where :data:`PACKAGE` is installed (the source folder in a checkout or an
    editable install), or the checkout's ``models/`` where the package is not installed."""
    spec = importlib.util.find_spec(PACKAGE)
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations))).resolve()
    return Path(__file__).resolve().parents[2] / "models"


def default_root() -> Path:
    """``$BENCH_MODEL_STORE`` if set (and not empty), else :func:`shipped_root`."""
    chosen = os.environ.get(STORE_ENV, "")
    return Path(chosen) if chosen else shipped_root()


DEFAULT_STORE = shipped_root()
"""The store shipped with the project (the agents of the paper's presets)."""
MODEL_FILE, METADATA_FILE, CURVE_FILE = "model.zip", "metadata.json", "curve.csv"
CURVE_COLUMNS = ("episode", "steps", "return")
DEFAULTS_FILE = "defaults.json"
"""At the store's root: ``{preset: {"trainer": ..., "why": ...}}``, the trainer whose policy
``td3.trainer=auto`` evaluates for a preset where the store holds both (optional)."""
FORMAT = 2
"""Version of the metadata layout (1: before agent configurations; :func:`migrate` converts)."""


class ModelStoreError(ConfigError):
    """A stored model is missing, corrupted or does not match what was asked for."""


@dataclass(frozen=True)
class ModelKey:
    """Where an agent lives: its plant and label ``<name>/<trainer>-seed<seed>[-steps<N>]``."""

    plant: str
    name: str
    """The design's name: a preset (``table1-1``), a ``--label``, or ``k<K>-<hash>``."""
    seed: int = 0
    trainer: str = "sb3"
    """Which trainer made it (``sb3``, the reference, or ``population``)."""
    steps: int | None = None
    """Training steps where they differ from the design's default length; ``None``: the default
    (make keys with :func:`model_key`, which maps the default length to ``None``)."""

    @property
    def folder(self) -> str:
        """The entry's folder name: ``<trainer>-seed<seed>[-steps<N>]``."""
        name = f"{self.trainer}-seed{self.seed}"
        return name if self.steps is None else f"{name}-steps{self.steps}"

    @property
    def label(self) -> str:
        """``<name>/<folder>``, e.g. ``table1-1/population-seed0``."""
        return f"{self.name}/{self.folder}"

    def total_steps(self) -> int:
        """The training steps of this agent."""
        return self.steps if self.steps is not None else default_length(self.name)

    def train_command(self) -> str:
        """The command that makes this model (for a preset's name; else where to find how)."""
        from controllers.td3.presets import presets

        if self.name not in presets():
            return (
                f"bench train --plant {self.plant} --label {self.name} --seed {self.seed} --trainer "
                f"{self.trainer} with the --set options of its configuration (metadata.json, 'agent')"
            )
        command = f"bench train --plant {self.plant} --preset {self.name} --seed {self.seed}"
        if self.steps is not None:
            command += f" --steps {self.steps}"
        return command if self.trainer == "sb3" else f"{command} --trainer {self.trainer}"

    def identity(self) -> dict[str, Any]:
        """The fields metadata must carry for this key (``preset``: the name where it is a preset's)."""
        from controllers.td3.presets import presets

        return {
            "plant": self.plant,
            "label": self.label,
            "preset": self.name if self.name in presets() else None,
            "seed": self.seed,
            "trainer": self.trainer,
            "steps": self.total_steps(),
        }


def model_key(
    plant: str, name: str, seed: int = 0, trainer: str = "sb3", steps: int | None = None
) -> ModelKey:
    """The key of an agent trained for ``steps`` (``None`` or the design's default: the default one).

    Raises
    ------
    ConfigError
        For a preset's name with a preset of another plant.
    """
    from controllers.td3.presets import get_preset, presets

    if name in presets():
        get_preset(name, plant)
    full = default_length(name)
    return ModelKey(plant, name, seed, trainer, None if steps in (None, full) else steps)


def key_of(config: AgentConfig, name: str) -> ModelKey:
    """The key of the agent of ``config`` under design name ``name``."""
    return model_key(config.plant_name, name, config.seed, config.trainer, config.total_steps)


def parse_label(plant: str, label: str) -> ModelKey:
    """``table1-1/population-seed0`` (or ``name/sb3-seed3-steps2000``) as a key of ``plant``.

    Raises
    ------
    ModelStoreError
        If ``label`` is not ``<name>/<trainer>-seed<S>[-steps<N>]``.
    """
    name, _, folder = label.partition("/")
    parts = folder.split("-")
    try:
        trainer, seed_part, *rest = parts
        if trainer not in TD3_TRAINERS or not seed_part.startswith("seed") or len(rest) > 1:
            raise ValueError
        seed = int(seed_part.removeprefix("seed"))
        steps = int(rest[0].removeprefix("steps")) if rest and rest[0].startswith("steps") else None
        if rest and steps is None:
            raise ValueError
    except ValueError:
        raise ModelStoreError(
            f"td3.agent={label!r} is not a label <name>/<trainer>-seed<S>[-steps<N>] (trainer "
            f"{' or '.join(TD3_TRAINERS)}, e.g. table1-1/population-seed0) nor a hash"
        ) from None
    return ModelKey(plant, name, seed, trainer, steps)


def check_plant(where: Path, agent: dict[str, Any], plant: Plant) -> None:
    """Refuse an agent not trained on ``plant`` (name, parameters, dt, input bounds, update rule)."""
    from controllers.td3.agent import plant_identity

    found = differences(agent["plant"], plant_identity(plant))
    if found:
        said = [f"{k} = {show(a)} (the run: {show(b)})" for k, a, b in found]
        hint = plant_overrides(found)
        raise ModelStoreError(
            f"model in {where} was trained on a different plant: {listed(said)}; evaluate it on the plant "
            f"it was trained on{f' ({hint})' if hint else ''}, or train one for this plant into another "
            "store (bench train ... --store DIR)"
        )


def check_reward(where: Path, agent: dict[str, Any], expected: dict[str, float], what: str) -> None:
    """Refuse an agent whose K or reward weights are not ``expected`` (``what`` names the source)."""
    reward = agent["reward"]
    found = [(k, reward.get(k), v) for k, v in expected.items() if not close(float(reward.get(k, "nan")), v)]
    if found:
        said = [f"{k} = {show(a)} ({what}: {show(b)})" for k, a, b in found]
        raise ModelStoreError(f"model in {where} was trained with other settings than {what}: {listed(said)}")


@dataclass(frozen=True)
class ModelStore:
    """A directory of trained agents (:func:`default_root` if none is named)."""

    root: Path = field(default_factory=default_root)

    def __post_init__(self) -> None:
        root = Path(self.root)
        if root.exists() and not root.is_dir():
            raise PathError(f"model store {root} is not a directory; give a folder (or a new name)")
        object.__setattr__(self, "root", root)

    def require_writable(self) -> None:
        """Create the store's folder if needed and check that entries can be written into it, so that
        a training fails before it starts rather than when it saves."""
        require_fresh(self.root / f"probe-{os.getpid()}")

    def preferred_trainer(self, plant: str, name: str, seed: int, steps: int | None = None) -> str:
        """The trainer ``td3.trainer=auto`` takes for this agent: the one :data:`DEFAULTS_FILE` names
        for the design if its model is stored, else ``sb3`` (the reference) if stored, else
        ``population``."""
        defaults_file = self.root / DEFAULTS_FILE
        if defaults_file.exists():
            defaults = stored.read_json(defaults_file, what="store defaults (JSON object)")
            named = defaults.get(name, {})
            if not isinstance(named, dict):
                raise ModelStoreError(
                    f"{defaults_file}: entry {name!r} is not an object; expected {{preset: {{trainer}}}}"
                )
            trainer = named.get("trainer")
            if (
                trainer in TD3_TRAINERS
                and self.directory(ModelKey(plant, name, seed, trainer, steps)).exists()
            ):
                return str(trainer)
        return "sb3" if self.directory(ModelKey(plant, name, seed, "sb3", steps)).exists() else "population"

    def directory(self, key: ModelKey) -> Path:
        """Where the model of ``key`` lives (whether or not it exists)."""
        return self.root / key.plant / key.name / key.folder

    def keys(self, plant: str) -> Iterator[ModelKey]:
        """The keys of every entry folder of ``plant`` (verified or not), in label order."""
        base = self.root / plant
        if not base.is_dir():
            return
        for design in sorted(base.iterdir()):
            if not design.is_dir() or design.name.startswith((".", "_")):
                continue
            for entry in sorted(design.iterdir()):
                if entry.is_dir() and not entry.name.startswith("."):
                    try:
                        yield parse_label(plant, f"{design.name}/{entry.name}")
                    except ModelStoreError:
                        continue

    def plants(self) -> list[str]:
        """The names of the plant folders in the store (registered plants or not), sorted."""
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.is_dir() and not p.name.startswith((".", "_")))

    def inventory(
        self, plant: str
    ) -> tuple[list[tuple[ModelKey, dict[str, Any]]], list[tuple[ModelKey, ModelStoreError]]]:
        """Every entry of ``plant`` read through :meth:`metadata`: the verified ones with their metadata,
        and the damaged ones with the reason each is refused (both in label order)."""
        verified, damaged = [], []
        for key in self.keys(plant):
            try:
                verified.append((key, self.metadata(key)))
            except ModelStoreError as exc:
                damaged.append((key, exc))
        return verified, damaged

    def entries(self, plant: str) -> list[tuple[ModelKey, dict[str, Any]]]:
        """Every verified entry of ``plant`` with its metadata (damaged ones are left out)."""
        return self.inventory(plant)[0]

    def save(self, key: ModelKey, model: Any, metadata: dict[str, Any], curve: pd.DataFrame) -> Path:
        """Store ``model`` (anything with SB3's ``save(path)``) as the entry of ``key``; returns where.

        ``metadata`` must hold the agent's configuration as ``agent`` (its hash is recorded).
        Publication follows the rules of the module docstring.

        Raises
        ------
        ModelStoreError
            If the configuration is not that of ``key`` (another plant, seed, trainer or number of
            steps), or a verified entry of another configuration is stored at ``key``.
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
        """Put the staged entry at ``key`` (hold the design folder's lock)."""
        target = self.directory(key)
        if not os.path.lexists(target):
            with shielded():
                try:
                    os.rename(staging, target)
                except OSError as exc:
                    raise PathError.from_os(exc, target, "store model in") from None
        elif not self.holds(key, meta["agent"]):  # what is there is damaged: nothing worth keeping
            replace_directory(staging, target)
        # else the same training is stored: keep it (module docstring)

    def holds(self, key: ModelKey, config: AgentConfig | dict[str, Any]) -> bool:
        """Whether a verified agent of ``config`` is stored at ``key``; ``False`` if none or a damaged one.

        Raises
        ------
        ModelStoreError
            If a verified agent of another configuration is stored there (the message lists the
            differences): training ``config`` for ``key`` could never be stored.
        """
        data = config.to_dict() if isinstance(config, AgentConfig) else config
        try:
            existing = self.verify(key)
        except ModelStoreError:
            return False
        if existing["agent_hash"] == config_hash(data):
            return True
        target = self.directory(key)
        said = [
            f"{k} (stored: {show(a)}, new: {show(b)})" for k, a, b in differences(existing["agent"], data)
        ]
        raise ModelStoreError(
            f"{target} already holds the agent {key.label} of plant {key.plant} under another "
            f"configuration: {listed(said)}; a stored agent is never replaced by another training. Store "
            f"this one in another store (--store DIR), under another --label, or remove {target} first"
        )

    def _damaged(self, key: ModelKey, what: str) -> ModelStoreError:
        return ModelStoreError(
            f"model in {self.directory(key)} is damaged: {what}; retrain with: {key.train_command()}"
        )

    def _missing(self, key: ModelKey) -> ModelStoreError:
        shipped = shipped_root()
        note = ""
        if self.root.resolve() != shipped and (shipped / key.plant / key.name / key.folder).exists():
            note = f" (the shipped store {shipped} holds it: --set td3.store={shipped})"
        return ModelStoreError(
            f"no trained TD3 policy {key.label} for plant {key.plant!r} in {self.root}{note}; make one "
            f"with: {key.train_command()}"
        )

    def metadata(self, key: ModelKey) -> dict[str, Any]:
        """The verified metadata of a stored model.

        Raises
        ------
        ModelStoreError
            If there is no model; its metadata is unreadable, of another format or names another
            model; its configuration does not hash to its recorded hash (or a migrated entry's old
            configuration no longer hashes to, or converts to, what is recorded); or the archive does
            not match its recorded SHA-256 (corrupted or truncated).
        """
        where = self.directory(key)
        if not os.path.lexists(where):
            raise self._missing(key)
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

    def load(self, key: ModelKey, *, plant: Plant | None = None) -> tuple[Any, dict[str, Any]]:
        """Load a verified model (SB3, on the CPU) and its metadata; with ``plant``, refuse one not
        trained on it (:func:`check_plant`)."""
        from controllers.td3.sb3 import SplitLRTD3

        meta = self.metadata(key)
        if plant is not None:
            check_plant(self.directory(key), meta["agent"], plant)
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


def _recorded(agent: dict[str, Any], key: ModelKey) -> dict[str, Any]:
    return {
        "plant": agent["plant"]["name"],
        "label": key.label,
        "preset": key.identity()["preset"],
        "seed": agent["seed"],
        "trainer": agent["trainer"],
        "steps": agent["total_steps"],
    }


def _check_metadata(key: ModelKey, where: Path, meta: dict[str, Any]) -> None:
    """Refuse metadata of another format or agent, or whose configuration was altered."""
    if meta.get("format") != FORMAT:
        raise ModelStoreError(
            f"{where / METADATA_FILE}: metadata format {json.dumps(meta.get('format'))}, this version "
            f"reads format {FORMAT}"
            + (
                "; migrate the store with: python -m controllers.td3.migrate STORE"
                if meta.get("format") == 1
                else ""
            )
            + f"; or retrain with: {key.train_command()}"
        )
    asked = key.identity()
    found = {k: meta.get(k) for k in asked}
    if found != asked:
        raise ModelStoreError(f"model in {where} is mismatched: its metadata says {found}, expected {asked}")
    altered = ModelStoreError(
        f"metadata of the model in {where} was altered or damaged: its recorded configuration does "
        f"not hash to its recorded agent_hash; retrain with: {key.train_command()}"
    )
    agent = meta.get("agent")
    if not isinstance(agent, dict) or config_hash(agent) != meta.get("agent_hash"):
        raise altered
    try:
        canonical = from_dict(agent).to_dict()
    except ConfigError as exc:
        raise ModelStoreError(
            f"metadata of the model in {where} holds an invalid configuration: {exc}"
        ) from None
    if canonical != agent:
        raise altered
    if "config" in meta:
        _check_legacy(where, meta, key)
    recorded = _recorded(agent, key)
    if recorded != asked:
        raise ModelStoreError(
            f"model in {where} is mismatched: its configuration says {recorded}, expected {asked}"
        )


def _check_legacy(where: Path, meta: dict[str, Any], key: ModelKey) -> None:
    """A migrated entry: its format-1 configuration still hashes to its format-1 hash and converts to
    the recorded configuration."""
    config = meta["config"]
    if not isinstance(config, dict) or config_hash(config) != meta.get("config_hash"):
        raise ModelStoreError(
            f"metadata of the model in {where} was altered or damaged: its recorded (format 1) configuration "
            f"does not hash to its recorded config_hash; retrain with: {key.train_command()}"
        )
    try:
        converted = from_legacy(config).to_dict()
    except ConfigError as exc:
        raise ModelStoreError(f"metadata of the model in {where}: {exc}") from None
    if converted != meta["agent"]:
        said = [f"{k} ({show(a)} against {show(b)})" for k, a, b in differences(converted, meta["agent"])]
        raise ModelStoreError(
            f"metadata of the model in {where} was altered: its format-1 configuration and its agent "
            f"configuration differ in {listed(said)}"
        )


def _stage(
    key: ModelKey, target: Path, staging: Path, model: Any, metadata: dict[str, Any], curve: pd.DataFrame
) -> dict[str, Any]:
    """Write the entry into ``staging``; returns its metadata."""
    agent = metadata.get("agent")
    if not isinstance(agent, dict):
        raise ValueError("the metadata of a stored agent must hold its configuration as 'agent'")
    digest = config_hash(agent)
    if metadata.get("agent_hash", digest) != digest:
        raise ValueError("metadata['agent_hash'] is not the hash of metadata['agent']")
    try:
        staging.mkdir()
        model.save(staging / MODEL_FILE)
    except OSError as exc:
        raise PathError.from_os(exc, target, "store model in") from None
    meta = {
        **metadata,
        "agent_hash": digest,
        "format": FORMAT,
        **{k: v for k, v in key.identity().items() if k != "steps"},
        "model_file": MODEL_FILE,
        "model_sha256": stored.sha256(staging / MODEL_FILE),
        "model_bytes": (staging / MODEL_FILE).stat().st_size,
    }
    asked, recorded = key.identity(), _recorded(agent, key)
    if recorded != asked or meta.get("steps") != asked["steps"]:
        raise ModelStoreError(
            f"refusing to store under {target}: the agent's configuration says {recorded} "
            f"(steps {meta.get('steps')}), but the key is {asked}"
        )
    write_json(staging / METADATA_FILE, meta)
    write_atomic(staging / CURVE_FILE, curve.to_csv(index=False))
    return meta


def find(store: ModelStore, plant: str, digest: str) -> ModelKey:
    """The key of the verified agent of ``plant`` whose ``agent_hash`` (or, for a migrated one, whose
    format-1 ``config_hash``) starts with ``digest`` (8 to 64 hex digits).

    Raises
    ------
    ModelStoreError
        If none or several agents match.
    """
    digest = digest.lower()
    matches = [
        key
        for key, meta in store.entries(plant)
        if str(meta.get("agent_hash", "")).startswith(digest)
        or str(meta.get("config_hash", "")).startswith(digest)
    ]
    if len(matches) != 1:
        what = "no stored agent" if not matches else f"{len(matches)} stored agents"
        shown = f" ({listed([k.label for k in matches])})" if matches else ""
        raise ModelStoreError(
            f"{what} of plant {plant!r} in {store.root} has a hash starting with {digest}{shown}; give "
            f"more digits, or a label <name>/<trainer>-seed<S> (the folders under {store.root / plant})"
        )
    return matches[0]


def migrate(root: Path) -> list[Path]:
    """Convert every format-1 entry of the store at ``root`` to format 2 in place, without retraining:
    add its configuration (:func:`~controllers.td3.agent.from_legacy` of the recorded format-1 one),
    that configuration's hash and its label; the format-1 configuration and hash stay as they are.
    Only ``metadata.json`` changes (atomically, under the design folder's lock). Returns the
    entries converted; entries already of format 2 are left alone.

    Raises
    ------
    ModelStoreError
        If a format-1 entry does not verify (its configuration does not hash to its hash).
    """
    changed = []
    for plant in sorted(
        p.name for p in Path(root).iterdir() if p.is_dir() and not p.name.startswith((".", "_"))
    ):
        store = ModelStore(Path(root))
        for key in store.keys(plant):
            where = store.directory(key)
            with directory_lock(where.parent):
                meta = stored.read_json(where / METADATA_FILE, what="model metadata")
                if meta.get("format") != 1:
                    continue
                config = meta.get("config")
                if not isinstance(config, dict) or config_hash(config) != meta.get("config_hash"):
                    raise ModelStoreError(
                        f"{where}: its format-1 configuration does not hash to its config_hash"
                    )
                agent = from_legacy(config)
                expected = key_of(agent, key.name)
                if expected != key:
                    raise ModelStoreError(
                        f"{where}: its configuration is that of {expected.label}, not {key.label}"
                    )
                meta |= {
                    "agent": agent.to_dict(),
                    "agent_hash": agent.hash(),
                    "label": key.label,
                    "format": FORMAT,
                }
                write_json(where / METADATA_FILE, meta)
                changed.append(where)
    return changed
