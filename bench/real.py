"""Real-data bench: flexion angle against an encoder, genulab vs the qmt/vqf peer (bench/peer_qmt.py).

Data: ``$GENULAB_SHARED/data/realdata/ssong47_two_mpu6050_encoder/`` (default ``shared`` next to the repository;
read-only, never copied into the repo; MIT, see PROVENANCE.md there).  Two MPU-6050 IMUs on a motorised 1-DOF
apparatus: IMU 1 fixed to the frame (→ "thigh"), IMU 2 on the rotating shaft (→ "shank"), shaft encoder as
ground truth, 100 Hz, ~25 min per trial, back-and-forth 0..~180°.

Time base (default): the logged stamps ``all_time``.  The files contain duplicated rows (same stamp, identical
encoder/gyro/accel values — only the unused DMP quaternion may differ), each followed by a 20–25 ms step, and
single ~20 ms steps (a dropped sample); the encoder's increments across those steps agree with the stamps, so the
stamps are real.  Duplicated rows are dropped, then the IMU signals *and* the encoder are resampled by linear
interpolation onto one uniform 100 Hz grid from the first stamp, and every comparison is made on that grid.  The
counts (rows dropped, gaps and samples filled) are printed.  ``--nominal-time`` restores the old behaviour: every
row as one sample on a nominal 100 Hz base, encoder row by row.

IMU → encoder delay: both IMUs lag the encoder by ≈ 11 ms (MPU-6050 DMP at 200 Hz with its 42 Hz DLPF ≈ 4.8 ms,
registers up to 5 ms old, encoder read after both IMUs).  It is measured once per trial from the raw data alone,
never from a method's output: the shank gyro about the encoder axis (least-squares fit of the three gyro axes to
the encoder rate) against the encoder rate — slope of the cross-spectrum phase over the band where the coherence
is > 0.9 (a pure delay: the phase is linear in frequency and the gain ≈ 1), with the cross-correlation peak as a
check.  A 10 ms lag alone is worth 0.5 / 1.7 / 3.2° RMSE at pitch_slow / roll_medium / roll_fast speeds, and
without the correction the ranking of methods would depend on their output timing conventions (VQF stamps its
orientation Ts/2 early), not on their accuracy.

What is compared, per trial and method: the flexion angle vs the encoder, after fitting one sign and one constant
offset on the whole (used) trial — the encoder's zero and sign are arbitrary w.r.t. the anatomical convention:

* **headline** — against the encoder delayed by the raw-data delay (the same correction for every method): RMSE,
  max |error|, drift as the RMSE over the first vs the last 5 minutes, and genulab's ±2·sd coverage;
* RMSE as is (zero lag), and at the method's own best lag (fitted like the sign and offset), for information;
* the wall time of each method.  Figures only; nothing is asserted.

Honest caveats, also printed:
* These files contain no static phase at all: the apparatus moves from the first sample (the "calibration
  phase" before ``data_line`` is 0.02–5 s of the same motion).  Both methods therefore calibrate "standing"
  during motion; for a hinge that only shifts the flexion zero, which the offset fit removes.
* With a fixed proximal IMU the thigh-side axis is only known to be horizontal; both pipelines must cope.
* yaw_medium rotates about the vertical: gravity says nothing about that angle, and a standing-pose segment
  frame (Y = gravity orthogonalised to the flexion axis) cannot be built; failures are reported as such.

Run: ``python bench/real.py`` (all trials, whole length), ``--minutes 3`` to truncate, ``--trials pitch_slow``,
``--nominal-time`` for the nominal 100 Hz time base.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from estimator.recording import GRAVITY, Recording  # noqa: E402

DATASET = Path("data") / "realdata" / "ssong47_two_mpu6050_encoder"
TRIALS = ("pitch_slow", "roll_medium", "roll_fast", "yaw_medium")
RATE_HZ = 100.0
DRIFT_WINDOW_S = 300.0
GAP_S = 0.0155  # a stamp step longer than this is a gap (≥ 1 missing sample); stamps have 1 ms resolution
# IMU → encoder delay estimate (raw data)
DELAY_NPERSEG = 1024  # 10.24 s segments for the cross-spectrum
DELAY_BAND_HZ = (0.1, 20.0)
DELAY_MIN_COHERENCE = 0.9
# each method's own best lag: searched on this grid (encoder delayed by the lag), then refined by a parabola
BEST_LAG_RANGE_S = (-0.04, 0.04)
BEST_LAG_STEP_S = 0.001


def shared_dir() -> Path:
    return Path(os.environ.get("GENULAB_SHARED", Path(__file__).resolve().parents[2] / "shared"))


def load_trial(path: Path, minutes: float | None = None, nominal_time: bool = False
               ) -> tuple[Recording, np.ndarray, dict]:
    """A trial .mat → (Recording in SI units on a uniform 100 Hz grid, encoder [deg] on the same grid (N,), meta).

    Default: the grid is built from the stamps ``all_time`` (duplicated rows dropped, IMU signals and encoder
    linearly interpolated; ``minutes`` cuts on stamp time).  ``nominal_time``: every row is one sample at nominal
    100 Hz (``minutes`` cuts on rows), the stamps are only summarised."""
    from scipy.io import loadmat

    m = loadmat(str(path))

    def col(name: str) -> np.ndarray:
        return np.asarray(m[name], dtype=float).ravel()

    def vec(kind: str, imu: int) -> np.ndarray:
        return np.stack([col(f"all_{kind}_{imu}_{a}") for a in "xyz"], axis=1)

    stamp = col("all_time")
    enc = col("all_encoder")
    deg = np.pi / 180.0
    sig = {
        "thigh_acc": vec("accel", 1) * GRAVITY,
        "thigh_gyr": vec("gyro", 1) * deg,
        "shank_acc": vec("accel", 2) * GRAVITY,
        "shank_gyr": vec("gyro", 2) * deg,
    }
    meta = {"data_line": int(np.squeeze(m["data_line"])), "n_total": int(enc.shape[0]), "nominal_time": nominal_time}

    if nominal_time:
        n = enc.shape[0]
        if minutes is not None:
            n = min(n, int(round(minutes * 60.0 * RATE_HZ)))
        rec = Recording(time_s=np.arange(n) / RATE_HZ, **{k: v[:n] for k, v in sig.items()}, source=path.name)
        meta.update(n_rows=n, stamp_span_s=float(stamp[n - 1] - stamp[0]))
        return rec, enc[:n], meta

    n = enc.shape[0]
    if minutes is not None:
        n = int(np.searchsorted(stamp, stamp[0] + minutes * 60.0, side="right"))
    stamp, enc = stamp[:n], enc[:n]
    sig = {k: v[:n] for k, v in sig.items()}
    # duplicated row: same stamp and identical values in every column used here (encoder, gyro, accel of both)
    used = np.column_stack([stamp, enc] + list(sig.values()))
    dup = np.r_[False, np.all(used[1:] == used[:-1], axis=1)]
    quat = np.column_stack([col(f"all_imu{i}_q{j}")[:n] for i in (1, 2) for j in range(1, 5)])
    dup_quat_differs = int(np.sum(dup[1:] & np.any(quat[1:] != quat[:-1], axis=1)))
    keep = ~dup
    ts = stamp[keep] - stamp[0]
    step = np.diff(ts)
    if np.any(step <= 0):
        raise ValueError(f"{path.name}: {int(np.sum(step <= 0))} non-increasing stamps left after dropping "
                         "duplicated rows; use --nominal-time")
    gaps = step > GAP_S
    n_grid = int(np.floor(ts[-1] * RATE_HZ + 1e-9)) + 1
    tu = np.arange(n_grid) / RATE_HZ

    def resample(x: np.ndarray) -> np.ndarray:
        x = x[keep]
        if x.ndim == 1:
            return np.interp(tu, ts, x)
        return np.stack([np.interp(tu, ts, x[:, i]) for i in range(x.shape[1])], axis=1)

    n_kept = int(np.sum(keep))
    meta.update(
        n_rows=n,
        n_dropped=int(np.sum(dup)),
        n_dropped_quat_differs=dup_quat_differs,
        n_gaps=int(np.sum(gaps)),
        n_filled=int(np.sum(np.round(step[gaps] * RATE_HZ) - 1)),
        n_grid=n_grid,
        n_kept=n_kept,
        stamp_span_s=float(ts[-1]),
        stamp_rate_hz=float((n_kept - 1) / ts[-1]),
        step_ms_range=(float(step.min() * 1e3), float(step.max() * 1e3)),
    )
    warn = (f"resampled to {RATE_HZ:g} Hz by stamp: {meta['n_dropped']} duplicated rows dropped, "
            f"{meta['n_gaps']} gaps ({meta['n_filled']} samples) filled by linear interpolation",)
    rec = Recording(time_s=tu, **{k: resample(v) for k, v in sig.items()}, warnings=warn, source=path.name)
    return rec, resample(enc), meta


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return (a + 180.0) % 360.0 - 180.0


def imu_encoder_delay(rec: Recording, enc_deg: np.ndarray) -> dict:
    """IMU → encoder delay [s] from the raw data (positive: the IMU samples are older than the encoder's).

    The shank gyro is projected on the encoder axis in sensor coordinates (least-squares fit of the three gyro
    axes to the encoder rate; the sign comes with it), the encoder rate is a central difference (zero phase).
    Delay = weighted least-squares slope of the cross-spectrum phase (gyro vs encoder rate) over
    ``DELAY_BAND_HZ`` where the coherence exceeds ``DELAY_MIN_COHERENCE`` (weight coh/(1 − coh), the inverse
    phase variance), taken relative to the cross-correlation peak (parabolic sub-sample fit), which is also
    returned as a check."""
    from scipy.signal import csd, welch

    fs = rec.rate_hz
    x = np.gradient(enc_deg, 1.0 / fs)
    gyr = np.degrees(rec.shank_gyr)
    a = gyr.T @ x / float(x @ x)  # gyr ≈ x · aᵀ
    axis = a / np.linalg.norm(a)
    g = gyr @ axis
    x0, g0 = x - x.mean(), g - g.mean()
    # cross-correlation peak, lags ±0.1 s
    n = x0.shape[0]
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    xc = np.fft.irfft(np.conj(np.fft.rfft(x0, nfft)) * np.fft.rfft(g0, nfft), nfft)
    kmax = int(round(0.1 * fs))
    lags = np.arange(-kmax, kmax + 1)
    c = xc[lags % nfft]
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < c.shape[0] - 1:
        den = c[i - 1] - 2 * c[i] + c[i + 1]
        frac = 0.5 * (c[i - 1] - c[i + 1]) / den if den != 0 else 0.0
    tau_xc = (lags[i] + frac) / fs
    # cross-spectrum phase slope, relative to tau_xc (no phase wrapping in the band)
    nper = min(DELAY_NPERSEG, n)
    f, pxy = csd(x0, g0, fs=fs, nperseg=nper)
    _, pxx = welch(x0, fs=fs, nperseg=nper)
    _, pyy = welch(g0, fs=fs, nperseg=nper)
    coh = np.abs(pxy) ** 2 / (pxx * pyy)
    sel = (f >= DELAY_BAND_HZ[0]) & (f <= DELAY_BAND_HZ[1]) & (coh > DELAY_MIN_COHERENCE)
    out = {"delay_xcorr_s": float(tau_xc), "axis": axis, "gain": float(np.linalg.norm(a)), "n_bins": int(np.sum(sel))}
    if np.sum(sel) < 3:
        out.update(delay_s=float(tau_xc), method="cross-correlation (too few coherent bins)", coherence=float("nan"),
                   band_hz=(float("nan"), float("nan")))
        return out
    w = np.clip(coh[sel], None, 0.9999)
    w = w / (1.0 - w)
    om = 2 * np.pi * f[sel]
    phi = np.angle(pxy[sel] * np.exp(1j * om * tau_xc))  # residual phase after removing tau_xc
    tau = tau_xc - float(np.sum(w * om * phi) / np.sum(w * om**2))
    out.update(delay_s=tau, method="cross-spectrum phase slope", coherence=float(np.mean(coh[sel])),
               band_hz=(float(f[sel][0]), float(f[sel][-1])),
               gain_band=float(np.median(np.abs(pxy[sel]) / pxx[sel])))
    return out


def delayed(enc_deg: np.ndarray, t: np.ndarray, lag_s: float) -> np.ndarray:
    """The encoder as the IMUs see it when they lag it by ``lag_s``: enc(t − lag), NaN outside the record."""
    return np.interp(t - lag_s, t, enc_deg, left=np.nan, right=np.nan)


def _fit_sign_offset(est_deg: np.ndarray, ref_deg: np.ndarray) -> dict:
    ok = np.isfinite(est_deg) & np.isfinite(ref_deg)
    best = None
    for s in (1.0, -1.0):
        e = _wrap_deg(s * est_deg[ok] - ref_deg[ok])
        off = float(np.degrees(np.arctan2(np.mean(np.sin(np.radians(e))), np.mean(np.cos(np.radians(e))))))
        r = _wrap_deg(e - off)
        rmse = float(np.sqrt(np.mean(r**2)))
        if best is None or rmse < best["rmse"]:
            best = {"sign": s, "offset": off, "rmse": rmse, "resid": r, "ok": ok}
    return best


def flexion_metrics(est_deg: np.ndarray, enc_deg: np.ndarray, t: np.ndarray) -> dict:
    """Fit sign s ∈ {+1, −1} and a constant offset (circular mean) so that s·est − offset ≈ encoder, on the whole
    span (samples where either is NaN are left out); errors are wrapped to ±180° (the estimate may wrap where the
    encoder does not).  Returns RMSE, max |err|, RMSE over the first and last ``DRIFT_WINDOW_S`` (or half the span
    if shorter), the fitted sign/offset and the signed residual on all samples (NaN where not evaluated)."""
    if not np.any(np.isfinite(est_deg) & np.isfinite(enc_deg)):
        return {}
    best = _fit_sign_offset(est_deg, enc_deg)
    r, ok = best.pop("resid"), best.pop("ok")
    tt = t[ok]
    w = min(DRIFT_WINDOW_S, 0.5 * (tt[-1] - tt[0]))
    first = tt <= tt[0] + w
    last = tt >= tt[-1] - w
    err = np.full(est_deg.shape, np.nan)
    err[ok] = r
    best.update(
        max_err=float(np.max(np.abs(r))),
        rmse_first=float(np.sqrt(np.mean(r[first] ** 2))),
        rmse_last=float(np.sqrt(np.mean(r[last] ** 2))),
        drift_window_s=float(w),
        valid_fraction=float(np.mean(np.isfinite(est_deg))),
        err=err,
    )
    return best


def best_lag(est_deg: np.ndarray, enc_deg: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """The method's own best lag [s] (encoder delayed by it, sign and offset refitted at each lag) and its RMSE."""
    lags = np.arange(BEST_LAG_RANGE_S[0], BEST_LAG_RANGE_S[1] + 0.5 * BEST_LAG_STEP_S, BEST_LAG_STEP_S)
    rm = np.array([_fit_sign_offset(est_deg, delayed(enc_deg, t, lag))["rmse"] for lag in lags])
    i = int(np.argmin(rm))
    lag = float(lags[i])
    if 0 < i < lags.shape[0] - 1:
        den = rm[i - 1] - 2 * rm[i] + rm[i + 1]
        if den > 0:
            lag += float(0.5 * (rm[i - 1] - rm[i + 1]) / den) * BEST_LAG_STEP_S
    return lag, _fit_sign_offset(est_deg, delayed(enc_deg, t, lag))["rmse"]


def _field(obj, name: str):
    """``obj.name`` or ``obj[name]`` (the genulab result type is still being written); None if absent."""
    if obj is None:
        return None
    if isinstance(obj, dict):
        return obj.get(name)
    return getattr(obj, name, None)


def run_genulab(rec: Recording) -> dict:
    try:
        from estimator.analysis import analyze
    except Exception as exc:  # noqa: BLE001 - being written concurrently
        return {"unavailable": f"genulab estimator not available ({type(exc).__name__}: {exc})"}
    t0 = time.perf_counter()
    try:
        res = analyze(rec, side="right")
    except Exception as exc:  # noqa: BLE001 - report, do not crash
        return {"failed": f"{type(exc).__name__}: {exc}", "time_s": time.perf_counter() - t0}
    elapsed = time.perf_counter() - t0
    flex = _field(res, "flexion_deg")
    sd = _field(res, "flexion_sd_deg")
    if flex is None:
        angles = _field(res, "angles")
        flex = _field(angles, "flexion_deg")
        sd = sd if sd is not None else _field(angles, "flexion_sd_deg")
    if flex is None:
        return {"failed": f"result {type(res).__name__} has no flexion_deg", "time_s": elapsed}
    flex = np.asarray(flex, float).ravel()
    sd = None if sd is None else np.asarray(sd, float).ravel()
    t_res = _field(res, "time_s")
    if flex.shape[0] != rec.n_samples:
        if t_res is None:
            return {"failed": f"flexion_deg has {flex.shape[0]} samples, recording {rec.n_samples}", "time_s": elapsed}
        t_res = np.asarray(t_res, float)
        flex = np.interp(rec.time_s, t_res, flex, left=np.nan, right=np.nan)
        if sd is not None:
            sd = np.interp(rec.time_s, t_res, sd, left=np.nan, right=np.nan)
    out = {"flexion_deg": flex, "time_s": elapsed}
    if sd is not None:
        out["flexion_sd_deg"] = sd
    return out


def run_peer(rec: Recording) -> dict:
    try:
        from peer_qmt import peer_knee_angles
    except Exception as exc:  # noqa: BLE001
        return {"unavailable": f"peer not available ({type(exc).__name__}: {exc}); pip install -e '.[bench]'"}
    t0 = time.perf_counter()
    out = peer_knee_angles(rec, "right")
    elapsed = time.perf_counter() - t0
    info = out["info"]
    res = {"time_s": elapsed, "info": info}
    if info["failed_step"]:
        res["failed"] = f"step {info['failed_step']}: {info['error']}"
    else:
        res["flexion_deg"] = out["flexion_deg"]
    return res


def _coverage(err: np.ndarray, sd: np.ndarray) -> float:
    """% of samples with |error| ≤ 2·sd; NaN (error or sd) counts as not covered."""
    with np.errstate(invalid="ignore"):
        return float(100.0 * np.mean(np.abs(err) <= 2.0 * sd))


def _fmt_method(name: str, r: dict, enc: np.ndarray, t: np.ndarray, delay_s: float) -> tuple[list[str], dict]:
    """Lines for one method and its figures: headline (encoder delayed by the raw-data delay), zero lag, own best."""
    if "unavailable" in r:
        return [f"  {name:8s} {r['unavailable']}"], {}
    if "failed" in r:
        return [f"  {name:8s} FAILED after {r['time_s']:.1f} s — {r['failed']}"], {}
    est = r["flexion_deg"]
    m = flexion_metrics(est, delayed(enc, t, delay_s), t)
    if not m:
        return [f"  {name:8s} no finite flexion values ({r['time_s']:.1f} s)"], {}
    m0 = flexion_metrics(est, enc, t)
    lag, rmse_lag = best_lag(est, enc, t)
    m.update(rmse_zero_lag=m0["rmse"], best_lag_s=lag, rmse_best_lag=rmse_lag, time_s=r["time_s"])
    w = m["drift_window_s"] / 60.0
    line = (f"  {name:8s} RMSE {m['rmse']:6.2f}°  max {m['max_err']:6.1f}°  "
            f"first/last {w:.2g} min {m['rmse_first']:6.2f}° / {m['rmse_last']:6.2f}°  "
            f"(sign {m['sign']:+.0f}, offset {m['offset']:+7.1f}°)  time {r['time_s']:6.1f} s")
    if m["valid_fraction"] < 1.0:
        line += f"  [{100 * (1 - m['valid_fraction']):.1f}% NaN]"
    lines = [line]
    info = (f"           as is (zero lag) RMSE {m['rmse_zero_lag']:.2f}°;  own best lag {1e3 * lag:+5.1f} ms "
            f"→ RMSE {rmse_lag:.2f}°")
    if "flexion_sd_deg" in r:
        sd = r["flexion_sd_deg"]
        m["coverage_pct"] = _coverage(m["err"], sd)
        m["coverage_zero_lag_pct"] = _coverage(m0["err"], sd)
        m["sd_mean_deg"] = float(np.nanmean(sd))
        info += (f";  ±2·sd coverage {m['coverage_pct']:.1f}% (as is {m['coverage_zero_lag_pct']:.1f}%), "
                 f"mean flexion_sd {m['sd_mean_deg']:.2f}°")
    lines.append(info)
    return lines, m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Flexion vs encoder on real two-IMU hinge data: genulab vs qmt/vqf peer")
    ap.add_argument("--trials", nargs="+", choices=TRIALS, default=list(TRIALS), help="trials to run (default: all)")
    ap.add_argument("--minutes", type=float, default=None, help="use only the first N minutes of each trial")
    ap.add_argument("--nominal-time", action="store_true",
                    help="old time base: every row one sample at nominal 100 Hz (no stamp resampling)")
    ap.add_argument("--no-genulab", action="store_true", help="run only the peer")
    ap.add_argument("--no-peer", action="store_true", help="run only genulab")
    args = ap.parse_args(argv)

    data = shared_dir() / DATASET
    if not data.is_dir():
        print(f"shared data not found at {data}, skipping")
        return 0
    base = ("nominal 100 Hz time base (one row = one sample)" if args.nominal_time else
            f"stamps resampled to a uniform {RATE_HZ:g} Hz grid (IMU and encoder alike)")
    print(f"data: {data}\n  time base: {base}\n  fit per method and trial: one sign and one constant offset on the "
          "whole span; headline = encoder delayed by the IMU→encoder delay measured from the raw data\n"
          "  lags and delays: positive = the IMUs behind the encoder (the encoder is delayed by it)")
    summary = []
    for trial in args.trials:
        path = data / f"raw_{trial}.mat"
        if not path.is_file():
            print(f"\n{trial}: {path.name} not found, skipping")
            continue
        rec, enc, meta = load_trial(path, args.minutes, args.nominal_time)
        t = rec.time_s
        print(f"\n{trial}: {rec.duration_s / 60:.1f} min, {rec.n_samples} samples at {RATE_HZ:g} Hz "
              f"(data_line {meta['data_line']}; encoder {np.nanmin(enc):.0f}..{np.nanmax(enc):.0f}°)")
        if args.nominal_time:
            print(f"  nominal time: {meta['n_rows']} rows as is; their stamps span {meta['stamp_span_s']:.1f} s "
                  f"(nominal {(meta['n_rows'] - 1) / RATE_HZ:.1f} s)")
        else:
            lo, hi = meta["step_ms_range"]
            print(f"  stamps: {meta['n_rows']} rows, {meta['n_dropped']} duplicated rows dropped "
                  f"({meta['n_dropped_quat_differs']} of them differ only in the unused DMP quaternion); "
                  f"{meta['n_gaps']} gaps ≥ {1e3 * GAP_S + 0.5:.0f} ms = {meta['n_filled']} missing samples filled; "
                  f"steps {lo:.0f}..{hi:.0f} ms, mean rate {meta['stamp_rate_hz']:.3f} Hz "
                  f"→ {meta['n_grid']} grid points from {meta['n_kept']} kept rows (linear interpolation)")
        g = np.linalg.norm(rec.shank_gyr, axis=1)
        c = np.convolve(g, np.ones(100) / 100, mode="valid")
        print(f"  no static phase: quietest 1 s of the shaft IMU has mean |gyro| {np.degrees(c.min()):.0f} °/s")
        if trial.startswith("yaw"):
            print("  yaw: rotation about the vertical — gravity carries no information about this angle")
        d = imu_encoder_delay(rec, enc)
        delay = d["delay_s"]
        floor = _fit_sign_offset(enc, delayed(enc, t, delay))["rmse"]
        print(f"  IMU→encoder delay (raw data: shank gyro about the encoder axis "
              f"{np.array2string(d['axis'], precision=2, suppress_small=True)} vs encoder rate): "
              f"{1e3 * delay:.1f} ms ({d['method']}, {d['n_bins']} bins "
              f"{d['band_hz'][0]:.1f}–{d['band_hz'][1]:.1f} Hz, mean coherence {d['coherence']:.3f}, "
              f"gain {d.get('gain_band', d['gain']):.3f}; cross-correlation peak {1e3 * d['delay_xcorr_s']:.1f} ms); "
              f"uncorrected it alone is worth {floor:.2f}° RMSE")
        results = {}
        if not args.no_genulab:
            results["genulab"] = run_genulab(rec)
        if not args.no_peer:
            results["peer"] = run_peer(rec)
        row = {"trial": trial, "delay_s": delay}
        for name, r in results.items():
            lines, m = _fmt_method(name, r, enc, t, delay)
            print("\n".join(lines))
            row[name] = m
            if name == "peer" and "info" in r:
                i = r["info"]
                if "j2_shank_sensor" in i:
                    print(f"           peer: j1 {np.round(i['j1_thigh_sensor'], 3)}, "
                          f"j2 {np.round(i['j2_shank_sensor'], 3)}"
                          f" (Olsson on every {i.get('olsson_decimation')}th sample), standing window "
                          f"{i.get('standing_window_s')}, "
                          f"heading rating {i.get('heading_rating_mean', float('nan')):.2f}, "
                          + ", ".join(f"{k} {v:.1f}s" for k, v in i["timings_s"].items()))
        summary.append(row)

    def cell(m: dict | None) -> str:
        if not m:
            return "n/a"
        s = f"{m['rmse']:5.2f}°"
        if "coverage_pct" in m:
            s += f" cov {m['coverage_pct']:4.1f}%"
        return (s + f" [as is {m['rmse_zero_lag']:.2f}°, own best {m['rmse_best_lag']:.2f}° at "
                f"{1e3 * m['best_lag_s']:+.1f} ms] ({m['time_s']:.0f} s)")

    print("\nsummary — HEADLINE figure = flexion RMSE vs the encoder delayed by the IMU→encoder delay measured\n"
          "  per trial from the raw data (shank gyro vs encoder rate; the same correction for every method), after\n"
          "  the sign+offset fit, and genulab's ±2·sd coverage on that same reference.  Why: the delay is in the\n"
          "  acquisition (the IMU samples are ≈ 11 ms older than the encoder reading), not in the methods; left in,\n"
          "  it alone costs the figure printed per trial, and the ranking would follow each method's output\n"
          "  time-stamping convention (VQF stamps its orientation Ts/2 early) rather than its accuracy.  In brackets,\n"
          "  for information only: RMSE as is (zero lag) and at the method's own best lag (fitted like sign and\n"
          "  offset).  Wall time in parentheses.")
    for row in summary:
        parts = [f"{name} {cell(row.get(name))}" for name in ("genulab", "peer") if name in row]
        print(f"  {row['trial']:12s} delay {1e3 * row['delay_s']:4.1f} ms   " + "   ".join(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
