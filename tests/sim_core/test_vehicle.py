"""Physics of the vehicle model: invariants over random states and independent values."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sim_core import EulerSingularityError, ParameterFileError, Vehicle, load_params
from sim_core.catalog import get_scenario
from sim_core.simulate import rk4_step
from sim_core.vehicle import (
    PITCH_LIMIT,
    coriolis_matrix,
    euler_rate_matrix,
    euler_rate_matrix_inverse,
    jacobian,
    jacobian_derivative,
    jacobian_inverse,
    restoring_forces,
    rotation_matrix,
    skew,
)
from tests.conftest import random_state

N_DRAWS = 300


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def test_parameters_match_table_3() -> None:
    p = load_params("proteo")
    assert p.m == 142.0 and p.weight == 1391.6 and p.buoyancy == 1424.92
    assert p.mass_diagonal == pytest.approx((592.5, 642.0, 692.0, 220.48, 219.79, 192.83))
    assert p.r_b == (0.0, 0.0, -0.11)
    assert p.tau_max == (250.0, 250.0, 500.0, 104.0, 126.0, 52.0)
    # The default reading makes sway and heave linear damping dissipative ...
    assert p.linear_damping[1] == -135.09 and p.linear_damping[2] == -311.64
    # ... and the paper-literal variant keeps the printed signs, all else inherited.
    lit = load_params("proteo-paper-literal")
    assert lit.linear_damping[1] == 135.09 and lit.linear_damping[2] == 311.64
    same = [
        f.name
        for f in dataclasses.fields(p)
        if f.name
        not in ("linear_damping", "name", "description", "source", "energy_injecting_damping")
    ]
    assert all(getattr(p, k) == getattr(lit, k) for k in same)
    # The printed signs inject energy, so that file has to say it means them.
    assert lit.energy_injecting_damping and not p.energy_injecting_damping


def test_params_object_is_frozen() -> None:
    p = load_params()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.m = 1.0  # type: ignore[misc]
    v = Vehicle(p)
    with pytest.raises(ValueError):
        v.M[0, 0] = 1.0


def test_bad_parameter_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ParameterFileError, match="unknown vehicle parameter set"):
        load_params("no-such-vehicle")
    with pytest.raises(ParameterFileError, match="no such parameter file"):
        load_params(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [")
    with pytest.raises(ParameterFileError, match="not valid TOML"):
        load_params(bad)
    partial = tmp_path / "partial.toml"
    partial.write_text('name = "x"\n[rigid_body]\nm = 1.0\n')
    with pytest.raises(ParameterFileError, match=r"rigid_body\.weight is missing"):
        load_params(partial)


def _proteo_with(tmp_path, **tables: str):  # type: ignore[no-untyped-def]
    """A copy of proteo.toml with lines replaced: key 'table.name' -> new TOML line."""
    import re

    text = (Path(__file__).parents[2] / "sim_core" / "data" / "proteo.toml").read_text()
    for dotted, line in tables.items():
        key = dotted.split(".")[-1]
        text, n = re.subn(rf"^{re.escape(key)} = .*$", line, text, count=1, flags=re.M)
        assert n == 1, dotted
    path = tmp_path / "v.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"rigid_body.m": "m = -142.0"}, "rigid_body.m must be positive"),
        ({"rigid_body.m": "m = nan"}, "rigid_body.m must be finite"),
        ({"rigid_body.m": 'm = "heavy"'}, "rigid_body.m must be a number"),
        ({"added_mass.X_udot": "X_udot = 1000.0"}, "not positive definite: its x entry"),
        ({"linear_damping.Y_v": "Y_v = 135.09"}, "linear_damping.Y_v = 135.09 > 0 injects energy"),
        ({"quadratic_damping.N_rr": "N_rr = 1.0"}, "quadratic_damping.N_rr = 1 > 0"),
        ({"rigid_body.r_g": "r_g = [0.0, 0.0, 0.05]"}, "r_g must be \\[0, 0, 0\\]"),
        (
            {"thrusters.tau_max": "tau_max = [250.0, 250.0]"},
            "thrusters.tau_max must be a list of 6",
        ),
        ({"thrusters.tau_max": "tau_max = [250, 250, 500, 104, 126, -1]"}, "tau_max\\[5\\]"),
        ({"size.width": "width = inf"}, "size.width must be finite"),
        ({"added_mass.N_rdot": "N_rdotx = -162.0"}, "added_mass.N_rdot is missing"),
    ],
)
def test_bad_vehicle_files_name_the_field(tmp_path, change, message) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ParameterFileError, match=message):
        load_params(_proteo_with(tmp_path, **change))


def test_energy_injecting_damping_is_accepted_when_declared(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = _proteo_with(tmp_path, **{"linear_damping.Y_v": "Y_v = 135.09"})
    # First in the file: a top-level key after a table header would belong to the table.
    path.write_text("energy_injecting_damping = true\n" + path.read_text())
    assert load_params(path).linear_damping[1] == 135.09


def test_unknown_top_level_entry_is_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = _proteo_with(tmp_path)
    path.write_text("colour = 'yellow'\n" + path.read_text())
    with pytest.raises(ParameterFileError, match="unknown entry 'colour'"):
        load_params(path)


def test_bluerov2_heavy_is_read_with_its_source() -> None:
    p = load_params("bluerov2-heavy")
    assert p.m == 13.5 and p.inertia == (0.26, 0.23, 0.37)
    assert p.added_mass == (-6.36, -7.12, -18.68, -0.189, -0.135, -0.222)
    assert p.linear_damping == (-13.7, 0.0, -33.0, 0.0, -0.8, 0.0)
    assert p.quadratic_damping == (-141.0, -217.0, -190.0, -1.19, -0.47, -1.5)
    # W = m g and B = rho g V with the source's g = 9.82, rho = 1000, V = 0.0134.
    assert p.weight == pytest.approx(13.5 * 9.82) and p.buoyancy == pytest.approx(
        1000 * 9.82 * 0.0134
    )
    assert "von Benzon" in p.citation and not p.energy_injecting_damping
    # It flies its eight thrusters; tau_max is what they give on each axis alone.
    assert p.thrusters is not None and len(p.thrusters.names) == 8
    assert p.tau_max == p.thrusters.capacity()
    # The box variant: the same hull, and a box a third of each group's single-axis reach
    # with 40.2 N per T200.
    box = load_params("bluerov2-heavy-box")
    assert box.thrusters is None and box.added_mass == p.added_mass and box.m == p.m
    reach = (4 * 0.707 * 40.2, 4 * 0.707 * 40.2, 4 * 40.2, 4 * 0.218 * 40.2, 4 * 0.12 * 40.2)
    assert box.tau_max[:5] == pytest.approx(tuple(r / 3 for r in reach), abs=0.06)
    assert box.tau_max[5] == pytest.approx(4 * 0.1888 * 40.2 / 3, abs=0.06)


def test_rotation_is_orthonormal_with_unit_determinant() -> None:
    rng = _rng(1)
    for _ in range(N_DRAWS):
        J1 = rotation_matrix(rng.uniform(-np.pi, np.pi, 3))
        np.testing.assert_allclose(J1.T @ J1, np.eye(3), atol=1e-13)
        assert np.linalg.det(J1) == pytest.approx(1.0, abs=1e-13)


@pytest.mark.parametrize(
    "theta", [np.pi / 2, -np.pi / 2, np.pi / 2 - 1e-4, 3 * np.pi / 2, PITCH_LIMIT + 1e-6, np.nan]
)
def test_euler_rates_refused_near_singularity(theta: float, vehicle: Vehicle) -> None:
    eta2 = np.array([0.1, theta, 0.2])
    with pytest.raises(EulerSingularityError, match="Euler singularity"):
        euler_rate_matrix(eta2)
    with pytest.raises(EulerSingularityError):
        euler_rate_matrix_inverse(eta2)
    x = np.zeros(12)
    x[8] = theta
    with pytest.raises(EulerSingularityError):
        vehicle.sdc(x)
    with pytest.raises(EulerSingularityError):
        vehicle.derivative(x, np.zeros(6), np.zeros(6))


def test_euler_rates_accepted_inside_limit() -> None:
    J2 = euler_rate_matrix(np.array([0.3, PITCH_LIMIT - 1e-6, -1.0]))
    assert np.all(np.isfinite(J2))


def test_jacobian_inverse_and_derivative() -> None:
    rng = _rng(2)
    for _ in range(100):
        x = random_state(rng)
        eta2 = x[6::2]
        np.testing.assert_allclose(jacobian(eta2) @ jacobian_inverse(eta2), np.eye(6), atol=1e-12)
        # Jdot against a central difference of J along eta2_dot = J2 omega.
        nu = rng.uniform(-1, 1, 6)
        rate = euler_rate_matrix(eta2) @ nu[3:]
        h = 1e-6
        num = (jacobian(eta2 + h * rate) - jacobian(eta2 - h * rate)) / (2 * h)
        np.testing.assert_allclose(jacobian_derivative(eta2, nu), num, atol=1e-6)


def test_coriolis_is_skew_symmetric(vehicle: Vehicle) -> None:
    rng = _rng(3)
    for _ in range(N_DRAWS):
        nu = rng.uniform(-3, 3, 6)
        C = vehicle.C(nu)
        np.testing.assert_allclose(C + C.T, 0.0, atol=1e-12)
        assert abs(nu @ C @ nu) < 1e-9


def test_coriolis_matches_appendix_with_factor_u(vehicle: Vehicle) -> None:
    """The appendix's matrix, with (m - X_udot) u where the print drops the u."""
    m1, m2, m3, i1, i2, i3 = vehicle.params.mass_diagonal
    u, v, w, p, q, r = 0.3, -0.4, 0.5, 0.1, -0.2, 0.25
    appendix = np.array(
        [
            [0, 0, 0, 0, m3 * w, -m2 * v],
            [0, 0, 0, -m3 * w, 0, m1 * u],
            [0, 0, 0, m2 * v, -m1 * u, 0],
            [0, m3 * w, -m2 * v, 0, i3 * r, -i2 * q],
            [-m3 * w, 0, m1 * u, -i3 * r, 0, i1 * p],
            [m2 * v, -m1 * u, 0, i2 * q, -i1 * p, 0],
        ]
    )
    np.testing.assert_allclose(vehicle.C(np.array([u, v, w, p, q, r])), appendix, atol=1e-12)


