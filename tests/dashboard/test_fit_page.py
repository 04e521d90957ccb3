"""The fit page in a real browser (Chromium, Playwright) against a live ``sdre-tune serve``:
an identification job's parameters with their intervals, the held-back log against the
fitted model's run, the fitted file to download or add; the index's list of fits and its
upload form."""

from __future__ import annotations

import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Page

from sdre_tune.local import LocalService, start_service
from tests.api.test_identify_job import _log_text
from tests.dashboard.conftest import Console, plot_points

FIT = {"vehicle": "bluerov2-heavy-box", "fit": "linear_damping", "hold_out": 0.5, "name": "fitted"}


def _job(server: LocalService, job_id: int, timeout: float = 180.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        j: dict[str, Any] = server.get(f"/api/v1/jobs/{job_id}").json()
        if j["state"] not in ("queued", "running"):
            return j
        assert time.monotonic() < deadline, j
        time.sleep(0.3)


@pytest.fixture(scope="module")
def fits(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LocalService, dict[str, Any]]]:
    """A server with one worker, a completed fit and one that failed (2 evaluations: the
    output-error fit does not converge)."""
    tmp = tmp_path_factory.mktemp("fits")
    server = start_service(f"sqlite:///{tmp / 'fits.db'}", tmp, workers=1)
    log = _log_text()
    (tmp / "log.csv").write_text(log, encoding="utf-8")
    ids = {}
    for key, extra in (("done", {}), ("failed", {"max_evaluations": 2})):
        r = server.post("/api/v1/identify", json={**FIT, **extra, "log": log})
        assert r.status_code == 202, r.text
        ids[key] = r.json()["id"]
    jobs = {k: _job(server, i) for k, i in ids.items()}
    assert jobs["done"]["state"] == "completed", jobs["done"]
    assert jobs["failed"]["state"] == "failed", jobs["failed"]
    yield server, {**jobs, "log": tmp / "log.csv"}
    server.stop()


def test_a_fit_page_shows_the_parameters_and_the_logged_against_the_simulated_motion(
    fits: tuple[LocalService, dict[str, Any]], page: tuple[Page, Console]
) -> None:
    server, jobs = fits
    p, _ = page
    done = jobs["done"]
    report = done["result"]["report"]
    p.goto(f"{server.url}/fits/{done['id']}")
    p.wait_for_selector("body[data-ready='1']", timeout=60_000)
    assert p.locator("#title").inner_text() == "Fit of fitted"
    rows = p.locator("#parameters tr[data-name]")
    assert rows.count() == 6
    for i, par in enumerate(report["parameters"]):
        cells = rows.nth(i).locator("td").all_inner_texts()
        assert cells[0] == par["name"]
        # The value as the page formats it (4 significant figures) is the report's.
        assert float(cells[1]) == pytest.approx(par["value"], rel=1e-3, abs=1e-6)
        lo, hi = (float(v) for v in cells[3].strip("[]").split(","))
        assert lo <= float(cells[1]) <= hi
    # Every channel's held-back samples, logged and simulated, as the report has them.
    trace = report["held_out_trace"]
    for name in ("phi", "u", "r"):
        n = len(trace[name]["t"])
        assert 10 < n <= 600
        assert plot_points(p, f"trace-{name}") == [n, n]
    # The parameters whose start is not 0 with their intervals (the bundled Y_v, K_p and N_r
    # are 0: in the table only, and the note says so).
    nonzero = [q for q in report["parameters"] if q["start"] != 0]
    assert plot_points(p, "ratios") == [len(nonzero)]
    if len(nonzero) < 6:
        assert "whose start is 0" in p.locator("#ratio-note").inner_text()
    assert plot_points(p, "channel-fit") == [9]
    # The fitted file downloads as the job's result holds it, and adds as a vehicle.
    with p.expect_download() as info:
        p.locator("#toml-link").click()
    got = Path(info.value.path()).read_text(encoding="utf-8")
    assert got == done["result"]["vehicle_toml"]
    assert info.value.suggested_filename == "fitted.toml"
    assert tomllib.loads(got)["identification"]["parameters"][0] == "X_u"
    p.locator("#add-vehicle").click()
    p.wait_for_selector("#msg.ok")
    assert "Added: vehicle fitted" in p.locator("#msg").inner_text()
    names = [v["name"] for v in server.get("/api/v1/vehicles").json()["items"]]
    assert "fitted" in names


