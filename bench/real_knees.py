"""Real-knee plausibility bench: genulab (and the qmt/vqf peer, bench/peer_qmt.py) on real human thigh/shank
recordings that have NO ground truth.

Nothing here measures accuracy.  Per recording the bench prints what genulab found (angle ranges, mean ± sd,
warnings, hinge misfit, standing window), the peer's flexion and the RMS difference between the two flexion
curves after removing their mean difference — *agreement, not accuracy* — and a plausibility verdict against
broad human limits (printed, never asserted): flexion 5th–95th percentiles within −10…160°, varus within ±15°,
internal rotation within ±30°.

Data: ``$GENULAB_SHARED/data/realdata/`` (default ``shared`` next to the repository; read in place, never
copied; see each folder's PROVENANCE.md):

* ``imt_knee_tracking/knee_tracking1`` and ``knee_tracking2`` — Movella DOT CSV ("Inertial data Mode - Rate
  Quantities (with mag)"), DeviceTag Femur (→ thigh) and Tibia (→ shank), 60 Hz, Acc in m/s², Gyr in deg/s,
  read with ``backend.formats.xsens_dot.read_xsens_dot_pair`` (rad/s; paired on the synchronised
  SampleTimeFine; the PacketCounters of a pair are offset by one).  The leg (left/right) is not documented:
  analysed as the right leg (varus and rotation signs flip for a left leg; the plausibility limits are
  symmetric).
* ``opensim_core_xsens_apdm/MT_*.txt`` — Xsens MTw pair, MT Manager text exports, 100 Hz, read with
  ``backend.formats.xsens_txt.read_xsens_txt_pair`` (SI units: m/s², rad/s; matched on PacketCounter).  The
  labels 00B4227B → thigh, 00B421AF → shank come only from OpenSim's unit test; leg side and mounting are not
  documented (analysed as right).
* ``qmt_full_body/full_body_example_data.mat`` — 16 IMUs at 100 Hz (acc m/s², gyr rad/s, one uniform time base
  ``t`` = 40.00…139.99 s, shifted to start at 0): right knee = upper_leg_right + lower_leg_right, left knee =
  upper_leg_left + lower_leg_left (side="left").  Sensor-to-segment mounting is not given.

genulab is warmed up once (numba JIT / cache load) before the timed runs.  The peer is given genulab's standing
window (``kin.quality.standing_window_s``), since there is no truth to take it from.

Cautions, printed with the verdict (they do not change it; the range limits alone cannot see them):
* the neutral pose is far (> 30°) from the recording's typical posture — per segment, the gravity direction in the
  standing window vs the median gravity direction of the whole recording (raw data only).  A seated start makes
  every angle relative to sitting: the flexion curve is then offset by ~90° or inverted, yet within the limits;
* genulab's flexion axis is < 45° from the vertical in that pose (≈ 90° for a standing knee);
* the mean angles over the standing window are not ≈ 0 (they are 0 by construction for a clean hinge);
* the hinge misfit (``axis_gyro_residual_rad_s`` / the larger ``excitation_*_rad_s``) is above genulab's warning;
* more than 30 % of a sensor's gyro power (mean removed) lies above 5 Hz: vibration or a wobbling mount, not
  segment motion (genulab itself then band-limits its inputs and warns, see docs/method.md §3.1).
When the hinge misfit warns, genulab is also run, as a *diagnostic only*, on the inputs low-passed at 4 Hz
(4th-order Butterworth, zero phase; ``--lowpass-diagnostic HZ``, 0 = off): if that removes the misfit, the cause
is vibration above the band, not the sensor placement.  It is not what genulab does and not a result.

Run: ``python bench/real_knees.py`` (all recordings, about 10 s on 2 cores), ``--only dot1,qmt_right``,
``--no-peer``, ``--lowpass-diagnostic 0``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from accuracy import run_peer  # noqa: E402 - the same peer call (and failure handling) as the accuracy bench

from estimator.recording import Recording, units_problem  # noqa: E402

REALDATA = Path("data") / "realdata"
# plausibility limits (degrees) on the 5th–95th percentiles of each angle; printed, never asserted
FLEXION_LIMITS = (-10.0, 160.0)
VARUS_LIMIT = 15.0
ROTATION_LIMIT = 30.0
PCT = (5.0, 95.0)
# cautions (data-only or quality figures; printed with the verdict, they do not change it)
POSE_CAUTION_DEG = 30.0  # neutral-pose gravity this far from the recording's median gravity direction
AXIS_TILT_CAUTION_DEG = 45.0  # flexion axis closer than this to the vertical in the neutral pose
STANDING_ANGLE_CAUTION_DEG = 5.0  # |mean angle| over the standing window (0 by construction for a hinge)
HF_HZ = 5.0  # human segment motion is mostly below this: gyro power above it is vibration / wobble
HF_CAUTION = 0.3  # share of a sensor's gyro power above HF_HZ
LOWPASS_DIAGNOSTIC_HZ = 4.0  # diagnostic re-run on low-passed inputs when the hinge misfit warns (0: off)


def shared_dir() -> Path:
    return Path(os.environ.get("GENULAB_SHARED", Path(__file__).resolve().parents[2] / "shared"))


@dataclass
class Loaded:
    rec: Recording
    notes: list[str] = field(default_factory=list)  # labels, units, time base: what was inferred / done
    caveats: list[str] = field(default_factory=list)  # what is uncertain about the data


@dataclass(frozen=True)
class Case:
    key: str
    title: str
    side: str
    side_note: str
    load: Callable[[Path], Loaded]


# --------------------------------------------------------------------------------------------------------------
# loaders


def load_dot(folder: Path) -> Loaded:
    from backend.formats.xsens_dot import read_xsens_dot_pair

    rec = read_xsens_dot_pair(thigh=folder / "femur.csv", shank=folder / "tibia.csv")
    notes = ["read with backend.formats.xsens_dot.read_xsens_dot_pair ('Rate Quantities' mode: Acc m/s², Gyr "
             "deg/s → rad/s): DeviceTag Femur → thigh, Tibia → shank; samples matched on the synchronised "
             "SampleTimeFine by the reader"
             + (f"; reader: {'; '.join(w.text for w in rec.warnings)}" if rec.warnings else "")]
    caveats = ["leg side not documented (analysed as right: varus/rotation signs flip for a left leg)",
               "sensor mounting on the segments not documented"]
    return Loaded(rec, notes, caveats)


MTW_THIGH = "MT_012005D6_031-000_00B4227B.txt"
MTW_SHANK = "MT_012005D6_031-000_00B421AF.txt"


def load_mtw(folder: Path) -> Loaded:
    from backend.formats.xsens_txt import read_xsens_txt_pair

    rec = read_xsens_txt_pair(thigh=folder / MTW_THIGH, shank=folder / MTW_SHANK)
    notes = [f"read with backend.formats.xsens_txt.read_xsens_txt_pair: thigh = {MTW_THIGH[-12:-4]}, shank = "
             f"{MTW_SHANK[-12:-4]}; SI as exported (Acc m/s², Gyr rad/s; reader's unit check passed); samples "
             "matched on PacketCounter by the reader"
             + (f"; reader warnings: {'; '.join(w.text for w in rec.warnings)}" if rec.warnings else "; no holes")]
    caveats = ["thigh/shank labels only from OpenSim's unit test (testXsensDataReader), not otherwise documented",
               "leg side not documented (analysed as right: varus/rotation signs flip for a left leg)"]
    return Loaded(rec, notes, caveats)


def load_qmt(path: Path, side: str) -> Loaded:
    from scipy.io import loadmat

    m = loadmat(str(path), squeeze_me=True, struct_as_record=False)
    t = np.asarray(m["t"], float).ravel()
    thigh, shank = m[f"upper_leg_{side}"], m[f"lower_leg_{side}"]
    dt = np.diff(t)
    notes = [f"upper_leg_{side} → thigh, lower_leg_{side} → shank; acc m/s², gyr rad/s as stored (median |acc| "
             f"{np.median(np.linalg.norm(thigh.acc, axis=1)):.2f} / {np.median(np.linalg.norm(shank.acc, axis=1)):.2f}"
             f" m/s²); one time base t = {t[0]:.2f}…{t[-1]:.2f} s, steps {dt.min() * 1e3:.3f}–{dt.max() * 1e3:.3f}"
             " ms: used as is, shifted to start at 0; no resampling"]
    rec = Recording(time_s=t - t[0], thigh_acc=np.asarray(thigh.acc, float), thigh_gyr=np.asarray(thigh.gyr, float),
                    shank_acc=np.asarray(shank.acc, float), shank_gyr=np.asarray(shank.gyr, float),
                    source=f"{path.name} ({side} leg)")
    caveats = ["sensor-to-segment mounting not given (qmt's example uses hand-tuned orientations)"]
    return Loaded(rec, notes, caveats)


CASES = (
    Case("dot1", "imt_knee_tracking/knee_tracking1 (Movella DOT femur + tibia)", "right", "assumed, not documented",
         lambda root: load_dot(root / "imt_knee_tracking" / "knee_tracking1")),
    Case("dot2", "imt_knee_tracking/knee_tracking2 (Movella DOT femur + tibia)", "right", "assumed, not documented",
         lambda root: load_dot(root / "imt_knee_tracking" / "knee_tracking2")),
    Case("mtw", "opensim_core_xsens_apdm (Xsens MTw pair)", "right", "assumed, not documented",
         lambda root: load_mtw(root / "opensim_core_xsens_apdm")),
    Case("qmt_right", "qmt_full_body right knee (upper/lower_leg_right)", "right", "from the segment names",
         lambda root: load_qmt(root / "qmt_full_body" / "full_body_example_data.mat", "right")),
    Case("qmt_left", "qmt_full_body left knee (upper/lower_leg_left)", "left", "from the segment names",
         lambda root: load_qmt(root / "qmt_full_body" / "full_body_example_data.mat", "left")),
)


# --------------------------------------------------------------------------------------------------------------
# figures


def _pct(x: np.ndarray) -> tuple[float, float]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan")
    lo, hi = np.percentile(x, PCT)
    return float(lo), float(hi)


def _angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _window(rec: Recording, window_s: tuple[float, float]) -> np.ndarray:
    return (rec.time_s >= window_s[0]) & (rec.time_s <= window_s[1])


def calibration_pose_check(rec: Recording, window_s: tuple[float, float]) -> dict[str, float]:
    """Per segment, the angle [deg] between the gravity direction in the calibration ("standing") window and the
    sensor's median gravity direction over the whole recording (unit specific force, component-wise median).  A
    large angle means the neutral pose was not the recording's typical posture (e.g. a seated start before a
    standing task), so the angles are relative to an unusual pose.  Data only, no estimator output."""
    st = _window(rec, window_s)
    out = {}
    for seg in ("thigh", "shank"):
        acc = getattr(rec, f"{seg}_acc")
        u = acc / np.linalg.norm(acc, axis=1, keepdims=True)
        out[seg] = _angle_between_deg(acc[st].mean(axis=0), np.median(u, axis=0))
    return out


def axis_tilt_check(rec: Recording, window_s: tuple[float, float], axis_thigh, axis_shank) -> dict[str, float]:
    """Per segment, the angle [deg, 0–90] between genulab's flexion axis and the vertical (mean specific force) in
    the calibration window: ≈ 90° for a standing knee (horizontal axis); small = axis near vertical."""
    st = _window(rec, window_s)
    out = {}
    for seg, axis in (("thigh", axis_thigh), ("shank", axis_shank)):
        a = _angle_between_deg(np.asarray(axis, float), getattr(rec, f"{seg}_acc")[st].mean(axis=0))
        out[seg] = min(a, 180.0 - a)
    return out


def hf_share(gyr: np.ndarray, rate_hz: float) -> float:
    """Share of the gyro power (mean removed, three axes summed) above ``HF_HZ``: the estimator's own
    vibration figure (estimator.conditioning.vibration), which genulab acts on above 25 % and 1 rad/s RMS."""
    from estimator.conditioning import vibration

    return vibration(gyr, rate_hz, HF_HZ)[0]


def lowpassed(rec: Recording, cutoff_hz: float) -> Recording:
    """The recording with all four signals low-passed (4th-order Butterworth, zero phase) — diagnostic only."""
    from scipy.signal import butter, sosfiltfilt

    sos = butter(4, cutoff_hz, fs=rec.rate_hz, output="sos")

    def f(x: np.ndarray) -> np.ndarray:
        return sosfiltfilt(sos, x, axis=0)

    return Recording(time_s=rec.time_s, thigh_acc=f(rec.thigh_acc), thigh_gyr=f(rec.thigh_gyr),
                     shank_acc=f(rec.shank_acc), shank_gyr=f(rec.shank_gyr), warnings=rec.warnings,
                     source=f"{rec.source} low-passed at {cutoff_hz:g} Hz")


def agreement(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(RMS of a − b after removing the mean difference, mean difference) over samples where both are finite."""
    ok = np.isfinite(a) & np.isfinite(b)
    if not np.any(ok):
        return float("nan"), float("nan")
    d = a[ok] - b[ok]
    return float(np.sqrt(np.mean((d - d.mean()) ** 2))), float(d.mean())


