"""Certification: how gains fare on many held-out conditions, with a number to prove it.

``certify`` runs each gain set (the paper's beside the tuned ones) on N conditions drawn with
a seed of their own (``tuner.conditions.draw``), and reports per metric the median, p90, p99
and worst, the fraction of conditions that meet a spec, and the bound it supports.

The bound (scenario approach / Clopper-Pearson): if the conditions are independent draws and
k of N violate the spec, then with confidence 1 - beta the probability that a new condition
violates it is at most the epsilon solving

    sum_{i=0}^{k} C(N, i) eps^i (1 - eps)^(N - i) = beta,

that is eps = Beta^-1(1 - beta; k + 1, N - k). With no violation (k = 0) this is
eps = 1 - beta^(1/N), i.e. N >= ln(1/beta) / ln(1/(1 - eps)) conditions support eps.
A diverged run counts as a violation.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any

import numpy as np

from sim_core import Gains, Scenario
from sim_core.simulate import simulate_conditions
from tuner.candidate import Candidate, as_candidate
from tuner.conditions import (
    MAX_BUDGET,
    Condition,
    ConditionsError,
    ConditionsSpec,
    draw,
    plant_of,
)

#: What a spec may name: metric -> how it is read off a run's summary.
METRICS = {
    "position": "largest x, y, z error over the steady-state window, m",
    "yaw": "yaw error over the window, rad",
    "attitude": "largest roll, pitch, yaw error over the window, rad",
    "variation": "largest X, Y, Z total variation per second of the sent command, N/s",
    "applied_variation": "the same of the applied force, N/s",
    "energy": "integral of tau^T tau, N^2 s",
}

#: Confidence of the reported bound: 1 - BETA.
BETA = 0.05

#: Most held-out conditions one certification may run.
MAX_CONDITIONS = 100_000


class CertifyError(ValueError):
    """A certification cannot be run as asked; the message is one line."""


def parse_spec(text: str) -> dict[str, float]:
    """``position<=0.03,yaw<=0.03`` as {metric: limit}."""
    out: dict[str, float] = {}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        name, sep, raw = part.partition("<=")
        name = name.strip()
        if not sep:
            raise CertifyError(f"spec: expected METRIC<=LIMIT, got {part!r}")
        if name not in METRICS:
            raise CertifyError(f"spec: unknown metric {name!r} (known: {', '.join(METRICS)})")
        try:
            limit = float(raw)
        except ValueError:
            raise CertifyError(f"spec: the limit of {name} is not a number: {raw!r}") from None
        if not math.isfinite(limit) or limit < 0:
            raise CertifyError(f"spec: the limit of {name} must be finite and >= 0")
        out[name] = limit
    return out


def check_spec(spec: dict[str, float]) -> dict[str, float]:
    """Refuse unknown metrics and limits that are not finite and >= 0 (for the REST API)."""
    for name, limit in spec.items():
        if name not in METRICS:
            raise CertifyError(f"spec: unknown metric {name!r} (known: {', '.join(METRICS)})")
        if not (math.isfinite(limit) and limit >= 0):
            raise CertifyError(f"spec: the limit of {name} must be finite and >= 0")
    return spec


def violation_bound(n: int, k: int, beta: float = BETA) -> float:
    """Upper bound on the violation probability, confidence 1 - beta, from k of n violating."""
    if not 0 <= k <= n or n < 1:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k={k}, n={n}")
    if k == n:
        return 1.0
    if k == 0:
        return float(1.0 - beta ** (1.0 / n))
    # scipy.stats on first use: importing it costs every process that imports this module
    # (the service, its workers, the CLI) 0.3 s, and most never certify.
    from scipy import stats

    return float(stats.beta.ppf(1.0 - beta, k + 1, n - k))


def conditions_needed(epsilon: float, beta: float = BETA) -> int:
    """Conditions with no violation needed to support ``epsilon`` at confidence 1 - beta."""
    # A hair below the exact value, so that rounding does not ask for one condition more.
    return math.ceil(math.log(1.0 / beta) / math.log(1.0 / (1.0 - epsilon)) - 1e-9)


def figures(summary: dict[str, Any]) -> dict[str, float]:
    """The spec's metrics of one run (NaN for a diverged run)."""
    e = summary["max_error"]

    def num(v: Any) -> float:
        return float("nan") if v is None else float(v)

    return {
        "position": max(num(e["x"]), num(e["y"]), num(e["z"])),
        "yaw": num(e["psi"]),
        "attitude": max(num(e["phi"]), num(e["theta"]), num(e["psi"])),
        "variation": max(float(v) for v in summary["tau_variation"][:3]),
        "applied_variation": max(float(v) for v in summary["tau_applied_variation"][:3]),
        "energy": float(summary["energy"]),
    }


