"""Input that no route may receive, refused with a 422 that names the field and never echoes the input.

* JSON bodies are parsed strictly, before any route sees them (:class:`StrictJsonBodies`): Python's JSON
  parser accepts ``NaN``, ``Infinity``, ``-Infinity``, numbers that overflow to infinity (``1e999``) and
  lone surrogate escapes (``"\\ud800"``), none of which is JSON (RFC 8259) and none of which a reply can
  carry back; integers of more than 4300 digits make it raise a bare ValueError (a 400 from FastAPI).
  All of these, invalid UTF-8 and nesting too deep for the parser get the same 422 as a syntax error,
  with the JSON path (``email``, ``markers.knee.x``) or the byte position.
* Text fields refuse control characters (:data:`SingleLine`, :data:`MultiLine`): PostgreSQL cannot store
  NUL in text at all (a 500 before), SQLite stores it and ``LIKE '%\\0%'`` then matches everything.
* :func:`validation_reply` turns any validation error into ``{"detail", "errors"}`` with the field, the
  error type and its message only — no ``input``, no ``ctx`` — and every string made encodable, so that
  building the reply cannot fail whatever the request held.
"""

from __future__ import annotations

import email.message
import json
import math
import unicodedata
from collections.abc import Iterable
from typing import Annotated, Any

from pydantic import AfterValidator

# ---- text fields ---------------------------------------------------------------------------------------

_MULTILINE_OK = frozenset("\t\n\r")


def _control_problem(text: str, allowed: frozenset[str]) -> str | None:
    for i, ch in enumerate(text):
        cat = unicodedata.category(ch)
        if cat == "Cc" and ch not in allowed:
            return f"control character U+{ord(ch):04X} at position {i}"
        if cat == "Cs":
            return f"invalid Unicode (a lone surrogate) at position {i}"
    return None


def single_line(value: str | None) -> str | None:
    """A one-line text field: no control characters at all (no NUL, no tab, no line break)."""
    if value is not None:
        problem = _control_problem(value, frozenset())
        if problem:
            raise ValueError(f"{problem}: this field takes one line of printable text")
    return value


def multi_line(value: str | None) -> str | None:
    """A free-text field (notes): tab and line breaks allowed, other control characters not."""
    if value is not None:
        problem = _control_problem(value, _MULTILINE_OK)
        if problem:
            raise ValueError(f"{problem}: only tab and line breaks are allowed among control characters")
    return value


SingleLine = Annotated[str, AfterValidator(single_line)]
MultiLine = Annotated[str, AfterValidator(multi_line)]


# ---- the 422 reply -------------------------------------------------------------------------------------

_LOC_SKIP = ("body", "query", "path", "form", "header", "cookie")


def _safe_text(value: Any, limit: int = 300) -> str:
    """``value`` as text that JSON-encodes and prints: lone surrogates and control characters escaped."""
    text = value if isinstance(value, str) else str(value)
    text = text.encode("utf-8", "backslashreplace").decode("utf-8")
    text = "".join(ch if ch.isprintable() else f"\\x{ord(ch):02x}" for ch in text)
    return text if len(text) <= limit else text[:limit] + "…"


def _safe_loc(loc: Iterable[Any]) -> list[str | int]:
    out: list[str | int] = []
    for part in loc:
        if isinstance(part, bool) or not isinstance(part, (int, str)):
            part = str(part)
        out.append(part if isinstance(part, int) else _safe_text(part, 80))
    return out


def validation_reply(errors: Iterable[dict]) -> dict:
    """The body of a 422: ``detail`` one readable line naming the fields (at most five), ``errors`` the
    list for programs: ``{"type", "loc", "msg"}`` each.  The rejected input is never repeated (it may be
    NaN, invalid Unicode or simply the patient's data)."""
    items = []
    for err in errors:
        msg = err.get("msg", "invalid")
        if err.get("type") == "json_invalid" and isinstance(err.get("ctx"), dict) and err["ctx"].get("error"):
            msg = f"{msg}: {err['ctx']['error']}"
        items.append({"type": _safe_text(err.get("type", "value_error"), 80), "loc": _safe_loc(err.get("loc", ())),
                      "msg": _safe_text(msg)})
    parts = []
    for item in items[:5]:
        loc = item["loc"]
        if item["type"] == "json_invalid" and len(loc) == 2 and isinstance(loc[1], int):
            where = f"body, byte {loc[1]}"              # a syntax or encoding error: where it is in the body
        else:
            where = ".".join(str(x) for x in loc if x not in _LOC_SKIP) or (loc[0] if loc else "request")
        parts.append(f"{where}: {item['msg']}")
    return {"detail": "; ".join(parts), "errors": items}


# ---- strict JSON ---------------------------------------------------------------------------------------

class StrictJsonError(ValueError):
    """``kind`` "json_invalid" (syntax or encoding; ``loc`` = ("body", byte position)) or "json_value_refused"
    (a value JSON does not allow; ``loc`` = ("body", *its path))."""

    def __init__(self, kind: str, loc: tuple, msg: str) -> None:
        super().__init__(msg)
        self.kind, self.loc, self.msg = kind, loc, msg


