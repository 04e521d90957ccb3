"""The controller's Riccati solve at its own period (the ``solve_period`` loop setting).

An SDRE on a vehicle's computer does not solve its Riccati equation at every control step:
it solves at a slower period, holds P between solves, and re-forms the gains K, K_z, K_d
each step from the estimate's A(x), B(x). What must hold: between solves the command is
the held P's gains at the step's state; both engines and the lanes agree; a period under
0 or one step (0 by default) is today's loop bit for bit; the solves happen at their
period; bad periods are one-line errors.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim_core import ScenarioError, Vehicle, get_scenario, simulate
from sim_core.controller import SDREController
from tests.sim_core.agreement import assert_engines_and_lanes_agree


def test_between_solves_the_command_is_the_held_p_s_gains_at_the_step_s_state() -> None:
    # The ideal loop (the estimate is the state), solved every 5 steps: each command is the
    # law's at x[k] with P solved at the last multiple of 5, and differs from a fresh solve's.
    sc = get_scenario("spiral-path", duration=1.0).with_overrides(solve_period=0.05)
    assert sc.solve_steps == 5
    run = simulate(sc, engine="reference")
    ctl = SDREController(Vehicle.load(sc.vehicle), sc.paper_gains)
    z = sc.reference_trajectory(np.arange(sc.n_steps + 1) * sc.dt)
    differs = 0
    for k in (0, 3, 5, 7, 9, 10, 64, 99):
        P = ctl.riccati_at(run.x[k - k % 5])
        held = ctl.control(run.x[k], z[k], P=P)
        np.testing.assert_allclose(run.tau_cmd[k], held, rtol=1e-12, atol=1e-9)
        differs += not np.allclose(ctl.control(run.x[k], z[k]), held, rtol=1e-9, atol=0)
    assert differs >= 5  # off the solve steps, a held P is not a fresh one


@pytest.mark.parametrize("period", [0.03, 0.05, 0.2])
def test_both_engines_and_the_lanes_agree_at_any_period(period: float) -> None:
    sc = get_scenario("spiral-path-nav", duration=6.0).with_overrides(
        solve_period=period, feedforward=0.5
    )
    assert_engines_and_lanes_agree(sc)


def test_the_kernel_solves_at_its_period() -> None:
    # 600 steps: one full solve at step 0, then the warm-started solve at 5, 10, ..., 600.
    sc = get_scenario("spiral-path-nav", duration=6.0)
    every = simulate(sc).engine_stats
    held = simulate(sc.with_overrides(solve_period=0.05)).engine_stats
    assert every is not None and held is not None
    assert every["steps"] == sc.n_steps
    assert held["steps"] == sc.n_steps // 5
    assert held["iterations"] < every["iterations"] / 2


def test_zero_or_one_step_is_today_s_loop_bit_for_bit_and_a_period_changes_the_run() -> None:
    sc = get_scenario("spiral-path-nav", duration=3.0)
    base = simulate(sc)
    assert sc.solve_steps == 1 and sc.loop_summary()["solve_period"] == 0.0
    for tiny in (0.0, 0.01):
        same = simulate(sc.with_overrides(solve_period=tiny))
        assert np.array_equal(base.x, same.x) and np.array_equal(base.tau_cmd, same.tau_cmd)
    held = simulate(sc.with_overrides(solve_period=0.1))
    assert not np.array_equal(base.tau_cmd, held.tau_cmd)
    assert get_scenario("spiral-path").with_overrides(solve_period=0.1).realistic


@pytest.mark.parametrize("bad", [-0.01, 1.5, float("nan")])
def test_a_period_out_of_bounds_is_one_line(bad: float) -> None:
    with pytest.raises(ScenarioError) as err:
        get_scenario("station", solve_period=bad)
    assert "solve_period must be between 0 and 1 s" in str(err.value)
    assert "\n" not in str(err.value)


def test_a_period_off_the_step_grid_is_one_line() -> None:
    with pytest.raises(ScenarioError) as err:
        get_scenario("station", solve_period=0.015)
    assert str(err.value).endswith("solve_period must be a multiple of dt = 0.01 s, got 0.015")
