"""The loop flying a vehicle's thrusters (``allocation: scale | lsq``): both engines and the
lanes agree, the filter reckons the applied force along the thrusters' path, the box stays
as it was, and settings that do not fit are refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim_core.engines._command import thruster_path
from sim_core.errors import ScenarioError
from sim_core.mission import load_mission
from sim_core.simulate import simulate
from sim_core.vehicle import load_params
from tests.sim_core.agreement import assert_engines_and_lanes_agree

SURVEY = "examples/bluerov2-survey.yaml"
BOX_SURVEY = "examples/bluerov2-survey-box.yaml"
HEAVY = "bluerov2-heavy"


def _survey(allocation: str, seconds: float = 3.0, **over: object) -> object:
    """The survey on the thrusters, with its own Bryson gains (from the box the thrusters
    always give). From each axis's capacity alone, 7.7 times smaller weights, the engines'
    commands differed by about 2e-7 N (the Riccati solves' tolerance, at states equal to
    1e-12) and lsq's active set carried that to 1e-5 in the state within 3 s (measured); at
    these gains the two agree to 2e-7."""
    sc = load_mission(SURVEY)
    return dataclasses.replace(sc, allocation=allocation, duration=seconds, **over)


@pytest.mark.parametrize("allocation", ["scale", "lsq"])
def test_engines_and_lanes_agree_flying_the_thrusters(allocation: str) -> None:
    sc = _survey(allocation)
    assert_engines_and_lanes_agree(sc)  # type: ignore[arg-type]
    fast, ref = simulate(sc, engine="fast"), simulate(sc, engine="reference")  # type: ignore[arg-type]
    assert fast.thrust is not None and ref.thrust is not None
    np.testing.assert_allclose(fast.thrust, ref.thrust, rtol=0, atol=1e-6 * 51.5)
    B = load_params(HEAVY).thrusters.matrix  # type: ignore[union-attr]
    # The plant's wrench is the configuration matrix times the thrusts, and the thrusts stay
    # within each thruster's limits.
    np.testing.assert_allclose(fast.thrust @ B.T, fast.tau, rtol=0, atol=1e-9)
    assert fast.thrust.max() <= 51.5 + 1e-9 and fast.thrust.min() >= -40.2 - 1e-9


@pytest.mark.parametrize("allocation", ["scale", "lsq"])
def test_the_navigation_loop_flies_the_thrusters_alike_on_both_engines(allocation: str) -> None:
    sc = _survey(allocation, 2.0, sensor_suite="typical", estimator="ekf", command="lead")
    assert_engines_and_lanes_agree(sc)  # type: ignore[arg-type]


def test_the_filter_reckons_the_force_the_thrusters_applied() -> None:
    """The EKF's prediction uses the force it reckons the thrusters applied: with the
    vehicle's own thrusters and no rate limit missing, that is the loop's applied force."""
    sc = _survey("lsq", 4.0, sensor_suite="typical", estimator="ekf")
    run = simulate(sc)  # type: ignore[arg-type]
    stage = sc.estimator_stage(run_vehicle := _vehicle())  # type: ignore[attr-defined]
    del run_vehicle
    from sim_core.navigation import TAU0

    state, params = stage.initial_state(), stage.params_array()
    cmd = np.ascontiguousarray(run.tau_cmd)
    x = np.asarray(run.x)
    out = np.empty(12)
    worst = 0.0
    meas = sc.measurement_errors()  # type: ignore[attr-defined]
    for k in range(len(x) - 1):
        y = sc.measured(x, k, meas)  # type: ignore[attr-defined]
        stage.step(k, sc.dt, y, cmd, state, params, out)  # type: ignore[attr-defined]
        if k >= 2:
            worst = max(worst, float(np.abs(state[TAU0 : TAU0 + 6] - run.tau[k - 1]).max()))
    assert worst < 1e-9


def _vehicle() -> object:
    from sim_core.vehicle import Vehicle

    return Vehicle(load_params(HEAVY))


def test_the_box_is_as_it_was() -> None:
    sc = load_mission(BOX_SURVEY)
    a = simulate(dataclasses.replace(sc, duration=5.0))
    b = simulate(dataclasses.replace(sc, duration=5.0, allocation="box"))
    assert a.thrust is None and b.thrust is None
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.tau, b.tau)


def test_the_thruster_path_delivers_its_dead_band_and_rate_limit() -> None:
    """One thruster's own dynamics in the compiled path: a demand inside the dead band gives
    nothing, the rate limit bounds each step's change, the lag is first order."""
    import tomli_w

    from sim_core.engines._command import pack_thrusters
    from sim_core.vehicle import params_from_toml

    doc = {
        "base": "bluerov2-heavy",
        "name": "dyn",
        "thrusters": {
            "unit": [
                dict(u, dead_band=2.0, rate_limit=100.0, time_constant=0.05)
                for u in load_params(HEAVY).thrusters.document()  # type: ignore[union-attr]
            ]
        },
    }
    units = params_from_toml(tomli_w.dumps(doc)).thrusters
    tp = pack_thrusters(units, "lsq", 0.01)
    pinv = np.linalg.pinv(units.matrix)  # type: ignore[union-attr]
    # A surge command small enough that each thruster's demand is inside the dead band.
    cmd = np.zeros((3, 6))
    cmd[:, 0] = 2.0
    assert np.abs(pinv @ cmd[0]).max() < 2.0
    prev, demand, thrust, out = np.zeros(8), np.zeros(8), np.zeros(8), np.zeros(6)
    last = np.zeros(8)
    thruster_path(cmd, 1, np.zeros(6), False, tp, prev, last, demand, thrust, out)
    assert np.allclose(demand, pinv @ cmd[1]) and not thrust.any() and not out.any()
    # A large one: each thrust moves at most 100 N/s * 0.01 s = 1 N from rest.
    cmd[:, 0] = 100.0
    thruster_path(cmd, 1, np.zeros(6), False, tp, prev, last, demand, thrust, out)
    assert np.abs(thrust).max() == pytest.approx(1.0)
    # No rate limit: the lag's first step, (1 - exp(-dt/T)) of the demand.
    tp2 = pack_thrusters(load_params(HEAVY).thrusters, "lsq", 0.01)
    thruster_path(cmd, 1, np.zeros(6), False, tp2, prev, last, demand, thrust, out)
    a = np.exp(-0.01 / 0.1)
    np.testing.assert_allclose(thrust, (1 - a) * demand, rtol=1e-12)


