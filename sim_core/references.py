"""Reference trajectories a mission can ask for: set points, helices, surveys, logged samples.

Each reference is a frozen description that evaluates, on any time grid, the desired
position (x, y, z in the Earth frame, NED), its velocity and acceleration, and where the
mission gives one, the desired attitude (phi, theta, psi) and its rate. The scenario turns
that into the controller's 12-state reference z(t) (``Scenario.reference_trajectory``) and
adds the heading law, so both engines receive the reference as one precomputed array.

Kinds (``docs/reference/missions.md`` has the file format):

- :class:`Setpoint`: waypoints with arrival times (or mean speeds) and dwell times, joined by
  quintic minimum-jerk profiles, so position, velocity and acceleration are continuous and the
  vehicle is at rest at every waypoint. One waypoint is station keeping.
- :class:`Helix`: x = cx + R sin(phi0 + s w t), y = cy + R cos(phi0 + s w t), z = z0 + c t;
  the paper's spiral of eq. (26) is R = 5 m, w = 2 pi / 60 s, c = 0.1 m/s about the origin.
- :class:`Lawnmower`: survey legs of a given length and spacing at constant depth, joined by
  turns of a given radius (quarter arc, straight, quarter arc; a semicircle when the spacing
  is twice the radius), flown at constant speed, so the velocity is continuous.
- :class:`Samples`: a logged trajectory (t and the six pose entries, optionally their rates)
  interpolated by cubic splines (Hermite splines when the rates are given).
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from sim_core.errors import ScenarioError
from sim_core.names import AXES

Array = NDArray[np.float64]

ReferenceKind = Literal["setpoint", "helix", "lawnmower", "samples"]
KINDS: tuple[str, ...] = ("setpoint", "helix", "lawnmower", "samples")

#: Pose columns of a samples CSV, and the optional rate columns (Earth-frame rates).
POSE_COLUMNS = AXES
RATE_COLUMNS = tuple(f"{c}_dot" for c in POSE_COLUMNS)
MAX_SAMPLES = 200_000


@dataclass(frozen=True)
class Motion:
    """A reference evaluated on a time grid: position, velocity, acceleration (n, 3) each,
    and the attitude and its rate (n, 3) when the reference gives them (else None)."""

    pos: Array
    vel: Array
    acc: Array
    att: Array | None = None
    att_rate: Array | None = None


def _quintic(tau: Array) -> tuple[Array, Array, Array]:
    """Minimum-jerk blend s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 and its first two derivatives."""
    t2 = tau * tau
    s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
    ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2)
    dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2)
    return s, ds, dds


@dataclass(frozen=True)
class Waypoint:
    """A place to be at ``arrive`` s (absolute), heading ``yaw`` rad, staying ``dwell`` s."""

    position: tuple[float, float, float]
    arrive: float
    dwell: float = 0.0
    yaw: float = 0.0

    @property
    def depart(self) -> float:
        """When the vehicle leaves the waypoint."""
        return self.arrive + self.dwell


@dataclass(frozen=True)
class Setpoint:
    """Waypoints joined by minimum-jerk profiles; a single waypoint holds its position."""

    waypoints: tuple[Waypoint, ...]
    kind: ReferenceKind = field(default="setpoint", init=False)

    def __post_init__(self) -> None:
        if not self.waypoints:
            raise ScenarioError("setpoint: give at least one waypoint")
        for i, w in enumerate(self.waypoints):
            if len(w.position) != 3 or not all(math.isfinite(v) for v in w.position):
                raise ScenarioError(f"setpoint: waypoint {i + 1} needs 3 finite coordinates")
            for label, v in (("time", w.arrive), ("dwell", w.dwell), ("yaw", w.yaw)):
                if not math.isfinite(v):
                    raise ScenarioError(f"setpoint: waypoint {i + 1}: {label} must be finite")
            if w.dwell < 0:
                raise ScenarioError(f"setpoint: waypoint {i + 1}: dwell must be >= 0")
            if w.arrive < 0:
                raise ScenarioError(f"setpoint: waypoint {i + 1}: time must be >= 0")
        for i in range(1, len(self.waypoints)):
            prev, w = self.waypoints[i - 1], self.waypoints[i]
            if not w.arrive > prev.depart:
                raise ScenarioError(
                    f"setpoint: waypoints out of order: waypoint {i + 1} arrives at "
                    f"{w.arrive:g} s, not after waypoint {i} leaves at {prev.depart:g} s"
                )

    @property
    def natural_duration(self) -> float:
        """Until the last waypoint's dwell ends (60 s for a single waypoint without one)."""
        last = self.waypoints[-1]
        if len(self.waypoints) == 1 and last.depart == 0.0:
            return 60.0
        return last.depart

    @property
    def moving(self) -> bool:
        """True when the reference goes anywhere (more than one waypoint)."""
        return len(self.waypoints) > 1

    def evaluate(self, t: Array) -> Motion:
        """Positions hold at each waypoint and blend between them (zero speed at the joins)."""
        n = t.size
        wps = self.waypoints
        pos = np.empty((n, 3))
        pos[:] = wps[0].position
        vel = np.zeros((n, 3))
        acc = np.zeros((n, 3))
        yaw = np.full(n, wps[0].yaw)
        yaw_rate = np.zeros(n)
        for prev, w in itertools.pairwise(wps):
            t0, t1 = prev.depart, w.arrive
            T = t1 - t0
            p0, dp = np.array(prev.position), np.array(w.position) - np.array(prev.position)
            dyaw = w.yaw - prev.yaw
            inside = (t > t0) & (t < t1)
            tau = (t[inside] - t0) / T
            s, ds, dds = _quintic(tau)
            pos[inside] = p0 + np.outer(s, dp)
            vel[inside] = np.outer(ds / T, dp)
            acc[inside] = np.outer(dds / (T * T), dp)
            yaw[inside] = prev.yaw + s * dyaw
            yaw_rate[inside] = ds / T * dyaw
            after = t >= t1
            pos[after] = w.position
            vel[after] = 0.0
            acc[after] = 0.0
            yaw[after] = w.yaw
            yaw_rate[after] = 0.0
        att = np.zeros((n, 3))
        att[:, 2] = yaw
        rate = np.zeros((n, 3))
        rate[:, 2] = yaw_rate
        return Motion(pos, vel, acc, att, rate)


