"""Independent simulation family: thigh/shank IMU recordings with known truth, for *scoring* genulab on
motion its own simulator (``estimator/simulate.py``) does not make.

Independence
------------
Written without reading ``estimator/simulate.py``'s implementation (only its module docstring and
docs/method.md §5, to know what to do differently) and without importing anything from ``estimator/``:
the generator uses numpy and scipy only.  ``estimator.angles.knee_angles`` is imported inside
:func:`self_check` alone, to confirm that the truth follows genulab's angle convention.  Nothing was tuned
on genulab's estimates (the estimator was never run on these data).  Numerics: ``independent_kinematics.py``.

Output
------
:func:`generate` ``(scenario, seed, noise) →`` :class:`records.ValidationRecording` (family "independent",
every field filled, ``check()`` passes); :func:`scenarios` lists the scenarios and their parameters; the
command line writes ``DIR/independent__<scenario>__<noise>__<seed>.npz``::

    python bench/validation/independent_sim.py --out DIR [--seeds 3] [--noise none,mtw] [--only A,B]
                                                [--selfcheck]

A scenario is generated only with the noise classes it lists (``noises``; every one has "none" and "mtw",
some "lowcost"): ``--noise none,mtw,lowcost`` adds the low-cost variants.  The motion and mounts depend on
(scenario, seed) only, so the noise variants of a seed share their truth.  ``scenario`` is the plain name
and ``noise`` the class, so ``rec.name`` (family/scenario/seed) is unique within one noise class: a run
mixing classes should key on (name, noise).

Conventions (genulab's, docs/method.md §1)
-----------------------------------------
SI inside (s, m, rad, m/s², rad/s), degrees only in the ``*_deg`` fields, quaternions scalar-first.  Bone
frames: X anterior, Y superior, Z to the subject's right, on both legs, origin at the knee centre
(with rollback: the thigh's at the femoral flexion axis, the shank's on the tibia).  Knee:
``R_thigh_shank = Rz(−flexion)·Rx(s·varus)·Ry(s·internal_rotation)``, s = +1 right, −1 left.  The world
here is **Z-up** (X = initial heading, Y = the subject's left at heading 0; gravity (0, 0, −9.81)); the
accelerometer gives the specific force f = a − g in the sensor frame (+9.81 along "up" at rest), the
gyroscope the sensor's angular velocity in its own frame.  ``q_*_sensor_segment`` maps bone coordinates
to sensor coordinates (its matrix's columns are the bone axes in the sensor frame); ``axis_*_sensor`` is
its third column (bone +Z, the flexion axis).

Model
-----
**Body.**  Stature H ~ U(1.55, 1.95) m per seed; thigh (hip-knee) 0.245 H, shank (knee-ankle) 0.246 H,
each ×U(0.95, 1.05), ankle height 0.039 H (Drillis & Contini 1966 proportions, as in Winter, *Biomechanics
and Motor Control of Human Movement*, Fig. 4.1 — the figure and its source were found, its numbers are
quoted from memory: not verified); hip-joint half-width 0.05 H ×U(0.9, 1.1) (assumed).  Limb soft-tissue
radius 5.5–8.5 cm (thigh, knee → 25 cm above) and ~5 cm (shank), scaled with H (assumed, from typical
girths).

**Chains.**  Walking: pelvis centre (progression along the heading = exact integral of the speed, lateral
sway ±2–3 cm at stride frequency, vertical bob ±1.5–2.5 cm at twice it, highest in mid-stance), pelvis
orientation (heading with turns and a slow ±3° sway; pelvic rotation ±4° and obliquity ±3° at stride
frequency, tilt ±1.5° at twice it), hip centre, **3-DOF ball hip** Rz(flexion)·Rx(s·adduction)·
Ry(s·rotation), thigh, knee, shank.  Planted-foot tasks (lunge, squat, sit-to-stand): the chain starts at the
fixed ankle; shank inclination β (knee over the toes), frontal tilt ±3° and axial turn ±2° of the tibia
over the foot (in proportion to the repetition's flexion), then the knee's inverse gives the thigh.  Bench
(model d): the thigh is clamped (vertical, or tilted), the knee centre fixed; only the shank moves.

**Gait.**  Periodic quintic splines through keyframes of textbook sagittal curves (knee 4° at heel
strike, loading-response peak 18° at 15 %, 5° at 40 %, swing peak 62° at 73 %; hip flexion 25° at heel
strike, −11° at 52 %, 28° at 87 %), each ×U(0.9, 1.1) per seed and ±5 % stride to stride; cadence
(stride 1.45·leg length·√(v/1.2)) varies ±2 %, speed ±3 %; starting and stopping by a smooth envelope
over 1.5 s.  Hip ab/adduction and rotation ±4° (1st + 0.3·2nd harmonic, random phases).

**The knee's secondary motion** (truth angles in genulab's convention):

* (a) *stride-periodic*: ``A₁ sin(2πφ + p₁) + A₂ sin(4πφ + p₂)`` of the gait phase φ, p₁, p₂ uniformly
  random (so at an arbitrary phase to flexion), varus A = (3.5°, 1°), internal rotation (7°, 2°)
  (walk_static_contracture: (2°, 0.5°), (5°, 1.5°)).  Literature: biplane radiography of 39 healthy knees,
  treadmill walking — mean ROM internal/external rotation 11.5°, ab/adduction 3.7°, AP translation 7.0 mm,
  90 % prediction bands ±10° and ±6° (Gale & Anderst 2020, J Biomech Eng 142(10),
  doi:10.1115/1.4047419 — verified, abstract);
  older adults' stance: IE 3.6°, varus/valgus 2.3° ROM, pivoting IE 13.5° (Kefala et al. 2017, Med Sci
  Sports Exerc 49:2260 — verified, abstract); bone pins show secondary rotations smaller than skin markers
  suggest and, for one flexion angle, many combinations of rotation and ab/adduction (Benoit et al. 2007,
  Clin Orthop 454:81 — verified, abstract; Benoit et al. 2006, Gait Posture 24:152, 8 subjects with bone
  pins, skin-marker rotation errors up to 4.4° in walking — verified, abstract).  The brief's ranges
  (rotation ROM 8–15°, ab/adduction 5–10°, from Lafortune et al. 1992 J Biomech 25:347 and Reinschmidt et
  al. 1997) could not be checked against those papers' text here; the varus chosen (ROM ≈ 8–9°) is above
  the biplane mean — a deliberate stress test.
* (b) *play uncorrelated with flexion* (knee laxity): a unit-peak sum of sinusoids at log-uniform random
  frequencies in a band, none within 0.04 Hz of a harmonic of the flexion's fundamental (optionally 70 %
  one sinusoid at a set frequency), scaled to the scenario's peak (up to ±8° rotation, ±4° varus), zero
  while standing.  Supported by the "many combinations for one flexion angle" of Benoit et al. 2007; the
  amplitudes are the brief's (not a measured laxity).
* (c) *flexion-proportional coupling* ("screw home" in reverse: the tibia rotates internally as the knee
  flexes): ``rotation = c·flexion``, ``varus = c_v·flexion``, the proportional part also written to
  ``coupled_rotation_deg`` / ``coupled_varus_deg``.  Wilson et al. 2000 (J Biomech 33:465; 15 cadaver knees,
  passive flexion): internal tibial rotation and all components coupled to flexion, flexing and extending
  paths within 2° (rotation) and 0.2° (ab/adduction), ab/adduction behaviour varying between specimens —
  verified, abstract; the magnitude (4–9° of rotation per repetition, lunges) is the brief's, not checked.
  Weight-bearing lunges (Qi et al. 2013, J Biomech 46:1576, dual fluoroscopy — verified, abstract) show the
  rotation rising sharply up to 30° of flexion and then levelling off: the linear coupling here is a
  simplification.  The lunges add a repetition-periodic part (1–1.5° rotation, 0.5–1° varus, a sine over
  each repetition at a random phase) that is not a function of flexion.
* (d) *one segment still*: the bench scenarios.
* *Femoral rollback* (lunge_rollback only): the shank origin sits d = d₉₀·flexion/90° anterior of the
  femoral axis along the tibia's X, d₉₀ ~ U(3, 6) mm.  MRI of 10 unloaded knees: medial/lateral condyles
  move posteriorly 1.9 ± 0.8 / 2.3 ± 0.5 mm from 15° to 90° (Clin Orthop Relat Res, May 1999,
  "Anteroposterior and rotational movement of femur during knee flexion" — verified, abstract; authors not
  in the stored copy); loaded gait AP ROM 7.0 mm (Gale & Anderst 2020).  genulab's model has a fixed centre.

**Standing.**  Most scenarios start with 3 s of truly still standing with thigh and shank vertical and the
knee straight, ``standing_window_s = [0, 3]`` (the exact signals are still to ~1e-10 there: spline ringing
of the motion that starts at 3 s).  ``walk_no_standing`` moves from the first sample (window NaN).
``walk_static_contracture``: the knee keeps a 5–10° flexion contracture and 2–5° genu varum throughout, the
thigh takes a random 30–70 % of each as inclination/abduction; the window marks the stillness and the truth
angles there are not 0.  ``bench_tilted_thigh``: the still start is straight but tilted 20–40° (sagittal)
and ±3° (frontal) — not vertical; ``meta["motion"]["standing_vertical"]`` says so.

**Mounts.**  One sensor per segment, 5–25 cm from the knee along the bone, on the skin of a soft-tissue
cylinder whose axis is up to 1 cm off the bone axis, accelerometer 8 mm above the skin (housing).
"lateral": sensor z = outward normal, within ±30° of lateral, any rotation about it, tilted 0–6°;
"random": anywhere from anterior round to posterior (±120° of lateral), uniformly random orientation.

**Soft tissue** (walk_secondary_soft; the truth stays the bone angles).  Each sensor sits on a damped
spring–mass: its displacement u on the bone obeys ``ü + 2ζω u̇ + ω² u = −(Δf + shock)``, Δf the change of the
attachment point's specific force from standing (so u = 0 while standing) and "shock" a 20 ms raised-cosine
heel-strike pulse along the bone (10–20 m/s² shank, 40 % of it at the thigh), with ω/2π = 14–20 Hz,
ζ = 0.35–0.5 normal to the skin and 8–12 Hz, ζ = 0.25–0.4 along it; it rocks by θ with
``θ̈ + 2ζω θ̇ + ω² θ = −α + κω² n × (Δf + shock)/g`` (8–14 Hz, κ = 0.5–1° per g).  Skin sliding with muscle
activity: activation proxies over the gait cycle (quadriceps at loading response + hamstrings in late
swing for the thigh, triceps surae in mid/late stance for the shank) slide the skin 2–5 mm (thigh) /
1–3 mm (shank) along the bone and twist it 1–3° / 0.5–1.5° about the long axis.  Resulting peaks (seeds 0–2):
3–5 mm and 1–3° (rms 0.5–1.2°) relative to the bone.  Literature: soft-tissue artefact is largest at the thigh, has the
frequency content of the movement itself and is task dependent (Leardini et al. 2005, Gait Posture 21:212,
review — verified, abstract); soft-tissue vibration frequency and damping rise with muscle force and are
higher normal to the skin than along the segment (Wakeling & Nigg 2001, J Appl Physiol 90:412 — verified,
abstract); heel-strike soft-tissue resonance in walking, damped by muscle activity (Wakeling et al. 2003,
J Biomech 36:1761 — verified, abstract).  The frequencies, damping ratios and gains above are assumptions
in the range those papers discuss; their exact values could not be checked here.

**Sensor errors** (:data:`NOISE_CLASSES`, per axis, drawn per sensor and seed; see :class:`SensorErrors`):
``Q(clip((I + diag(scale))(I + M)·true + b₀ + b_w(1 − e^(−t/τ)) + b_GM(t) [+ G·f] + white))``.

==========================  =======================  ===============================
error                       ``mtw``                  ``lowcost``
==========================  =======================  ===============================
gyro white noise            0.01 °/s/√Hz             0.02 °/s/√Hz
gyro turn-on bias (1σ)      0.15 °/s                 1 °/s
gyro warm-up drift (1σ, τ)  0.05 °/s, 120 s          0.3 °/s, 90 s
gyro bias instability (GM)  10 °/h, τ 100 s          0.01 °/s, τ 50 s
gyro scale / cross-axis     0.1 % / 0.05°            1 % / 1 % (0.01 rad)
gyro g-sensitivity          0.003 °/s/g              0.1 °/s/g
gyro range / LSB            ±2000 °/s / float        ±2000 °/s / 16 bit (0.061 °/s)
acc white noise             0.0015 m/s²/√Hz          0.003 m/s²/√Hz
acc turn-on bias (1σ)       0.03 m/s²                0.2 m/s²
acc warm-up drift (1σ, τ)   0.01 m/s², 120 s         0.03 m/s², 90 s
acc bias instability (GM)   15 µg, τ 100 s           0.005 m/s², τ 50 s
acc scale / cross-axis      0.1 % / 0.05°            1 % / 1 %
acc range / LSB             ±16 g / float            ±16 g / 16 bit (4.8 mm/s²)
==========================  =======================  ===============================

White noise is density·√(rate/2) per sample (anti-aliasing at Nyquist).  Sources: the Xsens MTi-300
datasheet (Movella 2023; gyro 0.01 °/s/√Hz, in-run bias stability 10 °/h, g-sensitivity 0.003 °/s/g,
accelerometer 60 µg/√Hz and 15 µg) — verified, but for the MTi-300: the MTw Awinda's own figures were not
found, and its accelerometer density is taken as the brief's 0.0015 m/s²/√Hz (2.5× the MTi-300's, a
conservative choice); the MTw's factory calibration compensates bias, gain, misalignment, g-sensitivity and
temperature (MTw Awinda user manual — verified), hence the small residual scale/misalignment (assumed).
``lowcost``: consumer MEMS (Bosch BMI160/BMI055, InvenSense ICM-20602/42688 class: gyro 0.003–0.014 °/s/√Hz,
zero-rate offset ±0.5–3 °/s typical, 0.005–0.08 °/s/K; accelerometer 75–150 µg/√Hz, zero-g offset ±40–60 mg,
0.15–1 mg/K — verified in a secondary datasheet comparison table), noise densities doubled for in-use
conditions, warm-up ≈ 5 K of self-heating; g-sensitivity and cross-axis values assumed.  "none": the exact
signals.

Numerics (``independent_kinematics.py``)
---------------------------------------
Every generalised coordinate is a quintic B-spline (C⁴) through samples of its defining function on a
knot grid at 8× the output rate (±0.25 s beyond the ends): the spline *is* the truth, its derivatives are
exact.  ω and α follow from the chain of elementary rotations (ω += u·θ̇, α += u·θ̈ + ω×u·θ̇), the
accelerations from rigid-body transport (a += α×d + ω×(ω×d) + 2ω×Rṙ + Rr̈); outputs are these at the
sample instants.  Transitions use the C∞ step exp(−1/x)/(exp(−1/x) + exp(−1/(1−x))); the soft tissue's
ODEs are solved by exact first-order-hold discretisation (``scipy.signal.cont2discrete``).  What differs
from ``estimator/simulate.py`` (per its docstring and docs/method.md §5): a Z-up world; a pelvis and a 3-DOF
hip instead of a thigh orientation from heading and hip angles; splines with exact derivatives instead of
analytic C³ keyframes and 5-point stencils; C∞ steps instead of septic smoothsteps; keyframed periodic gait
splines instead of truncated Fourier curves; secondary motion (a)/(b)/(c) above instead of
``flexion·(c·d(θ̇) + slow modulation)``; mounts on a soft-tissue cylinder with a housing offset; sensor
errors with cross-axis/misalignment, warm-up drift, Gauss–Markov instability, g-sensitivity and
quantisation instead of scale + bias + random walk + white noise; soft tissue as spring–mass wobble,
rocking and activation-driven sliding/twist instead of a flexion-proportional tilt, 2–6 Hz jiggle and
lever-arm shift; a knee-centre translation in one scenario; tilted and contracted still starts.

Self-check (:func:`self_check`, ``--selfcheck``; figures over the default set, 3 seeds)
-------------------------------------------------------------------------------------
Midpoint-rule integration of the exact gyro at 1 kHz over 10 s vs. the true sensor orientation: ≤ 0.001°
(limit 0.01°); accelerometer vs. the 4th-order second difference (h = 0.25 ms) of the sensor position by
plain forward kinematics + gravity: ≤ 2e-6 m/s² without soft tissue, ≤ 1.6e-4 m/s² with it (the
difference's own truncation: it shrinks 60× when h is quartered; limit 1e-3);
``estimator.angles.knee_angles(q_thigh_shank)`` vs. the truth: ≤ 1e-15 rad (limit 1e-9); q_thigh_shank vs.
R_thighᵀR_shank of the chain: ≤ 3e-14°; standing: |gyro| ≤ 2e-10 °/s, |acc − g up| ≤ 2e-9 m/s².  Run time
of the default set (66 recordings) on a shared 2-core machine: ~40 s, ~60 s with ``--selfcheck``.

Scenarios
---------
All 120 Hz unless noted; ranges are drawn per seed; durations of repetition tasks follow from their draws.

* ``still_thigh_play`` (d+b; 40 s; right, lateral; none/mtw/lowcost) — bench, thigh vertical; flexion
  35°·(1 − cos 2π·0.25 Hz·t) (0–70°); play ±8° rotation, ±4° varus (70 % a 0.6 Hz ±3 % sinusoid, 30 %
  band-limited 0.3–1.5 Hz avoiding 0.25 Hz harmonics).
* ``walk_secondary`` (a; 60 s; right, lateral; none/mtw/lowcost) — level walk 1.2 m/s ±5 %, varus
  ±3.5° (+1° 2nd harmonic), rotation ±7° (+2°) at random phases, hip ab/adduction and rotation ±4°,
  heading sway ±3°; standing 3 s, 2 s at the end.
* ``walk_secondary_turns_random_left`` (a; 75 s; left, random mounts; none/mtw) — as walk_secondary with
  turns of +90°, 180°, −90°, 180° (2.5–3.5 s each, at 14/28/44/58 s ± 1 s).
* ``walk_secondary_soft`` (a; 60 s; right, lateral; none/mtw) — walk_secondary with soft tissue.
* ``lunge_screw_home`` (a+c; ~30–33 s; right, lateral; none/mtw) — 5 split-stance lunges with the front
  (instrumented) foot planted (the step itself is not simulated): descend 1.2–1.7 s, hold 0.3–0.8 s, ascend
  1.2–1.7 s, rest 1.5–2.5 s, peak flexion 80–100°, shank inclination 0.22–0.32 × flexion; coupled rotation
  4–9° and varus ±1.5° at the mean peak; repetition-periodic 1–1.5° rotation, 0.5–1° varus.
* ``squat_play`` (b; ~55–60 s; right, lateral; none/mtw/lowcost) — 6 slow squats (descend/ascend 2.5–3.5 s,
  hold 0.5–1 s, rest 1.5–2.5 s), peak 70–100°, shank inclination 0.30–0.40 × flexion; play ±5–8° rotation,
  ±2.5–4° varus, band 0.2–1.2 Hz avoiding the repetition rate's harmonics.
* ``bench_tilted_thigh`` (d+b; 40 s; right, random mounts; none/mtw) — thigh clamped at 20–40° sagittal
  and ±3° frontal tilt; shank swings at 0.35–0.5 Hz from 5° to a depth wandering within 60–90°; play ±2°
  rotation, ±1° varus (band 0.3–1.5 Hz).
* ``walk_no_standing`` (a; 45 s; right, lateral; none/mtw) — walk_secondary already walking at t = 0
  (random gait phase), no standing.
* ``sit_to_stand`` (b+c; ~45–47 s; **100 Hz**; left, lateral; none/mtw/lowcost) — 5 cycles standing → sit
  down 1.8–2.4 s → seated 1.5–2.5 s at 85–100° → rise 1.3–1.8 s (the knee first travels 5–10° forward over
  the foot) → stand 2–3 s; coupled rotation 5–10° and varus ±1.5° at the mean seated flexion; play ±2°
  rotation, ±1° varus.
* ``lunge_rollback`` (a+c, rollback; as lunge_screw_home) — with femoral rollback 3–6 mm at 90°.
* ``walk_static_contracture`` (a; 50 s; right, lateral; none/mtw) — walk 1.0 m/s, varus ±2° (+0.5°),
  rotation ±5° (+1.5°), contracture 5–10°, genu varum 2–5°.

Known limitations
-----------------
No foot in walking: the leg hangs from a prescribed pelvis path, so the ankle is not planted in stance (it
keeps within ~2 cm of its standing height but slides forward at ~0.3–0.8 m/s).  The bones' motion has no
impacts (the heel-strike shock excites only the soft tissue).  Signals are instantaneous samples: no
anti-aliasing filter dynamics, no strap-down (SDI) averaging as the MTw does, no time offset between the
two sensors.  The coupling (c) is linear in flexion.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import zlib
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path

import numpy as np
from scipy import signal
from scipy.interpolate import BSpline, make_interp_spline
from scipy.spatial.transform import Rotation

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from bench.validation import records  # noqa: E402
from bench.validation.independent_kinematics import (  # noqa: E402
    Constant,
    Fix,
    Move,
    Rot,
    Tap,
    Trajectory,
    chain_positions,
    elementary,
    quat_exp,
    quat_from_matrix,
    quat_multiply,
    rotation_angle_between,
    run_chain,
    smooth_bump,
    smooth_transition,
)

FAMILY = "independent"
GRAVITY = 9.81                                   # m/s², as the common format's "+9.81 up at rest"
G_WORLD = np.array([0.0, 0.0, -GRAVITY])         # this family's world is Z-up (genulab's simulator: Y-up)
KNOTS_PER_SAMPLE = 8                             # trajectory knots per output sample
PAD_S = 0.25                                     # knots beyond both ends, so the ends are not spline edges
DEG = np.pi / 180.0

# Bone frame (X anterior, Y superior, Z to the subject's right) of an upright segment facing world +X, in the
# Z-up world (X forward, Y to the subject's left): columns are the bone axes in world coordinates.
R_WORLD_UPRIGHT = np.array([[1.0, 0.0, 0.0],
                            [0.0, 0.0, -1.0],
                            [0.0, 1.0, 0.0]])

SEGMENTS = ("thigh", "shank")


def _rng(*keys) -> np.random.Generator:
    """A generator seeded by names (stable across runs and Python versions; ``hash`` is salted)."""
    return np.random.default_rng([zlib.crc32(str(k).encode()) for k in keys])


def _side_sign(side: str) -> float:
    return 1.0 if side == "right" else -1.0


# ---------------------------------------------------------------------------------------------------------
# scenarios

_WALK = dict(task="walk", side="right", mounts="lateral", rate_hz=120.0, duration_s=60.0, secondary="a",
             speed_mps=1.2, varus_deg=(3.5, 1.0), rotation_deg=(7.0, 2.0), hip_adduction_deg=4.0,
             hip_rotation_deg=4.0, heading_sway_deg=3.0, turns=(), standing=True, soft_tissue=False,
             static_flexion_deg=(0.0, 0.0), static_varus_deg=(0.0, 0.0), noises=("none", "mtw"))

_LUNGE = dict(task="lunge", side="right", mounts="lateral", rate_hz=120.0, secondary="a+c", repetitions=5,
              peak_flexion_deg=(80.0, 100.0), coupled_rotation_deg=(4.0, 9.0), coupled_varus_deg=(-1.5, 1.5),
              cyclic_rotation_deg=(1.0, 1.5), cyclic_varus_deg=(0.5, 1.0), shank_tilt_per_flexion=(0.22, 0.32),
              descend_s=(1.2, 1.7), hold_s=(0.3, 0.8), ascend_s=(1.2, 1.7), rest_s=(1.5, 2.5),
              rollback_mm=(0.0, 0.0), play_rotation_deg=0.0, play_varus_deg=0.0, soft_tissue=False,
              noises=("none", "mtw"))

_SCENARIOS: dict[str, dict] = {
    "still_thigh_play": dict(
        task="bench", side="right", mounts="lateral", rate_hz=120.0, duration_s=40.0, secondary="d+b",
        thigh_tilt_deg=(0.0, 0.0), thigh_frontal_deg=(0.0, 0.0), swing="cosine", flexion_low_deg=0.0,
        peak_flexion_deg=(70.0, 70.0), swing_hz=(0.25, 0.25), play_rotation_deg=8.0, play_varus_deg=4.0,
        play_main_hz=0.6, play_band_hz=(0.3, 1.5), soft_tissue=False, noises=("none", "mtw", "lowcost"),
        description="bench: thigh fixed and vertical, shank flexing 0-70 deg at 0.25 Hz with knee play "
                    "(+-8 deg rotation, +-4 deg varus; 0.6 Hz + band-limited) uncorrelated with flexion"),
    "walk_secondary": dict(
        _WALK, noises=("none", "mtw", "lowcost"),
        description="level walk 1.2 m/s, stride-periodic varus +-3.5(+1) deg and rotation +-7(+2) deg at a "
                    "random phase to flexion, hip ab/adduction and rotation +-4 deg, heading sway"),
    "walk_secondary_turns_random_left": dict(
        _WALK, side="left", mounts="random", duration_s=75.0,
        turns=((14.0, 2.5, 90.0), (28.0, 3.5, 180.0), (44.0, 2.5, -90.0), (58.0, 3.5, 180.0)),
        description="walk_secondary on the left leg with 90 and 180 deg turns, uniformly random mounts"),
    "walk_secondary_soft": dict(
        _WALK, soft_tissue=True,
        description="walk_secondary with soft tissue: sensors on damped spring-mass mounts (heel-strike "
                    "wobble) and skin sliding/twisting with muscle activity"),
    "lunge_screw_home": dict(
        _LUNGE,
        description="5 static (split-stance) lunges to 80-100 deg, internal rotation coupled to flexion "
                    "(4-9 deg per repetition) plus a small repetition-periodic part"),
    "squat_play": dict(
        task="squat", side="right", mounts="lateral", rate_hz=120.0, secondary="b", repetitions=6,
        peak_flexion_deg=(70.0, 100.0), shank_tilt_per_flexion=(0.30, 0.40), descend_s=(2.5, 3.5),
        hold_s=(0.5, 1.0), ascend_s=(2.5, 3.5), rest_s=(1.5, 2.5), coupled_rotation_deg=(0.0, 0.0),
        coupled_varus_deg=(0.0, 0.0), cyclic_rotation_deg=(0.0, 0.0), cyclic_varus_deg=(0.0, 0.0),
        rollback_mm=(0.0, 0.0), play_rotation_deg=(5.0, 8.0), play_varus_deg=(2.5, 4.0), play_band_hz=(0.2, 1.2),
        soft_tissue=False, noises=("none", "mtw", "lowcost"),
        description="6 slow squats to 70-100 deg with knee play (+-5..8 deg rotation, +-2.5..4 deg varus) "
                    "uncorrelated with flexion"),
    "bench_tilted_thigh": dict(
        task="bench", side="right", mounts="random", rate_hz=120.0, duration_s=40.0, secondary="d+b",
        thigh_tilt_deg=(20.0, 40.0), thigh_frontal_deg=(-3.0, 3.0), swing="varying", flexion_low_deg=5.0,
        peak_flexion_deg=(60.0, 90.0), swing_hz=(0.35, 0.5), play_rotation_deg=2.0, play_varus_deg=1.0,
        play_main_hz=None, play_band_hz=(0.3, 1.5), soft_tissue=False, noises=("none", "mtw"),
        description="bench: thigh fixed, tilted 20-40 deg from vertical, shank swinging 5..60-90 deg with "
                    "small play; the still start is straight but not vertical"),
    "walk_no_standing": dict(
        _WALK, duration_s=45.0, standing=False,
        description="walk_secondary that starts mid-walk: no standing, no quiet period at all"),
    "sit_to_stand": dict(
        task="sit_to_stand", side="left", mounts="lateral", rate_hz=100.0, secondary="b+c", repetitions=5,
        peak_flexion_deg=(85.0, 100.0), shank_tilt_seated_deg=(0.0, 8.0), shank_lean_rise_deg=(5.0, 10.0),
        descend_s=(1.8, 2.4), hold_s=(1.5, 2.5), ascend_s=(1.3, 1.8), rest_s=(2.0, 3.0),
        coupled_rotation_deg=(5.0, 10.0), coupled_varus_deg=(-1.5, 1.5), cyclic_rotation_deg=(0.0, 0.0),
        cyclic_varus_deg=(0.0, 0.0), rollback_mm=(0.0, 0.0), play_rotation_deg=2.0, play_varus_deg=1.0,
        play_band_hz=(0.3, 1.5), soft_tissue=False, noises=("none", "mtw", "lowcost"),
        description="5 sit-to-stand-to-sit cycles (left leg, 100 Hz), seated flexion 85-100 deg, rotation "
                    "coupled to flexion (5-10 deg) plus small play"),
    "lunge_rollback": dict(
        _LUNGE, rollback_mm=(3.0, 6.0),
        description="lunge_screw_home with femoral rollback: the knee centre translates 3-6 mm "
                    "anteroposteriorly at 90 deg (genulab's model has a fixed centre)"),
    "walk_static_contracture": dict(
        _WALK, duration_s=50.0, speed_mps=1.0, varus_deg=(2.0, 0.5), rotation_deg=(5.0, 1.5),
        static_flexion_deg=(5.0, 10.0), static_varus_deg=(2.0, 5.0),
        description="walk 1.0 m/s of a knee with a 5-10 deg flexion contracture and 2-5 deg genu varum: the "
                    "standing pose is not straight (truth angles there are not 0)"),
}


def scenarios() -> list[dict]:
    """Every scenario's parameters, as a list of dicts (copies) with its ``name``.

    Tuples ``(lo, hi)`` are uniform ranges drawn per seed (equal ends = fixed); angles in degrees there
    (converted to radians inside); ``noises`` lists the sensor-error classes the CLI generates by default
    for that scenario (``generate`` accepts any class).
    """
    return [dict(p, name=name) for name, p in _SCENARIOS.items()]


def _draw(rng: np.random.Generator, value) -> float:
    """A scenario parameter: a number, or a uniform draw from a (lo, hi) range."""
    if isinstance(value, tuple):
        lo, hi = value
        return float(lo) if lo == hi else float(rng.uniform(lo, hi))
    return float(value)


# ---------------------------------------------------------------------------------------------------------
# body


@dataclass
class Body:
    """Anthropometry drawn per seed (m).  Segment lengths from stature with Drillis & Contini's proportions
    as tabulated by Winter (thigh 0.245 H hip-knee, shank 0.246 H knee-ankle, ankle height 0.039 H), each
    with ±5 % individual variation; the hip-joint half-width ~0.05 H is an assumption."""

    height: float
    thigh: float
    shank: float
    ankle_height: float
    hip_half_width: float
    thigh_radius: tuple[float, float]     # soft-tissue radius near the knee and 25 cm above it
    shank_radius: tuple[float, float]     # near the knee and 25 cm below it


def _draw_body(rng: np.random.Generator) -> Body:
    h = rng.uniform(1.55, 1.95)
    k = h / 1.75
    return Body(height=h, thigh=0.245 * h * rng.uniform(0.95, 1.05), shank=0.246 * h * rng.uniform(0.95, 1.05),
                ankle_height=0.039 * h, hip_half_width=0.05 * h * rng.uniform(0.9, 1.1),
                thigh_radius=(0.055 * k * rng.uniform(0.9, 1.15), 0.085 * k * rng.uniform(0.9, 1.2)),
                shank_radius=(0.050 * k * rng.uniform(0.9, 1.1), 0.050 * k * rng.uniform(0.85, 1.1)))


# ---------------------------------------------------------------------------------------------------------
# signal shapes


def _unit_peak(x: np.ndarray, where: np.ndarray | None = None) -> np.ndarray:
    """Scale ``x`` so that max |x| (over ``where``) is 1."""
    m = np.max(np.abs(x if where is None else x[where]))
    return x / m if m > 0 else x


def _band_limited(rng: np.random.Generator, t: np.ndarray, f_lo: float, f_hi: float, n: int = 12,
                  avoid_hz: float | None = None) -> np.ndarray:
    """Smooth random signal with its power in [f_lo, f_hi] Hz: ``n`` sinusoids at log-uniform frequencies,
    Rayleigh amplitudes, uniform phases; frequencies within 0.04 Hz of a harmonic of ``avoid_hz`` are
    redrawn (so the signal is uncorrelated with a motion at that fundamental).  Unit peak.  (N,) → (N,)."""
    out = np.zeros_like(t)
    for _ in range(n):
        for _attempt in range(100):
            f = float(np.exp(rng.uniform(np.log(f_lo), np.log(f_hi))))
            if avoid_hz is None or abs(f / avoid_hz - round(f / avoid_hz)) * avoid_hz > 0.04:
                break
        out += rng.rayleigh(1.0) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return _unit_peak(out)


def _play(rng: np.random.Generator, t: np.ndarray, band_hz: tuple, avoid_hz: float | None,
          main_hz: float | None, envelope: np.ndarray) -> np.ndarray:
    """Knee play (model b): a unit-peak signal under ``envelope``, uncorrelated with the flexion.

    With ``main_hz``: 70 % a sinusoid at main_hz (±3 % per seed), 30 % band-limited; else band-limited only.
    """
    noise = _band_limited(rng, t, *band_hz, avoid_hz=avoid_hz)
    if main_hz is not None:
        f = main_hz * rng.uniform(0.97, 1.03)
        x = 0.7 * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)) + 0.3 * noise
    else:
        x = noise
    return _unit_peak(x * envelope, envelope > 0)


def _repetitions(rng: np.random.Generator, p: dict, t0: float) -> tuple[list, float]:
    """Repetition schedule from t0: list of dicts (start, descend, hold, ascend, end, peak rad); end time."""
    reps, start = [], t0
    for _ in range(int(p["repetitions"])):
        d1, h, d2, rest = (_draw(rng, p[k]) for k in ("descend_s", "hold_s", "ascend_s", "rest_s"))
        peak = _draw(rng, p["peak_flexion_deg"]) * DEG
        reps.append(dict(start=start, descend=d1, hold=h, ascend=d2, end=start + d1 + h + d2, peak=peak))
        start += d1 + h + d2 + rest
    return reps, start


def _rep_profile(reps: list, t: np.ndarray) -> tuple[np.ndarray, list]:
    """Flexion (N,) rad and each repetition's 0..1 bump (list of (N,)) for a repetition schedule."""
    bumps = [smooth_bump(t, r["start"], r["descend"], r["end"], r["ascend"]) for r in reps]
    flex = sum(r["peak"] * b for r, b in zip(reps, bumps, strict=True))
    return flex, bumps


