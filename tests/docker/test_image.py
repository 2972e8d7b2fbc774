"""The image of docker/Dockerfile built and run (issue 15.17): it starts, serves /api/health and analyses an
upload, alone (embedded: SQLite, one analysis thread in `genulab serve`) and as compose.yaml wires it
(PostgreSQL + Redis + an API without workers + two `genulab worker`s).

Opt-in, minutes long: runs only with GENULAB_DOCKER_TESTS=1 and a container engine, else it is skipped
(CI has no engine). The engine is Docker when `docker info` reaches a daemon, else buildah as root (vfs
storage, chroot isolation; docker/build-offline.sh builds the image without a daemon or registry).
GENULAB_DOCKER_IMAGE=name uses an image already built instead of building one.

With buildah there is no compose: every process runs in a network namespace of the test's own
(`ip netns`), as compose's network would have it: the image's own commands and environment from
compose.yaml, PostgreSQL 15 and redis-server from the host's packages as the `postgres` and `redis`
services (same user, password, database, `--appendonly yes`), and the names `postgres` and `redis` in the
containers' /etc/hosts. The HTTP checks (tests/docker/smoke.py) run inside that namespace.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SMOKE = Path(__file__).with_name("smoke.py")
USER = ("smoke@clinic.example", "smoke-password-1", "Smoke Clinic")
GENULAB_SERVICES = ("api", "worker1", "worker2")

pytestmark = pytest.mark.skipif(
    os.environ.get("GENULAB_DOCKER_TESTS") != "1",
    reason="image smoke test is opt-in: set GENULAB_DOCKER_TESTS=1 (needs a Docker daemon, or root with "
           "buildah; builds the image, several minutes)")


def _run(cmd: list[str], timeout: float = 600, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, timeout=timeout, **kw)
    assert r.returncode == 0, f"{cmd}: exit {r.returncode}\n{r.stdout[-3000:]!r}\n{r.stderr[-3000:]!r}"
    return r


def _engine() -> str:
    if shutil.which("docker") and subprocess.run(["docker", "info"], capture_output=True,
                                                 timeout=60).returncode == 0:
        return "docker"
    if shutil.which("buildah") and os.geteuid() == 0 and shutil.which("ip"):
        return "buildah"
    pytest.skip("no container engine: `docker info` reaches no daemon, and buildah (as root, with ip) is "
                "not here (apt-get install buildah mmdebstrap)")


BH = ["buildah", "--storage-driver", os.environ.get("STORAGE_DRIVER", "vfs")]


class Buildah:
    """Containers from the image with `buildah from`; processes with `buildah run --isolation chroot`, all
    inside one network namespace (loopback only) that stands in for the container network."""

    def __init__(self, image: str) -> None:
        self.image = image
        self.ns = f"genulab-smoke-{uuid.uuid4().hex[:8]}"
        _run(["ip", "netns", "add", self.ns])
        _run(["ip", "-n", self.ns, "link", "set", "lo", "up"])
        self.inns = ["ip", "netns", "exec", self.ns]
        self.containers: list[str] = []
        self.procs: list[subprocess.Popen] = []

    def image_cmd(self) -> list[str]:
        out = _run(BH + ["inspect", "--type", "image", self.image])
        return json.loads(out.stdout)["OCIv1"]["config"]["Cmd"]

    def container(self, hosts: tuple[str, ...] = ()) -> str:
        name = f"{self.ns}-{len(self.containers)}"
        _run(BH + ["from", "--pull=never", "--name", name,
                   *[a for h in hosts for a in ("--add-host", f"{h}:127.0.0.1")], self.image])
        self.containers.append(name)
        return name

    def _run_argv(self, ctr: str, cmd: list[str], env: dict[str, str]) -> list[str]:
        return self.inns + BH + ["run", "--isolation", "chroot",
                                 *[a for k, v in env.items() for a in ("-e", f"{k}={v}")], ctr, "--", *cmd]

    def start(self, ctr: str, cmd: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
        p = subprocess.Popen(self._run_argv(ctr, cmd, env), stdout=log.open("wb"), stderr=subprocess.STDOUT,
                             start_new_session=True)
        self.procs.append(p)
        return p

    def exec(self, ctr: str, cmd: list[str], env: dict[str, str] | None = None) -> bytes:
        return _run(self._run_argv(ctr, cmd, env or {}), timeout=300).stdout

    def host(self, cmd: list[str], **kw) -> list[str]:
        return self.inns + cmd

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for ctr in self.containers:
            subprocess.run(BH + ["rm", ctr], capture_output=True)
        subprocess.run(["ip", "netns", "delete", self.ns], capture_output=True)


@pytest.fixture(scope="module")
def engine() -> str:
    return _engine()


@pytest.fixture(scope="module")
def image(engine: str) -> str:
    given = os.environ.get("GENULAB_DOCKER_IMAGE")
    if given:
        return given
    if engine == "docker":
        _run(["docker", "build", "-f", str(REPO / "docker" / "Dockerfile"), "-t", "genulab:smoke", str(REPO)],
             timeout=3600)
        return "genulab:smoke"
    _run([str(REPO / "docker" / "build-offline.sh")], timeout=3600,
         env={**os.environ, "IMAGE": "localhost/genulab:smoke"})
    return "localhost/genulab:smoke"


def _smoke(prefix: list[str], base_url: str, csv: Path) -> dict:
    r = subprocess.run(prefix + [sys.executable, str(SMOKE), base_url, USER[0], USER[1], str(csv)],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, f"smoke.py failed:\n{r.stdout}\n{r.stderr}"
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["health"]["status"] == "ok" and out["status"] == "done", out
    return out


def _wait_health(prefix: list[str], base_url: str) -> None:
    code = f"import sys; sys.path.insert(0, {str(SMOKE.parent)!r}); import smoke; smoke.wait_health({base_url!r})"
    _run(prefix + [sys.executable, "-c", code], timeout=300)


def _simulated(exec_in, tmp_path: Path) -> Path:
    """A lunge written by the image's own `genulab simulate` (inside the container, read back with cat)."""
    exec_in(["genulab", "simulate", "--task", "lunge", "--seed", "3", "--duration", "20",
             "--out", "/tmp/lunge.csv"])
    csv = tmp_path / "lunge.csv"
    csv.write_bytes(exec_in(["cat", "/tmp/lunge.csv"]))
    assert csv.stat().st_size > 100_000
    return csv


