"""End to end over real HTTP against `genulab serve` (SQLite + embedded Huey worker) on 127.0.0.1."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import httpx
import numpy as np
import pytest

from tests.backend.service.conftest import CLINIC_A
from tests.backend.service.harness import REPO, Api


def test_upload_poll_angles_equal_cli(alice: Api, lunge_csv: bytes, tmp_path):
    pid = alice.create_patient("Ada Lovelace")
    r = alice.upload(pid, [("lunge.csv", lunge_csv)], side="right", task="lunge", thigh_id="00B4227B")
    assert r.status_code == 201, r.text
    created = r.json()
    assert created["status"] == "queued"
    session = alice.wait_analysed(created["id"])
    assert session["status"] == "done", session["analysis"]["error_message"]
    assert session["result"]["estimator_version"]
    assert session["thigh_id"] == "00B4227B" and session["format"] == "csv"
    assert session["files"][0]["size_bytes"] == len(lunge_csv)
    assert session["files"][0]["sha256"] == hashlib.sha256(lunge_csv).hexdigest()     # stored verbatim

    # the same numbers as the command line on the same file
    (tmp_path / "lunge.csv").write_bytes(lunge_csv)
    cli = subprocess.run([sys.executable, "-m", "backend.cli", "analyze", str(tmp_path / "lunge.csv"), "--side",
                          "right", "--out", str(tmp_path / "cli.csv")], cwd=REPO, capture_output=True, text=True)
    assert cli.returncode == 0, cli.stderr
    from backend.formats.angles_csv import read_angles_csv
    ref = read_angles_csv(tmp_path / "cli.csv")
    angles = alice.get(f"/api/sessions/{created['id']}/angles").json()
    for col, values in ref.items():
        np.testing.assert_allclose(angles[col], values, rtol=1e-8, atol=1e-7, err_msg=col)
    assert np.ptp(angles["flexion_deg"]) > 30        # a lunge, not a flat line
    thin = alice.get(f"/api/sessions/{created['id']}/angles", params={"max_points": 500}).json()
    n = len(ref["time_s"])
    k = -(-n // 500)
    assert thin["step"] == k and thin["time_s"][:3] == [ref["time_s"][0], ref["time_s"][k], ref["time_s"][2 * k]]
    assert thin["time_s"][-1] == ref["time_s"][-1] and len(thin["time_s"]) <= 501

    csv = alice.get(f"/api/sessions/{created['id']}/angles.csv")
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    assert csv.content == (tmp_path / "cli.csv").read_bytes()

    detail = alice.get(f"/api/patients/{pid}").json()
    assert [s["id"] for s in detail["sessions"]] == [created["id"]]


def test_warning_table_is_public_and_is_the_estimators(sqlite_server):
    from estimator.warning_codes import warning_table

    r = Api(sqlite_server.base_url).get("/api/warnings")        # no login: product text, no patient data
    assert r.status_code == 200, r.text
    assert r.json() == warning_table()
    assert {"no_standing", "input_samples_filled", "note"} <= {row["code"] for row in r.json()}


def test_warnings_are_served_with_their_codes(alice: Api, tmp_path):
    """A walk without its quiet standing at the start and with one dropped row: the upload's reply, the
    session's parse warnings and the served analysis carry the reader's and the estimator's codes."""
    import re

    from backend.formats.open_csv import write_session_csv
    from estimator.recording import Recording
    from estimator.simulate import simulate

    rec = simulate("gait", noise="mtw", seed=0).recording
    keep = (rec.time_s >= 5.0) & (rec.time_s <= 26.0)          # walking from the first to the last sample
    path = tmp_path / "walk.csv"
    write_session_csv(path, Recording(rec.time_s[keep] - rec.time_s[keep][0], rec.thigh_acc[keep],
                                      rec.thigh_gyr[keep], rec.shank_acc[keep], rec.shank_gyr[keep]))
    lines = path.read_text().splitlines(keepends=True)
    del lines[999]                                              # the row on line 1000: a time gap
    pid = alice.create_patient("Walking Only")
    r = alice.upload(pid, [("walk.csv", "".join(lines).encode())], side="right", task="gait")
    assert r.status_code == 201, r.text
    created = r.json()
    assert len(created["warnings"]) == 1, created
    gap = created["warnings"][0]
    assert gap["code"] == "input_samples_filled", gap
    assert re.fullmatch(r"time gap after line 999: inserted 1 interpolated sample around t=\d+\.\d{3} s",
                        gap["text"]), gap
    session = alice.wait_analysed(created["id"])
    assert session["status"] == "done", session["analysis"]["error_message"]
    assert session["parse_warnings"] == [gap]
    codes = [w["code"] for w in session["warnings"]]
    assert session["warnings"][0] == gap                         # the reader's first, then the estimator's
    assert "no_standing" in codes and "band_widened" in codes, session["warnings"]
    assert len({(w["code"], w["text"]) for w in session["warnings"]}) == len(codes)            # each once
    no_standing = session["warnings"][codes.index("no_standing")]
    assert no_standing["text"].startswith("no quiet standing found at the start of the recording")
    assert session["result"]["warnings"] == session["analysis"]["warnings"] == session["warnings"]
    assert session["quality"]["warnings"] == session["warnings"]
    table = {row["code"] for row in alice.get("/api/warnings").json()}
    assert set(codes) <= table


