"""Tuning studies: a validated spec, an Optuna study on a storage URL, and the trial loop.

Everything a study needs is checked before anything is written (scenarios, sampler, search
space, objective, budget, storage), so bad input never leaves a half-made study behind. A
study's spec is stored with it (``tuner.storage.STUDY_SPEC``); opening an existing study
name resumes it, and refuses a spec that would change what the study means.

Every study first evaluates the paper's gains for its first scenario (an enqueued trial with
user attribute ``tuner.storage.PAPER``), so its improvement over the hand tuning is always on
record.

Parallel runs: several processes may run one study on one storage (``tune --jobs`` and the
service's workers). Every sampler draws a trial's candidate from (the study's seed, the trial
number) and the stored history (``tuner.samplers.TrialSeeded``), so a seeded study run by one
process is reproducible and trials run at once by several processes draw different streams.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import re
import time
import warnings
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any, Literal

import numpy as np
import optuna
import sqlalchemy as sa
from optuna.trial import FrozenTrial, TrialState
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from sim_core import Gains, ModelInputError, Scenario
from tuner import storage as st
from tuner.candidate import CandidateError, groups_of
from tuner.conditions import (
    AdversarialSpec,
    Condition,
    ConditionsError,
    ConditionsSpec,
    plant_of,
)
from tuner.conditions import draw as draw_conditions
from tuner.defaults import DEFAULT_STORAGE
from tuner.loop import LoopSpec
from tuner.missions import build_scenario, check_missions
from tuner.objective import CandidateFailed, ObjectiveSpec, SdreObjective, downsample
from tuner.optuna_adapter import storage_of, study_id
from tuner.optuna_adapter.batched import BatchedRDBStorage, batched_of, use_light_reads
from tuner.optuna_adapter.batched import hold as hold_trial
from tuner.optuna_adapter.pruners import MedianPruner, WilcoxonPruner
from tuner.samplers import (
    FAILED_CONSTRAINT,
    FAILURE_CONSTRAINED,
    SamplerError,
    make_sampler,
    sampler_names,
)
from tuner.space import ROBUST_SPACE, SearchSpace, SearchSpaceError, SearchSpaceSpec
from tuner.starts import StartError, WarmStart, carry, parse_warm, room_for_warm
from tuner.starts import enqueue as enqueue_starts
from tuner.storage import trial_gains
from tuner.validation import one_line

MAX_TRIALS = 100_000
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")


class TunerError(ValueError):
    """A study cannot be made or resumed as asked; the message says why in one line."""


#: The version of a stored spec's meaning, stored with it (``SPEC_VERSION_KEY``). A spec
#: stored without one is of version 1, before the multi-rate sensors: its ``loop.sensors =
#: "typical"`` was the white-noise preset that version 2 calls ``raw`` (``typical`` is now
#: the USBL/DVL/AHRS suite). A stored spec is read in its own version's meaning
#: (:func:`upgraded`), so a study resumed or re-read flies what it was made to fly.
SPEC_VERSION = 2
SPEC_VERSION_KEY = "spec_version"


def upgraded(stored: dict[str, Any]) -> dict[str, Any]:
    """A stored spec (with or without its ``spec_version``) in today's terms, without the
    version key: the mapping ``StudySpec`` validates.

    Raises
    ------
    TunerError
        The spec is of a version this release does not know (written by a newer one).
    """
    data = dict(stored)
    version = data.pop(SPEC_VERSION_KEY, 1)
    known = isinstance(version, int) and not isinstance(version, bool)
    if not (known and 1 <= version <= SPEC_VERSION):
        raise TunerError(
            f"stored spec of version {version!r}: this sdre-tune reads versions 1 to "
            f"{SPEC_VERSION} (a newer release wrote it?)"
        )
    loop = data.get("loop")
    if version < 2 and isinstance(loop, dict) and loop.get("sensors") == "typical":
        data["loop"] = {**loop, "sensors": "raw"}  # version 1's white-noise preset
    return data


def _ui(group: str, unit: str | None = None) -> dict[str, Any]:
    """The JSON schema's hints for forms: the section a setting belongs to (``tune``: what to
    tune; ``search``: how to search; ``robust``: robustness; ``objective``) and its unit."""
    return {"x-group": group, **({"x-unit": unit} if unit else {})}


class StudySpec(BaseModel):
    """What to tune: scenarios, objective, sampler, budget, seed and search space."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(
        description="The study's name: 1-100 letters, digits, '.', '_' or '-', starting with a "
        "letter or digit (a resumed study is found by it).",
        json_schema_extra=_ui("tune"),
    )
    #: Scenario names: the study's missions first, then bundled scenarios (``tuner.missions``).
    #: Left out, the study's missions' names.
    scenarios: list[str] = Field(
        default=[],
        description="Named scenarios every candidate flies (several: the objective is their "
        "mean). Left out with missions given: the missions' names.",
        json_schema_extra=_ui("tune"),
    )
    #: Mission documents (the content of mission files, ``sim_core.mission``) the study flies.
    missions: list[dict[str, Any]] = Field(
        default=[], description="Mission documents the study flies.", json_schema_extra=_ui("tune")
    )
    #: The vehicle every scenario flies: a bundled name or a vehicle document (default: each
    #: scenario's own).
    vehicle: str | dict[str, Any] | None = Field(
        default=None,
        description="The vehicle every scenario flies (default: each scenario's own).",
        json_schema_extra=_ui("tune"),
    )
    sampler: str = Field(
        default="tpe",
        description="Optuna's tpe, cmaes, gp, nsga2, random, qmc, or ours: ga (genetic), hill "
        "(hill climbing from the paper's gains).",
        json_schema_extra=_ui("search"),
    )
    n_trials: int = Field(
        default=100,
        description="Trial budget, the paper's trial 0 included (1 .. 100000).",
        json_schema_extra=_ui("search", "trials"),
    )
    seed: int | None = Field(
        default=None,
        description="Seed of the sampler and of the conditions' draw: the same seed, the same "
        "study (none: a fresh draw).",
        json_schema_extra=_ui("search"),
    )
    objective: ObjectiveSpec = Field(
        default=ObjectiveSpec(),
        description="What a candidate scores.",
        json_schema_extra=_ui("objective"),
    )
    space: SearchSpaceSpec = Field(
        default=SearchSpaceSpec(),
        description="Where the gains are searched, around the paper's (or baseline) gains "
        "(a robust study's defaults: factor 10, scale [0.1, 1000]).",
        json_schema_extra=_ui("search"),
    )
    pruner: Literal["median", "halving", "wilcoxon", "none"] = Field(
        default="median",
        description="Stops hopeless candidates early (scalar objective): median, halving "
        "(successive halving), wilcoxon (over conditions: for robust studies), none.",
        json_schema_extra=_ui("search"),
    )
    duration: float | None = Field(
        default=None,
        description="Horizon of every scenario, overriding their own (1 .. 600 s).",
        json_schema_extra=_ui("tune", "s"),
    )
    population_size: int | None = Field(
        default=None,
        description="Population of the ga, nsga2 and cmaes samplers (default: theirs).",
        json_schema_extra=_ui("search", "candidates"),
    )
    #: The realistic loop every scenario of the study runs in (on top of its own settings).
    loop: LoopSpec | None = Field(
        default=None,
        description="The loop every scenario runs in, on top of its own settings (unset: "
        "the scenario's).",
        json_schema_extra=_ui("tune"),
    )
    #: Robust tuning: evaluate every candidate under K conditions drawn once from the seed.
    conditions: ConditionsSpec | None = Field(
        default=None,
        description="Robust tuning: every candidate flies K conditions (perturbed plants, "
        "currents, noise seeds) drawn once from the seed (unset: nominal).",
        json_schema_extra=_ui("robust"),
    )
    #: Parameter groups tuned with the gains (``tuner.candidate``), in order.
    groups: list[str] = Field(
        default=[],
        description="Parameter groups tuned with the gains (filter, command, a plugin's).",
        json_schema_extra=_ui("tune"),
    )
    #: Another study's best candidates enqueued after the baseline (``tuner.starts``).
    warm_start: str | None = Field(
        default=None,
        description="STUDY[:N]: start from the N best candidates (default 10) of another "
        "study on this storage (another scenario, mission or vehicle allowed: weights carried "
        "relative to each study's baseline). Unset: a cold start.",
        json_schema_extra=_ui("search"),
    )

    @field_validator("warm_start")
    @classmethod
    def _warm_start(cls, v: str | None) -> str | None:
        if v is not None:
            try:
                parse_warm(v)
            except StartError as exc:
                raise ValueError(str(exc)) from None
        return v

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not _NAME.match(v):
            raise ValueError(
                "use 1-100 letters, digits, '.', '_' or '-', starting with a letter or digit"
            )
        return v

    @model_validator(mode="before")
    @classmethod
    def _robust_space(cls, data: Any) -> Any:
        # A robust study's space defaults to the narrower one (``tuner.space.ROBUST_SPACE``):
        # the keys its space leaves out are filled (a key given, even null, is the user's),
        # so the stored spec says the space it searched.
        if isinstance(data, dict) and data.get("conditions") is not None:
            space = data.get("space")
            if space is None:
                space = {}
            if isinstance(space, SearchSpaceSpec):
                space = space.model_dump(include=space.model_fields_set)
            if isinstance(space, dict):
                data = {**data, "space": {**ROBUST_SPACE, **space}}
        return data

    @model_validator(mode="before")
    @classmethod
    def _default_scenarios(cls, data: Any) -> Any:
        # A study of its own missions need not list them again.
        if isinstance(data, dict) and not data.get("scenarios") and data.get("missions"):
            missions = data["missions"]
            if isinstance(missions, list) and all(isinstance(m, dict) for m in missions):
                data = {**data, "scenarios": [m.get("name") for m in missions]}
        return data

    @model_validator(mode="after")
    def _adversarial(self) -> StudySpec:
        adversarial = self.conditions is not None and self.conditions.adversarial is not None
        if adversarial and self.objective.kind != "scalar":
            raise ValueError("adversarial conditions need the scalar objective")
        return self

    @model_validator(mode="after")
    def _scenarios(self) -> StudySpec:
        if self.warm_start is not None and self.warm_start.split(":")[0] == self.name:
            raise ValueError("a study cannot warm-start from itself")
        if not self.scenarios:
            raise ValueError("name at least one scenario or give a mission")
        if len(set(self.scenarios)) != len(self.scenarios):
            raise ValueError("a scenario is named twice")
        try:
            check_missions(self.scenarios, self.missions, self.vehicle)
        except ModelInputError as exc:
            raise ValueError(str(exc)) from None
        return self

    def build_scenario(self, name: str, **overrides: Any) -> Scenario:
        """The study's scenario ``name`` with ``overrides`` (see ``tuner.missions``)."""
        return build_scenario(name, self.missions, self.vehicle, **overrides)

    def build_scenarios(self) -> list[Scenario]:
        """The study's scenarios, in order, with its duration and loop settings applied."""
        overrides = scenario_overrides(self.duration, self.loop)
        return [self.build_scenario(n, **overrides) for n in self.scenarios]

    @field_validator("groups")
    @classmethod
    def _groups(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v):
            raise ValueError("a group is named twice")
        try:
            groups_of(v)
        except CandidateError as exc:
            raise ValueError(str(exc)) from None
        return v

    @field_validator("sampler")
    @classmethod
    def _sampler(cls, v: str) -> str:
        if v not in sampler_names():
            raise ValueError(f"unknown sampler {v!r} (known: {', '.join(sampler_names())})")
        return v

    @field_validator("n_trials")
    @classmethod
    def _trials(cls, v: int) -> int:
        if not 1 <= v <= MAX_TRIALS:
            raise ValueError(f"must be between 1 and {MAX_TRIALS}")
        return v

    @field_validator("duration")
    @classmethod
    def _duration(cls, v: float | None) -> float | None:
        if v is not None and not (math.isfinite(v) and 1.0 <= v <= 600.0):
            raise ValueError("must be between 1 and 600 s")
        return v

    @field_validator("seed")
    @classmethod
    def _seed(cls, v: int | None) -> int | None:
        if v is not None and not 0 <= v < 2**32:
            raise ValueError("must be between 0 and 2**32 - 1")
        return v

    @classmethod
    def parse(cls, data: dict[str, Any]) -> StudySpec:
        """Validate a mapping; TunerError with a one-line message on any problem."""
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise TunerError(one_line(exc, "study")) from None

    @classmethod
    def from_stored(cls, stored: dict[str, Any]) -> StudySpec:
        """The spec of a stored one, read in the meaning of its version (:func:`upgraded`);
        TunerError with a one-line message if it no longer validates."""
        return cls.parse(upgraded(stored))

    def stored(self) -> dict[str, Any]:
        """The spec as it is stored (JSON data with its ``spec_version``)."""
        return {**self.model_dump(mode="json"), SPEC_VERSION_KEY: SPEC_VERSION}

    def identity(self) -> dict[str, Any]:
        """The fields that make a study what it is (a resume must not change them), as
        stored (with the spec's version)."""
        d = self.stored()
        d.pop("n_trials")
        return d


