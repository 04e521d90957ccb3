"""The service's pages with the network cut off: every request to a host other than the
service is aborted and recorded, as on a vehicle's or a lab's network with no internet.
``/docs`` (Swagger UI) must render every operation of the OpenAPI schema; no page may ask for
another host (a CDN, a font service)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, Page

from sdre_tune.local import LocalService, start_service
from tests.dashboard.conftest import Console, Offline, offline_page, wait_study


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalService]:
    tmp = tmp_path_factory.mktemp("offline")
    server = start_service(f"sqlite:///{tmp / 'off.db'}", tmp, workers=1)
    body = {"name": "off", "scenarios": ["station"], "n_trials": 3, "seed": 1, "duration": 5.0}
    assert server.post("/api/v1/studies", json=body).status_code == 201
    yield server
    server.stop()


@pytest.fixture
def offline(browser: Browser, live: LocalService) -> Iterator[tuple[Page, Console, Offline]]:
    yield from offline_page(browser, live.url)


def test_swagger_ui_renders_every_operation_offline(
    live: LocalService, offline: tuple[Page, Console, Offline]
) -> None:
    p, _, _ = offline
    schema = live.get("/openapi.json").json()
    n_ops = sum(len(ops) for ops in schema["paths"].values())
    p.goto(live.url + "/docs")
    p.locator(".opblock").first.wait_for(timeout=30_000)
    assert p.locator(".opblock").count() == n_ops
    assert "sdre-tune" in p.locator(".info .title").inner_text()
    # An operation opens and shows its parameters (the UI is alive, not just drawn).
    p.locator(".opblock-summary", has_text="/api/v1/studies/{study_id}/export").first.click()
    p.locator(".parameters").first.wait_for()
    assert "ros2" in p.locator(".opblock.is-open").first.inner_text()


def test_no_redoc_page(live: LocalService) -> None:
    # ReDoc's bundle asks cdn.redoc.ly for its logo whatever its options: not served.
    assert live.get("/redoc").status_code == 404


@pytest.mark.parametrize("path", ["/", "/studies/{id}", "/optuna"])
def test_dashboard_pages_ask_no_other_host(
    path: str, live: LocalService, offline: tuple[Page, Console, Offline]
) -> None:
    p, _, _ = offline
    study = wait_study(live, "off")
    p.goto(live.url + path.format(id=study["id"]))
    p.wait_for_load_state("networkidle")
    assert p.title()


def test_the_docs_static_files_are_the_packages(live: LocalService) -> None:
    import fastapi_offline

    static = Path(fastapi_offline.__file__).parent / "static"
    served = live.get("/static-docs/swagger-ui-bundle.js")
    assert served.status_code == 200
    assert served.content == (static / "swagger-ui-bundle.js").read_bytes()
