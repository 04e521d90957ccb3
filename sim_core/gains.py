"""Diagonal SDRE weights Q (12 entries) and R (6 entries), and the gains file format.

A gains file is YAML with ``Q:`` (the 12 diagonal entries, in the order of the state
``[x, xdot, y, ydot, z, zdot, phi, phidot, theta, thetadot, psi, psidot]``) and ``R:`` (the
6 entries, in the order of ``tau = [X, Y, Z, K, M, N]``). Other keys (provenance, metrics)
are allowed and ignored, so the tuner's export is read back by ``simulate --gains``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from sim_core.errors import GainsError
from sim_core.files import parse_yaml, read_text
from sim_core.names import FORCES, STATES

#: PyYAML's dumper in C (libyaml) where it was built with it, else its Python one.
_DUMPER: Any = getattr(yaml, "CSafeDumper", yaml.SafeDumper)

N_Q = 12
N_R = 6

#: Names of the Q entries (state order of eq. 10) and of the R entries (tau order).
Q_NAMES = STATES
R_NAMES = FORCES


def _as_weights(label: str, values: Any, n: int) -> tuple[float, ...]:
    if isinstance(values, str | bytes) or not isinstance(values, Sequence | np.ndarray):
        raise GainsError(f"{label} must be a list of {n} numbers, got {type(values).__name__}")
    if len(values) != n:
        raise GainsError(f"{label} must have {n} diagonal entries, got {len(values)}")
    out = []
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
            raise GainsError(f"{label}[{i}] is not a number: {v!r}")
        f = float(v)
        if not math.isfinite(f):
            raise GainsError(f"{label}[{i}] must be finite, got {f}")
        if f <= 0.0:
            raise GainsError(f"{label}[{i}] must be positive, got {f:g}")
        out.append(f)
    return tuple(out)


@dataclass(frozen=True)
class Gains:
    """Diagonal weights of the SDRE cost (13): Q = diag(q) > 0, R = diag(r) > 0.

    Examples
    --------
    The paper's station-keeping gains, Q = 100 diag(10, 1, ...), R = 0.1 I:

    >>> g = Gains.scaled(100, [10, 1] * 6, 0.1, [1] * 6)
    >>> g.q[:2], g.r[0], g.Q.shape
    ((1000.0, 100.0), 0.1, (12, 12))
    >>> Gains.from_mapping(yaml.safe_load(dump_gains(g))) == g
    True
    """

    q: tuple[float, ...]
    r: tuple[float, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", _as_weights("Q", self.q, N_Q))
        object.__setattr__(self, "r", _as_weights("R", self.r, N_R))

    @property
    def Q(self) -> NDArray[np.float64]:
        """Q as a (12, 12) diagonal matrix."""
        return np.diag(np.array(self.q))

    @property
    def R(self) -> NDArray[np.float64]:
        """R as a (6, 6) diagonal matrix."""
        return np.diag(np.array(self.r))

    @classmethod
    def scaled(
        cls, q_scale: float, q: Sequence[float], r_scale: float, r: Sequence[float]
    ) -> Gains:
        """Weights written the paper's way, e.g. Q = 1e6 diag(...), R = 100 diag(...)."""
        return cls(tuple(q_scale * v for v in q), tuple(r_scale * v for v in r))

    def to_dict(self) -> dict[str, list[float]]:
        """The gains-file mapping: ``{"Q": [...12], "R": [...6]}``."""
        return {"Q": list(self.q), "R": list(self.r)}

    @classmethod
    def from_mapping(cls, doc: Any, source: str = "gains") -> Gains:
        """Read Q and R from a parsed gains document; other keys are ignored."""
        if not isinstance(doc, Mapping):
            raise GainsError(f"{source}: expected a mapping with keys Q and R")
        missing = [k for k in ("Q", "R") if k not in doc]
        if missing:
            raise GainsError(f"{source}: missing key {' and '.join(missing)}")
        try:
            return cls(doc["Q"], doc["R"])
        except GainsError as exc:
            raise GainsError(f"{source}: {exc}") from None


def load_gains(path: str | Path) -> Gains:
    """Read a gains YAML file; raises GainsError with a one-line message on any problem."""
    p = Path(path)
    doc = parse_yaml(read_text(p, "gains", GainsError), str(p), GainsError)
    return Gains.from_mapping(doc, str(p))


def dump_gains(gains: Gains, extra: Mapping[str, Any] | None = None) -> str:
    """Serialize gains (and optional provenance keys) to the gains-file YAML text."""
    doc: dict[str, Any] = gains.to_dict()
    if extra:
        doc.update({k: v for k, v in extra.items() if k not in ("Q", "R")})
    # libyaml's emitter when PyYAML has it: the same text (checked on an export of 1.5 kB)
    # in a fifth of the time, which was most of the API's export request.
    return yaml.dump(doc, Dumper=_DUMPER, sort_keys=False, default_flow_style=None)
