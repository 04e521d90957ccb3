"""The dashboard in a real browser: Debian's headless Chromium driven by Playwright, against a
live ``sdre-tune serve`` with studies running.

Chromium must be installed (``./test.sh`` installs Debian's ``chromium`` when it can); these
tests fail, rather than skip, when it is missing, unless ``SDRE_TUNE_SKIP_BROWSER=1``.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from playwright.sync_api import Page, Route

from sdre_tune.local import LocalService, start_service
from tests.dashboard.conftest import Console, plot_points, wait_study
from tuner.study import StudySpec


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalService]:
    """A server with one worker: a long study running, a short one and a multi-objective one."""
    tmp = tmp_path_factory.mktemp("dash")
    server = start_service(f"sqlite:///{tmp / 'dash.db'}", tmp, workers=1, lease=3)
    for body in (
        # Done first (queue order), so their pages have everything to show.
        {
            "name": "path-hill",
            "scenarios": ["spiral-path"],
            "sampler": "hill",
            "n_trials": 12,
            "seed": 1,
            "duration": 20.0,
        },
        {
            "name": "station-mo",
            "scenarios": ["station-dist"],
            "sampler": "nsga2",
            "n_trials": 12,
            "seed": 1,
            "duration": 10.0,
            "objective": {"kind": "multi"},
        },
        {
            "name": "robust",
            "scenarios": ["station-real"],
            "sampler": "random",
            "n_trials": 4,
            "seed": 3,
            "duration": 5.0,
            "conditions": {"k": 3},
            "pruner": "none",
        },
        # An adversarial robust study: a search at trial 2, the best flown again at 3.
        {
            "name": "robust-adv",
            "scenarios": ["station-real"],
            "sampler": "random",
            "n_trials": 5,
            "seed": 3,
            "duration": 5.0,
            "conditions": {"k": 2, "adversarial": {"every": 2, "budget": 4, "max_added": 1}},
            "pruner": "none",
        },
        # A mission of its own on the BlueROV2 Heavy (inline), its baseline from Bryson's rule.
        {
            "name": "rov-survey",
            "missions": [_survey(duration=12.0)],
            "sampler": "hill",
            "n_trials": 6,
            "seed": 1,
        },
        # Still running while the tests look at it.
        {
            "name": "long-run",
            "scenarios": ["spiral"],
            "sampler": "random",
            "n_trials": 3000,
            "seed": 2,
            "duration": 5.0,
        },
    ):
        r = server.post("/api/v1/studies", json=body)
        assert r.status_code == 201, r.text
    yield server
    server.stop()


ROOT = Path(__file__).parents[2]


def _survey(name: str = "rov-survey-mission", duration: float = 12.0) -> dict[str, Any]:
    doc: dict[str, Any] = yaml.safe_load((ROOT / "examples" / "bluerov2-survey.yaml").read_text())
    doc.update(name=name, duration=duration)
    return doc


def test_studies_list_advances_live(live: LocalService, page: tuple[Page, Console]) -> None:
    p, _ = page
    long_run = wait_study(live, "long-run", "running")
    p.goto(live.url + "/")
    bar = p.locator("tr", has=p.locator("a", has_text="long-run")).locator("[role=progressbar]")
    bar.wait_for()
    first = int(bar.get_attribute("aria-valuenow") or 0)
    # No reload: the page polls the API and the bar moves by itself.
    p.wait_for_function(
        """([name, first]) => [...document.querySelectorAll('#studies tbody tr')]
            .some(tr => tr.textContent.includes(name) && Number(
                tr.querySelector('[role=progressbar]').getAttribute('aria-valuenow')) > first)""",
        arg=["long-run", first],
        timeout=30_000,
    )
    assert int(bar.get_attribute("aria-valuenow") or 0) > first
    assert bar.get_attribute("aria-valuemax") == "3000"
    row = p.locator("tr", has=p.locator("a", has_text="long-run"))
    assert "running" in row.inner_text() and "random" in row.inner_text()
    assert p.locator("#health").inner_text().startswith("sqlite")
    # The name links to the study's page.
    row.locator("a", has_text="long-run").click()
    p.wait_for_url(f"**/studies/{long_run['id']}")
    p.locator("#title").filter(has_text="long-run").wait_for()


def test_study_page_plots_and_yaml(
    live: LocalService, page: tuple[Page, Console], tmp_path: Path
) -> None:
    p, _ = page
    s = wait_study(live, "path-hill")
    p.goto(f"{live.url}/studies/{s['id']}")
    p.wait_for_function(
        "document.querySelectorAll('#error-table tbody tr').length >= 6", timeout=30_000
    )
    history = plot_points(p, "history")
    assert history[0] + 1 >= s["n_complete"] >= 2 and history[1] >= 2  # trials, best so far
    assert history[2] == 1  # the paper's gains, marked
    # The parallel coordinates are below the fold (and the observer's 200 px margin): drawn
    # once scrolled to (study.js).
    top = p.evaluate("document.getElementById('weights').getBoundingClientRect().top")
    assert top > 900 + 200, top
    assert p.evaluate("(document.getElementById('weights').data || []).length") == 0
    p.locator("#weights").scroll_into_view_if_needed()
    p.wait_for_function("(document.getElementById('weights').data || []).length === 1")
    assert plot_points(p, "weights") == [s["n_complete"]]
    for plot in ("path", "pos-errors", "ang-errors", "forces", "moments"):
        points = plot_points(p, plot)
        assert points and all(n >= 40 for n in points), (plot, points)  # 20 s at 2 Hz
    # A box loop has no thrusters to show; its saturation row says it counts the axes.
    assert p.locator("#thruster-table").is_hidden()
    assert "command axes at the box" in p.locator("#error-table").inner_text()
    # The thruster limits are drawn on the forces plot.
    assert p.evaluate("document.getElementById('forces').layout.shapes.length") == 6
    table = p.locator("#error-table").inner_text()
    assert "x m" in table and "paper's gains" in table
    best = live.get(f"/api/v1/studies/{s['id']}/best").json()
    assert f"best (trial {best['trial']})" in p.locator("#gains").inner_text()

    with p.expect_download() as info:
        p.locator("#yaml-link").click()
    path = tmp_path / "best.yaml"
    info.value.save_as(path)
    doc = yaml.safe_load(path.read_text())
    assert doc["Q"] == best["Q"] and doc["R"] == best["R"]
    assert doc["provenance"]["study"] == "path-hill"
    assert info.value.suggested_filename == "path-hill.yaml"
    with p.expect_download() as info:
        p.locator("#ros2-link").click()
    assert info.value.suggested_filename == "path-hill.ros2.yaml"
    info.value.save_as(tmp_path / "best.ros2.yaml")
    ros = yaml.safe_load((tmp_path / "best.ros2.yaml").read_text())
    assert ros["sdre_controller"]["ros__parameters"]["Q"] == best["Q"]


def test_study_page_shows_its_figures_before_the_chart_library_has_loaded(
    live: LocalService, page: tuple[Page, Console]
) -> None:
    """The facts and the best gains do not wait for Plotly (study.html loads it async): with
    its request held, they are on the page; once it is let through, the charts draw."""
    p, _ = page
    s = wait_study(live, "path-hill")
    held: list[Route] = []
    p.route("**/assets/plotly.min.js", held.append)
    # Not until "load": that waits for the async script too.
    p.goto(f"{live.url}/studies/{s['id']}", wait_until="domcontentloaded")
    p.locator("#gains-table").wait_for()
    best = live.get(f"/api/v1/studies/{s['id']}/best").json()
    assert f"best (trial {best['trial']})" in p.locator("#gains").inner_text()
    assert f"{s['n_complete']} complete" in p.locator("#facts").inner_text()
    assert held and p.evaluate("typeof window.Plotly") == "undefined"
    assert p.evaluate("(document.getElementById('history').data || []).length") == 0
    held[0].continue_()
    p.wait_for_function("(document.getElementById('history').data || []).length > 0")
    p.locator("#weights").scroll_into_view_if_needed()
    p.wait_for_function("(document.getElementById('weights').data || []).length === 1")


def test_the_served_plotly_has_the_traces_the_pages_draw(
    live: LocalService, page: tuple[Page, Console]
) -> None:
    """The committed bundle (scripts/plotly-bundle/build.sh) registers scatter, box and
    parcoords, and is the small one (the full plotly.min.js is 4.8 MB)."""
    p, _ = page
    r = live.get("/assets/plotly.min.js")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/javascript")
    assert len(r.content) < 2_000_000
    p.goto(f"{live.url}/studies/1")
    p.wait_for_function("window.Plotly !== undefined")
    traces = p.evaluate("Object.keys(Plotly.PlotSchema.get().traces).sort()")
    assert {"scatter", "box", "parcoords"} <= set(traces), traces


def test_pareto_front_for_multi_objective(live: LocalService, page: tuple[Page, Console]) -> None:
    p, _ = page
    s = wait_study(live, "station-mo")
    p.goto(f"{live.url}/studies/{s['id']}")
    p.locator("#pareto-card").wait_for(state="visible")
    p.wait_for_function("(document.getElementById('pareto').data || []).length === 3")
    others, front, paper = plot_points(p, "pareto")
    # The page's front is the server's (without the paper's trial, drawn as its own star).
    # Whether any candidate joins the paper on the front depends on the search: in a CI run
    # on a slow machine none did, so the test compares with the server, not with ">= 1".
    members = live.get(f"/api/v1/studies/{s['id']}/summary").json()["front"]
    assert len(members) >= 1
    assert front == sum(1 for m in members if not m.get("paper"))
    assert paper == 1 and others + front + paper == s["n_complete"]


def test_optuna_dashboard_shows_the_study(live: LocalService, page: tuple[Page, Console]) -> None:
    p, _ = page
    p.goto(live.url + "/optuna")
    p.wait_for_url("**/dashboard**")
    p.get_by_text("path-hill").first.wait_for(timeout=30_000)
    p.get_by_text("station-mo").first.wait_for()
    # Each study page links to its study there.
    s = wait_study(live, "path-hill")
    p.goto(f"{live.url}/studies/{s['id']}")
    link = p.locator("#optuna-link")
    p.wait_for_function(
        "document.getElementById('optuna-link').getAttribute('href').startsWith('/dashboard/studies/')"
    )
    link.click()
    p.wait_for_url("**/dashboard/studies/**")
    p.get_by_text("path-hill").first.wait_for(timeout=30_000)
    p.get_by_text("path-hill (id=").first.wait_for(timeout=30_000)
    # Its own plots (history, importance, ...) render from its API on the same storage.
    p.wait_for_function("document.querySelectorAll('.js-plotly-plot').length >= 2", timeout=30_000)


def test_launch_and_cancel_from_the_page(live: LocalService, page: tuple[Page, Console]) -> None:
    p, console = page
    p.goto(live.url + "/")
    form = p.locator("#launch")
    form.locator("[name=name]").fill("from-browser")
    form.locator("[name=scenarios]").select_option(["station"])
    form.locator("[name=sampler]").select_option("ga")
    form.locator("[name=n_trials]").fill("500")
    form.locator("button[type=submit]").click()
    p.locator("#launch-msg a", has_text="from-browser").wait_for()
    row = p.locator("tr", has=p.locator("a", has_text="from-browser"))
    row.wait_for()
    row.locator("button", has_text="cancel").click()
    row.locator(".state.cancelled").wait_for(timeout=10_000)
    # A bad launch shows the service's message, not a broken page.
    form.locator("[name=name]").fill("from-browser")
    form.locator("button[type=submit]").click()
    p.locator("#launch-msg.error", has_text="exists").wait_for()
    # A robust study from the form: K conditions, the worst of them, pruned over conditions.
    form.locator("[name=name]").fill("robust-from-browser")
    form.locator("[name=scenarios]").select_option(["station-real"])
    form.locator("[name='conditions.k']").fill("4")
    form.locator("[name='conditions.aggregate']").select_option("worst")
    form.locator("[name=pruner]").select_option("wilcoxon")
    form.locator("button[type=submit]").click()
    p.locator("#launch-msg a", has_text="robust-from-browser").wait_for()
    created = [
        s for s in live.get("/api/v1/studies").json()["items"] if s["name"] == "robust-from-browser"
    ]
    assert created[0]["spec"]["conditions"]["k"] == 4
    assert created[0]["spec"]["conditions"]["aggregate"] == "worst"
    assert created[0]["spec"]["pruner"] == "wilcoxon"
    live.post(f"/api/v1/studies/{created[0]['id']}/cancel")
    # Chromium logs the refused request itself; that one is expected, nothing else is.
    console.errors = [e for e in console.errors if "409" not in e]


def test_robust_study_page_shows_conditions_and_certification(
    live: LocalService, page: tuple[Page, Console]
) -> None:
    p, _ = page
    s = wait_study(live, "robust")
    best = live.get(f"/api/v1/studies/{s['id']}/best").json()
    p.goto(f"{live.url}/studies/{s['id']}")
    p.wait_for_function("(document.getElementById('cond-position').data || []).length === 2")
    # One box per gain set, one point per condition; the note names the worst condition.
    counts = p.evaluate("document.getElementById('cond-variation').data.map(t => t.y.length)")
    assert counts == [3, 3]
    note = p.locator("#robust-note").inner_text()
    assert "3 conditions" in note and "worst condition" in note
    assert "no certification yet" in p.locator("#cert-table").inner_text()
    # The page's certify control queues the job and follows it to the end.
    p.fill("#certify-n", "3")
    p.fill("#certify-spec", "position<=1")
    p.click("#certify-run")
    p.locator("#certify-status", has_text="completed: 3 conditions").wait_for(timeout=120_000)
    p.locator("#cert-table", has_text="certified on 3 held-out conditions").wait_for()
    jobs = live.get("/api/v1/jobs", params={"kind": "certify"}).json()["items"]
    assert jobs[0]["state"] == "completed"
    assert jobs[0]["target"] == {"study": s["id"], "trial": best["trial"]}
    assert "violation probability" in p.locator("#cert-table").inner_text()
    # One unit per quantity: the command's variation in kN/s in the boxes and the table.
    assert "variation median (kN/s)" in p.locator("#cert-table").inner_text()
    assert "N/s)" not in p.locator("#cert-table").inner_text().replace("kN/s)", "")
    # Every setting of the study is stated, K, the aggregation and the pruner among them.
    settings = p.locator("#settings")
    for path, value in (
        ("conditions.k", "3"),
        ("conditions.aggregate", "cvar"),
        ("conditions.alpha", "0.2"),
        ("pruner", "none"),
        ("duration", "5"),
    ):
        row = settings.locator(f"tr[data-setting='{path}']")
        assert value in row.locator("td").nth(2).inner_text(), path
    shown = settings.locator("tbody tr").evaluate_all("rs => rs.map(r => r.dataset.setting)")
    for key in StudySpec.model_fields:  # a setting, or the settings under it
        assert any(x == key or x.startswith(key + ".") for x in shown), key
    assert "unset" in settings.locator("tr[data-setting='loop']").inner_text()
    assert "best ÷ paper" in p.locator("#error-table").inner_text()
    assert "saturated steps (%)" in p.locator("#error-table").inner_text()


def test_an_adversarial_study_page_shows_the_conditions_found_and_a_worst_case(
    live: LocalService, page: tuple[Page, Console]
) -> None:
    p, _ = page
    s = wait_study(live, "robust-adv")
    (found,) = live.get(f"/api/v1/studies/{s['id']}").json()["added_conditions"]
    p.goto(f"{live.url}/studies/{s['id']}")
    row = p.locator("#added-table tr[data-added='1']")
    row.wait_for()
    cells = row.locator("td").all_inner_texts()
    assert cells[1] == str(found["trial"]) and cells[2] == str(found["against"])
    assert cells[4] == "4" and "%" in cells[5]
    assert "Every 2 trials a search of 4 runs" in p.locator("#added-note").inner_text()
    assert "1 of at most 1" in p.locator("#added-note").inner_text()
    # The robust space the study searched, said on the page.
    assert "A robust study" in p.locator("#settings-note").inner_text()
    # A certification with a worst-case search, from the page.
    p.fill("#certify-n", "2")
    p.fill("#certify-worst", "4")
    p.click("#certify-run")
    p.locator("#certify-status", has_text="completed: 2 conditions").wait_for(timeout=120_000)
    worst = p.locator("#cert-table tr[data-worst='position']")
    worst.wait_for()
    assert "4 runs" in worst.inner_text()


def test_the_form_shows_a_robust_studys_space_defaults(
    live: LocalService, page: tuple[Page, Console]
) -> None:
    p, _ = page
    p.goto(live.url + "/")
    factor = p.locator("#launch [name='space.factor']")
    factor.wait_for()
    assert factor.get_attribute("placeholder") == "default: 1000"
    assert "nominal study" in p.locator("#launch-kind").inner_text()
    p.locator("#launch [name='conditions.k']").fill("8")
    assert factor.get_attribute("placeholder") == "robust study's default: 10"
    scale = p.locator("#launch [name='space.scale']").get_attribute("placeholder") or ""
    assert "[0.1,1000]" in scale and "robust study" in p.locator("#launch-kind").inner_text()
    p.locator("#launch [name='conditions.k']").fill("")
    assert factor.get_attribute("placeholder") == "default: 1000"


def test_launch_with_uploaded_mission_and_vehicle_files(
    live: LocalService, page: tuple[Page, Console], tmp_path: Path
) -> None:
    p, _ = page
    mission = tmp_path / "survey.yaml"
    mission.write_text(yaml.safe_dump({**_survey("browser-survey", 5.0), "vehicle": "browser-rov"}))
    vehicle = tmp_path / "rov.toml"
    vehicle.write_text(
        (ROOT / "sim_core" / "data" / "bluerov2-heavy.toml")
        .read_text()
        .replace('name = "bluerov2-heavy"', 'name = "browser-rov"')
    )
    p.goto(live.url + "/")
    form = p.locator("#launch")
    form.locator("[name=name]").fill("from-files")
    form.locator("[name=vehicle_file]").set_input_files(str(vehicle))
    form.locator("[name=mission_file]").set_input_files(str(mission))
    form.locator("[name=n_trials]").fill("3")
    form.locator("button[type=submit]").click()
    p.locator("#launch-msg a", has_text="from-files").wait_for()
    s = next(i for i in live.get("/api/v1/studies").json()["items"] if i["name"] == "from-files")
    assert s["scenarios"] == ["browser-survey"] and s["missions"][0]["name"] == "browser-survey"
    assert s["vehicle"]["name"] == "browser-rov"
    # Both files are stored by hash and listed for the next launch.
    meta = live.get("/api/v1/meta").json()
    assert any(v["name"] == "browser-rov" for v in meta["vehicles"])
    assert meta["missions"][0]["hash"] == s["missions"][0]["hash"]
    live.post(f"/api/v1/studies/{s['id']}/cancel")


def test_mission_study_page_draws_the_path_and_depth(
    live: LocalService, page: tuple[Page, Console]
) -> None:
    p, _ = page
    s = wait_study(live, "rov-survey")
    p.goto(f"{live.url}/studies/{s['id']}")
    p.wait_for_function("(document.getElementById('depth').data || []).length === 3")
    names = p.evaluate("document.getElementById('path').data.map(t => t.name)")
    assert names == ["reference", "best", "baseline"]
    # The reference's x-y path is the survey: legs 0 to 8 m north, 2 m apart eastwards.
    ref_y = p.evaluate("document.getElementById('path').data[0].y")
    assert min(ref_y) >= -1e-9 and max(ref_y) <= 4.0 + 1e-9
    depth = p.evaluate("document.getElementById('depth').data[0].y")
    assert all(abs(z - 5.0) < 1e-9 for z in depth)
    facts = p.locator("#facts").inner_text()
    assert "rov-survey-mission" in facts and "baseline's gains" in facts
    # The survey flies the Heavy's eight thrusters: the best trial's per-thruster saturation
    # and peak thrust, beside the baseline's, are the ones the service stored.
    best = live.get(f"/api/v1/studies/{s['id']}/best").json()
    figures = best["metrics"]["rov-survey-mission"]["thrusters"]
    table = p.locator("#thruster-table")
    table.wait_for()
    cells = p.evaluate(
        """[...document.querySelectorAll('#thruster-table tbody tr')]
            .map(tr => [...tr.children].map(td => td.textContent))"""
    )
    assert [c[0] for c in cells] == figures["names"] == [f"T{i}" for i in range(1, 9)]
    for row, at, peak in zip(cells, figures["saturated"], figures["peak"], strict=True):
        assert float(row[1]) == pytest.approx(100 * at, rel=5e-3, abs=1e-6)
        assert float(row[3]) == pytest.approx(peak, rel=5e-3)
    assert "some thruster at its limit" in table.locator("caption").inner_text()
    assert "any thruster at its limit" in p.locator("#error-table").inner_text()


def test_study_page_polls_only_what_changed(live: LocalService, page: tuple[Page, Console]) -> None:
    p, _ = page
    s = wait_study(live, "long-run", "running")
    since: list[int] = []
    whole: list[str] = []
    inflight = {"now": 0, "most": 0}

    def ours(req: Any) -> bool:
        return f"/studies/{s['id']}/summary?" in req.url  # type: ignore[no-any-return]

    def started(req: Any) -> None:
        if f"/studies/{s['id']}/trials?" in req.url:
            whole.append(req.url)
        if ours(req):
            since.append(int(req.url.split("since=")[1].split("&")[0]))
            inflight["now"] += 1
            inflight["most"] = max(inflight["most"], inflight["now"])

    def ended(req: Any) -> None:
        if ours(req):
            inflight["now"] -= 1

    p.on("request", started)
    p.on("requestfinished", ended)
    p.on("requestfailed", ended)
    p.goto(f"{live.url}/studies/{s['id']}")
    deadline = time.monotonic() + 30
    while len(since) < 4 and time.monotonic() < deadline:
        p.wait_for_timeout(500)
    assert len(since) >= 4, since
    # The first poll reads from the start; later ones only what was counted since.
    assert since[0] == 0 and all(b >= a > 0 for a, b in itertools.pairwise(since[1:])), since
    assert since[-1] > 0
    assert inflight["most"] == 1  # never two polls at once
    assert whole == []  # the page never pages through the trials


@pytest.fixture(scope="module")
def big(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LocalService, int, str]]:
    """A server whose one study holds 20,012 trials: 12 run for real through its worker (the
    paper's trial and the best among them), then 20,000 added in bulk (``tests/bulk.py``)."""
    from tests.bulk import grow_study

    tmp = tmp_path_factory.mktemp("big")
    url = f"sqlite:///{tmp / 'big.db'}"
    server = start_service(url, tmp, workers=1)
    body = {
        "name": "big",
        "scenarios": ["station"],
        "sampler": "random",
        "n_trials": 12,
        "seed": 5,
        "duration": 5.0,
    }
    r = server.post("/api/v1/studies", json=body)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    wait_study(server, "big")
    grow_study(url, sid, 20_000)
    yield server, sid, url
    server.stop()


def test_a_20000_trial_study_page_draws_sampled_charts_and_true_figures(
    big: tuple[LocalService, int, str], page: tuple[Page, Console]
) -> None:
    import optuna

    from tuner import storage as st

    server, sid, url = big
    # The truth read with the service's own reader, which the tests hold equal to Optuna's
    # (tests/tuner/test_trials_page.py): Optuna's ORM read of the 20,012 trials was most of
    # this test's time (30 s on the README's Intel machine against 9 s).
    trials, _ = st.trials_page(optuna.storages.RDBStorage(url), "big", 0, 10**9)
    assert len(trials) == 20_012
    ran = [t for t in trials if t.state.name == "COMPLETE" and "failure" not in t.user_attrs]
    best = min(ran, key=lambda t: t.value)  # type: ignore[arg-type,return-value]
    states = {k: sum(1 for t in trials if t.state.name == k) for k in ("COMPLETE", "PRUNED")}
    failed = len(trials) - states["PRUNED"] - len(ran)
    p, _ = page
    t0 = time.monotonic()
    p.goto(f"{server.url}/studies/{sid}")
    p.wait_for_function(
        "document.querySelectorAll('#error-table tbody tr').length >= 6", timeout=30_000
    )
    p.locator("#weights").scroll_into_view_if_needed()
    p.wait_for_function("(document.getElementById('weights').data || []).length === 1")
    print(f"20,012-trial study page: charts and best run drawn in {time.monotonic() - t0:.2f} s")
    # The charts say they are sampled, and are bounded.
    note = p.locator("#history-note").inner_text()
    assert note.startswith("sampled: every improvement and 1 in 16 of the 20,012"), note
    assert "sampled" in p.locator("#weights-note").inner_text()
    points, _curve, paper = plot_points(p, "history")
    assert 1000 <= points <= 2000 + 50 and paper == 1
    assert plot_points(p, "weights")[0] <= 300 + 50
    # The best-so-far curve ends at the study's true best, and the facts say it and the counts.
    last = p.evaluate("document.getElementById('history').data[1].y.slice(-1)[0]")
    assert last == pytest.approx(best.value)
    facts = p.locator("#facts").inner_text()
    assert f"(trial {best.number})" in facts
    assert f"{len(ran)} complete, {states['PRUNED']} pruned, {failed} failed" in facts
    assert f"best (trial {best.number})" in p.locator("#gains").inner_text()
    # Before a user opens it in optuna-dashboard, the page says what that costs.
    assert "loads all 20,012 trials" in p.locator("#optuna-note").inner_text()
