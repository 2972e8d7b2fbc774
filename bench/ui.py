"""UI timing bench: from clicking the dashboard's upload button to the three angle plots drawn, 1-minute session.

Starts a real `genulab serve` (SQLite, embedded worker, no demo) on 127.0.0.1 in a temporary data dir, creates
a user and a patient, logs in through the browser's login form (Debian's headless Chromium, the same binary and
flags as tests/frontend/), then ``--runs`` times (default 3): opens the patient's upload page, puts a simulated
1-minute right-knee lunge (``simulate("lunge", duration_s=60, seed=900 + run)``, MTw noise, open CSV) in the
file input, clicks ``#upload-submit`` and waits until ``div#plot-flexion``, ``div#plot-varus`` and
``div#plot-rotation`` have their three traces drawn (plotly's SVG trace layer present).  Times are taken inside
the page (``performance.now()``, sampled every animation frame), so Playwright's round trips are not in them.

Printed per run: total (click → plots drawn), and its parts: click → upload sent (``#upload-progress`` at 100:
the request body is sent, or the 201 has come), click → ``#/sessions/{id}`` (upload + analysis + the page's
status polling) and navigation → plots drawn (the session page's fetches and plotly).  Then the median total;
target < 3 s.  Figures only, nothing is asserted.  The first run includes a cold start of the analysis
(numba's cache load in the worker); it is reported like the others — a clinician's first upload after a
restart sees it too.

Run: ``python bench/ui.py`` (about 20 s), ``--runs 5``, ``--keep`` to leave the data dir for inspection.
Needs ``apt-get install -y chromium`` (or ``GENULAB_CHROMIUM``) and the dev extra (playwright).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.frontend.helpers import (  # noqa: E402
    CHROMIUM_ARGS,
    PLOTS,
    VIEWPORT,
    PageWatch,
    chromium_executable,
    login,
    lunge_file,
    start_service,
    wait_page,
)

TARGET_S = 3.0
DURATION_S = 60.0

WATCH_JS = """ids => new Promise(resolve => {
  const t0 = performance.now();
  let tNav = null, tUp = null;
  const drawn = () => ids.every(id => {
    const el = document.getElementById(id);
    return el && Array.isArray(el.data) && el.data.length >= 3 && el.data[2].y && el.data[2].y.length > 0
        && el._fullData && el.querySelector('.main-svg .scatterlayer .trace');
  });
  const tick = () => {
    const now = performance.now();
    const up = document.getElementById('upload-progress');
    if (tUp === null && up && up.value >= 100) tUp = now;
    if (tNav === null && /^#\\/sessions\\/\\d+$/.test(location.hash)) tNav = now;
    if (tNav !== null && document.body.dataset.page === 'session' && drawn()) {
      resolve({total: now - t0, upload: tUp === null ? null : tUp - t0, to_session: tNav - t0, plots: now - tNav,
               hash: location.hash});
      return;
    }
    const err = document.getElementById('upload-error');
    if (err && !err.hidden && err.textContent.trim()) { resolve({error: err.textContent.trim()}); return; }
    requestAnimationFrame(tick);
  };
  document.getElementById('upload-submit').click();
  requestAnimationFrame(tick);
})"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--keep", action="store_true", help="keep the temporary data dir")
    args = ap.parse_args(argv)

    chromium = chromium_executable()
    if chromium is None:
        print("no system Chromium (apt-get install -y chromium, or GENULAB_CHROMIUM): skipping")
        return 0
    if not (ROOT / "frontend" / "index.html").exists():
        print("frontend/index.html not found: the dashboard is not there, skipping")
        return 0
    from playwright.sync_api import sync_playwright

    tmp = Path(tempfile.mkdtemp(prefix="genulab-bench-ui-"))
    files = []
    for run in range(args.runs):
        _, path = lunge_file(tmp, seed=900 + run, name=f"lunge-60s-{run + 1}.csv", duration_s=DURATION_S)
        files.append(path)
    print(f"session: simulated right lunge, {DURATION_S:g} s at 120 Hz, "
          f"{files[0].stat().st_size / 1e6:.1f} MB open CSV; chromium {chromium}")
    try:
        load = os.getloadavg()
        print(f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (2-core machine, shared)")
    except OSError:
        pass

    t = time.perf_counter()
    svc = start_service(tmp / "service")
    print(f"server up in {time.perf_counter() - t:.1f} s at {svc.base_url}")
    results, failure = [], None
    try:
        pid = svc.api("a").create_patient("Bench Patient")
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_context(viewport=VIEWPORT).new_page()
            PageWatch().attach(page)        # a failure then names the page's uncaught errors
            page.set_default_timeout(300_000)
            login(page, svc.base_url, *svc.users["a"][:2])
            for run, path in enumerate(files, 1):
                page.goto(f"{svc.base_url}/#/patients/{pid}/upload")
                wait_page(page, "upload")
                page.set_input_files("input#upload-files", str(path))
                page.select_option("select#upload-side", "right")
                page.select_option("select#upload-task", "lunge")
                r = page.evaluate(WATCH_JS, list(PLOTS))
                if "error" in r:
                    print(f"run {run}: the upload failed: {r['error']}")
                    continue
                results.append(r["total"] / 1000)
                upload = "?" if r["upload"] is None else f"{r['upload'] / 1000:.2f} s"
                print(f"run {run}: {r['total'] / 1000:6.2f} s  click → plots drawn   (upload sent: {upload}; "
                      f"click → {r['hash']}: {r['to_session'] / 1000:.2f} s; then plots: {r['plots'] / 1000:.2f} s)")
            browser.close()
    except AssertionError as exc:          # the dashboard did not get there (wait_page names what it showed)
        failure = str(exc)
    finally:
        svc.stop()
        if args.keep:
            print(f"data kept in {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    if failure:
        print(f"the bench could not drive the dashboard: {failure}")
        return 1
    if results:
        med = statistics.median(results)
        verdict = "met" if med < TARGET_S else "MISSED"
        print(f"median of {len(results)}: {med:.2f} s (target < {TARGET_S:g} s: {verdict})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
