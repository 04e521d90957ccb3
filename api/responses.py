"""Response builders: our rows and Optuna's trials as the API's schemas.

Plain functions of what they show, shared by the routes (and testable without a request).
"""

from __future__ import annotations

import csv
import functools
import io
import json
from typing import Any

import numpy as np
from optuna.trial import FrozenTrial

from api.db import StudyRow, utcnow
from api.schemas import PREFIX, BestOut, JobOut, JobProgress, StudyOut, TrialOut
from api.specs import spec_of
from sim_core import Gains, ModelInputError, SDREController, Vehicle
from sim_core.errors import RiccatiError
from sim_core.metrics import json_safe as finite  # re-exported: the routes answer with it
from sim_core.names import AXES, FORCES
from tuner import storage as st
from tuner.candidate import GAIN_ENTRIES, CandidateError, entry_names
from tuner.missions import flown_vehicle_label, mission_label, vehicle_label

__all__ = ["best_out", "finite", "study_out", "trajectory_csv", "trial_out"]


def labels(spec: dict[str, Any]) -> dict[str, Any]:
    """How a study names the vehicle it flies and its missions: ``{"vehicle": ...,
    "missions": [...]}`` (names and content hashes)."""
    return {
        "vehicle": flown_vehicle_label(spec),
        "missions": [mission_label(m) for m in spec.get("missions") or []],
    }


def public_spec(spec: dict[str, Any]) -> dict[str, Any]:
    """A spec with its mission and vehicle documents replaced by their labels (a logged
    trajectory can be large; the documents are at ``/missions/{hash}``, ``/vehicles/{hash}``)."""
    out = dict(spec)
    if out.get("missions"):
        out["missions"] = [mission_label(m) for m in out["missions"]]
    if isinstance(out.get("vehicle"), dict):
        out["vehicle"] = vehicle_label(out["vehicle"])
    return out


def _entries(spec: dict[str, Any]) -> list[str]:
    """The study's candidate entries; a group no longer registered (its plugin not loaded in
    this process) shows as the gains alone rather than failing the read."""
    try:
        return entry_names(spec.get("groups") or ())
    except CandidateError:
        return list(GAIN_ENTRIES)


def study_out(row: StudyRow, optuna_study_id: int | None) -> StudyOut:
    """A study with its progress, timing and best value against the paper's."""
    spec = row.spec
    now = utcnow()
    elapsed = None
    if row.started_at is not None:
        elapsed = ((row.finished_at or now) - row.started_at).total_seconds()
    eta = None
    if row.state == "running" and elapsed and row.n_done > 0:
        eta = elapsed / row.n_done * max(0, row.n_trials - row.n_done)
    improvement = None
    if row.best_value and row.paper_value is not None and row.best_value > 0:
        improvement = row.paper_value / row.best_value
    return StudyOut(
        id=row.id,
        name=row.name,
        state=row.state,  # type: ignore[arg-type]
        sampler=spec.get("sampler", "?"),
        scenarios=list(spec.get("scenarios", [])),
        objective=spec.get("objective", {}).get("kind", "scalar"),
        seed=spec.get("seed"),
        n_trials=row.n_trials,
        n_done=row.n_done,
        n_complete=row.n_complete,
        n_pruned=row.n_pruned,
        n_failed=row.n_failed,
        n_lost=row.n_lost,
        n_running=max(0, row.n_claimed - row.n_done),
        best_value=row.best_value,
        best_trial=row.best_trial,
        paper_value=row.paper_value,
        improvement=improvement,
        error=row.error,
        created_at=row.created_at,
        started_at=row.started_at,
        finished_at=row.finished_at,
        elapsed_s=elapsed,
        eta_s=eta,
        spec=public_spec(spec),
        **labels(spec),
        optuna_study_id=optuna_study_id,
        entries=_entries(spec),
    )


