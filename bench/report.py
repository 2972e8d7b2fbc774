"""Report bench: time to make the PDF knee kinematics report of a 1-minute session (target < 3 s).

For each task (lunge, walking) a 60 s session is simulated at 120 Hz (MTw noise, seed 1), analysed and its
repetitions/strides found exactly as `genulab report` does (backend/report/cli.py: build_file_report; the
analysis time is printed but is not part of the report).  Then the report itself — figures (matplotlib SVG),
template (Jinja2) and PDF (WeasyPrint) — is made ``--repeats`` times:

* *cold*: the first report in this process (imports of matplotlib/WeasyPrint, font loading included) —
  what the first report after `genulab serve` starts costs;
* *warm*: the following ones (best and median) — every later report of a running service.

The split into figures, template and PDF is printed for the warm runs, and the CPU time of the process
(on a machine shared with other work the wall time includes waiting for a core; the load average is printed).
Figures only; nothing is asserted.

Run: ``python bench/report.py`` (about 30 s on 2 cores), ``--repeats 5``, ``--out DIR`` to keep the PDFs.

*Long recording* (issue 15.6: a 1.85 h walk's report took 106 s and 2.7 GB): ``--long-hours 2`` simulates a
walk of that length at 100 Hz (``estimator.simulate``, MTw noise), analyses it and finds its strides as
`genulab report` does (printed, not part of the report), times the cycles view that the service makes for
every report request (``cycles_view``), then makes the report in a fresh process — so that its peak RSS is
the report's, not the analysis' — once cold and ``--repeats``-1 times warm, printing per report the time,
the process' peak RSS and its RSS after the report once memory is given back
(``backend.memory.release_memory``, as the service does after each report).  Targets: ≤ 5 s and
≤ 400 MB.  Only the long recording: ``--long-hours 2 --skip-short``.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TARGET_S = 3.0
LONG_TARGET_S, LONG_TARGET_MB = 5.0, 400.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="session length, s (default 60)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", help="folder to keep the PDFs in")
    ap.add_argument("--long-hours", type=float, default=0.0,
                    help="also a walk of this many hours at 100 Hz (e.g. 2): time and peak RSS of its report")
    ap.add_argument("--skip-short", action="store_true", help="only the long recording")
    ap.add_argument("--render-child", metavar="INPUT.pickle", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.render_child:
        render_child(Path(args.render_child), args.repeats, Path(args.out) if args.out else None)
        return
    with tempfile.TemporaryDirectory(prefix="genulab-report-bench-") as tmp:
        out_dir = Path(args.out) if args.out else Path(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        if not args.skip_short:
            run(args, out_dir)
        if args.long_hours > 0:
            run_long(args, out_dir, Path(tmp))
        print(f"\nPDFs in {out_dir}" if args.out else "\n(PDFs not kept; --out DIR keeps them)")


def _status_mb(field: str) -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _rss_mb() -> float:
    return _status_mb("VmRSS")


def _peak_mb() -> float:
    """This process' peak RSS.  VmHWM, not getrusage's ru_maxrss: Linux carries ru_maxrss across exec, so a
    child forked from the bench (1+ GB after the analysis) would report the parent's size."""
    peak = _status_mb("VmHWM")
    return peak if peak == peak else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def write_long_walk(hours: float, path: Path) -> int:
    """A walk of ``hours`` at 100 Hz (``estimator.simulate``, MTw noise, seed 3) written as an open CSV to
    ``path``; returns its samples.  simulate() makes at most 1 h: a longer walk is that hour repeated (time
    running on).  Also used by bench/long_recording.py."""
    import numpy as np

    from backend.formats.open_csv import write_session_csv
    from estimator.recording import Recording
    from estimator.simulate import simulate

    parts = max(1, int(np.ceil(hours)))
    rec = simulate("gait", side="right", noise="mtw", seed=3, rate_hz=100.0,
                   duration_s=hours * 3600.0 / parts).recording
    if parts > 1:
        n, dt = rec.n_samples, 1.0 / rec.rate_hz
        rec = Recording(time_s=np.concatenate([rec.time_s + k * n * dt for k in range(parts)]),
                        **{f: np.concatenate([getattr(rec, f)] * parts)
                           for f in ("thigh_acc", "thigh_gyr", "shank_acc", "shank_gyr")})
    write_session_csv(path, rec)
    return rec.n_samples


