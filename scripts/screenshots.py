"""Take the dashboard screenshots in docs/ from a live service with real studies.

    python scripts/screenshots.py            # writes docs/images/dashboard-*.png
    python scripts/screenshots.py --fit      # only the fit page (dashboard-fit.png)

Starts ``sdre-tune serve`` on a free port with a fresh SQLite file, runs three studies (a
spiral-path hill climb, a multi-objective station-dist study, and one left running), waits
for the first two, then shoots the studies list, a study page and the Pareto front in
Debian's headless Chromium; and the fit page of an identification (a 120 s excitation plan
flown on ``examples/my-rov.toml``, identified from the bundled BlueROV2 Heavy).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import httpx
from playwright.sync_api import sync_playwright

from sdre_tune.local import CHROMIUM, CHROMIUM_ARGS, start_service

ROOT = Path(__file__).resolve().parent.parent
STUDIES = [
    {
        "name": "spiral-path-hill",
        "scenarios": ["spiral-path"],
        "sampler": "hill",
        "n_trials": 120,
        "seed": 1,
    },
    {
        "name": "station-dist-nsga2",
        "scenarios": ["station-dist"],
        "sampler": "nsga2",
        "n_trials": 120,
        "seed": 1,
        "objective": {"kind": "multi"},
    },
    {"name": "spiral-tpe", "scenarios": ["spiral"], "sampler": "tpe", "n_trials": 2000, "seed": 0},
]


def fit_log() -> str:
    """A 120 s excitation plan flown on ``examples/my-rov.toml`` and logged."""
    from sim_core.idlog import log_of_run, log_text
    from sim_core.idplan import excitation_plan
    from sim_core.mission import scenario_from_mission
    from sim_core.simulate import simulate
    from sim_core.vehicle import load_params

    plan = excitation_plan(load_params("bluerov2-heavy-box"), "bluerov2-heavy-box", seconds=120.0)
    plant = str(ROOT / "examples" / "my-rov.toml")
    return log_text(log_of_run(simulate(scenario_from_mission(plan).with_overrides(plant=plant))))


def fit_shot(url: str, out: Path) -> None:
    """Identify ``fit_log`` on the service and shoot its fit page."""
    body = {"vehicle": "bluerov2-heavy-box", "name": "my-rov", "hold_out": 0.25, "log": fit_log()}
    job = httpx.post(url + "/api/v1/identify", json=body, timeout=60).raise_for_status().json()
    while httpx.get(f"{url}/api/v1/jobs/{job['id']}", timeout=30).json()["state"] in (
        "queued",
        "running",
    ):
        time.sleep(1)
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        page = b.new_page(viewport={"width": 1400, "height": 900})
        page.goto(f"{url}/fits/{job['id']}")
        page.wait_for_selector("body[data-ready='1']")
        page.wait_for_timeout(1000)
        page.screenshot(path=out / "dashboard-fit.png", full_page=True)
        b.close()


def main() -> None:
    out = ROOT / "docs" / "images"
    if "--fit" in sys.argv[1:]:
        with tempfile.TemporaryDirectory() as tmp:
            server = start_service(f"sqlite:///{tmp}/shots.db", Path(tmp), workers=1)
            try:
                fit_shot(server.url, out)
            finally:
                server.stop()
        print("wrote docs/images/dashboard-fit.png")
        return
    with tempfile.TemporaryDirectory() as tmp:
        server = start_service(f"sqlite:///{tmp}/shots.db", Path(tmp), workers=2)
        url = server.url
        try:
            for body in STUDIES:
                httpx.post(url + "/api/v1/studies", json=body, timeout=30).raise_for_status()
            while True:
                items = httpx.get(url + "/api/v1/studies", timeout=30).json()["items"]
                if all(s["state"] == "completed" for s in items if s["name"] != "spiral-tpe"):
                    break
                time.sleep(1)
            time.sleep(8)  # let the running study show progress
            with sync_playwright() as p:
                b = p.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
                page = b.new_page(viewport={"width": 1400, "height": 900})
                page.goto(url + "/")
                page.wait_for_selector("#studies tbody tr")
                page.screenshot(path=out / "dashboard-studies.png", full_page=True)
                ids = {s["name"]: s["id"] for s in items}
                page.goto(f"{url}/studies/{ids['spiral-path-hill']}")
                page.wait_for_function("document.querySelectorAll('#error-table tr').length > 6")
                # The parallel coordinates are drawn once scrolled to (study.js).
                page.locator("#weights").scroll_into_view_if_needed()
                page.wait_for_function("(document.getElementById('weights').data || []).length")
                page.wait_for_timeout(1500)
                page.screenshot(path=out / "dashboard-study.png", full_page=True)
                page.goto(f"{url}/studies/{ids['station-dist-nsga2']}")
                page.wait_for_function("(document.getElementById('pareto').data || []).length")
                page.wait_for_timeout(1500)
                page.locator("#pareto-card").screenshot(path=out / "dashboard-pareto.png")
                b.close()
            fit_shot(url, out)
        finally:
            server.stop()
    shots = ("studies", "study", "pareto", "fit")
    print("wrote", *(f"docs/images/dashboard-{n}.png" for n in shots))


if __name__ == "__main__":
    main()
