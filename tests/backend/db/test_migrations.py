"""The Alembic migrations build exactly the schema the models describe (no forgotten revision), and the data
migrations convert what was stored before them (SQLite and PostgreSQL)."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import JSON, MetaData, column, create_engine, inspect, select, table

from backend.db.engine import migrate, schema_is_current
from backend.db.models import Base
from estimator.warning_codes import WARNING_KINDS

pytest_plugins = ["tests.backend.service.servers"]      # PostgreSQL for the data migration's test


def test_migrations_match_models(tmp_path):
    url = f"sqlite:///{tmp_path / 'm.db'}"
    migrate(url, tmp_path / "m.lock")
    migrate(url, tmp_path / "m.lock")             # idempotent: a second start changes nothing
    assert schema_is_current(url)
    engine = create_engine(url)
    with engine.connect() as conn:
        assert compare_metadata(MigrationContext.configure(conn), Base.metadata) == []
        journal = conn.exec_driver_sql("PRAGMA journal_mode").scalar()
    assert set(inspect(engine).get_table_names()) >= {"clinic", "user_account", "patient", "recording_session",
                                                       "upload_file", "analysis", "audit_event", "login_session"}
    assert journal in ("wal", "delete")            # (WAL is set per connection by backend.db.engine)


# ---- 0005: warnings stored as plain text become {"code", "text"} -------------------------------------------

# texts as the readers and the estimator wrote them before warnings had codes (copied from tests and
# estimator/analysis.py), each with the code the migration must give it
READER_NOTES = [
    ("time gap after line 600: inserted 1 interpolated sample around t=5.980 s", "input_samples_filled"),
    ("interpolated 3 missing samples in column 'thigh_gyr_y' around t=4.000 s", "input_samples_filled"),
    ("thigh MTw 00B4227B: 10 missing frames even after merging retransmissions, at frames 300–309 (t=2.990 s): "
     "filled with the mean rate and specific force over each gap", "input_samples_filled"),
    ("kept the 2800 samples (28.0 s) both sensors recorded; dropped 200 thigh samples before and 369 after",
     "input_trimmed"),
    ("kept frames 31–1201, where both MTws sent data (thigh 1–1201)", "input_trimmed"),
    ("thigh MTw 00B4227B: dropped 3 duplicate samples", "input_note"),
]
ESTIMATOR_NOTES = [
    ("no quiet standing found at the start of the recording: the quietest 1 s (at 3.2 s) was used as the neutral "
     "pose, so angles are relative to that posture", "no_standing"),
    ("the uncertainty band is the filter's own, wider one: its calibration assumes a recording that starts with "
     "quiet standing on a knee with a horizontal axis, with sensors that do not vibrate", "band_widened"),
    ("the joint-centre accelerations of the two sensors disagree more than in any recording the uncertainty band "
     "was calibrated on (misfit 7.1, calibrated up to 3): the band may be too narrow", "band_may_be_narrow"),
    ("the thigh sensor (71 % of its rotation above 5 Hz, strongest at 9.6 Hz) vibrates on its segment: strap it "
     "tighter.  All signals were low-passed at 4 Hz, so knee motion faster than that is smoothed out",
     "sensor_vibration"),
    ("the two sensors do not move like the two sides of a knee (hinge misfit 0.45 of the segment motion): check "
     "that one is on the thigh and one on the shank of the same leg and that neither slipped; the angles are not "
     "reliable", "not_a_knee"),
    ("the knee axis was vertical in the neutral pose (not a standing knee): only the flexion angle is meaningful, "
     "and without gravity along it, it drifts like a gyro integral; varus/valgus and rotation are not reported "
     "reliably", "vertical_axis"),
    ("the knee bent only 12° in this recording: the joint axis is poorly excited, varus/valgus and rotation are "
     "less reliable", "little_flexion"),
    ("the shank gyroscope appears saturated (34.9 rad/s reached repeatedly): angles during the fastest movements "
     "may be wrong", "saturation"),
    ("the photo alignment was not used: the knee axis was vertical in the neutral pose, so the photos' tilts "
     "cannot be placed; angles are relative to that pose", "photo_not_used"),
    ("photo alignment: no quiet standing was found, so the sensors' gravity comes from the quietest 1 s; the "
     "photos must show that posture for the angles to be right", "photo_without_standing"),
    ("a note of an estimator version that no rule knows", "note"),
]


def _old_rows(url: str, lock: Path) -> dict:
    """A database at revision 0004 holding two sessions and three analyses with warnings as plain strings
    (one quality summary already coded, as written between the estimator's codes and this migration)."""
    from alembic import command

    from backend.db.engine import _alembic_config, _migration_lock

    with _migration_lock(url, lock):
        command.upgrade(_alembic_config(url), "0004")
    engine = create_engine(url)
    meta = MetaData()
    meta.reflect(engine)
    t = meta.tables
    now = datetime(2026, 12, 1, tzinfo=UTC)
    reader = [text for text, _ in READER_NOTES]
    estimator = [text for text, _ in ESTIMATOR_NOTES]
    coded_quality = [{"code": code, "text": text} for text, code in ESTIMATOR_NOTES[:2]]
    session = dict(clinic_id=1, patient_id=1, format="csv", side="right", task="lunge", sampling_rate_hz=100.0,
                   duration_s=20.0, n_samples=2001, uploaded_at=now, source="lunge.csv")
    analysis = dict(status="done", stage="done", progress_pct=100.0, requested_at=now, attempts=1)
    with engine.begin() as conn:
        conn.execute(t["clinic"].insert().values(id=1, name="Old Clinic", created_at=now))
        conn.execute(t["patient"].insert().values(id=1, clinic_id=1, display_name="Old Patient", pseudonym="P-1",
                                                  notes="", created_at=now))
        conn.execute(t["recording_session"].insert().values(id=1, parse_warnings=reader, **session))
        conn.execute(t["recording_session"].insert().values(id=2, parse_warnings=[], **session))
        conn.execute(t["analysis"].insert().values(id=1, session_id=1, warnings=reader + estimator,
                                                   quality={"rate_hz": 100.0, "warnings": reader + estimator},
                                                   **analysis))
        conn.execute(t["analysis"].insert().values(id=2, session_id=2, warnings=estimator[:2],
                                                   quality={"rate_hz": 100.0, "warnings": coded_quality}, **analysis))
        conn.execute(t["analysis"].insert().values(id=3, session_id=2, status="failed", stage="failed",
                                                   progress_pct=0.0, requested_at=now, attempts=1, warnings=[],
                                                   quality=None))
    return {"engine": engine, "reader": reader, "estimator": estimator, "coded_quality": coded_quality}


def _stored(engine) -> dict:
    with engine.connect() as conn:
        sessions = dict(conn.execute(select(column("id"), column("parse_warnings", JSON))
                                     .select_from(table("recording_session")).order_by(column("id"))).all())
        analyses = {row[0]: (row[1], row[2]) for row in conn.execute(
            select(column("id"), column("warnings", JSON), column("quality", JSON)).select_from(table("analysis"))
            .order_by(column("id")))}
    return {"sessions": sessions, "analyses": analyses}


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request, tmp_path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'old.db'}"
    return request.getfixturevalue("pg_url")


