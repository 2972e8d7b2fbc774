"""Fuzz every operation of a real `genulab serve`'s /openapi.json with schemathesis, logged in.

The server is the real one (uvicorn on 127.0.0.1, SQLite, embedded worker), seeded with a patient and two
sessions (one analysed) so that ids that exist are in play (hypothesis favours small integers).
schemathesis' own runner (``schemathesis run`` in a subprocess; its lazy pytest loader
``schemathesis.pytest.from_fixture`` fails on pytest 9.2: ``'Function' object has no attribute '_nodeid'``)
sends positive and negative data in its examples, coverage, fuzzing and stateful phases and checks
``not_a_server_error`` (no 5xx) on every operation.  One worker: with two threads, CPython 3.11.7's
``ast.parse`` (called by hypothesis to describe lambdas) fails with "AST constructor recursion depth mismatch".

On top of what schemathesis generates, a ``map_case`` hook puts the values that broke the service before
(issue 15.1–15.3) into half of the cases, one per case: NaN or ±Infinity for a JSON number or a whole JSON
body, an integer id or number of 2**31 - 1, 2**31, 2**63 or 10**30 in the path, the query or a JSON body,
and NUL, other control characters or (JSON only: nothing else can carry one) a lone surrogate in a string.
The case carries its injection in an ``X-Fuzz-Injected`` header, so that the tally counts them.  The whole
run is made against SQLite and against a real PostgreSQL (the scale-out tests' cluster).

This module is also the run's hooks file (``SCHEMATHESIS_HOOKS``; the hooks exist only when
``FUZZ_GENULAB_URL`` is set): an auth provider logs in like the dashboard does and puts the session and
``csrftoken`` cookies and the ``X-CSRF-Token`` header on every request, so the authenticated code paths run
and not just the 401 in front of them; a fuzzed ``POST /api/auth/logout`` is sent with a login of its own so
that it does not end the shared one (should it end anyway, the next 401 logs in again and repeats the
request).  An ``after_call`` hook writes every response's status code to a file, from which the test checks,
independently of schemathesis, that there was no 5xx, that every operation was reached, and that every
protected one got past authentication (some answer other than 401/403).
"""

from __future__ import annotations

import os
import random
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

import pytest

pytest_plugins = ["tests.backend.service.servers"]      # the PostgreSQL fixtures

ADMIN = ("fuzz-admin@clinic-f.example", "fuzz-admin-password-1", "Clinic F")
PUBLIC = {"POST /api/auth/login", "GET /api/health", "GET /api/warnings"}
URL_ENV, STATUS_LOG_ENV = "FUZZ_GENULAB_URL", "FUZZ_GENULAB_STATUS_LOG"
INJECTED_HEADER = "X-Fuzz-Injected"
MAX_EXAMPLES = 30           # per operation and phase; a run takes one to two minutes per engine