@dataclass
class Tuning:
    """A ready study: the Optuna study, its objective and search space."""

    spec: StudySpec
    study: optuna.Study
    space: SearchSpace
    objective: SdreObjective
    storage_url: str
    #: Called when this process grew an adversarial study's condition set (the service's
    #: worker resets the study's best: trials on the smaller set no longer compare).
    on_grow: Callable[[], None] | None = None

    @property
    def adversarial(self) -> AdversarialSpec | None:
        """The study's adversarial settings (None: its conditions do not grow)."""
        return None if self.spec.conditions is None else self.spec.conditions.adversarial

    def condition_set(self) -> int:
        """How many conditions the study's set holds now (the drawn and the found ones), as
        stored (another process may have grown it)."""
        assert self.spec.conditions is not None
        return self.spec.conditions.k + len(added_conditions(self.study))

    def grow(self, number: int) -> None:
        """Before trial ``number`` of an adversarial study: run the search it is due for
        (the trial numbered ``every`` times the search's number runs it, once), then fly
        every condition found so far (``tuner.adversary``)."""
        adv = self.adversarial
        assert adv is not None and self.spec.conditions is not None
        added = added_conditions(self.study)
        due = adv.searches_due(number)
        # (Not in the last two trials: the best must be flown again on the grown set and
        # beaten or not by a trial after it, or the search was for nothing.)
        room = number < self.spec.n_trials - 2
        if len(added) == due - 1 and number == due * adv.every and room:
            self._search(due, number)
            added = added_conditions(self.study)
        have = len(self.objective.conditions) - self.spec.conditions.k
        if len(added) > have:
            self.objective.add_conditions(
                [Condition.from_json(d["condition"]) for d in added[have:]]
            )

    def _search(self, r: int, number: int) -> None:
        """Search ``r``: the worst condition for the current best, stored with the study; the
        best is enqueued again, to be scored on the grown set."""
        from tuner.adversary import search

        adv, cspec = self.adversarial, self.spec.conditions
        assert adv is not None and cspec is not None
        best = chosen_trial(self.study) or self.paper_trial()
        if best is None:
            return  # nothing has run yet (the baseline lost): the next search will
        scenario = self.objective.scenarios[0]
        vehicle = None
        if cspec.plants == "identified":
            from sim_core.vehicle import load_params

            p = plant_of(scenario)
            vehicle = load_params(p) if isinstance(p, str) else p
        found = search(
            scenario,
            st.trial_candidate(best),
            cspec,
            adv.budget,
            [self.spec.seed or 0, r],
            self.objective.condition_score,
            vehicle,
        )
        self.study.set_user_attr(
            f"{st.ADDED_CONDITION_PREFIX}{r}",
            {**found.to_json(), "trial": number, "against": best.number},
        )
        self.study.enqueue_trial(
            best.params, user_attrs={st.START: {"kind": "re-score", "trial": best.number}}
        )
        if self.on_grow is not None:
            self.on_grow()

    @property
    def n_objectives(self) -> int:
        """1 or 2."""
        return self.spec.objective.n_objectives

    @property
    def reads_history(self) -> bool:
        """Whether running a trial reads the study's earlier trials: every sampler but
        ``random`` learns from them, and the halving and Wilcoxon pruners rank them (the
        median pruner reads the batched storage's step index instead). When not, a worker
        on the batched storage need not keep its finished trials in memory
        (``tuner.optuna_adapter.batched.release``)."""
        return self.spec.sampler != "random" or self.spec.pruner not in ("median", "none")

    def finished_trials(self) -> list[FrozenTrial]:
        """Trials that are complete, pruned or failed (they count against the budget)."""
        return st.finished(self.study.get_trials(deepcopy=False))

    def remaining(self) -> int:
        """Trials left in the budget."""
        return max(0, self.spec.n_trials - len(self.finished_trials()))

    def paper_trial(self) -> FrozenTrial | None:
        """The enqueued trial with the paper's gains, once it has completed."""
        return st.paper_trial(self.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))

    def _store_if_best(
        self, trial: optuna.Trial, values: tuple[float, ...], ev: Any, paper: bool
    ) -> None:
        if self.n_objectives != 1:
            return
        backend = batched_of(self.study)
        if backend is not None:
            # Optuna's best_value sorts every value of the study (49 % of a worker's time at
            # 30,000 trials); the storage's incremental index knows the best of those read
            # (at this trial's ask).
            best = backend.known_best(study_id(self.study))
        else:
            try:
                best = self.study.best_value
            except ValueError:
                best = math.inf
        # Two processes may both store a trajectory for what each saw as a new best: harmless,
        # each stays with its own trial.
        if values[0] < best or paper:
            trial.set_user_attr(
                st.TRAJECTORY, {name: downsample(r) for name, r in ev.results.items()}
            )

    def objective_fn(self, trial: optuna.Trial) -> float | tuple[float, ...]:
        """The function handed to ``study.optimize``."""
        hold_trial(self.study, trial)  # its writes go to the database with its final state
        # Read once, before the trial's own attributes (``user_attrs`` deep-copies them all).
        paper = bool(trial.user_attrs.get(st.PAPER))
        if self.adversarial is not None and not paper:
            self.grow(trial.number)
        candidate = self.space.suggest(trial)
        trial.set_user_attr(st.Q, list(candidate.gains.q))
        trial.set_user_attr(st.R, list(candidate.gains.r))
        if candidate.groups:
            trial.set_user_attr(st.GROUPS, candidate.groups_json())
        prune = self.n_objectives == 1 and self.spec.pruner != "none"

        def report(value: float, step: int) -> bool:
            trial.report(value, step)
            return not paper and trial.should_prune()  # the baseline is never pruned

        order = None
        if self.objective.conditions:
            # A fresh order per trial, so a pruner sees the conditions in no fixed sequence.
            order = list(
                np.random.default_rng([trial.number, 0xC0DE]).permutation(
                    len(self.objective.conditions)
                )
            )
        ev = self.objective.evaluate(candidate, report if prune else None, order)
        if self.objective.conditions:
            trial.set_user_attr(st.CONDITION_RUNS, round(ev.condition_runs, 3))
        if self.adversarial is not None:
            trial.set_user_attr(st.CONDITION_SET, len(self.objective.conditions))
        if self.spec.sampler in FAILURE_CONSTRAINED:
            trial.set_constraint(FAILED_CONSTRAINT, 1.0 if ev.failed else 0.0)
        if ev.pruned:
            raise optuna.TrialPruned()
        if ev.failure is not None or ev.values is None:
            reason = ev.failure or "no value"
            trial.set_user_attr(st.FAILURE, reason)
            if self.spec.objective.failure_value is not None:
                return self.spec.objective.failure_value  # complete, but scored as failed
            raise CandidateFailed(reason)
        trial.set_user_attr(st.METRICS, _compact(ev.metrics))
        trial.set_user_attr(st.NORMALIZED, ev.normalized)
        self._store_if_best(trial, ev.values, ev, paper)
        return ev.values[0] if self.n_objectives == 1 else ev.values


