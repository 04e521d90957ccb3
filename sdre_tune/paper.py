"""The paper's published results (Tables 1 and 2 of COB-2021-0395), for comparison."""

from __future__ import annotations

from typing import Final

#: Maximum steady-state errors of Table 1 (station keeping), m and rad, keyed by scenario.
#: The table prints "0" for every axis without Delta_f.
TABLE_1: Final[dict[str, dict[str, float]]] = {
    "station": {"x": 0.0, "y": 0.0, "z": 0.0, "phi": 0.0, "theta": 0.0, "psi": 0.0},
    "station-dist": {"x": 0.02, "y": 0.02, "z": 0.03, "phi": 0.02, "theta": 0.02, "psi": 0.02},
}

#: Maximum errors of Table 2 (spiral trajectory tracking).
TABLE_2: Final[dict[str, dict[str, float]]] = {
    "spiral": {"x": 0.11, "y": 0.11, "z": 0.09, "phi": 0.07, "theta": 0.0, "psi": 0.09},
    "spiral-dist": {"x": 0.11, "y": 0.11, "z": 0.09, "phi": 0.07, "theta": 0.05, "psi": 0.07},
}

#: The percentages the tables print beside the position errors.
TABLE_PCT: Final[dict[str, dict[str, float]]] = {
    "station": {"x": 0.0, "y": 0.0, "z": 0.0},
    "station-dist": {"x": 2.0, "y": 2.0, "z": 4.0},
    "spiral": {"x": 10.0, "y": 13.0, "z": 13.0},
    "spiral-dist": {"x": 10.0, "y": 13.0, "z": 13.0},
}
