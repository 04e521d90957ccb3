"""The objective's options of ``tune`` and ``studies create``: ``--weight NAME=W`` (repeatable),
``--peak-cap X`` and ``--failure-value V``, the CLI's way to every setting of a study's
``objective`` (``tuner.objective.ObjectiveSpec``) beside ``--objective scalar|multi``."""

from __future__ import annotations

from typing import Any

import click


def _weights(
    ctx: click.Context, param: click.Parameter, value: tuple[str, ...]
) -> dict[str, float]:
    from tuner.objective import ObjectiveWeights

    known = list(ObjectiveWeights.model_fields)
    out: dict[str, float] = {}
    for item in value:
        name, sep, w = item.partition("=")
        if not sep or name.strip() not in known:
            raise click.BadParameter(f"{item!r}: give NAME=W with NAME one of {', '.join(known)}")
        try:
            out[name.strip()] = float(w)
        except ValueError:
            raise click.BadParameter(f"{item!r}: {w!r} is not a number") from None
    return out


def objective_options(f: Any) -> Any:
    """``--weight``, ``--peak-cap``, ``--failure-value`` (checked by the study's spec)."""
    f = click.option(
        "--failure-value",
        type=float,
        default=None,
        metavar="V",
        help="Score a diverging candidate V (scalar objective, 10 .. 1e12) instead of "
        "leaving it a failed trial.",
    )(f)
    f = click.option(
        "--peak-cap",
        type=float,
        default=None,
        metavar="X",
        help="Largest peak effort allowed, a multiple of the paper's (a penalty above it).",
    )(f)
    return click.option(
        "--weight",
        "weights",
        multiple=True,
        metavar="NAME=W",
        callback=_weights,
        help="Weight of a term of the scalar objective, e.g. variation=0.5 (repeatable; "
        "terms: error, attitude, iae, energy, peak, saturation, variation, applied_variation).",
    )(f)


def objective_from_options(kind: str, options: dict[str, Any]) -> dict[str, Any]:
    """The study's ``objective`` from ``--objective`` and the options above (popped)."""
    out: dict[str, Any] = {"kind": kind}
    weights = options.pop("weights", None) or {}
    if weights:
        out["weights"] = weights
    for key in ("peak_cap", "failure_value"):
        value = options.pop(key, None)
        if value is not None:
            out[key] = value
    return out
