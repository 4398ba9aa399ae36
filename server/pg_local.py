"""A throwaway local PostgreSQL server (initdb + pg_ctl on loopback), for the tests'
fixtures and ``racebound farm up --postgres``.

The cluster lives in a fresh directory, listens on 127.0.0.1 only (and a unix socket in
that directory), trusts local connections and is removed by :meth:`LocalPostgres.stop`.
PostgreSQL refuses to run as root; when we are root the server runs as an unprivileged
user (``$RACEBOUND_PG_USER``, default ``postgres``, which the distribution package
creates) through ``runuser``/``setpriv``.

Binaries are found in ``$RACEBOUND_PG_BIN``, then ``PATH``, then the usual install
directories (``/usr/lib/postgresql/*/bin``, ``/usr/local/pgsql/bin``).
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .errors import StoreError

PG_BIN_ENV = "RACEBOUND_PG_BIN"
PG_USER_ENV = "RACEBOUND_PG_USER"
SUPERUSER = "racebound"
_INSTALL_HINT = ("install PostgreSQL (Debian/Ubuntu: apt-get install -y postgresql) or set "
                 f"${PG_BIN_ENV} to the directory holding initdb and pg_ctl")


class LocalPostgresError(StoreError):
    """The local PostgreSQL server could not be found, created or started."""


def find_pg_bin() -> Path:
    """The directory holding ``initdb``, ``pg_ctl`` and ``postgres``."""
    candidates: list[str] = []
    if os.environ.get(PG_BIN_ENV):
        candidates.append(os.environ[PG_BIN_ENV])
    on_path = shutil.which("pg_ctl")
    if on_path:
        candidates.append(str(Path(on_path).resolve().parent))
    candidates += sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True)
    candidates += ["/usr/local/pgsql/bin", "/usr/pgsql/bin"]
    for c in candidates:
        d = Path(c)
        if all((d / exe).is_file() for exe in ("initdb", "pg_ctl", "postgres")):
            return d
    raise LocalPostgresError(f"no PostgreSQL server binaries found; {_INSTALL_HINT}")


def _run_as() -> tuple[list[str], pwd.struct_passwd | None]:
    """Command prefix that drops root to the PostgreSQL user (empty when not root)."""
    if os.geteuid() != 0:
        return [], None
    name = os.environ.get(PG_USER_ENV, "postgres")
    try:
        user = pwd.getpwnam(name)
    except KeyError:
        raise LocalPostgresError(
            f"running as root, PostgreSQL needs an unprivileged user and {name!r} does not "
            f"exist; create it (useradd --system {name}) or set ${PG_USER_ENV}") from None
    if shutil.which("runuser"):
        return ["runuser", "-u", name, "--"], user
    if shutil.which("setpriv"):
        return ["setpriv", f"--reuid={user.pw_uid}", f"--regid={user.pw_gid}",
                "--init-groups", "--"], user
    raise LocalPostgresError("running as root without runuser or setpriv to drop privileges")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class LocalPostgres:
    """A running local cluster. ``dsn(db)`` gives a libpq URL for one of its databases."""

    root: Path
    port: int
    bin_dir: Path
    prefix: tuple[str, ...]
    owned_root: bool
    host: str = "127.0.0.1"

    @property
    def data_dir(self) -> Path:
        return self.root / "data"

    @property
    def log_path(self) -> Path:
        return self.root / "postgres.log"

    def dsn(self, dbname: str = "postgres") -> str:
        return f"postgresql://{SUPERUSER}@{self.host}:{self.port}/{dbname}"

    def create_database(self, name: str) -> str:
        """Create database ``name`` (a plain identifier) and return its DSN."""
        import psycopg

        if not name.replace("_", "").isalnum():
            raise LocalPostgresError(f"database name must be an identifier, got {name!r}")
        with psycopg.connect(self.dsn(), autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.dsn(name)

    def stop(self, remove: bool = True) -> None:
        """Fast shutdown (rolls back open transactions, keeps committed data), then
        delete the directory if we created it."""
        if (self.data_dir / "postmaster.pid").exists():
            subprocess.run([*self.prefix, str(self.bin_dir / "pg_ctl"), "-D",
                            str(self.data_dir), "-m", "fast", "-w", "-t", "30", "stop"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
        if remove and self.owned_root:
            shutil.rmtree(self.root, ignore_errors=True)


def start_local_postgres(root: str | os.PathLike[str] | None = None, *, port: int = 0,
                         fsync: bool = True, attempts: int = 3) -> LocalPostgres:
    """initdb a new cluster in ``root`` (default: a fresh directory under the system
    temp dir) and start it on ``127.0.0.1:port`` (0 = a free port), waiting until it
    accepts connections. ``fsync=False`` is for tests that never kill PostgreSQL itself
    (a commit is still durable against the death of the client process)."""
    bin_dir = find_pg_bin()
    prefix, user = _run_as()
    owned = root is None
    base = Path(tempfile.mkdtemp(prefix="racebound-pg-")) if root is None else Path(root)
    base.mkdir(parents=True, exist_ok=True)
    if user is not None:
        os.chown(base, user.pw_uid, user.pw_gid)
        base.chmod(0o700)
    pg = LocalPostgres(base, port, bin_dir, tuple(prefix), owned)
    try:
        if not (pg.data_dir / "PG_VERSION").exists():
            out = subprocess.run([*prefix, str(bin_dir / "initdb"), "-D", str(pg.data_dir),
                                  "-U", SUPERUSER, "-A", "trust", "-E", "UTF8", "--no-sync",
                                  "--locale=C"], capture_output=True, text=True, check=False)
            if out.returncode != 0:
                raise LocalPostgresError(f"initdb failed in {pg.data_dir}: "
                                         f"{(out.stderr or out.stdout).strip()[-800:]}")
        for _attempt in range(attempts):
            pg.port = port or free_port()
            options = (f"-p {pg.port} -k {base} -c listen_addresses=127.0.0.1 "
                       f"-c max_connections=200 -c fsync={'on' if fsync else 'off'}")
            out = subprocess.run([*prefix, str(bin_dir / "pg_ctl"), "-D", str(pg.data_dir),
                                  "-o", options, "-l", str(pg.log_path), "-w", "-t", "60",
                                  "start"], capture_output=True, text=True, check=False)
            if out.returncode == 0:
                return pg
            if port:  # a fixed port that is taken will not become free by retrying
                break
        log = pg.log_path.read_text(errors="replace")[-800:] if pg.log_path.exists() else ""
        raise LocalPostgresError(f"pg_ctl start failed on port {pg.port}: "
                                 f"{(out.stderr or out.stdout).strip()} {log}")
    except BaseException:
        pg.stop(remove=owned)
        raise


__all__ = ["LocalPostgres", "LocalPostgresError", "find_pg_bin", "free_port",
           "start_local_postgres"]
