"""The ``--mission`` and ``--vehicle`` options of ``tune``, ``studies create`` and
``certify``, the study-spec fields they become (``tuner.missions``), the ``--warm-start``
option of ``tune`` and ``studies create`` (``tuner.starts``), and the parser of the loop
options' comma-separated numbers (``simulate``'s and ``identify``'s)."""

from __future__ import annotations

from typing import Any

import click


def mission_options(f: Any) -> Any:
    """``--mission FILE.yaml`` (repeatable) and ``--vehicle NAME|FILE.toml``."""
    for option in reversed(
        [
            click.option(
                "--mission",
                "mission_files",
                multiple=True,
                metavar="FILE.yaml",
                help="A mission file to tune on (repeatable; docs/reference/missions.md).",
            ),
            click.option(
                "--vehicle",
                "vehicle",
                metavar="NAME|FILE.toml",
                help="The vehicle every scenario flies: bundled (proteo, bluerov2-heavy, ...) "
                "or a vehicle file (docs/reference/vehicles.md).",
            ),
        ]
    ):
        f = option(f)
    return f


def warm_start_option(f: Any) -> Any:
    """``--warm-start STUDY[:N]`` (checked by the study's spec and, against the storage, when
    the study is made)."""
    return click.option(
        "--warm-start",
        "warm_start",
        metavar="STUDY[:N]",
        default=None,
        help="Start from the N best candidates (default 10) of another study on the same "
        "storage (another scenario, mission or vehicle allowed).",
    )(f)


def spec_fields(options: dict[str, Any], names: list[str]) -> dict[str, Any]:
    """Pop the options into ``scenarios``, ``missions`` and ``vehicle`` of a study spec: the
    missions' names first, then the named scenarios. Files are read here, so the spec is
    self-contained (a samples CSV inlined); problems are one-line errors."""
    from tuner.missions import mission_from_file, vehicle_from_file

    files = options.pop("mission_files") or ()
    vehicle = options.pop("vehicle")
    missions = [mission_from_file(p) for p in files]
    out: dict[str, Any] = {
        "scenarios": [m["name"] for m in missions] + names,
        "missions": missions,
    }
    if vehicle is not None:
        out["vehicle"] = vehicle_from_file(vehicle)
    if not out["scenarios"]:
        raise click.UsageError("name a scenario (--scenario) or give a mission (--mission)")
    return out


def numbers(value: str | None, option: str, counts: tuple[int, ...]) -> list[float] | None:
    """``1,2,3`` as floats, with a count in ``counts``; a one-line error otherwise."""
    if value is None:
        return None
    try:
        out = [float(p) for p in value.split(",")]
    except ValueError:
        raise click.BadParameter(f"expected numbers separated by commas, got {value!r}") from None
    if len(out) not in counts:
        want = " or ".join(str(c) for c in counts)
        raise click.BadParameter(f"{option} takes {want} numbers, got {len(out)}")
    return out
