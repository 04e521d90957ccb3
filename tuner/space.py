"""The search space over the diagonal SDRE weights: 12 Q entries and 6 R entries.

Each free entry is one Optuna parameter, log-uniform between bounds (by default the
scenario's paper weight divided and multiplied by ``factor`` = 1e3). Entries can be fixed,
tied to another entry (one parameter sets both, e.g. x = y, roll = pitch), and an optional
overall scale multiplies every Q entry (the Q/R ratio is what shapes an LQR design; scaling Q
and R together changes nothing).

A space is described by a small mapping, from YAML or from the API's JSON::

    factor: 1000                    # default bounds: paper / factor .. paper * factor
    bounds: {q_x: [1.0e+6, 1.0e+12]}
    fixed: {r_K: 100}
    tied: [[q_x, q_y], [q_xdot, q_ydot], [q_phi, q_theta]]
    scale: [0.01, 100]              # optional overall Q multiplier

Entry names are ``q_<state>`` (``q_x``, ``q_xdot``, ..., ``q_psidot``) and ``r_<force>``
(``r_X``, ..., ``r_N``). A study that tunes extra parameter groups (``tuner.candidate``) gets
one parameter ``<group>.<entry>`` per entry, within the entry's bounds; ``bounds`` and
``fixed`` may name those too (``bounds: {lag.tau: [0.05, 0.2]}``), ``tied`` only gains.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from optuna.distributions import FloatDistribution
from optuna.trial import BaseTrial
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from sim_core import Gains
from sim_core.gains import N_Q
from sim_core.loop_settings import LOOP
from tuner.candidate import GAIN_ENTRIES, Candidate, Entry, Group
from tuner.validation import one_line

#: The 18 entry names, in the order Q (state order) then R (tau order).
ENTRY_NAMES: tuple[str, ...] = GAIN_ENTRIES

#: Name of the overall Q scale parameter.
SCALE_PARAM = "q_scale"

#: The space a robust study searches unless its spec says otherwise (``StudySpec`` fills the
#: keys its ``space`` leaves out): each weight within x/÷10 of the baseline's, and an overall
#: Q scale in 0.1 .. 1000. Why: measured, a robust study (spiral-path-nav, filter and command,
#: TPE, 40 trials, K = 8, Wilcoxon) over the nominal default (x/÷1000) failed 23 of its 40
#: trials, too stiff on some condition: one condition is enough to fail a candidate, and the
#: wide space is mostly stiff corners. This is the space the results pages' robust studies
#: use (docs/results/navigation.md); a nominal study keeps the wide one.
ROBUST_SPACE: dict[str, Any] = {"factor": 10.0, "scale": [0.1, 1000.0]}


class SearchSpaceError(ValueError):
    """A search-space description is invalid; the message names the problem in one line."""


class SearchSpaceSpec(BaseModel):
    """The user's description of a search space (validated structure, no semantics yet)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    factor: float = Field(
        default=1000.0,
        description="Each weight is searched log-uniformly in [w / factor, w * factor] around "
        "the paper's (or baseline) weight w (> 1). A robust study's default: 10.",
        json_schema_extra={"x-unit": "x", "x-robust-default": ROBUST_SPACE["factor"]},
    )
    bounds: dict[str, tuple[float, float]] = Field(
        default={},
        description='Bounds of entries by name, e.g. {"q_x": [1e6, 1e12], "filter.q_lin": '
        "[1e-4, 1]}.",
    )
    fixed: dict[str, float] = Field(
        default={}, description='Entries held at a value, e.g. {"r_K": 100}.'
    )
    tied: list[list[str]] = Field(
        default=[],
        description='Entries searched as one, e.g. [["q_x", "q_y"], ["q_xdot", "q_ydot"]].',
    )
    scale: tuple[float, float] | None = Field(
        default=None,
        description="An overall factor on Q searched in [low, high], e.g. [0.01, 100] "
        "(unset: none). A robust study's default: [0.1, 1000].",
        json_schema_extra={"x-unit": "x", "x-robust-default": ROBUST_SPACE["scale"]},
    )

    @field_validator("factor")
    @classmethod
    def _factor(cls, v: float) -> float:
        if not (math.isfinite(v) and v > 1.0):
            raise ValueError("must be a finite number greater than 1")
        return v

    # Weights are positive finite numbers wherever they come from (YAML's .nan and .inf, or
    # Python's JSON parser, which accepts NaN): refused here, so every path refuses them. A
    # group's entry (``group.entry``) may be linear with 0 in its range (the feedforward's
    # share): finite here, checked against the entry in ``SearchSpace.build``.
    @field_validator("fixed")
    @classmethod
    def _fixed(cls, v: dict[str, float]) -> dict[str, float]:
        for name, x in v.items():
            if not (math.isfinite(x) and (x > 0.0 or "." in name)):
                raise ValueError(f"fixed value of {name} must be positive and finite, got {x}")
        return v

    @field_validator("bounds")
    @classmethod
    def _bounds(cls, v: dict[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
        for name, pair in v.items():
            if not all(math.isfinite(x) and (x > 0.0 or "." in name) for x in pair):
                raise ValueError(f"bounds of {name} must be positive and finite, got {list(pair)}")
        return v

    @field_validator("scale")
    @classmethod
    def _scale(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not all(math.isfinite(x) and x > 0.0 for x in v):
            raise ValueError(f"scale must be positive and finite, got {list(v)}")
        return v


def _within_limits(
    name: str, e: Entry, fixed: float | None, bounds: tuple[float, float] | None
) -> None:
    """A space's fixed value or bounds of a group's entry must lie within the bounds of the
    loop setting it sets (else every trial of the study would fail on the same error)."""
    limits = e.limits()
    if limits is None:
        return
    lo, hi = limits
    values = [fixed] if fixed is not None else list(bounds or ())
    if all(lo <= v <= hi for v in values):
        return
    what = "fixed value" if fixed is not None else "bounds"
    shown = fixed if fixed is not None else list(values)
    unit = LOOP[e.setting].unit
    raise SearchSpaceError(
        f"{what} of {name} must lie within the bounds of the loop setting {e.setting} "
        f"({LOOP[e.setting].bounds_text()}{'' if unit in ('', '-', 'x') else ' ' + unit}), "
        f"got {shown}"
    )


def read_space_file(path: str | Path) -> dict[str, Any]:
    """The mapping in a search-space YAML file ({} for an empty file)."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SearchSpaceError(f"{p}: no such search-space file") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise SearchSpaceError(f"{p}: cannot read search space ({type(exc).__name__})") from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise SearchSpaceError(f"{p}: a search space is a mapping")
    return doc


@dataclass(frozen=True)
class Parameter:
    """One Optuna parameter: its bounds and the entries it sets."""

    name: str
    low: float
    high: float
    entries: tuple[str, ...]
    log: bool = True

    @property
    def distribution(self) -> FloatDistribution:
        """Log-uniform (or uniform) distribution over [low, high]."""
        return FloatDistribution(self.low, self.high, log=self.log)


def _ordered_pair(label: str, pair: tuple[float, float]) -> tuple[float, float]:
    # Positive and finite is the model's (SearchSpaceSpec's validators); the order is ours.
    low, high = pair
    if not low < high:
        raise SearchSpaceError(
            f"bounds of {label} are empty or inverted: [{low:g}, {high:g}] (need low < high)"
        )
    return (float(low), float(high))


def _as_spec(spec: SearchSpaceSpec | Mapping[str, Any] | None) -> SearchSpaceSpec:
    if spec is None:
        return SearchSpaceSpec()
    if isinstance(spec, SearchSpaceSpec):
        return spec
    if not isinstance(spec, Mapping):
        raise SearchSpaceError("search space must be a mapping")
    try:
        return SearchSpaceSpec.model_validate(dict(spec))
    except ValidationError as exc:
        raise SearchSpaceError(f"search space: {one_line(exc, 'search space')}") from None


def _ties(
    spec: SearchSpaceSpec, fixed: Mapping[str, float], check: Callable[[str, str], None]
) -> dict[str, str]:
    """entry -> the entry whose parameter sets it, from ``spec.tied``."""
    ties: dict[str, str] = {}
    for group in spec.tied:
        if len(group) < 2:
            raise SearchSpaceError(f"a tie needs at least two entries, got {group}")
        for name in group:
            check(name, "tied")
            if name not in ENTRY_NAMES:
                raise SearchSpaceError(f"only gains can be tied, not {name!r}")
            if name in fixed:
                raise SearchSpaceError(f"{name} is both fixed and tied")
            if name in ties:
                raise SearchSpaceError(f"{name} appears in more than one tie")
        kinds = {name[0] for name in group}
        if len(kinds) > 1:
            raise SearchSpaceError(f"a tie mixes Q and R entries: {group}")
        for name in group:
            ties[name] = group[0]
    return ties


def _gain_parameters(
    base: Gains, spec: SearchSpaceSpec, fixed: Mapping[str, float], ties: Mapping[str, str]
) -> list[Parameter]:
    """The gains' free parameters: one per untied entry or tie, bounds from the spec or
    around ``base``."""
    base_values = dict(zip(ENTRY_NAMES, (*base.q, *base.r), strict=True))
    params = []
    for name in ENTRY_NAMES:
        if name in fixed or (name in ties and ties[name] != name):
            continue
        members = tuple(n for n in ENTRY_NAMES if ties.get(n, n) == name and n not in fixed)
        if name in spec.bounds:
            low, high = _ordered_pair(name, spec.bounds[name])
        else:
            ref = base_values[name]
            low, high = ref / spec.factor, ref * spec.factor
        for other in members[1:]:
            if other in spec.bounds:
                raise SearchSpaceError(
                    f"bounds of {other} are set by its tie; give them for {name} instead"
                )
        params.append(Parameter(name, low, high, members))
    return params


@dataclass(frozen=True)
class SearchSpace:
    """A validated search space anchored on a set of reference (paper) weights.

    Build one with :meth:`build`; it maps Optuna parameters to a
    :class:`tuner.candidate.Candidate` (the gains, and the extra groups' values).
    """

    base: Gains
    parameters: tuple[Parameter, ...]
    fixed: Mapping[str, float]
    ties: Mapping[str, str]  # entry -> the parameter that sets it
    spec: SearchSpaceSpec
    #: The extra parameter groups searched with the gains, in order.
    groups: tuple[Group, ...] = ()

    @classmethod
    def build(
        cls,
        base: Gains,
        spec: SearchSpaceSpec | Mapping[str, Any] | None = None,
        groups: tuple[Group, ...] = (),
    ) -> SearchSpace:
        """Validate ``spec`` against the 18 entries (and ``groups``' entries) and anchor it
        on ``base``.

        Raises
        ------
        SearchSpaceError
            Unknown entry names, empty or inverted bounds, a tie naming a missing entry, an
            entry both fixed and tied, a fixed value that is not a positive number.
        """
        spec = _as_spec(spec)
        extra = {f"{g.name}.{e.name}": e for g in groups for e in g.entries}
        known = set(ENTRY_NAMES) | set(extra)

        def check(name: str, where: str) -> None:
            if name not in known:
                more = "".join(f", {g.name}.*" for g in groups)
                raise SearchSpaceError(
                    f"{where} names unknown entry {name!r} (entries: q_x, q_xdot, ..., "
                    f"q_psidot, r_X, ..., r_N{more})"
                )

        for name in spec.bounds:
            check(name, "bounds")
        fixed: dict[str, float] = {}
        for name, value in spec.fixed.items():
            check(name, "fixed")
            fixed[name] = float(value)  # positive and finite: the model's validator
        ties = _ties(spec, fixed, check)
        params = _gain_parameters(base, spec, fixed, ties)
        for name, e in extra.items():
            _within_limits(name, e, fixed.get(name), spec.bounds.get(name))
            if name in fixed:
                if e.limits() is None and not e.low <= fixed[name] <= e.high:
                    raise SearchSpaceError(
                        f"fixed value of {name} is outside its range [{e.low:g}, {e.high:g}]"
                    )
                continue
            low, high = _ordered_pair(name, spec.bounds.get(name, (e.low, e.high)))
            if e.log and low <= 0.0:
                raise SearchSpaceError(
                    f"bounds of {name} must be positive (it is searched log-uniformly), "
                    f"got [{low:g}, {high:g}]"
                )
            params.append(Parameter(name, low, high, (name,), log=e.log))
        if spec.scale is not None:
            params.append(Parameter(SCALE_PARAM, *_ordered_pair("scale", spec.scale), ()))
        if not params:
            raise SearchSpaceError("the search space has no free entry (all fixed)")
        return cls(base, tuple(params), fixed, ties, spec, tuple(groups))

    @classmethod
    def from_yaml(cls, base: Gains, path: str | Path) -> SearchSpace:
        """Read a search-space YAML file; errors name the file and the problem."""
        doc = read_space_file(path)
        try:
            return cls.build(base, doc)
        except SearchSpaceError as exc:
            raise SearchSpaceError(f"{path}: {exc}") from None

    @property
    def distributions(self) -> dict[str, FloatDistribution]:
        """Optuna distributions of the free parameters."""
        return {p.name: p.distribution for p in self.parameters}

    def suggest(self, trial: BaseTrial) -> Candidate:
        """Ask the trial for every free parameter and return the candidate they make."""
        values = {
            p.name: trial.suggest_float(p.name, p.low, p.high, log=p.log) for p in self.parameters
        }
        return self.to_candidate(values)

    def to_candidate(self, values: Mapping[str, float]) -> Candidate:
        """The candidate of parameter values (fixed entries and defaults filled in)."""
        groups = {}
        for g in self.groups:
            vals = {}
            for e in g.entries:
                key = f"{g.name}.{e.name}"
                vals[e.name] = float(self.fixed.get(key, values.get(key, e.default)))
            groups[g.name] = vals
        return Candidate(self.to_gains(values), groups)

    def to_gains(self, values: Mapping[str, float]) -> Gains:
        """Weights from parameter values (fixed entries and ties applied, scale on Q)."""
        base = dict(zip(ENTRY_NAMES, (*self.base.q, *self.base.r), strict=True))
        out: dict[str, float] = {}
        for name in ENTRY_NAMES:
            if name in self.fixed:
                out[name] = self.fixed[name]
            else:
                out[name] = float(values.get(self.ties.get(name, name), base[name]))
        scale = float(values.get(SCALE_PARAM, 1.0))
        q = tuple(out[n] * scale for n in ENTRY_NAMES[:N_Q])
        r = tuple(out[n] for n in ENTRY_NAMES[12:])
        return Gains(q, r)

    def params_for(
        self,
        gains: Gains,
        groups: Mapping[str, Mapping[str, float]] | None = None,
        *,
        clip: bool = True,
    ) -> dict[str, float]:
        """Parameter values that reproduce ``gains`` (and ``groups``' values) as closely as
        the space allows.

        Used to enqueue the baseline and the starts (``tuner.starts``): each parameter takes
        its first entry's value (clipped into its bounds unless ``clip`` is False); the
        scale, if any, is 1 (or its nearest bound); an extra group's entry takes its value in
        ``groups``, else its default.
        """
        values = dict(zip(ENTRY_NAMES, (*gains.q, *gains.r), strict=True))
        for g in self.groups:
            given = (groups or {}).get(g.name, {})
            values |= {f"{g.name}.{e.name}": float(given.get(e.name, e.default)) for e in g.entries}
        out = {}
        for p in self.parameters:
            v = 1.0 if p.name == SCALE_PARAM else values[p.entries[0]]
            out[p.name] = min(max(v, p.low), p.high) if clip else v
        return out
