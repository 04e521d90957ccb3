"""The documentation site in Chromium, offline: the built site served over HTTP on loopback,
every other host cut off. The home page and a page of each section open with no console
error and no request elsewhere, and the site's search finds "certify"."""

from __future__ import annotations

import functools
import http.server
import threading
from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser, Page

from tests.dashboard.conftest import Console, Offline, offline_page
from tests.docs.site import build_site

PAGES = [
    "index.html",
    "getting-started.html",
    "concepts.html",
    "how-to/index.html",
    "how-to/bluerov2-ros2.html",
    "reference/cli.html",
    "reference/rest.html",
    "reference/python.html",
    "results/index.html",
    "results/navigation.html",
    "architecture.html",
]


@pytest.fixture(scope="module")
def site_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    built = build_site(tmp_path_factory.getbasetemp() / "site")
    assert built.returncode == 0, built.log
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(built.site))
    handler.log_message = lambda *a: None  # type: ignore[attr-defined]
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()


@pytest.fixture
def offline(browser: Browser, site_url: str) -> Iterator[tuple[Page, Console, Offline]]:
    yield from offline_page(browser, site_url)


@pytest.mark.parametrize("page", PAGES)
def test_page_opens_offline_with_no_error(
    page: str, site_url: str, offline: tuple[Page, Console, Offline]
) -> None:
    p, _, _ = offline
    resp = p.goto(f"{site_url}/{page}")
    assert resp is not None and resp.status == 200
    p.wait_for_load_state("networkidle")
    assert p.locator("article h1").count() == 1
    # The navigation is drawn (the theme's script and style loaded from the site).
    assert p.locator("nav.md-nav--primary").count() >= 1


def test_search_finds_certify_offline(
    site_url: str, offline: tuple[Page, Console, Offline]
) -> None:
    p, _, _ = offline
    p.goto(f"{site_url}/index.html")
    p.locator("label.md-search__icon, .md-search__input").first.click()
    p.locator("input.md-search__input").fill("certify")
    results = p.locator(".md-search-result__item")
    results.first.wait_for(timeout=30_000)
    assert results.count() >= 3
    assert "certif" in p.locator(".md-search-result").inner_text().lower()
