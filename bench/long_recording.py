"""Long-recording bench (issue 15.6): time and memory of one long recording through the real service.

Starts ``genulab serve`` on 127.0.0.1 (fresh temporary data dir, SQLite, no analysis thread inside it:
``GENULAB_EMBEDDED_WORKERS=0``) and one ``genulab worker --workers 1`` on the same data dir, so that the
API's memory (upload, report) and the analysis' memory are each a process of their own.  The recording is a
walk of ``--hours`` (default 2) at 100 Hz, simulated by ``estimator.simulate`` (MTw noise; simulate() makes
at most 1 h, so a longer walk is that hour repeated with time running on) and written as an open CSV, or the
file given with ``--csv``.

Per step it prints the wall time and the process' peak RSS (VmHWM of /proc/PID/status, reset through
/proc/PID/clear_refs before the step) over its RSS just before the step:

* *upload*: ``POST /api/patients/{id}/sessions`` with the file streamed from disk (the server stages it in
  chunks, parses it to validate it and stores it in 1 MiB chunks) — target: no whole-file read, i.e. a peak
  far below the file's size plus its parsed arrays;
* *analysis*: the worker's run of the queued analysis, from the upload's answer until the session is done —
  target ≤ 300 B per sample pair over the worker's idle RSS; also the worker's RSS once it is done (memory
  given back after each job);
* *angles*: ``GET /api/sessions/{id}/angles?max_points=8000`` (the dashboard's decimated curves);
* *report*: ``GET /api/sessions/{id}/report.pdf`` twice (cold, warm) — target ≤ 5 s and ≤ 400 MB for the whole
  process — and the server's RSS after it;
* *angles* again without ``max_points`` (every sample, the API's default for other clients).

Figures only; nothing is asserted (exit 1 only when a request fails).  Run: ``python bench/long_recording.py``
(about 2 min on 2 cores for 2 h), ``--hours 0.5`` while developing, ``--keep`` to keep the data dir.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402

from bench.report import write_long_walk  # noqa: E402
from tests.backend.service.harness import Process, Server, genulab, service_env  # noqa: E402

EMAIL, PASSWORD, CLINIC = "long@bench.example", "long-bench-password-1", "Long Bench Clinic"
ANALYSIS_TARGET_B_PER_PAIR = 300.0
REPORT_TARGET_S, REPORT_TARGET_MB = 5.0, 400.0


def _status(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM of process ``pid``, MB."""
    text = Path(f"/proc/{pid}/status").read_text()
    return {k: int(re.search(rf"{k}:\s+(\d+)", text).group(1)) / 1024 for k in ("VmRSS", "VmHWM")}


def _reset_peak(pid: int) -> float:
    """Reset the peak RSS of ``pid`` to its current RSS (Linux ≥ 4.0); returns that RSS, MB."""
    Path(f"/proc/{pid}/clear_refs").write_text("5")
    return _status(pid)["VmRSS"]


