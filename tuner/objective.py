"""What a candidate's weights are worth: simulate it on the study's scenarios and score it.

Every term is normalized by the same term for the paper's gains on that scenario, so 1.0 means
"as good as the hand tuning" and the weights of the terms are comparable:

- ``error``: the largest of the x, y, z steady-state errors (the quantity of Tables 1-2),
  over the paper's (floored at 1 mm, since the paper's station case reaches ~0);
- ``attitude``: the largest of the roll, pitch, yaw steady-state errors over the paper's
  (floored at 0.01 rad), so that position is not bought with a vehicle that leans or turns;
- ``iae``: integral of the absolute position error over the whole run;
- ``energy``: integral of tau^T tau;
- ``peak``: the largest peak |tau_i| / tau_max_i over the six axes;
- ``saturation``: share of steps whose command exceeded a thruster limit (not normalized);
- ``variation``: how fast the sent command moves, the largest over the six axes of its total
  variation per second over the thruster limit (``tau_variation / tau_max``): chattering
  between the limits under sensor noise shows here (weight 0 by default);
- ``applied_variation``: the same of the applied tau, after delay and thruster lag.

The scalar objective is the weighted sum averaged over scenarios. The defaults put the error
first and charge energy and peak effort so that, on the limits-off spiral, the winner is not
an absurdly stiff controller. The multi-objective form returns (tracking error, energy), both
averaged over scenarios, for a Pareto front; its tracking error is the larger of the error and
attitude terms.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from sim_core import Gains, Scenario, SimulationResult, Vehicle, simulate
from sim_core.metrics import compute_metrics
from sim_core.names import AXES, POSITION_AXES
from sim_core.simulate import simulate_conditions, truncated
from tuner.candidate import Candidate, as_candidate
from tuner.conditions import Condition, aggregate

#: Floors of the paper's errors used for normalization, m and rad.
ERROR_FLOOR = 1e-3
ATTITUDE_FLOOR = 1e-2
#: Floor of the paper's command variation (per second, over the limit) for normalization.
VARIATION_FLOOR = 1e-3

#: Full Riccati solves a candidate may need before it counts as too stiff (see
#: ``sim_core.simulate``); measured: paper-like gains need 1-2 per 60 s run, candidates whose
#: closed loop outruns the 10 ms control period need one at nearly every step (8 s per run).
MAX_FALLBACKS = 100

#: Objective added per unit of normalized peak above ``ObjectiveSpec.peak_cap``: large
#: enough that no error gain pays for exceeding the cap (errors are O(1) after normalizing).
PEAK_PENALTY = 20.0

#: Where in its horizon a robust trial's condition group pauses for the pruner (a fraction).
#: Measured on the 300-trial robust hill study of the README (``spiral-path-real``, K = 16,
#: 2 workers): pausing half way took it from 234 s to 195 s, a quarter of the way to 143 s,
#: and its best value was 1.89 and 1.81 against 1.89 with no pause; the run so far already
#: ranks candidates as the whole run does (``partial_terms``). An eighth of the way, measured
#: on 2026-12-21 against a quarter (300 trials, K = 16, 2 workers, through the service): the
#: robust TPE study of ``spiral-path-nav`` (Q, R, filter, command) 203 s -> 113 s, best 0.586
#: -> 0.590; the robust hill study of ``spiral-path-real`` 134 s -> 118 s, best 2.23 -> 2.09.
#: A pruned trial's cost is its first group's flight to the pause: 92 % of that nav study's
#: trials were pruned, mostly there.
CONDITION_CHECKPOINT = 0.125

#: Sample rate of the trajectories stored with the best trials, Hz.
TRAJECTORY_HZ = 2.0


def _weight(default: float, term: str) -> Any:
    """A weight's field: its default and what it weighs (the schema's help; unit: a factor)."""
    return Field(
        default=default, description=f"Weight of {term} (>= 0).", json_schema_extra={"x-unit": "x"}
    )


class ObjectiveWeights(BaseModel):
    """Weights of the normalized terms of the scalar objective."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    error: float = _weight(1.0, "the max position error in the window, over the paper's")
    attitude: float = _weight(
        0.5, "the max attitude error in the window, over the paper's (0.01 rad floor)"
    )
    iae: float = _weight(0.1, "the integral of the absolute position error, over the paper's")
    energy: float = _weight(0.1, "the control energy (integral of tau^T tau), over the paper's")
    peak: float = _weight(0.1, "the peak |tau| over the thruster limit")
    saturation: float = _weight(0.1, "the share of steps with the command past a limit")
    variation: float = _weight(
        0.0, "the total variation per second of the command sent, over the paper's"
    )
    applied_variation: float = _weight(
        0.0, "the total variation per second of the force applied, over the paper's"
    )

    @field_validator("*")
    @classmethod
    def _non_negative(cls, v: float) -> float:
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError("must be a finite number >= 0")
        return v


