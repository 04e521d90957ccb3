"""``sdre-tune reproduce``: the paper's Tables 1 and 2 against this project's runs."""

from __future__ import annotations

import platform
from collections.abc import Callable
from typing import Any

import numpy as np

from sdre_tune import __version__
from sdre_tune.paper import TABLE_1, TABLE_2, TABLE_PCT
from sim_core import Vehicle, get_scenario, simulate
from sim_core.names import AXES, axis_unit

CASES = ("station", "station-dist", "spiral", "spiral-dist")

ENGINE_TEXT = {
    "fast": "fast (warm-started Newton-Kleinman Riccati solves, compiled)",
    "reference": "reference (SciPy solve_continuous_are at every step)",
}


def run_reproduction(
    *,
    vehicle: str = "proteo",
    duration: float | None = None,
    engine: str = "fast",
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the paper's four cases with its gains; return the comparison as a dict."""
    model = Vehicle.load(vehicle)
    cases: dict[str, Any] = {}
    settings: dict[str, Any] = {}
    for name in CASES:
        overrides: dict[str, Any] = {"vehicle": vehicle}
        if duration is not None:
            overrides["duration"] = duration
        sc = get_scenario(name, **overrides)
        if progress:
            progress(f"running {name} ({sc.duration:g} s simulated) ...")
        res = simulate(sc, vehicle=model, engine=engine)
        summary = res.summary()
        paper = TABLE_1.get(name) or TABLE_2[name]
        cases[name] = {
            "paper": paper,
            "paper_pct": TABLE_PCT[name],
            "ours": summary["max_error"],
            "ours_pct": summary["max_error_pct"],
            "diverged": res.diverged,
            "reason": res.reason,
            "peak_tau": summary["peak_tau"],
            "saturated_fraction": summary["saturated_fraction"],
            "elapsed_s": res.elapsed_s,
            "engine_stats": res.engine_stats,
        }
        settings[name] = {
            "saturation": sc.saturation,
            "disturbance": sc.disturbance,
            "disturbance_known": sc.disturbance_known,
            "start": sc.start,
            "heading": sc.heading,
            "window": list(sc.steady_window),
            "Q": list(sc.paper_gains.q),
            "R": list(sc.paper_gains.r),
        }
    first = get_scenario(CASES[0])
    return {
        "sdre_tune_version": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "vehicle": vehicle,
        "vehicle_description": model.params.description,
        "integrator": f"RK4, dt = {first.dt:g} s, control held over each step",
        "engine": ENGINE_TEXT[engine],
        "compensator": "d = -g(eta2); Delta_f unknown to the controller",
        "error_definition": "max |z - x| per axis over the steady-state window",
        "cases": cases,
        "settings": settings,
    }


def _cell(v: float | None, pct: float | None = None) -> str:
    if v is None:
        return "diverged"
    text = f"{v:.3f}"
    if pct is not None:
        text += f" ({pct:.0f}%)"
    return text


def _table(title: str, names: tuple[str, str], report: dict[str, Any]) -> list[str]:
    c0, c1 = (report["cases"][n] for n in names)
    head = (
        f"{'axis':<10}| {'paper ' + names[0]:<18}| {'ours':<16}| "
        f"{'paper ' + names[1]:<20}| {'ours':<16}"
    )
    lines = [title, head, "-" * len(head)]
    for ax in AXES:
        unit = axis_unit(ax)
        cells = []
        for c in (c0, c1):
            pp = c["paper_pct"].get(ax)
            op = c["ours_pct"].get(ax)
            cells.append((_cell(c["paper"][ax], pp), _cell(c["ours"][ax], op)))
        lines.append(
            f"{ax + ' ' + unit:<10}| {cells[0][0]:<18}| {cells[0][1]:<16}| "
            f"{cells[1][0]:<20}| {cells[1][1]:<16}"
        )
    return lines


def format_tables(report: dict[str, Any]) -> str:
    """Human-readable Tables 1 and 2 with the settings that produced them."""
    out = _table(
        "Table 1. Maximum errors for station keeping (paper vs sdre-tune)",
        ("station", "station-dist"),
        report,
    )
    out.append("")
    out += _table(
        "Table 2. Maximum errors for trajectory tracking (paper vs sdre-tune)",
        ("spiral", "spiral-dist"),
        report,
    )
    out.append("")
    out.append("Settings:")
    out.append(f"  vehicle: {report['vehicle']} ({report['vehicle_description']})")
    out.append(f"  integrator: {report['integrator']}; engine: {report['engine']}")
    out.append(f"  compensator: {report['compensator']}")
    out.append(f"  errors: {report['error_definition']}; % of the vehicle's length, width, height")
    for name, st in report["settings"].items():
        c = report["cases"][name]
        w0, w1 = st["window"]
        peak = ", ".join(f"{v:.0f}" for v in c["peak_tau"])
        out.append(
            f"  {name}: limits {'on' if st['saturation'] else 'off'}, "
            f"Delta_f {'on' if st['disturbance'] else 'off'}, start {st['start']}, "
            f"heading {st['heading']}, window [{w0:g}, {w1:g}] s; "
            f"peak |tau| [{peak}]; {c['elapsed_s']:.1f} s to simulate"
        )
        q = " ".join(f"{v:g}" for v in st["Q"])
        r = " ".join(f"{v:g}" for v in st["R"])
        out.append(f"      Q = diag({q}), R = diag({r})")
        if c["diverged"]:
            out.append(f"      DIVERGED: {c['reason']}")
        if c.get("engine_stats"):
            es = c["engine_stats"]
            out.append(
                f"      fast engine: {es['steps']} warm-started Riccati solves; "
                f"full solves: {es['full_solves']} (fall-backs: {es['fallbacks']})"
            )
    return "\n".join(out)
