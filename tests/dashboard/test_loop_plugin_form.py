"""The launch form of a service whose machine has a loop-setting plug-in installed (the toy
of ``tests/loop_plugin.py``; no project file names it) shows the plug-in's setting with its
help and unit; a study launched from the form with it is created, checked against its bounds
(a 422 beyond them) and run by the service's worker in the plug-in's loop."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import Page

from sdre_tune.local import LocalService, start_service
from tests.dashboard.conftest import Console, wait_study
from tests.loop_plugin import install_toy


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalService]:
    tmp = tmp_path_factory.mktemp("plugin-form")
    env = install_toy(tmp / "site")
    server = start_service(f"sqlite:///{tmp / 'form.db'}", tmp, workers=1, env=env)
    yield server
    server.stop()


def test_the_form_offers_the_plugin_setting_and_the_study_flies_it(
    live: LocalService, page: tuple[Page, Console]
) -> None:
    p, _ = page
    p.goto(live.url + "/")
    form = p.locator("#launch")
    field = form.locator("label.field[data-path='loop.toy_lag']")
    field.wait_for()
    assert field.is_visible()
    assert "controller does not know of" in field.locator(".help").inner_text()
    assert field.locator(".unit").inner_text().strip() == "[s]"
    assert field.evaluate("l => l.closest('fieldset.section').dataset.group") == "tune"
    form.locator("[name=name]").fill("toy-loop")
    form.locator("[name=scenarios]").select_option(["station"])
    form.locator("[name=sampler]").select_option("random")
    form.locator("[name=n_trials]").fill("2")
    form.locator("[name=seed]").fill("3")
    form.locator("[name=duration]").fill("3")
    form.locator("[name='loop.toy_lag']").fill("0.3")
    with p.expect_request(lambda r: r.url.endswith("/api/v1/studies") and r.method == "POST") as rq:
        form.locator("button[type=submit]").click()
    assert rq.value.post_data_json["loop"] == {"toy_lag": 0.3}
    p.locator("#launch-msg a", has_text="toy-loop").wait_for()
    done = wait_study(live, "toy-loop")
    assert done["spec"]["loop"]["toy_lag"] == 0.3
    # The worker flew the toy's loop: its trials' errors are not those of the plain loop.
    plain = live.post(
        "/api/v1/studies",
        json={"name": "plain-loop", "scenarios": ["station"], "sampler": "random",
              "n_trials": 2, "seed": 3, "duration": 3},
    )  # fmt: skip
    assert plain.status_code in (200, 201, 202), plain.text
    other = wait_study(live, "plain-loop")
    assert done["best_value"] != pytest.approx(other["best_value"], rel=1e-6)
    bad = live.post(
        "/api/v1/studies",
        json={"name": "toy-bad", "scenarios": ["station"], "loop": {"toy_lag": 5}},
    )
    assert bad.status_code == 422, bad.text
    assert "toy_lag" in bad.text
