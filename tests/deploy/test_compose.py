"""docker-compose.yml and the Dockerfile: their structure, and their topology run for real.

No Docker engine runs here, so the compose file is checked as data, and then the same
topology runs without Docker: a PostgreSQL server (the ``postgres`` service), the ``api``
service's command and a ``worker`` service scaled to 3, each with the environment the compose
file gives it (the host ``postgres`` becomes the local server's address).
"""

from __future__ import annotations

import os
import re
import subprocess
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
import sqlalchemy as sa
import yaml

from sdre_tune.local import free_port, sdre_tune_command, wait_healthy
from tests.pg import PgServer, started_server

ROOT = Path(__file__).resolve().parents[2]


def compose() -> dict[str, Any]:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())  # type: ignore[no-any-return]


def interpolate(value: str, env: dict[str, str]) -> str:
    """Compose's ${VAR:-default} and ${VAR}."""

    def sub(m: re.Match[str]) -> str:
        name, default = m.group(1), m.group(3)
        got = env.get(name)
        return got if got else (default or "")

    return re.sub(r"\$\{([A-Z_][A-Z0-9_]*)(:-([^}]*))?\}", sub, value)


def test_compose_structure() -> None:
    c = compose()
    s = c["services"]
    assert set(s) == {"postgres", "api", "worker"}
    pg = s["postgres"]
    assert pg["image"].startswith("postgres:")
    assert any(v.endswith(":/var/lib/postgresql/data") for v in pg["volumes"])
    assert pg["volumes"][0].split(":")[0] in c["volumes"]
    assert "pg_isready" in " ".join(pg["healthcheck"]["test"])
    for name in ("api", "worker"):
        svc = s[name]
        assert svc["depends_on"]["postgres"]["condition"] == "service_healthy"
        env = svc["environment"]
        assert (
            env["SDRE_TUNE_DB"].startswith("postgresql://")
            and "@postgres:5432/" in env["SDRE_TUNE_DB"]
        )
        assert svc["build"] == "." and svc["image"] == s["api"]["image"]
    # Scalable: no fixed container name or host port on the workers.
    assert "container_name" not in s["worker"] and "ports" not in s["worker"]
    assert s["worker"]["command"][:2] == ["sdre-tune", "worker"]
    assert s["api"]["command"][:2] == ["sdre-tune", "serve"] and "--workers" in s["api"]["command"]
    assert s["api"]["ports"] == ["127.0.0.1:8000:8000"]  # loopback unless changed on purpose
    assert (ROOT / s["api"]["build"] / "Dockerfile").exists()


def test_dockerfile_installs_and_runs_the_service() -> None:
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11", text, re.M)
    for pkg in ("sim_core", "tuner", "api", "sdre_tune"):
        assert f"COPY {pkg} ./{pkg}" in text
    assert "pip install -c requirements/constraints.txt ." in text and "USER sdre" in text
    assert "COPY requirements ./requirements" in text
    assert '"sdre-tune", "serve"' in text and "HEALTHCHECK" in text


@pytest.fixture
def pg_for_compose() -> Any:
    server = started_server()
    engine = sa.create_engine(server.url, isolation_level="AUTOCOMMIT")
    with engine.connect() as conn:
        conn.execute(sa.text("ALTER ROLE sdre PASSWORD 'sdre'"))
        conn.execute(sa.text("CREATE DATABASE sdre"))
    engine.dispose()
    yield server
    server.destroy()


def test_the_compose_topology_runs_without_docker(pg_for_compose: PgServer, tmp_path: Path) -> None:
    c = compose()
    port = free_port()
    procs: list[subprocess.Popen[bytes]] = []

    def start(service: str, replace_port: bool = False) -> None:
        svc = c["services"][service]
        env = {k: interpolate(str(v), {}) for k, v in svc["environment"].items()}
        env["SDRE_TUNE_DB"] = env["SDRE_TUNE_DB"].replace(
            "@postgres:5432/", f"@127.0.0.1:{pg_for_compose.port}/"
        )
        env["SDRE_TUNE_LEASE_SECONDS"] = "5"
        cmd = [str(x) for x in svc["command"]]
        if replace_port:
            cmd = [str(port) if a == "8000" else a for a in cmd]
            cmd = ["127.0.0.1" if a == "0.0.0.0" else a for a in cmd]
        log = (tmp_path / f"{service}-{len(procs)}.log").open("w")
        procs.append(
            subprocess.Popen(
                [*sdre_tune_command(), *cmd[1:]] if cmd[0] == "sdre-tune" else cmd,
                env={**os.environ, **env},
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        )

    try:
        start("api", replace_port=True)
        url = f"http://127.0.0.1:{port}"
        wait_healthy(url, procs[0], tmp_path / "api-0.log")
        for _ in range(3):  # docker compose up --scale worker=3
            start("worker")
        body = {
            "name": "compose",
            "scenarios": ["station"],
            "sampler": "random",
            "n_trials": 30,
            "duration": 5.0,
        }
        http = httpx.Client(timeout=30)  # one client (and SSL context) for every poll
        r = http.post(url + "/api/v1/studies", json=body)
        assert r.status_code == 201, r.text
        deadline = time.monotonic() + 180
        while (s := http.get(url + "/api/v1/studies/1").json())["state"] != "completed":
            assert time.monotonic() < deadline, s
            time.sleep(0.5)
        assert s["n_done"] == 30 and s["n_lost"] == 0
        health = http.get(url + "/healthz").json()
        http.close()
        assert health["database"] == "postgresql" and health["workers"] == 3
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(60)
    logs = "".join(f.read_text() for f in tmp_path.glob("*.log"))
    assert "Traceback" not in logs, logs
