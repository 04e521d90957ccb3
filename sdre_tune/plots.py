"""PNG figures of a run in the manner of the paper's Figures 3-10.

Positions and angles against the reference, forces and moments with the thruster limits
drawn, and the x-y path for the spiral. matplotlib runs on its Agg backend: no display.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from sim_core.names import FORCES
from sim_core.result import SimulationResult

_POS = (("x", 0), ("y", 2), ("z", 4))
_ANG = (("phi", 6), ("theta", 8), ("psi", 10))


def _states(
    res: SimulationResult, axes: tuple[tuple[str, int], ...], unit: str, path: Path
) -> None:
    fig, ax = plt.subplots(len(axes), 1, figsize=(8, 7), sharex=True)
    for a, (name, col) in zip(ax, axes, strict=True):
        a.plot(res.t, res.z[:, col], "k--", lw=1.2, label="reference")
        a.plot(res.t, res.x[:, col], lw=1.4, label="HROV")
        a.set_ylabel(f"{name} [{unit}]")
        a.grid(alpha=0.3)
    ax[0].legend(loc="best")
    ax[-1].set_xlabel("t [s]")
    fig.suptitle(f"{res.scenario.name}: {'position' if unit == 'm' else 'attitude'}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _efforts(
    res: SimulationResult,
    cols: range,
    names: tuple[str, ...],
    unit: str,
    limits: np.ndarray,
    path: Path,
) -> None:
    fig, ax = plt.subplots(len(cols), 1, figsize=(8, 7), sharex=True)
    for a, col, name in zip(ax, cols, names, strict=True):
        a.plot(res.t, res.tau[:, col], lw=1.2, label="applied")
        if not res.scenario.saturation:
            a.plot(res.t, res.tau_cmd[:, col], lw=0.8, alpha=0.6, label="commanded")
        lim = float(limits[col])
        a.axhline(lim, color="r", ls=":", lw=1.0, label="thruster limit")
        a.axhline(-lim, color="r", ls=":", lw=1.0)
        a.set_ylabel(f"{name} [{unit}]")
        a.grid(alpha=0.3)
    ax[0].legend(loc="best")
    ax[-1].set_xlabel("t [s]")
    kind = "forces" if unit == "N" else "moments"
    fig.suptitle(
        f"{res.scenario.name}: {kind}" + ("" if res.scenario.saturation else " (limits off)")
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _path(res: SimulationResult, path: Path) -> None:
    fig, a = plt.subplots(figsize=(6, 6))
    a.plot(res.z[:, 2], res.z[:, 0], "k--", lw=1.2, label="reference")
    a.plot(res.x[:, 2], res.x[:, 0], lw=1.4, label="HROV")
    a.set_xlabel("y (east) [m]")
    a.set_ylabel("x (north) [m]")
    a.set_aspect("equal", adjustable="datalim")
    a.grid(alpha=0.3)
    a.legend(loc="best")
    a.set_title(f"{res.scenario.name}: x-y path")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_result(res: SimulationResult, out_dir: str | Path, limits: np.ndarray) -> list[Path]:
    """Write the figures of one run into out_dir; returns the files written."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    stem = res.scenario.name
    files = [
        d / f"{stem}_position.png",
        d / f"{stem}_attitude.png",
        d / f"{stem}_forces.png",
        d / f"{stem}_moments.png",
    ]
    _states(res, _POS, "m", files[0])
    _states(res, _ANG, "rad", files[1])
    _efforts(res, range(0, 3), FORCES[:3], "N", limits, files[2])
    _efforts(res, range(3, 6), FORCES[3:], "N m", limits, files[3])
    if res.scenario.path.moving:
        files.append(d / f"{stem}_path.png")
        _path(res, files[-1])
    return files
