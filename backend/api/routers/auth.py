"""Login, logout, the current user, password change."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, Response

from backend.api.deps import CSRF_COOKIE, SESSION_COOKIE, CurrentUser, DbDep, SettingsDep, client_address
from backend.api.login_sockets import login_sockets
from backend.api.schemas.auth import ClinicOut, LoginIn, PasswordChangeIn, SessionState, UserOut
from backend.services import audit
from backend.services.accounts import (
    AccountError,
    authenticate,
    change_password,
    csrf_token_for,
    end_login_session,
    normalise_email,
    start_login_session,
    user_for_token,
)

router = APIRouter(tags=["auth"])


def user_out(user) -> UserOut:
    return UserOut(id=user.id, email=user.email, role=user.role, full_name=user.full_name,
                   clinic=ClinicOut(id=user.clinic.id, name=user.clinic.name))


def _set_login_cookies(response: Response, settings, token: str) -> None:
    max_age = int(settings.session_hours * 3600)
    response.set_cookie(SESSION_COOKIE, token, max_age=max_age, httponly=True, samesite="lax",
                        secure=settings.cookie_secure, path="/")
    # readable by the page's script, which echoes it in X-CSRF-Token
    response.set_cookie(CSRF_COOKIE, csrf_token_for(settings.resolved_secret_key, token), max_age=max_age,
                        httponly=False, samesite="strict", secure=settings.cookie_secure, path="/")


@router.post("/auth/login", response_model=UserOut,
             responses={401: {"description": "wrong e-mail or password"}, 429: {"description": "too many tries"}})
def login(body: LoginIn, request: Request, response: Response, db: DbDep, settings: SettingsDep) -> UserOut:
    limiter = request.app.state.login_limiter
    email, client = normalise_email(body.email), client_address(request)
    wait_s = limiter.blocked_for(email, client)
    if wait_s:
        raise HTTPException(429, f"too many failed logins; try again in {wait_s} s",
                            headers={"Retry-After": str(wait_s)})
    user = authenticate(db, body.email, body.password)
    if user is None:
        limiter.failed(email, client)
        audit.record(db, None, "login_failed", client=client, email=email)
        db.commit()
        raise HTTPException(401, "wrong e-mail or password")
    token = start_login_session(db, user, settings.session_hours)
    audit.record(db, user, "login", client=client)
    db.commit()
    _set_login_cookies(response, settings, token)
    return user_out(user)


@router.post("/auth/logout", status_code=204)
def logout(request: Request, user: CurrentUser, db: DbDep) -> Response:
    end_login_session(db, request.cookies[SESSION_COOKIE])
    audit.record(db, user, "logout", client=client_address(request))
    db.commit()
    login_sockets(request.app).end_login(request.cookies[SESSION_COOKIE])    # its live WebSockets close
    response = Response(status_code=204)
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")
    return response


@router.get("/auth/session", response_model=SessionState)
def session_state(request: Request, db: DbDep) -> SessionState:
    """Who is logged in, without a 401 when nobody is (the dashboard's first question)."""
    user = user_for_token(db, request.cookies.get(SESSION_COOKIE))
    return SessionState(user=user_out(user) if user else None)


@router.get("/me", response_model=UserOut)
def me(user: CurrentUser) -> UserOut:
    return user_out(user)


@router.post("/me/password", status_code=204, responses={422: {"description": "wrong current password"},
                                                          429: {"description": "too many wrong current passwords"}})
def password(body: PasswordChangeIn, request: Request, user: CurrentUser, db: DbDep) -> Response:
    # a stolen login cookie must not be a way to guess the password: wrong current passwords are limited
    limiter = request.app.state.login_limiter
    wait_s = limiter.password_blocked_for(user.id)
    if wait_s:
        raise HTTPException(429, f"too many wrong current passwords; try again in {wait_s} s",
                            headers={"Retry-After": str(wait_s)})
    try:
        change_password(db, user, body.current_password, body.new_password,
                        keep_token=request.cookies.get(SESSION_COOKIE))
    except AccountError as exc:
        if str(exc).startswith("current_password"):
            limiter.password_failed(user.id)
        raise HTTPException(422, str(exc)) from None
    audit.record(db, user, "password_changed", client=client_address(request))
    db.commit()
    # the other logins it ended: their live WebSockets close
    login_sockets(request.app).end_other_logins(user.id, request.cookies.get(SESSION_COOKIE))
    return Response(status_code=204)
