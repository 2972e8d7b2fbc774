"""The simulator must be physically exact: benchmarks of ~1° accuracy rest on it."""

import dataclasses

import numpy as np
import pytest

from estimator import quaternion as qt
from estimator.angles import knee_angles
from estimator.recording import GRAVITY, check_plausible
from estimator.simulate import MOUNTS, NOISE_MODELS, NOISE_SPECS, TASKS, simulate

UP = np.array([0.0, 1.0, 0.0])
G = np.array([0.0, -GRAVITY, 0.0])


@pytest.fixture(scope="module")
def lunge():
    return simulate("lunge", noise="none", seed=3)


@pytest.fixture(scope="module")
def gait():
    # 240 Hz: the swing-phase secondary rotations are fast enough that the test's own 120 Hz integrator
    # and 5-point ω̇ would dominate the errors (at 480 Hz the knee-centre check agrees to 0.003 m/s²)
    return simulate("gait", noise="none", seed=4, rate_hz=240.0)


@pytest.fixture(scope="module")
def gait_soft():
    return simulate("gait", noise="none", seed=5, soft_tissue=True, side="left", duration_s=15.0, rate_hz=240.0)


@pytest.fixture(scope="module")
def lunge_soft():
    return simulate("lunge", noise="none", seed=6, soft_tissue=True, mount="random")


def _strapdown(q0, gyr, dt):
    """q_{k+1} = q_k ⊗ exp(ω̄ dt), ω̄ the mean of samples k and k+1 (sensor frame)."""
    steps = qt.from_rotvec(0.5 * (gyr[1:] + gyr[:-1]) * dt)
    out = np.empty((gyr.shape[0], 4))
    out[0] = q0
    for k in range(steps.shape[0]):
        out[k + 1] = qt.multiply(out[k], steps[k])
    return out


def _ddt(x, dt):
    """5-point first derivative along axis 0 (edges: 2nd order)."""
    d = np.gradient(x, dt, axis=0)
    d[2:-2] = (x[:-4] - 8 * x[1:-3] + 8 * x[3:-1] - x[4:]) / (12 * dt)
    return d


@pytest.mark.parametrize("name", ["lunge", "gait", "gait_soft", "lunge_soft"])
def test_gyro_integrates_to_true_sensor_orientation(name, request):
    sim = request.getfixturevalue(name)
    rec, tr = sim.recording, sim.truth
    dt = 1.0 / rec.rate_hz
    for seg in ("thigh", "shank"):
        q_true = getattr(tr, f"q_world_{seg}_sensor")
        q_int = _strapdown(q_true[0], getattr(rec, f"{seg}_gyr"), dt)
        err = np.degrees(qt.angle_between(q_int, q_true))
        assert err.max() < 0.5, (name, seg, err.max())
    # and the motion is non-trivial (the test could fail)
    moved = [qt.angle_between(q[0], q).max() for q in (tr.q_world_thigh_sensor, tr.q_world_shank_sensor)]
    assert np.degrees(max(moved)) > 40


def test_wrong_gyro_frame_would_fail(gait):
    # sanity of the check above: world-frame angular velocity integrated as body rates drifts far away
    rec, tr = gait.recording, gait.truth
    q = tr.q_world_shank_sensor
    gyr_world = qt.rotate(q, rec.shank_gyr)
    q_int = _strapdown(q[0], gyr_world, 1.0 / rec.rate_hz)
    assert np.degrees(qt.angle_between(q_int, q).max()) > 5


@pytest.mark.parametrize("name", ["lunge", "gait", "gait_soft"])
def test_accelerometer_at_rest_is_gravity(name, request):
    sim = request.getfixturevalue(name)
    rec, tr = sim.recording, sim.truth
    t0, t1 = tr.standing_window_s
    assert t0 == 0.0 and t1 >= 2.5
    idx = (rec.time_s >= t0) & (rec.time_s <= t1)
    for seg in ("thigh", "shank"):
        acc = getattr(rec, f"{seg}_acc")[idx]
        assert np.allclose(np.linalg.norm(acc, axis=1), GRAVITY, atol=1e-6)
        up_sensor = qt.rotate(qt.conjugate(getattr(tr, f"q_world_{seg}_sensor")[idx]), UP)
        assert np.allclose(acc / GRAVITY, up_sensor, atol=1e-6)
        assert np.abs(getattr(rec, f"{seg}_gyr")[idx]).max() < 1e-9
    # standing pose: the segment frames are the world frame, knee angles exactly 0
    assert np.allclose(qt.angle_between(tr.q_world_thigh[idx], qt.IDENTITY), 0, atol=1e-7)
    assert np.allclose(qt.angle_between(tr.q_world_shank[idx], qt.IDENTITY), 0, atol=1e-7)
    assert np.all(tr.flexion_deg[idx] == 0) and np.all(tr.varus_deg[idx] == 0)