def _compact(metrics: dict[str, dict[str, Any]]) -> dict[str, Any]:
    keep = (
        "max_error",
        "max_error_pct",
        "iae_position",
        "energy",
        "peak_tau",
        "saturated_fraction",
        "saturation_counts",
        "thrusters",
        "tau_variation",
        "tau_applied_variation",
        "window",
    )
    robust = ("conditions", "worst_condition", "aggregate")
    return {s: {k: m[k] for k in (*keep, *robust) if k in m} for s, m in metrics.items()}


def _pruner(name: str) -> optuna.pruners.BasePruner:
    if name == "median":
        # Optuna's, reading only new trials when the storage is batched.
        return MedianPruner(n_startup_trials=10, n_warmup_steps=0)
    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    if name == "wilcoxon":
        # An adversarial study's set grows: a trial then has condition steps its best lacks,
        # which the pruner leaves out (as it should) with a warning per trial.
        warnings.filterwarnings(
            "ignore", message="WilcoxonPruner finds steps existing", category=UserWarning
        )
        # Each condition's value is one step: a candidate stops once it is significantly
        # worse than the best on the conditions seen so far (p < 0.1).
        return WilcoxonPruner(p_threshold=0.1, n_startup_steps=4)
    return optuna.pruners.NopPruner()


