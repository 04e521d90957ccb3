"""One check the loop's settings share: both engines and the lanes fly a scenario alike."""

from __future__ import annotations

import numpy as np

from sim_core import Scenario, simulate
from sim_core.simulate import simulate_conditions
from tuner.conditions import ConditionsSpec, draw


def assert_engines_and_lanes_agree(sc: Scenario, atol: float = 1e-6) -> None:
    """The fast and the reference engine on ``sc`` (state to ``atol``, forces to ``atol`` of
    their size), and three drawn conditions of it in the lanes against the scalar loop."""
    fast, ref = simulate(sc, engine="fast"), simulate(sc, engine="reference")
    assert not fast.diverged and not ref.diverged
    np.testing.assert_allclose(fast.x, ref.x, rtol=0, atol=atol)
    np.testing.assert_allclose(fast.tau, ref.tau, rtol=0, atol=atol * np.max(np.abs(ref.tau)))
    variants = [sc.with_overrides(**c.overrides()) for c in draw(ConditionsSpec(k=3), seed=4)]
    for v, lane in zip(variants, simulate_conditions(variants, sc.paper_gains), strict=True):
        np.testing.assert_allclose(lane.x, simulate(v).x, rtol=0, atol=atol)
