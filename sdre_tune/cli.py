"""The ``sdre-tune`` command line.

Every failure a user can cause (a bad flag, a missing or malformed gains file, an unknown
scenario) ends with one line on stderr, ``sdre-tune: error: ...``, and a non-zero exit;
no traceback. Set ``SDRE_TUNE_DEBUG=1`` to see the traceback of an unexpected error.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from sdre_tune.export_options import export_format_options
from sdre_tune.identify_cli import register as register_identify_command
from sdre_tune.mission_options import mission_options, numbers, spec_fields, warm_start_option
from sdre_tune.objective_options import objective_from_options, objective_options
from sdre_tune.reports import certification_text
from sdre_tune.robust_options import conditions_from_options, robust_options
from sdre_tune.service_cli import register as register_service_commands
from sim_core import (
    Scenario,
    SimulationResult,
    Vehicle,
    get_scenario,
    scenario_names,
    simulate,
)
from sim_core.engines import ENGINES
from sim_core.loop_settings import LOOP, LOOP_SETTINGS, PLUGIN_SETTINGS, describe
from sim_core.names import AXES, FORCES, POSITION_AXES, axis_unit
from tuner.candidate import Candidate, load_candidate, with_defaults

#: Exit codes: 1 for invalid input the program understood, 2 for command-line usage errors
#: (click's convention), 3 for an unexpected internal error.
EXIT_INPUT = 1
EXIT_USAGE = 2
EXIT_INTERNAL = 3


def _resolve_gains(spec: str, scenario: Scenario) -> Candidate:
    # "paper" and "baseline" both name the scenario's baseline (the paper's for its cases).
    if spec in ("paper", "baseline"):
        return Candidate(scenario.paper_gains)
    return load_candidate(spec)


def _parse_window(value: str | None) -> tuple[float, float] | None:
    if value is None:
        return None
    parts = value.replace(",", ":").split(":")
    try:
        t0, t1 = (float(p) for p in parts)
    except ValueError:
        raise click.BadParameter(f"expected T0:T1 in seconds, got {value!r}") from None
    return (t0, t1)


def _loop_spec(opts: dict[str, Any]) -> tuple[dict[str, Any], str | None, str | None]:
    """The realistic-loop options as the mapping ``tuner.loop.LoopSpec`` takes (the REST
    API's ``loop``; only the options given), and the plant and sensors when they were given
    as files (TOML), which a spec does not hold. Pops the options from ``opts``."""
    from sim_core.realism import parse_groups, parse_perturb

    opts = {s.name: opts.pop(s.name) for s in LOOP_SETTINGS}
    sensors, plant = opts.pop("sensors"), opts.pop("plant")
    sensor_noise, sensor_bias = opts.pop("sensor_noise"), opts.pop("sensor_bias")
    suite_file = sensors if sensors is not None and sensors.endswith(".toml") else None
    spec: dict[str, Any] = {"sensors": None if suite_file else sensors}
    if sensor_noise is not None:
        spec["sensor_noise"] = dict(
            zip(("pos", "vel", "ang", "rate"), parse_groups(sensor_noise), strict=True)
        )
        # Groups left out keep the preset's value (or 0 without one).
        given = {p.split("=")[0].strip() for p in sensor_noise.split(",") if "=" in p}
        spec["sensor_noise"] = {k: v for k, v in spec["sensor_noise"].items() if k in given}
    if sensor_bias is not None:
        spec["sensor_bias"] = dict(
            zip(
                ("pos", "vel", "ang", "rate"), parse_groups(sensor_bias, "sensor bias"), strict=True
            )
        )
    spec["thruster_lag"] = numbers(opts.pop("thruster_lag"), "--thruster-lag", (1, 6))
    rate = opts.pop("thruster_rate_limit")
    spec["thruster_rate_limit"] = numbers(rate, "--thruster-rate-limit", (1, 6))
    spec["current"] = numbers(opts.pop("current"), "--current", (3,))
    perturb = opts.pop("perturb")
    if perturb is not None:
        spec["perturb"] = parse_perturb(perturb)
    for s in PLUGIN_SETTINGS:  # a plug-in's numbers (its number, integer or choice: below)
        if s.shape in ("axes", "vector3"):
            counts = (1, 6) if s.shape == "axes" else (3,)
            spec[s.name] = numbers(opts.pop(s.name), s.option, counts)
    spec.update(opts)  # the settings of one number or one name, as they are
    plant_file = plant if plant is not None and plant.endswith(".toml") else None
    if plant is not None and plant_file is None:
        spec["plant"] = plant
    return {k: v for k, v in spec.items() if v is not None}, plant_file, suite_file


def _loop_overrides(**opts: Any) -> dict[str, Any]:
    """Scenario overrides of the realistic-loop options (the same rules as the REST API's
    ``loop``; a plant and the sensors may also be TOML files here)."""
    from sim_core.sensors import load_suite
    from tuner.loop import LoopSpec

    spec, plant, suite_file = _loop_spec(opts)
    out = LoopSpec.parse(spec).overrides()
    if plant is not None:
        out["plant"] = plant  # a bundled name or a TOML file (checked when loaded)
    if suite_file is not None:
        load_suite(suite_file)  # a bad file is one line here
        out["sensor_suite"] = suite_file
    return out


def _loop_option(name: str) -> Any:
    """``simulate``'s option for a loop setting, from its description (sim_core.loop_settings)."""
    s = LOOP[name]
    if name == "sensors":  # a preset or a suite's TOML file
        metavar = "|".join(s.choices) + "|FILE.toml"
        return click.option(s.option, metavar=metavar, help=describe(name))
    if s.shape == "choice":
        return click.option(s.option, type=click.Choice(list(s.choices)), help=describe(name))
    kind = {"integer": int, "number": float}.get(s.shape, str)
    return click.option(s.option, type=kind, metavar=s.metavar or None, help=describe(name))


#: The realistic-loop options of ``simulate``: one per loop setting.
_loop_options = [_loop_option(s.name) for s in LOOP_SETTINGS]


def _with_loop_options(f: Any) -> Any:
    for option in reversed(_loop_options):
        f = option(f)
    return f


def _scenario_from_options(base: Scenario, **opts: Any) -> Scenario:
    # None is "not given", except for the suite, where it is "no suite" (a preset replaces it).
    overrides = {k: v for k, v in opts.items() if v is not None or k == "sensor_suite"}
    return base.with_overrides(**overrides) if overrides else base


def _scenario_or_mission(
    name: str | None, mission_file: str | None, vehicle: str | None
) -> Scenario:
    """The scenario of ``--scenario NAME`` or ``--mission FILE``, flown by ``--vehicle``
    (a mission's Bryson baseline is computed for the vehicle flown)."""
    from sim_core.mission import load_mission

    if (name is None) == (mission_file is None):
        raise click.UsageError("give --scenario NAME or --mission FILE.yaml (one of the two)")
    if mission_file is not None:
        return load_mission(mission_file, vehicle=_vehicle_option(vehicle))
    sc = get_scenario(str(name))
    return sc.with_overrides(vehicle=_vehicle_option(vehicle)) if vehicle else sc


def _vehicle_option(vehicle: str | None) -> Any:
    """A ``--vehicle`` value as the scenario's vehicle: a bundled name, or a file's parameters."""
    from sim_core.vehicle import load_params

    if vehicle is None:
        return None
    params = load_params(vehicle)  # a bad file is a one-line error here, naming the field
    return vehicle if Path(vehicle).suffix != ".toml" else params


def _baseline_label(sc: Scenario) -> str:
    """What the baseline gains are called in reports: the paper's for its (bundled)
    scenarios, else the mission's baseline."""
    if sc.name in scenario_names() and sc.vehicle_name.startswith("proteo"):
        return "paper"
    return "baseline (Bryson)" if sc.baseline == "bryson" else "baseline"


#: The engine choice shared by simulate and reproduce (both engines compute the same run).
_engine_option = click.option(
    "--engine",
    type=click.Choice(list(ENGINES)),
    default="fast",
    show_default=True,
    help="fast: compiled warm-start engine; reference: SciPy's full solve at every step.",
)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="sdre-tune")
def cli() -> None:
    """Tune the Q/R weights of the Proteo HROV's SDRE controller (COB-2021-0395)."""