def _joint_centre_acc(rec, tr, seg):
    """a_j = R_ws (f + ω×(ω×r) + ω̇×r) + g: acceleration of the knee centre seen from one sensor (world)."""
    dt = 1.0 / rec.rate_hz
    f, w = getattr(rec, f"{seg}_acc"), getattr(rec, f"{seg}_gyr")
    r = getattr(tr, f"joint_center_{seg}_sensor")
    wd = _ddt(w, dt)
    a_sensor = f + np.cross(w, np.cross(w, r)) + np.cross(wd, r)
    return qt.rotate(getattr(tr, f"q_world_{seg}_sensor"), a_sensor) + G


@pytest.mark.parametrize("name", ["lunge", "gait"])
def test_lever_arm_physics_knee_centre_is_shared(name, request):
    sim = request.getfixturevalue(name)
    rec, tr = sim.recording, sim.truth
    a_thigh = _joint_centre_acc(rec, tr, "thigh")[3:-3]
    a_shank = _joint_centre_acc(rec, tr, "shank")[3:-3]
    diff = np.linalg.norm(a_thigh - a_shank, axis=1)
    assert diff.max() < 0.05, diff.max()
    assert np.sqrt(np.mean(diff ** 2)) < 0.005
    # non-trivial: the sensors' own accelerations differ by much more than that
    f_t = qt.rotate(tr.q_world_thigh_sensor, rec.thigh_acc)
    f_s = qt.rotate(tr.q_world_shank_sensor, rec.shank_acc)
    assert np.linalg.norm(f_t - f_s, axis=1).max() > 3.0


def test_lever_arm_with_wrong_centre_fails(gait):
    rec, tr = gait.recording, gait.truth
    wrong = dataclasses.replace(tr, joint_center_shank_sensor=tr.joint_center_shank_sensor + [0.0, 0.03, 0.0])
    diff = np.linalg.norm(_joint_centre_acc(rec, tr, "thigh") - _joint_centre_acc(rec, wrong, "shank"), axis=1)
    assert diff.max() > 0.2


def test_walking_acceleration_integrates_to_progression(gait):
    # the forward progression is common to both sensors (invisible to the lever-arm check): integrate it
    rec, tr = gait.recording, gait.truth
    dt = 1.0 / rec.rate_hz
    a = qt.rotate(tr.q_world_thigh_sensor, rec.thigh_acc) + G
    v = np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (a[1:] + a[:-1]) * dt, axis=0)])
    p = np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)])
    assert np.linalg.norm(v[-1]) < 0.02                     # starts and ends at rest
    walk_s = rec.duration_s - tr.standing_window_s[1] - 1.5  # minus the final standing
    speed = tr.body["speed_m_s"]
    assert 0.8 * speed * (walk_s - 1.5) < p[-1, 0] < 1.05 * speed * walk_s
    assert abs(p[-1, 1]) < 0.01 and abs(p[-1, 2]) < 0.05


@pytest.mark.parametrize("name", ["lunge", "gait", "gait_soft", "lunge_soft"])
def test_truth_angles_and_joint_axes(name, request):
    tr = request.getfixturevalue(name).truth
    q_ts = qt.relative(tr.q_world_thigh, tr.q_world_shank)
    f, v, r = (np.degrees(a) for a in knee_angles(q_ts, tr.side))
    assert np.allclose(f, tr.flexion_deg, atol=1e-9)
    assert np.allclose(v, tr.varus_deg, atol=1e-9)
    assert np.allclose(r, tr.internal_rotation_deg, atol=1e-9)
    for seg in ("thigh", "shank"):
        q_seg = getattr(tr, f"q_world_{seg}")
        q_nom = qt.multiply(q_seg, getattr(tr, f"q_{seg}_sensor_nominal"))
        axis_world = qt.rotate(q_nom, getattr(tr, f"joint_axis_{seg}_sensor"))
        assert np.allclose(axis_world, qt.rotate(q_seg, [0.0, 0.0, 1.0]), atol=1e-12)
        # the knee centre from the sensor (nominal) is the segment-frame origin: the same point for both
        assert np.isclose(np.linalg.norm(getattr(tr, f"joint_axis_{seg}_sensor")), 1.0)
        if not tr.soft_tissue:
            assert np.allclose(qt.angle_between(q_nom, getattr(tr, f"q_world_{seg}_sensor")), 0, atol=1e-7)
        else:  # wobble: a few degrees at most, bone angles untouched
            wob = np.degrees(qt.angle_between(q_nom, getattr(tr, f"q_world_{seg}_sensor")))
            assert 0.3 < wob.max() < 4.0
    # secondary motion is a few degrees, not a pure function of flexion, and zero in extension
    assert 1.0 < np.abs(tr.internal_rotation_deg).max() < 15.0
    assert np.abs(tr.varus_deg).max() < 8.0
    straight = tr.flexion_deg < 0.5
    assert np.abs(tr.internal_rotation_deg[straight]).max() < 0.1


