"""The paper's test cases (station keeping, spiral; with and without Delta_f) as data.

A :class:`Scenario` is a frozen description of one closed-loop run: the reference, the
disturbance, the thruster limits, the start, the heading law, the horizon and the
steady-state window. Every field can be overridden with :meth:`Scenario.with_overrides`,
so the paper's cases and the variants beyond it (start on the path, heading along the
path) are all the same object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from sim_core.errors import ScenarioError
from sim_core.gains import Gains

Array = NDArray[np.float64]

#: Delta_f of the appendix: a + a sin(omega t), amplitudes in N and N m.
DISTURBANCE_AMPLITUDE = (12.5, 12.5, 25.0, 5.2, 6.3, 2.6)
DISTURBANCE_FREQUENCY = 0.785  # rad/s

#: Weights of sections 4.1 and 4.2 (diagonals, MODEL-NOTES "Weights used in the paper").
PAPER_GAINS: dict[str, Gains] = {
    "station": Gains.scaled(100.0, (10, 1) * 6, 0.1, (1,) * 6),
    "station-dist": Gains.scaled(
        1e6, (100, 1, 100, 1, 100, 90, 100, 1, 100, 1, 100, 90), 100.0, (0.1,) * 3 + (1,) * 3
    ),
    "spiral": Gains.scaled(
        1e6, (950, 1, 950, 1, 120, 90, 9, 1, 9, 1, 40, 9), 100.0, (0.01, 0.01, 0.01, 1, 1, 0.1)
    ),
}
PAPER_GAINS["spiral-dist"] = PAPER_GAINS["spiral"]

ReferenceKind = Literal["station", "spiral"]
StartKind = Literal["origin", "path"]
HeadingKind = Literal["fixed", "path"]


@dataclass(frozen=True)
class Scenario:
    """One closed-loop test case.

    Attributes
    ----------
    name : str
    reference : {"station", "spiral"}
        Set point ``target`` (angles 0), or the spiral of eq. (26).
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
    heading : {"fixed", "path"}
        Desired yaw 0, or along the path (psi_d = atan2(ydot_d, xdot_d), unwrapped).
    window : (float, float) or None
        Steady-state window [t0, t1] in s; None is the second half of the horizon.
    paper_gains : Gains
        The paper's weights for this case (``--gains paper``).
    vehicle : str
        Bundled parameter set or TOML path (see ``sim_core.vehicle.load_params``).
    divergence_bound : float
        A position error beyond this many metres ends the run as diverged.
    """

    name: str
    reference: ReferenceKind
    paper_gains: Gains
    duration: float = 60.0
    dt: float = 0.01
    disturbance: bool = False
    disturbance_known: bool = False
    saturation: bool = True
    start: StartKind = "origin"
    heading: HeadingKind = "fixed"
    window: tuple[float, float] | None = None
    target: tuple[float, float, float] = (3.0, 2.0, 1.0)
    spiral_radius: float = 5.0
    spiral_omega: float = math.pi / 30.0
    spiral_climb: float = 0.1
    vehicle: str = "proteo"
    divergence_bound: float = 50.0
    description: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        self._validate()

    def _validate(self) -> None:
        def bad(msg: str) -> ScenarioError:
            return ScenarioError(f"scenario {self.name!r}: {msg}")

        if self.reference not in ("station", "spiral"):
            raise bad(f"reference must be 'station' or 'spiral', got {self.reference!r}")
        if self.start not in ("origin", "path"):
            raise bad(f"start must be 'origin' or 'path', got {self.start!r}")
        if self.heading not in ("fixed", "path"):
            raise bad(f"heading must be 'fixed' or 'path', got {self.heading!r}")
        if self.heading == "path" and self.reference != "spiral":
            raise bad("heading 'path' needs a moving reference (the spiral)")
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
        for v in (*self.target, self.spiral_radius, self.spiral_omega, self.spiral_climb):
            if not math.isfinite(v):
                raise bad("reference parameters must be finite")

    @property
    def n_steps(self) -> int:
        """Number of RK4 steps over the horizon."""
        return round(self.duration / self.dt)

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
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ScenarioError(f"unknown scenario field(s): {', '.join(unknown)}")
        if "window" in changes and changes["window"] is not None:
            changes["window"] = tuple(float(v) for v in changes["window"])
        return replace(self, **changes)

    def disturbance_at(self, t: float) -> Array:
        """Delta_f(t) of the appendix when the scenario has it, else zeros, (6,)."""
        if not self.disturbance:
            return np.zeros(6)
        a = np.array(DISTURBANCE_AMPLITUDE)
        return np.asarray(a + a * math.sin(DISTURBANCE_FREQUENCY * t))

    def reference_trajectory(self, t: Array) -> Array:
        """Desired state z(t) of eq. (13) on the time grid t, (len(t), 12).

        Positions and their time derivatives; desired roll and pitch (and yaw, unless the
        heading follows the path) are 0 with zero rate.
        """
        t = np.asarray(t, dtype=np.float64)
        z = np.zeros((t.size, 12))
        if self.reference == "station":
            z[:, 0], z[:, 2], z[:, 4] = self.target
            return z
        R, w, c = self.spiral_radius, self.spiral_omega, self.spiral_climb
        z[:, 0] = R * np.sin(w * t)
        z[:, 1] = R * w * np.cos(w * t)
        z[:, 2] = R * np.cos(w * t)
        z[:, 3] = -R * w * np.sin(w * t)
        z[:, 4] = c * t
        z[:, 5] = c
        if self.heading == "path":
            xd, yd = z[:, 1], z[:, 3]
            xdd = -R * w * w * np.sin(w * t)
            ydd = -R * w * w * np.cos(w * t)
            # Unwrapped on the grid so that the yaw reference is continuous over laps.
            z[:, 10] = np.unwrap(np.arctan2(yd, xd))
            z[:, 11] = (xd * ydd - yd * xdd) / (xd * xd + yd * yd)
        return z

    def initial_state(self) -> Array:
        """x(0): at rest at the origin, or on the reference (position, velocity, heading)."""
        if self.start == "origin":
            return np.zeros(12)
        return np.asarray(self.reference_trajectory(np.zeros(1))[0].copy())


_SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            "station",
            "station",
            PAPER_GAINS["station"],
            description="Station keeping at (3, 2, 1) m from rest at the origin, limits on",
        ),
        Scenario(
            "station-dist",
            "station",
            PAPER_GAINS["station-dist"],
            disturbance=True,
            description="Station keeping with the ocean/umbilical disturbance, limits on",
        ),
        Scenario(
            "spiral",
            "spiral",
            PAPER_GAINS["spiral"],
            saturation=False,
            description="Spiral of eq. (26) from rest at the origin, limits off (as the paper)",
        ),
        Scenario(
            "spiral-dist",
            "spiral",
            PAPER_GAINS["spiral-dist"],
            saturation=False,
            disturbance=True,
            description="Spiral with the ocean/umbilical disturbance, limits off",
        ),
        Scenario(
            "spiral-path",
            "spiral",
            PAPER_GAINS["spiral"],
            saturation=True,
            disturbance=True,
            start="path",
            heading="path",
            description="The spiral a real vehicle can fly: limits on, heading along the path, "
            "Delta_f, starting on the path",
        ),
    )
}


def scenario_names() -> list[str]:
    """Names of the built-in scenarios."""
    return list(_SCENARIOS)


def get_scenario(name: str, **overrides: Any) -> Scenario:
    """The built-in scenario ``name``, with optional field overrides.

    Raises
    ------
    ScenarioError
        Unknown name (the message lists the known ones) or an invalid override.
    """
    try:
        base = _SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r} (known: {', '.join(_SCENARIOS)})") from None
    return base.with_overrides(**overrides) if overrides else base
