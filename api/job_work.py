"""What a job's chunk runs and how a job's result is made of its chunks (``api.jobs``).

A job's spec is resolved when it is submitted (uploads replaced by their documents, the
held-out seed chosen, the gain sets written out), so that a worker needs nothing but the
spec: a simulation's ``{"body", "vehicle", "missions"}``; a certification's scenario source
(a study's spec, or a simulation-like request), its gain sets, ``n``, ``seed``, ``spec``,
``conditions`` and the trial it certifies, if any.

Used by the API (to resolve, and to run a simulation inline within its budget) and by the
workers (to run chunks and assemble); nothing here touches HTTP.
"""

from __future__ import annotations

import math
import time
from typing import Any

from sqlalchemy.orm import Session

from api.db import JOB_CERTIFY, JOB_IDENTIFY, JOB_SIMULATE
from api.schemas import MAX_SIMULATE_DURATION, SimulateIn
from api.specs import spec_of
from api.uploads import resolve_mission_ref, resolve_vehicle_ref
from sim_core import Gains, Scenario, simulate
from sim_core.metrics import json_safe
from tuner.candidate import Candidate
from tuner.certify import report, run_part, worst_cases
from tuner.conditions import ConditionsSpec, draw, plant_of
from tuner.missions import build_scenario
from tuner.objective import downsample
from tuner.study import scenario_overrides


def resolve_run(s: Session, body: SimulateIn | dict[str, Any]) -> dict[str, Any]:
    """A run's request with its uploads resolved: ``{"body", "vehicle", "missions"}``."""
    b = body if isinstance(body, SimulateIn) else SimulateIn.model_validate(body)
    vehicle = resolve_vehicle_ref(s, b.vehicle) if b.vehicle is not None else None
    missions = [resolve_mission_ref(s, b.mission)] if b.mission is not None else []
    return {"body": b.model_dump(mode="json"), "vehicle": vehicle, "missions": missions}


def run_scenario(run: dict[str, Any]) -> Scenario:
    """The scenario of a resolved run (``resolve_run``), its horizon capped as ``/simulate``
    caps it."""
    b = SimulateIn.model_validate(run["body"])
    name = b.scenario if b.scenario is not None else run["missions"][0]["name"]
    sc = build_scenario(
        name, run["missions"], run["vehicle"], **scenario_overrides(b.duration, b.loop)
    )
    if sc.duration > MAX_SIMULATE_DURATION:  # a scenario whose default horizon is longer
        sc = sc.with_overrides(duration=MAX_SIMULATE_DURATION)
    return sc


def simulate_run(run: dict[str, Any], sc: Scenario | None = None) -> dict[str, Any]:
    """A resolved run's summary and trajectory (what ``POST /simulate`` answers)."""
    b = SimulateIn.model_validate(run["body"])
    sc = sc if sc is not None else run_scenario(run)
    gains = sc.paper_gains if b.Q is None else Gains(tuple(b.Q), tuple(b.R or ()))
    res = simulate(sc, gains, engine=b.engine)
    summary = res.summary()
    summary["trajectory"] = downsample(res, b.trajectory_hz)
    out: dict[str, Any] = json_safe(summary)
    return out


def trial_runs(study_spec: dict[str, Any], cand: Candidate) -> dict[str, Any]:
    """A study trial's run on each of the study's scenarios, sampled at 2 Hz (what
    ``GET .../trajectory`` serves for a trial whose run was not stored)."""
    return {
        sc.name: downsample(simulate(cand.adjust(sc), cand.gains))
        for sc in spec_of(study_spec).build_scenarios()
    }


def candidate_json(c: Candidate) -> dict[str, Any]:
    """A gain set as a job's spec holds it."""
    return {
        "Q": list(c.gains.q),
        "R": list(c.gains.r),
        "groups": {g: dict(v) for g, v in c.groups.items()},
    }


def candidate_of(d: dict[str, Any]) -> Candidate:
    """A gain set of a job's spec."""
    return Candidate(Gains(tuple(d["Q"]), tuple(d["R"])), d.get("groups") or {})


