"""The fast engine computes what the reference engine computes.

Kernel pieces are checked against the numpy model entry by entry; whole runs against the
reference engine on random Q/R over all four paper scenarios, saturation on and off; the
fall-back to the full solve is exercised both where it happens naturally and forced.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from sim_core import (
    PAPER_GAINS,
    Gains,
    ModelInputError,
    Vehicle,
    get_scenario,
    simulate,
    solve_care,
)
from sim_core.engines import _kernels as kern
from sim_core.engines.fast import Solver, run_fast, vehicle_vector
from sim_core.riccati import care_residual
from sim_core.scenarios import Scenario
from sim_core.simulate import simulate_batch
from sim_core.vehicle import jacobian_inverse
from tests.conftest import random_state

STATE_TOL = 1e-6  # m and rad: the bound on the trajectory difference


def random_gains(rng: np.random.Generator, base: Gains, spread: float = 30.0) -> Gains:
    """Log-uniform weights within a factor ``spread`` of ``base``."""
    f = np.exp(rng.uniform(-np.log(spread), np.log(spread), 18))
    return Gains(tuple(np.array(base.q) * f[:12]), tuple(np.array(base.r) * f[12:]))


def assert_same_run(fast, ref) -> None:  # type: ignore[no-untyped-def]
    assert fast.diverged == ref.diverged
    assert fast.t.shape == ref.t.shape
    assert np.max(np.abs(fast.x - ref.x)) <= STATE_TOL
    fm, rm = fast.metrics, ref.metrics
    for ax, v in rm.max_error.items():
        assert fm.max_error[ax] == pytest.approx(v, rel=5e-5, abs=1e-9), ax
    assert fm.energy == pytest.approx(rm.energy, rel=5e-5)
    assert fm.iae_position == pytest.approx(rm.iae_position, rel=5e-5)
    np.testing.assert_allclose(fm.peak_tau, rm.peak_tau, rtol=5e-5)
    assert fm.saturated_fraction == pytest.approx(rm.saturated_fraction, abs=2.0 / fast.t.size)


def test_kernel_model_matches_numpy_model(vehicle: Vehicle) -> None:
    prm = vehicle_vector(vehicle)
    ws = kern.Workspace()
    rng = np.random.default_rng(31)
    for _ in range(200):
        x = random_state(rng)
        A, B = vehicle.sdc(x)
        Aeta, Bv, nu = np.empty((6, 6)), np.empty((6, 6)), np.empty(6)
        kern.model(x, prm, Aeta, Bv, nu, ws.m6, ws.m3)
        np.testing.assert_allclose(Aeta, A[1::2, 1::2], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Bv, B[1::2], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(nu, jacobian_inverse(x[6::2]) @ x[1::2], atol=1e-12)
        tau, df = rng.uniform(-300, 300, 6), rng.uniform(-30, 30, 6)
        xdot = np.empty(12)
        kern.derivative(x, tau, df, prm, xdot, np.empty(6), nu, ws.m6, ws.m3)
        np.testing.assert_allclose(xdot, vehicle.derivative(x, tau, df), rtol=1e-10, atol=1e-10)
        g = np.empty(6)
        kern.restoring(x[6::2], prm, g)
        np.testing.assert_allclose(g, vehicle.g(x[6::2]), atol=1e-12)


@pytest.mark.parametrize("kind", ["real", "complex", "mixed"])
def test_kernel_sylvester_solves_the_quasi_triangular_equation(kind: str) -> None:
    """sylvester_tt against the definition on dgees forms with 1x1 and 2x2 blocks."""
    ws = kern.Workspace()
    cols, vecs = ws.cols, ws.vecs
    rng = np.random.default_rng(zlib.crc32(kind.encode()))
    for _ in range(30):
        A = rng.normal(size=(12, 12)) * rng.uniform(0.2, 3.0)
        if kind == "real":
            A = np.triu(A)  # real eigenvalues: only 1x1 blocks
        elif kind == "complex":
            A = np.kron(np.eye(6), np.array([[0.0, 2.0], [-2.0, 0.0]])) + 0.1 * A
        A -= (np.abs(np.linalg.eigvals(A).real).max() + rng.uniform(0.5, 5.0)) * np.eye(12)
        assert kern.schur(A, cols[0], cols[1], vecs[0], vecs[1], ws.work, ws.ints, ws.chars) < 0
        n_complex = int(np.sum(vecs[1] != 0.0))
        assert (n_complex == 0) if kind == "real" else (n_complex > 0)
        T = cols[0].reshape(12, 12).T.copy()
        W = rng.normal(size=(12, 12))
        W = W + W.T
        Cf = W.T.ravel().copy()
        assert kern.sylvester_tt(cols[0], Cf, np.zeros(20))
        Y = Cf.reshape(12, 12).T
        np.testing.assert_allclose(T.T @ Y + Y @ T, W, atol=1e-11 * np.abs(W).max())
        np.testing.assert_array_equal(Y, Y.T)


def test_kernel_residual_and_lyapunov(vehicle: Vehicle) -> None:
    gains = PAPER_GAINS["spiral"]
    ws = kern.Workspace()
    mats, cols, vecs = ws.mats, ws.cols, ws.vecs
    rng = np.random.default_rng(32)
    for _ in range(20):
        x = random_state(rng)
        A, B = vehicle.sdc(x)
        P = solve_care(A, B, gains.Q, gains.R)
        E = B @ np.linalg.solve(gains.R, B.T)
        G = E[1::2, 1::2].copy()
        Aeta = A[1::2, 1::2].copy()
        qd = np.array(gains.q)
        P_off = P * (1 + 1e-4 * rng.standard_normal((12, 12)))
        P_off = 0.5 * (P_off + P_off.T)
        res = kern.residual(P_off, Aeta, G, qd, mats[0], mats[1], mats[2])
        assert res == pytest.approx(care_residual(A, B, gains.Q, gains.R, P_off), rel=1e-8)
        # One Newton correction from P_off lands back on P (quadratic convergence).
        Acl = A - E @ P_off
        assert kern.schur(Acl, cols[0], cols[1], vecs[0], vecs[1], ws.work, ws.ints, ws.chars) < 0
        X = np.empty((12, 12))
        ok = kern.lyap_solve(cols[0], cols[1], mats[0], X, cols[2], cols[3])
        assert ok
        np.testing.assert_allclose(Acl.T @ X + X @ Acl, -mats[0], atol=1e-8 * np.abs(mats[0]).max())
        assert care_residual(A, B, gains.Q, gains.R, P_off + X) < 1e-3 * res


@pytest.mark.parametrize("name", ["station", "station-dist", "spiral", "spiral-dist"])
@pytest.mark.parametrize("saturation", [True, False])
def test_fast_matches_reference_on_random_gains(name: str, saturation: bool) -> None:
    seed = zlib.crc32(f"{name}-{saturation}".encode())
    rng = np.random.default_rng(seed)
    sc = get_scenario(name, duration=6.0, saturation=saturation)
    gains = random_gains(rng, sc.paper_gains)
    fast = simulate(sc, gains, engine="fast")
    ref = simulate(sc, gains, engine="reference")
    assert not ref.diverged, ref.reason
    assert_same_run(fast, ref)
    assert fast.engine_stats is not None and fast.engine_stats["full_solves"] >= 1


@pytest.mark.slow
@pytest.mark.parametrize("name", ["spiral", "station-dist"])
def test_fast_matches_reference_over_60_s_with_paper_gains(name: str) -> None:
    sc = get_scenario(name)
    assert_same_run(simulate(sc, engine="fast"), simulate(sc, engine="reference"))


def test_natural_fallback_still_matches() -> None:
    """From rest at the origin the spiral's first steps move P too far for a warm start."""
    sc = get_scenario("spiral", duration=1.0)
    fast = simulate(sc, engine="fast")
    assert fast.engine_stats is not None and fast.engine_stats["fallbacks"] >= 1
    assert_same_run(fast, simulate(sc, engine="reference"))


