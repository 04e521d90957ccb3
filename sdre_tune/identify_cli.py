"""``sdre-tune identify``: a vehicle file fitted to a log of the vehicle, and the excitation
plan that makes such a log (``docs/how-to/identify.md``).

Its own module so that ``sdre_tune.cli`` stays the command line of simulation and tuning;
the heavy parts (SciPy's solvers, the compiled model) are imported when the command runs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

if TYPE_CHECKING:
    from sim_core.idlog import Actuators


def _write(path: str, text: str) -> None:
    p = Path(path)
    p.write_text(text, encoding="utf-8")


def _plan(vehicle: str, out: str | None, seconds: float, depth: float) -> None:
    import yaml

    from sim_core.idplan import excitation_plan
    from sim_core.vehicle import load_params

    params = load_params(vehicle)
    doc = excitation_plan(params, vehicle, seconds=seconds, depth=depth)
    text = yaml.safe_dump(doc, sort_keys=False, width=100)
    if out:
        _write(out, text)
        click.echo(f"wrote {out}: {doc['description']}")
    else:
        click.echo(text, nl=False)


def _human(report: dict[str, Any], out: str) -> str:
    lines = [f"identified {report['vehicle']}: wrote {out}"]
    lines.append(
        f"  fitted on {report['fitted_seconds']:.0f} s, checked on the last "
        f"{report['held_out_seconds']:.0f} s; {report['evaluations']} evaluations; "
        f"{report['solver']}"
    )
    lines.append("  parameter      value        std error   95 % interval")
    for p in report["parameters"]:
        lo, hi = p["interval_95"]
        flag = "" if p["identified"] else "   (not identified)"
        lines.append(
            f"  {p['name']:<12}{p['value']:>11.4g}  {p['std_error']:>11.3g}   "
            f"[{lo:.4g}, {hi:.4g}]{flag}"
        )
    lines.append("  held-back part, per channel: RMS / the fit's noise estimate (1 = noise)")
    parts = []
    for c in report["channels"]:
        ratio = c["held_out_rms_over_noise"]
        parts.append(f"{c['name']} {'-' if ratio is None else format(ratio, '.2f')}")
    lines.append("    " + ", ".join(parts))
    lines += [f"  warning: {w}" for w in report["warnings"]]
    return "\n".join(lines)


@click.command("identify")
@click.argument("log_file", metavar="LOG.csv", required=False)
@click.option(
    "--vehicle",
    required=True,
    metavar="NAME|FILE.toml",
    help="The start: its rigid body (mass, inertia), thrusters and size are kept, and the "
    "parameters not fitted.",
)
@click.option(
    "-o",
    "--output",
    "out",
    metavar="FILE",
    help="Where to write the fitted vehicle file (FILE.toml) or, with --plan, the mission.",
)
@click.option(
    "--fit",
    "fit_spec",
    default="all",
    show_default=True,
    metavar="GROUPS|NAMES",
    help="What to fit: all, or a comma list of added_mass, linear_damping, "
    "quadratic_damping, restoring and parameter names (X_u, W_minus_B, ...).",
)
@click.option(
    "--hold-out",
    type=float,
    default=0.2,
    show_default=True,
    metavar="SHARE",
    help="The last share of the log, kept back to check the fit on.",
)
@click.option(
    "--max-evaluations",
    type=click.IntRange(2, 1000),
    default=60,
    show_default=True,
    metavar="N",
    help="The output-error search's budget of evaluations per solve (a fit that needs more "
    "is refused, not written).",
)
@click.option(
    "--delay",
    type=float,
    metavar="S",
    help="A log of commands (X_cmd .. N_cmd): the delay between a command and its thrusters "
    "(s, a multiple of the log's step).",
)
@click.option(
    "--thruster-lag",
    metavar="T[,T x5]",
    help="A log of commands: the thrusters' first-order lag (s, one value or six).",
)
@click.option(
    "--thruster-rate-limit",
    metavar="R[,R x5]",
    help="A log of commands: the largest change of the applied wrench per second (N/s, N m/s).",
)
@click.option(
    "--no-saturation",
    is_flag=True,
    help="A log of commands: the thrusters do not clip them at the start file's limits.",
)
@click.option("--name", metavar="NAME", help="The fitted vehicle's name (default the start's).")
@click.option("--report", "report_file", metavar="FILE.json", help="Write the fit report.")
@click.option("--json", "as_json", is_flag=True, help="Print the fit report as JSON.")
@click.option("--plan", is_flag=True, help="Write an excitation plan (a mission) instead.")
@click.option("--seconds", type=float, default=300.0, show_default=True, help="The plan's length.")
@click.option("--depth", type=float, default=5.0, show_default=True, help="The plan's depth, m.")
def identify_cmd(
    log_file: str | None,
    vehicle: str,
    out: str | None,
    fit_spec: str,
    hold_out: float,
    max_evaluations: int,
    delay: float | None,
    thruster_lag: str | None,
    thruster_rate_limit: str | None,
    no_saturation: bool,
    name: str | None,
    report_file: str | None,
    as_json: bool,
    plan: bool,
    seconds: float,
    depth: float,
) -> None:
    """Fit a vehicle file to LOG.csv (docs/reference/logs.md), or write an excitation plan."""
    if plan:
        if log_file:
            raise click.UsageError("--plan writes a plan: give no LOG.csv")
        _plan(vehicle, out, seconds, depth)
        return
    if not log_file:
        raise click.UsageError("give LOG.csv (or --plan)")
    if not out or not out.endswith(".toml"):
        raise click.UsageError("give -o FITTED.toml: where the fitted vehicle file goes")
    from sim_core.identification import fit_names, identify_vehicle
    from sim_core.idlog import read_log
    from sim_core.vehicle import load_params, vehicle_toml

    names = fit_names(fit_spec)
    start = load_params(vehicle)
    log = read_log(log_file)
    actuators = _actuators(delay, thruster_lag, thruster_rate_limit, no_saturation)
    found = identify_vehicle(
        log,
        start,
        names,
        hold_out=hold_out,
        name=name,
        log_name=Path(log_file).name,
        max_evaluations=max_evaluations,
        actuators=actuators,
    )
    report = found.report()
    header = (
        f"{found.vehicle.name}: identified by sdre-tune identify from {Path(log_file).name}\n"
        f"start: {vehicle}; fitted: {', '.join(found.names)}\n"
        "each fitted value +- its standard error (1 SE):\n"
        + "\n".join(
            f"  {n} = {v:.6g} +- {s:.3g}"
            for n, v, s in zip(found.names, found.values, found.std_errors, strict=True)
        )
    )
    # Written only now: a fit that failed above leaves no file behind.
    _write(out, vehicle_toml(found.vehicle, header))
    if report_file:
        _write(report_file, json.dumps(report, indent=2, allow_nan=False))
    if as_json:
        click.echo(json.dumps(report, allow_nan=False))
    else:
        click.echo(_human(report, out))


def _actuators(
    delay: float | None, lag: str | None, rate: str | None, no_saturation: bool
) -> Actuators | None:
    """The actuator model of a log of commands from the options (None when none is given)."""
    from sdre_tune.mission_options import numbers  # the loop options' own parser
    from sim_core.idlog import actuators_of

    if delay is None and lag is None and rate is None and not no_saturation:
        return None
    return actuators_of(
        {
            "delay": delay or 0.0,
            "thruster_lag": numbers(lag, "--thruster-lag", (1, 6)),
            "thruster_rate_limit": numbers(rate, "--thruster-rate-limit", (1, 6)),
            "saturation": not no_saturation,
        }
    )


def register(cli: click.Group) -> None:
    """Add ``identify`` to the ``sdre-tune`` group."""
    cli.add_command(identify_cmd)


__all__ = ["identify_cmd", "register"]
