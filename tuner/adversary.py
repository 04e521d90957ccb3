"""Worst cases: a small search over the condition space for the condition under which a
candidate does worst.

A robust study's conditions are drawn at random from fixed ranges, and measured, such draws
rank candidates as the nominal run does (Spearman 0.974 on ``spiral-path-nav``): they rarely
hold the conditions that separate candidates. Tools that tune against uncertainty add the
worst cases they find to the set they tune on (MATLAB's ``systune`` adds the parameter values
that violate a requirement, and iterates). This module is that search; two callers use it:

- an **adversarial** robust study (``ConditionsSpec.adversarial``): every ``every`` trials,
  the search against the study's current best, whose worst condition joins the set every
  later trial flies (at most ``max_added``; the set is stored with the study,
  ``tuner.storage.ADDED_CONDITION_PREFIX``, and shown on its page);
- **certification** (``tuner.certify``, ``worst_case``): the same search against each
  certified gain set, reported beside the percentiles.

The search space is the conditions' own: every ranged coefficient's factor within
[1 - h, 1 + h], the current within [-c, c] per axis, any noise seed; a vehicle fitted to a
log (``plants = identified``) draws its fitted coefficients from its covariance at
``IDENTIFIED_SPREAD`` times the standard errors. The budget's first half is a spread of the
space (every other point a vertex: a plant's effect on tracking is mostly monotone in each
coefficient, so its worst is often at a corner), the second half a local search around the
worst of the first (each factor moved by up to a quarter of its range). A condition on which
the candidate diverges is the worst of all. Everything is drawn from the seed: the same seed
and candidate, the same condition.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from tuner.conditions import Condition, ConditionsSpec, check_budget, identified_factors

if TYPE_CHECKING:
    from sim_core import Scenario, SimulationResult
    from sim_core.vehicle import VehicleParams
    from tuner.candidate import Candidate

#: A fitted vehicle's coefficients are searched within this many standard errors' spread.
IDENTIFIED_SPREAD = 2.0


@dataclass(frozen=True)
class Found:
    """What a search found: the worst condition, its score, and what it cost."""

    condition: Condition
    score: float
    runs: int
    #: The candidate's run on it, summarized (``SimulationResult.summary``).
    summary: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        """Plain data (stored with a study, reported by a certification)."""
        return {
            "condition": self.condition.to_json(),
            "score": self.score if math.isfinite(self.score) else None,
            "runs": self.runs,
            "diverged": bool(self.summary.get("diverged")),
        }


def _ranged(cspec: ConditionsSpec, vehicle: VehicleParams | None) -> list[tuple[str, float]]:
    ranges = sorted(cspec.coefficient_ranges().items())
    if cspec.plants == "identified" and vehicle is not None and vehicle.uncertainty is not None:
        fitted = set(vehicle.uncertainty.names) | {"buoyancy", "x_b", "y_b", "z_b"}
        ranges = [(n, h) for n, h in ranges if n not in fitted]
    return ranges


def spread(
    cspec: ConditionsSpec,
    rng: np.random.Generator,
    n: int,
    vehicle: VehicleParams | None = None,
) -> list[Condition]:
    """``n`` conditions spread over the space, every other one a vertex (each factor at an
    end of its range, each current at ±c)."""
    ranges = _ranged(cspec, vehicle)
    out = []
    for i in range(n):
        vertex = i % 2 == 0
        factors = []
        for name, h in ranges:
            u = rng.choice((-1.0, 1.0)) if vertex else rng.uniform(-1.0, 1.0)
            factors.append((name, 1.0 + float(u) * h))
        if cspec.plants == "identified" and vehicle is not None:
            factors += identified_factors(vehicle, rng, cspec.covariance_scale * IDENTIFIED_SPREAD)
        cur = (0.0, 0.0, 0.0)
        if cspec.current is not None:
            c = [
                float(rng.choice((-m, m)) if vertex else rng.uniform(-m, m)) for m in cspec.current
            ]
            cur = (c[0], c[1], c[2])
        out.append(Condition(tuple(sorted(factors)), int(rng.integers(0, 2**31 - 1)), cur))
    return out


def around(
    best: Condition, cspec: ConditionsSpec, rng: np.random.Generator, n: int
) -> list[Condition]:
    """``n`` conditions near ``best``: each ranged factor moved by up to a quarter of its
    range (kept within it), the current likewise, a fresh noise seed each."""
    half = dict(cspec.coefficient_ranges())
    out = []
    for _ in range(n):
        factors = []
        for name, f in best.perturb:
            h = half.get(name)
            if h is None:  # an identified coefficient: kept as found
                factors.append((name, f))
                continue
            moved = f + float(rng.uniform(-0.25, 0.25)) * 2.0 * h
            factors.append((name, min(max(moved, 1.0 - h), 1.0 + h)))
        cur = best.current
        if cspec.current is not None:
            m = cspec.current
            cur = tuple(  # type: ignore[assignment]
                min(max(c + float(rng.uniform(-0.5, 0.5)) * mi, -mi), mi)
                for c, mi in zip(best.current, m, strict=True)
            )
        out.append(Condition(tuple(factors), int(rng.integers(0, 2**31 - 1)), cur))
    return out


def fly(
    scenario: Scenario, candidate: Candidate, conds: Sequence[Condition]
) -> list[SimulationResult]:
    """The candidate on each condition (the fast engine's lockstep lanes, a group at a time)."""
    from sim_core.engines._lanes import group_ranges
    from sim_core.simulate import simulate_conditions
    from tuner.objective import MAX_FALLBACKS

    out: list[SimulationResult] = []
    for a, b in group_ranges(len(conds)):
        part = [candidate.adjust(scenario.with_overrides(**c.overrides())) for c in conds[a:b]]
        out += simulate_conditions(part, candidate.gains, max_fallbacks=MAX_FALLBACKS)
    return out


def position_score(res: SimulationResult) -> float:
    """The largest position-axis error over the window (inf for a diverged run): the
    certification's primary metric."""
    if res.diverged:
        return math.inf
    e = res.metrics.max_error
    return float(max(e["x"], e["y"], e["z"]))


def search(
    scenario: Scenario,
    candidate: Candidate,
    cspec: ConditionsSpec,
    budget: int,
    seed: int | Sequence[int],
    score: Callable[[SimulationResult], float] = position_score,
    vehicle: VehicleParams | None = None,
) -> Found:
    """The worst condition found in ``budget`` runs of ``candidate`` on ``scenario`` (see the
    module); ``vehicle``: the plant's file, for ``plants = identified``."""
    check_budget(budget, low=2)
    seeds = [seed] if isinstance(seed, int) else list(seed)
    rng = np.random.default_rng([*seeds, 0xAD5E])  # a stream of its own
    first = spread(cspec, rng, (budget + 1) // 2, vehicle)
    runs = fly(scenario, candidate, first)
    scored = [(score(r), c, r) for c, r in zip(first, runs, strict=True)]
    worst = max(scored, key=lambda t: t[0])
    rest = budget - len(first)
    if rest > 0 and math.isfinite(worst[0]):
        near = around(worst[1], cspec, rng, rest)
        scored += [
            (score(r), c, r) for c, r in zip(near, fly(scenario, candidate, near), strict=True)
        ]
        worst = max(scored, key=lambda t: t[0])
    return Found(worst[1], float(worst[0]), budget if rest > 0 else len(first), worst[2].summary())
