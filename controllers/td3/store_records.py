"""What an entry of the model store holds, and the checks that make it trusted: its files and
metadata format (:data:`FORMAT`), the verification of its metadata on reading (:func:`check_metadata`,
for a migrated entry its format-1 record too), the checks that an agent suits a run
(:func:`check_plant`, :func:`check_reward`), and the writing of a new entry's files (:func:`stage`).

How entries are found, published and read is :mod:`controllers.td3.store`'s (:class:`ModelStore`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from common import stored
from common.atomic import write_atomic, write_json
from common.errors import PathError
from controllers.td3.agent import close, from_dict, from_legacy
from controllers.td3.identity import config_hash, differences, listed, plant_overrides, show
from controllers.td3.store_keys import ModelKey, ModelStoreError
from plants import ConfigError

if TYPE_CHECKING:
    from plants import Plant

MODEL_FILE, METADATA_FILE, CURVE_FILE = "model.zip", "metadata.json", "curve.csv"
CURVE_COLUMNS = ("episode", "steps", "return")
FORMAT = 2
"""Version of the metadata layout (1: before agent configurations;
:func:`~controllers.td3.store.migrate` converts)."""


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


def _scenario_shown(scenario: Any) -> str:
    return "none (the nominal plant)" if scenario is None else str(scenario.get("name", "unnamed"))


def _section_shown(value: Any) -> str:
    return "{" + ", ".join(value) + "}" if isinstance(value, dict) else show(value)


def _design_differences(stored: Any, new: Any, prefix: str = "") -> list[str]:
    """What differs between two designs, section by section: a section set on one side only is one
    item (its keys shown), not one per field."""
    if isinstance(stored, dict) and isinstance(new, dict):
        said = []
        for name in sorted(set(stored) | set(new)):
            where = f"{prefix}.{name}" if prefix else str(name)
            said += _design_differences(stored.get(name), new.get(name), where)
        return said
    if stored == new:
        return []
    return [f"{prefix} (stored: {_section_shown(stored)}, new: {_section_shown(new)})"]


def design_conflict(
    where: Path, other: ModelKey, stored: dict[str, Any], new: dict[str, Any]
) -> ModelStoreError:
    """The refusal of a design ``new`` under the design name of the entry ``other`` (stored at
    ``where``), whose design is ``stored``: what differs (a training scenario against none as one
    item, two scenarios field by field, so that their whole records are compared)."""
    said = []
    if (stored.get("scenario") is None) != (new.get("scenario") is None):
        shown = _scenario_shown(stored.get("scenario")), _scenario_shown(new.get("scenario"))
        said.append(f"scenario (stored: {shown[0]}, new: {shown[1]})")
        stored, new = ({k: v for k, v in d.items() if k != "scenario"} for d in (stored, new))
    said += _design_differences(stored, new)
    return ModelStoreError(
        f"the design name {other.name!r} of plant {other.plant} is taken by another design ({where.parent} "
        f"holds {other.label}), this one differs in {listed(said)}; a design name names one design "
        "(its agents differ only in seed, trainer, length and threads): give another --label, or "
        "another store (--store DIR)"
    )


def recorded_identity(agent: dict[str, Any], key: ModelKey) -> dict[str, Any]:
    """The identity fields (:meth:`~controllers.td3.store_keys.ModelKey.identity`) that the
    configuration ``agent`` stored at ``key`` implies."""
    return {
        "plant": agent["plant"]["name"],
        "label": key.label,
        "preset": key.identity()["preset"],
        "seed": agent["seed"],
        "trainer": agent["trainer"],
        "steps": agent["total_steps"],
    }


def check_metadata(key: ModelKey, where: Path, meta: dict[str, Any]) -> None:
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
            + f"; or retrain with: {key.remake()}"
        )
    asked = key.identity()
    found = {k: meta.get(k) for k in asked}
    if found != asked:
        raise ModelStoreError(f"model in {where} is mismatched: its metadata says {found}, expected {asked}")
    altered = ModelStoreError(
        f"metadata of the model in {where} was altered or damaged: its recorded configuration does "
        f"not hash to its recorded agent_hash; retrain with: {key.remake()}"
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
    recorded = recorded_identity(agent, key)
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
            f"does not hash to its recorded config_hash; retrain with: {key.remake()}"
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


def stage(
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
    asked, recorded = key.identity(), recorded_identity(agent, key)
    if recorded != asked or meta.get("steps") != asked["steps"]:
        raise ModelStoreError(
            f"refusing to store under {target}: the agent's configuration says {recorded} "
            f"(steps {meta.get('steps')}), but the key is {asked}"
        )
    write_json(staging / METADATA_FILE, meta)
    write_atomic(staging / CURVE_FILE, curve.to_csv(index=False))
    return meta
