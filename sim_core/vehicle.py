"""The 6-DOF model of the Proteo HROV: kinematics, rigid-body and hydrodynamic terms.

The body-frame dynamics are eq. (7) of COB-2021-0395 (Fossen, 2011)::

    M nu_dot + C(nu) nu + D(nu) nu + g(eta2) = tau + Delta_f,        eta_dot = J(eta2) nu,

and the Earth-frame form used by the controller is eq. (9)::

    eta_ddot = (-J M^-1 (C + D) J^-1 + Jdot J^-1) eta_dot + J M^-1 (tau + d),   d = Delta_f - g.

The state of eq. (10) interleaves positions and rates:
``x = [x, xdot, y, ydot, z, zdot, phi, phidot, theta, thetadot, psi, psidot]``, so
``eta = x[0::2]`` and ``eta_dot = x[1::2]``.

The general building blocks (``rotation_matrix``, ``euler_rate_matrix``,
``coriolis_matrix``, ``restoring_forces``) accept any symmetric inertia matrix and any centre
of gravity and buoyancy, so they can be checked against independent values (MODEL-NOTES,
"Independent checks"); :class:`Vehicle` specializes them to the Proteo data of Table 3.
"""

from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim_core.errors import EulerSingularityError, ParameterFileError
from sim_core.names import AXES as _AXES
from sim_core.thrusters import Thrusters, thrusters_from_list

Array = NDArray[np.float64]

#: Largest |pitch| the Euler-angle kinematics accept. J2 has tan(theta) and 1/cos(theta);
#: past 89 deg they exceed 57 and grow without bound, so states beyond are refused.
PITCH_LIMIT = math.radians(89.0)

#: Names of the six degrees of freedom, in the order of eta, nu and tau (``sim_core.names``).
AXES = _AXES

_ADDED = ("X_udot", "Y_vdot", "Z_wdot", "K_pdot", "M_qdot", "N_rdot")
_LINEAR = ("X_u", "Y_v", "Z_w", "K_p", "M_q", "N_r")
_QUADRATIC = ("X_uu", "Y_vv", "Z_ww", "K_pp", "M_qq", "N_rr")
#: The restoring terms an identification fits: the net weight and the buoyancy's moments
#: about the CG (W - B, B x_b, B y_b, B z_b; the file holds W, B and r_b).
RESTORING = ("W_minus_B", "B_xb", "B_yb", "B_zb")
#: Every parameter a log can identify (``sim_core.identify``), in its regressor's order.
IDENTIFIABLE: tuple[str, ...] = (*_ADDED, *_LINEAR, *_QUADRATIC, *RESTORING)


@dataclass(frozen=True)
class Uncertainty:
    """What an identification left open of a vehicle file's parameters: the covariance of
    the fitted ones (``IDENTIFIABLE`` names), centred on the file's own values, and where
    it came from. A robust study can draw its plants from it (``conditions.plants:
    identified``)."""

    names: tuple[str, ...]
    covariance: tuple[tuple[float, ...], ...]
    log: str = ""
    method: str = ""

    def matrix(self) -> NDArray[np.float64]:
        return np.asarray(self.covariance, dtype=np.float64)

    def std_errors(self) -> tuple[float, ...]:
        return tuple(math.sqrt(max(self.covariance[i][i], 0.0)) for i in range(len(self.names)))


