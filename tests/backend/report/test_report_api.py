"""GET /api/sessions/{id}/report.pdf against a real `genulab serve`: the PDF's patient, task, leg and every
number of the repetition table equal the API's values; exclusions, pages, fonts, pseudonymisation, the
rendered first page, access control and the audit trail."""

from __future__ import annotations

import io
import re

import httpx
import numpy as np
import pytest
from pypdf import PdfReader

from estimator import __version__ as estimator_version
from tests.backend.report.conftest import CLINIC_A
from tests.backend.report.pdfcheck import colour_mask, find, font_embedding, lines, pages_text, printed, render_page
from tests.backend.service.harness import Api

NAME = "Erika Mustermann"
DOB = "1961-07-02"
RECORD = "KH-4711"
RIGHT_BLUE = "#0072B2"


def _session_bytes(task: str, side: str, seed: int, tmp_path, **kw) -> bytes:
    from backend.formats.open_csv import write_session_csv
    from estimator.simulate import simulate

    sim = simulate(task, side=side, seed=seed, noise="mtw", **kw)
    path = tmp_path / f"{task}-{side}-{seed}.csv"
    write_session_csv(path, sim.recording)
    return path.read_bytes()


@pytest.fixture(scope="module")
def case(report_server, tmp_path_factory):
    """A patient with an analysed right and left lunge; the right one has a note naming the patient and
    repetition 2 excluded."""
    tmp = tmp_path_factory.mktemp("report-case")
    api = Api(report_server.base_url)
    api.login(*CLINIC_A[:2])
    r = api.post("/api/patients", json={"display_name": NAME, "date_of_birth": DOB, "external_id": RECORD})
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    right = _session_bytes("lunge", "right", 31, tmp, repetitions=5)
    left = _session_bytes("lunge", "left", 32, tmp, repetitions=5)
    sid = api.upload(pid, [("right.csv", right)], side="right", task="lunge",
                     thigh_id="00B4227B", shank_id="00B421AF").json()["id"]
    sid_left = api.upload(pid, [("left.csv", left)], side="left", task="lunge").json()["id"]
    assert api.wait_analysed(sid)["status"] == "done"
    assert api.wait_analysed(sid_left)["status"] == "done"
    csrf = {"X-CSRF-Token": api.http.cookies["csrftoken"]}
    note = f"Lunges pain-free. {NAME} reports morning stiffness."
    assert api.http.patch(f"/api/sessions/{sid}", json={"clinician_note": note}, headers=csrf).status_code == 200
    r = api.http.put(f"/api/sessions/{sid}/cycles/2", json={"excluded": True}, headers=csrf)
    assert r.status_code == 200, r.text
    return {"patient_id": pid, "session_id": sid, "left_session_id": sid_left, "note": note}


def _row_line(row: dict, metrics: list[str]) -> str:
    status = "included" if row["included"] else ("excluded" if row["excluded"] else "incomplete")
    return " ".join([str(row["number"]), *(printed(row[m], 2 if m == "duration_s" else 1) for m in metrics), status])


def _check_table(pdf: bytes, view: dict) -> None:
    printed_lines = lines(pdf)
    metrics = view["metrics"]
    assert len(metrics) == 7
    for row in view["rows"]:
        expected = _row_line(row, metrics)
        assert expected in printed_lines, f"row {row['number']}: {expected!r} not in the PDF"
    digits = [2 if m == "duration_s" else 1 for m in metrics]
    mean = f"Mean (n={len(view['included'])}) " + " ".join(printed(view["mean"][m], d)
                                                         for m, d in zip(metrics, digits, strict=True))
    sd = "SD " + " ".join(printed(view["sd"][m], d) for m, d in zip(metrics, digits, strict=True))
    assert mean in printed_lines, mean
    assert sd in printed_lines, sd


