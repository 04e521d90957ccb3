"""The names of the axes, states and forces are defined once (``sim_core.names``): no other
module and no page spells them out, and the pages read them from ``/meta``."""

from __future__ import annotations

import re
from pathlib import Path

from sim_core import names
from sim_core.gains import Q_NAMES, R_NAMES
from sim_core.vehicle import AXES

ROOT = Path(__file__).resolve().parents[1]
#: A list of three or more of the names written out: axes, states or forces.
_LISTED = re.compile(
    r"""["']x["'],\s*["']y["'],\s*["']z["']|["']phi["'],\s*["']theta["']|"""
    r"""["']X["'],\s*["']Y["'],\s*["']Z["']|["']K["'],\s*["']M["'],\s*["']N["']|"""
    r"""["']xdot["'],\s*["']y["']"""
)


def _copies() -> list[str]:
    found = []
    for pkg in ("sim_core", "tuner", "api", "sdre_tune"):
        for f in sorted((ROOT / pkg).rglob("*")):
            if f.suffix not in (".py", ".js") or f.name in ("names.py", "plotly.min.js"):
                continue
            lines = f.read_text(encoding="utf-8").splitlines()
            for i, line in enumerate(lines, 1):
                # A docstring example's output shows the names as a user sees them.
                shown = i > 1 and lines[i - 2].strip().startswith(">>>")
                if _LISTED.search(line) and not shown:
                    found.append(f"{f.relative_to(ROOT)}:{i}: {line.strip()}")
    return found


def test_the_names_are_written_once() -> None:
    assert _copies() == [], "name them from sim_core.names (or /meta on a page)"
    assert Q_NAMES == names.STATES and R_NAMES == names.FORCES and AXES == names.AXES
    assert names.STATES[:4] == ("x", "xdot", "y", "ydot") and len(names.STATES) == 12


def test_the_scan_finds_a_copy(tmp_path: Path) -> None:
    assert _LISTED.search('const AXES = ["x", "y", "z", "phi"];')
    assert _LISTED.search("forces = ('X', 'Y', 'Z')")
    assert not _LISTED.search('axis = "x"')
