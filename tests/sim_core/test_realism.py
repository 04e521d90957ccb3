"""The realistic loop: sensors, delay, thruster lag, model mismatch and current.

Each effect off gives today's run exactly; each on does what its definition says, on both
engines; the current's physics is checked on the plant alone.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim_core import ScenarioError, Vehicle, get_scenario, simulate
from sim_core.engines import _kernels as K  # noqa: N812  (K for kernels, as the engine)
from sim_core.engines.fast import vehicle_vector
from sim_core.realism import SENSOR_PRESETS, lag_coefficients, measurement_errors
from sim_core.simulate import rk4_step
from tests.conftest import random_state
from tuner.loop import LoopSpec

SHORT = 5.0  # s


def _base(name: str = "spiral-path") -> object:
    return get_scenario(name, duration=SHORT)


@pytest.mark.parametrize("engine", ["fast", "reference"])
@pytest.mark.parametrize(
    "overrides",
    [
        {"sensor_noise": (0.0, 0.0, 0.0, 0.0), "noise_seed": 7},
        {"delay": 0.0},
        {"thruster_lag": 1e-6},  # a = exp(-dt / T) underflows to 0: no lag
        {"plant": "proteo"},
        {"perturb": {"X_udot": 1.0, "Y_v": 1.0}},
        {"current": (0.0, 0.0, 0.0)},
    ],
    ids=[
        "zero-noise",
        "zero-delay",
        "vanishing-lag",
        "plant-is-model",
        "unit-perturb",
        "no-current",
    ],
)
def test_an_effect_that_is_off_gives_todays_run(engine: str, overrides: dict) -> None:  # type: ignore[type-arg]
    sc = get_scenario("spiral-path", duration=SHORT)
    today = simulate(sc, engine=engine)
    other = simulate(sc.with_overrides(**overrides), engine=engine)
    np.testing.assert_array_equal(other.x, today.x)
    np.testing.assert_array_equal(other.tau, today.tau)


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_a_lag_that_tends_to_zero_tends_to_todays_run(engine: str) -> None:
    sc = get_scenario("station-dist", duration=SHORT)
    today = simulate(sc, engine=engine)
    gaps = [
        np.max(np.abs(simulate(sc.with_overrides(thruster_lag=T), engine=engine).x - today.x))
        for T in (0.1, 0.01, 0.001)
    ]
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 1e-3 * gaps[0] + 1e-9


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_delay_applies_each_command_d_steps_later(engine: str) -> None:
    sc = get_scenario("station-dist", duration=SHORT, delay=0.03)
    res = simulate(sc, engine=engine)
    lim = Vehicle.load(sc.vehicle).tau_max
    sent = np.clip(res.tau_cmd, -lim, lim)
    np.testing.assert_array_equal(res.tau[:3], 0.0)  # nothing before the first command
    np.testing.assert_allclose(res.tau[3:], sent[:-3], rtol=0, atol=1e-12)


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_lag_and_rate_limit_follow_their_definitions(engine: str) -> None:
    T, rate = 0.1, 400.0
    sc = get_scenario("station-dist", duration=SHORT, thruster_lag=T)
    res = simulate(sc, engine=engine)
    lim = Vehicle.load(sc.vehicle).tau_max
    sent = np.clip(res.tau_cmd, -lim, lim)
    a = math.exp(-sc.dt / T)
    prev = np.vstack([np.zeros(6), res.tau[:-1]])
    np.testing.assert_allclose(res.tau, a * prev + (1 - a) * sent, rtol=1e-12, atol=1e-9)
    # Smoother: with a chattering (noisy) command, the applied force varies far less.
    noisy = simulate(sc.with_overrides(sensor_noise=SENSOR_PRESETS["raw"]), engine=engine)
    m = noisy.metrics
    for applied, command in zip(m.tau_applied_variation[:3], m.tau_variation[:3], strict=True):
        assert applied < 0.5 * command
    limited = simulate(sc.with_overrides(thruster_rate_limit=rate), engine=engine)
    steps = np.abs(np.diff(np.vstack([np.zeros(6), limited.tau]), axis=0))
    assert np.max(steps) <= rate * sc.dt + 1e-9
    assert np.isclose(np.max(steps), rate * sc.dt)  # the limit is reached, not just respected


def test_the_same_seed_gives_the_same_noisy_run_on_both_engines() -> None:
    sc = get_scenario("spiral-path-real", duration=SHORT, noise_seed=11)
    fast, ref = simulate(sc), simulate(sc, engine="reference")
    assert not fast.diverged and not ref.diverged
    assert np.max(np.abs(fast.x - ref.x)) < 1e-6
    again = simulate(sc)
    np.testing.assert_array_equal(again.x, fast.x)
    other_seed = simulate(sc.with_overrides(noise_seed=12))
    assert np.max(np.abs(other_seed.x - fast.x)) > 1e-4


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_every_effect_at_once_agrees_between_engines(engine: str) -> None:
    sc = get_scenario(
        "spiral-path",
        duration=SHORT,
        sensor_noise=(0.01, 0.01, 0.0087, 0.0087),
        sensor_bias=(0.01, 0.0, 0.001, 0.0),
        noise_seed=3,
        delay=0.02,
        thruster_lag=(0.1, 0.1, 0.1, 0.05, 0.05, 0.05),
        thruster_rate_limit=2000.0,
        perturb={"X_udot": 1.2, "Y_v": 0.7, "buoyancy": 1.01, "z_b": 1.2},
        current=(0.2, -0.1, 0.05),
    )
    res = simulate(sc, engine=engine)
    other = simulate(sc, engine="reference" if engine == "fast" else "fast")
    assert not res.diverged
    assert np.max(np.abs(res.x - other.x)) < 1e-6


def test_the_controller_sees_the_noisy_state() -> None:
    sc = get_scenario("station", duration=1.0, sensor_noise=(0.05, 0.0, 0.0, 0.0), noise_seed=1)
    errs = measurement_errors(sc.n_steps, sc.sensor_noise, sc.sensor_bias, sc.noise_seed)
    assert np.allclose(np.std(errs[:, 0::2][:, :3]), 0.05, rtol=0.15)
    assert np.all(errs[:, 1::2] == 0) and np.all(errs[:, 6:] == 0)
    noisy = simulate(sc)
    quiet = simulate(sc.with_overrides(sensor_noise=(0.0, 0.0, 0.0, 0.0)))
    # The first command already differs: it is computed from x[0] + noise[0].
    assert not np.allclose(noisy.tau_cmd[0], quiet.tau_cmd[0])
    np.testing.assert_array_equal(noisy.x[0], quiet.x[0])


def _neutral_plant() -> Vehicle:
    """Proteo with its restoring terms balanced: W = B and r_b = r_g (g(eta) = 0)."""
    p = Vehicle.load("proteo").params
    return Vehicle(dataclasses.replace(p, buoyancy=p.weight, r_b=p.r_g))


def test_an_uncontrolled_neutral_vehicle_drifts_with_the_current() -> None:
    plant = _neutral_plant()
    vc = np.array([0.3, -0.2, 0.1])
    sc = get_scenario("station", duration=1.0)
    x = np.zeros(12)
    x[10] = 0.7  # any heading: the current is in the Earth frame
    for k in range(6000):  # 60 s, no thrust
        x = rk4_step(plant, sc, k * sc.dt, x, np.zeros(6), sc.dt, vc)
    np.testing.assert_allclose(x[1:6:2], vc, atol=2e-3)  # moves with the water
    # While it was still slower than the water, the Munk moment of the unequal added masses
    # turned it a little; with the relative velocity gone, the turning dies out.
    assert np.max(np.abs(x[7::2])) < 0.01
    # Still water: it stays where it is.
    y = np.zeros(12)
    for k in range(100):
        y = rk4_step(plant, sc, k * sc.dt, y, np.zeros(6), sc.dt, np.zeros(3))
    np.testing.assert_allclose(y, 0.0, atol=1e-12)


def test_kernel_and_numpy_plants_agree_in_a_current(vehicle: Vehicle) -> None:
    rng = np.random.default_rng(5)
    prm = vehicle_vector(vehicle)
    ws = K.Workspace()
    for _ in range(50):
        x = random_state(rng)
        tau, df, vc = rng.normal(0, 50, 6), rng.normal(0, 5, 6), rng.normal(0, 0.5, 3)
        want = vehicle.derivative(x, tau, df, vc)
        got = np.zeros(12)
        K.derivative_current(
            x, tau, df, prm, vc, got, np.zeros(6), np.zeros(6), np.zeros(12), ws.m6, ws.m3
        )
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-9)
        # With no current the relative-velocity form is the still-water one.
        still = vehicle.derivative(x, tau, df)
        np.testing.assert_allclose(vehicle.derivative(x, tau, df, np.zeros(3)), still, atol=1e-9)


def test_a_current_leaves_station_keeping_with_an_offset() -> None:
    sc = get_scenario("station-dist", duration=30.0)
    calm, drift = simulate(sc), simulate(sc.with_overrides(current=(0.3, 0.0, 0.0)))
    assert not drift.diverged
    # The controller has no integral action and does not know the current: it is held
    # downstream of the target (x beyond 3 m), further off than in still water.
    assert drift.metrics.max_error["x"] > 2 * calm.metrics.max_error["x"]
    late = drift.t >= 15.0
    assert np.mean(drift.x[late, 0]) > 3.0 + 0.5 * drift.metrics.max_error["x"]


def test_tau_variation_is_the_total_variation_per_second() -> None:
    res = simulate(get_scenario("spiral-path-real", duration=SHORT))
    lim = Vehicle.load("proteo").tau_max
    sent = np.clip(res.tau_cmd, -lim, lim)
    span = res.t[-1] - res.t[0]
    want = np.sum(np.abs(np.diff(sent, axis=0)), axis=0) / span
    np.testing.assert_allclose(res.metrics.tau_variation, want, rtol=1e-12)
    applied = np.sum(np.abs(np.diff(res.tau, axis=0)), axis=0) / span
    np.testing.assert_allclose(res.metrics.tau_applied_variation, applied, rtol=1e-12)
    s = res.summary()
    assert len(s["tau_variation"]) == 6 and s["loop"]["delay"] == 0.02


def test_the_real_scenarios_are_their_bases_in_the_real_loop() -> None:
    for real, base in (("spiral-path-real", "spiral-path"), ("station-real", "station-dist")):
        r, b = get_scenario(real), get_scenario(base)
        assert r.sensor_noise == SENSOR_PRESETS["raw"]
        assert r.delay == 0.02 and r.thruster_lag == (0.1,) * 6
        assert r.realistic and not b.realistic
        plain = r.with_overrides(
            name=b.name,
            sensor_noise=(0.0,) * 4,
            delay=0.0,
            thruster_lag=0.0,
            description=b.description,
        )
        assert plain == b


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"sensor_noise": (-0.1, 0.0, 0.0, 0.0)}, "sigmas must be >= 0"),
        ({"sensor_noise": (0.1, 0.0, 0.0)}, "needs 4 numbers"),
        ({"delay": 0.015}, "multiple of dt"),
        ({"delay": -0.01}, "between 0 and 1 s"),
        ({"thruster_lag": -1.0}, "thruster_lag must be between"),
        ({"thruster_lag": math.nan}, "thruster_lag must be between"),
        ({"thruster_lag": (0.1, 0.1)}, "1 or 6 numbers"),
        ({"thruster_rate_limit": 0.0}, "positive and finite"),
        ({"perturb": {"X_foo": 1.1}}, "unknown coefficient 'X_foo'"),
        ({"perturb": {"X_u": -1.0}}, "finite and positive"),
        ({"current": (math.inf, 0.0, 0.0)}, "current must be between"),
        ({"current": (9.0, 0.0, 0.0)}, "between -5 and 5 m/s"),
    ],
)
def test_bad_loop_settings_are_one_line_errors(overrides: dict, needle: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ScenarioError) as err:
        get_scenario("station", **overrides)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_loop_spec_sets_only_what_it_names() -> None:
    spec = LoopSpec.parse({"sensors": "raw", "sensor_noise": {"pos": 0.05}, "current": [0.1, 0, 0]})
    o = spec.overrides()
    assert o["sensor_noise"] == (0.05, *SENSOR_PRESETS["raw"][1:])
    assert o["current"] == (0.1, 0, 0) and "delay" not in o and "thruster_lag" not in o
    real = get_scenario("spiral-path-real", **LoopSpec.parse({"current": [0.1, 0, 0]}).overrides())
    assert real.delay == 0.02 and real.current == (0.1, 0.0, 0.0)
    assert LoopSpec.parse({"thruster_lag": 0.2}).overrides()["thruster_lag"] == [0.2]
    with pytest.raises(ScenarioError, match="unknown parameter set"):
        LoopSpec.parse({"plant": "/etc/passwd"})


def test_a_noise_preset_replaces_a_scenario_s_sensor_suite() -> None:
    # ``raw`` on spiral-path-nav is the white-noise loop, not the typical suite left on.
    nav = get_scenario("spiral-path-nav")
    assert nav.sensor_suite == "typical"
    raw = nav.with_overrides(**LoopSpec.parse({"sensors": "raw"}).overrides())
    assert raw.sensor_suite is None and raw.sensor_noise == SENSOR_PRESETS["raw"]
    none = nav.with_overrides(**LoopSpec.parse({"sensors": "none"}).overrides())
    assert none.sensor_suite is None and not none.has_sensor_error
    kept = nav.with_overrides(**LoopSpec.parse({"delay": 0.04}).overrides())
    assert kept.sensor_suite == "typical"  # a spec that does not name the sensors keeps them


def test_lag_coefficients() -> None:
    a = lag_coefficients(0.01, (0.0, 0.1, 1.0, 0.0, 0.0, 0.0))
    assert (
        a[0] == 0.0 and math.isclose(a[1], math.exp(-0.1)) and math.isclose(a[2], math.exp(-0.01))
    )


def test_the_command_path_is_the_reference_engines_arithmetic() -> None:
    """``engines._command.command_path`` (the compiled stage's, realism's and the EKF's)
    against the reference engine's own numpy command path, on random commands with lead,
    delay, saturation, lag and rate limit, step by step."""
    from sim_core.engines._command import command_path
    from sim_core.realism import apply_actuators, led

    rng = np.random.default_rng(11)
    n, delay, dt = 40, 3, 0.01
    cmd = rng.normal(0.0, 80.0, (n, 6))
    lead = rng.uniform(0.0, 3.0, 6)
    lim = np.full(6, 100.0)
    lag_a = lag_coefficients(dt, [0.05, 0.1, 0.0, 0.2, 0.02, 0.08])
    rate = rng.uniform(500.0, 3000.0, 6)
    mine, theirs = np.zeros((n, 6)), np.zeros((n, 6))
    for k in range(n):
        prev = mine[k - 1] if k > 0 else np.zeros(6)
        command_path(
            cmd, k - delay, lead, True, True, lim, True, lag_a, True, rate * dt, prev, mine[k]
        )
        kd = k - delay
        sent = cmd[kd] + (lead * (cmd[kd] - cmd[kd - 1]) if kd >= 1 else 0.0) if kd >= 0 else 0.0
        sent = np.clip(sent, -lim, lim)
        theirs[k] = apply_actuators(sent, theirs[k - 1] if k > 0 else np.zeros(6), lag_a, rate, dt)
    np.testing.assert_array_equal(mine, theirs)
    assert np.any(np.abs(np.diff(mine, axis=0)) >= (rate * dt) * (1 - 1e-12)), (
        "rate limit never hit"
    )
    assert np.any(np.abs(cmd) > lim), "saturation never hit"
    # The command sent, with its lead (realism.led, compiled): c[k] + lead (c[k] - c[k-1]).
    want = cmd.copy()
    want[1:] += lead * (cmd[1:] - cmd[:-1])
    np.testing.assert_array_equal(led(cmd, lead), want)