def run_part(
    scenario: Scenario, gains: Gains | Candidate, conds: Sequence[Condition]
) -> list[dict[str, Any]]:
    """One gain set's runs on ``conds``: each a dict of ``figures`` and ``diverged``.

    The conditions go through the fast engine's lockstep lanes in its groups
    (``sim_core.engines._lanes.group_ranges``: they share the gains and the reference), one
    group at a time so that only a group's trajectories are held (about 1 MB each). A part
    made of whole groups of the whole list (``split``) gives the runs the whole list gives
    at those places, bit for bit: how the conditions are split (processes, the service's
    chunks) does not change the report.
    """
    from sim_core.engines._lanes import group_ranges

    cand = as_candidate(gains)
    out: list[dict[str, Any]] = []
    for a, b in group_ranges(len(conds)):
        part = [cand.adjust(scenario.with_overrides(**c.overrides())) for c in conds[a:b]]
        out += [
            {"diverged": r.diverged, **figures(r.summary())}
            for r in simulate_conditions(part, cand.gains)
        ]
    return out


def split(n: int, parts: int) -> list[tuple[int, int]]:
    """``n`` conditions in at most ``parts`` contiguous ranges of whole lane groups (the last
    may be short), as even as the groups allow."""
    from sim_core.engines._lanes import group_ranges

    ranges = group_ranges(n)
    edges = [0] + [b for _, b in ranges]
    parts = max(1, min(parts, len(ranges)))
    cuts = np.linspace(0, len(ranges), parts + 1).round().astype(int)
    bounds = [edges[c] for c in cuts]
    return [(int(a), int(b)) for a, b in itertools.pairwise(bounds) if b > a]


def check_n(n: int) -> None:
    """Refuse a number of conditions out of range (``CertifyError``)."""
    if not 1 <= n <= MAX_CONDITIONS:
        raise CertifyError(f"conditions must be between 1 and {MAX_CONDITIONS}, got {n}")


@dataclass(frozen=True)
class Certification:
    """The report of ``certify``: plain data (``to_json``)."""

    report: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        """The report as stored with a trial and exported in the YAML's provenance."""
        return self.report


def worst_cases(
    gains: dict[str, Gains | Candidate],
    scenario: Scenario,
    cspec: ConditionsSpec,
    budget: int,
    seed: int,
) -> dict[str, dict[str, Any]]:
    """The worst-case part of a certification: for every gain set, the condition of the
    conditions' space under which its position error is the largest that a search of
    ``budget`` runs finds (``tuner.adversary.search``, seeded by the held-out seed: every set
    searched from the same draws), with its figures (``figures``), its condition and its cost.
    Percentiles say how often; this says how bad it can get within the ranges."""
    from sim_core.vehicle import load_params
    from tuner.adversary import search

    vehicle = None
    if cspec.plants == "identified":
        p = plant_of(scenario)
        vehicle = load_params(p) if isinstance(p, str) else p
    out: dict[str, dict[str, Any]] = {}
    for label, g in gains.items():
        found = search(scenario, as_candidate(g), cspec, budget, [seed, 1], vehicle=vehicle)
        figs = figures(found.summary) if not found.summary.get("diverged") else {}
        out[label] = {
            **found.to_json(),
            "position": figs.get("position"),
            "yaw": figs.get("yaw"),
        }
    return out


def check_worst_case(budget: int) -> None:
    """Refuse a worst-case budget out of range (``CertifyError``): 0 (none) or 2 .. 1024."""
    if budget != 0 and not 2 <= budget <= MAX_BUDGET:
        raise CertifyError(
            f"the worst-case search takes 0 (none) or 2 to {MAX_BUDGET} runs, got {budget}"
        )


