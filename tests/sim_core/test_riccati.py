"""The Riccati solver: analytic truth, residual and stability, and its input checks."""

from __future__ import annotations

import numpy as np
import pytest

from sim_core import PAPER_GAINS, RiccatiError, RiccatiInputError, Vehicle, solve_care
from sim_core.riccati import care_residual
from tests.conftest import random_state


@pytest.mark.parametrize(
    ("a", "b", "q", "r"),
    [(1.0, 2.0, 3.0, 4.0), (-0.5, 0.1, 1e6, 1e-2), (0.0, 1.0, 1.0, 1.0), (3.0, -1.5, 0.0, 2.0)],
)
def test_scalar_case_has_closed_form(a: float, b: float, q: float, r: float) -> None:
    # 2 a p - p^2 b^2 / r + q = 0, stabilizing root: p = r (a + sqrt(a^2 + b^2 q / r)) / b^2.
    P = solve_care(np.array([[a]]), np.array([[b]]), np.array([[q]]), np.array([[r]]))
    expected = r * (a + np.sqrt(a * a + b * b * q / r)) / (b * b)
    assert P[0, 0] == pytest.approx(expected, rel=1e-10)
    assert a - b * b / r * P[0, 0] < 0


@pytest.mark.parametrize("name", ["station", "station-dist", "spiral"])
def test_residual_and_hurwitz_on_random_states(name: str, vehicle: Vehicle) -> None:
    gains = PAPER_GAINS[name]
    rng = np.random.default_rng(11)
    for _ in range(40):
        A, B = vehicle.sdc(random_state(rng))
        P = solve_care(A, B, gains.Q, gains.R)
        np.testing.assert_array_equal(P, P.T)
        assert care_residual(A, B, gains.Q, gains.R, P) < 1e-9
        closed = A - B @ np.linalg.solve(gains.R, B.T @ P)
        assert np.max(np.linalg.eigvals(closed).real) < 0
        assert np.min(np.linalg.eigvalsh(P)) > 0


def test_unstabilizable_pair_raises_riccati_error() -> None:
    A = np.diag([1.0, -1.0])  # the unstable mode is not reached by B
    B = np.array([[0.0], [1.0]])
    with pytest.raises(RiccatiError):
        solve_care(A, B, np.eye(2), np.eye(1))


def test_riccati_error_is_not_an_input_error() -> None:
    assert not issubclass(RiccatiError, ValueError)
    assert issubclass(RiccatiInputError, ValueError)


@pytest.mark.parametrize(
    ("A", "B", "Q", "R", "message"),
    [
        (np.eye(2), np.ones((3, 1)), np.eye(2), np.eye(1), "square"),
        (np.eye(2), np.ones((2, 1)), np.eye(3), np.eye(1), "Q must be 2x2"),
        (np.eye(2), np.ones((2, 1)), np.eye(2), np.eye(2), "R must be 1x1"),
        (np.eye(2), np.ones(2), np.eye(2), np.eye(1), "2-D"),
        (np.eye(2), np.ones((2, 1)), np.array([[1.0, 0.5], [0.0, 1.0]]), np.eye(1), "symmetric"),
        (np.eye(2), np.ones((2, 1)), -np.eye(2), np.eye(1), "semidefinite"),
        (np.eye(2), np.ones((2, 1)), np.eye(2), np.zeros((1, 1)), "positive definite"),
        (np.eye(2), np.ones((2, 1)), np.eye(2), -np.eye(1), "positive definite"),
        (np.array([[np.nan, 0], [0, 1]]), np.ones((2, 1)), np.eye(2), np.eye(1), "non-finite"),
        (np.eye(2), np.ones((2, 1)), np.diag([np.inf, 1.0]), np.eye(1), "non-finite"),
    ],
)
def test_invalid_input_is_refused(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, message: str
) -> None:
    with pytest.raises(RiccatiInputError, match=message):
        solve_care(A, B, Q, R)
