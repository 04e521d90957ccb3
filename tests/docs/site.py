"""Build the documentation site once per test session (``mkdocs build --strict``)."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Built:
    """A built site: where it is and what MkDocs said."""

    site: Path
    returncode: int
    log: str


@functools.cache
def build_site(out: Path) -> Built:
    """``mkdocs build --strict`` of the project's mkdocs.yml into ``out``."""
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    p = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        check=False,
    )
    return Built(out, p.returncode, p.stdout + p.stderr)
