"""The first start of an empty data dir creates the demo clinic, analysed, and prints a working login."""

from __future__ import annotations

import re

from tests.backend.service.harness import Api, Server, service_env


def test_first_start_creates_analysed_demo(tmp_path):
    data = tmp_path / "data"
    server = Server(data, service_env(data, GENULAB_DEMO="true")).wait_ready(timeout=240)
    try:
        m = re.search(r"demo login\s+e-mail (\S+)\s+password (\S+)", server.log())
        assert m, server.log()
        api = Api(server.base_url)
        api.login(m.group(1), m.group(2))
        patients = api.get("/api/patients").json()
        assert len(patients) == 1 and patients[0]["session_count"] == 3
        sessions = api.get(f"/api/patients/{patients[0]['id']}").json()["sessions"]
        assert sorted(s["task"] for s in sessions) == ["gait", "lunge", "lunge"]
        assert all(s["status"] == "done" for s in sessions), sessions
        angles = api.get(f"/api/sessions/{sessions[0]['id']}/angles").json()
        assert len(angles["flexion_deg"]) > 1000 and max(angles["flexion_deg"]) > 20
    finally:
        server.stop()
    # a restart does not create a second demo clinic, and still prints the login
    server = Server(data, service_env(data, GENULAB_DEMO="true")).wait_ready(timeout=120)
    try:
        api = Api(server.base_url)
        api.login(m.group(1), m.group(2))
        assert len(api.get("/api/patients").json()) == 1
        assert "demo login" in server.log()
    finally:
        server.stop()
