"""The fast engine's compiled code is cached by a hash of the engine's sources."""

from __future__ import annotations

from pathlib import Path

import numba
import pytest

from sim_core.engines import (
    _cache,
    _kernels,  # noqa: F401  (sets the cache folder on import)
)


def test_the_cache_folder_is_named_by_the_engine_sources() -> None:
    want = f"engines-{_cache.source_hash(_cache.engine_sources())}"
    assert Path(numba.config.CACHE_DIR).name == want
    names = {p.name for p in _cache.engine_sources()}
    assert {"_kernels.py", "_stages.py", "_loop.py", "_lanes.py"} <= names


def test_a_change_to_any_source_names_another_folder(tmp_path: Path) -> None:
    files = []
    for name in ("_stages.py", "_loop.py"):
        f = tmp_path / name
        f.write_text(f"# {name}\n")
        files.append(f)
    before = _cache.source_hash(files)
    files[0].write_text("# _stages.py, changed\n")  # a callee's file only
    assert _cache.source_hash(files) != before


def test_numba_cache_dir_is_the_root_when_set(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert _cache.cache_root() == tmp_path
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert _cache.cache_root() == tmp_path / "xdg" / "sdre-tune" / "numba"
