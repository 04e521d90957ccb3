"""The documentation site: it builds in strict mode with no warning, it holds every measured
table the README used to, it asks no other host for anything, and the README is a front page."""

from __future__ import annotations

import json
import re
from pathlib import Path

from tests.docs.site import ROOT, Built

DOCS = ROOT / "docs"


def _norm(row: str) -> str:
    """A table row with its cells' spacing normalized (a page may re-align its columns)."""
    return "|".join(" ".join(c.split()) for c in row.strip().strip("|").split("|"))


def test_site_builds_strict_with_no_warning(built: Built) -> None:
    assert "WARNING" not in built.log, built.log
    for page in (
        "index",
        "getting-started",
        "concepts",
        "how-to/bluerov2-ros2",
        "reference/cli",
        "reference/rest",
        "reference/python",
        "results/index",
        "architecture",
    ):
        assert (built.site / f"{page}.html").is_file(), page


def test_readme_is_a_front_page() -> None:
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 300, len(lines)
    text = "\n".join(lines)
    assert "./run.sh" in text and "./test.sh" in text
    assert "scripts/docs.sh serve" in text


def test_every_measured_table_of_the_old_readme_is_in_the_site() -> None:
    tables = json.loads((Path(__file__).parent / "readme_tables.json").read_text())["tables"]
    assert len(tables) == 24
    pages = {
        p: {_norm(line) for line in p.read_text().splitlines() if line.startswith("|")}
        for p in DOCS.rglob("*.md")
    }
    missing = []
    for t in tables:
        rows = [_norm(r) for r in t["rows"]]
        if not any(all(r in found for r in rows) for found in pages.values()):
            missing.append(f"{t['section']} (README line {t['line']}): {t['rows'][0]}")
    assert missing == []


def test_the_generated_references_hold_the_code(built: Built, tmp_path: Path) -> None:
    from api.app import create_app
    from api.settings import Settings

    rest = (built.site / "reference" / "rest.html").read_text()
    app = create_app(Settings.from_env({}, db_url=f"sqlite:///{tmp_path}/d.db"), dashboard=False)
    for path, ops in app.openapi()["paths"].items():
        for method in ops:
            assert f"{method.upper()} {path}" in rest, (method, path)
    cli = (built.site / "reference" / "cli.html").read_text()
    for command in ("simulate", "tune", "certify", "serve", "studies export", "--format"):
        assert command in cli, command
    python = (built.site / "reference" / "python.html").read_text()
    for name in ("simulate", "StudySpec", "certify", "render", "Client"):
        assert f'id="{name}"' in python or name in python, name


def test_no_page_loads_from_another_host(built: Built) -> None:
    # A tag that makes the browser fetch (script, style, image, font): never off the site.
    fetch = re.compile(r"<(?:script|img|link)[^>]+(?:src|href)=\"(https?:)?//", re.I)
    bad = [
        f"{p.relative_to(built.site)}: {m.group(0)}"
        for p in built.site.rglob("*.html")
        for m in fetch.finditer(p.read_text())
    ]
    assert bad == []
