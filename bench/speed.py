"""Speed and memory bench: a long 120 Hz session, genulab vs the qmt/vqf peer (bench/peer_qmt.py), same run.

The session is ``simulate("long_walk", seed=SEED, duration_s=DURATION)`` (default 600 s = 10 minutes, MTw
noise, lateral mount).  A subprocess simulates it once and saves the recording (and the truth's standing window,
which the peer is given as in bench/accuracy.py) to a temporary ``.npz``; each method then runs in its own fresh
Python subprocess, so that its peak memory is its own (the parent stays small, see ``_START_MAXRSS_MIB``):

* **genulab** child: imports, loads the recording, then
  1. *cold* first call of ``analyze`` on the first 30 s of the session — in a fresh process this includes numba's
     JIT compilation or the load of its on-disk cache (reported separately, not in the timing),
  2. ``analyze`` on the whole session ``--repeats`` times (default 3), best and all times reported,
  3. one more ``analyze`` under ``tracemalloc`` (peak of Python-visible allocations, numpy arrays included;
     not timed, tracemalloc slows allocation down).
* **peer** child: imports, loads, runs ``peer_knee_angles`` ``--repeats`` times too, best and all times
  reported (both methods are compared on their best run), then once more under ``tracemalloc`` unless
  ``--no-tracemalloc``.

Memory comes from the child's ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` (peak RSS, KiB on Linux).  It is a
high-water mark, so before each phase (cold call, timed runs, tracemalloc run) the mark is reset through
``/proc/self/clear_refs`` (Linux ≥ 4.0; ru_maxrss follows it) and the current RSS is read: the phase's peak minus
that RSS is the memory the method itself needed at its peak, on top of the interpreter, numpy/scipy/numba/qmt and
the input — without the reset, the peak of importing and loading would hide a method that needs less.  The
whole child's peak is reported too.  tracemalloc sees only allocations made through Python's allocator (numpy
arrays created from Python included); memory that numba-compiled code allocates (NRT) or that vqf's C++ allocates
is invisible to it, so its peak can be far below the RSS increase.  The timed runs happen before the tracemalloc
run, so tracemalloc's bookkeeping is in neither the times nor the timed-run peak.  Target: genulab time / peer
time ≤ 0.2.  Figures only; nothing is asserted.

Run: ``python bench/speed.py`` (10 minutes of data; about 1.5 minutes on 2 cores), ``--duration 60`` while developing.
"""

from __future__ import annotations

import resource

# ru_maxrss at interpreter start: after fork+exec it already holds the parent's RSS at the time of the fork
# (Linux carries the old memory's high-water mark over exec), which is why the parent stays small (it does
# not simulate itself) and why this floor is reported
_START_MAXRSS_MIB = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

import argparse  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

SEED = 214
RATE_HZ = 120.0
COLD_S = 30.0
RATIO_TARGET = 0.2


def _maxrss_mib() -> float:
    """Peak RSS of this process so far (since the last :func:`_reset_peak`), MiB (Linux ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _rss_mib() -> float:
    """Current RSS, MiB (from /proc; the peak if /proc is not there)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return _maxrss_mib()


def _reset_peak() -> bool:
    """Reset the peak-RSS mark (Linux ≥ 4.0: ``echo 5 > /proc/self/clear_refs``; ru_maxrss follows it), so that
    the peak of the next phase is not hidden by an earlier one (imports, loading, the previous phase)."""
    gc.collect()
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _phase(out: dict, name: str, fn):
    """Run ``fn`` with the peak mark reset: ``out[name] = {"rss_before_mib", "peak_mib", "increase_mib"}``."""
    reset = _reset_peak()
    before = _rss_mib()
    result = fn()
    peak = _maxrss_mib()
    out.setdefault("memory", {})[name] = {"rss_before_mib": before, "peak_mib": peak,
                                          "increase_mib": peak - before, "peak_reset": reset}
    out["peak_rss_mib"] = max(out.get("peak_rss_mib", 0.0), peak)
    return result


# ----------------------------------------------------------------------------------------------- children

def _load(path: str):
    from estimator.recording import Recording

    d = np.load(path)
    rec = Recording(time_s=d["time_s"], thigh_acc=d["thigh_acc"], thigh_gyr=d["thigh_gyr"],
                    shank_acc=d["shank_acc"], shank_gyr=d["shank_gyr"], source="simulated long_walk")
    return rec, (float(d["standing"][0]), float(d["standing"][1])), str(d["side"])


def _head(rec, seconds: float):
    from estimator.recording import Recording

    n = min(rec.n_samples, int(round(seconds * rec.rate_hz)) + 1)
    return Recording(time_s=rec.time_s[:n], thigh_acc=rec.thigh_acc[:n], thigh_gyr=rec.thigh_gyr[:n],
                     shank_acc=rec.shank_acc[:n], shank_gyr=rec.shank_gyr[:n], source=rec.source)


