"""Engines, sessions and schema migration.

SQLite (embedded default): WAL journal so the API can read while a worker writes, foreign keys on,
a busy timeout instead of "database is locked" errors under concurrent writers.
"""

from __future__ import annotations

import contextlib
import fcntl
from functools import lru_cache
from pathlib import Path

from sqlalchemy import create_engine, event, text
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

MIGRATIONS_DIR = Path(__file__).with_name("migrations")


def make_engine(url: str) -> Engine:
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"timeout": 30, "check_same_thread": False})

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn, _record):  # pragma: no cover - exercised by every SQLite test
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()
        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=20)


@lru_cache(maxsize=8)
def engine_for(url: str) -> Engine:
    return make_engine(url)


def session_factory(url: str) -> sessionmaker[Session]:
    return sessionmaker(bind=engine_for(url), expire_on_commit=False)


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