def open_storage(url: str) -> optuna.storages.BaseStorage:
    """Optuna's RDB storage on ``url``; TunerError with one line if it cannot be opened."""
    if not isinstance(url, str) or not url.strip():
        raise TunerError("storage URL is empty")
    try:
        # Batched: a trial's parameters and attributes are written in one transaction.
        storage = BatchedRDBStorage(backend=st.rdb_storage(url))
    except Exception as exc:  # SQLAlchemy raises many kinds; all mean "cannot open it"
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise TunerError(f"cannot open storage {url!r}: {msg}") from None
    # Only an optimization: two processes creating it at once on PostgreSQL can collide (the
    # other one's index stands), a read-only database cannot take it.
    with contextlib.suppress(sa.exc.SQLAlchemyError):
        st.index_trials(storage.engine)
    return storage


@dataclass(frozen=True)
class Prepared:
    """What a valid spec resolves to: its scenarios, search space, sampler and, for a robust
    study, its conditions (drawn from the seed; a study that exists keeps its stored ones)."""

    scenarios: list[Scenario]
    space: SearchSpace
    sampler: optuna.samplers.BaseSampler
    conditions: list[Condition] | None = None
    #: The candidates carried from the study's warm start, if it has one (``resolve_starts``).
    warm: WarmStart | None = None