def verdict(flex: tuple[float, float], var: tuple[float, float], rot: tuple[float, float]) -> tuple[bool, list[str]]:
    """Plausible if the 5th–95th percentiles of all three angles are inside the limits; else the reasons."""
    reasons = []
    if not all(np.isfinite(v) for v in (*flex, *var, *rot)):
        return False, ["non-finite angles"]
    if flex[0] < FLEXION_LIMITS[0]:
        reasons.append(f"flexion p5 {flex[0]:.0f}° < {FLEXION_LIMITS[0]:.0f}° (hyperextension)")
    if flex[1] > FLEXION_LIMITS[1]:
        reasons.append(f"flexion p95 {flex[1]:.0f}° > {FLEXION_LIMITS[1]:.0f}°")
    if max(abs(var[0]), abs(var[1])) > VARUS_LIMIT:
        reasons.append(f"varus p5..p95 {var[0]:.0f}..{var[1]:.0f}° outside ±{VARUS_LIMIT:.0f}°")
    if max(abs(rot[0]), abs(rot[1])) > ROTATION_LIMIT:
        reasons.append(f"rotation p5..p95 {rot[0]:.0f}..{rot[1]:.0f}° outside ±{ROTATION_LIMIT:.0f}°")
    return not reasons, reasons


def run_genulab(rec: Recording, side: str) -> dict:
    from estimator.analysis import EstimatorSettings, analyze

    t0 = time.perf_counter()
    kin = analyze(rec, side=side)
    elapsed = time.perf_counter() - t0
    q = kin.quality
    return {"kin": kin, "time_s": elapsed, "hinge_misfit": q.hinge_misfit,
            "hinge_misfit_warning": EstimatorSettings().hinge_misfit_warning}


