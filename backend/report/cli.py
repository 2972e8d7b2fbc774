"""``genulab report``: a PDF report from a session file, without the service.

The session is read with backend.formats.detect.read_recording, analysed with estimator.analysis.analyze,
its repetitions/strides found with estimator.repetitions.find_cycles — the steps of the service's worker
(backend/services/analysis_jobs.py: run_analysis) — and the numbers shaped by backend.services.cycles.cycles_view
on transient (never stored) session and analysis rows, so the file-only report prints exactly what the
service would print for the same file.
"""

from __future__ import annotations

import argparse
from datetime import UTC, date, datetime
from pathlib import Path

TASKS = ("lunge", "squat", "gait", "other")


class ReportInputError(ValueError):
    """Bad command-line input (the message names the option)."""


def _iso_datetime(text: str | None, option: str) -> datetime | None:
    if text is None:
        return None
    try:
        dt = datetime.fromisoformat(text)
    except ValueError:
        raise ReportInputError(f"{option}: expected an ISO date or time like 2025-03-14 or 2025-03-14T10:30, "
                               f"not {text!r}") from None
    return dt if dt.tzinfo else dt.astimezone()         # a naive time is the local time of this machine


def _iso_date(text: str | None, option: str) -> str | None:
    if text is None:
        return None
    try:
        return date.fromisoformat(text).isoformat()
    except ValueError:
        raise ReportInputError(f"{option}: expected an ISO date like 1961-07-02, not {text!r}") from None


def build_file_report(session_path: str | Path | list, *, side: str, task: str = "lunge", clinic: str = "",
                      patient: str | None = None, pseudonym: str | None = None, date_of_birth: str | None = None,
                      recorded_at: str | None = None, thigh_id: str | None = None, shank_id: str | None = None,
                      note: str = "", clinician: str = "", exclude: tuple[int, ...] = (), include: tuple[int, ...] = (),
                      pseudonymise: bool = False, calibration: dict | None = None, alignment=None,
                      recording=None, fmt: str | None = None):
    """(ReportInput, cycles view) for one session: ``session_path`` is a file or the list of its files;
    ``recording`` (with its ``fmt``) is the session already read — by the command line, the way
    ``genulab analyze`` reads it — else the one file is read here.  ``thigh_id``/``shank_id`` are printed.
    Raises FormatError/RecordingError for a bad file, :class:`ReportInputError` for bad options."""
    # check the options before the science is imported, so a typo is answered at once
    if side not in ("right", "left"):
        raise ReportInputError(f"--side: expected right or left, not {side!r}")
    if task not in TASKS:
        raise ReportInputError(f"--task: expected one of {', '.join(TASKS)}, not {task!r}")
    when = _iso_datetime(recorded_at, "--date")
    dob = _iso_date(date_of_birth, "--date-of-birth")

    from backend.db.models import Analysis, RecordingSession
    from backend.formats.detect import read_recording, sniff
    from backend.report.render import ReportInput
    from backend.services.cycles import age_at, cycles_view
    from backend.services.results import decode_result, encode_result
    from backend.services.uploads import warning_dicts
    from estimator import __version__
    from estimator.analysis import analyze
    from estimator.repetitions import find_cycles, flag_outlier_cycles

    paths = [Path(p) for p in (session_path if isinstance(session_path, (list, tuple)) else [session_path])]
    path = paths[0]
    if recording is None:
        fmt = sniff(path)
        recording = read_recording(paths)
    fmt = fmt or sniff(path)
    kin = analyze(recording, side=side, alignment=alignment)   # a photo alignment sets the real standing pose
    found = find_cycles(task, kin.time_s, kin.flexion_deg, shank_gyr=recording.shank_gyr,
                        q_shank_sensor_segment=kin.q_shank_sensor_segment)
    cycles = [c.to_dict() for c in flag_outlier_cycles(kin.time_s, kin.flexion_deg, kin.flexion_sd_deg, found)]
    numbers = {c["number"] for c in cycles}
    for option, asked in (("--exclude", exclude), ("--include", include)):
        unknown = sorted(set(asked) - numbers)
        if unknown:
            listed = f"1–{max(numbers)}" if numbers else "none"
            raise ReportInputError(f"{option}: no {'stride' if task == 'gait' else 'repetition'} "
                                   f"{', '.join(map(str, unknown))} in {' + '.join(p.name for p in paths)} "
                                   f"(found: {listed})")
    outliers = {c["number"] for c in cycles if c["outlier"]}    # out of the statistics by default, as in the service
    warnings = warning_dicts(list(recording.warnings) + list(kin.quality.warnings))   # as the worker stores them
    # the rows the service would store (never added to a database session)
    sess = RecordingSession(task=task, side=side, format=fmt, thigh_id=thigh_id, shank_id=shank_id,
                            sampling_rate_hz=float(recording.rate_hz), duration_s=float(recording.duration_s),
                            n_samples=int(recording.n_samples))
    analysis = Analysis(result_npz=encode_result(kin), cycles=cycles,
                        excluded_cycles=sorted((set(exclude) | outliers) - set(include)),
                        estimator_version=__version__, quality=kin.quality.to_dict(), warnings=warnings)
    arrays = decode_result(analysis.result_npz)     # the stored float64 result, as the service reads it
    file_date = None
    if when is None:
        when = recording.recorded_at          # the start time the file states (UTC), if it states one
    if when is None:                           # else the file's date: printed as such, never as "Recorded"
        file_date = datetime.fromtimestamp(max(p.stat().st_mtime for p in paths), tz=UTC)
    view = cycles_view(sess, analysis, arrays=arrays, age_years=age_at(dob, when or file_date))
    inp = ReportInput(
        clinic_name=clinic, patient_name=patient, pseudonym=pseudonym or "–", task=task, side=side,
        angles=arrays, cycles=view, sampling_rate_hz=sess.sampling_rate_hz,
        duration_s=sess.duration_s, n_samples=sess.n_samples, estimator_version=__version__,
        date_of_birth=dob, recorded_at=when, file_date=file_date, format=fmt, thigh_id=thigh_id,
        shank_id=shank_id, warnings=warnings, quality=analysis.quality, calibration=calibration,
        clinician_note=note, clinician_name=clinician, pseudonymise=pseudonymise,
        comparison_unavailable="Left vs right needs analysed sessions of both legs in the service "
                               "(GET /api/sessions/{id}/report.pdf); a file-only report has one leg.")
    return inp, view


