"""Another clinic's ids are 404, on every route (issue 16).

The routes are not listed by hand: every ``/api`` operation of the app's OpenAPI document with a path
parameter, and every WebSocket route found by walking ``app.routes``, is called by clinic B's user with
clinic A's ids, with a body (and required query parameters) made valid from the operation's OpenAPI
schema, so the 404 comes from the clinic-scoped look-up and not from validation (FastAPI validates path,
query and body before the handler runs, so a handler's 404 also proves the request was valid).  A new path
parameter the test cannot fill fails the test, naming what to add to ``PATH_VALUES``.

In-process (FastAPI's TestClient) on a real SQLite file; clinic A's data is made through the API (patient,
upload, photos, saved alignment) and its analysis is run in the test's thread.  A live capture of clinic A
is a ``live_capture`` row (a capture of another API process that was interrupted): the look-up of every
live route goes through it when the capture is not one of this process' own.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from sqlalchemy import select

from backend.db.engine import migrate, session_factory
from backend.settings import Settings

EMAIL_A, PASSWORD_A = "alice@clinic-a.example", "alice-password-1"
EMAIL_B, PASSWORD_B = "bob@clinic-b.example", "bob-password-22"

# path parameter → how to get the value of clinic A's object (``ids``: what the fixture made).  A route
# with a path parameter missing here fails test_every_path_parameter_can_be_filled: add it.
PATH_VALUES: dict[str, Callable[[dict[str, Any]], Any]] = {
    "patient_id": lambda ids: ids["patient_id"],
    "session_id": lambda ids: ids["session_id"],
    "capture_id": lambda ids: ids["capture_id"],
    "view": lambda ids: "front",          # a photo clinic A uploaded (session_id gives the clinic)
    "number": lambda ids: 1,              # a cycle of clinic A's analysed lunge
}

# WebSocket path parameters (not in OpenAPI), likewise
WS_PATH_VALUES: dict[str, Callable[[dict[str, Any]], Any]] = {
    "capture_id": lambda ids: ids["capture_id"],
}


# ---- the routes -------------------------------------------------------------------------------------------

def _operations(app) -> list[tuple[str, str, dict]]:
    """(METHOD, path template, OpenAPI operation) of every /api operation with a path parameter."""
    out = []
    for path, item in app.openapi()["paths"].items():
        if not path.startswith("/api/"):
            continue
        for method, op in item.items():
            if method not in ("get", "put", "post", "patch", "delete"):
                continue
            if any(p["in"] == "path" for p in op.get("parameters", [])) or "{" in path:
                out.append((method.upper(), path, op))
    return out


def _walk(routes, prefix: str = ""):
    for r in routes:
        sub = getattr(r, "original_router", None)             # FastAPI's included router
        if sub is not None:
            yield from _walk(sub.routes, prefix + r.include_context.prefix)
        elif getattr(r, "routes", None) is not None and not hasattr(r, "endpoint"):   # Mount / Router
            yield from _walk(r.routes, prefix + getattr(r, "path", ""))
        else:
            yield prefix, r


def _websockets(app) -> list[str]:
    from fastapi.routing import APIWebSocketRoute
    from starlette.routing import WebSocketRoute

    return sorted(prefix + r.path for prefix, r in _walk(app.routes)
                  if isinstance(r, (WebSocketRoute, APIWebSocketRoute)))


def _path_names(path: str) -> list[str]:
    import re

    return re.findall(r"{(\w+)(?::\w+)?}", path)


# ---- valid values from the OpenAPI schema -----------------------------------------------------------------

def _resolve(doc: dict, schema: dict) -> dict:
    while "$ref" in schema:
        node: Any = doc
        for part in schema["$ref"].lstrip("#/").split("/"):
            node = node[part]
        schema = node
    return schema


def _example(doc: dict, schema: dict) -> Any:
    """A value that validates against ``schema`` (required properties only); None for a binary file."""
    schema = _resolve(doc, schema)
    for key in ("anyOf", "oneOf"):
        if key in schema:
            options = [s for s in schema[key] if _resolve(doc, s).get("type") != "null"]
            return _example(doc, options[0])
    if "allOf" in schema:
        return _example(doc, schema["allOf"][0])
    if "const" in schema:
        return schema["const"]
    if "enum" in schema:
        return schema["enum"][0]
    if "default" in schema and schema["default"] is not None:
        return schema["default"]
    kind = schema.get("type")
    if kind == "object" or "properties" in schema:
        props = schema.get("properties", {})
        return {k: _example(doc, props[k]) for k in schema.get("required", [])}
    if kind == "array":
        return [_example(doc, schema.get("items", {})) for _ in range(max(1, schema.get("minItems", 1)))]
    if kind == "string":
        if schema.get("format") in ("binary", "byte") or schema.get("contentMediaType"):
            return None
        if schema.get("format") == "date-time":
            return "2026-01-02T03:04:05Z"
        return "x" * max(1, schema.get("minLength", 1))
    if kind in ("integer", "number"):
        lo = schema.get("minimum", schema.get("exclusiveMinimum", 0))
        hi = schema.get("maximum", schema.get("exclusiveMaximum", lo + 2))
        v = min(max(1, lo + 1 if "exclusiveMinimum" in schema else lo), hi)
        return int(v) if kind == "integer" else float(v)
    if kind == "boolean":
        return False
    raise AssertionError(f"the test cannot make a value for the schema {schema}: extend _example")


def _request(doc: dict, method: str, path: str, op: dict, ids: dict, files: dict[str, bytes]) -> dict:
    """httpx keyword arguments for the operation with clinic A's ids and a schema-valid body."""
    url = path
    for name in _path_names(path):
        assert name in PATH_VALUES, f"{method} {path}: add {name!r} to PATH_VALUES"
        url = url.replace("{" + name + "}", str(PATH_VALUES[name](ids)))
    params = {p["name"]: _example(doc, p["schema"]) for p in op.get("parameters", [])
              if p["in"] == "query" and p.get("required")}
    kw: dict[str, Any] = {"url": url, "params": params}
    content = op.get("requestBody", {}).get("content", {})
    if "application/json" in content:
        kw["json"] = _example(doc, content["application/json"]["schema"])
    elif "multipart/form-data" in content:
        schema = _resolve(doc, content["multipart/form-data"]["schema"])
        file_bytes = files["photo"] if "/photos/" in path else files["csv"]
        data, upload = {}, []
        for name in schema.get("required", []):
            value = _example(doc, schema["properties"][name])
            if value is None or (isinstance(value, list) and value and value[0] is None):
                upload.append((name, ("upload.bin", file_bytes, "application/octet-stream")))
            else:
                data[name] = value
        kw.update(data=data, files=upload)
    elif content:
        raise AssertionError(f"{method} {path}: request body {list(content)}: extend _request")
    return kw