def _rng(p: tuple[float, float]) -> str:
    return f"{p[0]:6.1f} .. {p[1]:6.1f}°"


def _vec(v) -> str:
    return "(" + ", ".join(f"{x:+.2f}" for x in v) + ")"


def _print_genulab(g: dict, rec: Recording, indent: str = "    ") -> dict:
    """Print genulab's figures for one run; return them (ranges, checks, cautions)."""
    kin, q = g["kin"], g["kin"].quality
    flex, var, rot = kin.flexion_deg, kin.varus_deg, kin.internal_rotation_deg
    pf, pv, pr = _pct(flex), _pct(var), _pct(rot)
    print(f"{indent}flexion  p5..p95 {_rng(pf)}  (range {pf[1] - pf[0]:5.1f}°)  min {np.nanmin(flex):6.1f}°  "
          f"max {np.nanmax(flex):6.1f}°  mean {np.nanmean(flex):6.1f} ± {np.nanstd(flex):5.1f}°  "
          f"(mean sd band {np.nanmean(kin.flexion_sd_deg):.1f}°)")
    print(f"{indent}varus    p5..p95 {_rng(pv)}  (range {pv[1] - pv[0]:5.1f}°)  mean {np.nanmean(var):6.1f} ± "
          f"{np.nanstd(var):5.1f}°  (mean sd band {np.nanmean(kin.varus_sd_deg):.1f}°)")
    print(f"{indent}int.rot. p5..p95 {_rng(pr)}  (range {pr[1] - pr[0]:5.1f}°)  mean {np.nanmean(rot):6.1f} ± "
          f"{np.nanstd(rot):5.1f}°  (mean sd band {np.nanmean(kin.internal_rotation_sd_deg):.1f}°)")
    ws = q.standing_window_s
    pose = calibration_pose_check(rec, ws)
    tilt = axis_tilt_check(rec, ws, q.joint_axis_thigh, q.joint_axis_shank)
    sa = q.standing_angles_deg or (float("nan"),) * 3
    print(f"{indent}standing window {'FOUND' if q.standing_found else 'NOT found (quietest 1 s used)'}: "
          f"{ws[0]:.2f}..{ws[1]:.2f} s; mean angles there (0 for a hinge) {sa[0]:+.1f} / {sa[1]:+.1f} / "
          f"{sa[2]:+.1f}°")
    print(f"{indent}neutral pose: its gravity vs the recording's median gravity direction thigh {pose['thigh']:.0f}°, "
          f"shank {pose['shank']:.0f}°; flexion axis vs vertical there thigh {tilt['thigh']:.0f}°, shank "
          f"{tilt['shank']:.0f}° (≈ 90° for a standing knee)")
    print(f"{indent}hinge misfit {g['hinge_misfit']:.3f} (axis gyro residual {q.axis_gyro_residual_rad_s:.3f} rad/s / "
          f"excitation thigh {q.excitation_thigh_rad_s:.3f}, shank {q.excitation_shank_rad_s:.3f} rad/s; warning "
          f"above {g['hinge_misfit_warning']:.2f}); joint-centre misfit {q.joint_center_misfit:.2f}")
    print(f"{indent}axes (sensor coords): thigh {_vec(q.joint_axis_thigh)}, shank {_vec(q.joint_axis_shank)}; "
          f"centres [m]: thigh {_vec(q.joint_center_thigh_m)}, shank {_vec(q.joint_center_shank_m)}")
    cautions = []
    if max(pose.values()) > POSE_CAUTION_DEG:
        cautions.append(f"neutral pose {max(pose.values()):.0f}° from the typical {max(pose, key=pose.get)} posture: "
                        "the zero of every angle sits in an unusual pose (seated?), the flexion curve may be offset "
                        "or inverted")
    if min(tilt.values()) < AXIS_TILT_CAUTION_DEG:
        cautions.append(f"flexion axis {min(tilt.values()):.0f}° from vertical in the neutral pose "
                        f"({min(tilt, key=tilt.get)}): not a standing knee, or the axis is misidentified")
    if np.nanmax(np.abs(sa)) > STANDING_ANGLE_CAUTION_DEG:
        cautions.append(f"angles not ≈ 0 in the standing window (max |mean| {np.nanmax(np.abs(sa)):.0f}°)")
    if g["hinge_misfit"] > g["hinge_misfit_warning"]:
        cautions.append(f"hinge misfit {g['hinge_misfit']:.2f} > {g['hinge_misfit_warning']:.2f}")
    return {"flex": pf, "flex_max": float(np.nanmax(flex)), "var": pv, "rot": pr, "pose": pose, "tilt": tilt,
            "cautions": cautions}


