"""The identification log: what a vehicle logged of one run, in the one format ``sdre-tune
identify`` reads and ``sdre-tune simulate --save-log`` writes (``docs/reference/logs.md``).

A CSV file with a header row and one row per logger step, at a constant step:

- ``t``: time, s, increasing by a constant step (a gap in the rows is refused, not bridged).
- ``X Y Z K M N``: the wrench the thrusters applied, body frame, at the centre of gravity, in
  N and N m, held from its row to the next (a thruster command is). In every row. Or instead
  ``X_cmd .. N_cmd``: the command the autopilot sent to the thrusters (after any lead of its
  own), with the actuator model that takes it to the applied wrench (``Actuators``: the
  loop's delay, thrust limits, lag and rate limit) given to the fit. A log may hold both; the
  applied wrench is then the one fitted.
- The measured motion, any of: ``phi theta psi`` (rad; Euler angles zyx, NED), ``u v w``
  (m/s, body frame) and ``p q r`` (rad/s, body frame); ``x y z`` (m, NED) may be given and
  are checked but not fitted (the parameters act on the velocities and the attitude). A cell
  left empty is a sensor that did not report at that row (a DVL at 10 Hz in a 100 Hz log):
  the sensors' streams at their own rates, in one file. ``nan`` or text is refused.

Any other column is refused by its name; values far outside their unit's range (an angle
in degrees, a speed in cm/s) are refused with the column and the row.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from sim_core.identify import IdentificationError
from sim_core.names import AXES, BODY_VELOCITIES, FORCES, POSITION_AXES

if TYPE_CHECKING:
    from sim_core.result import SimulationResult

Array = NDArray[np.float64]

WRENCH = FORCES  # X Y Z K M N
#: The command sent to the thrusters, per axis (a log of commands instead of the wrench).
COMMANDS = tuple(f"{c}_cmd" for c in WRENCH)
ATTITUDE = AXES[3:]
VELOCITY = BODY_VELOCITIES[:3]
RATES = BODY_VELOCITIES[3:]
POSITION = POSITION_AXES
#: The fitted channels, in ``sim_core.output_error.CHANNELS``' order.
MEASURED = (*ATTITUDE, *VELOCITY, *RATES)
COLUMNS = ("t", *POSITION, *MEASURED, *WRENCH, *COMMANDS)
UNITS = {
    "t": "s",
    **dict.fromkeys(POSITION, "m"),
    **dict.fromkeys(ATTITUDE, "rad"),
    **dict.fromkeys(VELOCITY, "m/s"),
    **dict.fromkeys(RATES, "rad/s"),
    **dict.fromkeys(WRENCH[:3], "N"),
    **dict.fromkeys(WRENCH[3:], "N m"),
    **dict.fromkeys(COMMANDS[:3], "N"),
    **dict.fromkeys(COMMANDS[3:], "N m"),
}
#: The largest magnitude each column may hold in its unit, and what a larger one suggests.
LIMITS: dict[str, tuple[float, str]] = {
    **dict.fromkeys(POSITION, (1e5, "m")),
    "phi": (math.pi, "rad (is it in degrees?)"),
    "theta": (math.pi / 2, "rad, below 90 deg (is it in degrees?)"),
    "psi": (1e3, "rad (is it in degrees?)"),
    **dict.fromkeys(VELOCITY, (10.0, "m/s (is it in cm/s or knots?)")),
    **dict.fromkeys(RATES, (10.0, "rad/s (is it in deg/s?)")),
    **dict.fromkeys((*WRENCH, *COMMANDS), (1e5, "N or N m")),
}
#: Log size bounds: a fit needs half a minute; a day at 100 Hz is more than any flight.
MIN_SECONDS = 30.0
MAX_ROWS = 2_000_000
MAX_BYTES = 400 * 1024 * 1024


@dataclass(frozen=True)
class Log:
    """A read log: times (n,), the measured channels (n, 9) in ``MEASURED``' order with NaN
    where a sensor did not report, the position (n, 3) or None, the applied wrench (n, 6;
    NaN when the log gives only the commands) and the commands sent (n, 6) or None."""

    t: Array
    measured: Array
    tau: Array
    position: Array | None = None
    commands: Array | None = None

    @property
    def has_wrench(self) -> bool:
        """Whether the log holds the applied wrench (not only the commands)."""
        return bool(np.isfinite(self.tau).all())

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    @property
    def seconds(self) -> float:
        return float(self.t[-1] - self.t[0])

    def part(self, rows: slice) -> Log:
        """The rows ``rows`` of the log (a held-back part, the part fitted)."""
        pos = None if self.position is None else self.position[rows]
        cmd = None if self.commands is None else self.commands[rows]
        return Log(self.t[rows], self.measured[rows], self.tau[rows], pos, cmd)


@dataclass(frozen=True)
class Actuators:
    """The actuator model between a log's commands and the wrench the thrusters applied: the
    loop's command path after the lead (``sim_core.engines._command.command_path``): the
    command of step k - ``delay`` (none before the first), clipped at the vehicle's thrust
    limits when ``saturation``, through the first-order ``lag`` (s, per axis) and the
    ``rate_limit`` (N/s, N m/s per axis, or None). The bounds are the loop settings' own
    (``sim_core.loop_settings``).

    Raises
    ------
    IdentificationError
        A value out of its setting's bounds, or a delay that is not a whole number of the
        log's steps (checked by ``applied``).
    """

    delay: float = 0.0
    lag: tuple[float, ...] = (0.0,) * 6
    rate_limit: tuple[float, ...] | None = None
    saturation: bool = True

    def __post_init__(self) -> None:
        from sim_core.loop_settings import LOOP

        for name, v in (("delay", self.delay), ("thruster_lag", self.lag)):
            why = LOOP[name].check(v, name)
            if why:
                raise IdentificationError(f"actuator model: {why}")
        if len(self.lag) != 6 or (self.rate_limit is not None and len(self.rate_limit) != 6):
            raise IdentificationError("actuator model: a lag and a rate limit have six values")
        if self.rate_limit is not None:
            why = LOOP["thruster_rate_limit"].check(self.rate_limit, "thruster_rate_limit")
            if why:
                raise IdentificationError(f"actuator model: {why}")

    def delay_steps(self, dt: float) -> int:
        """The delay in steps of ``dt`` (``IdentificationError`` when not a whole number)."""
        steps = self.delay / dt
        if abs(steps - round(steps)) > 1e-6:
            raise IdentificationError(
                f"actuator model: the delay {self.delay:g} s is not a whole number of the "
                f"log's steps ({dt:g} s)"
            )
        return round(steps)

    def applied(self, commands: Array, dt: float, limits: Sequence[float]) -> Array:
        """The wrench applied at every row from the commands sent (rows, 6), at the log's
        step ``dt``, with the thrust limits ``limits`` (6)."""
        from sim_core.engines._command import command_path
        from sim_core.realism import lag_coefficients

        kd, cmd = self.delay_steps(dt), np.ascontiguousarray(commands, dtype=np.float64)
        lim = np.asarray(limits, dtype=np.float64)
        lag_a = lag_coefficients(dt, self.lag)
        rate_on = self.rate_limit is not None
        rate = np.asarray(self.rate_limit, dtype=np.float64) * dt if rate_on else np.zeros(6)
        out, none = np.zeros_like(cmd), np.zeros(6)
        prev = np.zeros(6)  # the thrusters at rest before the log's first row
        for k in range(len(cmd)):
            command_path(cmd, k - kd, none, False, self.saturation, lim, True, lag_a,
                         rate_on, rate, prev, out[k])  # fmt: skip
            prev = out[k]
        return out


def actuators_of(d: dict[str, Any] | None) -> Actuators | None:
    """An actuator model from plain data (the REST API's ``actuators``: ``delay``,
    ``thruster_lag`` and ``thruster_rate_limit`` of one value or six, ``saturation``)."""
    if d is None:
        return None

    def six(v: Sequence[float]) -> tuple[float, ...]:
        return tuple(float(x) for x in (list(v) * 6 if len(v) == 1 else v))

    rate = d.get("thruster_rate_limit")
    return Actuators(
        delay=float(d.get("delay", 0.0)),
        lag=six(d.get("thruster_lag") or [0.0]),
        rate_limit=None if rate is None else six(rate),
        saturation=bool(d.get("saturation", True)),
    )


def check_wrench(log: Log, actuators: Actuators | None) -> None:
    """Refuse a log of commands without an actuator model, a model given for a log that
    holds the applied wrench, or a delay that is not a whole number of the log's steps (an
    ``IdentificationError``, one line: what to give)."""
    if log.has_wrench:
        if actuators is not None:
            raise IdentificationError(
                "the log holds the applied wrench (X .. N): an actuator model (--delay, "
                "--thruster-lag, --thruster-rate-limit) is for a log of commands only"
            )
        return
    if actuators is None or log.commands is None:
        raise IdentificationError(
            "the log gives the commands sent (X_cmd .. N_cmd), not the applied wrench: give "
            "the actuator model between them (--delay, --thruster-lag, --thruster-rate-limit; "
            "over REST: actuators)"
        )
    actuators.delay_steps(log.dt)


def check_box(log: Log, thrusters: bool, vehicle: str) -> None:
    """Refuse a log of commands for a start vehicle that flies thrusters: the actuator model
    here is the box's (each axis clipped at ``tau_max``, lagged), not an allocation over
    thrusters, so it would reckon a wrench the thrusters did not give (``IdentificationError``,
    one line: what to give instead)."""
    if thrusters and not log.has_wrench:
        raise IdentificationError(
            f"vehicle {vehicle!r} flies thrusters ([[thrusters.unit]]): a log of commands "
            "(X_cmd .. N_cmd) is modelled through a box only; log the applied wrench "
            "(X .. N), or start from a box file (such as bluerov2-heavy-box)"
        )


def with_applied(log: Log, limits: Sequence[float], actuators: Actuators | None) -> Log:
    """``log`` with its applied wrench: its own, or its commands through ``actuators``
    (``check_wrench``'s errors)."""
    check_wrench(log, actuators)
    if actuators is None or log.commands is None:
        return log
    tau = actuators.applied(log.commands, log.dt, limits)
    return Log(log.t, log.measured, tau, log.position, log.commands)


def _number(cell: str, col: str, row: int) -> float:
    try:
        v = float(cell)
    except ValueError:
        raise IdentificationError(f"row {row}, column {col}: {cell!r} is not a number") from None
    if not math.isfinite(v):
        raise IdentificationError(
            f"row {row}, column {col}: {cell!r} is not finite (leave the cell empty where a "
            "sensor did not report)"
        )
    return v


def parse_log(text: str, where: str = "log") -> Log:
    """Read a log from its CSV text.

    Raises
    ------
    IdentificationError
        A missing or unknown column, a value that is not a finite number, time not increasing
        or not at a constant step (a gap), a value out of its unit's range, too short (one
        line naming the column and the row).
    """
    reader = csv.reader(io.StringIO(text))
    lines = (r for r in reader if r and not r[0].lstrip().startswith("#"))
    header = [h.strip() for h in next(lines, [])]
    if not header:
        raise IdentificationError(f"{where}: empty file (a header row is needed)")
    unknown = [h for h in header if h not in COLUMNS]
    if unknown:
        raise IdentificationError(
            f"{where}: unknown column {unknown[0]!r} (known: {', '.join(COLUMNS)})"
        )
    if len(set(header)) != len(header):
        raise IdentificationError(f"{where}: a column is named twice")
    if "t" not in header:
        raise IdentificationError(f"{where}: missing column 't' (the time, s)")
    given = [cols for cols in (WRENCH, COMMANDS) if any(c in header for c in cols)]
    missing = [c for cols in (given or [WRENCH]) for c in cols if c not in header]
    if missing:
        raise IdentificationError(
            f"{where}: missing column {missing[0]!r} (the applied wrench X Y Z K M N, or the "
            "commands X_cmd .. N_cmd with an actuator model, are needed)"
        )
    if not any(c in header for c in MEASURED):
        raise IdentificationError(f"{where}: no measured column (any of {', '.join(MEASURED)})")
    data = np.full((0, len(header)), np.nan)
    rows: list[list[float]] = []
    for i, r in enumerate(lines, start=2):
        if len(rows) >= MAX_ROWS:
            raise IdentificationError(f"{where}: more than {MAX_ROWS} rows")
        if len(r) != len(header):
            raise IdentificationError(
                f"{where}: row {i} has {len(r)} cells, the header {len(header)}"
            )
        rows.append(
            [
                math.nan if not c.strip() else _number(c, h, i)
                for c, h in zip(r, header, strict=True)
            ]
        )
    if rows:
        data = np.asarray(rows, dtype=np.float64)
    col = {h: data[:, j] for j, h in enumerate(header)}
    for c in (c for c in ("t", *WRENCH, *COMMANDS) if c in col):
        empty = np.flatnonzero(np.isnan(col[c]))
        if empty.size:
            raise IdentificationError(
                f"{where}: row {int(empty[0]) + 2}, column {c} is empty (needed in every row)"
            )
    return _checked(col, where)


def _checked(col: dict[str, Array], where: str) -> Log:
    t = col["t"]
    if len(t) < 3:
        raise IdentificationError(f"{where}: too short: {len(t)} rows")
    steps = np.diff(t)
    back = np.flatnonzero(steps <= 0)
    if back.size:
        i = int(back[0])
        raise IdentificationError(
            f"{where}: time must increase: row {i + 3} has t = {t[i + 1]:g} after {t[i]:g}"
        )
    dt = float(np.median(steps))
    gap = np.flatnonzero(np.abs(steps - dt) > 0.01 * dt)
    if gap.size:
        i = int(gap[0])
        raise IdentificationError(
            f"{where}: the step is not constant: t goes from {t[i]:g} to {t[i + 1]:g} s at row "
            f"{i + 3} (the log's step is {dt:g} s): a gap; cut the log there or resample it"
        )
    if t[-1] - t[0] < MIN_SECONDS:
        raise IdentificationError(
            f"{where}: too short: {t[-1] - t[0]:.1f} s (at least {MIN_SECONDS:g} s; the plan "
            "flies 5 minutes)"
        )
    for c, (limit, unit) in LIMITS.items():
        if c in col:
            bad = np.flatnonzero(np.abs(col[c]) > limit)
            if bad.size:
                i = int(bad[0])
                raise IdentificationError(
                    f"{where}: row {i + 2}, column {c} = {col[c][i]:g} is out of range for "
                    f"{unit}: |{c}| <= {limit:g}"
                )
    n = len(t)
    meas = np.column_stack([col.get(c, np.full(n, np.nan)) for c in MEASURED])
    pos = np.column_stack([col[c] for c in POSITION]) if all(c in col for c in POSITION) else None
    nan = np.full((n, 6), np.nan)
    tau = np.column_stack([col[c] for c in WRENCH]) if WRENCH[0] in col else nan
    cmd = np.column_stack([col[c] for c in COMMANDS]) if COMMANDS[0] in col else None
    return Log(t=t - t[0], measured=meas, tau=tau, position=pos, commands=cmd)


def read_log(path: str | Path) -> Log:
    """Read a log file (``parse_log``), refusing one over ``MAX_BYTES``."""
    p = Path(path)
    try:
        if p.stat().st_size > MAX_BYTES:
            raise IdentificationError(f"{p}: larger than {MAX_BYTES // 2**20} MiB")
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise IdentificationError(f"{p}: no such log file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise IdentificationError(f"{p}: cannot read the log ({type(exc).__name__})") from None
    return parse_log(text, str(p))


def log_text(log: Log) -> str:
    """The CSV text of a log (``parse_log`` reads it back to the same numbers at 10
    significant digits); empty cells where a sensor did not report."""
    cols = ["t"]
    blocks = [log.t[:, None]]
    if log.position is not None:
        cols += list(POSITION)
        blocks.append(log.position)
    have = [j for j in range(len(MEASURED)) if np.isfinite(log.measured[:, j]).any()]
    cols += [MEASURED[j] for j in have]
    blocks.append(log.measured[:, have])
    if log.has_wrench:
        cols += list(WRENCH)
        blocks.append(log.tau)
    if log.commands is not None:
        cols += list(COMMANDS)
        blocks.append(log.commands)
    data = np.hstack(blocks)
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(cols)
    for row in data:
        w.writerow(["" if math.isnan(v) else f"{v:.10g}" for v in row])
    return out.getvalue()


def log_of_run(result: SimulationResult, wrench: str = "applied") -> Log:
    """The log a vehicle's logger would have kept of a simulated run (``simulate
    --save-log``): the true motion plus the loop's sensor errors (the suite's, at each
    sensor's own rate: an empty cell where it did not report; ``raw`` noise at every row;
    none without sensor errors), and the wrench the plant was given, at the loop's step
    (``wrench``: ``applied``), or the command the loop sent to the thrusters (``commands``:
    the law's with its lead, ``result.tau_cmd``), or both.

    The suite's errors are those the controller's estimate saw (the same seeded draw); each
    is put on the quantity its sensor measures: the DVL's on the body velocities, the
    gyro's on the body rates, the AHRS's on the attitude, the USBL's and the depth sensor's
    on the position.
    """
    from sim_core.sensors import ANG, POS, RATE, VEL
    from sim_core.vehicle import euler_rate_matrix_inverse, rotation_matrix

    x = result.x
    n = len(x)
    eta, eta_dot = x[:, 0::2], x[:, 1::2]
    nu = np.empty((n, 6))
    for k in range(n):
        nu[k, :3] = rotation_matrix(eta[k, 3:]).T @ eta_dot[k, :3]
        nu[k, 3:] = euler_rate_matrix_inverse(eta[k, 3:]) @ eta_dot[k, 3:]
    err = result.scenario.measurement_errors()
    if err is None:
        err = np.zeros((n, 12))
    err = err[:n]
    meas = np.column_stack(
        [
            eta[:, 3:] + err[:, list(ANG)],
            nu[:, :3] + err[:, list(VEL)],
            nu[:, 3:] + err[:, list(RATE)],
        ]
    )
    pos: Array | None = eta[:, :3] + err[:, list(POS)]
    if pos is not None and np.isnan(pos).any():
        pos = None  # the fixes are too sparse to be a column of their own: left out
    if wrench not in ("applied", "commands", "both"):
        raise ValueError(f"wrench must be applied, commands or both, got {wrench!r}")
    return Log(
        t=np.asarray(result.t, dtype=np.float64),
        measured=meas,
        tau=result.tau[:n].copy() if wrench != "commands" else np.full((n, 6), np.nan),
        position=pos,
        commands=result.tau_cmd[:n].copy() if wrench != "applied" else None,
    )