@cli.command("simulate")
@click.option(
    "--scenario",
    "scenario_name",
    metavar="NAME",
    help=f"One of: {', '.join(scenario_names())} (or --mission).",
)
@click.option(
    "--mission",
    "mission_file",
    metavar="FILE.yaml",
    help="A mission file instead of a named scenario (docs/reference/missions.md).",
)
@click.option(
    "--gains",
    "gains_spec",
    default="paper",
    show_default=True,
    metavar="paper|baseline|FILE.yaml",
    help="The baseline weights (the paper's for its scenarios), or a gains YAML file.",
)
@click.option("--duration", type=float, metavar="S", help="Horizon in seconds (default 60).")
@click.option("--no-saturation", is_flag=True, help="Remove the thruster limits.")
@click.option(
    "--saturation",
    "force_saturation",
    is_flag=True,
    help="Impose the thruster limits (e.g. on the spiral, which has them off).",
)
@click.option(
    "--disturbance/--no-disturbance",
    default=None,
    help="Switch the ocean/umbilical disturbance Delta_f on or off.",
)
@click.option(
    "--disturbance-known",
    is_flag=True,
    default=None,
    help="Feed Delta_f to the compensator as well.",
)
@click.option("--start", type=click.Choice(["origin", "path"]), help="Initial state.")
@click.option("--heading", type=click.Choice(["fixed", "path", "given"]), help="Desired yaw law.")
@click.option("--window", metavar="T0:T1", help="Steady-state window in s.")
@click.option(
    "--vehicle",
    metavar="NAME|FILE.toml",
    help="The vehicle flown: proteo (default), proteo-paper-literal, bluerov2-heavy, or a "
    "vehicle file (docs/reference/vehicles.md).",
)
@_with_loop_options
@_engine_option
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")
@click.option(
    "--plot",
    "plot_dir",
    type=click.Path(file_okay=False),
    metavar="DIR",
    help="Write PNG figures like the paper's Figures 3-10 into DIR.",
)
@click.option(
    "--save",
    "save_path",
    type=click.Path(dir_okay=False),
    metavar="FILE",
    help="Save the trajectory: FILE.csv as CSV, otherwise .npz.",
)
@click.option(
    "--save-log",
    "log_path",
    type=click.Path(dir_okay=False),
    metavar="LOG.csv",
    help="Save what the vehicle's logger would have kept (the sensors' streams at their "
    "rates, the applied wrench): the log `sdre-tune identify` reads.",
)
@click.option(
    "--log-wrench",
    type=click.Choice(["applied", "commands", "both"]),
    default="applied",
    show_default=True,
    help="What --save-log writes of the thrust: the wrench applied (X .. N), the commands "
    "sent to the thrusters (X_cmd .. N_cmd), or both.",
)
def simulate_cmd(
    scenario_name: str | None,
    mission_file: str | None,
    gains_spec: str,
    duration: float | None,
    no_saturation: bool,
    force_saturation: bool,
    disturbance: bool | None,
    disturbance_known: bool | None,
    start: str | None,
    heading: str | None,
    window: str | None,
    vehicle: str | None,
    engine: str,
    as_json: bool,
    plot_dir: str | None,
    save_path: str | None,
    log_path: str | None,
    log_wrench: str,
    **loop: Any,
) -> None:
    """Run one closed-loop scenario and report its errors, efforts and energy."""
    if no_saturation and force_saturation:
        raise click.UsageError("--no-saturation and --saturation exclude each other")
    saturation = False if no_saturation else (True if force_saturation else None)
    loop_overrides = _loop_overrides(**loop)
    scenario = _scenario_from_options(
        _scenario_or_mission(scenario_name, mission_file, vehicle),
        duration=duration,
        saturation=saturation,
        disturbance=disturbance,
        disturbance_known=disturbance_known,
        start=start,
        heading=heading,
        window=_parse_window(window),
        **loop_overrides,
    )
    cand = _resolve_gains(gains_spec, scenario)
    model = Vehicle.load(scenario.vehicle)
    # A gains file's parameter groups change the loop it flies (tuner.candidate); an option
    # given on the command line still wins (``--estimator none`` with a file that has a
    # ``filter:`` section flies no filter).
    scenario = _scenario_from_options(cand.adjust(scenario), **loop_overrides)
    result = simulate(scenario, cand.gains, vehicle=model, engine=engine)
    if save_path:
        result.save(save_path)
    if log_path:
        from sim_core.idlog import log_of_run, log_text

        Path(log_path).write_text(log_text(log_of_run(result, log_wrench)), encoding="utf-8")
    if plot_dir:
        from sdre_tune.plots import plot_result  # matplotlib only when asked for

        plot_result(result, plot_dir, model.tau_max)
    if as_json:
        click.echo(json.dumps(result.summary()))
    else:
        click.echo(_human_summary(result, gains_spec))