def _verdict_text(ok: bool, reasons: list[str], cautions: list[str]) -> str:
    if not ok:
        return "IMPLAUSIBLE — " + "; ".join(reasons) + (f"; also: {'; '.join(cautions)}" if cautions else "")
    limits = (f"flexion p5..p95 within {FLEXION_LIMITS[0]:.0f}..{FLEXION_LIMITS[1]:.0f}°, varus within "
              f"±{VARUS_LIMIT:.0f}°, rotation within ±{ROTATION_LIMIT:.0f}°")
    if cautions:
        return f"plausible by the limits ({limits}), BUT CAUTION: " + "; ".join(cautions)
    return f"plausible ({limits})"


def run_case(case: Case, root: Path, with_peer: bool, lowpass_hz: float) -> dict:
    row: dict = {"key": case.key, "side": case.side}
    print(f"\n=== {case.key}: {case.title}, side {case.side} ({case.side_note})")
    loaded = case.load(root)
    rec = loaded.rec
    print(f"  source: {rec.source}")
    print(f"  duration {rec.duration_s:.1f} s, {rec.n_samples} samples at {rec.rate_hz:.4f} Hz")
    for n in loaded.notes:
        print(f"  data: {n}")
    hf = {seg: hf_share(getattr(rec, f"{seg}_gyr"), rec.rate_hz) for seg in ("thigh", "shank")}
    print(f"  data: gyro power above {HF_HZ:g} Hz: thigh {100 * hf['thigh']:.0f} %, shank {100 * hf['shank']:.0f} %"
          + (f"  ← above {100 * HF_CAUTION:.0f} %: vibration / sensor wobble, not segment motion"
             if max(hf.values()) > HF_CAUTION else ""))
    for c in loaded.caveats:
        print(f"  UNCERTAIN: {c}")
    for seg in ("thigh", "shank"):
        p = units_problem(getattr(rec, f"{seg}_acc"), getattr(rec, f"{seg}_gyr"))
        if p:
            print(f"  UNITS? {seg}: {p}")
    row.update(duration_s=rec.duration_s, rate_hz=rec.rate_hz)

    try:
        g = run_genulab(rec, case.side)
    except Exception as exc:  # noqa: BLE001 - report, continue with the next recording
        print(f"  genulab FAILED: {type(exc).__name__}: {exc}")
        print("    " + traceback.format_exc(limit=3).strip().replace("\n", "\n    "))
        row["error"] = f"genulab: {type(exc).__name__}: {exc}"
        return row
    kin, q = g["kin"], g["kin"].quality
    print(f"  genulab ({g['time_s']:.2f} s wall):")
    fig = _print_genulab(g, rec)
    if q.warnings:
        print("    warnings:")
        for w in q.warnings:
            print(f"      - {w}")
    else:
        print("    warnings: none")
    cautions = fig["cautions"]
    if max(hf.values()) > HF_CAUTION:
        cautions.append(f"{100 * max(hf.values()):.0f} % of the {max(hf, key=hf.get)} gyro power above {HF_HZ:g} Hz")
    ok, reasons = verdict(fig["flex"], fig["var"], fig["rot"])
    row.update(genulab_time_s=g["time_s"], flex=fig["flex"], flex_max=fig["flex_max"], var=fig["var"],
               rot=fig["rot"], misfit=g["hinge_misfit"], standing=q.standing_found, plausible=ok, reasons=reasons,
               cautions=cautions)

    if with_peer:
        p = run_peer(rec, case.side, q.standing_window_s)
        if "unavailable" in p:
            print(f"  peer: {p['unavailable']}")
        elif "failed" in p:
            print(f"  peer FAILED after {p['time_s']:.1f} s — {p['failed']}")
            row["peer"] = "failed"
        else:
            po, info = p["out"], p["info"]
            ppf, ppv, ppr = _pct(po["flexion_deg"]), _pct(po["varus_deg"]), _pct(po["internal_rotation_deg"])
            print(f"  peer qmt/vqf ({p['time_s']:.2f} s wall; standing window {info['standing_window_source']} "
                  "= genulab's):")
            print(f"    flexion  p5..p95 {_rng(ppf)}  (range {ppf[1] - ppf[0]:5.1f}°)  max "
                  f"{np.nanmax(po['flexion_deg']):6.1f}°;  varus p5..p95 {_rng(ppv)};  int.rot. p5..p95 {_rng(ppr)}")
            print(f"    Olsson j1 {_vec(info['j1_used'])}, j2 {_vec(info['j2_used'])}; heading rating "
                  f"{info.get('heading_rating_mean', float('nan')):.2f}, heading δ range "
                  f"{info.get('heading_delta_range_deg', float('nan')):.0f}°")
            rms_f, mean_f = agreement(kin.flexion_deg, po["flexion_deg"])
            rms_v, mean_v = agreement(kin.varus_deg, po["varus_deg"])
            rms_r, mean_r = agreement(kin.internal_rotation_deg, po["internal_rotation_deg"])
            print(f"  agreement, not accuracy (no reference): genulab − peer flexion RMS {rms_f:.1f}° after "
                  f"removing the mean difference {mean_f:+.1f}°  "
                  f"(for information: varus {rms_v:.1f}° [{mean_v:+.1f}°], "
                  f"rotation {rms_r:.1f}° [{mean_r:+.1f}°])")
            row.update(peer_flex=ppf, agree_flex=rms_f, peer_time_s=p["time_s"])
    print(f"  verdict: {_verdict_text(ok, reasons, cautions)}")

    if lowpass_hz > 0 and g["hinge_misfit"] > g["hinge_misfit_warning"]:
        print(f"  diagnostic only (not what genulab does, not a result): genulab on the inputs low-passed at "
              f"{lowpass_hz:g} Hz (4th-order Butterworth, zero phase), to see whether the misfit comes from "
              "vibration above that band:")
        try:
            g2 = run_genulab(lowpassed(rec, lowpass_hz), case.side)
            fig2 = _print_genulab(g2, rec, indent="      ")
            ok2, reasons2 = verdict(fig2["flex"], fig2["var"], fig2["rot"])
            print(f"      → {_verdict_text(ok2, reasons2, fig2['cautions'])}")
            row["lowpass"] = ("plausible" if ok2 else "IMPLAUSIBLE") + f", misfit {g2['hinge_misfit']:.2f}"
        except Exception as exc:  # noqa: BLE001
            print(f"      FAILED: {type(exc).__name__}: {exc}")
    return row


