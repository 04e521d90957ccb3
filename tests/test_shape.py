"""The code's shape: short functions everywhere, and few parameters in the engines (which
pass records, ``sim_core/engines/_records.py``, instead of long argument lists)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("api", "tuner", "sim_core", "sdre_tune")
MAX_LINES = 100
MAX_ENGINE_PARAMS = 12


def _functions() -> list[tuple[Path, ast.FunctionDef | ast.AsyncFunctionDef]]:
    out = []
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(f.read_text(), str(f))):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    out.append((f, node))
    return out


def _params(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = fn.args
    names = [*a.posonlyargs, *a.args, *a.kwonlyargs]
    return len([p for p in names if p.arg not in ("self", "cls")])


def test_no_function_is_longer_than_100_lines() -> None:
    long = [
        f"{f.relative_to(ROOT)}:{fn.lineno} {fn.name}: {fn.end_lineno - fn.lineno + 1} lines"
        for f, fn in _functions()
        if fn.end_lineno is not None and fn.end_lineno - fn.lineno + 1 > MAX_LINES
    ]
    assert not long, "\n".join(long)


def test_no_engine_function_takes_more_than_12_parameters() -> None:
    engines = ROOT / "sim_core" / "engines"
    many = [
        f"{f.relative_to(ROOT)}:{fn.lineno} {fn.name}: {_params(fn)} parameters"
        for f, fn in _functions()
        if engines in f.parents and _params(fn) > MAX_ENGINE_PARAMS
    ]
    assert not many, "\n".join(many)


def test_the_checks_see_the_engines() -> None:
    names = {fn.name for f, fn in _functions() if f.parent.name == "engines"}
    assert {"run", "run_lanes", "riccati_step", "control", "sense", "estimate"} <= names
