"""Faults, with real processes: a worker (or the embedded `genulab serve`) killed with SIGKILL in the middle
of an analysis, an analysis interrupted until it runs out of attempts, and a corrupt upload sent at the same
time as good ones.  Nothing is lost and nothing stays "running"."""

from __future__ import annotations

import hashlib
import threading
import time

import pytest

pytest.register_assert_rewrite("tests.backend.service.servers")

from tests.backend.service.conftest import CLINIC_A  # noqa: E402
from tests.backend.service.harness import Api, Server, service_env  # noqa: E402
from tests.backend.service.servers import (  # noqa: E402
    ScaleOut,
    add_user,
    analysis_rows,
    assert_angles_equal_cli,
    stop_all,
    wait_for,
    worker_pid,
)

pytest_plugins = ["tests.backend.service.servers"]      # the PostgreSQL and Redis fixtures

# a crashed worker is noticed within seconds; a live one's heartbeat stays well inside the stale period even
# under CPU load (the longest the heartbeat thread waits for the GIL during the walk's analysis is ~0.2 s)
FAST_RECOVERY = {"GENULAB_JOB_STALE_AFTER_S": "3", "GENULAB_JOB_HEARTBEAT_S": "0.25"}
WALK = "walk.csv"


@pytest.fixture(scope="module", autouse=True)
def _references_meanwhile(cli_reference, lunge_csv):
    """The command line's angles of the short lunge are computed in the background from the start (the
    tests spend seconds waiting for heartbeats to go stale)."""
    cli_reference.start("lunge.csv", lunge_csv)


@pytest.fixture(scope="module")
def walk_csv(tmp_path_factory, cli_reference) -> bytes:
    """A simulated 5-minute walk (open CSV, about 9 MB): its analysis takes a few seconds, long enough to be
    caught and killed mid-way."""
    from backend.formats.open_csv import write_session_csv
    from estimator.simulate import simulate

    d = tmp_path_factory.mktemp("sim-walk")
    write_session_csv(d / WALK, simulate("gait", side="right", noise="mtw", seed=23, duration_s=300.0).recording)
    content = (d / WALK).read_bytes()
    cli_reference.start(WALK, content)           # the command line's answer, computed in the background
    return content


def kill_mid_analysis(api: Api, session_id: int, victim, db_url: str, timeout: float = 240) -> bool:
    """SIGKILL ``victim`` while the session's analysis is running with progress > 0.  True when it was
    caught mid-way (the analysis is still "running" after the kill: nobody is left to finish it); False when
    the analysis ended before the kill landed (the caller tries again with a new upload)."""
    deadline = time.monotonic() + timeout
    while True:
        a = api.get(f"/api/sessions/{session_id}").json()["analysis"]
        if a["status"] == "running" and a["progress_pct"] > 0:
            victim.kill9()
            row = next(r for r in analysis_rows(db_url) if r["id"] == a["id"])
            return row["status"] == "running"
        if a["status"] in ("done", "failed"):
            return False
        assert time.monotonic() < deadline, f"analysis never started running: {a}\n{victim.log()}"
        time.sleep(0.05)


def assert_none_left_running(db_url: str) -> list[dict]:
    rows = analysis_rows(db_url)
    assert all(r["status"] in ("done", "failed") for r in rows), rows
    return rows


@pytest.fixture(scope="module")
def pg_service(tmp_path_factory, postgres_cluster, redis_server):
    """PostgreSQL + Redis, one API process (no embedded worker), the user CLINIC_A; at most two attempts
    per analysis.  Each test starts (and kills) the workers it needs."""
    stack = ScaleOut(tmp_path_factory.mktemp("faults"), postgres_cluster.new_database(),
                     redis_server.new_database(), GENULAB_JOB_MAX_ATTEMPTS="2", **FAST_RECOVERY)
    try:
        stack.server = stack.start_server().wait_ready()
        add_user(stack.database_url, *CLINIC_A)
        yield stack
    finally:
        stack.stop()


@pytest.fixture
def pg_stack(pg_service):
    """The module's service; the workers this test starts are stopped after it."""
    before = len(pg_service.processes)
    yield pg_service
    stop_all(pg_service.processes[before:])
    del pg_service.processes[before:]


def _login(base_url: str) -> Api:
    api = Api(base_url)
    api.login(*CLINIC_A[:2])
    return api


def _upload_and_kill(api: Api, pid: int, content: bytes, victim, restart, db_url: str):
    """Upload the walk and kill ``victim`` in the middle of its analysis; returns the session id.  Should an
    analysis end before the kill lands, it tries again with a new upload (and ``restart()``'s new victim if
    the old one was killed too late)."""
    for _ in range(3):
        r = api.upload(pid, [(WALK, content)], side="right", task="gait")
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        if kill_mid_analysis(api, sid, victim, db_url):
            return sid
        if not victim.alive():
            victim = restart()
    pytest.fail("three analyses of the 5-minute walk ended before they could be killed mid-way")


