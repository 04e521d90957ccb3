"""Liveness and what a study can name."""

from __future__ import annotations

import datetime as dt
from typing import get_args

import sqlalchemy as sa
from fastapi import APIRouter

from api.db import STATES, MissionRow, StudyRow, VehicleRow, WorkerRow, utcnow
from api.deps import Ctx, Db
from api.schemas import Health, Meta
from sim_core import get_scenario, scenario_names
from sim_core.catalog import LEADING
from sim_core.names import as_json as names_json
from sim_core.vehicle import bundled_parameter_sets
from tuner.candidate import gains_json, get_group, group_names
from tuner.export import VERSION
from tuner.samplers import sampler_names
from tuner.study import MAX_TRIALS, StudySpec

router = APIRouter(tags=["service"])


def healthz(s: Db, ctx: Ctx) -> Health:
    """Liveness and a summary: database kind, live workers, studies per state."""
    cutoff = utcnow() - dt.timedelta(seconds=2 * ctx.settings.lease)
    workers = s.scalar(
        sa.select(sa.func.count()).select_from(WorkerRow).where(WorkerRow.heartbeat_at > cutoff)
    )
    counts = dict(
        s.execute(sa.select(StudyRow.state, sa.func.count()).group_by(StudyRow.state)).all()
    )
    return Health(
        status="ok",
        database=ctx.engine.dialect.name,
        version=VERSION,
        workers=int(workers or 0),
        studies={state: int(counts.get(state, 0)) for state in STATES},
    )


router.add_api_route("/healthz", healthz, methods=["GET"], response_model=Health)


@router.get("/meta", response_model=Meta)
def meta(s: Db, ctx: Ctx) -> Meta:
    """What a study can name: scenarios (with descriptions), samplers, objectives, and the
    parameter groups of a candidate."""
    # The realistic-loop cases first: the dashboard's form starts from the first one.
    names = [*LEADING, *(n for n in scenario_names() if n not in LEADING)]
    uploads = s.scalars(sa.select(MissionRow).order_by(MissionRow.created_at.desc())).all()
    vehicles = s.scalars(sa.select(VehicleRow).order_by(VehicleRow.created_at.desc())).all()
    return Meta(
        scenarios=[{"name": n, "description": get_scenario(n).description} for n in names],
        vehicles=[
            *({"name": n, "bundled": True} for n in bundled_parameter_sets()),
            *({"name": r.name, "hash": r.hash, "bundled": False} for r in vehicles),
        ],
        missions=[{"name": r.name, "hash": r.hash, "description": r.description} for r in uploads],
        samplers=list(sampler_names()),
        objectives=["scalar", "multi"],
        # The spec's own list: a pruner added there is offered here without an edit.
        pruners=list(get_args(StudySpec.model_fields["pruner"].annotation)),
        token_required=ctx.settings.token is not None,
        max_trials=MAX_TRIALS,
        groups=[gains_json(), *(get_group(n).to_json() for n in group_names())],
        names=names_json(),
    )
