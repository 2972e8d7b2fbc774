"""The knee kinematics report: numbers already computed → Jinja2 HTML → WeasyPrint PDF (A4).

The caller gathers what the report prints in a :class:`ReportInput` — the stored angles, the cycles view
of backend/services/cycles.py (``cycles_view``: the same dict the dashboard receives from
``GET /api/sessions/{id}/cycles``), optionally its ``comparison_view``, the session's metadata, warnings and
note — and :func:`render_report` draws the figures (backend/report/plots.py) and lays out the pages.
Nothing here computes a statistic; it formats and draws.

The service builds the input in backend/api/routers/report.py, the command line (``genulab report``) in
backend/report/cli.py; both render this one template, so the two reports cannot drift apart.
"""

from __future__ import annotations

import base64
import io
import logging
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from backend.report.words import (
    FORMAT_WORDS,
    METRIC_COLUMNS,
    SIDE_WORDS,
    TASK_WORDS,
    clinician_warning,
    number,
    sentence_start,
    warning_pair,
)
from backend.services.cycles import ZERO_DEPENDENT_METRICS
from estimator.uncertainty import BAND_MEANING, band_half_width

HERE = Path(__file__).resolve().parent
TEMPLATES = HERE / "templates"
ANGLES = ("flexion", "varus", "internal_rotation")


class ReportError(ValueError):
    """The report cannot be made from what was given (the message says which field)."""


class ReportUnavailable(RuntimeError):
    """The PDF renderer cannot run on this machine (a system library is missing)."""


@dataclass
class Photo:
    """One annotated calibration photo: ``image`` = PNG/JPEG bytes or a ``data:image/png|jpeg`` URI."""

    image: bytes | str
    caption: str = ""


@dataclass
class ReportInput:
    """Everything the report prints.  Angles in degrees, times in seconds.

    angles : the stored result arrays ``time_s``, ``{angle}_deg``, ``{angle}_sd_deg`` (N,) each.
    cycles : ``cycles_view(sess, analysis)`` (with curves), or None for a session without a result.
    comparison : ``comparison_view(db, clinic, patient, task)``; printed when both legs have a session.
    comparison_dates : {"right"|"left": datetime} of the compared sessions, for the caption.
    calibration : None → taken from ``quality["calibration"]`` (default: the standing pose).  Otherwise a
        dict ``{"method": "standing"|"photo", "summary": str (optional), "photos": [Photo | {"image",
        "caption"}] (optional), "details": [(label, value)] (optional)}``; photos print as thumbnails.
    warnings : :class:`~estimator.warning_codes.AnalysisWarning`s or ``{"code", "text"}`` dicts (as stored);
        each printed once, with its code's title and meaning from ``WARNING_KINDS`` and its text below.
    pseudonymise : leave the patient's name, date of birth and record number out; the pseudonym
        identifies the patient, and the name is removed from every free text (note, warnings).
    """

    clinic_name: str
    patient_name: str | None
    pseudonym: str
    task: str
    side: str
    angles: Mapping[str, np.ndarray]
    cycles: dict | None
    sampling_rate_hz: float
    duration_s: float
    n_samples: int
    estimator_version: str
    date_of_birth: str | None = None
    external_id: str | None = None
    session_id: int | None = None
    analysis_id: int | None = None
    recorded_at: datetime | None = None      # when the recording started (the file's start time, or given)
    date_note: str = ""                      # a remark printed after the date, e.g. "given with --date"
    uploaded_at: datetime | None = None      # printed as "Uploaded" when recorded_at is unknown
    file_date: datetime | None = None        # `genulab report`: the file's date, when neither is known
    format: str | None = None
    thigh_id: str | None = None
    shank_id: str | None = None
    warnings: Sequence[Any] = ()             # AnalysisWarning or {"code", "text"} (estimator.warning_codes)
    quality: Mapping[str, Any] | None = None
    calibration: Mapping[str, Any] | None = None
    comparison: Mapping[str, Any] | None = None
    comparison_dates: Mapping[str, datetime | None] = field(default_factory=dict)
    clinician_note: str = ""
    clinician_name: str = ""
    pseudonymise: bool = False
    generated_at: datetime | None = None
    comparison_unavailable: str = ""         # why left vs right is missing (printed instead)


# ---- fonts and resources --------------------------------------------------------------------------------