def certify_scenario(spec: dict[str, Any]) -> Scenario:
    """The scenario a certification job flies: its study's first, or a run's."""
    src = spec["source"]
    if "study_spec" in src:
        return spec_of(src["study_spec"]).build_scenarios()[0]
    return run_scenario(src["run"])


def _encode(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    # NaN (a diverged run's metrics) is not JSON on PostgreSQL: stored as null.
    return [
        {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}
        for r in runs
    ]


def _decode(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: (math.nan if v is None else v) for k, v in r.items()} for r in runs]


def run_chunk(kind: str, spec: dict[str, Any], lo: int, hi: int) -> tuple[Any, int]:
    """Run one chunk: its result (JSON data) and the units of work it was."""
    if kind == JOB_SIMULATE and "trial_run" in spec:
        t = spec["trial_run"]
        runs = trial_runs(t["study_spec"], candidate_of(t["candidate"]))
        out: dict[str, Any] = json_safe(
            {"study": t["study"], "trial": t["trial"], "scenarios": runs}
        )
        return out, 1
    if kind == JOB_SIMULATE:
        return simulate_run(spec), 1
    if kind == JOB_CERTIFY:
        t0 = time.perf_counter()
        sc = certify_scenario(spec)
        conds = draw(
            ConditionsSpec.model_validate(spec["conditions"]),
            spec["seed"],
            spec["n"],
            vehicle=plant_of(sc),
        )
        runs = {
            label: _encode(run_part(sc, candidate_of(g), conds[lo:hi]))
            for label, g in spec["gains"].items()
        }
        return {"runs": runs, "seconds": time.perf_counter() - t0}, hi - lo
    if kind == JOB_IDENTIFY:
        return identify_run(spec), 1
    raise ValueError(f"unknown job kind {kind!r}")


def identify_run(spec: dict[str, Any]) -> dict[str, Any]:
    """An identification job's work: the fit report and the fitted vehicle file's text."""
    from sim_core.identification import identify_vehicle
    from sim_core.idlog import actuators_of, parse_log
    from sim_core.vehicle import load_params, params_from_document, vehicle_toml

    v = spec["vehicle"]
    start = load_params(v) if isinstance(v, str) else params_from_document(v, "<upload>")
    found = identify_vehicle(
        parse_log(spec["log"], "log"),
        start,
        spec["names"],
        hold_out=spec["hold_out"],
        name=spec.get("name"),
        log_name=spec.get("log_name", "uploaded log"),
        max_evaluations=spec["max_evaluations"],
        actuators=actuators_of(spec.get("actuators")),
    )
    out: dict[str, Any] = json_safe(
        {"report": found.report(), "vehicle_toml": vehicle_toml(found.vehicle)}
    )
    return out


def assemble(kind: str, spec: dict[str, Any], parts: list[Any], seconds: float) -> dict[str, Any]:
    """A job's result from its chunks' (in chunk order); ``seconds`` since it started."""
    if kind in (JOB_SIMULATE, JOB_IDENTIFY):
        out: dict[str, Any] = parts[0]
        return out
    runs: dict[str, list[dict[str, Any]]] = {label: [] for label in spec["gains"]}
    for part in parts:
        for label, rs in part["runs"].items():
            runs[label].extend(_decode(rs))
    sc = certify_scenario(spec)
    cspec = ConditionsSpec.model_validate(spec["conditions"])
    budget = int(spec.get("worst_case") or 0)
    # The worst-case search is small (its budget per gain set): run where the job assembles.
    worst = (
        worst_cases(
            {label: candidate_of(g) for label, g in spec["gains"].items()},
            sc,
            cspec,
            budget,
            spec["seed"],
        )
        if budget
        else None
    )
    rep = report(
        runs, sc.name, spec["n"], spec["seed"], cspec, spec["spec"], seconds, worst
    ).to_json()
    target = spec.get("target")
    if target is not None:
        rep = {"study": target["study"], "trial": target["trial"], **rep}
    safe: dict[str, Any] = json_safe(rep)
    return safe
