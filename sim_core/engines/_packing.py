"""The controller's model packed in the layout the compiled kernels read (the fast engine's
loops, and a navigation filter that predicts with the model)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sim_core.engines import _kernels as K  # noqa: N812  (K for kernels, as in the math)
from sim_core.vehicle import PITCH_LIMIT, Vehicle


def vehicle_vector(vehicle: Vehicle) -> NDArray[np.float64]:
    """Pack the model parameters in the layout the kernels read."""
    p = vehicle.params
    prm = np.zeros(K.N_PRM)
    prm[K.P_MASS : K.P_MASS + 6] = p.mass_diagonal
    prm[K.P_LIN : K.P_LIN + 6] = p.linear_damping
    prm[K.P_QUAD : K.P_QUAD + 6] = p.quadratic_damping
    prm[K.P_W] = p.weight
    prm[K.P_B] = p.buoyancy
    prm[K.P_RG : K.P_RG + 3] = p.r_g
    prm[K.P_RB : K.P_RB + 3] = p.r_b
    prm[K.P_TAUMAX : K.P_TAUMAX + 6] = p.tau_max
    prm[K.P_COSLIM] = math.cos(PITCH_LIMIT)
    prm[K.P_RBM : K.P_RBM + 6] = (p.m, p.m, p.m, *p.inertia)
    return prm