FONT_FILES = {("normal", "normal"): "DejaVuSans.ttf", ("bold", "normal"): "DejaVuSans-Bold.ttf",
              ("normal", "italic"): "DejaVuSans-Oblique.ttf", ("bold", "italic"): "DejaVuSans-BoldOblique.ttf"}


def font_dir() -> Path:
    """DejaVu Sans: the copy matplotlib ships (a pinned dependency, so always there), else Debian's
    fonts-dejavu-core.  Declared with @font-face under its own family name "DejaVu Sans" — the family the
    SVG figures' text asks for — so text and figures use these files, and WeasyPrint embeds (subsets) them
    in every PDF whatever the machine's fontconfig has."""
    import matplotlib

    candidates = [Path(matplotlib.get_data_path()) / "fonts" / "ttf", Path("/usr/share/fonts/truetype/dejavu")]
    for d in candidates:
        if all((d / f).is_file() for f in FONT_FILES.values()):
            return d
    raise ReportUnavailable("the DejaVu Sans fonts were not found (matplotlib's mpl-data/fonts/ttf or "
                            "/usr/share/fonts/truetype/dejavu; apt-get install fonts-dejavu-core)")


def _font_faces() -> list[dict]:
    d = font_dir()
    return [{"weight": w, "style": s, "url": (d / f).as_uri()} for (w, s), f in FONT_FILES.items()]


THUMBNAIL_PX = 600          # long side of a photo thumbnail: ~500 dpi at its printed 30 mm


def _thumbnail_uri(image: bytes | str, what: str) -> str:
    """A PNG/JPEG (bytes or a data:image/png|jpeg;base64 URI) as a data URI, scaled down to
    :data:`THUMBNAIL_PX` (a full-resolution camera photo would make the PDF megabytes large)."""
    if isinstance(image, str):
        m = re.match(r"data:image/(png|jpeg);base64,([A-Za-z0-9+/=\s]+)$", image)
        if not m:
            raise ReportError(f"{what}: expected PNG or JPEG bytes or a data:image/png|jpeg;base64 URI")
        try:
            image = base64.b64decode(m.group(2), validate=False)
        except ValueError:
            raise ReportError(f"{what}: the data URI is not valid base64") from None
    if not isinstance(image, (bytes, bytearray)) or not (image[:8] == b"\x89PNG\r\n\x1a\n"
                                                          or image[:3] == b"\xff\xd8\xff"):
        raise ReportError(f"{what}: not a PNG or JPEG image")
    from PIL import Image, UnidentifiedImageError

    try:
        # verify() checks a PNG's chunks and CRCs: a truncated photo is refused, not printed half grey
        # (WeasyPrint turns Pillow's LOAD_TRUNCATED_IMAGES on for the whole process)
        with Image.open(io.BytesIO(image)) as probe:
            probe.verify()
        with Image.open(io.BytesIO(image)) as im:
            im.load()
            fmt = im.format
            if max(im.size) > THUMBNAIL_PX or fmt not in ("PNG", "JPEG"):
                im = im.convert("RGB") if im.mode not in ("RGB", "L") else im
                im.thumbnail((THUMBNAIL_PX, THUMBNAIL_PX))
                buf = io.BytesIO()
                im.save(buf, format="JPEG", quality=88)
                image, fmt = buf.getvalue(), "JPEG"
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise ReportError(f"{what}: the image cannot be read ({exc})") from None
    mime = "image/png" if fmt == "PNG" else "image/jpeg"
    return f"data:{mime};base64,{base64.b64encode(bytes(image)).decode('ascii')}"


def _svg_uri(svg: bytes) -> str:
    return "data:image/svg+xml;base64," + base64.b64encode(svg).decode("ascii")


# ---- pseudonymisation -----------------------------------------------------------------------------------

def name_redactor(name: str | None):
    """A function removing the patient's name (whole, and each part of 2+ letters, any case) from a text."""
    parts = [p for p in re.split(r"[\s,;]+", (name or "").strip()) if len(p) >= 2]
    words = sorted({(name or "").strip(), *parts} - {""}, key=len, reverse=True)
    if not words:
        return lambda text: text
    pattern = re.compile(r"(?<!\w)(" + "|".join(re.escape(w) for w in words) + r")(?!\w)", re.IGNORECASE)
    return lambda text: pattern.sub("[name removed]", text or "")


