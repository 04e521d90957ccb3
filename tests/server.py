"""A real ``sdre-tune serve`` in a subprocess, for end-to-end and browser tests."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

import httpx

from tests.cli.conftest import _command


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """A running ``sdre-tune serve`` and its base URL."""

    def __init__(self, proc: subprocess.Popen[str], url: str, log: Path) -> None:
        self.proc = proc
        self.url = url
        self.log = log

    def get(self, path: str, **kw: Any) -> httpx.Response:
        return httpx.get(self.url + path, timeout=30, **kw)

    def post(self, path: str, **kw: Any) -> httpx.Response:
        return httpx.post(self.url + path, timeout=30, **kw)


def start_server(
    db_url: str, tmp_path: Path, *, workers: int = 1, env: dict[str, str] | None = None
) -> Server:
    """Start the service and wait until /healthz answers."""
    port = free_port()
    log = tmp_path / f"serve-{port}.log"
    proc = subprocess.Popen(
        [*_command(), "serve", "--port", str(port), "--workers", str(workers), "--db", db_url],
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "SDRE_TUNE_LEASE_SECONDS": "3", **(env or {})},
        start_new_session=True,  # its own process group: a test can kill it with its workers
    )
    url = f"http://127.0.0.1:{port}"
    wait_healthy(url, proc, log)
    return Server(proc, url, log)


def wait_healthy(url: str, proc: subprocess.Popen[Any], log: Path, timeout: float = 60) -> None:
    """Wait until ``url``/healthz answers 200; AssertionError with the log if it never does."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            if httpx.get(url + "/healthz", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            raise AssertionError(f"server did not start:\n{log.read_text()}")
        time.sleep(0.2)


def stop_server(server: Server) -> None:
    server.proc.send_signal(signal.SIGINT)
    try:
        server.proc.wait(30)
    except subprocess.TimeoutExpired:
        server.proc.kill()
        server.proc.wait()