def test_secondary_motion_is_not_a_function_of_flexion(gait):
    tr = gait.truth
    # at the same flexion (±0.5°) the internal rotation varies (hysteresis + modulation)
    sel = np.abs(tr.flexion_deg - 30.0) < 0.5
    assert sel.sum() > 20
    assert np.ptp(tr.internal_rotation_deg[sel]) > 0.5


def test_lunge_repetitions_and_ranges(lunge):
    tr, rec = lunge.truth, lunge.recording
    assert len(tr.repetitions_s) == 5 and tr.aborted_s == ()
    assert 25.0 <= rec.duration_s <= 36.0
    for a, b in tr.repetitions_s:
        assert 2.8 <= b - a <= 4.5
        sel = (tr.time_s >= a) & (tr.time_s <= b)
        assert 80.0 <= tr.flexion_deg[sel].max() <= 110.0
    gaps = [b[0] - a[1] for a, b in zip(tr.repetitions_s[:-1], tr.repetitions_s[1:], strict=True)]
    assert min(gaps) >= 0.9 and max(gaps) <= 2.1
    assert tr.repetitions_s[0][0] >= tr.standing_window_s[1]
    # between repetitions the subject stands still with a straight knee
    mid = 0.5 * (tr.repetitions_s[0][1] + tr.repetitions_s[1][0])
    k = np.argmin(np.abs(tr.time_s - mid))
    assert tr.flexion_deg[k] == 0.0 and np.abs(rec.shank_gyr[k]).max() < 1e-9
    # thigh inclination 65-85° at the bottom, the shank tilts forward (knee ahead of the ankle)
    k = np.argmax(tr.flexion_deg)
    thigh_y = qt.rotate(tr.q_world_thigh[k], UP)
    shank_y = qt.rotate(tr.q_world_shank[k], UP)
    assert 60.0 < np.degrees(np.arctan2(-thigh_y[0], thigh_y[1])) < 88.0
    assert 3.0 < np.degrees(np.arctan2(shank_y[0], shank_y[1])) < 35.0


def test_squat_and_aborted_repetition():
    sim = simulate("squat", noise="none", seed=2, aborted_repetition=True)
    tr = sim.truth
    assert len(tr.repetitions_s) == 4 and len(tr.aborted_s) == 1
    peaks = [tr.flexion_deg[(tr.time_s >= a) & (tr.time_s <= b)].max() for a, b in tr.repetitions_s]
    assert all(88.0 <= p <= 112.0 for p in peaks)
    a, b = tr.aborted_s[0]
    aborted_peak = tr.flexion_deg[(tr.time_s >= a) & (tr.time_s <= b)].max()
    assert 0.25 <= aborted_peak / np.mean(peaks) <= 0.45
    # aborted repetition lies between completed ones
    assert tr.repetitions_s[0][1] < a < b < tr.repetitions_s[-1][0]
    k = np.argmax(tr.flexion_deg)
    shank_y = qt.rotate(tr.q_world_shank[k], UP)
    assert 20.0 < np.degrees(np.arctan2(shank_y[0], shank_y[1])) < 40.0


def test_gait_heel_strikes_and_curve(gait):
    tr = gait.truth
    hs = np.array(tr.heel_strikes_s)
    assert len(hs) >= 20
    stride = np.diff(hs)
    assert 0.95 < np.median(stride) < 1.25 and stride.max() < 1.4
    assert np.std(stride) > 0.005  # stride-to-stride variability
    strides = [(a, b) for a, b in zip(hs[5:-6], hs[6:-5], strict=True)]
    peaks, at_hs = [], []
    for a, b in strides:
        sel = (tr.time_s >= a) & (tr.time_s < b)
        f = tr.flexion_deg[sel]
        phase = (tr.time_s[sel] - a) / (b - a)
        peaks.append(f.max())
        assert 0.65 < phase[np.argmax(f)] < 0.8        # swing peak ≈ 72 %
        early = phase < 0.3
        assert 12.0 < f[early].max() < 25.0             # loading peak ≈ 15–20°
        at_hs.append(f[0])
    assert 50.0 < np.mean(peaks) < 70.0
    assert 2.0 < np.mean(at_hs) < 9.0
    assert tr.flexion_deg.min() >= 0.0


