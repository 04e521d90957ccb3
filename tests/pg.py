"""A throw-away PostgreSQL server on loopback, from Debian's ``postgresql`` binaries.

The tests start their own cluster (``initdb`` in a temporary folder, a free port, trust
authentication on 127.0.0.1 only) rather than use a system one, so that they can stop and
start it for the fault tests. As root, the server runs as the ``postgres`` user.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from sdre_tune.local import free_port


def pg_bindir() -> Path | None:
    """Where initdb and pg_ctl are (``SDRE_TUNE_PG_BIN``, Debian's layout, or PATH)."""
    env = os.environ.get("SDRE_TUNE_PG_BIN")
    if env:
        return Path(env)
    found = sorted(
        glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(p.split("/")[4])
    )
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb else None


class PgServer:
    """One cluster: ``start``, ``stop``, ``url``; removed by ``destroy``."""

    def __init__(self, bindir: Path) -> None:
        self.bindir = bindir
        self.dir = Path(tempfile.mkdtemp(prefix="sdre-pg-"))
        self.data = self.dir / "data"
        self.port = free_port()  # within this test worker's range (tests/conftest.py)
        self._as: list[str] = []
        if os.geteuid() == 0:  # postgres refuses to run as root
            shutil.chown(self.dir, "postgres")
            self._as = ["runuser", "-u", "postgres", "--"]
        self._run("initdb", "-D", str(self.data), "-U", "sdre", "--auth=trust", "-E", "UTF8")

    def _run(self, tool: str, *args: str) -> None:
        subprocess.run(
            [*self._as, str(self.bindir / tool), *args],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            cwd=self.dir,
        )

    @property
    def url(self) -> str:
        """The server's maintenance database, as a SQLAlchemy URL."""
        return f"postgresql+psycopg://sdre@127.0.0.1:{self.port}/postgres"

    def start(self) -> None:
        """Start and wait until it accepts connections."""
        opts = (
            f"-p {self.port} -k {self.dir} -c listen_addresses=127.0.0.1 -c fsync=off "
            "-c synchronous_commit=off -c full_page_writes=off -c max_connections=300"
        )
        self._run(
            "pg_ctl",
            "-D",
            str(self.data),
            "-o",
            opts,
            "-l",
            str(self.dir / "log"),
            "-w",
            "-t",
            "60",
            "start",
        )

    def stop(self) -> None:
        """Stop now (fast shutdown: open connections are cut)."""
        self._run("pg_ctl", "-D", str(self.data), "-m", "fast", "-w", "-t", "60", "stop")

    def destroy(self) -> None:
        """Stop if running and remove the cluster."""
        with contextlib.suppress(subprocess.CalledProcessError):
            self.stop()
        time.sleep(0.1)
        shutil.rmtree(self.dir, ignore_errors=True)


def started_server() -> PgServer:
    """A new, started cluster; AssertionError naming the package when there are no binaries."""
    bindir = pg_bindir()
    if bindir is None:
        raise AssertionError(
            "no PostgreSQL binaries (initdb): install Debian's postgresql (./test.sh does)"
        )
    server = PgServer(bindir)
    server.start()
    return server
