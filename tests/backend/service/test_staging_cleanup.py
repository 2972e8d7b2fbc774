"""Staged files do not leak (issue 15.8): the staging directories a killed process left in
``<data dir>/tmp`` (a full copy of an upload each) are removed when `genulab serve` or `genulab worker`
starts, while a directory another live process is using right now is kept; after an upload and its
analysis no staging directory remains."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.backend.service.conftest import CLINIC_A
from tests.backend.service.harness import REPO, Api, Process, Server, genulab, service_env

HOLD = """
import sys, time
from pathlib import Path
from backend.services.staging import stage_bytes
staging, _ = stage_bytes(Path(sys.argv[1]), [("walk.csv", b"x" * 100000)])
print(getattr(staging, "path", staging), flush=True)   # (dir, files) before issue 15.8
time.sleep(600)
"""


def _holder(tmp_root: Path) -> tuple[subprocess.Popen, Path]:
    """A process that stages a file the way an analysis does and keeps it (it is 'parsing')."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_root)], cwd=REPO, stdout=subprocess.PIPE,
                            text=True, start_new_session=True)
    line = proc.stdout.readline().strip()
    assert line, "the staging process printed nothing"
    return proc, Path(line)


def _age(path: Path, seconds: float) -> None:
    t = time.time() - seconds
    os.utime(path, (t, t))


def _leftovers(tmp_root: Path) -> set[str]:
    return {p.name for p in tmp_root.iterdir() if p.name.startswith(("staged-", "upload-", "inspect-", "demo-"))}


@pytest.fixture
def data_dir(tmp_path) -> Path:
    d = tmp_path / "data"
    (d / "tmp").mkdir(parents=True)
    return d


def _stale_and_live(tmp_root: Path):
    """Leftovers of killed processes, and directories in use that must survive a sweep."""
    # an analysis killed with kill -9 while it had its copy staged (the lock died with it)
    killed, killed_dir = _holder(tmp_root)
    os.killpg(killed.pid, signal.SIGKILL)
    killed.wait(10)
    assert (killed_dir / "walk.csv").exists()
    # what an older genulab left: no lock file, hours old
    old = tmp_root / "upload-oldversion"
    old.mkdir()
    (old / "big.csv").write_bytes(b"y" * 1000)
    _age(old, 24 * 3600)
    # in use right now by a live process, even though hours old
    alive, alive_dir = _holder(tmp_root)
    _age(alive_dir, 24 * 3600)
    # only just created by mkdtemp, its lock not yet taken: young, so kept
    fresh = tmp_root / "staged-justcreated"
    fresh.mkdir()
    # not staging at all
    other = tmp_root / "somebody-elses"
    other.mkdir()
    _age(other, 24 * 3600)
    return alive, {killed_dir.name, old.name}, {alive_dir.name, fresh.name}


def test_serve_removes_stale_staging_keeps_live_and_leaves_none_after_an_analysis(data_dir, lunge_csv):
    tmp_root = data_dir / "tmp"
    alive, stale, kept = _stale_and_live(tmp_root)
    env = service_env(data_dir, GENULAB_JOB_STALE_AFTER_S="5", GENULAB_JOB_HEARTBEAT_S="0.5")
    server = None
    try:
        r = genulab("create-user", "--email", CLINIC_A[0], "--password", CLINIC_A[1], "--clinic", CLINIC_A[2],
                    env=env)
        assert r.returncode == 0, r.stderr
        server = Server(data_dir, env).wait_ready()
        left = _leftovers(tmp_root)
        assert not (stale & left), f"stale staging not removed at start-up: {sorted(stale & left)}"
        assert kept <= left, f"staging in use was removed: {sorted(kept - left)}"
        assert (tmp_root / "somebody-elses").is_dir()
        assert "staging folder(s) left" in server.log()

        api = Api(server.base_url)
        api.login(*CLINIC_A[:2])
        pid = api.create_patient("Staging Patient")
        r = api.upload(pid, [("lunge.csv", lunge_csv)])
        assert r.status_code == 201, r.text
        assert api.wait_analysed(r.json()["id"])["status"] == "done"
        r = api.post("/api/recordings/inspect", files=[("files", ("lunge.csv", lunge_csv, "text/csv"))])
        assert r.status_code == 200, r.text
        r = api.upload(pid, [("bad.csv", b"not,a,recording\n1,2,3\n")])
        assert r.status_code == 422, r.text
        assert _leftovers(tmp_root) == kept, "an upload, inspection or analysis left its staging behind"
    finally:
        if server is not None:
            server.stop()
        os.killpg(alive.pid, signal.SIGKILL)
        alive.wait(10)


def test_worker_removes_stale_staging_at_start(data_dir):
    tmp_root = data_dir / "tmp"
    alive, stale, kept = _stale_and_live(tmp_root)
    env = service_env(data_dir)
    worker = Process(["worker", "--workers", "1"], env, data_dir.parent / "worker.log")
    try:
        deadline = time.monotonic() + 60
        while "analysis thread(s)" not in worker.log():
            assert worker.alive(), worker.log()
            assert time.monotonic() < deadline, worker.log()
            time.sleep(0.1)
        left = _leftovers(tmp_root)
        assert not (stale & left), f"stale staging not removed at start-up: {sorted(stale & left)}"
        assert kept <= left, f"staging in use was removed: {sorted(kept - left)}"
    finally:
        worker.stop()
        os.killpg(alive.pid, signal.SIGKILL)
        alive.wait(10)
