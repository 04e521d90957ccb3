"""Mission files: a reference trajectory and everything else a scenario holds, as YAML.

A mission names its reference (``sim_core.references``: setpoint, helix, lawnmower, samples),
the heading law, the start, the horizon and window, the thruster limits, the disturbance,
the realistic loop and the baseline gains (the part the paper's gains play for its
scenarios: trial 0 of a study, the objective's normalization, "x times better"). Without
baseline gains the baseline comes from Bryson's rule (:func:`bryson_gains`). The paper's
scenarios are bundled mission files (``sim_core/data/missions``) read by this same code.

The schema, with every key and its default, is in ``docs/reference/missions.md``. Every problem is a
:class:`~sim_core.errors.ScenarioError` whose one-line message names the file and the key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from sim_core import realism, sensors
from sim_core.errors import GainsError, ScenarioError
from sim_core.files import parse_yaml, read_text
from sim_core.gains import Gains
from sim_core.loop_settings import LOOP, LOOP_SETTINGS
from sim_core.references import (
    KINDS,
    Helix,
    Lawnmower,
    Reference,
    Setpoint,
    Waypoint,
    parse_samples_csv,
)
from sim_core.scenarios import Scenario
from sim_core.vehicle import VehicleParams, bundled_parameter_sets, load_params

#: Keys a mission may hold; anything else is a typo and refused.
MISSION_KEYS = {
    "name",
    "description",
    "vehicle",
    "reference",
    "heading",
    "yaw_deg",
    "start",
    "duration",
    "dt",
    "window",
    "saturation",
    "disturbance",
    "disturbance_known",
    "divergence_bound",
    "loop",
    "baseline",
}
#: A mission's ``loop:`` keys: the loop settings (``sim_core.loop_settings``).
LOOP_KEYS = {s.name for s in LOOP_SETTINGS}
#: Bryson's rule defaults: the largest acceptable error of each state group.
BRYSON_DEFAULTS = {"position": 0.1, "velocity": 0.2, "angle_deg": 10.0, "rate_deg": 10.0}
MAX_MISSION_BYTES = 4 * 1024 * 1024


def _as_number(v: Any) -> float | None:
    """A finite number, or None. Text such as "1e6" counts: PyYAML reads YAML 1.1, whose
    floats need a dot and a signed exponent ("1.0e+6"), so 1e6 in a file arrives as text."""
    if isinstance(v, str):
        try:
            v = float(v)
        except ValueError:
            return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return None
    return float(v)


class _Reader:
    """Typed access to one mapping of a mission document, with messages that name the key."""

    def __init__(self, doc: Any, where: str, allowed: set[str] | None = None) -> None:
        if not isinstance(doc, Mapping):
            raise ScenarioError(f"{where}: expected a mapping, got {type(doc).__name__}")
        if allowed is not None:
            unknown = sorted(set(map(str, doc)) - allowed)
            if unknown:
                raise ScenarioError(f"{where}: unknown key {unknown[0]!r}")
        self.doc, self.where = doc, where

    def has(self, key: str) -> bool:
        return key in self.doc and self.doc[key] is not None

    def number(self, key: str, default: float | None = None) -> float:
        if not self.has(key):
            if default is None:
                raise ScenarioError(f"{self.where}: {key} is missing")
            return default
        v = _as_number(self.doc[key])
        if v is None:
            raise ScenarioError(
                f"{self.where}: {key} must be a finite number, got {self.doc[key]!r}"
            )
        return v

    def integer(self, key: str, default: int | None = None) -> int:
        if not self.has(key):
            if default is None:
                raise ScenarioError(f"{self.where}: {key} is missing")
            return default
        v = self.doc[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise ScenarioError(f"{self.where}: {key} must be an integer, got {v!r}")
        return v

    def numbers(
        self, key: str, n: int, default: tuple[float, ...] | None = None
    ) -> tuple[float, ...]:
        if not self.has(key):
            if default is None:
                raise ScenarioError(f"{self.where}: {key} is missing")
            return default
        v = self.doc[key]
        if not isinstance(v, list | tuple) or len(v) != n:
            raise ScenarioError(f"{self.where}: {key} must be a list of {n} numbers, got {v!r}")
        out = [_as_number(x) for x in v]
        if any(x is None for x in out):
            raise ScenarioError(f"{self.where}: {key} must hold finite numbers, got {v!r}")
        return tuple(x for x in out if x is not None)

    def flag(self, key: str, default: bool) -> bool:
        if not self.has(key):
            return default
        v = self.doc[key]
        if not isinstance(v, bool):
            raise ScenarioError(f"{self.where}: {key} must be true or false, got {v!r}")
        return v

    def choice(self, key: str, options: tuple[str, ...], default: str) -> str:
        if not self.has(key):
            return default
        v = self.doc[key]
        if v not in options:
            raise ScenarioError(
                f"{self.where}: {key} must be one of {', '.join(options)}, got {v!r}"
            )
        return str(v)

    def text(self, key: str, default: str | None = None) -> str:
        if not self.has(key):
            if default is None:
                raise ScenarioError(f"{self.where}: {key} is missing")
            return default
        v = self.doc[key]
        if not isinstance(v, str):
            raise ScenarioError(f"{self.where}: {key} must be text, got {v!r}")
        return v


def _reference(doc: Any, where: str, base_dir: Path | None) -> Reference:
    try:
        return _read_reference(doc, where, base_dir)
    except ScenarioError as exc:
        # The reference classes check themselves and do not know the file: say which.
        if str(exc).startswith(where):
            raise
        raise ScenarioError(f"{where}: reference: {exc}") from None


def _read_reference(doc: Any, where: str, base_dir: Path | None) -> Reference:
    head = _Reader(doc, f"{where}: reference")
    kind = head.text("kind")
    if kind == "spiral":
        kind = "helix"
    if kind not in KINDS:
        raise ScenarioError(
            f"{where}: reference: unknown kind {kind!r} (known: {', '.join(KINDS)}, spiral)"
        )
    w = f"{where}: reference ({kind})"
    if kind == "setpoint":
        return _read_setpoint(doc, w)
    if kind == "helix":
        return _read_helix(doc, w)
    if kind == "lawnmower":
        return _read_lawnmower(doc, w)
    return _read_samples(doc, w, base_dir)


def _read_setpoint(doc: Any, w: str) -> Setpoint:
    r = _Reader(doc, w, {"kind", "waypoints"})
    raw = r.doc.get("waypoints")
    if not isinstance(raw, list) or not raw:
        raise ScenarioError(f"{w}: waypoints must be a non-empty list")
    wps: list[Waypoint] = []
    for i, item in enumerate(raw):
        wr = _Reader(
            item, f"{w}: waypoint {i + 1}", {"position", "time", "speed", "dwell", "yaw_deg"}
        )
        x, y, z = wr.numbers("position", 3)
        pos = (x, y, z)
        if wr.has("time") and wr.has("speed"):
            raise ScenarioError(f"{wr.where}: give time or speed, not both")
        if i == 0:
            if wr.has("speed"):
                raise ScenarioError(f"{wr.where}: the first waypoint takes a time, not a speed")
            arrive = wr.number("time", 0.0)
        elif wr.has("speed"):
            speed = wr.number("speed")
            if not speed > 0:
                raise ScenarioError(f"{wr.where}: speed must be positive")
            dist = math.dist(pos, wps[-1].position)
            if dist == 0.0:
                raise ScenarioError(f"{wr.where}: same place as the last waypoint: give a time")
            arrive = wps[-1].depart + dist / speed
        else:
            arrive = wr.number("time")
        wps.append(
            Waypoint(pos, arrive, wr.number("dwell", 0.0), math.radians(wr.number("yaw_deg", 0.0)))
        )
    return Setpoint(tuple(wps))


def _read_helix(doc: Any, w: str) -> Helix:
    r = _Reader(doc, w, {"kind", "radius", "period", "climb", "centre", "phase_deg", "direction"})
    period = r.number("period")
    if not period > 0:
        raise ScenarioError(f"{w}: period must be positive, got {period:g}")
    return Helix(
        radius=r.number("radius"),
        omega=2.0 * math.pi / period,
        climb=r.number("climb", 0.0),
        centre=r.numbers("centre", 3, (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
        phase=math.radians(r.number("phase_deg", 0.0)),
        direction=1 if r.choice("direction", ("ccw", "cw"), "ccw") == "ccw" else -1,
    )


_LAWNMOWER_KEYS = {
    "kind",
    "legs",
    "length",
    "spacing",
    "speed",
    "depth",
    "altitude",
    "seabed",
    "turn_radius",
    "origin",
    "bearing_deg",
    "side",
}


def _read_lawnmower(doc: Any, w: str) -> Lawnmower:
    r = _Reader(doc, w, _LAWNMOWER_KEYS)
    if r.has("depth") == r.has("altitude"):
        raise ScenarioError(f"{w}: give depth, or altitude with seabed (one of the two)")
    if r.has("altitude"):
        altitude, seabed = r.number("altitude"), r.number("seabed")
        if not 0 < altitude <= seabed:
            raise ScenarioError(f"{w}: altitude must be positive and at most the seabed depth")
        depth = seabed - altitude  # a flat seabed: constant altitude is constant depth
    else:
        depth = r.number("depth")
    spacing = r.number("spacing")
    return Lawnmower(
        legs=r.integer("legs"),
        length=r.number("length"),
        spacing=spacing,
        speed=r.number("speed"),
        depth=depth,
        turn_radius=r.number("turn_radius", spacing / 2.0),
        origin=r.numbers("origin", 2, (0.0, 0.0)),  # type: ignore[arg-type]
        bearing=math.radians(r.number("bearing_deg", 0.0)),
        side=1 if r.choice("side", ("right", "left"), "right") == "right" else -1,
    )


def _read_samples(doc: Any, w: str, base_dir: Path | None) -> Reference:
    r = _Reader(doc, w, {"kind", "csv", "file"})
    if r.has("csv") == r.has("file"):
        raise ScenarioError(f"{w}: give csv (the text) or file (a path), one of the two")
    if r.has("csv"):
        return parse_samples_csv(r.text("csv"), w)
    path = Path(r.text("file"))
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    try:
        return parse_samples_csv(path.read_text(encoding="utf-8"), f"{w}: {path}")
    except OSError as exc:
        raise ScenarioError(f"{w}: cannot read {path} ({exc.strerror or exc})") from None


def bryson_gains(vehicle: VehicleParams, tolerances: Mapping[str, float] | None = None) -> Gains:
    """Baseline weights by Bryson's rule: q_i = 1 / x_i,max^2 and r_j = 1 / tau_j,max^2.

    x_max is the largest acceptable error of each state (position, velocity, angle and rate,
    the same for the three axes of each group); tau_max is the vehicle's thruster limit per
    axis, so that a full-scale error costs as much as a full-scale command (Bryson and Ho,
    Applied Optimal Control, 1975, sec. 5.4; Franklin, Powell and Emami-Naeini, ch. 7). With
    thrusters it is the box they give in every combination of axes
    (``Thrusters.deliverable``), not each axis's capacity alone: the command the rule calls
    full scale must be one the vehicle can always give (on the BlueROV2 Heavy 0.36 of the
    capacity; from the capacity, weights 7.7 times smaller, a 60-trial study on the survey
    with ``allocation: lsq`` found nothing better than that baseline, measured).
    """
    tol = {**BRYSON_DEFAULTS, **(tolerances or {})}
    pos, vel = tol["position"], tol["velocity"]
    ang, rate = math.radians(tol["angle_deg"]), math.radians(tol["rate_deg"])
    q = (1 / pos**2, 1 / vel**2) * 3 + (1 / ang**2, 1 / rate**2) * 3
    r = tuple(1.0 / t**2 for t in vehicle.full_scale)
    return Gains(q, r)


def _baseline(doc: Any, where: str, vehicle: VehicleParams) -> tuple[Gains, str]:
    if doc is None:
        return bryson_gains(vehicle), "bryson"
    r = _Reader(
        doc, f"{where}: baseline", {"q", "r", "q_scale", "r_scale", "rule", *BRYSON_DEFAULTS}
    )
    if r.has("q") or r.has("r"):
        q, rr = r.numbers("q", 12), r.numbers("r", 6)
        q_scale, r_scale = r.number("q_scale", 1.0), r.number("r_scale", 1.0)
        try:
            return Gains.scaled(q_scale, q, r_scale, rr), "given"
        except GainsError as exc:
            raise ScenarioError(f"{r.where}: {exc}") from None
    r.choice("rule", ("bryson",), "bryson")
    tol = {k: r.number(k, v) for k, v in BRYSON_DEFAULTS.items()}
    for k, v in tol.items():
        if not v > 0:
            raise ScenarioError(f"{r.where}: {k} must be positive, got {v:g}")
    return bryson_gains(vehicle, tol), "bryson"


def _loop(doc: Any, where: str, vehicle: VehicleParams) -> dict[str, Any]:
    r = _Reader(doc, f"{where}: loop", LOOP_KEYS)
    out: dict[str, Any] = {}
    if r.has("sensors") and r.has("sensor_noise"):
        raise ScenarioError(f"{r.where}: give sensors (a preset) or sensor_noise, not both")
    if r.has("sensors"):
        preset = r.choice("sensors", LOOP["sensors"].choices, "raw")
        if preset in sensors.SUITES:
            out["sensor_suite"] = preset
        else:
            out["sensor_noise"] = realism.SENSOR_PRESETS[preset]
    # The settings of one number or one name, read by their shape in the table.
    plugins: dict[str, Any] = {}
    for s in LOOP_SETTINGS:
        if s.name == "sensors" or not r.has(s.name):
            continue
        into = plugins if s.plugin else out  # a plug-in's value has no field of its own
        if s.shape == "number":
            into[s.name] = r.number(s.name)
        elif s.shape == "integer":
            into[s.name] = r.integer(s.name)
        elif s.shape == "choice":
            into[s.name] = r.choice(s.name, s.choices, str(s.default))
        elif s.plugin:  # axes or a vector (the project's own are read below)
            v = r.doc[s.name]
            into[s.name] = r.numbers(s.name, len(v)) if isinstance(v, list) else r.number(s.name)
    if plugins:
        out["plugin_settings"] = tuple(plugins.items())
    for key in ("sensor_noise", "sensor_bias"):
        if not r.has(key):
            continue
        v = r.doc[key]
        if isinstance(v, str):
            out[key] = realism.parse_groups(v, f"{r.where}: {key}")
        elif isinstance(v, Mapping):
            g = _Reader(v, f"{r.where}: {key}", set(realism.SENSOR_GROUPS))
            out[key] = tuple(g.number(k, 0.0) for k in realism.SENSOR_GROUPS)
        else:
            out[key] = r.numbers(key, 4)
    if r.has("thruster_lag"):
        lag = r.doc["thruster_lag"]
        if lag == "vehicle":
            if vehicle.thruster_lag is None:
                raise ScenarioError(
                    f"{r.where}: thruster_lag 'vehicle': {vehicle.name} gives no lag"
                )
            out["thruster_lag"] = vehicle.thruster_lag
        elif isinstance(lag, list):
            out["thruster_lag"] = r.numbers("thruster_lag", len(lag))
        else:
            out["thruster_lag"] = r.number("thruster_lag")
    if r.has("thruster_rate_limit"):
        lim = r.doc["thruster_rate_limit"]
        out["thruster_rate_limit"] = (
            r.numbers("thruster_rate_limit", len(lim))
            if isinstance(lim, list)
            else r.number("thruster_rate_limit")
        )
    if r.has("plant"):
        # A bundled parameter set only: an uploaded mission must not name the server's files.
        out["plant"] = r.choice("plant", tuple(bundled_parameter_sets()), "")
    if r.has("perturb"):
        out["perturb"] = r.doc["perturb"]
    if r.has("current"):
        out["current"] = r.numbers("current", 3)
    return out


def scenario_from_mission(
    doc: Any,
    *,
    vehicle: str | VehicleParams | None = None,
    base_dir: Path | None = None,
    where: str | None = None,
) -> Scenario:
    """The :class:`~sim_core.scenarios.Scenario` a mission document describes.

    ``vehicle`` (a bundled name, a TOML path or loaded parameters) replaces the vehicle the
    mission names (default: the mission's, else "proteo"); a Bryson baseline is computed for
    the vehicle flown. ``base_dir`` resolves a samples ``file``.
    """
    name = doc.get("name") if isinstance(doc, Mapping) else None
    where = where or (f"mission {name!r}" if isinstance(name, str) else "mission")
    r = _Reader(doc, where, MISSION_KEYS)
    name = r.text("name")
    if vehicle is None:
        vehicle = r.text("vehicle", "proteo")
    params = load_params(vehicle)
    if not r.has("reference"):
        raise ScenarioError(f"{where}: reference is missing")
    path = _reference(r.doc["reference"], where, base_dir)
    gains, rule = _baseline(r.doc.get("baseline"), where, params)
    fields: dict[str, Any] = {
        "heading": r.choice("heading", ("fixed", "path", "given"), "fixed"),
        "yaw": math.radians(r.number("yaw_deg", 0.0)),
        "start": r.choice("start", ("origin", "path"), "origin"),
        "dt": r.number("dt", 0.01),
        "saturation": r.flag("saturation", True),
        "disturbance": r.flag("disturbance", False),
        "disturbance_known": r.flag("disturbance_known", False),
        "divergence_bound": r.number("divergence_bound", 50.0),
    }
    fields["duration"] = r.number("duration", round(path.natural_duration, 6))
    if r.has("window"):
        fields["window"] = r.numbers("window", 2)
    if r.has("loop"):
        fields.update(_loop(r.doc["loop"], where, params))
    return Scenario(
        name=name,
        path=path,
        paper_gains=gains,
        vehicle=vehicle if isinstance(vehicle, str) and Path(vehicle).suffix != ".toml" else params,
        description=r.text("description", ""),
        baseline=rule,
        **fields,
    )


def read_mission_text(text: str, where: str) -> dict[str, Any]:
    """Parse mission YAML (one mapping); one-line errors for malformed text."""
    if len(text.encode("utf-8")) > MAX_MISSION_BYTES:
        raise ScenarioError(f"{where}: larger than {MAX_MISSION_BYTES // (1024 * 1024)} MiB")
    doc = parse_yaml(text, where, ScenarioError)
    if not isinstance(doc, dict):
        raise ScenarioError(f"{where}: a mission file is a mapping of keys")
    return doc


def mission_document(path: str | Path) -> dict[str, Any]:
    """A mission file as a self-contained document: a samples ``file`` is read into ``csv``,
    so the document can be stored with a study and sent to other machines."""
    p = Path(path)
    doc = read_mission_text(read_text(p, "mission", ScenarioError), str(p))
    ref = doc.get("reference")
    if isinstance(ref, dict) and ref.get("kind") == "samples" and isinstance(ref.get("file"), str):
        csv_path = Path(ref["file"])
        csv_path = csv_path if csv_path.is_absolute() else p.parent / csv_path
        try:
            ref = {
                **{k: v for k, v in ref.items() if k != "file"},
                "csv": csv_path.read_text(encoding="utf-8"),
            }
        except OSError as exc:
            raise ScenarioError(
                f"{p}: reference: cannot read {csv_path} ({exc.strerror or exc})"
            ) from None
        doc = {**doc, "reference": ref}
    return doc


def bundled_missions() -> list[str]:
    """Names of the mission files shipped with the package (the paper's scenarios, ...)."""
    data = resources.files("sim_core").joinpath("data", "missions")
    return sorted(p.name.removesuffix(".yaml") for p in data.iterdir() if p.name.endswith(".yaml"))


def bundled_mission_document(name: str) -> dict[str, Any]:
    """The bundled mission ``name`` as a document."""
    res = resources.files("sim_core").joinpath("data", "missions", f"{name}.yaml")
    if not res.is_file():
        raise ScenarioError(f"unknown mission {name!r} (known: {', '.join(bundled_missions())})")
    return read_mission_text(res.read_text(encoding="utf-8"), f"mission {name!r}")


def load_mission(name_or_path: str | Path, vehicle: str | VehicleParams | None = None) -> Scenario:
    """The scenario of a mission file (a path ending in .yaml/.yml) or a bundled mission."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        return scenario_from_mission(
            mission_document(p), vehicle=vehicle, base_dir=p.parent, where=str(p)
        )
    return scenario_from_mission(bundled_mission_document(str(name_or_path)), vehicle=vehicle)
