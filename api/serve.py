"""``sdre-tune serve``: the API server (uvicorn) and N worker processes on one database.

The database is set up (migrations, Optuna's tables) once here, before any worker starts.
Workers are child processes running ``sdre-tune worker``; a supervisor thread starts a new
one when one dies (its claim is taken up again after the lease), and all of them are asked
to stop (SIGTERM: finish the current trial) when the server stops.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time

from api.db import check_url
from api.migrate import init_db
from api.settings import Settings

log = logging.getLogger("sdre_tune.serve")


class WorkerPool:
    """Child worker processes on ``url`` with ``lease``, restarted when they die."""

    def __init__(self, url: str, n: int, lease: float) -> None:
        self.url = url
        self.n = n
        self.lease = lease
        self.procs: list[subprocess.Popen[bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._supervise, name="workers", daemon=True)
        self.restarts = 0

    def _spawn(self) -> subprocess.Popen[bytes]:
        # The children get their settings on the command line and know their parent:
        # uvicorn re-raises SIGTERM after its shutdown, which ends this process before any
        # cleanup could stop them, so they watch for it themselves.
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sdre_tune",
                "worker",
                "--db",
                self.url,
                "--lease",
                repr(self.lease),
                "--parent-pid",
                str(os.getpid()),
            ]
        )

    def start(self) -> None:
        """Start the workers and their supervisor."""
        self.procs = [self._spawn() for _ in range(self.n)]
        self._thread.start()

    def _supervise(self) -> None:
        while not self._stop.wait(1.0):
            for i, p in enumerate(self.procs):
                if p.poll() is not None and not self._stop.is_set():
                    log.warning("worker %d exited (%s); starting another", p.pid, p.returncode)
                    self.restarts += 1
                    time.sleep(min(5.0, 0.5 * self.restarts))  # no tight crash loop
                    self.procs[i] = self._spawn()

    def stop(self, timeout: float = 20.0) -> None:
        """Ask every worker to finish its trial and exit; kill those that do not."""
        self._stop.set()
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for p in self.procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def serve(settings: Settings, host: str, port: int, workers: int | None) -> None:
    """Run the API on host:port with ``workers`` worker processes (default: one per core)."""
    import uvicorn

    from api.app import create_app

    url = check_url(settings.db_url)
    init_db(url)
    n = workers if workers is not None else (os.cpu_count() or 1)
    app = create_app(settings)
    pool = WorkerPool(url, n, settings.lease)
    pool.start()
    log.info("sdre-tune: API on http://%s:%d (docs at /docs), %d workers", host, port, n)
    try:
        uvicorn.run(app, host=host, port=port, log_level="info", access_log=False)
    finally:
        pool.stop()
