"""The report template without the service: photo-alignment thumbnails, defaults, refused inputs."""

from __future__ import annotations

import io
import re
from dataclasses import replace

import numpy as np
import pytest

from tests.backend.report.pdfcheck import find, lines, pages_text, printed, render_page


@pytest.fixture(scope="module")
def lunge(tmp_path_factory):
    """(ReportInput, cycles view) of a short simulated right lunge, as `genulab report` builds them."""
    from backend.formats.open_csv import write_session_csv
    from backend.report.cli import build_file_report
    from estimator.simulate import simulate

    path = tmp_path_factory.mktemp("render") / "lunge.csv"
    write_session_csv(path, simulate("lunge", side="right", seed=41, noise="mtw", repetitions=3).recording)
    return build_file_report(path, side="right", task="lunge", clinic="Clinic R", patient="Jan de Vries",
                             pseudonym="P-RENDER", recorded_at="2025-03-14T10:30:00+01:00")


def _png(rgb: tuple[int, int, int], size=(160, 120)) -> bytes:
    from PIL import Image, ImageDraw

    im = Image.new("RGB", size, rgb)
    ImageDraw.Draw(im).line([(10, 10), (size[0] - 10, size[1] - 10)], fill=(255, 255, 255), width=6)
    buf = io.BytesIO()
    im.save(buf, format="PNG")
    return buf.getvalue()


def test_photo_alignment_prints_both_thumbnails(lunge, tmp_path):
    import base64

    import pdfplumber

    from backend.report import render_report

    inp, _ = lunge
    green = _png((0, 158, 115))
    purple_uri = "data:image/png;base64," + base64.b64encode(_png((204, 121, 167))).decode()
    pdf = render_report(replace(inp, calibration={
        "method": "photo", "photos": [{"image": green, "caption": "frontal photo, annotated"},
                                      {"image": purple_uri, "caption": "sagittal photo, annotated"}],
        "details": [("thigh tilt", "4.1° ± 0.8°")]}))
    text = " ".join(pages_text(pdf)[0].split())
    assert "Calibration: Photo alignment".upper() in text.upper()
    assert "frontal photo, annotated" in text and "sagittal photo, annotated" in text
    assert "thigh tilt: 4.1° ± 0.8°" in text
    with pdfplumber.open(io.BytesIO(pdf)) as doc:
        images = doc.pages[0].images
    assert len(images) == 2
    # the thumbnails are in the calibration block, above the angle figure, and show their colours
    (_, head), = find(pdf, "Knee angles over time")
    assert all(im["bottom"] < head["top"] for im in images)
    img = render_page(pdf, 1, 72, tmp_path)
    for im, rgb in zip(sorted(images, key=lambda i: i["x0"]), ((0, 158, 115), (204, 121, 167)), strict=True):
        crop = img[int(im["top"]) + 2:int(im["bottom"]) - 2, int(im["x0"]) + 2:int(im["x1"]) - 2]
        assert (np.abs(crop.astype(int) - rgb).max(axis=-1) < 30).mean() > 0.5


def test_a_camera_sized_photo_is_printed_as_a_small_thumbnail(lunge):
    import pdfplumber
    from PIL import Image

    from backend.report import render_report

    inp, _ = lunge
    rng = np.random.default_rng(0)
    noise = Image.fromarray(rng.integers(0, 255, (3000, 4000, 3), dtype=np.uint8))   # incompressible
    buf = io.BytesIO()
    noise.save(buf, format="JPEG", quality=95)
    assert len(buf.getvalue()) > 4_000_000
    pdf = render_report(replace(inp, calibration={"method": "photo", "photos": [{"image": buf.getvalue()}]}))
    assert len(pdf) < 1_000_000
    with pdfplumber.open(io.BytesIO(pdf)) as doc:
        (im,) = doc.pages[0].images
    assert max(im["srcsize"]) <= 600 and im["srcsize"][0] > im["srcsize"][1]       # landscape kept


