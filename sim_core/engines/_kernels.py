"""Compiled (numba) kernels of the fast engine: the model and the warm-started Riccati solve,
with no allocation per step (the loop's stages are ``_stages``, the loops ``_loop`` and
``_lanes``).

The model here is the same as :mod:`sim_core.vehicle` written out for a diagonal inertia
matrix; ``tests/sim_core/test_fast_engine.py`` checks it against the numpy model entry by
entry, and whole runs against the reference engine.

Riccati: Newton-Kleinman iterations warm-started from the previous step's solution (or its
linear or quadratic extrapolation from the last two or three steps, whichever has the
smallest residual). Each
iteration is one Lyapunov solve by Bartels-Stewart: the Schur form from LAPACK's dgees,
called directly through ``scipy.linalg.cython_lapack``, and the quasi-triangular Sylvester
equation solved here (``sylvester_tt``). The kernel returns to Python for a full
Schur-method solve whenever the warm start loses stability or stops converging.
"""

from __future__ import annotations

import math
from typing import Any

import llvmlite.binding as llvm  # type: ignore[import-untyped]
import numpy as np
from numba import njit, types
from numba.extending import get_cython_function_address
from numpy.typing import NDArray

from sim_core.engines._cache import use_source_keyed_cache

# Before any function here or in the engine's other modules (which import this one first) is
# decorated: numba picks a function's cache folder then.
use_source_keyed_cache()

F = NDArray[np.float64]
I32 = NDArray[np.int32]
I64 = NDArray[np.int64]
U8 = NDArray[np.uint8]

# Kernel exit codes.
DONE = 0
NEED_SOLVE = 1
# 2, 3, 4: the divergence check's codes (``_command``: NONFINITE, BOUND, EULER).
PAUSED = 5  # reached k_stop: the caller may inspect the trajectory and call again

# Layout of the parameter vector ``prm``.
P_MASS = 0  # 6 diagonal entries of M
P_LIN = 6  # 6 linear damping derivatives
P_QUAD = 12  # 6 quadratic damping derivatives
P_W = 18
P_B = 19
P_RG = 20  # 3
P_RB = 23  # 3
P_TAUMAX = 26  # 6
P_COSLIM = 32  # cos of the pitch limit
P_RBM = 33  # 6 diagonal entries of M_RB (the plant in a current splits M = M_RB + M_A)
N_PRM = 39

# Layout of the statistics vector ``stats`` (int64).
S_STEPS = 0  # Riccati solves done in the kernel
S_ACCEPT_GUESS = 1  # warm start accepted without iterating
S_ITERS = 2  # Newton-Kleinman iterations in all
S_MAX_ITERS = 3  # most iterations one step needed
S_EXTRAPOLATED = 4  # steps where the extrapolated guess was the better start
S_SCHUR = 5  # Schur factorizations (dgees) computed
S_CHORD = 6  # chord iterations (reusing a Schur form)
N_STATS = 7

# LAPACK through SciPy's Cython exports, bound by symbol name so that numba can cache the
# compiled kernels (a ctypes function pointer would be a "dynamic global" and forbid it).
llvm.add_symbol(
    "sdre_tune_dgees", get_cython_function_address("scipy.linalg.cython_lapack", "dgees")
)
_u8p = types.CPointer(types.uint8)  # type: ignore[no-untyped-call]
_ip = types.CPointer(types.int32)  # type: ignore[no-untyped-call]
_dp = types.CPointer(types.float64)  # type: ignore[no-untyped-call]
_dgees = types.ExternalFunction(
    "sdre_tune_dgees",
    types.void(_u8p, _u8p, _ip, _ip, _dp, _ip, _ip, _dp, _dp, _dp, _ip, _dp, _ip, _ip, _ip),
)

N = 12
LWORK = 16 * N


