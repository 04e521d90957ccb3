"""Vehicles and missions: upload (validated, stored by content hash), list, fetch.

An upload is checked completely before anything is written, so a bad file leaves nothing
behind; the same content uploaded twice is one row (200 the second time, 201 the first).
A study names an upload by hash or by name (the newest upload of that name); its documents
are put into the study's spec when it is queued (``api.uploads.resolve_study``), so workers and the
export never need this table.
"""

from __future__ import annotations

import re
import tomllib
from typing import Annotated, Any, TypeVar

import sqlalchemy as sa
from fastapi import APIRouter, Path, Response
from sqlalchemy.orm import Session

from api.db import MissionRow, VehicleRow
from api.deps import AUTH, Db
from api.errors import InputError, NotFoundError
from api.schemas import Library, MissionIn, MissionOut, VehicleIn, VehicleOut
from api.uploads import find_upload
from sim_core import ModelInputError, ScenarioError
from sim_core.errors import ParameterFileError
from sim_core.mission import bundled_missions, read_mission_text, scenario_from_mission
from sim_core.vehicle import (
    bundled_parameter_sets,
    document_with_base,
    params_from_document,
    vehicle_document,
)
from tuner.missions import check_mission_name, content_hash

router = APIRouter(tags=["vehicles and missions"])

#: What names an upload in a path: its hash or its name (uploaded vehicles' names must match).
REF_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$"
Ref = Annotated[str, Path(pattern=REF_PATTERN, description="A content hash or a name.")]

T = TypeVar("T", VehicleRow, MissionRow)


def _store(
    s: Session, table: type[T], doc: dict[str, Any], name: str, description: str, response: Response
) -> T:
    h = content_hash(doc)
    row = s.get(table, h)
    if row is not None:
        response.status_code = 200  # the same content again: nothing new stored
        return row
    row = table(hash=h, name=name, description=description, document=doc)
    s.add(row)
    s.commit()
    s.refresh(row)
    return row


# ----------------------------------------------------------------------------- vehicles


def _vehicle_doc_from_toml(text: str) -> dict[str, Any]:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"vehicle: not valid TOML ({exc})") from None
    # A file that builds on a bundled vehicle is stored complete: its meaning must not
    # change if the bundled file does. Merged as the loader merges (sim_core.vehicle).
    try:
        return document_with_base(doc, "vehicle")
    except ParameterFileError as exc:
        msg = str(exc)
        raise InputError(msg if msg.startswith("vehicle:") else f"vehicle: {msg}") from None


def _vehicle_out(
    name: str, h: str, doc: dict[str, Any], bundled: bool, created: Any, full: bool
) -> VehicleOut:
    params = params_from_document(doc, name)
    return VehicleOut(
        name=params.name,
        hash=h,
        bundled=bundled,
        description=params.description,
        summary=params.summary(),
        created_at=created,
        document=doc if full else None,
    )


def _bundled_vehicle(name: str, full: bool = False) -> VehicleOut:
    doc = vehicle_document(name)
    return _vehicle_out(name, content_hash(doc), doc, True, None, full)


@router.post("/vehicles", status_code=201, response_model=VehicleOut, dependencies=[AUTH])
def upload_vehicle(s: Db, body: VehicleIn, response: Response) -> VehicleOut:
    """Validate a vehicle file (TOML) and store it by content hash."""
    doc = _vehicle_doc_from_toml(body.toml)
    try:
        params = params_from_document(doc, "vehicle")
    except ParameterFileError as exc:
        raise InputError(str(exc)) from None
    if params.name in bundled_parameter_sets():
        raise InputError(f"vehicle: {params.name!r} is a bundled vehicle's name: choose another")
    if not re.match(REF_PATTERN, params.name):
        raise InputError(
            f"vehicle: name {params.name!r}: use 1-100 letters, digits, '.', '_' or '-', "
            "starting with a letter or digit"
        )
    row = _store(s, VehicleRow, doc, params.name, params.description, response)
    return _vehicle_out(row.name, row.hash, row.document, False, row.created_at, False)


