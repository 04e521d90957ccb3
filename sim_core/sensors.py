"""Sensors at their own rates, latencies and frames: the sense stage of a real vehicle's loop.

A suite is four sensors, each reporting part of the state when a sample arrives:

- a USBL position fix (x, y, z in the Earth frame): rate about 1 Hz, sigma growing with the
  slant range from the transceiver, a latency, dropouts;
- a depth sensor (z): its rate and sigma;
- a DVL (velocity in the body frame, R(phi, theta, psi)^T (xdot, ydot, zdot)): its rate, sigma,
  latency and dropouts;
- an AHRS: the attitude and the Euler-angle rates at its rate.

Everything that does not depend on the true state is drawn before the run, from the
scenario's noise seed, as an (n + 1, 12) array over the 12-state's entries (the layout of
``realism.measurement_errors``): the noise of each sample, and NaN where no sample arrives at
that step (off its rate, or dropped). The sense stage (``engines._stages.sense``, and
:func:`measured` for the reference engine) adds it to the true state ``latency`` steps old
(rotated into the body frame for the DVL), so both engines see the same samples. A fix's
sigma follows the slant range of the reference (the vehicle keeps within centimetres of it),
so it can be drawn up front too.

``typical`` is a suite such a vehicle carries (sources in :data:`TYPICAL`); a TOML file gives
another (``[usbl] rate = 0.5`` ...; every key optional, the rest typical's).
"""

from __future__ import annotations

import functools
import math
import tomllib
from collections import OrderedDict
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim_core.errors import ScenarioError

Array = NDArray[np.float64]

#: The 12-state's entries each sensor reports (x = [x, xdot, y, ydot, z, zdot, phi, phidot,
#: theta, thetadot, psi, psidot]). The DVL's three entries hold body-frame velocities.
POS, VEL, ANG, RATE = (0, 2, 4), (1, 3, 5), (6, 8, 10), (7, 9, 11)


@dataclass(frozen=True)
class SensorSuite:
    """Rates (Hz), sigmas, latencies (s) and dropout probabilities of the four sensors."""

    usbl_rate: float = 1.0
    #: One-sigma error of a fix: a fraction of the slant range, never below ``usbl_sigma_min``.
    usbl_sigma_range: float = 0.001
    usbl_sigma_min: float = 0.02
    usbl_latency: float = 0.2
    usbl_dropout: float = 0.05
    #: Where the transceiver is (NED, m): 20 m above the start, like a vessel's pole.
    usbl_origin: tuple[float, float, float] = (0.0, 0.0, -20.0)
    depth_rate: float = 10.0
    depth_sigma: float = 0.005
    dvl_rate: float = 10.0
    dvl_sigma: float = 0.005
    dvl_latency: float = 0.0
    dvl_dropout: float = 0.02
    ahrs_rate: float = 100.0
    ahrs_sigma_angle: float = math.radians(0.2)
    ahrs_sigma_rate: float = math.radians(0.05)

    def check(self, where: str = "sensors") -> None:
        """Refuse a suite a loop cannot fly (one line, naming the field)."""
        for f in fields(self):
            v = getattr(self, f.name)
            vals = v if isinstance(v, tuple) else (v,)
            if not all(isinstance(x, int | float) and math.isfinite(x) for x in vals):
                raise ScenarioError(f"{where}: {f.name} must be finite, got {v!r}")
            # ``ahrs_sigma_rate`` is a sigma (of the gyro's rates), not a sample rate.
            if f.name.endswith("_rate") and "sigma" not in f.name and not 0.0 < v <= 1000.0:
                raise ScenarioError(f"{where}: {f.name} must be in (0, 1000] Hz, got {v:g}")
            if ("sigma" in f.name or "latency" in f.name) and not 0.0 <= v <= 10.0:
                raise ScenarioError(f"{where}: {f.name} must be between 0 and 10, got {v:g}")
            if f.name.endswith("dropout") and not 0.0 <= v < 1.0:
                raise ScenarioError(f"{where}: {f.name} must be in [0, 1), got {v:g}")

    def sigmas(self) -> Array:
        """Each entry's one-sigma measurement noise (the USBL's at its floor), (12,): what
        the navigation filter is told of the sensors."""
        r = np.zeros(12)
        r[list(POS)] = self.usbl_sigma_min
        r[4] = min(self.usbl_sigma_min, self.depth_sigma)  # z: the depth sensor's, at best
        r[list(VEL)] = self.dvl_sigma
        r[list(ANG)] = self.ahrs_sigma_angle
        r[list(RATE)] = self.ahrs_sigma_rate
        return r

    def latency_steps(self, dt: float) -> NDArray[np.int64]:
        """Each entry's latency in control steps, (12,)."""
        lat = np.zeros(12, dtype=np.int64)
        lat[[0, 2]] = round(self.usbl_latency / dt)
        lat[list(VEL)] = round(self.dvl_latency / dt)
        return lat