def _fmt(v: float | None, spec: str = ".4f") -> str:
    return "-" if v is None or v != v else format(v, spec)


def _human_summary(res: SimulationResult, gains_spec: str) -> str:
    s = res.summary()
    sc = res.scenario
    lines = [
        f"scenario {sc.name}: {sc.description or sc.reference}",
        f"  gains {_baseline_label(sc) if gains_spec in ('paper', 'baseline') else gains_spec}"
        f"; vehicle {sc.vehicle_name}; {sc.duration:g} s, dt {sc.dt:g} s; "
        f"limits {'on' if sc.saturation else 'off'}; "
        f"Delta_f {'on' if sc.disturbance else 'off'}",
    ]
    if sc.realistic:
        lines.append("  loop: " + _loop_line(sc))
    if res.diverged:
        lines.append(f"  DIVERGED at t = {_fmt(res.t_diverged, '.2f')} s: {res.reason}")
    w0, w1 = s["window"]
    lines.append(f"  max |error| over [{w0:g}, {w1:g}] s:")
    for ax in AXES:
        unit = axis_unit(ax)
        pct = s["max_error_pct"].get(ax)
        extra = f"  ({_fmt(pct, '.1f')} % of size)" if pct is not None else ""
        lines.append(f"    {ax:<6}{_fmt(s['max_error'][ax])} {unit}{extra}")
    lines.append("  peak |tau|: " + ", ".join(f"{v:.1f}" for v in s["peak_tau"]) + " (N, N m)")
    lines.append(
        f"  energy {s['energy']:.4g}; saturated {100 * s['saturated_fraction']:.1f} %"
        f" of steps; IAE(position) {s['iae_position']:.4g} m s"
    )
    xyz = ", ".join(f"{v:.3g}" for v in s["tau_variation"][:3])
    applied = ", ".join(f"{v:.3g}" for v in s["tau_applied_variation"][:3])
    lines.append(f"  force variation X, Y, Z: sent {xyz}; applied {applied} (N/s)")
    lines.append(f"  simulated in {res.elapsed_s:.2f} s ({res.engine} engine)")
    return "\n".join(lines)


