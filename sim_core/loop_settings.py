"""The realistic loop's settings, described once: name, unit, default, bounds, help.

Every place that takes a loop setting is made from this table: a mission file's ``loop:``
keys (``sim_core.mission``), the options of ``simulate`` and ``tune`` (``sdre_tune.cli``),
the REST model of a study's or a run's ``loop`` (``tuner.loop.LoopSpec``, generated from
the rows), the ``Scenario``'s checks of the settings and its ``loop_summary``
(``sim_core.scenarios``), the settings the fast engine's lockstep lanes must share
(``sim_core.engines.fast``), the limits of a parameter group's entries (``tuner.groups``)
and the table in ``docs/reference/missions.md`` (:func:`markdown`). The ``Scenario`` field of
each row is declared on the dataclass too (typed, for the type checker), and
``tests/sim_core/test_loop_settings.py`` checks that the two agree.
Adding a setting is a row here, its ``Scenario`` field, and its stage.

A setting may also come from another installed package, a *plug-in*: an entry point in the
group ``sdre_tune.loop_settings`` naming a :class:`LoopSetting` (or a sequence of them) whose
``stage`` is a :class:`ForceStage`, the stage that maps the thrusters' output to the force on
the plant (a thruster loss, a fault, a second lag the controller does not know). Its rows join
the table when this module is first imported, so every place made from the table offers them
(the mission reader, the CLI, the REST model and the launch form made from its schema); its
value lives in ``Scenario.plugin_settings``, and both engines fly its stage
(``docs/how-to/plugins.md``).
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

#: How a setting's value is written: one number, an integer, one or six (per axis), three
#: (a vector), four sensor groups (pos, vel, ang, rate), a name, a preset among ``choices``,
#: a mapping of names to numbers.
Shape = Literal["number", "integer", "axes", "vector3", "groups", "name", "choice", "mapping"]


Array = NDArray[np.float64]
#: A plug-in stage's step: (k, dt, params, tau, state, out) -> None.
StageFn = Callable[[int, float, Array, Array, Array, Array], None]


@dataclass(frozen=True)
class ForceStage:
    """A plug-in setting's stage: the force the plant receives from the thrusters' output.

    ``step(k, dt, params, tau, state, out)`` is called once per step k (period ``dt``) before
    the plant's RK4 step, with the setting's value as ``params`` (one number, or six, or three;
    a choice as its index), the actuators' output ``tau`` (6,), the stage's memory ``state``
    (``n_state`` zeros at the start, kept between steps); it writes the force and moment the
    plant receives into ``out`` (6,). The recorded applied force stays the actuators' output,
    and the controller's model (and its filter) do not know the stage. The reference engine
    calls the function as it is; the fast engine compiles it once (numba ``cfunc``, cached on
    disk) and calls it through a function pointer, as the estimate stage
    (``sim_core.estimators``): only what numba compiles in ``nopython`` mode.
    """

    step: StageFn
    n_state: int = 0

    def compiled(self) -> Any:
        """The compiled stage, for the fast engine's loops."""
        return _compile(self.step)


@functools.cache
def _signature() -> Any:
    from numba import types

    f1 = types.float64[::1]
    return types.void(types.int64, types.float64, f1, f1, f1, f1)


@functools.cache
def _compile(step: StageFn) -> Any:
    from numba import cfunc

    try:
        return cfunc(_signature(), cache=True)(step)
    except RuntimeError:  # no file to cache beside (a function typed at a prompt)
        return cfunc(_signature())(step)


def pass_through(k: int, dt: float, params: Array, tau: Array, state: Array, out: Array) -> None:
    """The plant receives the actuators' output (the compiled loops' stage when a run has
    no plug-in)."""
    for i in range(6):
        out[i] = tau[i]


#: The stage of a run without a plug-in setting.
PASS_THROUGH = ForceStage(pass_through)