def test_report_prints_the_apis_numbers(case, carla: Api, report_server):
    sid = case["session_id"]
    view = carla.get(f"/api/sessions/{sid}/cycles").json()
    sess = carla.get(f"/api/sessions/{sid}").json()
    assert view["excluded"] == [2] and len(view["rows"]) == 5

    r = carla.get(f"/api/sessions/{sid}/report.pdf")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/pdf" and r.content.startswith(b"%PDF-")
    assert "attachment" in r.headers["content-disposition"]
    pdf = r.content
    texts = pages_text(pdf)
    n = len(texts)
    assert n >= 2
    for i, text in enumerate(texts, 1):
        assert re.findall(r"Page (\d+) of (\d+)", text) == [(str(i), str(n))], f"page {i}"

    first = texts[0]
    for expected in ("Physiotherapie am Park", NAME, DOB, RECORD, "Lunge", "Right knee", "00B4227B", "00B421AF",
                     f"{sess['sampling_rate_hz']:.0f} Hz", f"{sess['duration_s']:.1f} s", "Standing pose"):
        assert expected in first, expected
    everything = "\n".join(texts)
    assert case["note"] in everything
    assert "Signature" in everything and "Report generated" in everything
    assert f"genulab {estimator_version}" in everything

    _check_table(pdf, view)
    row2 = [ln for ln in lines(pdf) if ln.startswith("2 ") and ln.endswith("excluded")]
    assert len(row2) == 1                                      # repetition 2 is marked, and only it
    assert sum(ln.endswith(" included") for ln in lines(pdf)) == 4

    # left vs right: the comparison endpoint's numbers
    cmp = carla.get(f"/api/patients/{case['patient_id']}/comparison", params={"task": "lunge"}).json()
    m = "peak_flexion_deg"
    expected = (f"Peak flexion ° {printed(cmp['right']['mean'][m], 1)} ± {printed(cmp['right']['sd'][m], 1)} "
                f"{printed(cmp['left']['mean'][m], 1)} ± {printed(cmp['left']['sd'][m], 1)} "
                f"{printed(cmp['difference_right_minus_left'][m], 1)} {printed(cmp['symmetry_index_pct'][m], 1)}")
    assert expected in lines(pdf), expected
    assert any(ln.startswith("Varus at peak flexion °") and ln.endswith("n/a") for ln in lines(pdf))

    embedded, missing = font_embedding(pdf)
    assert embedded and not missing, f"fonts not embedded: {missing}"


def test_pseudonymised_report_has_no_name(case, carla: Api):
    url = f"/api/sessions/{case['session_id']}/report.pdf"
    plain = "\n".join(pages_text(carla.get(url).content))
    assert NAME in plain and "Mustermann" in plain                   # the check below can fail

    r = carla.get(url, params={"pseudonymise": "true"})
    assert r.status_code == 200, r.text
    reader = PdfReader(io.BytesIO(r.content))
    text = "\n".join(pages_text(r.content))
    meta = " ".join(str(v) for v in (reader.metadata or {}).values())
    for word in ("Erika", "Mustermann", DOB, RECORD):
        assert word.lower() not in text.lower(), word
        assert word.lower() not in meta.lower(), word
    pseudonym = carla.get(f"/api/patients/{case['patient_id']}").json()["pseudonym"]
    assert pseudonym in text and pseudonym in meta
    assert "[name removed] reports morning stiffness" in text         # the note, with the name taken out
    assert "Mustermann" not in r.headers["content-disposition"]


def test_page_one_shows_the_angle_plots_where_the_template_puts_them(case, carla: Api, tmp_path):
    pdf = carla.get(f"/api/sessions/{case['session_id']}/report.pdf").content
    dpi = 100
    px = dpi / 72.0                                                   # PDF points → pixels
    img = render_page(pdf, 1, dpi, tmp_path)
    h, w = img.shape[:2]
    assert abs(w - 210 / 25.4 * dpi) < 3 and abs(h - 297 / 25.4 * dpi) < 3          # A4
    assert (img < 240).any(axis=-1).mean() > 0.03                                    # not blank

    (page, head), = find(pdf, "Knee angles over time")
    (cpage, cap), = find(pdf, "Flexion/extension, varus/valgus and internal/external rotation")
    assert page == 0 and cpage == 0 and cap["top"] > head["bottom"]
    top, bottom = int(head["bottom"] * px), int(cap["top"] * px)
    assert (bottom - top) / px / 72 * 25.4 > 100                     # the figure's 112 mm box is there
    left, right = int(15 / 25.4 * dpi), int((210 - 15) / 25.4 * dpi)   # page margins
    region = img[top:bottom, left:right]
    curve = colour_mask(region, RIGHT_BLUE, tol=45)
    thirds = np.array_split(curve, 3, axis=0)
    assert all(t.sum() > 150 for t in thirds), [int(t.sum()) for t in thirds]       # flexion, varus, rotation
    assert curve.any(axis=0).mean() > 0.6                           # the curves run along the time axis
    # nothing is drawn into the margins
    assert (img[:, : left - 5] < 200).any(axis=-1).sum() == 0
    assert (img[:, right + 5:] < 200).any(axis=-1).sum() == 0


