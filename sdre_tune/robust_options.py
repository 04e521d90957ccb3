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
        ]
    ):
        f = option(f)
    return f


def conditions_from_options(options: dict[str, Any]) -> dict[str, Any] | None:
    """Pop the robust options into a study spec's ``conditions`` (a one-line error if bad)."""
    from tuner.conditions import spec_from_options

    try:
        return spec_from_options(
            options.pop("n_conditions"),
            options.pop("perturb_range"),
            options.pop("current_range"),
            options.pop("aggregate"),
            options.pop("plants"),
        )
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None