def test_gait_turns_heading_and_long_walk_structure():
    sim = simulate("gait_turns", noise="none", seed=1)
    tr = sim.truth
    x = qt.rotate(tr.q_world_thigh, [1.0, 0.0, 0.0])
    heading = np.unwrap(np.arctan2(-x[:, 2], x[:, 0]))
    assert np.degrees(np.ptp(heading)) >= 180.0
    assert 55.0 <= sim.recording.duration_s <= 65.0
    check_plausible(sim.recording)

    walk = simulate("long_walk", noise="mtw", seed=2, rate_hz=60.0)
    rec, tr = walk.recording, walk.truth
    assert abs(rec.duration_s - 600.0) < 1e-6
    assert len(tr.heel_strikes_s) > 250
    gaps = np.diff(tr.heel_strikes_s)
    assert gaps.max() > 4.0  # standing pauses between bouts
    moving = np.abs(np.diff(tr.flexion_deg)) > 0
    assert 0.6 < moving.mean() < 0.98
    check_plausible(rec)


def test_bench_thigh_is_still():
    sim = simulate("bench", noise="mtw", seed=7)
    rec, tr = sim.recording, sim.truth
    assert len(tr.repetitions_s) == 10 and 35.0 <= rec.duration_s <= 46.0
    err = tr.sensor_errors["thigh"]
    residual = rec.thigh_gyr - err["gyr_bias_t"]
    assert np.abs(residual).max() < 6 * err["gyr_noise_std"] + 1e-3  # only noise (+ scale·0)
    assert np.ptp(qt.angle_between(tr.q_world_thigh, qt.IDENTITY)) == 0.0
    assert np.abs(rec.shank_gyr).max() > 1.0
    peaks = [tr.flexion_deg[(tr.time_s >= a) & (tr.time_s <= b)].max() for a, b in tr.repetitions_s]
    assert all(80.0 <= p <= 100.0 for p in peaks)


def test_left_leg_lateral_mount():
    sim = simulate("lunge", side="left", noise="none", seed=1, repetitions=2)
    tr = sim.truth
    assert tr.side == "left" and tr.flexion_deg.max() > 80.0
    for seg in ("thigh", "shank"):
        # sensor z = outward lateral normal: −Z (to the left) for a left leg
        z_seg = qt.rotate(getattr(tr, f"q_{seg}_sensor_nominal"), [0.0, 0.0, 1.0])
        assert np.degrees(np.arccos(-z_seg[2])) < 15.0
        # the sensor sits on the lateral (left, −Z) side
        r_seg = -qt.rotate(getattr(tr, f"q_{seg}_sensor_nominal"), getattr(tr, f"joint_center_{seg}_sensor"))
        assert r_seg[2] < -0.03
    right = simulate("lunge", side="right", noise="none", seed=1, repetitions=2).truth
    assert np.allclose(right.flexion_deg, tr.flexion_deg)  # same motion, mirrored leg


def test_random_mount_is_far_from_lateral():
    far = 0
    for seed in range(6):
        q = simulate("bench", mount="random", noise="none", seed=seed, repetitions=1).truth.q_thigh_sensor_nominal
        z_seg = qt.rotate(q, [0.0, 0.0, 1.0])
        far += np.degrees(np.arccos(np.clip(z_seg[2], -1, 1))) > 25.0
    assert far >= 4


def test_seed_reproducibility():
    a = simulate("gait", seed=11, duration_s=12.0)
    b = simulate("gait", seed=11, duration_s=12.0)
    c = simulate("gait", seed=12, duration_s=12.0)
    assert np.array_equal(a.recording.shank_gyr, b.recording.shank_gyr)
    assert np.array_equal(a.truth.flexion_deg, b.truth.flexion_deg)
    assert not np.allclose(a.recording.shank_gyr, c.recording.shank_gyr)
    # the mount draw is shared across tasks for one seed
    d = simulate("squat", seed=11, repetitions=1)
    assert np.array_equal(a.truth.q_shank_sensor_nominal, d.truth.q_shank_sensor_nominal)


