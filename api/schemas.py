"""Request and response bodies of the REST API (pydantic), with their bounds.

A study's request body is the tuner's own ``StudySpec`` (one definition of what a study is,
validated the same way from the CLI, a YAML file or JSON); the rest is defined here.
"""

from __future__ import annotations

import datetime as dt
import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator

from sim_core.gains import Q_NAMES, R_NAMES
from tuner.conditions import ConditionsSpec
from tuner.loop import LoopSpec
from tuner.study import StudySpec

#: Largest uploaded vehicle or mission file, characters (within the 256 KiB body limit).
MAX_FILE_CHARS = 200_000

#: Longest horizon ``POST /simulate`` runs (s): a request must not hold a core for minutes.
MAX_SIMULATE_DURATION = 120.0

#: Where the REST API is mounted.
PREFIX = "/api/v1"

#: Largest page of a list.
MAX_PAGE = 500


class Problem(BaseModel):
    """Every error response: a one-line ``detail`` and, for invalid bodies, the fields."""

    detail: str
    errors: list[dict[str, Any]] | None = None


class StudyOut(BaseModel):
    """A study as the queue and its counters see it."""

    id: int
    name: str
    state: Literal["queued", "running", "completed", "failed", "cancelled"]
    sampler: str
    scenarios: list[str]
    objective: Literal["scalar", "multi"]
    seed: int | None
    n_trials: int = Field(description="The trial budget.")
    n_done: int = Field(description="Finished trials counted against the budget.")
    n_complete: int
    n_pruned: int
    n_failed: int = Field(description="Candidates that diverged or failed (recorded).")
    n_lost: int = Field(description="Trials lost with a crashed worker and run again.")
    n_running: int
    best_value: float | None = Field(description="Best scalar objective (single-objective).")
    best_trial: int | None
    paper_value: float | None = Field(description="Objective of the paper's gains.")
    improvement: float | None = Field(description="paper_value / best_value.")
    error: str | None
    created_at: dt.datetime
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    elapsed_s: float | None
    eta_s: float | None = Field(description="Estimated seconds to the end of the budget.")
    spec: dict[str, Any] = Field(
        description="The study's spec; its mission and vehicle documents appear as labels."
    )
    vehicle: Label | None = Field(default=None, description="The vehicle the study flies.")
    missions: list[Label] = []
    optuna_study_id: int | None = Field(
        default=None, description="Its id in optuna-dashboard (/dashboard/studies/{id})."
    )
    entries: list[str] = Field(
        default=[],
        description="The candidate's entries in the order of a summary line's ``weights``: "
        "the 18 gains, then ``<group>.<entry>`` of each group the study tunes.",
    )
    added_conditions: list[dict[str, Any]] | None = Field(
        default=None,
        description="An adversarial study's conditions found so far, in order: each its "
        "condition, score, search runs, the trial that searched and the one searched against "
        "(GET /studies/{id} only; null for other studies).",
    )


def _study_in_fields() -> dict[str, Any]:
    """The REST input's fields: the spec's (types, defaults and descriptions, so the OpenAPI
    schema shows every setting), with missions and a vehicle that may name uploads."""
    fields: dict[str, Any] = {n: (f.annotation, f) for n, f in StudySpec.model_fields.items()}
    fields["missions"] = (
        list[dict[str, Any] | str],
        Field(
            default=[],
            description="Mission documents, or the hash or name of an uploaded one.",
            json_schema_extra={"x-group": "tune"},
        ),
    )
    fields["vehicle"] = (
        str | dict[str, Any] | None,
        Field(
            default=None,
            description="A bundled vehicle's name, an uploaded one's hash or name, or a document.",
            json_schema_extra={"x-group": "tune"},
        ),
    )
    return fields


# Made from StudySpec's fields, not a subclass of it: the input is checked for its shape
# here, and as a study only once, by StudySpec.parse after its named uploads are resolved
# (api.uploads.resolve_study), where a bad value becomes one line and a 422.
_StudyInBase = create_model(
    "_StudyInBase", __config__=ConfigDict(extra="forbid"), **_study_in_fields()
)