#: A suite such a vehicle carries; where each figure comes from:
#: - USBL: 0.1 % of the slant range (Drms; "How accurate is USBL?", vivu.tv), floor 2 cm;
#:   1 Hz fixes, 0.2 s latency (two-way travel and processing) and 5 % dropouts are our
#:   assumptions for a small vessel-mounted system.
#: - depth: TE MS5837-30BA (Blue Robotics' Bar30), 2 mm resolution; 5 mm sigma with its
#:   noise, read at 10 Hz (our assumption).
#: - DVL: Water Linked DVL A50, 4-26 Hz pings (10 Hz at 0.3-3 m altitude, its range mode 1),
#:   +-0.1 cm/s long-term accuracy (waterlinked.github.io/docs/dvl/dvl-a50,
#:   docs.waterlinked.com/dvl/range-mode); 0.5 cm/s single-ping scatter and 2 % dropouts are
#:   our assumptions.
#: - AHRS: Xsens MTi (user manual MT0100P sec. 4.2: 0.2 deg repeatability) at 100 Hz, gyro
#:   noise density 0.007 deg/s/sqrt(Hz) (MTi-1), 0.05 deg/s at 100 Hz.
TYPICAL = SensorSuite()

#: Suites by name (``sensors: typical``); ``raw`` is not a suite but today's white noise on
#: the 12-state at every step (``realism.SENSOR_PRESETS``).
SUITES: dict[str, SensorSuite] = {"typical": TYPICAL}


@functools.lru_cache(maxsize=32)
def load_suite(name_or_path: str) -> SensorSuite:
    """A suite by name (``typical``) or from a TOML file (``[usbl] rate``, ``[dvl] sigma``...).

    Raises
    ------
    ScenarioError
        Unknown name, unreadable file, unknown key or a value out of bounds (one line).
    """
    if name_or_path in SUITES:
        return SUITES[name_or_path]
    p = Path(name_or_path)
    if p.suffix != ".toml":
        known = ", ".join(["raw", *SUITES])
        raise ScenarioError(f"unknown sensors {name_or_path!r} (known: {known}, or FILE.toml)")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"{p}: no such sensors file") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"{p}: cannot read sensors ({type(exc).__name__})") from None
    return suite_from_mapping(doc, str(p))


def suite_from_mapping(doc: Any, where: str) -> SensorSuite:
    """A suite from ``{usbl: {rate: ...}, dvl: {...}, ...}`` on top of ``typical``."""
    names = {f.name for f in fields(SensorSuite)}
    if not isinstance(doc, dict):
        raise ScenarioError(f"{where}: a sensors file is a table of [usbl], [depth], [dvl], [ahrs]")
    changes: dict[str, Any] = {}
    for sensor, table in doc.items():
        if sensor not in ("usbl", "depth", "dvl", "ahrs") or not isinstance(table, dict):
            raise ScenarioError(f"{where}: unknown sensor table [{sensor}]")
        for key, value in table.items():
            name = f"{sensor}_{key}"
            if name not in names:
                raise ScenarioError(f"{where}: [{sensor}] has no key {key!r}")
            changes[name] = tuple(value) if isinstance(value, list) else value
    suite = replace(TYPICAL, **changes)
    suite.check(where)
    return suite