def _loop_line(sc: Scenario) -> str:
    """The realistic-loop settings of a scenario, in one line."""
    parts = []
    if sc.sensor_suite is not None:
        parts.append(f"sensors {sc.sensor_suite}, seed {sc.noise_seed}")
    if sc.estimator != "none":
        parts.append(f"estimator {sc.estimator}")
    if sc.command != "plain":
        parts.append(f"command {sc.command}")
    if sc.feedforward != 0.0:
        parts.append(f"feedforward {sc.feedforward:g}")
    if sc.solve_steps > 1:
        parts.append(f"Riccati solved every {sc.solve_steps * sc.dt:g} s")
    if sc.sensor_suite is None and sc.has_sensor_error:
        noise = ", ".join(f"{v:.3g}" for v in sc.sensor_noise)
        parts.append(f"sensor noise (pos, vel, ang, rate) {noise}, seed {sc.noise_seed}")
        if any(sc.sensor_bias):
            parts.append("bias " + ", ".join(f"{v:.3g}" for v in sc.sensor_bias))
    if sc.delay_steps:
        parts.append(f"delay {sc.delay:g} s")
    if any(sc.thruster_lag):
        lags = ", ".join(f"{v:g}" for v in sorted(set(sc.thruster_lag)))
        parts.append(f"thruster lag {lags} s")
    if sc.thruster_rate_limit is not None:
        parts.append("rate limit " + ", ".join(f"{v:g}" for v in sc.thruster_rate_limit))
    units = sc.thrusters()
    if units is not None:
        parts.append(f"allocation {sc.allocation} on {len(units.units)} thrusters")
    if sc.plant is not None:
        parts.append(f"plant {sc.plant}")
    if sc.perturb:
        parts.append("perturbed " + ", ".join(f"{k} x{v:g}" for k, v in sc.perturb))
    if sc.has_current:
        parts.append("current " + ", ".join(f"{v:g}" for v in sc.current) + " m/s")
    return "; ".join(parts)


@cli.group("vehicle")
def vehicle_group() -> None:
    """Vehicle files: check what the model reads from one."""


