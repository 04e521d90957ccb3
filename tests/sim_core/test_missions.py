"""Mission files and reference kinds against their definitions.

Each reference kind is checked at known times and for continuity at its joins; the bundled
paper scenarios against the closed forms they had before they became mission files (bit
for bit); a custom mission on both engines; bad files give one-line errors that name the key.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim_core import ScenarioError, get_scenario, load_params, simulate
from sim_core.mission import (
    bryson_gains,
    bundled_missions,
    load_mission,
    mission_document,
    read_mission_text,
    scenario_from_mission,
)
from sim_core.references import Helix, Lawnmower, Samples, Setpoint, Waypoint, parse_samples_csv

EXAMPLE = Path(__file__).parents[2] / "examples" / "bluerov2-survey.yaml"


def _grid(T: float, dt: float = 0.01) -> np.ndarray:
    return np.arange(round(T / dt) + 1) * dt


def _max_jump(a: np.ndarray) -> float:
    return float(np.abs(np.diff(a, axis=0)).max())


# ----------------------------------------------------------------------------- setpoint


def test_setpoint_holds_blends_and_dwells() -> None:
    sp = Setpoint(
        (
            Waypoint((0.0, 0.0, 0.0), 0.0, dwell=2.0),
            Waypoint((3.0, 2.0, 1.0), 12.0, dwell=5.0, yaw=math.pi / 2),
            Waypoint((3.0, 0.0, 1.0), 20.0),
        )
    )
    t = _grid(25.0)
    m = sp.evaluate(t)
    at = {tt: round(tt / 0.01) for tt in (1.0, 2.0, 7.0, 12.0, 15.0, 17.0, 18.5, 22.0)}
    np.testing.assert_array_equal(m.pos[at[1.0]], (0, 0, 0))  # dwelling at the first one
    # Halfway through the 10 s quintic blend: half the way, at 1.875x the mean speed.
    np.testing.assert_allclose(m.pos[at[7.0]], (1.5, 1.0, 0.5), atol=1e-12)
    np.testing.assert_allclose(m.vel[at[7.0]], 1.875 * np.array((3, 2, 1)) / 10, atol=1e-12)
    np.testing.assert_allclose(m.att[at[7.0], 2], math.pi / 4, atol=1e-12)  # type: ignore[index]
    for k in ("12.0", "15.0", "17.0"):
        np.testing.assert_allclose(m.pos[at[float(k)]], (3, 2, 1), atol=1e-12)
        np.testing.assert_allclose(m.vel[at[float(k)]], 0, atol=1e-12)
    np.testing.assert_allclose(m.pos[at[18.5]], (3, 1, 1), atol=1e-12)
    np.testing.assert_array_equal(m.pos[at[22.0]], (3, 0, 1))  # held after the last one
    # Continuous position, velocity and acceleration: no step changes more than its rate
    # allows (the profiles join with zero speed and acceleration at every waypoint).
    speed, accel = np.abs(m.vel).max(), np.abs(m.acc).max()
    assert _max_jump(m.pos) <= speed * 0.01 * 1.001 and _max_jump(m.vel) <= accel * 0.01 * 1.001
    assert _max_jump(m.acc) < 0.05
    np.testing.assert_allclose(np.gradient(m.pos, t, axis=0)[1:-1], m.vel[1:-1], atol=2e-4)
    # (the acceleration starts from 0 with a jerk of up to 60 |dp| / T^3: a central
    # difference is off by about jerk * dt there)
    np.testing.assert_allclose(np.gradient(m.vel, t, axis=0)[1:-1], m.acc[1:-1], atol=0.02)


def test_setpoint_speed_sets_the_arrival_time() -> None:
    doc = {
        "name": "hop",
        "reference": {
            "kind": "setpoint",
            "waypoints": [
                {"position": [0, 0, 0], "dwell": 1.0},
                {"position": [4, 0, 3], "speed": 0.5, "dwell": 2},
            ],
        },
    }
    sc = scenario_from_mission(doc)
    (_w0, w1) = sc.path.waypoints  # type: ignore[union-attr]
    assert w1.arrive == pytest.approx(1.0 + 5.0 / 0.5) and sc.duration == pytest.approx(13.0)


def test_station_setpoint_is_the_paper_station_bit_for_bit() -> None:
    sc = get_scenario("station")
    t = _grid(60.0)
    z = sc.reference_trajectory(t)
    expected = np.zeros((t.size, 12))
    expected[:, 0], expected[:, 2], expected[:, 4] = (3.0, 2.0, 1.0)
    np.testing.assert_array_equal(z, expected)


# ----------------------------------------------------------------------------- helix


def test_paper_spiral_is_eq_26_bit_for_bit() -> None:
    """The closed forms of the scenario module before missions existed, computed the same way."""
    t = _grid(60.0)
    R, w, c = 5.0, math.pi / 30.0, 0.1
    for name in ("spiral", "spiral-dist", "spiral-path", "spiral-path-real"):
        z = get_scenario(name).reference_trajectory(t)
        expected = np.zeros((t.size, 12))
        expected[:, 0] = R * np.sin(w * t)
        expected[:, 1] = R * w * np.cos(w * t)
        expected[:, 2] = R * np.cos(w * t)
        expected[:, 3] = -R * w * np.sin(w * t)
        expected[:, 4] = c * t
        expected[:, 5] = c
        if get_scenario(name).heading == "path":
            xd, yd = expected[:, 1], expected[:, 3]
            xdd, ydd = -R * w * w * np.sin(w * t), -R * w * w * np.cos(w * t)
            expected[:, 10] = np.unwrap(np.arctan2(yd, xd))
            expected[:, 11] = (xd * ydd - yd * xdd) / (xd * xd + yd * yd)
        np.testing.assert_array_equal(z, expected, err_msg=name)


def test_helix_centre_phase_and_direction() -> None:
    h = Helix(
        radius=2.0,
        omega=2 * math.pi / 40,
        climb=-0.05,
        centre=(1.0, -1.0, 4.0),
        phase=math.pi / 2,
        direction=-1,
    )
    t = _grid(40.0)
    m = h.evaluate(t)
    # At t = 0 the phase of 90 deg puts it at (cx + R, cy); flown clockwise (the angle
    # decreasing), it starts towards +y.
    np.testing.assert_allclose(m.pos[0], (3.0, -1.0, 4.0), atol=1e-12)
    np.testing.assert_allclose(m.vel[0], (0.0, 2.0 * h.omega, -0.05), atol=1e-12)
    np.testing.assert_allclose(m.pos[1000], (1.0, 1.0, 3.5), atol=1e-9)  # a quarter lap later
    assert np.allclose(np.hypot(m.pos[:, 0] - 1.0, m.pos[:, 1] + 1.0), 2.0)
    np.testing.assert_allclose(np.gradient(m.pos, t, axis=0)[1:-1], m.vel[1:-1], atol=1e-5)
    np.testing.assert_allclose(np.gradient(m.vel, t, axis=0)[1:-1], m.acc[1:-1], atol=1e-5)


# ----------------------------------------------------------------------------- lawnmower


@pytest.mark.parametrize(("spacing", "radius"), [(2.0, 1.0), (5.0, 1.0)])
def test_lawnmower_legs_turns_and_constant_speed(spacing: float, radius: float) -> None:
    lm = Lawnmower(
        legs=3,
        length=10.0,
        spacing=spacing,
        speed=0.5,
        depth=2.0,
        turn_radius=radius,
        origin=(1.0, 1.0),
        bearing=0.0,
        side=1,
    )
    turn = math.pi * radius + spacing - 2 * radius
    assert lm.path_length == pytest.approx(30.0 + 2 * turn)
    t = np.arange(0.0, lm.natural_duration, 0.01)  # up to the end of the pattern
    m = lm.evaluate(t)
    np.testing.assert_allclose(m.pos[0], (1.0, 1.0, 2.0))
    np.testing.assert_allclose(m.vel[0], (0.5, 0.0, 0.0))
    i = round(10.0 / 0.5 / 0.01)  # end of the first leg
    np.testing.assert_allclose(m.pos[i], (11.0, 1.0, 2.0), atol=1e-9)
    second = lm.evaluate(np.array([(10.0 + turn) / 0.5]))  # the second leg starts, flown back
    np.testing.assert_allclose(second.pos[0], (11.0, 1.0 + spacing, 2.0), atol=1e-9)
    np.testing.assert_allclose(second.vel[0], (-0.5, 0.0, 0.0), atol=1e-9)
    end = lm.evaluate(np.array([lm.natural_duration]))
    np.testing.assert_allclose(end.pos[0], (11.0, 1.0 + 2 * spacing, 2.0), atol=1e-9)
    # Constant speed, continuous position and velocity (the acceleration steps at the arcs).
    np.testing.assert_allclose(np.hypot(m.vel[:, 0], m.vel[:, 1]), 0.5, atol=1e-12)
    assert _max_jump(m.pos) <= 0.5 * 0.01 + 1e-12
    assert _max_jump(m.vel) <= 0.5 * 0.5 / radius * 0.01 * 1.01
    # (a central difference across a line-arc join is off by up to speed^2 / r * dt / 2)
    np.testing.assert_allclose(
        np.gradient(m.pos, t, axis=0)[1:-1], m.vel[1:-1], atol=0.25 / radius * 0.01
    )
    assert np.all(m.pos[:, 2] == 2.0) and np.all(m.vel[:, 2] == 0.0)


def test_lawnmower_heading_along_the_path_and_held_at_the_end() -> None:
    doc = read_mission_text(EXAMPLE.read_text(), "example")
    sc = scenario_from_mission({**doc, "duration": 110.0})
    t = _grid(110.0)
    z = sc.reference_trajectory(t)
    np.testing.assert_allclose(z[int(10 / 0.01), 10], 0.0, atol=1e-12)  # first leg north
    second = int((8.0 + math.pi) / 0.3 / 0.01) + 200
    np.testing.assert_allclose(z[second, 10], math.pi, atol=1e-9)  # second leg south
    np.testing.assert_allclose(z[int(9.0 / 0.3 / 0.01), 11], 0.3, atol=1e-9)  # turning at v/r
    end = int(105.0 / 0.01)
    assert z[end, 1] == z[end, 3] == 0.0 and z[end, 11] == 0.0  # stopped: rate 0
    np.testing.assert_allclose(z[end, 10], z[int(100.0 / 0.01), 10])  # heading held


# ----------------------------------------------------------------------------- samples


def test_samples_interpolate_and_derive_velocities() -> None:
    ts = np.linspace(0.0, 20.0, 81)
    pose = np.column_stack([np.sin(0.3 * ts), 0.5 * ts, np.cos(0.2 * ts), 0 * ts, 0 * ts, 0.1 * ts])
    s = Samples(ts, pose)
    t = _grid(20.0)
    m = s.evaluate(t)
    at_samples = np.searchsorted(t, ts[1:-1] - 1e-9)
    np.testing.assert_allclose(m.pos[at_samples], pose[1:-1, :3], atol=1e-12)
    np.testing.assert_allclose(m.vel[:, 0], 0.3 * np.cos(0.3 * t), atol=2e-4)
    np.testing.assert_allclose(m.vel[:, 1], 0.5, atol=1e-9)
    np.testing.assert_allclose(m.att_rate[:, 2], 0.1, atol=1e-9)  # type: ignore[index]
    # With the rates given, a Hermite spline matches them at the samples.
    rates = np.column_stack(
        [
            0.3 * np.cos(0.3 * ts),
            0.5 + 0 * ts,
            -0.2 * np.sin(0.2 * ts),
            0 * ts,
            0 * ts,
            0.1 + 0 * ts,
        ]
    )
    mh = Samples(ts, pose, rates).evaluate(ts)
    np.testing.assert_allclose(mh.vel, rates[:, :3], atol=1e-12)
    # Held after the last sample.
    late = s.evaluate(np.array([25.0]))
    np.testing.assert_allclose(late.pos[0], pose[-1, :3], atol=1e-12)
    assert np.all(late.vel == 0.0)


def test_samples_csv_and_file_missions(tmp_path: Path) -> None:
    rows = ["t,x,y,z,phi,theta,psi"] + [
        f"{5 + 0.5 * k},{0.1 * k},{0.0},{1.0},0,0,{0.01 * k}" for k in range(41)
    ]
    (tmp_path / "log.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "m.yaml").write_text(
        "name: replay\nreference: {kind: samples, file: log.csv}\nheading: given\nstart: path\n"
    )
    sc = load_mission(tmp_path / "m.yaml")
    assert sc.duration == pytest.approx(20.0)  # time counted from the first sample
    z = sc.reference_trajectory(np.array([0.0, 10.0]))
    np.testing.assert_allclose(z[1, [0, 1, 10, 11]], (2.0, 0.2, 0.2, 0.02), atol=1e-9)
    doc = mission_document(tmp_path / "m.yaml")  # self-contained: the CSV is inlined
    assert "file" not in doc["reference"] and doc["reference"]["csv"].startswith("t,x")
    assert scenario_from_mission(doc) == sc


# ----------------------------------------------------------------------------- engines


def test_both_engines_agree_on_a_custom_mission() -> None:
    doc = read_mission_text(EXAMPLE.read_text(), "example")
    sc = scenario_from_mission({**doc, "duration": 8.0})
    assert sc.vehicle == "bluerov2-heavy" and sc.realistic
    fast, ref = simulate(sc, engine="fast"), simulate(sc, engine="reference")
    assert not fast.diverged and not ref.diverged
    assert float(np.max(np.abs(fast.x - ref.x))) < 1e-6


def test_bundled_missions_are_the_named_scenarios() -> None:
    assert bundled_missions() == sorted(
        [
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
    )
    assert get_scenario("spiral-path-real").delay == 0.02
    assert get_scenario("spiral-path-nav").estimator == "ekf"


def test_bryson_baseline() -> None:
    p = load_params("bluerov2-heavy")
    g = bryson_gains(p, {"position": 0.2, "velocity": 0.5, "angle_deg": 5.0, "rate_deg": 20.0})
    assert g.q[0] == pytest.approx(25.0) and g.q[1] == pytest.approx(4.0)
    assert g.q[6] == pytest.approx(1 / math.radians(5.0) ** 2)
    assert g.q[7] == pytest.approx(1 / math.radians(20.0) ** 2)
    # With thrusters, full scale is the box they give in any mix of axes, not each axis's
    # capacity alone; on a box, the box.
    assert p.thrusters is not None
    assert g.r == pytest.approx(tuple(1 / v**2 for v in p.thrusters.deliverable()))
    assert all(a > b for a, b in zip(g.r, (1 / v**2 for v in p.tau_max), strict=True))
    box = load_params("bluerov2-heavy-box")
    assert bryson_gains(box).r == pytest.approx(tuple(1 / v**2 for v in box.tau_max))
    sc = load_mission(EXAMPLE)
    assert sc.baseline == "bryson" and sc.paper_gains.r == pytest.approx(g.r)


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("reference", "message"),
    [
        ({"kind": "figure-eight"}, "unknown kind 'figure-eight'"),
        (
            {
                "kind": "setpoint",
                "waypoints": [
                    {"position": [0, 0, 0], "time": 5},
                    {"position": [1, 0, 0], "time": 3},
                ],
            },
            "waypoints out of order: waypoint 2 arrives at 3 s",
        ),
        ({"kind": "setpoint", "waypoints": [{"position": [0, 0]}]}, "position must be a list of 3"),
        ({"kind": "helix", "radius": -1, "period": 60}, "radius must be positive"),
        ({"kind": "helix", "radius": 1, "period": 0}, "period must be positive"),
        (
            {
                "kind": "lawnmower",
                "legs": 2,
                "length": 5,
                "spacing": 1,
                "speed": 0.5,
                "depth": 2,
                "turn_radius": 1,
            },
            "less than twice the turn radius",
        ),
        (
            {"kind": "lawnmower", "legs": 2, "length": 5, "spacing": 2, "speed": 0.5},
            "give depth, or altitude",
        ),
        (
            {"kind": "samples", "csv": "t,x,y,z,phi,theta\n0,0,0,0,0,0\n1,1,0,0,0,0\n"},
            "lacks column\\(s\\) psi",
        ),
        (
            {
                "kind": "samples",
                "csv": "t,x,y,z,phi,theta,psi\n0,0,0,0,0,0,0\n2,1,0,0,0,0,0\n1,2,0,0,0,0,0\n",
            },
            "time must increase: row 3 has t = 1 after 2",
        ),
        (
            {"kind": "samples", "csv": "t,x,y,z,phi,theta,psi\n0,0,0,0,0,0,0\n1,a,0,0,0,0,0\n"},
            "line 3 holds a value that is not a number",
        ),
        ({"kind": "helix", "radius": 1, "period": 10, "pitch": 3}, "unknown key 'pitch'"),
    ],
)
def test_bad_references_give_one_line_errors(reference: dict, message: str) -> None:
    with pytest.raises(ScenarioError, match=message) as info:
        scenario_from_mission({"name": "bad", "reference": reference})
    assert "\n" not in str(info.value) and "mission 'bad'" in str(info.value)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"colour": "red"}, "unknown key 'colour'"),
        ({"heading": "north"}, "heading must be one of fixed, path, given"),
        ({"dt": "fast"}, "dt must be a finite number"),
        ({"vehicle": "no-such-rov"}, "unknown vehicle parameter set"),
        ({"loop": {"delay": 0.015}}, "delay must be a multiple of dt"),
        ({"loop": {"sensors": "perfect"}}, "sensors must be one of"),
        ({"loop": {"perturb": {"X_udot": 1.2, "warp": 2}}}, "warp"),
        ({"baseline": {"q": [1] * 12, "r": [0] * 6}}, "baseline"),
        ({"baseline": {"position": -1}}, "position must be positive"),
    ],
)
def test_bad_missions_give_one_line_errors(change: dict, message: str) -> None:
    doc = {"name": "m", "reference": {"kind": "helix", "radius": 2, "period": 30}, **change}
    with pytest.raises(Exception, match=message) as info:
        scenario_from_mission(doc)
    assert isinstance(info.value, ScenarioError | ValueError) and "\n" not in str(info.value)


def test_malformed_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such mission file"):
        load_mission(tmp_path / "none.yaml")
    (tmp_path / "bad.yaml").write_text("name: [\n")
    with pytest.raises(ScenarioError, match="malformed YAML at line"):
        load_mission(tmp_path / "bad.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ScenarioError, match="a mapping of keys"):
        load_mission(tmp_path / "list.yaml")
    with pytest.raises(ScenarioError, match="unknown mission"):
        load_mission("no-such-mission")
    with pytest.raises(ScenarioError, match="needs a reference that keeps moving"):
        scenario_from_mission(
            {
                "name": "x",
                "reference": {"kind": "setpoint", "waypoints": [{"position": [1, 1, 1]}]},
                "heading": "path",
            }
        )


def test_samples_csv_parser_limits() -> None:
    with pytest.raises(ScenarioError, match="the CSV is empty"):
        parse_samples_csv("")
    with pytest.raises(ScenarioError, match="all six rate columns"):
        parse_samples_csv("t,x,y,z,phi,theta,psi,x_dot\n0,0,0,0,0,0,0,0\n1,0,0,0,0,0,0,0\n")
    with pytest.raises(ScenarioError, match="at least 2 samples"):
        parse_samples_csv("t,x,y,z,phi,theta,psi\n0,0,0,0,0,0,0\n")