# ---- (a) a worker killed mid-job --------------------------------------------------------------------------

def test_worker_killed_mid_job_is_rerun_by_another(pg_stack, walk_csv, cli_reference):
    """PostgreSQL + Redis: SIGKILL the only worker mid-analysis, start a new one: its recovery loop sees
    the stale heartbeat, re-queues the analysis, and runs it to the same numbers as the command line."""
    stack = pg_stack
    worker = stack.start_worker()
    api = _login(stack.server.base_url)
    pid = api.create_patient("Killed Worker")
    sid = _upload_and_kill(api, pid, walk_csv, worker, stack.start_worker, stack.database_url)

    # nothing runs the analysis now (its message left the queue with the dead worker): a recovery loop must
    # find it — the new worker's, or the API's (every `genulab serve` runs one since issue 15.9)
    replacement = stack.start_worker()
    session = api.wait_analysed(sid, timeout=120)
    assert session["status"] == "done", (session["analysis"], replacement.log())
    assert session["analysis"]["attempts"] == 2
    row = next(r for r in stack.analyses() if r["id"] == session["analysis"]["id"])
    assert worker_pid(row["worker"]) == replacement.proc.pid
    assert_angles_equal_cli(api, sid, cli_reference, WALK, walk_csv)
    assert_none_left_running(stack.database_url)
    assert "recovered analyses" in replacement.log() + stack.server.log()


class Embedded:
    """The one-PC setup: `genulab serve` with its embedded worker, SQLite and the SQLite queue in a data dir;
    ``restart()`` starts a new `genulab serve` on the same data dir (after the old one was killed)."""

    def __init__(self, root) -> None:
        self.data = root / "data"
        self.env = service_env(self.data, **FAST_RECOVERY)
        self.db_url = f"sqlite:///{self.data / 'genulab.db'}"
        self.servers: list[Server] = []
        self.restart()
        add_user(self.db_url, *CLINIC_A)

    @property
    def server(self) -> Server:
        return self.servers[-1]

    def restart(self) -> Server:
        self.servers.append(Server(self.data, self.env).wait_ready())
        return self.server

    def stop(self) -> None:
        stop_all(self.servers)


@pytest.fixture(scope="module")
def embedded(tmp_path_factory):
    service = Embedded(tmp_path_factory.mktemp("embedded"))
    yield service
    service.stop()


def test_embedded_server_killed_mid_job_resumes_after_restart(embedded, walk_csv, cli_reference):
    """SQLite + embedded worker: SIGKILL `genulab serve` itself mid-analysis and start it again on the same
    data dir: the analysis is re-run to done; the upload and the login survive."""
    api = _login(embedded.server.base_url)
    pid = api.create_patient("Killed Server")

    def restart():
        api.http.base_url = embedded.restart().base_url
        return embedded.server

    sid = _upload_and_kill(api, pid, walk_csv, embedded.server, restart, embedded.db_url)
    restart()
    assert api.get("/api/me").status_code == 200            # the login is in the database, not the process
    session = api.wait_analysed(sid, timeout=120)
    assert session["status"] == "done", (session["analysis"], embedded.server.log())
    assert session["analysis"]["attempts"] == 2
    assert session["files"][0]["sha256"] == hashlib.sha256(walk_csv).hexdigest()
    assert_angles_equal_cli(api, sid, cli_reference, WALK, walk_csv)
    assert_none_left_running(embedded.db_url)
    assert "recovered analyses" in embedded.server.log()


# ---- (c) out of attempts ----------------------------------------------------------------------------------

def test_analysis_interrupted_max_attempts_times_fails_with_the_reason(pg_stack, walk_csv):
    """GENULAB_JOB_MAX_ATTEMPTS=2: killed mid-way twice, the analysis is given up as failed with the reason
    (not retried for ever, not left running); the upload is intact."""
    stack = pg_stack
    worker = stack.start_worker()
    api = _login(stack.server.base_url)
    pid = api.create_patient("Unlucky")
    sid = _upload_and_kill(api, pid, walk_csv, worker, stack.start_worker, stack.database_url)

    second = stack.start_worker()          # re-queues it (attempt 1 of 2 was lost) and runs it: kill again

    def second_attempt_running():
        a = api.get(f"/api/sessions/{sid}").json()["analysis"]
        assert a["status"] in ("queued", "running"), f"the second attempt ended before it could be killed: {a}"
        return a["status"] == "running" and a["attempts"] == 2 and a["progress_pct"] > 0
    wait_for(second_attempt_running, timeout=240, what="the second attempt to run", interval=0.05)
    second.kill9()
    assert [r["status"] for r in stack.analyses() if r["session_id"] == sid] == ["running"]

    third = stack.start_worker()           # finds the analysis lost again, with no attempt left
    session = api.wait_analysed(sid, timeout=120)
    assert session["status"] == "failed"
    msg = session["analysis"]["error_message"]
    assert "interrupted 2 times" in msg and "not retried" in msg, msg
    assert session["analysis"]["attempts"] == 2
    r = api.get(f"/api/sessions/{sid}/angles")
    assert r.status_code == 409 and "interrupted 2 times" in r.json()["detail"], r.text
    assert_none_left_running(stack.database_url)

    # nothing was lost: the stored bytes are the ones that were sent (a re-analysis can start from them)
    assert session["files"][0]["sha256"] == hashlib.sha256(walk_csv).hexdigest()
    assert third.alive()