def add_report_arguments(r: argparse.ArgumentParser) -> None:
    """The report's own options; the input files and their pairing (FILE…, --format, --thigh-id/--shank-id,
    --thigh/--shank, --rate) are ``genulab analyze``'s, added by backend/cli.py."""
    r.add_argument("--session-csv", metavar="SESSION.csv",
                   help="the session file (the same as giving it as FILE; kept for older scripts)")
    r.add_argument("--side", required=True, choices=["right", "left"])
    r.add_argument("--task", default="lunge", choices=list(TASKS), help="default: lunge")
    r.add_argument("--out", required=True, metavar="report.pdf")
    r.add_argument("--clinic", default="", help="clinic name printed in the header")
    r.add_argument("--patient", help="patient name")
    r.add_argument("--pseudonym", help="pseudonymous patient id")
    r.add_argument("--date-of-birth", metavar="YYYY-MM-DD")
    r.add_argument("--date", metavar="ISO", help="when the session was recorded (default: the start time the "
                                                 "file states; else the file's date is printed as such)")
    r.add_argument("--note", default="", help="the clinician's note")
    r.add_argument("--clinician", default="", help="clinician's name for the signature line")
    r.add_argument("--exclude", type=int, action="append", default=[], metavar="N",
                   help="leave repetition/stride N out of the statistics (repeatable)")
    r.add_argument("--include", type=int, action="append", default=[], metavar="N",
                   help="keep repetition/stride N in the statistics although it is flagged as an outlier "
                        "(outliers are left out by default; repeatable)")
    r.add_argument("--alignment", metavar="JSON",
                   help="photo alignment from 'genulab align' (the report then shows the real standing angles)")
    r.add_argument("--pseudonymise", action="store_true",
                   help="leave the name, date of birth and record number out (the pseudonym identifies)")