def test_default_calibration_is_the_standing_pose(lunge):
    from backend.report import render_report

    inp, view = lunge
    pdf = render_report(inp)
    text = " ".join(pages_text(pdf)[0].split())
    assert "Standing pose" in text and "all three angles are 0° in that pose" in text
    assert "Quiet standing at" in text                      # the calibration line starts as a sentence
    assert "2025-03-14" in text
    # the band's meaning is the estimator's sentence, the same as the dashboard's
    from estimator.uncertainty import BAND_MEANING
    everything = " ".join(" ".join(pages_text(pdf)).split())
    assert BAND_MEANING in everything
    # the band's width as the dashboard states it beside each plot: median and widest ±2 sd (issue 14.9)
    half = {a: 2 * np.asarray(inp.angles[f"{a}_sd_deg"]) for a in ("flexion", "varus", "internal_rotation")}
    f, v, r = ((printed(np.median(h), 1), printed(np.max(h), 1)) for h in half.values())
    assert (f"Band here (median, widest): flexion ±{f[0]}°, ±{f[1]}°; varus/valgus ±{v[0]}°, ±{v[1]}°; "
            f"rotation ±{r[0]}°, ±{r[1]}°.") in everything.replace("/ ", "/"), everything
    for row in view["rows"]:
        cells = [printed(row[m], 2 if m == "duration_s" else 1) for m in view["metrics"]]
        assert " ".join([str(row["number"]), *cells, "included"]) in lines(pdf)


def test_refused_inputs_name_the_field(lunge):
    from backend.report import ReportError, render_report

    inp, _ = lunge
    truncated = _png((10, 20, 30))[:60]
    for photo, field in ((b"GIF89a....", "calibration.photos[0]"),
                         ({"image": truncated}, "calibration.photos[0]: the image cannot be read"),
                         ("http://example.org/photo.png", "calibration.photos[0]"),
                         ({"caption": "no image"}, "calibration.photos[0]")):
        with pytest.raises(ReportError, match=re.escape(field)):
            render_report(replace(inp, calibration={"method": "photo", "photos": [photo]}))
    with pytest.raises(ReportError, match="calibration.method"):
        render_report(replace(inp, calibration={"method": "x-ray"}))
    with pytest.raises(ReportError, match="task"):
        render_report(replace(inp, task="jogging"))


def test_free_text_cannot_reach_outside(lunge):
    """Markup in the note, clinic or name is printed as text, never loaded or interpreted."""
    from backend.report import render_html, render_report

    inp, _ = lunge
    evil = replace(inp, clinic_name='A</style><img src="http://127.0.0.1:9/x.png">',
                   clinician_note='<img src="file:///etc/passwd"> see "quotes" & more')
    html = render_html(evil)
    assert '<img src="file:///etc/passwd">' not in html and '<img src="http://127.0.0.1:9' not in html
    text = " ".join(" ".join(pages_text(render_report(evil))).split())
    assert '<img src="file:///etc/passwd"> see "quotes" & more' in text


def test_warnings_print_the_tables_title_and_meaning_by_code(lunge):
    """The report looks each warning's code up in the table the API serves (GET /api/warnings): title and
    meaning from there, the full text below; an unknown code is a note; the patient's name is taken out of
    the text when pseudonymised."""
    from backend.report import ReportError, render_report
    from estimator.warning_codes import WARNING_KINDS, AnalysisWarning

    inp, _ = lunge
    gap = "time gap after line 600: inserted 1 interpolated sample around t=5.980 s"
    standing = "no quiet standing found at the start of the recording (Jan de Vries sat down)"
    odd = "a warning of a newer estimator"
    warned = replace(inp, warnings=[AnalysisWarning("input_samples_filled", gap),
                                    {"code": "no_standing", "text": standing},
                                    {"code": "from_the_future", "text": odd},
                                    {"code": "no_standing", "text": standing}])
    text = " ".join(" ".join(pages_text(render_report(warned))).split())
    section = text[text.index("Estimator warnings"):]
    for code, detail in (("input_samples_filled", gap), ("no_standing", standing)):
        kind = WARNING_KINDS[code]
        # the detail starts as a sentence (issue 14.12): "time gap …" → "Time gap …"
        assert f"{kind.title}. {kind.meaning} {detail[0].upper() + detail[1:]}" in section, (code, section[:1500])
    # a code this version does not know still gets a real title (issue 14.8), never a bare "Note."
    note = WARNING_KINDS["note"]
    assert f"{note.title}. {note.meaning} A{odd[1:]}" in section and "Note." not in section
    assert section.count("No quiet standing at the start") == 1          # the same (code, text) once
    # pseudonymised: the text keeps its words but not the name
    pseudo = " ".join(" ".join(pages_text(render_report(replace(warned, pseudonymise=True)))).split())
    assert "No quiet standing found at the start of the recording ([name removed] sat down)" in pseudo
    assert "Vries" not in pseudo
    # anything but an AnalysisWarning or a {code, text} dict is refused, naming the item
    with pytest.raises(ReportError, match=re.escape("warnings[1]")):
        render_report(replace(inp, warnings=[AnalysisWarning("note", "x"), "a bare string"]))
