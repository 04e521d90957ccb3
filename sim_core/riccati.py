"""The algebraic Riccati equation of the SDRE controller, eq. (19), behind one function.

``P A + A^T P - P B R^-1 B^T P + Q = 0`` with ``A - B R^-1 B^T P`` Hurwitz.

:func:`solve_care` validates its input, calls SciPy's Schur-method solver and checks the
answer (finite, stabilizing, small residual). The fast engine of ``sim_core.engines`` solves
the same equation differently and is checked against this function.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from sim_core.errors import RiccatiError, RiccatiInputError

Array = NDArray[np.float64]

#: Relative residual above which a returned P is not accepted as a solution.
RESIDUAL_TOL = 1e-8

#: Relative tolerance of the symmetry and semidefiniteness checks of Q and R.
_SYM_RTOL = 1e-10


def _validate(A: Array, B: Array, Q: Array, R: Array) -> None:
    """Raise RiccatiInputError unless (A, B, Q, R) is a well-posed CARE."""
    for name, M in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if M.ndim != 2:
            raise RiccatiInputError(f"{name} must be a 2-D matrix, got shape {M.shape}")
        if not np.all(np.isfinite(M)):
            raise RiccatiInputError(f"{name} has non-finite entries")
    n, m = B.shape
    if A.shape != (n, n):
        raise RiccatiInputError(f"A must be square with as many rows as B: {A.shape} vs {B.shape}")
    if Q.shape != (n, n):
        raise RiccatiInputError(f"Q must be {n}x{n}, got {Q.shape}")
    if R.shape != (m, m):
        raise RiccatiInputError(f"R must be {m}x{m}, got {R.shape}")
    for name, M in (("Q", Q), ("R", R)):
        scale = max(float(np.max(np.abs(M))), np.finfo(float).tiny)
        if np.max(np.abs(M - M.T)) > _SYM_RTOL * scale:
            raise RiccatiInputError(f"{name} must be symmetric")
    q_scale = max(float(np.max(np.abs(Q))), np.finfo(float).tiny)
    if np.linalg.eigvalsh(Q)[0] < -_SYM_RTOL * q_scale * Q.shape[0]:
        raise RiccatiInputError("Q must be positive semidefinite (Q >= 0)")
    try:
        np.linalg.cholesky(R)
    except np.linalg.LinAlgError:
        raise RiccatiInputError("R must be positive definite (R > 0)") from None


def care_residual(A: Array, B: Array, Q: Array, R: Array, P: Array) -> float:
    """Relative residual of eq. (19): ||P A + A^T P - P E P + Q|| / (sum of term norms)."""
    E = B @ np.linalg.solve(R, B.T)
    PA = P @ A
    PEP = P @ E @ P
    res = PA + PA.T - PEP + Q
    scale = 2.0 * np.linalg.norm(PA) + np.linalg.norm(PEP) + np.linalg.norm(Q)
    return float(np.linalg.norm(res) / max(scale, np.finfo(float).tiny))


def solve_care(A: Array, B: Array, Q: Array, R: Array) -> Array:
    """Stabilizing solution P of the continuous algebraic Riccati equation (19).

    Parameters
    ----------
    A : (n, n) ndarray
        State matrix A(x).
    B : (n, m) ndarray
        Input matrix B(x).
    Q : (n, n) ndarray
        State weight, symmetric positive semidefinite (V = C^T Q C with C = I).
    R : (m, m) ndarray
        Input weight, symmetric positive definite.

    Returns
    -------
    P : (n, n) ndarray
        Symmetric, with A - B R^-1 B^T P Hurwitz.

    Raises
    ------
    RiccatiInputError
        Shapes, symmetry, finiteness, Q >= 0 or R > 0 violated.
    RiccatiError
        No stabilizing solution (for example (A, B) not stabilizable), or the solver's answer
        fails the residual or stability check.

    References
    ----------
    COB-2021-0395, eq. (19); Laub's Schur method as implemented by SciPy.

    Examples
    --------
    The scalar case x' = a x + b u has P = (a + sqrt(a^2 + b^2 q / r)) r / b^2:

    >>> import numpy as np
    >>> P = solve_care(np.array([[1.0]]), np.array([[2.0]]), np.array([[3.0]]), np.array([[4.0]]))
    >>> bool(abs(P[0, 0] - (1 + np.sqrt(1 + 4 * 3 / 4)) * 4 / 4) < 1e-12)
    True
    """
    A, B, Q, R = (np.asarray(M, dtype=np.float64) for M in (A, B, Q, R))
    _validate(A, B, Q, R)
    try:
        P = np.asarray(sla.solve_continuous_are(A, B, Q, R), dtype=np.float64)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise RiccatiError(f"no stabilizing Riccati solution: {exc}") from None
    if not np.all(np.isfinite(P)):
        raise RiccatiError("no stabilizing Riccati solution: the solver returned non-finite P")
    P = 0.5 * (P + P.T)
    check_solution(A, B, Q, R, P)
    return P


def check_solution(A: Array, B: Array, Q: Array, R: Array, P: Array) -> None:
    """Raise RiccatiError unless P solves eq. (19) and stabilizes the closed loop."""
    closed = A - B @ np.linalg.solve(R, B.T @ P)
    max_re = float(np.max(np.linalg.eigvals(closed).real))
    if not max_re < 0.0:
        raise RiccatiError(
            f"Riccati solution does not stabilize: closed-loop eigenvalue with real part {max_re:g}"
        )
    res = care_residual(A, B, Q, R, P)
    if not res <= RESIDUAL_TOL:
        raise RiccatiError(f"Riccati solution inaccurate: relative residual {res:.3g}")
