"""Typed dependencies: the database session, the logged-in user (with CSRF check), settings."""

from __future__ import annotations

import hmac
from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request
from sqlalchemy.orm import Session

from backend.db.models import User
from backend.services.accounts import csrf_token_for, user_for_token
from backend.settings import Settings

SESSION_COOKIE = "genulab_session"
CSRF_COOKIE = "csrftoken"
CSRF_HEADER = "X-CSRF-Token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
# Row ids are 1 … 2**31 - 1: the id columns are INTEGER (backend/db/models.py), 32-bit on PostgreSQL, where
# binding a larger number raises NumericValueOutOfRange (a 500), while SQLite's 64-bit INTEGER answered 404.
# Ids out of the column's range are refused up front with a 422 naming the field, the same on both engines
# (issue 15.2); no row can have such an id.
MAX_ROW_ID = 2**31 - 1
RowId = Annotated[int, Path(ge=1, le=MAX_ROW_ID)]


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_db(request: Request) -> Iterator[Session]:
    with request.app.state.db_factory() as db:
        yield db


SettingsDep = Annotated[Settings, Depends(get_settings)]
DbDep = Annotated[Session, Depends(get_db)]


def get_current_user(request: Request, db: DbDep, settings: SettingsDep) -> User:
    """The user of the session cookie (401 without a valid one).  State-changing requests must also send
    the ``csrftoken`` cookie's value in ``X-CSRF-Token`` (double submit; the token is an HMAC of the
    session token, so a cookie planted by another site cannot match) — else 403."""
    token = request.cookies.get(SESSION_COOKIE)
    user = user_for_token(db, token)
    if user is None:
        raise HTTPException(401, "not logged in (or the login has expired)")
    if request.method not in SAFE_METHODS:
        header = request.headers.get(CSRF_HEADER, "")
        cookie = request.cookies.get(CSRF_COOKIE, "")
        expected = csrf_token_for(settings.resolved_secret_key, token)
        if not (header and hmac.compare_digest(header, cookie) and hmac.compare_digest(header, expected)):
            raise HTTPException(403, f"missing or wrong {CSRF_HEADER} header (send the {CSRF_COOKIE} "
                                     f"cookie's value)")
    # end the read: the connection goes back to the pool while this request waits for a thread to run its
    # route, so waiting requests cannot hold every connection that running ones need (issue 15.4)
    db.commit()
    request.state.user = user
    return user


CurrentUser = Annotated[User, Depends(get_current_user)]


def get_admin(user: CurrentUser) -> User:
    if user.role != "admin":
        raise HTTPException(403, "only a clinic administrator may do this")
    return user


AdminUser = Annotated[User, Depends(get_admin)]


def client_address(request: Request) -> str:
    return request.client.host if request.client else "unknown"
