"""The REST API with FastAPI's TestClient on a real database, with in-process workers."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest
import yaml
from fastapi.testclient import TestClient

from api.app import MAX_BODY, create_app
from api.responses import finite
from api.settings import Settings
from sim_core import Gains, get_scenario, load_gains
from sim_core.controller import SDREController
from sim_core.vehicle import Vehicle
from tests.api.conftest import SMALL, post_study, run_worker

V1 = "/api/v1"


def _problem(r, status: int, needle: str) -> None:  # type: ignore[no-untyped-def]
    """A JSON error with the right code and a message that names the problem."""
    assert r.status_code == status, r.text
    body = r.json()
    assert isinstance(body["detail"], str) and "\n" not in body["detail"]
    assert needle in body["detail"], body["detail"]
    assert "Traceback" not in r.text


# -- health and docs ------------------------------------------------------------------------
def test_healthz_and_openapi(client: TestClient) -> None:
    h = client.get("/healthz").json()
    assert h["status"] == "ok" and h["studies"]["queued"] == 0
    assert client.get(f"{V1}/healthz").status_code == 200
    schema = client.get("/openapi.json").json()
    for path in (
        "/api/v1/studies",
        "/api/v1/studies/{study_id}",
        "/api/v1/studies/{study_id}/cancel",
        "/api/v1/studies/{study_id}/best",
        "/api/v1/studies/{study_id}/trials",
        "/api/v1/studies/{study_id}/trials/{number}/trajectory",
        "/api/v1/studies/{study_id}/export.yaml",
        "/api/v1/simulate",
    ):
        assert path in schema["paths"], path
    assert client.get("/docs").status_code == 200


# -- the whole flow -------------------------------------------------------------------------
def test_study_lifecycle(client: TestClient, db_url: str) -> None:
    s = post_study(client, "life", n_trials=5)
    assert s["state"] == "queued" and s["id"] >= 1 and s["n_trials"] == 5
    assert client.get(f"{V1}/studies/{s['id']}").json()["state"] == "queued"

    assert run_worker(db_url) == 5
    s = client.get(f"{V1}/studies/{s['id']}").json()
    assert s["state"] == "completed", s
    assert s["n_done"] == 5 and s["n_running"] == 0
    assert s["n_complete"] + s["n_pruned"] + s["n_failed"] == 5
    assert s["paper_value"] is not None and s["best_value"] <= s["paper_value"]
    assert s["elapsed_s"] > 0 and s["finished_at"] is not None

    page = client.get(f"{V1}/studies/{s['id']}/trials").json()
    assert page["total"] == 5 and len(page["items"]) == 5
    t0 = page["items"][0]
    assert t0["paper"] and t0["state"] == "complete" and t0["has_trajectory"]
    assert len(t0["Q"]) == 12 and len(t0["R"]) == 6 and t0["duration_s"] > 0
    assert t0["metrics"]["station"]["max_error"]["x"] >= 0
    assert t0["values"] == [pytest.approx(s["paper_value"])]

    best = client.get(f"{V1}/studies/{s['id']}/best").json()
    assert best["trial"] == s["best_trial"] and best["value"] == pytest.approx(s["best_value"])
    assert len(best["Q"]) == 12 and len(best["R"]) == 6
    # K is the controller's gain at the scenario's target state, recomputed here.
    sc = get_scenario("station")
    x_ref = sc.reference_trajectory(np.zeros(1))[0]
    K = (
        SDREController(Vehicle.load("proteo"), Gains(tuple(best["Q"]), tuple(best["R"])))
        .gains_at(x_ref)
        .K
    )
    assert np.allclose(np.array(best["K"]), K, rtol=1e-9, atol=1e-12)
    assert best["K_state"] == pytest.approx(list(x_ref))

    # Trajectory: stored for the paper's trial, simulated on demand for the others.
    for n in range(5):
        tr = client.get(f"{V1}/studies/{s['id']}/trials/{n}/trajectory")
        if page["items"][n]["state"] == "fail":
            continue
        assert tr.status_code == 200, tr.text
        run = tr.json()["scenarios"]["station"]
        assert len(run["t"]) == len(run["eta"]) == len(run["tau"]) == 11  # 5 s at 2 Hz
        assert run["eta_ref"][0][:3] == [3.0, 2.0, 1.0]
    rows = list(
        csv.reader(
            io.StringIO(
                client.get(
                    f"{V1}/studies/{s['id']}/trials/0/trajectory", params={"format": "csv"}
                ).text
            )
        )
    )
    assert rows[0][:3] == ["scenario", "t", "x"] and len(rows) == 12

    y = client.get(f"{V1}/studies/{s['id']}/export.yaml")
    assert y.status_code == 200 and y.headers["content-type"].startswith("application/yaml")
    assert 'filename="life.yaml"' in y.headers["content-disposition"]
    doc = yaml.safe_load(y.text)
    assert doc["Q"] == best["Q"] and doc["provenance"]["study"] == "life"


def test_gains_file_of_export_loads(client: TestClient, db_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    s = post_study(client, "exp", n_trials=2)
    run_worker(db_url)
    p = tmp_path / "g.yaml"
    p.write_text(client.get(f"{V1}/studies/{s['id']}/export.yaml").text)
    best = client.get(f"{V1}/studies/{s['id']}/best").json()
    assert list(load_gains(p).q) == best["Q"]
    r = client.get(f"{V1}/studies/{s['id']}/export.yaml", params={"trial": 0})
    assert yaml.safe_load(r.text)["provenance"]["trial"] == 0


def test_export_formats_over_rest(client: TestClient, db_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    s = post_study(client, "fmt", n_trials=2)
    run_worker(db_url)
    url = f"{V1}/studies/{s['id']}/export"
    plain = yaml.safe_load(client.get(url).text)
    ros = client.get(url, params={"format": "ros2", "node": "/rov/pilot"})
    assert ros.status_code == 200 and ros.headers["content-type"].startswith("application/yaml")
    assert 'filename="fmt.ros2.yaml"' in ros.headers["content-disposition"]
    params = yaml.safe_load(ros.text)["/rov/pilot"]["ros__parameters"]
    assert params["Q"] == plain["Q"] and params["R"] == plain["R"]
    assert json.loads(params["provenance"])["study"] == "fmt"
    js = client.get(url, params={"format": "json"})
    assert js.headers["content-type"].startswith("application/json")
    assert {k: v for k, v in js.json().items() if k != "provenance"} == {
        k: v for k, v in plain.items() if k != "provenance"
    }
    bad = client.get(url, params={"format": "xml"})
    assert bad.status_code == 422 and "detail" in bad.json()
    _problem(client.get(url, params={"format": "ros2", "node": "9lives"}), 422, "ROS 2 node")


def test_listing_is_paged_newest_first(client: TestClient) -> None:
    ids = [post_study(client, f"p{i}")["id"] for i in range(5)]
    page = client.get(f"{V1}/studies", params={"limit": 2}).json()
    assert page["total"] == 5 and [s["id"] for s in page["items"]] == ids[::-1][:2]
    page = client.get(f"{V1}/studies", params={"limit": 2, "offset": 4}).json()
    assert [s["id"] for s in page["items"]] == [ids[0]]
    assert client.get(f"{V1}/studies", params={"state": "queued"}).json()["total"] == 5
    assert client.get(f"{V1}/studies", params={"state": "completed"}).json()["total"] == 0


def test_cancel(client: TestClient, db_url: str) -> None:
    s = post_study(client, "c1", n_trials=50)
    r = client.post(f"{V1}/studies/{s['id']}/cancel")
    assert r.status_code == 200 and r.json()["state"] == "cancelled"
    assert run_worker(db_url) == 0  # a cancelled study gets no trial
    _problem(client.post(f"{V1}/studies/{s['id']}/cancel"), 409, "cancelled")
    done = post_study(client, "c2", n_trials=1)
    run_worker(db_url)
    _problem(client.post(f"{V1}/studies/{done['id']}/cancel"), 409, "completed")
    _problem(client.post(f"{V1}/studies/999/cancel"), 404, "no study with id 999")


def test_multi_objective_best_has_the_front(client: TestClient, db_url: str) -> None:
    s = post_study(client, "mo", n_trials=4, sampler="nsga2", objective={"kind": "multi"})
    run_worker(db_url)
    best = client.get(f"{V1}/studies/{s['id']}/best").json()
    assert len(best["values"]) == 2 and best["pareto_front"]
    assert best["value"] == min(p["values"][0] for p in best["pareto_front"])
    y = client.get(f"{V1}/studies/{s['id']}/export.yaml")
    assert y.status_code == 200 and yaml.safe_load(y.text)["provenance"]["objective"] == "multi"


def test_simulate(client: TestClient) -> None:
    r = client.post(f"{V1}/simulate", json={"scenario": "station", "duration": 5})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["duration"] == 5.0 and not body["diverged"]
    assert len(body["trajectory"]["t"]) == 11
    paper = get_scenario("station").paper_gains
    assert body["Q"] == list(paper.q)
    r = client.post(
        f"{V1}/simulate",
        json={"scenario": "station", "duration": 2, "Q": [1e6] * 12, "R": [1.0] * 6},
    )
    assert r.status_code == 200 and r.json()["Q"] == [1e6] * 12


def test_simulate_in_the_real_loop(client: TestClient) -> None:
    loop = {"sensors": "raw", "delay": 0.02, "thruster_lag": 0.1, "current": [0.1, 0, 0]}
    r = client.post(f"{V1}/simulate", json={"scenario": "station", "duration": 3, "loop": loop})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["loop"]["delay"] == 0.02 and body["loop"]["thruster_lag"] == [0.1] * 6
    assert len(body["tau_variation"]) == 6 and len(body["tau_applied_variation"]) == 6


@pytest.mark.parametrize(
    ("loop", "needle"),
    [
        ({"sensor_noise": {"pos": -0.1}}, "sigmas must be >= 0"),
        ({"delay": 0.015}, "multiple of dt"),
        ({"thruster_lag": -1}, "thruster_lag must be between"),
        ({"perturb": {"X_foo": 1.2}}, "unknown coefficient"),
        ({"current": [1, 2]}, "current needs 3 numbers"),
        ({"plant": "../../etc/passwd"}, "unknown parameter set"),
        ({"sensors": "perfect"}, "sensors"),
        ({"sensors": "typical.toml"}, "sensors"),  # files are the CLI's, not the server's
        ({"estimator": "kalman"}, "estimator"),
        ({"command": "smith"}, "command"),
        ({"filter_q_lin": -1.0}, "filter_q_lin"),
        ({"lead_time": 20.0}, "lead_time"),
        ({"feedforward": 1.5}, "feedforward"),
        ({"solve_period": 2.0}, "solve_period"),
        ({"solve_period": 0.015}, "multiple of dt"),
    ],
)
def test_bad_loops_are_422(client: TestClient, loop: dict, needle: str) -> None:  # type: ignore[type-arg]
    _problem(client.post(f"{V1}/simulate", json={"scenario": "station", "loop": loop}), 422, needle)
    body = {"name": "bad-loop", **SMALL, "loop": loop}
    _problem(client.post(f"{V1}/studies", json=body), 422, needle)


def test_a_non_finite_loop_value_is_422(client: TestClient) -> None:
    for raw in ('{"thruster_lag": NaN}', '{"current": [Infinity, 0, 0]}'):
        content = '{"scenario": "station", "loop": ' + raw + "}"
        r = client.post(
            f"{V1}/simulate", content=content, headers={"content-type": "application/json"}
        )
        _problem(r, 422, "finite")


def test_a_study_in_the_real_loop(client: TestClient, db_url: str) -> None:
    s = post_study(client, "real", loop={"sensors": "raw", "delay": 0.02}, n_trials=3)
    assert s["spec"]["loop"]["sensors"] == "raw"
    run_worker(db_url)
    trials = client.get(f"{V1}/studies/{s['id']}/trials").json()["items"]
    done = [t for t in trials if t["state"] == "complete"]
    assert done and "tau_variation" in done[0]["metrics"]["station"]
    tr = client.get(f"{V1}/studies/{s['id']}/trials/{done[-1]['number']}/trajectory")
    assert tr.status_code == 200


def test_a_diverging_simulation_is_a_result_not_an_error(client: TestClient) -> None:
    r = client.post(
        f"{V1}/simulate",
        json={"scenario": "spiral", "duration": 10, "Q": [1e-12] * 12, "R": [1e12] * 6},
    )
    assert r.status_code == 200, r.text


# -- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ({"scenarios": ["station"]}, "name: Field required"),
        ({"name": "a/../b", "scenarios": ["station"]}, "name: Value error"),
        ({"name": "", "scenarios": ["station"]}, "name"),
        ({"name": "x" * 101, "scenarios": ["station"]}, "name"),
        ({"name": "ok", "scenarios": []}, "name at least one scenario"),
        ({"name": "ok", "scenarios": ["nowhere"]}, "unknown scenario 'nowhere'"),
        ({"name": "ok", "scenarios": ["station"], "sampler": "magic"}, "unknown sampler 'magic'"),
        ({"name": "ok", "scenarios": ["station"], "n_trials": 0}, "n_trials"),
        ({"name": "ok", "scenarios": ["station"], "n_trials": 10**9}, "n_trials"),
        ({"name": "ok", "scenarios": ["station"], "n_trials": "many"}, "n_trials"),
        ({"name": "ok", "scenarios": ["station"], "seed": -1}, "seed"),
        ({"name": "ok", "scenarios": ["station"], "duration": 0.1}, "duration"),
        ({"name": "ok", "scenarios": ["station"], "duration": 1e9}, "duration"),
        ({"name": "ok", "scenarios": ["station"], "extra": 1}, "extra"),
        ({"name": "ok", "scenarios": ["station"], "warm_start": "nosuch"}, "no study named"),
        ({"name": "ok", "scenarios": ["station"], "warm_start": "x:0"}, "between 1 and 1000"),
        ({"name": "ok", "scenarios": ["station"], "warm_start": "a b"}, "STUDY or STUDY:N"),
        ({"name": "ok", "scenarios": ["station"], "warm_start": "ok"}, "from itself"),
        (
            {"name": "ok", "scenarios": ["station"], "conditions": {"adversarial": {"budget": 2}}},
            "the worst-case budget must be between 4 and 1024",
        ),
        (
            {"name": "ok", "scenarios": ["station"], "conditions": {"adversarial": {"every": 0}}},
            "conditions.adversarial.every",
        ),
        (
            {"name": "ok", "scenarios": ["station"], "objective": {"weights": {"error": -1}}},
            "objective.weights.error",
        ),
        (
            {"name": "ok", "scenarios": ["station"], "space": {"bounds": {"q_x": [10, 1]}}},
            "q_x",
        ),
        (
            {"name": "ok", "scenarios": ["station"], "space": {"tied": [["q_x", "q_nope"]]}},
            "q_nope",
        ),
        (
            {"name": "ok", "scenarios": ["station"], "space": {"fixed": {"r_X": -3}}},
            "r_X",
        ),
        (
            {
                "name": "ok",
                "scenarios": ["station"],
                "groups": ["filter"],
                "space": {"bounds": {"filter.q_lin": [1e-9, 1]}},
            },
            "within the bounds of the loop setting filter_q_lin",
        ),
        ({"name": "ok", "scenarios": "station"}, "scenarios"),
        ([], "body"),
    ],
)
def test_create_rejects_bad_studies(client: TestClient, body: object, needle: str) -> None:
    r = client.post(f"{V1}/studies", json=body)
    _problem(r, 422, needle)
    assert client.get(f"{V1}/studies").json()["total"] == 0  # nothing half-made


def test_create_rejects_non_finite_numbers(client: TestClient) -> None:
    # JSON has no NaN; Python's parser accepts the literal, so the API must refuse it.
    raw = '{"name": "n", "scenarios": ["station"], "space": {"fixed": {"q_x": NaN}}}'
    r = client.post(f"{V1}/studies", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    raw = '{"name": "n", "scenarios": ["station"], "objective": {"weights": {"peak": Infinity}}}'
    r = client.post(f"{V1}/studies", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text


def test_create_rejects_malformed_json_and_duplicates(client: TestClient) -> None:
    r = client.post(
        f"{V1}/studies", content="{not json", headers={"content-type": "application/json"}
    )
    assert r.status_code == 422 and "json" in r.json()["detail"].lower()
    post_study(client, "dup")
    _problem(client.post(f"{V1}/studies", json={"name": "dup", **SMALL}), 409, "exists")


def test_every_response_says_the_servers_own_time(client: TestClient) -> None:
    big = '{"pad": "' + "x" * MAX_BODY + '"}'
    answers = [
        client.get(f"{V1}/studies"),
        client.get(f"{V1}/studies/999"),  # a 404
        client.post(f"{V1}/studies", content=big, headers={"content-type": "application/json"}),
        client.get("/healthz"),
    ]
    assert [r.status_code for r in answers] == [200, 404, 413, 200]
    for r in answers:
        name, _, dur = r.headers["server-timing"].partition(";dur=")
        assert name == "app" and 0.0 <= float(dur) < 60_000.0, r.headers["server-timing"]


def test_body_size_limit(client: TestClient) -> None:
    big = '{"name": "b", "scenarios": ["station"], "pad": "' + "x" * MAX_BODY + '"}'
    r = client.post(f"{V1}/studies", content=big, headers={"content-type": "application/json"})
    _problem(r, 413, "larger than")

    def chunks():  # type: ignore[no-untyped-def]
        for _ in range(40):
            yield b"x" * 10_000

    r = client.post(f"{V1}/studies", content=chunks(), headers={"content-type": "application/json"})
    _problem(r, 413, "larger than")


@pytest.mark.parametrize(
    "path",
    [
        "/studies/999",
        "/studies/999/best",
        "/studies/999/trials",
        "/studies/999/trials/0",
        "/studies/999/trials/0/trajectory",
        "/studies/999/export.yaml",
        "/studies/0",
        "/studies/99999999999999999999999",
    ],
)
def test_unknown_study_is_404(client: TestClient, path: str) -> None:
    # Every id that is a number is looked up: no row has it (0, or beyond any id), so 404.
    _problem(client.get(V1 + path), 404, "no study with id")


@pytest.mark.parametrize(
    ("path", "status", "needle"),
    [
        ("/studies/abc", 422, "study_id"),
        ("/studies?limit=0", 422, "limit"),
        ("/studies?limit=100000", 422, "limit"),
        ("/studies?offset=-1", 422, "offset"),
        ("/studies?state=../etc", 422, "state"),
        ("/studies?state=sleeping", 422, "unknown state"),
    ],
)
def test_bad_queries(client: TestClient, path: str, status: int, needle: str) -> None:
    _problem(client.get(V1 + path), status, needle)


def test_trial_queries_before_and_after_running(client: TestClient, db_url: str) -> None:
    s = post_study(client, "q", n_trials=2)
    sid = s["id"]
    _problem(client.get(f"{V1}/studies/{sid}/best"), 409, "no completed trial yet")
    _problem(client.get(f"{V1}/studies/{sid}/export.yaml"), 409, "no completed trial")
    _problem(client.get(f"{V1}/studies/{sid}/trials/7"), 404, "has no trial 7")
    run_worker(db_url)
    _problem(client.get(f"{V1}/studies/{sid}/trials/7/trajectory"), 404, "has no trial 7")
    _problem(client.get(f"{V1}/studies/{sid}/trials/-1"), 404, "has no trial -1")
    _problem(client.get(f"{V1}/studies/{sid}/best?trial=9"), 404, "has no trial 9")
    _problem(client.get(f"{V1}/studies/{sid}/best?trial=-2"), 422, "trial")
    _problem(client.get(f"{V1}/studies/{sid}/trials/0/trajectory?format=xml"), 422, "format")
    _problem(
        client.get(f"{V1}/studies/{sid}/trials/0/trajectory?scenario=spiral"),
        404,
        "no scenario 'spiral'",
    )
    _problem(client.get(f"{V1}/studies/{sid}/trials?limit=0"), 422, "limit")


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ({}, "scenario"),
        ({"scenario": "moon"}, "unknown scenario"),
        ({"scenario": "../x"}, "scenario"),
        ({"scenario": "station", "duration": 121}, "duration"),
        ({"scenario": "station", "duration": 0}, "duration"),
        ({"scenario": "station", "Q": [1.0] * 12}, "both Q and R"),
        ({"scenario": "station", "Q": [1.0] * 11, "R": [1.0] * 6}, "12 numbers"),
        ({"scenario": "station", "Q": [1.0] * 12, "R": [-1.0] * 6}, "positive"),
        ({"scenario": "station", "Q": [0.0] * 12, "R": [1.0] * 6}, "positive"),
        ({"scenario": "station", "Q": ["a"] * 12, "R": [1.0] * 6}, "Q"),
        ({"scenario": "station", "engine": "warp"}, "engine"),
        ({"scenario": "station", "trajectory_hz": 1e6}, "trajectory_hz"),
    ],
)
def test_simulate_rejects_bad_input(client: TestClient, body: dict, needle: str) -> None:  # type: ignore[type-arg]
    _problem(client.post(f"{V1}/simulate", json=body), 422, needle)


def test_simulate_rejects_infinite_weights(client: TestClient) -> None:
    raw = '{"scenario": "station", "Q": [Infinity, 1,1,1,1,1,1,1,1,1,1,1], "R": [1,1,1,1,1,1]}'
    r = client.post(f"{V1}/simulate", content=raw, headers={"content-type": "application/json"})
    _problem(r, 422, "finite")


# -- token ----------------------------------------------------------------------------------
def test_token_guards_mutating_requests(db_url: str) -> None:
    app = create_app(Settings(db_url=db_url, token="s3cret"))
    with TestClient(app, raise_server_exceptions=False) as c:
        body = {"name": "tok", **SMALL}
        _problem(c.post(f"{V1}/studies", json=body), 401, "token")
        r = c.post(f"{V1}/studies", json=body, headers={"Authorization": "Bearer wrong"})
        _problem(r, 401, "token")
        assert r.headers["www-authenticate"] == "Bearer"
        _problem(c.post(f"{V1}/simulate", json={"scenario": "station"}), 401, "token")
        _problem(c.post(f"{V1}/studies/1/cancel"), 401, "token")
        ok = {"Authorization": "Bearer s3cret"}
        r = c.post(f"{V1}/studies", json=body, headers=ok)
        assert r.status_code == 201
        # Reading needs no token.
        assert c.get(f"{V1}/studies").json()["total"] == 1
        assert c.post(f"{V1}/studies/1/cancel", headers=ok).status_code == 200


def test_no_500_on_garbage_paths(client: TestClient) -> None:
    for path in ("/api/v1/studies/1/trials/x", "/api/v1/nothing", "/api/v1/studies/%00"):
        r = client.get(path)
        assert 400 <= r.status_code < 500, (path, r.status_code)
    r = client.put(f"{V1}/studies")
    assert r.status_code == 405 and r.json()["detail"]


def test_nan_in_stored_values_is_served_as_null() -> None:
    assert finite({"a": [1.0, math.nan, math.inf], "b": {"c": -math.inf}}) == {
        "a": [1.0, None, None],
        "b": {"c": None},
    }


def test_a_robust_study_is_certified_stored_and_exported(client: TestClient, db_url: str) -> None:
    body = {"conditions": {"k": 3, "aggregate": "worst"}, "n_trials": 3, "seed": 4}
    s = post_study(client, "rob", **body)
    assert s["spec"]["conditions"]["k"] == 3
    run_worker(db_url)
    sid = s["id"]
    best = client.get(f"{V1}/studies/{sid}/best").json()
    n = best["trial"]
    _problem(client.get(f"{V1}/studies/{sid}/trials/{n}/certification"), 404, "no certification")
    r = client.post(
        f"{V1}/studies/{sid}/trials/{n}/certify",
        json={"conditions": 4, "spec": {"position": 0.5}},
    )
    assert r.status_code == 202, r.text  # a job (tests/api/test_jobs.py): the workers run it
    run_worker(db_url)
    cert = client.get(r.headers["location"]).json()["result"]
    assert cert["seed"] == 5 and cert["conditions"] == 4  # held out: the study's seed + 1
    assert set(cert["gains"]) == {"paper", f"trial {n}"}
    assert 0.0 <= cert["gains"][f"trial {n}"]["meets_spec"] <= 1.0
    stored = client.get(f"{V1}/studies/{sid}/trials/{n}/certification").json()
    assert stored["gains"] == cert["gains"]
    y = client.get(f"{V1}/studies/{sid}/export.yaml?trial={n}")
    assert yaml.safe_load(y.text)["provenance"]["certification"]["conditions"] == 4


@pytest.mark.parametrize(
    ("body", "status", "needle"),
    [
        ({"conditions": 0}, 422, "conditions"),
        ({"conditions": 10_001}, 422, "conditions"),
        ({"spec": {"depth": 1.0}}, 422, "unknown metric 'depth'"),
        ({"spec": {"position": -1.0}}, 422, ">= 0"),
        ({"seed": 4}, 422, "the study's own"),
        ({"worst_case": 1}, 422, "worst-case search takes 0"),
        ({"worst_case": 5000}, 422, "worst_case"),
    ],
)
def test_bad_certifications(
    client: TestClient,
    db_url: str,
    body: dict,
    status: int,
    needle: str,  # type: ignore[type-arg]
) -> None:
    s = post_study(client, "rob-bad", conditions={"k": 2}, n_trials=1, seed=4)
    run_worker(db_url)
    _problem(client.post(f"{V1}/studies/{s['id']}/trials/0/certify", json=body), status, needle)


def test_bad_robust_studies_are_422(client: TestClient) -> None:
    for conditions, needle in (
        ({"k": 0}, "conditions.k"),
        ({"alpha": 2}, "conditions.alpha"),
        ({"ranges": {"X_foo": 0.1}}, "X_foo"),
        ({"ranges": {"damping": -0.3}}, "[0, 1)"),
    ):
        body = {"name": "rob-422", **SMALL, "conditions": conditions}
        _problem(client.post(f"{V1}/studies", json=body), 422, needle)