class ObjectiveSpec(BaseModel):
    """Kind of objective and its weights; ``checkpoints`` per scenario for pruning."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["scalar", "multi"] = Field(
        default="scalar",
        description="scalar: the weighted sum of the normalized terms; multi: (tracking error, "
        "energy), a Pareto front.",
    )
    weights: ObjectiveWeights = Field(
        default=ObjectiveWeights(), description="Weights of the scalar objective's terms."
    )
    checkpoints: int = Field(
        default=3,
        description="Intermediate values per scenario that the pruner sees (1 .. 20).",
    )
    #: Largest peak effort allowed, as a multiple of the paper's peak on the same scenario;
    #: above it a candidate pays ``PEAK_PENALTY`` per unit of excess (a soft constraint that
    #: every sampler understands, where Optuna's constraints reach only some of them).
    peak_cap: float | None = Field(
        default=None,
        description="Largest peak effort allowed, a multiple of the paper's on each scenario "
        "(0.1 .. 1e6; above it a penalty; unset: none).",
        json_schema_extra={"x-unit": "x"},
    )
    #: Scalar objective only: the value a diverging (or Riccati-failing) candidate scores, so
    #: that samplers which leave failed trials out of their model (TPE among them) learn to
    #: steer away from where candidates fail. None: a failed trial, with no value. Either
    #: way the failure and its reason are recorded on the trial.
    failure_value: float | None = Field(
        default=None,
        description="The value a diverging candidate scores, scalar objective (10 .. 1e12; "
        "unset: a failed trial with no value).",
    )

    @field_validator("failure_value")
    @classmethod
    def _failure_value(cls, v: float | None) -> float | None:
        if v is not None and not (math.isfinite(v) and 10.0 <= v <= 1e12):
            raise ValueError("must be between 10 and 1e12 (worse than any candidate that runs)")
        return v

    @model_validator(mode="after")
    def _failure_value_scalar(self) -> ObjectiveSpec:
        if self.failure_value is not None and self.kind != "scalar":
            raise ValueError("failure_value applies to the scalar objective only")
        return self

    @field_validator("peak_cap")
    @classmethod
    def _peak_cap(cls, v: float | None) -> float | None:
        if v is not None and not (math.isfinite(v) and 0.1 <= v <= 1e6):
            raise ValueError("must be between 0.1 and 1e6 (a multiple of the paper's peak)")
        return v

    @field_validator("checkpoints")
    @classmethod
    def _checkpoints(cls, v: int) -> int:
        if not 0 <= v <= 20:
            raise ValueError("must be between 0 and 20")
        return v

    @property
    def n_objectives(self) -> int:
        """1 for the scalar objective, 2 for (error, energy)."""
        return 1 if self.kind == "scalar" else 2


class CandidateFailed(Exception):  # noqa: N818  (a trial outcome, not a program error)
    """A candidate diverged (or its Riccati equation failed) on some scenario."""


@dataclass(frozen=True)
class Terms:
    """The raw figures of one run that the objective normalizes."""

    error: float
    attitude: float
    iae: float
    energy: float
    peak: float
    saturation: float
    variation: float = 0.0
    applied_variation: float = 0.0

    @classmethod
    def of(cls, res: SimulationResult, tau_max: NDArray[np.float64]) -> Terms:
        """Terms of a finished run."""
        m = res.metrics
        return cls(
            error=max(m.max_error[a] for a in POSITION_AXES),
            attitude=max(m.max_error[a] for a in AXES[3:]),
            iae=m.iae_position,
            energy=m.energy,
            peak=float(np.max(np.array(m.peak_tau) / tau_max)),
            saturation=m.saturated_fraction,
            variation=float(np.max(np.array(m.tau_variation) / tau_max)),
            applied_variation=float(np.max(np.array(m.tau_applied_variation) / tau_max)),
        )


def partial_terms(res: SimulationResult, vehicle: Vehicle) -> Terms:
    """``Terms`` of a run paused before its end, for pruning: the errors over the second
    half of what it has flown (or from the steady window's start, when the pause is inside
    the window), everything else over all of it.

    The steady window is the horizon's second half, which an early pause has not reached.
    Measured on 35 candidates of a robust hill study on ``spiral-path-real`` (8 conditions
    each): the mean of these values at 15 s ranks the candidates as their final values do
    with a Spearman correlation of 0.94 (0.96 at 30 s, 0.99 at 45 s).
    """
    sc = res.scenario
    t_end = float(res.t[-1])
    window = (min(sc.steady_window[0], 0.5 * t_end), t_end)
    m = compute_metrics(
        res.t,
        res.x,
        res.z,
        res.tau,
        res.tau_cmd,
        dt=sc.dt,
        window=window,
        tau_max=vehicle.tau_max,
        size=vehicle.params.size,
        saturation=sc.saturation,
    )
    return Terms.of(replace(res, metrics=m), vehicle.tau_max)


def _partial_iae(x: NDArray[np.float64], z: NDArray[np.float64], dt: float) -> float:
    n = x.shape[0] - 1
    return float(np.sum(np.abs(z[:n, 0:6:2] - x[:n, 0:6:2])) * dt)


@dataclass
class Baseline:
    """The paper's gains on one scenario: the normalizers and the pruning references."""

    scenario: Scenario
    terms: Terms
    checkpoint_times: list[float]
    checkpoint_iae: list[float]
    result: SimulationResult

    @classmethod
    def of(cls, scenario: Scenario, n_checkpoints: int, engine: str) -> Baseline:
        """Simulate the scenario's paper gains once."""
        vehicle = Vehicle.load(scenario.vehicle)
        times = [scenario.duration * (i + 1) / (n_checkpoints + 1) for i in range(n_checkpoints)]
        times = [round(t / scenario.dt) * scenario.dt for t in times]
        iaes: list[float] = []

        def record(t: float, x: NDArray[np.float64], tau: NDArray[np.float64]) -> bool:
            z = scenario.reference_trajectory(np.arange(x.shape[0], dtype=np.float64) * scenario.dt)
            iaes.append(_partial_iae(x, z, scenario.dt))
            return True

        res = simulate(
            scenario, vehicle=vehicle, engine=engine, checkpoints=times, on_checkpoint=record
        )
        if res.diverged:
            raise CandidateFailed(f"the paper's gains diverge on {scenario.name}: {res.reason}")
        return cls(scenario, Terms.of(res, vehicle.tau_max), times, iaes, res)


