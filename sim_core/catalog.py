"""The bundled scenarios: the paper's cases and the realistic ones, each read from its bundled
mission file the first time a scenario is asked for (nothing is built at import)."""

from __future__ import annotations

import functools
from collections.abc import Iterator, Mapping
from typing import Any

from sim_core.errors import ScenarioError
from sim_core.gains import Gains
from sim_core.mission import bundled_mission_document, bundled_missions, scenario_from_mission
from sim_core.scenarios import Scenario

#: The paper's cases first, in the paper's order, then the realistic ones; any other bundled
#: mission after them.
_ORDER = (
    "station",
    "station-dist",
    "spiral",
    "spiral-dist",
    "spiral-path",
    "spiral-path-real",
    "station-real",
)

#: The scenarios a user should start from (the dashboard's form and ``/meta`` list them first).
LEADING = ("spiral-path-nav", "station-nav", "spiral-path-real", "station-real")


def _names() -> list[str]:
    """The bundled missions' names in ``_ORDER`` (a listing: no file is read)."""
    names = [n for n in _ORDER if n in bundled_missions()]
    return names + [n for n in bundled_missions() if n not in _ORDER]


@functools.cache
def _bundled() -> dict[str, Scenario]:
    out: dict[str, Scenario] = {}
    for n in _names():
        sc = scenario_from_mission(bundled_mission_document(n))
        if sc.name != n:
            raise ScenarioError(f"bundled mission {n}.yaml names itself {sc.name!r}")
        out[n] = sc
    return out


class _PaperGains(Mapping[str, Gains]):
    """The paper's weights of sections 4.1 and 4.2 (MODEL-NOTES "Weights used in the paper"),
    as its bundled mission files give them: a mapping read on first use."""

    _NAMES = ("station", "station-dist", "spiral", "spiral-dist")

    def __getitem__(self, name: str) -> Gains:
        if name not in self._NAMES:
            raise KeyError(name)
        return _bundled()[name].paper_gains

    def __iter__(self) -> Iterator[str]:
        return iter(self._NAMES)

    def __len__(self) -> int:
        return len(self._NAMES)


#: The paper's weights by scenario name (``station``, ``station-dist``, ``spiral``,
#: ``spiral-dist``).
PAPER_GAINS: Mapping[str, Gains] = _PaperGains()


def scenario_names() -> list[str]:
    """Names of the built-in scenarios (the bundled mission files), without reading them."""
    return _names()


def get_scenario(name: str, **overrides: Any) -> Scenario:
    """The built-in scenario ``name``, with optional field overrides.

    Raises
    ------
    ScenarioError
        Unknown name (the message lists the known ones) or an invalid override.
    """
    known = _bundled()
    try:
        base = known[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r} (known: {', '.join(known)})") from None
    return base.with_overrides(**overrides) if overrides else base
