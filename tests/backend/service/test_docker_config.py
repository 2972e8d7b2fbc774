"""docker/compose.yaml and docker/Dockerfile read against the code they run (no Docker here to build them):
every GENULAB_* variable is a field of backend.settings.Settings and parses into it, every command is one the
`genulab` parser accepts, the URLs point at the compose services with matching credentials, and the health
check asks a route the app has."""

from __future__ import annotations

import re
import shlex

import pytest
import yaml
from sqlalchemy.engine import make_url

from backend.cli import build_parser
from backend.settings import Settings
from tests.backend.service.harness import REPO

COMPOSE = REPO / "docker" / "compose.yaml"
DOCKERFILE = REPO / "docker" / "Dockerfile"
GENULAB_SERVICES = ("api", "worker1", "worker2")
_INTERPOLATION = re.compile(r"\$\{(\w+)(?:(:?[-?])([^}]*))?\}")


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def interpolate(value: str, given: dict[str, str]) -> str:
    """Compose's ``${VAR}``, ``${VAR:-default}`` and ``${VAR:?message}``, with ``given`` as the .env file."""
    def sub(m: re.Match) -> str:
        name, op, arg = m.group(1), m.group(2), m.group(3)
        if given.get(name):
            return given[name]
        if op in (":-", "-"):
            return arg
        if op in (":?", "?"):
            raise AssertionError(f"{name} is required: {arg}")
        return ""
    return _INTERPOLATION.sub(sub, str(value))


DOT_ENV = {"GENULAB_SECRET_KEY": "k" * 64, "POSTGRES_PASSWORD": "s3cret"}


def environment(service: dict) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {k: interpolate(v, DOT_ENV) for k, v in env.items()}


def settings_from(env: dict[str, str], monkeypatch) -> Settings:
    """Settings exactly as the process would build them from its environment."""
    import os
    for key in [k for k in os.environ if k.startswith("GENULAB_")]:
        monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    return Settings()


def parses(argv: list[str]) -> None:
    assert argv and argv[0] == "genulab", argv
    try:
        build_parser().parse_args(argv[1:])
    except SystemExit as exc:        # argparse's way of saying no
        raise AssertionError(f"`{' '.join(argv)}` is not a valid genulab command line") from exc


def dockerfile_instructions() -> list[tuple[str, str]]:
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    return [tuple(ln.split(None, 1)) for ln in lines]          # (INSTRUCTION, rest)


def exec_form(rest: str) -> list[str]:
    import json
    return json.loads(rest) if rest.startswith("[") else shlex.split(rest)


def test_every_genulab_variable_is_a_settings_field_and_parses(compose, monkeypatch):
    fields = {f"GENULAB_{name.upper()}" for name in Settings.model_fields}
    for name in GENULAB_SERVICES:
        env = environment(compose["services"][name])
        genulab_vars = {k for k in env if k.startswith("GENULAB_")}
        assert genulab_vars, name
        unknown = genulab_vars - fields
        assert not unknown, f"{name}: {sorted(unknown)} are not fields of backend.settings.Settings"
        s = settings_from(env, monkeypatch)
        for var in genulab_vars:        # each value really reached its field (pydantic parsed it, no typo)
            field = var.removeprefix("GENULAB_").lower()
            assert field in s.model_fields_set, (name, var)
    # the same for the image's own ENV lines
    for instr, rest in dockerfile_instructions():
        if instr == "ENV":
            for var in re.findall(r"(GENULAB_\w+)=", rest):
                assert var in fields, f"Dockerfile ENV {var} is not a Settings field"


def test_scale_out_settings(compose, monkeypatch):
    services = compose["services"]
    envs = {name: environment(services[name]) for name in GENULAB_SERVICES}
    shared = ("GENULAB_DATABASE_URL", "GENULAB_QUEUE_URL", "GENULAB_SECRET_KEY")
    for var in shared:
        values = {name: env.get(var) for name, env in envs.items()}
        assert None not in values.values() and len(set(values.values())) == 1, f"{var} differs: {values}"

    api = settings_from(envs["api"], monkeypatch)
    assert api.embedded_workers == 0                    # analyses run in the workers only
    assert api.secret_key == DOT_ENV["GENULAB_SECRET_KEY"]
    assert not api.is_sqlite

    url = make_url(api.database_url)
    assert url.drivername == "postgresql+psycopg"
    url.get_dialect()                                   # the driver is importable (psycopg is a dependency)
    pg = environment(services["postgres"])
    assert url.host == "postgres" and (url.port or 5432) == 5432
    assert (url.username, url.password, url.database) == (pg["POSTGRES_USER"], pg["POSTGRES_PASSWORD"],
                                                          pg["POSTGRES_DB"])
    assert services["postgres"]["image"].split(":")[1].startswith("15")

    queue = make_url(api.queue_url)
    assert queue.drivername == "redis" and queue.host == "redis"
    from backend.jobs import build_huey  # accepts the URL (no connection is made here)
    assert type(build_huey(api)).__name__ == "RedisHuey"


def test_commands_exist_in_the_cli(compose):
    services = compose["services"]
    parses(services["api"]["command"])
    assert services["api"]["command"][1] == "serve" and "0.0.0.0" in services["api"]["command"]
    for name in ("worker1", "worker2"):
        parses(services[name]["command"])
        assert services[name]["command"][1] == "worker"
    instructions = dockerfile_instructions()
    cmd = [exec_form(rest) for instr, rest in instructions if instr == "CMD"]
    assert cmd, "the Dockerfile has no CMD"
    parses(cmd[-1])
    assert cmd[-1][1] == "serve" and "0.0.0.0" in cmd[-1]
    assert ("USER", "genulab") in instructions
    assert instructions[0] == ("FROM", "python:3.11-slim")


def test_health_checks_and_start_order(compose, tmp_path):
    services = compose["services"]
    from backend.api.app import create_app
    app = create_app(Settings(data_dir=tmp_path, demo=False), queue=None)
    routes = {getattr(r, "path", None) for r in app.routes}
    for where, test in (("compose api", " ".join(services["api"]["healthcheck"]["test"])),
                        ("Dockerfile", " ".join(rest for instr, rest in dockerfile_instructions()
                                                if instr == "HEALTHCHECK"))):
        path = re.search(r"http://127\.0\.0\.1:8000(/[\w/]*)", test)
        assert path, f"{where}: no health URL in {test!r}"
        assert path.group(1) == "/api/health" and path.group(1) in routes, where
    for name, service in services.items():
        for dep, cond in (service.get("depends_on") or {}).items():
            assert dep in services, f"{name} depends on unknown service {dep}"
            if cond.get("condition") == "service_healthy":
                hc = services[dep].get("healthcheck")
                assert hc and not hc.get("disable"), f"{name} waits for {dep} to be healthy, it has no check"
    for name in GENULAB_SERVICES:
        assert {"postgres", "redis"} <= set(services[name]["depends_on"]), name