# ---------------------------------------------------------------------------------------------------------
# motion


@dataclass
class Motion:
    """The body's motion: a kinematic chain with taps "thigh" and "shank" (the bone frames, origins at the
    knee centre), the knee truth as trajectories (rad), and what the soft-tissue model needs."""

    ops: list
    flexion: Trajectory
    varus: Trajectory
    rotation: Trajectory
    coupled_varus_per_flexion: float          # rad/rad: the proportional (model c) part
    coupled_rotation_per_flexion: float
    standing_window_s: np.ndarray
    heel_strikes_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    activation: dict = field(default_factory=dict)   # segment → (N_grid,) muscle-activity proxy 0..1
    meta: dict = field(default_factory=dict)


def _knee_ops(flexion, varus, rotation, s: float, rollback=None) -> list:
    """Thigh frame → shank frame: Rz(−flexion)·Rx(s·varus)·Ry(s·rotation) (docs/method.md §1), then the
    shank origin moved by ``rollback`` (m, along the shank's X) — the femur sits that far posterior on the
    tibia (rollback), so the tibia is anterior of the femoral axis."""
    ops = [Rot(2, flexion, -1.0), Rot(0, varus, s), Rot(1, rotation, s)]
    if rollback is not None:
        ops.append(Move((rollback, 0.0, 0.0)))
    return ops


