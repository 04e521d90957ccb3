"""Scenario definitions, overrides and reference trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from sim_core import PAPER_GAINS, ScenarioError, get_scenario, scenario_names
from sim_core.scenarios import DISTURBANCE_AMPLITUDE


def test_the_four_paper_cases() -> None:
    assert scenario_names() == [
        "station",
        "station-dist",
        "spiral",
        "spiral-dist",
        "spiral-path",
        "spiral-path-real",
        "station-real",
        "spiral-path-nav",
        "station-nav",
    ]
    st, sd = get_scenario("station"), get_scenario("station-dist")
    sp, spd = get_scenario("spiral"), get_scenario("spiral-dist")
    assert st.saturation and sd.saturation and not sp.saturation and not spd.saturation
    assert not st.disturbance and sd.disturbance and not sp.disturbance and spd.disturbance
    assert st.paper_gains.q == (1000.0, 100.0) * 6 and st.paper_gains.r == (0.1,) * 6
    assert sd.paper_gains.q[5] == 90e6 and sd.paper_gains.r == (10.0,) * 3 + (100.0,) * 3
    assert sp.paper_gains == spd.paper_gains == PAPER_GAINS["spiral"]
    assert sp.paper_gains.q[0] == 950e6 and sp.paper_gains.r == (1.0, 1.0, 1.0, 100.0, 100.0, 10.0)
    for s in (st, sd, sp, spd):
        assert not s.realistic  # the paper's loop: every realistic effect off
        assert s.duration == 60.0 and s.dt == 0.01 and s.steady_window == (30.0, 60.0)
        assert s.start == "origin" and s.heading == "fixed" and not s.disturbance_known


def test_disturbance_of_the_appendix() -> None:
    s = get_scenario("station-dist")
    np.testing.assert_allclose(s.disturbance_at(0.0), DISTURBANCE_AMPLITUDE)
    t = np.pi / 2 / 0.785
    np.testing.assert_allclose(s.disturbance_at(t), 2 * np.array(DISTURBANCE_AMPLITUDE))
    np.testing.assert_array_equal(get_scenario("station").disturbance_at(3.0), np.zeros(6))


def test_every_field_can_be_overridden() -> None:
    s = get_scenario(
        "spiral",
        duration=20.0,
        saturation=True,
        disturbance=True,
        disturbance_known=True,
        start="path",
        heading="path",
        window=[5, 15],
        vehicle="proteo-paper-literal",
    )
    assert (s.duration, s.saturation, s.disturbance, s.disturbance_known) == (20, True, True, True)
    assert (s.start, s.heading, s.steady_window, s.vehicle) == (
        "path",
        "path",
        (5.0, 15.0),
        "proteo-paper-literal",
    )
    assert get_scenario("station", duration=10.0).steady_window == (5.0, 10.0)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"duration": -1.0}, "duration"),
        ({"duration": float("nan")}, "duration"),
        ({"window": (40.0, 30.0)}, "window"),
        ({"window": (0.0, 90.0)}, "window"),
        ({"start": "moon"}, "start"),
        ({"heading": "north"}, "heading"),
        ({"dt": 0.0}, "dt"),
        ({"no_such_field": 1}, "unknown scenario field"),
    ],
)
def test_bad_overrides_are_refused(overrides: dict[str, object], message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        get_scenario("spiral", **overrides)


def test_heading_along_path_needs_a_path() -> None:
    with pytest.raises(ScenarioError, match="keeps moving"):
        get_scenario("station", heading="path")


def test_unknown_scenario_lists_known_names() -> None:
    with pytest.raises(ScenarioError, match="known: station, station-dist"):
        get_scenario("circle")


def test_spiral_reference_is_eq_26_with_consistent_rates() -> None:
    s = get_scenario("spiral", heading="path")
    t = np.arange(0, 60.0001, 0.01)
    z = s.reference_trajectory(t)
    np.testing.assert_allclose(z[:, 0], 5 * np.sin(np.pi * t / 30), atol=1e-12)
    np.testing.assert_allclose(z[:, 2], 5 * np.cos(np.pi * t / 30), atol=1e-12)
    np.testing.assert_allclose(z[:, 4], 0.1 * t)
    for pos, rate in ((0, 1), (2, 3), (4, 5), (10, 11)):
        np.testing.assert_allclose(np.gradient(z[:, pos], t)[1:-1], z[1:-1, rate], atol=1e-4)
    assert np.max(np.abs(np.diff(z[:, 10]))) < 0.01  # unwrapped: no 2 pi jumps
    np.testing.assert_allclose(z[:, 11], -np.pi / 30)
    np.testing.assert_array_equal(z[:, 6:10], 0.0)


def test_start_on_path_takes_the_path_state() -> None:
    s = get_scenario("spiral", start="path", heading="path")
    x0 = s.initial_state()
    np.testing.assert_allclose(x0, s.reference_trajectory(np.zeros(1))[0])
    assert x0[2] == 5.0 and x0[1] == pytest.approx(5 * np.pi / 30)
    np.testing.assert_array_equal(get_scenario("spiral").initial_state(), np.zeros(12))


def test_spiral_path_is_the_flyable_spiral() -> None:
    s = get_scenario("spiral-path")
    assert s.reference == "helix" and s.saturation and s.disturbance
    assert s.start == "path" and s.heading == "path"
    assert s.paper_gains == PAPER_GAINS["spiral"]
