"""The robust-tuning options shared by ``tune`` and ``studies create``."""

from __future__ import annotations

from typing import Any

import click


def robust_options(f: Any) -> Any:
    """The robust-tuning options of ``tune`` and ``studies create``."""
    for option in reversed(
        [
            click.option(
                "--conditions",
                "n_conditions",
                type=int,
                default=None,
                metavar="K",
                help="Evaluate every candidate under K conditions (robust tuning).",
            ),
            click.option(
                "--perturb-range",
                metavar="GROUP=H,...",
                help="Relative half-widths, e.g. added_mass=0.2,damping=0.3 (default: "
                "added mass 0.2, damping 0.3, inertia 0.1, buoyancy 0.01, z_b 0.2).",
            ),
            click.option(
                "--current-range", metavar="VX,VY,VZ", help="Largest current per axis, m/s."
            ),
            click.option(
                "--plants",
                metavar="ranges|identified[:SCALE]",
                help="Where the plants come from: the ranges (default), or the vehicle file's "
                "identification (sdre-tune identify), its standard errors times SCALE.",
            ),
            click.option(
                "--aggregate",
                metavar="mean|worst|cvar:ALPHA",
                help="Across conditions (default cvar:0.2, the mean of the worst 20 %).",
            ),
            click.option(
                "--adversarial",
                metavar="EVERY[,BUDGET[,MAX]]",
                help="Grow the conditions with the worst cases found: a search of BUDGET "
                "runs (16) every EVERY trials against the best, at most MAX added (4).",
            ),
        ]
    ):
        f = option(f)
    return f


def conditions_from_options(options: dict[str, Any]) -> dict[str, Any] | None:
    """Pop the robust options into a study spec's ``conditions`` (a one-line error if bad)."""
    from tuner.conditions import spec_from_options

    adversarial = options.pop("adversarial")
    try:
        out = spec_from_options(
            options.pop("n_conditions"),
            options.pop("perturb_range"),
            options.pop("current_range"),
            options.pop("aggregate"),
            options.pop("plants"),
        )
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None
    if adversarial is not None:
        parts = [p.strip() for p in adversarial.split(",")]
        if not 1 <= len(parts) <= 3 or not all(p.isdigit() for p in parts):
            raise click.BadParameter(
                f"expected EVERY[,BUDGET[,MAX]] (whole numbers), got {adversarial!r}",
                param_hint="--adversarial",
            )
        keys = ("every", "budget", "max_added")[: len(parts)]
        found = dict(zip(keys, map(int, parts), strict=True))
        out = {**(out or {"k": 16}), "adversarial": found}
    return out