def test_forced_fallback_still_matches(vehicle: Vehicle) -> None:
    """One iteration per step cannot reach 1e-13: every step is handed back and solved fully."""
    sc = get_scenario("station-dist", duration=1.0)
    t = np.arange(sc.n_steps + 1) * sc.dt
    run = run_fast(
        sc,
        sc.paper_gains,
        vehicle,
        sc.reference_trajectory(t),
        solver=Solver(tol=1e-13, max_iter=1, chord=False, extrapolate=False),
    )
    assert run.reason is None
    assert run.stats is not None and run.stats["fallbacks"] > sc.n_steps // 2
    ref = simulate(sc, engine="reference")
    assert np.max(np.abs(run.x - ref.x)) <= STATE_TOL


@pytest.mark.parametrize(("chord", "extrapolate"), [(False, False), (True, False), (False, True)])
def test_each_warm_start_lever_keeps_the_trajectory(
    vehicle: Vehicle, chord: bool, extrapolate: bool
) -> None:
    sc = get_scenario("spiral", duration=2.0)
    t = np.arange(sc.n_steps + 1) * sc.dt
    z = sc.reference_trajectory(t)
    base = run_fast(sc, sc.paper_gains, vehicle, z)
    other = run_fast(
        sc, sc.paper_gains, vehicle, z, solver=Solver(chord=chord, extrapolate=extrapolate)
    )
    assert np.max(np.abs(base.x - other.x)) <= STATE_TOL