def prepare(spec: StudySpec) -> Prepared:
    """Resolve and check everything in ``spec`` that is not the storage; nothing is written.

    Raises
    ------
    TunerError
        Bad space, sampler or scenario override.
    """
    try:
        scenarios = spec.build_scenarios()
        space = SearchSpace.build(scenarios[0].paper_gains, spec.space, groups_of(spec.groups))
        sampler = make_sampler(
            spec.sampler,
            seed=spec.seed,
            n_objectives=spec.objective.n_objectives,
            population_size=spec.population_size,
        )
    except (ModelInputError, SearchSpaceError, SamplerError, CandidateError) as exc:
        raise TunerError(str(exc)) from None
    conds = None
    if spec.conditions is not None:
        # Without a seed the draw is random, once: the study stores what it drew.
        seed = spec.seed if spec.seed is not None else int(np.random.default_rng().integers(2**32))
        try:
            conds = draw_conditions(spec.conditions, seed, vehicle=plant_of(scenarios[0]))
        except (ConditionsError, ModelInputError) as exc:
            raise TunerError(f"conditions: {exc}") from None
    return Prepared(scenarios, space, sampler, conds)


def resolve_starts(
    spec: StudySpec, storage: optuna.storages.BaseStorage, prepared: Prepared
) -> Prepared:
    """``prepared`` with its warm start resolved on ``storage``: the carried set the study
    stored (it exists), else the source's best carried now; CMA-ES gets them as its prior.

    Raises
    ------
    TunerError
        The warm start cannot be made (no such source, N beyond the budget, candidates
        outside the space: ``tuner.starts.carry``).
    """
    if spec.warm_start is None:
        return prepared
    try:
        sid = storage.get_study_id_from_name(spec.name)
        raw = storage.get_study_user_attrs(sid).get(st.STUDY_WARM_START)
    except KeyError:
        raw = None
    try:
        if raw is not None:
            warm = WarmStart.from_json(raw)
        else:
            source, base = _warm_source(storage, spec.warm_start)
            room = room_for_warm(prepared, spec.n_trials)
            warm = carry(source, base, spec.warm_start, prepared, room)
    except StartError as exc:
        raise TunerError(str(exc)) from None
    sampler = prepared.sampler
    if spec.sampler == "cmaes" and warm.trials:
        sampler = make_sampler(
            spec.sampler,
            seed=spec.seed,
            n_objectives=spec.objective.n_objectives,
            population_size=spec.population_size,
            source_trials=warm.prior(prepared.space),
        )
    return dataclasses.replace(prepared, warm=warm, sampler=sampler)