@vehicle_group.command("check")
@click.argument("vehicle", metavar="NAME|FILE.toml")
@click.option("--json", "as_json", is_flag=True, help="Print what was read as JSON.")
def vehicle_check_cmd(vehicle: str, as_json: bool) -> None:
    """Validate a vehicle file (or a bundled vehicle) and print what it says."""
    from sim_core.vehicle import load_params

    p = load_params(vehicle)
    info = p.summary()
    if as_json:
        click.echo(json.dumps(info, indent=2))
        return
    lines = [
        f"vehicle {p.name}: {p.description}" if p.description else f"vehicle {p.name}",
        f"  source: {p.citation or '(not given)'}",
        f"  m {p.m:g} kg; weight {p.weight:g} N, buoyancy {p.buoyancy:g} N "
        f"(net {p.buoyancy - p.weight:+.3g} N); r_b {list(p.r_b)} m",
        f"  inertia {list(p.inertia)} kg m^2; M = M_RB + M_A diagonal "
        + "["
        + ", ".join(f"{v:.4g}" for v in p.mass_diagonal)
        + "]",
        "  linear damping   " + ", ".join(f"{k} {v:g}" for k, v in info["linear_damping"].items()),
        "  quadratic damping "
        + ", ".join(f"{k} {v:g}" for k, v in info["quadratic_damping"].items()),
        ("  axis capacity    " if p.thrusters is not None else "  thruster limits  ")
        + ", ".join(f"{a} {v:.4g}" for a, v in zip(FORCES, p.tau_max, strict=True))
        + " (N, N m)",
        *_thruster_lines(p),
        "  size             "
        + " x ".join(f"{v:g}" for v in p.size)
        + " m (length x width x height)",
    ]
    if p.energy_injecting_damping:
        lines.append("  note: damping that injects energy is declared on purpose")
    click.echo("\n".join(lines))


def _thruster_lines(p: Any) -> list[str]:
    """``vehicle check``'s lines of the thrusters (or of the box's lag)."""
    if p.thrusters is None:
        return [f"  thruster lag     {list(p.thruster_lag) if p.thruster_lag else '(not given)'}"]
    box = p.full_scale
    out = [
        "  always given     "
        + ", ".join(f"{a} {v:.4g}" for a, v in zip(FORCES, box, strict=True))
        + " (N, N m: the box they give in any mix of axes; Bryson's rule takes it)",
        f"  thrusters        {len(p.thrusters.units)} (allocation: scale or lsq flies them)",
    ]
    for t in p.thrusters.units:
        extra = f", rate {t.rate_limit:g} N/s" if t.rate_limit is not None else ""
        extra += ", curve" if t.curve is not None else ""
        out.append(
            f"    {t.name}: at {list(t.position)} m, along "
            f"[{', '.join(f'{v:.4g}' for v in t.direction)}], {t.reverse:g}..{t.forward:g} N, "
            f"dead band {t.dead_band:g} N, lag {t.time_constant:g} s{extra}"
        )
    return out


@cli.group("mission")
def mission_group() -> None:
    """Mission files: check what a scenario reads from one."""


@mission_group.command("check")
@click.argument("mission_file", metavar="FILE.yaml")
@click.option("--vehicle", metavar="NAME|FILE.toml", help="The vehicle flown.")
@click.option("--json", "as_json", is_flag=True, help="Print what was read as JSON.")
def mission_check_cmd(mission_file: str, vehicle: str | None, as_json: bool) -> None:
    """Validate a mission file and print the scenario it makes."""
    import numpy as np

    sc = _scenario_or_mission(None, mission_file, vehicle)
    z = sc.reference_trajectory(np.arange(sc.n_steps + 1, dtype=np.float64) * sc.dt)
    extent = {
        a: [float(z[:, 2 * i].min()), float(z[:, 2 * i].max())] for i, a in enumerate(POSITION_AXES)
    }
    info: dict[str, Any] = {
        "name": sc.name,
        "description": sc.description,
        "reference": sc.reference,
        "vehicle": sc.vehicle_name,
        "duration": sc.duration,
        "dt": sc.dt,
        "heading": sc.heading,
        "start": sc.start,
        "saturation": sc.saturation,
        "disturbance": sc.disturbance,
        "loop": sc.loop_summary(),
        "baseline": sc.baseline,
        "baseline_gains": sc.paper_gains.to_dict(),
        "path_length": float(np.sum(np.linalg.norm(np.diff(z[:, 0:6:2], axis=0), axis=1))),
        "max_speed": float(np.max(np.linalg.norm(z[:, 1:6:2], axis=1))),
        "extent": extent,
    }
    if as_json:
        click.echo(json.dumps(info, indent=2))
        return
    ext = extent
    click.echo(
        "\n".join(
            [
                f"mission {sc.name}: {sc.description or sc.reference}",
                f"  reference {sc.reference}, heading {sc.heading}, start {sc.start}; "
                f"{sc.duration:g} s at dt {sc.dt:g} s ({sc.n_steps} steps)",
                f"  path {info['path_length']:.2f} m, top speed {info['max_speed']:.3f} m/s; "
                + ", ".join(f"{a} {lo:.2f}..{hi:.2f} m" for a, (lo, hi) in ext.items()),
                f"  vehicle {sc.vehicle_name}; thruster limits {'on' if sc.saturation else 'off'}"
                f"; disturbance {'on' if sc.disturbance else 'off'}",
                f"  loop: {_loop_line(sc)}",
                f"  baseline gains ({sc.baseline}): Q = ["
                + ", ".join(f"{v:.4g}" for v in sc.paper_gains.q)
                + "], R = ["
                + ", ".join(f"{v:.4g}" for v in sc.paper_gains.r)
                + "]",
            ]
        )
    )


