"""Fixtures: a real `genulab serve` (SQLite, embedded worker) on 127.0.0.1 with two clinics, and PDF helpers."""

from __future__ import annotations

import pytest

from tests.backend.service.harness import Api, Server, genulab, service_env
from tests.system_deps import require_pdf_tools

CLINIC_A = ("carla@report-a.example", "carla-password-1", "Physiotherapie am Park")
CLINIC_B = ("dan@report-b.example", "dan-password-22", "Other Clinic")
ADMIN_A = ("head@report-a.example", "admin-password-3", "Physiotherapie am Park")


@pytest.fixture(autouse=True)
def _pdf_tools():
    require_pdf_tools()


@pytest.fixture(scope="module")
def report_server(tmp_path_factory):
    root = tmp_path_factory.mktemp("report-service")
    data = root / "data"
    env = service_env(data)
    for (email, password, clinic), admin in ((CLINIC_A, False), (CLINIC_B, False), (ADMIN_A, True)):
        r = genulab("create-user", "--email", email, "--password", password, "--clinic", clinic,
                    *(["--admin"] if admin else []), env=env)
        assert r.returncode == 0, r.stderr
    server = Server(data, env).wait_ready()
    yield server
    server.stop()


def _login(server, account) -> Api:
    api = Api(server.base_url)
    api.login(*account[:2])
    return api


@pytest.fixture
def carla(report_server) -> Api:
    return _login(report_server, CLINIC_A)


@pytest.fixture
def dan(report_server) -> Api:
    return _login(report_server, CLINIC_B)


@pytest.fixture
def head(report_server) -> Api:
    return _login(report_server, ADMIN_A)