@router.get("/vehicles", response_model=Library)
def list_vehicles(s: Db) -> Library:
    """Bundled vehicles, then uploads (newest first)."""
    rows = s.scalars(sa.select(VehicleRow).order_by(VehicleRow.created_at.desc())).all()
    items = [_bundled_vehicle(n) for n in bundled_parameter_sets()]
    items += [_vehicle_out(r.name, r.hash, r.document, False, r.created_at, False) for r in rows]
    return Library(items=items)


@router.get("/vehicles/{ref}", response_model=VehicleOut)
def get_vehicle(s: Db, ref: Ref) -> VehicleOut:
    """A vehicle by bundled name, upload hash or upload name, with its document."""
    if ref in bundled_parameter_sets():
        return _bundled_vehicle(ref, full=True)
    row = find_upload(s, VehicleRow, ref)
    if row is None:
        raise NotFoundError(f"no vehicle {ref!r}")
    return _vehicle_out(row.name, row.hash, row.document, False, row.created_at, True)


# ----------------------------------------------------------------------------- missions


def _mission_summary(doc: dict[str, Any], vehicle: Any) -> dict[str, Any]:
    sc = scenario_from_mission(doc, vehicle=vehicle)
    return {
        "reference": sc.reference,
        "vehicle": sc.vehicle_name,
        "duration": sc.duration,
        "heading": sc.heading,
        "realistic": sc.realistic,
        "baseline": sc.baseline,
        "baseline_gains": sc.paper_gains.to_dict(),
    }


def _mission_vehicle(s: Session, doc: dict[str, Any]) -> Any:
    """The vehicle a mission names: bundled (None: the loader reads it) or uploaded."""
    name = doc.get("vehicle")
    if name is None or name in bundled_parameter_sets():
        return None
    if not isinstance(name, str):
        raise InputError("mission: vehicle must name a bundled or uploaded vehicle")
    row = find_upload(s, VehicleRow, name)
    if row is None:
        raise InputError(f"mission: no vehicle {name!r} (upload it first, POST /vehicles)")
    return params_from_document(row.document, row.name)


def _mission_out(s: Session, row: MissionRow, full: bool) -> MissionOut:
    return MissionOut(
        name=row.name,
        hash=row.hash,
        bundled=False,
        description=row.description,
        summary=_mission_summary(row.document, _mission_vehicle(s, row.document)),
        created_at=row.created_at,
        document=row.document if full else None,
    )


@router.post("/missions", status_code=201, response_model=MissionOut, dependencies=[AUTH])
def upload_mission(s: Db, body: MissionIn, response: Response) -> MissionOut:
    """Validate a mission file (YAML) and store it by content hash."""
    try:
        doc = read_mission_text(body.yaml, "mission")
        ref = doc.get("reference")
        if isinstance(ref, dict) and "file" in ref:
            raise ScenarioError("mission: reference: put the samples inline (csv: |), not file:")
        name = check_mission_name(doc.get("name"))
        if name in bundled_missions():
            raise ScenarioError(f"mission: {name!r} is a bundled mission's name: choose another")
        summary = _mission_summary(doc, _mission_vehicle(s, doc))
    except ModelInputError as exc:
        raise InputError(str(exc)) from None
    row = _store(s, MissionRow, doc, name, str(doc.get("description", "")), response)
    out = _mission_out(s, row, False)
    out.summary = summary
    return out


@router.get("/missions", response_model=Library)
def list_missions(s: Db) -> Library:
    """Uploaded missions, newest first (the bundled ones are the scenarios of ``/meta``)."""
    rows = s.scalars(sa.select(MissionRow).order_by(MissionRow.created_at.desc())).all()
    return Library(items=[_mission_out(s, r, False) for r in rows])


@router.get("/missions/{ref}", response_model=MissionOut)
def get_mission(s: Db, ref: Ref) -> MissionOut:
    """An uploaded mission by hash or name, with its document."""
    row = find_upload(s, MissionRow, ref)
    if row is None:
        raise NotFoundError(f"no mission {ref!r}")
    return _mission_out(s, row, True)
