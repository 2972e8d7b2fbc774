"""warnings as {"code", "text"}: analysis.warnings, analysis.quality["warnings"], recording_session.parse_warnings

Until now the API stored warnings as plain text and the dashboard (frontend/js/words.js) and the PDF report
(backend/report/words.py) each classified the text with a copy of a few regular expressions. Now every
warning carries a code of estimator/warning_codes.py, and screens look the code up in one table. This
migration gives the rows stored before a code, classifying each text once with those old rules — kept
here, and only here, as the historical mapping — so that nothing stored is lost: the text is kept as it
was. The downgrade turns every {"code", "text"} back into its text.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-19
"""
import re

import sqlalchemy as sa
from alembic import op

revision = '0005'
down_revision = '0004'
branch_labels = None
depends_on = None

# (pattern, code), first match wins, case-insensitive. The union of the two old copies: words.js had the
# band and vibration rules, words.py the photo rule (which must come before "knee axis was vertical", a
# phrase of the photo text too). The three rules marked "new" are not in the old copies: they name the
# code of texts today's estimator and readers write whose old classification was wrong or missing (both
# copies showed the photo-without-standing text as "No quiet standing", the .mtb reader's filled frames
# and the readers' trimming as a plain note), so that an old row and a fresh analysis of the same file
# carry the same codes. The codes are written out (not imported): a migration must not change meaning
# when the product's table does.
HISTORICAL_RULES = (
    (r"photo alignment was not used", "photo_not_used"),
    (r"photo alignment: no quiet standing", "photo_without_standing"),                 # new
    (r"uncertainty band is the filter's own", "band_widened"),
    (r"vibrates? on (its|their) segments?", "sensor_vibration"),
    (r"disagree more than in any recording", "band_may_be_narrow"),
    (r"no quiet standing", "no_standing"),
    (r"do not move like the two sides of a knee", "not_a_knee"),
    (r"knee axis was vertical", "vertical_axis"),
    (r"bent only", "little_flexion"),
    (r"saturated", "saturation"),
    (r"interpolated|time gap", "input_samples_filled"),
    (r"missing frames? even after merging retransmissions", "input_samples_filled"),   # new (.mtb)
    (r"^kept the \d+ samples .*both sensors recorded|^kept frames .*where both MTws sent data",
     "input_trimmed"),                                                                 # new
)
_COMPILED = tuple((re.compile(p, re.IGNORECASE), code) for p, code in HISTORICAL_RULES)
BATCH = 500


def classify(text: str, reader_texts: frozenset = frozenset(), *, reader: bool = False) -> str:
    """The code of a warning stored as plain ``text``.  Unmatched: ``input_note`` for a reader's note
    (``reader``: a session's parse warning, or a text among its session's ``reader_texts``), else ``note``."""
    for pattern, code in _COMPILED:
        if pattern.search(text):
            return code
    return "input_note" if reader or text in reader_texts else "note"


def _coded(warnings, reader_texts: frozenset = frozenset(), *, reader: bool = False):
    """The list with each plain string as {"code", "text"}; dicts (and anything else) are kept."""
    if not isinstance(warnings, list):
        return warnings
    return [{"code": classify(w, reader_texts, reader=reader), "text": w} if isinstance(w, str) else w
            for w in warnings]


def _texts(warnings):
    """The list with each {"code", "text"} as its text; strings (and anything else) are kept."""
    if not isinstance(warnings, list):
        return warnings
    return [w["text"] if isinstance(w, dict) and isinstance(w.get("text"), str) else w for w in warnings]


def _text_set(warnings) -> frozenset:
    return frozenset(w if isinstance(w, str) else w.get("text") for w in warnings or ()
                     if isinstance(w, str) or isinstance(w, dict))


_sessions = sa.table("recording_session", sa.column("id", sa.Integer), sa.column("parse_warnings", sa.JSON))
_analyses = sa.table("analysis", sa.column("id", sa.Integer), sa.column("session_id", sa.Integer),
                     sa.column("warnings", sa.JSON), sa.column("quality", sa.JSON))


def _batches(bind, table, *columns):
    """The rows of ``table`` in id order, BATCH at a time (fetched before any of them is updated)."""
    last = 0
    while True:
        rows = bind.execute(sa.select(table.c.id, *columns).where(table.c.id > last)
                            .order_by(table.c.id).limit(BATCH)).fetchall()
        if not rows:
            return
        yield rows
        last = rows[-1][0]


def _convert(to_new: bool) -> None:
    bind = op.get_bind()
    reader_texts: dict[int, frozenset] = {}
    for rows in _batches(bind, _sessions, _sessions.c.parse_warnings):
        for sid, parse_warnings in rows:
            reader_texts[sid] = _text_set(parse_warnings)
            new = _coded(parse_warnings, reader=True) if to_new else _texts(parse_warnings)
            if new != parse_warnings:
                bind.execute(_sessions.update().where(_sessions.c.id == sid).values(parse_warnings=new))
    for rows in _batches(bind, _analyses, _analyses.c.session_id, _analyses.c.warnings, _analyses.c.quality):
        for aid, sid, warnings, quality in rows:
            texts = reader_texts.get(sid, frozenset())
            change = {}
            new = _coded(warnings, texts) if to_new else _texts(warnings)
            if new != warnings:
                change["warnings"] = new
            if isinstance(quality, dict) and "warnings" in quality:
                q = _coded(quality["warnings"], texts) if to_new else _texts(quality["warnings"])
                if q != quality["warnings"]:
                    change["quality"] = {**quality, "warnings": q}
            if change:
                bind.execute(_analyses.update().where(_analyses.c.id == aid).values(**change))


def upgrade() -> None:
    _convert(to_new=True)


def downgrade() -> None:
    _convert(to_new=False)