def test_cross_clinic_ids_are_404(alice: Api, bob: Api, lunge_csv: bytes):
    pid = alice.create_patient("Private Patient")
    sid = alice.upload(pid, [("lunge.csv", lunge_csv)]).json()["id"]
    for url in (f"/api/patients/{pid}", f"/api/sessions/{sid}", f"/api/sessions/{sid}/angles",
                f"/api/sessions/{sid}/angles.csv"):
        assert bob.get(url).status_code == 404, url
    assert bob.upload(pid, [("lunge.csv", lunge_csv)]).status_code == 404
    assert bob.delete(f"/api/sessions/{sid}").status_code == 404
    assert bob.post(f"/api/sessions/{sid}/reanalyze").status_code == 404
    assert all(p["id"] != pid for p in bob.get("/api/patients").json())
    assert alice.get(f"/api/sessions/{sid}").status_code == 200     # still there for its own clinic


def test_no_cookie_is_401(sqlite_server):
    anon = Api(sqlite_server.base_url)
    for url in ("/api/me", "/api/patients", "/api/patients/1", "/api/sessions/1", "/api/sessions/1/angles"):
        r = anon.get(url)
        assert r.status_code == 401, url
        assert "not logged in" in r.json()["detail"]
    assert anon.post("/api/patients", json={"display_name": "x"}).status_code == 401


def test_csrf_less_post_refused(alice: Api):
    # a state-changing request without the header, or with a wrong one, is refused even with a valid cookie
    r = alice.http.post("/api/patients", json={"display_name": "Mallory"})
    assert r.status_code == 403 and "X-CSRF-Token" in r.json()["detail"]
    r = alice.http.post("/api/patients", json={"display_name": "Mallory"}, headers={"X-CSRF-Token": "0" * 64})
    assert r.status_code == 403
    assert all(p["display_name"] != "Mallory" for p in alice.get("/api/patients").json())
    assert alice.post("/api/patients", json={"display_name": "Legit"}).status_code == 201


def test_login_cookie_flags(sqlite_server):
    api = Api(sqlite_server.base_url)
    r = api.login(*CLINIC_A[:2])
    cookies = r.headers.get_list("set-cookie")
    session = next(c for c in cookies if c.startswith("genulab_session="))
    csrf = next(c for c in cookies if c.startswith("csrftoken="))
    assert "HttpOnly" in session and "SameSite=lax" in session.replace("Lax", "lax")
    assert "HttpOnly" not in csrf and "SameSite=strict" in csrf.replace("Strict", "strict")


def test_wrong_password_rate_limited(sqlite_server):
    api = Api(sqlite_server.base_url)
    email = "carol@clinic-a.example"
    codes = [api.http.post("/api/auth/login", json={"email": email, "password": f"wrong-{i}"}).status_code
             for i in range(7)]
    assert codes[:5] == [401] * 5 and codes[5:] == [429, 429], codes
    r = api.http.post("/api/auth/login", json={"email": email, "password": "wrong"})
    assert r.status_code == 429 and int(r.headers["Retry-After"]) >= 1
    # another account is not locked out by it
    assert api.http.post("/api/auth/login", json={"email": CLINIC_A[0], "password": CLINIC_A[1]}).status_code == 200