def certify(
    gains: dict[str, Gains | Candidate],
    scenario: Scenario,
    *,
    n: int = 1000,
    seed: int = 1,
    spec: dict[str, float] | None = None,
    conditions: ConditionsSpec | None = None,
    processes: int = 1,
    worst_case: int = 0,
) -> Certification:
    """Run every gain set on the same ``n`` held-out conditions and report (see module);
    ``worst_case`` > 0 adds each set's worst case found in that many runs (``worst_cases``).

    Raises
    ------
    CertifyError
        n or the worst-case budget out of range.
    """
    check_n(n)
    check_worst_case(worst_case)
    cspec = conditions or ConditionsSpec()
    try:
        conds = draw(cspec, seed, n, vehicle=plant_of(scenario))
    except ConditionsError as exc:
        raise CertifyError(str(exc)) from None
    spec = check_spec(dict(spec or {}))
    t0 = time.perf_counter()
    results: dict[str, list[dict[str, Any]]] = {}
    if processes > 1 and n > 1:
        # One pool for every gain set: each set's conditions split into contiguous chunks of
        # whole lane groups, so that every group holds the same conditions as on one
        # process and the report does not depend on ``processes``.
        chunks = [conds[a:b] for a, b in split(n, processes)]
        jobs = [(label, g, c) for label, g in gains.items() for c in chunks]
        with ProcessPoolExecutor(processes, mp_context=get_context("spawn")) as pool:
            parts = list(
                pool.map(
                    run_part, [scenario] * len(jobs), [j[1] for j in jobs], [j[2] for j in jobs]
                )
            )
        for (label, _, _), part in zip(jobs, parts, strict=True):
            results.setdefault(label, []).extend(part)
    else:
        for label, g in gains.items():
            results[label] = run_part(scenario, g, conds)
    worst = worst_cases(gains, scenario, cspec, worst_case, seed) if worst_case else None
    return report(results, scenario.name, n, seed, cspec, spec, time.perf_counter() - t0, worst)


def report(
    results: dict[str, list[dict[str, Any]]],
    scenario: str,
    n: int,
    seed: int,
    cspec: ConditionsSpec,
    spec: dict[str, float],
    seconds: float,
    worst: dict[str, dict[str, Any]] | None = None,
) -> Certification:
    """The report of every gain set's ``n`` runs (``run_part``'s, in the conditions' order),
    with each set's ``worst_cases`` when given."""
    out: dict[str, Any] = {
        "scenario": scenario,
        "conditions": n,
        "seed": seed,
        "conditions_spec": cspec.model_dump(mode="json"),
        "spec": spec,
        "confidence": 1.0 - BETA,
        "seconds": seconds,
        "gains": {},
    }
    for label, runs in results.items():
        if len(runs) != n:
            raise CertifyError(f"{label}: {len(runs)} runs for {n} conditions")
        out["gains"][label] = _summarize(runs, spec, n)
        if worst is not None:
            out["gains"][label]["worst_case"] = worst[label]
    return Certification(out)


def _summarize(runs: list[dict[str, Any]], spec: dict[str, float], n: int) -> dict[str, Any]:
    diverged = sum(bool(r["diverged"]) for r in runs)
    dist: dict[str, dict[str, float | None]] = {}
    for m in METRICS:
        vals = np.array([r[m] for r in runs if not r["diverged"]], dtype=np.float64)
        vals = vals[np.isfinite(vals)]
        if vals.size == 0:  # every run diverged
            dist[m] = {"median": None, "p90": None, "p99": None, "worst": None}
            continue
        dist[m] = {
            "median": float(np.median(vals)),
            "p90": float(np.percentile(vals, 90)),
            "p99": float(np.percentile(vals, 99)),
            "worst": float(np.max(vals)),
        }
    out: dict[str, Any] = {"diverged": diverged, "metrics": dist}
    if spec:
        ok = [
            (not r["diverged"])
            and all(np.isfinite(r[m]) and r[m] <= lim for m, lim in spec.items())
            for r in runs
        ]
        k = n - int(sum(ok))
        out["meets_spec"] = float(np.mean(ok))
        out["violations"] = k
        out["violation_bound"] = violation_bound(n, k)
    return out
