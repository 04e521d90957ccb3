"""Optuna's private API is reached through ``tuner.optuna_adapter`` only, on the Optuna
releases it was checked against."""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

import optuna
import pytest
from packaging.requirements import Requirement

from tuner.optuna_adapter import CHECKED, UncheckedOptunaError, check_version

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("api", "tuner", "sim_core", "sdre_tune")
ADAPTER = ROOT / "tuner" / "optuna_adapter"

#: The packages whose private API is the adapter's alone.
THIRD_PARTY = ("optuna", "optuna_dashboard")


def _private(name: str) -> bool:
    return name.startswith("_") and not name.endswith("__") and name.strip("_") != ""


def _defined_names(files: list[Path]) -> set[str]:
    """The private names the files define: functions, classes, attributes assigned."""
    out: set[str] = set()
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                out.add(node.name)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
                out.add(node.attr)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                out.add(node.id)
    return {n for n in out if _private(n)}


def _third_party_private() -> set[str]:
    """Every private name Optuna and optuna-dashboard define (read from their sources)."""
    import optuna_dashboard

    files = [
        f for pkg in (optuna, optuna_dashboard) for f in Path(pkg.__file__).parent.rglob("*.py")
    ]
    return _defined_names(files)


def _project_files() -> list[Path]:
    return [f for pkg in PACKAGES for f in sorted((ROOT / pkg).rglob("*.py"))]


def test_the_installed_optuna_is_one_the_adapter_was_checked_against() -> None:
    # Fails, saying what to do, on a release the adapter's private uses were not checked on.
    check_version()


@pytest.mark.parametrize("version", ["5.2.0", "4.5.0", "6.0.0.dev0"])
def test_an_unchecked_optuna_is_refused_with_a_clear_message(version: str) -> None:
    with pytest.raises(UncheckedOptunaError, match=f"Optuna {re.escape(version)} is installed"):
        check_version(version)


def test_pyproject_bounds_optuna_to_the_checked_releases() -> None:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    (spec,) = [Requirement(d) for d in deps if Requirement(d).name == "optuna"]
    for minor in CHECKED:
        assert spec.specifier.contains(f"{minor}.0") and spec.specifier.contains(f"{minor}.9")
    major, low = (int(x) for x in CHECKED[0].split("."))
    hi_major, hi = (int(x) for x in CHECKED[-1].split("."))
    assert not spec.specifier.contains(f"{major}.{low - 1}.0") if low else True
    assert not spec.specifier.contains(f"{hi_major}.{hi + 1}.0")
    pin = re.search(r"^optuna==(\S+)$", (ROOT / "requirements/constraints.txt").read_text(), re.M)
    assert pin is not None and ".".join(pin.group(1).split(".")[:2]) in CHECKED
    assert ".".join(optuna.__version__.split(".")[:2]) == ".".join(pin.group(1).split(".")[:2])


def _leaks(path: Path, theirs: set[str], ours: set[str]) -> list[str]:
    """Where ``path`` reaches a private name of Optuna's or optuna-dashboard's: an import of
    a private module or name; an attribute of theirs on any object (``study._storage``), by
    ``getattr`` too; or, in a class of ours that subclasses theirs, an inherited private
    attribute (``self._x`` that no code of ours defines). ``theirs``: their private names;
    ``ours``: the private names the project defines (our own ``_lock`` is no leak)."""
    tree = ast.parse(path.read_text(), str(path))
    where = path.relative_to(ROOT) if ROOT in path.parents else path
    out = []
    imported: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module.split(".")[0] not in THIRD_PARTY:
                continue
            imported |= {a.asname or a.name for a in node.names}
            private = [p for p in node.module.split(".") if p.startswith("_")]
            private += [a.name for a in node.names if a.name.startswith("_")]
            if private:
                out.append(f"{where}:{node.lineno} imports {private}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in THIRD_PARTY:
                    imported.add((a.asname or a.name).split(".")[0])
                    if any(p.startswith("_") for p in a.name.split(".")):
                        out.append(f"{where}:{node.lineno} imports {a.name}")
    ours = ours | _defined_names([path])
    leaked = theirs - ours
    for node in ast.walk(tree):
        # self._x and cls._x are the class rule's (below); self.study._x is a reach.
        mine = (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in ("self", "cls")
        )
        if isinstance(node, ast.Attribute) and node.attr in leaked and not mine:
            out.append(f"{where}:{node.lineno} reaches .{node.attr}")
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "setattr", "hasattr", "delattr")
            and len(node.args) >= 2
            and isinstance(node.args[1], ast.Constant)
            and node.args[1].value in leaked
        ):
            out.append(f"{where}:{node.lineno} names {node.args[1].value!r}")
        elif isinstance(node, ast.ClassDef) and any(_root(b) in imported for b in node.bases):
            for n in ast.walk(node):
                if (
                    isinstance(n, ast.Attribute)
                    and isinstance(n.value, ast.Name)
                    and n.value.id in ("self", "cls")
                    and _private(n.attr)
                    and n.attr not in ours
                ):
                    out.append(f"{where}:{n.lineno} inherits .{n.attr} ({node.name})")
    return out