def skew(v: Array) -> Array:
    """Return the cross-product matrix S(v), so that ``skew(a) @ b == np.cross(a, b)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]], dtype=np.float64)


def rotation_matrix(eta2: Array) -> Array:
    """Body-to-Earth rotation J1(eta2) of eq. (6) (zyx convention, Fossen's Rzyx).

    Parameters
    ----------
    eta2 : (3,) array
        Roll, pitch and yaw (phi, theta, psi) in rad.

    Returns
    -------
    (3, 3) ndarray, orthonormal with determinant 1.
    """
    phi, theta, psi = float(eta2[0]), float(eta2[1]), float(eta2[2])
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth],
            [spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi],
            [-sth, cth * sphi, cth * cphi],
        ]
    )


def _check_pitch(theta: float) -> None:
    # |cos(theta)| rather than |theta| so that any representation of the angle works.
    if not math.isfinite(theta) or abs(math.cos(theta)) < math.cos(PITCH_LIMIT):
        raise EulerSingularityError(
            f"pitch theta = {math.degrees(theta):.3f} deg is within "
            f"{90.0 - math.degrees(PITCH_LIMIT):.1f} deg of the Euler singularity at "
            "+-90 deg; the Euler-angle model is not defined there"
        )


def euler_rate_matrix(eta2: Array) -> Array:
    """Angular-velocity transformation J2(eta2) of eq. (6) (Fossen's Tzyx).

    Maps body rates (p, q, r) to Euler-angle rates.

    Raises
    ------
    EulerSingularityError
        If |cos(theta)| < cos(PITCH_LIMIT): J2 is singular at theta = +-90 deg.
    """
    phi, theta = float(eta2[0]), float(eta2[1])
    _check_pitch(theta)
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    return np.array(
        [
            [1.0, sphi * tth, cphi * tth],
            [0.0, cphi, -sphi],
            [0.0, sphi / cth, cphi / cth],
        ]
    )


def euler_rate_matrix_inverse(eta2: Array) -> Array:
    """Inverse of J2: maps Euler-angle rates to body rates (p, q, r).

    Raises
    ------
    EulerSingularityError
        As :func:`euler_rate_matrix`; the inverse exists at the singularity, but the
        state is outside the model's domain there.
    """
    phi, theta = float(eta2[0]), float(eta2[1])
    _check_pitch(theta)
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    return np.array([[1.0, 0.0, -sth], [0.0, cphi, cth * sphi], [0.0, -sphi, cth * cphi]])


def jacobian(eta2: Array) -> Array:
    """Block-diagonal kinematic Jacobian J(eta2) = diag(J1, J2) of eq. (5), (6, 6)."""
    J = np.zeros((6, 6))
    J[:3, :3] = rotation_matrix(eta2)
    J[3:, 3:] = euler_rate_matrix(eta2)
    return J


def jacobian_inverse(eta2: Array) -> Array:
    """Inverse of J(eta2): diag(J1^T, J2^-1), (6, 6)."""
    Ji = np.zeros((6, 6))
    Ji[:3, :3] = rotation_matrix(eta2).T
    Ji[3:, 3:] = euler_rate_matrix_inverse(eta2)
    return Ji


def jacobian_derivative(eta2: Array, nu: Array) -> Array:
    """Time derivative Jdot of J(eta2) along the motion with body velocity nu, (6, 6).

    J1dot = J1 S(omega) with omega = (p, q, r); J2dot follows from differentiating J2 with
    respect to phi and theta, whose rates are J2 omega.
    """
    phi, theta = float(eta2[0]), float(eta2[1])
    omega = np.asarray(nu[3:6], dtype=np.float64)
    J1 = rotation_matrix(eta2)
    J2 = euler_rate_matrix(eta2)
    phidot, thetadot, _ = J2 @ omega
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth, tth = math.cos(theta), math.sin(theta), math.tan(theta)
    sec2 = 1.0 / (cth * cth)
    dJ2_dphi = np.array(
        [[0.0, cphi * tth, -sphi * tth], [0.0, -sphi, -cphi], [0.0, cphi / cth, -sphi / cth]]
    )
    dJ2_dtheta = np.array(
        [
            [0.0, sphi * sec2, cphi * sec2],
            [0.0, 0.0, 0.0],
            [0.0, sphi * sth * sec2, cphi * sth * sec2],
        ]
    )
    Jd = np.zeros((6, 6))
    Jd[:3, :3] = J1 @ skew(omega)
    Jd[3:, 3:] = dJ2_dphi * phidot + dJ2_dtheta * thetadot
    return Jd


def coriolis_matrix(M: Array, nu: Array) -> Array:
    """Coriolis-centripetal matrix C(nu) from a symmetric inertia matrix (Fossen's m2c).

    ``C = [[0, -S(M11 nu1 + M12 nu2)], [-S(M11 nu1 + M12 nu2), -S(M21 nu1 + M22 nu2)]]``.
    It is skew-symmetric for any nu. For the diagonal M of the appendix it is the matrix
    printed there, with the factor u that the print drops restored (MODEL-NOTES).
    """
    Ms = 0.5 * (M + M.T)
    nu1, nu2 = nu[:3], nu[3:]
    a = Ms[:3, :3] @ nu1 + Ms[:3, 3:] @ nu2
    b = Ms[3:, :3] @ nu1 + Ms[3:, 3:] @ nu2
    C = np.zeros((6, 6))
    Sa = skew(a)
    C[:3, 3:] = -Sa
    C[3:, :3] = -Sa
    C[3:, 3:] = -skew(b)
    return C


def restoring_forces(weight: float, buoyancy: float, r_g: Array, r_b: Array, eta2: Array) -> Array:
    """Gravity and buoyancy vector g(eta2) in the body frame (Fossen's gvect), (6,).

    With the centre of gravity at the origin this is the appendix's g(eta2).
    """
    phi, theta = float(eta2[0]), float(eta2[1])
    sth, cth = math.sin(theta), math.cos(theta)
    sphi, cphi = math.sin(phi), math.cos(phi)
    W, B = weight, buoyancy
    xg, yg, zg = r_g
    xb, yb, zb = r_b
    return np.array(
        [
            (W - B) * sth,
            -(W - B) * cth * sphi,
            -(W - B) * cth * cphi,
            -(yg * W - yb * B) * cth * cphi + (zg * W - zb * B) * cth * sphi,
            (zg * W - zb * B) * sth + (xg * W - xb * B) * cth * cphi,
            -(xg * W - xb * B) * cth * sphi - (yg * W - yb * B) * sth,
        ]
    )


@dataclass(frozen=True)
class VehicleParams:
    """A vehicle's parameters, loaded from a TOML vehicle file (``docs/reference/vehicles.md``).

    All six-vectors are ordered as (surge, sway, heave, roll, pitch, yaw). Hydrodynamic
    derivatives use SNAME signs (added mass and damping derivatives are negative). The body
    origin is the centre of gravity (``r_g`` = 0), which keeps M = M_RB + M_A diagonal as
    the model (and the fast engine's kernel) assume.
    """

    name: str
    description: str
    m: float
    weight: float
    buoyancy: float
    inertia: tuple[float, float, float]
    r_g: tuple[float, float, float]
    r_b: tuple[float, float, float]
    added_mass: tuple[float, ...]
    linear_damping: tuple[float, ...]
    quadratic_damping: tuple[float, ...]
    tau_max: tuple[float, ...]
    size: tuple[float, float, float]
    #: Where the file was read from (a bundled name, a path, or "<upload>").
    source: str = ""
    #: Where the numbers come from (the file's ``source`` entry: a citation).
    citation: str = ""
    #: First-order thruster time constants per axis, s, when the file gives them (the
    #: realistic loop's ``thruster_lag: vehicle`` uses them).
    thruster_lag: tuple[float, ...] | None = None
    #: The file declares damping that injects energy (a positive derivative) on purpose.
    energy_injecting_damping: bool = False
    #: The fitted parameters' covariance, for a file written by ``sdre-tune identify``.
    uncertainty: Uncertainty | None = None
    #: The thrusters, when the file describes them (``sim_core.thrusters``); ``tau_max`` is
    #: then their per-axis capacity.
    thrusters: Thrusters | None = None

    def __post_init__(self) -> None:
        where = self.source or self.name
        for label, vec, n in (
            ("rigid_body.Ix/Iy/Iz", self.inertia, 3),
            ("rigid_body.r_g", self.r_g, 3),
            ("rigid_body.r_b", self.r_b, 3),
            ("added_mass", self.added_mass, 6),
            ("linear_damping", self.linear_damping, 6),
            ("quadratic_damping", self.quadratic_damping, 6),
            ("thrusters.tau_max", self.tau_max, 6),
            ("size", self.size, 3),
        ):
            if len(vec) != n or not all(math.isfinite(v) for v in vec):
                raise ParameterFileError(f"{where}: {label} needs {n} finite numbers")
        for label, v in (
            ("rigid_body.m", self.m),
            ("rigid_body.weight", self.weight),
            ("rigid_body.buoyancy", self.buoyancy),
        ):
            if not (math.isfinite(v) and v > 0):
                raise ParameterFileError(f"{where}: {label} must be positive, got {v:g}")
        for axis, v in zip(("Ix", "Iy", "Iz"), self.inertia, strict=True):
            if v <= 0:
                raise ParameterFileError(f"{where}: rigid_body.{axis} must be positive, got {v:g}")
        if any(v != 0.0 for v in self.r_g):
            raise ParameterFileError(
                f"{where}: rigid_body.r_g must be [0, 0, 0]: the model's body origin is the "
                "centre of gravity (M stays diagonal); give r_b relative to it"
            )
        for i, v in enumerate(self.tau_max):
            if v <= 0:
                raise ParameterFileError(
                    f"{where}: thrusters.tau_max[{i}] must be positive, got {v:g}"
                )
        for key, v in zip(("length", "width", "height"), self.size, strict=True):
            if v <= 0:
                raise ParameterFileError(f"{where}: size.{key} must be positive, got {v:g}")
        for i, v in enumerate(self.mass_diagonal):
            if v <= 0:
                raise ParameterFileError(
                    f"{where}: M = M_RB + M_A is not positive definite: its {AXES[i]} entry "
                    f"m - {_ADDED[i]} (or I - {_ADDED[i]}) is {v:g}"
                )
        if not self.energy_injecting_damping:
            for table, names, vec in (
                ("linear_damping", _LINEAR, self.linear_damping),
                ("quadratic_damping", _QUADRATIC, self.quadratic_damping),
            ):
                for name, v in zip(names, vec, strict=True):
                    if v > 0:
                        raise ParameterFileError(
                            f"{where}: {table}.{name} = {v:g} > 0 injects energy "
                            "(D = -diag(...)); set energy_injecting_damping = true if intended"
                        )
        if self.thruster_lag is not None and (
            len(self.thruster_lag) != 6
            or not all(math.isfinite(v) and 0.0 <= v <= 10.0 for v in self.thruster_lag)
        ):
            raise ParameterFileError(
                f"{where}: thrusters.lag needs 1 or 6 time constants between 0 and 10 s"
            )

    @property
    def full_scale(self) -> tuple[float, ...]:
        """The largest command the vehicle can give on every axis at once (N, N m): the box,
        or with thrusters the box they give in any mix of axes (``Thrusters.deliverable``),
        not each axis's capacity alone. Bryson's rule and the excitation plan size by it."""
        return self.tau_max if self.thrusters is None else self.thrusters.deliverable()

    @property
    def mass_diagonal(self) -> tuple[float, ...]:
        """Diagonal of M = diag(m - X_udot, ..., I_z - N_rdot)."""
        rigid = (self.m, self.m, self.m, *self.inertia)
        return tuple(r - a for r, a in zip(rigid, self.added_mass, strict=True))

    def summary(self) -> dict[str, Any]:
        """What the file says, as plain data (``sdre-tune vehicle check``, ``/vehicles``)."""
        return {
            "name": self.name,
            "description": self.description,
            "source": self.citation,
            "m": self.m,
            "weight": self.weight,
            "buoyancy": self.buoyancy,
            "net_buoyancy": self.buoyancy - self.weight,
            "inertia": list(self.inertia),
            "r_g": list(self.r_g),
            "r_b": list(self.r_b),
            "added_mass": dict(zip(_ADDED, self.added_mass, strict=True)),
            "linear_damping": dict(zip(_LINEAR, self.linear_damping, strict=True)),
            "quadratic_damping": dict(zip(_QUADRATIC, self.quadratic_damping, strict=True)),
            "mass_diagonal": list(self.mass_diagonal),
            "tau_max": list(self.tau_max),
            "thrusters": self.thrusters.document() if self.thrusters is not None else None,
            "thruster_lag": list(self.thruster_lag) if self.thruster_lag is not None else None,
            "size": dict(zip(("length", "width", "height"), self.size, strict=True)),
            "energy_injecting_damping": self.energy_injecting_damping,
        }


def _entry(doc: dict[str, Any], path: str, where: str) -> Any:
    node: Any = doc
    for key in path.split("."):
        if not isinstance(node, dict) or key not in node:
            raise ParameterFileError(f"{where}: {path} is missing")
        node = node[key]
    return node


def _number(doc: dict[str, Any], path: str, where: str) -> float:
    v = _entry(doc, path, where)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ParameterFileError(f"{where}: {path} must be a number, got {v!r}")
    if not math.isfinite(v):
        raise ParameterFileError(f"{where}: {path} must be finite, got {v!r}")
    return float(v)


def _numbers(doc: dict[str, Any], path: str, n: int, where: str) -> tuple[float, ...]:
    v = _entry(doc, path, where)
    if isinstance(v, int | float) and not isinstance(v, bool) and n == 6 and path.endswith("lag"):
        v = [v] * 6  # one time constant for all axes
    if not isinstance(v, list) or len(v) != n:
        raise ParameterFileError(f"{where}: {path} must be a list of {n} numbers, got {v!r}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise ParameterFileError(f"{where}: {path}[{i}] must be a finite number, got {x!r}")
        out.append(float(x))
    return tuple(out)


#: Top-level keys and tables a vehicle file may hold (anything else is a typo).
_KEYS = {
    "name",
    "description",
    "source",
    "base",
    "energy_injecting_damping",
    "rigid_body",
    "added_mass",
    "linear_damping",
    "quadratic_damping",
    "thrusters",
    "size",
    "identification",
}


def _uncertainty(doc: dict[str, Any], source: str) -> Uncertainty | None:
    """The ``[identification]`` table: ``parameters`` (names), ``covariance`` (a symmetric
    positive semi-definite matrix of their size), optional ``log`` and ``method`` text."""
    table = doc.get("identification")
    if table is None:
        return None
    w = f"{source}: identification"
    if not isinstance(table, dict):
        raise ParameterFileError(f"{w} must be a table")
    unknown = sorted(set(table) - {"parameters", "covariance", "log", "method"})
    if unknown:
        raise ParameterFileError(f"{w}: unknown entry {unknown[0]!r}")
    names = table.get("parameters")
    if (
        not isinstance(names, list)
        or not names
        or not all(isinstance(n, str) and n in IDENTIFIABLE for n in names)
        or len(set(names)) != len(names)
    ):
        raise ParameterFileError(
            f"{w}: parameters must be distinct names of {', '.join(IDENTIFIABLE)}"
        )
    cov = table.get("covariance")
    n = len(names)
    if not (
        isinstance(cov, list)
        and len(cov) == n
        and all(isinstance(r, list) and len(r) == n for r in cov)
        and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for r in cov
            for v in r
        )
    ):
        raise ParameterFileError(f"{w}: covariance must be a {n} x {n} matrix of finite numbers")
    m = np.asarray(cov, dtype=np.float64)
    scale = float(np.abs(m).max()) or 1.0
    if np.abs(m - m.T).max() > 1e-9 * scale:
        raise ParameterFileError(f"{w}: covariance must be symmetric")
    if float(np.linalg.eigvalsh(m).min()) < -1e-9 * scale:
        raise ParameterFileError(f"{w}: covariance must be positive semi-definite")
    for key in ("log", "method"):
        if not isinstance(table.get(key, ""), str):
            raise ParameterFileError(f"{w}: {key} must be text")
    return Uncertainty(
        names=tuple(names),
        covariance=tuple(tuple(float(v) for v in r) for r in cov),
        log=str(table.get("log", "")),
        method=str(table.get("method", "")),
    )


def vehicle_file_document(p: VehicleParams) -> dict[str, Any]:
    """A vehicle file's document of ``p`` (``vehicle_toml`` writes it; ``load_params`` reads
    it back to the same parameters)."""
    doc: dict[str, Any] = {
        "name": p.name,
        "description": p.description,
        "source": p.citation,
        "rigid_body": {
            "m": p.m,
            "weight": p.weight,
            "buoyancy": p.buoyancy,
            "Ix": p.inertia[0],
            "Iy": p.inertia[1],
            "Iz": p.inertia[2],
            "r_g": list(p.r_g),
            "r_b": list(p.r_b),
        },
        "added_mass": dict(zip(_ADDED, p.added_mass, strict=True)),
        "linear_damping": dict(zip(_LINEAR, p.linear_damping, strict=True)),
        "quadratic_damping": dict(zip(_QUADRATIC, p.quadratic_damping, strict=True)),
        "thrusters": (
            {"unit": p.thrusters.document()}
            if p.thrusters is not None
            else {"tau_max": list(p.tau_max)}
        ),
        "size": dict(zip(("length", "width", "height"), p.size, strict=True)),
    }
    if p.thruster_lag is not None:
        doc["thrusters"]["lag"] = list(p.thruster_lag)
    if p.energy_injecting_damping:
        doc["energy_injecting_damping"] = True
    u = p.uncertainty
    if u is not None:
        doc["identification"] = {
            "parameters": list(u.names),
            "covariance": [list(r) for r in u.covariance],
            "log": u.log,
            "method": u.method,
        }
    return doc


def vehicle_toml(p: VehicleParams, header: str = "") -> str:
    """The TOML text of ``p``'s vehicle file, after ``header`` (comment lines)."""
    import tomli_w

    lines = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    return lines + tomli_w.dumps(vehicle_file_document(p))


def _flatten(doc: dict[str, Any], source: str) -> VehicleParams:
    unknown = sorted(set(doc) - _KEYS)
    if unknown:
        raise ParameterFileError(f"{source}: unknown entry {unknown[0]!r}")
    name = _entry(doc, "name", source)
    if not isinstance(name, str) or not name.strip():
        raise ParameterFileError(f"{source}: name must be a non-empty string")
    flag = doc.get("energy_injecting_damping", False)
    if not isinstance(flag, bool):
        raise ParameterFileError(f"{source}: energy_injecting_damping must be true or false")
    lag = (
        _numbers(doc, "thrusters.lag", 6, source)
        if isinstance(doc.get("thrusters"), dict) and "lag" in doc["thrusters"]
        else None
    )
    return VehicleParams(
        name=name,
        description=str(doc.get("description", "")),
        m=_number(doc, "rigid_body.m", source),
        weight=_number(doc, "rigid_body.weight", source),
        buoyancy=_number(doc, "rigid_body.buoyancy", source),
        inertia=tuple(_number(doc, f"rigid_body.{k}", source) for k in ("Ix", "Iy", "Iz")),  # type: ignore[arg-type]
        r_g=_numbers(doc, "rigid_body.r_g", 3, source),  # type: ignore[arg-type]
        r_b=_numbers(doc, "rigid_body.r_b", 3, source),  # type: ignore[arg-type]
        added_mass=tuple(_number(doc, f"added_mass.{k}", source) for k in _ADDED),
        linear_damping=tuple(_number(doc, f"linear_damping.{k}", source) for k in _LINEAR),
        quadratic_damping=tuple(_number(doc, f"quadratic_damping.{k}", source) for k in _QUADRATIC),
        tau_max=(acts := _actuators(doc, source))[1],  # checked in the file's order
        size=tuple(_number(doc, f"size.{k}", source) for k in ("length", "width", "height")),  # type: ignore[arg-type]
        source=source,
        citation=str(doc.get("source", "")),
        thruster_lag=lag,
        energy_injecting_damping=flag,
        uncertainty=_uncertainty(doc, source),
        thrusters=acts[0],
    )


def _actuators(doc: dict[str, Any], source: str) -> tuple[Thrusters | None, tuple[float, ...]]:
    """The file's thrusters (``[[thrusters.unit]]``) and the box they stand for, or no
    thrusters and the file's box (``thrusters.tau_max``): one or the other."""
    table = doc.get("thrusters")
    if not isinstance(table, dict) or "unit" not in table:
        return None, _numbers(doc, "thrusters.tau_max", 6, source)
    for key in ("tau_max", "lag"):
        if key in table:
            raise ParameterFileError(
                f"{source}: thrusters.{key} with thrusters.unit: a file gives either its "
                "thrusters (each with its limits and time constant) or the box"
            )
    unknown = sorted(set(table) - {"unit"})
    if unknown:
        raise ParameterFileError(f"{source}: unknown entry thrusters.{unknown[0]}")
    units = thrusters_from_list(table["unit"], source)
    return units, units.capacity()


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        # A file's thrusters replace its base's whole: a box and thrusters do not mix.
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key != "thrusters":
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _read_toml(path: Path | str, text: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterFileError(f"{path}: not valid TOML ({exc})") from None


def _bundled_text(name: str) -> str:
    res = resources.files("sim_core").joinpath("data", f"{name}.toml")
    if not res.is_file():
        known = ", ".join(bundled_parameter_sets())
        raise ParameterFileError(f"unknown vehicle parameter set {name!r} (known: {known})")
    return res.read_text(encoding="utf-8")


def bundled_parameter_sets() -> list[str]:
    """Names of the vehicle files shipped with the package ("proteo", "bluerov2-heavy", ...)."""
    return list(_bundled_names())


@functools.cache
def _bundled_names() -> tuple[str, ...]:
    # Package data does not change while a process runs; the service asks for every study
    # it lists (is its vehicle a bundled one?), and each answer listed a directory.
    data = resources.files("sim_core").joinpath("data")
    return tuple(
        sorted(p.name.removesuffix(".toml") for p in data.iterdir() if p.name.endswith(".toml"))
    )


def vehicle_document(name_or_path: str | Path) -> dict[str, Any]:
    """A vehicle file as a TOML document with its ``base`` chain merged in (no validation)."""
    path = Path(name_or_path)
    if path.suffix == ".toml":
        if not path.is_file():
            raise ParameterFileError(f"{path}: no such parameter file")
        return _resolve_base(_read_toml(path, path.read_text(encoding="utf-8")), str(path))
    source = str(name_or_path)
    return _resolve_base(_read_toml(source, _bundled_text(source)), source)


def _resolve_base(doc: dict[str, Any], source: str) -> dict[str, Any]:
    seen = {source}
    while "base" in doc:
        base_name = doc.pop("base")
        if not isinstance(base_name, str):
            raise ParameterFileError(f"{source}: base must name a bundled vehicle")
        if base_name in seen:
            raise ParameterFileError(f"{source}: circular base {base_name!r}")
        seen.add(base_name)
        doc = _merge(_read_toml(base_name, _bundled_text(base_name)), doc)
    return doc


def document_with_base(doc: dict[str, Any], source: str = "<document>") -> dict[str, Any]:
    """A vehicle document with its ``base`` chain merged in, as the loader merges it (a
    table overrides its base's entry by entry; ``[thrusters]`` replaces the base's whole);
    not validated. An upload is stored this way, complete."""
    return _resolve_base(dict(doc), source)


def params_from_document(doc: dict[str, Any], source: str = "<document>") -> VehicleParams:
    """Validate a vehicle document (a parsed TOML file, its base already merged)."""
    if not isinstance(doc, dict):
        raise ParameterFileError(f"{source}: a vehicle file is a table of entries")
    return _flatten(_resolve_base(dict(doc), source), source)


def params_from_toml(text: str, source: str = "<upload>") -> VehicleParams:
    """Validate a vehicle file given as TOML text (an upload)."""
    return params_from_document(_read_toml(source, text), source)


def load_params(name_or_path: str | Path | VehicleParams = "proteo") -> VehicleParams:
    """Load vehicle parameters by bundled name ("proteo", "bluerov2-heavy") or TOML path.

    A file may name a ``base`` parameter set; its tables then override the base's entries.
    Already-loaded parameters are returned as they are.
    """
    if isinstance(name_or_path, VehicleParams):
        return name_or_path
    path = Path(name_or_path)
    source = str(path) if path.suffix == ".toml" else str(name_or_path)
    return _flatten(vehicle_document(name_or_path), source)


@dataclass(frozen=True)
class Vehicle:
    """The Proteo HROV model: M, C(nu), D(nu), g(eta2), the plant and its SDC form.

    Parameters
    ----------
    params : VehicleParams
        Table 3 data (see :func:`load_params`).
    """

    params: VehicleParams
    M: Array = field(init=False, repr=False)
    M_inv: Array = field(init=False, repr=False)
    tau_max: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        M = np.diag(np.array(self.params.mass_diagonal))
        M_inv = np.diag(1.0 / np.array(self.params.mass_diagonal))
        tau_max = np.array(self.params.tau_max)
        for arr in (M, M_inv, tau_max):
            arr.flags.writeable = False
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "M_inv", M_inv)
        object.__setattr__(self, "tau_max", tau_max)

    @classmethod
    def load(cls, name_or_path: str | Path | VehicleParams = "proteo") -> Vehicle:
        """Build the vehicle from a bundled name, a TOML file path or loaded parameters."""
        return cls(load_params(name_or_path))

    def C(self, nu: Array) -> Array:
        """Coriolis-centripetal matrix C(nu) (rigid body plus added mass), (6, 6)."""
        return coriolis_matrix(self.M, nu)

    def D(self, nu: Array) -> Array:
        """Damping matrix D(nu) = -diag(X_u + X_uu|u|, ..., N_r + N_rr|r|), (6, 6)."""
        lin = np.array(self.params.linear_damping)
        quad = np.array(self.params.quadratic_damping)
        return np.diag(-(lin + quad * np.abs(nu)))

    def g(self, eta2: Array) -> Array:
        """Restoring force and moment vector g(eta2) of the appendix, (6,)."""
        p = self.params
        return restoring_forces(
            p.weight, p.buoyancy, np.array(p.r_g), np.array(p.r_b), np.asarray(eta2)
        )

    def body_acceleration(self, nu: Array, eta2: Array, tau: Array, delta_f: Array) -> Array:
        """nu_dot from eq. (7): M^-1 (tau + Delta_f - C(nu) nu - D(nu) nu - g(eta2))."""
        rhs = tau + delta_f - self.C(nu) @ nu - self.D(nu) @ nu - self.g(eta2)
        return np.asarray(self.M_inv @ rhs)

    def derivative(
        self, x: Array, tau: Array, delta_f: Array, current: Array | None = None
    ) -> Array:
        """Plant derivative x_dot = f(x, tau, Delta_f) of eq. (10), computed in the body frame.

        nu = J^-1 eta_dot, nu_dot from eq. (7), and eta_ddot = Jdot nu + J nu_dot (eq. 8).
        This is computed independently of :meth:`sdc` so that the two can check each other.
        With a ``current`` (constant, Earth frame, m/s) the hydrodynamic terms act on the
        relative velocity (:meth:`body_acceleration_in_current`).
        """
        eta2 = x[6::2]
        etadot = x[1::2]
        nu = jacobian_inverse(eta2) @ etadot
        if current is None:
            nudot = self.body_acceleration(nu, eta2, tau, delta_f)
        else:
            nudot = self.body_acceleration_in_current(nu, eta2, tau, delta_f, current)
        etaddot = jacobian_derivative(eta2, nu) @ nu + jacobian(eta2) @ nudot
        xdot = np.empty(12)
        xdot[0::2] = etadot
        xdot[1::2] = etaddot
        return xdot

    def body_acceleration_in_current(
        self, nu: Array, eta2: Array, tau: Array, delta_f: Array, current: Array
    ) -> Array:
        """nu_dot in a constant, irrotational current V_c (Earth frame), Fossen (2011, 10.3).

        Rigid-body terms act on nu, hydrodynamic terms on nu_r = nu - nu_c, with
        nu_c = (J1^T V_c, 0) and nu_c_dot = -S(omega) nu_c::

            M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r + g
                = tau + Delta_f

        so that M nu_dot = tau + Delta_f - C_RB(nu) nu - C_A(nu_r) nu_r - D(nu_r) nu_r - g
        + M_A nu_c_dot. With V_c = 0 it is :meth:`body_acceleration`.
        """
        p = self.params
        nu_c = np.zeros(6)
        nu_c[:3] = rotation_matrix(eta2).T @ np.asarray(current)
        nu_r = nu - nu_c
        nu_c_dot = np.zeros(6)
        nu_c_dot[:3] = -np.cross(nu[3:], nu_c[:3])
        M_RB = np.diag([p.m, p.m, p.m, *p.inertia])
        M_A = -np.diag(np.array(p.added_mass))
        rhs = (
            tau
            + delta_f
            - coriolis_matrix(M_RB, nu) @ nu
            - coriolis_matrix(M_A, nu_r) @ nu_r
            - self.D(nu_r) @ nu_r
            - self.g(eta2)
            + M_A @ nu_c_dot
        )
        return np.asarray(self.M_inv @ rhs)

    def sdc(self, x: Array) -> tuple[Array, Array]:
        """State-dependent coefficient factorization A(x), B(x) of eqs. (9) and (12).

        ``f(x, tau, Delta_f) = A(x) x + B(x) (tau + d)`` exactly, with d = Delta_f - g(eta2).

        Returns
        -------
        A : (12, 12) ndarray
            Position rows hold the kinematic identity; velocity rows hold
            -J M^-1 (C + D) J^-1 + Jdot J^-1 acting on the rates.
        B : (12, 6) ndarray
            J M^-1 in the velocity rows.
        """
        eta2 = x[6::2]
        etadot = x[1::2]
        J = jacobian(eta2)
        J_inv = jacobian_inverse(eta2)
        nu = J_inv @ etadot
        JMi = J @ self.M_inv
        A_eta = -JMi @ (self.C(nu) + self.D(nu)) @ J_inv + jacobian_derivative(eta2, nu) @ J_inv
        A = np.zeros((12, 12))
        A[0::2, 1::2] = np.eye(6)
        A[1::2, 1::2] = A_eta
        B = np.zeros((12, 6))
        B[1::2, :] = JMi
        return A, B

    def kinetic_energy(self, nu: Array) -> float:
        """Kinetic energy 0.5 nu^T M nu (rigid body plus added mass), J."""
        return float(0.5 * nu @ self.M @ nu)

    def potential_energy(self, eta: Array) -> float:
        """Potential of gravity and buoyancy, J, zero at the origin upright (NED: z down).

        The restoring vector g is its gradient along the motion: d/dt U = nu^T g(eta2).
        """
        p = self.params
        R = rotation_matrix(eta[3:])
        z_cg = eta[2] + (R @ np.array(p.r_g))[2]
        z_cb = eta[2] + (R @ np.array(p.r_b))[2]
        rest = -p.weight * p.r_g[2] + p.buoyancy * p.r_b[2]
        return float(-p.weight * z_cg + p.buoyancy * z_cb - rest)
