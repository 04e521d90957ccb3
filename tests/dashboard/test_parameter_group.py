"""A parameter group added by a plugin, with no project file changed, end to end: through a
real ``sdre-tune serve`` (its workers import the plugin too) and drawn in Chromium."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from playwright.sync_api import Page

from sdre_tune.local import LocalService, start_service
from tests.dashboard.conftest import Console, wait_study
from tuner import candidate as cd

PLUGIN = '''
"""A toy parameter group: the thruster lag the loop flies."""
from tuner.candidate import Entry, Group, register

register(Group(
    "toylag",
    "Thruster lag (a plugin's group)",
    (Entry("tau", "s", "first-order lag of every axis", 0.02, 0.4, 0.1),),
    apply=lambda sc, v: sc.with_overrides(thruster_lag=[v["tau"]]),
))
'''


@pytest.fixture(scope="module")
def plugin(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    d = tmp_path_factory.mktemp("plugin")
    (d / "toylag_plugin.py").write_text(PLUGIN)
    yield d
    cd._REGISTRY.pop("toylag", None)
    cd._LOADED.discard("toylag_plugin")
    sys.modules.pop("toylag_plugin", None)


@pytest.fixture(scope="module")
def live(plugin: Path) -> Iterator[LocalService]:
    env = {
        cd.PLUGINS_ENV: "toylag_plugin",
        "PYTHONPATH": os.pathsep.join([str(plugin), os.environ.get("PYTHONPATH", "")]),
    }
    server = start_service(f"sqlite:///{plugin / 'g.db'}", plugin, workers=1, env=env)
    yield server
    server.stop()


def test_a_plugin_group_is_listed_searched_stored_returned_exported_and_drawn(
    live: LocalService, plugin: Path, page: tuple[Page, Console], tmp_path: Path
) -> None:
    meta = live.get("/api/v1/meta").json()
    groups = {g["name"]: g for g in meta["groups"]}
    assert list(groups)[:1] == ["gains"] and len(groups["gains"]["entries"]) == 18
    assert groups["toylag"]["entries"] == [
        {
            "name": "tau",
            "unit": "s",
            "help": "first-order lag of every axis",
            "low": 0.02,
            "high": 0.4,
            "default": 0.1,
            "log": True,
        }
    ]
    body = {
        "name": "grp",
        "scenarios": ["station"],
        "sampler": "random",
        "n_trials": 8,
        "seed": 5,
        "duration": 3.0,
        "groups": ["toylag"],
        "pruner": "none",
    }
    r = live.post("/api/v1/studies", json=body)
    assert r.status_code == 201, r.text
    s = wait_study(live, "grp")
    assert s["entries"][-1] == "toylag.tau" and len(s["entries"]) == 19
    # Searched and stored: every trial drew its own lag, and stored what it flew.
    items = live.get(f"/api/v1/studies/{s['id']}/trials", params={"limit": 100}).json()["items"]
    assert len(items) == 8
    taus = [t["params"]["toylag.tau"] for t in items]
    assert len(set(taus)) == 8 and all(0.02 <= x <= 0.4 for x in taus)
    for t in items:
        assert t["groups"] == {"toylag": {"tau": t["params"]["toylag.tau"]}}
    assert next(t for t in items if t["paper"])["groups"]["toylag"]["tau"] == 0.1
    # Returned by /best and written in the export.
    best = live.get(f"/api/v1/studies/{s['id']}/best").json()
    best_trial = next(t for t in items if t["number"] == best["trial"])
    assert best["groups"] == best_trial["groups"]
    doc = yaml.safe_load(live.get(f"/api/v1/studies/{s['id']}/export.yaml").text)
    assert doc["toylag"] == best["groups"]["toylag"] and doc["Q"] == best["Q"]
    # The summary's lines carry the group's value after the 18 weights.
    summary = live.get(f"/api/v1/studies/{s['id']}/summary").json()
    line = next(p for p in summary["top"] if p["number"] == best["trial"])
    assert line["weights"][18] == best["groups"]["toylag"]["tau"]

    # Drawn on the study page: a row of the gains table and an axis of the weights chart.
    p, _ = page
    p.goto(f"{live.url}/studies/{s['id']}")
    p.locator("#gains-table").filter(has_text="toylag.tau").wait_for(timeout=30_000)
    row = p.locator("#gains-table tr", has_text="toylag.tau").inner_text()
    assert f"{best['groups']['toylag']['tau']:.4g}"[:4] in row and "0.1" in row
    p.locator("#weights").scroll_into_view_if_needed()
    p.wait_for_function("(document.getElementById('weights').data || []).length === 1")
    labels = p.evaluate("document.getElementById('weights').data[0].dimensions.map(d => d.label)")
    assert labels[18] == "toylag.tau" and labels[-1] == "log10 objective"
    values = p.evaluate("document.getElementById('weights').data[0].dimensions[18].values")
    assert sorted(values) == sorted(
        t["params"]["toylag.tau"] for t in items if t["state"] == "complete"
    )
