"""A study's own vehicle and missions: documents carried in its spec, named by name and hash.

A study spec may carry mission documents (``sim_core.mission``) and one vehicle (a bundled
name or a vehicle document, ``sim_core.vehicle``). They travel inline, so a study stored in
Optuna's storage is self-contained: every worker, a resume from the CLI, and the export
read the same documents. The service stores uploaded ones by content hash and puts their
documents into the spec of a study that names them.

A scenario name of a study is looked up among its missions first, then among the bundled
scenarios; the vehicle, when the spec names one, is the one every scenario of the study flies.
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
from pathlib import Path
from typing import Any

from sim_core import Scenario, ScenarioError, get_scenario, scenario_names
from sim_core.errors import ParameterFileError
from sim_core.mission import mission_document, scenario_from_mission
from sim_core.vehicle import (
    VehicleParams,
    bundled_parameter_sets,
    params_from_document,
    vehicle_document,
)

#: A mission's name is also a scenario name: in URLs, CSV columns and the dashboard.
MISSION_NAME = re.compile(r"^[a-z0-9][a-z0-9-]{0,39}$")


def content_hash(doc: Any) -> str:
    """The first 16 hex digits of the SHA-256 of a document's canonical JSON."""
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def check_mission_name(name: Any) -> str:
    """A mission's name, checked: lowercase letters, digits and '-', 1-40 characters."""
    if not isinstance(name, str) or not MISSION_NAME.match(name):
        raise ScenarioError(
            f"mission name {name!r}: use 1-40 lowercase letters, digits or '-', "
            "starting with a letter or digit"
        )
    return name


def resolve_vehicle(vehicle: str | dict[str, Any] | None) -> str | VehicleParams | None:
    """A spec's vehicle: a bundled name stays a name; a document becomes parameters."""
    if vehicle is None:
        return None
    if isinstance(vehicle, str):
        if vehicle not in bundled_parameter_sets():
            raise ParameterFileError(
                f"unknown vehicle {vehicle!r} (bundled: {', '.join(bundled_parameter_sets())}; "
                "send other vehicles as documents)"
            )
        return vehicle
    return params_from_document(vehicle, str(vehicle.get("name", "vehicle")))


def vehicle_label(vehicle: str | dict[str, Any] | None) -> dict[str, str] | None:
    """How a study names its vehicle: name and content hash (of the bundled file's document
    for a bundled name), None for the scenarios' own vehicles."""
    if vehicle is None:
        return None
    if isinstance(vehicle, str) and vehicle in bundled_parameter_sets():
        return dict(_bundled_label(vehicle))
    doc = vehicle_document(vehicle) if isinstance(vehicle, str) else vehicle
    return {"name": str(doc.get("name", vehicle)), "hash": content_hash(doc)}


@functools.lru_cache(maxsize=16)
def _bundled_label(name: str) -> dict[str, str]:
    """``vehicle_label`` of a bundled vehicle, whose file is package data and never changes
    while a process runs. Why cached: every study the service lists names its vehicle, and
    parsing the TOML file took two thirds of a study request's CPU (8 of 13 ms)."""
    doc = vehicle_document(name)
    return {"name": str(doc.get("name", name)), "hash": content_hash(doc)}


def flown_vehicle_label(spec: dict[str, Any]) -> dict[str, str] | None:
    """The vehicle a study flies, by name and hash: its own vehicle, else that of its first
    scenario (a mission's ``vehicle``, a named scenario's bundled one); None if that is a
    file path the study does not carry."""
    if spec.get("vehicle") is not None:
        return vehicle_label(spec["vehicle"])
    names = spec.get("scenarios") or []
    if not names:
        return None
    docs = {m.get("name"): m for m in spec.get("missions") or []}
    first = names[0]
    name = docs[first].get("vehicle", "proteo") if first in docs else None
    if name is None:
        if first not in scenario_names():
            return None
        v = get_scenario(first).vehicle
        name = v if isinstance(v, str) else None
    if not isinstance(name, str) or name not in bundled_parameter_sets():
        return None
    return vehicle_label(name)


def mission_label(doc: dict[str, Any]) -> dict[str, str]:
    """How a study names a mission: its name and content hash."""
    return {"name": str(doc.get("name")), "hash": content_hash(doc)}


def build_scenario(
    name: str,
    missions: list[dict[str, Any]],
    vehicle: str | dict[str, Any] | None,
    **overrides: Any,
) -> Scenario:
    """The scenario ``name`` of a study: one of its missions, else a bundled scenario; flown by
    the study's vehicle when it names one."""
    flown = resolve_vehicle(vehicle)
    for doc in missions:
        if doc.get("name") == name:
            sc = scenario_from_mission(doc, vehicle=flown)
            return sc.with_overrides(**overrides) if overrides else sc
    sc = get_scenario(name, **overrides)
    return sc.with_overrides(vehicle=flown) if flown is not None else sc


def check_missions(
    names: list[str], missions: list[dict[str, Any]], vehicle: str | dict[str, Any] | None
) -> None:
    """Every name resolves, every mission is valid for the vehicle and named once."""
    seen: set[str] = set()
    for doc in missions:
        if not isinstance(doc, dict):
            raise ScenarioError("a mission is a mapping of keys (a mission file's content)")
        name = check_mission_name(doc.get("name"))
        if name in seen:
            raise ScenarioError(f"two missions are named {name!r}")
        if name in scenario_names():
            raise ScenarioError(
                f"mission name {name!r} is a bundled scenario's: choose another name"
            )
        seen.add(name)
    flown = resolve_vehicle(vehicle)
    for doc in missions:
        scenario_from_mission(doc, vehicle=flown)
    known = [*seen, *scenario_names()]
    for n in names:
        if n not in known:
            raise ScenarioError(f"unknown scenario {n!r} (known: {', '.join(known)})")


def mission_from_file(path: str | Path) -> dict[str, Any]:
    """A mission file as the document a study spec carries (a samples file inlined)."""
    doc = mission_document(path)
    check_mission_name(doc.get("name"))
    return doc


def vehicle_from_file(name_or_path: str) -> str | dict[str, Any]:
    """A ``--vehicle`` option as a spec's vehicle: a bundled name, or a file's document."""
    if Path(name_or_path).suffix != ".toml":
        resolve_vehicle(name_or_path)  # an unknown name fails here, with the known ones
        return name_or_path
    doc = vehicle_document(name_or_path)
    params_from_document(doc, name_or_path)
    return doc