def _create_user(exec_in) -> None:
    exec_in(["genulab", "create-user", "--email", USER[0], "--password", USER[1], "--clinic", USER[2], "--admin"])


def test_image_alone_serves_and_analyses(engine, image, tmp_path):
    """The image's default command: embedded SQLite database and queue in /data, one analysis thread."""
    if engine == "docker":
        name = f"genulab-smoke-{uuid.uuid4().hex[:8]}"
        _run(["docker", "run", "-d", "--name", name, "-p", "127.0.0.1::8000", "-e", "GENULAB_DEMO=false", image])
        try:
            port = _run(["docker", "port", name, "8000/tcp"], text=True).stdout.split(":")[-1].strip()
            exec_in = lambda cmd: _run(["docker", "exec", name, *cmd]).stdout  # noqa: E731
            _create_user(exec_in)
            _smoke([], f"http://127.0.0.1:{port}", _simulated(exec_in, tmp_path))
        finally:
            subprocess.run(["docker", "rm", "-f", name], capture_output=True)
        return
    bh = Buildah(image)
    try:
        ctr = bh.container()
        cmd = bh.image_cmd()
        assert cmd[:2] == ["genulab", "serve"], cmd
        server = bh.start(ctr, cmd, {"GENULAB_DEMO": "false"}, tmp_path / "serve.log")
        exec_in = lambda c: bh.exec(ctr, c)  # noqa: E731
        _create_user(exec_in)
        out = _smoke(bh.inns, "http://127.0.0.1:8000", _simulated(exec_in, tmp_path))
        assert server.poll() is None, (tmp_path / "serve.log").read_text()
        print("embedded:", out)
    finally:
        bh.close()


def _compose_env(tmp_path: Path) -> dict[str, str]:
    secrets = {"GENULAB_SECRET_KEY": uuid.uuid4().hex * 2, "POSTGRES_PASSWORD": uuid.uuid4().hex}
    (tmp_path / ".env").write_text("".join(f"{k}={v}\n" for k, v in secrets.items()))
    return secrets


