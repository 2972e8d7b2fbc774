"""The pretrained RING network (``imt-ring``) as a peer estimator of the knee's relative sensor orientation.

RING (Recurrent Inertial Graph-based Estimator, Bachhuber et al.; https://github.com/simon-bachhuber/ring) is a
message-passing recurrent network trained on RCMG-simulated kinematic chains.  For a two-segment chain with an
IMU on each segment it is used, as its documentation (``ring.RING`` docstring, PyPI readme) intends, with the
parent array ``lam = [-1, 0]`` (node 0 = thigh IMU, attached to the world; node 1 = shank IMU, child of node 0)
and per node and sample the 9 features ``[acc (3) m/s², gyr (3) rad/s, joint axis (3)]`` in SI units — RING's
own ``ScaleX_FilterWrapper`` divides acc by 9.81 and gyr by 2.2 inside.  No magnetometer (RING's 6D networks).
The joint-axis features are zeros: that is how RING's training encodes "axis unknown" (the training script
ring_dev/train_step2_trainRing_v2.py multiplies the axis features by a Bernoulli dropout, 50 % zeros; the root
node's are always zero), and genulab does not know the axis either.  ``joint_axis_shank_sensor=`` feeds a known
hinge axis into node 1 instead (an option, not the default; in RING's training data the axis had the same
coordinates in both IMU frames, so for arbitrary mounts the meaning of a "known axis" is ambiguous).

What RING returns (``ring.RING`` docstring "yhat[b, :, i] is the orientation from body i to parent body lam[i]";
training target ``qmt.qrel(q_parent, q_child)`` of body-to-earth quaternions): for node 1 the unit quaternion
``q_thigh_sensor_shank_sensor`` (scalar-first) that maps shank-IMU coordinates to thigh-IMU coordinates,
``v_thigh_sensor = q ⊗ v_shank_sensor ⊗ q*``.  The frames are the IMU frames themselves: RING's training bodies
are the IMU frames (the IMUs sit on their segments with no rotation, the segments' joint axes are random).
Checked by :func:`selfcheck` on synthetic data: a static pair with a known 129° relative rotation (only the
inclination is observable: ``q ⊗ acc_shank`` is 5° from ``acc_thigh``, 116° with ``q*``) and a slow hinge whose
axis has the same coordinates in both IMU frames (median 3.5° from ``q_ts_ss``, 91° for ``q*``); on RING's own
RCMG two-segment data (``rr`` joint, RING's IMU model, its noise) the same call gives a median error of 3–4°
against RING's ``rel_pose`` truth, so the network is used as intended.  For node 0 RING returns the thigh IMU's
orientation in an earth frame of arbitrary heading (only its inclination is trained); it is not used here.

A limitation found on the ``ring`` family: RING's accuracy depends strongly on how the two IMU frames are
turned relative to each other when the knee is straight.  In the family's 28 recordings (seeds 1–2; RMS over
t > 10 s after removing the best constant rotations) it is 5–7° when the two sensor frames are within ~60° of
each other at standing (``chain_3dof_upright_mount``: raw 7–9°; two lateral seeds), 9–14° at 90–126°, and
20–48° at 145–178° (and 28° for both random mounts, 110° and 178°); MTw noise changes it by ≤ 1°.  A known
hinge axis (``--known-axis``) helps a little (chain_1dof: 20 → 16°, 8.6 → 5.6°).  On the
synthetic hinge with the shank IMU turned by an extra 145° the raw error is 86° (4° after the constant
alignment).  This is consistent with RING's training chains, whose IMU frames coincide at joint angle 0 and
whose RCMG hinge angles are drawn with a pull towards 0 (``range_of_motion_hinge_method="uniform"``).

Sampling rate (:func:`ring_relative_orientation`, ``rate_mode``):

* ``"auto"`` (default): data at 100 Hz (|fs − 100| < 1e-6·fs) → RING's 100 Hz parameters
  (``ml/params/0x1d76628065a71e0f.pickle``, "trained exclusively on 100Hz data", F = 9); any other rate in
  [40, 200] Hz → RING's rate-aware parameters (``0x13e3518065c21cd8.pickle``, trained on 40…200 Hz, the
  sampling interval as a 10th feature, added by RING's ``AddTs_FilterWrapper``) at the data's own rate — RING's own
  route for other rates, no interpolation of the signals; outside [40, 200] Hz → resampled to 100 Hz (below);
* ``"resample"``: always the 100 Hz parameters; signals low-passed (4th-order Butterworth at 40 Hz,
  zero-phase, only when fs > 100 Hz) and interpolated (cubic spline) to 100 Hz, RING's output slerped back to the
  original time stamps;
* ``"rate_aware"``: always the rate-aware parameters (also at 100 Hz).

RING's ``ring.RING`` wraps the network in its ``LPF_FilterWrapper``: the output quaternions are low-passed at
10 Hz with a first-order filter on SO(3), forward and backward (acausal).  That default is kept
(``use_lpf=True``).  RING is recurrent and starts from a zero hidden state: its first seconds are a warm-up.

Sanity figure (CLI, not a benchmark): the RMS angle between RING's estimate and the true sensor-frame relative
orientation ``truth_sensor = q_thigh_sensor_segment ⊗ q_thigh_shank ⊗ q_shank_sensor_segment*`` (records.py:
``q_*_sensor_segment`` maps bone to sensor coordinates, ``q_thigh_shank`` shank bone to thigh bone, so this maps
shank-sensor to thigh-sensor coordinates), raw and after removing the best constant rotation on each side
(:func:`align_constant_rotations`).  For recordings with soft tissue the mounts are only nominal.

CLI (ring virtualenv)::

    /work/ring-venv/bin/python bench/validation/ring_peer.py FILES_OR_DIRS --out DIR [--rate-mode auto]
        [--known-axis] [--no-lpf]
    /work/ring-venv/bin/python bench/validation/ring_peer.py --selfcheck

reads :class:`bench.validation.records.ValidationRecording` ``.npz`` files (any family, any rate; directories:
every ``*.npz`` not ending in ``.ring.npz``) and writes ``DIR/<stem>.ring.npz`` with ``time_s`` (N,),
``q_thigh_shank_sensor`` (N, 4) and ``info`` (a JSON string: rate, parameters used, timing, frames).  It prints
per recording the wall time and the sanity figures.  Run time: 4–12 s per 60 s recording at 100 Hz on the
shared 2 cores (jax on one thread; more when the machine is busy), ≈ 3–6 min for the family's 28 recordings;
``--selfcheck`` 1–3 min (it also compiles RING's RCMG for check (e)).

This module imports only numpy and scipy at the top (jax and ring are imported on first use), so
:func:`align_constant_rotations` can be reused from genulab's own environment.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import zipfile
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[2]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

LAM = (-1, 0)                  # parent array: thigh IMU → world, shank IMU → thigh IMU
RING_TRAINED_RATES_HZ = (40.0, 200.0)
RESAMPLE_RATE_HZ = 100.0
LPF_CUTOFF_HZ = 10.0           # RING's ml._LPF_CUTOFF_FREQ


# --------------------------------------------------------------------------- quaternion helpers (numpy)
def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q``, scalar-first, shapes ``(..., 4)`` broadcast."""
    pw, px, py, pz = np.moveaxis(np.asarray(p, float), -1, 0)
    qw, qx, qy, qz = np.moveaxis(np.asarray(q, float), -1, 0)
    return np.stack([pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw], axis=-1)