class Workspace:
    """Scratch arrays of the kernels, allocated once per run (or once per batch)."""

    def __init__(self) -> None:
        f = np.zeros
        self.mats = f((10, N, N))  # 12x12 scratch matrices, see the M_* indices
        self.cols = f((6, N * N))  # column-major LAPACK buffers, see the C_* indices
        self.vecs = f((16, N))  # 12-vectors, see the V_* indices
        self.m6 = f((10, 6, 6))  # model scratch: J, J^-1, C + D, T, A_eta, B_v, G
        self.m3 = f((5, 3, 3))  # J1, J2, J2^-1, J1dot, J2dot
        self.work = f(LWORK)
        self.ints = np.array([N, LWORK, 0, 0, 1, 0, 0, 0], dtype=np.int32)
        self.chars = np.array([ord("V"), ord("N"), ord("T"), ord("N")], dtype=np.uint8)
        self.piv = np.zeros(N, dtype=np.int64)

    def arrays(self) -> tuple[F, F, F, F, F, F, I32, U8, I64]:
        """The arrays in the order the kernels take them."""
        return (
            self.mats,
            self.cols,
            self.vecs,
            self.m6,
            self.m3,
            self.work,
            self.ints,
            self.chars,
            self.piv,
        )


# Indices into Workspace.mats
M_A, M_E, M_ACL, M_X, M_T1, M_PE, M_R1, M_RES, M_LU, M_PP2 = range(10)
# Indices into Workspace.cols
C_T, C_U, C_C, C_TMP = range(4)
# Indices into Workspace.vecs
V_WR, V_WI, V_G6, V_RHS, V_S, V_V12, V_K1, V_K2, V_K3, V_K4, V_XS, V_NU, V_TMP, V_YM, V_NC = range(
    15
)
# Indices into Workspace.m6
W_J, W_JI, W_CD, W_T, W_AETA, W_BV, W_AETA2, W_BV2, W_G = range(9)


# ----------------------------------------------------------------------------- model


@njit(cache=True)
def jacobians(eta2: F, J1: F, J2: F, J2i: F) -> None:
    """J1 (body to Earth), J2 (body rates to Euler rates) and J2^-1 at eta2."""
    phi, th, psi = eta2[0], eta2[1], eta2[2]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(th), math.sin(th)
    cp, sp = math.cos(psi), math.sin(psi)
    tt = st / ct
    J1[0, 0] = cp * ct
    J1[0, 1] = -sp * cf + cp * st * sf
    J1[0, 2] = sp * sf + cp * cf * st
    J1[1, 0] = sp * ct
    J1[1, 1] = cp * cf + sf * st * sp
    J1[1, 2] = -cp * sf + st * sp * cf
    J1[2, 0] = -st
    J1[2, 1] = ct * sf
    J1[2, 2] = ct * cf
    J2[0, 0] = 1.0
    J2[0, 1] = sf * tt
    J2[0, 2] = cf * tt
    J2[1, 0] = 0.0
    J2[1, 1] = cf
    J2[1, 2] = -sf
    J2[2, 0] = 0.0
    J2[2, 1] = sf / ct
    J2[2, 2] = cf / ct
    J2i[0, 0] = 1.0
    J2i[0, 1] = 0.0
    J2i[0, 2] = -st
    J2i[1, 0] = 0.0
    J2i[1, 1] = cf
    J2i[1, 2] = ct * sf
    J2i[2, 0] = 0.0
    J2i[2, 1] = -sf
    J2i[2, 2] = ct * cf


@njit(cache=True)
def jdot_blocks(eta2: F, omega: F, J1: F, J2: F, J1d: F, J2d: F) -> None:
    """J1dot = J1 S(omega) and J2dot = dJ2/dphi phidot + dJ2/dtheta thetadot."""
    wx, wy, wz = omega[0], omega[1], omega[2]
    for i in range(3):
        a0, a1, a2 = J1[i, 0], J1[i, 1], J1[i, 2]
        # (J1 S(w))[i, :] with S(w) = [[0,-wz,wy],[wz,0,-wx],[-wy,wx,0]]
        J1d[i, 0] = a1 * wz - a2 * wy
        J1d[i, 1] = -a0 * wz + a2 * wx
        J1d[i, 2] = a0 * wy - a1 * wx
    phid = J2[0, 0] * wx + J2[0, 1] * wy + J2[0, 2] * wz
    thd = J2[1, 1] * wy + J2[1, 2] * wz
    phi, th = eta2[0], eta2[1]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(th), math.sin(th)
    tt = st / ct
    sec2 = 1.0 / (ct * ct)
    J2d[0, 0] = 0.0
    J2d[0, 1] = cf * tt * phid + sf * sec2 * thd
    J2d[0, 2] = -sf * tt * phid + cf * sec2 * thd
    J2d[1, 0] = 0.0
    J2d[1, 1] = -sf * phid
    J2d[1, 2] = -cf * phid
    J2d[2, 0] = 0.0
    J2d[2, 1] = cf / ct * phid + sf * st * sec2 * thd
    J2d[2, 2] = -sf / ct * phid + cf * st * sec2 * thd