@dataclass(frozen=True)
class LoopSetting:
    """One setting of the realistic loop (all are off at their default)."""

    name: str
    unit: str
    shape: Shape
    default: Any
    help: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    #: How the CLI writes it (``--name-with-dashes METAVAR``).
    metavar: str = ""
    #: ``low`` itself is out of bounds (a rate limit of 0 would hold the command forever).
    above_low: bool = False
    #: The ``Scenario`` field that holds it ("": the setting's name).
    field: str = ""
    #: A robust study's condition may vary it (noise, plant, current): lanes flown in
    #: lockstep may differ in it; every other setting they must share.
    per_condition: bool = False
    #: Its key in ``Scenario.loop_summary`` ("": the name; "a.b": key b of the mapping a).
    summary: str = ""
    #: A time that must be a whole number of steps dt.
    step_multiple: bool = False
    #: A plug-in's stage (``ForceStage``); the project's own settings have theirs in the
    #: engines.
    stage: ForceStage | None = None

    @property
    def plugin(self) -> bool:
        """True for a setting from a plug-in (its value in ``Scenario.plugin_settings``)."""
        return self.stage is not None

    def stage_params(self, value: Any) -> Array:
        """A plug-in's value as its stage's ``params`` (a choice as its index)."""
        if self.shape == "choice":
            return np.array([float(self.choices.index(value))])
        return np.atleast_1d(np.asarray(value, dtype=np.float64)).copy()

    @property
    def attr(self) -> str:
        """The ``Scenario`` field that holds the setting."""
        return self.field or self.name

    @property
    def option(self) -> str:
        """The command-line option."""
        return "--" + self.name.replace("_", "-")

    def bounds_text(self) -> str:
        """``low .. high`` (or what the bounds say), for help and the docs' table."""
        if self.low is None and self.high is None:
            return ""
        if self.high is None:
            return f"{'>' if self.above_low else '>='} {_num(self.low)}"
        if self.low is None:
            return f"<= {_num(self.high)}"
        return f"{_num(self.low)} .. {_num(self.high)}"

    def check(self, values: tuple[float, ...] | float, where: str) -> str | None:
        """Why ``values`` is out of this setting's bounds (None when in them)."""
        vals = values if isinstance(values, tuple) else (values,)
        lo = -math.inf if self.low is None else self.low
        hi = math.inf if self.high is None else self.high
        if all(
            math.isfinite(v) and lo <= v <= hi and not (self.above_low and v == lo) for v in vals
        ):
            return None
        shown = list(vals) if isinstance(values, tuple) else values
        if self.above_low and self.low == 0.0 and self.high is None:
            return f"{where} must be positive and finite, got {shown}"
        unit = f" {self.unit}" if self.unit and self.unit != "-" else ""
        if self.low is not None and self.high is not None:
            return f"{where} must be between {self.low:g} and {self.high:g}{unit}, got {shown}"
        return f"{where} must be {self.bounds_text()}{unit} and finite, got {shown}"


def _num(x: float | None) -> str:
    # Integers as integers (a seed's bound is 4294967295, not 4.29497e+09).
    return str(int(x)) if x is not None and float(x).is_integer() else f"{x:g}"


SENSOR_UNITS = "m, m/s, rad, rad/s"