def test_damping_is_positive_definite(vehicle: Vehicle) -> None:
    rng = _rng(4)
    for _ in range(N_DRAWS):
        D = vehicle.D(rng.uniform(-3, 3, 6))
        assert np.all(np.linalg.eigvalsh(0.5 * (D + D.T)) > 0)


def test_paper_literal_damping_injects_energy_at_low_speed() -> None:
    """Why the default flips the printed signs: -Y_v < 0 at rest in sway."""
    D = Vehicle.load("proteo-paper-literal").D(np.zeros(6))
    assert D[1, 1] < 0 and D[2, 2] < 0


def test_independent_values_from_fossen_gnc() -> None:
    """Golden values of MODEL-NOTES (Fossen's Python Vehicle Simulator, gnc.py)."""
    r_bg = np.array([0.01, 0.02, 0.05])
    H = np.eye(6)
    H[:3, 3:] = skew(r_bg).T
    MRB = H.T @ np.diag([100.0, 100, 100, 10, 12, 14]) @ H
    MA = np.diag([20.0, 40, 60, 2, 3, 4])
    MA[0, 4] = MA[4, 0] = 1.5
    nu = np.array([0.5, -0.2, 0.1, 0.05, -0.03, 0.2])
    eta2 = np.array([0.1, -0.2, 0.7])

    def close(a: np.ndarray, b: list[float]) -> None:
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)

    close(coriolis_matrix(MRB, nu) @ nu, [3.7061, 9.3835, 0.481, -0.471555, 0.140495, 0.016713])
    close(coriolis_matrix(MA, nu) @ nu, [1.42, 1.691, -0.10135, -0.556, -2.0245, -1.973])
    close(rotation_matrix(eta2)[0], [0.7495962650805187, -0.6561690382437338, -0.08687711221967692])
    close(euler_rate_matrix(eta2)[0], [1, -0.02023723543343063, -0.20169732967478565])
    g = restoring_forces(981.0, 990.0, r_bg, np.array([0.0, 0.0, -0.02]), eta2)
    close(
        g,
        [
            1.788023977155551,
            0.8805905550653015,
            8.776532944816344,
            -12.39632407345007,
            -4.111962515390152,
            2.938048565177923,
        ],
    )