@njit(cache=True)
def restoring(eta2: F, prm: F, g: F) -> None:
    """g(eta2) of the appendix (Fossen's gvect), into g (6,)."""
    th, phi = eta2[1], eta2[0]
    st, ct = math.sin(th), math.cos(th)
    sf, cf = math.sin(phi), math.cos(phi)
    W, B = prm[P_W], prm[P_B]
    xg, yg, zg = prm[P_RG], prm[P_RG + 1], prm[P_RG + 2]
    xb, yb, zb = prm[P_RB], prm[P_RB + 1], prm[P_RB + 2]
    g[0] = (W - B) * st
    g[1] = -(W - B) * ct * sf
    g[2] = -(W - B) * ct * cf
    g[3] = -(yg * W - yb * B) * ct * cf + (zg * W - zb * B) * ct * sf
    g[4] = (zg * W - zb * B) * st + (xg * W - xb * B) * ct * cf
    g[5] = -(xg * W - xb * B) * ct * sf - (yg * W - yb * B) * st


@njit(cache=True)
def coriolis_damping(nu: F, prm: F, CD: F) -> None:
    """C(nu) + D(nu) for a diagonal M (the appendix's matrices), into CD (6, 6)."""
    m1, m2, m3 = prm[P_MASS], prm[P_MASS + 1], prm[P_MASS + 2]
    i1, i2, i3 = prm[P_MASS + 3], prm[P_MASS + 4], prm[P_MASS + 5]
    u, v, w, p, q, r = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    for i in range(6):
        for j in range(6):
            CD[i, j] = 0.0
    CD[0, 4] = m3 * w
    CD[0, 5] = -m2 * v
    CD[1, 3] = -m3 * w
    CD[1, 5] = m1 * u
    CD[2, 3] = m2 * v
    CD[2, 4] = -m1 * u
    CD[3, 1] = m3 * w
    CD[3, 2] = -m2 * v
    CD[3, 4] = i3 * r
    CD[3, 5] = -i2 * q
    CD[4, 0] = -m3 * w
    CD[4, 2] = m1 * u
    CD[4, 3] = -i3 * r
    CD[4, 5] = i1 * p
    CD[5, 0] = m2 * v
    CD[5, 1] = -m1 * u
    CD[5, 3] = i2 * q
    CD[5, 4] = -i1 * p
    for i in range(6):
        CD[i, i] -= prm[P_LIN + i] + prm[P_QUAD + i] * abs(nu[i])


@njit(cache=True)
def model(x: F, prm: F, Aeta: F, Bv: F, nu: F, m6: F, m3: F) -> None:
    """SDC blocks at x: A_eta = -J M^-1 (C + D) J^-1 + Jdot J^-1 and B_v = J M^-1 (6x6).

    Also leaves nu = J^-1 eta_dot in ``nu``. The caller has checked the pitch.
    """
    eta2 = x[6::2]
    J1, J2, J2i, J1d, J2d = m3[0], m3[1], m3[2], m3[3], m3[4]
    J, Ji, CD, T = m6[W_J], m6[W_JI], m6[W_CD], m6[W_T]
    jacobians(eta2, J1, J2, J2i)
    for i in range(6):
        for j in range(6):
            J[i, j] = 0.0
            Ji[i, j] = 0.0
    for i in range(3):
        for j in range(3):
            J[i, j] = J1[i, j]
            J[3 + i, 3 + j] = J2[i, j]
            Ji[i, j] = J1[j, i]
            Ji[3 + i, 3 + j] = J2i[i, j]
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += Ji[i, j] * x[2 * j + 1]
        nu[i] = s
    jdot_blocks(eta2, nu[3:], J1, J2, J1d, J2d)
    coriolis_damping(nu, prm, CD)
    for i in range(6):
        for j in range(6):
            Bv[i, j] = J[i, j] / prm[P_MASS + j]
    # A_eta = (-B_v (C + D) + Jdot) J^-1
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(6):
                s -= Bv[i, k] * CD[k, j]
            T[i, j] = s
    for i in range(3):
        for j in range(3):
            T[i, j] += J1d[i, j]
            T[3 + i, 3 + j] += J2d[i, j]
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += T[i, k] * Ji[k, j]
            Aeta[i, j] = s


