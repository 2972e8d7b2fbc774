"""Acceptance of the browser dashboard (issue 5): a real headless Chromium against a real `genulab serve` on
127.0.0.1, driven through the DOM contract (element ids and ``body[data-page][data-ready]``).

What is checked against what: plotted traces against the API's angles (the same numbers, or the documented
decimation of ``frontend/js/plots.js``'s ``MAX_POINTS``), the repetition table against the simulation's truth
(peak flexion within 2°) and the API, exclusions against the API after a reload, other clinics' data against
leaks.  Screenshots of the session page and of the repetition view are written to the artefacts directory
(``$GENULAB_ARTIFACTS_DIR`` or tests/frontend/artifacts/)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from playwright.sync_api import expect

from tests.frontend.helpers import (
    PLOT_DATA_JS,
    PLOTS,
    PLOTS_DRAWN_JS,
    login,
    lunge_file,
    start_service,
    truth_peaks,
    wait_page,
)

expect.set_options(timeout=30_000)

NUMBER = re.compile(r"[−-]?\d+(?:\.\d+)?")
ANALYSIS_TIMEOUT_MS = 240_000          # upload + analysis of a 5-repetition lunge on a shared 2-core machine


def _number(text: str) -> float:
    m = NUMBER.search(text)
    assert m, f"no number in {text!r}"
    return float(m.group(0).replace("−", "-"))


def _one_decimal(text: str) -> float:
    m = NUMBER.search(text)
    assert m and re.fullmatch(r"[−-]?\d+\.\d", m.group(0)), f"expected degrees with one decimal, got {text!r}"
    return _number(text)


def _decimated_indices(n: int, max_points: int) -> np.ndarray:
    """The dashboard's documented decimation (plots.js): every ceil(n / MAX_POINTS)-th sample and the last."""
    if n <= max_points:
        return np.arange(n)
    step = -(-n // max_points)
    idx = np.arange(n)
    return idx[(idx % step == 0) | (idx == n - 1)]


def _max_points(page) -> int | None:
    """The dashboard's documented decimation limit (``MAX_POINTS`` exported by /js/plots.js), or None."""
    return page.evaluate("() => import('/js/plots.js').then(m => m.MAX_POINTS ?? null).catch(() => null)")


def assert_angle_plots(page, angles: dict) -> int:
    """The three angle plots against the API's full angles: trace 0/1 = angle ∓ 2 sd (trace 1 filled "tonexty"),
    trace 2 = the angle, at every sample or at the documented decimation.  Returns the points plotted."""
    n = len(angles["time_s"])
    max_points = _max_points(page)
    idx = _decimated_indices(n, max_points) if max_points else np.arange(n)
    for div, angle in PLOTS.items():
        plot = page.evaluate(PLOT_DATA_JS, div)
        assert plot["exists"] and plot["drawn"] and plot["traces"], f"div#{div} is missing or not drawn: {plot}"
        assert plot["width"] > 300 and plot["height"] > 150, (div, plot["width"], plot["height"])
        assert len(plot["traces"]) >= 3, f"div#{div}: {len(plot['traces'])} traces, expected band low, high, angle"
        lo, hi, line = plot["traces"][:3]
        assert (lo["name"], hi["name"]) == ("−2 sd", "+2 sd"), (div, lo["name"], hi["name"])
        assert hi["fill"] == "tonexty" and lo["fill"] in (None, "none"), (div, lo["fill"], hi["fill"])
        assert line["name"] and line["name"] not in ("−2 sd", "+2 sd") and line["fill"] in (None, "none")
        mean, sd, t = (np.asarray(angles[f"{angle}_deg"])[idx], np.asarray(angles[f"{angle}_sd_deg"])[idx],
                       np.asarray(angles["time_s"])[idx])
        assert len(line["y"]) == len(idx), (f"div#{div}: {len(line['y'])} points plotted for {n} samples "
                                            f"(expected {len(idx)}, MAX_POINTS={max_points})")
        for tr in (lo, hi, line):
            np.testing.assert_allclose(tr["x"], t, rtol=0, atol=1e-9, err_msg=f"div#{div} {tr['name']} x")
        np.testing.assert_allclose(line["y"], mean, rtol=0, atol=1e-9, err_msg=f"div#{div} angle")
        np.testing.assert_allclose(lo["y"], mean - 2 * sd, rtol=0, atol=1e-9, err_msg=f"div#{div} −2 sd")
        np.testing.assert_allclose(hi["y"], mean + 2 * sd, rtol=0, atol=1e-9, err_msg=f"div#{div} +2 sd")
        assert np.all(np.asarray(hi["y"]) - np.asarray(lo["y"]) > 0), f"div#{div}: the band has zero width"
    return len(idx)


def _peaks_in_table(page) -> dict[int, float]:
    rows = page.locator("table#cycles-table tbody tr[data-cycle]")
    return {int(rows.nth(i).get_attribute("data-cycle")): _one_decimal(rows.nth(i).locator("td.peak-flexion")
                                                                       .inner_text())
            for i in range(rows.count())}


def _foot(page, row_id: str) -> str:
    return page.locator(f"table#cycles-table tfoot tr#{row_id} td.peak-flexion").inner_text()


@pytest.fixture(scope="module")
def analysed(service, tmp_path_factory):
    """A patient of clinic A with one analysed 5-repetition lunge, uploaded over the API: (pid, sid, name)."""
    api = service.api("a")
    name = "Clara Private"
    pid = api.create_patient(name)
    _, path = lunge_file(tmp_path_factory.mktemp("analysed"), seed=41)
    r = api.upload(pid, [(path.name, path.read_bytes())], side="right", task="lunge")
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert api.wait_analysed(sid)["status"] == "done"
    return pid, sid, name


# ---- the main flow ---------------------------------------------------------------------------------------------

def test_login_upload_plots_repetitions_and_exclusion(service, watched_page, artifacts_dir, tmp_path):
    page, watch = watched_page
    email, password, _ = service.users["a"]
    sim, path = lunge_file(tmp_path, seed=31, name="lunge-right-31.csv")
    truth = truth_peaks(sim)
    assert len(truth) == 5
    api = service.api("a")

    # unauthenticated: any route shows the login page
    page.goto(service.base_url + "/#/patients")
    wait_page(page, "login")
    expect(page.locator("form#login-form")).to_be_visible()
    before_login = watch.mark()

    # log in through the form
    page.fill("#login-email", email)
    page.fill("#login-password", password)
    page.click("#login-submit")
    wait_page(page, "patients")
    after_login = watch.mark()
    expect(page.locator("#user-label")).to_contain_text(email)
    expect(page.locator("#logout-button")).to_be_visible()
    expect(page.locator("#nav-patients")).to_be_visible()

    # a new patient through the form: the dashboard opens it (or lists it)
    page.fill("#new-patient-name", "Ada Lunge")
    page.fill("#new-patient-external-id", "EXT-31")
    page.click("#new-patient-submit")
    page.wait_for_function("""() => (document.body.dataset.page === 'patient' && document.body.dataset.ready === '1')
        || [...document.querySelectorAll('table#patient-table tbody tr[data-patient-id]')]
             .some(tr => tr.innerText.includes('Ada Lunge'))""")
    stored = [p for p in api.get("/api/patients").json() if p["display_name"] == "Ada Lunge"]
    assert len(stored) == 1 and stored[0]["external_id"] == "EXT-31", stored
    pid = stored[0]["id"]
    if page.evaluate("document.body.dataset.page") != "patient":
        page.locator(f"table#patient-table tbody tr[data-patient-id='{pid}']").click()
    wait_page(page, "patient")
    assert page.evaluate("location.hash") == f"#/patients/{pid}"
    expect(page.locator("#patient-name")).to_contain_text("Ada Lunge")
    expect(page.locator("table#session-table tbody tr[data-session-id]")).to_have_count(0)

    # the upload page: the file input, side and task, then watch the analysis progress
    page.click("a#upload-link")
    wait_page(page, "upload")
    assert page.evaluate("location.hash") == f"#/patients/{pid}/upload"
    expect(page.locator("#drop-zone")).to_be_visible()
    page.set_input_files("input#upload-files", str(path))
    page.select_option("select#upload-side", "right")
    page.select_option("select#upload-task", "lunge")
    # record every value the analysis bar shows (a MutationObserver sees each change, even the last one
    # before the page navigates away)
    page.evaluate("""() => {
        window.__progress = [];
        const record = () => {
            const bar = document.getElementById('analysis-progress');
            const stage = document.getElementById('analysis-stage');
            if (!bar || document.body.dataset.page !== 'upload') return;
            const v = bar.value, s = stage ? stage.textContent.trim() : null, last = window.__progress.at(-1);
            if (!last || last.v !== v || last.s !== s) window.__progress.push({v, s, max: bar.max});
        };
        record();
        new MutationObserver(record).observe(document.body,
            {subtree: true, attributes: true, childList: true, characterData: true});
    }""")
    page.click("button#upload-submit")
    wait_page(page, "session", timeout=ANALYSIS_TIMEOUT_MS)
    progress = page.evaluate("window.__progress")
    (artifacts_dir / "analysis-progress.json").write_text(json.dumps(progress, indent=1))
    m = re.fullmatch(r"#/sessions/(\d+)", page.evaluate("location.hash"))
    assert m, page.evaluate("location.hash")
    sid = int(m.group(1))
    meta = api.get(f"/api/sessions/{sid}").json()
    assert meta["patient_id"] == pid and meta["status"] == "done", meta
    assert meta["side"] == "right" and meta["task"] == "lunge" and meta["n_samples"] == len(sim.recording.time_s)
    values = [p["v"] for p in progress]
    assert values, "progress#analysis-progress never appeared on the upload page after clicking upload"
    assert all(p["max"] == 100 for p in progress), progress
    assert all(0 <= v <= 100 for v in values) and values == sorted(values) and values[-1] == 100, \
        f"progress#analysis-progress should rise to 100 before the session opens, saw {progress}"

    # the session page: title, the three angle plots with their ±2 sd bands, the same numbers as the API
    expect(page.locator("#session-title")).not_to_be_empty()
    header = (page.locator("#session-title").inner_text() + " " + page.locator("#session-meta").inner_text()).lower()
    assert "lunge" in header and "right" in header, header
    page.wait_for_function(PLOTS_DRAWN_JS, arg=list(PLOTS))
    angles = api.get(f"/api/sessions/{sid}/angles").json()
    n = len(angles["time_s"])
    assert n == meta["n_samples"]
    assert_angle_plots(page, angles)
    flex = page.evaluate(PLOT_DATA_JS, "plot-flexion")["traces"][2]["y"]
    assert np.ptp(flex) > 30, "a lunge, not a flat line"
    # what the band contains: the estimator's one sentence, as the API serves it
    from estimator.uncertainty import BAND_MEANING
    assert angles["band_meaning"] == BAND_MEANING
    expect(page.locator("#band-meaning")).to_contain_text(BAND_MEANING)

    # the CSV download is the API's
    href = page.locator("a#download-csv").get_attribute("href")
    assert href and href.endswith(f"/api/sessions/{sid}/angles.csv"), href
    csv = page.request.get(service.base_url + href if href.startswith("/") else href)
    assert csv.status == 200 and csv.text().splitlines()[0].startswith("time_s,flexion_deg"), csv.status

    page.screenshot(path=str(artifacts_dir / "session.png"))
    page.screenshot(path=str(artifacts_dir / "session-full.png"), full_page=True)

    # the repetitions: 5 rows, peak flexion within 2° of the truth and equal to the API's (one decimal)
    expect(page.locator("section#cycles")).to_be_visible()
    rows = page.locator("table#cycles-table tbody tr[data-cycle]")
    expect(rows).to_have_count(5)
    view = api.get(f"/api/sessions/{sid}/cycles").json()
    peaks = _peaks_in_table(page)
    assert sorted(peaks) == [r["number"] for r in view["rows"]], (sorted(peaks), view["rows"])
    for (number, shown), true_peak, row in zip(sorted(peaks.items()), truth, view["rows"], strict=True):
        assert abs(shown - true_peak) <= 2.0, f"repetition {number}: shown {shown}°, truth {true_peak:.2f}°"
        assert abs(shown - row["peak_flexion_deg"]) <= 0.05 + 1e-9, (number, shown, row["peak_flexion_deg"])
    mean_before = _one_decimal(_foot(page, "cycles-mean"))
    assert abs(mean_before - view["mean"]["peak_flexion_deg"]) <= 0.05 + 1e-9, (mean_before, view["mean"])
    assert abs(_one_decimal(_foot(page, "cycles-sd")) - view["sd"]["peak_flexion_deg"]) <= 0.05 + 1e-9
    cycles_plot = page.evaluate(PLOT_DATA_JS, "cycles-plot")
    assert cycles_plot["drawn"], "div#cycles-plot is not drawn"
    normalised = [tr for tr in cycles_plot["traces"] if tr["y"] and len(tr["y"]) == len(view["curves"]["percent"])]
    assert len(normalised) >= 5 + 2, f"div#cycles-plot: {len(normalised)} traces over 0–100 %"
    assert any(tr["fill"] == "tonexty" for tr in cycles_plot["traces"]), "div#cycles-plot has no mean ± SD band"
    page.locator("section#cycles").scroll_into_view_if_needed()
    page.screenshot(path=str(artifacts_dir / "repetitions.png"))
    page.locator("section#cycles").screenshot(path=str(artifacts_dir / "repetitions-section.png"))

    # exclude the deepest repetition: the mean drops to that of the other four, and stays so after a reload
    deepest = max(peaks, key=peaks.get)
    toggle = page.locator(f"table#cycles-table tbody tr[data-cycle='{deepest}'] input.exclude-toggle")
    expect(toggle).not_to_be_checked()
    mean_text = _foot(page, "cycles-mean")
    toggle.check()
    mean_cell = page.locator("table#cycles-table tfoot tr#cycles-mean td.peak-flexion")
    expect(mean_cell).not_to_have_text(mean_text)
    mean_after = _one_decimal(mean_cell.inner_text())
    others = [v for k, v in peaks.items() if k != deepest]
    assert abs(mean_after - np.mean(others)) <= 0.1, (mean_after, others)
    assert mean_after < mean_before - 0.1, (mean_before, mean_after)
    assert api.get(f"/api/sessions/{sid}/cycles").json()["excluded"] == [deepest]
    page.locator("section#cycles").screenshot(path=str(artifacts_dir / "repetitions-excluded.png"))
    page.reload()
    wait_page(page, "session")
    expect(page.locator(f"table#cycles-table tbody tr[data-cycle='{deepest}'] input.exclude-toggle")).to_be_checked()
    for k in peaks:
        if k != deepest:
            expect(page.locator(f"table#cycles-table tbody tr[data-cycle='{k}'] input.exclude-toggle")) \
                .not_to_be_checked()
    assert _one_decimal(_foot(page, "cycles-mean")) == mean_after

    # the patient page lists the session, and its row opens it
    page.click("#nav-patients")
    wait_page(page, "patients")
    page.locator(f"table#patient-table tbody tr[data-patient-id='{pid}'] a").first.click()
    wait_page(page, "patient")
    row = page.locator(f"table#session-table tbody tr[data-session-id='{sid}']")
    expect(row).to_have_count(1)
    row.click()
    wait_page(page, "session")
    assert page.evaluate("location.hash") == f"#/sessions/{sid}"

    # no console errors at all, before login included ("who am I" asks /api/auth/session, which answers 200)
    assert not watch.page_errors, watch.page_errors
    assert not watch.external_requests, watch.external_requests
    pre = watch.http_errors[:before_login["http_errors"]]
    assert not pre, pre
    assert not watch.console_errors[:before_login["console_errors"]], watch.console_errors
    assert not watch.since(after_login, "http_errors"), watch.since(after_login, "http_errors")
    assert not watch.console_errors[before_login["console_errors"]:], watch.console_errors


def test_a_long_session_is_plotted_at_the_documented_decimation(service, watched_page, tmp_path):
    """100 s at 120 Hz = 12 001 samples: more than the dashboard plots, so every k-th sample and the last."""
    page, watch = watched_page
    api = service.api("a")
    pid = api.create_patient("Long Session")
    _, path = lunge_file(tmp_path, seed=51, name="lunge-100s.csv", duration_s=100.0)
    r = api.upload(pid, [(path.name, path.read_bytes())], side="right", task="lunge")
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert api.wait_analysed(sid)["status"] == "done"
    angles = api.get(f"/api/sessions/{sid}/angles").json()
    login(page, service.base_url, *service.users["a"][:2])
    page.goto(service.base_url + f"/#/sessions/{sid}")
    wait_page(page, "session")
    page.wait_for_function(PLOTS_DRAWN_JS, arg=list(PLOTS))
    max_points = _max_points(page)
    assert max_points, "/js/plots.js exports no MAX_POINTS: the decimation is not documented"
    n = len(angles["time_s"])
    assert n > max_points, (n, max_points)
    plotted = assert_angle_plots(page, angles)
    assert plotted <= max_points + 1, (plotted, max_points)
    last = page.evaluate(PLOT_DATA_JS, "plot-flexion")["traces"][2]["x"][-1]
    assert last == angles["time_s"][-1], "the last sample is not plotted"
    assert not watch.page_errors, watch.page_errors
    assert not watch.console_errors, watch.console_errors


def test_login_form_works_with_the_keyboard_only(service, watched_page):
    page, watch = watched_page
    email, password, _ = service.users["a"]
    page.goto(service.base_url + "/")
    wait_page(page, "login")
    page.evaluate("document.activeElement && document.activeElement.blur()")
    visited = []
    for _ in range(12):
        page.keyboard.press("Tab")
        active = page.evaluate("document.activeElement && document.activeElement.id")
        visited.append(active)
        if active == "login-email":
            break
    assert visited[-1] == "login-email", f"Tab never reached input#login-email: focus went {visited}"
    page.keyboard.type(email)
    page.keyboard.press("Tab")
    assert page.evaluate("document.activeElement.id") == "login-password"
    page.keyboard.type(password)
    page.keyboard.press("Tab")
    assert page.evaluate("document.activeElement.id") == "login-submit", "Tab from the password: not the button"
    page.keyboard.press("Enter")                  # Enter on the focused button submits the form
    wait_page(page, "patients")
    expect(page.locator("#user-label")).to_contain_text(email)
    assert not watch.page_errors, watch.page_errors


def test_wrong_password_message_and_logout(service, watched_page):
    page, watch = watched_page
    email, password, _ = service.users["a"]
    page.goto(service.base_url + "/#/login")
    wait_page(page, "login")
    page.fill("#login-email", email)
    page.fill("#login-password", "not-the-password")
    page.click("#login-submit")
    expect(page.locator("#login-error")).to_be_visible()
    expect(page.locator("#login-error")).not_to_be_empty()
    assert page.evaluate("document.body.dataset.page") == "login"
    assert "genulab_session" not in {c["name"] for c in page.context.cookies()}

    page.fill("#login-password", password)
    page.press("#login-password", "Enter")         # Enter in the password field submits too
    wait_page(page, "patients")
    page.click("#logout-button")
    wait_page(page, "login")
    page.goto(service.base_url + "/#/patients")     # logged out: the patients page is not shown any more
    wait_page(page, "login")
    assert not watch.page_errors, watch.page_errors


def test_malformed_upload_names_the_file_and_the_problem(service, watched_page):
    page, watch = watched_page
    api = service.api("a")
    pid = api.create_patient("Bad Files")
    login(page, service.base_url, *service.users["a"][:2])
    page.goto(service.base_url + f"/#/patients/{pid}/upload")
    wait_page(page, "upload")
    error = page.locator("#upload-error")
    cases = [("broken-columns.csv", b"time_s,thigh_acc_x\n0,1\n0.01,1\n", "missing required columns"),
             ("empty-file.csv", b"", "empty")]
    for name, content, problem in cases:
        page.set_input_files("input#upload-files", files=[{"name": name, "mimeType": "text/csv", "buffer": content}])
        page.select_option("select#upload-side", "right")
        page.select_option("select#upload-task", "lunge")
        page.click("button#upload-submit")
        expect(error).to_be_visible()
        expect(error).to_contain_text(name)
        expect(error).to_contain_text(problem, ignore_case=True)
        assert error.get_attribute("role") == "alert"
        assert page.evaluate("document.body.dataset.page") == "upload"
        assert "Traceback" not in error.inner_text() and "/tmp" not in error.inner_text(), error.inner_text()
    assert api.get(f"/api/patients/{pid}").json()["sessions"] == []
    assert not watch.page_errors, watch.page_errors


def test_another_clinic_sees_not_found_and_no_data(service, analysed, watched_page, artifacts_dir):
    page, watch = watched_page
    pid, sid, name = analysed
    login(page, service.base_url, *service.users["b"][:2])
    expect(page.locator("table#patient-table tbody tr[data-patient-id]")).to_have_count(0)
    messages = {}
    for target in (sid, sid + 1000):              # someone else's session and one that does not exist
        page.goto(service.base_url + f"/#/sessions/{target}")
        # an arrow function: a bare expression would be eval'd, which the dashboard's CSP forbids
        page.wait_for_function("() => document.body.dataset.ready === '1' && location.hash === '#/sessions/' + "
                               f"{target}")
        banner = page.locator("#app-error")
        expect(banner).to_be_visible()
        expect(banner).to_contain_text(re.compile("not found", re.I))
        messages[target] = banner.inner_text().replace(str(target), "N")
        body = page.locator("body").inner_text()
        assert name not in body, body
        for div in (*PLOTS, "cycles-plot"):
            plot = page.evaluate(PLOT_DATA_JS, div)
            assert not plot["exists"] or not plot["traces"], f"div#{div} shows data of another clinic"
        expect(page.locator("table#cycles-table tbody tr")).to_have_count(0)
        if target == sid:
            page.screenshot(path=str(artifacts_dir / "other-clinic-not-found.png"))
    assert messages[sid] == messages[sid + 1000], messages     # no hint that the first one exists
    page.goto(service.base_url + f"/#/patients/{pid}")
    page.wait_for_function(f"() => document.body.dataset.ready === '1' && location.hash === '#/patients/{pid}'")
    expect(page.locator("#app-error")).to_contain_text(re.compile("not found", re.I))
    assert name not in page.locator("body").inner_text()
    assert not watch.page_errors, watch.page_errors


def test_a_stopped_server_shows_a_message_not_a_blank_page(watched_page, tmp_path, artifacts_dir):
    page, watch = watched_page
    svc = start_service(tmp_path)
    try:
        pid = svc.api("a").create_patient("Offline Patient")
        login(page, svc.base_url, *svc.users["a"][:2])
        expect(page.locator(f"table#patient-table tbody tr[data-patient-id='{pid}']")).to_have_count(1)
    finally:
        svc.stop()
    page.locator(f"table#patient-table tbody tr[data-patient-id='{pid}'] a").first.click()
    page.wait_for_function(f"() => location.hash === '#/patients/{pid}'")
    banner = page.locator("#app-error")
    expect(banner).to_be_visible()
    expect(banner).to_contain_text(re.compile(r"server|reach|connect|network", re.I))
    assert banner.get_attribute("role") == "alert"
    expect(page.locator("#nav-patients")).to_be_visible()        # the dashboard is still there, not a blank page
    assert len(page.locator("body").inner_text().strip()) > len(banner.inner_text().strip())
    page.screenshot(path=str(artifacts_dir / "server-stopped.png"))
    assert not watch.page_errors, watch.page_errors