def test_restoring_vector_is_gradient_of_potential(vehicle: Vehicle) -> None:
    """d/dt U(eta) = nu^T g(eta2): g is the appendix's vector and U its potential."""
    rng = _rng(5)
    for _ in range(100):
        x = random_state(rng)
        eta, etadot = x[0::2], x[1::2]
        nu = jacobian_inverse(eta[3:]) @ etadot
        h = 1e-6
        dU = (
            vehicle.potential_energy(eta + h * etadot) - vehicle.potential_energy(eta - h * etadot)
        ) / (2 * h)
        assert dU == pytest.approx(nu @ vehicle.g(eta[3:]), rel=1e-6, abs=1e-6)


def _neutral(vehicle: Vehicle, *, z_b: float | None = None) -> Vehicle:
    p = vehicle.params
    r_b = p.r_b if z_b is None else (0.0, 0.0, z_b)
    return Vehicle(dataclasses.replace(p, buoyancy=p.weight, r_b=r_b))


def test_kinetic_energy_never_increases_unforced(vehicle: Vehicle) -> None:
    """tau = 0, Delta_f = 0, weight = buoyancy, no restoring moment: only damping acts."""
    neutral = _neutral(vehicle, z_b=0.0)
    rng = _rng(6)
    zero = np.zeros(6)
    scenario = get_scenario("station")
    for _ in range(N_DRAWS):
        x = random_state(rng)
        nu = jacobian_inverse(x[6::2]) @ x[1::2]
        # Instantaneous rate: dT/dt = nu^T M nu_dot = -nu^T D nu (C is skew, g = 0).
        nudot = neutral.body_acceleration(nu, x[6::2], zero, zero)
        assert nu @ neutral.M @ nudot <= 1e-12
    for _ in range(10):
        x = random_state(rng)
        x[8] = rng.uniform(-0.5, 0.5)
        energies = []
        for k in range(300):
            nu = jacobian_inverse(x[6::2]) @ x[1::2]
            energies.append(neutral.kinetic_energy(nu))
            x = rk4_step(neutral, scenario, 0.01 * k, x, zero, 0.01)
        assert np.all(np.diff(energies) <= 1e-12 * energies[0])
        assert energies[-1] < energies[0]