def read_session(args: argparse.Namespace):
    """(paths, format, Recording, thigh id, shank id) of the input arguments, read by ``genulab analyze``'s
    code (backend/cli.py ``_read_input``: the same formats, the same pairing rule, the same messages).

    For an open CSV session, which holds both sensors, ``--thigh-id``/``--shank-id`` are only printed (as
    the service treats them); for per-sensor exports they pick the files, and the device ids printed are
    those of the files chosen."""
    from backend.cli import _read_input
    from backend.formats.detect import sniff

    if args.session_csv:
        args.inputs = [args.session_csv, *args.inputs]
    files = list(args.inputs) + [f for f in (args.thigh, args.shank) if f and f not in args.inputs]
    if not files:
        raise ReportInputError("no input file (give FILE, or --thigh FILE --shank FILE)")
    fmt = args.format if args.format != "auto" else sniff(files[0])
    if fmt == "csv":
        labels = (args.thigh_id, args.shank_id)
        recording = _read_input(argparse.Namespace(**{**vars(args), "thigh_id": None, "shank_id": None}))
        return [Path(f) for f in files], fmt, recording, *labels
    recording = _read_input(args)
    return [Path(f) for f in files], fmt, recording, *_device_ids(args, fmt, files)


def _device_ids(args: argparse.Namespace, fmt: str, files: list[str]) -> tuple[str | None, str | None]:
    """The thigh's and the shank's device ids as the pairing chose them (printed in the report)."""
    thigh_id, shank_id = args.thigh_id, args.shank_id
    if fmt not in ("xsens-txt", "xsens-dot") or (thigh_id and shank_id):
        return thigh_id, shank_id
    from backend.formats.detect import describe_sensor_files
    from backend.formats.errors import FormatError

    try:
        if args.thigh and args.shank:
            pair = describe_sensor_files([args.thigh, args.shank])
            return pair.sensors[0].device_id, pair.sensors[1].device_id
        pair = describe_sensor_files(files)
    except FormatError:                # already read once without error; nothing more to print then
        return thigh_id, shank_id
    ids = [s.device_id for s in pair.sensors]
    if not (thigh_id or shank_id):
        return (ids[pair.thigh], ids[pair.shank]) if pair.thigh is not None else (None, None)
    given = (thigh_id or shank_id).strip().lower()
    others = [i for i in ids if i and i.lower() != given]
    other = others[0] if len(ids) == 2 and len(others) == 1 else None
    return (thigh_id, other) if thigh_id else (other, shank_id)


def run(args: argparse.Namespace) -> int:
    """The command; returns the exit code (bad input raises, see backend/cli.py)."""
    import sys

    from backend.report.render import ReportError, ReportUnavailable, render_report

    out = Path(args.out)
    if out.is_dir():
        raise ReportInputError(f"--out: {out} is a directory")
    if not out.parent.exists():
        raise ReportInputError(f"--out: the folder {out.parent} does not exist")
    if args.pseudonymise and not args.pseudonym:
        raise ReportInputError("--pseudonymise needs --pseudonym (the id that identifies the patient instead)")
    alignment = None
    if args.alignment:
        from backend.photo.alignment_file import read_alignment_for_leg

        alignment = read_alignment_for_leg(args.alignment, args.side)   # FormatError: one line, exit 2
    paths, fmt, recording, thigh_id, shank_id = read_session(args)
    inp, view = build_file_report(paths, side=args.side, task=args.task, clinic=args.clinic,
                                  patient=args.patient, pseudonym=args.pseudonym,
                                  date_of_birth=args.date_of_birth, recorded_at=args.date,
                                  thigh_id=thigh_id, shank_id=shank_id, note=args.note,
                                  clinician=args.clinician, exclude=tuple(args.exclude), include=tuple(args.include),
                                  pseudonymise=args.pseudonymise, alignment=alignment, recording=recording, fmt=fmt)
    try:
        pdf = render_report(inp)
    except ReportError as exc:
        raise ReportInputError(str(exc)) from None
    except ReportUnavailable as exc:
        print(f"genulab report: {exc}", file=sys.stderr)
        return 1
    try:
        out.write_bytes(pdf)
    except OSError as exc:
        raise ReportInputError(f"--out: cannot write {out} ({exc.strerror})") from None
    for w in inp.warnings:
        print(f"warning: {w['text']}", file=sys.stderr)
    n = len(view["rows"])
    print(f"wrote {out} ({len(pdf) // 1024} kB; {n} {'strides' if view['kind'] == 'stride' else 'repetitions'}"
          f", {len(view['included'])} in the statistics)")
    return 0
