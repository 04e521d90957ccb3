"""Inverse-dynamics least squares (sim_core.identify) recovers a vehicle's parameters from a
noise-free log of its motion under a known wrench, on a vehicle no file describes (the bundled
BlueROV2's parameters scaled by seeded factors), and refuses a bad log in one line. (With
sensor noise it is biased, as errors in the regressors make any least squares: the output-error
refinement of issue #41 is what that needs; not tested here as a result it does not have.)"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim_core.identify import IdentificationError, fit, parameter_values
from sim_core.vehicle import (
    _LINEAR,
    _QUADRATIC,
    Vehicle,
    VehicleParams,
    jacobian_inverse,
    load_params,
)

Array = np.ndarray


def hidden_vehicle(seed: int) -> VehicleParams:
    """The bundled BlueROV2 with its water's parameters each scaled by a factor in [1/2, 2]
    (its rigid body kept: the fit is given it)."""
    p = load_params("bluerov2-heavy-box")
    rng = np.random.default_rng(seed)

    def scaled(v: tuple[float, ...]) -> tuple[float, ...]:
        return tuple(float(x) * float(2.0 ** rng.uniform(-1, 1)) for x in v)

    return dataclasses.replace(
        p,
        added_mass=scaled(p.added_mass),
        linear_damping=scaled(p.linear_damping),
        quadratic_damping=scaled(p.quadratic_damping),
        r_b=(0.0, 0.0, p.r_b[2] * float(2.0 ** rng.uniform(-1, 1))),
        buoyancy=p.weight + (p.buoyancy - p.weight) * float(2.0 ** rng.uniform(-1, 1)),
    )


def excitation_log(
    p: VehicleParams, seconds: float, seed: int, dt: float = 0.01
) -> tuple[Array, Array, Array, Array]:
    """(t, eta, nu, tau) of the vehicle flown open loop under a multisine wrench on every
    axis (12 tones, 0.05-1 Hz, random phases, a quarter of its thrust limits)."""
    veh = Vehicle(p)
    rng = np.random.default_rng(1000 + seed)
    n = round(seconds / dt)
    t = np.arange(n + 1) * dt
    f = np.linspace(0.05, 1.0, 12)
    phase = rng.uniform(0.0, 2 * np.pi, (6, 12))
    amp = 0.25 * np.array(p.tau_max) / np.sqrt(6.0)
    tau = np.einsum(
        "ik,nik->ni", np.ones((6, 12)), np.sin(2 * np.pi * f * t[:, None, None] + phase)
    )
    tau *= amp / np.sqrt(12.0) * np.sqrt(2.0)
    x = np.zeros((n + 1, 12))
    zero = np.zeros(6)
    for k in range(n):

        def d(s: Array, tk: Array = tau[k]) -> Array:
            return np.asarray(veh.derivative(s, tk, zero))

        k1 = d(x[k])
        k2 = d(x[k] + 0.5 * dt * k1)
        k3 = d(x[k] + 0.5 * dt * k2)
        k4 = d(x[k] + dt * k3)
        x[k + 1] = x[k] + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    eta = x[:, 0::2]
    nu = np.array([jacobian_inverse(eta[k, 3:]) @ x[k, 1::2] for k in range(n + 1)])
    return t, eta, nu, tau


@pytest.fixture(scope="module")
def clean() -> tuple[VehicleParams, tuple[Array, Array, Array, Array]]:
    p = hidden_vehicle(7)
    return p, excitation_log(p, 120.0, 7)


def test_a_noise_free_log_gives_the_hidden_vehicle(
    clean: tuple[VehicleParams, tuple[Array, Array, Array, Array]],
) -> None:
    p, (t, eta, nu, tau) = clean
    start = load_params("bluerov2-heavy-box")  # the fit starts from the bundled, wrong, one
    got = fit(t, eta, nu, tau, start)
    truth = parameter_values(p)
    for name, value, se in zip(got.names, got.values, got.std_errors, strict=True):
        scale = max(abs(truth[name]), 1e-3 * max(abs(v) for v in truth.values()))
        assert abs(value - truth[name]) <= 1e-2 * scale, (name, value, truth[name], se)
    assert max(got.nrmse) < 1e-3


def test_parameters_not_fitted_are_kept_as_given(
    clean: tuple[VehicleParams, tuple[Array, Array, Array, Array]],
) -> None:
    p, (t, eta, nu, tau) = clean
    # Given the hidden vehicle's added mass and restoring terms, the damping alone is fitted.
    names = [*_LINEAR, *_QUADRATIC]
    got = fit(t, eta, nu, tau, p, names)
    truth = parameter_values(p)
    assert set(got.names) == set(names) and len(names) == 12
    scale = 1e-3 * max(abs(v) for v in truth.values())
    for name, value in zip(got.names, got.values, strict=True):
        assert abs(value - truth[name]) <= 1e-2 * max(abs(truth[name]), scale), name


def test_bad_logs_are_refused_in_one_line(
    clean: tuple[VehicleParams, tuple[Array, Array, Array, Array]],
) -> None:
    _, (t, eta, nu, tau) = clean
    start = load_params("bluerov2-heavy-box")
    bad_nu = nu.copy()
    bad_nu[40, 2] = np.nan
    back = t.copy()
    back[50] = back[49]
    cases = [
        ((t, eta, bad_nu, tau, start), "NaN"),
        ((back, eta, nu, tau, start), "time must increase"),
        ((t[:20], eta[:20], nu[:20], tau[:20], start), "too short"),
        ((t, eta, nu, tau, start, ["X_u", "Q_zz"]), "unknown parameter(s) Q_zz"),
    ]
    for args, needle in cases:
        with pytest.raises(IdentificationError) as err:
            fit(*args)  # type: ignore[arg-type]
        assert needle in str(err.value) and "\n" not in str(err.value)