def _traced_peak_mib(fn) -> float:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def child_genulab(data: str, repeats: int, trace: bool) -> dict:
    from estimator.analysis import analyze

    rec, _, side = _load(data)
    out = {"start_maxrss_mib": _START_MAXRSS_MIB, "load_peak_rss_mib": _maxrss_mib()}
    out["peak_rss_mib"] = out["load_peak_rss_mib"]
    short = _head(rec, COLD_S)

    def cold():
        t0 = time.perf_counter()
        analyze(short, side=side)
        out["cold_s"] = time.perf_counter() - t0
        out["cold_samples"] = short.n_samples

    def timed():
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = analyze(rec, side=side)
            times.append(time.perf_counter() - t0)
        out["times_s"] = times
        out["finite_fraction"] = float(np.mean(np.isfinite(res.flexion_deg)))
        out["warnings"] = [str(w) for w in getattr(getattr(res, "quality", None), "warnings", ())]

    _phase(out, "cold", cold)
    _phase(out, "timed", timed)
    if trace:
        out["tracemalloc_peak_mib"] = _phase(out, "tracemalloc",
                                             lambda: _traced_peak_mib(lambda: analyze(rec, side=side)))
    return out


def child_peer(data: str, repeats: int, trace: bool) -> dict:
    import qmt  # noqa: F401 - imported before the baseline, like genulab's imports
    import vqf  # noqa: F401
    from peer_qmt import peer_knee_angles

    rec, standing, side = _load(data)
    out = {"start_maxrss_mib": _START_MAXRSS_MIB, "load_peak_rss_mib": _maxrss_mib()}
    out["peak_rss_mib"] = out["load_peak_rss_mib"]

    def timed():
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = peer_knee_angles(rec, side, standing_window_s=standing)
            times.append(time.perf_counter() - t0)
        out["times_s"] = times
        info = res["info"]
        out["failed_step"] = info.get("failed_step")
        out["error"] = info.get("error")
        out["step_timings_s"] = info.get("timings_s", {})
        out["finite_fraction"] = float(np.mean(np.isfinite(res["flexion_deg"])))

    _phase(out, "timed", timed)
    if trace:
        out["tracemalloc_peak_mib"] = _phase(
            out, "tracemalloc",
            lambda: _traced_peak_mib(lambda: peer_knee_angles(rec, side, standing_window_s=standing)))
    return out


def child_simulate(data: str, duration_s: float) -> dict:
    from estimator.simulate import simulate

    t0 = time.perf_counter()
    sim = simulate("long_walk", seed=SEED, rate_hz=RATE_HZ, duration_s=duration_s)
    elapsed = time.perf_counter() - t0
    rec = sim.recording
    np.savez(data, time_s=rec.time_s, thigh_acc=rec.thigh_acc, thigh_gyr=rec.thigh_gyr, shank_acc=rec.shank_acc,
             shank_gyr=rec.shank_gyr, standing=np.array(sim.truth.standing_window_s), side="right")
    return {"n_samples": rec.n_samples, "duration_s": rec.duration_s, "simulate_s": elapsed}


# ------------------------------------------------------------------------------------------------- parent

def run_child(method: str, data: str, repeats: int, trace: bool, timeout_s: float, duration_s: float = 0.0) -> dict:
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        result_path = f.name
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", method, "--data", data,
           "--result", result_path, "--repeats", str(repeats), "--duration", str(duration_s)]
    if not trace:
        cmd.append("--no-tracemalloc")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=str(ROOT))
    except subprocess.TimeoutExpired:
        Path(result_path).unlink(missing_ok=True)
        return {"failed": f"timed out after {timeout_s:.0f} s"}
    wall = time.perf_counter() - t0
    try:
        out = json.loads(Path(result_path).read_text())
    except (OSError, ValueError):
        tail = (proc.stderr or proc.stdout or "").strip().splitlines()[-5:]
        out = {"failed": f"child exited {proc.returncode}: " + " | ".join(tail)}
    finally:
        Path(result_path).unlink(missing_ok=True)
    out["child_wall_s"] = wall
    return out


def _mem_line(r: dict) -> str:
    mem = r["memory"]
    t = mem["timed"]
    s = (f"peak RSS {r['peak_rss_mib']:6.1f} MiB (imports + data load {r['load_peak_rss_mib']:6.1f} MiB); "
         f"timed runs: {t['rss_before_mib']:6.1f} → peak {t['peak_mib']:6.1f} MiB (+{t['increase_mib']:5.1f} MiB)")
    if "cold" in mem:
        c = mem["cold"]
        s += f"; cold call +{c['increase_mib']:5.1f} MiB"
    if "tracemalloc_peak_mib" in r:
        s += f"; tracemalloc peak {r['tracemalloc_peak_mib']:6.1f} MiB"
    s += f"  [inherited ru_maxrss at start {r['start_maxrss_mib']:.0f} MiB]"
    if not t["peak_reset"]:
        s += "  [peak mark could not be reset: phase peaks are process peaks]"
    return s


