"""The loop a real vehicle runs: multi-rate sensors, the navigation filter and the lead command.

The filter is checked on its own model (where its covariance is the truth's), the sensors on
their arrival pattern, and the loop on both engines."""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_core import ScenarioError, get_scenario, simulate
from sim_core.navigation import N_STATE, P0, S0, ekf_stage, hold_stage
from sim_core.sensors import TYPICAL, load_suite, measured, suite_errors

DT = 0.01


def _truth(rng: np.random.Generator, n: int, q: float) -> np.ndarray:
    """A trajectory of the filter's own model: each axis a constant velocity driven by white
    acceleration of spectral density q (exactly discretized), angles small."""
    x = np.zeros((n + 1, 12))
    x[0, 1::2] = rng.normal(0.0, 0.1, 6)
    L = np.linalg.cholesky(q * np.array([[DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]]))
    for k in range(n):
        for a in range(6):
            w = L @ rng.standard_normal(2)
            x[k + 1, 2 * a] = x[k, 2 * a] + DT * x[k, 2 * a + 1] + w[0]
            x[k + 1, 2 * a + 1] = x[k, 2 * a + 1] + w[1]
    return x


def _reports(x: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """What a suite reporting every entry at every step gives: the state plus noise, the
    DVL's velocity in the body frame."""
    from sim_core.engines._frames import body_velocity

    y = x + noise
    v = np.empty(3)
    for k in range(x.shape[0]):
        body_velocity(np.ascontiguousarray(x[k]), v)
        y[k, 1], y[k, 3], y[k, 5] = v + noise[k, 1::2][:3]
    return y


@functools.cache
def _compiled_run() -> Any:
    """A loop over a whole run calling the filter's step as the fast engine does: through
    the stage's compiled function (``Estimator.compiled``, numba's ``cfunc``, cached on disk
    and compiled by ``./test.sh``'s warm-up), so that only this small loop compiles here
    (compiling the step itself again took 30 s of each test run)."""
    from numba import njit

    @njit
    def run(y: np.ndarray, state: np.ndarray, params: np.ndarray, step: Any) -> tuple:
        n = y.shape[0]
        est = np.empty((n, 12))
        cov = np.empty((n, 144))
        out = np.zeros(12)
        cmd = np.zeros((1, 6))
        for k in range(n):
            step(k, DT, np.ascontiguousarray(y[k]), cmd, state, params, out)
            est[k] = out
            cov[k] = state[P0 : P0 + 144]
        return est, cov

    return run


def _run_filter(x: np.ndarray, y: np.ndarray, sig: np.ndarray, q: float) -> tuple:
    stage = ekf_stage(sig, 0, q, q, 1.0)
    state = stage.initial_state()
    est, cov = _compiled_run()(
        np.ascontiguousarray(y), state, stage.params_array(), stage.compiled()
    )
    return est, cov.reshape(-1, 12, 12), state


def test_with_no_noise_the_estimate_converges_to_the_true_state() -> None:
    rng = np.random.default_rng(0)
    x = _truth(rng, 2000, 1e-4)
    y = _reports(x, np.zeros_like(x))  # every entry at every step, exact
    est, _, _ = _run_filter(x, y, np.full(12, 1e-4), 1e-4)
    assert np.max(np.abs(est[-500:] - x[-500:])) < 1e-4


def test_with_noise_the_error_matches_the_filter_s_own_covariance() -> None:
    # NEES (e^T P^-1 e) averaged over seeds and the second half of each run: 12 for a
    # consistent filter. With 40 seeds x 1000 steps (correlated in time) the average is
    # within about 10 % of 12; a filter off by a factor 2 in its variances is far outside.
    sig = np.array([0.02, 0.005] * 3 + [0.0035, 0.0009] * 3)
    q = 1e-3
    nees = []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        x = _truth(rng, 2000, q)
        y = _reports(x, rng.standard_normal(x.shape) * sig)
        est, cov, _ = _run_filter(x, y, sig, q)
        e = est[1000:] - x[1000:]
        nees.extend(
            float(ei @ np.linalg.solve(pi, ei)) for ei, pi in zip(e, cov[1000:], strict=True)
        )
    assert 12 * 0.9 < np.mean(nees) < 12 * 1.1, np.mean(nees)


def test_fixes_arrive_at_their_rates_and_a_dropped_one_is_not_used() -> None:
    n = 3000
    ref = np.zeros((n + 1, 3))
    meas = suite_errors(TYPICAL, DT, n, ref, seed=5)
    usbl = np.flatnonzero(np.isfinite(meas[:, 0]))
    assert np.all(usbl % 100 == 0)  # 1 Hz at 100 Hz control
    assert 0 < 31 - len(usbl) < 8  # about 5 % of the 31 fixes dropped
    assert np.all(np.isfinite(meas[::10, 4]))  # depth at 10 Hz, no dropouts
    assert np.all(np.isnan(meas[1::10, 4]))
    assert np.all(np.isfinite(meas[:, 6]))  # the AHRS at 100 Hz
    dvl = np.flatnonzero(np.isfinite(meas[:, 1]))
    assert np.all(dvl % 10 == 0) and len(dvl) < 301
    # Latency: a fix reports the position usbl_latency (0.2 s: 20 steps) old.
    x = np.zeros((n + 1, 12))
    x[:, 0] = np.arange(n + 1) * 1e-3
    y = measured(x, 200, meas, TYPICAL.latency_steps(DT), True)
    assert y[0] == pytest.approx(x[180, 0] + meas[200, 0])
    # A dropped fix (NaN) leaves the estimate as predicted: no update from it.
    stage = hold_stage()
    state, out = stage.initial_state(), np.zeros(12)
    y0 = np.zeros(12)
    stage.step(0, DT, y0, np.zeros((1, 6)), state, stage.params_array(), out)
    y1 = np.full(12, np.nan)
    stage.step(1, DT, y1, np.zeros((1, 6)), state, stage.params_array(), out)
    assert np.all(out == 0.0)
    ekf = ekf_stage(TYPICAL.sigmas(), 0, 0.01, 0.01, 1.0)
    s = ekf.initial_state()
    assert s.shape == (N_STATE,)
    ekf.step(0, DT, y0, np.zeros((1, 6)), s, ekf.params_array(), out)
    before = s.copy()
    ekf.step(1, DT, y1, np.zeros((1, 6)), s, ekf.params_array(), out)
    # Only the prediction: the estimate (at rest) stays, the variances grow.
    assert np.all(s[S0 : S0 + 12] == before[S0 : S0 + 12])
    assert np.all(
        np.diag(s[P0 : P0 + 144].reshape(12, 12)) > np.diag(before[P0 : P0 + 144].reshape(12, 12))
    )


def test_a_lead_of_zero_is_the_plain_command() -> None:
    sc = get_scenario("spiral-path-real", duration=3.0)
    plain = simulate(sc)
    lead0 = simulate(sc.with_overrides(command="lead", lead_time=0.0))
    assert np.array_equal(plain.x, lead0.x) and np.array_equal(plain.tau_cmd, lead0.tau_cmd)
    led = simulate(sc.with_overrides(command="lead"))
    assert not np.array_equal(plain.x, led.x)


def test_settings_at_their_defaults_give_today_s_loop_bit_for_bit() -> None:
    sc = get_scenario("spiral-path-real", duration=3.0)
    explicit = sc.with_overrides(
        sensor_suite=None, estimator="none", command="plain", lead_time=None, feedforward=0.0
    )
    for engine in ("fast", "reference"):
        a, b = simulate(sc, engine=engine), simulate(explicit, engine=engine)
        assert np.array_equal(a.x, b.x) and np.array_equal(a.tau, b.tau)


@pytest.mark.parametrize("name", ["spiral-path-nav", "station-nav"])
def test_both_engines_agree_on_the_nav_loop(name: str) -> None:
    sc = get_scenario(name, duration=15.0)
    fast, ref = simulate(sc, engine="fast"), simulate(sc, engine="reference")
    assert not fast.diverged and not ref.diverged
    # The engines' bound on the state (m, rad); the forces to the same relative figure (the
    # lead multiplies a command's step-to-step change by T/dt = 10).
    for a in ("x", "x_est"):
        np.testing.assert_allclose(getattr(fast, a), getattr(ref, a), rtol=0, atol=1e-6)
    tau_max = 1e-6 * np.max(np.abs(ref.tau))
    np.testing.assert_allclose(fast.tau, ref.tau, rtol=0, atol=tau_max)
    s = fast.summary()
    assert set(s["estimation_error"]) == {"pos", "vel", "ang", "rate"}
    assert 0.0 < s["estimation_error"]["pos"]["rms"] < 0.05
    assert len(s["saturated_axes"]) == 6


def test_the_filter_gives_the_controller_a_smoother_state_than_raw_sensors() -> None:
    raw = simulate(get_scenario("spiral-path-real", duration=20.0)).summary()
    nav = simulate(
        get_scenario("spiral-path-real", duration=20.0).with_overrides(
            sensor_suite="typical", estimator="ekf"
        )
    ).summary()
    # Its fixes are 1 Hz and its DVL 10 Hz against raw's 100 Hz (the same sigmas), yet the
    # position and attitude it gives the controller are closer to the truth, its velocity
    # about as close (the DVL's 10 Hz samples, barely smoothed: 5.8 against raw's 5.0 mm/s
    # when each estimate is compared with the state it was predicted to), and the command
    # chatters far less.
    ee, raw_ee = nav["estimation_error"], raw["estimation_error"]
    assert ee["pos"]["rms"] < 0.75 * raw_ee["pos"]["rms"]
    assert ee["ang"]["rms"] < 0.5 * raw_ee["ang"]["rms"]
    assert ee["vel"]["rms"] < 1.25 * raw_ee["vel"]["rms"]
    assert sum(nav["tau_variation"]) < 0.5 * sum(raw["tau_variation"])
    assert nav["saturated_fraction"] < 0.5 * raw["saturated_fraction"]


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"estimator": "kalman"}, "estimator must be one of none, ekf"),
        ({"command": "smith"}, "command must be one of plain, lead"),
        ({"filter_q_lin": -1.0}, "filter_q_lin must be between"),
        ({"filter_r_scale": 1e9}, "filter_r_scale must be between"),
        ({"lead_time": -0.1}, "lead_time must be between"),
        ({"feedforward": -0.1}, "feedforward must be between 0 and 1"),
        ({"feedforward": float("nan")}, "feedforward must be between 0 and 1"),
        ({"sensor_suite": "precise"}, "unknown sensors 'precise'"),
    ],
)
def test_bad_navigation_settings_are_one_line_errors(overrides: dict, needle: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ScenarioError) as err:
        get_scenario("station", **overrides)
    assert needle in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[usbl]\nrate = -1.0\n", "usbl_rate must be in (0, 1000] Hz"),
        ("[dvl]\nsigma = 50.0\n", "dvl_sigma must be between 0 and 10"),
        ("[ahrs]\nrate = 0.0\n", "ahrs_rate must be in (0, 1000] Hz"),
        ("[ahrs]\nsigma_rate = -0.1\n", "ahrs_sigma_rate must be between 0 and 10"),
        ("[dvl]\ndropout = 1.0\n", "dvl_dropout must be in [0, 1)"),
        ("[sonar]\nrate = 1.0\n", "unknown sensor table [sonar]"),
        ("[usbl]\nspeed = 1.0\n", "[usbl] has no key 'speed'"),
        ("[usbl\n", "cannot read sensors"),
    ],
)
def test_a_bad_sensors_file_is_one_line(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / f"s{abs(hash(text))}.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_suite(str(f))
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_a_gyro_without_noise_is_a_sigma_of_zero_not_a_sample_rate(tmp_path: Path) -> None:
    # ``ahrs_sigma_rate`` (the gyro's sigma) ends in ``_rate``: it was once checked as a
    # sample rate, and a noiseless gyro was refused.
    f = tmp_path / "gyro.toml"
    f.write_text("[ahrs]\nsigma_rate = 0.0\n")
    suite = load_suite(str(f))
    assert suite.ahrs_sigma_rate == 0.0 and suite.ahrs_rate == TYPICAL.ahrs_rate


def test_the_same_draw_is_made_once_and_handed_out_as_a_new_array() -> None:
    n = 300
    ref = np.column_stack([np.linspace(0.0, 3.0, n + 1), np.zeros(n + 1), np.full(n + 1, 2.0)])
    first = suite_errors(TYPICAL, DT, n, ref, seed=9)
    first[0, 0] = 1e9  # the caller's to change
    again = suite_errors(TYPICAL, DT, n, ref, seed=9)
    assert again[0, 0] != 1e9
    from sim_core.sensors import _draw

    np.testing.assert_array_equal(again, _draw(TYPICAL, DT, n, ref, seed=9))
    other = suite_errors(TYPICAL, DT, n, ref, seed=10)
    assert not np.array_equal(other, again, equal_nan=True)


def test_a_sensors_file_changes_only_what_it_names(tmp_path: Path) -> None:
    f = tmp_path / "slow.toml"
    f.write_text("[usbl]\nrate = 0.5\n")
    suite = load_suite(str(f))
    assert suite.usbl_rate == 0.5 and suite.dvl_rate == TYPICAL.dvl_rate
    assert math.isclose(suite.sigmas()[0], TYPICAL.usbl_sigma_min)


def _along_track(res: Any, t0: float) -> float:
    """Mean of the position error along the reference's velocity after t0 (m; negative: the
    vehicle lags behind)."""
    w = res.t >= t0
    e = res.x[w][:, 0:6:2] - res.z[w][:, 0:6:2]
    v = res.z[w][:, 1:6:2]
    return float(np.mean(np.sum(e * v, axis=1) / np.linalg.norm(v, axis=1)))


def test_the_law_is_given_the_reference_of_the_step_its_estimate_was_predicted_to(
    tmp_path: Path,
) -> None:
    # A suite that reports everything at every step with next to no noise: the filter's
    # estimate predicted over a 0.1 s delay is then the state 10 steps on, and the law must
    # compare it with the reference 10 steps on. Without that look-ahead the vehicle lags
    # v * delay (5 cm on the spiral) further behind than the loop with no delay at all.
    suite = tmp_path / "clean.toml"
    suite.write_text(
        "[usbl]\nrate = 100.0\nsigma_min = 0.0001\nsigma_range = 0.0\nlatency = 0.0\n"
        "dropout = 0.0\n[depth]\nrate = 100.0\nsigma = 0.0001\n[dvl]\nrate = 100.0\n"
        "sigma = 0.0001\ndropout = 0.0\n[ahrs]\nsigma_angle = 0.0001\nsigma_rate = 0.0001\n",
        encoding="utf-8",
    )
    q = [950e6, 1e6, 950e6, 1e6, 120e6, 90e6, 9e6, 1e6, 9e6, 1e6, 40e6, 9e6]
    for i in (0, 2, 4):
        q[i] *= 100.0  # stiff, so that the delay's lag shows beside the law's own
    from sim_core import Gains

    gains = Gains(q=tuple(q), r=(1.0, 1.0, 1.0, 100.0, 100.0, 10.0))
    base = get_scenario("spiral-path-nav").with_overrides(
        sensor_suite=str(suite),
        delay=0.1,
        command="plain",
        thruster_lag=(0.0,) * 6,
        duration=30.0,
    )
    assert base.ahead_steps == 10
    filtered = simulate(base, gains)
    undelayed = simulate(base.with_overrides(sensor_suite=None, estimator="none", delay=0.0), gains)
    speed = float(np.median(np.linalg.norm(filtered.z[:, 1:6:2], axis=1)))
    assert not filtered.diverged and not undelayed.diverged
    gap = abs(_along_track(filtered, 15.0) - _along_track(undelayed, 15.0))
    assert gap < 0.2 * speed * 0.1, (gap, speed)
    # The estimate is compared with the state it was predicted to: next to no error.
    est = filtered.summary()["estimation_error"]
    assert est["pos"]["max"] < 0.1 * speed * 0.1, est


def test_the_ekf_on_raw_sensors_fuses_the_earth_frame_rates_as_they_are() -> None:
    # ``raw`` reports the 12-state's own (Earth-frame) rates with white noise, not a DVL's
    # body-frame velocity: the filter fuses them as they are, so it tracks as the loop
    # without a filter does and its velocity estimate is better than the samples.
    from sim_core.realism import SENSOR_PRESETS

    nav = get_scenario("spiral-path-nav").with_overrides(
        sensor_suite=None, sensor_noise=SENSOR_PRESETS["raw"], duration=30.0
    )
    assert nav.estimator == "ekf"
    filtered = simulate(nav, nav.paper_gains)
    unfiltered = simulate(nav.with_overrides(estimator="none"), nav.paper_gains)
    pos = lambda r: max(r.summary()["max_error"][a] for a in "xyz")  # noqa: E731
    assert not filtered.diverged
    assert pos(filtered) < 1.5 * pos(unfiltered), (pos(filtered), pos(unfiltered))
    vel_sigma = SENSOR_PRESETS["raw"][1]
    assert filtered.summary()["estimation_error"]["vel"]["rms"] < vel_sigma
