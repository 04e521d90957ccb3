"""The SDRE control law of eqs. (22)-(25) and its compensator."""

from __future__ import annotations

import numpy as np
import pytest

from sim_core import PAPER_GAINS, SDREController, Vehicle, get_scenario, solve_care
from tests.conftest import random_state


@pytest.mark.parametrize("name", ["station", "station-dist", "spiral"])
def test_set_point_is_an_equilibrium(name: str, vehicle: Vehicle) -> None:
    """At x = z at rest, u cancels the hydrostatics exactly: u = g(eta2)."""
    ctrl = SDREController(vehicle, PAPER_GAINS[name])
    z = np.zeros(12)
    z[0:6:2] = (3.0, 2.0, 1.0)
    u = ctrl.control(z, z)
    np.testing.assert_allclose(u, vehicle.g(z[6::2]), atol=1e-6 * 33.32)
    assert u[2] == pytest.approx(1424.92 - 1391.6, rel=1e-9)  # 33.3 N down: it floats


def test_gains_match_equations_23_to_25(vehicle: Vehicle) -> None:
    gains = PAPER_GAINS["spiral"]
    ctrl = SDREController(vehicle, gains)
    rng = np.random.default_rng(21)
    for _ in range(20):
        x = random_state(rng)
        g = ctrl.gains_at(x)
        A, B = vehicle.sdc(x)
        Q, R = gains.Q, gains.R
        P = solve_care(A, B, Q, R)
        Rinv = np.linalg.inv(R)
        E = B @ Rinv @ B.T
        Finv = np.linalg.inv(P @ E - A.T)
        scale = np.abs(Rinv @ B.T @ P).max()
        np.testing.assert_allclose(g.K, -Rinv @ B.T @ P, atol=1e-9 * scale)
        np.testing.assert_allclose(g.K_z, Rinv @ B.T @ Finv @ Q, atol=1e-7 * scale)
        np.testing.assert_allclose(g.K_d, -Rinv @ B.T @ Finv @ P, atol=1e-7 * scale)
        d6 = rng.uniform(-50, 50, 6)
        z = random_state(rng)
        np.testing.assert_allclose(
            g.control(x, z, d6), g.K @ x + g.K_z @ z + g.K_d @ (B @ d6), rtol=1e-12
        )


def test_compensator_knows_hydrostatics_and_optionally_delta_f(vehicle: Vehicle) -> None:
    ctrl = SDREController(vehicle, PAPER_GAINS["station"])
    x = np.zeros(12)
    x[6], x[8] = 0.2, -0.1
    np.testing.assert_allclose(ctrl.compensated_disturbance(x, None), -vehicle.g(x[6::2]))
    df = get_scenario("station-dist").disturbance_at(1.0)
    np.testing.assert_allclose(ctrl.compensated_disturbance(x, df), df - vehicle.g(x[6::2]))
