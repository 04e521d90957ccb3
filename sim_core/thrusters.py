"""The thrusters a vehicle has: where each sits and points, what it can push, how fast.

A vehicle file gives either today's box on the body wrench (``[thrusters] tau_max``) or its
thrusters, one ``[[thrusters.unit]]`` table each (``docs/reference/vehicles.md``):

- ``position`` (m, body frame: x forward, y starboard, z down, from the centre of gravity)
  and ``direction`` (the unit vector of a positive thrust in the body frame; a direction
  within 1e-3 of unit length, such as the 0.707 of published matrices, is normalised);
- ``thrust = [reverse, forward]`` (N, reverse < 0 < forward), the limits; a T200 is not
  symmetric (5.25 kgf forward, 4.1 kgf reverse at 16 V);
- ``dead_band`` (N, default 0): demands smaller than it give no thrust (the ESC's dead zone
  seen through a driver that linearises thrust);
- ``time_constant`` (s, default 0): the first-order lag of the thrust; ``rate_limit``
  (N/s, optional): the largest change of thrust per second;
- ``curve`` (optional): the thrust (N) at commands -1..1, as ``[[command, thrust], ...]``,
  commands increasing from -1 to 1, thrust non-decreasing, its ends the limits. With a curve
  the thruster is driven as ArduSub drives it: a command linear in the demand (the demand
  over the limit on its side) and the thrust the curve gives, so the curve's dead zone and
  shape act on the vehicle.

The configuration matrix ``B`` (6 x n, Fossen 2021, sec. 11.2) has a column per thruster,
``[d; r x d]``; the body wrench of thrusts ``f`` is ``B f``. A set of thrusters must produce
every axis in both directions (:func:`axis_capacity` > 0), since the controller commands six;
the per-axis capacity (the largest pure force or moment along one axis) stands for the box
where one is still needed (Bryson's rule for the baseline's R, the ``box`` allocation).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from typing import Any, TypeGuard

import numpy as np
from numpy.typing import NDArray

from sim_core.errors import ParameterFileError
from sim_core.names import FORCES

Array = NDArray[np.float64]

#: Thrusters a vehicle may have (the fast engine's allocation is sized for at most this many).
MAX_THRUSTERS = 12
#: The entries a ``[[thrusters.unit]]`` table may hold.
FIELDS = (
    "name",
    "position",
    "direction",
    "thrust",
    "dead_band",
    "time_constant",
    "rate_limit",
    "curve",
)
#: How far from unit length a direction may be (published matrices round 1/sqrt(2) to 0.707).
UNIT_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Thruster:
    """One thruster (the module's docstring gives each field's meaning and unit)."""

    name: str
    position: tuple[float, float, float]
    direction: tuple[float, float, float]
    reverse: float
    forward: float
    dead_band: float = 0.0
    time_constant: float = 0.0
    rate_limit: float | None = None
    curve: tuple[tuple[float, float], ...] | None = None

    @property
    def column(self) -> Array:
        """This thruster's column of the configuration matrix: [d; r x d]."""
        d = np.asarray(self.direction)
        return np.concatenate([d, np.cross(np.asarray(self.position), d)])

    def document(self) -> dict[str, Any]:
        """The ``[[thrusters.unit]]`` table of this thruster."""
        doc: dict[str, Any] = {
            "name": self.name,
            "position": list(self.position),
            "direction": list(self.direction),
            "thrust": [self.reverse, self.forward],
            "dead_band": self.dead_band,
            "time_constant": self.time_constant,
        }
        if self.rate_limit is not None:
            doc["rate_limit"] = self.rate_limit
        if self.curve is not None:
            doc["curve"] = [list(p) for p in self.curve]
        return doc


@dataclass(frozen=True)
class Thrusters:
    """A vehicle's thrusters, in the order of the file's tables."""

    units: tuple[Thruster, ...]

    @property
    def matrix(self) -> Array:
        """The configuration matrix B (6 x n)."""
        return np.column_stack([t.column for t in self.units])

    @property
    def lower(self) -> Array:
        return np.array([t.reverse for t in self.units])

    @property
    def upper(self) -> Array:
        return np.array([t.forward for t in self.units])

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.units)

    def capacity(self) -> tuple[float, ...]:
        """Per axis, the largest pure force or moment the thrusters give along it, the smaller
        of the two directions (N, N m)."""
        return axis_capacity(self.matrix, self.lower, self.upper)

    def deliverable(self) -> tuple[float, ...]:
        """The box the thrusters give in every combination of its axes: the capacity scaled
        down by the largest factor for which each of the box's 64 corners is a wrench the
        thrusters can give (N, N m). On the BlueROV2 Heavy about a third of the capacity,
        since three axes share each group of four thrusters."""
        return deliverable_box(self.matrix, self.lower, self.upper)

    def document(self) -> list[dict[str, Any]]:
        return [t.document() for t in self.units]