def trial_out(t: FrozenTrial) -> TrialOut:
    """A trial as the run history shows it."""
    ua = t.user_attrs
    dur = None
    if t.datetime_start is not None and t.datetime_complete is not None:
        dur = (t.datetime_complete - t.datetime_start).total_seconds()
    return TrialOut(
        number=t.number,
        state=t.state.name.lower(),
        values=finite(list(t.values)) if t.values is not None else None,
        Q=ua.get(st.Q),
        R=ua.get(st.R),
        groups=st.trial_groups(ua),
        params={k: float(v) for k, v in t.params.items()},
        metrics=finite(ua.get(st.METRICS)),
        normalized=finite(ua.get(st.NORMALIZED)),
        failure=ua.get(st.FAILURE),
        condition_runs=ua.get(st.CONDITION_RUNS),
        paper=st.is_paper(t),
        start=ua.get(st.START),
        has_trajectory=st.TRAJECTORY in ua,
        started_at=t.datetime_start.astimezone() if t.datetime_start else None,
        completed_at=t.datetime_complete.astimezone() if t.datetime_complete else None,
        duration_s=dur,
    )


def best_out(
    row: StudyRow,
    ft: FrozenTrial,
    *,
    front: list[tuple[int, list[float]]] | None,
    paper: FrozenTrial | None,
    certification: dict[str, Any] | None,
) -> BestOut:
    """A trial's gains, metrics and the feedback gain K at the reference at t = 0 (the set
    point for station keeping); ``front``: a multi-objective study's Pareto front (trial
    numbers and values); ``paper``: the study's paper trial, once it has finished."""
    gains = st.trial_gains(ft)
    K, x_ref, K_error = _feedback_at_start(json.dumps(row.spec, sort_keys=True), gains)
    return BestOut(
        study=row.name,
        trial=ft.number,
        value=float(ft.values[0]),
        values=[float(v) for v in ft.values],
        Q=list(gains.q),
        R=list(gains.r),
        groups=st.trial_groups(ft.user_attrs),
        metrics=finite(ft.user_attrs.get(st.METRICS)),
        paper_values=list(paper.values) if paper is not None and paper.values else None,
        K=K,
        K_state=list(x_ref),
        K_error=K_error,
        pareto_front=None
        if front is None
        else [{"trial": n, "values": values} for n, values in front],
        certification=finite(certification),
        **labels(row.spec),
    )


# A few entries: one per study being watched. The key holds the spec's JSON, which carries an
# uploaded mission or vehicle document (a logged mission can be large).
@functools.lru_cache(maxsize=32)
def _feedback_at_start(
    spec: str, gains: Gains
) -> tuple[list[list[float]] | None, tuple[float, ...], str | None]:
    """K at the first scenario's reference at t = 0, that state, and why K failed (or None).

    Cached: the dashboard asks for ``/best`` on every change of the study, and building the
    scenario and solving its Riccati equation was most of that request's time, for an answer
    that only the spec (as JSON) and the gains decide."""
    raw = json.loads(spec)
    sc = spec_of(raw).build_scenario(raw["scenarios"][0])
    x_ref = tuple(float(v) for v in sc.reference_trajectory(np.zeros(1))[0])
    try:
        ctrl = SDREController(Vehicle.load(sc.vehicle), gains)
        return ctrl.gains_at(np.array(x_ref)).K.tolist(), x_ref, None
    except (RiccatiError, ModelInputError) as exc:
        return None, x_ref, str(exc)


def trajectory_csv(data: dict[str, Any]) -> str:
    """Sampled runs per scenario as CSV: t, eta, its reference and tau, a row per sample."""
    buf = io.StringIO()
    w = csv.writer(buf)
    axes, forces = AXES, FORCES
    w.writerow(["scenario", "t", *axes, *(f"{a}_ref" for a in axes), *(f"tau_{f}" for f in forces)])
    for name, tr in data.items():
        for i, t in enumerate(tr["t"]):
            w.writerow([name, t, *tr["eta"][i], *tr["eta_ref"][i], *tr["tau"][i]])
    return buf.getvalue()


def job_out(row: Any, *, with_result: bool = True) -> JobOut:
    """A job row as the API shows it (``with_result``: its result too, when it has one)."""
    target = (row.spec or {}).get("target")
    return JobOut(
        id=row.id,
        kind=row.kind,
        state=row.state,
        priority=row.priority,
        url=f"{PREFIX}/jobs/{row.id}",
        progress=JobProgress(
            done=row.done,
            total=row.total,
            fraction=row.done / row.total if row.total else 0.0,
            chunks_done=row.chunks_done,
            chunks=row.n_chunks,
        ),
        target={"study": target["study"], "trial": target["trial"]} if target else None,
        result=row.result if with_result else None,
        error=row.error,
        created_at=row.created_at,
        started_at=row.started_at,
        finished_at=row.finished_at,
    )
