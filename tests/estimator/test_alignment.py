"""estimator.alignment and the photo-aligned analysis: sign conventions on both legs, the sensor-frame
construction against known mounts, the simulator's standing pose, and analyze(alignment=…) end to end."""

from __future__ import annotations

import numpy as np
import pytest

from estimator import quaternion as qt
from estimator.alignment import (
    PhotoAlignment,
    SegmentTilts,
    long_axis_sensor,
    long_axis_world,
    photo_segment_frame,
    standing_knee_angles,
    tilts_from_long_axis,
)
from estimator.analysis import analyze
from estimator.angles import knee_rotation
from estimator.calibration import segment_frame_from_long_axis
from estimator.simulate import StandingPose, simulate

D = np.pi / 180


def _rz(a):
    return qt.from_rotvec([0.0, 0.0, a])


def _rx(a):
    return qt.from_rotvec([a, 0.0, 0.0])


@pytest.mark.parametrize("side", ["right", "left"])
def test_tilt_signs_follow_the_anatomy(side):
    lateral = 1.0 if side == "right" else -1.0  # +Z is the subject's right
    # thigh inclined with the knee ahead of the hip: the distal→proximal axis leans backwards
    u = long_axis_world(5 * D, 0.0, side)
    assert u[0] < 0 and u[1] > 0 and u[2] == 0
    # shank with the ankle medial of the knee: the distal→proximal axis leans laterally
    u = long_axis_world(0.0, 5 * D, side)
    assert u[0] == 0 and lateral * u[2] > 0
    # round trip over a grid of standing tilts
    for sag in (-20, -3, 0, 7, 30):
        for fro in (-15, -2, 0, 4, 12):
            got = tilts_from_long_axis(long_axis_world(sag * D, fro * D, side), side)
            assert np.allclose(got, (sag * D, fro * D), atol=1e-12)


@pytest.mark.parametrize("side", ["right", "left"])
def test_standing_knee_angles_are_differences_of_tilts(side):
    # flexion = thigh − shank sagittal tilt, varus = shank − thigh frontal tilt (small angles)
    al = PhotoAlignment(side, SegmentTilts(4 * D, 1 * D), SegmentTilts(-4 * D, 5 * D))
    f, v, r = standing_knee_angles(al)
    assert f / D == pytest.approx(8.0, abs=0.02)
    assert v / D == pytest.approx(4.0, abs=0.02)
    assert abs(r / D) < 0.3  # second order: ≈ tilt products (rad²)
    # a valgus knee with hyperextension reads negative on both
    f, v, _ = standing_knee_angles(PhotoAlignment(side, SegmentTilts(-2 * D, 3 * D), SegmentTilts(1 * D, -2 * D)))
    assert f / D == pytest.approx(-3.0, abs=0.02) and v / D == pytest.approx(-5.0, abs=0.02)


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_photo_segment_frame_recovers_a_known_mount(side, seed):
    """World segment orientations of a standing leg with contracture and varus; sensors mounted at random.
    From gravity in the sensor, the flexion axis in the sensor and the photo tilts, the segment frames in
    the sensor frames are recovered exactly, and with them the standing knee angles."""
    rng = np.random.default_rng(seed)
    s = 1.0 if side == "right" else -1.0
    heading = qt.from_rotvec([0.0, rng.uniform(-np.pi, np.pi), 0.0])  # the IMU world's heading is arbitrary
    q_thigh = qt.multiply(heading, qt.multiply(_rz(3 * D), _rx(s * 2 * D)))
    q_shank = qt.multiply(q_thigh, knee_rotation(9 * D, 5 * D, 0.0, side))
    hinge_world = qt.rotate(q_thigh, np.array([0.0, 0.0, 1.0]))  # the flexion axis is the thigh's Z
    up_world = np.array([0.0, 1.0, 0.0])
    frames = {}
    for name, q_seg in (("thigh", q_thigh), ("shank", q_shank)):
        q_seg_sensor = qt.normalize(rng.standard_normal(4))
        q_world_sensor = qt.multiply(q_seg, q_seg_sensor)
        up_s = qt.rotate(qt.conjugate(q_world_sensor), up_world) * 9.81
        axis_s = qt.rotate(qt.conjugate(q_world_sensor), hinge_world)
        # photos taken looking along the knee's flexion axis see the long axis in the frame (anterior, up,
        # horizontal flexion axis): then the recovery is exact
        u = qt.rotate(q_seg, np.array([0.0, 1.0, 0.0]))
        right = hinge_world - hinge_world[1] * up_world
        right /= np.linalg.norm(right)
        anterior = np.cross(up_world, right)
        tilts = SegmentTilts(*tilts_from_long_axis(np.array([u @ anterior, u @ up_world, u @ right]), side))
        got = photo_segment_frame(axis_s, up_s, tilts, side)
        assert qt.angle_between(got, qt.conjugate(q_seg_sensor)) < 1e-9
        # photos square to the patient's heading instead: the hinge is 0.1° off it here, error ≪ 0.1°
        u_heading = qt.rotate(qt.conjugate(heading), u)
        near = photo_segment_frame(axis_s, up_s, SegmentTilts(*tilts_from_long_axis(u_heading, side)), side)
        assert qt.angle_between(near, qt.conjugate(q_seg_sensor)) < 0.02 * D
        frames[name] = (q_world_sensor, got)
    # the knee rotation rebuilt from sensor orientations and recovered frames is the true one
    q_ts = qt.multiply(qt.conjugate(qt.multiply(*frames["thigh"])), qt.multiply(*frames["shank"]))
    assert qt.angle_between(q_ts, knee_rotation(9 * D, 5 * D, 0.0, side)) < 1e-9