@dataclass(frozen=True)
class Helix:
    """A circle flown at a constant angular rate while climbing (or diving) at a constant rate.

    ``direction`` +1 is the paper's sense (counter-clockwise seen from above, x north, y east:
    x = cx + R sin(phi0 + w t), y = cy + R cos(phi0 + w t)); -1 the other.
    """

    radius: float
    omega: float
    climb: float = 0.0
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    phase: float = 0.0
    direction: int = 1
    kind: ReferenceKind = field(default="helix", init=False)

    def __post_init__(self) -> None:
        for label, v in (
            ("radius", self.radius),
            ("period", self.omega),
            ("climb", self.climb),
            ("phase", self.phase),
            *(("centre", c) for c in self.centre),
        ):
            if not math.isfinite(v):
                raise ScenarioError(f"helix: {label} must be finite")
        if len(self.centre) != 3:
            raise ScenarioError("helix: centre needs 3 numbers (x, y, z)")
        if not self.radius > 0:
            raise ScenarioError(f"helix: radius must be positive, got {self.radius:g}")
        if not self.omega > 0:
            raise ScenarioError("helix: period must be positive")
        if self.direction not in (1, -1):
            raise ScenarioError("helix: direction must be 'ccw' or 'cw'")

    @property
    def natural_duration(self) -> float:
        """One lap."""
        return 2.0 * math.pi / self.omega

    @property
    def moving(self) -> bool:
        """A helix always moves."""
        return True

    def evaluate(self, t: Array) -> Motion:
        """The closed forms; written so that the paper's spiral (centre 0, phase 0, direction
        +1) gives bit for bit the numbers of eq. (26) as computed before missions existed."""
        R, w, c, s = self.radius, self.omega, self.climb, float(self.direction)
        cx, cy, cz = self.centre
        phi = self.phase + s * w * t
        sin, cos = np.sin(phi), np.cos(phi)
        pos = np.column_stack((cx + R * sin, cy + R * cos, cz + c * t))
        vel = np.column_stack((s * R * w * cos, -s * R * w * sin, np.full(t.size, c)))
        acc = np.column_stack((-R * w * w * sin, -R * w * w * cos, np.zeros(t.size)))
        return Motion(pos, vel, acc)


