"""The realistic-loop settings of a study or a run, as the REST API and the CLI take them.

``LoopSpec`` is the validated form of what ``sim_core.realism`` describes (sensors, delay,
thruster lag and rate limit, a perturbed plant, a water current); ``overrides()`` turns it
into ``Scenario`` field overrides. Only the fields a user sets are applied, so a study on
``spiral-path-real`` that adds a current keeps the scenario's own sensors, delay and lag.
The values are checked once more by the ``Scenario`` (a delay that is not a multiple of dt, an
unknown coefficient), whose errors are one line.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, field_validator

from sim_core import ScenarioError
from sim_core.loop_settings import (
    LOOP_SETTINGS,
    PLUGIN_SETTINGS,
    LoopSetting,
    describe,
    schema_extra,
)
from sim_core.realism import SENSOR_GROUPS, SENSOR_PRESETS
from sim_core.sensors import SUITES
from sim_core.vehicle import bundled_parameter_sets
from tuner.validation import one_line


class SensorGroups(BaseModel):
    """One value per sensor group: position (m), velocity (m/s), angles (rad), rates (rad/s)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    pos: float = Field(default=0.0, description="Of x, y, z.", json_schema_extra={"x-unit": "m"})
    vel: float = Field(
        default=0.0, description="Of xdot, ydot, zdot.", json_schema_extra={"x-unit": "m/s"}
    )
    ang: float = Field(
        default=0.0, description="Of phi, theta, psi.", json_schema_extra={"x-unit": "rad"}
    )
    rate: float = Field(
        default=0.0,
        description="Of phidot, thetadot, psidot.",
        json_schema_extra={"x-unit": "rad/s"},
    )

    def as_tuple(self) -> tuple[float, float, float, float]:
        """(pos, vel, ang, rate)."""
        return (self.pos, self.vel, self.ang, self.rate)


def _annotation(s: LoopSetting) -> Any:
    """The REST type of a loop setting's shape."""
    if s.shape == "choice":
        return Literal[s.choices]
    return {
        "groups": SensorGroups,
        "integer": int,
        "number": float,
        "axes": list[float],
        "vector3": list[float],
        "name": str,
        "mapping": dict[str, float],
    }[s.shape]


def _field(s: LoopSetting) -> tuple[Any, Any]:
    """A setting's optional field: its help, unit and (one number) bounds from its row."""
    bounds: dict[str, Any] = {}
    if s.shape in ("number", "integer"):
        if s.low is not None:
            bounds["gt" if s.above_low else "ge"] = s.low
        if s.high is not None:
            bounds["le"] = s.high
    info = Field(
        default=None,
        description=describe(s.name),
        json_schema_extra=schema_extra(s.name),
        **bounds,
    )
    return (_annotation(s) | None, info)


# One field per row of the loop settings' table, in its order: a new row is a new field of
# the REST model (and of the launch form made from its schema) with no edit here.
_LoopFields = create_model(
    "_LoopFields",
    __config__=ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False),
    **{s.name: _field(s) for s in LOOP_SETTINGS},  # type: ignore[call-overload]
)


class LoopSpec(_LoopFields):  # type: ignore[misc,valid-type]
    """What the loop adds to the ideal one; every field optional (unset: the scenario's own).

    ``sensors`` names a preset (``typical``: see ``sim_core.realism.SENSOR_PRESETS``);
    ``sensor_noise`` sets groups on top of it. The fields are the rows of
    ``sim_core.loop_settings`` (their meaning, unit and bounds).
    """

    @field_validator(
        "thruster_lag",
        "thruster_rate_limit",
        *(s.name for s in PLUGIN_SETTINGS if s.shape == "axes"),
        mode="before",
    )
    @classmethod
    def _one_or_six(cls, v: Any) -> Any:
        # One number stands for all six axes.
        return [v] if isinstance(v, int | float) and not isinstance(v, bool) else v

    @field_validator("plant")
    @classmethod
    def _plant(cls, v: str | None) -> str | None:
        # Bundled names only: a study or a request must not read files on the server.
        if v is not None and v not in bundled_parameter_sets():
            raise ValueError(
                f"unknown parameter set {v!r} (known: {', '.join(bundled_parameter_sets())})"
            )
        return v

    @classmethod
    def parse(cls, data: dict[str, Any]) -> LoopSpec:
        """Validate a mapping; ScenarioError with a one-line message on any problem."""
        try:
            spec: LoopSpec = cls.model_validate(data)
        except ValidationError as exc:
            raise ScenarioError(one_line(exc, "loop")) from None
        return spec

    def overrides(self) -> dict[str, Any]:
        """The ``Scenario`` fields this spec sets."""
        out: dict[str, Any] = {}
        noise: tuple[float, ...] | None = None
        if self.sensors in SUITES:
            out["sensor_suite"] = self.sensors
        elif self.sensors is not None:
            noise = SENSOR_PRESETS[self.sensors]
            # A preset replaces a scenario's multi-rate suite (``raw`` on spiral-path-nav
            # is the white-noise loop, not the suite with extra noise).
            out["sensor_suite"] = None
        if self.sensor_noise is not None:
            base = dict(zip(SENSOR_GROUPS, noise or (0.0,) * 4, strict=True))
            base.update(self.sensor_noise.model_dump(exclude_unset=True))
            noise = tuple(base[g] for g in SENSOR_GROUPS)
        if noise is not None:
            out["sensor_noise"] = noise
        if self.sensor_bias is not None:
            out["sensor_bias"] = self.sensor_bias.as_tuple()
        # The settings of one value or a list, as they are (the table's other rows need the
        # handling above and below).
        for setting in LOOP_SETTINGS:
            if setting.name in ("sensors", "sensor_noise", "sensor_bias", "perturb", "current"):
                continue
            value = getattr(self, setting.name)
            if value is not None:
                out[setting.name] = value
        if self.perturb is not None:
            out["perturb"] = dict(self.perturb)
        if self.current is not None:
            out["current"] = tuple(self.current)
        return out
