"""Live recording over the API, end to end: a real `genulab serve` on 127.0.0.1, real `genulab fake-device`
Awinda stations on pseudo-terminals, real HTTP and a real WebSocket client (``websockets``)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from backend.formats.open_csv import write_session_csv
from estimator.simulate import simulate
from tests.backend.service.conftest import CLINIC_A, CLINIC_B
from tests.backend.service.harness import REPO, Api, Server, genulab, service_env

THIGH, SHANK = "00B4227B", "00B4227C"          # the fake station's MTws
ADMIN_A = ("carol@clinic-a.example", "carol-password-3")
UNPLUG_AFTER_S = 6.5


def _start_fake(session: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "backend.cli", "fake-device", "--kind", "awinda", "--session",
                             str(session), *extra], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _fake_port(proc: subprocess.Popen) -> str:
    lines = []
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("streaming "):
            m = re.search(r"Awinda station \w+ with MTws .*: (/dev/\S+)$", "".join(lines), re.M)
            assert m, lines
            return m.group(1)
    proc.kill()
    raise AssertionError(f"fake-device did not start: {lines} {proc.stderr.read()}")


def _stop_fake(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


@pytest.fixture(scope="module")
def lunge(tmp_path_factory):
    """A simulated right-knee lunge with sensors at random orientations (so the preview's axes must be
    found, not assumed), as the open CSV the fake stations stream, and its truth."""
    sim = simulate("lunge", side="right", noise="mtw", mount="random", seed=5, rate_hz=100)
    path = tmp_path_factory.mktemp("live-session") / "lunge.csv"
    write_session_csv(path, sim.recording)
    return path, sim.truth


@pytest.fixture(scope="module")
def live(lunge, tmp_path_factory):
    """Two fake Awinda stations (one unplugs itself 6.5 s into its first measurement), a pseudo-terminal
    with nothing answering on it, and `genulab serve` offering the three as live ports."""
    session, _truth = lunge
    fakes = [_start_fake(session), _start_fake(session, "--unplug-after", str(UNPLUG_AFTER_S))]
    mute_master, mute_slave = os.openpty()
    server = None
    try:
        data = tmp_path_factory.mktemp("live-service") / "data"
        # accounts while the fake devices start (the first create-user migrates; the others in parallel)
        users = [(*CLINIC_A, ()), (*CLINIC_B, ()), (*ADMIN_A, CLINIC_A[2], ("--admin",))]
        first, *rest = [["--email", e, "--password", pw, "--clinic", c, *flags] for e, pw, c, flags in users]
        r = genulab("create-user", *first, env=service_env(data))
        assert r.returncode == 0, r.stderr
        procs = [subprocess.Popen([sys.executable, "-m", "backend.cli", "create-user", *args], cwd=REPO,
                                  env=service_env(data), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for args in rest]
        for proc in procs:
            _out, err = proc.communicate(timeout=120)
            assert proc.returncode == 0, err
        ports = [_fake_port(p) for p in fakes]
        mute = os.ttyname(mute_slave)
        env = service_env(data, GENULAB_JOB_HEARTBEAT_S="0.5",
                          GENULAB_LIVE_PORTS=f"{ports[0]},{ports[1]}, {mute} ,/dev/genulab-no-such-port*")
        server = Server(data, env).wait_ready()
        yield {"server": server, "data": data, "station": ports[0], "unplugging": ports[1], "mute": mute}
    finally:
        if server is not None:
            server.stop()
        for p in fakes:
            _stop_fake(p)
        os.close(mute_master)
        os.close(mute_slave)


@pytest.fixture
def alice(live) -> Api:
    api = Api(live["server"].base_url)
    api.login(*CLINIC_A[:2])
    return api


@pytest.fixture
def bob(live) -> Api:
    api = Api(live["server"].base_url)
    api.login(*CLINIC_B[:2])
    return api


def _start_body(port: str, patient_id: int, **kw) -> dict:
    return {"port": port, "patient_id": patient_id, "side": "right", "task": "lunge", "thigh_id": THIGH,
            "shank_id": SHANK, "rate_hz": 100, **kw}


def _ws(api: Api, capture_id: str, *, origin: str | None = "same", cookie: bool = True):
    base = api.http.base_url
    headers = {"Cookie": f"genulab_session={api.http.cookies.get('genulab_session')}"} if cookie else {}
    return connect(f"ws://{base.host}:{base.port}/api/live/{capture_id}/ws", open_timeout=10,
                   origin=(f"http://{base.host}:{base.port}" if origin == "same" else origin),
                   additional_headers=headers, proxy=None)


def _refused(api: Api, capture_id: str, **kw) -> tuple[int, str]:
    with pytest.raises(InvalidStatus) as info:
        _ws(api, capture_id, **kw).close()
    resp = info.value.response
    return resp.status_code, json.loads(resp.body or b"{}").get("detail", "")


def _flexion_error_deg(flex: dict, truth) -> float:
    """RMS (°) between the preview window and the true flexion, at the best capture→session time offset
    within 0–0.1 s (the recorder's row 0 is the first frame both sensors have)."""
    t = np.array(flex["time_s"])
    f = np.array(flex["flexion_deg"], dtype=float)
    return min(float(np.sqrt(np.nanmean((f - np.interp(t + dt, truth.time_s, truth.flexion_deg)) ** 2)))
               for dt in np.arange(0.0, 0.105, 0.01))


def test_live_capture_previews_then_becomes_an_analysed_session(live, lunge, alice: Api, bob: Api):
    _session, truth = lunge
    ports = alice.get("/api/live/ports").json()
    listed = {p["port"]: p for p in ports["ports"]}
    assert live["station"] in listed and live["mute"] in listed and not listed[live["station"]]["busy"]
    assert "/dev/genulab-no-such-port*" in ports["patterns"]

    pid = alice.create_patient("Live Patient")
    t0 = time.monotonic()
    r = alice.post("/api/live", json=_start_body(live["station"], pid))
    assert r.status_code == 201, r.text
    cap = r.json()
    cid = cap["id"]
    assert cap["state"] == "recording" and cap["kind"] == "awinda" and cap["patient_id"] == pid
    try:
        # one capture per port; another clinic sees neither the capture nor who owns the port
        dup = alice.post("/api/live", json=_start_body(live["station"], pid))
        assert dup.status_code == 409 and "already recording" in dup.json()["detail"], dup.text
        assert {p["port"]: p for p in alice.get("/api/live/ports").json()["ports"]}[live["station"]] == {
            "port": live["station"], "busy": True, "capture_id": cid, "product": None}
        assert {p["port"]: p for p in bob.get("/api/live/ports").json()["ports"]}[live["station"]]["capture_id"] is None
        for method, url in (("get", f"/api/live/{cid}"), ("post", f"/api/live/{cid}/stop"),
                            ("delete", f"/api/live/{cid}")):
            assert getattr(bob, method)(url).status_code == 404, url
        assert bob.get("/api/live").json() == []

        # the WebSocket: cookie, Origin and clinic are checked before the handshake completes
        code, detail = _refused(alice, cid, cookie=False)
        assert code == 401 and "not logged in" in detail
        code, detail = _refused(alice, cid, origin="http://evil.example")
        assert code == 403 and "does not match" in detail
        code, detail = _refused(alice, cid, origin=None)
        assert code == 403 and "no Origin" in detail
        code, detail = _refused(bob, cid)
        assert code == 404 and cid in detail

        messages, stored = [], None
        with _ws(alice, cid) as ws:
            while True:
                msg = json.loads(ws.recv(timeout=5))
                messages.append(msg)
                if msg["type"] == "end":
                    break
                if stored is None and msg["duration_s"] >= 7.0:   # the first lunge is over
                    status = alice.get(f"/api/live/{cid}").json()
                    r = alice.post(f"/api/live/{cid}/stop")
                    assert r.status_code == 201, r.text
                    stored = r.json()
            with pytest.raises(ConnectionClosed):        # closed by the server after "end"
                ws.recv(timeout=5)
    finally:
        if stored is None:
            alice.delete(f"/api/live/{cid}")

    previews = [m for m in messages if m["type"] == "preview"]
    # a few messages a second, decimated to 25 Hz, every row exactly once, in order
    assert len(previews) >= 3 * 7.0, len(previews)
    t = np.concatenate([m["time_s"] for m in previews])
    assert np.all(np.diff(t) > 0) and np.allclose(np.diff(t), 0.04, atol=1e-6), np.diff(t)[:10]
    assert previews[0]["rate_hz"] == 25.0 and t[-1] >= 6.9
    acc = np.concatenate([np.array(m["thigh_acc"], dtype=float).reshape(-1, 3) for m in previews])
    gyr = np.concatenate([np.array(m["shank_gyr"], dtype=float).reshape(-1, 3) for m in previews])
    assert acc.shape == (t.size, 3) and 9.3 < np.median(np.linalg.norm(acc, axis=1)) < 10.3
    assert 0.5 < np.max(np.linalg.norm(gyr, axis=1)) < 15      # rad/s: the knee moves, in SI units
    # the flexion preview: labelled, and close to the truth once the first lunge is under way
    flex = previews[-1]["flexion_preview"]
    assert flex["label"] == "preview" and "not the analysis" in flex["method"] and flex["settled"]
    truth_window = np.interp(flex["time_s"], truth.time_s, truth.flexion_deg)
    assert np.ptp(truth_window) > 40, "the test needs a lunge inside the window"
    assert _flexion_error_deg(flex, truth) < 8.0
    assert max(m["flexion_preview"]["flexion_deg"][-1] for m in previews if m["flexion_preview"]) > 40

    assert status["state"] == "recording" and status["dropped_packets"] == 0 and status["error"] is None
    assert [(s["segment"], s["device_id"], s["connected"]) for s in status["sensors"]] == [
        ("thigh", THIGH, True), ("shank", SHANK, True)]
    assert all(s["rssi_dbm"] is not None and -60 < s["rssi_dbm"] < -40 for s in status["sensors"])
    assert status["duration_s"] >= 7.0 and status["can_store"]
    end = messages[-1]
    assert end["state"] == "stored" and end["session_id"] == stored["id"]

    # stored like an upload: the CSV the recorder wrote, a queued analysis that gets done
    assert stored["status"] == "queued" and stored["patient_id"] == pid
    session = alice.wait_analysed(stored["id"])
    elapsed = time.monotonic() - t0
    assert session["status"] == "done", session["analysis"]["error_message"]
    assert session["format"] == "csv" and session["thigh_id"] == THIGH and session["shank_id"] == SHANK
    assert session["n_samples"] == stored["samples"] and abs(session["duration_s"] - stored["duration_s"]) < 0.02
    assert re.fullmatch(r"live-\d{8}-\d{6}\.csv", session["files"][0]["filename"]) and len(session["files"]) == 1
    assert session["files"][0]["size_bytes"] > 100 * stored["samples"]
    angles = alice.get(f"/api/sessions/{stored['id']}/angles").json()
    assert np.ptp(angles["flexion_deg"]) > 40
    assert alice.post(f"/api/live/{cid}/stop").status_code == 409
    assert [s["id"] for s in alice.get(f"/api/patients/{pid}").json()["sessions"]] == [stored["id"]]

    # the raw Xbus log stays on the server, as reported
    [raw] = stored["raw_files"]
    raw_path = live["data"] / "live" / cid / raw["filename"]
    assert raw["filename"] == "live.mtb" and raw_path.stat().st_size == raw["size_bytes"] > 10_000
    assert hashlib.sha256(raw_path.read_bytes()).hexdigest() == raw["sha256"]
    assert not (live["data"] / "live" / cid / "live.csv").exists()      # the CSV is in the database

    admin = Api(live["server"].base_url)
    admin.login(*ADMIN_A)
    events = admin.get("/api/audit", params={"patient_id": pid}).json()
    uploaded = [e for e in events if e["action"] == "session_uploaded"]
    assert [e["session_id"] for e in uploaded] == [stored["id"]] and uploaded[0]["detail"]["source"] == "live"
    assert any(e["action"] == "live_capture_started" and e["detail"]["capture_id"] == cid for e in events)
    print(f"\nlive capture: {len(previews)} previews, stored and analysed {elapsed:.1f} s after the start; "
          f"preview RMS error {_flexion_error_deg(flex, truth):.1f}°")


def test_unplugged_capture_reports_it_and_keeps_the_partial_recording(live, alice: Api):
    pid = alice.create_patient("Unplugged Patient")
    r = alice.post("/api/live", json=_start_body(live["unplugging"], pid, task="squat", thigh_id="0x00b4227b"))
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    deadline = time.monotonic() + UNPLUG_AFTER_S + 10
    while True:
        st = alice.get(f"/api/live/{cid}").json()
        if st["state"] != "recording" or time.monotonic() > deadline:
            break
        time.sleep(0.25)
    assert st["state"] == "disconnected", st
    assert st["error"] and live["unplugging"] in st["error"]
    assert not any(s["connected"] for s in st["sensors"])
    assert st["can_store"] and UNPLUG_AFTER_S - 0.3 < st["duration_s"] <= UNPLUG_AFTER_S
    r = alice.post(f"/api/live/{cid}/stop")
    assert r.status_code == 201, r.text
    stored = r.json()
    assert any(w["code"] == "input_capture_ended_early" and w["text"].startswith("the capture ended early: ")
               and live["unplugging"] in w["text"] for w in stored["warnings"]), stored["warnings"]
    session = alice.get(f"/api/sessions/{stored['id']}").json()
    assert session["task"] == "squat" and abs(session["duration_s"] - st["duration_s"]) < 0.02
    assert session["thigh_id"] == THIGH                     # as the device names itself
    assert alice.post(f"/api/live/{cid}/stop").status_code == 409


def test_too_short_capture_is_refused_with_the_reason_then_discarded(live, alice: Api):
    pid = alice.create_patient("Short Patient")
    r = alice.post("/api/live", json=_start_body(live["station"], pid))
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    r = alice.post(f"/api/live/{cid}/stop")
    assert r.status_code == 422, r.text
    assert "at least 5 s are needed" in r.json()["detail"] and f"DELETE /api/live/{cid}" in r.json()["detail"]
    st = alice.get(f"/api/live/{cid}").json()
    assert st["state"] == "stopped" and not st["can_store"] and st["session_id"] is None
    assert (live["data"] / "live" / cid / "live.csv").exists()     # nothing thrown away until asked
    assert alice.delete(f"/api/live/{cid}").status_code == 204
    assert alice.get(f"/api/live/{cid}").status_code == 404
    assert not (live["data"] / "live" / cid).exists()
    assert alice.get(f"/api/patients/{pid}").json()["sessions"] == []
    ports = {p["port"]: p for p in alice.get("/api/live/ports").json()["ports"]}
    assert not ports[live["station"]]["busy"]


def test_start_errors_are_clear_4xx(live, alice: Api, bob: Api):
    pid = alice.create_patient("Error Patient")
    cases = [
        (_start_body("/dev/ttyS77", pid), 422, "port: /dev/ttyS77 is not a serial port offered"),
        (_start_body(live["station"], pid, port2=live["station"]), 422, "port2: the second MTi must be on another"),
        (_start_body(live["station"], pid, thigh_id="not-an-id"), 422, "thigh_id: not a device id"),
        (_start_body(live["station"], pid, shank_id=THIGH), 422, "shank_id: the thigh and shank ids are the same"),
        (_start_body(live["station"], pid, kind="mti"), 422, "give two ports (port and port2)"),
        (_start_body(live["station"], pid, side="up"), 422, "side"),
        (_start_body(live["station"], 2**70), 422, "patient_id"),
        (_start_body(live["mute"], pid), 422, f"{live['mute']}: no Xsens device answered"),   # offered, mute
    ]
    for body, code, needle in cases:
        r = alice.post("/api/live", json=body)
        assert r.status_code == code and needle in r.json()["detail"], (body, r.status_code, r.text)
    assert bob.post("/api/live", json=_start_body(live["station"], pid)).status_code == 404   # alice's patient
    assert alice.http.post("/api/live", json=_start_body(live["station"], pid)).status_code == 403   # no CSRF
    assert Api(live["server"].base_url).get("/api/live/ports").status_code == 401
    # nothing was left recording: no capture, the ports are free
    assert all(c["state"] != "recording" for c in alice.get("/api/live").json())
    ports = {p["port"]: p for p in alice.get("/api/live/ports").json()["ports"]}
    assert not ports[live["station"]]["busy"] and not ports[live["mute"]]["busy"]


@pytest.mark.parametrize("task, seed, limit_deg", [("lunge", 1, 3.0), ("squat", 2, 3.0), ("gait", 3, 8.0),
                                                   ("bench", 4, 3.0)])
def test_flexion_preview_follows_the_true_flexion(task, seed, limit_deg):
    """The preview's pipeline (decimation, reference second, axes, sign choice) without a server, fed the
    way the capture's thread feeds it: the recorder's last 10 s, every 0.2 s."""
    from backend.services.live import WINDOW_S, PreviewBuffer

    sim = simulate(task, side="left", noise="mtw", mount="random", seed=seed, rate_hz=100, duration_s=20.0)
    rec, truth = sim.recording, sim.truth
    t = rec.time_s - rec.time_s[0]
    buf = PreviewBuffer(100)
    assert buf.flexion() is None                       # nothing before the reference second
    for end in range(20, t.size + 1, 20):
        lo = max(0, end - 1000)
        buf.add({"time_s": t[lo:end], "thigh_acc": rec.thigh_acc[lo:end], "thigh_gyr": rec.thigh_gyr[lo:end],
                 "shank_acc": rec.shank_acc[lo:end], "shank_gyr": rec.shank_gyr[lo:end]})
    flex = buf.flexion()
    ft, fd = np.array(flex["time_s"]), np.array(flex["flexion_deg"])
    expected = np.interp(ft, t, truth.flexion_deg)
    assert flex["settled"] and ft[-1] - ft[0] == pytest.approx(WINDOW_S, abs=0.05)
    assert np.ptp(expected) > 40
    assert np.sqrt(np.mean((fd - expected) ** 2)) < limit_deg
    rows, cursor = buf.since(0)
    assert cursor == buf.blocks == t.size // 4 and rows.shape == (t.size // 4, 13) and buf.gaps == 0


def _closed_code(ws, within_s: float = 15.0) -> int:
    """Read until the server closes ``ws``; its close code.  AssertionError if it is still streaming after
    ``within_s`` (the periodic login re-check comes only after 30 s)."""
    from websockets.exceptions import ConnectionClosed

    deadline = time.monotonic() + within_s
    try:
        while time.monotonic() < deadline:
            ws.recv(timeout=within_s)
    except ConnectionClosed as exc:
        assert exc.rcvd is not None, exc
        return exc.rcvd.code
    raise AssertionError(f"the WebSocket still streams {within_s:g} s after its login ended")


def test_logout_and_password_change_close_the_login_s_websockets(live, alice: Api):
    """Issue 15.13: an open live WebSocket closes (4401) as soon as its login ends — logout, or a password
    change made in another browser — while the sockets of the logins that remain keep streaming."""
    base = live["server"].base_url
    pid = alice.create_patient("Logout Patient")
    r = alice.post("/api/live", json=_start_body(live["station"], pid))
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    admin_1, admin_2 = Api(base), Api(base)            # a clinician of the same clinic, in two browsers
    admin_1.login(*ADMIN_A)
    admin_2.login(*ADMIN_A)
    changed = False
    try:
        with _ws(alice, cid) as ws_alice, _ws(admin_1, cid) as ws_1, _ws(admin_2, cid) as ws_2:
            for ws in (ws_alice, ws_1, ws_2):
                assert json.loads(ws.recv(timeout=10))["type"] == "preview"
            assert alice.post("/api/auth/logout").status_code == 204
            assert _closed_code(ws_alice) == 4401
            assert json.loads(ws_1.recv(timeout=10))["type"] == "preview"       # another login: streaming

            r = admin_1.post("/api/me/password", json={"current_password": ADMIN_A[1],
                                                       "new_password": ADMIN_A[1] + "-new"})
            assert r.status_code == 204, r.text
            changed = True
            assert _closed_code(ws_2) == 4401                                   # that login was ended
            assert json.loads(ws_1.recv(timeout=10))["type"] == "preview"       # the changer's own goes on
    finally:
        if changed:
            r = admin_1.post("/api/me/password", json={"current_password": ADMIN_A[1] + "-new",
                                                       "new_password": ADMIN_A[1]})
            assert r.status_code == 204, r.text
        assert admin_1.delete(f"/api/live/{cid}").status_code == 204