@dataclass(frozen=True)
class _Piece:
    """One piece of a planar path: a line (radius 0) or an arc, parametrized by arc length."""

    start: float  # arc length where it begins
    length: float
    origin: tuple[float, float]  # line: start point; arc: centre
    angle: float  # line: direction of travel; arc: polar angle of the start point
    radius: float = 0.0
    turn: float = 0.0  # arc: +1 counter-clockwise in (x, y) coordinates, -1 clockwise


@dataclass(frozen=True)
class Lawnmower:
    """Survey legs at constant depth, joined by turns of ``turn_radius``, flown at ``speed``.

    The first leg starts at ``origin`` along ``bearing`` (rad from north); the next legs lie
    ``spacing`` to the right (``side`` +1) or the left (-1) of the last, flown the other way.
    """

    legs: int
    length: float
    spacing: float
    speed: float
    depth: float
    turn_radius: float
    origin: tuple[float, float] = (0.0, 0.0)
    bearing: float = 0.0
    side: int = 1
    kind: ReferenceKind = field(default="lawnmower", init=False)

    def __post_init__(self) -> None:
        for label, v in (
            ("length", self.length),
            ("spacing", self.spacing),
            ("speed", self.speed),
            ("depth", self.depth),
            ("turn_radius", self.turn_radius),
            ("bearing", self.bearing),
            *(("origin", c) for c in self.origin),
        ):
            if not math.isfinite(v):
                raise ScenarioError(f"lawnmower: {label} must be finite")
        if not (isinstance(self.legs, int) and 1 <= self.legs <= 1000):
            raise ScenarioError(
                f"lawnmower: legs must be an integer from 1 to 1000, got {self.legs!r}"
            )
        for label, v in (("length", self.length), ("speed", self.speed)):
            if not v > 0:
                raise ScenarioError(f"lawnmower: {label} must be positive, got {v:g}")
        if self.legs > 1:
            if not self.turn_radius > 0:
                raise ScenarioError("lawnmower: turn_radius must be positive")
            if self.spacing < 2.0 * self.turn_radius:
                raise ScenarioError(
                    f"lawnmower: spacing {self.spacing:g} m is less than twice the turn radius "
                    f"({self.turn_radius:g} m): the turn cannot reach the next leg"
                )
        if self.side not in (1, -1):
            raise ScenarioError("lawnmower: side must be 'right' or 'left'")
        if len(self.origin) != 2:
            raise ScenarioError("lawnmower: origin needs 2 numbers (x, y)")

    def _pieces(self) -> list[_Piece]:
        b = self.bearing
        u = (math.cos(b), math.sin(b))  # along the first leg
        v = (-math.sin(b) * self.side, math.cos(b) * self.side)  # towards the next leg
        r, L, S = self.turn_radius, self.length, self.spacing
        pieces: list[_Piece] = []
        s = 0.0
        p = self.origin
        for i in range(self.legs):
            d = u if i % 2 == 0 else (-u[0], -u[1])
            pieces.append(_Piece(s, L, p, math.atan2(d[1], d[0])))
            s += L
            p = (p[0] + L * d[0], p[1] + L * d[1])
            if i == self.legs - 1:
                break
            # The turn onto the next leg: a quarter arc from heading d to heading v (centre r
            # along v), the straight rest of the spacing along v, and a quarter arc from v to
            # -d (centre r along -d). Both arcs turn the same way: +1 (counter-clockwise in
            # x-y) when v is counter-clockwise of d.
            turn = 1.0 if d[0] * v[1] - d[1] * v[0] > 0 else -1.0
            arc = 0.5 * math.pi * r
            for centre_dir in (v, (-d[0], -d[1])):
                c = (p[0] + r * centre_dir[0], p[1] + r * centre_dir[1])
                ang = math.atan2(p[1] - c[1], p[0] - c[0])
                pieces.append(_Piece(s, arc, c, ang, r, turn))
                s += arc
                end = ang + turn * 0.5 * math.pi
                p = (c[0] + r * math.cos(end), c[1] + r * math.sin(end))
                if centre_dir is v and 2.0 * r < S:
                    straight = S - 2.0 * r
                    pieces.append(_Piece(s, straight, p, math.atan2(v[1], v[0])))
                    s += straight
                    p = (p[0] + straight * v[0], p[1] + straight * v[1])
        return pieces

    @property
    def path_length(self) -> float:
        """Total length of the legs and turns, m."""
        turns = (self.legs - 1) * (math.pi * self.turn_radius + self.spacing - 2 * self.turn_radius)
        return self.legs * self.length + turns

    @property
    def natural_duration(self) -> float:
        """The time to fly the whole pattern at ``speed``."""
        return self.path_length / self.speed

    @property
    def moving(self) -> bool:
        """A survey always moves (until its end)."""
        return True

    def evaluate(self, t: Array) -> Motion:
        """Arc length speed * t along the pieces; after the end the last point is held."""
        n = t.size
        pos = np.zeros((n, 3))
        vel = np.zeros((n, 3))
        acc = np.zeros((n, 3))
        pos[:, 2] = self.depth
        s = self.speed * t
        pieces = self._pieces()
        total = pieces[-1].start + pieces[-1].length
        for i, pc in enumerate(pieces):
            last = i == len(pieces) - 1
            sel = (s >= pc.start) & ((s < pc.start + pc.length) | (last & (s <= total)))
            ds = s[sel] - pc.start
            if pc.radius == 0.0:
                c, sn = math.cos(pc.angle), math.sin(pc.angle)
                pos[sel, 0] = pc.origin[0] + ds * c
                pos[sel, 1] = pc.origin[1] + ds * sn
                vel[sel, 0] = self.speed * c
                vel[sel, 1] = self.speed * sn
            else:
                th = pc.angle + pc.turn * ds / pc.radius
                cth, sth = np.cos(th), np.sin(th)
                pos[sel, 0] = pc.origin[0] + pc.radius * cth
                pos[sel, 1] = pc.origin[1] + pc.radius * sth
                vel[sel, 0] = -pc.turn * self.speed * sth
                vel[sel, 1] = pc.turn * self.speed * cth
                a = self.speed * self.speed / pc.radius
                acc[sel, 0] = -a * cth
                acc[sel, 1] = -a * sth
        end = s > total
        if end.any():
            final = self.evaluate(np.array([total / self.speed]))
            pos[end, :2] = final.pos[0, :2]
        return Motion(pos, vel, acc)


