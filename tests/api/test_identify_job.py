"""Identification over REST (``POST /identify``): the log uploaded in the body (its own size
bound, larger than other routes'), checked at once (422, one line), fitted by a worker as a
job whose result is the CLI's report and fitted vehicle file; the fitted file uploads as a
vehicle."""

from __future__ import annotations

import dataclasses
import functools
import json
import tomllib
from typing import Any

from fastapi.testclient import TestClient

from sdre_tune.cli import main
from tests.api.conftest import run_worker
from tests.sim_core.test_identify import hidden_vehicle

V1 = "/api/v1"


@functools.cache
def _log_text() -> str:
    """A 90 s plan flown on a hidden vehicle, logged (the same for every test)."""
    import tempfile
    from pathlib import Path

    from sim_core.idlog import log_of_run, log_text
    from sim_core.idplan import excitation_plan
    from sim_core.mission import scenario_from_mission
    from sim_core.simulate import simulate
    from sim_core.vehicle import load_params, vehicle_toml

    d = Path(tempfile.mkdtemp())
    (d / "h.toml").write_text(vehicle_toml(dataclasses.replace(hidden_vehicle(4), name="h4")))
    plan = excitation_plan(load_params("bluerov2-heavy-box"), "bluerov2-heavy-box", seconds=90.0)
    sc = scenario_from_mission(plan).with_overrides(plant=str(d / "h.toml"), noise_seed=4)
    return log_text(log_of_run(simulate(sc)))


@functools.cache
def _cli_report() -> dict[str, Any]:
    """``sdre-tune identify``'s report on the log, with the fit of ``BODY``: the command line
    does not depend on the service's database, so both backends' tests compare with one run."""
    import tempfile
    from pathlib import Path

    d = Path(tempfile.mkdtemp())
    (d / "log.csv").write_text(_log_text())
    code = main(["identify", str(d / "log.csv"), "--vehicle", "bluerov2-heavy-box",
                 "--fit", "linear_damping", "--name", "fitted", "--hold-out", "0.5",
                 "-o", str(d / "cli.toml"), "--report", str(d / "r.json")])  # fmt: skip
    assert code == 0
    report: dict[str, Any] = json.loads((d / "r.json").read_text())
    return report


BODY: dict[str, Any] = {
    "vehicle": "bluerov2-heavy-box",
    "fit": "linear_damping",
    "name": "fitted",
    "hold_out": 0.5,  # half the work of the default's fit; the checks are the same
}


def test_a_log_uploaded_is_identified_by_a_worker(client: TestClient, db_url: str) -> None:
    text = _log_text()
    assert len(text.encode()) > 256 * 1024  # over the other routes' body limit
    r = client.post(f"{V1}/identify", json={**BODY, "log": text})
    assert r.status_code == 202, r.text
    job = r.json()
    run_worker(db_url)
    done = client.get(job["url"]).json()
    assert done["state"] == "completed", done
    report, toml_text = done["result"]["report"], done["result"]["vehicle_toml"]
    assert [p["name"] for p in report["parameters"]] == ["X_u", "Y_v", "Z_w", "K_p", "M_q", "N_r"]
    doc = tomllib.loads(toml_text)
    assert doc["name"] == "fitted" and doc["identification"]["parameters"][0] == "X_u"
    # The same fit as the command line's, on the same log.
    cli = _cli_report()
    assert [p["value"] for p in cli["parameters"]] == [p["value"] for p in report["parameters"]]
    # The fitted file is a vehicle the service takes.
    up = client.post(f"{V1}/vehicles", json={"toml": toml_text})
    assert up.status_code == 201, up.text


def test_bad_identifications_are_422_in_one_line(client: TestClient) -> None:
    text = _log_text()
    lines = text.splitlines()
    head = lines[0].split(",")
    v = head.index("v")
    flat = [lines[0]] + [
        ",".join(c if j != v or not c else "0" for j, c in enumerate(r.split(",")))
        for r in lines[1:]
    ]
    cases = [
        ({"log": text.replace("t,phi", "time,phi", 1)}, "unknown column 'time'"),
        ({"log": "\n".join(lines[:3000] + lines[3100:])}, "a gap"),
        ({"log": "\n".join(flat), "fit": "all"}, "sway not excited"),
        ({"log": text, "vehicle": "no-such"}, "no vehicle 'no-such'"),
        ({"log": text, "fit": "X_u,Q"}, "--fit: unknown 'Q'"),
        ({"log": text, "hold_out": 0.9}, "hold_out"),
    ]
    for change, needle in cases:
        r = client.post(f"{V1}/identify", json={**BODY, **change})
        assert r.status_code == 422, (needle, r.text)
        detail = json.dumps(r.json())
        assert needle in detail, (needle, detail)
    big = "x" * (300 * 1024)
    r = client.post(f"{V1}/certify", json={"scenario": "station", "Q": [1] * 12, "R": [1] * 6,
                                           "label": big})  # fmt: skip
    assert r.status_code == 413  # the other routes keep their bound


def _commands_log(text: str) -> str:
    """The log with its wrench columns renamed to the commands'. Not the commands the loop
    sent, but a log of that shape: what the checks read."""
    head, _, rest = text.partition("\n")
    cols = [c + "_cmd" if c in ("X", "Y", "Z", "K", "M", "N") else c for c in head.split(",")]
    return ",".join(cols) + "\n" + rest


def test_a_log_of_commands_needs_its_actuator_model(client: TestClient, db_url: str) -> None:
    text = _log_text()
    cmd = _commands_log(text)
    lag = {"thruster_lag": [0.1], "delay": 0.02}
    for change, needle in (
        ({"log": cmd}, "give the actuator model"),
        ({"log": cmd, "actuators": {"delay": 0.015}}, "not a whole number of the log's steps"),
        ({"log": cmd, "actuators": {"thruster_lag": [20]}}, "thruster_lag must be between"),
        ({"log": cmd, "actuators": {"thruster_lag": [0.1, 0.1]}}, "a lag and a rate limit"),
        ({"log": text, "actuators": lag}, "for a log of commands only"),
        ({"log": cmd, "actuators": {"lag": 0.1}}, "extra_forbidden"),
        # The actuator model is the box's: a start that flies thrusters takes the wrench.
        ({"log": cmd, "actuators": lag, "vehicle": "bluerov2-heavy"}, "flies thrusters"),
    ):
        r = client.post(f"{V1}/identify", json={**BODY, **change})
        assert r.status_code == 422, (needle, r.text)
        assert needle in json.dumps(r.json()), (needle, r.text)
    r = client.post(f"{V1}/identify", json={**BODY, "log": cmd, "actuators": lag})
    assert r.status_code == 202, r.text
    if not db_url.startswith("sqlite"):
        return  # the worker's fit is the same on either database: run once
    run_worker(db_url)
    done = client.get(r.json()["url"]).json()
    assert done["state"] == "completed", done
    # The worker's fit is the library's on the same log with the same actuator model.
    from sim_core.identification import identify_vehicle
    from sim_core.idlog import Actuators, parse_log
    from sim_core.vehicle import load_params

    want = identify_vehicle(
        parse_log(cmd),
        load_params("bluerov2-heavy-box"),
        ("X_u", "Y_v", "Z_w", "K_p", "M_q", "N_r"),
        hold_out=0.5,
        actuators=Actuators(delay=0.02, lag=(0.1,) * 6),
    )
    got = [p["value"] for p in done["result"]["report"]["parameters"]]
    assert got == list(want.values)