def warm_up() -> None:
    try:
        from estimator.analysis import analyze
        from estimator.simulate import simulate

        warm = simulate("squat", seed=1, noise="mtw", repetitions=1)
        t0 = time.perf_counter()
        analyze(warm.recording, side="right")
        print(f"genulab warm-up on a {warm.recording.duration_s:.0f} s simulated squat: "
              f"{time.perf_counter() - t0:.1f} s (numba JIT / cache load; not in the times below)", flush=True)
    except Exception as exc:  # noqa: BLE001 - the recordings will report it
        print(f"genulab warm-up failed: {type(exc).__name__}: {exc}", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Plausibility of genulab on real thigh/shank recordings without "
                                             "ground truth (with the qmt/vqf peer for agreement)")
    ap.add_argument("--only", default=None, help="comma-separated keys: " + ", ".join(c.key for c in CASES))
    ap.add_argument("--no-peer", action="store_true", help="genulab only")
    ap.add_argument("--lowpass-diagnostic", type=float, default=LOWPASS_DIAGNOSTIC_HZ, metavar="HZ",
                    help="when genulab's hinge misfit warns, re-run it on inputs low-passed at HZ, as a diagnostic "
                         f"(default {LOWPASS_DIAGNOSTIC_HZ:g}; 0 = off)")
    args = ap.parse_args(argv)

    root = shared_dir() / REALDATA
    if not root.is_dir():
        print(f"shared data not found at {root}, skipping")
        return 0
    cases = CASES
    if args.only:
        keys = {k.strip() for k in args.only.split(",") if k.strip()}
        unknown = keys - {c.key for c in CASES}
        if unknown:
            ap.error(f"unknown recording(s) {sorted(unknown)}; choose from {', '.join(c.key for c in CASES)}")
        cases = tuple(c for c in CASES if c.key in keys)
    print(f"data: {root}\n  real human recordings WITHOUT ground truth: plausibility and genulab-vs-peer agreement "
          "only, no accuracy figure\n  limits (on the 5th–95th percentiles, printed, not asserted): flexion "
          f"{FLEXION_LIMITS[0]:.0f}..{FLEXION_LIMITS[1]:.0f}°, varus ±{VARUS_LIMIT:.0f}°, internal rotation "
          f"±{ROTATION_LIMIT:.0f}°\n  angles are relative to the neutral pose genulab calibrates on (its standing "
          "window: all angles 0 there); cautions are printed with the verdict but do not change it")
    warm_up()
    rows = []
    for case in cases:
        try:
            rows.append(run_case(case, root, with_peer=not args.no_peer, lowpass_hz=args.lowpass_diagnostic))
        except FileNotFoundError as exc:
            print(f"  data not found ({exc.filename or exc}), skipping")
            rows.append({"key": case.key, "side": case.side, "error": "data not found"})
        except Exception as exc:  # noqa: BLE001 - one bad recording must not stop the others
            print(f"  FAILED: {type(exc).__name__}: {exc}")
            print("    " + traceback.format_exc(limit=3).strip().replace("\n", "\n    "))
            rows.append({"key": case.key, "side": case.side, "error": f"{type(exc).__name__}: {exc}"})

    print("\nsummary (degrees, p5..p95; misfit = genulab's hinge misfit; agree = RMS of genulab − peer flexion after "
          "removing the mean difference — agreement, not accuracy; t = genulab wall time [s])")
    print(f"  {'recording':10s} {'side':5s} {'dur s':>6s} {'Hz':>6s} {'flexion':>15s} {'max':>6s} "
          f"{'varus':>13s} {'rotation':>13s} {'misfit':>6s} {'stand':>5s} {'peer flexion':>15s} {'agree':>6s} "
          f"{'t s':>5s}  verdict")

    def rg(p: tuple[float, float], w: int = 6) -> str:
        return f"{p[0]:{w}.1f}..{p[1]:{w}.1f}"

    starred = False
    for r in rows:
        if "flex" not in r:
            dur = f"{r['duration_s']:6.1f} {r['rate_hz']:6.1f}" if "duration_s" in r else f"{'':6s} {'':6s}"
            print(f"  {r['key']:10s} {r['side']:5s} {dur}  FAILED: {r.get('error', '?')}")
            continue
        peer = rg(r["peer_flex"]) if "peer_flex" in r else ("failed" if r.get("peer") == "failed" else "n/a")
        agree = f"{r['agree_flex']:6.1f}" if "agree_flex" in r else "   n/a"
        if not r["plausible"]:
            v = "IMPLAUSIBLE: " + "; ".join(r["reasons"])
        elif r["cautions"]:
            v, starred = "plausible*", True
        else:
            v = "plausible"
        if "lowpass" in r:
            v += f"  [diagnostic {args.lowpass_diagnostic:g} Hz low-pass: {r['lowpass']}]"
        print(f"  {r['key']:10s} {r['side']:5s} {r['duration_s']:6.1f} {r['rate_hz']:6.1f} {rg(r['flex']):>15s} "
              f"{r['flex_max']:6.1f} {rg(r['var'], 5)} {rg(r['rot'], 5)} {r['misfit']:6.3f} "
              f"{'yes' if r['standing'] else 'no':>5s} {peer:>15s} {agree} {r['genulab_time_s']:5.2f}  {v}")
    if starred:
        print("  * within the limits, but with the cautions printed in its block (the ranges alone cannot tell)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
