"""End to end: the real ``sdre-tune serve`` (uvicorn and worker processes) on a free port."""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from sdre_tune.local import LocalService, free_port, start_service
from tests.cli.conftest import assert_one_line_error, run_cli


@pytest.fixture
def server(db_url: str, tmp_path: Path) -> Iterator[LocalService]:
    s = start_service(db_url, tmp_path, workers=2, lease=3)
    yield s
    s.stop()
    assert "Traceback" not in s.log.read_text(), s.log.read_text()


def wait_state(
    server: LocalService, sid: int, states: tuple[str, ...], timeout: float = 180
) -> dict:  # type: ignore[type-arg]
    deadline = time.monotonic() + timeout
    while True:
        s = server.get(f"/api/v1/studies/{sid}").json()
        if s["state"] in states:
            return s  # type: ignore[no-any-return]
        assert time.monotonic() < deadline, s
        time.sleep(0.3)


def test_post_poll_export_resimulate(server: LocalService, tmp_path: Path) -> None:
    assert server.get("/healthz").json()["database"] in ("sqlite", "postgresql")
    body = {
        "name": "e2e",
        "scenarios": ["station-dist"],
        "sampler": "hill",
        "n_trials": 8,
        "seed": 3,
        "duration": 10.0,
    }
    r = server.post("/api/v1/studies", json=body)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    s = wait_state(server, sid, ("completed", "failed"))
    assert s["state"] == "completed" and s["n_done"] == 8

    best = server.get(f"/api/v1/studies/{sid}/best").json()
    y = server.get(f"/api/v1/studies/{sid}/export.yaml")
    assert y.status_code == 200
    gains = tmp_path / "tuned.yaml"
    gains.write_text(y.text)
    assert yaml.safe_load(y.text)["provenance"]["sampler"] == "hill"

    proc = run_cli(
        "simulate",
        "--scenario",
        "station-dist",
        "--duration",
        "10",
        "--gains",
        str(gains),
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["Q"] == best["Q"] and out["R"] == best["R"]
    # The same closed loop as the study's best trial: the same steady-state errors.
    for axis in ("x", "y", "z"):
        assert out["max_error"][axis] == pytest.approx(
            best["metrics"]["station-dist"]["max_error"][axis], rel=1e-9, abs=1e-12
        )


def test_cli_talks_to_the_service(server: LocalService, tmp_path: Path) -> None:
    url = ["--url", server.url]
    proc = run_cli(
        "studies",
        "create",
        "--name",
        "via-cli",
        "--scenario",
        "station",
        "--sampler",
        "random",
        "--trials",
        "3",
        "--seed",
        "1",
        "--duration",
        "5",
        *url,
    )
    assert proc.returncode == 0, proc.stderr
    assert "queued study 1 via-cli (3 trials)" in proc.stdout
    wait_state(server, 1, ("completed",))
    listing = run_cli("studies", "list", *url)
    assert listing.returncode == 0 and "via-cli" in listing.stdout and "completed" in listing.stdout
    show = run_cli("studies", "show", "1", "--json", *url)
    assert json.loads(show.stdout)["n_done"] == 3
    best = run_cli("studies", "best", "1", *url)
    assert "Q = diag(" in best.stdout
    out = tmp_path / "g.yaml"
    exp = run_cli("studies", "export", "1", "-o", str(out), *url)
    assert (
        exp.returncode == 0 and yaml.safe_load(out.read_text())["provenance"]["study"] == "via-cli"
    )
    assert_one_line_error(run_cli("studies", "show", "42", *url), "404: no study with id 42")
    assert_one_line_error(run_cli("studies", "cancel", "1", *url), "409")
    assert_one_line_error(
        run_cli("studies", "create", "--name", "bad", "--scenario", "moon", *url),
        "unknown scenario 'moon'",
    )
    warm = ("studies", "create", "--name", "w", "--scenario", "station", "--trials", "3")
    assert_one_line_error(run_cli(*warm, "--warm-start", "nope:2", *url), "no study named 'nope'")
    proc = run_cli(*warm, "--duration", "5", "--warm-start", "via-cli:1", *url)
    assert proc.returncode == 0, proc.stderr
    wait_state(server, 2, ("completed",))
    w = run_cli("studies", "export", "2", *url)
    assert w.returncode == 0 and "warm_start: via-cli:1" in w.stdout
    assert_one_line_error(
        run_cli("studies", "list", "--url", f"http://127.0.0.1:{free_port()}"),
        "cannot reach the service",
    )
    bad = tmp_path / "bad.yaml"
    bad.write_text("bounds: {q_x: [1, 2\n  - ::")
    assert_one_line_error(
        run_cli(
            "studies", "create", "--name", "y", "--scenario", "station", "--space", str(bad), *url
        ),
        "bad.yaml",
    )
    nan = tmp_path / "nan.yaml"
    nan.write_text("fixed: {q_x: .nan}\n")
    assert_one_line_error(
        run_cli(
            "studies", "create", "--name", "y", "--scenario", "station", "--space", str(nan), *url
        ),
        "q_x",
    )


def test_token_over_http(db_url: str, tmp_path: Path) -> None:
    s = start_service(db_url, tmp_path, workers=0, env={"SDRE_TUNE_API_TOKEN": "tok"}, lease=3)
    try:
        body = {"name": "t", "scenarios": ["station"], "n_trials": 1}
        assert s.post("/api/v1/studies", json=body).status_code == 401
        r = s.post("/api/v1/studies", json=body, headers={"Authorization": "Bearer tok"})
        assert r.status_code == 201
        assert s.get("/api/v1/studies").status_code == 200
        env_less = run_cli("studies", "cancel", "1", "--url", s.url)
        assert_one_line_error(env_less, "401")
    finally:
        s.stop()


def test_serve_rejects_a_bad_database_url(tmp_path: Path) -> None:
    assert_one_line_error(run_cli("serve", "--db", "sqlite://"), "in-memory SQLite")
    assert_one_line_error(run_cli("serve", "--db", "mysql://x/y"), "unsupported database")
    assert_one_line_error(run_cli("worker", "--db", "not a url"), "cannot parse database URL")
    assert_one_line_error(run_cli("serve", "--port", "0"), "--port")


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_workers_do_not_outlive_their_server(db_url: str, tmp_path: Path, sig: int) -> None:
    s = start_service(db_url, tmp_path, workers=2, lease=3)
    deadline = time.monotonic() + 30
    while len(workers := _children(s.proc.pid)) < 2:
        assert time.monotonic() < deadline
        time.sleep(0.2)
    s.proc.send_signal(sig)  # the server alone, not its process group
    s.proc.wait(30)
    deadline = time.monotonic() + 30
    while any(_alive(w) for w in workers):
        assert time.monotonic() < deadline, "a worker outlived its server"
        time.sleep(0.2)


def test_certify_commands_run_as_jobs_on_the_service(server: LocalService, tmp_path: Path) -> None:
    url = ["--url", server.url]
    create = run_cli(
        "studies",
        "create",
        "--name",
        "cert",
        "--scenario",
        "station",
        "--sampler",
        "random",
        "--trials",
        "2",
        "--seed",
        "1",
        "--duration",
        "5",
        *url,
    )
    assert create.returncode == 0, create.stderr
    wait_state(server, 1, ("completed",))
    # studies certify: a job, followed to its end; the report is stored with the trial.
    cert = run_cli("studies", "certify", "1", "0", "--conditions", "16", "--json", *url)
    assert cert.returncode == 0, cert.stderr
    report = json.loads(cert.stdout)
    assert report["conditions"] == 16 and report["seed"] == 2  # the study's seed + 1
    stored = server.get("/api/v1/studies/1/trials/0/certification").json()
    assert stored["gains"] == {k: v for k, v in report["gains"].items()}
    queued = run_cli("studies", "certify", "1", "0", "--conditions", "8", "--no-wait", *url)
    assert queued.returncode == 0 and "queued job" in queued.stdout
    # certify --server: the same report as the local command, to the last digit.
    gains = tmp_path / "g.yaml"
    assert run_cli("studies", "export", "1", "-o", str(gains), *url).returncode == 0
    args = (
        "certify",
        str(gains),
        "--scenario",
        "station",
        "--duration",
        "5",
        "--conditions",
        "24",
        "--seed",
        "9",
        "--json",
    )
    local = run_cli(*args)
    remote = run_cli(*args, "--server", server.url)
    assert local.returncode == 0 and remote.returncode == 0, remote.stderr
    a, b = json.loads(local.stdout), json.loads(remote.stdout)
    assert [g["metrics"] for g in a["gains"].values()] == [
        g["metrics"] for g in b["gains"].values()
    ]
    assert_one_line_error(
        run_cli("studies", "certify", "1", "0", "--conditions", "0", *url), "conditions"
    )
    assert_one_line_error(run_cli("studies", "certify", "9", "0", *url), "404: no study with id 9")
    assert_one_line_error(
        run_cli("studies", "certify", "1", "0", "--spec", "depth<=1", *url), "depth"
    )