def test_logout_ends_the_session(sqlite_server):
    api = Api(sqlite_server.base_url)
    api.login(*CLINIC_A[:2])
    old_cookie = api.http.cookies.get("genulab_session")
    assert api.post("/api/auth/logout").status_code == 204
    assert api.get("/api/me").status_code == 401
    replay = Api(sqlite_server.base_url)
    replay.http.cookies.set("genulab_session", old_cookie)
    assert replay.get("/api/me").status_code == 401        # the token is gone server-side, not just the cookie


def test_password_change(sqlite_server):
    from tests.backend.service.harness import genulab, service_env
    data_dir = sqlite_server.env["GENULAB_DATA_DIR"]
    r = genulab("create-user", "--email", "dave@clinic-a.example", "--password", "first-password",
                "--clinic", "Clinic A", env={**sqlite_server.env, "GENULAB_DATA_DIR": data_dir})
    assert r.returncode == 0, r.stderr
    other = Api(sqlite_server.base_url)
    other.login("dave@clinic-a.example", "first-password")
    api = Api(sqlite_server.base_url)
    api.login("dave@clinic-a.example", "first-password")
    bad = api.post("/api/me/password", json={"current_password": "nope", "new_password": "second-password"})
    assert bad.status_code == 422 and "current_password" in bad.json()["detail"]
    ok = api.post("/api/me/password", json={"current_password": "first-password", "new_password": "second-password"})
    assert ok.status_code == 204
    assert api.get("/api/me").status_code == 200              # this browser stays logged in
    assert other.get("/api/me").status_code == 401            # every other one is logged out
    with pytest.raises(httpx.HTTPStatusError, match="401"):
        Api(sqlite_server.base_url).login("dave@clinic-a.example", "first-password")
    Api(sqlite_server.base_url).login("dave@clinic-a.example", "second-password")
    del service_env


def test_malformed_uploads_are_422_with_the_reason(alice: Api, lunge_csv: bytes):
    pid = alice.create_patient("Bad Files")
    cases = {
        "missing.csv": (b"time_s,thigh_acc_x\n0,1\n", "missing required columns"),
        "text.csv": (lunge_csv.replace(b"\n0.5,", b"\n0.5x,", 1) if b"\n0.5," in lunge_csv
                     else lunge_csv[:400] + b"abc," + lunge_csv[404:], "line"),
        "empty.csv": (b"", "empty"),
    }
    for name, (content, needle) in cases.items():
        r = alice.upload(pid, [(name, content)])
        assert r.status_code == 422, (name, r.text)
        msg = r.json()["detail"]
        assert name in msg and needle.lower() in msg.lower(), (name, msg)
        assert "/tmp" not in msg and "staged" not in msg, msg    # names the client's file, not our temp path
    r = alice.upload(pid, [("lunge.csv", lunge_csv)], side="sideways")
    assert r.status_code == 422 and "side" in r.json()["detail"]
    assert alice.get(f"/api/patients/{pid}").json()["sessions"] == []


def test_soft_delete_is_audited(alice: Api, admin_a: Api, bob: Api, lunge_csv: bytes):
    pid = alice.create_patient("To Delete")
    sid = alice.upload(pid, [("lunge.csv", lunge_csv)]).json()["id"]
    alice.get(f"/api/sessions/{sid}")
    assert alice.delete(f"/api/sessions/{sid}").status_code == 204
    assert alice.get(f"/api/sessions/{sid}").status_code == 404
    assert alice.get(f"/api/patients/{pid}").json()["sessions"] == []
    r = alice.get("/api/audit", params={"patient_id": pid})            # a clinician may not read the trail
    assert r.status_code == 403 and r.json()["detail"].startswith("only a clinic administrator")
    events = admin_a.get("/api/audit", params={"patient_id": pid}).json()
    me = alice.get("/api/me").json()["id"]
    actions = [(e["action"], e["user_id"], e["session_id"]) for e in reversed(events)]
    assert actions[:4] == [("patient_created", me, None), ("session_uploaded", me, sid),
                           ("session_viewed", me, sid), ("session_deleted", me, sid)], actions
    assert bob.get("/api/audit").status_code == 403