@cli.command("reproduce")
@click.option(
    "--vehicle",
    default="proteo",
    show_default=True,
    metavar="NAME|FILE.toml",
    help="Parameter set (proteo-paper-literal: Table 3's printed signs).",
)
@click.option("--duration", type=float, metavar="S", help="Horizon in seconds (default 60).")
@_engine_option
@click.option("--json", "as_json", is_flag=True, help="Print the comparison as JSON.")
def reproduce_cmd(vehicle: str, duration: float | None, engine: str, as_json: bool) -> None:
    """Print Tables 1 and 2 of the paper beside this project's figures for its gains."""
    from sdre_tune.reproduce import format_tables, run_reproduction

    report = run_reproduction(
        vehicle=vehicle,
        duration=duration,
        engine=engine,
        progress=None if as_json else _progress,
    )
    click.echo(json.dumps(report) if as_json else format_tables(report))


@cli.command("tune")
@click.option(
    "--scenario",
    "scenarios",
    default="",
    metavar="NAME[,NAME...]",
    help="Scenario(s) the candidates are scored on (with or instead of --mission).",
)
@mission_options
@click.option(
    "--sampler",
    default="tpe",
    show_default=True,
    help="tpe, cmaes, gp, nsga2, qmc, random, ga (genetic) or hill (hill climbing).",
)
@click.option(
    "--trials",
    "n_trials",
    type=int,
    default=100,
    show_default=True,
    help="Trial budget of the study (a resume counts the trials already run).",
)
@click.option("--seed", type=int, help="Seed of the sampler.")
@click.option(
    "--storage",
    default=None,
    metavar="URL",
    help="Optuna storage URL (default sqlite:///sdre-tune.db in this folder).",
)
@click.option(
    "--study",
    "study_name",
    metavar="NAME",
    help="Study name; rerunning with the same name resumes it.",
)
@click.option("--jobs", type=int, default=1, show_default=True, help="Trials run in parallel.")
@click.option(
    "--objective",
    "objective_kind",
    type=click.Choice(["scalar", "multi"]),
    default="scalar",
    show_default=True,
    help="scalar: weighted sum; multi: (error, energy) Pareto front.",
)
@objective_options
@click.option(
    "--space",
    "space_file",
    metavar="FILE.yaml",
    help="Search space: bounds, fixed and tied entries, overall scale.",
)
@click.option(
    "--pruner",
    type=click.Choice(["median", "halving", "wilcoxon", "none"]),
    default="median",
    show_default=True,
    help="Pruner for hopeless candidates (scalar objective; wilcoxon: over conditions).",
)
@click.option(
    "--group",
    "groups",
    multiple=True,
    metavar="NAME",
    help="Also tune this parameter group with the gains (see 'sdre-tune groups'); repeatable.",
)
@click.option("--duration", type=float, metavar="S", help="Override the scenarios' horizon.")
@warm_start_option
@robust_options
@click.option(
    "--export",
    "export_file",
    metavar="FILE",
    help="Write the best gains (with provenance) to FILE at the end, in --format.",
)
@export_format_options
@click.option("--no-progress", is_flag=True, help="No progress bar (for logs).")
@_with_loop_options
def tune_cmd(jobs: int, **options: Any) -> None:
    """Search the diagonal Q/R weights with an Optuna study; resumable by name.

    The loop options are simulate's: they become the study's ``loop`` (a mission's
    ``loop:`` and the REST API's ``loop`` say the same), on top of each scenario's own."""
    from sdre_tune.tuning import run_tune_command

    if jobs < 1:
        raise click.BadParameter("must be at least 1", param_hint="--jobs")
    loop, plant_file, suite_file = _loop_spec(options)
    if plant_file is not None or suite_file is not None:
        option = "--plant" if plant_file is not None else "--sensors"
        raise click.BadParameter(
            "a study's loop names a bundled parameter set or sensor preset, not a file (its "
            "spec must be whole without the files; put the vehicle in a mission or --vehicle)",
            param_hint=option,
        )
    options["loop"] = loop or None
    options["conditions"] = conditions_from_options(options)
    options["objective"] = objective_from_options(options.pop("objective_kind"), options)
    names = [s.strip() for s in options.pop("scenarios").split(",") if s.strip()]
    fields = spec_fields(options, names)
    progress = not options.pop("no_progress")
    run_tune_command(jobs=jobs, progress=progress, **fields, **options)