#: Every setting, in the order the docs and the CLI list them.
BUILTIN_SETTINGS: tuple[LoopSetting, ...] = (
    LoopSetting(
        "sensors",
        "-",
        "choice",
        None,
        "Sensors: none; raw (white noise on the 12-state at every step, "
        "sim_core.realism.SENSOR_PRESETS, which sets sensor_noise); typical (a USBL, depth "
        "sensor, DVL and AHRS at their own rates, sim_core.sensors; the CLI also takes a "
        "FILE.toml)",
        choices=("none", "raw", "typical"),
        field="sensor_suite",
    ),
    LoopSetting(
        "sensor_noise",
        SENSOR_UNITS,
        "groups",
        (0.0, 0.0, 0.0, 0.0),
        "One-sigma white noise on the measured state, per group (pos, vel, ang, rate)",
        low=0.0,
        metavar="pos=S,vel=S,ang=S,rate=S",
        per_condition=True,
    ),
    LoopSetting(
        "sensor_bias",
        SENSOR_UNITS,
        "groups",
        (0.0, 0.0, 0.0, 0.0),
        "Constant bias of the measured state, per group (pos, vel, ang, rate)",
        metavar="pos=B,...",
        per_condition=True,
    ),
    LoopSetting(
        "noise_seed",
        "-",
        "integer",
        0,
        "Seed of the sensor noise (the same seed gives the same run on both engines)",
        low=0,
        high=2**32 - 1,
        metavar="N",
        per_condition=True,
    ),
    LoopSetting(
        "delay",
        "s",
        "number",
        0.0,
        "Control delay, a multiple of dt",
        0.0,
        1.0,
        metavar="S",
        step_multiple=True,
    ),
    LoopSetting(
        "thruster_lag",
        "s",
        "axes",
        (0.0,) * 6,
        "First-order thruster lag time constant: one value for every axis or six",
        0.0,
        10.0,
        metavar="T[,T x5]",
    ),
    LoopSetting(
        "thruster_rate_limit",
        "N/s, N m/s",
        "axes",
        None,
        "Largest change of the applied force and moment per second: one value or six",
        low=0.0,
        above_low=True,
        metavar="R[,R x5]",
    ),
    LoopSetting(
        "plant",
        "-",
        "name",
        None,
        "The plant's parameter set when it is not the controller's model (a bundled name; "
        "the CLI also takes a TOML file)",
        metavar="NAME|FILE.toml",
        per_condition=True,
    ),
    LoopSetting(
        "perturb",
        "x",
        "mapping",
        (),
        "Multipliers of the plant's coefficients, by the vehicle file's names",
        metavar="NAME=F,...",
        per_condition=True,
    ),
    LoopSetting(
        "current",
        "m/s",
        "vector3",
        (0.0, 0.0, 0.0),
        "Constant water current (vx, vy, vz) in the Earth frame, unknown to the controller",
        -5.0,
        5.0,
        metavar="VX,VY,VZ",
        per_condition=True,
    ),
    LoopSetting(
        "estimator",
        "-",
        "choice",
        "none",
        "Navigation filter between the sensors and the controller: none (the samples, held "
        "between arrivals) or ekf (sim_core.navigation)",
        choices=("none", "ekf"),
    ),
    LoopSetting(
        "filter_q_lin",
        "(m/s^2)^2/Hz",
        "number",
        0.01,
        "The filter's process noise: white acceleration of x, y, z",
        1e-8,
        1e4,
        metavar="Q",
        summary="filter.q_lin",
    ),
    LoopSetting(
        "filter_q_ang",
        "(rad/s^2)^2/Hz",
        "number",
        0.01,
        "The filter's process noise: white angular acceleration",
        1e-8,
        1e4,
        metavar="Q",
        summary="filter.q_ang",
    ),
    LoopSetting(
        "filter_r_scale",
        "x",
        "number",
        1.0,
        "Scale of the filter's measurement variances (the sensors' sigmas squared)",
        1e-4,
        1e4,
        metavar="F",
        summary="filter.r_scale",
    ),
    LoopSetting(
        "command",
        "-",
        "choice",
        "plain",
        "The command sent: plain (the law's) or lead (u + T du/dt against the thruster lag)",
        choices=("plain", "lead"),
    ),
    LoopSetting(
        "lead_time",
        "s",
        "number",
        None,
        "T of the lead (default: each axis's thruster lag)",
        0.0,
        10.0,
        metavar="T",
    ),
    LoopSetting(
        "feedforward",
        "x",
        "number",
        0.0,
        "Share of the model's feedforward along the reference in the law: 0 is the paper's "
        "tracking law (eqs. 22-25), 1 is the SDRE gain on the tracking error plus the "
        "model's inverse dynamics along the reference (M nu_d' + C nu_d + D nu_d + g), "
        "between them a blend",
        0.0,
        1.0,
        metavar="S",
    ),
    LoopSetting(
        "solve_period",
        "s",
        "number",
        0.0,
        "Time between the controller's Riccati solves: P is held between them and the gains "
        "re-formed each step with the estimate's A(x), B(x), as an SDRE on a vehicle's "
        "computer budgets the solve; a multiple of dt; 0 solves at every step (the paper's law)",
        0.0,
        1.0,
        metavar="T",
        step_multiple=True,
    ),
    LoopSetting(
        "allocation",
        "-",
        "choice",
        "box",
        "How the command reaches the water: box (each axis clipped at the vehicle's "
        "thrusters.tau_max, then the per-axis lag and rate limit); scale or lsq (a vehicle "
        "file with [[thrusters.unit]]: the pseudo-inverse mix scaled down together, or the "
        "bounded least-squares thrusts; then each thruster's dead band, lag and rate limit; "
        "sim_core.engines._allocation)",
        choices=("box", "scale", "lsq"),
    ),
)