if os.environ.get(URL_ENV):             # loaded by `schemathesis run` as its hooks file
    import requests
    import schemathesis

    _log_lock = threading.Lock()

    def _login() -> dict[str, str]:
        r = requests.post(os.environ[URL_ENV] + "/api/auth/login", json={"email": ADMIN[0], "password": ADMIN[1]},
                          timeout=30)
        r.raise_for_status()
        return dict(r.cookies)

    def _use_login(case, cookies: dict[str, str]) -> None:
        case.cookies = {**(case.cookies or {}), **cookies}
        case.headers = {**(case.headers or {}), "X-CSRF-Token": cookies["csrftoken"]}

    @schemathesis.auth().skip_for(path="/api/auth/login").skip_for(path="/api/health") \
        .skip_for(path="/api/warnings")
    class GenulabLogin:
        def get(self, case, context):
            return _login()

        def set(self, case, data, context):
            _use_login(case, data)

    @schemathesis.hook
    def before_call(context, case, kwargs):
        # a logout gets a login of its own, so that it does not end the one every other request shares
        if case.method.upper() == "POST" and case.path == "/api/auth/logout":
            _use_login(case, _login())

    @schemathesis.hook
    def after_call(context, case, response):
        injected = (case.headers or {}).get(INJECTED_HEADER, "-")
        with _log_lock, open(os.environ[STATUS_LOG_ENV], "a") as fh:
            fh.write(f"{case.method.upper()} {case.path} {response.status_code} {injected}\n")

    _rng = random.Random(20240611)
    _NON_FINITE = (float("nan"), float("inf"), float("-inf"))
    _BIG = (2**31 - 1, 2**31, 2**63, 10**30)
    _CONTROL = ("\x00", "\x01", "\x1b", "\x7f", "\x85")
    # a lone surrogate stands in the case as a private-use character (schemathesis validates the case's body
    # with strings that must encode) and becomes the escape \ud800 / \udfff only in the JSON text sent
    _SURROGATE = ("\ue000", "\ue001")
    _SURROGATE_ESCAPES = {"\\ue000": "\\ud800", "\\ue001": "\\udfff"}

    @schemathesis.serializer("application/json")
    def _fuzzed_json(ctx, value):
        """JSON as Python writes it (NaN and Infinity included: requests refuses them), with the lone
        surrogates put in."""
        import json

        if isinstance(value, bytes):
            return value
        text = json.dumps(value, default=str)            # ensure_ascii: every non-ASCII character escaped
        for token, escape in _SURROGATE_ESCAPES.items():
            text = text.replace(token, escape)
        return text.encode()

    def _leaves(value, path=()):
        """(path, value) of every number and string in a JSON document."""
        if isinstance(value, dict):
            for k, v in value.items():
                yield from _leaves(v, path + (k,))
        elif isinstance(value, list):
            for i, v in enumerate(value):
                yield from _leaves(v, path + (i,))
        elif isinstance(value, (int, float, str)) and not isinstance(value, bool):
            yield path, value

    def _replaced(doc, path, new):
        if not path:
            return new
        head, rest = path[0], path[1:]
        if isinstance(doc, dict):
            return {**doc, head: _replaced(doc[head], rest, new)}
        return [_replaced(v, rest, new) if i == head else v for i, v in enumerate(doc)]

    def _bad_text(text: str, alphabet) -> str:
        ch = _rng.choice(alphabet)
        i = _rng.randint(0, len(text))
        return text[:i] + ch + text[i:]

    def _text_kind(alphabet) -> str:
        return "surrogate" if alphabet is _SURROGATE else "nul" if alphabet is _CONTROL else "control"

    def _injection_points(case) -> list:
        """(location, key or path, current value) of every value the hook may replace."""
        choices = []
        for k, v in (case.path_parameters or {}).items():
            if isinstance(v, int) and not isinstance(v, bool):
                choices.append(("path", k, v))
        for k, v in (case.query or {}).items():
            if isinstance(v, (int, str)) and not isinstance(v, bool):
                choices.append(("query", k, v))
        body = case.body
        is_json = (case.media_type or "").endswith("json")
        if is_json and isinstance(body, (dict, list, int, float, str)) and not isinstance(body, bool):
            choices.append(("body-root", (), body))
            choices.extend(("body", p, v) for p, v in _leaves(body))
        elif isinstance(body, dict):               # a form: text fields only (the files stay)
            choices.extend(("form", k, v) for k, v in body.items() if isinstance(v, str))
        return choices

    def _bad_value(where: str, value) -> tuple:
        """(the replacement, its kind for the injected header)."""
        if isinstance(value, str):
            alphabet = _SURROGATE if where in ("body", "body-root") and _rng.random() < 0.3 else _CONTROL
            new, kind = _bad_text(value, alphabet), _text_kind(alphabet)
            if alphabet is _CONTROL and "\x00" not in new:
                kind = "control"
            return new, kind
        if where == "body-root" or isinstance(value, float) or (where == "body" and _rng.random() < 0.4):
            return _rng.choice(_NON_FINITE), "nan"
        return _rng.choice(_BIG), "big-int"

    @schemathesis.hook
    def map_case(context, case):
        if _rng.random() < 0.5:
            return case
        choices = _injection_points(case)
        if not choices:
            return case
        where, key, value = _rng.choice(choices)
        new, kind = _bad_value(where, value)
        if where == "path":
            case.path_parameters = {**case.path_parameters, key: new}
        elif where == "query":
            case.query = {**case.query, key: new}
        elif where == "form":
            case.body = {**case.body, key: new}
        else:
            case.body = _replaced(case.body, key, new)
        case.headers = {**(case.headers or {}), INJECTED_HEADER: kind}
        return case


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def fuzz_server(request, tmp_path_factory, lunge_csv):
    from tests.backend.service.harness import Api, Server, genulab, service_env

    data = tmp_path_factory.mktemp(f"fuzz-{request.param}") / "data"
    extra = {}
    if request.param == "postgresql":
        extra["GENULAB_DATABASE_URL"] = request.getfixturevalue("postgres_cluster").new_database()
    # the fuzzer's failed logins must not lock the auth provider's logins from 127.0.0.1 out (429)
    env = service_env(data, GENULAB_LOGIN_FAILURES_PER_MINUTE="100000", **extra)
    r = genulab("create-user", "--email", ADMIN[0], "--password", ADMIN[1], "--clinic", ADMIN[2], "--admin",
                env=env)
    assert r.returncode == 0, r.stderr
    server = Server(data, env).wait_ready()
    server.engine = request.param
    try:
        seed = Api(server.base_url)
        seed.login(*ADMIN[:2])
        pid = seed.create_patient("Fuzz Patient")
        sid = seed.upload(pid, [("lunge.csv", lunge_csv)]).json()["id"]
        assert seed.wait_analysed(sid)["status"] == "done"
        r = seed.upload(pid, [("lunge.csv", lunge_csv)], side="left", task="squat")   # a second one, queued
        assert r.status_code == 201, r.text
        yield server
    finally:
        server.stop()


