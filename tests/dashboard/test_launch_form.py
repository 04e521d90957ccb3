"""The launch form against the study spec's schema: every setting of ``StudySpec`` (nested
ones too: the objective's weights, the conditions, the loop) has a field, in one of the four
sections, with its help and unit; and a study launched from it holds exactly what was set,
nothing the form did not show."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from playwright.sync_api import Page

from sdre_tune.local import LocalService, start_service
from tests.dashboard.conftest import Console
from tuner.study import StudySpec

SECTIONS = {"tune", "search", "robust", "objective"}


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalService]:
    tmp = tmp_path_factory.mktemp("form")
    server = start_service(f"sqlite:///{tmp / 'form.db'}", tmp, workers=1)
    yield server
    server.stop()


def _leaves(schema: dict[str, Any], root: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Every setting's path (``conditions.alpha``) and its schema; a model's fields are
    settings, the model itself is not."""
    defs = root.get("$defs") or root.get("components", {}).get("schemas", {})

    def deref(s: dict[str, Any]) -> dict[str, Any]:
        while "$ref" in s:
            s = defs[s["$ref"].rsplit("/", 1)[-1]]
        if "anyOf" in s:
            xs = [x for x in s["anyOf"] if x.get("type") != "null"]
            if len(xs) == 1:
                return deref(xs[0])
        return s

    out: dict[str, Any] = {}
    for key, raw in schema["properties"].items():
        path = f"{prefix}{key}"
        s = deref(raw)
        if s.get("type") == "object" and "properties" in s:
            out.update(_leaves(s, root, path + "."))
        else:
            out[path] = raw
    return out


def _form_fields(p: Page) -> dict[str, dict[str, str]]:
    return p.evaluate(  # type: ignore[no-any-return]
        """() => Object.fromEntries([...document.querySelectorAll('#launch-fields label.field')]
            .map(l => [l.dataset.path, {
                section: l.closest('fieldset.section').dataset.group,
                help: l.querySelector('.help').textContent,
                unit: (l.querySelector('.unit') || {}).textContent || '',
                visible: l.offsetParent !== null }]))"""
    )


def test_every_setting_of_the_spec_has_a_field(
    live: LocalService, page: tuple[Page, Console]
) -> None:
    p, _ = page
    p.goto(live.url + "/")
    p.locator("#launch label.field[data-path='conditions.alpha']").wait_for()
    form = _form_fields(p)
    spec = StudySpec.model_json_schema()
    spec_leaves = _leaves(spec, spec)
    assert len(spec_leaves) > 50
    missing = sorted(set(spec_leaves) - set(form))
    assert missing == [], f"settings of StudySpec with no field on the form: {missing}"
    # The service's own schema of the request (what the form is made from) says the same.
    api = live.get("/openapi.json").json()
    assert set(_leaves(api["components"]["schemas"]["StudyIn"], api)) == set(spec_leaves)
    for path, f in form.items():
        assert f["visible"], path
        assert f["section"] in SECTIONS, path
        assert f["help"].strip(), f"{path} has no help"
    for schema in (spec, api["components"]["schemas"]["StudyIn"]):
        for key, s in schema["properties"].items():
            assert s.get("x-group") in SECTIONS, key
    assert form["conditions.alpha"]["section"] == "robust"
    assert form["objective.weights.variation"]["section"] == "objective"
    assert form["n_trials"]["section"] == "search"
    assert form["loop.delay"]["section"] == "tune"
    # Units where the quantity has one.
    assert "s" in form["duration"]["unit"] and "m/s" in form["conditions.current"]["unit"]
    # The pruner offers what the spec allows, wilcoxon included, as /meta does.
    options = p.locator("#launch [name=pruner] option").all_inner_texts()
    assert {"median", "halving", "wilcoxon", "none"} <= set(options)
    assert "wilcoxon" in live.get("/api/v1/meta").json()["pruners"]
    # Every scenario is listed at once, with a hint that several can be chosen.
    n = len(live.get("/api/v1/meta").json()["scenarios"])
    sel = p.locator("#launch select[name=scenarios]")
    assert sel.locator("option").count() == n and int(sel.get_attribute("size") or 0) >= min(n, 12)
    assert "several" in form["scenarios"]["help"]
    # The name's format is said before the browser refuses it.
    assert "letters, digits" in (p.locator("#launch [name=name]").get_attribute("title") or "")


def test_a_launched_study_holds_what_was_set_and_nothing_else(
    live: LocalService, page: tuple[Page, Console]
) -> None:
    p, _ = page
    p.goto(live.url + "/")
    form = p.locator("#launch")
    form.locator("label.field[data-path='conditions.alpha']").wait_for()
    form.locator("[name=name]").fill("every-section")
    form.locator("[name=scenarios]").select_option(["station-real"])
    form.locator("[name=sampler]").select_option("random")
    form.locator("[name=n_trials]").fill("2")
    form.locator("[name=seed]").fill("7")
    form.locator("[name=duration]").fill("3")
    form.locator("[name='space.factor']").fill("100")
    form.locator("[name='space.fixed']").fill('{"r_K": 100}')
    form.locator("[name='loop.delay']").fill("0.02")
    form.locator("[name='conditions.k']").fill("3")
    form.locator("[name='conditions.alpha']").fill("0.5")
    form.locator("[name='objective.weights.variation']").fill("0.5")
    form.locator("[name=pruner]").select_option("none")
    with p.expect_request(lambda r: r.url.endswith("/api/v1/studies") and r.method == "POST") as rq:
        form.locator("button[type=submit]").click()
    sent = rq.value.post_data_json
    assert sent == {
        "name": "every-section",
        "scenarios": ["station-real"],
        "sampler": "random",
        "n_trials": 2,
        "seed": 7,
        "duration": 3,
        "space": {"factor": 100, "fixed": {"r_K": 100}},
        "loop": {"delay": 0.02},
        "conditions": {"k": 3, "alpha": 0.5},
        "objective": {"weights": {"variation": 0.5}},
        "pruner": "none",
    }
    p.locator("#launch-msg a", has_text="every-section").wait_for()
    s = next(i for i in live.get("/api/v1/studies").json()["items"] if i["name"] == "every-section")
    spec = s["spec"]
    assert spec["pruner"] == "none" and spec["conditions"]["k"] == 3
    assert spec["conditions"]["alpha"] == 0.5 and spec["conditions"]["aggregate"] == "cvar"
    assert spec["objective"]["weights"]["variation"] == 0.5 and spec["loop"]["delay"] == 0.02


def test_bad_json_in_a_field_is_said_on_the_page(
    live: LocalService, page: tuple[Page, Console]
) -> None:
    p, _ = page
    p.goto(live.url + "/")
    form = p.locator("#launch")
    form.locator("label.field[data-path='space.fixed']").wait_for()
    form.locator("[name=name]").fill("bad-json")
    form.locator("[name='space.fixed']").fill("{r_K: 100")
    form.locator("button[type=submit]").click()
    p.locator("#launch-msg.error", has_text="space.fixed: not JSON").wait_for()