def test_settings_that_do_not_fit_the_thrusters_are_refused() -> None:
    sc = load_mission(BOX_SURVEY)
    with pytest.raises(ScenarioError, match="allocation lsq needs a vehicle with thrusters"):
        dataclasses.replace(sc, allocation="lsq")
    with pytest.raises(ScenarioError, match="thruster_lag and thruster_rate_limit are the box"):
        dataclasses.replace(sc, vehicle=HEAVY, allocation="scale")
    with pytest.raises(ScenarioError, match="limits must be on"):
        dataclasses.replace(
            sc, vehicle=HEAVY, allocation="scale", thruster_lag=(0.0,) * 6, saturation=False
        )
    with pytest.raises(ScenarioError, match="allocation must be one of box, scale, lsq"):
        dataclasses.replace(sc, allocation="pinv")


def test_the_metrics_count_the_thrusters() -> None:
    runs = {a: simulate(_survey(a, 3.0)) for a in ("scale", "lsq")}  # type: ignore[arg-type]
    for a, r in runs.items():
        m = r.metrics
        assert m.saturation_counts == "thrusters" and m.thrusters is not None
        assert m.thrusters["names"] == [f"T{i}" for i in range(1, 9)]
        d = np.asarray(r.thrust_cmd)[:-1]
        at = (d >= 51.5 * (1 - 1e-9)) | (d <= -40.2 * (1 - 1e-9))
        assert m.saturated_fraction == pytest.approx(np.any(at, axis=1).mean())
        assert m.thrusters["saturated"] == pytest.approx(list(at.mean(axis=0)))
        assert m.thrusters["peak"] == pytest.approx(list(np.abs(r.thrust).max(axis=0)))
        assert 0.0 < m.saturated_fraction < 1.0, a  # the survey's baseline does saturate
        # The wrench error: the command sent (its lead: none here) at step k - delay less
        # the wrench of the demands at step k.
        B = load_params(HEAVY).thrusters.matrix  # type: ignore[union-attr]
        sent, dl = np.asarray(r.tau_cmd), r.scenario.delay_steps
        err = sent[: len(sent) - dl] - np.asarray(r.thrust_cmd)[dl:] @ B.T
        rms = np.sqrt((err**2).mean(axis=0))
        assert m.thrusters["wrench_error"] == pytest.approx(list(rms))
    box = simulate(dataclasses.replace(load_mission(BOX_SURVEY), duration=3.0))
    assert box.metrics.saturation_counts == "axes" and box.metrics.thrusters is None


def test_a_study_tuned_certified_and_exported_with_the_thrusters(tmp_path: object) -> None:
    """``tune`` and ``certify`` take the allocation as any loop setting (here from the
    mission's ``loop:``), and the export's provenance carries the thrusters' figures."""
    from pathlib import Path

    import yaml

    from sdre_tune.cli import main

    d = Path(str(tmp_path))
    doc = yaml.safe_load(Path(SURVEY).read_text())
    doc.update(name="survey-thrusters", vehicle=HEAVY)
    doc["loop"] = {k: v for k, v in doc["loop"].items() if k != "thruster_lag"}
    doc["loop"]["allocation"] = "lsq"
    mission = d / "m.yaml"
    mission.write_text(yaml.safe_dump(doc))
    out = d / "g.yaml"
    code = main(["tune", "--mission", str(mission), "--sampler", "hill", "--trials", "3",
                 "--seed", "1", "--duration", "8", "--storage", f"sqlite:///{d / 's.db'}",
                 "--study", "thr", "--export", str(out)])  # fmt: skip
    assert code == 0
    prov = yaml.safe_load(out.read_text())["provenance"]
    m = prov["metrics"]["survey-thrusters"]
    assert m["saturation_counts"] == "thrusters"
    assert m["thrusters"]["names"] == [f"T{i}" for i in range(1, 9)]
    import contextlib
    import io
    import json

    def certified(path: Path) -> dict[str, object]:
        text = io.StringIO()
        with contextlib.redirect_stdout(text):
            code = main(["certify", str(out), "--mission", str(path), "--conditions", "2",
                         "--duration", "8", "--json"])  # fmt: skip
        assert code == 0
        report: dict[str, object] = json.loads(text.getvalue())["gains"][out.name]
        return report

    with_thrusters = certified(mission)
    # The same mission on the box of the same file: the certification flew the thrusters.
    doc["loop"]["allocation"] = "box"
    box = d / "box.yaml"
    box.write_text(yaml.safe_dump(doc))
    on_box = certified(box)
    assert with_thrusters["diverged"] == 0
    assert with_thrusters["metrics"] != on_box["metrics"]