@njit(cache=True)
def derivative(x: F, tau: F, df: F, prm: F, xdot: F, g6: F, nu: F, m6: F, m3: F) -> None:
    """Plant derivative: A(x) x + B(x) (tau + Delta_f - g), the exact SDC form of eq. (9)."""
    Aeta, Bv = m6[W_AETA2], m6[W_BV2]
    model(x, prm, Aeta, Bv, nu, m6, m3)
    restoring(x[6::2], prm, g6)
    for i in range(6):
        xdot[2 * i] = x[2 * i + 1]
        s = 0.0
        for j in range(6):
            s += Aeta[i, j] * x[2 * j + 1] + Bv[i, j] * (tau[j] + df[j] - g6[j])
        xdot[2 * i + 1] = s


@njit(cache=True, inline="always")
def _coriolis_force(mass: F, o: int, nu: F, out: F) -> None:
    """C(nu) nu for the diagonal inertia mass[o:o+6] (the appendix's C), into out (6,)."""
    m1, m2, m3 = mass[o], mass[o + 1], mass[o + 2]
    i1, i2, i3 = mass[o + 3], mass[o + 4], mass[o + 5]
    u, v, w, p, q, r = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    out[0] = m3 * w * q - m2 * v * r
    out[1] = -m3 * w * p + m1 * u * r
    out[2] = m2 * v * p - m1 * u * q
    out[3] = (m3 - m2) * v * w + (i3 - i2) * q * r
    out[4] = (m1 - m3) * u * w + (i1 - i3) * p * r
    out[5] = (m2 - m1) * u * v + (i2 - i1) * p * q


@njit(cache=True)
def derivative_current(
    x: F, tau: F, df: F, prm: F, cur: F, xdot: F, g6: F, nu: F, nc: F, m6: F, m3: F
) -> None:
    """Plant derivative in a constant Earth-frame current (``sim_core.realism``, Fossen
    2011 sec. 10.3): rigid-body terms on nu, hydrodynamic terms on nu_r = nu - nu_c."""
    eta2 = x[6::2]
    J1, J2, J2i, J1d, J2d = m3[0], m3[1], m3[2], m3[3], m3[4]
    jacobians(eta2, J1, J2, J2i)
    rows = m6[W_T]  # scratch rows: 0 nu_r, 1 C_RB(nu) nu, 2 C_A(nu_r) nu_r, 3 nu_dot
    nur, frb, fa, nud = rows[0], rows[1], rows[2], rows[3]
    for i in range(3):
        s = 0.0
        sc = 0.0
        sa = 0.0
        for j in range(3):
            s += J1[j, i] * x[2 * j + 1]  # nu1 = J1^T eta1_dot
            sc += J1[j, i] * cur[j]  # nu_c = J1^T V_c
            sa += J2i[i, j] * x[7 + 2 * j]  # nu2 = J2^-1 eta2_dot
        nu[i] = s
        nc[i] = sc
        nu[3 + i] = sa
    for i in range(6):
        nur[i] = nu[i] - (nc[i] if i < 3 else 0.0)
    _coriolis_force(prm, P_RBM, nu, frb)
    for i in range(6):
        nud[i] = prm[P_MASS + i] - prm[P_RBM + i]  # M_A diagonal
    for i in range(6):
        rows[4, i] = nud[i]
    _coriolis_force(rows[4], 0, nur, fa)
    restoring(eta2, prm, g6)
    p, q, r = nu[3], nu[4], nu[5]
    # nu_c_dot = -omega x nu_c
    ncd0 = -(q * nc[2] - r * nc[1])
    ncd1 = -(r * nc[0] - p * nc[2])
    ncd2 = -(p * nc[1] - q * nc[0])
    for i in range(6):
        damp = (prm[P_LIN + i] + prm[P_QUAD + i] * abs(nur[i])) * nur[i]  # -D(nu_r) nu_r
        rhs = tau[i] + df[i] - g6[i] - frb[i] - fa[i] + damp
        if i == 0:
            rhs += rows[4, 0] * ncd0
        elif i == 1:
            rhs += rows[4, 1] * ncd1
        elif i == 2:
            rhs += rows[4, 2] * ncd2
        nud[i] = rhs / prm[P_MASS + i]
    jdot_blocks(eta2, nu[3:], J1, J2, J1d, J2d)
    for i in range(3):
        s1 = 0.0
        s2 = 0.0
        for j in range(3):
            s1 += J1[i, j] * nud[j] + J1d[i, j] * nu[j]
            s2 += J2[i, j] * nud[3 + j] + J2d[i, j] * nu[3 + j]
        xdot[2 * i] = x[2 * i + 1]
        xdot[2 * i + 1] = s1
        xdot[6 + 2 * i] = x[7 + 2 * i]
        xdot[7 + 2 * i] = s2


