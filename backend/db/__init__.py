"""The database: SQLAlchemy models (models.py), engines and sessions (engine.py), Alembic migrations."""
