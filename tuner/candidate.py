"""A candidate: what one trial tries, as named parameter groups.

The built-in group is ``gains``: the 18 diagonal SDRE weights (``q_*``, ``r_*``), searched by
``tuner.space.SearchSpace`` around the paper's. Any other group is a :class:`Group`: named
entries with a unit, help, bounds and a default, and ``apply``, which says how the group's
values change the closed loop a candidate flies (a ``Scenario`` in, a ``Scenario`` out). A
study names the extra groups it tunes (``StudySpec.groups``); the search space gives each of
their entries an Optuna parameter ``<group>.<entry>``; the trial stores their values in one
user attribute (``tuner.storage.GROUPS``); and the summaries, the REST schemas, ``/meta``,
the YAML export and the dashboard read entries from here, so a new group touches none of them.

A group is registered with :func:`register`, from project code or from a plugin module named
in the ``SDRE_TUNE_PLUGINS`` environment variable (comma-separated import paths, imported by
every process on its first look-up: the API, each worker, the CLI)::

    from tuner.candidate import Entry, Group, register

    register(Group(
        "lag", "Thruster lag the controller is told of",
        (Entry("tau", "s", "first-order time constant", 0.01, 0.5, 0.1),),
        apply=lambda sc, v: dataclasses.replace(sc, thruster_lag=(v["tau"],) * 6),
    ))
"""

from __future__ import annotations

import importlib
import json
import math
import os
import re
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sim_core import Gains, Scenario
from sim_core.errors import GainsError
from sim_core.files import parse_yaml, read_text
from sim_core.gains import Q_NAMES, R_NAMES
from sim_core.loop_settings import LOOP

#: The built-in group's name, and its entries in the order Q (state order) then R (tau order).
GAINS = "gains"
GAIN_ENTRIES: tuple[str, ...] = tuple(f"q_{n}" for n in Q_NAMES) + tuple(f"r_{n}" for n in R_NAMES)
#: Environment variable naming plugin modules that register groups.
PLUGINS_ENV = "SDRE_TUNE_PLUGINS"
#: The project's own groups (the navigation filter's, the command's), loaded with the plugins.
BUILTIN = ("tuner.groups",)

_NAME = re.compile(r"^[a-z][a-z0-9_]{0,39}$")


class CandidateError(ValueError):
    """A group is unknown or badly described; the message says which, in one line."""


@dataclass(frozen=True)
class Entry:
    """One tunable number of a group: its name, unit, meaning, bounds and default."""

    name: str
    unit: str
    help: str
    low: float
    high: float
    default: float
    #: Searched log-uniformly (positive bounds) or uniformly.
    log: bool = True
    #: The realistic-loop setting the entry sets (``sim_core.loop_settings``), whose bounds
    #: are the entry's limits: ``low`` .. ``high`` is only the range searched by default,
    #: and a study's space may move it anywhere within the limits ("": no setting, no
    #: limits beyond the range for a fixed value).
    setting: str = ""

    def limits(self) -> tuple[float, float] | None:
        """The bounds of the entry's loop setting (None without one)."""
        if not self.setting:
            return None
        s = LOOP[self.setting]
        return (
            -math.inf if s.low is None else s.low,
            math.inf if s.high is None else s.high,
        )

    def to_json(self) -> dict[str, Any]:
        """What ``/meta`` shows of it."""
        return {
            "name": self.name,
            "unit": self.unit,
            "help": self.help,
            "low": self.low,
            "high": self.high,
            "default": self.default,
            "log": self.log,
        }


@dataclass(frozen=True)
class Group:
    """A named set of entries and how their values change the loop a candidate flies."""

    name: str
    title: str
    entries: tuple[Entry, ...]
    apply: Callable[[Scenario, Mapping[str, float]], Scenario] = field(compare=False)
    #: The group's known good point for a scenario, if it has one: entries' values a study
    #: always tries (enqueued after the baseline, ``tuner.starts``), with ``why`` saying why
    #: they are known good. Entries it leaves out take their defaults.
    recommend: Callable[[Scenario], Mapping[str, float]] | None = field(default=None, compare=False)
    why: str = ""

    def defaults(self) -> dict[str, float]:
        """Every entry's default value."""
        return {e.name: e.default for e in self.entries}

    def recommended(self, scenario: Scenario) -> dict[str, float] | None:
        """Every entry's value at the group's known good point for ``scenario`` (None when
        the group declares none)."""
        if self.recommend is None:
            return None
        return {**self.defaults(), **{k: float(v) for k, v in self.recommend(scenario).items()}}

    def to_json(self) -> dict[str, Any]:
        """What ``/meta`` shows of it."""
        return {
            "name": self.name,
            "title": self.title,
            "entries": [e.to_json() for e in self.entries],
            "recommended": self.why or None,
        }


