"""Demo data for a newcomer: on the first start of an empty database, a demo clinic with one patient and a
simulated lunge and gait session, already analysed, and a login printed to the console."""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from sqlalchemy import func, select

from backend.db.models import Clinic, Patient
from backend.services.accounts import create_user
from backend.services.analysis_jobs import run_analysis
from backend.services.staging import StagedFile, Staging
from backend.services.uploads import create_session, parse_staged

DEMO_EMAIL = "demo@genulab.example"
DEMO_CLINIC = "Demo clinic"
LOGIN_FILE = "demo-login.txt"
# (task, side, seed): what the demo patient has on file
DEMO_SESSIONS = (("lunge", "right", 1), ("lunge", "left", 3), ("gait", "right", 2))


def demo_login(data_dir: Path) -> tuple[str, str] | None:
    p = data_dir / LOGIN_FILE
    if not p.exists():
        return None
    email, password = p.read_text().split()[:2]
    return email, password


def ensure_demo(db_factory, data_dir: Path, *, log=print) -> tuple[str, str] | None:
    """Create the demo clinic when the database holds no clinic at all; return the demo login if any."""
    with db_factory() as db:
        if db.scalar(select(func.count()).select_from(Clinic)):
            return demo_login(data_dir)
        password = secrets.token_urlsafe(9)
        user = create_user(db, DEMO_EMAIL, password, DEMO_CLINIC, admin=True, full_name="Demo clinician")
        patient = Patient(clinic_id=user.clinic_id, display_name="Demo Patient", pseudonym="P-DEMO01",
                          external_id="DEMO-0001", notes="simulated recordings (genulab demo)",
                          created_by=user.id)
        db.add(patient)
        db.flush()
        clinic_id, patient_id, user_id = user.clinic_id, patient.id, user.id
        db.commit()
    login_path = data_dir / LOGIN_FILE
    fd = os.open(login_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(f"{DEMO_EMAIL} {password}\n")

    from backend.formats.open_csv import write_session_csv
    from estimator.simulate import simulate

    tmp_root = data_dir / "tmp"
    tmp_root.mkdir(parents=True, exist_ok=True)
    for task, side, seed in DEMO_SESSIONS:
        log(f"genulab: creating the demo {task} session (simulated, {side} knee) and analysing it…")
        sim = simulate(task, side=side, noise="mtw", seed=seed)
        work = Staging(tmp_root, "demo-")
        try:
            csv_path = work.path / f"demo-{task}-{side}.csv"
            write_session_csv(csv_path, sim.recording)
            staged = [StagedFile(csv_path.name, csv_path)]     # written where the reader reads it
            fmt, recording = parse_staged(staged)
            with db_factory() as db:
                analysis = create_session(db, clinic_id=clinic_id, patient_id=patient_id, user_id=user_id,
                                          fmt=fmt, recording=recording, side=side, task=task, files=staged,
                                          thigh_id="demo-thigh", shank_id="demo-shank", recorded_at=None)
                db.commit()
                aid = analysis.id
        finally:
            work.cleanup()
        run_analysis(db_factory, aid, tmp_root)
    return DEMO_EMAIL, password