@dataclass
class Evaluation:
    """Outcome of one candidate: value(s), per-scenario metrics, failure, trajectories."""

    values: tuple[float, ...] | None
    metrics: dict[str, dict[str, Any]] = field(default_factory=dict)
    normalized: dict[str, dict[str, float]] = field(default_factory=dict)
    failure: str | None = None
    pruned: bool = False
    results: dict[str, SimulationResult] = field(default_factory=dict)
    #: Condition runs flown (a robust trial's work, in whole horizons: a condition stopped
    #: half way counts one half).
    condition_runs: float = 0.0

    @property
    def failed(self) -> bool:
        """The candidate ran and failed (diverged, too stiff, no value); pruned is not failed."""
        return not self.pruned and (self.failure is not None or self.values is None)


def _condition_figures(res: SimulationResult, value: float) -> dict[str, float]:
    m = res.metrics
    return {
        "position": max(m.max_error[a] for a in POSITION_AXES),
        "yaw": m.max_error["psi"],
        "variation": max(m.tau_variation[:3]),
        "applied_variation": max(m.tau_applied_variation[:3]),
        "value": value,
    }


def downsample(res: SimulationResult, hz: float = TRAJECTORY_HZ) -> dict[str, Any]:
    """A compact trajectory (positions/angles, their references, tau) for run histories."""
    step = max(1, round(1.0 / (hz * res.scenario.dt)))
    idx = np.arange(0, res.t.size, step)

    def rnd(a: NDArray[np.float64]) -> list[Any]:
        return np.round(a, 6).tolist()  # type: ignore[no-any-return]

    return {
        "t": rnd(res.t[idx]),
        "eta": rnd(res.x[idx][:, 0::2]),
        "eta_ref": rnd(res.z[idx][:, 0::2]),
        "tau": rnd(res.tau[idx]),
        "tau_max": list(Vehicle.load(res.scenario.vehicle).params.tau_max),
    }