def _qconj(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, float) * np.array([1.0, -1.0, -1.0, -1.0])


def _qnormalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _qexp(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] ``(..., 3)`` → unit quaternion ``(..., 4)``."""
    rv = np.asarray(rotvec, float)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    k = np.where(angle < 1e-12, 0.5, np.sin(0.5 * angle) / np.where(angle < 1e-12, 1.0, angle))
    return np.concatenate([np.cos(0.5 * angle), k * rv], axis=-1)


def _qlog(q: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(..., 4)`` → rotation vector ``(..., 3)`` [rad] of the short rotation (angle ≤ π)."""
    q = _qnormalize(q)
    q = np.where(q[..., :1] < 0, -q, q)
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    k = np.where(s < 1e-12, 2.0, angle / np.where(s < 1e-12, 1.0, s))
    return k * q[..., 1:]


def _qrotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``q ⊗ v ⊗ q*`` for vectors ``(..., 3)``."""
    q = np.asarray(q, float)
    v = np.asarray(v, float)
    u, w = q[..., 1:], q[..., :1]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quaternion_angle_deg(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Geodesic angle [deg] between unit quaternions ``p`` and ``q`` ``(..., 4)`` (sign-independent)."""
    d = np.abs(np.sum(_qnormalize(p) * _qnormalize(q), axis=-1))
    return np.rad2deg(2.0 * np.arccos(np.clip(d, 0.0, 1.0)))