# ---- the template's context -----------------------------------------------------------------------------

def _when(dt: datetime | None) -> str:
    if dt is None:
        return "–"
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    local = dt.astimezone()
    return local.strftime("%Y-%m-%d %H:%M ") + (local.strftime("%Z") or local.strftime("UTC%z"))


def _date_row(inp: ReportInput) -> tuple[str, str]:
    """("Recorded", start time) when the recording's start is known; else ("Uploaded", upload time) — the
    time genulab received the files, not when the patient was measured; else the file's date."""
    note = f" ({inp.date_note})" if inp.date_note else ""
    if inp.recorded_at is not None:
        return "Recorded", _when(inp.recorded_at) + note
    if inp.uploaded_at is not None:
        return "Uploaded", _when(inp.uploaded_at) + (note or " (the file does not say when it was recorded)")
    if inp.file_date is not None:
        return "File date", _when(inp.file_date) + (note or " (the file does not say when it was recorded)")
    return "Recorded", "not known" + note


def _calibration(inp: ReportInput) -> dict:
    q = inp.quality or {}
    given = dict(inp.calibration or {})
    method = given.get("method") or q.get("calibration") or "standing"
    if method not in ("standing", "photo"):
        raise ReportError(f"calibration.method: expected 'standing' or 'photo', not {method!r}")
    window = q.get("standing_window_s")
    found = q.get("standing_found", True)
    if method == "standing":
        title = "Standing pose"
        where = (f"quiet standing at {window[0]:.1f}–{window[1]:.1f} s" if window and found else
                 f"the quietest moment at {window[0]:.1f}–{window[1]:.1f} s (no quiet standing found)" if window
                 else "quiet standing at the start")
        default = f"{where}; all three angles are 0° in that pose"
    else:
        title = "Photo alignment"
        default = ("segment long axes from two annotated photos of the standing leg; the standing pose keeps "
                   "its real angles")
        sa = q.get("standing_angles_deg")
        if sa:
            default += (f" (standing: flexion {number(sa[0])}°, varus {number(sa[1])}°, "
                        f"rotation {number(sa[2])}°)")
    photos = []
    for i, p in enumerate(given.get("photos") or []):
        if isinstance(p, Photo):
            image, caption = p.image, p.caption
        elif isinstance(p, Mapping):
            image, caption = p.get("image"), p.get("caption", "")
        else:
            image, caption = p, ""
        if image is None:
            raise ReportError(f"calibration.photos[{i}]: no image")
        photos.append({"uri": _thumbnail_uri(image, f"calibration.photos[{i}]"), "caption": caption or ""})
    details = [(str(a), str(b)) for a, b in (given.get("details") or [])]
    # printed as a sentence under its heading (issue 14.12)
    return {"method": method, "title": title, "summary": sentence_start(given.get("summary") or default),
            "photos": photos, "details": details}


def _warning_pairs(warnings: Sequence[Any]) -> list[tuple[str, str]]:
    """(code, text) of each warning; :class:`ReportError` naming ``warnings[i]`` for anything else."""
    try:
        return [warning_pair(w, f"warnings[{i}]") for i, w in enumerate(warnings or ())]
    except ValueError as exc:
        raise ReportError(str(exc)) from None


# A long recording's table lists every k-th cycle (the API's max_points rule, backend/services/series.py) and
# its text lists name the first cycles only: thousands of strides would be a hundred pages, and minutes to
# lay out (issue 15.6).  The mean and SD are always over all included cycles; every cycle's numbers are in
# the dashboard (GET /api/sessions/{id}/cycles).
MAX_TABLE_ROWS = 60
MAX_LISTED = 40


def _listed(numbers: Sequence[int]) -> str:
    """'3, 7, 12' — or the first :data:`MAX_LISTED` and 'and N more'."""
    shown = ", ".join(str(n) for n in numbers[:MAX_LISTED])
    more = len(numbers) - MAX_LISTED
    return f"{shown} and {more} more" if more > 0 else shown


