"""Stopping a worker (issue 15.9), with real processes: PostgreSQL + Redis, one `genulab serve` with no
embedded worker, and `genulab worker` processes sent SIGTERM (what `docker stop` sends) in the middle of an
analysis.  The running analysis is finished within GENULAB_WORKER_GRACE_S or handed back to the queue at
once, never left "running"; and the API process re-queues the analysis of a worker killed outright, with
no other worker running (EMBEDDED_WORKERS=0)."""

from __future__ import annotations

import os
import signal
import subprocess

import pytest

pytest.register_assert_rewrite("tests.backend.service.servers")

from tests.backend.service.conftest import CLINIC_A  # noqa: E402
from tests.backend.service.harness import Api  # noqa: E402
from tests.backend.service.servers import ScaleOut, add_user, wait_for, worker_pid  # noqa: E402

pytest_plugins = ["tests.backend.service.servers"]      # the PostgreSQL and Redis fixtures

WALK = "walk.csv"


@pytest.fixture(scope="module")
def walk_csv(tmp_path_factory) -> bytes:
    """A simulated 5-minute walk (open CSV, about 9 MB): its analysis takes seconds, long enough to be
    caught running."""
    from backend.formats.open_csv import write_session_csv
    from estimator.simulate import simulate

    d = tmp_path_factory.mktemp("sim-walk-stop")
    write_session_csv(d / WALK, simulate("gait", side="right", noise="mtw", seed=29, duration_s=300.0).recording)
    return (d / WALK).read_bytes()


@pytest.fixture
def stack_factory(tmp_path, pg_url, redis_url):
    stacks = []

    def make(**settings) -> ScaleOut:
        stack = ScaleOut(tmp_path / f"stack-{len(stacks)}", pg_url, redis_url, **settings)
        stacks.append(stack)
        stack.server = stack.start_server().wait_ready()
        add_user(stack.database_url, *CLINIC_A)
        stack.api = Api(stack.server.base_url)
        stack.api.login(*CLINIC_A[:2])
        stack.pid = stack.api.create_patient("Stopped Worker")
        return stack

    yield make
    for stack in stacks:
        stack.stop()


def _row(stack: ScaleOut, analysis_id: int) -> dict:
    return next(r for r in stack.analyses() if r["id"] == analysis_id)


def _upload_and_wait_running(stack: ScaleOut, content: bytes) -> tuple[int, int]:
    """Upload the walk; (session id, analysis id) once its analysis runs with progress > 0."""
    r = stack.api.upload(stack.pid, [(WALK, content)], side="right", task="gait")
    assert r.status_code == 201, r.text
    sid, aid = r.json()["id"], r.json()["analysis_id"]

    def running():
        a = stack.api.get(f"/api/sessions/{sid}").json()["analysis"]
        assert a["status"] in ("queued", "running"), f"the analysis ended before it could be caught: {a}"
        return a["status"] == "running" and a["progress_pct"] > 0
    wait_for(running, timeout=240, what="the analysis to run", interval=0.05)
    return sid, aid


def _sigterm_and_wait(worker, timeout: float) -> int:
    os.killpg(worker.proc.pid, signal.SIGTERM)
    try:
        return worker.proc.wait(timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"the worker did not exit within {timeout} s of SIGTERM:\n{worker.log()}") from None


def test_sigterm_mid_job_lets_it_finish_within_the_grace(stack_factory, walk_csv):
    stack = stack_factory(GENULAB_WORKER_GRACE_S="300")       # generous: a loaded machine is slow
    worker = stack.start_worker()
    sid, aid = _upload_and_wait_running(stack, walk_csv)
    code = _sigterm_and_wait(worker, timeout=300)
    assert code == 0, worker.log()
    row = _row(stack, aid)
    assert row["status"] == "done", (row, worker.log())
    assert row["attempts"] == 1 and worker_pid(row["worker"]) == worker.proc.pid
    assert stack.api.get(f"/api/sessions/{sid}").json()["status"] == "done"
    assert "SIGTERM received" in worker.log() and "may finish for 300 s" in worker.log()


def test_sigterm_with_no_grace_left_hands_the_job_back_to_the_queue(stack_factory, walk_csv):
    """GENULAB_WORKER_GRACE_S=0: the worker hands the running analysis back and exits; another worker runs
    it from the queue message the first one put back.  The stale period is 10 minutes here, so no recovery
    loop can be what brings it back."""
    stack = stack_factory(GENULAB_WORKER_GRACE_S="0", GENULAB_JOB_STALE_AFTER_S="600")
    for _ in range(3):
        worker = stack.start_worker()
        sid, aid = _upload_and_wait_running(stack, walk_csv)
        code = _sigterm_and_wait(worker, timeout=120)
        assert code == 0, worker.log()
        row = _row(stack, aid)
        if row["status"] != "done":          # (done: it ended just as the signal came; try again)
            break
    else:
        pytest.fail("three analyses of the walk ended before the worker could hand one back")
    assert row["status"] == "queued", (row, worker.log())
    assert row["worker"] is None and row["attempts"] == 0 and "handed back" in row["stage"], row
    assert f"handed back to the queue: analyses [{aid}]" in worker.log()

    second = stack.start_worker()
    session = stack.api.wait_analysed(sid, timeout=300)
    assert session["status"] == "done", (session["analysis"], second.log())
    row = _row(stack, aid)
    assert row["attempts"] == 1 and worker_pid(row["worker"]) == second.proc.pid, row


def test_the_api_process_requeues_a_killed_workers_job(stack_factory, walk_csv):
    """EMBEDDED_WORKERS=0 and the only worker killed with SIGKILL: no worker is left to run a recovery loop,
    yet the API process re-queues the stale analysis; a worker started later runs it."""
    stack = stack_factory(GENULAB_JOB_STALE_AFTER_S="3", GENULAB_JOB_HEARTBEAT_S="0.25")
    for _ in range(3):
        worker = stack.start_worker()
        sid, aid = _upload_and_wait_running(stack, walk_csv)
        worker.kill9()
        if _row(stack, aid)["status"] == "running":
            break
    else:
        pytest.fail("three analyses of the walk ended before the worker could be killed mid-way")

    wait_for(lambda: _row(stack, aid)["status"] == "queued", timeout=120,
             what="the API process to re-queue the killed worker's analysis", interval=0.25)
    assert "recovered analyses" in stack.server.log()
    replacement = stack.start_worker()
    session = stack.api.wait_analysed(sid, timeout=300)
    assert session["status"] == "done", (session["analysis"], replacement.log())
    assert session["analysis"]["attempts"] == 2
