"""Reproduction of the paper's Tables 1 and 2 with its own gains (60 s runs)."""

from __future__ import annotations

import numpy as np
import pytest

from sim_core import get_scenario, simulate
from sim_core.metrics import tracking_error

pytestmark = pytest.mark.slow

TABLE_2_XYZ = {"x": 0.11, "y": 0.11, "z": 0.09}
TABLE_1_DIST_XYZ = {"x": 0.02, "y": 0.02, "z": 0.03}


@pytest.mark.parametrize("name", ["spiral", "spiral-dist"])
def test_spiral_errors_within_25_percent_of_table_2(name: str) -> None:
    r = simulate(get_scenario(name))
    assert not r.diverged
    for ax, paper in TABLE_2_XYZ.items():
        assert r.metrics.max_error[ax] == pytest.approx(paper, rel=0.25), ax


def test_station_dist_within_factor_3_of_table_1() -> None:
    r = simulate(get_scenario("station-dist"))
    assert not r.diverged
    for ax, paper in TABLE_1_DIST_XYZ.items():
        assert paper / 3 <= r.metrics.max_error[ax] <= 3 * paper, ax
    # The disturbance reaches the limits in the transient (paper, Figs. 5-6).
    assert r.metrics.saturated_fraction > 0


def test_station_reaches_set_point() -> None:
    r = simulate(get_scenario("station"))
    assert not r.diverged
    final = np.abs(tracking_error(r.x, r.z)[-1])
    assert np.all(final < 1e-4)
    assert np.all(np.abs(r.x[-1, 1::2]) < 1e-4)  # at rest
    # Table 1 prints 0 to two decimals.
    assert max(r.metrics.max_error.values()) < 5e-3


def test_paper_literal_signs_give_nearly_the_same_spiral() -> None:
    a = simulate(get_scenario("spiral"))
    b = simulate(get_scenario("spiral", vehicle="proteo-paper-literal"))
    for ax in TABLE_2_XYZ:
        assert b.metrics.max_error[ax] == pytest.approx(a.metrics.max_error[ax], rel=0.1)
