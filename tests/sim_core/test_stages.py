"""The loop's estimate stage is a seam: a stage with memory, written here and nowhere in the
project, runs in both engines (scalar and lockstep) and they agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_core import Vehicle, get_scenario, simulate
from sim_core.engines.fast import Solver, run_fast
from sim_core.estimators import IDENTITY, Estimator
from sim_core.simulate import simulate_conditions
from tuner.conditions import ConditionsSpec, draw


def lowpass(
    k: int,
    dt: float,
    y: np.ndarray,
    cmd: np.ndarray,
    state: np.ndarray,
    params: np.ndarray,
    out: np.ndarray,
) -> None:
    """A first-order low-pass on the measured body velocities (time constant params[0])."""
    a = math.exp(-dt / params[0])
    for i in range(12):
        out[i] = y[i]
    for i in range(6):
        j = 2 * i + 1
        state[i] = y[j] if k == 0 else a * state[i] + (1.0 - a) * y[j]
        out[j] = state[i]


def counter(
    k: int,
    dt: float,
    y: np.ndarray,
    cmd: np.ndarray,
    state: np.ndarray,
    params: np.ndarray,
    out: np.ndarray,
) -> None:
    """The identity, if it is called once per step and in order; else a NaN estimate (the
    run then ends on a non-finite state)."""
    for i in range(12):
        out[i] = y[i]
    if state[0] != k:
        out[0] = math.nan  # a step estimated twice, skipped or out of order
    state[0] = k + 1


LOWPASS = Estimator(lowpass, n_state=6, params=(0.05,), name="lowpass")


@pytest.fixture(scope="module")
def scenario():  # type: ignore[no-untyped-def]
    return get_scenario("station-real", duration=4.0)


def test_a_stage_with_memory_gives_the_same_run_on_both_engines(scenario) -> None:  # type: ignore[no-untyped-def]
    fast = simulate(scenario, engine="fast", estimator=LOWPASS)
    ref = simulate(scenario, engine="reference", estimator=LOWPASS)
    assert not fast.diverged and not ref.diverged
    np.testing.assert_allclose(fast.x, ref.x, rtol=0, atol=1e-6)
    np.testing.assert_allclose(fast.tau, ref.tau, rtol=0, atol=1e-6)
    assert fast.x_est is not None and ref.x_est is not None
    np.testing.assert_allclose(fast.x_est, ref.x_est, rtol=0, atol=1e-6)
    # The stage did act: its velocities are not the raw measurements.
    plain = simulate(scenario, engine="fast")
    assert plain.x_est is not None
    assert float(np.max(np.abs(fast.x_est[:, 1::2] - plain.x_est[:, 1::2]))) > 1e-3


def test_a_stage_with_memory_in_the_lockstep_lanes(scenario) -> None:  # type: ignore[no-untyped-def]
    variants = [scenario.with_overrides(**c.overrides()) for c in draw(ConditionsSpec(k=3), 1)]
    fast = simulate_conditions(variants, scenario.paper_gains, estimator=LOWPASS)
    ref = simulate_conditions(variants, scenario.paper_gains, engine="reference", estimator=LOWPASS)
    for f, r in zip(fast, ref, strict=True):
        np.testing.assert_allclose(f.x, r.x, rtol=0, atol=1e-6)
        assert f.x_est is not None and r.x_est is not None
        np.testing.assert_allclose(f.x_est, r.x_est, rtol=0, atol=1e-6)


def test_each_step_is_estimated_once_across_hand_backs_and_pauses(scenario) -> None:  # type: ignore[no-untyped-def]
    # One iteration per step cannot reach the tolerance: every step is handed back to
    # Python for a full solve and re-entered; the run also pauses at two checkpoints.
    stage = Estimator(counter, n_state=1, name="counter")
    vehicle = Vehicle.load(scenario.vehicle)
    t = np.arange(scenario.n_steps + 1) * scenario.dt
    z = scenario.reference_trajectory(t)
    seen: list[int] = []
    run = run_fast(
        scenario,
        scenario.paper_gains,
        vehicle,
        z,
        estimator=stage,
        solver=Solver(tol=1e-13, max_iter=1, chord=False, extrapolate=False),
        checkpoints=[50, 120],
        on_checkpoint=lambda k, x, tau: seen.append(k) or True,
    )
    assert run.reason is None and seen == [50, 120]
    assert run.stats is not None and run.stats["fallbacks"] > 100
    assert run.x_est is not None
    np.testing.assert_array_equal(run.x_est, scenario.measurement_errors() + run.x)


def test_the_identity_stage_is_the_measured_state(scenario) -> None:  # type: ignore[no-untyped-def]
    r = simulate(scenario, estimator=IDENTITY)
    assert r.x_est is not None
    np.testing.assert_array_equal(r.x_est, r.x + scenario.measurement_errors())