# ----------------------------------------------------------------------------- algebra


@njit(cache=True, inline="always")
def _matmul(A: F, B: F, C: F) -> None:
    """C = A @ B for square arrays."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            C[i, j] = 0.0
        for k in range(n):
            a = A[i, k]
            if a != 0.0:
                for j in range(n):
                    C[i, j] += a * B[k, j]


@njit(cache=True)
def residual(P: F, Aeta: F, G: F, qd: F, RES: F, PA: F, PE: F) -> float:
    """CARE residual RES = P A + A^T P - P E P + Q; returns it relative to the terms' norms.

    The same measure as ``sim_core.riccati.care_residual``, computed from the structure of
    the SDC form: with positions at even and rates at odd indices, A has the identity from
    each rate to its position and A_eta among the rates, and E = B R^-1 B^T is G among the
    rates only. That cuts the three 12x12 products to a third of their cost.
    """
    n = 12
    for r in range(n):
        for j in range(6):
            s_pa = P[r, 2 * j]
            s_pe = 0.0
            for m in range(6):
                prv = P[r, 2 * m + 1]
                s_pa += prv * Aeta[m, j]
                s_pe += prv * G[m, j]
            PA[r, 2 * j] = 0.0
            PA[r, 2 * j + 1] = s_pa
            PE[r, 2 * j] = 0.0
            PE[r, 2 * j + 1] = s_pe
    npa = 0.0
    res = 0.0
    npep = 0.0
    nq = 0.0
    for r in range(n):
        for c in range(n):
            pep = 0.0
            for m in range(6):
                pep += PE[r, 2 * m + 1] * P[2 * m + 1, c]
            q = qd[r] if r == c else 0.0
            v = PA[r, c] + PA[c, r] - pep + q
            RES[r, c] = v
            res += v * v
            npa += PA[r, c] * PA[r, c]
            npep += pep * pep
            nq += q * q
    scale = 2.0 * math.sqrt(npa) + math.sqrt(npep) + math.sqrt(nq)
    return math.sqrt(res) / max(scale, 1e-300)


@njit(cache=True)
def schur(Acl: F, Tf: F, Uf: F, wr: F, wi: F, work: F, ints: I32, chars: U8) -> float:
    """Real Schur form Acl = U T U^T into column-major Tf, Uf; returns max Re(eig(Acl)).

    Returns +inf when LAPACK reports a failure.
    """
    n = Acl.shape[0]
    for j in range(n):
        for i in range(n):
            Tf[i + j * n] = Acl[i, j]
    _dgees(  # type: ignore[call-overload]
        chars[0:].ctypes,
        chars[1:].ctypes,
        ints[5:].ctypes,
        ints[0:].ctypes,
        Tf.ctypes,
        ints[0:].ctypes,
        ints[2:].ctypes,
        wr.ctypes,
        wi.ctypes,
        Uf.ctypes,
        ints[0:].ctypes,
        work.ctypes,
        ints[1:].ctypes,
        ints[6:].ctypes,
        ints[3:].ctypes,
    )
    if ints[3] != 0:
        return np.inf
    max_re = -np.inf
    for i in range(n):
        max_re = max(max_re, wr[i])
    return max_re


@njit(cache=True)
def sylvester_tt(Tf: F, Cf: F, S: F) -> bool:
    """Solve T^T Y + Y T = C in place (Cf becomes Y) for quasi-triangular T and symmetric C.

    T is dgees's real Schur form (column-major, 1x1 and 2x2 diagonal blocks). This is Bartels
    and Stewart's block recursion written out, because LAPACK's dtrsyl spends most of its
    time in per-block overhead and overflow scaling at this size (6 of the 8.6 us of a whole
    Lyapunov solve at n = 12). The closed loop is stable, so no block system is near singular
    and no scaling is needed. Only blocks on and above the diagonal are solved; C's symmetry
    gives the rest. ``S`` (20 entries) is scratch. False if a block system is singular.
    """
    n = 12
    r0 = 0
    while r0 < n:
        p = 2 if r0 + 1 < n and Tf[r0 + 1 + r0 * n] != 0.0 else 1
        c0 = r0
        while c0 < n:
            q = 2 if c0 + 1 < n and Tf[c0 + 1 + c0 * n] != 0.0 else 1
            m = p * q
            # The block's right-hand side: C minus the terms of the blocks already solved
            # (those above it in its column of T^T Y, those left of it in its row of Y T).
            for a in range(p):
                ra = r0 + a
                for b in range(q):
                    cb = c0 + b
                    s = Cf[ra + cb * n]
                    for k in range(r0):
                        s -= Tf[k + ra * n] * Cf[k + cb * n]
                    for k in range(c0):
                        s -= Cf[ra + k * n] * Tf[k + cb * n]
                    S[16 + a + p * b] = s
            # The m x m system T_kk^T Y_kl + Y_kl T_ll = rhs, row-major in S[0:16].
            for a in range(p):
                for b in range(q):
                    u = a + p * b
                    for v in range(m):
                        S[4 * u + v] = 0.0
                    for a2 in range(p):
                        S[4 * u + a2 + p * b] += Tf[r0 + a2 + (r0 + a) * n]
                    for b2 in range(q):
                        S[4 * u + a + p * b2] += Tf[c0 + b2 + (c0 + b) * n]
            for k in range(m):  # Gaussian elimination with partial pivoting
                big = abs(S[4 * k + k])
                pv = k
                for r in range(k + 1, m):
                    if abs(S[4 * r + k]) > big:
                        big = abs(S[4 * r + k])
                        pv = r
                if big == 0.0:
                    return False
                if pv != k:
                    for v in range(m):
                        S[4 * k + v], S[4 * pv + v] = S[4 * pv + v], S[4 * k + v]
                    S[16 + k], S[16 + pv] = S[16 + pv], S[16 + k]
                for r in range(k + 1, m):
                    f = S[4 * r + k] / S[4 * k + k]
                    if f != 0.0:
                        for v in range(k + 1, m):
                            S[4 * r + v] -= f * S[4 * k + v]
                        S[16 + r] -= f * S[16 + k]
            for k in range(m - 1, -1, -1):
                s = S[16 + k]
                for v in range(k + 1, m):
                    s -= S[4 * k + v] * S[16 + v]
                S[16 + k] = s / S[4 * k + k]
            for a in range(p):
                for b in range(q):
                    y = S[16 + a + p * b]
                    Cf[r0 + a + (c0 + b) * n] = y
                    Cf[c0 + b + (r0 + a) * n] = y
            c0 += q
        r0 += p
    return True


@njit(cache=True)
def lyap_solve(Tf: F, Uf: F, W: F, X: F, Cf: F, Sf: F) -> bool:
    """Solve Acl^T X + X Acl = -W given Acl's Schur form (Bartels-Stewart); False on failure."""
    n = W.shape[0]
    # Uf holds U column-major, so Uf[j * n : j * n + n] is U's column j: every loop below
    # runs along contiguous memory. W and C are symmetric: half of C is computed.
    # C = -U^T W U (X as scratch: X^T = U^T W, as W = W^T)
    for j in range(n):
        for i in range(n):
            s = 0.0
            for k in range(n):
                s += W[i, k] * Uf[k + j * n]
            X[j, i] = s
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for k in range(n):
                s += Uf[k + i * n] * X[j, k]
            Cf[i + j * n] = -s
            Cf[j + i * n] = -s
    # T^T Y + Y T = C (Sf is scratch until the back-transformation)
    if not sylvester_tt(Tf, Cf, Sf):
        return False
    # X = U Y U^T, as Z = U Y (row-major in Sf) and then X = Z U^T, both as sums of outer
    # products so that the inner loops run along rows of Z, Y and X and columns of U.
    for i in range(n * n):
        Sf[i] = 0.0
    for k in range(n):
        for i in range(n):
            u = Uf[i + k * n]
            for j in range(n):
                Sf[i * n + j] += u * Cf[j + k * n]  # Y = Y^T: column k of Y is its row k
    for i in range(n):
        for j in range(i, n):
            X[i, j] = 0.0
        for k in range(n):
            z = Sf[i * n + k]
            for j in range(i, n):
                X[i, j] += z * Uf[j + k * n]
        for j in range(i + 1, n):
            X[j, i] = X[i, j]
    return True


