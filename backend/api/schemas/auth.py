"""Login, the current user and password change (routers/auth.py)."""

from __future__ import annotations

from pydantic import BaseModel, Field

from backend.api.strict_input import SingleLine


class LoginIn(BaseModel):
    email: SingleLine = Field(min_length=3, max_length=320)
    password: str = Field(min_length=1, max_length=1000)


class PasswordChangeIn(BaseModel):
    current_password: str = Field(min_length=1, max_length=1000)
    new_password: str = Field(min_length=8, max_length=1000)


class ClinicOut(BaseModel):
    id: int
    name: str


class UserOut(BaseModel):
    id: int
    email: str
    role: str
    full_name: str
    clinic: ClinicOut


class SessionState(BaseModel):
    user: UserOut | None