def test_a_failed_fit_and_a_missing_job_say_what_happened(
    fits: tuple[LocalService, dict[str, Any]], page: tuple[Page, Console]
) -> None:
    server, jobs = fits
    p, console = page
    p.goto(f"{server.url}/fits/{jobs['failed']['id']}")
    p.wait_for_selector("#msg.error")
    text = p.locator("#msg").inner_text()
    assert "did not converge" in text and jobs["failed"]["error"] in text
    assert p.locator("#result").is_hidden()
    p.goto(f"{server.url}/fits/999999")
    p.wait_for_selector("#msg.error")
    assert p.locator("#msg").inner_text() == "No job 999999."
    # The browser logs the API's 404 itself; the page's own message is above.
    console.errors = [e for e in console.errors if "/api/v1/jobs/999999" not in e]


def test_the_index_lists_the_fits_and_its_form_uploads_a_log(
    fits: tuple[LocalService, dict[str, Any]], page: tuple[Page, Console]
) -> None:
    server, jobs = fits
    p, _ = page
    p.goto(server.url + "/")
    row = p.locator(f"#fit-jobs tr[data-job='{jobs['done']['id']}']")
    row.wait_for()
    assert "completed" in row.inner_text()
    failed = p.locator(f"#fit-jobs tr[data-job='{jobs['failed']['id']}']")
    assert "did not converge" in failed.inner_text()
    row.locator("a").click()
    p.wait_for_url(f"**/fits/{jobs['done']['id']}")
    p.goto(server.url + "/")
    form = p.locator("#identify-form")
    box = "select[name=vehicle] option[value='bluerov2-heavy-box']"
    form.locator(box).wait_for(state="attached")
    form.locator("[name=log]").set_input_files(str(jobs["log"]))
    form.locator("[name=fit]").fill("linear_damping")
    form.locator("[name=hold_out]").fill("0.5")
    form.locator("[name=vehicle_name]").fill("from-form")
    form.locator("button[type=submit]").click()
    p.wait_for_url("**/fits/*")
    new_id = int(p.url.rstrip("/").split("/")[-1])
    assert new_id not in (jobs["done"]["id"], jobs["failed"]["id"])
    # The page follows the job until the fit is done.
    p.wait_for_selector("body[data-ready='1']", timeout=180_000)
    assert p.locator("#title").inner_text() == "Fit of from-form"
    job = server.get(f"/api/v1/jobs/{new_id}").json()
    ref = jobs["done"]["result"]["report"]["parameters"]
    assert [q["value"] for q in job["result"]["report"]["parameters"]] == [
        q["value"] for q in ref
    ]  # the same log and settings through the form: the same fit


def test_the_form_shows_the_services_one_line_refusal(
    fits: tuple[LocalService, dict[str, Any]], page: tuple[Page, Console], tmp_path: Path
) -> None:
    server, _ = fits
    p, console = page
    bad = tmp_path / "bad.csv"
    bad.write_text(
        "t,X,Y,Z,K,M,N,phi,theta,psi,u,v,w,p,q,r,depth_m\n0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,1\n"
    )
    p.goto(server.url + "/")
    form = p.locator("#identify-form")
    box = "select[name=vehicle] option[value='bluerov2-heavy-box']"
    form.locator(box).wait_for(state="attached")
    form.locator("[name=log]").set_input_files(str(bad))
    form.locator("button[type=submit]").click()
    p.wait_for_selector("#identify-msg.error")
    assert "depth_m" in p.locator("#identify-msg").inner_text()
    # The 422 is the page's message, not a console error of its own.
    console.errors = [e for e in console.errors if "422" not in e]
