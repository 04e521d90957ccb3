"""Closed-loop simulation: RK4 with the SDRE control held over each step.

This is the reference engine: SciPy's full Riccati solve at every step on the numpy model,
kept straightforward so that it can serve as the oracle for faster engines.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from sim_core.controller import SDREController, saturate
from sim_core.errors import EulerSingularityError, RiccatiError
from sim_core.gains import Gains
from sim_core.metrics import compute_metrics
from sim_core.result import SimulationResult
from sim_core.scenarios import Scenario
from sim_core.vehicle import Vehicle

Array = NDArray[np.float64]


def rk4_step(
    vehicle: Vehicle, scenario: Scenario, t: float, x: Array, tau: Array, dt: float
) -> Array:
    """One RK4 step of the plant with tau held; Delta_f is evaluated at the stage times."""
    f = vehicle.derivative
    d = scenario.disturbance_at
    k1 = f(x, tau, d(t))
    k2 = f(x + 0.5 * dt * k1, tau, d(t + 0.5 * dt))
    k3 = f(x + 0.5 * dt * k2, tau, d(t + 0.5 * dt))
    k4 = f(x + dt * k3, tau, d(t + dt))
    return np.asarray(x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4))


def _divergence(x: Array, z: Array, bound: float) -> str | None:
    if not np.all(np.isfinite(x)):
        return "non-finite state"
    err = float(np.max(np.abs(z[0:6:2] - x[0:6:2])))
    if err > bound:
        return f"position error {err:.3g} m exceeds the bound {bound:g} m"
    return None


def simulate(
    scenario: Scenario, gains: Gains | None = None, *, vehicle: Vehicle | None = None
) -> SimulationResult:
    """Run one scenario in closed loop with the SDRE controller.

    Parameters
    ----------
    scenario : Scenario
    gains : Gains, optional
        Q/R diagonals; the scenario's paper gains when omitted.
    vehicle : Vehicle, optional
        Defaults to the scenario's parameter set.

    Returns
    -------
    SimulationResult
        Never raises for a numerical failure: a non-finite state, a Riccati failure, the
        Euler singularity or an error past the scenario's bound ends the run early with
        ``diverged=True`` and the reason.
    """
    gains = gains if gains is not None else scenario.paper_gains
    vehicle = vehicle if vehicle is not None else Vehicle.load(scenario.vehicle)
    controller = SDREController(vehicle, gains)
    dt = scenario.dt
    n = scenario.n_steps
    t = np.arange(n + 1, dtype=np.float64) * dt
    z = scenario.reference_trajectory(t)
    x = np.empty((n + 1, 12))
    tau = np.empty((n + 1, 6))
    tau_cmd = np.empty((n + 1, 6))
    x[0] = scenario.initial_state()
    reason: str | None = None
    last = n
    start = time.perf_counter()
    for k in range(n + 1):
        reason = _divergence(x[k], z[k], scenario.divergence_bound)
        if reason is None:
            try:
                known = scenario.disturbance_at(t[k]) if scenario.disturbance_known else None
                tau_cmd[k] = controller.control(x[k], z[k], known)
            except (RiccatiError, EulerSingularityError) as exc:
                reason = f"{type(exc).__name__}: {exc}"
        if reason is not None:
            last = k - 1
            break
        tau[k] = saturate(tau_cmd[k], vehicle.tau_max) if scenario.saturation else tau_cmd[k]
        if k < n:
            try:
                x[k + 1] = rk4_step(vehicle, scenario, float(t[k]), x[k], tau[k], dt)
            except EulerSingularityError as exc:
                reason = f"{type(exc).__name__}: {exc}"
                last = k
                break
    elapsed = time.perf_counter() - start
    diverged = reason is not None
    t_div = float(t[last + 1]) if diverged and last + 1 <= n else None
    keep = slice(0, max(last + 1, 0))
    metrics = compute_metrics(
        t[keep],
        x[keep],
        z[keep],
        tau[keep],
        tau_cmd[keep],
        dt=dt,
        window=scenario.steady_window,
        tau_max=vehicle.tau_max,
        size=vehicle.params.size,
    )
    return SimulationResult(
        scenario=scenario,
        gains=gains,
        t=t[keep].copy(),
        x=x[keep].copy(),
        z=z[keep].copy(),
        tau=tau[keep].copy(),
        tau_cmd=tau_cmd[keep].copy(),
        metrics=metrics,
        diverged=diverged,
        reason=reason,
        t_diverged=t_div,
        elapsed_s=elapsed,
        engine="reference",
    )
