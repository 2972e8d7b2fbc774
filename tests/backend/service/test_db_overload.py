"""An overloaded database is no fault (issue 15.4): the API answers 503 with Retry-After, an analysis goes
back to the queue with its attempt not counted, and the analyses have an engine and pool of their own.

In-process (FastAPI's TestClient), because the tests must hold the connections of the app's own pool or the
write lock of its own SQLite file; on SQLite and, where the engine matters (a real pool, a real server
refusing connections), on the PostgreSQL 15 cluster of the scale-out tests.
"""

from __future__ import annotations

import sqlite3
import threading

import pytest
from sqlalchemy import event, select
from sqlalchemy import exc as sa_exc

from backend.db.engine import migrate, session_factory
from backend.settings import Settings

pytest_plugins = ["tests.backend.service.servers"]

EMAIL, PASSWORD = "nurse@busy.example", "busy-clinic-password-1"


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path):
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'genulab.db'}"
    return request.getfixturevalue("pg_url")


def _settings(tmp_path, db_url: str, **extra) -> Settings:
    return Settings(data_dir=tmp_path / "data", database_url=db_url, demo=False, embedded_workers=0,
                    secret_key="test-secret-key-" + "x" * 32, **extra)


def _app(settings: Settings):
    from backend.api.app import create_app
    from backend.db.models import User
    from backend.jobs import JobQueue
    from backend.services.accounts import create_user

    settings.ensure_data_dir()
    migrate(settings.resolved_database_url, settings.data_dir / "migrate.lock")
    with session_factory(settings.resolved_database_url)() as db:
        if db.scalar(select(User).limit(1)) is None:
            create_user(db, EMAIL, PASSWORD, "Busy Clinic")
            db.commit()
    queue = JobQueue(settings)
    return create_app(settings, queue), queue


def _login(client):
    client.post("/api/auth/login", json={"email": EMAIL, "password": PASSWORD}).raise_for_status()
    return {"X-CSRF-Token": client.cookies["csrftoken"]}


def _assert_busy(resp) -> None:
    assert resp.status_code == 503, resp.text
    assert int(resp.headers["Retry-After"]) > 0
    assert "busy" in resp.json()["detail"]


def test_the_analyses_do_not_share_the_api_engine(tmp_path, db_url):
    app, queue = _app(_settings(tmp_path, db_url))
    api_engine, worker_engine = app.state.db_factory.kw["bind"], queue._db_factory.kw["bind"]
    assert api_engine is not worker_engine
    assert api_engine.pool is not worker_engine.pool


def test_no_free_connection_is_503_with_retry_after(tmp_path, db_url):
    from fastapi.testclient import TestClient

    app, _ = _app(_settings(tmp_path, db_url, db_pool_size=1, db_pool_timeout_s=0.3))
    with TestClient(app, raise_server_exceptions=False) as client:
        csrf = _login(client)
        engine = app.state.db_factory.kw["bind"]
        with engine.connect():               # the only connection of the API's pool is busy
            _assert_busy(client.get("/api/patients"))
            _assert_busy(client.post("/api/patients", json={"display_name": "Waits"}, headers=csrf))
        assert client.get("/api/patients").status_code == 200      # free again: served


def test_a_locked_sqlite_database_is_503(tmp_path):
    from fastapi.testclient import TestClient

    path = tmp_path / "genulab.db"
    app, _ = _app(_settings(tmp_path, f"sqlite:///{path}"))
    engine = app.state.db_factory.kw["bind"]

    @event.listens_for(engine, "connect")
    def _short_busy_timeout(dbapi_conn, _record):     # after make_engine's 30 s: the test need not wait
        dbapi_conn.execute("PRAGMA busy_timeout=200")

    engine.dispose()
    with TestClient(app, raise_server_exceptions=False) as client:
        csrf = _login(client)
        holder = sqlite3.connect(path, isolation_level=None)
        holder.execute("BEGIN IMMEDIATE")             # another writer holds the write lock
        try:
            _assert_busy(client.post("/api/patients", json={"display_name": "Locked out"}, headers=csrf))
        finally:
            holder.execute("ROLLBACK")
            holder.close()
        assert client.post("/api/patients", json={"display_name": "Stored"}, headers=csrf).status_code == 201