class SdreObjective:
    """Evaluates candidates on a list of scenarios against the paper's gains.

    Parameters
    ----------
    scenarios : sequence of Scenario
    spec : ObjectiveSpec
    engine : {"fast", "reference"}
    """

    def __init__(
        self,
        scenarios: Sequence[Scenario],
        spec: ObjectiveSpec | None = None,
        engine: str = "fast",
        conditions: Sequence[Condition] | None = None,
        aggregation: tuple[str, float] = ("cvar", 0.2),
        extra_conditions: int = 0,
    ) -> None:
        if not scenarios:
            raise ValueError("an objective needs at least one scenario")
        self.scenarios = list(scenarios)
        self.spec = spec or ObjectiveSpec()
        self.engine = engine
        self.conditions = list(conditions or [])
        self.aggregation = aggregation
        #: A condition's steps are numbered per scenario in strides of K plus the conditions
        #: the set may grow by (``extra_conditions``: an adversarial study's), so that a step
        #: means one condition in every trial however many the set had when it flew.
        self.stride = len(self.conditions) + extra_conditions
        self._vehicles = {s.vehicle: Vehicle.load(s.vehicle) for s in self.scenarios}
        #: Conditions run together (index ranges), without and with a pruner: the fast
        #: engine's lockstep groups, narrow ones under a pruner (one at a time on the
        #: reference engine, which has no lanes). Why narrow: a pruned candidate stops at
        #: a group's pause or end, and K = 16 as one wide group costs 1.7 times the first
        #: narrow group of 8 that would have pruned it (``sim_core.engines._lanes``).
        self._group()
        if self.conditions:
            # The paper's gains on every condition: each condition's terms are normalized by
            # the paper's on the same condition, so a hard condition does not dominate.
            self.variants = [
                [s.with_overrides(**c.overrides()) for c in self.conditions] for s in self.scenarios
            ]
            self.condition_baselines = [
                [Baseline.of(v, 0, engine) for v in row] for row in self.variants
            ]
        self.baselines = [Baseline.of(s, self.spec.checkpoints, engine) for s in self.scenarios]
        self._partial_base: dict[tuple[int, int, int], Terms] = {}

    def _group(self) -> None:
        """The lockstep groups of the conditions (see ``__init__``)."""
        k = len(self.conditions)
        one_by_one = [(c, c + 1) for c in range(k)]
        self.groups = {False: one_by_one, True: one_by_one}
        if self.engine == "fast":
            from sim_core.engines._lanes import group_ranges

            self.groups = {False: group_ranges(k), True: group_ranges(k, wide=False)}

    def add_conditions(self, conditions: Sequence[Condition]) -> None:
        """Grow the evaluation set (an adversarial study's found worst cases): the paper's
        gains fly each new condition once, its normalizer.

        Raises
        ------
        ValueError
            No set to grow (a nominal objective), or more than its stride allows.
        """
        new = list(conditions)
        if not new:
            return
        if not self.conditions or len(self.conditions) + len(new) > self.stride:
            raise ValueError("the condition set cannot grow beyond its stride")
        self.conditions += new
        for si, s in enumerate(self.scenarios):
            variants = [s.with_overrides(**c.overrides()) for c in new]
            self.variants[si] += variants
            self.condition_baselines[si] += [Baseline.of(v, 0, self.engine) for v in variants]
        self._group()

    def condition_score(self, res: SimulationResult, si: int = 0) -> float:
        """How bad a run is, comparable across conditions: its scalar value over the paper's
        nominal run of scenario ``si`` (inf for a diverged run). What an adversarial search
        maximizes (``tuner.adversary``)."""
        if res.diverged:
            return math.inf
        sc = self.scenarios[si]
        terms = Terms.of(res, self._vehicles[sc.vehicle].tau_max)
        return self.scalar(self.normalize(terms, self.baselines[si].terms))

    @property
    def n_checkpoints(self) -> int:
        """Intermediate reports per scenario (checkpoints plus the scenario's end)."""
        return self.spec.checkpoints + 1

    def normalize(self, terms: Terms, base: Terms) -> dict[str, float]:
        """Each term over the paper's; saturation stays a fraction."""
        return {
            "error": terms.error / max(base.error, ERROR_FLOOR),
            "attitude": terms.attitude / max(base.attitude, ATTITUDE_FLOOR),
            "iae": terms.iae / base.iae,
            "energy": terms.energy / base.energy,
            "peak": terms.peak / base.peak,
            "saturation": terms.saturation,
            "variation": terms.variation / max(base.variation, VARIATION_FLOOR),
            "applied_variation": terms.applied_variation
            / max(base.applied_variation, VARIATION_FLOOR),
        }

    def excess(self, norm: dict[str, float]) -> float:
        """How far the normalized peak is above the cap (0 without a cap or below it)."""
        cap = self.spec.peak_cap
        return 0.0 if cap is None else max(0.0, norm["peak"] - cap)

    def scalar(self, norm: dict[str, float]) -> float:
        """Weighted sum of the normalized terms of one scenario, plus any cap penalty."""
        w = self.spec.weights
        return (
            w.error * norm["error"]
            + w.attitude * norm["attitude"]
            + w.iae * norm["iae"]
            + w.energy * norm["energy"]
            + w.peak * norm["peak"]
            + w.saturation * norm["saturation"]
            + w.variation * norm["variation"]
            + w.applied_variation * norm["applied_variation"]
            + PEAK_PENALTY * self.excess(norm)
        )

    def evaluate(
        self,
        candidate: Gains | Candidate,
        report: Callable[[float, int], bool] | None = None,
        order: Sequence[int] | None = None,
    ) -> Evaluation:
        """Simulate ``candidate`` on every scenario (and condition) and score it.

        A candidate's extra groups change the scenarios it flies (``Candidate.adjust``); the
        normalizers stay the paper's gains on the scenarios as they are.

        ``report(value, step)`` is called with intermediate values (scalar objective only);
        returning True prunes the candidate (the evaluation stops, ``pruned`` is set). With
        conditions, each condition's value is one step (step = scenario * K + condition),
        evaluated in ``order`` (a permutation of the conditions; default as drawn).
        """
        cand = as_candidate(candidate)
        if self.conditions:
            return self._evaluate_conditions(cand, report, order)
        gains = cand.gains
        ev = Evaluation(values=None)
        done: list[float] = []
        for si, (sc, base) in enumerate(zip(self.scenarios, self.baselines, strict=True)):
            state = {"pruned": False}

            def hook(
                t: float,
                x: NDArray[np.float64],
                tau: NDArray[np.float64],
                sc: Scenario = sc,
                base: Baseline = base,
                si: int = si,
                state: dict[str, bool] = state,
            ) -> bool:
                if report is None:
                    return True
                ci = base.checkpoint_times.index(t) if t in base.checkpoint_times else 0
                z = sc.reference_trajectory(np.arange(x.shape[0], dtype=np.float64) * sc.dt)
                part = _partial_iae(x, z, sc.dt) / max(base.checkpoint_iae[ci], 1e-12)
                value = (sum(done) + part) / (len(done) + 1)
                if report(value, si * self.n_checkpoints + ci):
                    state["pruned"] = True
                    return False
                return True

            res = simulate(
                cand.adjust(sc),
                gains,
                max_fallbacks=MAX_FALLBACKS,
                vehicle=self._vehicles[sc.vehicle],
                engine=self.engine,
                checkpoints=base.checkpoint_times if report else (),
                on_checkpoint=hook if report else None,
            )
            if state["pruned"]:
                ev.pruned = True
                return ev
            if res.diverged:
                ev.failure = f"{sc.name}: diverged at t = {res.t_diverged} s: {res.reason}"
                return ev
            terms = Terms.of(res, self._vehicles[sc.vehicle].tau_max)
            norm = self.normalize(terms, base.terms)
            ev.metrics[sc.name] = res.summary() | {"terms": terms.__dict__}
            ev.normalized[sc.name] = norm
            ev.results[sc.name] = res
            done.append(self.scalar(norm))
            last_step = (si + 1) * self.n_checkpoints - 1
            if report is not None and report(sum(done) / len(done), last_step):
                ev.pruned = True
                return ev
        ev.values = self._values(done, list(ev.normalized.values()))
        return ev

    def _values(
        self, scalars: Sequence[float], norms: Sequence[dict[str, float]]
    ) -> tuple[float, ...]:
        """The objective value(s) from each scenario's scalar and normalized terms: the mean
        scalar, or (tracking error, energy) averaged over scenarios."""
        if self.spec.kind == "scalar":
            return (float(np.mean(scalars)),)
        err = float(
            np.mean([max(n["error"], n["attitude"]) + PEAK_PENALTY * self.excess(n) for n in norms])
        )
        return (err, float(np.mean([n["energy"] for n in norms])))

    def _paper_so_far(self, si: int, ci: int, res: SimulationResult) -> Terms:
        """The paper's gains' ``partial_terms`` on condition ``ci`` of scenario ``si``, over
        the steps ``res`` has (cached: every trial pauses at the same step)."""
        key = (si, ci, res.t.shape[0])
        if key not in self._partial_base:
            base = self.condition_baselines[si][ci].result
            sc = self.scenarios[si]
            self._partial_base[key] = partial_terms(
                truncated(base, res.t.shape[0], self._vehicles[sc.vehicle]),
                self._vehicles[sc.vehicle],
            )
        return self._partial_base[key]

    def _fly_group(
        self,
        cand: Candidate,
        si: int,
        part: list[int],
        report: Callable[[float, int], bool] | None,
        ev: Evaluation,
    ) -> list[SimulationResult] | None:
        """One lockstep group of scenario ``si``'s conditions ``part``, paused once for the
        pruner; None when the trial ends on it (``ev.failure`` or ``ev.pruned`` set)."""
        sc = self.scenarios[si]
        vehicle = self._vehicles[sc.vehicle]
        n_sc = len(self.scenarios)
        t_check = round(CONDITION_CHECKPOINT * sc.duration / sc.dt) * sc.dt
        state = {"pruned": False}

        def checkpoint(t: float, runs: list[SimulationResult]) -> bool:
            if report is None or any(r.diverged for r in runs):
                return False  # (never paused without a pruner)
            for ci, res in zip(part, runs, strict=True):
                value = self.scalar(
                    self.normalize(partial_terms(res, vehicle), self._paper_so_far(si, ci, res))
                )
                if report(value, (n_sc + si) * self.stride + ci):
                    state["pruned"] = True
                    return False
            return True

        runs = simulate_conditions(
            [cand.adjust(self.variants[si][ci]) for ci in part],
            cand.gains,
            max_fallbacks=MAX_FALLBACKS,
            vehicle=vehicle,
            engine=self.engine,
            checkpoints=(t_check,) if report is not None else (),
            on_checkpoint=checkpoint if report is not None else None,
            halt_on_failure=True,
        )
        ev.condition_runs += sum((r.t.shape[0] - 1) / max(sc.n_steps, 1) for r in runs)
        failed = next(((ci, r) for ci, r in zip(part, runs, strict=False) if r.diverged), None)
        if failed is not None:
            ci, res = failed
            ev.failure = (
                f"{sc.name}, condition {ci}: diverged at t = {res.t_diverged} s: {res.reason}"
            )
            return None
        if state["pruned"]:
            ev.pruned = True
            return None
        return runs

    def _evaluate_conditions(
        self,
        cand: Candidate,
        report: Callable[[float, int], bool] | None,
        order: Sequence[int] | None,
    ) -> Evaluation:
        """Robust evaluation: every scenario under every condition, terms aggregated.

        Conditions run in lockstep groups (the fast engine's lanes). A group stops as soon as
        one of its conditions diverges (the trial fails on it). With a pruner, a group pauses
        at ``CONDITION_CHECKPOINT`` of the horizon and reports each condition's value so far
        (``partial_terms``, over the paper's on the same condition at the same time) as a step
        of its own, so a clearly worse candidate stops after an eighth of its first group's
        flight; at the group's end each condition's final value is reported.
        """
        ev = Evaluation(values=None)
        k = len(self.conditions)
        n_sc = len(self.scenarios)
        seq = list(order) if order is not None else list(range(k))
        kind, alpha = self.aggregation
        per_scenario: list[float] = []
        agg_norms: list[dict[str, float]] = []
        for si, sc in enumerate(self.scenarios):
            vehicle = self._vehicles[sc.vehicle]
            norms: dict[int, dict[str, float]] = {}
            figs: dict[int, dict[str, float]] = {}
            results: dict[int, SimulationResult] = {}
            for g0, g1 in self.groups[report is not None]:
                part = seq[g0:g1]
                runs = self._fly_group(cand, si, part, report, ev)
                if runs is None:
                    return ev
                # Once the last group has flown there is no work left to save: its values
                # are reported for the record, and the candidate is not pruned on them.
                last = si == n_sc - 1 and g1 >= k
                for ci, res in zip(part, runs, strict=True):
                    terms = Terms.of(res, vehicle.tau_max)
                    norm = self.normalize(terms, self.condition_baselines[si][ci].terms)
                    norms[ci], results[ci] = norm, res
                    figs[ci] = _condition_figures(res, self.scalar(norm))
                    step = si * self.stride + ci
                    if report is not None and report(figs[ci]["value"], step) and not last:
                        ev.pruned = True
                        return ev
            agg = {t: aggregate([norms[c][t] for c in range(k)], kind, alpha) for t in norms[0]}
            agg_norms.append(agg)
            worst = max(range(k), key=lambda c: figs[c]["value"])
            per_scenario.append(self.scalar(agg))
            ev.normalized[sc.name] = agg
            ev.metrics[sc.name] = results[worst].summary() | {
                "conditions": [figs[c] for c in range(k)],
                "worst_condition": worst,
                "aggregate": {"kind": kind, "alpha": alpha, **agg},
            }
            ev.results[sc.name] = results[worst]
        ev.values = self._values(per_scenario, agg_norms)
        return ev