def _cycle_table(view: dict) -> dict:
    from backend.report.plots import MAX_CYCLE_SPANS, cycles_drawn
    from backend.services.series import decimated_indices, decimation_step

    decimals = {k: d for k, _, _, d in METRIC_COLUMNS}
    rows = []
    all_rows = view["rows"]
    step = decimation_step(len(all_rows), MAX_TABLE_ROWS)
    for i in decimated_indices(len(all_rows), MAX_TABLE_ROWS):
        r = all_rows[i]
        status = "included" if r["included"] else ("excluded" if r.get("excluded") else "incomplete")
        css = status
        if r.get("outlier") and status != "incomplete":
            status = "outlier, excluded" if r.get("excluded") else "outlier, included"
        rows.append({"number": r["number"], "status": status, "css": css, "note": r.get("note") or "",
                     "cells": [number(r.get(k), decimals[k]) for k, _, _, _ in METRIC_COLUMNS]})
    noun = "strides" if view.get("kind") == "stride" else "repetitions"
    drawn = cycles_drawn(view)
    outliers = [{"number": r["number"], "reason": r["outlier"]} for r in all_rows
                if r.get("outlier") and r.get("complete", True)]
    excluded = [r["number"] for r in all_rows if r.get("excluded")]
    incomplete = [r["number"] for r in all_rows if not r.get("complete", True)]
    return {
        "columns": [{"key": k, "label": label, "unit": unit} for k, label, unit, _ in METRIC_COLUMNS],
        "rows": rows,
        "rows_note": ("" if step == 1 else
                      f"The table lists one {noun[:-1]} in {step}: {len(rows)} of the {len(all_rows)}, the last one "
                      f"included. The mean and SD are over all {len(view['included'])} included ones; every "
                      f"{noun[:-1]}'s numbers are on the dashboard."),
        "curves_note": ("" if len(drawn["included"]) == drawn["n_included"]
                        and len(drawn["left_out"]) == drawn["n_left_out"] else
                        f"Thin lines: {len(drawn['included'])} of the {drawn['n_included']} included {noun}"
                        + (f" and {len(drawn['left_out'])} of the {drawn['n_left_out']} left out"
                           if drawn["n_left_out"] else "") + ", evenly spread over the recording."),
        "shaded": len(all_rows) <= MAX_CYCLE_SPANS,
        "total": len(all_rows),
        "mean": [number(view["mean"].get(k), decimals[k]) for k, _, _, _ in METRIC_COLUMNS],
        "sd": [number(view["sd"].get(k), decimals[k]) for k, _, _, _ in METRIC_COLUMNS],
        "n_included": len(view["included"]),
        "excluded": excluded, "excluded_text": _listed(excluded),
        "incomplete": incomplete, "incomplete_text": _listed(incomplete),
        "outliers": outliers[:MAX_LISTED], "outliers_more": max(0, len(outliers) - MAX_LISTED),
        "toe_off": (None if view["mean"].get("toe_off_pct") is None else
                    (number(view["mean"]["toe_off_pct"], 1), number(view["sd"].get("toe_off_pct"), 1))),
    }


def _comparison_table(cmp: Mapping[str, Any]) -> list[dict]:
    out = []
    for key, label, unit, d in METRIC_COLUMNS:
        right, left = cmp["right"], cmp["left"]
        si = cmp.get("symmetry_index_pct", {})
        out.append({"label": label, "unit": unit,
                    "right": f"{number(right['mean'].get(key), d)} ± {number(right['sd'].get(key), d)}",
                    "left": f"{number(left['mean'].get(key), d)} ± {number(left['sd'].get(key), d)}",
                    "difference": number(cmp.get("difference_right_minus_left", {}).get(key), d),
                    "symmetry": number(si[key], 1) if key in si else "n/a"})
        if cmp.get("calibrations_differ") and key in ZERO_DEPENDENT_METRICS:
            out[-1]["difference"] = out[-1]["symmetry"] = "not compared"
    return out


def _check_input(inp: ReportInput) -> None:
    if inp.task not in TASK_WORDS:
        raise ReportError(f"task: expected one of {', '.join(TASK_WORDS)}, not {inp.task!r}")
    if inp.side not in SIDE_WORDS:
        raise ReportError(f"side: expected right or left, not {inp.side!r}")
    missing = [k for k in ("time_s", *(f"{a}_deg" for a in ANGLES), *(f"{a}_sd_deg" for a in ANGLES))
               if k not in inp.angles]
    if missing:
        raise ReportError(f"angles: missing {', '.join(missing)}")


