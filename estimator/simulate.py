"""Physically consistent thigh/shank IMU simulator with known truth.

Used by tests, benchmarks and the demo, so it must be *exactly* right: the gyroscope is the true angular
velocity of the sensor, the accelerometer the true specific force of the sensor's origin, both in the
sensor frame, at the instant of each output sample.

Frames (see also :mod:`estimator.angles`)
-----------------------------------------
* World: X = initial walking/facing direction, Y = up, Z = to the subject's right.  Gravity
  ``g = (0, -GRAVITY, 0)``; specific force ``f = a - g`` (at rest the accelerometer reads +9.81 along up).
* Segments (both legs): X anterior, Y superior, Z to the subject's right.  In the initial quiet standing
  every segment frame *is* the world frame (segments vertical, knee angles 0), which is what the
  estimator's default standing calibration assumes — unless a :class:`StandingPose` is given: then the
  knee has that flexion (contracture) and varus throughout, on top of the task's motion, and the thigh that
  inclination and adduction (hip-flexion and hip-adduction offsets); the shank follows from the knee.
* The knee is a rotation about a fixed knee centre, the origin of both segment frames:
  ``q_world_shank = q_world_thigh ⊗ knee_rotation(flexion, varus, internal_rotation, side)``; the hip centre
  is at ``(0, L_thigh, 0)`` in thigh coordinates, the ankle at ``(0, -L_shank, 0)`` in shank coordinates.
* Thigh: ``q_world_thigh = Ry(heading) ⊗ Rz(hip_flexion) ⊗ Rx(±adduction) ⊗ Ry(±internal rotation)``
  (signs mirrored for the left leg so that the anatomical meanings are the same).  "Hip flexion" here is
  the thigh's inclination from the vertical in the sagittal plane (there is no pelvis in the model).
* Sensors: ``q_world_sensor = q_world_segment ⊗ q_segment_sensor(t)``, position
  ``p_sensor = p_knee + R_world_segment · r_sensor_segment(t)``; without soft tissue both are constant.

Numerics
--------
All motion is defined by analytic, C³ functions of time (septic smoothstep keyframes, truncated Fourier
gait curves, sums of sinusoids).  Conceptually the signals live on an internal grid at 10× the output
rate; we evaluate that grid only at the 5 points around each output sample that the 4th-order central
stencils need (identical to computing the whole grid and decimating, at half the cost):

* angular velocity (sensor frame): ``ω = d/dt log(q_k* ⊗ q(t))`` at ``t_k`` by the 5-point stencil,
* world acceleration: 5-point second difference of the sensor position, plus a 5-point first difference
  of the walking-progression velocity (the forward path is the integral of speed along the heading; we
  differentiate its velocity instead of integrating it, so nothing drifts or loses precision).

Truncation errors are O(h⁴) with h = 1/(10·rate): ≲ 1e-8 rad/s and m/s² for these motions.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from estimator import quaternion as qt
from estimator.angles import SIDES, knee_rotation
from estimator.recording import GRAVITY, MAX_RATE_HZ, MIN_RATE_HZ, Recording

__all__ = ["TASKS", "NOISE_MODELS", "MOUNTS", "SECONDARY_MODELS", "NOISE_SPECS", "Simulation", "Truth", "StandingPose",
           "simulate"]

TASKS = ("lunge", "squat", "gait", "gait_turns", "bench", "long_walk")
NOISE_MODELS = ("none", "mtw", "lowcost")
MOUNTS = ("lateral", "random")
# the knee's secondary motion (see _secondary): the default hysteresis loop alone, or with one more model on top
SECONDARY_MODELS = ("hysteresis", "play", "phase_shifted", "screw_home")

OVERSAMPLE = 10          # internal grid = 10 × output rate
STANDING_S = 3.0         # initial quiet standing (truly still): truth.standing_window_s = (0, STANDING_S)
_MOTION_START_S = STANDING_S + 0.05  # first movement; the margin keeps the stencils of the window's samples still
_REP_TASKS = ("lunge", "squat", "bench")
_DEFAULT_DURATION_S = {"gait": 30.0, "gait_turns": 60.0, "long_walk": 600.0}
_DEFAULT_REPS = {"lunge": 5, "squat": 5, "bench": 10}
_MAX_DURATION_S = 3600.0
_DEG = np.pi / 180.0
_ANKLE_HEIGHT = 0.08     # m, ankle centre above the floor
_HIP_HALF_WIDTH = 0.09   # m, hip centre lateral of the pelvis midline
_CHUNK = 20000           # output samples evaluated at once (bounds memory for long, fast recordings)

# Per-axis sensor error model.  Densities: °/s/√Hz and m/s²/√Hz; bias walk: °/s/√s.
NOISE_SPECS = {
    "mtw": dict(gyr_density_dps=0.01, gyr_bias_dps=0.1, gyr_walk_dps=0.0003, gyr_scale=0.001,
                acc_density=0.0015, acc_bias=0.02, acc_scale=0.001, gyr_range_dps=2000.0, acc_range_g=16.0),
    "lowcost": dict(gyr_density_dps=0.03, gyr_bias_dps=1.0, gyr_walk_dps=0.003, gyr_scale=0.01,
                    acc_density=0.004, acc_bias=0.08, acc_scale=0.01, gyr_range_dps=2000.0, acc_range_g=8.0),
}


# --------------------------------------------------------------------------------------------- results

@dataclass(frozen=True)
class StandingPose:
    """A patient's static knee and thigh posture, degrees (the simulator's edge), present in the quiet
    standing and carried through the whole motion as offsets.

    flexion_deg : knee flexion while standing (a flexion contracture, > 0; hyperextension < 0).
    varus_deg : knee varus while standing (genu varum > 0, valgum < 0).
    thigh_inclination_deg : thigh tilt in the sagittal plane, the knee anterior of the hip > 0 (hip
        flexion); default half the knee flexion, so that the knee sits ahead of both hip and ankle.
    thigh_adduction_deg : thigh tilt in the frontal plane, the knee medial of the hip > 0 (hip adduction).

    The shank follows from the knee: its sagittal tilt (ankle anterior of the knee > 0) is
    ``thigh_inclination − flexion`` and its frontal tilt (ankle medial of the knee > 0) about
    ``thigh_adduction + varus`` (:mod:`estimator.alignment` has the exact relations).
    """

    flexion_deg: float = 0.0
    varus_deg: float = 0.0
    thigh_inclination_deg: float | None = None
    thigh_adduction_deg: float = 0.0

    def offsets_rad(self) -> dict:
        """{"flexion", "varus", "hip_flexion", "hip_adduction"} in rad."""
        incl = 0.5 * self.flexion_deg if self.thigh_inclination_deg is None else self.thigh_inclination_deg
        return {"flexion": self.flexion_deg * _DEG, "varus": self.varus_deg * _DEG,
                "hip_flexion": incl * _DEG, "hip_adduction": self.thigh_adduction_deg * _DEG}


@dataclass(frozen=True)
class Truth:
    """Ground truth of a simulation, sampled at the output times.

    Attributes
    ----------
    time_s : (N,) s, identical to ``recording.time_s``.
    flexion_deg, varus_deg, internal_rotation_deg : (N,) bone (segment) knee angles, degrees,
        :mod:`estimator.angles` convention (positive = flexion / varus / internal rotation on both legs).
    q_world_thigh, q_world_shank : (N, 4) segment frames in the world (segment → world coordinates).
    q_world_thigh_sensor, q_world_shank_sensor : (N, 4) actual sensor orientations (sensor → world),
        including soft-tissue wobble; these are what the gyroscopes integrate to.
    q_thigh_sensor_nominal, q_shank_sensor_nominal : (4,) mount ``q_segment_sensor`` (sensor → segment
        coordinates) without wobble.
    joint_axis_thigh_sensor, joint_axis_shank_sensor : (3,) unit knee flexion axis (segment +Z) in each
        sensor frame (nominal mount).
    joint_center_thigh_sensor, joint_center_shank_sensor : (3,) m, knee centre relative to the sensor
        origin, sensor coordinates (nominal mount).
    standing_window_s : (start, end) s of the initial quiet standing (segments = world frame, no motion).
    repetitions_s : (start, end) s of each completed lunge/squat/bench repetition.
    aborted_s : (start, end) s of aborted repetitions (not in ``repetitions_s``).
    heel_strikes_s : heel strikes of the measured leg (walking tasks), s.
    sensor_errors : realised sensor errors per sensor, SI units (rad/s, m/s², fractions), for debugging:
        ``{"thigh": {"gyr_bias": (3,), "gyr_bias_t": (N,3), "gyr_scale": (3,), "gyr_noise_std": float,
        "acc_bias": (3,), "acc_scale": (3,), "acc_noise_std": float}, "shank": {...}}`` (empty for "none").
    body : subject and motion parameters (segment lengths m, secondary-motion coefficients, mount
        positions, …) for debugging.
    secondary : the secondary-motion model (:data:`SECONDARY_MODELS`).
    coupled_varus_deg, coupled_rotation_deg : (N,) the part of varus / internal rotation that is a fixed
        linear function of flexion ("screw_home"; zeros otherwise): a functional axis absorbs it
        (docs/method.md §4), so it is scored by the band's coverage, not by the angle error.
    """

    time_s: np.ndarray
    flexion_deg: np.ndarray
    varus_deg: np.ndarray
    internal_rotation_deg: np.ndarray
    q_world_thigh: np.ndarray
    q_world_shank: np.ndarray
    q_world_thigh_sensor: np.ndarray
    q_world_shank_sensor: np.ndarray
    q_thigh_sensor_nominal: np.ndarray
    q_shank_sensor_nominal: np.ndarray
    joint_axis_thigh_sensor: np.ndarray
    joint_axis_shank_sensor: np.ndarray
    joint_center_thigh_sensor: np.ndarray
    joint_center_shank_sensor: np.ndarray
    standing_window_s: tuple[float, float]
    repetitions_s: tuple[tuple[float, float], ...]
    aborted_s: tuple[tuple[float, float], ...]
    heel_strikes_s: tuple[float, ...]
    side: str
    task: str
    noise: str
    mount: str
    seed: int
    soft_tissue: bool
    sensor_errors: dict
    body: dict = field(default_factory=dict)
    secondary: str = "hysteresis"
    coupled_varus_deg: np.ndarray | None = None
    coupled_rotation_deg: np.ndarray | None = None


@dataclass(frozen=True)
class Simulation:
    """``recording``: the simulated IMU data (output rate, SI units, ``source=f"simulated {task}"``);
    ``truth``: what really happened."""

    recording: Recording
    truth: Truth


# ------------------------------------------------------------------------------------ smooth primitives

def _smoothstep(x: np.ndarray) -> np.ndarray:
    """Septic smoothstep on [0, 1] (clipped outside): 0→1 with zero 1st–3rd derivatives at both ends (C³)."""
    x = np.clip(x, 0.0, 1.0)
    return x ** 4 * (35.0 + x * (-84.0 + x * (70.0 - 20.0 * x)))


def _smoothstep_integral(x: np.ndarray) -> np.ndarray:
    """∫₀ˣ smoothstep, x clipped to [0, 1] (value 0.5 at x = 1)."""
    x = np.clip(x, 0.0, 1.0)
    return x ** 5 * (7.0 + x * (-14.0 + x * (10.0 - 2.5 * x)))


class _Keys:
    """C³ keyframe curve through knots ``(t_i, v_i)``: smoothstep blends between consecutive knots.

    Velocity, acceleration and jerk are zero at every knot (a hold is two knots with equal values), the
    value is constant before the first and after the last knot.  Why: keyframes make task scripts easy to
    read, and the blend guarantees continuous accelerations without any global spline fitting.
    """

    def __init__(self, knots: list[tuple[float, float]]):
        kt, kv = (np.array(a, dtype=float) for a in zip(*sorted(knots, key=lambda k: k[0]), strict=True))
        if kt.size == 1:
            kt, kv = np.array([kt[0], kt[0] + 1.0]), np.array([kv[0], kv[0]])
        if np.any(np.diff(kt) <= 0):
            raise AssertionError(f"keyframe times must be strictly increasing: {kt}")
        self.t, self.v = kt, kv
        self.dt = np.diff(kt)
        self.dv = np.diff(kv)
        # cumulative integral at the knots (each blend contributes v_i·Δ + Δv·Δ/2)
        self.cum = np.concatenate([[0.0], np.cumsum(kv[:-1] * self.dt + 0.5 * self.dv * self.dt)])

    def _locate(self, t):
        t = np.asarray(t, dtype=float)
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, self.t.size - 2)
        return t, i, (t - self.t[i]) / self.dt[i]

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t, i, x = self._locate(t)
        return self.v[i] + self.dv[i] * _smoothstep(x)

    def integral(self, t: np.ndarray) -> np.ndarray:
        """∫_{t_0}^{t} value dt (exact), with constant extension before/after the knots."""
        t, i, x = self._locate(t)
        xc = np.clip(x, 0.0, 1.0)
        out = self.cum[i] + self.dt[i] * (self.v[i] * xc + self.dv[i] * _smoothstep_integral(xc))
        out = out + np.where(t < self.t[0], self.v[0] * (t - self.t[0]), 0.0)
        return out + np.where(t > self.t[-1], self.v[-1] * (t - self.t[-1]), 0.0)


class _Periodic:
    """Smooth periodic curve of the gait phase (period 1) through keypoints ``(percent, degrees)``.

    A periodic cubic spline through the keypoints, truncated to 10 Fourier harmonics: analytic (C^∞)
    and within ~0.2° of the keypoints.  Returns radians.
    """

    def __init__(self, keypoints: tuple[tuple[float, float], ...], harmonics: int = 10):
        from scipy.interpolate import CubicSpline

        pct, deg = np.array(keypoints, dtype=float).T
        spline = CubicSpline(pct / 100.0, deg, bc_type="periodic")
        n = 512
        c = np.fft.rfft(spline(np.arange(n) / n)) / n
        c = c[: harmonics + 1].copy()
        c[1:] *= 2.0
        self.c = c * _DEG

    def __call__(self, phase: np.ndarray) -> np.ndarray:
        z = np.exp(2j * np.pi * np.asarray(phase, dtype=float))
        zn = np.ones_like(z)
        out = np.full(z.shape, self.c[0].real)
        for cn in self.c[1:]:
            zn = zn * z
            out += (cn * zn).real
        return out


# Standard gait curves, percent of the stride from heel strike of the measured leg (Perry / Winter-like).
_GAIT_KNEE_FLEXION = ((0, 5), (3, 8), (8, 14), (15, 18), (22, 15), (30, 9), (40, 5), (46, 6), (52, 12),
                      (58, 25), (63, 40), (68, 54), (72, 60), (76, 58), (82, 47), (88, 30), (94, 13), (100, 5))
_GAIT_THIGH_INCLINATION = ((0, 30), (8, 28), (20, 18), (35, 5), (50, -7), (55, -10), (60, -8), (65, -2),
                           (72, 10), (80, 22), (87, 31), (93, 32), (100, 30))
_GAIT_HIP_ADDUCTION = ((0, 1), (12, 6), (30, 4), (50, -2), (62, -6), (75, -3), (90, 0), (100, 1))
_GAIT_HIP_ROTATION = ((0, 3), (15, 4), (40, 0), (55, -4), (70, -3), (85, 2), (100, 3))
_CURVES: dict[str, _Periodic] = {}


def _curve(name: str) -> _Periodic:
    if not _CURVES:
        _CURVES.update(knee=_Periodic(_GAIT_KNEE_FLEXION), thigh=_Periodic(_GAIT_THIGH_INCLINATION),
                       add=_Periodic(_GAIT_HIP_ADDUCTION), rot=_Periodic(_GAIT_HIP_ROTATION))
    return _CURVES[name]


def _rot_x(a):
    a = np.asarray(a, dtype=float)
    return qt.from_rotvec(np.stack([a, np.zeros_like(a), np.zeros_like(a)], axis=-1))


def _rot_y(a):
    a = np.asarray(a, dtype=float)
    return qt.from_rotvec(np.stack([np.zeros_like(a), a, np.zeros_like(a)], axis=-1))


def _rot_z(a):
    a = np.asarray(a, dtype=float)
    return qt.from_rotvec(np.stack([np.zeros_like(a), np.zeros_like(a), a], axis=-1))


# ------------------------------------------------------------------------------------------ motion plans

@dataclass
class _Plan:
    """A task's motion as functions of time (arrays of any shape → same shape, radians / metres).

    ``anchor`` says which point ``anchor_pos`` positions: the "hip" centre or the "ankle" centre (planted
    foot: squat, lunge).  ``anchor_vel`` is the velocity of an additional, integrated displacement (the
    walking progression along the heading); its position is never needed, only its derivative.
    """

    duration_s: float
    flexion: Callable
    hip_flexion: Callable
    hip_adduction: Callable
    hip_rotation: Callable
    heading: Callable
    activity: Callable                 # 0 when still, 1 when moving (gates the soft-tissue jiggle)
    anchor: str
    anchor_pos: Callable               # t → (..., 3)
    anchor_vel: Callable | None = None
    repetitions: list = field(default_factory=list)
    aborted: list = field(default_factory=list)
    heel_strikes: list = field(default_factory=list)
    info: dict = field(default_factory=dict)


def _const(value: float) -> Callable:
    return lambda t: np.full(np.shape(t), float(value))


class _KnotSet:
    """Collects keyframes per channel while a task script is written, starting from standing (0)."""

    def __init__(self, channels):
        self.k = {c: [(0.0, 0.0)] for c in channels}

    def add(self, channel, *knots):
        self.k[channel].extend(knots)

    def curve(self, channel) -> _Keys:
        return _Keys(self.k[channel])


def _lunge_params(rng, subj):
    j = lambda x: x * rng.uniform(0.9, 1.1)  # noqa: E731 - per-repetition timing jitter
    knee = subj["knee_peak"] + rng.uniform(-5.0, 5.0)
    hip = subj["hip_peak"] + rng.uniform(-3.0, 3.0)
    return dict(Ts=j(0.85), Td=j(1.0), Th=j(0.2), Ta=j(0.9), Tb=j(0.85), gap=rng.uniform(1.0, 1.8),
                knee=max(knee, hip + 8.0), hip=hip, knee_land=rng.uniform(8.0, 13.0),
                hip_land=rng.uniform(22.0, 28.0), knee_swing=rng.uniform(22.0, 28.0),
                hip_swing=rng.uniform(28.0, 33.0), lift=rng.uniform(0.04, 0.07),
                step=subj["step"] * rng.uniform(0.95, 1.05), add=rng.uniform(-3.0, 3.0), rot=rng.uniform(-3.0, 3.0))


def _lunge_duration(p, aborted):
    if aborted:
        return p["Ts"] + 0.5 * p["Td"] + 0.1 + 0.5 * p["Ta"] + p["Tb"]
    return p["Ts"] + p["Td"] + p["Th"] + p["Ta"] + p["Tb"]


def _lunge_knots(ks, t0, p, aborted, frac):
    """Forward lunge of the measured leg: step out, descend, hold, ascend, step back (ankle-anchored)."""
    Ts, Tb = p["Ts"], p["Tb"]
    Td, Th, Ta = (0.5 * p["Td"], 0.1, 0.5 * p["Ta"]) if aborted else (p["Td"], p["Th"], p["Ta"])
    knee, hip = p["knee"], p["hip"]
    if aborted:  # stops at frac of the peak knee flexion (hip scaled alike) and returns
        hip = p["hip_land"] + (frac * knee - p["knee_land"]) / (knee - p["knee_land"]) * (hip - p["hip_land"])
        knee = frac * knee
    t1 = t0 + Ts
    t2 = t1 + Td
    t3 = t2 + Th
    t4 = t3 + Ta
    t5 = t4 + Tb
    d = _DEG
    ks.add("knee", (t0, 0.0), (t0 + 0.45 * Ts, p["knee_swing"] * d), (t1, p["knee_land"] * d), (t2, knee * d),
           (t3, knee * d), (t4, p["knee_land"] * d), (t4 + 0.45 * Tb, p["knee_swing"] * d), (t5, 0.0))
    ks.add("hip", (t0, 0.0), (t0 + 0.55 * Ts, p["hip_swing"] * d), (t1, p["hip_land"] * d), (t2, hip * d),
           (t3, hip * d),
           (t4, p["hip_land"] * d), (t4 + 0.5 * Tb, 0.7 * p["hip_land"] * d), (t5, 0.0))
    ks.add("ax", (t0, 0.0), (t1, p["step"]), (t4, p["step"]), (t5, 0.0))
    ks.add("ay", (t0, 0.0), (t0 + 0.5 * Ts, p["lift"]), (t1, 0.0), (t4, 0.0), (t4 + 0.5 * Tb, 0.8 * p["lift"]),
           (t5, 0.0))
    depth = (hip - p["hip_land"]) / max(p["hip"] - p["hip_land"], 1e-6)
    ks.add("add", (t0, 0.0), (t1, 0.3 * p["add"] * d), (t2, depth * p["add"] * d), (t4, 0.3 * p["add"] * d),
           (t5, 0.0))
    ks.add("rot", (t0, 0.0), (t1, 0.3 * p["rot"] * d), (t2, depth * p["rot"] * d), (t4, 0.3 * p["rot"] * d),
           (t5, 0.0))
    return t5


def _squat_params(rng, subj):
    j = lambda x: x * rng.uniform(0.9, 1.1)  # noqa: E731
    return dict(Td=j(1.4), Th=rng.uniform(0.2, 0.5), Ta=j(1.3), gap=rng.uniform(1.5, 2.5),
                knee=subj["knee_peak"] + rng.uniform(-5.0, 5.0), tilt=subj["shank_tilt"] + rng.uniform(-2.0, 2.0),
                add=-rng.uniform(2.0, 6.0), rot=-rng.uniform(2.0, 6.0))


def _squat_duration(p, aborted):
    return (0.5 * p["Td"] + 0.1 + 0.5 * p["Ta"]) if aborted else (p["Td"] + p["Th"] + p["Ta"])


def _squat_knots(ks, t0, p, aborted, frac):
    """Two-legged squat, foot planted: knee and thigh inclination rise together (shank tilt = knee − hip)."""
    Td, Th, Ta = (0.5 * p["Td"], 0.1, 0.5 * p["Ta"]) if aborted else (p["Td"], p["Th"], p["Ta"])
    s = frac if aborted else 1.0
    knee, hip = s * p["knee"] * _DEG, s * (p["knee"] - p["tilt"]) * _DEG
    t1, t2, t3 = t0 + Td, t0 + Td + Th, t0 + Td + Th + Ta
    for ch, v in (("knee", knee), ("hip", hip), ("add", s * p["add"] * _DEG), ("rot", s * p["rot"] * _DEG)):
        ks.add(ch, (t0, 0.0), (t1, v), (t2, v), (t3, 0.0))
    return t3


def _bench_params(rng, subj):
    return dict(Td=rng.uniform(1.3, 1.6), Th=rng.uniform(0.1, 0.3), Ta=rng.uniform(1.3, 1.6),
                gap=rng.uniform(0.2, 0.5), knee=subj["bench_peak"] + rng.uniform(-3.0, 3.0))


def _bench_knots(ks, t0, p, aborted, frac):
    """Robot-style bench test: thigh fixed and vertical, shank flexes 0 → ~90° → 0."""
    Td, Th, Ta = (0.5 * p["Td"], 0.1, 0.5 * p["Ta"]) if aborted else (p["Td"], p["Th"], p["Ta"])
    v = (frac if aborted else 1.0) * p["knee"] * _DEG
    t1, t2, t3 = t0 + Td, t0 + Td + Th, t0 + Td + Th + Ta
    ks.add("knee", (t0, 0.0), (t1, v), (t2, v), (t3, 0.0))
    return t3


_REP_SCRIPTS = {
    "lunge": (_lunge_params, _lunge_duration, _lunge_knots),
    "squat": (_squat_params, _squat_duration, _squat_knots),
    "bench": (_bench_params, _squat_duration, _bench_knots),
}


def _rep_plan(task, rng, body, side, duration_s, repetitions, aborted_repetition) -> _Plan:
    """Lunge / squat / bench: standing, repetitions separated by still pauses, ≥ 2 s standing at the end."""
    s = 1.0 if side == "right" else -1.0
    subj = dict(knee_peak=rng.uniform(88.0, 97.0) if task == "lunge" else rng.uniform(95.0, 105.0),
                hip_peak=rng.uniform(72.0, 78.0), step=rng.uniform(0.70, 0.85), shank_tilt=rng.uniform(26.0, 33.0),
                bench_peak=rng.uniform(87.0, 93.0))
    params_fn, duration_fn, knots_fn = _REP_SCRIPTS[task]
    end_stand = 2.0
    if repetitions is not None:
        n_max = repetitions
    elif duration_s is None:
        n_max = _DEFAULT_REPS[task]
    else:
        n_max = int(duration_s // 2.0) + 1
    params = [params_fn(rng, subj) for _ in range(n_max)]
    # how many full repetitions fit (an aborted one is shorter, so it still fits)
    t, n = _MOTION_START_S, 0
    for k, p in enumerate(params):
        t_end = t + duration_fn(p, False)
        if duration_s is not None and t_end + end_stand > duration_s:
            break
        n, t = k + 1, t_end + p["gap"]
    if n == 0 or (repetitions is not None and n < repetitions):
        need = _MOTION_START_S + sum(duration_fn(p, False) + p["gap"] for p in params) - params[-1]["gap"] + end_stand
        raise ValueError(f"duration_s={duration_s:g} is too short for {n_max} {task} repetition(s): "
                         f"needs at least {need:.1f} s")
    aborted_index = -1
    if aborted_repetition:
        aborted_index = int(rng.integers(1, n - 1)) if n >= 3 else n - 1
    frac = rng.uniform(0.30, 0.40)

    ks = _KnotSet(("knee", "hip", "add", "rot", "ax", "ay", "act"))
    reps, aborted = [], []
    t = _MOTION_START_S
    for k in range(n):
        p = params[k]
        t_end = knots_fn(ks, t, p, k == aborted_index, frac)
        (aborted if k == aborted_index else reps).append((t, t_end))
        ramp = min(0.3, 0.25 * (t_end - t))
        ks.add("act", (t, 0.0), (t + ramp, 1.0), (t_end - ramp, 1.0), (t_end, 0.0))
        t = t_end + p["gap"]
    last_end = max(b for _, b in reps + aborted)
    total = max(last_end + end_stand, duration_s or 0.0)

    z_leg = s * (_HIP_HALF_WIDTH if task != "squat" else _HIP_HALF_WIDTH + 0.03)
    if task == "bench":  # hip (and thigh) fixed, the anchor is the hip centre
        hip_pos = np.array([0.0, 0.5 + body["L_thigh"], z_leg])
        anchor, anchor_pos = "hip", (lambda t: np.broadcast_to(hip_pos, np.shape(t) + (3,)).copy())
        zero = _const(0.0)
        hip_flexion = hip_add = hip_rot = zero
    else:  # planted (or stepping) foot: the ankle is the anchor of the kinematic chain
        ax, ay = ks.curve("ax"), ks.curve("ay")

        def anchor_pos(t):
            t = np.asarray(t, dtype=float)
            return np.stack([ax(t), _ANKLE_HEIGHT + ay(t), np.full(t.shape, z_leg)], axis=-1)

        anchor = "ankle"
        hip_flexion, hip_add, hip_rot = ks.curve("hip"), ks.curve("add"), ks.curve("rot")
    return _Plan(duration_s=total, flexion=ks.curve("knee"), hip_flexion=hip_flexion, hip_adduction=hip_add,
                 hip_rotation=hip_rot, heading=_const(0.0), activity=ks.curve("act"), anchor=anchor,
                 anchor_pos=anchor_pos, repetitions=reps, aborted=aborted,
                 info={k: float(v) for k, v in subj.items()} | {"aborted_depth_fraction": float(frac)})


class _Walk:
    """Walking with gait initiation/termination, turns and stride-to-stride variability.

    * phase φ(t) = φ₀ + ∫ f(t) dt (stride frequency keyframed per stride, a few % variation) — heel
      strike of the measured leg at integer φ;
    * gait amplitude A(t) ∈ [0, 1] blends standing ↔ walking (initiation/termination over ~1.5 s);
    * angles = A(t) · (per-stride amplitude) · standard curve(φ);
    * hip centre = pelvis progression (integral of speed along the heading) + vertical/lateral oscillation
      + the hip's lateral offset from the pelvis midline, rotated with the heading.
    """

    RAMP_S = 1.5

    def __init__(self, rng, body, side, duration_s, bouts, turns):
        self.s = 1.0 if side == "right" else -1.0
        self.v0 = rng.uniform(1.1, 1.3)                   # m/s
        period = rng.uniform(1.05, 1.15)                  # s per stride
        n = int(duration_s / period) + 6
        tk = (np.arange(n) - 2) * period
        self.freq = _Keys(list(zip(tk, (1.0 / period) * np.clip(1 + 0.03 * rng.standard_normal(n), 0.92, 1.08),
                                   strict=True)))
        self.knee_amp = _Keys(list(zip(tk, np.clip(1 + 0.03 * rng.standard_normal(n), 0.92, 1.08), strict=True)))
        self.hip_amp = _Keys(list(zip(tk, np.clip(1 + 0.03 * rng.standard_normal(n), 0.92, 1.08), strict=True)))
        self.knee_scale = rng.uniform(0.9, 1.1)
        self.hip_scale = rng.uniform(0.9, 1.1)
        self.hip_offset = rng.uniform(-3.0, 3.0) * _DEG
        self.add_scale = rng.uniform(0.6, 1.2)
        self.rot_scale = rng.uniform(0.6, 1.2)
        self.phase0 = rng.uniform(0.0, 1.0)
        amp = [(0.0, 0.0)]
        for ws, we in bouts:
            amp += [(ws, 0.0), (ws + self.RAMP_S, 1.0), (we - self.RAMP_S, 1.0), (we, 0.0)]
        self.amp = _Keys(amp)
        psi, speed = [(0.0, 0.0)], [(0.0, 1.0)]
        heading = 0.0
        for ts, te, dpsi in turns:
            psi += [(ts, heading), (te, heading + dpsi)]
            heading += dpsi
            # slow down into the turn (turn radius ≈ speed / yaw rate ≈ 0.4 m for a U-turn)
            speed += [(ts - 0.6, 1.0), (ts + 0.3, 0.6), (te - 0.3, 0.6), (te + 0.6, 1.0)]
        self.psi = _Keys(psi)
        self.speed = _Keys(speed)
        self.hip_height = _ANKLE_HEIGHT + body["L_shank"] + body["L_thigh"]
        self.bouts, self.turns = bouts, turns

    def phase(self, t):
        return self.phase0 + self.freq.integral(t)

    def flexion(self, t):
        return self.amp(t) * self.knee_scale * self.knee_amp(t) * _curve("knee")(self.phase(t))

    def hip_flexion(self, t):
        return self.amp(t) * (self.hip_scale * self.hip_amp(t) * _curve("thigh")(self.phase(t)) + self.hip_offset)

    def hip_adduction(self, t):
        return self.amp(t) * self.add_scale * _curve("add")(self.phase(t))

    def hip_rotation(self, t):
        return self.amp(t) * self.rot_scale * _curve("rot")(self.phase(t))

    def _oscillation(self, t):
        a, ph = self.amp(t), self.phase(t)
        # pelvis lowest in double support (φ ≈ 0, 0.5), highest in mid-stance; sways over the stance leg
        dy = -a * (0.02 + 0.02 * np.cos(4 * np.pi * ph))
        dz = self.s * (_HIP_HALF_WIDTH + a * 0.02 * np.sin(2 * np.pi * (ph - 0.05)))
        return dy, dz

    def anchor_pos(self, t):
        t = np.asarray(t, dtype=float)
        dy, dz = self._oscillation(t)
        psi = self.psi(t)
        # lateral offset in the heading frame: Ry(ψ)·(0, 0, dz) = (dz sin ψ, 0, dz cos ψ)
        return np.stack([dz * np.sin(psi), self.hip_height + dy, dz * np.cos(psi)], axis=-1)

    def anchor_vel(self, t):
        t = np.asarray(t, dtype=float)
        v = self.amp(t) * self.v0 * self.speed(t) * (1.0 + 0.04 * np.cos(4 * np.pi * self.phase(t)))
        psi = self.psi(t)
        # walking direction Ry(ψ)·X = (cos ψ, 0, −sin ψ)
        return np.stack([v * np.cos(psi), np.zeros_like(v), -v * np.sin(psi)], axis=-1)

    def heel_strikes(self, duration_s):
        tg = np.arange(0.0, duration_s, 0.01)
        ph = self.phase(tg)
        n = np.arange(np.ceil(ph[0]), np.floor(ph[-1]) + 1)
        ti = np.interp(n, ph, tg)
        for _ in range(4):  # Newton on φ(t) = n (φ' = f > 0)
            ti = ti - (self.phase(ti) - n) / self.freq(ti)
        keep = (self.amp(ti) >= 0.5) & (ti > 0) & (ti < duration_s)
        return [float(x) for x in ti[keep]]


def _walk_plan(task, rng, body, side, duration_s) -> _Plan:
    dur = _DEFAULT_DURATION_S[task] if duration_s is None else duration_s
    ramp = _Walk.RAMP_S
    bouts, turns = [], []
    if task in ("gait", "gait_turns"):
        bouts = [(_MOTION_START_S, dur - 1.5)]
        if task == "gait_turns":
            t = _MOTION_START_S + ramp + rng.uniform(5.0, 7.0)
            kind = 0
            while True:
                if kind % 2 == 0:
                    d, dpsi = rng.uniform(1.8, 2.2), np.pi * rng.choice([-1.0, 1.0])
                else:
                    d, dpsi = rng.uniform(1.3, 1.7), 0.5 * np.pi * rng.choice([-1.0, 1.0])
                if t + d + 1.0 > dur - 1.5 - ramp:
                    break
                turns.append((t, t + d, float(dpsi)))
                t += d + rng.uniform(4.0, 7.0)
                kind += 1
    else:  # long_walk: bouts of 20–60 s with U-turns at the ends of straight legs, 3–10 s pauses
        t = _MOTION_START_S
        end = dur - 2.0
        while end - t >= 12.0:
            b = min(rng.uniform(20.0, 60.0), end - t)
            ws, we = t, t + b
            bouts.append((ws, we))
            tt = ws + ramp + rng.uniform(6.0, 12.0)
            while True:
                d = rng.uniform(1.8, 2.2)
                if tt + d + 1.0 > we - ramp:
                    break
                turns.append((tt, tt + d, float(np.pi * rng.choice([-1.0, 1.0]))))
                tt += d + rng.uniform(6.0, 12.0)
            t = we + rng.uniform(3.0, 10.0)
    w = _Walk(rng, body, side, dur, bouts, turns)
    act = _Keys([(0.0, 0.0)] + [k for ws, we in bouts for k in ((ws, 0.0), (ws + 0.5, 1.0), (we - 0.5, 1.0),
                                                                  (we, 0.0))])
    return _Plan(duration_s=dur, flexion=w.flexion, hip_flexion=w.hip_flexion, hip_adduction=w.hip_adduction,
                 hip_rotation=w.hip_rotation, heading=w.psi, activity=act, anchor="hip", anchor_pos=w.anchor_pos,
                 anchor_vel=w.anchor_vel, heel_strikes=w.heel_strikes(dur),
                 info=dict(speed_m_s=float(w.v0), stride_s=float(1.0 / w.freq.v.mean()), bouts_s=bouts,
                           turns_s=[(a, b, float(np.degrees(c))) for a, b, c in turns]))


# ------------------------------------------------------------------------------------- body and sensors

def _draw_subject(rng) -> dict:
    """Segment lengths (±5 %) and the secondary knee motion model (see :func:`_secondary`)."""
    return dict(
        L_thigh=0.42 * rng.uniform(0.95, 1.05), L_shank=0.41 * rng.uniform(0.95, 1.05),
        # secondary rotation per radian of flexion while flexing (sign flips while extending), see _secondary
        rot_coupling=rng.uniform(0.05, 0.09) * rng.choice([-1.0, 1.0]),
        var_coupling=rng.uniform(0.02, 0.05) * rng.choice([-1.0, 1.0]),
        # slow modulation ⇒ a rotation that differs between repetitions; ≈ 1–2° at 90° flexion
        rot_mod=rng.uniform(1.0, 2.0) / 90.0 * rng.choice([-1.0, 1.0]),
        var_mod=rng.uniform(1.0, 2.0) / 90.0 * rng.choice([-1.0, 1.0]),
        rot_mod_hz=rng.uniform(0.1, 0.4), var_mod_hz=rng.uniform(0.1, 0.4),
        rot_mod_phase=rng.uniform(0, 2 * np.pi), var_mod_phase=rng.uniform(0, 2 * np.pi),
    )


def _draw_secondary_extra(rng, model: str) -> dict:
    """Parameters of the secondary-motion model added on top of the hysteresis loop (see :func:`_secondary`).

    Ranges (degrees of the knee's own motion, not of an artefact): "play" 3–8° internal rotation and
    1.5–4° varus, peak, from four sinusoids at 0.3–1.5 Hz each; "phase_shifted" 0.06–0.12 rad of rotation
    and 0.03–0.06 rad of varus per radian of flexion, 0.1–0.4 s late (a stride-periodic motion at an
    arbitrary phase to flexion in walking); "screw_home" 0.05–0.10 rad of internal rotation per radian of
    flexion (4–9° at 90°) and ±0–0.03 rad of varus.
    """
    sign = lambda: rng.choice([-1.0, 1.0])  # noqa: E731
    if model == "play":
        out = {}
        for name, (lo, hi) in (("rot", (3.0, 8.0)), ("var", (1.5, 4.0))):
            weights = rng.uniform(0.5, 1.0, 4)
            out[f"{name}_amp"] = rng.uniform(lo, hi) * _DEG * weights / weights.sum()
            out[f"{name}_hz"] = rng.uniform(0.3, 1.5, 4)
            out[f"{name}_phase"] = rng.uniform(0.0, 2 * np.pi, 4)
        return out
    if model == "phase_shifted":
        return dict(delay_s=rng.uniform(0.1, 0.4), rot_gain=rng.uniform(0.06, 0.12) * sign(),
                    var_gain=rng.uniform(0.03, 0.06) * sign())
    if model == "screw_home":
        return dict(rot_gain=rng.uniform(0.05, 0.10), var_gain=rng.uniform(0.0, 0.03) * sign())
    return {}


def _secondary_extra(plan: _Plan, model: str, extra: dict, t: np.ndarray,
                     flex: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The extra model's varus and internal rotation [rad] (zeros for "hysteresis")."""
    if model == "play":
        # knee play while the leg moves, uncorrelated with flexion; nothing while the subject stands still
        activity = plan.activity(t)
        waves = [np.sum(extra[f"{name}_amp"] * np.sin(2 * np.pi * extra[f"{name}_hz"] * t[..., None]
                                                      + extra[f"{name}_phase"]), axis=-1) for name in ("var", "rot")]
        return activity * waves[0], activity * waves[1]
    if model == "phase_shifted":
        late = plan.flexion(t - extra["delay_s"])
        return extra["var_gain"] * late, extra["rot_gain"] * late
    if model == "screw_home":
        return extra["var_gain"] * flex, extra["rot_gain"] * flex
    return np.zeros_like(flex), np.zeros_like(flex)


def _secondary(plan: _Plan, body: dict, t: np.ndarray, flex: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Varus and internal rotation [rad] about the Grood & Suntay axes.

    Both vanish in extension (the knee is locked there), reach a few degrees when flexed, and form a
    hysteresis loop: ``flex · (c · tanh(θ̇/ω₀) + slow modulation)`` — one way while flexing, the other way
    while extending.  Why not the textbook "internal rotation proportional to flexion" (screw home): a
    rotation that is a fixed linear function of flexion is, to first order, a hinge about a tilted axis;
    any functional axis (IMU or camera, cf. DynaKAD) absorbs it, so no standing/functional calibration
    can report it, and a benchmark built on it would measure the calibration convention, not the
    estimator.  The loop keeps the secondary motion uncorrelated with the flexion rate, so the functional
    flexion axis of the simulated knee is its anatomical Z axis.
    """
    # mean flexion rate over ±0.15 s: a smooth "flexing or extending" signal (no jerk at turning points)
    tau = 0.15
    rate = (plan.flexion(t + tau) - plan.flexion(t - tau)) / (2 * tau)
    direction = rate / np.sqrt(rate**2 + 1.0)  # → ±1 when flexing/extending faster than ~60°/s
    varus = flex * (body["var_coupling"] * direction
                    + body["var_mod"] * np.sin(2 * np.pi * body["var_mod_hz"] * t + body["var_mod_phase"]))
    rot = flex * (body["rot_coupling"] * direction
                  + body["rot_mod"] * np.sin(2 * np.pi * body["rot_mod_hz"] * t + body["rot_mod_phase"]))
    return varus, rot


def _random_unit(rng) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def _draw_mounts(rng, side: str, mount: str) -> dict:
    """Nominal mount per segment: position r (segment coords, m, relative to the knee centre) and
    ``q_segment_sensor``.  The same draws are used for both legs and both mount types (mirrored)."""
    s = 1.0 if side == "right" else -1.0
    out = {}
    boxes = {"thigh": ((-0.02, 0.03), (0.10, 0.25), (0.06, 0.09)),
             "shank": ((-0.01, 0.03), (-0.25, -0.08), (0.04, 0.06))}
    for seg, (bx, by, bz) in boxes.items():
        r = np.array([rng.uniform(*bx), rng.uniform(*by), s * rng.uniform(*bz)])
        gamma = rng.uniform(0.0, 2 * np.pi)
        tilt = rng.uniform(-10.0, 10.0, 2) * _DEG
        q_random = qt.positive_w(qt.normalize(rng.standard_normal(4)))  # uniform on SO(3)
        # sensor z = outward normal of the lateral surface (+Z right leg, −Z left leg: π about Y)
        q_align = qt.IDENTITY if s > 0 else _rot_y(np.pi)
        q_lateral = qt.multiply(qt.multiply(qt.from_rotvec([tilt[0], tilt[1], 0.0]), q_align), _rot_z(gamma))
        out[seg] = dict(r=r, q=q_lateral if mount == "lateral" else q_random)
    return out


def _draw_soft_tissue(rng) -> dict:
    """Wobble parameters per sensor: flexion-proportional tilt (1–2° at 90°) about a fixed axis, a
    ~0.1° RMS 2–6 Hz jiggle (sum of sinusoids), and a 2–5 mm lever-arm shift at 90° flexion."""
    out = {}
    for seg in ("thigh", "shank"):
        k = 10
        weights = rng.uniform(0.5, 1.0, k)
        amps = 0.1 * _DEG * np.sqrt(2.0) * weights / np.sqrt(np.sum(weights ** 2))  # RMS |jiggle| ≈ 0.1°
        out[seg] = dict(
            tilt_axis=_random_unit(rng), tilt_deg_at_90=rng.uniform(1.0, 2.0),
            jig_amp=amps, jig_hz=rng.uniform(2.0, 6.0, k), jig_phase=rng.uniform(0, 2 * np.pi, k),
            jig_dir=np.array([_random_unit(rng) for _ in range(k)]),
            shift=_random_unit(rng) * rng.uniform(0.002, 0.005),
        )
    return out


def _wobble(st: dict, t, flex, activity):
    """Soft-tissue rotation vector (sensor coords, rad) and lever-arm shift (segment coords, m)."""
    f90 = (flex / (0.5 * np.pi))[..., None]
    arg = 2 * np.pi * st["jig_hz"] * t[..., None] + st["jig_phase"]          # (..., k)
    jig = (np.sin(arg) * st["jig_amp"]) @ st["jig_dir"]                       # (..., 3)
    w = f90 * (st["tilt_deg_at_90"] * _DEG) * st["tilt_axis"] + activity[..., None] * jig
    return w, f90 * st["shift"]


# ------------------------------------------------------------------------------------------- kinematics

_D1 = np.array([1.0, -8.0, 0.0, 8.0, -1.0]) / 12.0          # × 1/h   : f'  at the centre, O(h⁴)
_D2 = np.array([-1.0, 16.0, -30.0, 16.0, -1.0]) / 12.0      # × 1/h²  : f'' at the centre, O(h⁴)


def _kinematics(plan: _Plan, body, mounts, soft, side, t_out: np.ndarray, h: float,
                pose: dict | None = None) -> dict:
    """Truth and exact IMU signals at the output times ``t_out`` (N,), using the 5 internal-grid points
    ``t_out + j·h`` (j = −2…2) around each output sample.  ``pose``: :meth:`StandingPose.offsets_rad`
    (None: no offsets — the arrays are then untouched, bit for bit)."""
    tt = t_out[:, None] + np.arange(-2, 3)[None, :] * h        # (N, 5)
    flex = plan.flexion(tt)
    varus, rot = _secondary(plan, body, tt, flex)
    extra = body.get("secondary_extra")
    if extra is not None:
        extra_varus, extra_rot = _secondary_extra(plan, body["secondary"], extra, tt, flex)
        varus, rot = varus + extra_varus, rot + extra_rot
    hip_flexion, hip_adduction = plan.hip_flexion(tt), plan.hip_adduction(tt)
    knee_flex = flex  # the bone angle; ``flex`` (relative to standing) drives secondary motion and wobble
    if pose is not None:
        knee_flex = flex + pose["flexion"]
        varus = varus + pose["varus"]
        hip_flexion = hip_flexion + pose["hip_flexion"]
        hip_adduction = hip_adduction + pose["hip_adduction"]
    s = 1.0 if side == "right" else -1.0
    q_hip = qt.multiply(qt.multiply(_rot_z(hip_flexion), _rot_x(s * hip_adduction)),
                        _rot_y(s * plan.hip_rotation(tt)))
    q_w_thigh = qt.multiply(_rot_y(plan.heading(tt)), q_hip)
    q_w_shank = qt.multiply(q_w_thigh, knee_rotation(knee_flex, varus, rot, side))
    anchor = plan.anchor_pos(tt)
    if plan.anchor == "hip":
        knee = anchor + qt.rotate(q_w_thigh, np.array([0.0, -body["L_thigh"], 0.0]))
    else:
        knee = anchor + qt.rotate(q_w_shank, np.array([0.0, body["L_shank"], 0.0]))
    activity = plan.activity(tt) if soft is not None else None

    out = dict(flex=knee_flex[:, 2], varus=varus[:, 2], rot=rot[:, 2], q_w_thigh=q_w_thigh[:, 2],
               q_w_shank=q_w_shank[:, 2])
    if extra is not None and body["secondary"] == "screw_home":
        out["coupled_varus"], out["coupled_rot"] = extra_varus[:, 2], extra_rot[:, 2]
    for seg, q_w_seg in (("thigh", q_w_thigh), ("shank", q_w_shank)):
        q_seg_sensor = np.broadcast_to(mounts[seg]["q"], tt.shape + (4,))
        r = np.broadcast_to(mounts[seg]["r"], tt.shape + (3,))
        if soft is not None:
            w, shift = _wobble(soft[seg], tt, flex, activity)
            q_seg_sensor = qt.multiply(q_seg_sensor, qt.from_rotvec(w))
            r = r + shift
        q_ws = qt.multiply(q_w_seg, q_seg_sensor)               # (N, 5, 4) sensor → world
        p = knee + qt.rotate(q_w_seg, r)                        # (N, 5, 3) explicit part of the position
        # angular velocity in the sensor frame: derivative of log(q_k* ⊗ q(t)) at t_k
        rv = qt.to_rotvec(qt.multiply(qt.conjugate(q_ws[:, 2:3]), q_ws))
        gyr = np.einsum("j,njk->nk", _D1, rv) / h
        acc_w = np.einsum("j,njk->nk", _D2, p) / h ** 2
        if plan.anchor_vel is not None:
            acc_w = acc_w + np.einsum("j,njk->nk", _D1, plan.anchor_vel(tt)) / h
        f_world = acc_w - np.array([0.0, -GRAVITY, 0.0])        # specific force f = a − g
        out[f"{seg}_acc"] = qt.rotate(qt.conjugate(q_ws[:, 2]), f_world)
        out[f"{seg}_gyr"] = gyr
        out[f"q_ws_{seg}"] = q_ws[:, 2]
    return out


# ------------------------------------------------------------------------------------------------ noise

def _add_noise(rng, noise: str, rate_hz: float, signals: dict) -> dict:
    """Apply the sensor error model in place (per axis): scale, constant bias + random walk, white noise,
    saturation.  The same standard-normal draws are used for every model (only the scaling differs)."""
    errors = {}
    n = signals["thigh_gyr"].shape[0]
    dt = 1.0 / rate_hz
    for seg in ("thigh", "shank"):
        z = {k: rng.standard_normal(shape) for k, shape in (
            ("gb", 3), ("gs", 3), ("gw", (n, 3)), ("gn", (n, 3)), ("ab", 3), ("as", 3), ("an", (n, 3)))}
        if noise == "none":
            continue
        sp = NOISE_SPECS[noise]
        d = _DEG
        gyr_bias = z["gb"] * sp["gyr_bias_dps"] * d
        gyr_bias_t = gyr_bias + np.cumsum(z["gw"] * sp["gyr_walk_dps"] * d * np.sqrt(dt), axis=0)
        gyr_scale = z["gs"] * sp["gyr_scale"]
        gyr_std = sp["gyr_density_dps"] * d * np.sqrt(rate_hz)   # discrete white noise: density·√rate
        acc_bias = z["ab"] * sp["acc_bias"]
        acc_scale = z["as"] * sp["acc_scale"]
        acc_std = sp["acc_density"] * np.sqrt(rate_hz)
        g_lim = sp["gyr_range_dps"] * d
        a_lim = sp["acc_range_g"] * GRAVITY
        signals[f"{seg}_gyr"] = np.clip((1 + gyr_scale) * signals[f"{seg}_gyr"] + gyr_bias_t + gyr_std * z["gn"],
                                        -g_lim, g_lim)
        signals[f"{seg}_acc"] = np.clip((1 + acc_scale) * signals[f"{seg}_acc"] + acc_bias + acc_std * z["an"],
                                        -a_lim, a_lim)
        errors[seg] = dict(gyr_bias=gyr_bias, gyr_bias_t=gyr_bias_t, gyr_scale=gyr_scale, gyr_noise_std=gyr_std,
                           acc_bias=acc_bias, acc_scale=acc_scale, acc_noise_std=acc_std)
    return errors


# ------------------------------------------------------------------------------------------------- API

def _validate(task, side, noise, mount, seed, rate_hz, duration_s, repetitions, aborted_repetition) -> int:
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {', '.join(TASKS)}")
    if side not in SIDES:
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    if noise not in NOISE_MODELS:
        raise ValueError(f"unknown noise model {noise!r}; expected one of {', '.join(NOISE_MODELS)}")
    if mount not in MOUNTS:
        raise ValueError(f"unknown mount {mount!r}; expected one of {', '.join(MOUNTS)}")
    try:
        if isinstance(seed, bool):
            raise TypeError
        seed = operator.index(seed)
    except TypeError:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}") from None
    if seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed}")
    if not (isinstance(rate_hz, (int, float, np.number)) and np.isfinite(rate_hz)
            and MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ):
        raise ValueError(f"rate_hz must be between {MIN_RATE_HZ:.0f} and {MAX_RATE_HZ:.0f} Hz, got {rate_hz!r}")
    if duration_s is not None:
        lo = 30.0 if task == "long_walk" else 10.0
        if not (isinstance(duration_s, (int, float, np.number)) and not isinstance(duration_s, bool)
                and np.isfinite(duration_s) and lo <= duration_s <= _MAX_DURATION_S):
            raise ValueError(f"duration_s for {task} must be between {lo:.0f} and {_MAX_DURATION_S:.0f} s, "
                             f"got {duration_s!r}")
    if repetitions is not None:
        if task not in _REP_TASKS:
            raise ValueError(f"repetitions applies only to {', '.join(_REP_TASKS)}, not {task}")
        if isinstance(repetitions, bool) or not isinstance(repetitions, (int, np.integer)) or repetitions < 1:
            raise ValueError(f"repetitions must be a positive integer, got {repetitions!r}")
    if aborted_repetition and task not in _REP_TASKS:
        raise ValueError(f"aborted_repetition applies only to {', '.join(_REP_TASKS)}, not {task}")
    return seed


def _validate_pose(standing) -> dict | None:
    """:class:`StandingPose` → offsets in rad (None for no pose or an all-zero one); ValueError if implausible."""
    if standing is None:
        return None
    if not isinstance(standing, StandingPose):
        raise ValueError(f"standing must be a StandingPose or None, got {type(standing).__name__}")
    limits = {"flexion_deg": (-15.0, 45.0), "varus_deg": (-20.0, 20.0), "thigh_inclination_deg": (-30.0, 45.0),
              "thigh_adduction_deg": (-20.0, 20.0)}
    for name, (lo, hi) in limits.items():
        v = getattr(standing, name)
        if v is None and name == "thigh_inclination_deg":
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not (np.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"standing pose {name} must be between {lo:g} and {hi:g} degrees, got {v!r}")
    offsets = standing.offsets_rad()
    return offsets if any(v != 0.0 for v in offsets.values()) else None


def simulate(task: str, *, side: str = "right", noise: str = "mtw", mount: str = "lateral", seed: int = 0,
             rate_hz: float = 120.0, soft_tissue: bool = False, duration_s: float | None = None,
             repetitions: int | None = None, aborted_repetition: bool = False,
             standing: StandingPose | None = None, secondary: str = "hysteresis") -> Simulation:
    """Simulate thigh and shank IMUs of one leg performing ``task``, with known truth.

    Parameters
    ----------
    task : one of :data:`TASKS`.  All start with 3 s of truly still standing (segments = world frame).
        lunge (5 forward lunges, ~30 s), squat (5 squats, ~30 s), gait (~30 s straight walking),
        gait_turns (~60 s with U-turns and 90° turns), bench (thigh fixed, ~10 flex/extend cycles, ~40 s),
        long_walk (10 min of walking bouts with U-turns and standing pauses).
    side : "right" or "left" (the measured leg).
    noise : "none", "mtw" (Xsens MTw class) or "lowcost" (consumer MEMS); see :data:`NOISE_SPECS`.
    mount : "lateral" (sensor z = outward lateral normal, any rotation about it, ±10° tilt) or "random"
        (uniformly random orientation at the same lateral position).
    seed : non-negative int.  Independent streams for subject (segment lengths, secondary knee motion),
        mount, motion, soft tissue and noise, so e.g. the mount is the same for all tasks with one seed.
    rate_hz : output rate, 40–1000 Hz.
    soft_tissue : add sensor wobble relative to the bone (the truth angles stay bone angles).
    duration_s : total length, s.  Walking tasks: overrides the default.  Repetition tasks: if
        ``repetitions`` is None, as many repetitions as fit; the end is padded with standing.
    repetitions : number of lunge/squat/bench movements (default 5, 5, 10).
    aborted_repetition : one of the ``repetitions`` movements stops at 30–40 % of the peak knee flexion and
        returns (listed in ``truth.aborted_s``, not in ``truth.repetitions_s``).
    standing : a :class:`StandingPose` (flexion contracture, varus, thigh tilts) kept through the whole
        recording; the truth angles include it.  None (default): segments vertical and all knee angles 0
        in standing, exactly as before the option existed.
    secondary : the knee's secondary motion, one of :data:`SECONDARY_MODELS`: "hysteresis" (default, the
        loop of :func:`_secondary` alone, bit-identical to before the option existed), or that loop plus
        "play" (wobble uncorrelated with flexion while moving), "phase_shifted" (a late copy of the flexion
        curve) or "screw_home" (a fixed linear function of flexion, also given as ``truth.coupled_*``).

    Returns
    -------
    Simulation with ``recording`` (acc m/s², gyr rad/s, sensor frames) and ``truth`` (:class:`Truth`).
    Raises ValueError for invalid arguments.
    """
    seed = _validate(task, side, noise, mount, seed, rate_hz, duration_s, repetitions, aborted_repetition)
    if secondary not in SECONDARY_MODELS:
        raise ValueError(f"unknown secondary model {secondary!r}; expected one of {', '.join(SECONDARY_MODELS)}")
    pose = _validate_pose(standing)
    rate_hz = float(rate_hz)
    # a sixth stream for the extra secondary model: the first five (and so the default output) are unchanged
    rng_subject, rng_mount, rng_motion, rng_soft, rng_noise, rng_secondary = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(6))
    body = _draw_subject(rng_subject)
    if secondary != "hysteresis":
        body |= dict(secondary=secondary, secondary_extra=_draw_secondary_extra(rng_secondary, secondary))
    mounts = _draw_mounts(rng_mount, side, mount)
    soft = _draw_soft_tissue(rng_soft)
    if task in _REP_TASKS:
        plan = _rep_plan(task, rng_motion, body, side, duration_s, repetitions, aborted_repetition)
    else:
        plan = _walk_plan(task, rng_motion, body, side, duration_s)

    n = int(round(plan.duration_s * rate_hz)) + 1
    t_out = np.arange(n) / rate_hz
    h = 1.0 / (OVERSAMPLE * rate_hz)
    parts = [_kinematics(plan, body, mounts, soft if soft_tissue else None, side, t_out[i:i + _CHUNK], h, pose)
             for i in range(0, n, _CHUNK)]
    sig = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    errors = _add_noise(rng_noise, noise, rate_hz, sig)

    recording = Recording(time_s=t_out, thigh_acc=sig["thigh_acc"], thigh_gyr=sig["thigh_gyr"],
                          shank_acc=sig["shank_acc"], shank_gyr=sig["shank_gyr"], source=f"simulated {task}")

    def axis_and_centre(seg):
        q_sensor_seg = qt.conjugate(mounts[seg]["q"])
        return (qt.rotate(q_sensor_seg, np.array([0.0, 0.0, 1.0])), qt.rotate(q_sensor_seg, -mounts[seg]["r"]))

    (ax_t, jc_t), (ax_s, jc_s) = axis_and_centre("thigh"), axis_and_centre("shank")
    info = dict(body) | plan.info | {f"r_{seg}_sensor_segment": mounts[seg]["r"].copy() for seg in mounts}
    if pose is not None:
        info["standing_pose_deg"] = {k: float(np.degrees(v)) for k, v in pose.items()}
    truth = Truth(
        # "+ 0.0" turns the −0.0 of (0 · negative coefficient) into 0.0 for tidy CSVs
        time_s=t_out, flexion_deg=np.degrees(sig["flex"]) + 0.0, varus_deg=np.degrees(sig["varus"]) + 0.0,
        internal_rotation_deg=np.degrees(sig["rot"]) + 0.0, q_world_thigh=sig["q_w_thigh"],
        q_world_shank=sig["q_w_shank"],
        q_world_thigh_sensor=sig["q_ws_thigh"], q_world_shank_sensor=sig["q_ws_shank"],
        q_thigh_sensor_nominal=mounts["thigh"]["q"].copy(), q_shank_sensor_nominal=mounts["shank"]["q"].copy(),
        joint_axis_thigh_sensor=ax_t, joint_axis_shank_sensor=ax_s,
        joint_center_thigh_sensor=jc_t, joint_center_shank_sensor=jc_s,
        standing_window_s=(0.0, STANDING_S),
        repetitions_s=tuple((float(a), float(b)) for a, b in plan.repetitions),
        aborted_s=tuple((float(a), float(b)) for a, b in plan.aborted),
        heel_strikes_s=tuple(plan.heel_strikes),
        side=side, task=task, noise=noise, mount=mount, seed=seed, soft_tissue=bool(soft_tissue),
        sensor_errors=errors, body=info, secondary=secondary,
        coupled_varus_deg=np.degrees(sig["coupled_varus"]) + 0.0 if "coupled_varus" in sig else np.zeros(n),
        coupled_rotation_deg=np.degrees(sig["coupled_rot"]) + 0.0 if "coupled_rot" in sig else np.zeros(n),
    )
    return Simulation(recording=recording, truth=truth)
