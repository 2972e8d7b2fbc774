"""Fixtures: simulated session files, and a real `genulab serve` (SQLite, embedded worker) on 127.0.0.1."""

from __future__ import annotations

import pytest

from tests.backend.service.harness import Api, Server, genulab, service_env

CLINIC_A = ("alice@clinic-a.example", "alice-password-1", "Clinic A")
CLINIC_B = ("bob@clinic-b.example", "bob-password-22", "Clinic B")
ADMIN_A = ("root@clinic-a.example", "admin-password-3", "Clinic A")


@pytest.fixture(scope="session")
def lunge_csv(tmp_path_factory) -> bytes:
    """A simulated 20 s right-knee lunge as an open-CSV session (bytes), and the CLI's angles beside it."""
    d = tmp_path_factory.mktemp("sim")
    from backend.formats.open_csv import write_session_csv
    from estimator.simulate import simulate

    sim = simulate("lunge", side="right", noise="mtw", seed=11, duration_s=20.0)
    write_session_csv(d / "lunge.csv", sim.recording)
    return (d / "lunge.csv").read_bytes()


@pytest.fixture(scope="module")
def sqlite_server(tmp_path_factory):
    root = tmp_path_factory.mktemp("service")
    data = root / "data"
    env = service_env(data, GENULAB_JOB_STALE_AFTER_S="5", GENULAB_JOB_HEARTBEAT_S="0.5",
                      GENULAB_UPLOAD_LIMIT_MB="2")
    for email, password, clinic in (CLINIC_A, CLINIC_B):
        r = genulab("create-user", "--email", email, "--password", password, "--clinic", clinic, env=env)
        assert r.returncode == 0, r.stderr
    r = genulab("create-user", "--email", ADMIN_A[0], "--password", ADMIN_A[1], "--clinic", ADMIN_A[2], "--admin",
                env=env)
    assert r.returncode == 0, r.stderr
    server = Server(data, env).wait_ready()
    yield server
    server.stop()


@pytest.fixture
def alice(sqlite_server) -> Api:
    api = Api(sqlite_server.base_url)
    api.login(*CLINIC_A[:2])
    return api


@pytest.fixture
def bob(sqlite_server) -> Api:
    api = Api(sqlite_server.base_url)
    api.login(*CLINIC_B[:2])
    return api


@pytest.fixture
def admin_a(sqlite_server) -> Api:
    api = Api(sqlite_server.base_url)
    api.login(*ADMIN_A[:2])
    return api