def test_compose_variant_postgres_redis_two_workers(engine, image, tmp_path):
    import yaml

    from tests.backend.service.test_docker_config import interpolate

    dot_env = _compose_env(tmp_path)
    compose = yaml.safe_load((REPO / "docker" / "compose.yaml").read_text())
    services = compose["services"]
    env = {name: {k: interpolate(v, dot_env) for k, v in services[name]["environment"].items()}
           for name in GENULAB_SERVICES}
    if engine == "docker":
        project = f"genulab-smoke-{uuid.uuid4().hex[:8]}"
        dc = ["docker", "compose", "-p", project, "--env-file", str(tmp_path / ".env"),
              "-f", str(REPO / "docker" / "compose.yaml")]
        try:
            _run(dc + ["up", "-d", "--build", "--wait"], timeout=3600)
            exec_in = lambda cmd: _run(dc + ["exec", "-T", "api", *cmd]).stdout  # noqa: E731
            _create_user(exec_in)
            _smoke([], "http://127.0.0.1:8000", _simulated(exec_in, tmp_path))
        finally:
            subprocess.run(dc + ["down", "-v"], capture_output=True, timeout=300)
        return

    bh = Buildah(image)
    pgdir = Path(tempfile.mkdtemp(prefix="genulab-smoke-pg-"))
    try:
        pg = services["postgres"]["environment"]
        pg_user, pg_db = pg["POSTGRES_USER"], pg["POSTGRES_DB"]
        pg_pass = interpolate(pg["POSTGRES_PASSWORD"], dot_env)
        pgbin = Path("/usr/lib/postgresql/15/bin")
        if not (pgbin / "postgres").exists():
            pytest.skip("PostgreSQL 15 server binaries are not in /usr/lib/postgresql/15/bin")
        if not shutil.which("redis-server"):
            pytest.skip("redis-server is not installed (apt-get install redis-server)")
        (pgdir / "pw").write_text(pg_pass)
        shutil.chown(pgdir, "postgres")
        as_pg = ["runuser", "-u", "postgres", "--"]
        _run(as_pg + [str(pgbin / "initdb"), "-D", str(pgdir / "data"), "-U", pg_user,
                      "--pwfile", str(pgdir / "pw"), "--auth", "scram-sha-256"])
        bh.procs.append(subprocess.Popen(
            bh.host(as_pg + [str(pgbin / "postgres"), "-D", str(pgdir / "data"), "-k", str(pgdir),
                             "-c", "listen_addresses=127.0.0.1", "-p", "5432"]),
            stdout=(tmp_path / "postgres.log").open("wb"), stderr=subprocess.STDOUT, start_new_session=True))
        redis_dir = tmp_path / "redis"
        redis_dir.mkdir()
        bh.procs.append(subprocess.Popen(
            bh.host(["redis-server", "--bind", "127.0.0.1", "--port", "6379", "--dir", str(redis_dir),
                     *services["redis"]["command"][1:]]),
            stdout=(tmp_path / "redis.log").open("wb"), stderr=subprocess.STDOUT, start_new_session=True))
        # depends_on: service_healthy, with the services' own health checks
        deadline = time.monotonic() + 60
        pg_env = {**os.environ, "PGPASSWORD": pg_pass}
        while subprocess.run(bh.host([str(pgbin / "pg_isready"), "-h", "127.0.0.1", "-U", pg_user]),
                             capture_output=True).returncode != 0:
            assert time.monotonic() < deadline, (tmp_path / "postgres.log").read_text()
            time.sleep(0.5)
        _run(bh.host([str(pgbin / "createdb"), "-h", "127.0.0.1", "-U", pg_user, pg_db]), env=pg_env)
        while subprocess.run(bh.host(["redis-cli", "ping"]), capture_output=True).stdout.strip() != b"PONG":
            assert time.monotonic() < deadline, (tmp_path / "redis.log").read_text()
            time.sleep(0.5)

        ctrs, procs = {}, {}
        for name in GENULAB_SERVICES:
            ctrs[name] = bh.container(hosts=("postgres", "redis"))
            procs[name] = bh.start(ctrs[name], services[name]["command"], env[name], tmp_path / f"{name}.log")
        exec_in = lambda c: bh.exec(ctrs["api"], c, env["api"])  # noqa: E731
        _wait_health(bh.inns, "http://127.0.0.1:8000")     # the API has migrated the schema
        _create_user(exec_in)
        out = _smoke(bh.inns, "http://127.0.0.1:8000", _simulated(exec_in, tmp_path))
        for name, p in procs.items():
            assert p.poll() is None, f"{name} ended:\n" + (tmp_path / f"{name}.log").read_text()[-3000:]
        logs = {name: (tmp_path / f"{name}.log").read_text() for name in GENULAB_SERVICES}
        done = f"analysis {out['session']}: done"
        # the API has no embedded worker: one of the two workers ran the analysis
        assert done not in logs["api"] and any(done in logs[w] for w in ("worker1", "worker2")), logs
        print("compose variant:", out, {n: log[-400:] for n, log in logs.items()})
    finally:
        bh.close()
        shutil.rmtree(pgdir, ignore_errors=True)


def test_compose_file_is_valid_for_compose():
    """compose.yaml as Compose itself reads it (no daemon needed): `docker compose config`, or the
    docker-compose 1.29 of Debian's package where the plugin is missing; refused without the secret key."""
    cf = str(REPO / "docker" / "compose.yaml")
    if shutil.which("docker") and subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        dc = ["docker", "compose"]
    elif shutil.which("docker-compose"):
        dc = ["docker-compose"]
    else:
        pytest.skip("neither the docker compose plugin nor docker-compose is installed")
    with tempfile.TemporaryDirectory() as d:
        env_file = Path(d) / ".env"
        env_file.write_text("GENULAB_SECRET_KEY=" + "a" * 64 + "\nPOSTGRES_PASSWORD=" + "b" * 32 + "\n")
        out = _run(dc + ["--env-file", str(env_file), "-f", cf, "config"], text=True).stdout
        import yaml
        config = yaml.safe_load(out)
        assert set(config["services"]) == {"api", "worker1", "worker2", "postgres", "redis"}
        assert config["services"]["api"]["environment"]["GENULAB_SECRET_KEY"] == "a" * 64
        env_file.write_text("POSTGRES_PASSWORD=" + "b" * 32 + "\n")
        r = subprocess.run(dc + ["--env-file", str(env_file), "-f", cf, "config"], capture_output=True, text=True)
        assert r.returncode != 0 and "GENULAB_SECRET_KEY" in r.stdout + r.stderr
