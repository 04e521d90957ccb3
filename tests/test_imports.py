"""The project's import graph: no cycles (counting imports inside functions, which is how a
cycle is usually hidden), no route importing another route, no work at import time."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("api", "tuner", "sim_core", "sdre_tune")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(f): f for pkg in PACKAGES for f in sorted((ROOT / pkg).rglob("*.py"))}


def _type_checking_lines(tree: ast.Module) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for inner in node.body:
                lines.update(range(inner.lineno, (inner.end_lineno or inner.lineno) + 1))
    return lines


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules ``name`` imports anywhere in its file (functions included): a
    ``from package import submodule`` counts as the submodule, not the package."""
    tree = ast.parse(path.read_text(), str(path))
    skip = _type_checking_lines(tree)
    out: set[str] = set()
    for node in ast.walk(tree):
        if getattr(node, "lineno", None) in skip:
            continue
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name in modules)
        elif isinstance(node, ast.ImportFrom) and node.module in modules and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                out.add(sub if sub in modules else node.module)
    out.discard(name)
    return out


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle, or None. A package's ``__init__`` importing its own submodules is
    not a cycle in Python unless a submodule imports the package's names back."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return [*stack[stack.index(m) :], m]
            if m not in state and (found := visit(m)) is not None:
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)) is not None:
            return found
    return None


def test_the_import_graph_has_no_cycle() -> None:
    graph = _graph()
    assert len(graph) > 60
    cycle = _cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_the_cycle_finder_finds_one() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_route_imports_another_route() -> None:
    graph = _graph()
    routes = {n for n in graph if n.startswith("api.routes.")}
    crossing = {n: graph[n] & routes for n in routes if graph[n] & routes}
    assert not crossing, crossing


def test_importing_the_project_builds_no_scenario() -> None:
    # The bundled scenarios are read from their mission files on first use, not at import.
    code = (
        "import api.app, sdre_tune.cli, tuner, sim_core\n"
        "from sim_core.catalog import _bundled\n"
        "print(_bundled.cache_info().currsize)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "0", out.stderr


#: What each entry point must start without: the libraries a process imports only once it
#: does the work that needs them (0.6 s of every ``sdre-tune`` start before 2026-12-24,
#: measured with ``python -X importtime``; ``docs/results/speed.md``).
LIGHT_STARTS = {
    "sdre_tune.cli": ("optuna", "sqlalchemy", "httpx", "scipy.stats", "fastapi", "alembic"),
    "tuner.candidate": ("optuna", "sqlalchemy"),
    "api.worker": ("scipy.stats", "httpx"),
    "api.app": ("scipy.stats", "httpx"),
}


def test_entry_points_start_without_the_libraries_they_do_not_need_yet() -> None:
    for module, heavy in LIGHT_STARTS.items():
        code = f"import sys, {module}\nprint(','.join(m for m in {heavy!r} if m in sys.modules))"
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
        )
        assert out.stdout.strip() == "", f"importing {module} imports {out.stdout.strip()}"


def test_the_tuner_package_names_every_public_name_it_imports_on_first_use() -> None:
    import tuner

    for name in tuner.__all__:
        assert getattr(tuner, name) is not None
    with pytest.raises(AttributeError, match="no_such_name"):
        tuner.no_such_name  # noqa: B018
