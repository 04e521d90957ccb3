"""The examples of the documentation run: the docstrings' (doctest), the Python API page's
(doctest in Markdown), and every block of a how-to guide marked ``<!-- test -->`` (shell and
Python blocks, and ``console`` blocks whose ``$`` lines are the commands), in order, in one
scratch folder per page, with ``examples/`` beside it as in a checkout."""

from __future__ import annotations

import doctest
import importlib
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.docs.site import ROOT

DOCS = ROOT / "docs"
#: Modules whose docstrings hold examples.
MODULES = ["tuner.export", "sim_core.gains"]
_BLOCK = re.compile(r"<!-- test -->\n```(\w+)[^\n]*\n(.*?)\n```", re.S)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name: str) -> None:
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0, f"{name} has no example"
    assert result.failed == 0


def test_python_api_page_examples_run() -> None:
    text = (DOCS / "reference" / "python.md").read_text()
    code = "\n".join(re.findall(r"```python\n(.*?)\n```", text, re.S))
    test = doctest.DocTestParser().get_doctest(code, {}, "python.md", "python.md", 0)
    assert test.examples
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    runner.run(test)
    assert runner.failures == 0


def _commands(console: str) -> list[str]:
    """The ``$`` lines of a console block, continuation lines joined."""
    out: list[str] = []
    lines = console.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("$ "):
            cmd = lines[i][2:]
            while cmd.endswith("\\") and i + 1 < len(lines):
                i += 1
                cmd = cmd[:-1] + " " + lines[i].strip()
            out.append(cmd)
        i += 1
    return out


#: What a page's commands fly less of in the test: every command of the page runs, with a
#: smaller study (fewer trials and conditions, its mission cut to 30 s) and certification
#: (the page's own figures are what its author measured with the full ones; here the
#: commands' working together is what is checked). Each replacement must find its text, so
#: an edit of the page cannot leave a full-size flight in the suite.
SHORTER: dict[str, dict[str, str]] = {
    "how-to/bluerov2-ros2.md": {
        "--trials 120": "--trials 4 --duration 30",
        "--conditions 4 --seed": "--conditions 2 --seed",
        "--conditions 200": "--conditions 6",
    },
    "how-to/identify.md": {
        "-o plan.yaml": "--seconds 90 -o plan.yaml",
        "--trials 40": "--trials 4 --duration 30",
        "--conditions 4 --plants": "--conditions 2 --plants",
        "--conditions 100": "--conditions 4",
    },
}


def _shorter(page: str, command: str, used: set[str]) -> str:
    for old, new in SHORTER.get(page, {}).items():
        if old in command:
            command = command.replace(old, new)
            used.add(old)
    return command


def _pages() -> list[Path]:
    return sorted(p for p in DOCS.rglob("*.md") if "<!-- test -->" in p.read_text())


@pytest.mark.slow
@pytest.mark.parametrize("page", _pages(), ids=lambda p: str(p.relative_to(DOCS)))
def test_how_to_blocks_run_as_written(page: Path, tmp_path: Path) -> None:
    blocks = _BLOCK.findall(page.read_text())
    assert blocks
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
        "PYTHONPATH": str(ROOT),
    }
    env.pop("SDRE_TUNE_DEBUG", None)
    name, used = str(page.relative_to(DOCS)), set[str]()
    for lang, body in blocks:
        if lang == "python":
            runs = [[sys.executable, "-c", body]]
        elif lang in ("sh", "bash"):
            runs = [["bash", "-euo", "pipefail", "-c", body]]
        elif lang == "console":
            commands = [_shorter(name, c, used) for c in _commands(body)]
            runs = [["bash", "-euo", "pipefail", "-c", c] for c in commands]
        else:
            raise AssertionError(f"{page}: cannot run a {lang} block")
        for args in runs:
            p = subprocess.run(
                args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=1200
            )
            assert p.returncode == 0, f"{page.name}: {args[-1][:200]}\n{p.stdout}\n{p.stderr}"
    assert used == set(SHORTER.get(name, {})), f"{name}: not found: {set(SHORTER[name]) - used}"
