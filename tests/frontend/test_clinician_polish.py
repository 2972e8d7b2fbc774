"""What a physiotherapist meets on the pages, in the real browser (issue 14): hidden means hidden (11), the
band's width as numbers beside each plot (9), the strides' legend with the summary first and the strides
thin and grey (13), sessions told apart in the list (14), the one-click sensor swap (1c), and no developer
words — repository paths, server paths, the estimator's stage ids — on any page or in the PDF (12)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from tests.backend.report.pdfcheck import pages_text
from tests.frontend.helpers import login, lunge_file, open_session, wait_page

IMT = Path(__file__).resolve().parents[1] / "data" / "xsens" / "imt-knee-tracking2"
# a repository or server path, or a stage id as the estimator stores it (estimator/analysis.py `report(...)`)
DEVELOPER_WORDS = re.compile(r"\.py\b|\.md\b|/tmp/|staged-|smoother pass|\bconditioning\b|\bparse\b|joint axis\b")


def _analysed_lunge(service, tmp_path, name="Polish Patient", **kw) -> tuple[int, int]:
    api = service.api("a")
    pid = api.create_patient(name, date_of_birth="1961-07-02")
    _, path = lunge_file(tmp_path, seed=11, **kw)
    sid = api.upload(pid, [("lunge.csv", path.read_bytes())], side="right", task="lunge").json()["id"]
    assert api.wait_analysed(sid)["status"] == "done"
    return pid, sid


def test_hidden_elements_are_not_visible(service, watched_page, tmp_path):
    page, watch = watched_page
    page.goto(service.base_url + "/#/login")
    wait_page(page, "login")
    nav = page.locator("nav").first
    assert nav.get_attribute("hidden") is not None and not nav.is_visible()      # no navigation before login
    login(page, service.base_url, *service.users["a"][:2])
    _, sid = _analysed_lunge(service, tmp_path, "Hidden Patient")
    open_session(page, service.base_url, sid)
    page.wait_for_selector("#alignment-remove", state="attached")
    remove = page.locator("#alignment-remove")
    # a session without a photo alignment: "Back to the default calibration" is marked hidden and not shown
    assert remove.get_attribute("hidden") is not None and not remove.is_visible()
    assert not watch.page_errors and not watch.console_errors, (watch.page_errors, watch.console_errors)


def test_band_width_numbers_and_the_strides_legend(service, watched_page, tmp_path):
    page, watch = watched_page
    login(page, service.base_url, *service.users["a"][:2])
    _, sid = _analysed_lunge(service, tmp_path, "Band Patient")
    open_session(page, service.base_url, sid)
    api = service.api("a")
    angles = api.get(f"/api/sessions/{sid}/angles").json()
    for angle in ("flexion", "varus", "internal_rotation"):
        text = page.inner_text(f"#band-width-{angle}")
        sd = 2 * np.asarray(angles[f"{angle}_sd_deg"], float)
        m = re.search(r"median ±([\d.]+)°, widest ±([\d.]+)°", text)
        assert m and "±2 SD of the estimate" in text, text
        assert abs(float(m.group(1)) - np.median(sd)) <= 0.051 and abs(float(m.group(2)) - sd.max()) <= 0.051, \
            (text, np.median(sd), sd.max())
    # the lunge's flexion plot has readable ticks, not just 0 and 50
    ticks = page.eval_on_selector_all("#plot-flexion .ytick text", "ts => ts.map(t => t.textContent)")
    assert len(ticks) >= 5, ticks

    # the legend: the summary first (mean ± 1 SD between repetitions, then the mean), then thin grey lines
    legend = page.eval_on_selector_all("#cycles-plot .legend .traces .legendtext", "ts => ts.map(t => t.textContent)")
    assert legend[:2] == ["mean ± 1 SD between repetitions", "mean"], legend
    assert all(x.startswith("rep. ") for x in legend[2:]) and len(legend) >= 7, legend
    full = page.evaluate("""() => document.getElementById('cycles-plot')._fullData.map(t => ({
        name: t.name, color: t.line && t.line.color, width: t.line && t.line.width}))""")
    reps = [t for t in full if t["name"].startswith("rep. ")]
    assert reps and all(t["color"] == "#9aa1ad" and t["width"] == 1 for t in reps), reps
    mean = next(t for t in full if t["name"] == "mean")
    assert mean["width"] == 3 and mean["color"] != "#9aa1ad"
    assert page.locator("#cycles-plot .xtitle").text_content() == "% of repetition"
    # the mouse over one repetition's curve draws it dark and wider (tried along the curve: where two
    # curves cross, plotly may pick the other)
    page.locator("#cycles-plot").scroll_into_view_if_needed()
    points = page.evaluate("""() => { const el = document.getElementById('cycles-plot'), L = el._fullLayout;
        const box = el.querySelector('.nsewdrag').getBoundingClientRect();
        const k = el._fullData.findIndex(t => t.name.startsWith('rep. '));
        const t = el._fullData[k];
        return t.x.map((x, i) => [box.left + L.xaxis.l2p(x), box.top + L.yaxis.l2p(t.y[i])]); }""")
    for px, py in points[10:90:4]:
        page.mouse.move(px, py)
        if page.locator("#cycles-plot .trace.cycle-lit").count():
            break
    page.wait_for_selector("#cycles-plot .trace.cycle-lit path.js-line", timeout=5_000)
    lit = page.locator("#cycles-plot .trace.cycle-lit path.js-line").first
    assert lit.evaluate("p => getComputedStyle(p).strokeWidth") == "2.5px"
    assert page.locator("#cycles-plot .trace.cycle-lit").count() == 1
    assert not watch.page_errors and not watch.console_errors, (watch.page_errors, watch.console_errors)


def test_session_rows_tell_sessions_apart(service, watched_page, tmp_path):
    page, watch = watched_page
    login(page, service.base_url, *service.users["a"][:2])
    pid, sid = _analysed_lunge(service, tmp_path, "List Patient")
    page.goto(f"{service.base_url}/#/patients/{pid}")
    wait_page(page, "patient")
    row = page.locator(f'#session-table tbody tr[data-session-id="{sid}"]').inner_text()
    assert "Open CSV session" in row and "lunge.csv" in row and "(uploaded)" in row, row
    warnings = len(service.api("a").get(f"/api/sessions/{sid}").json()["warnings"])
    assert (f"{warnings} warning" in row) if warnings else ("none" in row), row
    assert not watch.page_errors and not watch.console_errors


def test_swapped_sensors_are_swapped_back_with_one_click(service, watched_page):
    page, watch = watched_page
    api = service.api("a")
    pid = api.create_patient("Swapped DOT")
    files = [(n, (IMT / n).read_bytes()) for n in ("tibia.csv", "femur.csv")]
    sid = api.upload(pid, files, side="left", task="other", thigh_id="Tibia", shank_id="Femur").json()["id"]
    first = api.wait_analysed(sid)
    assert "not_a_knee" in [w["code"] for w in first["warnings"]], first["warnings"]
    login(page, service.base_url, *service.users["a"][:2])
    page.goto(f"{service.base_url}/#/sessions/{sid}")
    wait_page(page, "session", timeout=60_000)
    assert "thigh Tibia" in page.inner_text("#session-meta")
    # every warning's detail reads as a sentence (the estimator writes some as clauses: "the two sensors …")
    details = page.eval_on_selector_all("#session-warnings li[data-code] div.small", "ds => ds.map(d => d.innerText)")
    assert details and all(not d[:1].isalpha() or d[:1].isupper() for d in details), details
    # recorded: the DOT file's StartTime, not the upload
    assert page.inner_text("#session-meta").split("\n")[0].startswith("Recorded")
    assert "Dec 2024" in page.inner_text("#session-recorded")          # StartTime 2024-12-09 16:33 UTC
    page.click("#swap-sensors-button")
    page.wait_for_function("() => (document.getElementById('session-meta') || {}).innerText?.includes('thigh Femur')"
                           " && document.body.dataset.ready === '1'", timeout=180_000)
    page.wait_for_function(f"() => fetch('/api/sessions/{sid}').then(r => r.json()).then(s => s.status === 'done')",
                           timeout=180_000)
    page.reload()
    wait_page(page, "session", timeout=60_000)
    codes = page.eval_on_selector_all("#session-warnings li[data-code]", "ls => ls.map(l => l.dataset.code)")
    assert "not_a_knee" not in codes and page.locator("#swap-sensors-button").count() == 0, codes
    assert not watch.page_errors and not watch.console_errors, (watch.page_errors, watch.console_errors)


def test_no_developer_words_on_any_page_or_in_the_pdf(service, watched_page, tmp_path):
    page, watch = watched_page
    page.goto(service.base_url + "/#/login")
    wait_page(page, "login")
    seen = {"login": page.inner_text("body")}
    login(page, service.base_url, *service.users["a"][:2])
    # a session with a filled gap and trimmed ends: the readers' own remarks are shown too
    api = service.api("a")
    pid = api.create_patient("Words Patient", date_of_birth="1961-07-02")
    dot = Path(__file__).resolve().parents[1] / "data" / "xsens" / "xsens-dot"
    files = [(p.name, p.read_bytes()) for p in sorted(dot.glob("*.csv"))]
    r = api.upload(pid, files, side="left", task="gait", thigh_id="zdt", shank_id="ZXT")
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert api.wait_analysed(sid)["status"] == "done"
    page.goto(f"{service.base_url}/#/patients")
    wait_page(page, "patients")
    seen["patients"] = page.inner_text("body")
    page.goto(f"{service.base_url}/#/patients/{pid}")
    wait_page(page, "patient")
    seen["patient"] = page.inner_text("body")
    page.goto(f"{service.base_url}/#/patients/{pid}/upload")
    wait_page(page, "upload")
    seen["upload"] = page.inner_text("body")
    page.goto(f"{service.base_url}/#/sessions/{sid}")
    wait_page(page, "session", timeout=60_000)
    page.evaluate("() => document.querySelectorAll('details').forEach(d => { d.open = true; })")
    seen["session"] = page.inner_text("body")
    assert "filled in" in seen["session"], "the DOT pair's filled samples should be said"
    pdf = page.request.get(f"{service.base_url}/api/sessions/{sid}/report.pdf")
    assert pdf.status == 200
    seen["pdf"] = " ".join(pages_text(pdf.body()))
    for where, text in seen.items():
        found = sorted({m.group(0) for m in DEVELOPER_WORDS.finditer(text)})
        assert not found, f"{where}: {found} in …{text[max(0, text.find(found[0]) - 120):text.find(found[0]) + 80]}…"
    for where in ("session", "pdf"):
        for zero in re.finditer(r"[-−]0\.0+(?!\d*[1-9])\b", seen[where]):
            context = seen[where][max(0, zero.start() - 80):zero.end() + 20]
            raise AssertionError(f"{where}: a negative zero in …{context}…")
    assert not watch.page_errors and not watch.console_errors, (watch.page_errors, watch.console_errors)
