"""Run the `sdre-tune` command line: in this process (its `main`), or as the console script."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
from pathlib import Path

import pytest

from sdre_tune.local import sdre_tune_command

#: Commands that always run as a process of their own: they serve, or change the process
#: (its priority, its signal handlers) for as long as they run.
_OWN_PROCESS = {"serve", "worker"}


def run_cli(
    *args: str,
    cwd: Path | None = None,
    env: dict[str, str] | None = None,
    process: bool = False,
) -> subprocess.CompletedProcess[str]:
    """Run ``sdre-tune ARGS`` with the environment plus ``env``: as the console script in a
    process of its own with ``process``, with an ``env`` of its own, for ``serve``, ``worker``
    and ``--jobs``; otherwise ``sdre_tune.cli.main`` in this process, with its stdout, stderr
    and working folder its own for the call (the same exit code and output as the console
    script, without a Python start and the engine's load per call: 0.4-1 s each, ~200 calls
    in the suite). ``tests/cli/test_cli.py`` runs the console script itself too."""
    own = process or env is not None or bool(_OWN_PROCESS & set(args[:1])) or "--jobs" in args
    if own:
        full = {k: v for k, v in {**os.environ, **(env or {})}.items() if k != "SDRE_TUNE_DEBUG"}
        return subprocess.run(
            [*sdre_tune_command(), *args],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=cwd,
            env=full,
            check=False,
        )
    return _in_process(list(args), cwd)


def _in_process(args: list[str], cwd: Path | None) -> subprocess.CompletedProcess[str]:
    from sdre_tune.cli import main

    out, err = io.StringIO(), io.StringIO()
    here, debug = os.getcwd(), os.environ.pop("SDRE_TUNE_DEBUG", None)
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(args)
    finally:
        os.chdir(here)
        if debug is not None:
            os.environ["SDRE_TUNE_DEBUG"] = debug
    return subprocess.CompletedProcess(["sdre-tune", *args], code, out.getvalue(), err.getvalue())


def assert_one_line_error(proc: subprocess.CompletedProcess[str], needle: str) -> None:
    """Non-zero exit, one line on stderr that names the problem, no traceback."""
    assert proc.returncode != 0, proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("sdre-tune: error: "), lines[0]
    assert needle in lines[0], lines[0]
    assert "Traceback" not in proc.stderr and proc.stdout == ""


@pytest.fixture
def cli():  # type: ignore[no-untyped-def]
    return run_cli