# ---- (b) a corrupt upload among good ones -----------------------------------------------------------------

NL = b"\n"


def _corrupt_files(lunge_csv: bytes) -> dict[str, tuple[bytes, str]]:
    """name → (bytes, what the 422 message must say besides the file's name)."""
    lines = lunge_csv.split(b"\n")
    garbled = b"\n".join(lines[:500] + [lines[500].replace(b",", b",x", 1)] + lines[501:])
    # cut off mid-row 4 s in: what is left is too short (a longer cut file is analysed with a warning, issue
    # 15.15: tests/backend/service/test_truncated_upload.py)
    truncated = lunge_csv[: len(lunge_csv) // 5 - 7]
    assert not truncated.endswith(b"\n")
    return {
        "garbled.csv": (garbled, "line 501"),                                     # a non-number mid-file
        "truncated.csv": (truncated, f"line {truncated.count(NL) + 1}: the recording is"),
        "noise.mtb": (bytes(range(256)) * 64, "not an Xsens .mtb"),                # not a recording at all
    }


@pytest.mark.parametrize("setup", ["sqlite", "postgresql"])
def test_corrupt_upload_beside_good_ones_disturbs_nothing(setup, request, lunge_csv: bytes, cli_reference):
    """Three good and three corrupt uploads sent at the same moment from six clients: each corrupt one is a
    422 naming the file and what is wrong and leaves nothing behind; each good one is stored byte for byte
    (sha256) and analysed to the command line's angles."""
    if setup == "sqlite":
        service = request.getfixturevalue("embedded")    # one `genulab serve`, embedded worker
        db_url, base_url = service.db_url, service.server.base_url
    else:
        stack = request.getfixturevalue("pg_stack")      # one API process, and a worker for this test
        stack.start_worker()
        db_url, base_url = stack.database_url, stack.server.base_url

    cli_reference.start("lunge.csv", lunge_csv)
    owner = Api(base_url)
    owner.login(*CLINIC_A[:2])
    pid = owner.create_patient("Mixed Uploads")
    # three good files, each different bytes of the same recording (so that their stored bytes can be told apart)
    good = {"good-lf.csv": lunge_csv, "good-crlf.csv": lunge_csv.replace(b"\n", b"\r\n"),
            "good-blank-line.csv": lunge_csv + b"\n"}
    bad = _corrupt_files(lunge_csv)
    jobs = [(n, c) for n, c in good.items()] + [(n, c) for n, (c, _) in bad.items()]
    results: dict[str, object] = {}
    barrier = threading.Barrier(len(jobs))

    def send(name: str, content: bytes) -> None:
        try:
            api = Api(base_url)                   # a client (connection, login) per thread
            api.login(*CLINIC_A[:2])
            barrier.wait(60)                      # all requests go out together
            results[name] = api.upload(pid, [(name, content)], side="right", task="lunge")
        except Exception as exc:                  # reported by the main thread
            results[name] = exc

    threads = [threading.Thread(target=send, args=job) for job in jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join(180)

    for name, (_, needle) in bad.items():
        r = results[name]
        assert not isinstance(r, Exception), r
        assert r.status_code == 422, (name, r.status_code, r.text)
        msg = r.json()["detail"]
        assert name in msg and needle.lower() in msg.lower(), (name, msg)

    sessions = {}
    for name in good:
        r = results[name]
        assert not isinstance(r, Exception), r
        assert r.status_code == 201, (name, r.text)
        sessions[name] = r.json()["id"]
    for name, sid in sessions.items():
        session = owner.wait_analysed(sid)
        assert session["status"] == "done", (name, session["analysis"])
        [f] = session["files"]
        assert (f["filename"], f["size_bytes"], f["sha256"]) == (
            name, len(good[name]), hashlib.sha256(good[name]).hexdigest())
        # the same recording in each: the same angles as the command line's on the original, to the byte
        assert_angles_equal_cli(owner, sid, cli_reference, "lunge.csv", lunge_csv)

    listed = owner.get(f"/api/patients/{pid}").json()["sessions"]
    assert sorted(s["id"] for s in listed) == sorted(sessions.values())
    rows = [r for r in analysis_rows(db_url) if r["session_id"] in sessions.values()]
    assert len(rows) == len(good) and all(r["status"] == "done" for r in rows), rows
