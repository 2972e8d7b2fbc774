"""Clinics, users, passwords (argon2id) and login sessions."""

from __future__ import annotations

import hashlib
import hmac
import secrets
from datetime import UTC, datetime, timedelta

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from backend.db.models import Clinic, LoginSession, User, utcnow

_hasher = PasswordHasher()   # argon2id with the library's current recommended parameters
# verified against on unknown e-mails so that a missing account takes as long as a wrong password
_DUMMY_HASH = _hasher.hash("not a password")
MIN_PASSWORD_LENGTH = 8


class AccountError(ValueError):
    """Bad account input (duplicate e-mail, short password …); the message names the field."""


def normalise_email(email: str) -> str:
    return email.strip().lower()


def check_password_rules(password: str, field: str = "password") -> None:
    if len(password) < MIN_PASSWORD_LENGTH:
        raise AccountError(f"{field}: at least {MIN_PASSWORD_LENGTH} characters")


def hash_password(password: str) -> str:
    return _hasher.hash(password)


def get_or_create_clinic(db: Session, name: str) -> Clinic:
    name = name.strip()
    if not name:
        raise AccountError("clinic: a name is required")
    clinic = db.scalar(select(Clinic).where(Clinic.name == name))
    if clinic is None:
        clinic = Clinic(name=name)
        db.add(clinic)
        db.flush()
    return clinic


def create_user(db: Session, email: str, password: str, clinic_name: str, *, admin: bool = False,
                full_name: str = "") -> User:
    email = normalise_email(email)
    if "@" not in email or email.startswith("@") or email.endswith("@"):
        raise AccountError(f"email: {email!r} is not an e-mail address")
    check_password_rules(password)
    if db.scalar(select(User).where(User.email == email)) is not None:
        raise AccountError(f"email: a user {email} already exists")
    clinic = get_or_create_clinic(db, clinic_name)
    user = User(clinic_id=clinic.id, email=email, password_hash=hash_password(password),
                role="admin" if admin else "clinician", full_name=full_name)
    db.add(user)
    db.flush()
    return user


def authenticate(db: Session, email: str, password: str) -> User | None:
    user = db.scalar(select(User).where(User.email == normalise_email(email)))
    try:
        if user is None or not user.is_active:
            _hasher.verify(_DUMMY_HASH, password + "x")
            return None
        _hasher.verify(user.password_hash, password)
    except (VerificationError, InvalidHashError):
        return None
    if _hasher.check_needs_rehash(user.password_hash):
        user.password_hash = hash_password(password)
    return user


def token_sha256(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def start_login_session(db: Session, user: User, hours: float) -> str:
    """A new random session token (returned once, for the cookie); only its hash is stored."""
    token = secrets.token_urlsafe(32)
    db.add(LoginSession(token_sha256=token_sha256(token), user_id=user.id,
                        expires_at=utcnow() + timedelta(hours=hours)))
    # housekeeping: expired sessions of this user go
    db.execute(delete(LoginSession).where(LoginSession.user_id == user.id,
                                          LoginSession.expires_at < utcnow()))
    return token


def user_for_token(db: Session, token: str | None) -> User | None:
    if not token:
        return None
    login = db.scalar(select(LoginSession).where(LoginSession.token_sha256 == token_sha256(token)))
    if login is None or login.expires_at < datetime.now(UTC) or not login.user.is_active:
        return None
    return login.user


def end_login_session(db: Session, token: str) -> None:
    db.execute(delete(LoginSession).where(LoginSession.token_sha256 == token_sha256(token)))


def change_password(db: Session, user: User, current: str, new: str, keep_token: str | None) -> None:
    try:
        _hasher.verify(user.password_hash, current)
    except (VerificationError, InvalidHashError):
        raise AccountError("current_password: wrong password") from None
    check_password_rules(new, "new_password")
    user.password_hash = hash_password(new)
    user.password_changed_at = utcnow()
    # every other browser logged in as this user is logged out
    q = delete(LoginSession).where(LoginSession.user_id == user.id)
    if keep_token:
        q = q.where(LoginSession.token_sha256 != token_sha256(keep_token))
    db.execute(q)


def csrf_token_for(secret_key: str, session_token: str) -> str:
    """The CSRF token bound to a login session (signed double submit: a planted cookie cannot match)."""
    return hmac.new(secret_key.encode(), b"csrf:" + session_token.encode(), hashlib.sha256).hexdigest()
