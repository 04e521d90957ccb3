"""Simulation engines: ``reference`` (SciPy at every step) and ``fast`` (compiled, warm start).

Both return an :class:`EngineRun`, the raw arrays of one closed-loop run; ``sim_core.simulate``
turns it into a :class:`sim_core.SimulationResult` with metrics. The fast engine's compiled
kernels are imported on first use, so that code which only needs the reference engine does
not pay numba's start-up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

ENGINES = ("fast", "reference")


@dataclass
class EngineRun:
    """One closed-loop run as an engine leaves it, before metrics.

    Attributes
    ----------
    x, tau, tau_cmd : ndarray
        State (n+1, 12), applied and commanded force and moment (n+1, 6) at every step;
        rows after ``last`` are not valid.
    last : int
        Last valid step (n for a run that went to the end; k - 1 when step k failed).
    reason : str or None
        Why the run ended early (divergence, Riccati failure, Euler singularity); None if not.
    elapsed_s : float
        Seconds in the engine's loop.
    stopped : bool
        Stopped at a checkpoint by the caller (pruning), not a divergence.
    stats : dict or None
        The fast engine's solver counters (``FastStats``); None for the reference engine.
    x_est : ndarray or None
        The estimate the controller was given at every step (n+1, 12) (the estimate stage's,
        ``sim_core.estimators``); rows after ``last`` are not valid.
    thrust, thrust_cmd : ndarray or None
        With thrusters (``Scenario.allocation`` not ``box``): each thruster's thrust and the
        allocation's demand of it at every step (n+1, n_thr), N; None on the box.
    """

    x: NDArray[np.float64]
    tau: NDArray[np.float64]
    tau_cmd: NDArray[np.float64]
    last: int
    reason: str | None
    elapsed_s: float
    stopped: bool = False
    stats: dict[str, int] | None = None
    x_est: NDArray[np.float64] | None = None
    thrust: NDArray[np.float64] | None = None
    thrust_cmd: NDArray[np.float64] | None = None
