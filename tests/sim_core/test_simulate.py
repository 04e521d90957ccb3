"""The closed-loop simulator: results, divergence handling and file output."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from sim_core import Gains, get_scenario, simulate
from sim_core.scenarios import Scenario


@pytest.fixture(params=["reference", "fast"])
def engine(request: pytest.FixtureRequest) -> str:
    """Both engines must behave the same on every test of this module."""
    return str(request.param)


def test_short_run_shapes_and_metrics(engine: str) -> None:
    r = simulate(get_scenario("station-dist", duration=1.0), engine=engine)
    assert not r.diverged and r.reason is None and r.t_diverged is None
    assert r.t.shape == (101,) and r.x.shape == r.z.shape == (101, 12)
    assert r.tau.shape == r.tau_cmd.shape == (101, 6)
    assert np.all(np.abs(r.tau) <= np.array([250, 250, 500, 104, 126, 52]) + 1e-12)
    m = r.metrics
    assert m.window == (0.5, 1.0)
    assert set(m.max_error) == {"x", "y", "z", "phi", "theta", "psi"}
    assert m.max_error["x"] == pytest.approx(np.max(np.abs(3.0 - r.x[50:, 0])))
    assert m.max_error_pct["x"] == pytest.approx(100 * m.max_error["x"] / 1.076)
    assert m.energy == pytest.approx(np.sum(r.tau[:-1] ** 2) * 0.01)
    assert 0.0 < m.saturated_fraction <= 1.0
    assert r.engine == engine and r.elapsed_s > 0


def test_saturation_switch(engine: str) -> None:
    on = simulate(get_scenario("station", duration=0.5), engine=engine)
    off = simulate(get_scenario("station", duration=0.5, saturation=False), engine=engine)
    assert np.max(np.abs(on.tau[:, 0])) == 250.0
    assert np.max(np.abs(off.tau[:, 0])) > 250.0
    np.testing.assert_array_equal(off.tau, off.tau_cmd)


def test_riccati_failure_is_a_diverged_result(engine: str) -> None:
    # Q/R ratios of 1e18 leave the Schur solver's residual above tolerance: refused.
    r = simulate(
        get_scenario("spiral", duration=1.0), Gains((1e12,) * 12, (1e-6,) * 6), engine=engine
    )
    assert r.diverged and r.reason is not None and r.reason.startswith("RiccatiError")
    assert r.t_diverged == 0.0 and r.t.size == 0
    assert np.isnan(r.metrics.max_error["x"])
    assert json.dumps(r.summary())  # NaN becomes null: still valid JSON


def test_blow_up_is_a_diverged_result(engine: str) -> None:
    # Poles far beyond RK4's stability region at dt = 0.01 s: the state explodes.
    r = simulate(
        get_scenario("spiral", duration=2.0), Gains((1e14, 1.0) * 6, (1e-4,) * 6), engine=engine
    )
    assert r.diverged and r.reason is not None and "exceeds the bound" in r.reason
    assert r.t_diverged is not None and 0 < r.t_diverged < 2.0
    assert np.all(np.isfinite(r.x))


def test_euler_singularity_is_a_diverged_result(
    monkeypatch: pytest.MonkeyPatch, engine: str
) -> None:
    def tumbled(self: Scenario) -> np.ndarray:
        x = np.zeros(12)
        x[8] = np.radians(89.5)
        return x

    monkeypatch.setattr(Scenario, "initial_state", tumbled)
    r = simulate(get_scenario("station", duration=1.0), engine=engine)
    assert r.diverged and r.reason is not None and "EulerSingularityError" in r.reason


def test_error_bound_is_a_diverged_result(engine: str) -> None:
    r = simulate(get_scenario("station", duration=1.0, divergence_bound=0.5), engine=engine)
    assert r.diverged and r.t_diverged == 0.0 and "bound 0.5 m" in (r.reason or "")


def test_station_reaches_set_point_with_disturbance_known() -> None:
    # A compensator that knows Delta_f cancels it: the error shrinks below the unknown case.
    base = get_scenario("station-dist", duration=20.0, window=(15.0, 20.0))
    unknown = simulate(base)
    known = simulate(base.with_overrides(disturbance_known=True))
    for ax in ("x", "y", "z"):
        assert known.metrics.max_error[ax] < 0.5 * unknown.metrics.max_error[ax]


def test_save_npz_and_csv(tmp_path: Path) -> None:
    r = simulate(get_scenario("spiral", duration=0.3))
    npz = r.save(tmp_path / "run.npz")
    with np.load(npz) as data:
        np.testing.assert_array_equal(data["x"], r.x)
        np.testing.assert_array_equal(data["tau"], r.tau)
        assert json.loads(str(data["summary"]))["scenario"] == "spiral"
    path = r.save(tmp_path / "run.csv")
    with path.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:3] == ["t", "x", "xdot"] and len(rows) == r.t.size + 1
    assert len(rows[0]) == 1 + 12 + 12 + 6 + 6
    np.testing.assert_allclose([float(v) for v in rows[-1][1:13]], r.x[-1], rtol=1e-9)


def test_checkpoints_pause_and_resume_without_changing_the_run(engine: str) -> None:
    sc = get_scenario("spiral-dist", duration=3.0)
    seen: list[tuple[float, int]] = []

    def go_on(t: float, x: np.ndarray, tau: np.ndarray) -> bool:
        seen.append((t, x.shape[0]))
        assert tau.shape[0] == x.shape[0] - 1
        return True

    plain = simulate(sc, engine=engine)
    paused = simulate(sc, engine=engine, checkpoints=[1.0, 2.0], on_checkpoint=go_on)
    assert seen == [(1.0, 101), (2.0, 201)]
    assert not paused.stopped
    # Resuming restarts the fast engine's warm-start bookkeeping (chord state), so the
    # iterates differ within the Riccati tolerance: nanometres, not bits.
    np.testing.assert_allclose(paused.x, plain.x, rtol=0, atol=1e-7)


def test_checkpoint_can_stop_a_run(engine: str) -> None:
    sc = get_scenario("station", duration=3.0)
    r = simulate(sc, engine=engine, checkpoints=[1.0, 2.0], on_checkpoint=lambda t, x, u: t < 2)
    assert r.stopped and not r.diverged and r.reason is None
    assert r.t[-1] == pytest.approx(1.99)
    assert np.isnan(r.metrics.max_error["x"])  # the window (1.5, 3] s was not completed
