"""The typed result of one closed-loop run, and its .npz and .csv forms."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim_core.gains import Q_NAMES, Gains
from sim_core.metrics import Metrics
from sim_core.names import FORCES
from sim_core.scenarios import Scenario

Array = NDArray[np.float64]

_TAU_NAMES = FORCES


@dataclass(frozen=True)
class SimulationResult:
    """Trajectory and metrics of one run.

    Attributes
    ----------
    scenario : Scenario
    gains : Gains
    t : (N+1,) ndarray
        Sample times, s. A diverged run stops at the last finite sample.
    x : (N+1, 12) ndarray
        State (eq. 10 ordering).
    z : (N+1, 12) ndarray
        Reference state.
    tau : (N+1, 6) ndarray
        Applied (saturated if enabled) control, held over [t_k, t_k+1).
    tau_cmd : (N+1, 6) ndarray
        The command sent before saturation: the SDRE law's, with its lead when the loop's
        command leads the thrusters' lag (``Scenario.command``).
    metrics : Metrics
    diverged : bool
    reason : str or None
        Why the run diverged (non-finite state, Riccati failure, Euler singularity, error
        past the bound), else None.
    t_diverged : float or None
        Time at which divergence was detected.
    elapsed_s : float
        Wall-clock time of the simulation loop, s.
    engine : str
        Engine that produced the run ("reference" or "fast").
    engine_stats : dict or None
        The fast engine's Riccati statistics (warm starts, iterations, fall-backs).
    stopped : bool
        The caller stopped the run at a checkpoint (pruning); the trajectory is partial.
    x_est : ndarray or None
        (n+1, 12) The estimate the controller was given at each step (the estimate stage's:
        ``sim_core.estimators``).
    thrust, thrust_cmd : ndarray or None
        (n+1, n_thr) With thrusters (``Scenario.allocation`` not ``box``): each thruster's
        thrust and the allocation's demand of it at each step, N; None on the box.
    """

    scenario: Scenario
    gains: Gains
    t: Array
    x: Array
    z: Array
    tau: Array
    tau_cmd: Array
    metrics: Metrics
    diverged: bool
    reason: str | None
    t_diverged: float | None
    elapsed_s: float
    engine: str
    engine_stats: dict[str, int] | None = None
    stopped: bool = False
    x_est: Array | None = None
    thrust: Array | None = None
    thrust_cmd: Array | None = None

    def summary(self) -> dict[str, Any]:
        """The JSON object of ``sdre-tune simulate --json``."""
        m = self.metrics.to_dict()
        return {
            "scenario": self.scenario.name,
            "engine": self.engine,
            "vehicle": self.scenario.vehicle_name,
            "duration": self.scenario.duration,
            "saturation": self.scenario.saturation,
            "disturbance": self.scenario.disturbance,
            "max_error": m["max_error"],
            "max_error_pct": m["max_error_pct"],
            "window": m["window"],
            "iae": m["iae"],
            "iae_position": m["iae_position"],
            "peak_tau": m["peak_tau"],
            "energy": m["energy"],
            "saturated_fraction": m["saturated_fraction"],
            "saturation_counts": m["saturation_counts"],
            "thrusters": m["thrusters"],
            "tau_variation": m["tau_variation"],
            "tau_applied_variation": m["tau_applied_variation"],
            "saturated_axes": m["saturated_axes"],
            "estimation_error": m["estimation_error"],
            "loop": self.scenario.loop_summary(),
            "diverged": self.diverged,
            "stopped": self.stopped,
            "reason": self.reason,
            "t_diverged": self.t_diverged,
            "elapsed_s": self.elapsed_s,
            "engine_stats": self.engine_stats,
            "Q": list(self.gains.q),
            "R": list(self.gains.r),
        }

    def save_npz(self, path: str | Path) -> Path:
        """Save arrays and the summary (as JSON text) to a compressed .npz file."""
        p = Path(path)
        np.savez_compressed(
            p,
            t=self.t,
            x=self.x,
            z=self.z,
            tau=self.tau,
            tau_cmd=self.tau_cmd,
            summary=np.array(json.dumps(self.summary())),
        )
        return p if p.suffix == ".npz" else p.with_name(p.name + ".npz")

    def save_csv(self, path: str | Path) -> Path:
        """Save one row per sample: t, the 12 states, the 12 references and tau (6)."""
        p = Path(path)
        header = (
            ["t"]
            + list(Q_NAMES)
            + [f"{n}_ref" for n in Q_NAMES]
            + [f"tau_{n}" for n in _TAU_NAMES]
            + [f"tau_cmd_{n}" for n in _TAU_NAMES]
        )
        data = np.column_stack((self.t, self.x, self.z, self.tau, self.tau_cmd))
        with p.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows([f"{v:.10g}" for v in row] for row in data)
        return p

    def save(self, path: str | Path) -> Path:
        """Save by suffix: .csv for CSV, anything else as .npz."""
        p = Path(path)
        return self.save_csv(p) if p.suffix.lower() == ".csv" else self.save_npz(p)