def _knee_ops_inverse(flexion, varus, rotation, s: float, rollback=None) -> list:
    """Shank frame → thigh frame (the inverse of :func:`_knee_ops`), for planted-foot chains."""
    ops = [] if rollback is None else [Move((_negate(rollback), 0.0, 0.0))]
    return ops + [Rot(1, rotation, -s), Rot(0, varus, -s), Rot(2, flexion, 1.0)]


def _negate(traj: Trajectory) -> Trajectory:
    sp = traj.spline
    return Trajectory(BSpline(sp.t, -sp.c, sp.k))


_KNEE_GAIT_KEYS = np.array([[0.00, 4.0], [0.07, 12.0], [0.15, 18.0], [0.27, 11.0], [0.40, 5.0], [0.50, 9.0],
                            [0.62, 40.0], [0.73, 62.0], [0.82, 48.0], [0.92, 15.0], [1.00, 4.0]])
_HIP_GAIT_KEYS = np.array([[0.00, 25.0], [0.15, 20.0], [0.35, 3.0], [0.52, -11.0], [0.62, -4.0], [0.75, 18.0],
                           [0.87, 28.0], [1.00, 25.0]])


def _gait_curve(keys: np.ndarray):
    """Periodic quintic spline through (phase, degrees) keyframes of a normal gait cycle (phase 0 = the
    instrumented leg's heel strike); shapes follow textbook sagittal curves (knee: loading-response peak
    ~18° at 15 %, swing peak ~62° at 73 %; hip: ~25° at heel strike, ~−11° at 52 %)."""
    return make_interp_spline(keys[:, 0], keys[:, 1], k=5, bc_type="periodic")


