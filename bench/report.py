"""Report bench: time to make the PDF knee kinematics report of a 1-minute session (target < 3 s).

For each task (lunge, walking) a 60 s session is simulated at 120 Hz (MTw noise, seed 1), analysed and its
repetitions/strides found exactly as `genulab report` does (backend/report/cli.py: build_file_report; the
analysis time is printed but is not part of the report).  Then the report itself — figures (matplotlib SVG),
template (Jinja2) and PDF (WeasyPrint) — is made ``--repeats`` times:

* *cold*: the first report in this process (imports of matplotlib/WeasyPrint, font loading included) —
  what the first report after `genulab serve` starts costs;
* *warm*: the following ones (best and median) — every later report of a running service.

The split into figures, template and PDF is printed for the warm runs, and the CPU time of the process
(on a machine shared with other work the wall time includes waiting for a core; the load average is printed).  Figures only; nothing is asserted.

Run: ``python bench/report.py`` (about 30 s on 2 cores), ``--repeats 5``, ``--out DIR`` to keep the PDFs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TARGET_S = 3.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="session length, s (default 60)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", help="folder to keep the PDFs in")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="genulab-report-bench-") as tmp:
        out_dir = Path(args.out) if args.out else Path(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        run(args, out_dir)
        print(f"\nPDFs in {out_dir}" if args.out else "\n(PDFs not kept; --out DIR keeps them)")


def run(args, out_dir: Path) -> None:
    from backend.formats.open_csv import write_session_csv
    from backend.report.cli import build_file_report
    from estimator.simulate import simulate

    print(f"report bench: {args.duration:.0f} s sessions at 120 Hz, {args.repeats} reports each; target < {TARGET_S:.0f} s")
    load = os.getloadavg()[0]
    print(f"load average {load:.1f} on {os.cpu_count()} cores" + ("  (a shared machine: the wall times include waiting "
                                                                  "for a core; CPU time is printed too)" if load > 1.5 else ""))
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
        for k in range(args.repeats):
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