def _arrivals(rate: float, dt: float, n: int, dropout: float, rng: np.random.Generator) -> Any:
    """The steps (of n + 1) at which a sensor's sample arrives: step 0, then one per period
    (the nearest step), each dropped with probability ``dropout`` (never the first)."""
    period = max(1, round(1.0 / (rate * dt)))
    steps = np.zeros(n + 1, dtype=bool)
    steps[::period] = True
    drop = rng.random(n + 1) < dropout
    drop[0] = False
    return steps & ~drop


#: The draws made last, by their inputs: a robust study flies the same K conditions (the same
#: suite, seed and reference) with every candidate, and drawing them again was 3 % of a
#: robust trial's time on ``spiral-path-nav`` (2.9 ms a condition, profiled).
_DRAWN: OrderedDict[tuple[Any, ...], Array] = OrderedDict()
_DRAWN_MAX = 64


def suite_errors(suite: SensorSuite, dt: float, n: int, ref_pos: Array, seed: int) -> Array:
    """The suite's noise of each step, NaN where no sample arrives, (n + 1, 12): a new array
    the caller may change.

    ``ref_pos`` (n + 1, 3): the reference's positions, for the fix's slant range. Drawn in a
    fixed order from ``default_rng(seed)``: the normals (one per entry and step), then each
    sensor's dropouts, so the same seed gives the same samples on both engines.
    """
    ref = np.ascontiguousarray(ref_pos, dtype=np.float64)
    key = (suite, float(dt), int(n), int(seed), ref.shape, ref.tobytes())
    hit = _DRAWN.get(key)
    if hit is None:
        hit = _draw(suite, dt, n, ref, seed)
        _DRAWN[key] = hit
        if len(_DRAWN) > _DRAWN_MAX:
            _DRAWN.popitem(last=False)
    else:
        _DRAWN.move_to_end(key)
    return hit.copy()


def _draw(suite: SensorSuite, dt: float, n: int, ref_pos: Array, seed: int) -> Array:
    """``suite_errors``' draw itself."""
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((n + 1, 12))
    out = np.full((n + 1, 12), np.nan)
    usbl = _arrivals(suite.usbl_rate, dt, n, suite.usbl_dropout, rng)
    depth = _arrivals(suite.depth_rate, dt, n, 0.0, rng)
    dvl = _arrivals(suite.dvl_rate, dt, n, suite.dvl_dropout, rng)
    ahrs = _arrivals(suite.ahrs_rate, dt, n, 0.0, rng)
    slant = np.linalg.norm(ref_pos - np.asarray(suite.usbl_origin), axis=1)
    sig = np.maximum(suite.usbl_sigma_min, suite.usbl_sigma_range * slant)
    for i in (0, 2):
        out[usbl, i] = sig[usbl] * w[usbl, i]
    # z: the depth sensor's (the fix's z is worse, and the filter gets the better one).
    out[depth, 4] = suite.depth_sigma * w[depth, 4]
    for i in VEL:
        out[dvl, i] = suite.dvl_sigma * w[dvl, i]
    for i in ANG:
        out[ahrs, i] = suite.ahrs_sigma_angle * w[ahrs, i]
    for i in RATE:
        out[ahrs, i] = suite.ahrs_sigma_rate * w[ahrs, i]
    return out


def measured(x: Array, k: int, meas: Array, lat: NDArray[np.int64], body: bool) -> Array:
    """What the suite reports at step k (reference engine; the compiled loops' is
    ``engines._stages.sense``): each entry of the state ``lat`` steps old plus its noise
    (NaN: nothing arrived), the DVL's in the body frame."""
    from sim_core.engines._frames import body_velocity  # compiled (numba) on first use

    y = np.empty(12)
    for i in range(12):
        y[i] = x[max(k - lat[i], 0), i] + meas[k, i]
    if body:
        v = np.empty(3)
        body_velocity(np.ascontiguousarray(x[max(k - lat[1], 0)]), v)
        for j, i in enumerate(VEL):
            y[i] = v[j] + meas[k, i]
    return y
