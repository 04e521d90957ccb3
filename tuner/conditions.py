"""Robust evaluation: the conditions a study's candidates are evaluated under, and how the
figures of many conditions become one.

A condition is one plant (the nominal vehicle with named coefficients multiplied by factors
drawn from relative ranges), one sensor-noise seed and, optionally, one water current, on top
of the scenario's own realistic-loop settings. A study draws its K conditions once from its
seed (``draw``) and stores them with itself, so every trial and every resume sees the same K
(common random numbers: two candidates differ by their gains, not by their luck).

Aggregation across conditions (``aggregate``): the mean, the CVaR at level alpha (the mean of
the worst ceil(alpha K) values; alpha = 1 is the mean) or the worst case.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from sim_core.realism import PERTURBABLE, parse_assignments
from sim_core.vehicle import VehicleParams

if TYPE_CHECKING:
    from sim_core.scenarios import Scenario

#: Coefficient groups a range may name, by the vehicle file's names.
GROUPS: dict[str, tuple[str, ...]] = {
    "added_mass": ("X_udot", "Y_vdot", "Z_wdot", "K_pdot", "M_qdot", "N_rdot"),
    "linear_damping": ("X_u", "Y_v", "Z_w", "K_p", "M_q", "N_r"),
    "quadratic_damping": ("X_uu", "Y_vv", "Z_ww", "K_pp", "M_qq", "N_rr"),
    "inertia": ("Ix", "Iy", "Iz"),
}
GROUPS["damping"] = GROUPS["linear_damping"] + GROUPS["quadratic_damping"]

#: The ranges a user can start from: added mass +-20 %, linear and quadratic damping +-30 %,
#: inertia +-10 %, buoyancy +-1 %, z_b +-20 %.
DEFAULT_RANGES: dict[str, float] = {
    "added_mass": 0.2,
    "damping": 0.3,
    "inertia": 0.1,
    "buoyancy": 0.01,
    "z_b": 0.2,
}

MAX_CONDITIONS = 256


#: Bounds of an adversarial study's settings (``AdversarialSpec``) and of a certification's
#: worst-case budget.
MAX_EVERY = 10_000
MAX_BUDGET = 1024
MAX_ADDED = 32


class AdversarialSpec(BaseModel):
    """How a robust study grows its conditions with the worst cases it finds."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    every: int = Field(
        default=20,
        description=f"Trials between two searches (1 .. {MAX_EVERY}); the first at that trial.",
        json_schema_extra={"x-unit": "trials"},
    )
    budget: int = Field(
        default=16,
        description=f"Condition runs of one search (4 .. {MAX_BUDGET}).",
        json_schema_extra={"x-unit": "runs"},
    )
    max_added: int = Field(
        default=4,
        description=f"Most conditions the searches add to the set (1 .. {MAX_ADDED}).",
        json_schema_extra={"x-unit": "conditions"},
    )

    @field_validator("every")
    @classmethod
    def _every(cls, v: int) -> int:
        if not 1 <= v <= MAX_EVERY:
            raise ValueError(f"must be between 1 and {MAX_EVERY}")
        return v

    @field_validator("budget")
    @classmethod
    def _budget(cls, v: int) -> int:
        check_budget(v, low=4)
        return v

    @field_validator("max_added")
    @classmethod
    def _added(cls, v: int) -> int:
        if not 1 <= v <= MAX_ADDED:
            raise ValueError(f"must be between 1 and {MAX_ADDED}")
        return v

    def searches_due(self, trial: int) -> int:
        """How many searches a study has run by the start of trial ``trial``."""
        return min(self.max_added, trial // self.every)


def check_budget(budget: int, low: int = 0) -> None:
    """Refuse a search budget out of range (ValueError, one line)."""
    if not low <= budget <= MAX_BUDGET:
        raise ValueError(f"the worst-case budget must be between {low} and {MAX_BUDGET} runs")


class ConditionsSpec(BaseModel):
    """How a study's evaluation set is drawn and aggregated.

    ``ranges`` maps group names (``added_mass``, ``linear_damping``, ``quadratic_damping``,
    ``damping``, ``inertia``) or coefficient names (``buoyancy``, ``z_b``, ``X_udot``, ...) to
    relative half-widths; ``distribution`` uniform draws factor 1 + U(-h, h), normal
    1 + N(0, h / 2) clipped to [1 - h, 1 + h]. ``current`` is the largest current per Earth
    axis (m/s), drawn uniform in [-c, c]; ``aggregate`` is ``mean``, ``worst`` or ``cvar``
    with ``alpha`` in (0, 1].
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    k: int = Field(
        default=16,
        description=f"K, the conditions every candidate flies (1 .. {MAX_CONDITIONS}).",
        json_schema_extra={"x-unit": "conditions"},
    )
    ranges: dict[str, float] = Field(
        default_factory=lambda: dict(DEFAULT_RANGES),
        description="Relative half-widths of the plant's perturbations, by group (added_mass, "
        "linear_damping, quadratic_damping, damping, inertia) or coefficient (buoyancy, z_b, "
        "X_udot, ...), each in [0, 1).",
        json_schema_extra={"x-unit": "x"},
    )
    distribution: Literal["uniform", "normal"] = Field(
        default="uniform",
        description="uniform: a factor 1 + U(-h, h); normal: 1 + N(0, h/2) clipped to [1-h, 1+h].",
    )
    current: list[float] | None = Field(
        default=None,
        description="Largest current per Earth axis (3 numbers, 0 .. 5), drawn in [-c, c] "
        "(unset: none).",
        json_schema_extra={"x-unit": "m/s"},
    )
    aggregate: Literal["mean", "cvar", "worst"] = Field(
        default="cvar",
        description="How the K conditions' values become one: mean, worst, or cvar (the mean "
        "of the worst alpha share).",
    )
    alpha: float = Field(
        default=0.2,
        description="The share of worst conditions CVaR averages, in (0, 1].",
        json_schema_extra={"x-unit": "share"},
    )
    plants: Literal["ranges", "identified"] = Field(
        default="ranges",
        description="ranges: each coefficient's factor drawn from its relative range; "
        "identified: the coefficients a log identified drawn from the vehicle file's "
        "covariance (sdre-tune identify), the ranges applying to the others only.",
    )
    adversarial: AdversarialSpec | None = Field(
        default=None,
        description="Grow the set with the worst cases found: every so many trials, a small "
        "search over the conditions' space for the condition under which the current best "
        "does worst, added to the set every later trial flies (unset: the K drawn alone).",
    )
    covariance_scale: float = Field(
        default=1.0,
        description="With plants = identified: the standard errors' multiplier (2: twice "
        "as uncertain as the log says), in (0, 10].",
        json_schema_extra={"x-unit": "x"},
    )

    @field_validator("k")
    @classmethod
    def _k(cls, v: int) -> int:
        if not 1 <= v <= MAX_CONDITIONS:
            raise ValueError(f"must be between 1 and {MAX_CONDITIONS}")
        return v

    @field_validator("ranges")
    @classmethod
    def _ranges(cls, v: dict[str, float]) -> dict[str, float]:
        for name, h in v.items():
            if name not in GROUPS and name not in PERTURBABLE:
                raise ValueError(
                    f"unknown coefficient or group {name!r} (groups: {', '.join(GROUPS)}; "
                    "or a vehicle file's coefficient name)"
                )
            if not (math.isfinite(h) and 0.0 <= h < 1.0):
                raise ValueError(f"the range of {name} must be in [0, 1), got {h}")
        return v

    @field_validator("current")
    @classmethod
    def _current(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and (len(v) != 3 or not all(0.0 <= c <= 5.0 for c in v)):
            raise ValueError("needs 3 numbers between 0 and 5 m/s (the largest per axis)")
        return v

    @field_validator("alpha")
    @classmethod
    def _alpha(cls, v: float) -> float:
        if not 0.0 < v <= 1.0:
            raise ValueError("must be in (0, 1]")
        return v

    @field_validator("covariance_scale")
    @classmethod
    def _scale(cls, v: float) -> float:
        if not 0.0 < v <= 10.0:
            raise ValueError("must be in (0, 10]")
        return v

    def coefficient_ranges(self) -> dict[str, float]:
        """The half-width of every coefficient the ranges name (a name beats its group)."""
        out: dict[str, float] = {}
        for name, h in self.ranges.items():
            if name in GROUPS:
                for c in GROUPS[name]:
                    out.setdefault(c, h)
        for name, h in self.ranges.items():
            if name not in GROUPS:
                out[name] = h
        return out


@dataclass(frozen=True)
class Condition:
    """One condition: the plant's multipliers, the noise seed, the current."""

    perturb: tuple[tuple[str, float], ...]
    noise_seed: int
    current: tuple[float, float, float]

    def overrides(self) -> dict[str, Any]:
        """Scenario overrides of this condition."""
        return {"perturb": self.perturb, "noise_seed": self.noise_seed, "current": self.current}

    def to_json(self) -> dict[str, Any]:
        """Plain data, stored with the study."""
        return {
            "perturb": dict(self.perturb),
            "noise_seed": self.noise_seed,
            "current": list(self.current),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Condition:
        """The inverse of ``to_json``."""
        return cls(
            perturb=tuple(sorted((str(k), float(v)) for k, v in d["perturb"].items())),
            noise_seed=int(d["noise_seed"]),
            current=(float(d["current"][0]), float(d["current"][1]), float(d["current"][2])),
        )


class ConditionsError(ValueError):
    """A condition set that cannot be drawn (one line: what to do)."""


#: The file coefficients an identified parameter sets (its multiplier's name).
_IDENTIFIED_COEFFICIENT = {"W_minus_B": "buoyancy", "B_xb": "x_b", "B_yb": "y_b", "B_zb": "z_b"}


def identified_factors(
    vehicle: VehicleParams, rng: np.random.Generator, scale: float = 1.0
) -> list[tuple[str, float]]:
    """One plant drawn from the vehicle file's identification: its fitted parameters from
    N(the file's values, (scale SE)^2 with their correlations), as multipliers of the file's
    coefficients (what a condition holds). A coefficient whose value is not clearly away
    from 0 (within 2 standard errors) has no multiplier that moves it and is left as it is;
    a multiplier is kept in [0.05, 20] (a damping or an added mass keeps its sign).

    Raises
    ------
    ConditionsError
        The file has no identification.
    """
    from sim_core.identification import with_parameters
    from sim_core.identify import parameter_values
    from sim_core.vehicle import RESTORING

    u = vehicle.uncertainty
    if u is None:
        raise ConditionsError(
            f"plants = identified: the vehicle {vehicle.name!r} has no [identification] table "
            "(fit its file to a log with sdre-tune identify, or draw plants from ranges)"
        )
    nominal = parameter_values(vehicle)
    centre = np.array([nominal[n] for n in u.names])
    cov = u.matrix() * scale**2
    w, v = np.linalg.eigh(cov)
    root = v * np.sqrt(np.maximum(w, 0.0))
    drawn = centre + root @ rng.standard_normal(len(centre))
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    values = dict(zip(u.names, drawn.tolist(), strict=True))
    # The restoring terms set the buoyancy and the centre of buoyancy together; only they go
    # through a plant: a draw of a parameter near 0 (a damping bounded at 0) may cross it,
    # and such a parameter gets no multiplier below anyway.
    plant = with_parameters(vehicle, {n: values[n] for n in RESTORING if n in values})
    out: list[tuple[str, float]] = []
    for name, c, s in zip(u.names, centre, se, strict=True):
        if name == "W_minus_B":
            out.append(("buoyancy", plant.buoyancy / vehicle.buoyancy))
            continue
        if abs(c) <= 2.0 * s:
            continue
        if name in _IDENTIFIED_COEFFICIENT:
            i = "xyz".index(_IDENTIFIED_COEFFICIENT[name][0])
            f = plant.r_b[i] / vehicle.r_b[i]
            out.append((_IDENTIFIED_COEFFICIENT[name], float(np.clip(f, 0.05, 20.0))))
        else:
            out.append((name, float(np.clip(values[name] / c, 0.05, 20.0))))
    return out


def plant_of(scenario: Scenario) -> str | VehicleParams:
    """The vehicle file a scenario's conditions perturb: its plant's, else its vehicle's."""
    return scenario.plant if scenario.plant is not None else scenario.vehicle


def draw(
    spec: ConditionsSpec,
    seed: int,
    n: int | None = None,
    vehicle: str | VehicleParams | None = None,
) -> list[Condition]:
    """``n`` (default ``spec.k``) conditions drawn from ``seed``: the same seed, the same list.

    ``vehicle``: the plant's file (``plant_of``), read when ``spec.plants`` is ``identified``.

    Raises
    ------
    ConditionsError
        ``plants = identified`` without a vehicle that carries an identification.
    """
    rng = np.random.default_rng([seed, 0x5D2E])  # a stream of its own, apart from samplers'
    ranges = sorted(spec.coefficient_ranges().items())
    if spec.plants == "identified":
        if vehicle is not None and not isinstance(vehicle, VehicleParams):
            from sim_core.vehicle import load_params

            vehicle = load_params(vehicle)
        if vehicle is None or vehicle.uncertainty is None:
            identified_factors(vehicle or _no_vehicle(), rng)  # raises, naming the vehicle
        assert vehicle is not None and vehicle.uncertainty is not None
        fitted = set(vehicle.uncertainty.names) | {"buoyancy", "x_b", "y_b", "z_b"}
        ranges = [(name, h) for name, h in ranges if name not in fitted]
    out = []
    for _ in range(spec.k if n is None else n):
        factors = []
        for name, h in ranges:
            if spec.distribution == "uniform":
                f = 1.0 + rng.uniform(-h, h)
            else:
                f = 1.0 + float(np.clip(rng.normal(0.0, h / 2.0), -h, h))
            factors.append((name, float(f)))
        if spec.plants == "identified":
            assert isinstance(vehicle, VehicleParams)
            factors += identified_factors(vehicle, rng, spec.covariance_scale)
        noise_seed = int(rng.integers(0, 2**31 - 1))
        cur = (0.0, 0.0, 0.0)
        if spec.current is not None:
            c = [float(rng.uniform(-m, m)) for m in spec.current]
            cur = (c[0], c[1], c[2])
        out.append(Condition(tuple(sorted(factors)), noise_seed, cur))
    return out


def _no_vehicle() -> VehicleParams:
    raise ConditionsError("plants = identified needs the study's vehicle file")


def aggregate(values: Sequence[float], kind: str, alpha: float = 0.2) -> float:
    """One figure from per-condition values (larger is worse): mean, CVaR_alpha or worst.

    CVaR_alpha is the mean of the worst ceil(alpha n) values (alpha = 1: the mean).
    """
    v = np.sort(np.asarray(values, dtype=np.float64))[::-1]
    if v.size == 0:
        raise ValueError("no values to aggregate")
    if kind == "mean":
        return float(np.mean(v))
    if kind == "worst":
        return float(v[0])
    if kind == "cvar":
        m = max(1, math.ceil(alpha * v.size - 1e-9))
        return float(np.mean(v[:m]))
    raise ValueError(f"unknown aggregation {kind!r}")


def parse_aggregate(text: str) -> tuple[str, float]:
    """``mean``, ``worst`` or ``cvar:ALPHA`` (the CLI's ``--aggregate``)."""
    kind, _, raw = text.partition(":")
    if kind in ("mean", "worst") and not raw:
        return kind, 0.2
    if kind == "cvar":
        try:
            alpha = float(raw) if raw else 0.2
        except ValueError:
            raise ValueError(f"cvar's level is not a number: {raw!r}") from None
        return kind, alpha
    raise ValueError(f"expected mean, worst or cvar:ALPHA, got {text!r}")


def spec_from_options(
    k: int | None,
    perturb_range: str | None = None,
    current_range: str | None = None,
    aggregate_text: str | None = None,
    plants: str | None = None,
) -> dict[str, Any] | None:
    """The ``conditions`` of a study spec from the CLI's options (None: not robust).

    ``perturb_range`` is ``added_mass=0.2,damping=0.3`` (groups or coefficient names; the
    defaults when omitted), ``current_range`` ``VX,VY,VZ`` and ``aggregate_text`` ``mean``,
    ``worst`` or ``cvar:ALPHA``, ``plants`` ``ranges`` or ``identified[:SCALE]``.
    Validation is the model's (``ConditionsSpec``).
    """
    given = (perturb_range, current_range, aggregate_text, plants)
    if k is None and all(v is None for v in given):
        return None
    out: dict[str, Any] = {"k": 16 if k is None else k}
    if plants is not None:
        kind, _, raw = plants.partition(":")
        if kind not in ("ranges", "identified") or (raw and kind != "identified"):
            raise ValueError(f"plants: expected ranges or identified[:SCALE], got {plants!r}")
        out["plants"] = kind
        if raw:
            try:
                out["covariance_scale"] = float(raw)
            except ValueError:
                raise ValueError(f"plants: the scale is not a number: {raw!r}") from None
    if perturb_range is not None:
        # ScenarioError is a ValueError: the CLI reports it as one line.
        out["ranges"] = parse_assignments(perturb_range, "perturb range", "HALF_WIDTH")
    if current_range is not None:
        try:
            out["current"] = [float(v) for v in current_range.split(",")]
        except ValueError:
            raise ValueError(f"current range: expected VX,VY,VZ, got {current_range!r}") from None
    if aggregate_text is not None:
        kind, alpha = parse_aggregate(aggregate_text)
        out["aggregate"], out["alpha"] = kind, alpha
    return out