def test_cycle_figure_on_page_two_has_the_mean_band(case, carla: Api, tmp_path):
    pdf = carla.get(f"/api/sessions/{case['session_id']}/report.pdf").content
    (tmp_path / "service-report.pdf").write_bytes(pdf)
    (page, head), = find(pdf, "Repetitions (0–100 %)")
    (cpage, cap), = find(pdf, "Each repetition resampled")
    assert page == cpage == 1
    dpi = 100
    px = dpi / 72.0
    img = render_page(pdf, page + 1, dpi, tmp_path)
    region = img[int(head["bottom"] * px):int(cap["top"] * px)]
    assert colour_mask(region, RIGHT_BLUE, tol=45).sum() > 300      # the mean curves
    band = np.array([0.25 * c + 0.75 * 255 for c in (0x00, 0x72, 0xB2)])  # mean ± SD, alpha 0.25 on white
    assert (np.abs(region.astype(int) - band).max(axis=-1) <= 14).sum() > 300
    text = " ".join(pages_text(pdf)[page].split())
    assert "excluded by the clinician (2)" in text


def test_walking_report_has_the_normative_band_and_strides(carla: Api, tmp_path):
    pid = carla.create_patient("Walker Report", date_of_birth="2013-01-20")      # a child: Schwartz 2008 applies
    sid = carla.upload(pid, [("walk.csv", _session_bytes("gait", "right", 5, tmp_path))], side="right",
                       task="gait", recorded_at="2025-03-14T10:00:00+00:00").json()["id"]
    assert carla.wait_analysed(sid)["status"] == "done"
    view = carla.get(f"/api/sessions/{sid}/cycles").json()
    assert view["kind"] == "stride" and view["rows"]
    pdf = carla.get(f"/api/sessions/{sid}/report.pdf").content
    text = " ".join(" ".join(pages_text(pdf)).split())
    assert "Walking" in text and "Strides (0–100 %)" in text
    assert "normative mean ± 1 SD" in text and view["normative"]["citation"][:60] in text
    assert "No analysed walking session of the left knee" in text
    _check_table(pdf, view)
    # an adult: no children's band, and the report says why
    adult = carla.create_patient("Adult Walker", date_of_birth="1961-07-02")
    sid = carla.upload(adult, [("walk.csv", _session_bytes("gait", "right", 5, tmp_path))], side="right",
                       task="gait", recorded_at="2025-03-14T10:00:00+00:00").json()["id"]
    assert carla.wait_analysed(sid)["status"] == "done"
    text = " ".join(" ".join(pages_text(carla.get(f"/api/sessions/{sid}/report.pdf").content)).split())
    assert "normative mean ± 1 SD" not in text and "No normative band" in text and "was 63" in text


def test_access_control_errors_and_audit(case, carla: Api, dan: Api, head: Api, report_server):
    url = f"/api/sessions/{case['session_id']}/report.pdf"
    assert dan.get(url).status_code == 404                           # another clinic: does not exist
    assert httpx.get(report_server.base_url + url).status_code == 401
    assert carla.get("/api/sessions/987654/report.pdf").status_code == 404
    bad = carla.get(url, params={"pseudonymise": "perhaps"})
    assert bad.status_code == 422 and "pseudonymise" in bad.json()["detail"]

    before = [e for e in head.get("/api/audit", params={"patient_id": case["patient_id"]}).json()
              if e["action"] == "report_generated"]
    assert carla.get(url, params={"pseudonymise": "true"}).status_code == 200
    after = [e for e in head.get("/api/audit", params={"patient_id": case["patient_id"]}).json()
             if e["action"] == "report_generated"]
    assert len(after) == len(before) + 1
    newest = after[0]
    assert newest["session_id"] == case["session_id"] and newest["detail"]["pseudonymised"] is True
    assert newest["user_id"] == carla.get("/api/auth/session").json()["user"]["id"]