@cli.command("groups")
@click.option("--json", "as_json", is_flag=True, help="Print the groups as JSON.")
def groups_cmd(as_json: bool) -> None:
    """List the parameter groups a study can tune with the gains (``--group NAME``)."""
    from tuner.candidate import gains_json, get_group, group_names

    groups = [gains_json(), *(get_group(n).to_json() for n in group_names())]
    if as_json:
        click.echo(json.dumps(groups, indent=2))
        return
    for g in groups:
        click.echo(f"{g['name']}: {g['title']}")
        for e in g["entries"]:
            rng = (
                ""
                if e["low"] is None
                else f" [{e['low']:g}, {e['high']:g}], default {e['default']:g}"
            )
            click.echo(
                f"  {e['name'] if g['name'] == 'gains' else g['name'] + '.' + e['name']}"
                f" ({e['unit']}){rng}: {e['help']}"
            )


@cli.command("certify")
@click.argument("gains_file", metavar="GAINS.yaml")
@click.option("--scenario", "scenario_name", metavar="NAME", help="Scenario (or --mission).")
@click.option("--mission", "mission_file", metavar="FILE.yaml", help="A mission file.")
@click.option("--vehicle", metavar="NAME|FILE.toml", help="The vehicle flown.")
@click.option(
    "--conditions",
    "n",
    type=int,
    default=1000,
    show_default=True,
    help="Held-out conditions to run (each gain set runs on the same ones).",
)
@click.option(
    "--seed",
    type=int,
    default=None,
    help="Seed of the held-out draw (default: the gains' study seed + 1, else 1).",
)
@click.option(
    "--spec", "spec_text", metavar="METRIC<=LIMIT,...", help="e.g. position<=0.03,yaw<=0.03"
)
@click.option("--perturb-range", metavar="GROUP=H,...", help="Ranges of the plants (default set).")
@click.option("--current-range", metavar="VX,VY,VZ", help="Largest current per axis, m/s.")
@click.option(
    "--plants",
    metavar="ranges|identified[:SCALE]",
    help="The plants from the ranges (default) or the vehicle file's identification.",
)
@click.option("--duration", type=float, metavar="S", help="Override the scenario's horizon.")
@click.option("--jobs", type=click.IntRange(1, 64), default=1, show_default=True)
@click.option(
    "--server",
    metavar="URL",
    help="Run it as a job of the service at URL (its workers, in chunks; a progress bar "
    "follows it) instead of here; --mission FILE is uploaded first.",
)
@click.option(
    "--worst-case",
    "worst_case",
    type=int,
    default=0,
    metavar="RUNS",
    help="Also search each gain set's worst case within the ranges in RUNS runs (2 .. 1024).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def certify_cmd(
    gains_file: str,
    scenario_name: str | None,
    mission_file: str | None,
    vehicle: str | None,
    n: int,
    seed: int | None,
    spec_text: str | None,
    perturb_range: str | None,
    current_range: str | None,
    plants: str | None,
    duration: float | None,
    jobs: int,
    server: str | None,
    worst_case: int,
    as_json: bool,
) -> None:
    """Certify gains on held-out conditions, beside the paper's gains (here on ``--jobs``
    processes, or on a service's workers with ``--server``: the same report)."""
    import yaml

    from tuner.certify import CertifyError, certify, check_worst_case, parse_spec
    from tuner.conditions import ConditionsSpec, spec_from_options

    gains = load_candidate(gains_file)
    if server is not None and vehicle is not None and vehicle.endswith(".toml"):
        raise click.UsageError(
            "--server takes a vehicle by name: upload the file first (POST /vehicles)"
        )
    sc = _scenario_or_mission(scenario_name, mission_file, vehicle)
    if duration:
        sc = sc.with_overrides(duration=duration)
    try:
        check_worst_case(worst_case)
        spec = parse_spec(spec_text) if spec_text else {}
        cspec = ConditionsSpec.model_validate(
            spec_from_options(16, perturb_range, current_range, None, plants) or {}
        )
    except (ValueError, CertifyError) as exc:
        raise click.BadParameter(str(exc).splitlines()[0]) from None
    if seed is None:
        # Held out: never the draw the gains were tuned on.
        with open(gains_file, encoding="utf-8") as fh:
            prov = (yaml.safe_load(fh) or {}).get("provenance") or {}
        seed = int(prov["seed"]) + 1 if isinstance(prov.get("seed"), int) else 1
    if server is not None:
        from sdre_tune.service_cli import certify_on_server

        report = certify_on_server(
            server,
            gains,
            label=Path(gains_file).name,
            scenario=scenario_name,
            mission_file=mission_file,
            vehicle=vehicle,
            duration=duration,
            n=n,
            seed=seed,
            spec=spec,
            cspec=cspec.model_dump(mode="json"),
            quiet=as_json,
            worst_case=worst_case,
        )
        click.echo(json.dumps(report, indent=2) if as_json else certification_text(report))
        return
    try:
        cert = certify(
            {
                _baseline_label(sc): with_defaults(sc.paper_gains, gains.groups),
                Path(gains_file).name: gains,
            },
            sc,
            n=n,
            seed=seed,
            spec=spec,
            conditions=cspec,
            processes=jobs,
            worst_case=worst_case,
        )
    except CertifyError as exc:
        raise click.ClickException(str(exc)) from None
    report = cert.to_json()
    click.echo(json.dumps(report, indent=2) if as_json else certification_text(report))


