"""The FastAPI service (app factory in backend.api.app)."""