class _Refused:
    """What the lenient parser's hooks return for a value JSON does not allow; found afterwards with its path."""

    __slots__ = ("why",)

    def __init__(self, why: str) -> None:
        self.why = why


def _constant(name: str) -> _Refused:
    return _Refused(f"{name} (numbers must be finite)")


def _float(text: str) -> float | _Refused:
    value = float(text)
    return value if math.isfinite(value) else _Refused("a number beyond the 64-bit float range (numbers must be "
                                                       "finite)")


def _int(text: str) -> int | _Refused:
    try:
        return int(text)
    except ValueError:               # more than sys.get_int_max_str_digits() digits
        return _Refused(f"an integer of {len(text.lstrip('-'))} digits (too large)")


def _lone_surrogate(text: str) -> bool:
    return any("\ud800" <= ch <= "\udfff" for ch in text)


def _find_refused(doc: Any) -> tuple[tuple, str] | None:
    """(path, reason) of the first value JSON does not allow, depth first; iterative (no recursion limit)."""
    stack: list[tuple[tuple, Any]] = [((), doc)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, _Refused):
            return path, value.why
        if isinstance(value, str):
            if _lone_surrogate(value):
                return path, "a lone surrogate escape (\\ud800–\\udfff without its pair): invalid Unicode"
        elif isinstance(value, dict):
            items = list(value.items())
            for key, _ in items:
                if _lone_surrogate(key):
                    return path, "a key with a lone surrogate escape: invalid Unicode"
            stack.extend((path + (key,), v) for key, v in reversed(items))
        elif isinstance(value, list):
            stack.extend((path + (i,), v) for i, v in reversed(list(enumerate(value))))
    return None


def parse_strict_json(body: bytes) -> Any:
    """``body`` as JSON (RFC 8259: finite numbers, valid Unicode), else :class:`StrictJsonError` whose
    ``loc`` is ``("body", byte position)`` or ``("body", *json path)``."""
    encoding = json.detect_encoding(body)        # as json.loads(bytes) does, but without "surrogatepass"
    try:
        text = body.decode(encoding)
    except UnicodeDecodeError as exc:
        raise StrictJsonError("json_invalid", ("body", exc.start),
                              f"JSON decode error: the body is not valid {encoding.upper()}") from None
    try:
        doc = json.loads(text, parse_constant=_constant, parse_float=_float, parse_int=_int)
    except json.JSONDecodeError as exc:
        raise StrictJsonError("json_invalid", ("body", exc.pos), f"JSON decode error: {exc.msg}") from None
    except RecursionError:
        raise StrictJsonError("json_invalid", ("body",), "JSON decode error: nested too deeply") from None
    found = _find_refused(doc)
    if found is not None:
        path, why = found
        raise StrictJsonError("json_value_refused", ("body", *path), f"not allowed in JSON: {why}")
    return doc


def _is_json(content_type: bytes | None) -> bool:
    """FastAPI's rule for a body it parses as JSON: application/json or application/…+json (a body without
    a Content-Type is not JSON to it: ``strict_content_type``, the default)."""
    if content_type is None:
        return False
    message = email.message.Message()
    message["content-type"] = content_type.decode("latin-1")
    if message.get_content_maintype() != "application":
        return False
    subtype = message.get_content_subtype()
    return subtype == "json" or subtype.endswith("+json")


class StrictJsonBodies:
    """ASGI middleware: every JSON request body (as FastAPI decides what is JSON) must be strict JSON, else
    422 before any route runs — the same reply as any validation error (:func:`validation_reply`).  The
    connection is kept open (a normal reply).  A body that passes is handed on unchanged; FastAPI's own
    parser reads valid JSON exactly as the strict one does.

    This covers every body route, present and future (login, password, patients, sessions, cycles, photos,
    live).  On ``POST /api/auth/login`` the refusal comes before the login rate limiter, and that is no way
    around it: a refused body never reaches ``authenticate``, so no password is ever checked without the
    limiter's ``blocked_for`` first and its count after a failure."""

    _BODY_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope.get("method") not in self._BODY_METHODS:
            return await self.app(scope, receive, send)
        content_type = None
        for name, value in scope.get("headers") or ():
            if name == b"content-type":
                content_type = value
        if not _is_json(content_type):
            return await self.app(scope, receive, send)
        chunks, more, disconnected = [], True, False
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                disconnected = True
                break
            chunks.append(message.get("body", b""))
            more = message.get("more_body", False)
        body = b"".join(chunks)
        if body and not disconnected:
            try:
                parse_strict_json(body)
            except StrictJsonError as exc:
                reply = json.dumps(validation_reply([{"type": exc.kind, "loc": exc.loc, "msg": exc.msg}]),
                                   ensure_ascii=True).encode()
                await send({"type": "http.response.start", "status": 422,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"content-length", str(len(reply)).encode())]})
                await send({"type": "http.response.body", "body": reply})
                return
        replayed = False

        async def replay():
            nonlocal replayed
            if not replayed:
                replayed = True
                if disconnected:
                    return {"type": "http.disconnect"}
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)