def _patient_block(inp: ReportInput) -> dict:
    """The patient's rows: the pseudonym alone when pseudonymised, else name, pseudonym, record number, birth."""
    if inp.pseudonymise:
        return {"label": inp.pseudonym, "rows": [("Patient (pseudonym)", inp.pseudonym)], "pseudonymised": True}
    rows = [("Name", inp.patient_name or "–"), ("Pseudonym", inp.pseudonym)]
    if inp.external_id:
        rows.append(("Record number", inp.external_id))
    rows.append(("Date of birth", inp.date_of_birth or "not recorded"))
    return {"label": inp.patient_name or inp.pseudonym, "rows": rows, "pseudonymised": False}


def _session_rows(inp: ReportInput) -> list[tuple[str, str]]:
    sensors = ", ".join(x for x in (f"thigh {inp.thigh_id}" if inp.thigh_id else "",
                                    f"shank {inp.shank_id}" if inp.shank_id else "") if x) or "device ids not recorded"
    fmt = FORMAT_WORDS.get(inp.format or "", inp.format or "")
    return [
        _date_row(inp),
        ("Task", TASK_WORDS[inp.task]),
        ("Leg", SIDE_WORDS[inp.side]),
        ("Sensors", "two IMUs: " + sensors),
        *((("Input", fmt),) if fmt else ()),
        ("Sampling rate", f"{inp.sampling_rate_hz:.0f} Hz"),
        ("Duration", f"{inp.duration_s:.1f} s ({inp.n_samples} samples)"),
    ]


def _comparison_block(inp: ReportInput, cmp: dict) -> dict:
    """The left-vs-right section: table rows, definitions, each side's calibration and session."""
    calibration_words = {"photo": "photo alignment", "standing": "standing pose"}
    return {"rows": _comparison_table(cmp), "definition": cmp.get("symmetry_definition", ""),
            "calibration_note": cmp.get("calibration_note") or "",
            "calibrations": {side: calibration_words.get(cmp[side].get("calibration", ""), "–")
                             for side in ("right", "left")},
            "sessions": {side: {"id": cmp[side].get("session_id"),
                                "date": _when(inp.comparison_dates.get(side)),
                                "this": cmp[side].get("session_id") == inp.session_id}
                         for side in ("right", "left")}}


def build_context(inp: ReportInput) -> dict:
    """The template's variables (strings ready to print, figures as SVG data URIs)."""
    from backend.report import plots
    from estimator import __version__

    _check_input(inp)
    warning_pairs = _warning_pairs(inp.warnings)
    redact = name_redactor(inp.patient_name) if inp.pseudonymise else (lambda text: text or "")
    generated = inp.generated_at or datetime.now(UTC)

    patient = _patient_block(inp)
    calibration = _calibration(inp)
    session_rows = _session_rows(inp) + [("Calibration", calibration["title"])]

    # the band's half-width as the dashboard states it beside each plot: median and widest ±2 sd (issue 14.9)
    band_half = {a: band_half_width(inp.angles[f"{a}_sd_deg"]) or (float("nan"), float("nan")) for a in ANGLES}
    view = inp.cycles
    figures = {"angles": _svg_uri(plots.angle_curves_svg(inp.angles, inp.side,
                                                         cycles=view["rows"] if view else ()))}
    cycles = None
    if view and view.get("rows"):
        figures["cycles"] = _svg_uri(plots.cycles_svg(view))
        cycles = _cycle_table(view)
        cycles["method"] = view.get("method", "")
        cycles["kind"] = view.get("kind")
        cycles["noun"] = "strides" if view.get("kind") == "stride" else "repetitions"
        cycles["normative"] = view.get("normative")
        cycles["normative_note"] = view.get("normative_note", "")
    comparison = None
    cmp = inp.comparison
    if cmp and cmp.get("right") and cmp.get("left"):
        figures["comparison"] = _svg_uri(plots.comparison_svg(cmp))
        comparison = _comparison_block(inp, cmp)

    warnings = [clinician_warning(code, redact(text)) for code, text in dict.fromkeys(warning_pairs)]
    title_label = "" if (patient["label"] or "").strip() in ("", "–") else patient["label"]   # no lone dash
    return {
        "fonts": _font_faces(),
        "clinic": (inp.clinic_name or "").strip(),      # no clinic name: the header prints none
        "title": f"Knee kinematics report — {title_label}" if title_label else "Knee kinematics report",
        "patient": patient,
        "session": {"id": inp.session_id, "analysis_id": inp.analysis_id, "rows": session_rows,
                    "task_word": TASK_WORDS[inp.task], "side_word": SIDE_WORDS[inp.side]},
        "calibration": calibration,
        "figures": figures,
        "uncertainty": {a: {"median": number(band_half[a][0], 1), "widest": number(band_half[a][1], 1)}
                        for a in ANGLES},
        "band_meaning": BAND_MEANING,
        "cycles": cycles,
        "cycles_missing": (None if cycles else
                           "No repetitions or strides are identified for this task." if inp.task == "other" else
                           "No repetitions or strides were found in this recording."),
        "comparison": comparison,
        "comparison_unavailable": redact(inp.comparison_unavailable),
        "warnings": warnings,
        "note": redact(inp.clinician_note).strip(),
        "clinician_name": inp.clinician_name,
        "versions": {"genulab": __version__, "estimator": inp.estimator_version or __version__},
        "generated": _when(generated),
        "footer_left": " · ".join(x for x in (inp.clinic_name, title_label,
                                               f"{TASK_WORDS[inp.task]}, {SIDE_WORDS[inp.side].lower()}",
                                               f"session {inp.session_id}" if inp.session_id is not None else "")
                                   if x),
    }