#: The shapes a plug-in's setting may have (the others need the project's own handling).
PLUGIN_SHAPES = ("number", "integer", "axes", "vector3", "choice")
#: The entry-point group of plug-in settings.
PLUGIN_GROUP = "sdre_tune.loop_settings"


def _plugin_problem(s: Any, taken: set[str]) -> str | None:
    """Why ``s`` cannot join the table (None when it can)."""
    if not isinstance(s, LoopSetting):
        return f"expected a sim_core.loop_settings.LoopSetting, got {type(s).__name__}"
    if not s.name.isidentifier() or s.name in taken:
        return f"the name {s.name!r} is taken or not an identifier"
    if not isinstance(s.stage, ForceStage):
        return "a plug-in setting needs a stage (sim_core.loop_settings.ForceStage)"
    if s.shape not in PLUGIN_SHAPES:
        return f"shape {s.shape!r} is not one a plug-in may have ({', '.join(PLUGIN_SHAPES)})"
    if s.field:
        return "a plug-in setting has no Scenario field of its own (leave field empty)"
    if s.shape == "choice" and s.default not in s.choices:
        return f"its default {s.default!r} is not one of its choices"
    return None


def _plugins(builtin: tuple[LoopSetting, ...]) -> tuple[LoopSetting, ...]:
    """The settings of the installed plug-ins (entry points of ``PLUGIN_GROUP``), sorted by
    name. One that does not load or is not a valid row is left out with a warning: a broken
    plug-in must not stop the CLI or the service."""
    from importlib.metadata import entry_points

    taken = {s.name for s in builtin} | {s.attr for s in builtin}
    out: list[LoopSetting] = []
    for ep in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
        try:
            obj = ep.load()
        except Exception as exc:  # a plug-in's own failure, whatever it is
            warnings.warn(f"sdre-tune: plug-in {ep.name!r} not loaded: {exc}", stacklevel=2)
            continue
        for s in obj if isinstance(obj, list | tuple) else (obj,):
            why = _plugin_problem(s, taken)
            if why is not None:
                warnings.warn(f"sdre-tune: plug-in {ep.name!r} left out: {why}", stacklevel=2)
                continue
            taken.add(s.name)
            out.append(s)
    return tuple(out)


#: The settings of installed plug-ins (none in the project itself).
PLUGIN_SETTINGS: tuple[LoopSetting, ...] = _plugins(BUILTIN_SETTINGS)
#: Every setting: the project's, then the plug-ins'.
LOOP_SETTINGS: tuple[LoopSetting, ...] = BUILTIN_SETTINGS + PLUGIN_SETTINGS

#: The settings by name.
LOOP: dict[str, LoopSetting] = {s.name: s for s in LOOP_SETTINGS}


def describe(name: str) -> str:
    """A setting's help with its unit and bounds (the REST model's and the CLI's text)."""
    s = LOOP[name]
    extra = ", ".join(x for x in (s.unit if s.unit != "-" else "", s.bounds_text()) if x)
    return f"{s.help} ({extra})." if extra else f"{s.help}."


def schema_extra(name: str) -> dict[str, Any]:
    """A setting's unit for a JSON schema (``x-unit``; the forms show it beside the field)."""
    unit = LOOP[name].unit
    return {"x-unit": unit} if unit and unit != "-" else {}


def markdown() -> str:
    """The settings as the Markdown table of ``docs/reference/missions.md`` (checked by a test)."""
    rows = [
        "| setting | unit | default | bounds | CLI | meaning |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for s in LOOP_SETTINGS:
        if s.shape == "integer" or (isinstance(s.default, str | float) and s.default):
            default = str(s.default)
        elif s.default is None or s.default == ():
            default = "none"
        else:
            default = "0"
        rows.append(
            f"| `{s.name}` | {s.unit} | {default} | {s.bounds_text() or '-'} | "
            f"`{s.option}` | {s.help} |"
        )
    return "\n".join(rows)
