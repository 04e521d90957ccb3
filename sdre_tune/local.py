"""A real ``sdre-tune serve`` on this machine, in a subprocess: for the end-to-end and browser
tests, ``benchmarks/load.py`` and ``scripts/screenshots.py``.

``start_service`` starts it on a free port and returns once ``/healthz`` answers;
``LocalService.stop`` stops it with its workers. ``CHROMIUM_ARGS`` are the flags headless
Chromium needs on these machines (the tests and the screenshots use the same browser).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx

#: Debian's Chromium unless ``SDRE_TUNE_CHROMIUM`` names another.
CHROMIUM = os.environ.get("SDRE_TUNE_CHROMIUM", "/usr/bin/chromium")

#: Headless Chromium as root, on a machine without network: no sandbox (root), no GPU, and
#: none of the background services that reach for Google's hosts.
CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


#: Where the next ``free_port`` of a range looks first, by range.
_NEXT: dict[tuple[int, int], int] = {}


def port_range() -> tuple[int, int] | None:
    """``SDRE_TUNE_PORTS=LO-HI``: the ports this process's services take (None: any). The
    test suite gives each of its worker processes a range of its own below the system's
    ephemeral ports, so two workers never pick the same port in the moment between picking
    and binding it."""
    text = os.environ.get("SDRE_TUNE_PORTS", "").strip()
    if not text:
        return None
    try:
        lo, hi = (int(p) for p in text.split("-"))
    except ValueError:
        raise RuntimeError(f"SDRE_TUNE_PORTS must be LO-HI, got {text!r}") from None
    if not 1024 <= lo <= hi <= 65535:
        raise RuntimeError(f"SDRE_TUNE_PORTS must be within 1024-65535, got {text!r}")
    return lo, hi


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now: the system's pick, or the next free one of
    ``port_range()`` (in turn, so that a port just given up is taken again last)."""
    span = port_range()
    if span is None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return int(s.getsockname()[1])
    lo, hi = span
    n = hi - lo + 1
    start = _NEXT.get(span, lo) - lo
    for i in range(n):
        port = lo + (start + i) % n
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        _NEXT[span] = lo + (start + i + 1) % n
        return port
    raise RuntimeError(f"no free port in SDRE_TUNE_PORTS={lo}-{hi}")


def sdre_tune_command() -> list[str]:
    """The ``sdre-tune`` console script of this interpreter's environment (or ``-m``)."""
    script = Path(sys.executable).with_name("sdre-tune")
    if script.exists():
        return [str(script)]
    found = shutil.which("sdre-tune")
    return [found] if found else [sys.executable, "-m", "sdre_tune"]


class LocalService:
    """A running ``sdre-tune serve``: its process, base URL and log file."""

    def __init__(self, proc: subprocess.Popen[str], url: str, log: Path) -> None:
        self.proc = proc
        self.url = url
        self.log = log
        # One client for the service's life: ``httpx.get`` makes a client, and with it an SSL
        # context, at every call (35 ms of CPU each, measured 2026-12-25), and a test polls a
        # service hundreds of times.
        self.http = httpx.Client(timeout=30)

    def get(self, path: str, **kw: Any) -> httpx.Response:
        """GET ``path`` (30 s timeout)."""
        return self.http.get(self.url + path, **kw)

    def post(self, path: str, **kw: Any) -> httpx.Response:
        """POST ``path`` (30 s timeout)."""
        return self.http.post(self.url + path, **kw)

    def stop(self, timeout: float = 30.0) -> None:
        """Stop the server as Ctrl-C would (its workers finish their trial and exit)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self.http.close()


def start_service(
    db_url: str,
    cwd: Path,
    *,
    workers: int = 1,
    lease: float | None = None,
    env: dict[str, str] | None = None,
    timeout: float = 60.0,
) -> LocalService:
    """Start ``sdre-tune serve`` on a free port in ``cwd`` (its log is written there) and wait
    until ``/healthz`` answers. It runs in its own process group, so that a test can kill it
    together with its workers (``os.killpg``)."""
    port = free_port()
    log = cwd / f"serve-{port}.log"
    args = ["serve", "--port", str(port), "--workers", str(workers), "--db", db_url]
    if lease is not None:
        args += ["--lease", str(lease)]
    proc = subprocess.Popen(
        [*sdre_tune_command(), *args],
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        text=True,
        cwd=cwd,
        env={**os.environ, **(env or {})},
        start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, proc, log, timeout)
    except RuntimeError:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        raise
    return LocalService(proc, url, log)


def wait_healthy(url: str, proc: subprocess.Popen[Any], log: Path, timeout: float = 60) -> None:
    """Wait until ``url``/healthz answers 200; RuntimeError with the log if it never does."""
    deadline = time.monotonic() + timeout
    with httpx.Client(timeout=2) as http:  # one client for every poll (see LocalService)
        while True:
            try:
                if http.get(url + "/healthz").status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"server at {url} did not start:\n{log.read_text()}")
            time.sleep(0.2)