def _warm_source(storage: optuna.storages.BaseStorage, text: str) -> tuple[optuna.Study, Gains]:
    """The study a warm start names, and its baseline's gains (its first scenario's)."""
    name, _ = parse_warm(text)
    try:
        source = optuna.load_study(study_name=name, storage=storage)
    except KeyError:
        raise StartError(f"warm start: no study named {name!r} in this storage") from None
    raw = source.user_attrs.get(st.STUDY_SPEC)
    try:
        if raw is None:
            raise TunerError("it has no sdre-tune spec")
        src = StudySpec.from_stored({**json.loads(raw), "n_trials": 1})
        return source, src.build_scenarios()[0].paper_gains
    except (TunerError, ModelInputError, ValueError) as exc:
        raise StartError(f"warm start: cannot read study {name!r}: {exc}") from None


def scenario_overrides(duration: float | None, loop: LoopSpec | None) -> dict[str, Any]:
    """The scenario overrides of a study's (or a run's) duration and loop settings."""
    out: dict[str, Any] = {"duration": duration} if duration is not None else {}
    if loop is not None:
        out.update(loop.overrides())
    return out


def create_study(
    spec: StudySpec,
    storage: optuna.storages.BaseStorage,
    prepared: Prepared,
    *,
    new: bool = False,
) -> optuna.Study:
    """Create the Optuna study of ``spec`` (or load the one of that name) on ``storage``.

    The spec goes into the study's user attributes and the paper's gains are enqueued as the
    first trial; no simulation runs here, so the service can call it inside a request.
    ``new`` refuses an existing study (``optuna.exceptions.DuplicatedStudyError``).

    Raises
    ------
    TunerError
        A study of that name exists with other settings.
    """
    existing = {s.study_name: s for s in storage.get_all_studies()}
    if spec.name in existing:
        stored = existing[spec.name].user_attrs.get(st.STUDY_SPEC)
        if stored is not None and _identity(stored, spec.n_trials) != spec.identity():
            raise TunerError(
                f"study {spec.name!r} exists with other settings; resume it with the same "
                "scenarios, sampler, seed, objective and space, or choose another --study name"
            )
    directions: list[optuna.study.StudyDirection] = [
        optuna.study.StudyDirection.MINIMIZE
    ] * spec.objective.n_objectives
    study = optuna.create_study(
        storage=storage,
        study_name=spec.name,
        sampler=prepared.sampler,
        pruner=_pruner(spec.pruner),
        directions=directions,
        load_if_exists=not new,
    )
    if st.STUDY_SPEC not in study.user_attrs:
        study.set_user_attr(st.STUDY_SPEC, json.dumps(spec.identity()))
        study.set_user_attr(st.STUDY_N_TRIALS, spec.n_trials)
    if prepared.warm is not None and st.STUDY_WARM_START not in study.user_attrs:
        study.set_user_attr(st.STUDY_WARM_START, prepared.warm.to_json())
    if prepared.conditions is not None and st.STUDY_CONDITIONS not in study.user_attrs:
        study.set_user_attr(st.STUDY_CONDITIONS, [c.to_json() for c in prepared.conditions])
    if spec.n_trials != study.user_attrs.get(st.STUDY_N_TRIALS):
        study.set_user_attr(st.STUDY_N_TRIALS, spec.n_trials)  # a resume may extend the budget
    # Asked of the storage itself, not the study's cache (which would keep every trial).
    if not st.has_paper_trial(storage, study_id(study)):
        # A new study: its baseline, then its starts (``tuner.starts``).
        enqueue_paper(study, prepared)
        enqueue_starts(study, prepared, prepared.warm, spec.n_trials)
    return study


