"""Xsens DOT CSV: the real pairs (sensor-fusion and rate-quantities modes), the reconstruction of specific force
and angular rate from a synthetic DOT file with a known rotation, pairing on the synchronised clock, holes, bad
input."""

from __future__ import annotations

import numpy as np
import pytest
from xsens_helpers import SHANK_DOT, SHANK_DOT_RATE, THIGH_DOT, THIGH_DOT_RATE

from backend.formats.errors import FormatError
from backend.formats.xsens_dot import read_xsens_dot, read_xsens_dot_pair

G = 9.81
PERIOD_US = 16667
DT = PERIOD_US * 1e-6


# --- an independent little rotation toolkit (plain matrices, not estimator.quaternion) ---------------

def q_matrix(q):
    """R with v_L = R v_S for a scalar-first unit quaternion (Hamilton)."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def q_mul(p, q):
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array([pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw])


def q_exp(v):
    a = np.linalg.norm(v)
    if a < 1e-15:
        return np.array([1.0, *(0.5 * v)])
    return np.array([np.cos(a / 2), *(np.sin(a / 2) * v / a)])


def orientations(n, q0, omega_of_t, substeps=50):
    """q_L_S at t_i = i·DT for a sensor-frame angular rate ω(t): q̇ = ½ q ⊗ (0, ω)."""
    qs = [np.asarray(q0, float) / np.linalg.norm(q0)]
    h = DT / substeps
    t = 0.0
    for _ in range(n - 1):
        q = qs[-1]
        for _ in range(substeps):
            q = q_mul(q, q_exp(omega_of_t(t + h / 2) * h))
            t += h
        qs.append(q / np.linalg.norm(q))
    return np.array(qs)


def dot_csv(q, free_acc, *, tag="syn", stf0=3_000_000_000, pc0=1, drop=(), sync="Synced", rate="60Hz"):
    """The text of a DOT export as the app writes it (header block, 6 decimals, CRLF-free)."""
    head = ["sep=,", f"DeviceTag:,{tag}", "FirmwareVersion:,2.0.0", "AppVersion:,2021.0", f"SyncStatus:,{sync}",
            f"OutputRate:,{rate}", "FilterProfile:,General",
            "Measurement Mode:,Sensor fusion Mode - Extended(Quaternion)",
            "StartTime: ,2021-08-20_20:21:13_829 GMT+8", "\u00a9 Xsens Technologies B. V. 2005-2021", "",
            "PacketCounter,SampleTimeFine,Quat_W,Quat_X,Quat_Y,Quat_Z,FreeAcc_X,FreeAcc_Y,FreeAcc_Z,Status"]
    rows = []
    for i in range(len(q)):
        if i in drop:
            continue
        stf = (stf0 + i * PERIOD_US) % (1 << 32)
        vals = ",".join(f"{v:.6f}" for v in (*q[i], *free_acc[i]))
        rows.append(f"{pc0 + i},{stf},{vals},0")
    return "\n".join(head + rows) + "\n"


def synthetic(n, q0, omega_of_t, f_s_of_t):
    """Quaternions and the free acceleration a DOT would write for a known motion."""
    q = orientations(n, q0, omega_of_t)
    f_s = np.array([f_s_of_t(i * DT, q[i]) for i in range(n)])
    free = np.array([q_matrix(q[i]) @ f_s[i] - [0, 0, G] for i in range(n)])
    return q, f_s, free


def at_rest_force(t, q):
    return q_matrix(q).T @ [0, 0, G]                    # gravity only: the sensor does not accelerate


OMEGA = np.array([0.8, -0.5, 1.2])                       # rad/s, sensor frame
Q0_THIGH = np.array([0.41, -0.43, -0.56, -0.57])
Q0_SHANK = np.array([0.48, -0.71, -0.22, -0.47])


def _pair_files(tmp_path, q_t, free_t, q_s, free_s, **kw):
    t = tmp_path / "thigh.csv"
    s = tmp_path / "shank.csv"
    t.write_text(dot_csv(q_t, free_t, tag="tt", **kw.get("thigh", {})), encoding="utf-8")
    s.write_text(dot_csv(q_s, free_s, tag="ss", **kw.get("shank", {})), encoding="utf-8")
    return t, s


def test_constant_rate_and_specific_force_come_back(tmp_path):
    n = 480                                                # 8 s at 60 Hz
    q_t, f_t, free_t = synthetic(n, Q0_THIGH, lambda t: OMEGA, at_rest_force)
    # the shank also translates: a known specific force that is not gravity alone
    q_s, f_s, free_s = synthetic(n, Q0_SHANK, lambda t: -0.5 * OMEGA,
                                 lambda t, q: at_rest_force(t, q) + [1.5 * np.sin(3 * t), 0.4, -0.8 * np.cos(2 * t)])
    t, s = _pair_files(tmp_path, q_t, free_t, q_s, free_s)
    r = read_xsens_dot_pair(thigh=t, shank=s)
    assert r.n_samples == n and r.warnings == ()
    assert r.rate_hz == pytest.approx(1 / DT)
    # 6 written decimals of q limit the gyro to ~1e-4 rad/s, the force to ~1e-5 m/s²
    np.testing.assert_allclose(r.thigh_gyr, np.tile(OMEGA, (n, 1)), rtol=0, atol=5e-4)
    np.testing.assert_allclose(r.shank_gyr, np.tile(-0.5 * OMEGA, (n, 1)), rtol=0, atol=5e-4)
    np.testing.assert_allclose(r.thigh_acc, f_t, rtol=0, atol=1e-4)
    np.testing.assert_allclose(r.shank_acc, f_s, rtol=0, atol=1e-4)
    # the rate is in the sensor frame, not the earth frame: R(q)·ω differs from ω here
    assert np.abs(q_matrix(q_t[100]) @ OMEGA - OMEGA).max() > 0.3


def test_varying_rate_comes_back_to_second_order(tmp_path):
    n = 480

    def omega(t):
        return np.array([2.0 * np.sin(2 * np.pi * 0.7 * t), 1.5 * np.cos(2 * np.pi * 0.5 * t), 0.5])

    q_t, f_t, free_t = synthetic(n, Q0_THIGH, omega, at_rest_force)
    q_s, f_s, free_s = synthetic(n, Q0_SHANK, lambda t: -omega(t), at_rest_force)
    t, s = _pair_files(tmp_path, q_t, free_t, q_s, free_s)
    r = read_xsens_dot_pair(thigh=t, shank=s)
    truth = np.array([omega(i * DT) for i in range(n)])
    err = np.abs(r.thigh_gyr - truth)
    assert err[1:-1].max() < 5e-3                       # central differences, O(Δt²)
    assert err[[0, -1]].max() < 0.1                      # one-sided at the ends, O(Δt)
    np.testing.assert_allclose(r.shank_gyr[1:-1], -truth[1:-1], rtol=0, atol=1e-2)


def test_holes_are_slerped_and_long_ones_refused(tmp_path):
    n = 480
    q_t, f_t, free_t = synthetic(n, Q0_THIGH, lambda t: OMEGA, at_rest_force)
    q_s, f_s, free_s = synthetic(n, Q0_SHANK, lambda t: -OMEGA, at_rest_force)
    t, s = _pair_files(tmp_path, q_t, free_t, q_s, free_s, thigh={"drop": {100, 101, 102, 300}})
    r = read_xsens_dot_pair(thigh=t, shank=s)
    assert r.n_samples == n
    w = [x for x in r.warnings if x.text.startswith("Thigh")]
    assert w and w[0].text.startswith(f"Thigh sensor ({t.name}): 4 of {n} samples (0.8 %) were missing"), r.warnings
    assert "longest gap is 3 samples (50 ms)" in w[0].text and "packets 101–103, 301" in w[0].text, r.warnings
    assert w[0].code == "input_samples_filled"
    # slerp across the hole keeps a constant rate constant
    np.testing.assert_allclose(r.thigh_gyr, np.tile(OMEGA, (n, 1)), rtol=0, atol=5e-4)
    np.testing.assert_allclose(r.thigh_acc, f_t, rtol=0, atol=1e-3)
    t, s = _pair_files(tmp_path, q_t, free_t, q_s, free_s, shank={"drop": set(range(200, 207))})
    with pytest.raises(FormatError) as e:
        read_xsens_dot_pair(thigh=t, shank=s)
    assert "packets 201–207 are missing" in str(e.value) and "117 ms" in str(e.value)
    assert e.value.file == str(s)


def test_pairing_uses_the_synchronised_clock_and_the_32_bit_wrap(tmp_path):
    n = 480
    q_t, f_t, free_t = synthetic(n, Q0_THIGH, lambda t: OMEGA, at_rest_force)
    q_s, f_s, free_s = synthetic(n, Q0_SHANK, lambda t: -OMEGA, at_rest_force)
    # the shank's counter starts at 500 and its clock 10 samples earlier; the clock wraps at 2^32 inside
    stf0 = (1 << 32) - 200 * PERIOD_US
    t, s = _pair_files(tmp_path, q_t, free_t, q_s[:], free_s, thigh={"stf0": stf0},
                       shank={"stf0": stf0 - 10 * PERIOD_US, "pc0": 500})
    r = read_xsens_dot_pair(thigh=t, shank=s)
    assert r.n_samples == n - 10
    np.testing.assert_allclose(r.thigh_acc, f_t[: n - 10], atol=1e-4)
    np.testing.assert_allclose(r.shank_acc, f_s[10:], atol=1e-4)


def test_real_pair_at_rest_and_aligned_by_sample_time_fine():
    thigh, shank = read_xsens_dot(THIGH_DOT), read_xsens_dot(SHANK_DOT)
    assert (thigh.device_id, shank.device_id) == ("zdt", "zxt")
    assert thigh.n == 195 and shank.n == 381
    assert thigh.rate_hz == pytest.approx(1e6 / 16667)
    r = read_xsens_dot_pair([THIGH_DOT, SHANK_DOT], thigh_id="zdt", shank_id="ZXT")
    # common part: the thigh's packets 1–352, the shank's 2–353 (the same SampleTimeFine)
    assert r.n_samples == 352
    # issue 14.7: 157 of the thigh's 352 samples are filled: the loud warning, with the share and longest gap
    filled = [w for w in r.warnings if "filled in" in w.text]
    assert [w.code for w in filled] == ["input_mostly_filled"], r.warnings
    assert filled[0].text.startswith(f"Thigh sensor ({THIGH_DOT.name}): 157 of 352 samples (45 %) were missing")
    assert "the longest gap is 4 samples (67 ms)" in filled[0].text, filled
    rest = slice(0, 18)                                    # the first 0.3 s: standing still
    for acc, gyr in ((r.thigh_acc, r.thigh_gyr), (r.shank_acc, r.shank_gyr)):
        assert np.abs(np.linalg.norm(acc[rest], axis=1) - G).max() < 0.15
        assert np.linalg.norm(gyr[rest], axis=1).max() < 0.05
    # sample 0 of the shank is its second row (line 14), reconstructed with plain matrices
    row = SHANK_DOT.read_text(encoding="utf-8").split("\n")[13].split(",")
    assert row[0] == "2" and row[1] == THIGH_DOT.read_text(encoding="utf-8").split("\n")[12].split(",")[1]
    q = np.array([float(v) for v in row[2:6]])
    fa = np.array([float(v) for v in row[6:9]])
    np.testing.assert_allclose(r.shank_acc[0], q_matrix(q / np.linalg.norm(q)).T @ (fa + [0, 0, G]), atol=1e-9)
    # and the knee bends: the shank turns faster than 1 rad/s at some point
    assert np.linalg.norm(r.shank_gyr, axis=1).max() > 1.0


@pytest.mark.parametrize("edit, words", [
    (lambda s: s.replace("SyncStatus:,Synced", "SyncStatus:,Unsynced"), "were not synchronised"),
    (lambda s: s.replace("FreeAcc_X,FreeAcc_Y,FreeAcc_Z", "Acc_X,Acc_Y,Acc_Z"),
     "missing columns FreeAcc_X, FreeAcc_Y, FreeAcc_Z"),
    (lambda s: s[: s.index("PacketCounter,")], "ends before the column header"),
    # a short last row with a line end after it was written like that: refused (one cut off by the end of the
    # file is left out with a warning: test_truncated.py)
    (lambda s: s + "\n2,3343444552,0.4\n", r"row has 3 fields, the column header \(line \d+\) has 10"),
    (lambda s: s.replace(",0.411830,", ",0.911830,"), "not a unit quaternion"),
    (lambda s: "hello,world\n1,2\n", "not an Xsens DOT CSV export"),
    (lambda s: s.replace("OutputRate:,60Hz", "OutputRate:,120Hz"), "OutputRate 120Hz"),
])
def test_bad_dot_files(tmp_path, edit, words):
    p = tmp_path / "bad.csv"
    p.write_text(edit(THIGH_DOT.read_text(encoding="utf-8")), encoding="utf-8")
    with pytest.raises(FormatError, match=words) as e:
        read_xsens_dot(p)
    assert e.value.file == str(p)


def test_same_dot_twice_and_non_overlapping(tmp_path):
    with pytest.raises(FormatError, match="same file"):
        read_xsens_dot_pair(thigh=THIGH_DOT, shank=THIGH_DOT)
    copy = tmp_path / "copy.csv"
    copy.write_bytes(THIGH_DOT.read_bytes())
    with pytest.raises(FormatError, match=r"same sensor \(device zdt\)"):
        read_xsens_dot_pair(thigh=THIGH_DOT, shank=copy)
    n = 480
    q, _, free = synthetic(n, Q0_THIGH, lambda t: OMEGA, at_rest_force)
    t, s = _pair_files(tmp_path, q, free, q, free, shank={"stf0": 3_000_000_000 + 600 * PERIOD_US})
    with pytest.raises(FormatError, match="do not overlap"):
        read_xsens_dot_pair(thigh=t, shank=s)


def _rows(path):
    """Data rows of a DOT CSV as lists of fields (after the PacketCounter header)."""
    lines = path.read_text(encoding="utf-8-sig").split("\n")
    h = next(i for i, ln in enumerate(lines) if ln.startswith("PacketCounter,"))
    return [ln.split(",") for ln in lines[h + 1:] if ln.strip()]


def test_rate_quantities_pair_is_read_in_si_and_analyses_like_a_knee():
    """The DOT's raw inertial mode: Acc (m/s²) and Gyr (deg/s → rad/s) are genulab's inputs as they are; a
    real knee (imt example, no reference), so only the reading is checked exactly and the analysis for
    what any knee does."""
    from estimator.analysis import analyze

    thigh = read_xsens_dot(THIGH_DOT_RATE)
    assert thigh.device_id == "Femur" and thigh.signals == ("Acc", "Gyr")
    r = read_xsens_dot_pair(thigh=THIGH_DOT_RATE, shank=SHANK_DOT_RATE)
    assert r.rate_hz == pytest.approx(1e6 / 16667) and r.n_samples == 2657
    # sample 0 is the first SampleTimeFine both files have, written out from the text with plain floats
    femur, tibia = _rows(THIGH_DOT_RATE), _rows(SHANK_DOT_RATE)
    common = sorted(set(int(f[1]) for f in femur) & set(int(t[1]) for t in tibia))[0]
    for rows, acc, gyr in ((femur, r.thigh_acc, r.thigh_gyr), (tibia, r.shank_acc, r.shank_gyr)):
        row = next(f for f in rows if int(f[1]) == common)
        np.testing.assert_allclose(acc[0], [float(v) for v in row[2:5]], rtol=0, atol=1e-12)
        np.testing.assert_allclose(gyr[0], np.radians([float(v) for v in row[5:8]]), rtol=0, atol=1e-12)
    kin = analyze(r, side="right")
    flexion = kin.flexion_deg
    assert 75.0 < np.percentile(flexion, 95) < 110.0 and np.percentile(flexion, 5) > -15.0
    q = kin.quality
    assert q.hinge_misfit < 0.3
    assert np.all(np.abs(np.percentile(kin.varus_deg, [5, 95])) < 15.0)


def test_rate_quantities_without_a_gyroscope_column_names_both_modes(tmp_path):
    p = tmp_path / "femur.csv"
    p.write_text(THIGH_DOT_RATE.read_text(encoding="utf-8-sig").replace(",Gyr_Z,", ",Gyro_Z,"), encoding="utf-8")
    with pytest.raises(FormatError, match="missing column Gyr_Z .*Rate Quantities.*Acc_X..Z, Gyr_X..Z") as e:
        read_xsens_dot(p)
    assert e.value.file == str(p) and e.value.line == 12


def test_sensors_whose_tags_name_the_segments_need_no_ids(tmp_path):
    """DeviceTag "Femur"/"Tibia" say which is which, whatever the order of the files; tags that do not
    (zdt/zxt) still have to be picked."""
    explicit = read_xsens_dot_pair(thigh=THIGH_DOT_RATE, shank=SHANK_DOT_RATE)
    for files in ([THIGH_DOT_RATE, SHANK_DOT_RATE], [SHANK_DOT_RATE, THIGH_DOT_RATE]):
        r = read_xsens_dot_pair(files)
        np.testing.assert_array_equal(r.thigh_gyr, explicit.thigh_gyr)
        np.testing.assert_array_equal(r.shank_acc, explicit.shank_acc)
    with pytest.raises(FormatError, match="say which sensor is on the thigh"):
        read_xsens_dot_pair([THIGH_DOT, SHANK_DOT])
    both = tmp_path / "both.csv"  # a tag naming both segments is not a name
    both.write_text(SHANK_DOT_RATE.read_text(encoding="utf-8-sig").replace("DeviceTag:,Tibia", "DeviceTag:,FemurTibia"),
                    encoding="utf-8")
    with pytest.raises(FormatError, match="say which sensor is on the thigh"):
        read_xsens_dot_pair([THIGH_DOT_RATE, both])
