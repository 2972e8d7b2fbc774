"""Load bench: many concurrent uploads into a real `genulab serve`, until every session is analysed.

Starts ``genulab serve`` on 127.0.0.1 with a fresh temporary data dir — the embedded default: SQLite database,
SQLite job queue, one analysis thread inside the server — and with ``--workers N`` also N ``genulab worker``
processes on the same data dir (each one analysis thread).  Creates a user, then uploads ``--n`` (default 50)
different 1-minute simulated sessions, ``--concurrency`` (default 50) at a time, from threads sharing one
logged-in httpx client (cookies + ``X-CSRF-Token`` like the dashboard).  The sessions are
``estimator.simulate.simulate(task, duration_s=60)`` for lunge, squat, gait and gait_turns (uploaded as task
"other"), alternating right/left leg, seed = index, written with ``backend.formats.open_csv.write_session_csv``
before the clock starts.  Then it polls the patients' session lists until every session is done or failed.

Printed: HTTP status counts (and the number of 5xx), the uploads' own statuses with their 5xx split into 500 (a
fault) and 503 (the service said it was busy, with Retry-After; issue 15.4), sessions stored (sum of the
patients' session counts and each created session read back), p50/p95/max upload latency (request sent → 201
received), the time from the first upload until the last upload answered and until every analysis finished,
analyses per minute (wall clock over the whole run, and the server's own rate: analyses / (last finished_at −
first started_at)), and the mean queue wait and run time per analysis from the server's timestamps. Figures
only; no timing is asserted. Exit code 1 (after printing) if any response was a 5xx, an upload was refused, a
session is missing or an analysis failed or did not finish within ``--timeout`` — those are correctness
failures, not speed.

Run: ``python bench/load.py`` (defaults: 50 uploads, 50 at a time, embedded worker only; a few minutes on
2 cores), ``python bench/load.py --n 200 --concurrency 200`` for issue 15.4's 200 concurrent uploads (about
5 minutes on 2 cores), ``python bench/load.py --n 10 --concurrency 5 --workers 1`` while developing.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402

# the service tests' real-process harness (free loopback port, `genulab` subprocess in its own group)
from tests.backend.service.harness import Process, Server, genulab, service_env  # noqa: E402

EMAIL, PASSWORD, CLINIC = "load@bench.example", "load-bench-password-1", "Load Bench Clinic"
# simulate() task → the API's task field
TASKS = (("lunge", "lunge"), ("squat", "squat"), ("gait", "gait"), ("gait_turns", "other"))
DURATION_S = 60.0
PATIENTS = 5


def simulate_sessions(n: int, out_dir: Path) -> list[dict]:
    from backend.formats.open_csv import write_session_csv
    from estimator.simulate import simulate

    sessions = []
    for i in range(n):
        sim_task, api_task = TASKS[i % len(TASKS)]
        side = "right" if (i // len(TASKS)) % 2 == 0 else "left"
        sim = simulate(sim_task, side=side, noise="mtw", seed=i, duration_s=DURATION_S)
        path = out_dir / f"session-{i:03d}-{sim_task}-{side}.csv"
        write_session_csv(path, sim.recording)
        sessions.append({"index": i, "path": path, "side": side, "task": api_task, "sim_task": sim_task,
                         "bytes": path.read_bytes()})
    return sessions


def percentile(values: list[float], q: float) -> float:
    """Linear-interpolated percentile (q in 0..100) of a non-empty list."""
    xs = sorted(values)
    k = (len(xs) - 1) * q / 100.0
    lo, hi = int(k), min(int(k) + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)


def parse_time(s: str | None) -> datetime | None:
    return datetime.fromisoformat(s) if s else None


@dataclass
class Run:
    """What one bench run saw: every HTTP status, the 5xx count and the problems, and the per-step results."""

    statuses: Counter = field(default_factory=Counter)
    n5xx: int = 0
    problems: list[str] = field(default_factory=list)
    upload_statuses: Counter = field(default_factory=Counter)
    created: set[int] = field(default_factory=set)
    latencies: list[float] = field(default_factory=list)
    seen: dict[int, str] = field(default_factory=dict)
    t_start: float = 0.0
    t_uploaded: float = 0.0
    t_done: float | None = None
    started: list = field(default_factory=list)
    finished: list = field(default_factory=list)
    waits: list[float] = field(default_factory=list)
    runs: list[float] = field(default_factory=list)
    failed: list[int] = field(default_factory=list)
    stored: int = 0
    done: int = 0

    def count(self, status: int | None) -> None:
        self.statuses[status] += 1
        if status is not None and status >= 500:
            self.n5xx += 1


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=50, help="sessions to upload (default 50)")
    p.add_argument("--concurrency", type=int, default=50, help="uploads in flight at once (default 50)")
    p.add_argument("--workers", type=int, default=0,
                   help="extra `genulab worker` processes besides the server's embedded one (default 0)")
    p.add_argument("--timeout", type=float, default=1800.0, help="give up waiting for analyses after this, s")
    p.add_argument("--keep", action="store_true", help="keep the temporary data dir and logs")
    args = p.parse_args(argv)
    if args.n < 1 or args.concurrency < 1 or args.workers < 0:
        p.error("--n and --concurrency must be ≥ 1, --workers ≥ 0")
    return args


def _login_and_patients(client: httpx.Client) -> tuple[dict, list[int]]:
    client.post("/api/auth/login", json={"email": EMAIL, "password": PASSWORD}).raise_for_status()
    csrf = {"X-CSRF-Token": client.cookies["csrftoken"]}
    patients = []
    for k in range(PATIENTS):
        rp = client.post("/api/patients", json={"display_name": f"Load Patient {k + 1}"}, headers=csrf)
        rp.raise_for_status()
        patients.append(rp.json()["id"])
    return csrf, patients


def _upload_all(client: httpx.Client, csrf: dict, patients: list[int], sessions: list[dict], concurrency: int,
                run: Run) -> None:
    def upload(s: dict) -> dict:
        pid = patients[s["index"] % PATIENTS]
        t0 = time.monotonic()
        try:
            resp = client.post(f"/api/patients/{pid}/sessions", headers=csrf,
                               files=[("files", (s["path"].name, s["bytes"], "text/csv"))],
                               data={"side": s["side"], "task": s["task"]})
        except httpx.HTTPError as exc:
            return {"index": s["index"], "status": None, "latency": time.monotonic() - t0, "error": repr(exc)}
        out = {"index": s["index"], "status": resp.status_code, "latency": time.monotonic() - t0,
               "end": time.monotonic()}
        if resp.status_code == 201:
            out["session_id"] = resp.json()["id"]
        else:
            out["error"] = resp.text[:300]
        return out

    print(f"uploading {len(sessions)} sessions, {concurrency} at a time …", flush=True)
    run.t_start = time.monotonic()
    with ThreadPoolExecutor(max_workers=concurrency) as pool:
        results = list(pool.map(upload, sessions))
    run.t_uploaded = time.monotonic()
    for res in results:
        run.count(res["status"])
        if res["status"] != 201:
            run.problems.append(f"upload {res['index']}: {res['status']} {res.get('error', '')}")
    run.upload_statuses = Counter(res["status"] for res in results)
    run.created = {res["session_id"] for res in results if "session_id" in res}
    run.latencies = [res["latency"] for res in results if res["status"] == 201]


def _wait_analysed(client: httpx.Client, patients: list[int], timeout_s: float, run: Run) -> None:
    """Poll until every created session's analysis is done or failed: one request per patient lists its
    sessions with their newest status."""
    wait_deadline = time.monotonic() + timeout_s
    while time.monotonic() < wait_deadline:
        for pid in patients:
            rp = client.get(f"/api/patients/{pid}")
            run.count(rp.status_code)
            if rp.status_code == 200:
                for brief in rp.json()["sessions"]:
                    run.seen[brief["id"]] = brief["status"]
        if run.created and all(run.seen.get(sid) in ("done", "failed") for sid in run.created):
            run.t_done = time.monotonic()
            return
        time.sleep(0.5)
    pending = sorted(sid for sid in run.created if run.seen.get(sid) not in ("done", "failed"))
    run.problems.append(f"{len(pending)} analyses not finished within {timeout_s:.0f} s: {pending[:10]}")


def _read_back(client: httpx.Client, patients: list[int], run: Run) -> None:
    """Every created session read back, with the server's analysis timestamps; the sessions stored."""
    for sid in sorted(run.created):
        rs = client.get(f"/api/sessions/{sid}")
        run.count(rs.status_code)
        if rs.status_code != 200:
            run.problems.append(f"session {sid}: GET {rs.status_code}")
            continue
        a = rs.json()["analysis"]
        if a["status"] == "failed":
            run.failed.append(sid)
            run.problems.append(f"session {sid}: analysis failed: {a['error_message']}")
        req, st, fin = parse_time(a["requested_at"]), parse_time(a["started_at"]), parse_time(a["finished_at"])
        if st and fin:
            run.started.append(st)
            run.finished.append(fin)
            run.waits.append((st - req).total_seconds())
            run.runs.append((fin - st).total_seconds())
    run.stored = sum(pt["session_count"] for pt in client.get("/api/patients").json() if pt["id"] in patients)
    run.done = sum(1 for sid in run.created if run.seen.get(sid) == "done")