def axis_capacity(B: Array, lo: Array, hi: Array) -> tuple[float, ...]:
    """Per axis i, the smaller of the largest t with ``B f = +t e_i`` and with ``-t e_i``,
    ``lo <= f <= hi`` (two linear programs per axis, SciPy's HiGHS)."""
    return _capacity(_key(B, lo, hi))


#: A thruster set as an ``lru_cache`` key: the matrix's bytes and shape, the limits' bytes.
Key = tuple[bytes, tuple[int, ...], bytes, bytes]


def _key(B: Array, lo: Array, hi: Array) -> Key:
    return (B.tobytes(), B.shape, lo.tobytes(), hi.tobytes())


def _unkey(key: Key) -> tuple[Array, Array, Array]:
    return np.frombuffer(key[0]).reshape(key[1]), np.frombuffer(key[2]), np.frombuffer(key[3])


@functools.lru_cache(maxsize=64)
def _capacity(key: Key) -> tuple[float, ...]:
    from scipy.optimize import linprog

    B, lo, hi = _unkey(key)
    n = B.shape[1]
    out = []
    for i in range(6):
        best = math.inf
        for sign in (1.0, -1.0):
            # Variables (f, t): maximise t subject to B f - sign t e_i = 0.
            e = np.zeros((6, 1))
            e[i, 0] = -sign
            r = linprog(
                np.r_[np.zeros(n), -1.0],
                A_eq=np.hstack([B, e]),
                b_eq=np.zeros(6),
                bounds=[*zip(lo, hi, strict=True), (0.0, None)],
                method="highs",
            )
            best = min(best, float(r.x[-1]) if r.status == 0 and r.x is not None else 0.0)
        out.append(best)
    return tuple(out)


def _finite_list(v: Any, n: int) -> TypeGuard[list[float]]:
    """Whether ``v`` is a list of ``n`` finite numbers (not booleans)."""
    return (
        isinstance(v, list)
        and len(v) == n
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
        and all(math.isfinite(x) for x in v)
    )


def _vector(table: dict[str, Any], key: str, where: str) -> tuple[float, float, float]:
    v = table.get(key)
    if not _finite_list(v, 3):
        raise ParameterFileError(f"{where}: {key} must be a list of 3 finite numbers")
    return (float(v[0]), float(v[1]), float(v[2]))


def _scalar(table: dict[str, Any], key: str, where: str, default: float | None) -> float | None:
    if key not in table:
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ParameterFileError(f"{where}: {key} must be a finite number, got {v!r}")
    return float(v)


def _curve(
    table: dict[str, Any], where: str, reverse: float, forward: float
) -> tuple[tuple[float, float], ...] | None:
    raw = table.get("curve")
    if raw is None:
        return None
    ok = isinstance(raw, list) and len(raw) >= 2
    pts: list[tuple[float, float]] = []
    for p in raw if ok else []:
        if not _finite_list(p, 2):
            ok = False
            break
        pts.append((float(p[0]), float(p[1])))
    if not ok:
        raise ParameterFileError(f"{where}: curve must be a list of [command, thrust] pairs")
    cmds = [c for c, _ in pts]
    thrust = [f for _, f in pts]
    if cmds[0] != -1.0 or cmds[-1] != 1.0 or any(b <= a for a, b in itertools.pairwise(cmds)):
        raise ParameterFileError(f"{where}: curve's commands must increase from -1 to 1")
    if any(b < a for a, b in itertools.pairwise(thrust)):
        raise ParameterFileError(f"{where}: curve's thrust must not decrease with the command")
    if thrust[0] != reverse or thrust[-1] != forward:
        raise ParameterFileError(
            f"{where}: curve's ends ({thrust[0]:g}, {thrust[-1]:g} N) must be the thrust "
            f"limits [{reverse:g}, {forward:g}]"
        )
    return tuple(pts)