class StudyIn(_StudyInBase):  # type: ignore[misc,valid-type]
    """``POST /studies``: a study spec whose missions and vehicle may also name uploaded
    files (by hash or name, see ``/missions`` and ``/vehicles``) instead of carrying them."""


class Label(BaseModel):
    """A vehicle or mission as a study names it."""

    name: str
    hash: str


class VehicleIn(BaseModel):
    """``POST /vehicles``: a vehicle file's TOML text (schema: docs/reference/vehicles.md)."""

    model_config = ConfigDict(extra="forbid")

    toml: str = Field(max_length=MAX_FILE_CHARS)


class MissionIn(BaseModel):
    """``POST /missions``: a mission file's YAML text (schema: docs/reference/missions.md); a
    samples reference carries its CSV inline (``csv:``)."""

    model_config = ConfigDict(extra="forbid")

    yaml: str = Field(max_length=MAX_FILE_CHARS)


class UploadOut(BaseModel):
    """A vehicle or mission: bundled or uploaded, named by name and content hash."""

    name: str
    hash: str
    bundled: bool
    description: str
    summary: dict[str, Any] = Field(
        description="What the file says (vehicle: its parameters; mission: reference kind, "
        "vehicle, horizon, baseline)."
    )
    created_at: dt.datetime | None
    document: dict[str, Any] | None = Field(default=None, description="GET by hash or name.")


class VehicleOut(UploadOut):
    """A vehicle (``sdre-tune vehicle check`` prints the same summary)."""


class MissionOut(UploadOut):
    """A mission (``sdre-tune mission check`` prints a summary of the scenario it makes)."""


class Library(BaseModel):
    """``GET /vehicles`` or ``GET /missions``: bundled first, then uploads, newest first."""

    items: list[VehicleOut] | list[MissionOut]


class StudyPage(BaseModel):
    """One page of studies, newest first."""

    items: list[StudyOut]
    total: int
    offset: int
    limit: int


class TrialOut(BaseModel):
    """One trial of the run history."""

    number: int
    state: str
    values: list[float] | None
    Q: list[float] | None
    R: list[float] | None
    groups: dict[str, dict[str, float]] = Field(
        default_factory=dict, description="The extra parameter groups' values (see /meta)."
    )
    params: dict[str, float]
    metrics: dict[str, Any] | None
    normalized: dict[str, Any] | None
    failure: str | None
    #: A robust trial's condition runs flown, in whole horizons (None without conditions).
    condition_runs: float | None = None
    paper: bool
    #: Where an enqueued start came from (tuner.starts), None for a sampled trial.
    start: dict[str, Any] | None = Field(
        default=None,
        description='An enqueued start: {"kind": "known-good", "groups": [...]} or {"kind": '
        '"warm", "study": name, "trial": number}; null for a trial the sampler drew.',
    )
    has_trajectory: bool
    started_at: dt.datetime | None
    completed_at: dt.datetime | None
    duration_s: float | None


class TrialPage(BaseModel):
    """One page of a study's trials, by number."""

    items: list[TrialOut]
    total: int
    offset: int
    limit: int
    vehicle: Label | None = None
    missions: list[Label] = []


#: Largest certification the API runs inside a request (larger ones: ``sdre-tune certify``).
#: Most held-out conditions one certification job may ask for (a job: the workers run it, in
#: chunks; 10,000 conditions of a pair of gain sets is about an hour of 2 cores).
MAX_CERTIFY_CONDITIONS = 10_000


def _worst_case() -> Any:
    """The ``worst_case`` field of both certification requests (``tuner.certify``)."""
    return Field(
        default=0,
        ge=0,
        le=1024,
        description="Runs of a search for each gain set's worst case within the conditions' "
        "ranges, reported beside the percentiles (0: none; else 2 .. 1024).",
    )