def _print_summary(args: argparse.Namespace, run: Run) -> None:
    statuses = dict(sorted(run.statuses.items(), key=lambda kv: str(kv[0])))
    print()
    print(f"HTTP statuses (uploads, polling, read-back): {statuses}")
    print(f"5xx responses:             {run.n5xx}")
    up5xx = {code: c for code, c in run.upload_statuses.items() if code is not None and code >= 500}
    print(f"uploads ({args.n}, {args.concurrency} at a time): "
          f"{dict(sorted(run.upload_statuses.items(), key=lambda kv: str(kv[0])))}; 5xx {sum(up5xx.values())} "
          f"(500: {up5xx.get(500, 0)}, 503 busy: {up5xx.get(503, 0)}, other 5xx: "
          f"{sum(c for code, c in up5xx.items() if code not in (500, 503))})")
    print(f"sessions stored:           {run.stored} of {args.n} (read back: {len(run.created)}; analysed done "
          f"{run.done}, failed {len(run.failed)})")
    if run.latencies:
        p50, p95 = percentile(run.latencies, 50), percentile(run.latencies, 95)
        print(f"upload latency:            p50 {p50:.2f} s, p95 {p95:.2f} s, max {max(run.latencies):.2f} s  "
              f"({len(run.latencies)} uploads)")
    print(f"all uploads answered:      {run.t_uploaded - run.t_start:.1f} s after the first was sent")
    if run.t_done is not None:
        wall = run.t_done - run.t_start
        print(f"all analysed:              {wall:.1f} s after the first upload was sent "
              f"({run.t_done - run.t_uploaded:.1f} s after the last upload answered)")
        print(f"analyses per minute:       {run.done / wall * 60:.1f} (wall clock, first upload → last analysis)")
    if len(run.started) >= 2:
        span = (max(run.finished) - min(run.started)).total_seconds()
        if span > 0:
            print(f"analyses per minute:       {len(run.finished) / span * 60:.1f} (server: first start → last "
                  f"finish, {span:.1f} s)")
        print(f"per analysis (server):     queue wait mean {statistics.mean(run.waits):.1f} s (max "
              f"{max(run.waits):.1f} s), run time mean {statistics.mean(run.runs):.2f} s (min {min(run.runs):.2f}, "
              f"max {max(run.runs):.2f} s)")
    load = os.getloadavg()
    print(f"load average after:        {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="genulab-load-"))
    data = tmp / "data"
    env = service_env(data)
    load = os.getloadavg()
    print(f"genulab load bench: {args.n} uploads of {DURATION_S:.0f} s simulated sessions (120 Hz), "
          f"{args.concurrency} at a time; SQLite + SQLite queue in a fresh data dir; analysis: the server's "
          f"embedded worker + {args.workers} `genulab worker` process(es)")
    print(f"machine: {os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")

    t = time.monotonic()
    sim_dir = tmp / "sessions"
    sim_dir.mkdir()
    sessions = simulate_sessions(args.n, sim_dir)
    sizes = [len(s["bytes"]) for s in sessions]
    print(f"simulated {len(sessions)} sessions in {time.monotonic() - t:.1f} s "
          f"({sum(sizes) / 1e6:.1f} MB, {statistics.mean(sizes) / 1e6:.2f} MB each); "
          f"tasks {dict(Counter(s['sim_task'] for s in sessions))}")

    r = genulab("create-user", "--email", EMAIL, "--password", PASSWORD, "--clinic", CLINIC, env=env)
    if r.returncode != 0:
        print(f"create-user failed: {r.stderr}")
        return 1

    procs: list[Process] = []
    run = Run()
    try:
        server = Server(data, env)
        procs.append(server)
        for w in range(args.workers):
            procs.append(Process(["worker", "--workers", "1"], env, tmp / f"worker-{w + 1}.log"))
        try:
            server.wait_ready()
        except RuntimeError as exc:
            print(str(exc)[-4000:])
            return 1
        limits = httpx.Limits(max_connections=args.concurrency + 4, max_keepalive_connections=args.concurrency + 4)
        timeout = httpx.Timeout(600.0, connect=30.0)
        with httpx.Client(base_url=server.base_url, timeout=timeout, limits=limits) as client:
            csrf, patients = _login_and_patients(client)
            _upload_all(client, csrf, patients, sessions, args.concurrency, run)
            _wait_analysed(client, patients, args.timeout, run)
            _read_back(client, patients, run)
    finally:
        for proc in reversed(procs):
            proc.stop(30)

    if run.n5xx:
        run.problems.insert(0, f"{run.n5xx} responses were 5xx")
    if run.stored != args.n:
        run.problems.append(f"{run.stored} sessions stored, expected {args.n}")
    for proc in procs:
        if "Traceback" in proc.log_path.read_text(errors="replace"):
            run.problems.append(f"traceback in {proc.log_path.name}")
    _print_summary(args, run)
    if run.problems:
        print(f"PROBLEMS ({len(run.problems)}):")
        for line in run.problems[:30]:
            print(f"  {line}")
        print(f"logs kept in {tmp}")
        return 1
    print(f"OK: zero 5xx, all {args.n} sessions stored and analysed")
    if args.keep:
        print(f"data dir and logs kept in {tmp}")
    else:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0

if __name__ == "__main__":
    sys.exit(main())
