"""Real PostgreSQL and Redis servers for the scale-out service tests, on 127.0.0.1 and ephemeral ports, and
the genulab processes over them.

A test module that needs them says ``pytest_plugins = ["tests.backend.service.servers"]`` and asks for
``pg_url`` / ``redis_url``: a fresh database / a fresh, empty Redis database number for each test (one
cluster and one redis-server serve the whole test run; idle between uses, they stop at its end).
:class:`ScaleOut` starts genulab's API and worker processes over them.  ``cli_reference`` runs
`genulab analyze` once per distinct file, in the background, for the tests that compare the service's
angles with the command line's.

PostgreSQL: ``initdb`` + ``pg_ctl`` from PATH (Debian keeps them in /usr/lib/postgresql/N/bin, which is also
searched).  initdb refuses to run as root, so as root the cluster is run by the ``postgres`` OS user on a
data directory it owns under a temporary directory.  The cluster listens on 127.0.0.1 only, its unix socket
lives in the temporary directory, and it trusts every connection it accepts (only this machine's): it is a
throw-away test cluster.  fsync is off (speed; no test here crashes the machine, only processes).

Missing binaries: the fixtures FAIL when ``CI`` is set (CI must have installed them: .ci/run), and skip
with the reason otherwise.
"""

from __future__ import annotations

import glob
import hashlib
import itertools
import os
import pwd
import secrets
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from tests.backend.service.harness import REPO, Process, Server, free_port, service_env

PG_USER = "genulab"


def _missing(what: str) -> None:
    msg = f"{what} (install it: .ci/run does, with apt-get)"
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"CI: {msg}", pytrace=False)
    pytest.skip(msg)


def _find(binary: str, extra_dirs: list[str] = ()) -> str | None:
    found = shutil.which(binary)
    if found:
        return found
    for d in extra_dirs:
        cand = os.path.join(d, binary)
        if os.access(cand, os.X_OK):
            return cand
    return None


def _pg_bin_dirs() -> list[str]:
    """Debian's PostgreSQL binary directories, newest major version first."""
    def major(d: str) -> float:
        try:
            return float(d.split("/")[-2])
        except ValueError:
            return 0.0
    return sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=major, reverse=True)