def run_long(args, out_dir: Path, tmp: Path) -> None:
    from backend.report.cli import build_file_report
    from backend.services import cycles as cycles_module

    hours = args.long_hours
    print(f"\nlong recording: a {hours:g} h walk at 100 Hz; targets ≤ {LONG_TARGET_S:.0f} s and "
          f"≤ {LONG_TARGET_MB:.0f} MB per report")
    t0 = time.perf_counter()
    path = tmp / "long-walk.csv"
    write_long_walk(hours, path)
    t_sim = time.perf_counter() - t0
    timed = []
    real_view = cycles_module.cycles_view

    def timed_view(*a, **kw):            # the view the service makes on every report request
        s = time.perf_counter()
        out = real_view(*a, **kw)
        timed.append(time.perf_counter() - s)
        return out

    cycles_module.cycles_view = timed_view
    try:
        t0 = time.perf_counter()
        inp, view = build_file_report(path, side="right", task="gait", clinic="Bench Clinic",
                                      patient="Bench Patient", pseudonym="P-BENCH", note="Bench note.")
        t_analysis = time.perf_counter() - t0
    finally:
        cycles_module.cycles_view = real_view
    size_mb = path.stat().st_size / 1e6
    print(f"  {inp.n_samples} samples ({size_mb:.0f} MB CSV), {len(view['rows'])} strides; simulated in "
          f"{t_sim:.1f} s, analysed in {t_analysis:.1f} s (not part of the report)")
    print(f"  cycles view (the service makes it per report request)  {timed[-1]:6.2f} s")
    pickled = tmp / "long-input.pickle"
    with open(pickled, "wb") as fh:
        pickle.dump(inp, fh, protocol=pickle.HIGHEST_PROTOCOL)
    del inp, view
    cmd = [sys.executable, str(Path(__file__).resolve()), "--render-child", str(pickled),
           "--repeats", str(max(2, args.repeats))]
    if args.out:
        cmd += ["--out", str(out_dir)]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1])
    if res.returncode != 0:
        print(res.stdout + res.stderr)
        return
    r = json.loads(res.stdout.strip().splitlines()[-1])
    print(f"  report process: {r['rss_before_mb']:.0f} MB before the first report: "
          + (f"{r['imports_mb']:.0f} MB the imports, then " if "imports_mb" in r else "")
          + f"the input loaded ({r['input_mb']:.0f} MB of angles, and the cycles view)")
    for k, rep in enumerate(r["reports"]):
        label = "cold" if k == 0 else "warm"
        print(f"  report {k + 1} ({label}): {rep['s']:6.2f} s (CPU {rep['cpu_s']:.2f} s), {rep['pages']} pages, "
              f"{rep['kb']:.0f} kB; peak RSS {rep['peak_mb']:.0f} MB (+{rep['peak_mb'] - r['rss_before_mb']:.0f} "
              f"over before); RSS after, memory given back {rep['rss_after_mb']:.0f} MB")
    warm = [rep["s"] for rep in r["reports"][1:]]
    peak = max(rep["peak_mb"] for rep in r["reports"])
    median = statistics.median(warm)
    print(f"  warm median {median:.2f} s — {'within' if median <= LONG_TARGET_S else 'OVER'} "
          f"{LONG_TARGET_S:.0f} s; peak RSS {peak:.0f} MB — {'within' if peak <= LONG_TARGET_MB else 'OVER'} "
          f"{LONG_TARGET_MB:.0f} MB (the whole process, imports included)")
    print(f"  load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


def render_child(pickled: Path, repeats: int, out_dir: Path | None) -> None:
    """In a fresh process: load the input, make the report ``repeats`` times; one JSON line of figures."""
    import matplotlib  # noqa: F401  (imported before the baseline, as in a running service)
    import weasyprint  # noqa: F401
    from pypdf import PdfReader

    from backend.report import render

    imports_mb = _rss_mb()
    with open(pickled, "rb") as fh:
        inp = pickle.load(fh)
    try:
        from backend.memory import release_memory as release
    except ImportError:                                    # before it moved there
        release = getattr(render, "release_memory", None)  # absent before issue 15.6
    input_mb = sum(v.nbytes for v in inp.angles.values()) / 2**20
    out = {"imports_mb": imports_mb, "rss_before_mb": _rss_mb(), "input_mb": input_mb, "reports": []}
    for _ in range(repeats):
        cpu0, t0 = time.process_time(), time.perf_counter()
        pdf = render.render_report(inp)
        s, cpu = time.perf_counter() - t0, time.process_time() - cpu0
        if release is not None:
            release()
        if out_dir is not None:
            (out_dir / "long-walk.pdf").write_bytes(pdf)
        import io

        pages = len(PdfReader(io.BytesIO(pdf)).pages)
        out["reports"].append({"s": s, "cpu_s": cpu, "pages": pages, "kb": len(pdf) / 1024,
                               "peak_mb": _peak_mb(), "rss_after_mb": _rss_mb()})
        del pdf
    print(json.dumps(out))


def run(args, out_dir: Path) -> None:
    from backend.formats.open_csv import write_session_csv
    from backend.report.cli import build_file_report
    from estimator.simulate import simulate

    print(f"report bench: {args.duration:.0f} s sessions at 120 Hz, {args.repeats} reports each; "
          f"target < {TARGET_S:.0f} s")
    load = os.getloadavg()[0]
    shared = "  (a shared machine: the wall times include waiting for a core; CPU time is printed too)"
    print(f"load average {load:.1f} on {os.cpu_count()} cores" + (shared if load > 1.5 else ""))
    first = True
    for task, sim_task in (("lunge", "lunge"), ("gait", "gait")):
        sim = simulate(sim_task, side="right", noise="mtw", seed=1, duration_s=args.duration)
        path = out_dir / f"{task}.csv"
        write_session_csv(path, sim.recording)
        t0 = time.perf_counter()
        inp, view = build_file_report(path, side="right", task=task, clinic="Bench Clinic", patient="Bench Patient",
                                      pseudonym="P-BENCH", note="Bench note.")
        t_analysis = time.perf_counter() - t0
        times, cpu, parts = [], [], []
        for _ in range(args.repeats):
            from backend.report import render

            cpu0 = time.process_time()
            a = time.perf_counter()
            ctx = render.build_context(inp)
            b = time.perf_counter()
            html = render._environment().get_template("report.html.j2").render(**ctx)
            c = time.perf_counter()
            pdf = render.render_pdf(html)
            d = time.perf_counter()
            cpu.append(time.process_time() - cpu0)
            times.append(d - a)
            parts.append((b - a, c - b, d - c))
        (out_dir / f"{task}.pdf").write_bytes(pdf)
        from pypdf import PdfReader

        pages = len(PdfReader(str(out_dir / f"{task}.pdf")).pages)
        warm = times[1:] if len(times) > 1 else times
        warm_parts = parts[1:] if len(parts) > 1 else parts
        label = "cold (first report in the process)" if first else "first of this task"
        print(f"\n{task}: {sim.recording.n_samples} samples, {len(view['rows'])} {view['kind'] or 'cycle'}s, "
              f"{pages} pages, {len(pdf) / 1024:.0f} kB")
        print(f"  analysis (not part of the report)  {t_analysis:6.2f} s")
        print(f"  report, {label:<33} {times[0]:6.2f} s")
        print(f"  report, warm best / median          {min(warm):6.2f} s / {statistics.median(warm):.2f} s"
              f"   {'within' if statistics.median(warm) < TARGET_S else 'OVER'} the {TARGET_S:.0f} s target")
        warm_cpu = cpu[1:] if len(cpu) > 1 else cpu
        print(f"  report, warm CPU time (median)      {statistics.median(warm_cpu):6.2f} s")
        f, t, p = (statistics.median(x[i] for x in warm_parts) for i in range(3))
        print(f"    of which figures {f:.2f} s, template {t:.3f} s, PDF {p:.2f} s")
        first = False


if __name__ == "__main__":
    main()