def test_divergence_is_reported_like_the_reference() -> None:
    sc = get_scenario("spiral", duration=2.0)
    for gains, needle in (
        (Gains((1e12,) * 12, (1e-6,) * 6), "RiccatiError"),
        (Gains((1e14, 1.0) * 6, (1e-4,) * 6), "exceeds the bound"),
    ):
        fast = simulate(sc, gains, engine="fast")
        ref = simulate(sc, gains, engine="reference")
        assert fast.diverged and ref.diverged
        assert needle in (fast.reason or "") and needle in (ref.reason or "")
        assert fast.t_diverged == ref.t_diverged


def test_euler_singularity_in_fast_engine(monkeypatch: pytest.MonkeyPatch) -> None:
    def tumbled(self: Scenario) -> np.ndarray:
        x = np.zeros(12)
        x[8] = np.radians(89.5)
        return x

    monkeypatch.setattr(Scenario, "initial_state", tumbled)
    r = simulate(get_scenario("station", duration=1.0), engine="fast")
    assert r.diverged and "EulerSingularityError" in (r.reason or "") and r.t_diverged == 0.0


def test_batch_equals_single_runs_on_one_and_two_processes() -> None:
    sc = get_scenario("station-dist", duration=2.0)
    rng = np.random.default_rng(33)
    cands = [random_gains(rng, sc.paper_gains) for _ in range(4)]
    singles = [simulate(sc, g) for g in cands]
    one = simulate_batch(sc, cands)
    two = simulate_batch(sc, cands, processes=2)
    for s, a, b in zip(singles, one, two, strict=True):
        np.testing.assert_array_equal(s.x, a.x)
        np.testing.assert_array_equal(s.x, b.x)
        assert a.gains == b.gains == s.gains


def test_unknown_engine_and_bad_process_count() -> None:
    sc = get_scenario("station", duration=0.1)
    with pytest.raises(ModelInputError, match="unknown engine"):
        simulate(sc, engine="turbo")
    with pytest.raises(ModelInputError, match="processes"):
        simulate_batch(sc, [sc.paper_gains], processes=0)


@pytest.mark.parametrize("name", ["spiral-path", "spiral-path-real"])
def test_a_run_paused_at_checkpoints_is_the_uninterrupted_run(name: str) -> None:
    """Pruning pauses the kernel at checkpoints; the chord's state carries over, so the
    paused run is the same run bit for bit (a study's trial and its re-simulation agree)."""
    sc = get_scenario(name, duration=8.0)
    vehicle = Vehicle.load(sc.vehicle)
    z = sc.reference_trajectory(np.arange(sc.n_steps + 1) * sc.dt)
    whole = run_fast(sc, sc.paper_gains, vehicle, z)
    paused = run_fast(
        sc,
        sc.paper_gains,
        vehicle,
        z,
        checkpoints=(97, 260, 401, 655),
        on_checkpoint=lambda *_: True,
    )
    np.testing.assert_array_equal(paused.x, whole.x)
    np.testing.assert_array_equal(paused.tau, whole.tau)
