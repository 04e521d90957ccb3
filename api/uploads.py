"""Uploads by reference, and a request's study spec with its named uploads resolved.

Shared by the routes that take a vehicle or a mission by name or hash (``/studies``,
``/simulate``, the library's own pages), so that no route imports another.
"""

from __future__ import annotations

from typing import Any, TypeVar

import sqlalchemy as sa
from sqlalchemy.orm import Session

from api.db import MissionRow, VehicleRow
from api.errors import InputError
from api.schemas import StudyIn
from sim_core.vehicle import bundled_parameter_sets
from tuner.study import StudySpec

_T = TypeVar("_T", VehicleRow, MissionRow)


def find_upload(s: Session, table: type[_T], ref: str) -> _T | None:
    """An upload by hash, else the newest by name."""
    row = s.get(table, ref)
    if row is not None:
        return row
    return s.scalars(
        sa.select(table).where(table.name == ref).order_by(table.created_at.desc()).limit(1)
    ).first()


def resolve_mission_ref(s: Session, ref: str) -> dict[str, Any]:
    """An uploaded mission's document, by hash or name (422 if there is none)."""
    row = find_upload(s, MissionRow, ref)
    if row is None:
        raise InputError(f"mission: no uploaded mission {ref!r} (POST /missions first)")
    return row.document


def resolve_vehicle_ref(s: Session, ref: str) -> str | dict[str, Any]:
    """A bundled vehicle's name as it is, else an upload's document (422 if there is none)."""
    if ref in bundled_parameter_sets():
        return ref
    row = find_upload(s, VehicleRow, ref)
    if row is None:
        raise InputError(f"vehicle: no vehicle {ref!r} (POST /vehicles first)")
    return row.document


def resolve_study(s: Session, body: StudyIn) -> StudySpec:
    """The study spec of a request: named uploads replaced by their documents, then checked
    as any spec is (``StudySpec.parse``: one-line errors, 422)."""
    data = body.model_dump(mode="json")
    missions: list[dict[str, Any]] = []
    for m in data.get("missions") or []:
        missions.append(resolve_mission_ref(s, m) if isinstance(m, str) else m)
    data["missions"] = missions
    vehicle = data.get("vehicle")
    if vehicle is None:
        # Missions that fly an uploaded vehicle bring it along.
        named = {m.get("vehicle") for m in missions} - {None, *bundled_parameter_sets()}
        if len(named) > 1:
            raise InputError("missions: they name different uploaded vehicles; give vehicle")
        vehicle = next(iter(named), None)
    if isinstance(vehicle, str):
        vehicle = resolve_vehicle_ref(s, vehicle)
    data["vehicle"] = vehicle
    return StudySpec.parse(data)
