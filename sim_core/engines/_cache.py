"""Where numba keeps the fast engine's compiled code: a folder named by a hash of the engine's
sources, so that compiled code is reused only for the sources it was compiled from.

Why: numba's disk cache checks only the source file of the function it caches, while a loop
compiles the functions it calls into itself. A change to ``_stages.py`` or ``_kernels.py``
alone therefore left a stale compiled ``_loop.run`` in the cache (measured: a deliberately
broken stage passed the tests until the cache was removed). With the folder named by the
hash, any change to the engine's sources starts from an empty cache.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from pathlib import Path

_HERE = Path(__file__).resolve().parent


def engine_sources() -> list[Path]:
    """The files whose code the compiled loops are made of."""
    return sorted(_HERE.glob("*.py"))


def source_hash(paths: Iterable[Path]) -> str:
    """A short hash of the files' names and contents."""
    h = hashlib.sha256()
    for p in paths:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def cache_root() -> Path:
    """``$NUMBA_CACHE_DIR`` if set (the Dockerfile sets one), else the user's cache folder."""
    given = os.environ.get("NUMBA_CACHE_DIR")
    if given:
        return Path(given)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "sdre-tune" / "numba"


def use_source_keyed_cache() -> Path:
    """Point numba's disk cache at ``cache_root() / engines-<hash>`` for the functions
    compiled from here on (numba reads the setting when a function is decorated); returns
    the folder."""
    import numba

    folder = cache_root() / f"engines-{source_hash(engine_sources())}"
    numba.config.CACHE_DIR = str(folder)  # type: ignore[attr-defined]
    return folder