def _walk_motion(p: dict, rng: np.random.Generator, body: Body, s: float, tg: np.ndarray, T: float) -> Motion:
    standing = bool(p["standing"])
    env = smooth_bump(tg, 3.0, 1.5, T - 2.0, 1.5) if standing else np.ones_like(tg)
    speed = p["speed_mps"] * rng.uniform(0.95, 1.05)
    stride = 1.45 * (body.thigh + body.shank) * rng.uniform(0.95, 1.05) * np.sqrt(speed / 1.2)
    f0 = speed / stride
    slow = [_band_limited(rng, tg, 0.02, 0.12, n=6) for _ in range(5)]
    # cadence falls less than speed while starting and stopping; small cadence and speed variability
    f_stride = f0 * (0.6 + 0.4 * env) * (1.0 + 0.02 * slow[0])
    phase = Trajectory.through(tg, f_stride).spline.antiderivative()(tg) + rng.uniform(0, 1)
    v = speed * env * (1.0 + 0.03 * slow[1])
    turn = sum(a * DEG * smooth_transition((tg - (t0 + rng.uniform(-1, 1))) / d) for t0, d, a in p["turns"])
    # the slow heading sway only while walking: the standing must be truly still
    heading = rng.uniform(0, 2 * np.pi) + turn + p["heading_sway_deg"] * DEG * slow[2] * env
    w = 2 * np.pi * phase

    knee_curve, hip_curve = _gait_curve(_KNEE_GAIT_KEYS), _gait_curve(_HIP_GAIT_KEYS)
    stride_var = 1.0 + 0.05 * slow[3]          # stride-to-stride amplitude variability
    # a standing contracture/varum: the knee keeps f_static, v_static throughout; the thigh takes a random
    # share of it as inclination/abduction, the shank the rest
    f_static, v_static = _draw(rng, p["static_flexion_deg"]) * DEG, _draw(rng, p["static_varus_deg"]) * DEG
    share_f, share_v = rng.uniform(0.3, 0.7, 2)
    flex = env * knee_curve(phase % 1.0) * DEG * rng.uniform(0.9, 1.1) * stride_var + f_static
    hip_flex = env * hip_curve(phase % 1.0) * DEG * rng.uniform(0.9, 1.1) * stride_var + share_f * f_static

    def periodic(amp1_deg, amp2_deg):
        """Model (a): stride-periodic, 1st + 2nd harmonic, each at a random phase (to the flexion too)."""
        return (amp1_deg * np.sin(w + rng.uniform(0, 2 * np.pi))
                + amp2_deg * np.sin(2 * w + rng.uniform(0, 2 * np.pi))) * DEG * env

    varus = periodic(*p["varus_deg"]) + v_static
    rotation = periodic(*p["rotation_deg"])
    hip_add = p["hip_adduction_deg"] * DEG * _unit_peak(periodic(1.0, 0.3), env > 0.99) - share_v * v_static
    hip_rot = p["hip_rotation_deg"] * DEG * _unit_peak(periodic(1.0, 0.3), env > 0.99)
    pelvis_obliquity = 3.0 * DEG * env * np.sin(w + rng.uniform(0, 2 * np.pi))
    pelvis_rotation = 4.0 * DEG * env * np.sin(w + rng.uniform(0, 2 * np.pi))
    pelvis_tilt = 1.5 * DEG * env * np.sin(2 * w + rng.uniform(0, 2 * np.pi))

    # pelvis centre: progression (exact integral of the speed spline along the heading), sway, bob
    cos_h = Trajectory.through(tg, v * np.cos(heading)).spline.antiderivative()(tg)
    sin_h = Trajectory.through(tg, v * np.sin(heading)).spline.antiderivative()(tg)
    sway = rng.uniform(0.02, 0.03) * env * np.sin(w + rng.uniform(0, 2 * np.pi))
    # the pelvis is highest in each leg's mid-stance (phase ≈ 0.3 and 0.8), lowest in double support
    bob = rng.uniform(0.015, 0.025) * env * np.cos(2 * (w - 2 * np.pi * rng.uniform(0.27, 0.33)))
    height = (body.ankle_height + body.thigh * np.cos(share_f * f_static)
              + body.shank * np.cos((1 - share_f) * f_static) - 0.015 * env + bob)
    px = cos_h - sway * np.sin(heading)
    py = sin_h + sway * np.cos(heading)

    tr = lambda x: Trajectory.through(tg, x)  # noqa: E731
    flexion, var_t, rot_t = tr(flex), tr(varus), tr(rotation)
    ops = [Move((tr(px), tr(py), tr(height))), Rot(2, tr(heading)), Fix(R_WORLD_UPRIGHT),
           Rot(1, tr(pelvis_rotation), s), Rot(0, tr(pelvis_obliquity), s), Rot(2, tr(pelvis_tilt)),
           Move((0.0, 0.0, s * body.hip_half_width)),
           Rot(2, tr(hip_flex)), Rot(0, tr(hip_add), s), Rot(1, tr(hip_rot), s),
           Move((0.0, -body.thigh, 0.0)), Tap("thigh"), *_knee_ops(flexion, var_t, rot_t, s), Tap("shank")]

    # heel strikes of the instrumented leg (phase crosses an integer) while walking
    k = np.nonzero(np.diff(np.floor(phase)) > 0)[0]
    hs = tg[k][env[k] > 0.5]

    def vm(mu, width):  # periodic bump over the gait cycle (von Mises shape), peak 1 at phase mu
        return np.exp((np.cos(2 * np.pi * (phase - mu)) - 1.0) / (2 * np.pi * width) ** 2)

    # muscle-activity proxies: quadriceps at loading response + hamstrings in late swing (thigh), triceps
    # surae in mid/late stance (shank)
    activation = {"thigh": env * _unit_peak(vm(0.06, 0.06) + 0.7 * vm(0.90, 0.05)),
                  "shank": env * _unit_peak(vm(0.40, 0.10))}
    window = np.array([0.0, 3.0]) if standing else np.full(2, np.nan)
    meta = dict(speed_mps=speed, stride_length_m=stride, stride_hz=f0, static_flexion_deg=f_static / DEG,
                static_varus_deg=v_static / DEG, standing_thigh_inclination_deg=share_f * f_static / DEG,
                standing_thigh_abduction_deg=share_v * v_static / DEG, turns=[list(x) for x in p["turns"]],
                heel_strikes=int(hs.size))
    return Motion(ops, flexion, var_t, rot_t, 0.0, 0.0, window, hs, activation, meta)