@dataclass(frozen=True, eq=False)
class Samples:
    """A logged trajectory: times (from 0) and the pose, optionally its rates, per sample.

    Compared and hashed by content, so a scenario holding one stays a value.
    """

    t: Array
    pose: Array
    rates: Array | None = None
    kind: ReferenceKind = field(default="samples", init=False)

    def __post_init__(self) -> None:
        t, pose = np.asarray(self.t, dtype=np.float64), np.asarray(self.pose, dtype=np.float64)
        if t.ndim != 1 or pose.shape != (t.size, 6):
            raise ScenarioError("samples: need t and the six pose entries per sample")
        if t.size < 2:
            raise ScenarioError("samples: need at least 2 samples")
        if t.size > MAX_SAMPLES:
            raise ScenarioError(f"samples: at most {MAX_SAMPLES} samples")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(pose))):
            raise ScenarioError("samples: every value must be finite")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            i = int(bad[0])
            raise ScenarioError(
                f"samples: time must increase: row {i + 2} has t = {t[i + 1]:g} after {t[i]:g}"
            )
        if self.rates is not None:
            rates = np.asarray(self.rates, dtype=np.float64)
            if rates.shape != pose.shape or not np.all(np.isfinite(rates)):
                raise ScenarioError("samples: rates need 6 finite numbers per sample")
            object.__setattr__(self, "rates", rates)
        shifted = t - t[0]
        for arr in (shifted, pose):
            arr.flags.writeable = False
        object.__setattr__(self, "t", shifted)
        object.__setattr__(self, "pose", pose)

    @property
    def digest(self) -> str:
        """SHA-256 of the samples (what equality and hashing use)."""
        h = hashlib.sha256(self.t.tobytes())
        h.update(self.pose.tobytes())
        if self.rates is not None:
            h.update(self.rates.tobytes())
        return h.hexdigest()

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Samples) and other.digest == self.digest

    def __hash__(self) -> int:
        return hash(self.digest)

    @property
    def natural_duration(self) -> float:
        """Up to the last sample."""
        return float(self.t[-1])

    @property
    def moving(self) -> bool:
        """True unless every sample has the same position."""
        return bool(np.ptp(self.pose[:, :3], axis=0).max() > 0)

    def evaluate(self, t: Array) -> Motion:
        """Cubic (or Hermite) splines of each pose entry; the last sample is held after it."""
        from scipy.interpolate import CubicHermiteSpline, CubicSpline

        pose = self.pose.copy()
        pose[:, 3:] = np.unwrap(pose[:, 3:], axis=0)  # angles continuous across +-pi
        if self.rates is not None:
            spline: CubicSpline | CubicHermiteSpline = CubicHermiteSpline(self.t, pose, self.rates)
        else:
            spline = CubicSpline(
                self.t, pose, bc_type="natural" if self.t.size < 4 else "not-a-knot"
            )
        tc = np.clip(t, 0.0, self.t[-1])
        p, v, a = spline(tc), spline(tc, 1), spline(tc, 2)
        held = t > self.t[-1]
        v[held] = 0.0
        a[held] = 0.0
        return Motion(p[:, :3], v[:, :3], a[:, :3], p[:, 3:], v[:, 3:])


