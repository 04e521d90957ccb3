"""Vehicles and missions over REST: upload, list, fetch, and studies that name them.

On both databases: uploads are validated before anything is stored (a bad file leaves
nothing), stored by content hash (the same content twice is one row), and a study that
names an uploaded mission and vehicle runs them and names them by name and hash in its
summary, trials, best and export.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from fastapi.testclient import TestClient

from sim_core import simulate
from sim_core.mission import read_mission_text, scenario_from_mission
from sim_core.vehicle import params_from_toml
from tests.api.conftest import run_worker
from tests.api.test_api import _problem

V1 = "/api/v1"
ROOT = Path(__file__).parents[2]
ROV = (ROOT / "sim_core" / "data" / "bluerov2-heavy.toml").read_text()
#: An upload with thrusters: the bundled file under another name.
THRUSTERS = ROV.replace('name = "bluerov2-heavy"', 'name = "my-thrusters"')
MY_ROV = ROV.replace('name = "bluerov2-heavy"', 'name = "my-rov"')
#: A file on a base: the bundled box variant, whose box replaces its base's thrusters.
ON_A_BASE = (
    (ROOT / "sim_core" / "data" / "bluerov2-heavy-box.toml")
    .read_text()
    .replace('name = "bluerov2-heavy-box"', 'name = "my-box"')
)
SURVEY = (ROOT / "examples" / "bluerov2-survey.yaml").read_text()


def _short_survey(vehicle: str = "my-rov", duration: float = 3.0) -> str:
    doc = yaml.safe_load(SURVEY)
    doc.update(name="my-survey", vehicle=vehicle, duration=duration)
    return yaml.safe_dump(doc)


def test_upload_list_fetch_vehicle(client: TestClient) -> None:
    r = client.post(f"{V1}/vehicles", json={"toml": MY_ROV})
    assert r.status_code == 201, r.text
    v = r.json()
    assert v["name"] == "my-rov" and len(v["hash"]) == 16 and not v["bundled"]
    assert v["summary"]["tau_max"][0] == pytest.approx(129.68, abs=0.01)  # its thrusters'
    again = client.post(f"{V1}/vehicles", json={"toml": MY_ROV})
    assert again.status_code == 200 and again.json()["hash"] == v["hash"]  # one row
    items = client.get(f"{V1}/vehicles").json()["items"]
    names = [i["name"] for i in items]
    from sim_core.vehicle import bundled_parameter_sets

    bundled_names = bundled_parameter_sets()  # the bundled first, by name, then the uploads
    assert "proteo" in bundled_names and "bluerov2-heavy-box" in bundled_names
    assert names == [*bundled_names, "my-rov"]
    for ref in (v["hash"], "my-rov"):
        got = client.get(f"{V1}/vehicles/{ref}").json()
        assert got["hash"] == v["hash"] and got["document"]["rigid_body"]["m"] == 13.5
    bundled = client.get(f"{V1}/vehicles/bluerov2-heavy").json()
    assert bundled["bundled"] and bundled["document"]["name"] == "bluerov2-heavy"
    _problem(client.get(f"{V1}/vehicles/nope"), 404, "no vehicle 'nope'")
    meta = client.get(f"{V1}/meta").json()
    assert {"name": "my-rov", "hash": v["hash"], "bundled": False} in meta["vehicles"]
    # The names the pages use come from here (sim_core.names), not a copy of their own.
    from sim_core import names

    assert meta["names"] == names.as_json() and meta["names"]["states"][1] == "xdot"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (MY_ROV.replace("m = 13.5 ", "m = -13.5 "), "rigid_body.m must be positive"),
        (MY_ROV.replace("Y_v = 0.0", "Y_v = 3.0"), "linear_damping.Y_v = 3 > 0 injects energy"),
        (MY_ROV.replace("X_udot = -6.36", "X_udot = 20.0"), "not positive definite"),
        (MY_ROV.replace("Iz = 0.37", ""), "rigid_body.Iz is missing"),
        (MY_ROV.replace("width = 0.575", "width = nan"), "size.width must be finite"),
        ("name = [", "not valid TOML"),
        (ROV, "a bundled vehicle's name"),
        (MY_ROV.replace('name = "my-rov"', 'name = "my rov!"'), "use 1-100 letters"),
        (
            THRUSTERS.replace("direction = [-0.7071, -0.7071, 0.0]", "direction = [0.5, 0, 0]"),
            "thruster 'T3': direction must be a unit vector, its length is 0.5",
        ),
        (
            THRUSTERS.replace("thrust = [-40.2, 51.5]", "thrust = [51.5, -40.2]", 1),
            "thruster 'T1': thrust must be [reverse, forward] with reverse < 0 < forward",
        ),
        (
            THRUSTERS.replace("time_constant = 0.1", "time_constant = -0.1", 1),
            "thruster 'T1': time_constant must be between 0 and 10 s",
        ),
    ],
)
def test_bad_vehicles_are_422_and_nothing_is_stored(
    client: TestClient, text: str, needle: str
) -> None:
    _problem(client.post(f"{V1}/vehicles", json={"toml": text}), 422, needle)
    items = client.get(f"{V1}/vehicles").json()["items"]
    assert all(i["bundled"] for i in items)


def test_a_vehicle_with_thrusters_uploads_and_lists_them(client: TestClient) -> None:
    r = client.post(f"{V1}/vehicles", json={"toml": THRUSTERS})
    assert r.status_code == 201, r.text
    summary = r.json()["summary"]
    assert [t["name"] for t in summary["thrusters"]] == [f"T{i}" for i in range(1, 9)]
    assert summary["tau_max"][0] == pytest.approx(129.68, abs=0.01)  # the surge capacity
    # A box on a base with thrusters replaces them whole (as the loader merges).
    r = client.post(f"{V1}/vehicles", json={"toml": ON_A_BASE})
    assert r.status_code == 201, r.text
    assert r.json()["summary"]["tau_max"] == [37.9, 37.9, 53.6, 11.7, 6.4, 10.1]
    assert not r.json()["summary"]["thrusters"]


def test_upload_mission_on_an_uploaded_vehicle(client: TestClient) -> None:
    client.post(f"{V1}/vehicles", json={"toml": MY_ROV})
    r = client.post(f"{V1}/missions", json={"yaml": _short_survey()})
    assert r.status_code == 201, r.text
    m = r.json()
    assert m["name"] == "my-survey" and m["summary"]["reference"] == "lawnmower"
    assert m["summary"]["vehicle"] == "my-rov" and m["summary"]["baseline"] == "bryson"
    assert client.post(f"{V1}/missions", json={"yaml": _short_survey()}).status_code == 200
    assert [i["name"] for i in client.get(f"{V1}/missions").json()["items"]] == ["my-survey"]
    doc = client.get(f"{V1}/missions/{m['hash']}").json()["document"]
    assert doc["reference"]["kind"] == "lawnmower"
    assert client.get(f"{V1}/meta").json()["missions"][0]["hash"] == m["hash"]


_BAD_MISSIONS = [
    ("name: bad\nreference: {kind: zigzag}\n", "unknown kind 'zigzag'"),
    (
        "name: bad\nreference:\n  kind: setpoint\n  waypoints:\n"
        "    - {position: [0, 0, 0], time: 5}\n    - {position: [1, 0, 0], time: 2}\n",
        "waypoints out of order",
    ),
    (
        "name: bad\nreference:\n  kind: samples\n  csv: |\n    t,x,y,z,phi,theta\n"
        "    0,0,0,0,0,0\n    1,1,0,0,0,0\n",
        "lacks column(s) psi",
    ),
    (
        "name: bad\nreference:\n  kind: samples\n  csv: |\n    t,x,y,z,phi,theta,psi\n"
        "    0,0,0,0,0,0,0\n    2,1,0,0,0,0,0\n    1,2,0,0,0,0,0\n",
        "time must increase",
    ),
    ("name: bad\nreference: {kind: samples, file: log.csv}\n", "put the samples inline"),
    ("name: Bad Name\nreference: {kind: helix, radius: 1, period: 10}\n", "mission name"),
    ("name: spiral\nreference: {kind: helix, radius: 1, period: 10}\n", "bundled mission"),
    (
        "name: bad\nvehicle: nowhere\nreference: {kind: helix, radius: 1, period: 10}\n",
        "no vehicle 'nowhere'",
    ),
    ("name: [\n", "malformed YAML"),
]


@pytest.mark.parametrize(("text", "needle"), _BAD_MISSIONS)
def test_bad_missions_are_422_and_nothing_is_stored(
    client: TestClient, text: str, needle: str
) -> None:
    _problem(client.post(f"{V1}/missions", json={"yaml": text}), 422, needle)
    assert client.get(f"{V1}/missions").json()["items"] == []


def test_a_study_names_an_uploaded_mission_and_vehicle(client: TestClient, db_url: str) -> None:
    v = client.post(f"{V1}/vehicles", json={"toml": MY_ROV}).json()
    m = client.post(f"{V1}/missions", json={"yaml": _short_survey()}).json()
    r = client.post(
        f"{V1}/studies",
        json={
            "name": "rov",
            "missions": [m["hash"]],
            "sampler": "random",
            "n_trials": 3,
            "seed": 2,
        },
    )
    assert r.status_code == 201, r.text
    s = r.json()
    label_v, label_m = (
        {"name": "my-rov", "hash": v["hash"]},
        {"name": "my-survey", "hash": m["hash"]},
    )
    assert (
        s["scenarios"] == ["my-survey"] and s["vehicle"] == label_v and s["missions"] == [label_m]
    )
    assert s["spec"]["missions"] == [label_m] and s["spec"]["vehicle"] == label_v  # no documents
    assert run_worker(db_url) == 3
    page = client.get(f"{V1}/studies/{s['id']}/trials").json()
    assert page["vehicle"] == label_v and page["missions"] == [label_m]
    t0 = page["items"][0]
    assert t0["paper"] and t0["state"] == "complete"
    # Trial 0 is the mission's baseline on the uploaded vehicle: the library's own run.
    sc = scenario_from_mission(
        read_mission_text(_short_survey(), "m"), vehicle=params_from_toml(MY_ROV)
    )
    lib = simulate(sc)
    assert t0["metrics"]["my-survey"]["max_error"]["x"] == pytest.approx(
        lib.metrics.max_error["x"], rel=1e-9
    )
    best = client.get(f"{V1}/studies/{s['id']}/best").json()
    assert best["vehicle"] == label_v and best["missions"] == [label_m]
    prov = yaml.safe_load(client.get(f"{V1}/studies/{s['id']}/export.yaml").text)["provenance"]
    assert prov["vehicle"] == label_v and prov["missions"] == [label_m]
    tr = client.get(f"{V1}/studies/{s['id']}/trials/1/trajectory")
    assert tr.status_code in (200, 409), tr.text


def test_a_study_carries_its_mission_inline(client: TestClient) -> None:
    doc = read_mission_text(_short_survey(vehicle="bluerov2-heavy"), "m")
    r = client.post(f"{V1}/studies", json={"name": "inline", "missions": [doc], "n_trials": 2})
    assert r.status_code == 201, r.text
    assert r.json()["missions"][0]["name"] == "my-survey"
    # The vehicle the mission names (bundled) is the one the study flies.
    assert (
        r.json()["vehicle"]["name"] == "bluerov2-heavy" and len(r.json()["vehicle"]["hash"]) == 16
    )


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ({"missions": ["nothing-here"]}, "no uploaded mission 'nothing-here'"),
        ({"scenarios": ["station"], "vehicle": "no-rov"}, "no vehicle 'no-rov'"),
        ({"missions": [{"name": "x", "reference": {"kind": "zigzag"}}]}, "unknown kind"),
        ({"scenarios": ["nowhere"]}, "unknown scenario 'nowhere'"),
        ({}, "name at least one scenario or give a mission"),
    ],
)
def test_bad_study_references_are_422(client: TestClient, body: dict, needle: str) -> None:  # type: ignore[type-arg]
    _problem(client.post(f"{V1}/studies", json={"name": "bad", **body}), 422, needle)
    assert client.get(f"{V1}/studies").json()["total"] == 0


def test_simulate_an_uploaded_mission_on_an_uploaded_vehicle(client: TestClient) -> None:
    v = client.post(f"{V1}/vehicles", json={"toml": MY_ROV}).json()
    m = client.post(f"{V1}/missions", json={"yaml": _short_survey()}).json()
    r = client.post(f"{V1}/simulate", json={"mission": m["hash"], "vehicle": v["hash"]})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["scenario"] == "my-survey" and out["vehicle"] == "my-rov"
    lib = simulate(
        scenario_from_mission(
            read_mission_text(_short_survey(), "m"), vehicle=params_from_toml(MY_ROV)
        )
    )
    assert out["max_error"]["x"] == pytest.approx(lib.metrics.max_error["x"], rel=1e-9)
    named = client.post(
        f"{V1}/simulate", json={"scenario": "station", "vehicle": "bluerov2-heavy", "duration": 3}
    )
    assert named.status_code == 200 and named.json()["vehicle"] == "bluerov2-heavy"


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ({"scenario": "station", "mission": "x"}, "scenario or mission (one of the two)"),
        ({}, "scenario or mission (one of the two)"),
        ({"mission": "nothing"}, "no uploaded mission 'nothing'"),
        ({"scenario": "station", "vehicle": "no-rov"}, "no vehicle 'no-rov'"),
    ],
)
def test_bad_simulate_references_are_422(client: TestClient, body: dict, needle: str) -> None:  # type: ignore[type-arg]
    _problem(client.post(f"{V1}/simulate", json=body), 422, needle)
