"""Scale-out end to end: PostgreSQL + Redis, two API processes (`genulab serve`, no embedded worker) and two
`genulab worker` processes sharing the queue, all real processes on 127.0.0.1."""

from __future__ import annotations

import threading

import pytest

pytest.register_assert_rewrite("tests.backend.service.servers")

from tests.backend.service.conftest import CLINIC_A, CLINIC_B  # noqa: E402
from tests.backend.service.harness import Api  # noqa: E402
from tests.backend.service.servers import ScaleOut, assert_angles_equal_cli, wait_log, worker_pid  # noqa: E402

pytest_plugins = ["tests.backend.service.servers"]      # the PostgreSQL and Redis fixtures


@pytest.fixture(scope="session")
def squat_csv(tmp_path_factory) -> bytes:
    from backend.formats.open_csv import write_session_csv
    from estimator.simulate import simulate

    d = tmp_path_factory.mktemp("sim-squat")
    write_session_csv(d / "squat.csv", simulate("squat", side="right", noise="mtw", seed=5, duration_s=15.0).recording)
    return (d / "squat.csv").read_bytes()


@pytest.fixture(scope="module")
def hospital(tmp_path_factory, postgres_cluster, redis_server):
    """A running scale-out genulab: two API processes and two single-thread workers, with the users
    CLINIC_A and CLINIC_B.  Everything is started at once, as `docker compose up` would: every process
    migrates the empty database at start (the PostgreSQL advisory lock lets one at a time do it)."""
    stack = ScaleOut(tmp_path_factory.mktemp("hospital"), postgres_cluster.new_database(),
                     redis_server.new_database())
    try:
        servers = [stack.start_server(), stack.start_server()]
        workers = [stack.start_worker(), stack.start_worker()]
        stack.create_users(CLINIC_A, CLINIC_B)
        for s in servers:
            s.wait_ready()
        for w in workers:
            wait_log(w, "genulab worker:")
        stack.servers, stack.workers = servers, workers
        yield stack
    finally:
        stack.stop()


def test_two_workers_share_the_queue_and_results_equal_cli(hospital, lunge_csv: bytes, squat_csv: bytes,
                                                          cli_reference):
    files = {"lunge.csv": lunge_csv, "squat.csv": squat_csv}
    for name, content in files.items():
        cli_reference.start(name, content)         # the command line's answer, computed meanwhile
    s1, s2 = hospital.servers
    alice1 = Api(s1.base_url)
    alice1.login(*CLINIC_A[:2])
    # the login made on one API process is valid on the other (sessions in PostgreSQL, one secret key)
    alice2 = Api(s2.base_url)
    for cookie in ("genulab_session", "csrftoken"):
        alice2.http.cookies.set(cookie, alice1.http.cookies.get(cookie))
    assert alice2.get("/api/me").json()["email"] == CLINIC_A[0]

    pid = alice1.create_patient("Grace Hopper")
    uploads = [("lunge.csv", alice1), ("squat.csv", alice2), ("lunge.csv", alice2), ("squat.csv", alice1)]
    created: list[tuple[str, int] | None] = [None] * len(uploads)

    def send(i: int, name: str, api: Api) -> None:
        r = api.upload(pid, [(name, files[name])], side="right", task="squat" if "squat" in name else "lunge")
        assert r.status_code == 201, r.text
        created[i] = (name, r.json()["id"])

    threads = [threading.Thread(target=send, args=(i, n, a)) for i, (n, a) in enumerate(uploads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert all(created), created

    for i, (name, sid) in enumerate(created):
        api = (alice1, alice2)[i % 2]
        session = api.wait_analysed(sid)
        assert session["status"] == "done", session["analysis"]["error_message"]
        assert session["files"][0]["size_bytes"] == len(files[name])
        assert_angles_equal_cli(api, sid, cli_reference, name, files[name])

    ids = {sid for _, sid in created}
    rows = [r for r in hospital.analyses() if r["session_id"] in ids]        # (other tests use it too)
    assert sorted(r["session_id"] for r in rows) == sorted(ids)
    assert all(r["status"] == "done" and r["attempts"] == 1 for r in rows), rows
    did = {worker_pid(r["worker"]) for r in rows}
    assert did == {w.proc.pid for w in hospital.workers}, (
        f"analyses were run by processes {did}, expected both workers {[w.proc.pid for w in hospital.workers]}")
    assert all(w.alive() for w in hospital.workers)

    detail = alice2.get(f"/api/patients/{pid}").json()
    assert sorted(s["id"] for s in detail["sessions"]) == sorted(sid for _, sid in created)

    # another clinic's clinician sees none of it, through either API process
    bob = Api(s2.base_url)
    bob.login(*CLINIC_B[:2])
    sid = created[0][1]
    for url in (f"/api/patients/{pid}", f"/api/sessions/{sid}", f"/api/sessions/{sid}/angles",
                f"/api/sessions/{sid}/angles.csv"):
        assert bob.get(url).status_code == 404, url
    assert bob.upload(pid, [("lunge.csv", lunge_csv)]).status_code == 404
    assert bob.delete(f"/api/sessions/{sid}").status_code == 404
    assert all(p["id"] != pid for p in bob.get("/api/patients").json())
    assert alice1.get(f"/api/sessions/{sid}").status_code == 200


def test_login_rate_limit_is_shared_through_redis(hospital):
    # failures counted on one API process count on the other: the limiter's storage is the Redis server
    s1, s2 = hospital.servers
    a, b = Api(s1.base_url), Api(s2.base_url)
    email = "carol@clinic-a.example"

    def attempt(api: Api, i: int) -> int:
        return api.http.post("/api/auth/login", json={"email": email, "password": f"wrong-{i}"}).status_code

    codes = [attempt(a, 0), attempt(b, 1), attempt(a, 2), attempt(b, 3), attempt(a, 4)]
    assert codes == [401] * 5, codes
    r = b.http.post("/api/auth/login", json={"email": email, "password": "wrong"})
    assert r.status_code == 429 and int(r.headers["Retry-After"]) >= 1, r.text
    assert attempt(a, 6) == 429
    # another account is not locked out by it
    assert b.http.post("/api/auth/login", json={"email": CLINIC_A[0], "password": CLINIC_A[1]}).status_code == 200

    import redis

    keys = redis.Redis.from_url(hospital.queue_url).keys("*login-email*")
    assert keys, "no login-failure counts in Redis"