def _planted_motion(p: dict, rng: np.random.Generator, body: Body, s: float, tg: np.ndarray
                    ) -> tuple[Motion, float]:
    """Lunge, squat, sit-to-stand: the instrumented foot stays planted, so the chain starts at the ankle.

    Shank orientation in the world: heading, forward tilt β (knee over the toes; rotation −β about the bone
    Z), frontal tilt γ and axial turn τ of the tibia over the foot; the thigh follows from the knee."""
    reps, t_end = _repetitions(rng, p, 3.0)
    T = t_end + 2.0
    flex, bumps = _rep_profile(reps, tg)
    peak_mean = float(np.mean([r["peak"] for r in reps]))
    c_rot = _draw(rng, p["coupled_rotation_deg"]) * DEG / peak_mean      # rad per rad of flexion
    c_var = _draw(rng, p["coupled_varus_deg"]) * DEG / peak_mean
    rotation, varus = c_rot * flex, c_var * flex

    # a repetition-periodic part that is NOT a function of flexion (a sine over each repetition at a
    # random phase, vanishing with the bump): what a functional axis can see, unlike the coupling
    a_rot, a_var = _draw(rng, p["cyclic_rotation_deg"]) * DEG, _draw(rng, p["cyclic_varus_deg"]) * DEG
    ph_r, ph_v = rng.uniform(0, 2 * np.pi, 2)
    for r, b in zip(reps, bumps, strict=True):
        u = (tg - r["start"]) / (r["end"] - r["start"])
        rotation = rotation + a_rot * b * np.sin(2 * np.pi * u + ph_r)
        varus = varus + a_var * b * np.sin(2 * np.pi * u + ph_v)

    env = smooth_bump(tg, 3.0, 1.0, T - 1.0, 1.0)
    rep_hz = 1.0 / float(np.mean([r2["start"] - r1["start"] for r1, r2 in pairwise(reps)]))
    play_rot, play_var = _draw(rng, p["play_rotation_deg"]) * DEG, _draw(rng, p["play_varus_deg"]) * DEG
    if play_rot or play_var:
        rotation = rotation + play_rot * _play(rng, tg, p["play_band_hz"], rep_hz, None, env)
        varus = varus + play_var * _play(rng, tg, p["play_band_hz"], rep_hz, None, env)

    if p["task"] == "sit_to_stand":
        # seated: shank tilt fixed; rising: the knee first travels forward over the foot (lean bump)
        beta = _draw(rng, p["shank_tilt_seated_deg"]) * DEG * flex / peak_mean
        lean = _draw(rng, p["shank_lean_rise_deg"]) * DEG
        for r in reps:
            t_rise = r["end"] - r["ascend"]
            beta = beta + lean * smooth_bump(tg, t_rise - 0.1, 0.4, t_rise + 0.6 * r["ascend"], 0.5)
    else:
        beta = _draw(rng, (p["shank_tilt_per_flexion"])) * flex
    gamma = rng.uniform(-3, 3) * DEG * flex / peak_mean       # dynamic valgus/varus of the tibia in the world
    tau = rng.uniform(-2, 2) * DEG * flex / peak_mean         # tibia turning over the planted foot

    rollback_90 = _draw(rng, p["rollback_mm"]) * 1e-3
    tr = lambda x: Trajectory.through(tg, x)  # noqa: E731
    flexion, var_t, rot_t = tr(flex), tr(varus), tr(rotation)
    rollback = tr(rollback_90 * flex / (90 * DEG)) if rollback_90 > 0 else None
    ops = [Move((0.0, 0.0, body.ankle_height)), Rot(2, Constant(rng.uniform(0, 2 * np.pi))),
           Fix(R_WORLD_UPRIGHT), Rot(2, tr(beta), -1.0), Rot(0, tr(gamma), s), Rot(1, tr(tau), s),
           Move((0.0, body.shank, 0.0)), Tap("shank"), *_knee_ops_inverse(flexion, var_t, rot_t, s, rollback),
           Tap("thigh")]
    meta = dict(repetitions=[dict(start_s=r["start"], end_s=r["end"], peak_flexion_deg=r["peak"] / DEG)
                             for r in reps],
                coupled_rotation_at_90_deg=c_rot * 90, coupled_varus_at_90_deg=c_var * 90,
                cyclic_rotation_deg=a_rot / DEG, cyclic_varus_deg=a_var / DEG, play_rotation_deg=play_rot / DEG,
                play_varus_deg=play_var / DEG, rollback_mm_at_90=rollback_90 * 1e3)
    return Motion(ops, flexion, var_t, rot_t, c_var, c_rot, np.array([0.0, 3.0]), meta=meta), T


def _bench_motion(p: dict, rng: np.random.Generator, s: float, tg: np.ndarray, T: float) -> Motion:
    """Model (d): the thigh is clamped (vertical or tilted), the knee centre fixed; only the shank moves."""
    env = smooth_bump(tg, 3.0, 1.0, T - 2.0, 1.0)
    f_hz = _draw(rng, p["swing_hz"])
    lo = p["flexion_low_deg"] * DEG
    u = 0.5 * (1.0 - np.cos(2 * np.pi * f_hz * (tg - 3.0)))
    if p["swing"] == "cosine":
        peak = _draw(rng, p["peak_flexion_deg"]) * DEG
    else:  # each swing reaches a different depth
        lo_hi = p["peak_flexion_deg"]
        peak = (0.5 * (lo_hi[0] + lo_hi[1]) + 0.5 * (lo_hi[1] - lo_hi[0]) * _band_limited(rng, tg, 0.03, 0.1, 4)) * DEG
    flex = env * (lo + (peak - lo) * u)
    rotation = p["play_rotation_deg"] * DEG * _play(rng, tg, p["play_band_hz"], f_hz, p["play_main_hz"], env)
    varus = p["play_varus_deg"] * DEG * _play(rng, tg, p["play_band_hz"], f_hz, p["play_main_hz"], env)
    tilt, frontal = _draw(rng, p["thigh_tilt_deg"]) * DEG, _draw(rng, p["thigh_frontal_deg"]) * DEG
    tr = lambda x: Trajectory.through(tg, x)  # noqa: E731
    flexion, var_t, rot_t = tr(flex), tr(varus), tr(rotation)
    ops = [Move((0.0, 0.0, 0.6)), Rot(2, Constant(rng.uniform(0, 2 * np.pi))), Fix(R_WORLD_UPRIGHT),
           Fix(elementary(2, np.array(tilt)) @ elementary(0, np.array(s * frontal))), Tap("thigh"),
           *_knee_ops(flexion, var_t, rot_t, s), Tap("shank")]
    meta = dict(thigh_tilt_deg=tilt / DEG, thigh_frontal_tilt_deg=frontal / DEG, swing_hz=f_hz,
                standing_vertical=bool(tilt == 0 and frontal == 0))
    return Motion(ops, flexion, var_t, rot_t, 0.0, 0.0, np.array([0.0, 3.0]), meta=meta)


