"""Engines, sessions and schema migration.

SQLite (embedded default): WAL journal so the API can read while a worker writes, foreign keys on,
a busy timeout instead of "database is locked" errors under concurrent writers.

Each role of a process has an engine and connection pool of its own (``role="api"`` for the routes,
``"worker"`` for the analyses, heartbeats and recovery, ``"setup"`` for migration and the command line), so
a burst of uploads cannot take the connections a running analysis needs (issue 15.4).  When the database
is overloaded (no free connection within the pool timeout, SQLite "database is locked", PostgreSQL
unreachable or out of connections) :func:`is_overload` says so: the API answers 503 with ``Retry-After``
and a job goes back to the queue, neither counts as a failure.
"""

from __future__ import annotations

import contextlib
import fcntl
from functools import lru_cache
from pathlib import Path

from sqlalchemy import create_engine, event, text
from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

MIGRATIONS_DIR = Path(__file__).with_name("migrations")


# SQLAlchemy's own defaults (pool of 5, 10 more on demand, 30 s wait): the setup role and the tests
DEFAULT_POOL = (5, 10, 30.0)


def make_engine(url: str, pool_size: int = DEFAULT_POOL[0], max_overflow: int = DEFAULT_POOL[1],
                pool_timeout_s: float = DEFAULT_POOL[2]) -> Engine:
    pool = {"pool_size": pool_size, "max_overflow": max_overflow, "pool_timeout": pool_timeout_s}
    if url.startswith("sqlite"):
        in_memory = url in ("sqlite://", "sqlite:///:memory:") or "mode=memory" in url
        engine = create_engine(url, connect_args={"timeout": 30, "check_same_thread": False},
                               **({} if in_memory else pool))    # in memory: one shared connection, no pool

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn, _record):  # pragma: no cover - exercised by every SQLite test
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()
        return engine
    return create_engine(url, pool_pre_ping=True, **pool)


@lru_cache(maxsize=16)
def engine_for(url: str, role: str = "setup", pool: tuple[int, int, float] = DEFAULT_POOL) -> Engine:
    """The engine of ``role`` (``"api"``, ``"worker"``, ``"setup"``) for ``url``: one per role and pool
    size in a process, never shared between roles."""
    return make_engine(url, *pool)


def session_factory(url: str, role: str = "setup",
                    pool: tuple[int, int, float] = DEFAULT_POOL) -> sessionmaker[Session]:
    return sessionmaker(bind=engine_for(url, role, pool), expire_on_commit=False)


# lower-cased fragments of the driver messages that mean "busy or unreachable, try again later" rather
# than a fault of the request or of the code: SQLite's lock, PostgreSQL refusing or dropping connections
_OVERLOAD_MESSAGES = ("database is locked", "database table is locked", "connection refused",
                      "could not connect", "too many clients", "too many connections",
                      "remaining connection slots are reserved", "the database system is starting up",
                      "the database system is shutting down", "server closed the connection unexpectedly",
                      "connection timeout expired", "terminating connection due to administrator command")


def overload_reason(exc: BaseException | None) -> str | None:
    """Why the database could not serve now (one line for the reply or the log), or None when ``exc`` (or
    what it was raised from) is not an overload."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, sa_exc.TimeoutError):           # the pool's wait for a connection ran out
            return "no database connection became free in time"
        if isinstance(exc, sa_exc.OperationalError):
            msg = str(exc.orig if exc.orig is not None else exc).lower()
            if "locked" in msg and "database" in msg:
                return "the database is locked by another writer"
            if any(m in msg for m in _OVERLOAD_MESSAGES) or exc.connection_invalidated:
                return "the database server is unreachable or out of connections"
        exc = exc.__cause__ if exc.__cause__ is not None else (None if exc.__suppress_context__ else exc.__context__)
    return None


def is_overload(exc: BaseException | None) -> bool:
    return overload_reason(exc) is not None


def _alembic_config(url: str):
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


@contextlib.contextmanager
def _migration_lock(url: str, lock_file: Path | None):
    """One process migrates at a time: a PostgreSQL advisory lock, or a file lock beside SQLite."""
    if url.startswith("postgresql"):
        with engine_for(url).connect() as conn:
            conn.execute(text("SELECT pg_advisory_lock(74231)"))
            try:
                yield
            finally:
                conn.execute(text("SELECT pg_advisory_unlock(74231)"))
                conn.commit()
    else:
        assert lock_file is not None
        lock_file.parent.mkdir(parents=True, exist_ok=True)
        with open(lock_file, "w") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)


def migrate(url: str, lock_file: Path | None = None) -> None:
    """Bring the schema to the newest Alembic revision (safe to call from every process at start)."""
    from alembic import command

    with _migration_lock(url, lock_file):
        command.upgrade(_alembic_config(url), "head")


def schema_is_current(url: str) -> bool:
    from alembic.runtime.migration import MigrationContext
    from alembic.script import ScriptDirectory

    heads = set(ScriptDirectory.from_config(_alembic_config(url)).get_heads())
    with engine_for(url).connect() as conn:
        return set(MigrationContext.configure(conn).get_current_heads()) == heads