class PostgresCluster:
    """An initdb'd cluster started with pg_ctl; ``new_database()`` gives a SQLAlchemy URL of a fresh database."""

    def __init__(self) -> None:
        initdb = _find("initdb", _pg_bin_dirs())
        if initdb is None:
            _missing("PostgreSQL's initdb is not on PATH nor in /usr/lib/postgresql/*/bin")
        self.bindir = os.path.dirname(initdb)
        self.pg_ctl = _find("pg_ctl", [self.bindir])
        if self.pg_ctl is None:
            _missing(f"pg_ctl is not on PATH nor beside {initdb}")
        self.as_user: list[str] = []
        if os.geteuid() == 0:
            try:
                pw = pwd.getpwnam("postgres")
            except KeyError:
                _missing("running as root, and there is no 'postgres' OS user to run the test cluster as "
                         "(initdb refuses root)")
            if shutil.which("runuser"):
                self.as_user = ["runuser", "-u", "postgres", "--"]
            elif shutil.which("setpriv"):
                self.as_user = ["setpriv", f"--reuid={pw.pw_uid}", f"--regid={pw.pw_gid}", "--init-groups"]
            else:
                _missing("running as root, and neither runuser nor setpriv is there to run initdb as 'postgres'")
        # not under pytest's basetemp: that is 0700 root, which the postgres user cannot enter
        self.root = Path(tempfile.mkdtemp(prefix="genulab-pg-"))
        self.root.chmod(0o755)
        self.data, self.sock = self.root / "data", self.root / "sock"
        for d in (self.data, self.sock):
            d.mkdir(mode=0o700)
            if self.as_user:
                os.chown(d, pw.pw_uid, pw.pw_gid)
        self.log_path = self.root / "postgres.log"
        self.log_path.touch()
        if self.as_user:
            os.chown(self.log_path, pw.pw_uid, pw.pw_gid)
        self.port = 0
        self._names = itertools.count(1)
        self._started = False

    def _run(self, *cmd: str, timeout: float = 120) -> subprocess.CompletedProcess:
        # cwd: a directory the postgres user may enter (it may not enter root's working directory)
        return subprocess.run([*self.as_user, *cmd], cwd=self.root, capture_output=True, text=True,
                              timeout=timeout, env={**os.environ, "LC_ALL": "C", "LANG": "C"})

    def start(self) -> PostgresCluster:
        r = self._run(os.path.join(self.bindir, "initdb"), "-D", str(self.data), "-U", PG_USER, "--auth=trust",
                      "-E", "UTF8", "--no-sync", "--no-instructions")
        if r.returncode != 0:
            raise RuntimeError(f"initdb failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
        for _attempt in range(5):      # a free port can be taken by someone else before postgres binds it
            self.port = free_port()
            opts = (f"-c listen_addresses=127.0.0.1 -p {self.port} -k {self.sock} -c fsync=off "
                    f"-c synchronous_commit=off -c full_page_writes=off -c max_connections=200")
            r = self._run(self.pg_ctl, "-D", str(self.data), "-l", str(self.log_path), "-o", opts, "-w",
                          "-t", "90", "start")
            if r.returncode == 0:
                self._started = True
                return self
            if "already in use" not in self.log_path.read_text(errors="replace"):
                break
        raise RuntimeError(f"pg_ctl start failed ({r.returncode}):\n{r.stdout}\n{r.stderr}\n"
                           f"{self.log_path.read_text(errors='replace')}")

    def url(self, database: str) -> str:
        return f"postgresql+psycopg://{PG_USER}@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        import psycopg

        name = f"genulab_test_{next(self._names)}"
        with psycopg.connect(host="127.0.0.1", port=self.port, user=PG_USER, dbname="postgres",
                             autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def stop(self) -> None:
        if self._started:
            r = self._run(self.pg_ctl, "-D", str(self.data), "-m", "fast", "-w", "-t", "60", "stop")
            if r.returncode != 0:
                self._run(self.pg_ctl, "-D", str(self.data), "-m", "immediate", "-w", "stop")
            self._started = False
        shutil.rmtree(self.root, ignore_errors=True)


class RedisServer:
    """redis-server on 127.0.0.1 without persistence; ``new_database()`` gives the URL of an emptied db number."""

    DATABASES = 64

    def __init__(self) -> None:
        self.binary = _find("redis-server")
        if self.binary is None:
            _missing("redis-server is not on PATH")
        self.root = Path(tempfile.mkdtemp(prefix="genulab-redis-"))
        self.log_path = self.root / "redis.log"
        self.proc: subprocess.Popen | None = None
        self.port = 0
        self._numbers = itertools.count(0)

    def start(self, timeout: float = 30) -> RedisServer:
        import redis

        for _attempt in range(5):
            self.port = free_port()
            self.proc = subprocess.Popen(
                [self.binary, "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
                 "--dir", str(self.root), "--databases", str(self.DATABASES), "--logfile", str(self.log_path)],
                stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True)
            deadline = time.monotonic() + timeout
            client = redis.Redis(host="127.0.0.1", port=self.port, socket_timeout=2)
            while time.monotonic() < deadline and self.proc.poll() is None:
                try:
                    if client.ping():
                        client.close()
                        return self
                except redis.RedisError:
                    time.sleep(0.05)
            client.close()
            if self.proc.poll() is None:
                break                       # running but not answering: give up below
        log = self.log_path.read_text(errors="replace") if self.log_path.exists() else ""
        self.stop()
        raise RuntimeError(f"redis-server did not start:\n{log}")

    def new_database(self) -> str:
        import redis

        n = next(self._numbers)
        if n >= self.DATABASES:
            raise RuntimeError(f"more than {self.DATABASES} Redis databases asked for in one test run")
        with redis.Redis(host="127.0.0.1", port=self.port, db=n) as client:
            client.flushdb()
        return f"redis://127.0.0.1:{self.port}/{n}"

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        shutil.rmtree(self.root, ignore_errors=True)


@pytest.fixture(scope="session")
def postgres_cluster():
    cluster = PostgresCluster()
    try:
        yield cluster.start()
    finally:
        cluster.stop()


@pytest.fixture(scope="session")
def redis_server():
    server = RedisServer()
    try:
        yield server.start()
    finally:
        server.stop()


@pytest.fixture
def pg_url(postgres_cluster) -> str:
    """SQLAlchemy URL ``postgresql+psycopg://genulab@127.0.0.1:PORT/genulab_test_N`` of a new, empty database."""
    return postgres_cluster.new_database()


@pytest.fixture
def redis_url(redis_server) -> str:
    """``redis://127.0.0.1:PORT/N``: a Redis database number of its own, emptied."""
    return redis_server.new_database()


# ---- the genulab processes over them, and what the tests check with ----------------------------------------

def wait_for(predicate, *, timeout: float, what: str, interval: float = 0.05):
    """Poll ``predicate()`` until it returns something truthy (returned); AssertionError after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


def wait_log(proc, needle: str, timeout: float = 120) -> None:
    """Until ``needle`` appears in the process' log (it printed that it is ready)."""
    def seen():
        if not proc.alive():
            raise RuntimeError(f"{proc.args[0]} exited ({proc.proc.returncode}):\n{proc.log()}")
        return needle in proc.log()
    wait_for(seen, timeout=timeout, what=f"{needle!r} in {proc.log_path}", interval=0.1)


def analysis_rows(db_url: str) -> list[dict]:
    """Every analysis row, read straight from the database (the API does not show which worker ran it)."""
    import sqlalchemy as sa

    engine = sa.create_engine(db_url, poolclass=sa.pool.NullPool)
    try:
        with engine.connect() as conn:
            rows = conn.execute(sa.text("SELECT id, session_id, status, stage, progress_pct, attempts, worker, "
                                        "error_message FROM analysis ORDER BY id")).mappings().all()
        return [dict(r) for r in rows]
    finally:
        engine.dispose()


def add_user(db_url: str, email: str, password: str, clinic: str) -> None:
    """A clinician, written by the service's own account code (cheaper than one more `genulab create-user`
    process; the schema must exist: a started `genulab serve` has migrated it)."""
    from sqlalchemy.orm import Session

    from backend.db.engine import make_engine
    from backend.services.accounts import create_user

    engine = make_engine(db_url)
    try:
        with Session(engine) as db:
            create_user(db, email, password, clinic)
            db.commit()
    finally:
        engine.dispose()


def worker_pid(worker: str | None) -> int | None:
    """The process id in an analysis' ``worker`` (host:pid:thread:uuid, backend.services.analysis_jobs.worker_name)."""
    return int(worker.split(":")[1]) if worker else None


def stop_all(processes) -> None:
    """SIGTERM to every process at once (they stop gracefully in parallel), then wait for them all."""
    threads = [threading.Thread(target=p.stop) for p in processes]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)


class ScaleOut:
    """genulab as a hospital runs it: API processes (``genulab serve``, no embedded worker) and
    ``genulab worker`` processes, each with a data dir of its own (as on separate machines), sharing one
    PostgreSQL database, one Redis queue and the secret key."""

    def __init__(self, root: Path, database_url: str, queue_url: str, **settings) -> None:
        self.root, self.database_url, self.queue_url = root, database_url, queue_url
        self.settings = {"GENULAB_DATABASE_URL": database_url, "GENULAB_QUEUE_URL": queue_url,
                         "GENULAB_SECRET_KEY": secrets.token_urlsafe(32), "GENULAB_EMBEDDED_WORKERS": "0",
                         **{k: str(v) for k, v in settings.items()}}
        self.processes: list = []
        self._n = itertools.count(1)

    def env(self, name: str) -> dict[str, str]:
        return service_env(self.root / name / "data", **self.settings)

    def create_users(self, *users: tuple[str, str, str]) -> None:
        """``genulab create-user`` for each (e-mail, password, clinic), all at once (each migrates first)."""
        procs = [subprocess.Popen([sys.executable, "-m", "backend.cli", "create-user", "--email", e, "--password", p,
                                   "--clinic", c], env=self.env(f"cli-{next(self._n)}"), cwd=REPO,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                 for e, p, c in users]
        for proc in procs:
            out, _ = proc.communicate(timeout=180)
            assert proc.returncode == 0, out

    def start_server(self):
        name = f"serve-{next(self._n)}"
        (self.root / name).mkdir(parents=True)
        server = Server(self.root / name / "data", self.env(name))
        self.processes.append(server)
        return server

    def start_worker(self, threads: int = 1):
        name = f"worker-{next(self._n)}"
        (self.root / name).mkdir(parents=True)
        worker = Process(["worker", "--workers", str(threads)], self.env(name), self.root / name / "worker.log")
        self.processes.append(worker)
        return worker

    def analyses(self) -> list[dict]:
        return analysis_rows(self.database_url)

    def stop(self) -> None:
        stop_all(self.processes)
        self.processes.clear()


class CliReference:
    """``genulab analyze`` of an upload's bytes, run once per distinct file (in the background) and cached."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._runs: dict[str, tuple[subprocess.Popen, Path]] = {}
        self._logs: dict[str, str] = {}

    def start(self, name: str, content: bytes, side: str = "right") -> None:
        key = hashlib.sha256(content).hexdigest()
        if key in self._runs:
            return
        d = self.root / key[:16]
        d.mkdir(parents=True, exist_ok=True)
        (d / name).write_bytes(content)
        proc = subprocess.Popen([sys.executable, "-m", "backend.cli", "analyze", str(d / name), "--side", side,
                                 "--out", str(d / "angles.csv")], cwd=REPO, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        self._runs[key] = (proc, d / "angles.csv")

    def _done(self, name: str, content: bytes, side: str) -> Path:
        self.start(name, content, side)
        key = hashlib.sha256(content).hexdigest()
        proc, out = self._runs[key]
        if key not in self._logs:
            self._logs[key] = proc.communicate(timeout=300)[0]
        assert proc.returncode == 0, f"genulab analyze {name}:\n{self._logs[key]}"
        return out

    def csv(self, name: str, content: bytes, side: str = "right") -> bytes:
        """The bytes of the angles CSV that ``genulab analyze --out`` writes for this file."""
        return self._done(name, content, side).read_bytes()

    def angles(self, name: str, content: bytes, side: str = "right") -> dict:
        from backend.formats.angles_csv import read_angles_csv

        return read_angles_csv(self._done(name, content, side))


@pytest.fixture(scope="session")
def cli_reference(tmp_path_factory) -> CliReference:
    return CliReference(tmp_path_factory.mktemp("cli-reference"))


def assert_angles_equal_cli(api, session_id: int, cli: CliReference, name: str, content: bytes,
                            side: str = "right") -> None:
    """The session's angles (JSON) equal the command line's on the same file, and its CSV is byte-identical."""
    import numpy as np

    ref = cli.angles(name, content, side)
    r = api.get(f"/api/sessions/{session_id}/angles")
    assert r.status_code == 200, r.text
    angles = r.json()
    for col, values in ref.items():
        np.testing.assert_allclose(angles[col], values, rtol=1e-8, atol=1e-7, err_msg=f"session {session_id} {col}")
    csv = api.get(f"/api/sessions/{session_id}/angles.csv")
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    assert csv.content == cli.csv(name, content, side), f"session {session_id}: CSV differs from the CLI's"