# ---------------------------------------------------------------------------------------------------------
# sensor mounts and soft tissue


@dataclass
class Mount:
    """Where a sensor sits on its segment (bone-frame coordinates, origin at the knee centre)."""

    r_bone: np.ndarray        # (3,) m, the accelerometer's position
    R_bone_sensor: np.ndarray  # (3, 3) sensor → bone coordinates
    normal_bone: np.ndarray    # (3,) outward skin normal at the mount
    kind: str
    meta: dict


def _draw_mount(rng: np.random.Generator, kind: str, segment: str, s: float, body: Body) -> Mount:
    """A sensor on the skin: 5–25 cm from the knee along the bone, on a soft-tissue cylinder whose axis is
    up to 1 cm off the bone axis, 8 mm above the skin (housing); "lateral": z = outward normal within ±30°
    of lateral, any rotation about it, tilted 0–6° (strap over a tapering limb); "random": anywhere from
    anterior round to posterior (±120° from lateral), uniformly random orientation."""
    d = rng.uniform(0.05, 0.25)
    radius = np.interp(d, [0.05, 0.25], body.thigh_radius if segment == "thigh" else body.shank_radius)
    lateral, anterior, up = np.array([0.0, 0.0, s]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    azimuth = rng.uniform(-30, 30) * DEG if kind == "lateral" else rng.uniform(-120, 120) * DEG
    n = np.cos(azimuth) * lateral + np.sin(azimuth) * anterior
    offset = np.array([rng.uniform(-0.01, 0.01), 0.0, rng.uniform(-0.01, 0.01)])
    r = offset + (radius + 0.008) * n + (d if segment == "thigh" else -d) * up
    if kind == "lateral":
        psi = rng.uniform(0, 2 * np.pi)
        circ = np.cross(n, up)
        x = np.cos(psi) * up + np.sin(psi) * circ
        R = np.column_stack([x, np.cross(n, x), n])
        tilt_axis = np.cos(psi + 1.0) * up + np.sin(psi + 1.0) * circ
        tilt = rng.uniform(0, 6) * DEG
        R = Rotation.from_rotvec(tilt * tilt_axis).as_matrix() @ R
        extra = dict(tilt_deg=tilt / DEG)
    elif kind == "random":
        R = Rotation.random(random_state=rng).as_matrix()
        extra = {}
    else:
        raise ValueError(f"mount kind {kind!r}: 'lateral' or 'random'")
    meta = dict(kind=kind, distance_from_knee_m=d, azimuth_from_lateral_deg=azimuth / DEG,
                position_bone_m=r.tolist(), **extra)
    return Mount(r, R, n, kind, meta)


def _second_order(u: np.ndarray, t: np.ndarray, f_hz: float, zeta: float) -> np.ndarray:
    """Response y of ÿ + 2ζω ẏ + ω² y = u(t) from rest, on the uniform grid t; (N,) → (N,).

    Exact for an input linear between samples (first-order-hold discretisation,
    ``scipy.signal.cont2discrete``), run as a recursive filter."""
    w = 2 * np.pi * f_hz
    num, den, _ = signal.cont2discrete(([1.0], [1.0, 2 * zeta * w, w * w]), t[1] - t[0], method="foh")
    return signal.lfilter(np.ravel(num), den, u)


def _soft_tissue_ops(rng: np.random.Generator, motion: Motion, mount: Mount, segment: str, tg: np.ndarray,
                     reference: np.ndarray) -> tuple[list, dict]:
    """Chain from the bone frame to the sensor frame with soft tissue (see the module docstring).

    * Wobbling mass: the mount's displacement u (bone frame, m) is a damped spring–mass driven by the change
      of the attachment point's specific force Δf (relative to standing, so u = 0 there) plus the heel-strike
      shock along the bone: ü + 2ζω u̇ + ω² u = −(Δf + shock), with a stiffer, better damped response normal
      to the skin than along it; the mount rocks on the tissue, θ̈ + 2ζω θ̇ + ω² θ = −α + κ ω² n × (Δf + shock)/g.
    * Skin sliding: muscle activity (``motion.activation``) slides the skin along the bone and twists it
      about the bone's long axis.
    The sensor frame then is bone · Move(r + u) · R_bone_sensor · Rx(θx)·Ry(θy)·Rz(θz) (θ in sensor axes).
    """
    _, taps = run_chain(motion.ops, tg)
    bone = taps[segment]
    att, _ = run_chain([Move(tuple(mount.r_bone))], tg, start=bone)
    f_bone = bone.to_frame(att.a - G_WORLD)
    alpha_bone = bone.to_frame(bone.alpha)
    df = f_bone - f_bone[reference].mean(axis=0)

    up = np.array([0.0, 1.0, 0.0])
    shock = np.zeros_like(tg)
    amp = rng.uniform(10, 20) * (1.0 if segment == "shank" else 0.4)     # m/s², 20 ms raised cosine
    for t_hs in motion.heel_strikes_s:
        x = (tg - t_hs) / 0.02
        shock += amp * np.where((x > 0) & (x < 1), 0.5 * (1 - np.cos(2 * np.pi * x)), 0.0)
    drive = df + shock[:, None] * up

    n = mount.normal_bone
    basis = np.column_stack([n, up, np.cross(n, up)])   # normal, along the bone, circumferential
    f_t, z_t = rng.uniform(8, 12), rng.uniform(0.25, 0.4)
    f_n, z_n = rng.uniform(14, 20), rng.uniform(0.35, 0.5)
    comps = drive @ basis
    u_loc = np.column_stack([_second_order(-comps[:, 0], tg, f_n, z_n), _second_order(-comps[:, 1], tg, f_t, z_t),
                             _second_order(-comps[:, 2], tg, f_t, z_t)])
    u = u_loc @ basis.T
    f_r, z_r = rng.uniform(8, 14), rng.uniform(0.3, 0.5)
    kappa = rng.uniform(0.5, 1.0) * DEG                 # rad of rocking per g of tangential specific force
    w_r = 2 * np.pi * f_r
    rock_in = -alpha_bone + kappa * w_r ** 2 * np.cross(n, drive) / GRAVITY
    theta = np.column_stack([_second_order(rock_in[:, i], tg, f_r, z_r) for i in range(3)])

    act = motion.activation.get(segment, np.zeros_like(tg))
    slide = rng.uniform(2, 5) * 1e-3 if segment == "thigh" else rng.uniform(1, 3) * 1e-3
    twist = rng.uniform(1, 3) * DEG if segment == "thigh" else rng.uniform(0.5, 1.5) * DEG
    u = u + rng.choice([-1, 1]) * slide * act[:, None] * up
    theta = theta + rng.choice([-1, 1]) * twist * act[:, None] * up
    theta_sensor = theta @ mount.R_bone_sensor             # bone → sensor coordinates (Rᵀθ, row-wise)

    tr = lambda x: Trajectory.through(tg, x)  # noqa: E731
    ops = [Move(tuple(tr(mount.r_bone[i] + u[:, i]) for i in range(3))), Fix(mount.R_bone_sensor),
           Rot(0, tr(theta_sensor[:, 0])), Rot(1, tr(theta_sensor[:, 1])), Rot(2, tr(theta_sensor[:, 2]))]
    inside = tg >= 0
    meta = dict(wobble_tangential_hz=f_t, wobble_normal_hz=f_n, rocking_hz=f_r, heel_strike_shock_mps2=amp,
                slide_mm=slide * 1e3, twist_deg=twist / DEG,
                peak_displacement_mm=float(np.max(np.linalg.norm(u[inside], axis=1)) * 1e3),
                peak_rotation_deg=float(np.max(np.linalg.norm(theta[inside], axis=1)) / DEG),
                rms_rotation_deg=float(np.sqrt(np.mean(np.sum(theta[inside] ** 2, axis=1))) / DEG))
    return ops, meta


# ---------------------------------------------------------------------------------------------------------
# sensor errors


@dataclass(frozen=True)
class SensorErrors:
    """One sensor-error class; per axis, drawn per sensor and seed (SI: rad/s, m/s²).

    measured = Q(clip((I + diag(scale))(I + M) · true + b₀ + b_w(1 − e^(−t/τ_w)) + b_GM(t) [+ G·f] + white))
    with M the cross-axis/misalignment matrix (off-diagonal, zero diagonal), b_GM a first-order Gauss–Markov
    bias instability, G the gyroscope's g-sensitivity to the specific force f, Q the quantisation to ``lsb``.
    """

    name: str
    gyr_noise_density: float      # rad/s/√Hz
    gyr_bias: float               # rad/s, turn-on (1 σ)
    gyr_warmup: float             # rad/s, warm-up drift amplitude (1 σ)
    gyr_warmup_tau_s: float
    gyr_instability: float        # rad/s (1 σ of the Gauss–Markov process)
    gyr_instability_tau_s: float
    gyr_scale: float              # fraction (1 σ)
    gyr_misalignment: float       # rad (1 σ per off-diagonal element)
    gyr_g_sensitivity: float      # rad/s per m/s² (1 σ per element)
    gyr_range: float              # rad/s
    gyr_lsb: float                # rad/s (0: floating-point output)
    acc_noise_density: float      # m/s²/√Hz
    acc_bias: float
    acc_warmup: float
    acc_warmup_tau_s: float
    acc_instability: float
    acc_instability_tau_s: float
    acc_scale: float
    acc_misalignment: float
    acc_range: float              # m/s²
    acc_lsb: float


_DPS = DEG                          # 1 °/s in rad/s
_G_UNIT = 9.80665                   # 1 g in m/s² (datasheets' g)
NOISE_CLASSES: dict[str, SensorErrors | None] = {
    "none": None,
    "mtw": SensorErrors(
        "mtw", gyr_noise_density=0.01 * _DPS, gyr_bias=0.15 * _DPS, gyr_warmup=0.05 * _DPS, gyr_warmup_tau_s=120.0,
        gyr_instability=(10.0 / 3600.0) * _DPS, gyr_instability_tau_s=100.0, gyr_scale=0.001,
        gyr_misalignment=0.05 * DEG, gyr_g_sensitivity=0.003 * _DPS / _G_UNIT, gyr_range=2000 * _DPS, gyr_lsb=0.0,
        acc_noise_density=0.0015, acc_bias=0.03, acc_warmup=0.01, acc_warmup_tau_s=120.0,
        acc_instability=15e-6 * _G_UNIT, acc_instability_tau_s=100.0, acc_scale=0.001, acc_misalignment=0.05 * DEG,
        acc_range=16 * _G_UNIT, acc_lsb=0.0),
    "lowcost": SensorErrors(
        "lowcost", gyr_noise_density=0.02 * _DPS, gyr_bias=1.0 * _DPS, gyr_warmup=0.3 * _DPS, gyr_warmup_tau_s=90.0,
        gyr_instability=0.01 * _DPS, gyr_instability_tau_s=50.0, gyr_scale=0.01, gyr_misalignment=0.01,
        gyr_g_sensitivity=0.1 * _DPS / _G_UNIT, gyr_range=2000 * _DPS, gyr_lsb=2000 * _DPS / 32768,
        acc_noise_density=0.003, acc_bias=0.2, acc_warmup=0.03, acc_warmup_tau_s=90.0, acc_instability=0.005,
        acc_instability_tau_s=50.0, acc_scale=0.01, acc_misalignment=0.01, acc_range=16 * _G_UNIT,
        acc_lsb=16 * _G_UNIT / 32768),
}


def _gauss_markov(rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float) -> np.ndarray:
    """(n, 3) first-order Gauss–Markov process, stationary from the start."""
    a = np.exp(-dt / tau)
    w = rng.normal(0.0, sigma * np.sqrt(1 - a * a), (n, 3))
    w[0] = rng.normal(0.0, sigma, 3)
    return signal.lfilter([1.0], [1.0, -a], w, axis=0)


def _corrupt(rng: np.random.Generator, spec: SensorErrors, t: np.ndarray, gyr: np.ndarray, acc: np.ndarray,
             rate: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """Apply ``spec`` to one sensor's exact signals (N, 3) rad/s and m/s²; returns them and the draws."""
    realised = {}
    out = {}
    for kind, true in (("acc", acc), ("gyr", gyr)):
        g = lambda name, kind=kind: getattr(spec, f"{kind}_{name}")  # noqa: E731
        scale = rng.normal(0.0, g("scale"), 3)
        mis = rng.normal(0.0, g("misalignment"), (3, 3))
        np.fill_diagonal(mis, 0.0)
        gain = np.diag(1.0 + scale) @ (np.eye(3) + mis)
        b0, bw = rng.normal(0.0, g("bias"), 3), rng.normal(0.0, g("warmup"), 3)
        bias = b0 + bw * (1.0 - np.exp(-t / g("warmup_tau_s"))[:, None])
        bias = bias + _gauss_markov(rng, t.size, 1.0 / rate, g("instability"), g("instability_tau_s"))
        # white noise over the Nyquist band (the sensor's anti-aliasing filter passes up to rate/2)
        white = rng.normal(0.0, g("noise_density") * np.sqrt(rate / 2.0), (t.size, 3))
        y = true @ gain.T + bias + white
        if kind == "gyr":
            G = rng.normal(0.0, spec.gyr_g_sensitivity, (3, 3))
            y = y + acc @ G.T
            realised["gyr_g_sensitivity"] = G.tolist()
        y = np.clip(y, -g("range"), g("range"))
        if g("lsb") > 0:
            y = np.round(y / g("lsb")) * g("lsb")
        out[kind] = y
        realised.update({f"{kind}_scale": scale.tolist(), f"{kind}_misalignment": mis.tolist(),
                         f"{kind}_bias": b0.tolist(), f"{kind}_warmup": bw.tolist()})
    return out["gyr"], out["acc"], realised


# ---------------------------------------------------------------------------------------------------------
# the model and the recording


@dataclass
class _Model:
    """Everything that defines one recording's truth (before sensor errors)."""

    scenario: str
    seed: int
    params: dict
    side: str
    rate: float
    duration: float
    body: Body
    motion: Motion
    mounts: dict
    sensor_ops: dict
    soft_meta: dict

    def states(self, t: np.ndarray) -> dict:
        """{"thigh", "shank", "thigh_sensor", "shank_sensor": FrameState} at times t (N,) s."""
        _, taps = run_chain(self.motion.ops, t)
        for seg in SEGMENTS:
            taps[f"{seg}_sensor"], _ = run_chain(self.sensor_ops[seg], t, start=taps[seg])
        return taps

    def poses(self, t: np.ndarray) -> dict:
        """The same frames' (R, p) by plain forward kinematics (the self-check's reference)."""
        _, taps = chain_positions(self.motion.ops, t)
        for seg in SEGMENTS:
            taps[f"{seg}_sensor"], _ = chain_positions(self.sensor_ops[seg], t, start=taps[seg])
        return taps


def _build(scenario: str, seed: int) -> _Model:
    if scenario not in _SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; known: {', '.join(_SCENARIOS)}")
    p = _SCENARIOS[scenario]
    rng = _rng("motion", scenario, seed)
    side, s, rate = p["side"], _side_sign(p["side"]), float(p["rate_hz"])
    body = _draw_body(rng)
    h = 1.0 / (KNOTS_PER_SAMPLE * rate)
    if p["task"] in ("lunge", "squat", "sit_to_stand"):
        # the duration follows from the repetitions: draw them once to size the grid, then again (same
        # draws) inside the motion
        state = rng.bit_generator.state
        _, t_end = _repetitions(rng, p, 3.0)
        rng.bit_generator.state = state
        T = np.ceil((t_end + 2.0) * rate) / rate
        tg = np.arange(-PAD_S, T + PAD_S, h)
        motion, _ = _planted_motion(p, rng, body, s, tg)
    else:
        T = float(p["duration_s"])
        tg = np.arange(-PAD_S, T + PAD_S, h)
        motion = _walk_motion(p, rng, body, s, tg, T) if p["task"] == "walk" else _bench_motion(p, rng, s, tg, T)
    mrng = _rng("mount", scenario, seed)
    mounts = {seg: _draw_mount(mrng, p["mounts"], seg, s, body) for seg in SEGMENTS}
    sensor_ops, soft_meta = {}, {}
    for seg in SEGMENTS:
        if p.get("soft_tissue"):
            w = motion.standing_window_s
            ref = (tg >= w[0]) & (tg <= w[1]) if np.all(np.isfinite(w)) else np.ones(tg.size, bool)
            sensor_ops[seg], soft_meta[seg] = _soft_tissue_ops(_rng("soft", scenario, seed, seg), motion,
                                                               mounts[seg], seg, tg, ref)
        else:
            sensor_ops[seg] = [Move(tuple(mounts[seg].r_bone)), Fix(mounts[seg].R_bone_sensor)]
    return _Model(scenario, seed, p, side, rate, T, body, motion, mounts, sensor_ops, soft_meta)


def knee_rotation_matrix(flexion: np.ndarray, varus: np.ndarray, rotation: np.ndarray, side: str) -> np.ndarray:
    """R_thigh_shank (N, 3, 3) from the angles (N,) rad: Rz(−flexion)·Rx(s·varus)·Ry(s·rotation), s = ±1."""
    s = _side_sign(side)
    return elementary(2, -flexion) @ elementary(0, s * varus) @ elementary(1, s * rotation)


def generate(scenario: str, seed: int = 0, noise: str = "none", selfcheck: bool = False
             ) -> records.ValidationRecording:
    """One recording of ``scenario`` (see :func:`scenarios`) with sensor-error class ``noise``
    ("none" = exact signals, "mtw", "lowcost").  The motion and the mounts depend only on (scenario, seed),
    so the noise variants of a seed share their truth.  ``selfcheck`` adds the numerical self-check's
    figures to ``meta["selfcheck"]`` (:func:`self_check`)."""
    if noise not in NOISE_CLASSES:
        raise ValueError(f"unknown noise class {noise!r}; known: {', '.join(NOISE_CLASSES)}")
    model = _build(scenario, seed)
    p, rate = model.params, model.rate
    n = int(round(model.duration * rate))
    t = np.arange(n) / rate
    st = model.states(t)
    signals, realised = {}, {}
    for seg in SEGMENTS:
        sen = st[f"{seg}_sensor"]
        gyr, acc = sen.body_rate(), sen.to_frame(sen.a - G_WORLD)
        spec = NOISE_CLASSES[noise]
        if spec is not None:
            gyr, acc, realised[seg] = _corrupt(_rng("noise", scenario, seed, noise, seg), spec, t, gyr, acc, rate)
        signals[seg] = (gyr, acc)

    m = model.motion
    flex, var, rot = m.flexion(t), m.varus(t), m.rotation(t)
    q_ts = quat_from_matrix(knee_rotation_matrix(flex, var, rot, model.side))
    mounts = model.mounts
    R_sb = {seg: mounts[seg].R_bone_sensor.T for seg in SEGMENTS}
    meta = dict(generator="bench/validation/independent_sim.py", rate_hz=rate, duration_s=model.duration,
                task=p["task"], mounts=p["mounts"],
                body=dict(height_m=model.body.height, thigh_m=model.body.thigh, shank_m=model.body.shank,
                          hip_half_width_m=model.body.hip_half_width),
                thigh_mount=mounts["thigh"].meta, shank_mount=mounts["shank"].meta, motion=m.meta,
                soft_tissue=model.soft_meta, sensor_errors=realised,
                noise_class=None if NOISE_CLASSES[noise] is None else
                {k: v for k, v in NOISE_CLASSES[noise].__dict__.items()})
    rec = records.ValidationRecording(
        family=FAMILY, scenario=scenario, seed=int(seed), side=model.side, time_s=t,
        thigh_acc=signals["thigh"][1], thigh_gyr=signals["thigh"][0],
        shank_acc=signals["shank"][1], shank_gyr=signals["shank"][0],
        q_thigh_shank=q_ts, flexion_deg=flex / DEG, varus_deg=var / DEG, internal_rotation_deg=rot / DEG,
        coupled_varus_deg=m.coupled_varus_per_flexion * flex / DEG,
        coupled_rotation_deg=m.coupled_rotation_per_flexion * flex / DEG,
        q_thigh_sensor_segment=quat_from_matrix(R_sb["thigh"]), q_shank_sensor_segment=quat_from_matrix(R_sb["shank"]),
        axis_thigh_sensor=R_sb["thigh"][:, 2].copy(), axis_shank_sensor=R_sb["shank"][:, 2].copy(),
        standing_window_s=m.standing_window_s.astype(float), secondary_model=p["secondary"],
        soft_tissue=bool(p.get("soft_tissue", False)), noise=noise,
        description=f"{p['description']} [noise: {noise}]", meta=_jsonable(meta))
    rec.check()
    if selfcheck:
        rec.meta["selfcheck"] = self_check(model, rec)
    return rec


def _jsonable(x):
    """Plain Python types (for the .npz header's JSON)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer, int)) and not isinstance(x, bool):
        return int(x)
    return x


# ---------------------------------------------------------------------------------------------------------
# self-check


def self_check(model: _Model, rec: records.ValidationRecording, window_s: float = 10.0,
               gyro_rate_hz: float = 1000.0) -> dict:
    """Numerical self-check of one recording's exact signals (the noise-free ones, whatever ``rec.noise``).

    * ``gyro_integration_deg``: the body rates integrated by the midpoint rule at ``gyro_rate_hz``
      (q ← q ⊗ exp(ω(t + h/2)·h)) over ``window_s`` from the end of the standing (or t = 0) vs. the true
      sensor orientation by plain forward kinematics — max angle over the window, per sensor;
    * ``acc_vs_position_mps2``: accelerometer (exact transport formula) vs. the 4th-order central second
      difference (h = 0.25 ms) of the sensor position by plain forward kinematics, + gravity, all output
      samples;
    * ``knee_angles_rad``: estimator.angles.knee_angles of q_thigh_shank vs. the truth angles (genulab's
      convention, imported only here);
    * ``knee_rotation_vs_chain_deg``: q_thigh_shank vs. R_thigh_boneᵀ·R_shank_bone from the chain;
    * ``standing_gyro_dps`` / ``standing_acc_mps2``: during the standing window, max |gyro| and max
      |acc − gravity "up" in the sensor frame|; ``standing_up_vs_bone_y_deg``: angle between the measured
      "up" and the bone's +Y from ``q_*_sensor_segment`` (0 when the standing is vertical, the segment's
      tilt otherwise — a check of the mount convention);
    * ``soft_tissue``: peak sensor displacement / rotation relative to the bone (mm, °), if any.
    """
    from estimator.angles import knee_angles

    out: dict = {}
    t = rec.time_s
    w = rec.standing_window_s
    t_a = float(w[1]) if np.all(np.isfinite(w)) else 0.0
    t_a = min(t_a, model.duration - window_s)
    h = 1.0 / gyro_rate_hz
    k = int(round(window_s / h))
    t_nodes = t_a + h * np.arange(k + 1)
    t_mid = t_a + h * (np.arange(k) + 0.5)
    mid = model.states(t_mid)
    ref = model.poses(t_nodes)
    for seg in SEGMENTS:
        rates = mid[f"{seg}_sensor"].body_rate()
        dq = quat_exp(rates * h)
        q = quat_from_matrix(ref[f"{seg}_sensor"][0][:1])[0]
        qs = np.empty((k + 1, 4))
        qs[0] = q
        for i in range(k):
            q = quat_multiply(q, dq[i])
            qs[i + 1] = q
        R_int = Rotation.from_quat(qs, scalar_first=True).as_matrix()
        err = rotation_angle_between(R_int, ref[f"{seg}_sensor"][0])
        out[f"gyro_integration_deg_{seg}"] = float(np.max(err) / DEG)

    st = model.states(t)
    dh = 2.5e-4
    pos = {j: model.poses(t + j * dh) for j in (-2, -1, 0, 1, 2)}
    for seg in SEGMENTS:
        key = f"{seg}_sensor"
        P = {j: pos[j][key][1] for j in pos}
        a_fd = (-P[2] + 16 * P[1] - 30 * P[0] + 16 * P[-1] - P[-2]) / (12 * dh * dh)
        acc_fd = st[key].to_frame(a_fd - G_WORLD)
        acc = st[key].to_frame(st[key].a - G_WORLD)
        out[f"acc_vs_position_mps2_{seg}"] = float(np.max(np.abs(acc - acc_fd)))
        # orientation of the derivative recursion vs plain forward kinematics
        out[f"orientation_recursion_vs_fk_deg_{seg}"] = float(
            np.max(rotation_angle_between(st[key].R, pos[0][key][0])) / DEG)

    fl, va, ro = knee_angles(rec.q_thigh_shank, rec.side)
    out["knee_angles_rad"] = float(max(np.max(np.abs(fl - rec.flexion_deg * DEG)),
                                       np.max(np.abs(va - rec.varus_deg * DEG)),
                                       np.max(np.abs(ro - rec.internal_rotation_deg * DEG))))
    R_ts_chain = np.einsum("nji,njk->nik", pos[0]["thigh"][0], pos[0]["shank"][0])
    R_ts = Rotation.from_quat(rec.q_thigh_shank, scalar_first=True).as_matrix()
    out["knee_rotation_vs_chain_deg"] = float(np.max(rotation_angle_between(R_ts, R_ts_chain)) / DEG)
    for seg in SEGMENTS:
        axis = pos[0][f"{seg}_sensor"][0].transpose(0, 2, 1) @ pos[0][seg][0][:, :, 2:3]
        # the flexion axis (bone Z) in the sensor frame: constant and equal to the recorded one unless the
        # soft tissue moves the sensor on the bone
        a, b = axis[:, :, 0], getattr(rec, f"axis_{seg}_sensor")
        out[f"axis_vs_recorded_deg_{seg}"] = float(np.max(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1),
                                                                     a @ b)) / DEG)

    if np.all(np.isfinite(w)):
        inside = (t >= w[0]) & (t <= w[1])
        for seg in SEGMENTS:
            key = f"{seg}_sensor"
            gyr = st[key].body_rate()[inside]
            acc = st[key].to_frame(st[key].a - G_WORLD)[inside]
            up = st[key].to_frame(np.broadcast_to(-G_WORLD, (t.size, 3)))[inside]
            out[f"standing_gyro_dps_{seg}"] = float(np.max(np.abs(gyr)) / DEG)
            out[f"standing_acc_mps2_{seg}"] = float(np.max(np.abs(acc - up)))
            # convention check of q_sensor_segment: in a vertical standing the measured "up" is the bone's
            # +Y in sensor coordinates, i.e. column 1 of R_sensor_segment (the tilt of a tilted one)
            R_sb = Rotation.from_quat(getattr(rec, f"q_{seg}_sensor_segment"), scalar_first=True).as_matrix()
            u = np.mean(acc, axis=0) / np.linalg.norm(np.mean(acc, axis=0))
            out[f"standing_up_vs_bone_y_deg_{seg}"] = float(
                np.arctan2(np.linalg.norm(np.cross(u, R_sb[:, 1])), u @ R_sb[:, 1]) / DEG)
    if model.soft_meta:
        out["soft_tissue"] = {seg: {k: v[k] for k in ("peak_displacement_mm", "peak_rotation_deg", "rms_rotation_deg")}
                              for seg, v in model.soft_meta.items()}
    return out


# ---------------------------------------------------------------------------------------------------------
# command line


def _summary(rec: records.ValidationRecording, elapsed: float) -> str:
    w = rec.standing_window_s
    stand = f"{w[0]:.1f}-{w[1]:.1f} s" if np.all(np.isfinite(w)) else "none"
    rng = lambda x: f"{np.min(x):6.1f}..{np.max(x):5.1f}"  # noqa: E731
    return (f"{rec.scenario:<34} {rec.noise:<7} seed {rec.seed:<2} {rec.time_s[-1] + 1 / rec.rate_hz:5.1f} s "
            f"{rec.rate_hz:4.0f} Hz  flex {rng(rec.flexion_deg)}  var {rng(rec.varus_deg)}  "
            f"rot {rng(rec.internal_rotation_deg)} deg  standing {stand}  [{elapsed:.2f} s]")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Write the independent simulation family's recordings (.npz).")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 (default 3)")
    ap.add_argument("--noise", default="none,mtw",
                    help="comma-separated noise classes (default none,mtw); a scenario gets only the classes "
                         "it lists (scenarios()[...]['noises'])")
    ap.add_argument("--only", default="", help="comma-separated scenario names (default: all)")
    ap.add_argument("--selfcheck", action="store_true", help="run and print the numerical self-check")
    args = ap.parse_args(argv)

    noises = [x for x in args.noise.split(",") if x]
    bad = [x for x in noises if x not in NOISE_CLASSES]
    if bad:
        print(f"--noise: unknown class {', '.join(bad)}; known: {', '.join(NOISE_CLASSES)}", file=sys.stderr)
        return 2
    names = [x for x in args.only.split(",") if x] or list(_SCENARIOS)
    bad = [x for x in names if x not in _SCENARIOS]
    if bad:
        print(f"--only: unknown scenario {', '.join(bad)}; known: {', '.join(_SCENARIOS)}", file=sys.stderr)
        return 2
    if args.seeds < 1:
        print("--seeds: must be at least 1", file=sys.stderr)
        return 2
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"--out {out}: cannot create the directory ({exc.strerror})", file=sys.stderr)
        return 2
    t_all = time.perf_counter()
    count, worst = 0, {}
    for name in names:
        for noise in (x for x in noises if x in _SCENARIOS[name]["noises"]):
            for seed in range(args.seeds):
                t0 = time.perf_counter()
                rec = generate(name, seed, noise, selfcheck=args.selfcheck and noise == noises[0])
                records.save(rec, out / f"{FAMILY}__{name}__{noise}__{seed}.npz")
                print(_summary(rec, time.perf_counter() - t0), flush=True)
                count += 1
                if "selfcheck" in rec.meta:
                    sc = {k: v for k, v in rec.meta["selfcheck"].items() if isinstance(v, float)}
                    print("    selfcheck: " + json.dumps({k: float(f"{v:.3g}") for k, v in sc.items()}))
                    for k, v in sc.items():
                        worst[k] = max(worst.get(k, 0.0), v)
    print(f"{count} recordings in {out} ({time.perf_counter() - t_all:.1f} s)")
    if worst:
        print("selfcheck, worst over all: " + json.dumps({k: float(f"{v:.3g}") for k, v in worst.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