def test_mechanical_energy_never_increases_with_restoring_moment(vehicle: Vehicle) -> None:
    """With z_b = -0.11 m kept, kinetic plus potential energy is what cannot grow."""
    neutral = _neutral(vehicle)
    rng = _rng(7)
    zero = np.zeros(6)
    scenario = get_scenario("station")
    for _ in range(10):
        x = random_state(rng)
        x[8] = rng.uniform(-0.5, 0.5)
        totals = []
        for k in range(300):
            nu = jacobian_inverse(x[6::2]) @ x[1::2]
            totals.append(neutral.kinetic_energy(nu) + neutral.potential_energy(x[0::2]))
            x = rk4_step(neutral, scenario, 0.01 * k, x, zero, 0.01)
        assert np.all(np.diff(totals) <= 1e-9 * max(abs(totals[0]), 1.0))


def test_sdc_factorization_is_exact(vehicle: Vehicle) -> None:
    """A(x) x + B(x) (tau + d) = f(x, tau, Delta_f) with d = Delta_f - g (eqs. 9, 12)."""
    rng = _rng(8)
    for params in ("proteo", "proteo-paper-literal"):
        v = Vehicle.load(params)
        for _ in range(N_DRAWS):
            x = random_state(rng)
            tau = rng.uniform(-300, 300, 6)
            delta_f = rng.uniform(-30, 30, 6)
            A, B = v.sdc(x)
            d = delta_f - v.g(x[6::2])
            lhs = A @ x + B @ (tau + d)
            rhs = v.derivative(x, tau, delta_f)
            np.testing.assert_allclose(lhs, rhs, rtol=1e-10, atol=1e-10)