def test_long_axis_needs_a_horizontal_flexion_axis():
    with pytest.raises(ValueError, match="nearly vertical"):
        long_axis_sensor(np.array([0.0, 1.0, 0.05]), np.array([0.0, 9.81, 0.0]), SegmentTilts(0.0, 0.0), "right")
    with pytest.raises(ValueError, match="parallel|along"):
        segment_frame_from_long_axis(np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.01]))


def test_tilts_are_validated():
    with pytest.raises(ValueError, match="beyond"):
        SegmentTilts(60 * D, 0.0)
    with pytest.raises(ValueError, match="finite"):
        SegmentTilts(float("nan"), 0.0)
    with pytest.raises(ValueError, match="side"):
        PhotoAlignment("up", SegmentTilts(0, 0), SegmentTilts(0, 0))


# --------------------------------------------------------------------------------- simulator standing pose

def test_simulator_default_is_unchanged_by_the_standing_option():
    a = simulate("lunge", seed=4, duration_s=12.0, repetitions=1)
    b = simulate("lunge", seed=4, duration_s=12.0, repetitions=1, standing=StandingPose())
    for name in ("thigh_acc", "thigh_gyr", "shank_acc", "shank_gyr"):
        assert np.array_equal(getattr(a.recording, name), getattr(b.recording, name))
    assert np.array_equal(a.truth.flexion_deg, b.truth.flexion_deg)
    assert "standing_pose_deg" not in a.truth.body


@pytest.mark.parametrize("side", ["right", "left"])
def test_simulator_standing_pose(side):
    sim = simulate("squat", side=side, seed=2, duration_s=12.0, repetitions=1,
                   standing=StandingPose(flexion_deg=8.0, varus_deg=4.0, thigh_adduction_deg=2.0))
    tr = sim.truth
    still = tr.time_s < tr.standing_window_s[1]
    assert np.allclose(tr.flexion_deg[still], 8.0) and np.allclose(tr.varus_deg[still], 4.0)
    assert np.allclose(tr.internal_rotation_deg[still], 0.0)
    thigh = np.degrees(tilts_from_long_axis(qt.rotate(tr.q_world_thigh[0], np.array([0.0, 1.0, 0.0])), side))
    shank = np.degrees(tilts_from_long_axis(qt.rotate(tr.q_world_shank[0], np.array([0.0, 1.0, 0.0])), side))
    assert thigh[0] == pytest.approx(4.0, abs=1e-6)           # default inclination: half the flexion
    assert thigh[1] == pytest.approx(2.0, abs=0.01)           # adduction after the inclination (Rz·Rx)
    assert shank[0] == pytest.approx(-4.0, abs=0.05)          # inclination − flexion (first order)
    assert shank[1] == pytest.approx(6.0, abs=0.05)           # adduction + varus
    # still truly still: the standing accelerometer reads gravity only
    assert np.allclose(np.linalg.norm(sim.recording.thigh_acc[still], axis=1), 9.81, atol=0.1)
    assert tr.body["standing_pose_deg"]["flexion"] == pytest.approx(8.0)


def test_simulator_rejects_implausible_standing_pose():
    with pytest.raises(ValueError, match="flexion_deg"):
        simulate("lunge", standing=StandingPose(flexion_deg=80.0))
    with pytest.raises(ValueError, match="StandingPose"):
        simulate("lunge", standing={"flexion_deg": 8})


