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

#: Private attributes of Optuna's objects that the project uses (through the adapter).
PRIVATE_ATTRS = {
    "_storage",
    "_study_id",
    "_trial_id",
    "_backend",
    "_get_trials",
    "_cached_frozen_trial",
    "_pop_waiting_trial_id",
    "_add_trials_to_cache",
    "_studies",
    "_trial_id_to_study_id_and_number",
    "_study_id_and_number_to_trial_id",
}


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


def _leaks(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("optuna"):
            private = [p for p in node.module.split(".") if p.startswith("_")]
            private += [a.name for a in node.names if a.name.startswith("_")]
            if private:
                out.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {private}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("optuna") and any(
                    p.startswith("_") for p in a.name.split(".")
                ):
                    out.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {a.name}")
        elif isinstance(node, ast.Attribute) and node.attr in PRIVATE_ATTRS:
            owner = node.value
            if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                continue  # our own classes' attributes of the same name
            out.append(f"{path.relative_to(ROOT)}:{node.lineno} reaches .{node.attr}")
        elif (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and node.value in PRIVATE_ATTRS
        ):
            out.append(f"{path.relative_to(ROOT)}:{node.lineno} names {node.value!r}")
    return out


def test_no_module_but_the_adapter_reaches_optunas_private_api() -> None:
    files = [
        f
        for pkg in PACKAGES
        for f in sorted((ROOT / pkg).rglob("*.py"))
        if ADAPTER not in f.parents
    ]
    assert len(files) > 40
    leaks = [leak for f in files for leak in _leaks(f)]
    assert not leaks, "\n".join(leaks)


def test_the_scan_finds_a_leak(tmp_path: Path) -> None:
    # The scan above must be able to fail.
    bad = ROOT / "tuner" / "_leak_probe.py"
    try:
        bad.write_text(
            "from optuna.storages._rdb import models\n"
            "def f(study):\n    return study._storage, getattr(study, '_backend')\n"
        )
        leaks = _leaks(bad)
    finally:
        bad.unlink()
    assert len(leaks) == 3, leaks