@njit(cache=True)
def lu_solve(M: F, b: F, LU: F, piv: I64, out: F) -> bool:
    """Solve M out = b by LU with partial pivoting (M is not modified); False if singular."""
    n = M.shape[0]
    for i in range(n):
        for j in range(n):
            LU[i, j] = M[i, j]
        out[i] = b[i]
    for k in range(n):
        p = k
        big = abs(LU[k, k])
        for i in range(k + 1, n):
            if abs(LU[i, k]) > big:
                big = abs(LU[i, k])
                p = i
        piv[k] = p
        if p != k:
            for j in range(n):
                LU[k, j], LU[p, j] = LU[p, j], LU[k, j]
            out[k], out[p] = out[p], out[k]
        d = LU[k, k]
        if d == 0.0:
            return False
        for i in range(k + 1, n):
            f = LU[i, k] / d
            if f != 0.0:
                for j in range(k + 1, n):
                    LU[i, j] -= f * LU[k, j]
                out[i] -= f * out[k]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for j in range(i + 1, n):
            s -= LU[i, j] * out[j]
        out[i] = s / LU[i, i]
    return True


#: A simplified-Newton (chord) step must shrink the residual at least this much to be kept
#: on; otherwise the chord is paused for CHORD_PAUSE steps and full Newton steps are used.
#: (Within a step, a chord too slow to reach the tolerance in the iterations left also gives
#: way to Newton.) Chosen by measurement once the Lyapunov solve became cheap (sylvester_tt):
#: on the 60 s spiral-path with typical sensor noise, (0.05, 25) took 241 ms, (0.15, 5) 216,
#: (0.1, 5) 208; the ideal loop 92, 87 and 80 ms.
CHORD_RHO = 0.1
CHORD_PAUSE = 5


