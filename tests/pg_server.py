"""A private PostgreSQL server for one test (initdb in a temporary directory, as ``.ci/run`` does), and
small tmpfs mounts: for the tests that restart the server or fill a disk."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest


def _unavailable(reason: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(f"CI is set but {reason}")
    pytest.skip(reason)


class PgServer:
    """``initdb`` + ``pg_ctl`` as the ``postgres`` user, on 127.0.0.1 and a free port."""

    def __init__(self, bin_dir: Path, root: Path, port: int) -> None:
        self.bin, self.root, self.port = bin_dir, root, port
        self.data = root / "data"
        self.url = f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres"

    def _pg_ctl(self, *args: str) -> None:
        opts = f"-c listen_addresses=127.0.0.1 -p {self.port} -k {self.root}"
        cmd = f"{self.bin}/pg_ctl -D {self.data} -o '{opts}' -l {self.root}/log -w {' '.join(args)}"
        subprocess.run(
            ["su", "postgres", "-s", "/bin/sh", "-c", cmd], check=True, capture_output=True, timeout=120
        )

    def start(self) -> None:
        self._pg_ctl("start")

    def stop(self) -> None:
        self._pg_ctl("-m", "fast", "stop")

    def restart(self) -> None:
        """``pg_ctl restart`` (fast mode: open sessions are ended, their transactions rolled back)."""
        self._pg_ctl("-m", "fast", "restart")


@contextmanager
def private_pg() -> Iterator[PgServer]:
    bins = sorted(Path("/usr/lib/postgresql").glob("*/bin"), key=lambda p: int(p.parent.name))
    if not bins or shutil.which("su") is None:
        _unavailable(
            "no PostgreSQL server binaries in /usr/lib/postgresql/*/bin (apt-get install postgresql)"
        )
    if os.geteuid() != 0:
        _unavailable("a private PostgreSQL server is started as the postgres user: the test must run as root")
    try:
        import pwd

        pwd.getpwnam("postgres")
    except KeyError:
        _unavailable("no postgres user to run a private PostgreSQL server as")
    root = Path(tempfile.mkdtemp(prefix="lqrrepro-pg-"))
    shutil.chown(root, "postgres")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = PgServer(bins[-1], root, port)
    subprocess.run(
        ["su", "postgres", "-s", "/bin/sh", "-c", f"{bins[-1]}/initdb -D {server.data} -A trust -U postgres"],
        check=True, capture_output=True, timeout=120,
    )  # fmt: skip
    server.start()
    try:
        yield server
    finally:
        try:
            server._pg_ctl("-m", "immediate", "stop")
        except subprocess.CalledProcessError:
            pass
        shutil.rmtree(root, ignore_errors=True)


@contextmanager
def tmpfs(path: Path, size: str) -> Iterator[Path]:
    """A tmpfs of ``size`` (e.g. "8m") mounted at ``path``; the test is skipped, with mount's reason,
    where mounting is not allowed (it needs root with CAP_SYS_ADMIN)."""
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, text=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs at {path} to fill a disk: {r.stderr.strip() or r.returncode}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def fill(directory: Path) -> Path:
    """Write a file into ``directory`` until its filesystem is full; the file."""
    filler = directory / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    try:
        for chunk in (1 << 20, 1 << 12, 1 << 9, 1):
            try:
                while True:
                    os.write(fd, b"\0" * chunk)
            except OSError:
                pass
    finally:
        os.close(fd)
    return filler