# ---- clinic A's data --------------------------------------------------------------------------------------

def _login(client, email: str, password: str) -> dict[str, str]:
    client.post("/api/auth/login", json={"email": email, "password": password}).raise_for_status()
    return {"X-CSRF-Token": client.cookies["csrftoken"]}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from fastapi.testclient import TestClient

    from backend.api.app import create_app
    from backend.db.models import LiveCaptureRow, RecordingSession, User, utcnow
    from backend.formats.open_csv import write_session_csv
    from backend.jobs import JobQueue
    from backend.services.accounts import create_user
    from backend.services.analysis_jobs import run_analysis
    from estimator.simulate import simulate
    from tests.backend.photo.synthetic import pose_from_truth, render

    tmp = tmp_path_factory.mktemp("isolation")
    settings = Settings(data_dir=tmp / "data", database_url=f"sqlite:///{tmp / 'genulab.db'}", demo=False,
                        embedded_workers=0, secret_key="test-secret-key-" + "x" * 32)
    settings.ensure_data_dir()
    migrate(settings.resolved_database_url, settings.data_dir / "migrate.lock")
    with session_factory(settings.resolved_database_url)() as db:
        create_user(db, EMAIL_A, PASSWORD_A, "Clinic A")
        create_user(db, EMAIL_B, PASSWORD_B, "Clinic B")
        db.commit()

    sim = simulate("lunge", side="right", noise="mtw", seed=11, duration_s=20.0)
    write_session_csv(tmp / "lunge.csv", sim.recording)
    csv = (tmp / "lunge.csv").read_bytes()
    pose = pose_from_truth(sim.truth)
    photos = {v: render(pose, v, rng=np.random.default_rng(3)) for v in ("side", "front")}

    app = create_app(settings, JobQueue(settings))
    with TestClient(app, raise_server_exceptions=False) as a:
        b = TestClient(app, raise_server_exceptions=False)     # its own cookies; the lifespan runs once (a)
        csrf_a, csrf_b = _login(a, EMAIL_A, PASSWORD_A), _login(b, EMAIL_B, PASSWORD_B)

        r = a.post("/api/patients", json={"display_name": "Clinic A patient"}, headers=csrf_a)
        assert r.status_code == 201, r.text
        pid = r.json()["id"]
        r = a.post(f"/api/patients/{pid}/sessions", headers=csrf_a,
                   files=[("files", ("lunge.csv", csv, "text/csv"))], data={"side": "right", "task": "lunge"})
        assert r.status_code == 201, r.text
        sid, aid = r.json()["id"], r.json()["analysis_id"]
        assert run_analysis(app.state.db_factory, aid, settings.data_dir / "tmp", heartbeat_s=0.5) == "done"
        assert a.get(f"/api/sessions/{sid}").json()["status"] == "done"
        for view, photo in photos.items():
            r = a.put(f"/api/sessions/{sid}/photos/{view}", headers=csrf_a,
                      files={"file": (f"{view}.jpg", photo.data, "image/jpeg")})
            assert r.status_code == 201, r.text
        r = a.post(f"/api/sessions/{sid}/alignment", headers=csrf_a)
        assert r.status_code == 202, r.text

        with app.state.db_factory() as db:                # a capture another API process ran for clinic A
            sess = db.get(RecordingSession, sid)
            user_a = db.scalar(select(User).where(User.email == EMAIL_A))
            cid = "isolationcapture0001"
            status = dict(id=cid, state="interrupted", kind="awinda", port="/dev/ttyUSB0", port2=None,
                          patient_id=pid, side="right", task="lunge", thigh_id="00B4227B", shank_id="00B4227C",
                          rate_hz=100, started_at=utcnow().isoformat(), started_by=user_a.id, duration_s=0.0,
                          samples=0, dropped_packets=0, skipped_bytes=0, sensors=[], devices=[], alignment=None,
                          warnings=[], error=None, stop_reason=None, can_store=False, session_id=None,
                          raw_files=[], ws_path=f"/api/live/{cid}/ws")
            db.add(LiveCaptureRow(id=cid, clinic_id=sess.clinic_id, user_id=user_a.id, patient_id=pid, side="right",
                                  task="lunge", thigh_id="00B4227B", shank_id="00B4227C", rate_hz=100,
                                  kind="awinda", port="/dev/ttyUSB0", host=socket.gethostname(),
                                  directory=str(tmp / "no-such-capture-dir"), state="interrupted",
                                  owner="another-process", heartbeat_at=utcnow(), ended_at=utcnow(),
                                  status=status, error="its API process stopped"))
            db.commit()
        yield {"app": app, "a": a, "b": b, "csrf_a": csrf_a, "csrf_b": csrf_b,
               "ids": {"patient_id": pid, "session_id": sid, "capture_id": cid},
               "files": {"csv": csv, "photo": photos["front"].data}}