def thruster_from_table(table: Any, index: int, source: str) -> Thruster:
    """One ``[[thrusters.unit]]`` table, checked field by field (errors name the thruster)."""
    if not isinstance(table, dict):
        raise ParameterFileError(f"{source}: thrusters.unit[{index}] must be a table")
    name = table.get("name", f"T{index + 1}")
    if not isinstance(name, str) or not name.strip():
        raise ParameterFileError(f"{source}: thrusters.unit[{index}].name must be text")
    where = f"{source}: thruster {name!r}"
    unknown = sorted(set(table) - set(FIELDS))
    if unknown:
        raise ParameterFileError(f"{where}: unknown entry {unknown[0]!r}")
    position = _vector(table, "position", where)
    d = _vector(table, "direction", where)
    norm = math.sqrt(sum(x * x for x in d))
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        raise ParameterFileError(
            f"{where}: direction must be a unit vector, its length is {norm:.4g}"
        )
    limits = table.get("thrust")
    if not _finite_list(limits, 2):
        raise ParameterFileError(f"{where}: thrust must be [reverse, forward] in N")
    reverse, forward = float(limits[0]), float(limits[1])
    if not reverse < 0.0 < forward:
        raise ParameterFileError(
            f"{where}: thrust must be [reverse, forward] with reverse < 0 < forward, "
            f"got [{reverse:g}, {forward:g}]"
        )
    dead = _scalar(table, "dead_band", where, 0.0)
    assert dead is not None
    if not 0.0 <= dead < min(forward, -reverse):
        raise ParameterFileError(
            f"{where}: dead_band must be at least 0 and below both limits, got {dead:g}"
        )
    lag = _scalar(table, "time_constant", where, 0.0)
    assert lag is not None
    if not 0.0 <= lag <= 10.0:
        raise ParameterFileError(f"{where}: time_constant must be between 0 and 10 s, got {lag:g}")
    rate = _scalar(table, "rate_limit", where, None)
    if rate is not None and rate <= 0.0:
        raise ParameterFileError(f"{where}: rate_limit must be positive (N/s), got {rate:g}")
    return Thruster(
        name=name,
        position=position,
        direction=(d[0] / norm, d[1] / norm, d[2] / norm),
        reverse=reverse,
        forward=forward,
        dead_band=dead,
        time_constant=lag,
        rate_limit=rate,
        curve=_curve(table, where, reverse, forward),
    )


def thrusters_from_list(units: Any, source: str) -> Thrusters:
    """The ``[[thrusters.unit]]`` tables of a vehicle file, checked: 1 to
    :data:`MAX_THRUSTERS` thrusters with distinct names that produce every axis."""
    if not isinstance(units, list) or not 1 <= len(units) <= MAX_THRUSTERS:
        raise ParameterFileError(
            f"{source}: thrusters.unit must be 1 to {MAX_THRUSTERS} thruster tables"
        )
    out = Thrusters(tuple(thruster_from_table(t, i, source) for i, t in enumerate(units)))
    seen: set[str] = set()
    for n in out.names:
        if n in seen:
            raise ParameterFileError(f"{source}: two thrusters are named {n!r}")
        seen.add(n)
    cap = out.capacity()
    scale = max(max(out.upper), -min(out.lower))
    missing = [FORCES[i] for i, c in enumerate(cap) if c <= 1e-9 * scale]
    if missing:
        raise ParameterFileError(
            f"{source}: the thrusters cannot produce {', '.join(missing)} in both directions "
            "(the controller commands all six axes)"
        )
    return out


def deliverable_box(B: Array, lo: Array, hi: Array) -> tuple[float, ...]:
    """The largest ``s`` times the per-axis capacity whose every corner ``B f`` reaches with
    ``lo <= f <= hi``: one linear program (HiGHS) over ``s`` and a thrust vector per corner.
    The wrenches the thrusters give are a convex set (the image of their box), so its corners
    inside means the whole box is."""
    return _deliverable(_key(B, lo, hi))


@functools.lru_cache(maxsize=64)
def _deliverable(key: Key) -> tuple[float, ...]:
    import itertools

    from scipy.optimize import linprog
    from scipy.sparse import block_diag, hstack

    B, lo, hi = _unkey(key)
    cap = np.array(_capacity(key))
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=6)))
    n, m = B.shape[1], len(corners)
    # Variables (f_1 .. f_m, s): maximise s subject to B f_j - s (cap * corner_j) = 0.
    a_eq = hstack([block_diag([B] * m), -(corners * cap).reshape(-1, 1)]).tocsc()
    r = linprog(
        np.r_[np.zeros(n * m), -1.0],
        A_eq=a_eq,
        b_eq=np.zeros(6 * m),
        bounds=[*zip(np.tile(lo, m), np.tile(hi, m), strict=True), (0.0, 1.0)],
        method="highs",
    )
    s = float(r.x[-1]) if r.status == 0 and r.x is not None else 0.0
    return tuple(float(c) * s for c in cap)