def _quat_mean(q: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of unit quaternions ``(N, 4)``: the principal eigenvector of Σ q qᵀ (sign-free)."""
    _, vecs = np.linalg.eigh(q.T @ q)
    m = vecs[:, -1]
    return m if m[0] >= 0 else -m


def _slerp(t_new: np.ndarray, t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions ``q`` (N, 4) at times ``t`` onto ``t_new``."""
    t_new = np.clip(t_new, t[0], t[-1])
    i = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, len(t) - 2)
    alpha = ((t_new - t[i]) / (t[i + 1] - t[i]))[:, None]
    q0, q1 = q[i], q[i + 1]
    q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0, -q1, q1)
    delta = _qlog(_qmul(_qconj(q0), q1))
    return _qnormalize(_qmul(q0, _qexp(alpha * delta)))


# ------------------------------------------------------------------------------ alignment (sanity)
def align_constant_rotations(q_est: np.ndarray, q_ref: np.ndarray, n_starts: int = 24, max_samples: int = 6000,
                             seed: int = 0) -> dict:
    """Best constant rotations A, B with ``q_est(t) ≈ A ⊗ q_ref(t) ⊗ B`` in the least-squares angle sense.

    Minimises ``Σ_t angle(q_est(t), A ⊗ q_ref(t) ⊗ B)²`` over A, B ∈ SO(3) (6 parameters).  For relative
    orientations ``q_ref = q_a_b`` (b → a coordinates) A re-expresses frame a, B frame b: this removes
    constant frame (mount) offsets on both sides and keeps everything that varies in time.  Note the
    non-uniqueness: if ``q_ref(t)`` only turns about one axis (a hinge), rotations about it can move between
    A and B; the minimum value is unique.

    Method: alternating chordal quaternion averaging (A given B: the mean of ``q_est ⊗ (q_ref ⊗ B)*``; B given
    A: the mean of ``(A ⊗ q_ref)* ⊗ q_est``) from ``n_starts`` starting B (identity, the 23 other rotations
    of the cube, then random ones), the best start refined by ``scipy.optimize.least_squares`` on the rotation
    vectors of ``q_est* ⊗ A ⊗ q_ref ⊗ B`` (whose squared norms are the squared angles).  Samples with NaN
    are dropped; more than ``max_samples`` are thinned uniformly for the search (the final figures use all).

    Args:
        q_est, q_ref: (N, 4) unit quaternions, scalar-first.
    Returns:
        dict with ``A``, ``B`` (4,) scalar-first; ``rms_deg`` (after alignment), ``raw_rms_deg``
        (A = B = identity), ``angle_deg`` (N,) per-sample angle after alignment (NaN where input was NaN).
    """
    from scipy.optimize import least_squares

    q_est = np.asarray(q_est, float)
    q_ref = np.asarray(q_ref, float)
    if q_est.shape != q_ref.shape or q_est.ndim != 2 or q_est.shape[1] != 4:
        raise ValueError(f"q_est {q_est.shape} and q_ref {q_ref.shape} must both be (N, 4)")
    good = np.all(np.isfinite(q_est), axis=1) & np.all(np.isfinite(q_ref), axis=1)
    if good.sum() < 2:
        raise ValueError("fewer than two finite samples")
    e_all, r_all = _qnormalize(q_est[good]), _qnormalize(q_ref[good])
    stride = max(1, int(np.ceil(len(e_all) / max_samples)))
    e, r = e_all[::stride], r_all[::stride]

    def cost(a, b):
        return float(np.mean(quaternion_angle_deg(e, _qmul(_qmul(a, r), b)) ** 2))

    starts = _cube_rotations()
    rng = np.random.default_rng(seed)
    while len(starts) < n_starts:
        starts.append(_qnormalize(rng.normal(size=4)))
    best = None
    for b in starts[:max(n_starts, 1)]:
        a = _quat_mean(_qmul(e, _qconj(_qmul(r, b))))
        for _ in range(30):
            b_new = _quat_mean(_qmul(_qconj(_qmul(a, r)), e))
            a_new = _quat_mean(_qmul(e, _qconj(_qmul(r, b_new))))
            converged = (quaternion_angle_deg(a, a_new) < 1e-6) and (quaternion_angle_deg(b, b_new) < 1e-6)
            a, b = a_new, b_new
            if converged:
                break
        c = cost(a, b)
        if best is None or c < best[0]:
            best = (c, a, b)
    _, a0, b0 = best

    def residual(x):
        a = _qmul(_qexp(x[:3]), a0)
        b = _qmul(b0, _qexp(x[3:]))
        return _qlog(_qmul(_qconj(e), _qmul(_qmul(a, r), b))).ravel()

    sol = least_squares(residual, np.zeros(6), method="lm" if 3 * len(e) >= 6 else "trf", xtol=1e-12,
                        ftol=1e-12)
    a = _qmul(_qexp(sol.x[:3]), a0)
    b = _qmul(b0, _qexp(sol.x[3:]))
    if cost(a, b) > cost(a0, b0):          # keep the better one (least squares on a local linearisation)
        a, b = a0, b0
    angle = np.full(len(q_est), np.nan)
    angle[good] = quaternion_angle_deg(e_all, _qmul(_qmul(a, r_all), b))
    raw = quaternion_angle_deg(e_all, r_all)
    a = a if a[0] >= 0 else -a
    b = b if b[0] >= 0 else -b
    return {"A": a, "B": b, "rms_deg": float(np.sqrt(np.nanmean(angle**2))),
            "raw_rms_deg": float(np.sqrt(np.mean(raw**2))), "angle_deg": angle}


