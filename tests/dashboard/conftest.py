"""Fixtures of the browser tests: Debian's headless Chromium driven by Playwright.

Chromium must be installed (``./test.sh`` installs Debian's ``chromium`` when it can); the
tests fail, rather than skip, when it is missing, unless ``SDRE_TUNE_SKIP_BROWSER=1``.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest
from playwright.sync_api import (
    Browser,
    BrowserContext,
    ConsoleMessage,
    Page,
    Route,
    sync_playwright,
)

from sdre_tune.local import CHROMIUM, CHROMIUM_ARGS, LocalService

if os.environ.get("SDRE_TUNE_SKIP_BROWSER") == "1":
    collect_ignore_glob = ["test_*.py"]


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    if not (Path(CHROMIUM).exists() or shutil.which(CHROMIUM)):
        pytest.fail(f"no Chromium at {CHROMIUM}: install Debian's chromium (./test.sh does)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS), headless=True)
        yield b
        b.close()


class Console:
    """Collects console errors and uncaught page errors."""

    def __init__(self, page: Page) -> None:
        self.errors: list[str] = []
        page.on("console", self._console)
        page.on("pageerror", lambda exc: self.errors.append(f"pageerror: {exc}"))

    def _console(self, msg: ConsoleMessage) -> None:
        if msg.type == "error":
            self.errors.append(f"{msg.text} at {msg.location}")


@pytest.fixture
def page(browser: Browser) -> Iterator[tuple[Page, Console]]:
    context = browser.new_context(viewport={"width": 1400, "height": 900}, accept_downloads=True)
    p = context.new_page()
    console = Console(p)
    yield p, console
    context.close()
    assert console.errors == [], console.errors


def wait_study(
    server: LocalService, name: str, state: str = "completed", timeout: float = 120
) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        items = server.get("/api/v1/studies", params={"limit": 100}).json()["items"]
        s = next(i for i in items if i["name"] == name)
        if s["state"] == state:
            return s  # type: ignore[no-any-return]
        assert time.monotonic() < deadline, s
        time.sleep(0.3)


def plot_points(p: Page, plot_id: str) -> list[int]:
    """Points per trace of a rendered Plotly chart (the chart's own data, not the markup)."""
    return p.evaluate(  # type: ignore[no-any-return]
        """(id) => { const d = document.getElementById(id).data || [];
            return d.map(t => (t.x || (t.dimensions ? t.dimensions[0].values : [])).length); }""",
        plot_id,
    )


class Offline:
    """A browser context in which only the service's host answers."""

    def __init__(self, browser: Browser, url: str) -> None:
        self.host = urlsplit(url).netloc
        self.foreign: list[str] = []
        self.context: BrowserContext = browser.new_context(viewport={"width": 1400, "height": 900})
        self.context.route("**/*", self._route)

    def _route(self, route: Route) -> None:
        url = route.request.url
        parts = urlsplit(url)
        if parts.scheme in ("data", "blob", "file") or parts.netloc == self.host:
            route.continue_()
        else:
            self.foreign.append(url)
            route.abort("internetdisconnected")


def offline_page(browser: Browser, url: str) -> Iterator[tuple[Page, Console, Offline]]:
    """A page in an :class:`Offline` context; on teardown, no other host was asked and the
    console stayed clean."""
    off = Offline(browser, url)
    p = off.context.new_page()
    console = Console(p)
    yield p, console, off
    off.context.close()
    assert off.foreign == [], off.foreign
    assert console.errors == [], console.errors
