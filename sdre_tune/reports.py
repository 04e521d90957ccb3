"""Reports as text for the terminal (shared by the local and the service commands)."""

from __future__ import annotations

from typing import Any


def _plants_line(cspec: dict[str, Any]) -> str:
    """Where the conditions' plants came from (the identified covariance, or the ranges)."""
    if cspec.get("plants") == "identified":
        scale = cspec.get("covariance_scale", 1.0)
        return (
            f"plants: drawn from the vehicle file's identification (standard errors x {scale:g});"
            " the coefficients it does not cover keep their ranges"
        )
    ranges = ", ".join(f"{k} +-{v:g}" for k, v in sorted((cspec.get("ranges") or {}).items()))
    return f"plants: relative ranges {ranges or '(none)'}"


def certification_text(report: dict[str, Any]) -> str:
    """A certification report as a table: one column per gain set."""
    labels = list(report["gains"])
    lines = [
        f"certification on {report['conditions']} held-out conditions of {report['scenario']} "
        f"(seed {report['seed']}; {report['seconds']:.0f} s)",
        _plants_line(report.get("conditions_spec") or {}),
        f"{'':28}" + "".join(f"{lb[:24]:>26}" for lb in labels),
    ]
    for metric in ("position", "yaw", "variation", "applied_variation"):
        for q in ("median", "p90", "p99", "worst"):
            cells = []
            for lb in labels:
                v = report["gains"][lb]["metrics"][metric][q]
                cells.append(f"{'-' if v is None else format(v, '.4g'):>26}")
            lines.append(f"{metric + ' ' + q:28}" + "".join(cells))
    lines.append(
        f"{'diverged':28}" + "".join(f"{report['gains'][lb]['diverged']:>26}" for lb in labels)
    )
    worst = [report["gains"][lb].get("worst_case") for lb in labels]
    if all(w is not None for w in worst):
        runs = worst[0]["runs"]
        lines.append(f"worst case found (a search of {runs} runs within the ranges):")
        for metric in ("position", "yaw"):
            cells = [
                f"{'diverged' if w['diverged'] else format(w[metric], '.4g'):>26}" for w in worst
            ]
            lines.append(f"{'  ' + metric:28}" + "".join(cells))
    if report["spec"]:
        spec = ", ".join(f"{k}<={v:g}" for k, v in report["spec"].items())
        lines.append(f"spec {spec}; confidence {report['confidence']:.0%}:")
        for key, fmt in (
            ("meets_spec", "{:.1%}"),
            ("violations", "{}"),
            ("violation_bound", "{:.4f}"),
        ):
            lines.append(
                f"{'  ' + key:28}"
                + "".join(f"{fmt.format(report['gains'][lb][key]):>26}" for lb in labels)
            )
    return "\n".join(lines)
