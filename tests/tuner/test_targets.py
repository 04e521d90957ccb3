"""The tuned gains behind the README's target claims still meet them, on both engines.

``docs/tuned/spiral-peakcap5.yaml`` was found by the sampler benchmark (its provenance names
the command): the limits-off spiral within 0.03 m on x, y and z, with a peak force at most
five times the paper's gains'.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_core import get_scenario, load_gains, simulate

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("engine", ["fast", pytest.param("reference", marks=pytest.mark.slow)])
def test_spiral_target_with_the_peak_capped(engine: str) -> None:
    sc = get_scenario("spiral")
    tuned = simulate(
        sc, load_gains(ROOT / "docs" / "tuned" / "spiral-peakcap5.yaml"), engine=engine
    )
    paper = simulate(sc, engine="fast")
    assert not tuned.diverged
    for axis in ("x", "y", "z"):
        assert tuned.metrics.max_error[axis] <= 0.03, (axis, tuned.metrics.max_error)
        assert paper.metrics.max_error[axis] > 0.09  # the paper's hand tuning, for scale
    peak = max(tuned.metrics.peak_tau[:3])
    assert peak <= 5.0 * max(paper.metrics.peak_tau[:3])
