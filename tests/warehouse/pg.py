"""A throw-away PostgreSQL server for the warehouse tests.

`running_postgres(base_dir)` initialises a fresh cluster, starts it on a free TCP port on
127.0.0.1 and yields an SQLAlchemy URL; `create_database(url, name)` adds another empty
database to that server, so each test can get its own database in a few milliseconds.
Nothing here imports pytest: the tests decide whether a missing server means skip or fail.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

PG_PROGRAMS = ("initdb", "pg_ctl", "postgres")

# PostgreSQL refuses to run as root. As root we run it as `nobody`: that user exists on every
# Debian/Ubuntu base image, so nothing in /etc/passwd changes (a dedicated `useradd --system`
# user would outlive the tests). The only files it ever owns are the cluster's work dir: under
# base_dir when `nobody` can reach it (the caller deletes it), else a private /tmp/yardscan-pg-*
# directory that running_postgres deletes when the server stops.
SERVER_USER = "nobody"

# Every external command gets a deadline, so a wedged server fails the test instead of
# hanging CI until the global pytest timeout.
INITDB_TIMEOUT = 120.0
START_TIMEOUT = 30  # seconds, passed to `pg_ctl -t`
STOP_TIMEOUT = 30
SQL_CONNECT_TIMEOUT = 10  # seconds, libpq connect_timeout

# Unix socket paths are limited to 107 bytes on Linux; ".s.PGSQL.65535" is 14 of them.
_MAX_SOCKET_DIR_LEN = 90


def _has_programs(folder: Path) -> bool:
    return all(os.access(folder / name, os.X_OK) and (folder / name).is_file() for name in PG_PROGRAMS)


def _version_key(path: Path) -> tuple[int, ...]:
    # /usr/lib/postgresql/<version>/bin: "15" or "9.6"; non-numeric versions sort first.
    return tuple(int(part) for part in re.findall(r"\d+", path.parent.name)) or (-1,)


def postgres_bin_dir() -> Path | None:
    """The folder holding initdb, pg_ctl and postgres, or None.

    $PG_BIN if set (and then only that folder, so a wrong override is not silently ignored),
    else the newest /usr/lib/postgresql/*/bin that has all three (Debian's layout), else the
    folder of `pg_ctl` on PATH (or the folder that symlink points into).
    """
    override = os.environ.get("PG_BIN")
    if override:
        folder = Path(override)
        return folder if _has_programs(folder) else None
    for folder in sorted(Path("/usr/lib/postgresql").glob("*/bin"), key=_version_key, reverse=True):
        if _has_programs(folder):
            return folder
    pg_ctl = shutil.which("pg_ctl")
    if pg_ctl:
        for folder in (Path(pg_ctl).parent, Path(pg_ctl).resolve().parent):
            if _has_programs(folder):
                return folder
    return None


def reason_postgres_missing() -> str | None:
    """Why `running_postgres` cannot work here, or None when it can."""
    override = os.environ.get("PG_BIN")
    if postgres_bin_dir() is None:
        if override:
            return f"PG_BIN={override} does not hold all of {', '.join(PG_PROGRAMS)}"
        return (
            f"PostgreSQL server programs ({', '.join(PG_PROGRAMS)}) not found in /usr/lib/postgresql/*/bin "
            "or on PATH: run `make system-deps` (Debian package postgresql) or set PG_BIN"
        )
    if os.geteuid() == 0:
        if shutil.which("runuser") is None:
            return "running as root, but `runuser` (util-linux) is missing, so PostgreSQL cannot drop root"
        try:
            import pwd

            pwd.getpwnam(SERVER_USER)
        except KeyError:
            return f"running as root, but user {SERVER_USER!r} does not exist to run PostgreSQL as"
    try:
        import psycopg  # noqa: F401
    except ImportError:
        return "psycopg is not installed (pip install -e '.[test]')"
    return None


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing is listening on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _as_server_user(argv: list[str]) -> list[str]:
    if os.geteuid() == 0:
        return ["runuser", "-u", SERVER_USER, "--", *argv]
    return argv


