"""The ``genulab`` command line.

Exit codes: 0 success, 2 bad input (a one-line reason on stderr, never a traceback), 1 internal error.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_OK = 0
EXIT_BAD_INPUT = 2


from backend.cli_errors import CliInputError  # noqa: E402,F401 - re-exported: subcommands raise it


def _cmd_simulate(args: argparse.Namespace) -> int:
    from backend.formats.open_csv import write_session_csv, write_truth_csv
    from estimator.simulate import StandingPose, simulate

    standing = None
    if args.standing_flexion or args.standing_varus:
        standing = StandingPose(flexion_deg=args.standing_flexion, varus_deg=args.standing_varus)
    try:
        sim = simulate(args.task, side=args.side, noise=args.noise, mount=args.mount, seed=args.seed,
                       rate_hz=args.rate, soft_tissue=args.soft_tissue, duration_s=args.duration, standing=standing)
    except ValueError as exc:
        raise CliInputError(str(exc)) from None
    write_session_csv(args.out, sim.recording)
    if args.truth:
        write_truth_csv(args.truth, sim.truth)
    print(f"wrote {args.out} ({sim.recording.n_samples} samples at {sim.recording.rate_hz:.0f} Hz,"
          f" {sim.recording.duration_s:.1f} s)" + (f" and {args.truth}" if args.truth else ""))
    return EXIT_OK


def _read_input(args: argparse.Namespace):
    """The Recording named by the input arguments (any format; see backend/formats/detect.py)."""
    from backend.formats.detect import read_recording

    if (args.thigh_id or args.shank_id) and (args.thigh or args.shank):
        raise CliInputError("give either --thigh-id/--shank-id or --thigh/--shank, not both")
    if not args.inputs and not (args.thigh and args.shank):
        raise CliInputError("no input file (give FILE, or --thigh FILE --shank FILE)")
    if args.rate is not None and not (args.rate > 0):
        raise CliInputError(f"--rate must be a positive number of Hz, not {args.rate:g}")
    return read_recording(args.inputs, fmt=args.format, thigh_id=args.thigh_id, shank_id=args.shank_id,
                          thigh=args.thigh, shank=args.shank, rate_hz=args.rate)


def _print_warnings(warnings, printed: set, file=None) -> None:
    """``warning: <text>`` for each :class:`~estimator.warning_codes.AnalysisWarning` whose (code, text) is
    not in ``printed`` yet (to stderr unless ``file`` says otherwise); adds them to ``printed``."""
    for w in warnings:
        if (w.code, w.text) not in printed:
            printed.add((w.code, w.text))
            print(f"warning: {w.text}", file=file or sys.stderr)


def _cmd_analyze(args: argparse.Namespace) -> int:
    # read (and reject bad input) before importing the science, so errors come fast
    alignment = None
    if args.alignment:
        from backend.photo.alignment_file import read_alignment_for_leg

        alignment = read_alignment_for_leg(args.alignment, args.side)
    recording = _read_input(args)
    printed: set = set()
    _print_warnings(recording.warnings, printed)

    from backend.formats.angles_csv import write_angles_csv
    from estimator.analysis import analyze

    kin = analyze(recording, side=args.side, alignment=alignment)
    write_angles_csv(args.out, kin)
    if args.summary:
        Path(args.summary).write_text(json.dumps(kin.quality.to_dict(), indent=2))
    _print_warnings(kin.quality.warnings, printed)      # the reader's again among them: printed once
    print(_summary_table(kin))
    q = kin.quality
    if q.standing_angles_deg is not None:
        f, v, r = q.standing_angles_deg
        how = "photo alignment" if q.calibration == "photo" else "default calibration: 0 by construction"
        print(f"standing: flexion {f:.1f}°, varus {v:.1f}°, internal rotation {r:.1f}° ({how})")
    return EXIT_OK


def _cmd_align(args: argparse.Namespace) -> int:
    from backend.photo.alignment_file import write_alignment
    from backend.photo.errors import PhotoError
    from backend.photo.palette import parse_palette
    from backend.photo.pipeline import align_photos, analyse_photo, problems_message

    try:
        palette = parse_palette(args.palette)
        results = []
        for view, path, roll in (("side", args.side_photo, args.side_roll),
                                 ("front", args.front_photo, args.front_roll)):
            data = Path(path).read_bytes()
            results.append(analyse_photo(data, view, args.leg, name=f"{view} photo {path}", file=Path(path).name,
                                         facing=args.facing if view == "side" else None, roll_deg=roll,
                                         palette=palette, refuse_implausible=True, wording="cli"))
    except PhotoError as exc:
        raise CliInputError(str(exc)) from None
    except IsADirectoryError as exc:
        raise CliInputError(f"{exc.filename}: is a directory, not a photo") from None
    if args.annotated_dir:
        out = Path(args.annotated_dir)
        out.mkdir(parents=True, exist_ok=True)
        for r in results:
            (out / f"{r.view}_annotated.jpg").write_bytes(r.annotated)
    side, front = results
    if not (side.ok and front.ok):
        where = f" (annotated images in {args.annotated_dir})" if args.annotated_dir else \
            " (--annotated-dir DIR shows what was found)"
        raise CliInputError(problems_message(results) + where)
    doc = align_photos(side, front, args.leg)
    write_alignment(args.out, doc)
    for note in doc["notes"]:
        print(f"note: {note}", file=sys.stderr)
    print(f"{'segment':<8}{'sagittal °':>12}{'frontal °':>11}{'confidence':>12}")
    for seg in ("thigh", "shank"):
        d = doc[seg]
        print(f"{seg:<8}{d['sagittal_tilt_deg']:12.1f}{d['frontal_tilt_deg']:11.1f}{d['confidence']:12.2f}")
    st = doc["standing_angles_deg"]
    print(f"standing knee from the photos: flexion {st['flexion']:.1f}°, varus {st['varus']:.1f}°")
    print(f"wrote {args.out}")
    return EXIT_OK


def _cmd_convert(args: argparse.Namespace) -> int:
    from backend.formats.open_csv import write_session_csv

    recording = _read_input(args)
    write_session_csv(args.out, recording)
    _print_warnings(recording.warnings, set())
    print(f"wrote {args.out} ({recording.n_samples} samples at {recording.rate_hz:.4g} Hz, "
          f"{recording.duration_s:.1f} s) from {recording.source}")
    return EXIT_OK


def _summary_table(kin) -> str:
    import numpy as np

    rows = [("flexion", kin.flexion_deg, kin.flexion_sd_deg), ("varus", kin.varus_deg, kin.varus_sd_deg),
            ("internal rotation", kin.internal_rotation_deg, kin.internal_rotation_sd_deg)]
    lines = [f"{'angle':<18}{'min °':>8}{'max °':>8}{'range °':>9}{'mean sd °':>11}"]
    for name, a, sd in rows:
        lines.append(f"{name:<18}{np.min(a):8.1f}{np.max(a):8.1f}{np.ptp(a):9.1f}{np.mean(sd):11.2f}")
    return "\n".join(lines)


def _cmd_demo(args: argparse.Namespace) -> int:
    import numpy as np

    from backend.formats.angles_csv import write_angles_csv
    from backend.formats.open_csv import write_session_csv, write_truth_csv
    from estimator.analysis import analyze
    from estimator.simulate import simulate

    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    print("genulab demo: simulating a 5-repetition lunge of the right knee (Xsens MTw-class noise)…")
    sim = simulate("lunge", side="right", noise="mtw", seed=1)
    write_session_csv(out / "lunge_session.csv", sim.recording)
    write_truth_csv(out / "lunge_truth.csv", sim.truth)
    kin = analyze(sim.recording, side="right")
    write_angles_csv(out / "lunge_angles.csv", kin)
    print(_summary_table(kin))
    err = {
        "flexion": kin.flexion_deg - sim.truth.flexion_deg,
        "varus": kin.varus_deg - sim.truth.varus_deg,
        "internal rotation": kin.internal_rotation_deg - sim.truth.internal_rotation_deg,
    }
    print("error against the simulation's truth: "
          + ", ".join(f"{k} RMSE {np.sqrt(np.mean(v ** 2)):.2f}°" for k, v in err.items()))
    _print_warnings(kin.quality.warnings, set(), file=sys.stdout)
    print(f"wrote {out / 'lunge_session.csv'}, {out / 'lunge_truth.csv'} and {out / 'lunge_angles.csv'}")
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    from backend.report.cli import ReportInputError, run

    try:
        return run(args)
    except ReportInputError as exc:
        raise CliInputError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="genulab", description="Knee kinematics from two IMUs.")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="simulate a lunge, analyse it, print a summary, write CSVs")
    d.add_argument("--out-dir", default="genulab-demo")
    d.set_defaults(func=_cmd_demo)

    s = sub.add_parser("simulate", help="write a simulated session with known truth")
    s.add_argument("--task", required=True,
                   choices=["lunge", "squat", "gait", "gait_turns", "bench", "long_walk"])
    s.add_argument("--side", default="right", choices=["right", "left"])
    s.add_argument("--noise", default="mtw", choices=["none", "mtw", "lowcost"])
    s.add_argument("--mount", default="lateral", choices=["lateral", "random"])
    s.add_argument("--soft-tissue", action="store_true", help="add soft-tissue sensor wobble")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--rate", type=float, default=120.0, help="output rate, Hz")
    s.add_argument("--duration", type=float, default=None, help="seconds (default per task)")
    s.add_argument("--standing-flexion", type=float, default=0.0, metavar="DEG",
                   help="knee flexion in the standing pose (a flexion contracture), degrees")
    s.add_argument("--standing-varus", type=float, default=0.0, metavar="DEG",
                   help="knee varus in the standing pose (valgus < 0), degrees")
    s.add_argument("--out", required=True)
    s.add_argument("--truth")
    s.set_defaults(func=_cmd_simulate)

    a = sub.add_parser("analyze", help="knee angles with uncertainty from a session (open CSV or Xsens)")
    _input_arguments(a)
    a.add_argument("--side", required=True, choices=["right", "left"])
    a.add_argument("--out", required=True)
    a.add_argument("--summary")
    a.add_argument("--alignment", metavar="JSON",
                   help="photo alignment from 'genulab align' (the standing pose then keeps its real angles)")
    a.set_defaults(func=_cmd_analyze)

    al = sub.add_parser("align", help="segment tilts from a side and a front photo with coloured skin markers")
    al.add_argument("--leg", required=True, choices=["right", "left"], help="the measured leg")
    al.add_argument("--side-photo", required=True, metavar="JPG", help="photo from the lateral side of the leg")
    al.add_argument("--front-photo", required=True, metavar="JPG", help="photo from the front")
    al.add_argument("--out", required=True, metavar="JSON", help="the alignment file to write")
    al.add_argument("--annotated-dir", metavar="DIR", help="write side_annotated.jpg and front_annotated.jpg here")
    al.add_argument("--facing", choices=["right", "left"],
                    help="the image edge the patient faces in the side photo (default: right leg right, left leg left)")
    al.add_argument("--side-roll", type=float, metavar="DEG",
                    help="camera roll of the side photo (true down's angle from the image's down, counter-clockwise "
                         "on screen); default: the image vertical is true vertical")
    al.add_argument("--front-roll", type=float, metavar="DEG", help="camera roll of the front photo")
    al.add_argument("--palette", metavar="SPEC",
                    help="marker colours, e.g. hip=blue,knee=green,ankle=magenta (names or hue ranges START-END°)")
    al.set_defaults(func=_cmd_align)

    c = sub.add_parser("convert", help="write any supported input (Xsens exports, …) as an open-CSV session")
    _input_arguments(c)
    c.add_argument("--out", required=True, help="the open-CSV session to write")
    c.set_defaults(func=_cmd_convert)

    rp = sub.add_parser("report", help="a PDF knee kinematics report from a session's files (no service needed)")
    _input_arguments(rp)                  # the same inputs and pairing as analyze
    from backend.report.cli import add_report_arguments
    add_report_arguments(rp)
    rp.set_defaults(func=_cmd_report)

    from backend.devices.commands import add_device_commands  # record, fake-device (live Xsens devices)
    add_device_commands(sub)
    from backend.service_commands import add_service_commands  # serve, worker, create-user
    add_service_commands(sub)
    return p


def _input_arguments(p: argparse.ArgumentParser) -> None:
    """The input options shared by analyze, convert and report (formats: docs/formats.md)."""
    p.add_argument("inputs", nargs="*", metavar="FILE",
                   help="an open-CSV session, or the Xsens files of the thigh and the shank sensor")
    p.add_argument("--format", default="auto", choices=["auto", "csv", "xsens-txt", "xsens-dot", "mtb"],
                   help="input format (default: detected from the content)")
    p.add_argument("--thigh-id", metavar="ID", help="device id of the thigh sensor (Xsens: 00B4227B, DOT tag)")
    p.add_argument("--shank-id", metavar="ID", help="device id of the shank sensor")
    p.add_argument("--thigh", metavar="FILE", help="the thigh sensor's file (instead of --thigh-id)")
    p.add_argument("--shank", metavar="FILE", help="the shank sensor's file (instead of --shank-id)")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="sampling rate for Xsens exports that do not state it (MT Manager 2019 and later)")


def main(argv: list[str] | None = None) -> int:
    from backend.formats.errors import FormatError
    from estimator.recording import RecordingError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (FormatError, RecordingError, CliInputError) as exc:
        print(f"genulab {args.command}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except FileNotFoundError as exc:
        print(f"genulab {args.command}: {exc.filename}: no such file", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