def _identity(stored: str, n_trials: int) -> dict[str, Any] | None:
    """A stored spec's identity in today's terms (fields added since get their defaults, an
    old version read in its meaning)."""
    try:
        return StudySpec.from_stored({**json.loads(stored), "n_trials": n_trials}).identity()
    except (ValueError, TypeError):
        return None


def enqueue_paper(study: optuna.Study, prepared: Prepared) -> None:
    """Enqueue the paper's gains of the study's first scenario (user attribute ``PAPER``)."""
    params = prepared.space.params_for(prepared.scenarios[0].paper_gains)
    study.enqueue_trial(params, user_attrs={st.PAPER: True})


def open_tuning(
    spec: StudySpec,
    storage_url: str = DEFAULT_STORAGE,
    *,
    engine: str = "fast",
    storage: optuna.storages.BaseStorage | None = None,
) -> Tuning:
    """Validate everything, then create the study or resume the one of that name.

    ``storage`` reuses an open storage on ``storage_url`` (the service's workers do).
    Several processes may run the study at once (``tune --jobs``, the service's workers)
    with no reseed: every sampler draws each trial from (seed, trial number), see
    ``tuner.samplers.TrialSeeded``.

    Raises
    ------
    TunerError
        Bad space, sampler, scenario override, storage, or a resume that changes the spec.
    """
    prepared = prepare(spec)
    if storage is None:
        storage = open_storage(storage_url)
    prepared = resolve_starts(spec, storage, prepared)
    stored = stored_conditions(storage, spec.name)
    if stored is not None:
        prepared = dataclasses.replace(prepared, conditions=stored)
    # The paper's runs (the normalizers) come before anything is written: if the paper's
    # gains fail on a scenario, no half-made study is left behind.
    aggregation = (
        (spec.conditions.aggregate, spec.conditions.alpha) if spec.conditions else ("mean", 1.0)
    )
    adversarial = spec.conditions.adversarial if spec.conditions else None
    objective = SdreObjective(
        prepared.scenarios,
        spec.objective,
        engine=engine,
        conditions=prepared.conditions,
        aggregation=aggregation,
        extra_conditions=adversarial.max_added if adversarial else 0,
    )
    study = create_study(spec, storage, prepared)
    use_light_reads(study)
    return Tuning(spec, study, prepared.space, objective, storage_url)


def added_conditions(study: optuna.Study) -> list[dict[str, Any]]:
    """An adversarial study's found conditions, in the order found (``Found.to_json`` with
    the trial that searched and the trial searched against); [] for any other study. Read
    from the storage, not the study's cache: another process may have added one."""
    return st.added_conditions_of(storage_of(study).get_study_user_attrs(study_id(study)))


def stored_conditions(storage: optuna.storages.BaseStorage, name: str) -> list[Condition] | None:
    """The conditions a study of that name stored, or None (no such study, or not robust)."""
    try:
        sid = storage.get_study_id_from_name(name)
    except KeyError:
        return None
    raw = storage.get_study_user_attrs(sid).get(st.STUDY_CONDITIONS)
    return None if raw is None else [Condition.from_json(c) for c in raw]


