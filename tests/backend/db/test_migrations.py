"""The Alembic migrations build exactly the schema the models describe (no forgotten revision)."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import create_engine, inspect

from backend.db.engine import migrate, schema_is_current
from backend.db.models import Base


def test_migrations_match_models(tmp_path):
    url = f"sqlite:///{tmp_path / 'm.db'}"
    migrate(url, tmp_path / "m.lock")
    migrate(url, tmp_path / "m.lock")             # idempotent: a second start changes nothing
    assert schema_is_current(url)
    engine = create_engine(url)
    with engine.connect() as conn:
        assert compare_metadata(MigrationContext.configure(conn), Base.metadata) == []
        journal = conn.exec_driver_sql("PRAGMA journal_mode").scalar()
    assert set(inspect(engine).get_table_names()) >= {"clinic", "user_account", "patient", "recording_session",
                                                       "upload_file", "analysis", "audit_event", "login_session"}
    assert journal in ("wal", "delete")            # (WAL is set per connection by backend.db.engine)