register_service_commands(cli)
register_identify_command(cli)


def _progress(message: str) -> None:
    click.echo(message, err=True)


#: The input errors of the layers the commands use (module, class): each is a one-line
#: message and ``EXIT_INPUT``. Looked up when an error is raised, among the modules already
#: imported (an error of a module that was never imported cannot have been raised), so that
#: a command imports only what it uses: ``simulate`` needs neither Optuna, SQLAlchemy nor
#: httpx, 0.4 s of every start (``python -X importtime``).
_INPUT_ERRORS = (
    ("sim_core.errors", "ModelInputError"),
    ("tuner.study", "TunerError"),
    ("tuner.candidate", "CandidateError"),
    ("tuner.space", "SearchSpaceError"),
    ("tuner.samplers", "SamplerError"),
    ("api.client", "ClientError"),
    ("api.db", "DatabaseError"),
    ("api.settings", "SettingsError"),
)


def _input_errors() -> tuple[type[BaseException], ...]:
    """The classes of ``_INPUT_ERRORS`` whose modules are imported."""
    mods = sys.modules
    return tuple(getattr(mods[m], name) for m, name in _INPUT_ERRORS if m in mods)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    try:
        cli.main(
            args=list(argv) if argv is not None else None,
            prog_name="sdre-tune",
            standalone_mode=False,
        )
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    except click.exceptions.Abort:
        click.echo("sdre-tune: aborted", err=True)
        return 130
    except click.UsageError as exc:
        # click would print the usage block too; one line names the problem.
        hint = f" (see 'sdre-tune {exc.ctx.command.name} --help')" if exc.ctx else ""
        click.echo(f"sdre-tune: error: {exc.format_message()}{hint}", err=True)
        return EXIT_USAGE
    except click.ClickException as exc:
        click.echo(f"sdre-tune: error: {exc.format_message()}", err=True)
        return EXIT_INPUT
    except OSError as exc:
        where = f" ({exc.filename})" if exc.filename else ""
        click.echo(f"sdre-tune: error: {exc.strerror or exc}{where}", err=True)
        return EXIT_INPUT
    except KeyboardInterrupt:
        click.echo("sdre-tune: interrupted", err=True)
        return 130
    except Exception as exc:
        if isinstance(exc, _input_errors()):
            click.echo(f"sdre-tune: error: {exc}", err=True)
            return EXIT_INPUT
        if os.environ.get("SDRE_TUNE_DEBUG"):
            raise
        click.echo(
            f"sdre-tune: internal error: {type(exc).__name__}: {exc} "
            "(set SDRE_TUNE_DEBUG=1 for the traceback)",
            err=True,
        )
        return EXIT_INTERNAL
    return 0


if __name__ == "__main__":
    sys.exit(main())