def run_tuning(
    tuning: Tuning,
    *,
    n_jobs: int = 1,
    callbacks: list[Callable[[optuna.Study, FrozenTrial], None]] | None = None,
) -> None:
    """Run the trials left in the budget; failed candidates are recorded, never fatal.

    ``n_jobs`` > 1 runs that many worker processes on the study's storage (the samplers keep
    their state there, so the workers cooperate). Processes rather than Optuna's threads:
    measured, two threads on one SQLite study sometimes told the same trial twice ("Cannot
    tell a COMPLETE trial"), and the simulations need cores, not a shared interpreter.
    Callbacks then run in this process, once per trial the workers finish. The workers claim
    each trial from one shared count of the trials left before they start it, so a study
    asked for N trials runs N (measured before the claim: 11 of 10 in one run of two, both
    workers having started a trial when 9 were done).
    """
    if tuning.remaining() == 0:
        return
    if n_jobs <= 1:
        _optimize(tuning, callbacks or [])
        return
    # Enqueued (waiting) trials run here first: with SQLite, Optuna cannot stop two processes
    # from popping the same waiting trial (measured: "Cannot tell a COMPLETE trial" in CI;
    # optuna/optuna#4621), so the workers must only ever ask for new trials.
    waiting = tuning.study.get_trials(deepcopy=False, states=(TrialState.WAITING,))
    if waiting:
        _optimize(tuning, callbacks or [], n_trials=len(waiting))
        if tuning.remaining() == 0:
            return
    seen = {t.number for t in tuning.finished_trials()}
    context = get_context("spawn")
    left = context.Value("i", tuning.remaining())
    with ProcessPoolExecutor(
        max_workers=n_jobs, mp_context=context, initializer=_share_budget, initargs=(left,)
    ) as pool:
        futures = [
            pool.submit(
                _worker,
                tuning.spec.model_dump(mode="json"),
                tuning.storage_url,
                tuning.objective.engine,
            )
            for _ in range(n_jobs)
        ]
        while True:
            done = all(f.done() for f in futures)
            for t in tuning.finished_trials():
                if t.number not in seen:
                    seen.add(t.number)
                    for cb in callbacks or []:
                        cb(tuning.study, t)
            if done:
                break
            time.sleep(0.5)
        for f in futures:
            f.result()  # re-raise a worker's unexpected error here


def _optimize(
    tuning: Tuning,
    callbacks: list[Callable[[optuna.Study, FrozenTrial], None]],
    n_trials: int | None = None,
) -> None:
    cbs: list[Callable[[optuna.Study, FrozenTrial], None]] = [
        # Every trial started counts (running ones too), but not the enqueued ones waiting.
        optuna.study.MaxTrialsCallback(
            tuning.spec.n_trials,
            states=(TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL, TrialState.RUNNING),
        ),
        *callbacks,
    ]
    tuning.study.optimize(
        tuning.objective_fn,
        n_trials=tuning.remaining() if n_trials is None else min(n_trials, tuning.remaining()),
        catch=(CandidateFailed,),
        callbacks=cbs,
        gc_after_trial=False,
    )


#: In a worker process of ``run_tuning``: the count of trials left, shared by the workers.
_BUDGET: Any = None


def _share_budget(left: Any) -> None:
    """A worker process's initializer: keep the shared count of trials left."""
    global _BUDGET
    _BUDGET = left


def _claim() -> bool:
    """Take one trial from the shared count; False when none is left."""
    with _BUDGET.get_lock():
        if _BUDGET.value <= 0:
            return False
        _BUDGET.value -= 1
        return True


def _worker(spec: dict[str, Any], storage_url: str, engine: str) -> None:
    """One worker process of ``run_tuning``: resume the study and run the trials it claims."""
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    tuning = open_tuning(StudySpec.parse(spec), storage_url, engine=engine)
    while _claim():
        _optimize(tuning, [], n_trials=1)


def best_of(study: optuna.Study) -> list[FrozenTrial]:
    """The best trial (single objective) or the Pareto front, among candidates that ran.

    A candidate scored with the objective's ``failure_value`` is complete for Optuna and
    could be its "best" when nothing else ran; it is never ours.
    """
    try:
        front = list(study.best_trials)
    except ValueError:
        return []
    grown = any(k.startswith(st.ADDED_CONDITION_PREFIX) for k in study.user_attrs)
    if not grown and not any(st.is_failure(t) for t in front):
        return front
    ran = st.completed_candidates(study)
    if grown:
        # An adversarial study's values compare only on one set: its best is among the
        # trials that flew the largest (the re-scored best of the set before among them).
        largest = max((t.user_attrs.get(st.CONDITION_SET, 0) for t in ran), default=0)
        ran = [t for t in ran if t.user_attrs.get(st.CONDITION_SET, 0) == largest]
    return [min(ran, key=lambda t: t.values[0])] if ran else []


def chosen_trial(study: optuna.Study) -> FrozenTrial | None:
    """The trial whose gains a study hands out: its best, or, multi-objective, the member of
    the Pareto front with the smallest tracking error (the first objective). None until a
    candidate has completed."""
    front = best_of(study)
    return min(front, key=lambda t: t.values[0]) if front else None


def best_trials(tuning: Tuning) -> list[FrozenTrial]:
    """``best_of`` the tuning's study."""
    return best_of(tuning.study)


__all__ = [
    "DEFAULT_STORAGE",
    "MAX_TRIALS",
    "SPEC_VERSION",
    "Prepared",
    "StudySpec",
    "TunerError",
    "Tuning",
    "added_conditions",
    "best_of",
    "best_trials",
    "chosen_trial",
    "create_study",
    "enqueue_paper",
    "open_storage",
    "open_tuning",
    "prepare",
    "resolve_starts",
    "run_tuning",
    "scenario_overrides",
    "stored_conditions",
    "trial_gains",
    "upgraded",
]