def _method_mib(r: dict) -> float:
    """RSS increase during the timed runs over the warm process (imports, data and, for genulab, the cold call)."""
    return r["memory"]["timed"]["increase_mib"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Run time and peak memory on a long session: genulab vs the peer")
    ap.add_argument("--duration", type=float, default=600.0, help="session length, s (default 600 = 10 min)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of each method, best reported (default 3)")
    ap.add_argument("--no-peer", action="store_true", help="run only genulab")
    ap.add_argument("--no-tracemalloc", action="store_true", help="skip the extra run under tracemalloc")
    ap.add_argument("--timeout", type=float, default=3600.0, help="per child process, s")
    ap.add_argument("--json", dest="json_path", default=None, help="write all figures to this JSON file")
    ap.add_argument("--child", choices=("genulab", "peer", "simulate"), help=argparse.SUPPRESS)
    ap.add_argument("--data", help=argparse.SUPPRESS)
    ap.add_argument("--result", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    trace = not args.no_tracemalloc

    if args.child:
        try:
            if args.child == "simulate":
                out = child_simulate(args.data, args.duration)
            elif args.child == "genulab":
                out = child_genulab(args.data, max(1, args.repeats), trace)
            else:
                out = child_peer(args.data, max(1, args.repeats), trace)
        except Exception as exc:  # noqa: BLE001 - report to the parent
            import traceback
            out = {"failed": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=4)}
        Path(args.result).write_text(json.dumps(out))
        return 0

    print(f"simulating long_walk, {args.duration:g} s at {RATE_HZ:g} Hz (seed {SEED}, mtw, lateral; in a subprocess) …",
          end=" ", flush=True)
    results: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="genulab_speed_") as tmp:
        data = str(Path(tmp) / "session.npz")
        session = run_child("simulate", data, 1, False, args.timeout, args.duration)
        if "failed" in session:
            print(f"FAILED: {session['failed']}")
            return 0
        print(f"{session['n_samples']} samples in {session['simulate_s']:.1f} s", flush=True)
        print(f"machine: {os.cpu_count()} CPUs, load average {', '.join(f'{x:.2f}' for x in os.getloadavg())} "
              "(figures are wall times on this machine, shared or not)", flush=True)
        methods = ["genulab"] + ([] if args.no_peer else ["peer"])
        for m in methods:
            print(f"running {m} in a fresh subprocess …", end=" ", flush=True)
            results[m] = run_child(m, data, args.repeats, trace, args.timeout)
            print(f"done in {results[m].get('child_wall_s', float('nan')):.0f} s", flush=True)
    duration_s, n_samples = session["duration_s"], session["n_samples"]

    print(f"\nsession: {duration_s / 60:.1f} min, {n_samples} samples at {RATE_HZ:g} Hz")
    g = results["genulab"]
    if "failed" in g:
        print(f"  genulab  FAILED: {g['failed']}")
    else:
        ts = ", ".join(f"{t:.2f}" for t in g["times_s"])
        print(f"  genulab  cold first call ({COLD_S:g} s of data, fresh process, numba JIT/cache): {g['cold_s']:.2f} s")
        print(f"  genulab  analyze: best {min(g['times_s']):.2f} s of {len(g['times_s'])} ({ts} s)  "
              f"= {min(g['times_s']) / duration_s * 60:.2f} s per minute of data")
        print(f"  genulab  {_mem_line(g)}")
        if g["finite_fraction"] < 1.0:
            print(f"  genulab  {100 * (1 - g['finite_fraction']):.1f}% NaN flexion")
        for w in g.get("warnings", []):
            print(f"  genulab  warning: {w}")
    p = results.get("peer")
    if p is not None:
        if "failed" in p:
            print(f"  peer     FAILED: {p['failed']}")
        else:
            steps = ", ".join(f"{k} {v:.1f}" for k, v in p["step_timings_s"].items() if k != "total")
            ts = ", ".join(f"{t:.2f}" for t in p["times_s"])
            print(f"  peer     peer_knee_angles: best {min(p['times_s']):.2f} s of {len(p['times_s'])} ({ts} s; "
                  f"steps of the last run: {steps} s)")
            print(f"  peer     {_mem_line(p)}")
            if p.get("failed_step"):
                print(f"  peer     failed step {p['failed_step']}: {p['error']} (NaN angles; time still reported)")
    if p is not None and "failed" not in p and "failed" not in g:
        ratio = min(g["times_s"]) / min(p["times_s"])
        verdict = "target met" if ratio <= RATIO_TARGET else "TARGET MISSED"
        print(f"\ntime ratio genulab / peer = {ratio:.3f}  (target ≤ {RATIO_TARGET:g}: {verdict})")
        print(f"peak RSS genulab / peer = {g['peak_rss_mib']:.0f} / {p['peak_rss_mib']:.0f} MiB (whole child process); "
              f"needed by the timed runs above the warm process {_method_mib(g):.0f} / {_method_mib(p):.0f} MiB")
        results["ratio"] = ratio

    if args.json_path:
        doc = {"duration_s": duration_s, "n_samples": n_samples, "simulate_s": session["simulate_s"],
               "rate_hz": RATE_HZ, "seed": SEED,
               "cpu_count": os.cpu_count(), "load_average": os.getloadavg(), **results}
        Path(args.json_path).write_text(json.dumps(doc, indent=1))
        print(f"figures written to {args.json_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
