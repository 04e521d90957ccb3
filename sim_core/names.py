"""The names of the vehicle's axes, states and forces, defined once.

Every layer names them from here: the gains (Q entries are the states, R entries the
forces), the metrics and results (per axis), the references' pose columns, the CLI's
reports, the REST responses, and the dashboard's pages, which read them from ``/meta``
(``names``) rather than keeping a copy.
"""

from __future__ import annotations

#: The six degrees of freedom, in the order of eta, nu and tau: positions in the Earth frame
#: (m), then the Euler angles roll, pitch, yaw (rad).
AXES: tuple[str, ...] = ("x", "y", "z", "phi", "theta", "psi")
#: The three position axes (m).
POSITION_AXES: tuple[str, ...] = AXES[:3]
#: The controller's 12 states (eq. 10): each axis and its rate, interleaved.
STATES: tuple[str, ...] = tuple(n for a in AXES for n in (a, a + "dot"))
#: The body-frame velocities nu (m/s) and rates (rad/s), SNAME's names, in the same order.
BODY_VELOCITIES: tuple[str, ...] = ("u", "v", "w", "p", "q", "r")
#: The six degrees of freedom by their motion, in the same order (reports of identification).
DOF: tuple[str, ...] = ("surge", "sway", "heave", "roll", "pitch", "yaw")
#: The six generalized forces and moments of tau (N, N m), SNAME's names.
FORCES: tuple[str, ...] = ("X", "Y", "Z", "K", "M", "N")


def axis_unit(axis: str) -> str:
    """The unit of an axis's position or angle: m or rad."""
    return "m" if axis in POSITION_AXES else "rad"


def as_json() -> dict[str, list[str]]:
    """The names as ``/meta`` serves them."""
    return {
        "axes": list(AXES),
        "position_axes": list(POSITION_AXES),
        "states": list(STATES),
        "forces": list(FORCES),
    }