def _wait_until_analysed(client: httpx.Client, sid: int, timeout_s: float) -> dict | None:
    """The session once its analysis is done; None (after printing why) when it failed or took too long."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout_s:
        s = client.get(f"/api/sessions/{sid}").json()
        if s["status"] == "done":
            return s
        if s["status"] == "failed":
            print(f"the analysis failed: {s['analysis']['error_message']}")
            return None
        time.sleep(0.5)
    print(f"the analysis did not finish within {timeout_s:.0f} s")
    return None


def _angles(client: httpx.Client, server_pid: int, sid: int, query: str, what: str) -> None:
    before = _reset_peak(server_pid)
    t0 = time.perf_counter()
    r = client.get(f"/api/sessions/{sid}/angles{query}")
    t = time.perf_counter() - t0
    st = _status(server_pid)
    print(f"angles    {t:6.2f} s ({r.status_code}, {len(r.content) / 1024:.0f} kB) {what}; server "
          f"peak +{st['VmHWM'] - before:.0f} MB, RSS after {st['VmRSS']:.0f} MB")


def _report(client: httpx.Client, server_pid: int, sid: int, label: str) -> bool:
    before = _reset_peak(server_pid)
    t0 = time.perf_counter()
    r = client.get(f"/api/sessions/{sid}/report.pdf")
    t = time.perf_counter() - t0
    st = _status(server_pid)
    ok = t <= REPORT_TARGET_S and st["VmHWM"] <= REPORT_TARGET_MB
    print(f"report    {t:6.2f} s {label} ({r.status_code}, {len(r.content) / 1024:.0f} kB); server peak "
          f"{st['VmHWM']:.0f} MB (+{st['VmHWM'] - before:.0f}), RSS after {st['VmRSS']:.0f} MB; targets "
          f"≤ {REPORT_TARGET_S:.0f} s, ≤ {REPORT_TARGET_MB:.0f} MB for the process: {'within' if ok else 'OVER'}")
    if r.status_code != 200:
        print(r.text[:500])
    return r.status_code == 200


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hours", type=float, default=2.0, help="length of the simulated walk (default 2)")
    p.add_argument("--csv", type=Path, help="upload this open CSV instead of a simulated walk")
    p.add_argument("--keep", action="store_true", help="keep the temporary data dir and logs")
    args = p.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="genulab-long-"))
    data = tmp / "data"
    env = service_env(data, GENULAB_EMBEDDED_WORKERS="0")
    procs: list[Process] = []
    try:
        if args.csv:
            path = args.csv
            n_pairs = None
        else:
            path = tmp / "long-walk.csv"
            t0 = time.perf_counter()
            n_pairs = write_long_walk(args.hours, path)
            print(f"simulated a {args.hours:g} h walk at 100 Hz in {time.perf_counter() - t0:.0f} s")
        size_mb = path.stat().st_size / 2**20
        print(f"recording: {path.name}, {size_mb:.0f} MB" + (f", {n_pairs} sample pairs" if n_pairs else ""))
        r = genulab("create-user", "--email", EMAIL, "--password", PASSWORD, "--clinic", CLINIC, env=env)
        if r.returncode != 0:
            print(f"create-user failed: {r.stderr}")
            return 1
        server = Server(data, env)
        worker = Process(["worker", "--workers", "1"], env, tmp / "worker.log")
        procs += [server, worker]
        try:
            server.wait_ready()
        except RuntimeError as exc:
            print(str(exc)[-3000:])
            return 1
        client = httpx.Client(base_url=server.base_url, timeout=httpx.Timeout(900.0, connect=30.0))
        client.post("/api/auth/login", json={"email": EMAIL, "password": PASSWORD}).raise_for_status()
        csrf = {"X-CSRF-Token": client.cookies["csrftoken"]}
        pid = client.post("/api/patients", json={"display_name": "Long Walk"}, headers=csrf).json()["id"]
        time.sleep(2.0)                    # both processes idle, imports done
        print(f"idle RSS: server {_status(server.proc.pid)['VmRSS']:.0f} MB, worker "
              f"{_status(worker.proc.pid)['VmRSS']:.0f} MB")

        before_server = _reset_peak(server.proc.pid)
        before_worker = _reset_peak(worker.proc.pid)
        t0 = time.perf_counter()
        with open(path, "rb") as fh:       # httpx streams a file object's multipart body
            resp = client.post(f"/api/patients/{pid}/sessions", headers=csrf,
                               files=[("files", (path.name, fh, "text/csv"))],
                               data={"side": "right", "task": "gait"})
        t_upload = time.perf_counter() - t0
        if resp.status_code != 201:
            print(f"upload answered {resp.status_code}: {resp.text[:500]}")
            return 1
        sid = resp.json()["id"]
        up = _status(server.proc.pid)
        print(f"upload    {t_upload:6.1f} s; server peak {up['VmHWM']:.0f} MB (+{up['VmHWM'] - before_server:.0f} "
              f"over {before_server:.0f}; the file is {size_mb:.0f} MB), RSS after {up['VmRSS']:.0f} MB")

        t0 = time.perf_counter()
        s = _wait_until_analysed(client, sid, timeout_s=1800.0)
        t_analysis = time.perf_counter() - t0
        if s is None:
            return 1
        wk = _status(worker.proc.pid)
        time.sleep(2.0)                    # the job's end (staging swept, memory given back) follows "done"
        wk["VmRSS"] = _status(worker.proc.pid)["VmRSS"]
        n_pairs = n_pairs or int(s.get("n_samples") or 0)
        extra = wk["VmHWM"] - before_worker
        per_pair = extra * 2**20 / n_pairs if n_pairs else float("nan")
        print(f"analysis  {t_analysis:6.1f} s (upload answered → done); worker peak {wk['VmHWM']:.0f} MB "
              f"(+{extra:.0f} over {before_worker:.0f} idle = {per_pair:.0f} B per sample pair, target "
              f"≤ {ANALYSIS_TARGET_B_PER_PAIR:.0f}: {'within' if per_pair <= ANALYSIS_TARGET_B_PER_PAIR else 'OVER'}); "
              f"worker RSS after the job {wk['VmRSS']:.0f} MB")

        _angles(client, server.proc.pid, sid, "?max_points=8000",
                "as the dashboard asks (frontend/js/plots.js MAX_POINTS)")
        for label in ("cold", "warm"):
            if not _report(client, server.proc.pid, sid, label):
                return 1
        _angles(client, server.proc.pid, sid, "", "every sample (the API's default; after the reports, as it leaves "
                "RSS high)")
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        return 0
    finally:
        for proc in procs:
            proc.stop()
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
