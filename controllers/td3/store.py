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

A design folder holds one design (:func:`~controllers.td3.identity.design_of`: the configuration
but its seed, trainer, length and threads): an agent of another design under a name already bound
to one is refused, naming what differs (:meth:`ModelStore.check_design`), in every store the store
reads; a damaged entry binds nothing.

Location
--------
:mod:`controllers.td3.store_roots`: by default (:func:`default_root`) new agents go to the user store
(``$BENCH_USER_STORE``, else the platform's user data folder), which reads through to the shipped
store (the package ``response_shaping_bench_models``, the project's ``models/``), read-only;
``$BENCH_MODEL_STORE`` or a store named explicitly is read alone (:func:`read_through`).

Modules
-------
Keys and labels are :mod:`controllers.td3.store_keys`'s; what an entry holds, its checks and the
writing of its files :mod:`controllers.td3.store_records`'s; where stores are
:mod:`controllers.td3.store_roots`'s; this module finds, publishes and reads entries
(:class:`ModelStore`). Each name is imported from the module that defines it.

Size: the store's rules (layout, atomic publication, verification, listing, migration); its keys,
records and roots are :mod:`~controllers.td3.store_keys`, :mod:`~controllers.td3.store_records` and
:mod:`~controllers.td3.store_roots`.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from common import paths, stored
from common.atomic import (
    clean_stale,
    directory_lock,
    make_directories,
    replace_directory,
    require_fresh,
    temporary_path,
    write_json,
)
from common.errors import PathError, StoredFileError
from common.signals import shielded
from controllers.settings import TD3_TRAINERS
from controllers.td3.agent import AgentConfig, from_legacy
from controllers.td3.identity import config_hash, design_of, differences, listed, show
from controllers.td3.store_keys import ModelKey, ModelStoreError, key_of, parse_label
from controllers.td3.store_records import (
    CURVE_COLUMNS,
    CURVE_FILE,
    FORMAT,
    METADATA_FILE,
    MODEL_FILE,
    check_metadata,
    check_plant,
    design_conflict,
    stage,
)
from controllers.td3.store_roots import (
    default_root,
    read_through,
    shipped_root,
)

if TYPE_CHECKING:
    import pandas as pd

    from plants import Plant

__all__ = ["DEFAULTS_FILE", "DEFAULT_STORE", "ModelStore", "find", "migrate"]

DEFAULT_STORE = shipped_root()
"""The store shipped with the project (the agents of the paper's presets); read-only unless named
(``--store``, ``$BENCH_MODEL_STORE``) by those who maintain it."""
DEFAULTS_FILE = "defaults.json"
"""At the store's root: ``{preset: {"trainer": ..., "why": ...}}``, the trainer whose policy
``td3.trainer=auto`` evaluates for a preset where the store holds both (optional)."""


@dataclass(frozen=True)
class ModelStore:
    """A directory of trained agents (:func:`default_root` if none is named): new entries are written
    to :attr:`root`; entries are read from :attr:`layers`, the first that holds one wins."""

    root: Path = field(default_factory=default_root)
    layers: tuple[Path, ...] = field(init=False, repr=False, compare=False)
    """The stores read, in order (:func:`read_through`): ``root``, then, for the user store, the
    shipped store (read-only)."""

    def __post_init__(self) -> None:
        root = Path(self.root)
        if root.exists() and not root.is_dir():
            raise PathError(
                f"model store {root} is {paths.describe(root)}; a folder (or a new name) is needed"
            )
        object.__setattr__(self, "root", root)
        object.__setattr__(self, "layers", read_through(root))

    def describe(self) -> str:
        """The stores read, for messages: ``ROOT`` or ``ROOT (then the shipped store S, read-only)``."""
        rest = "".join(f" (then the shipped store {layer}, read-only)" for layer in self.layers[1:])
        return f"{self.root}{rest}"

    def require_writable(self) -> None:
        """Create the store's folder if needed and check that entries can be written into it, so that
        a training fails before it starts rather than when it saves."""
        require_fresh(self.root / f"probe-{os.getpid()}")

    def preferred_trainer(self, plant: str, name: str, seed: int, steps: int | None = None) -> str:
        """The trainer ``td3.trainer=auto`` takes for this agent: the one :data:`DEFAULTS_FILE` names
        for the design if its model is stored, else ``sb3`` (the reference) if stored, else
        ``population``."""
        for layer in self.layers:
            defaults_file = layer / DEFAULTS_FILE
            if not defaults_file.exists():
                continue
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
        """Where the model of ``key`` is read: in the first of :attr:`layers` that has its folder, else
        where it would be written (in :attr:`root`, whether or not it exists)."""
        for layer in self.layers:
            if os.path.lexists(where := _entry(layer, key)):
                return where
        return _entry(self.root, key)

    def keys(self, plant: str) -> Iterator[ModelKey]:
        """The keys of every entry folder of ``plant`` (verified or not) in :attr:`layers`, in label
        order; an entry of the root hides the same label of the shipped store."""
        found = {key.label: key for layer in reversed(self.layers) for key in _keys_in(layer, plant)}
        yield from (found[label] for label in sorted(found))

    def plants(self) -> list[str]:
        """The names of the plant folders in the stores read (registered plants or not), sorted."""
        return sorted({name for layer in self.layers for name in _plants_in(layer)})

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
        """Store ``model`` as the entry of ``key``; returns where (:meth:`put`, which also says whether
        an identical stored agent was kept)."""
        return self.put(key, model, metadata, curve)[0]

    def put(
        self, key: ModelKey, model: Any, metadata: dict[str, Any], curve: pd.DataFrame
    ) -> tuple[Path, bool]:
        """Store ``model`` (anything with SB3's ``save(path)``) as the entry of ``key``; returns where,
        and ``True`` if this entry was published, ``False`` if a verified agent of the same
        configuration hash was already stored there and kept instead.

        ``metadata`` must hold the agent's configuration as ``agent`` (its hash is recorded).
        Publication follows the rules of the module docstring.

        Raises
        ------
        ModelStoreError
            If the configuration is not that of ``key`` (another plant, seed, trainer or number of
            steps), or a verified entry of another configuration is stored at ``key``.
        """
        target = _entry(self.root, key)
        agent = metadata.get("agent")
        if isinstance(agent, dict) and self.directory(key) != target and self.holds(key, agent):
            return self.directory(key), False  # the shipped store holds this very agent
        make_directories(target.parent)
        clean_stale(target.parent)
        staging = temporary_path(target)
        try:
            meta = stage(key, target, staging, model, metadata, curve)
            with directory_lock(target.parent):
                published = self._publish(key, staging, meta)
        finally:
            with shielded():
                shutil.rmtree(staging, ignore_errors=True)
        return self.directory(key), published

    def _publish(self, key: ModelKey, staging: Path, meta: dict[str, Any]) -> bool:
        """Put the staged entry at ``key`` in the root (hold the design folder's lock); ``False`` if
        the stored one is kept."""
        if self.holds(key, meta["agent"]):  # the same training is stored: keep it (module docstring)
            return False
        target = _entry(self.root, key)
        if not os.path.lexists(target):
            with shielded():
                try:
                    os.rename(staging, target)
                except OSError as exc:
                    raise PathError.from_os(exc, target, "store model in") from None
        else:  # what is there is damaged: nothing worth keeping
            replace_directory(staging, target)
        return True

    def holds(self, key: ModelKey, config: AgentConfig | dict[str, Any]) -> bool:
        """Whether a verified agent of ``config`` is stored at ``key``; ``False`` if none or a damaged one.

        Raises
        ------
        ModelStoreError
            If a verified agent of another configuration is stored there, or ``key``'s design folder
            holds another design (:meth:`check_design`; the message lists the differences): training
            ``config`` for ``key`` could never be stored.
        """
        data = config.to_dict() if isinstance(config, AgentConfig) else config
        try:
            existing = self.verify(key)
        except ModelStoreError:
            self.check_design(key, data)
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

    def check_design(self, key: ModelKey, config: AgentConfig | dict[str, Any]) -> None:
        """Refuse ``config`` under ``key``'s design name where a verified entry of that name, in any
        of :attr:`layers`, is of another design (:func:`~controllers.td3.identity.design_of`): a
        design name names one design, whose agents differ only in seed, trainer, length and threads.

        Raises
        ------
        ModelStoreError
            Naming the design folder, the entry and what differs.
        """
        data = config.to_dict() if isinstance(config, AgentConfig) else config
        design = design_of(data)
        for layer in self.layers:  # each store's entries, also those the root's hide
            alone = ModelStore(layer)
            for other in _keys_in(layer, key.plant):
                if other.name != key.name or other == key:
                    continue
                try:
                    stored_design = design_of(alone.metadata(other)["agent"])
                except ModelStoreError:  # a damaged entry binds nothing
                    continue
                if stored_design != design:
                    raise design_conflict(alone.directory(other), other, stored_design, design)

    def _damaged(self, key: ModelKey, what: str) -> ModelStoreError:
        return ModelStoreError(
            f"model in {self.directory(key)} is damaged: {what}; retrain with: {key.remake()}"
        )

    def _missing(self, key: ModelKey) -> ModelStoreError:
        shipped = shipped_root()
        note = ""
        if shipped not in self.layers and _entry(shipped, key).exists():
            note = f" (the shipped store {shipped} holds it: --set td3.store={shipped})"
        return ModelStoreError(
            f"no trained TD3 policy {key.label} for plant {key.plant!r} in {self.describe()}{note}; make "
            f"one with: {key.remake()}"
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
        check_metadata(key, where, meta)
        try:
            digest = stored.sha256(where / MODEL_FILE)
        except StoredFileError as exc:
            raise self._damaged(key, str(exc)) from None
        if digest != meta.get("model_sha256"):
            raise ModelStoreError(
                f"model file {where / MODEL_FILE} is corrupted or truncated (its SHA-256 differs from the "
                f"one recorded at training); retrain with: {key.remake()}"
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
            f"{what} of plant {plant!r} in {store.describe()} has a hash starting with {digest}{shown}; give "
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
    for plant in _plants_in(Path(root)):
        for key in _keys_in(Path(root), plant):
            where = _entry(Path(root), key)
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


def _entry(root: Path, key: ModelKey) -> Path:
    """The folder of ``key`` in the store at ``root``."""
    return root / key.plant / key.name / key.folder


def _plants_in(root: Path) -> list[str]:
    """The plant folders of the store at ``root``, sorted."""
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if p.is_dir() and not p.name.startswith((".", "_")))


def _keys_in(root: Path, plant: str) -> Iterator[ModelKey]:
    """The keys of every entry folder of ``plant`` in the store at ``root`` (verified or not)."""
    base = root / plant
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
