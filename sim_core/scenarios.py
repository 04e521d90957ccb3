"""Closed-loop test cases as data; the named ones are the bundled mission files.

A :class:`Scenario` is a frozen description of one closed-loop run: the reference path
(``sim_core.references``), the disturbance, the thruster limits, the start, the heading
law, the horizon and the steady-state window, the realistic loop, the vehicle and the
baseline gains. Every field can be overridden with :meth:`Scenario.with_overrides`. The
paper's cases (station keeping, spiral; with and without Delta_f) and the variants beyond
them are mission files in ``sim_core/data/missions`` read by ``sim_core.mission``, the same
code that reads a user's mission.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from sim_core import realism, sensors
from sim_core.errors import ScenarioError
from sim_core.estimators import IDENTITY, Estimator
from sim_core.gains import Gains
from sim_core.loop_settings import LOOP, LOOP_SETTINGS, PLUGIN_SETTINGS, LoopSetting
from sim_core.references import Helix, Lawnmower, Reference, Samples, Setpoint
from sim_core.thrusters import Thrusters
from sim_core.vehicle import (
    Vehicle,
    VehicleParams,
    jacobian_derivative,
    jacobian_inverse,
    load_params,
)

Array = NDArray[np.float64]

#: Delta_f of the appendix: a + a sin(omega t), amplitudes in N and N m.
DISTURBANCE_AMPLITUDE = (12.5, 12.5, 25.0, 5.2, 6.3, 2.6)
DISTURBANCE_FREQUENCY = 0.785  # rad/s

StartKind = Literal["origin", "path"]
HeadingKind = Literal["fixed", "path", "given"]


@dataclass(frozen=True)
class Scenario:
    """One closed-loop test case.

    Attributes
    ----------
    name : str
    path : Setpoint, Helix, Lawnmower or Samples
        The reference (``sim_core.references``); ``reference`` is its kind.
    paper_gains : Gains
        The baseline weights: the paper's for its cases, a mission's own or Bryson's rule
        (``baseline`` says which); trial 0 of a study and its normalization.
    duration : float
        Horizon in s (60 s: one lap of the spiral).
    dt : float
        RK4 step in s; the control is held over each step.
    disturbance : bool
        Apply the ocean/umbilical disturbance Delta_f of the appendix.
    disturbance_known : bool
        Feed Delta_f to the compensator as well (MODEL-NOTES: off by default).
    saturation : bool
        Clip tau to the thruster limits.
    start : {"origin", "path"}
        Start at rest at the origin, or on the reference with its velocity.
    heading : {"fixed", "path", "given"}
        Desired yaw ``yaw`` (default 0), along the path (psi_d = atan2(ydot_d, xdot_d),
        unwrapped), or the reference's own attitude (waypoints' yaw, logged samples).
    yaw : float
        The fixed heading, rad.
    window : (float, float) or None
        Steady-state window [t0, t1] in s; None is the second half of the horizon.
    vehicle : str or VehicleParams
        Bundled vehicle name, TOML path, or loaded parameters (``sim_core.vehicle``).
    divergence_bound : float
        A position error beyond this many metres ends the run as diverged.

    The realistic loop (``sim_core.realism``; every effect off by default):

    sensor_noise, sensor_bias : (pos, vel, ang, rate)
        One-sigma white noise and constant bias added to the state the controller sees
        (m, m/s, rad, rad/s).
    noise_seed : int
        Seed of the noise draw (the same seed gives the same run on both engines).
    delay : float
        Control delay in s, a multiple of ``dt``.
    thruster_lag : six floats
        First-order lag time constant per axis, s (0: none).
    thruster_rate_limit : six floats or None
        Largest change of the applied force and moment per second, per axis.
    plant : str or None
        The plant's parameter set (bundled name or TOML path) when it is not the
        controller's model.
    perturb : ((name, multiplier), ...)
        Multipliers of named coefficients of the plant (the vehicle file's names).
    current : (vx, vy, vz)
        Constant water current in the Earth frame, m/s, unknown to the controller.
    sensor_suite : str or None
        Multi-rate sensors (``sim_core.sensors``: a suite's name or a TOML file) instead of
        the raw noise on the 12-state (``sensor_noise``, ``sensor_bias``), which is then unused.
    estimator : {"none", "ekf"}
        The navigation filter between the sensors and the controller (``sim_core.navigation``);
        none: the controller is given the samples (held between arrivals).
    filter_q_lin, filter_q_ang, filter_r_scale : float
        The filter's process noise ((m/s^2)^2/Hz, (rad/s^2)^2/Hz) and the scale of its
        measurement variances.
    command : {"plain", "lead"}
        The law's command, or with a lead u + T du/dt against the thrusters' lag.
    lead_time : float or None
        T of the lead, s (None: each axis's thruster lag).
    feedforward : float
        Share s of the model's feedforward in the law, 0 .. 1: u = (1 - s) u_paper
        + s (K (x - z) + tau_ff(z)), tau_ff the controller's model's inverse dynamics along
        the reference (:meth:`feedforward_trajectory`); 0 is the paper's law of eqs. (22)-(25).
    solve_period : float
        Time between the controller's Riccati solves, s (:attr:`solve_steps`): P is held
        between them, the gains re-formed each step from the estimate's A(x), B(x); 0 solves
        at every step.
    allocation : {"box", "scale", "lsq"}
        How the command reaches the water: the box on each axis (``tau_max``), or the
        vehicle's thrusters (its file's ``[[thrusters.unit]]``) with the pseudo-inverse mix
        scaled down together or the bounded least-squares allocation
        (``sim_core.engines._allocation``), then each thruster's dead band, lag and rate
        limit (:meth:`packed_thrusters`).
    plugin_settings : ((name, value), ...)
        The values of plug-in settings (``sim_core.loop_settings``: an installed package's
        rows, which have no field of their own), sorted by name; a setting left out is at
        its default. :meth:`setting_value` reads any setting, a plug-in's too.
    """

    name: str
    path: Reference
    paper_gains: Gains
    duration: float = 60.0
    dt: float = 0.01
    disturbance: bool = False
    disturbance_known: bool = False
    saturation: bool = True
    start: StartKind = "origin"
    heading: HeadingKind = "fixed"
    window: tuple[float, float] | None = None
    yaw: float = 0.0
    vehicle: str | VehicleParams = "proteo"
    divergence_bound: float = 50.0
    sensor_noise: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    sensor_bias: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    noise_seed: int = 0
    delay: float = 0.0
    thruster_lag: tuple[float, ...] = (0.0,) * 6
    thruster_rate_limit: tuple[float, ...] | None = None
    plant: str | None = None
    perturb: tuple[tuple[str, float], ...] = ()
    current: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sensor_suite: str | None = None
    estimator: str = "none"
    filter_q_lin: float = 0.01
    filter_q_ang: float = 0.01
    filter_r_scale: float = 1.0
    command: str = "plain"
    lead_time: float | None = None
    feedforward: float = 0.0
    solve_period: float = 0.0
    allocation: str = "box"
    plugin_settings: tuple[tuple[str, Any], ...] = ()
    description: str = field(default="", compare=False)
    #: Where the baseline gains come from: "given" (the mission's, the paper's) or "bryson".
    baseline: str = field(default="given", compare=False)

    def __post_init__(self) -> None:
        self._normalize()
        self._validate()

    def _normalize(self) -> None:
        """Lists to tuples, one lag for all six axes, a perturbation mapping to sorted pairs
        (a frozen scenario stays hashable and compares by value)."""

        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        def floats(v: Any) -> tuple[float, ...]:
            if isinstance(v, int | float):
                return (float(v),)
            try:
                return tuple(float(x) for x in v)
            except (TypeError, ValueError):
                raise ScenarioError(
                    f"scenario {self.name!r}: expected numbers, got {v!r}"
                ) from None

        for name in ("sensor_noise", "sensor_bias", "current"):
            put(name, floats(getattr(self, name)))
        lag = floats(self.thruster_lag)
        put("thruster_lag", lag * 6 if len(lag) == 1 else lag)
        if self.thruster_rate_limit is not None:
            rate = floats(self.thruster_rate_limit)
            put("thruster_rate_limit", rate * 6 if len(rate) == 1 else rate)
        # A mapping is accepted too (from the CLI and the REST API): stored as sorted pairs.
        perturb: Any = self.perturb
        items = perturb.items() if isinstance(perturb, dict) else perturb
        try:
            put("perturb", tuple(sorted((str(k), float(v)) for k, v in items)))
        except (TypeError, ValueError):
            raise ScenarioError(
                f"scenario {self.name!r}: perturb must map coefficient names to numbers"
            ) from None
        put("plugin_settings", self._plugin_values())

    def _plugin_values(self) -> tuple[tuple[str, Any], ...]:
        """``plugin_settings`` as sorted pairs of installed plug-ins' settings, numbers as
        floats (one number for six axes stands for all six), a setting at its default left
        out (so that a scenario compares equal whether a default was given or not)."""
        given: Any = self.plugin_settings
        items = dict(given.items() if isinstance(given, dict) else given)
        out: list[tuple[str, Any]] = []
        for name, v in sorted(items.items()):
            s = LOOP.get(name)
            if s is None or not s.plugin:
                known = ", ".join(p.name for p in PLUGIN_SETTINGS) or "none installed"
                raise ScenarioError(
                    f"scenario {self.name!r}: unknown plug-in setting {name!r} (known: {known})"
                )
            try:
                if s.shape in ("axes", "vector3"):
                    nums = tuple(float(x) for x in (v if isinstance(v, list | tuple) else [v]))
                    v = nums * 6 if s.shape == "axes" and len(nums) == 1 else nums
                elif s.shape == "number" and not isinstance(v, bool):
                    v = float(v)
            except (TypeError, ValueError):
                raise ScenarioError(
                    f"scenario {self.name!r}: {name} expects numbers, got {v!r}"
                ) from None
            if v is not None and v != s.default:
                out.append((name, v))
        return tuple(out)

    def setting_value(self, s: LoopSetting) -> Any:
        """The value of the loop setting ``s``: its field, or a plug-in's in
        ``plugin_settings`` (its default when not set)."""
        if s.plugin:
            return dict(self.plugin_settings).get(s.name, s.default)
        return getattr(self, s.attr)

    def plugin_stages(self) -> list[tuple[LoopSetting, Array]]:
        """The plug-in settings this scenario sets, each with its stage's params, in the
        table's order (the order the reference engine applies them)."""
        given = dict(self.plugin_settings)
        return [(s, s.stage_params(given[s.name])) for s in PLUGIN_SETTINGS if s.name in given]

    def _validate(self) -> None:
        def bad(msg: str) -> ScenarioError:
            return ScenarioError(f"scenario {self.name!r}: {msg}")

        if not isinstance(self.path, Setpoint | Helix | Lawnmower | Samples):
            raise bad(f"path must be a reference of sim_core.references, got {self.path!r}")
        if self.start not in ("origin", "path"):
            raise bad(f"start must be 'origin' or 'path', got {self.start!r}")
        if self.heading not in ("fixed", "path", "given"):
            raise bad(f"heading must be 'fixed', 'path' or 'given', got {self.heading!r}")
        if self.heading == "path" and isinstance(self.path, Setpoint):
            raise bad(
                "heading 'path' needs a reference that keeps moving (helix, lawnmower, "
                "samples); a setpoint stops at its waypoints: use 'given' (their yaw)"
            )
        if self.heading == "given" and not isinstance(self.path, Setpoint | Samples):
            raise bad(f"heading 'given' needs a reference with an attitude, not a {self.reference}")
        if not math.isfinite(self.yaw):
            raise bad("yaw must be finite")
        if not isinstance(self.vehicle, str | VehicleParams):
            raise bad("vehicle must be a vehicle name, a TOML path or loaded parameters")
        if not (math.isfinite(self.dt) and 0.0 < self.dt <= 0.1):
            raise bad(f"dt must be in (0, 0.1] s, got {self.dt}")
        if not (math.isfinite(self.duration) and self.dt <= self.duration <= 3600.0):
            raise bad(f"duration must be between dt and 3600 s, got {self.duration}")
        if not (math.isfinite(self.divergence_bound) and self.divergence_bound > 0):
            raise bad("divergence_bound must be positive")
        if self.window is not None:
            t0, t1 = self.window
            if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 < t1 <= self.duration):
                raise bad(f"window must satisfy 0 <= t0 < t1 <= duration, got {self.window}")
        for s in LOOP_SETTINGS:
            why = self._loop_problem(s)
            if why is not None:
                raise bad(why)
        try:
            realism.check_perturb(self.perturb)
        except ScenarioError as exc:
            raise bad(str(exc)) from None
        if self.sensor_suite is not None:
            try:
                sensors.load_suite(self.sensor_suite)
            except ScenarioError as exc:
                raise bad(str(exc)) from None
        why = self._allocation_problem()
        if why is not None:
            raise bad(why)

    def _allocation_problem(self) -> str | None:
        """Why the thrusters cannot be flown as set (None when they can, or on the box)."""
        if self.allocation == "box":
            return None
        if self._thrusters is None:
            return (
                f"allocation {self.allocation} needs a vehicle with thrusters "
                "([[thrusters.unit]] in its file); this one gives the box (tau_max)"
            )
        if not self.saturation:
            return f"allocation {self.allocation} flies the thrusters' limits: limits must be on"
        if any(v > 0.0 for v in self.thruster_lag) or self.thruster_rate_limit is not None:
            return (
                "thruster_lag and thruster_rate_limit are the box's; with thrusters each "
                "thruster's time_constant and rate_limit in the vehicle file apply"
            )
        return None

    def _loop_problem(self, s: LoopSetting) -> str | None:
        """What is wrong with the loop setting ``s``'s value, by its row of the table (shape,
        bounds, choices, a whole number of steps); None when nothing is. The checks a row
        cannot say (a perturbation's names, a sensor suite's file) are made in ``_validate``."""
        v, name = self.setting_value(s), s.name
        if v is None or s.name == "sensors":  # unset; the suite is loaded in _validate
            return None
        if s.shape == "choice" and v not in s.choices:
            return f"{name} must be one of {', '.join(s.choices)}, got {v!r}"
        if s.shape == "integer" and (not isinstance(v, int) or isinstance(v, bool)):
            return f"{name} must be an integer ({s.bounds_text()}), got {v!r}"
        want = {
            "groups": (4, "(pos, vel, ang, rate)"),
            "axes": (6, ""),
            "vector3": (3, f"({s.unit})"),
        }
        if s.shape in want:
            n, what = want[s.shape]
            if len(v) != n:
                counts = "1 or 6" if s.shape == "axes" else str(n)
                return f"{name} needs {counts} numbers {what}".rstrip() + f", got {list(v)}"
            if s.shape == "groups" and not all(math.isfinite(x) for x in v):
                return f"{name} must be finite, got {list(v)}"
            if s.shape == "groups" and s.low is not None and any(x < s.low for x in v):
                return f"{name} sigmas must be >= {s.low:g}, got {list(v)}"
        if s.shape in ("number", "integer", "axes", "vector3"):
            why = s.check(tuple(v) if isinstance(v, tuple) else float(v), name)
            if why is not None:
                return why
        if s.step_multiple:
            steps = float(v) / self.dt
            if abs(steps - round(steps)) > 1e-6:
                return f"{name} must be a multiple of dt = {self.dt:g} s, got {float(v):g}"
        return None

    @property
    def reference(self) -> str:
        """The reference's kind: "setpoint", "helix", "lawnmower" or "samples"."""
        return self.path.kind

    @property
    def vehicle_name(self) -> str:
        """The vehicle's name (a bundled name or path as given, else the file's name)."""
        return self.vehicle if isinstance(self.vehicle, str) else self.vehicle.name

    @property
    def n_steps(self) -> int:
        """Number of RK4 steps over the horizon."""
        return round(self.duration / self.dt)

    @property
    def delay_steps(self) -> int:
        """The control delay in steps."""
        return round(self.delay / self.dt)

    @property
    def ahead_steps(self) -> int:
        """Steps the controller looks ahead: a filter gives the estimate predicted over the
        control delay (the step its command will act at), so the law is given the reference
        of that step too; 0 without a filter."""
        return self.delay_steps if self.estimator == "ekf" else 0

    @property
    def has_sensor_error(self) -> bool:
        """True when the controller sees a noisy or biased state (or multi-rate samples)."""
        return self.sensor_suite is not None or any(
            v != 0.0 for v in (*self.sensor_noise, *self.sensor_bias)
        )

    @property
    def has_actuator_dynamics(self) -> bool:
        """True when the applied tau is not the sent command (a lag or a rate limit)."""
        return any(v > 0.0 for v in self.thruster_lag) or self.thruster_rate_limit is not None

    @property
    def has_current(self) -> bool:
        """True with a water current."""
        return any(v != 0.0 for v in self.current)

    @property
    def realistic(self) -> bool:
        """True when any effect of the realistic loop is on."""
        return (
            self.has_sensor_error
            or self.delay_steps > 0
            or self.has_actuator_dynamics
            or self.plant is not None
            or bool(self.perturb)
            or self.has_current
            or self.sensor_suite is not None
            or self.estimator != "none"
            or self.command != "plain"
            or self.feedforward != 0.0
            or self.solve_steps > 1
            or self.allocation != "box"
            or bool(self.plugin_settings)
        )

    @property
    def solve_steps(self) -> int:
        """Steps from one Riccati solve of the controller to the next (1: every step)."""
        return max(1, round(self.solve_period / self.dt))

    def loop_summary(self) -> dict[str, Any]:
        """The realistic-loop settings as plain data, a key per row of the loop settings'
        table (all off: every value zero or empty). ``sensors`` is the multi-rate suite, or
        ``raw`` for the white noise on the 12-state (``sensor_noise``, zero when off)."""
        out: dict[str, Any] = {}
        for s in LOOP_SETTINGS:
            v = self.setting_value(s)
            if s.name == "sensors":
                v = v or "raw"
            elif s.shape == "groups":
                v = dict(zip(realism.SENSOR_GROUPS, v, strict=True))
            elif s.shape in ("axes", "vector3") and v is not None:
                v = list(v)
            elif s.shape == "mapping":
                v = dict(v)
            head, _, key = (s.summary or s.name).rpartition(".")
            (out.setdefault(head, {}) if head else out)[key] = v
        return out

    def measurement_errors(self) -> Array | None:
        """What the sensors add to the state at each step, (n_steps + 1, 12), NaN where a
        multi-rate suite has no sample; None if nothing."""
        if self.sensor_suite is not None:
            t = np.arange(self.n_steps + 1, dtype=np.float64) * self.dt
            ref = self.reference_trajectory(t)[:, 0:6:2]
            suite = sensors.load_suite(self.sensor_suite)
            return sensors.suite_errors(suite, self.dt, self.n_steps, ref, self.noise_seed)
        if not self.has_sensor_error:
            return None
        return realism.measurement_errors(
            self.n_steps, self.sensor_noise, self.sensor_bias, self.noise_seed
        )

    def sensor_latency_steps(self) -> NDArray[np.int64]:
        """Each state entry's sensor latency in steps (zeros without a suite), (12,)."""
        if self.sensor_suite is None:
            return np.zeros(12, dtype=np.int64)
        return sensors.load_suite(self.sensor_suite).latency_steps(self.dt)

    def measured(self, x: Array, k: int, meas: Array | None) -> Array:
        """What the sensors report at step k of the trajectory ``x`` (``meas``: this
        scenario's ``measurement_errors``): the Python side of ``engines._stages.sense``."""
        if meas is None:
            return np.asarray(x[k])
        if self.sensor_suite is None:
            return realism.measured(x[k], meas, k)
        return sensors.measured(x, k, meas, self.sensor_latency_steps(), True)

    def lead_steps(self) -> Array:
        """T / dt of the command's lead per axis (zeros for the plain command), (6,): the
        lead time, else each axis's thruster lag (with thrusters, their largest time
        constant on every axis)."""
        if self.command != "lead":
            return np.zeros(6)
        lead = self.thruster_lag if self.lead_time is None else (self.lead_time,) * 6
        units = self.thrusters()
        if self.lead_time is None and units is not None:
            lead = (max(t.time_constant for t in units.units),) * 6
        return np.array(lead, dtype=np.float64) / self.dt

    def thrusters(self) -> Thrusters | None:
        """The vehicle's thrusters when the loop flies them (``allocation`` not ``box``)."""
        return None if self.allocation == "box" else self._thrusters

    @functools.cached_property
    def _thrusters(self) -> Thrusters | None:
        # Read once per scenario (its fields are frozen): a run asks for them five times,
        # and reading a vehicle file costs about 2 ms (measured).
        return load_params(self.vehicle).thrusters

    def packed_thrusters(self) -> Array:
        """The thrusters and allocation as the engines' command path reads them
        (``engines._command.pack_thrusters``; size 0 on the box)."""
        from sim_core.engines._command import NO_THRUSTERS

        return NO_THRUSTERS if self.thrusters() is None else self._packed

    @functools.cached_property
    def _packed(self) -> Array:
        from sim_core.engines._command import pack_thrusters

        return pack_thrusters(self.thrusters(), self.allocation, self.dt)

    def estimator_stage(self, vehicle: Vehicle | None = None) -> Estimator:
        """The estimate stage this scenario's loop flies (``sim_core.estimators``); an EKF
        predicts with ``vehicle`` (the controller's model) and the commands sent."""
        if self.estimator == "ekf":
            from sim_core.engines._command import NO_THRUSTERS
            from sim_core.engines._packing import vehicle_vector
            from sim_core.navigation import ekf_stage

            model = None
            if vehicle is not None:
                lag = realism.lag_coefficients(self.dt, self.thruster_lag)
                model = (vehicle_vector(vehicle), self.saturation, lag, self.lead_steps())

            if self.sensor_suite is not None:
                sig = sensors.load_suite(self.sensor_suite).sigmas()
            else:
                sig = realism.group_sigmas(self.sensor_noise)
            return ekf_stage(
                sig,
                self.ahead_steps,
                self.filter_q_lin,
                self.filter_q_ang,
                self.filter_r_scale,
                self.sensor_latency_steps(),
                model,
                body_velocity=self.sensor_suite is not None,
                thrusters=self.packed_thrusters() if model is not None else NO_THRUSTERS,
            )
        if self.sensor_suite is not None:
            from sim_core.navigation import hold_stage

            return hold_stage()
        return IDENTITY

    def plant_vehicle(self, model: Vehicle) -> Vehicle:
        """The plant: ``model`` itself, unless the scenario names another parameter set or
        perturbs coefficients (the controller keeps ``model``)."""
        if self.plant is None and not self.perturb:
            return model
        params = load_params(self.plant) if self.plant is not None else model.params
        return Vehicle(realism.perturbed_params(params, self.perturb))

    @property
    def steady_window(self) -> tuple[float, float]:
        """The steady-state window [t0, t1] in s (default: second half of the horizon)."""
        if self.window is not None:
            return self.window
        return (0.5 * self.duration, self.duration)

    def with_overrides(self, **changes: Any) -> Scenario:
        """A copy with fields replaced; unknown fields raise ScenarioError.

        Changing ``duration`` without a ``window`` keeps the default second-half window.
        """
        known = {f.name for f in fields(self)}
        plugins = {s.name for s in PLUGIN_SETTINGS}
        unknown = sorted(set(changes) - known - plugins)
        if unknown:
            raise ScenarioError(f"unknown scenario field(s): {', '.join(unknown)}")
        # A plug-in's setting, given by its name, joins the scenario's ``plugin_settings``.
        given = {k: changes.pop(k) for k in sorted(plugins & set(changes))}
        if given:
            base = dict(changes.get("plugin_settings", self.plugin_settings))
            changes["plugin_settings"] = tuple({**base, **given}.items())
        if "window" in changes and changes["window"] is not None:
            try:
                changes["window"] = tuple(float(v) for v in changes["window"])
            except (TypeError, ValueError):
                raise ScenarioError(
                    f"window must be two numbers, got {changes['window']!r}"
                ) from None
        return replace(self, **changes)

    def disturbance_at(self, t: float) -> Array:
        """Delta_f(t) of the appendix when the scenario has it, else zeros, (6,)."""
        if not self.disturbance:
            return np.zeros(6)
        a = np.array(DISTURBANCE_AMPLITUDE)
        return np.asarray(a + a * math.sin(DISTURBANCE_FREQUENCY * t))

    def reference_trajectory(self, t: Array) -> Array:
        """Desired state z(t) of eq. (13) on the time grid t, (len(t), 12).

        Positions and their time derivatives from the path; desired roll and pitch 0 with
        zero rate and the yaw ``yaw``, unless the heading follows the path or is given.
        """
        t = np.asarray(t, dtype=np.float64)
        m = self.path.evaluate(t)
        z = np.zeros((t.size, 12))
        z[:, 0:6:2] = m.pos
        z[:, 1:6:2] = m.vel
        if self.heading == "given":
            assert m.att is not None and m.att_rate is not None  # checked in _validate
            z[:, 6::2] = m.att
            z[:, 7::2] = m.att_rate
        elif self.heading == "path":
            xd, yd = m.vel[:, 0], m.vel[:, 1]
            xdd, ydd = m.acc[:, 0], m.acc[:, 1]
            v2 = xd * xd + yd * yd
            moving = v2 > 1e-12
            if moving.all():
                # Unwrapped on the grid so that the yaw reference is continuous over laps.
                z[:, 10] = np.unwrap(np.arctan2(yd, xd))
                z[:, 11] = (xd * ydd - yd * xdd) / v2
            else:
                # Where the path stops (the end of a survey, a pause in a log) the heading is
                # held at its last value with zero rate.
                idx = np.where(moving, np.arange(t.size), 0)
                np.maximum.accumulate(idx, out=idx)
                psi = np.unwrap(np.arctan2(yd, xd))
                z[:, 10] = np.where(moving | (idx > 0), psi[idx], 0.0)
                z[:, 11] = np.where(moving, (xd * ydd - yd * xdd) / np.where(moving, v2, 1.0), 0.0)
        elif self.yaw != 0.0:
            z[:, 10] = self.yaw
        return z

    def reference_acceleration(self, z: Array) -> Array:
        """The reference's Earth-frame accelerations (eta_ddot_d), (n + 1, 6): second-order
        finite differences of the rates in ``z`` on the step grid, so that every reference
        kind (a logged one too) has them, and both engines are given the same numbers."""
        if len(z) < 3:
            return np.zeros((len(z), 6))
        return np.asarray(np.gradient(z[:, 1::2], self.dt, axis=0, edge_order=2))

    def feedforward_trajectory(self, vehicle: Vehicle, z: Array) -> Array:
        """tau_ff along the reference ``z``, (n + 1, 6): the controller's model's inverse
        dynamics (Fossen 2011, 12.1) M nu_d' + C(nu_d) nu_d + D(nu_d) nu_d + g(eta2_d),
        with nu_d = J^-1 eta_dot_d and nu_d' = J^-1 (eta_ddot_d - Jdot nu_d): the force that
        keeps the model on the reference. The reference engine's table; the fast engine
        computes the same from the SDC form (``engines._stages.feedforward_table``)."""
        acc = self.reference_acceleration(z)
        out = np.empty((len(z), 6))
        for k in range(len(z)):
            eta2, etadot = z[k, 6::2], z[k, 1::2]
            nu = jacobian_inverse(eta2) @ etadot
            nudot = jacobian_inverse(eta2) @ (acc[k] - jacobian_derivative(eta2, nu) @ nu)
            out[k] = vehicle.M @ nudot + vehicle.C(nu) @ nu + vehicle.D(nu) @ nu + vehicle.g(eta2)
        return out

    def initial_state(self) -> Array:
        """x(0): at rest at the origin, or on the reference (position, velocity, heading)."""
        if self.start == "origin":
            return np.zeros(12)
        return np.asarray(self.reference_trajectory(np.zeros(1))[0].copy())