def _cube_rotations() -> list[np.ndarray]:
    """The 24 proper rotations of the cube (identity first) as unit quaternions."""
    import itertools

    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            for row, (col, sgn) in enumerate(zip(perm, signs, strict=True)):
                m[row, col] = sgn
            if np.linalg.det(m) > 0:
                out.append(_matrix_to_quat(m))
    out.sort(key=lambda q: -q[0])           # identity (w = 1) first
    return out


def _matrix_to_quat(m: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(m).as_quat()       # scipy is scalar-last
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


# ------------------------------------------------------------------------------------- RING network
_RING = None
_NETS: dict = {}


def _ring():
    """Import jax + ring once, single-threaded XLA on the CPU."""
    global _RING
    if _RING is None:
        os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
        os.environ.setdefault("JAX_PLATFORMS", "cpu")
        import warnings

        warnings.filterwarnings("ignore", module="ring")
        import ring

        _RING = ring
    return _RING


def _net(Ts: float, rate_aware: bool, use_lpf: bool):
    """``ring.RING(lam=[-1, 0], Ts, ...)`` (cached)."""
    key = (round(Ts, 12), rate_aware, use_lpf)
    if key not in _NETS:
        ring = _ring()
        _NETS[key] = ring.RING(list(LAM), Ts, use_100Hz_RING=not rate_aware, use_lpf=use_lpf)
    return _NETS[key]


def _params_file(Ts: float, rate_aware: bool) -> str:
    return ("0x1d76628065a71e0f.pickle (100 Hz only, F=9)" if (Ts == 0.01 and not rate_aware)
            else "0x13e3518065c21cd8.pickle (rate-aware 40-200 Hz, F=10 incl. Ts)")


def _resample(time_s: np.ndarray, signals: list[np.ndarray], rate_hz: float) -> tuple[np.ndarray, list]:
    """Signals (N, 3) at ``time_s`` → uniform ``rate_hz`` grid; anti-alias low-pass when downsampling."""
    from scipy.interpolate import CubicSpline
    from scipy.signal import butter, sosfiltfilt

    fs = 1.0 / np.median(np.diff(time_s))
    t_new = np.arange(time_s[0], time_s[-1] + 1e-9, 1.0 / rate_hz)
    out = []
    for x in signals:
        if fs > rate_hz:
            sos = butter(4, 0.4 * rate_hz, fs=fs, output="sos")
            x = sosfiltfilt(sos, x, axis=0)
        out.append(CubicSpline(time_s, x, axis=0)(t_new))
    return t_new, out


def ring_relative_orientation(time_s: np.ndarray, thigh_acc: np.ndarray, thigh_gyr: np.ndarray,
                              shank_acc: np.ndarray, shank_gyr: np.ndarray, *,
                              joint_axis_shank_sensor: np.ndarray | None = None, rate_mode: str = "auto",
                              use_lpf: bool = True) -> tuple[np.ndarray, dict]:
    """RING's estimate of the shank IMU's orientation relative to the thigh IMU.

    Args:
        time_s: (N,) s, uniform.  thigh_acc, shank_acc: (N, 3) specific force, m/s², sensor frames (+9.81 up
            at rest).  thigh_gyr, shank_gyr: (N, 3) angular rate, rad/s, sensor frames.
        joint_axis_shank_sensor: optional (3,) known hinge axis fed to node 1's joint-axis features (default:
            zeros = unknown, as genulab).
        rate_mode: "auto", "resample" or "rate_aware" (module docstring).
        use_lpf: keep RING's 10 Hz forward-backward output low-pass (RING's default).
    Returns:
        q_thigh_shank_sensor: (N, 4) unit quaternions, scalar-first, mapping shank-IMU coordinates to
            thigh-IMU coordinates (``v_thigh_sensor = q ⊗ v_shank_sensor ⊗ q*``), at ``time_s``.
        info: JSON-able dict (rate, parameters, resampling, wall time, frames).
    """
    t0 = time.perf_counter()
    time_s = np.asarray(time_s, float)
    arrays = [np.asarray(a, float) for a in (thigh_acc, thigh_gyr, shank_acc, shank_gyr)]
    n = time_s.shape[0]
    for name, a in zip(("thigh_acc", "thigh_gyr", "shank_acc", "shank_gyr"), arrays, strict=True):
        if a.shape != (n, 3):
            raise ValueError(f"{name} has shape {a.shape}, expected ({n}, 3)")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains NaN or inf")
    if n < 10:
        raise ValueError(f"only {n} samples")
    dt = np.diff(time_s)
    fs = float(1.0 / np.median(dt))
    if np.any(dt <= 0) or np.ptp(dt) > 1e-3 * np.median(dt):
        raise ValueError("time_s is not a uniform, increasing time base")
    if rate_mode not in ("auto", "resample", "rate_aware"):
        raise ValueError(f"rate_mode {rate_mode!r}: expected auto, resample or rate_aware")

    at_100 = abs(fs - 100.0) < 1e-6 * fs
    in_range = RING_TRAINED_RATES_HZ[0] <= fs <= RING_TRAINED_RATES_HZ[1]
    if rate_mode == "rate_aware" and not in_range:
        raise ValueError(f"rate_mode 'rate_aware' at {fs:.3g} Hz: RING's rate-aware parameters were trained on "
                         f"{RING_TRAINED_RATES_HZ[0]:.0f}-{RING_TRAINED_RATES_HZ[1]:.0f} Hz")
    resample = (rate_mode == "resample" and not at_100) or (rate_mode == "auto" and not at_100 and not in_range)
    rate_aware = rate_mode == "rate_aware" or (rate_mode == "auto" and not at_100 and in_range)
    if resample:
        t_run, arrays_run = _resample(time_s, arrays, RESAMPLE_RATE_HZ)
        Ts = 0.01
    else:
        t_run, arrays_run = time_s, arrays
        Ts = 0.01 if at_100 else 1.0 / fs

    X = np.zeros((len(t_run), 2, 9), dtype=np.float32)
    X[:, 0, 0:3], X[:, 0, 3:6], X[:, 1, 0:3], X[:, 1, 3:6] = arrays_run
    if joint_axis_shank_sensor is not None:
        axis = np.asarray(joint_axis_shank_sensor, float)
        if axis.shape != (3,) or not np.isfinite(axis).all() or np.linalg.norm(axis) < 1e-9:
            raise ValueError(f"joint_axis_shank_sensor must be a finite non-zero (3,) vector, got {axis}")
        X[:, 1, 6:9] = axis / np.linalg.norm(axis)
    net = _net(Ts, rate_aware, use_lpf)
    t_net = time.perf_counter()
    import jax.experimental

    with jax.experimental.disable_x64():      # RING's parameters and GRU state are float32
        yhat, _ = net.apply(X)
    q = _qnormalize(np.asarray(yhat, dtype=float)[:, 1, :])
    net_s = time.perf_counter() - t_net
    if resample:
        q = _slerp(time_s, t_run, q)
    info = {
        "method": "imt-ring pretrained RING, lam=[-1, 0], 6D (no magnetometer)",
        "ring_version": _ring_version(),
        "output_frames": "q maps shank-IMU coordinates to thigh-IMU coordinates (q_thigh_sensor_shank_sensor)",
        "rate_hz_input": fs, "rate_hz_network": 1.0 / Ts, "Ts": Ts, "resampled": bool(resample),
        "rate_mode": rate_mode, "params": _params_file(Ts, rate_aware),
        "joint_axis": "known (shank sensor frame)" if joint_axis_shank_sensor is not None else "unknown (zeros)",
        "joint_axis_shank_sensor": (None if joint_axis_shank_sensor is None
                                    else np.asarray(joint_axis_shank_sensor, float).tolist()),
        "output_lowpass": f"RING LPF_FilterWrapper {LPF_CUTOFF_HZ:g} Hz filtfilt" if use_lpf else "none",
        "n_samples": int(n), "network_s": net_s, "wall_s": time.perf_counter() - t0,
    }
    return q, info


def _ring_version() -> str:
    try:
        from importlib.metadata import version

        return version("imt-ring")
    except Exception:
        return "unknown"


# -------------------------------------------------------------------------------------------- checks
def truth_sensor_relative(rec) -> np.ndarray:
    """``q_thigh_sensor_segment ⊗ q_thigh_shank ⊗ q_shank_sensor_segment*`` (N, 4): shank IMU → thigh IMU."""
    return _qnormalize(_qmul(_qmul(rec.q_thigh_sensor_segment, rec.q_thigh_shank),
                             _qconj(rec.q_shank_sensor_segment)))


def _synthetic_hinge(mount: np.ndarray, duration_s: float = 60.0, rate_hz: float = 100.0,
                     static: bool = False):
    """Synthetic thigh/shank IMU pair (numpy, independent of RING's simulator).

    The thigh IMU is still and tilted; the shank IMU turns about a horizontal hinge axis j with
    θ(t) = 45° + 40° sin(2π·0.2 t) (``static``: θ = 45° throughout), lever arm ≈ 0.16 m from the hinge.
    Truth ``q_ts_ss(t) = exp(θ j_t) ⊗ mount`` (shank IMU → thigh IMU coordinates): with ``mount`` = identity the
    axis has the same coordinates in both IMU frames (the kind of pair RING's training chains have), otherwise
    the shank IMU is mounted with that constant extra rotation.  Signals are computed at 10× the rate (finite
    differences of the IMU position, analytic rate θ'·j) and point-sampled.
    Returns time_s, acc_t, gyr_t, acc_s, gyr_s (SI, sensor frames), q_ts_ss (N, 4).
    """
    q_w_t = _qnormalize(np.array([0.9, 0.2, -0.3, 0.25]))                    # thigh IMU → world, fixed
    j_t = _qrotate(_qconj(q_w_t), np.array([0.0, 1.0, 0.0]))                 # world y: horizontal
    up = 10
    dt = 1.0 / (rate_hz * up)
    t_f = np.arange(int(duration_s * rate_hz * up) + 2 * up) * dt
    theta = np.deg2rad(45.0) + (0.0 if static else np.deg2rad(40.0)) * np.sin(2 * np.pi * 0.2 * t_f)
    q_ts_ss = _qmul(_qexp(theta[:, None] * j_t), mount)
    q_w_s = _qmul(q_w_t, q_ts_ss)
    lever_s = _qrotate(_qconj(mount), np.array([0.05, -0.15, 0.03]))         # in shank IMU coordinates
    p = _qrotate(q_w_s, lever_s)                                             # world position, hinge at 0
    acc_w = np.zeros_like(p)
    acc_w[1:-1] = (p[2:] - 2 * p[1:-1] + p[:-2]) / dt**2
    acc_s = _qrotate(_qconj(q_w_s), acc_w + np.array([0.0, 0.0, 9.81]))
    gyr_s = np.gradient(theta, dt)[:, None] * _qrotate(_qconj(mount), j_t)  # θ' · j in shank IMU coords
    keep = slice(up, up + int(duration_s * rate_hz) * up, up)
    n = len(t_f[keep])
    acc_t = np.tile(_qrotate(_qconj(q_w_t), np.array([0.0, 0.0, 9.81])), (n, 1))
    return np.arange(n) / rate_hz, acc_t, np.zeros((n, 3)), acc_s[keep], gyr_s[keep], q_ts_ss[keep]


def selfcheck() -> bool:
    """RING's output convention on synthetic data, and the alignment function on a known case.

    (a) Alignment: ``est = A ⊗ ref ⊗ B`` exactly → RMS 0, A and B recovered; 2° noise per axis → ≈ 3.46°.
    (b) A static pair with a known relative rotation: only inclination is observable; the gravity test
        ``q ⊗ acc_shank ∥ acc_thigh`` tells the direction of RING's quaternion (it fails for ``q*``).
    (c) A slow hinge with the axis at the same coordinates in both IMU frames: RING's output vs q_ts_ss and
        vs its conjugate.
    (d) (information) The same hinge with the shank IMU mounted with an arbitrary extra rotation.
    (e) RING on RING's own RCMG two-segment data (:func:`_ring_own_chain_error_deg`): median error < 10°.
    """
    ok = True
    rng = np.random.default_rng(1)
    ref = _qnormalize(_qmul(_qexp(rng.normal(size=(2000, 3)) * 0.6), _qnormalize(rng.normal(size=4))))
    a_true, b_true = _qnormalize(rng.normal(size=4)), _qnormalize(rng.normal(size=4))
    est = _qmul(_qmul(a_true, ref), b_true)
    res = align_constant_rotations(est, ref)
    print(f"(a) alignment, exact A·ref·B: rms {res['rms_deg']:.1e}° (raw {res['raw_rms_deg']:.1f}°), "
          f"A error {quaternion_angle_deg(res['A'], a_true):.1e}°, B error "
          f"{quaternion_angle_deg(res['B'], b_true):.1e}°")
    ok &= res["rms_deg"] < 1e-4
    noisy = _qmul(est, _qexp(rng.normal(size=(2000, 3)) * np.deg2rad(2.0)))
    res = align_constant_rotations(noisy, ref)
    print(f"(a) alignment, 2°/axis noise: rms {res['rms_deg']:.2f}° (expected ≈ {2.0 * np.sqrt(3):.2f}°), "
          f"A error {quaternion_angle_deg(res['A'], a_true):.2f}°")
    ok &= abs(res["rms_deg"] - 2.0 * np.sqrt(3)) < 0.3

    identity = np.array([1.0, 0.0, 0.0, 0.0])
    arbitrary = _qnormalize(np.array([0.3, -0.6, 0.2, 0.7]))
    cases = (("(b) static pair, known relative rotation of 129°", arbitrary, True),
             ("(c) slow hinge θ = 45° ± 40° at 0.2 Hz, axis equal in both IMU frames", identity, False),
             ("(d) the same hinge, shank IMU mounted with an extra 145° rotation", arbitrary, False))
    for label, mount, static in cases:
        t, acc_t, gyr_t, acc_s, gyr_s, truth = _synthetic_hinge(mount, static=static)
        q, info = ring_relative_orientation(t, acc_t, gyr_t, acc_s, gyr_s)
        late = t > 20.0

        def gravity_angle(qq, acc_s=acc_s, acc_t=acc_t):
            v = _qnormalize(_qrotate(qq, acc_s))
            return np.rad2deg(np.arccos(np.clip(np.sum(v * _qnormalize(acc_t), axis=1), -1.0, 1.0)))

        g_direct, g_conj = np.median(gravity_angle(q)[late]), np.median(gravity_angle(_qconj(q))[late])
        e_direct = np.median(quaternion_angle_deg(q, truth)[late])
        e_conj = np.median(quaternion_angle_deg(_qconj(q), truth)[late])
        print(f"{label} (RING {info['wall_s']:.1f} s; medians over t > 20 s):")
        print(f"    gravity angle(q ⊗ acc_shank, acc_thigh) {g_direct:.2f}°   with q*: {g_conj:.2f}°")
        print(f"    angle(q, q_ts_ss) {e_direct:.2f}°   angle(q*, q_ts_ss) {e_conj:.2f}°")
        if label.startswith("(b)"):
            ok &= g_direct < 10.0 < g_conj
        elif label.startswith("(c)"):
            ok &= e_direct < 10.0 < e_conj and g_direct < 10.0
        else:
            al = align_constant_rotations(q[late], truth[late])
            print(f"    after removing the best constant rotations: {al['rms_deg']:.2f}° RMS (information)")
    median = _ring_own_chain_error_deg()
    print(f"(e) RING's own RCMG two-segment chain (rr joint, 'standard' MotionConfig, RING's noisy IMU model, "
          f"60 s): median angle(q, RING's rel_pose truth) over t > 10 s {median:.2f}°")
    ok &= median < 10.0
    print("convention: RING's node-1 output maps shank-IMU coordinates to thigh-IMU coordinates — selfcheck "
          + ("passed" if ok else "FAILED"))
    return ok


_RING_OWN_CHAIN_XML = """
<x_xy model="lam2">
  <options dt="0.01" gravity="0.0 0.0 9.81"/>
  <worldbody>
    <body joint="free" name="seg1" pos="0.2 0.0 0.0" pos_min="0.15 -0.05 -0.05" pos_max="0.35 0.05 0.05"
          damping="5.0 5.0 5.0 25.0 25.0 25.0">
      <geom pos="0.1 0.0 0.0" mass="1.0" type="box" dim="0.2 0.05 0.05"/>
      <body joint="frozen" name="imu1" pos="0.1 0.0 0.035" pos_min="0.05 -0.05 -0.05" pos_max="0.15 0.05 0.05"/>
      <body joint="rr" name="seg2" pos="0.2 0.0 0.0" pos_min="0.0 -0.05 -0.05" pos_max="0.35 0.05 0.05"
            damping="3.0">
        <geom pos="0.1 0.0 0.0" mass="1.0" type="box" dim="0.2 0.05 0.05"/>
        <body joint="frozen" name="imu2" pos="0.1 0.0 0.035" pos_min="0.05 -0.05 -0.05"
              pos_max="0.15 0.05 0.05"/>
      </body>
    </body>
  </worldbody>
</x_xy>
"""


def _ring_own_chain_error_deg(seed: int = 5) -> float:
    """RING on data of the kind it was trained on, as a reference for its accuracy.

    A two-segment chain as in RING's training script (free root, ``rr`` hinge with a random axis, IMUs on the
    segments at random positions with no rotation), RCMG ``MotionConfig.from_register("standard")`` for 60 s,
    RING's IMU model with its default noise and filters (``RCMG(add_X_imus=True)``), truth = RING's ``rel_pose``.
    Returns the median angle [deg] between :func:`ring_relative_orientation` and the truth over t > 10 s.
    """
    from dataclasses import replace

    ring = _ring()
    system = ring.System.create(_RING_OWN_CHAIN_XML)
    config = replace(ring.MotionConfig.from_register("standard"), T=60.0)
    rcmg = ring.RCMG(system, config, add_X_imus=True, add_y_relpose=True, randomize_positions=True,
                     randomize_joint_params=True, disable_tqdm=True)
    X, y = rcmg.to_list(sizes=1, seed=seed)[0]
    t = np.arange(len(X["seg1"]["acc"])) * 0.01
    q, _ = ring_relative_orientation(t, X["seg1"]["acc"], X["seg1"]["gyr"], X["seg2"]["acc"], X["seg2"]["gyr"])
    return float(np.median(quaternion_angle_deg(q, np.asarray(y["seg2"], float))[t > 10.0]))


def process(path: Path, out_dir: Path, rate_mode: str, known_axis: bool, use_lpf: bool) -> Path:
    """Run RING on one ValidationRecording file, write ``out_dir/<stem>.ring.npz``, print the figures."""
    from bench.validation.records import load

    rec = load(path)
    axis = rec.axis_shank_sensor if known_axis else None
    q, info = ring_relative_orientation(rec.time_s, rec.thigh_acc, rec.thigh_gyr, rec.shank_acc, rec.shank_gyr,
                                        joint_axis_shank_sensor=axis, rate_mode=rate_mode, use_lpf=use_lpf)
    info["recording"] = rec.name
    info["source_file"] = str(path)
    truth = truth_sensor_relative(rec)
    line = f"{rec.name:<44s} {rec.rate_hz:6.1f} Hz  RING {info['wall_s']:5.1f} s"
    if np.all(np.isfinite(truth)):
        al = align_constant_rotations(q, truth)
        warm = rec.time_s - rec.time_s[0] > 10.0
        info["sanity"] = {"raw_rms_deg": al["raw_rms_deg"], "aligned_rms_deg": al["rms_deg"],
                          "aligned_rms_after_10s_deg": float(np.sqrt(np.nanmean(al["angle_deg"][warm] ** 2))),
                          "A": al["A"].tolist(), "B": al["B"].tolist()}
        line += (f"  sensor-frame RMS: raw {al['raw_rms_deg']:6.2f}°  aligned {al['rms_deg']:6.2f}°  "
                 f"(aligned, t > 10 s: {info['sanity']['aligned_rms_after_10s_deg']:6.2f}°)")
    else:
        line += "  (no truth mount: no sanity figure)"
    out = out_dir / (path.name[:-len(".npz")] + ".ring.npz")
    np.savez_compressed(out, time_s=rec.time_s, q_thigh_shank_sensor=q, info=np.array(json.dumps(info)))
    print(line, flush=True)
    return out


def _inputs(items: list[str]) -> list[Path]:
    paths = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            paths += sorted(f for f in p.glob("*.npz") if not f.name.endswith(".ring.npz"))
        elif p.is_file():
            paths.append(p)
        else:
            raise SystemExit(f"ring_peer: {item}: no such file or directory")
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Run the pretrained RING network on ValidationRecording files.")
    parser.add_argument("inputs", nargs="*", help=".npz files or directories of them")
    parser.add_argument("--out", help="output directory for <stem>.ring.npz")
    parser.add_argument("--rate-mode", default="auto", choices=("auto", "resample", "rate_aware"))
    parser.add_argument("--known-axis", action="store_true",
                        help="feed the recording's axis_shank_sensor (bone +Z in the shank sensor frame) as "
                             "RING's joint axis")
    parser.add_argument("--no-lpf", action="store_true", help="switch RING's 10 Hz output low-pass off")
    parser.add_argument("--selfcheck", action="store_true", help="RING's output convention on synthetic data")
    args = parser.parse_args(argv)
    status = 0
    if args.selfcheck:
        status |= 0 if selfcheck() else 1
    if args.inputs:
        if not args.out:
            parser.error("--out DIR is required with input files")
        out_dir = Path(args.out)
        out_dir.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        paths = _inputs(args.inputs)
        failed = 0
        for path in paths:
            try:
                process(path, out_dir, args.rate_mode, args.known_axis, not args.no_lpf)
            except (ValueError, KeyError, OSError, zipfile.BadZipFile) as exc:
                failed += 1
                print(f"ring_peer: {path}: {exc}", file=sys.stderr)
        print(f"{len(paths) - failed} of {len(paths)} recordings in {time.perf_counter() - t0:.0f} s → {out_dir}")
        status |= 1 if failed else 0
    elif not args.selfcheck:
        parser.error("give input files/directories with --out DIR, or --selfcheck")
    return status


if __name__ == "__main__":
    sys.exit(main())
