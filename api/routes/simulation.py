"""Run given gains on a scenario."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from sqlalchemy.orm import Session

from api.deps import AUTH, Db
from api.errors import InputError
from api.responses import finite
from api.schemas import MAX_SIMULATE_DURATION, SimulateIn
from api.uploads import resolve_mission_ref, resolve_vehicle_ref
from sim_core import Gains, simulate
from tuner.missions import build_scenario
from tuner.objective import downsample
from tuner.study import scenario_overrides

router = APIRouter(tags=["simulation"])


# A plain ``def`` (the thread pool): a run takes up to seconds of CPU.
@router.post("/simulate", dependencies=[AUTH])
def simulate_route(s: Db, body: SimulateIn) -> JSONResponse:
    """Run given gains (default: the baseline, the paper's for its scenarios) on a named
    scenario or an uploaded mission, flown by a bundled or uploaded vehicle; summary and
    trajectory."""
    if (body.Q is None) != (body.R is None):
        raise InputError("give both Q and R, or neither for the baseline gains")
    if (body.scenario is None) == (body.mission is None):
        raise InputError("give scenario or mission (one of the two)")
    return JSONResponse(finite(_simulate_body(s, body)))


def _simulate_body(s: Session, body: SimulateIn) -> dict[str, Any]:
    vehicle = resolve_vehicle_ref(s, body.vehicle) if body.vehicle is not None else None
    missions = [resolve_mission_ref(s, body.mission)] if body.mission is not None else []
    name = body.scenario if body.scenario is not None else missions[0]["name"]
    overrides = scenario_overrides(body.duration, body.loop)
    sc = build_scenario(name, missions, vehicle, **overrides)
    if sc.duration > MAX_SIMULATE_DURATION:  # a scenario whose default horizon is longer
        sc = sc.with_overrides(duration=MAX_SIMULATE_DURATION)
    gains = sc.paper_gains if body.Q is None else Gains(tuple(body.Q), tuple(body.R or ()))
    res = simulate(sc, gains, engine=body.engine)
    summary = res.summary()
    summary["trajectory"] = downsample(res, body.trajectory_hz)
    return summary