@njit(cache=True, inline="always")
def _warm_start(
    P: F,
    P_prev: F,
    P_prev2: F,
    hist: int,
    Aeta: F,
    G: F,
    qd: F,
    extrapolate: bool,
    stats: I64,
    mats: F,
) -> float:
    """The start of a step's solve: P, or its linear or quadratic extrapolation from the last
    ``hist`` (0-2) solutions, whichever has the smallest residual (its residual matrix in
    ``mats[M_RES]``); the history shifts by one. Returns that start's relative residual."""
    n = 12
    RES, PA, PE = mats[M_RES], mats[M_PE], mats[M_R1]
    Acl, X, Pe = mats[M_ACL], mats[M_X], mats[M_T1]
    best = 0
    r0 = residual(P, Aeta, G, qd, RES, PA, PE)
    if extrapolate:
        for order in range(1, hist + 1):
            for i in range(n):
                for j in range(n):
                    if order == 1:
                        Pe[i, j] = 2.0 * P[i, j] - P_prev[i, j]
                    else:
                        Pe[i, j] = 3.0 * (P[i, j] - P_prev[i, j]) + P_prev2[i, j]
            r1 = residual(Pe, Aeta, G, qd, X, PA, PE)
            if r1 < r0:
                best = order
                r0 = r1
                for i in range(n):
                    for j in range(n):
                        RES[i, j] = X[i, j]
                        Acl[i, j] = Pe[i, j]  # Acl is free until the iterations
    for i in range(n):
        for j in range(n):
            P_prev2[i, j] = P_prev[i, j]
            P_prev[i, j] = P[i, j]
            if best > 0:
                P[i, j] = Acl[i, j]
    if best > 0:
        stats[S_EXTRAPOLATED] += 1
    stats[S_STEPS] += 1
    return r0