Reference = Setpoint | Helix | Lawnmower | Samples


def parse_samples_csv(text: str, where: str = "samples") -> Samples:
    """A samples reference from CSV text with a header row: t, x, y, z, phi, theta, psi
    (m, rad), optionally all six of x_dot ... psi_dot (Earth-frame rates)."""
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise ScenarioError(f"{where}: the CSV is empty") from None
    missing = [c for c in ("t", *POSE_COLUMNS) if c not in header]
    if missing:
        raise ScenarioError(
            f"{where}: the CSV lacks column(s) {', '.join(missing)} (header: {','.join(header)})"
        )
    have_rates = [c for c in RATE_COLUMNS if c in header]
    if have_rates and len(have_rates) != 6:
        raise ScenarioError(
            f"{where}: give all six rate columns ({', '.join(RATE_COLUMNS)}) or none"
        )
    idx = [header.index(c) for c in ("t", *POSE_COLUMNS, *(RATE_COLUMNS if have_rates else ()))]
    rows: list[list[float]] = []
    for line_no, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < len(header):
            raise ScenarioError(f"{where}: line {line_no} has {len(row)} of {len(header)} columns")
        try:
            rows.append([float(row[i]) for i in idx])
        except ValueError:
            raise ScenarioError(
                f"{where}: line {line_no} holds a value that is not a number"
            ) from None
        if len(rows) > MAX_SAMPLES:
            raise ScenarioError(f"{where}: at most {MAX_SAMPLES} samples")
    if not rows:
        raise ScenarioError(f"{where}: the CSV has no samples")
    data = np.array(rows)
    return Samples(data[:, 0], data[:, 1:7], data[:, 7:13] if have_rates else None)