# ---- rendering ------------------------------------------------------------------------------------------

def _css_string(value: str) -> str:
    """A CSS string literal, safe inside <style> (the template's style block is not HTML-escaped): every
    "<", ">", "&", quote, backslash and control character becomes a CSS escape."""
    out = []
    for ch in str(value):
        if ch in '\\"<>&\'' or ord(ch) < 0x20:
            out.append(f"\\{ord(ch):x} ")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _environment():
    from jinja2 import Environment, FileSystemLoader, StrictUndefined, select_autoescape

    env = Environment(loader=FileSystemLoader(str(TEMPLATES)), autoescape=select_autoescape(["html", "j2"]),
                      undefined=StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters["css_string"] = _css_string
    return env


# the PDF and figure libraries log every step at INFO (WeasyPrint ~30 lines per report, fontTools' subsetter,
# matplotlib's font cache): noise in a server's log, so they are kept at WARNING — their warnings and errors
# still show
RENDERER_LOGGERS = ("weasyprint", "weasyprint.progress", "fontTools", "fontTools.subset", "fontTools.ttLib",
                    "matplotlib", "matplotlib.font_manager", "PIL")


def quiet_renderer_logs() -> None:
    """Set :data:`RENDERER_LOGGERS` to WARNING (any more verbose level, or none, becomes WARNING)."""
    for name in RENDERER_LOGGERS:
        logger = logging.getLogger(name)
        if logger.level < logging.WARNING:
            logger.setLevel(logging.WARNING)


def render_html(inp: ReportInput) -> str:
    quiet_renderer_logs()
    return _environment().get_template("report.html.j2").render(**build_context(inp))


def _fetcher():
    """Resources only from data: URIs and the font files: a report never reaches the network."""
    try:
        from weasyprint import URLFetcher
    except (OSError, ImportError) as exc:        # pango missing: WeasyPrint's import fails with OSError
        raise ReportUnavailable(f"the PDF renderer cannot start ({exc}); it needs pango: "
                                "apt-get install libpango-1.0-0 libpangoft2-1.0-0") from None
    allowed = {(font_dir() / f).as_uri() for f in FONT_FILES.values()}

    class _Local(URLFetcher):
        def fetch(self, url, headers=None):
            if not (url.startswith("data:") or url in allowed):
                raise ValueError(f"the report template may not load {url[:80]!r}")
            return super().fetch(url, headers)

    return _Local(allowed_protocols={"data", "file"})


def render_pdf(html: str) -> bytes:
    quiet_renderer_logs()
    fetcher = _fetcher()
    from weasyprint import HTML

    return HTML(string=html, base_url=str(TEMPLATES) + os.sep, url_fetcher=fetcher).write_pdf()


def render_report(inp: ReportInput) -> bytes:
    """The report as PDF bytes.  Raises :class:`ReportError` for unusable input, :class:`ReportUnavailable`
    when the renderer's system libraries are missing.  A long-running process calls
    :func:`backend.memory.release_memory` once it has dropped the input too (the service does,
    backend/api/routers/report.py)."""
    return render_pdf(render_html(inp))