def _root(e: ast.expr) -> str | None:
    """The name an expression such as ``optuna.samplers.BaseSampler`` starts from."""
    while isinstance(e, ast.Attribute | ast.Subscript | ast.Call):
        e = e.func if isinstance(e, ast.Call) else e.value
    return e.id if isinstance(e, ast.Name) else None


def test_no_module_but_the_adapter_reaches_optunas_private_api() -> None:
    files = [f for f in _project_files() if ADAPTER not in f.parents]
    assert len(files) > 40
    theirs, ours = _third_party_private(), _defined_names(files)
    assert {"_storage", "_backend", "_inmemory_cache", "_trials_cache"} <= theirs
    leaks = [leak for f in files for leak in _leaks(f, theirs, ours)]
    assert not leaks, "\n".join(leaks)


def test_the_scan_finds_a_leak(tmp_path: Path) -> None:
    # The scan above must be able to fail: a private import, an attribute and a getattr of
    # Optuna's, optuna-dashboard's cache, and a private attribute inherited from Optuna.
    bad = tmp_path / "probe.py"
    bad.write_text(
        "from optuna.storages._rdb import models\n"
        "from optuna.samplers import RandomSampler\n"
        "def f(study, app):\n"
        "    return study._storage, getattr(study, '_backend'), app._inmemory_cache\n"
        "class Mine(RandomSampler):\n"
        "    def g(self):\n"
        "        self._own = 1\n"
        "        return self._rng, self._own\n"
    )
    leaks = _leaks(bad, _third_party_private(), _defined_names(_project_files()))
    assert len(leaks) == 5, leaks
    assert any("inherits ._rng (Mine)" in x for x in leaks), leaks


def test_the_installed_optuna_dashboard_is_one_the_adapter_was_checked_against() -> None:
    # Its private trial cache is reached by tuner.optuna_adapter.dashboard only; pyproject
    # bounds the package to the checked releases, and another release is refused clearly.
    from tuner.optuna_adapter.dashboard import CHECKED_DASHBOARD, check_dashboard_version

    check_dashboard_version()
    with pytest.raises(UncheckedOptunaError, match=r"optuna-dashboard 0\.22\.0 is installed"):
        check_dashboard_version("0.22.0")
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    (spec,) = [Requirement(d) for d in deps if Requirement(d).name == "optuna-dashboard"]
    for minor in CHECKED_DASHBOARD:
        assert spec.specifier.contains(f"{minor}.0") and spec.specifier.contains(f"{minor}.9")
    major, hi = (int(x) for x in CHECKED_DASHBOARD[-1].split("."))
    assert not spec.specifier.contains(f"{major}.{hi + 1}.0")
    pin = re.search(
        r"^optuna-dashboard==(\S+)$", (ROOT / "requirements/constraints.txt").read_text(), re.M
    )
    assert pin is not None and ".".join(pin.group(1).split(".")[:2]) in CHECKED_DASHBOARD
