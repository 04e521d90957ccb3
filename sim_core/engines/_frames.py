"""Frame changes of the sensors (compiled; the sense stage, the navigation filters and the
reference engine's sensing call the same functions)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from sim_core.engines._cache import use_source_keyed_cache

# Before the first decoration here: this module may be imported before _kernels (a filter's).
use_source_keyed_cache()

F = NDArray[np.float64]


@njit(cache=True)
def rotation(phi: float, theta: float, psi: float, R: F) -> None:
    """R(phi, theta, psi) (3, 3): body to Earth, ZYX Euler angles (Fossen's J1)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    R[0, 0] = cp * ct
    R[0, 1] = cp * st * sf - sp * cf
    R[0, 2] = cp * st * cf + sp * sf
    R[1, 0] = sp * ct
    R[1, 1] = sp * st * sf + cp * cf
    R[1, 2] = sp * st * cf - cp * sf
    R[2, 0] = -st
    R[2, 1] = ct * sf
    R[2, 2] = ct * cf


@njit(cache=True)
def body_velocity(x: F, out: F) -> None:
    """R^T (xdot, ydot, zdot) of the 12-state ``x`` into ``out`` (3,): what a body-mounted
    DVL measures."""
    R = np.empty((3, 3))
    rotation(x[6], x[8], x[10], R)
    for m in range(3):
        out[m] = R[0, m] * x[1] + R[1, m] * x[3] + R[2, m] * x[5]


@njit(cache=True)
def earth_velocity(phi: float, theta: float, psi: float, vb: F, out: F) -> None:
    """R vb into ``out`` (3,): a body-frame velocity in the Earth frame."""
    R = np.empty((3, 3))
    rotation(phi, theta, psi, R)
    for i in range(3):
        out[i] = R[i, 0] * vb[0] + R[i, 1] * vb[1] + R[i, 2] * vb[2]
