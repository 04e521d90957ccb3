"""The SDRE tracking controller with the nonlinear compensator, eqs. (19)-(25).

At each state x the controller freezes the SDC matrices A(x), B(x), solves the Riccati
equation (19) for P and applies::

    u = K x + K_z z + K_d d                                             (22)
    K   = -R^-1 B^T P                                                   (23)
    K_z =  R^-1 B^T (P E - A^T)^-1 W                                    (24)
    K_d = -R^-1 B^T (P E - A^T)^-1 P                                    (25)

with E = B R^-1 B^T, C = I, V = W = Q. The disturbance d of eqs. (18), (20), (25) is a
state-space vector: the 6-vector of forces d6 enters as B(x) d6 (MODEL-NOTES). The
compensator knows the hydrostatics, d6 = -g(eta2); with ``disturbance_known`` it is also
given the ocean/umbilical disturbance Delta_f.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_core.gains import Gains
from sim_core.riccati import solve_care
from sim_core.vehicle import Vehicle

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SDREGains:
    """The frozen-state gains of eqs. (23)-(25) at one state, with P of eq. (19).

    Attributes
    ----------
    P : (12, 12) ndarray
    K : (6, 12) ndarray
    K_z : (6, 12) ndarray
    K_d : (6, 12) ndarray
        Acts on the state-space disturbance B(x) d6.
    B : (12, 6) ndarray
        B(x), to map the 6-vector d6 into the state space.
    """

    P: Array
    K: Array
    K_z: Array
    K_d: Array
    B: Array

    def control(self, x: Array, z: Array, d6: Array) -> Array:
        """Unsaturated control u = K x + K_z z + K_d B d6 of eq. (22), (6,)."""
        return np.asarray(self.K @ x + self.K_z @ z + self.K_d @ (self.B @ d6))


def tracking_gains(A: Array, B: Array, Q: Array, R: Array, P: Array) -> SDREGains:
    """K, K_z, K_d of eqs. (23)-(25) from the frozen A, B and the Riccati solution P."""
    RinvBT = np.linalg.solve(R, B.T)
    E = B @ RinvBT
    F = P @ E - A.T
    # One factorization of (P E - A^T) serves both K_z (right-hand side W = Q) and K_d (P).
    X = np.linalg.solve(F, np.hstack((Q, P)))
    n = A.shape[0]
    return SDREGains(
        P=P,
        K=-RinvBT @ P,
        K_z=RinvBT @ X[:, :n],
        K_d=-RinvBT @ X[:, n:],
        B=B,
    )


def saturate(tau: Array, tau_max: Array) -> Array:
    """Clip each axis of tau to [-tau_max, tau_max]."""
    return np.clip(tau, -tau_max, tau_max)


@dataclass(frozen=True)
class SDREController:
    """SDRE controller for a vehicle with fixed diagonal weights.

    Parameters
    ----------
    vehicle : Vehicle
    gains : Gains
        Diagonal Q (12) and R (6).
    """

    vehicle: Vehicle
    gains: Gains

    def riccati_at(self, x: Array) -> Array:
        """P of eq. (19) at state x (a loop that holds P between solves keeps it).

        Raises
        ------
        RiccatiError, EulerSingularityError
            As :meth:`gains_at`.
        """
        A, B = self.vehicle.sdc(x)
        return solve_care(A, B, self.gains.Q, self.gains.R)

    def gains_at(self, x: Array, P: Array | None = None) -> SDREGains:
        """Solve eq. (19) at state x and return the gains of eqs. (23)-(25); with ``P`` (a
        solution held from an earlier state) the gains are formed from it and this state's
        A(x), B(x) without a solve.

        Raises
        ------
        RiccatiError
            No stabilizing solution at this state.
        EulerSingularityError
            The state's pitch is at the Euler singularity.
        """
        A, B = self.vehicle.sdc(x)
        Q, R = self.gains.Q, self.gains.R
        if P is None:
            P = solve_care(A, B, Q, R)
        return tracking_gains(A, B, Q, R, P)

    def compensated_disturbance(self, x: Array, delta_f: Array | None) -> Array:
        """The 6-vector d6 the compensator assumes: -g(eta2), plus Delta_f if it is known."""
        d6 = -self.vehicle.g(x[6::2])
        if delta_f is not None:
            d6 = d6 + delta_f
        return d6

    def control(
        self,
        x: Array,
        z: Array,
        delta_f_known: Array | None = None,
        feedforward: float = 0.0,
        tau_ff: Array | None = None,
        P: Array | None = None,
    ) -> Array:
        """Unsaturated SDRE control tau at state x tracking the reference state z, (6,).

        With a ``feedforward`` share s > 0 and the model's force along the reference
        ``tau_ff`` (``Scenario.feedforward_trajectory``), the law is
        ``(1 - s) u_paper + s (K (x - z) + tau_ff - Delta_f)``: the paper's K_z, K_d
        tracking terms treat z as a set point, so on a moving reference the vehicle lags
        (on the spiral by centimetres); the feedforward gives the force the model needs to
        stay on the reference, and the SDRE gain K acts on the tracking error only.
        ``P``: a Riccati solution held from an earlier step (:meth:`gains_at`).
        """
        g = self.gains_at(x, P)
        if feedforward == 0.0:
            return g.control(x, z, self.compensated_disturbance(x, delta_f_known))
        assert tau_ff is not None
        ff = g.K @ (x - z) + tau_ff
        if delta_f_known is not None:
            ff = ff - delta_f_known
        if feedforward == 1.0:
            return np.asarray(ff)
        paper = g.control(x, z, self.compensated_disturbance(x, delta_f_known))
        return np.asarray((1.0 - feedforward) * paper + feedforward * ff)