def test_openapi_fuzz_no_server_error(fuzz_server, tmp_path):
    status_log = tmp_path / "statuses.txt"
    env = {**os.environ, URL_ENV: fuzz_server.base_url, STATUS_LOG_ENV: str(status_log),
           "SCHEMATHESIS_HOOKS": str(Path(__file__).resolve()), "NO_COLOR": "1"}
    cmd = [sys.executable, "-m", "schemathesis.cli", "run", fuzz_server.base_url + "/openapi.json",
           "--checks", "not_a_server_error", "--phases", "examples,coverage,fuzzing,stateful",
           "--max-examples", str(MAX_EXAMPLES), "--seed", "20240611", "--workers", "1",
           "--request-timeout", "60", "--output-truncate", "false"]
    t0 = time.monotonic()
    # cwd: schemathesis keeps a crash cache in ./.schemathesis
    run = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    elapsed = time.monotonic() - t0
    out = run.stdout + run.stderr
    server_log = fuzz_server.log()
    print(f"schemathesis run: {elapsed:.1f} s, exit {run.returncode}")
    print(out[-6000:])
    assert run.returncode == 0, (f"schemathesis found failures (exit {run.returncode}):\n{out[-20000:]}\n"
                                 f"--- server log ---\n{server_log[-10000:]}")

    statuses: dict[str, Counter] = defaultdict(Counter)
    injected: Counter = Counter()
    answers: dict[str, Counter] = defaultdict(Counter)
    server_errors = 0
    for line in status_log.read_text().splitlines():
        method, path, code, kind = line.split(" ")
        statuses[f"{method} {path}"][int(code)] += 1
        injected[kind] += 1
        answers[kind][int(code)] += 1
        server_errors += int(code) >= 500
    print({label: dict(seen) for label, seen in sorted(statuses.items())})
    print(f"FUZZ FIGURE [{fuzz_server.engine}]: {sum(injected.values())} requests, "
          f"{sum(n for k, n in injected.items() if k != '-')} with an injected value "
          f"({', '.join(f'{k} {n}' for k, n in sorted(injected.items()) if k != '-')}), "
          f"{server_errors} server errors; answers to the injected ones: "
          f"{ {k: dict(sorted(c.items())) for k, c in sorted(answers.items()) if k != '-'} }")
    # our own tally agrees: no 5xx at all, and every operation was reached ...
    assert server_errors == 0, statuses
    assert not any(code >= 500 for seen in statuses.values() for code in seen), statuses
    # ... the injected values were really sent, many of each kind ...
    for kind in ("nan", "big-int", "nul", "surrogate"):
        assert injected[kind] >= 20, f"only {injected[kind]} requests with an injected {kind}: {dict(injected)}"
    assert "Traceback" not in server_log, server_log[-10000:]
    import httpx
    schema = httpx.get(fuzz_server.base_url + "/openapi.json").json()
    operations = {f"{m.upper()} {p}" for p, item in schema["paths"].items() for m in item}
    assert len(operations) >= 15, operations
    assert operations <= set(statuses), f"never called: {operations - set(statuses)}"
    # ... and got past authentication at least once (not only 401 no login / 403 CSRF or not admin)
    for label in operations - PUBLIC:
        assert set(statuses[label]) - {401, 403}, f"{label}: only {dict(statuses[label])}"