def _run(argv: list[str], *, cwd: Path, timeout: float, log: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run a PostgreSQL program (as SERVER_USER when root), output to `log` if given."""
    env = {**os.environ, "LC_ALL": "C.UTF-8", "LANG": "C.UTF-8", "TZ": "UTC"}
    env.pop("PGDATA", None)
    if log is None:
        return subprocess.run(
            _as_server_user(argv), cwd=cwd, env=env, text=True, capture_output=True,
            stdin=subprocess.DEVNULL, timeout=timeout, check=False,
        )
    # pg_ctl start leaves the postmaster running: never hand it our pipes, or reading them
    # would wait for the server to exit.
    with log.open("a") as out:
        return subprocess.run(
            _as_server_user(argv), cwd=cwd, env=env, text=True, stdout=out, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, timeout=timeout, check=False,
        )


def _tail(path: Path, lines: int = 40) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError as exc:
        return f"(no log: {exc})"


def _reachable_by_server_user(folder: Path) -> bool:
    """Can SERVER_USER traverse into `folder`? (pytest's /tmp/pytest-of-root is mode 0700.)"""
    try:
        probe = subprocess.run(
            ["runuser", "-u", SERVER_USER, "--", "test", "-x", str(folder)],
            stdin=subprocess.DEVNULL, capture_output=True, timeout=10, check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return probe.returncode == 0


def _make_work_dir(base_dir: Path) -> tuple[Path, bool]:
    """A fresh directory for one cluster and whether we must delete it ourselves.

    Normally a new directory under base_dir (the caller removes base_dir). When the server user
    cannot reach base_dir (root + pytest's 0700 tmp dirs) or the socket path would be too long,
    it is a private `mkdtemp` directly under /tmp instead, which we remove on exit.
    """
    base_dir = Path(base_dir).resolve()
    base_dir.mkdir(parents=True, exist_ok=True)
    private = len(str(base_dir)) + len("/pg-XXXXXXXX/sock") > _MAX_SOCKET_DIR_LEN or (
        os.geteuid() == 0 and not _reachable_by_server_user(base_dir)
    )
    if private:
        work = Path(tempfile.mkdtemp(prefix="yardscan-pg-", dir="/tmp"))
    else:
        work = Path(tempfile.mkdtemp(prefix="pg-", dir=base_dir))
    work.chmod(0o755)
    return work, private


def _kill_postmaster(data: Path) -> None:
    """Last resort when `pg_ctl stop` fails or times out: SIGKILL the postmaster by its pid file."""
    try:
        pid = int((data / "postmaster.pid").read_text().split()[0])
        # A stale pid file may name a recycled pid: only kill a postgres serving this data dir.
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        if Path(cmdline[0].decode()).name == "postgres" and str(data).encode() in cmdline:
            os.kill(pid, signal.SIGKILL)
    except (OSError, ValueError, IndexError):
        pass


def _start_cluster(bin_dir: Path, work: Path) -> int:
    """initdb + configure + `pg_ctl start` in `work`; returns the TCP port it listens on."""
    data, sock, log = work / "data", work / "sock", work / "postgres.log"
    initdb = _run(
        [str(bin_dir / "initdb"), "-D", str(data), "-U", "postgres", "--auth=trust",
         "-E", "UTF8", "--locale=C.UTF-8", "--no-sync"],
        cwd=work, timeout=INITDB_TIMEOUT,
    )
    if initdb.returncode != 0:
        raise RuntimeError(f"initdb failed (exit {initdb.returncode}):\n{initdb.stdout}\n{initdb.stderr}")

    conf = data / "postgresql.conf"
    base_conf = conf.read_text()
    for attempt in range(3):  # the free port can be taken between picking it and binding it
        port = free_tcp_port()
        conf.write_text(
            base_conf
            + "\n# yardscan test server\n"
            + f"listen_addresses = '127.0.0.1'\nport = {port}\n"
            + f"unix_socket_directories = '{sock}'\n"
            + "fsync = off\nsynchronous_commit = off\nfull_page_writes = off\n"
            + "max_connections = 50\nshared_buffers = 32MB\n"
        )
        start = _run(
            [str(bin_dir / "pg_ctl"), "-D", str(data), "-l", str(log), "-w", "-t", str(START_TIMEOUT), "start"],
            cwd=work, timeout=START_TIMEOUT + 15, log=log,
        )
        if start.returncode == 0:
            return port
        _kill_postmaster(data)
        if "already in use" not in _tail(log, 10) or attempt == 2:
            break
    raise RuntimeError(f"PostgreSQL did not start (pg_ctl exit {start.returncode}); log tail:\n{_tail(log)}")


def _stop_cluster(bin_dir: Path, work: Path) -> None:
    data = work / "data"
    if not (data / "postmaster.pid").exists():
        return
    try:
        stop = _run(
            [str(bin_dir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "-t", str(STOP_TIMEOUT), "stop"],
            cwd=work, timeout=STOP_TIMEOUT + 15,
        )
        if stop.returncode != 0:
            _kill_postmaster(data)
    except subprocess.TimeoutExpired:
        _kill_postmaster(data)


@contextlib.contextmanager
def running_postgres(base_dir: Path) -> Iterator[str]:
    """Start a fresh PostgreSQL cluster and yield `postgresql+psycopg://postgres@127.0.0.1:PORT/warehouse`.

    Trust authentication, superuser `postgres`, TCP on 127.0.0.1 only, its Unix socket inside
    the work dir, fsync off. Stopped with `pg_ctl -m immediate stop` on exit, also on errors.
    Raises RuntimeError (with the server log's tail) when it cannot be initialised or started.
    """
    missing = reason_postgres_missing()
    bin_dir = postgres_bin_dir()
    if missing or bin_dir is None:
        raise RuntimeError(missing or "PostgreSQL server programs not found")
    work, private = _make_work_dir(Path(base_dir))
    (work / "sock").mkdir()
    log = work / "postgres.log"
    log.touch()
    try:
        try:
            if os.geteuid() == 0:
                subprocess.run(["chown", "-R", f"{SERVER_USER}:", str(work)], check=True, timeout=30)
            port = _start_cluster(bin_dir, work)
            url = create_database(f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres", "warehouse")
        except subprocess.TimeoutExpired as exc:
            raise RuntimeError(f"PostgreSQL command timed out: {exc}; log tail:\n{_tail(log)}") from exc
        yield url
    finally:
        _stop_cluster(bin_dir, work)
        if private:
            # Keep the server log next to the caller's files, then remove our private dir.
            with contextlib.suppress(OSError):
                shutil.copyfile(log, Path(base_dir) / "postgres.log")
            shutil.rmtree(work, ignore_errors=True)


def create_database(url: str, name: str) -> str:
    """Create an empty database `name` (from template0) on the server of `url`; return its URL."""
    import psycopg
    from psycopg import sql
    from sqlalchemy.engine import make_url

    u = make_url(url)
    deadline = time.monotonic() + SQL_CONNECT_TIMEOUT
    while True:
        try:
            conn = psycopg.connect(
                host=u.host or "127.0.0.1", port=u.port or 5432, user=u.username or "postgres",
                password=u.password, dbname="postgres", autocommit=True, connect_timeout=SQL_CONNECT_TIMEOUT,
            )
            break
        except psycopg.OperationalError:
            # "the database system is starting up" right after pg_ctl returns is possible in
            # principle; give it a moment, but never forever.
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    with conn:
        conn.execute(sql.SQL("CREATE DATABASE {} TEMPLATE template0 ENCODING 'UTF8'").format(sql.Identifier(name)))
    return u.set(database=name).render_as_string(hide_password=False)