# ---- the tests --------------------------------------------------------------------------------------------

def test_every_path_parameter_can_be_filled(world):
    app = world["app"]
    ops = _operations(app)
    assert len(ops) >= 25, [f"{m} {p}" for m, p, _ in ops]         # the walk found the routes at all
    unknown = sorted({f"{name} (in {m} {p})" for m, p, _ in ops for name in _path_names(p)
                      if name not in PATH_VALUES})
    assert not unknown, (f"path parameters this test cannot fill: {unknown}. Add each to PATH_VALUES in "
                         f"{__file__}: how to get clinic A's value (create the object in the `world` fixture)")
    sockets = _websockets(app)
    assert sockets, "no WebSocket route found by walking app.routes (the live preview has one)"
    unknown = sorted({f"{name} (in {p})" for p in sockets for name in _path_names(p) if name not in WS_PATH_VALUES})
    assert not unknown, f"WebSocket path parameters this test cannot fill: {unknown}. Add them to WS_PATH_VALUES"


def test_another_clinics_ids_are_404_on_every_route(world):
    app, b, csrf_b = world["app"], world["b"], world["csrf_b"]
    doc = app.openapi()
    wrong = []
    # DELETEs last: one that wrongly succeeded would hide the other routes behind a deleted object
    for method, path, op in sorted(_operations(app), key=lambda o: o[0] == "DELETE"):
        kw = _request(doc, method, path, op, world["ids"], world["files"])
        r = b.request(method, headers=csrf_b, **kw)
        detail = r.json().get("detail") if r.headers.get("content-type", "").startswith("application/json") else None
        # the handler's own 404 ("no session 3"), not the router's "Not Found" for a path it does not know
        if r.status_code != 404 or detail in (None, "Not Found"):
            body = {k: v for k, v in kw.items() if k in ("json", "data", "params")}
            wrong.append(f"{method} {kw['url']} {body} → {r.status_code} {r.text[:200]}")
    assert not wrong, "clinic B reached clinic A's objects (or was refused for another reason):\n" + "\n".join(wrong)


def test_another_clinics_ids_are_404_on_every_websocket(world):
    from starlette.testclient import WebSocketDenialResponse

    app, b = world["app"], world["b"]
    for path in _websockets(app):
        url = path
        for name in _path_names(path):
            url = url.replace("{" + name + "}", str(WS_PATH_VALUES[name](world["ids"])))
        with pytest.raises(WebSocketDenialResponse) as denied:
            with b.websocket_connect(url, headers={"origin": "http://testserver"}) as ws:
                ws.receive_text()
        assert denied.value.status_code == 404, (url, denied.value.status_code, denied.value.text)


def test_the_ids_are_clinic_as(world):
    """Clinic A's own user reaches the same objects: the 404s above are about the clinic, not the ids."""
    app, a = world["app"], world["a"]
    doc = app.openapi()
    gets = [(m, p, op) for m, p, op in _operations(app) if m == "GET"]
    assert gets
    for method, path, op in gets:
        kw = _request(doc, method, path, op, world["ids"], world["files"])
        r = a.request(method, **kw)
        assert r.status_code == 200, (kw["url"], r.status_code, r.text[:300])
    for path in _websockets(app):
        url = path
        for name in _path_names(path):
            url = url.replace("{" + name + "}", str(WS_PATH_VALUES[name](world["ids"])))
        with a.websocket_connect(url, headers={"origin": "http://testserver"}) as ws:
            message = json.loads(ws.receive_text())
        assert message["capture_id"] == world["ids"]["capture_id"], message