def _check(group: Group) -> None:
    if not _NAME.match(group.name) or group.name == GAINS:
        raise CandidateError(
            f"group name {group.name!r}: use 1-40 lower-case letters, digits or '_' (not {GAINS!r})"
        )
    names = [e.name for e in group.entries]
    if not names:
        raise CandidateError(f"group {group.name!r} has no entry")
    if len(set(names)) != len(names):
        raise CandidateError(f"group {group.name!r} names an entry twice")
    for e in group.entries:
        where = f"{group.name}.{e.name}"
        if not _NAME.match(e.name):
            raise CandidateError(f"entry {where!r}: use lower-case letters, digits or '_'")
        if not (math.isfinite(e.low) and math.isfinite(e.high) and e.low < e.high):
            raise CandidateError(f"entry {where}: bounds must be finite with low < high")
        if e.log and e.low <= 0.0:
            raise CandidateError(f"entry {where}: a log-scaled entry needs positive bounds")
        if not e.low <= e.default <= e.high:
            raise CandidateError(f"entry {where}: default {e.default:g} is outside its bounds")
        limits = _limits(e, where)
        if limits is not None and not limits[0] <= e.low < e.high <= limits[1]:
            raise CandidateError(
                f"entry {where}: its range [{e.low:g}, {e.high:g}] is outside the bounds of "
                f"the loop setting {e.setting} [{limits[0]:g}, {limits[1]:g}]"
            )


def _limits(e: Entry, where: str) -> tuple[float, float] | None:
    try:
        return e.limits()
    except KeyError:
        raise CandidateError(f"entry {where}: unknown loop setting {e.setting!r}") from None


_REGISTRY: dict[str, Group] = {}
_LOCK = threading.Lock()
_LOADED: set[str] = set()


def register(group: Group) -> Group:
    """Add ``group`` to the groups a study may tune (the same group twice is a no-op).

    Raises
    ------
    CandidateError
        A bad name, bounds or default, or another group of that name.
    """
    _check(group)
    with _LOCK:
        old = _REGISTRY.get(group.name)
        if old is not None and old != group:
            raise CandidateError(f"another group named {group.name!r} is registered")
        _REGISTRY[group.name] = group
    return group


def load_plugins() -> None:
    """Import the modules named in ``SDRE_TUNE_PLUGINS`` (once each); they register groups.

    Raises
    ------
    CandidateError
        A module that cannot be imported (its error in one line).
    """
    paths = [*BUILTIN, *os.environ.get(PLUGINS_ENV, "").split(",")]
    for path in (p.strip() for p in paths):
        if not path or path in _LOADED:
            continue
        try:
            importlib.import_module(path)
        except Exception as exc:  # whatever a plugin raises, the message names the plugin
            raise CandidateError(f"{PLUGINS_ENV}: cannot import {path!r}: {exc}") from None
        _LOADED.add(path)


def group_names() -> list[str]:
    """The registered extra groups, in registration order."""
    load_plugins()
    return list(_REGISTRY)


def get_group(name: str) -> Group:
    """The registered group ``name``.

    Raises
    ------
    CandidateError
        No such group.
    """
    load_plugins()
    try:
        return _REGISTRY[name]
    except KeyError:
        known = ", ".join(_REGISTRY) or "none registered"
        raise CandidateError(f"unknown parameter group {name!r} (known: {known})") from None


def groups_of(names: Iterable[str]) -> tuple[Group, ...]:
    """The groups ``names`` (a study's ``groups``), in that order."""
    return tuple(get_group(n) for n in names)