@pytest.mark.parametrize("noise", ["mtw", "lowcost"])
def test_noise_models(noise):
    rate = 200.0
    clean = simulate("squat", noise="none", seed=9, rate_hz=rate, repetitions=1)
    sim = simulate("squat", noise=noise, seed=9, rate_hz=rate, repetitions=1)
    spec = NOISE_SPECS[noise]
    rec, tr = sim.recording, sim.truth
    idx = rec.time_s <= tr.standing_window_s[1]
    err = tr.sensor_errors
    d2r = np.pi / 180
    gyr_biases, acc_biases, scales = [], [], []
    for seg in ("thigh", "shank"):
        e = err[seg]
        assert np.isclose(e["gyr_noise_std"], spec["gyr_density_dps"] * d2r * np.sqrt(rate))
        assert np.isclose(e["acc_noise_std"], spec["acc_density"] * np.sqrt(rate))
        gyr = getattr(rec, f"{seg}_gyr")[idx]
        acc_resid = getattr(rec, f"{seg}_acc")[idx] - (1 + e["acc_scale"]) * getattr(clean.recording, f"{seg}_acc")[idx]
        # standing: gyro = bias + white noise (std = density·√rate)
        std = np.std(gyr - e["gyr_bias_t"][idx], axis=0)
        assert np.allclose(std, e["gyr_noise_std"], rtol=0.15)
        assert np.allclose(np.mean(gyr, axis=0), e["gyr_bias"], atol=4 * e["gyr_noise_std"] / np.sqrt(idx.sum())
                           + 5 * spec["gyr_walk_dps"] * d2r * np.sqrt(3.0))
        assert np.allclose(np.std(acc_resid, axis=0), e["acc_noise_std"], rtol=0.15)
        assert np.allclose(np.mean(acc_resid, axis=0), e["acc_bias"], atol=4 * e["acc_noise_std"] / np.sqrt(idx.sum()))
        gyr_biases.append(e["gyr_bias"])
        acc_biases.append(e["acc_bias"])
        scales.append(e["gyr_scale"])
    # realised constant errors have the specified spread (6 draws each: loose bounds)
    assert 0.2 < np.std(np.concatenate(gyr_biases)) / (spec["gyr_bias_dps"] * d2r) < 2.5
    assert 0.2 < np.std(np.concatenate(acc_biases)) / spec["acc_bias"] < 2.5
    assert 0.2 < np.std(np.concatenate(scales)) / spec["gyr_scale"] < 2.5
    assert clean.truth.sensor_errors == {}
    # the truth does not depend on the noise model
    assert np.array_equal(clean.truth.flexion_deg, tr.flexion_deg)


def test_rate_and_recording_contract():
    sim = simulate("squat", noise="mtw", seed=0, rate_hz=100.0, repetitions=2)
    rec = sim.recording
    assert rec.source == "simulated squat"
    assert np.isclose(rec.rate_hz, 100.0)
    assert np.array_equal(rec.time_s, sim.truth.time_s)
    assert rec.time_s[0] == 0.0
    check_plausible(rec)


def test_duration_override():
    sim = simulate("lunge", noise="none", duration_s=60.0)
    assert abs(sim.recording.duration_s - 60.0) < 1e-9
    assert len(sim.truth.repetitions_s) >= 10
    g = simulate("gait", noise="none", duration_s=12.0)
    assert abs(g.recording.duration_s - 12.0) < 1e-9


@pytest.mark.parametrize("kwargs", [
    dict(task="jog"), dict(task="gait", side="both"), dict(task="gait", noise="bad"),
    dict(task="gait", mount="top"), dict(task="gait", rate_hz=39.0), dict(task="gait", rate_hz=1001.0),
    dict(task="gait", rate_hz=float("nan")), dict(task="gait", seed=-1), dict(task="gait", seed=1.5),
    dict(task="gait", repetitions=3), dict(task="gait", aborted_repetition=True),
    dict(task="lunge", repetitions=0), dict(task="lunge", duration_s=3.0), dict(task="gait", duration_s="30"),
    dict(task="lunge", repetitions=10, duration_s=20.0),
])
def test_bad_arguments_raise(kwargs):
    task = kwargs.pop("task")
    with pytest.raises(ValueError):
        simulate(task, **kwargs)


def test_constants():
    assert TASKS == ("lunge", "squat", "gait", "gait_turns", "bench", "long_walk")
    assert NOISE_MODELS == ("none", "mtw", "lowcost")
    assert MOUNTS == ("lateral", "random")