class CertifyIn(BaseModel):
    """Certify a trial's gains, beside the paper's, on held-out conditions."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    conditions: int = Field(default=100, ge=1, le=MAX_CERTIFY_CONDITIONS)
    seed: int | None = Field(
        default=None,
        ge=0,
        le=2**32 - 1,
        description="Seed of the held-out draw; default the study's seed + 1 (never its own).",
    )
    spec: dict[str, float] = Field(
        default_factory=dict, description='Limits, e.g. {"position": 0.03, "yaw": 0.03}.'
    )
    worst_case: int = _worst_case()


class BestOut(BaseModel):
    """The best gains of a study and what they give."""

    study: str
    trial: int
    value: float = Field(description="The (first) objective value.")
    values: list[float]
    Q: list[float] = Field(description="The 12 diagonal entries of Q.")
    R: list[float] = Field(description="The 6 diagonal entries of R.")
    groups: dict[str, dict[str, float]] = Field(
        default_factory=dict,
        description="The extra parameter groups' values, by group then entry (see /meta).",
    )
    metrics: dict[str, Any] | None
    paper_values: list[float] | None
    K: list[list[float]] | None = Field(
        description="The 6x12 feedback gain K of eq. (23) at the scenario's target state."
    )
    K_state: list[float] = Field(description="The state K is computed at.")
    K_error: str | None = None
    pareto_front: list[dict[str, Any]] | None = Field(
        default=None, description="Multi-objective studies: the front's trials and values."
    )
    certification: dict[str, Any] | None = Field(
        default=None, description="The trial's certification on held-out conditions, if any."
    )
    vehicle: Label | None = None
    missions: list[Label] = []


class SummaryPoint(BaseModel):
    """A finished trial as the charts draw it."""

    number: int
    state: Literal["complete", "pruned", "fail"] = Field(
        description="As counted: a failed candidate is 'fail' even if Optuna holds it complete."
    )
    values: list[float] | None
    paper: bool = False
    improved: bool = Field(
        default=False, description="A new best when it finished (or it joined the front)."
    )
    front: bool = Field(default=False, description="On the Pareto front now (two objectives).")
    weights: list[float] | None = Field(
        default=None,
        description="Every candidate value in the study's `entries` order (lines only).",
    )


class SampleInfo(BaseModel):
    """How the points were chosen."""

    level: int = Field(description="Trials whose number is a multiple of 2**level are sampled.")
    stride: int = Field(description="2**level.")
    population: int = Field(description="Finished trials the sample is drawn from.")
    sampled: bool = Field(description="True when not every finished trial is sent.")


class SummaryOut(BaseModel):
    """What a study's page draws, bounded whatever the size of the study, and incremental:
    a client keeps the points it has whose number is a multiple of ``history_sample.stride``
    (and every improvement and the paper's trial) and adds the new ones."""

    study: StudyOut
    since: int = Field(description="The `seq` asked from.")
    seq: int = Field(description="Trials counted so far: ask from here next time.")
    best_trial: int | None = Field(description="The trial the study hands out (/best).")
    paper_trial: int | None
    history: list[SummaryPoint] = Field(
        description="Trials counted after `since`: the sample, every improvement, the paper's."
    )
    history_sample: SampleInfo
    lines: list[SummaryPoint] = Field(
        description="Completed trials counted after `since` in the (smaller) lines sample."
    )
    lines_sample: SampleInfo
    top: list[SummaryPoint] = Field(description="The best completed trials, with weights.")
    front: list[SummaryPoint] | None = Field(description="Two objectives: the Pareto front.")


class RunIn(BaseModel):
    """What a run flies: a named scenario or an uploaded mission, the vehicle, the horizon and
    the realistic loop (``POST /simulate`` and ``POST /certify`` share it)."""

    model_config = ConfigDict(extra="forbid")

    scenario: str | None = Field(
        default=None, pattern=r"^[a-z0-9-]{1,40}$", description="A named scenario (or mission)."
    )
    mission: str | None = Field(
        default=None, max_length=100, description="An uploaded mission's hash or name."
    )
    vehicle: str | None = Field(
        default=None,
        max_length=100,
        description="The vehicle flown: bundled name, or an upload's hash or name.",
    )
    duration: float | None = Field(default=None, description="Seconds, 1 to 120.")
    loop: LoopSpec | None = Field(
        default=None,
        description="The realistic loop: sensors, delay, thruster lag, plant, current.",
    )

    @field_validator("duration")
    @classmethod
    def _duration(cls, v: float | None) -> float | None:
        if v is not None and not (math.isfinite(v) and 1.0 <= v <= MAX_SIMULATE_DURATION):
            raise ValueError(f"must be between 1 and {MAX_SIMULATE_DURATION:g} s")
        return v

    def run_fields(self) -> dict[str, Any]:
        """These fields alone, as JSON data (what ``api.job_work.resolve_run`` reads)."""
        return self.model_dump(mode="json", include=set(RunIn.model_fields))


class SimulateIn(RunIn):
    """Evaluate given gains (default: the paper's) on a scenario, for a bounded horizon."""

    Q: list[float] | None = Field(default=None, description="12 positive numbers.")
    R: list[float] | None = Field(default=None, description="6 positive numbers.")
    engine: Literal["fast", "reference"] = "fast"
    trajectory_hz: float = Field(default=2.0, ge=0.1, le=20.0)
    job: bool = Field(
        default=False, description="Queue it as a job even when it could be answered at once."
    )

    @field_validator("Q")
    @classmethod
    def _q(cls, v: list[float] | None) -> list[float] | None:
        return _weights(v, len(Q_NAMES), "Q")

    @field_validator("R")
    @classmethod
    def _r(cls, v: list[float] | None) -> list[float] | None:
        return _weights(v, len(R_NAMES), "R")


def _weights(v: list[float] | None, n: int, label: str) -> list[float] | None:
    if v is None:
        return v
    if len(v) != n:
        raise ValueError(f"{label} needs {n} numbers, got {len(v)}")
    for x in v:
        if not (math.isfinite(x) and 0.0 < x < 1e300):
            raise ValueError(f"{label} entries must be finite and positive, got {x!r}")
    return v


class Health(BaseModel):
    """``GET /healthz``."""

    status: Literal["ok"]
    database: str
    version: str
    workers: int = Field(description="Workers seen within two lease periods.")
    studies: dict[str, int]


class Meta(BaseModel):
    """``GET /meta``: the names a study may use."""

    scenarios: list[dict[str, str]]
    vehicles: list[dict[str, Any]] = Field(default=[], description="Bundled and uploaded.")
    missions: list[dict[str, Any]] = Field(default=[], description="Uploaded missions.")
    samplers: list[str]
    objectives: list[str]
    pruners: list[str]
    token_required: bool
    max_trials: int
    groups: list[dict[str, Any]] = Field(
        default=[],
        description="The candidate's parameter groups: the gains, then every group a study "
        "may add (``groups`` in its spec), each with its entries' unit, help, bounds, default.",
    )
    names: dict[str, list[str]] = Field(
        default={},
        description="The vehicle's axes, position axes, states (Q's entries, in order) and "
        "forces (R's), as every response names them (sim_core.names).",
    )


class JobProgress(BaseModel):
    """How far a job is: units done of all (conditions of a certification; 1 for a run)."""

    done: int
    total: int
    fraction: float
    chunks_done: int
    chunks: int


class JobOut(BaseModel):
    """A job: a simulation or a certification the workers run (``api.jobs``)."""

    id: int
    kind: Literal["simulate", "certify", "identify"]
    state: Literal["queued", "running", "completed", "failed", "cancelled"]
    priority: int = Field(description="Higher first among queued jobs (then the oldest).")
    url: str = Field(description="Where to poll it.")
    progress: JobProgress
    target: dict[str, Any] | None = Field(
        default=None, description="The study and trial a certification is stored with."
    )
    result: dict[str, Any] | None = Field(
        default=None,
        description="When completed: what POST /simulate answers, the certification report, "
        "or an identification's report and fitted vehicle file (its page: /fits/{id}).",
    )
    error: str | None = None
    created_at: dt.datetime
    started_at: dt.datetime | None = None
    finished_at: dt.datetime | None = None


class JobPage(BaseModel):
    """One page of jobs, newest first (results left out: GET the job)."""

    items: list[JobOut]
    total: int
    offset: int
    limit: int


#: The largest log an identification takes over REST: a 5-minute log at 100 Hz is ~5 MB of CSV.
MAX_LOG_BYTES = 32 * 1024 * 1024


class ActuatorsIn(BaseModel):
    """The actuator model of a log of commands (``X_cmd .. N_cmd``): what takes them to the
    wrench applied (``sim_core.idlog.Actuators``; the loop settings' bounds)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    delay: float = Field(default=0.0, description="s, a multiple of the log's step.")
    thruster_lag: list[float] = Field(
        default_factory=lambda: [0.0],
        min_length=1,
        max_length=6,
        description="The first-order lag, s: one value or six.",
    )
    thruster_rate_limit: list[float] | None = Field(
        default=None,
        min_length=1,
        max_length=6,
        description="The largest change per second, N/s and N m/s: one value or six.",
    )
    saturation: bool = Field(default=True, description="Clipped at the start's thrust limits.")


class IdentifyIn(BaseModel):
    """Identify a vehicle from an uploaded log (``docs/reference/logs.md``): the fit of
    ``sdre-tune identify`` as a job the workers run; its result holds the report and the
    fitted vehicle file (POST it to /vehicles to fly it)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    log: str = Field(max_length=MAX_LOG_BYTES, description="The log's CSV text.")
    vehicle: str = Field(
        pattern=r"^[A-Za-z0-9._-]{1,80}$",
        description="The start: a bundled vehicle or an uploaded one (name or hash).",
    )
    fit: str = Field(
        default="all",
        max_length=2000,
        description="all, or a comma list of added_mass, linear_damping, quadratic_damping, "
        "restoring and parameter names.",
    )
    hold_out: float = Field(default=0.2, ge=0.1, le=0.5, description="The share kept back.")
    name: str | None = Field(default=None, pattern=r"^[A-Za-z0-9._-]{1,80}$")
    max_evaluations: int = Field(default=60, ge=2, le=1000)
    actuators: ActuatorsIn | None = Field(
        default=None, description="Needed for a log of commands, refused for one of the wrench."
    )


class CertifyRunIn(RunIn):
    """Certify given gains (with their groups' values) beside the scenario's baseline on
    held-out conditions: ``sdre-tune certify --server``."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    Q: list[float] = Field(description="12 positive numbers.")
    R: list[float] = Field(description="6 positive numbers.")
    groups: dict[str, dict[str, float]] = Field(
        default_factory=dict, description="Extra parameter groups' values (see /meta)."
    )
    label: str = Field(default="tuned", pattern=r"^[A-Za-z0-9 ._()-]{1,60}$")
    conditions: int = Field(default=100, ge=1, le=MAX_CERTIFY_CONDITIONS)
    seed: int = Field(default=1, ge=0, le=2**32 - 1, description="Seed of the held-out draw.")
    spec: dict[str, float] = Field(
        default_factory=dict, description='Limits, e.g. {"position": 0.03, "yaw": 0.03}.'
    )
    worst_case: int = _worst_case()
    conditions_spec: ConditionsSpec | None = Field(
        default=None, description="How conditions are drawn (default: the robust defaults)."
    )

    @field_validator("Q")
    @classmethod
    def _q(cls, v: list[float]) -> list[float]:
        return list(_weights(v, len(Q_NAMES), "Q") or ())

    @field_validator("R")
    @classmethod
    def _r(cls, v: list[float]) -> list[float]:
        return list(_weights(v, len(R_NAMES), "R") or ())