def test_an_unreachable_postgresql_is_503(tmp_path):
    from fastapi.testclient import TestClient

    from backend.api.app import create_app
    from tests.backend.service.harness import free_port

    settings = _settings(tmp_path, f"postgresql+psycopg://genulab@127.0.0.1:{free_port()}/genulab")
    settings.ensure_data_dir()
    app = create_app(settings, queue=None)
    with TestClient(app, raise_server_exceptions=False) as client:
        client.cookies.set("genulab_session", "some-login")          # makes the route read the database
        _assert_busy(client.get("/api/patients"))


# ---- analyses -----------------------------------------------------------------------------------------

def _queued_analysis(db_url: str, lunge_csv: bytes, tmp_path) -> int:
    from backend.db.models import Patient, User
    from backend.services.staging import stage_bytes
    from backend.services.uploads import create_session, parse_staged

    with session_factory(db_url)() as db:
        user = db.scalar(select(User))
        patient = Patient(clinic_id=user.clinic_id, display_name="Queued", pseudonym="P-busy-1")
        db.add(patient)
        db.flush()
        _, staged = stage_bytes(tmp_path / "stage", [("lunge.csv", lunge_csv)])
        fmt, recording = parse_staged(staged)
        a = create_session(db, clinic_id=user.clinic_id, patient_id=patient.id, user_id=user.id, fmt=fmt,
                           recording=recording, side="right", task="lunge", files=staged, thigh_id=None,
                           shank_id=None, recorded_at=None)
        db.commit()
        return a.id


def _busy(kind: str) -> Exception:
    if kind == "pool timeout":
        return sa_exc.TimeoutError("QueuePool limit of size 5 overflow 10 reached, connection timed out, "
                                   "timeout 30.00")
    if kind == "sqlite locked":
        return sa_exc.OperationalError("UPDATE analysis …", {}, sqlite3.OperationalError("database is locked"))
    return sa_exc.OperationalError("SELECT …", {}, Exception('connection failed: connection to server at '
                                                            '"127.0.0.1", port 5432 failed: Connection refused'))


class _Flaky:
    """A session factory whose ``fail_at``-th session (1: the claim) raises ``exc`` on first use, as a
    pool that has no connection free (or a locked or unreachable database) does."""

    def __init__(self, factory, fail_at: int, exc: Exception) -> None:
        self.factory, self.fail_at, self.exc, self.calls = factory, fail_at, exc, 0
        self.lock = threading.Lock()

    def __call__(self):
        with self.lock:
            self.calls += 1
            n = self.calls
        db = self.factory()
        if n == self.fail_at:
            def refuse(*_a, **_k):
                raise self.exc
            db.execute = db.get = db.scalar = db.scalars = refuse
        return db


@pytest.mark.parametrize("where, kind", [("claim", "pool timeout"), ("read", "sqlite locked"),
                                         ("stage", "pool timeout"), ("progress", "server refused"),
                                         ("estimator", "pool timeout"), ("finish", "sqlite locked")])
def test_a_busy_database_puts_the_analysis_back_not_failed(tmp_path, lunge_csv, where, kind, monkeypatch):
    from backend.db.models import Analysis
    from backend.services import analysis_jobs

    monkeypatch.setattr(analysis_jobs, "_BUSY_BACKOFF_S", (0.01,), raising=False)
    url = f"sqlite:///{tmp_path / 'genulab.db'}"
    _app(_settings(tmp_path, url))
    aid = _queued_analysis(url, lunge_csv, tmp_path)
    # the n-th session of the run: 1 claims, 2 reads the job's rows, 3 copies the stored upload to the staging
    # file, 4 reports "parsed", 5 the estimator's first stage
    fail_at = {"claim": 1, "read": 2, "stage": 3, "progress": 4, "estimator": 5, "finish": 0}[where]
    flaky = _Flaky(session_factory(url), fail_at, _busy(kind))
    if where == "finish":          # the result is computed, storing it finds the database busy
        def busy_finish(*_a, **_k):
            raise _busy(kind)
        monkeypatch.setattr(analysis_jobs, "_finish", busy_finish)
    status = analysis_jobs.run_analysis(flaky, aid, tmp_path / "tmp", heartbeat_s=60)
    monkeypatch.undo()
    assert status == "busy"
    with session_factory(url)() as db:
        a = db.get(Analysis, aid)
        assert (a.status, a.attempts, a.error_message, a.worker) == ("queued", 0, None, None)
    # once the database answers again the same analysis runs to done, as its first attempt
    assert analysis_jobs.run_analysis(session_factory(url), aid, tmp_path / "tmp", heartbeat_s=60) == "done"
    with session_factory(url)() as db:
        a = db.get(Analysis, aid)
        assert (a.status, a.attempts) == ("done", 1)