@njit(cache=True)
def riccati_step(
    P: F,
    P_prev: F,
    P_prev2: F,
    hist: int,
    system: tuple[F, F, F, F],
    qd: F,
    solver: Any,
    have_schur: bool,
    cstate: F,
    stats: I64,
    ws: Any,
) -> int:
    """Warm-started solve of eq. (19) at ``system`` (A, E, A_eta, G), updating P in place,
    from ``_warm_start``'s start (``solver``: a ``SolverRec``, ``ws`` a ``WorkRec``). Returns
    0 when the step must be handed back for a full solve; otherwise 1 if a Schur form of a
    recent closed loop is kept in ``ws.cols`` (for the next step's chord), else 2.

    Each iteration solves the Newton correction (A - E P)^T D + D (A - E P) = -RES(P).
    A full Newton-Kleinman iteration factors the current closed loop (dgees); a chord
    iteration reuses the last factorization, which is cheap while the closed loop moves
    slowly. ``cstate[0]`` counts the steps the chord stays paused after it contracted badly.
    """
    n = 12
    A, E, Aeta, G = system
    tol, max_iter, chord = solver.tol, solver.max_iter, solver.chord
    mats, cols, vecs = ws.mats, ws.cols, ws.vecs
    RES, PA, PE = mats[M_RES], mats[M_PE], mats[M_R1]
    Acl, X = mats[M_ACL], mats[M_X]
    Tf, Uf, Cf, Sf = cols[C_T], cols[C_U], cols[C_C], cols[C_TMP]
    r0 = _warm_start(P, P_prev, P_prev2, hist, Aeta, G, qd, solver.extrapolate, stats, mats)
    if cstate[0] > 0:
        cstate[0] -= 1
    if r0 <= tol:
        stats[S_ACCEPT_GUESS] += 1
        return 1 if have_schur else 2
    it = 0
    ok = False
    res = r0
    schur_ok = have_schur
    fresh = False  # a Schur form of this step's own closed loop is in hand
    newton_only = False  # the chord cannot reach the tolerance in the iterations left
    while it < max_iter:
        it += 1
        # A form factored earlier in this step is always worth a chord (the iterate moved
        # little since); one from an earlier step only while the chord is not paused.
        use_chord = chord and schur_ok and not newton_only and (fresh or cstate[0] <= 0)
        if not use_chord:
            _matmul(E, P, Acl)
            for i in range(n):
                for j in range(n):
                    Acl[i, j] = A[i, j] - Acl[i, j]
            max_re = schur(Acl, Tf, Uf, vecs[V_WR], vecs[V_WI], ws.work, ws.ints, ws.chars)
            if not max_re < 0.0:
                schur_ok = False
                break  # the iterate does not stabilize: hand back
            schur_ok = True
            fresh = True
            stats[S_SCHUR] += 1
        if not lyap_solve(Tf, Uf, RES, X, Cf, Sf):
            schur_ok = False
            break
        for i in range(n):
            for j in range(n):
                P[i, j] += X[i, j]
        res_new = residual(P, Aeta, G, qd, RES, PA, PE)
        if use_chord:
            stats[S_CHORD] += 1
            # At this rate, would the chord reach the tolerance in the iterations left? If
            # not, full Newton steps finish the solve (else a slow chord ends in a fallback).
            if res_new > 0.0 and res > 0.0 and res_new < res:
                rate = res_new / res
                if res_new * rate ** (max_iter - it) > tol:
                    newton_only = True
            if res_new > CHORD_RHO * res:
                if fresh:
                    fresh = False  # this step's form too: factor the current iterate next
                else:
                    cstate[0] = CHORD_PAUSE
                if res_new > res:  # the stale form made it worse: undo
                    for i in range(n):
                        for j in range(n):
                            P[i, j] -= X[i, j]
                    res_new = residual(P, Aeta, G, qd, RES, PA, PE)
        elif res_new > 0.5 * res and res_new > tol:
            res = res_new
            break  # even a true Newton step stalls: hand back
        res = res_new
        if res <= tol:
            ok = True
            break
    stats[S_ITERS] += it
    if it > stats[S_MAX_ITERS]:
        stats[S_MAX_ITERS] = it
    if not ok:
        for i in range(n):
            for j in range(n):
                P[i, j] = P_prev[i, j]
        return 0
    return 1 if schur_ok else 2
