"""`genulab report`: a PDF from a session file without the service; bad input is exit 2 with one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.backend.report.pdfcheck import font_embedding, lines, pages_text, printed

REPO = Path(__file__).resolve().parents[3]


def genulab(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "backend.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def session_csv(tmp_path_factory):
    from backend.formats.open_csv import write_session_csv
    from estimator.simulate import simulate

    path = tmp_path_factory.mktemp("cli-report") / "lunge.csv"
    sim = simulate("lunge", side="left", seed=52, noise="mtw", repetitions=4)
    write_session_csv(path, sim.recording)
    return path, sim


def test_report_from_a_file_prints_the_estimators_numbers(session_csv, tmp_path):
    from backend.formats.detect import read_recording
    from estimator.analysis import analyze
    from estimator.repetitions import METRICS, cycle_statistics, find_cycles

    path, sim = session_csv
    out = tmp_path / "report.pdf"
    r = genulab("report", "--session-csv", str(path), "--side", "left", "--task", "lunge", "--out", str(out),
                "--clinic", "Praxis Süd", "--patient", "Jan de Vries", "--pseudonym", "P-CLI1",
                "--date-of-birth", "1970-01-31", "--date", "2025-03-14T10:30", "--exclude", "3",
                "--note", "Second visit.")
    assert r.returncode == 0, r.stderr
    assert "wrote" in r.stdout and "4 repetitions, 3 in the statistics" in r.stdout
    pdf = out.read_bytes()
    texts = pages_text(pdf)
    assert all(f"Page {i} of {len(texts)}" in t for i, t in enumerate(texts, 1))
    first = texts[0]
    for expected in ("Praxis Süd", "Jan de Vries", "P-CLI1", "1970-01-31", "2025-03-14", "Lunge", "Left knee"):
        assert expected in first, expected

    # the numbers, computed here straight from the estimator's functions
    rec = read_recording([path])
    kin = analyze(rec, side="left")
    cycles = find_cycles("lunge", kin.time_s, kin.flexion_deg, shank_gyr=rec.shank_gyr,
                         q_shank_sensor_segment=kin.q_shank_sensor_segment)
    angles = {"flexion": kin.flexion_deg, "varus": kin.varus_deg, "internal_rotation": kin.internal_rotation_deg}
    stats = cycle_statistics(kin.time_s, angles, cycles, excluded=[3])
    assert len(stats.rows) == 4 and len(sim.truth.repetitions_s) == 4
    printed_lines = lines(pdf)
    digits = [2 if m == "duration_s" else 1 for m in METRICS]

    def p(v, d):          # the API's values are rounded to 4 decimals (backend/services/cycles.py), then printed
        return printed(round(v, 4), d)

    for row in stats.rows:
        status = "excluded" if row["number"] == 3 else "included"
        line = " ".join([str(row["number"]), *(p(row[m], d) for m, d in zip(METRICS, digits, strict=True)), status])
        assert line in printed_lines, line
    mean_line = "Mean (n=3) " + " ".join(p(stats.mean[m], d) for m, d in zip(METRICS, digits, strict=True))
    assert mean_line in printed_lines
    assert ("SD " + " ".join(p(stats.sd[m], d) for m, d in zip(METRICS, digits, strict=True))) in printed_lines
    embedded, missing = font_embedding(pdf)
    assert embedded and not missing

    # pseudonymised: no name, no date of birth
    out2 = tmp_path / "pseudo.pdf"
    r = genulab("report", "--session-csv", str(path), "--side", "left", "--out", str(out2), "--patient",
                "Jan de Vries", "--pseudonym", "P-CLI1", "--date-of-birth", "1970-01-31", "--pseudonymise",
                "--note", "Jan reports no pain.")
    assert r.returncode == 0, r.stderr
    text = "\n".join(pages_text(out2.read_bytes()))
    assert "P-CLI1" in text and "Vries" not in text and "Jan" not in text and "1970-01-31" not in text


@pytest.mark.parametrize("extra, message", [
    (["--date", "yesterday"], "--date: expected an ISO date"),
    (["--date-of-birth", "31.01.1970"], "--date-of-birth: expected an ISO date"),
    (["--exclude", "9"], "--exclude: no repetition 9"),
    (["--pseudonymise"], "--pseudonymise needs --pseudonym"),
])
def test_bad_options_are_exit_2_with_one_line(session_csv, tmp_path, extra, message):
    path, _ = session_csv
    r = genulab("report", "--session-csv", str(path), "--side", "left", "--out", str(tmp_path / "r.pdf"), *extra)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert message in r.stderr and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r.pdf").exists()


def test_bad_files_are_exit_2_with_one_line(tmp_path):
    bad = tmp_path / "notes.csv"
    bad.write_text("a;b;c\n1;2;3\n")
    for args, message in (
        (["--session-csv", str(tmp_path / "missing.csv")], "missing.csv"),
        (["--session-csv", str(bad)], "notes.csv"),
        (["--session-csv", str(bad), "--out", str(tmp_path / "no" / "such" / "r.pdf")], "does not exist"),
    ):
        full = ["report", "--side", "right", *args]
        if "--out" not in args:
            full += ["--out", str(tmp_path / "r.pdf")]
        r = genulab(*full)
        assert r.returncode == 2, (args, r.stderr)
        assert message in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_file_report_prints_the_readers_warning_by_its_code(session_csv, tmp_path):
    """The file-only report passes the warnings' codes: a filled time gap is printed with the table's title
    and meaning, its text below, and on stderr once."""
    import re

    from estimator.warning_codes import WARNING_KINDS

    path, _ = session_csv
    lines_ = path.read_text().splitlines(keepends=True)
    del lines_[400]                                  # one row: a time gap the reader fills
    gap = tmp_path / "gap.csv"
    gap.write_text("".join(lines_))
    out = tmp_path / "gap.pdf"
    r = genulab("report", "--session-csv", str(gap), "--side", "left", "--out", str(out))
    assert r.returncode == 0, r.stderr
    printed = [ln for ln in r.stderr.splitlines() if ln.startswith("warning: ")]
    texts = [ln.removeprefix("warning: ") for ln in printed if "time gap" in ln]
    assert len(texts) == 1 and re.fullmatch(r"time gap after line 400: inserted 1 interpolated sample around "
                                            r"t=\d+\.\d{3} s", texts[0]), printed
    assert len(set(printed)) == len(printed)
    kind = WARNING_KINDS["input_samples_filled"]
    text = " ".join(" ".join(pages_text(out.read_bytes())).split())
    # the detail starts as a sentence in the PDF (issue 14.12, d49c862): "time gap …" → "Time gap …"
    assert f"{kind.title}. {kind.meaning} {texts[0][0].upper() + texts[0][1:]}" in text