# --------------------------------------------------------------------------------- analysis with photos

def _true_alignment(truth, sd_deg: float = 0.0) -> PhotoAlignment:
    """The photo tilts a perfect pair of photos would give (the segment axes of the standing pose)."""
    segs = []
    for q in (truth.q_world_thigh[0], truth.q_world_shank[0]):
        sag, fro = tilts_from_long_axis(qt.rotate(q, np.array([0.0, 1.0, 0.0])), truth.side)
        segs.append(SegmentTilts(sag, fro, sd_deg * D, sd_deg * D))
    return PhotoAlignment(truth.side, *segs)


def _rmse(kin, truth, name):
    e = getattr(kin, f"{name}_deg") - getattr(truth, f"{name}_deg")
    return float(np.sqrt(np.mean(e**2)))


@pytest.mark.parametrize("side,task", [("right", "lunge"), ("left", "gait")])
def test_analysis_with_alignment_reports_the_real_standing_angles(side, task):
    sim = simulate(task, side=side, noise="mtw", seed=5, duration_s=20.0, standing=StandingPose(8.0, 4.0))
    tr = sim.truth
    still = (tr.time_s > 0.3) & (tr.time_s < tr.standing_window_s[1] - 0.3)
    plain = analyze(sim.recording, side)
    photo = analyze(sim.recording, side, alignment=_true_alignment(tr, sd_deg=0.3))
    # default calibration: the contracture and the varus read as 0 in standing
    assert abs(np.mean(plain.flexion_deg[still])) < 0.3 and abs(np.mean(plain.varus_deg[still])) < 0.3
    assert plain.quality.calibration == "standing"
    # photo alignment: the truth, within 0.5° (these tilts are exact; photos add their own error)
    assert np.mean(photo.flexion_deg[still]) == pytest.approx(8.0, abs=0.5)
    assert np.mean(photo.varus_deg[still]) == pytest.approx(4.0, abs=0.5)
    assert photo.quality.calibration == "photo"
    assert photo.quality.standing_angles_deg[0] == pytest.approx(8.0, abs=0.5)
    # the motion is the same motion: the smoothed sensor orientations are identical
    assert np.array_equal(plain.q_world_thigh_sensor, photo.q_world_thigh_sensor)
    # dynamic accuracy against the bone angles (which include the standing pose): the estimator's targets
    assert _rmse(photo, tr, "flexion") < 1.0
    assert _rmse(photo, tr, "varus") < 1.5
    assert _rmse(photo, tr, "internal_rotation") < 2.0
    # an uncorrected camera roll (the same on both segments of a photo) changes neither the standing
    # angles nor the dynamic accuracy: no cross-talk from a misaligned flexion axis
    al = _true_alignment(tr)
    rolled = PhotoAlignment(side, *(SegmentTilts(t.sagittal + 3 * D, t.frontal - 3 * D) for t in (al.thigh, al.shank)))
    tilted = analyze(sim.recording, side, alignment=rolled)
    assert np.allclose(tilted.quality.standing_angles_deg, photo.quality.standing_angles_deg, atol=0.1)
    for name in ("flexion", "varus", "internal_rotation"):
        assert abs(_rmse(tilted, tr, name) - _rmse(photo, tr, name)) < 0.1
    # and the photo measurement widens the band of flexion and varus (not rotation)
    assert np.all(photo.flexion_sd_deg > plain.flexion_sd_deg)
    assert np.all(photo.varus_sd_deg > plain.varus_sd_deg)
    assert np.allclose(photo.internal_rotation_sd_deg, plain.internal_rotation_sd_deg, rtol=0.05)


def test_analysis_without_alignment_is_unchanged_and_other_leg_is_refused():
    sim = simulate("lunge", side="right", noise="mtw", seed=6, duration_s=15.0)
    a = analyze(sim.recording, "right")
    b = analyze(sim.recording, "right", alignment=None)
    assert np.array_equal(a.flexion_deg, b.flexion_deg) and np.array_equal(a.varus_sd_deg, b.varus_sd_deg)
    # without a standing pose in the truth, a perfect alignment changes the angles by almost nothing
    c = analyze(sim.recording, "right", alignment=_true_alignment(sim.truth))
    assert np.max(np.abs(c.flexion_deg - a.flexion_deg)) < 0.3
    with pytest.raises(ValueError, match="left leg"):
        analyze(sim.recording, "right", alignment=PhotoAlignment("left", SegmentTilts(0, 0), SegmentTilts(0, 0)))