def test_upload_over_the_limit_is_413_and_stores_nothing(alice: Api, lunge_csv: bytes):
    pid = alice.create_patient("Big File")
    big = lunge_csv * (1 + (3 * 1024 * 1024) // len(lunge_csv))       # > the server's 2 MB limit
    r = alice.upload(pid, [("big.csv", big)])
    assert r.status_code == 413 and "2 MB" in r.json()["detail"], r.text
    assert alice.get(f"/api/patients/{pid}").json()["sessions"] == []
    assert alice.upload(pid, [("lunge.csv", lunge_csv)]).status_code == 201     # the server is fine


def test_reanalysis_keeps_the_old_result_until_done(alice: Api, lunge_csv: bytes):
    pid = alice.create_patient("Re-run")
    sid = alice.upload(pid, [("lunge.csv", lunge_csv)]).json()["id"]
    first = alice.wait_analysed(sid)
    assert first["status"] == "done"
    old = first["result"]["id"]
    r = alice.post(f"/api/sessions/{sid}/reanalyze")
    assert r.status_code == 202, r.text
    new = r.json()["analysis_id"]
    assert new != old
    during = alice.get(f"/api/sessions/{sid}").json()
    assert during["analysis"]["id"] == new
    if during["status"] != "done":                                   # (a fast worker may already be done)
        assert during["result"]["id"] == old
        assert alice.get(f"/api/sessions/{sid}/angles").json()["analysis_id"] == old
        assert alice.post(f"/api/sessions/{sid}/reanalyze").status_code == 409     # one at a time
    after = alice.wait_analysed(sid)
    assert after["result"]["id"] == new and after["status"] == "done"
    assert alice.get(f"/api/sessions/{sid}/angles").json()["analysis_id"] == new


def test_clinician_note(alice: Api, bob: Api, lunge_csv: bytes):
    pid = alice.create_patient("Noted")
    sid = alice.upload(pid, [("lunge.csv", lunge_csv)]).json()["id"]
    r = alice.http.patch(f"/api/sessions/{sid}", json={"clinician_note": "Pain at 80° flexion."},
                         headers={"X-CSRF-Token": alice.http.cookies["csrftoken"]})
    assert r.status_code == 200 and r.json()["clinician_note"] == "Pain at 80° flexion."
    assert alice.get(f"/api/sessions/{sid}").json()["clinician_note"] == "Pain at 80° flexion."
    assert alice.http.patch(f"/api/sessions/{sid}", json={"clinician_note": "x"}).status_code == 403
    assert bob.http.patch(f"/api/sessions/{sid}", json={"clinician_note": "x"},
                          headers={"X-CSRF-Token": bob.http.cookies["csrftoken"]}).status_code == 404
    assert alice.get(f"/api/sessions/{sid}").json()["clinician_note"] == "Pain at 80° flexion."


def test_service_commands_refuse_bad_settings_in_one_line(tmp_path, sqlite_server):
    from tests.backend.service.harness import genulab, service_env

    cases = [
        ({"GENULAB_QUEUE_URL": "amqp://x"}, ("worker",), "GENULAB_QUEUE_URL"),
        ({"GENULAB_UPLOAD_LIMIT_MB": "-3"}, ("serve",), "GENULAB_UPLOAD_LIMIT_MB"),
        ({"GENULAB_DATABASE_URL": "postgresql+psycopg://nobody:secret@127.0.0.1:1/x"},
         ("create-user", "--email", "x@y.z", "--password", "12345678", "--clinic", "X"), "GENULAB_DATABASE_URL"),
        ({}, ("serve", "--port", str(sqlite_server.port)), "could not listen"),      # the port is taken
    ]
    for extra, args, needle in cases:
        r = genulab(*args, env=service_env(tmp_path / "data", **extra), timeout=120)
        assert r.returncode == 2, (args, r.returncode, r.stderr)
        assert needle in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert "secret" not in r.stderr                                  # the password is not printed