def test_0005_gives_stored_warnings_their_codes_and_back(database_url, tmp_path):
    from alembic import command

    from backend.db.engine import _alembic_config, _migration_lock

    old = _old_rows(database_url, tmp_path / "m.lock")
    engine, estimator = old["engine"], old["estimator"]
    before = _stored(engine)
    migrate(database_url, tmp_path / "m.lock")
    assert schema_is_current(database_url)
    after = _stored(engine)

    reader_coded = [{"code": code, "text": text} for text, code in READER_NOTES]
    estimator_coded = [{"code": code, "text": text} for text, code in ESTIMATOR_NOTES]
    # the session's notes are the reader's: an unmatched one is "input_note"
    assert after["sessions"] == {1: reader_coded, 2: []}
    warnings, quality = after["analyses"][1]
    # in an analysis, a text that is also its session's parse warning is the reader's note ("input_note"), a
    # text no rule knows otherwise a plain "note"
    assert warnings == reader_coded + estimator_coded
    assert quality == {"rate_hz": 100.0, "warnings": reader_coded + estimator_coded}
    assert after["analyses"][2] == (estimator_coded[:2], {"rate_hz": 100.0, "warnings": old["coded_quality"]})
    assert after["analyses"][3] == ([], None)
    # every code given is one the dashboard and the report can look up
    codes = {w["code"] for ws in (warnings, *after["sessions"].values()) for w in ws}
    assert codes <= set(WARNING_KINDS) and len(codes) == len(set(c for _, c in READER_NOTES + ESTIMATOR_NOTES))

    # idempotent (a second start changes nothing), and back: every warning its text again, nothing lost
    migrate(database_url, tmp_path / "m.lock")
    assert _stored(engine) == after
    with _migration_lock(database_url, tmp_path / "m.lock"):
        command.downgrade(_alembic_config(database_url), "0004")
    down = _stored(engine)
    assert down["sessions"] == before["sessions"]
    assert down["analyses"][1] == before["analyses"][1]
    assert down["analyses"][2] == (estimator[:2], {"rate_hz": 100.0, "warnings": estimator[:2]})
    assert down["analyses"][3] == ([], None)
    engine.dispose()


def test_0005_rules_give_todays_reader_texts_their_readers_codes(tmp_path):
    """Old rows and fresh ones of the same file carry the same codes: the migration's rules classify what
    today's readers write (here the open-CSV reader's fills) as the readers code them."""
    import importlib.util

    import numpy as np

    from backend.db.engine import MIGRATIONS_DIR
    from backend.formats.open_csv import read_session_csv, write_session_csv
    from estimator.simulate import simulate

    spec = importlib.util.spec_from_file_location("m0005", MIGRATIONS_DIR / "versions" / "0005_warning_codes.py")
    m0005 = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m0005)
    path = tmp_path / "s.csv"
    write_session_csv(path, simulate("lunge", seed=3, repetitions=2).recording)
    lines = path.read_text().splitlines(keepends=True)
    del lines[300]                                                    # a time gap
    lines[500] = lines[500].split(",")[0] + "," * 12 + "\n"           # a row without values
    path.write_text("".join(lines))
    rec = read_session_csv(path)
    assert len(rec.warnings) == 2 and np.all(np.isfinite(rec.thigh_acc))
    for w in rec.warnings:
        assert m0005.classify(w.text, reader=True) == w.code, w
    for _text, code in READER_NOTES + ESTIMATOR_NOTES:
        assert code in WARNING_KINDS, code