def gains_json() -> dict[str, Any]:
    """What ``/meta`` shows of the built-in group (its bounds are the study's search space)."""
    q_units = "1/(m or m/s or rad or rad/s)^2, by state"
    return {
        "name": GAINS,
        "title": "Diagonal SDRE weights Q (12) and R (6)",
        "entries": [
            {
                "name": n,
                "unit": q_units if n.startswith("q_") else "1/(N or N m)^2",
                "help": ("state weight " if n.startswith("q_") else "control weight ") + n[2:],
                "low": None,
                "high": None,
                "default": None,
                "log": True,
            }
            for n in GAIN_ENTRIES
        ],
    }


def entry_names(groups: Iterable[str] = ()) -> list[str]:
    """Every entry of a candidate in order: the gains, then ``<group>.<entry>`` of each
    extra group. The summaries' ``weights`` list follows this order."""
    out = list(GAIN_ENTRIES)
    for g in groups_of(groups):
        out.extend(f"{g.name}.{e.name}" for e in g.entries)
    return out


@dataclass(frozen=True)
class Candidate:
    """The gains and the extra groups' values one trial flies."""

    gains: Gains
    #: Extra groups' values, by group then entry, in the study's group order.
    groups: Mapping[str, Mapping[str, float]] = field(default_factory=dict)

    def adjust(self, scenario: Scenario) -> Scenario:
        """``scenario`` as this candidate flies it (each extra group applied in order)."""
        for name, values in self.groups.items():
            scenario = get_group(name).apply(scenario, values)
        return scenario

    def values(self) -> list[float]:
        """Every entry's value in ``entry_names`` order."""
        out = [*self.gains.q, *self.gains.r]
        for values in self.groups.values():
            out.extend(float(v) for v in values.values())
        return out

    def groups_json(self) -> dict[str, dict[str, float]]:
        """The extra groups' values as plain data (what a trial stores)."""
        return {g: {k: float(v) for k, v in vals.items()} for g, vals in self.groups.items()}


def ros2_parameters(doc: Any) -> Any:
    """The ``ros__parameters`` of a ROS 2 parameters file for one node (``tuner.export``'s
    ``ros2`` format: ``{node: {ros__parameters: {...}}}``); any other document as it is."""
    if isinstance(doc, Mapping) and len(doc) == 1:
        (inner,) = doc.values()
        if isinstance(inner, Mapping) and "ros__parameters" in inner:
            return inner["ros__parameters"]
    return doc


def candidate_of(doc: Any, source: str = "gains") -> Candidate:
    """A candidate from a parsed gains document: ``Q`` and ``R``, and each top-level mapping
    named for a registered group (other keys, ``provenance`` among them, are ignored). A ROS 2
    parameters file of one node is read through its ``ros__parameters``.

    Raises
    ------
    sim_core.GainsError, CandidateError
        Bad Q/R; a group section naming an unknown entry or holding a non-number.
    """
    doc = ros2_parameters(doc)
    gains = Gains.from_mapping(doc, source)
    known = set(group_names())
    groups: dict[str, dict[str, float]] = {}
    for key, section in doc.items():
        if key not in known:
            continue
        g = get_group(key)
        if not isinstance(section, Mapping):
            raise CandidateError(f"{source}: {key} must be a mapping of entry: value")
        vals = g.defaults()
        for name, v in section.items():
            if name not in vals:
                raise CandidateError(f"{source}: group {key} has no entry {name!r}")
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise CandidateError(f"{source}: {key}.{name} must be a finite number")
            vals[name] = float(v)
        groups[key] = vals
    return Candidate(gains, groups)


def load_candidate(path: str) -> Candidate:
    """Read a gains file (as ``sim_core.load_gains``) with its group sections: YAML, a ROS 2
    parameters file, or JSON (read as JSON, since YAML 1.1 reads ``1e+20`` as a string)."""
    text = read_text(Path(path), "gains", GainsError)
    doc: Any
    try:
        doc = json.loads(text)
    except ValueError:
        doc = parse_yaml(text, path, GainsError)
    return candidate_of(doc, path)


def with_defaults(gains: Gains, groups: Iterable[str] = ()) -> Candidate:
    """``gains`` with every entry of ``groups`` at its default (the paper's candidate)."""
    return Candidate(gains, {g.name: g.defaults() for g in groups_of(groups)})


def as_candidate(c: Gains | Candidate) -> Candidate:
    """``c`` as a candidate (gains alone are a candidate with no extra group)."""
    return c if isinstance(c, Candidate) else Candidate(c)
