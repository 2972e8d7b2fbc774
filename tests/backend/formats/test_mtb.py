"""read_mtb on synthesized two-MTw Awinda logs (built exactly per the Xsens reference, §6.3/§8), from
simulated thigh/shank signals: values within the format's quantisation, retransmissions, duplicates, gaps,
sensor choice, update rate, every kind of bad input, and a fuzz test (only FormatError may escape)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backend.devices import awinda as aw
from backend.devices.xbus import MID, encode_frame, scan
from backend.formats.errors import FormatError
from backend.formats.mtb import (
    DEFAULT_SHANK_ID,
    DEFAULT_THIGH_ID,
    encode_awinda_log,
    encode_mtb,
    encode_mti_log,
    parse_mtb,
    read_mtb,
    write_mtb,
)
from estimator.simulate import simulate
from estimator.warning_codes import AnalysisWarning as W

T, S = "00B4227B", "00B4227C"
SIGNALS = ("thigh_acc", "thigh_gyr", "shank_acc", "shank_gyr")


@pytest.fixture(scope="module")
def lunge():
    return simulate("lunge", rate_hz=100.0, seed=4, duration_s=12.0).recording


@pytest.fixture(scope="module")
def lunge120():
    return simulate("squat", rate_hz=120.0, seed=5, duration_s=10.0, noise="none").recording


def nominal_rate(rec) -> float:
    return round(rec.rate_hz, 6)          # 1 / median step is a few ulps off the simulator's rate


def log_of(rec, rate=None, **kw) -> bytes:
    return encode_mtb(rec.thigh_acc, rec.thigh_gyr, rec.shank_acc, rec.shank_gyr, rate_hz=rate or nominal_rate(rec),
                      **kw)


def assert_matches(out, rec, rate):
    """acc within √3·2⁻¹⁶·rate (velocity increments quantised to 2⁻¹⁶ m/s per axis in the integration
    frame, rotated into the sensor frame), gyro within 2e-8·rate (2⁻³¹ quaternion components)."""
    assert out.n_samples == rec.n_samples
    assert np.array_equal(out.time_s, np.arange(rec.n_samples) / rate)
    for seg in ("thigh", "shank"):
        acc_err = np.linalg.norm(getattr(out, f"{seg}_acc") - getattr(rec, f"{seg}_acc"), axis=1).max()
        gyr_err = np.abs(getattr(out, f"{seg}_gyr") - getattr(rec, f"{seg}_gyr")).max()
        assert acc_err <= np.sqrt(3) * 2.0 ** -16 * rate * (1 + 1e-6) + 1e-9, seg
        assert gyr_err <= 2e-8 * rate, seg


@pytest.mark.parametrize("which", ["lunge", "lunge120"])
def test_round_trip_within_quantisation(which, request):
    rec = request.getfixturevalue(which)
    rate = nominal_rate(rec)
    data = log_of(rec)
    out = read_mtb(data, thigh_id=T, name="walk.mtb")
    assert_matches(out, rec, rate)
    assert out.warnings == () and out.source == "walk.mtb"
    assert abs(out.rate_hz - rate) < 1e-9
    # the log looks like MT Manager's: Configuration, MasterSettings, C810 output configuration, start, data
    msgs = scan(data).messages
    assert [m.mid for m in msgs[:4]] == [MID.CONFIGURATION, MID.MASTER_SETTINGS, MID.OUTPUT_CONFIGURATION,
                                         MID.MASTER_INDICATION]
    assert msgs[4].frame()[:7] == bytes.fromhex("FA 02 36 35 C8 10 2E")          # shank (BID 2) first
    log = parse_mtb(data)
    assert log.update_rate() == (round(rate), "the station's output configuration")
    assert [s.label for s in log.streams.values()] == [T, S] and log.streams[DEFAULT_THIGH_ID].bids == (1,)


def test_sensor_choice(lunge):
    data = log_of(lunge)
    a = read_mtb(data, thigh_id=T, shank_id=S)
    b = read_mtb(data, shank_id=S.lower())
    c = read_mtb(data, thigh_id=S)                          # swapped: the arrays swap
    assert np.array_equal(a.thigh_acc, b.thigh_acc) and np.array_equal(a.shank_gyr, b.shank_gyr)
    assert np.array_equal(c.thigh_acc, a.shank_acc) and np.array_equal(c.shank_gyr, a.thigh_gyr)
    assert np.array_equal(read_mtb(data, thigh_id=DEFAULT_THIGH_ID).thigh_gyr, a.thigh_gyr)
    with pytest.raises(FormatError, match=f"say which MTw is on the thigh .* holds data from {T}, {S}"):
        read_mtb(data)
    with pytest.raises(FormatError, match=f"no data from the thigh MTw 00B41111 in this log; it holds data from {T}"):
        read_mtb(data, thigh_id="00B41111")
    with pytest.raises(FormatError, match="the same device"):
        read_mtb(data, thigh_id=T, shank_id=T)
    with pytest.raises(FormatError, match="shank_id: not a device id"):
        read_mtb(data, thigh_id=T, shank_id="knee")


def test_three_mtws_and_a_silent_one(lunge):
    n = lunge.n_samples
    third = (np.tile([0.0, 9.81, 0.0], (n, 1)), np.zeros((n, 3)))
    data = encode_awinda_log({DEFAULT_THIGH_ID: (lunge.thigh_acc, lunge.thigh_gyr),
                              DEFAULT_SHANK_ID: (lunge.shank_acc, lunge.shank_gyr), 0x00B40001: third},
                             rate_hz=100.0, silent_devices=[0x00B4FFFF])
    with pytest.raises(FormatError, match="holds 3 MTws .*: give shank_id as well"):
        read_mtb(data, thigh_id=T)
    out = read_mtb(data, thigh_id=T, shank_id=S)
    assert_matches(out, lunge, 100.0)
    log = parse_mtb(data)
    assert log.configuration.device_ids == (0x00B40001, DEFAULT_THIGH_ID, DEFAULT_SHANK_ID, 0x00B4FFFF)
    assert log.streams[DEFAULT_SHANK_ID].bids == (3,)


def test_retransmissions_fill_the_live_gaps_exactly(lunge):
    clean = read_mtb(log_of(lunge), thigh_id=T)
    lost = {"thigh": list(range(200, 260)) + [400, 401], "shank": [0, 1, 2, 700, lunge.n_samples]}
    data = log_of(lunge, lost=lost)
    msgs = scan(data).messages
    retx = [aw.decode_data_message(m) for m in msgs if m.mid == MID.MT_DATA2]
    assert sum(s.retransmitted for s in retx) == 67
    out = read_mtb(data, thigh_id=T)
    assert out.warnings == ()
    for name in SIGNALS:
        assert np.array_equal(getattr(out, name), getattr(clean, name))


def test_duplicates_are_dropped(lunge):
    clean = read_mtb(log_of(lunge), thigh_id=T)
    data = log_of(lunge, duplicates={"thigh": [5, 6, 300], "shank": [900]})
    out = read_mtb(data, thigh_id=T)
    for name in SIGNALS:
        assert np.array_equal(getattr(out, name), getattr(clean, name))
    assert out.warnings == (W("input_note", f"thigh MTw {T}: dropped 3 duplicate samples"),
                            W("input_note", f"shank MTw {S}: dropped 1 duplicate sample"))
    # a retransmission of a frame that also arrived live is a duplicate too; a copy with other content is
    # counted as a conflict and the first one kept
    frames = [m.frame() for m in scan(data).messages]
    k = next(i for i, f in enumerate(frames) if f[1] == 1 and f[4:6] == b"\xc8\x10")
    changed = bytearray(frames[k])
    changed[5] = 0x11
    changed[40] ^= 1
    changed[-1] = (-sum(changed[1:-1])) & 0xFF
    out2 = read_mtb(b"".join(frames) + bytes(changed), thigh_id=T)
    assert W("input_note", f"thigh MTw {T}: dropped 4 duplicate samples, 1 of them with different content (the "
                           f"first copy was kept)") in out2.warnings
    assert np.array_equal(out2.thigh_acc, clean.thigh_acc)


def test_missing_frames_up_to_100_ms_are_filled_with_the_gap_mean(lunge):
    rate = 100.0
    data = log_of(lunge, lost={"thigh": list(range(300, 310)), "shank": [50]}, retransmit=False)
    out = read_mtb(data, thigh_id=T)
    how = ("lost on the radio link even after retransmissions, filled with the mean rate and specific force "
           "over each gap")
    assert out.warnings == (   # issue 14.7: share and longest gap; 100 ms is a long gap (backend/formats/filled.py)
        W("input_mostly_filled", f"Thigh sensor: 10 of 1201 samples (0.8 %) were missing and were filled in, {how}; "
                                 f"the longest gap is 10 samples (100 ms). The thigh's curves in the filled parts "
                                 f"are interpolated, not measured, and the uncertainty band does not account for "
                                 f"them. Where: MTw {T}, frames 300–309 (t=2.990 s)."),
        W("input_samples_filled", f"Shank sensor: 1 of 1201 samples (0.1 %) was missing and was filled in, {how}; "
                                  f"the longest gap is 1 sample (10 ms). Where: MTw {S}, frame 50 (t=0.490 s)."))
    # rows 299..309 (frames 300..310) hold the mean over the gap; elsewhere the signals are untouched
    rows = slice(299, 310)
    mean_gyr = lunge.thigh_gyr[rows].mean(axis=0)
    assert np.allclose(out.thigh_gyr[rows], mean_gyr, atol=2e-3)          # rotation-vector mean ≈ rate mean
    assert np.ptp(out.thigh_gyr[rows], axis=0).max() == 0
    assert np.allclose(out.thigh_acc[rows], lunge.thigh_acc[rows].mean(axis=0), atol=0.05)
    keep = np.ones(lunge.n_samples, bool)
    keep[rows] = False
    assert np.abs(out.thigh_gyr[keep] - lunge.thigh_gyr[keep]).max() <= 2e-8 * rate
    # the filled rows integrate to the true orientation change over the gap
    q = np.array([1.0, 0, 0, 0])
    from estimator import quaternion as qt
    for w in out.thigh_gyr[rows]:
        q = qt.multiply(q, qt.from_rotvec(w / rate))
    q_true = np.array([1.0, 0, 0, 0])
    for w in lunge.thigh_gyr[rows]:
        q_true = qt.multiply(q_true, qt.from_rotvec(w / rate))
    assert qt.angle_between(q, q_true) < 1e-6


def test_longer_hole_is_refused_with_the_frame_range(lunge):
    lost = list(range(70, 81))                          # 11 frames = 110 ms at 100 Hz
    data = log_of(lunge, lost={"shank": lost}, retransmit=False, first_frame=65530)
    log = parse_mtb(data)
    sh = log.streams[DEFAULT_SHANK_ID]
    after = int(sh.offsets[np.flatnonzero(sh.frame_u32 == 65530 + 81)[0]])
    with pytest.raises(FormatError) as e:
        read_mtb(data, thigh_id=T)
    assert str(e.value) == (
        f"uploaded file: at byte offset {after}: shank MTw {S}: frames 65600–65610 (PacketCounter 64–74, "
        f"t=0.690–0.790 s) are missing even after merging retransmissions: 11 samples, 110 ms at 100 Hz; at most "
        f"100 ms of missing data can be interpolated")
    # 10 frames (100 ms) are still filled, with the loud warning of a gap over 50 ms (issue 14.7)
    filled = read_mtb(log_of(lunge, lost={"shank": lost[:10]}, retransmit=False), thigh_id=T).warnings
    assert [w.code for w in filled] == ["input_mostly_filled"]


def test_frame_numbers_wrap_at_2_to_the_32(lunge):
    out = read_mtb(log_of(lunge, first_frame=2 ** 32 - 300, lost={"thigh": [298, 299, 300, 301]}), thigh_id=T)
    assert_matches(out, lunge, 100.0)


def test_velocity_near_the_28_bit_wrap(lunge):
    state = {"thigh": {"v0": (2047.9, -2047.99, 2047.5)}, "shank": {"q0": (0.1, 0.9, -0.3, 0.2), "v0": (0, 0, 2040)}}
    data = log_of(lunge, initial_state=state)
    iv = parse_mtb(data).streams[DEFAULT_THIGH_ID].snapshots["iv"]
    assert iv.max() > 2 ** 27 - 2 ** 16 and iv.min() < -(2 ** 27) + 2 ** 16        # it does wrap
    assert_matches(read_mtb(data, thigh_id=T), lunge, 100.0)


def test_sensors_starting_at_different_frames(lunge):
    n = lunge.n_samples
    a = aw.SnapshotIntegrator(DEFAULT_THIGH_ID, 100.0).run_array(lunge.thigh_acc, lunge.thigh_gyr)
    b = aw.SnapshotIntegrator(DEFAULT_SHANK_ID, 100.0).run_array(lunge.shank_acc, lunge.shank_gyr)
    thigh = aw.encode_data_messages(1, a)
    shank = aw.encode_data_messages(2, b[30:])            # the shank joins 30 frames late
    body = b"".join(thigh[k].tobytes() + (shank[k - 30].tobytes() if k >= 30 else b"") for k in range(n + 1))
    head = log_of(lunge)[:400]
    msgs = scan(head).messages
    prefix = b"".join(m.frame() for m in msgs[:3])
    out = read_mtb(prefix + body, thigh_id=T)
    assert out.n_samples == n - 30
    assert out.warnings == (W("input_trimmed", "kept frames 31–1201, where both MTws sent data (thigh 1–1201)"),)
    assert np.abs(out.thigh_gyr - lunge.thigh_gyr[30:]).max() < 2e-6


def test_rate_sources(lunge):
    data = log_of(lunge)
    msgs = scan(data).messages
    no_oc = b"".join(m.frame() for m in msgs if m.mid != MID.OUTPUT_CONFIGURATION)
    assert parse_mtb(no_oc).update_rate() == (100.0, "the Configuration's sampling period 1152")
    assert read_mtb(no_oc, thigh_id=T).rate_hz == pytest.approx(100.0)
    bare = b"".join(m.frame() for m in msgs if m.mid == MID.MT_DATA2)
    with pytest.raises(FormatError, match=r"does not say its update rate .*give the rate \(rate_hz / --rate\)"):
        read_mtb(bare, thigh_id=T)
    out = read_mtb(bare, thigh_id=T, rate_hz=100.0)
    assert_matches(out, lunge, 100.0)
    out = read_mtb(data, thigh_id=T, rate_hz=50.0)
    assert out.rate_hz == pytest.approx(50.0)
    assert out.warnings == (W("input_note", "update rate 50 Hz given, the log says 100 Hz (the station's output "
                                          "configuration); used 50 Hz"),)
    with pytest.raises(FormatError, match="outside 40–1000 Hz"):
        read_mtb(data, thigh_id=T, rate_hz=20.0)
    with pytest.raises(FormatError, match="rate_hz must be positive"):
        read_mtb(data, thigh_id=T, rate_hz=-1)


def test_sources_path_list_file_object_and_write_mtb(lunge, tmp_path):
    p = tmp_path / "MT_012005D6_000.mtb"
    write_mtb(p, lunge, thigh_id=DEFAULT_THIGH_ID, shank_id=DEFAULT_SHANK_ID, rate_hz=100.0)
    assert p.read_bytes() == log_of(lunge)
    a = read_mtb(p, thigh_id=T)
    b = read_mtb([str(p)], thigh_id=T)
    c = read_mtb(io.BytesIO(p.read_bytes()), thigh_id=T, name="upload.mtb")
    assert a.source == str(p) and c.source == "upload.mtb"
    assert np.array_equal(a.thigh_acc, b.thigh_acc) and np.array_equal(a.shank_gyr, c.shank_gyr)
    with pytest.raises(FormatError, match="give one file, not 2"):
        read_mtb([p, p], thigh_id=T)
    with pytest.raises(FormatError, match="no such file"):
        read_mtb(tmp_path / "nope.mtb")
    with pytest.raises(FormatError, match="is a directory"):
        read_mtb(tmp_path)


# ----------------------------------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------------------------------

def test_not_xbus():
    with pytest.raises(FormatError, match="^x.mtb: the file is empty$"):
        read_mtb(b"", name="x.mtb")
    with pytest.raises(FormatError, match=r"at byte offset 0: not an Xsens \.mtb log: no valid Xbus message in its "
                                          r"1000 bytes \(it starts 89 50 4E 47"):
        read_mtb(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 3 + bytes(224))
    with pytest.raises(FormatError, match="zip archive"):
        read_mtb(b"PK\x03\x04" + bytes(100))
    with pytest.raises(FormatError, match=r"text file, not an \.mtb log \(an MT Manager text export\? read it as "
                                          r"xsens-txt\)"):
        read_mtb(b"// Start Time: Unknown\nPacketCounter\tAcc_X\n1\t0.1\n")
    with pytest.raises(FormatError, match="text file"):
        read_mtb(b"time_s,thigh_acc_x\n0,1\n")


def test_truncated_log(lunge):
    """Cut mid-message (issue 15.15): every complete message is read and the cut one left out with a warning;
    refused only when what is left is too short (more cuts in test_truncated.py)."""
    data = log_of(lunge)
    last = scan(data).messages[-1]
    rec = read_mtb(data[:-3], name="t.mtb", thigh_id=T)
    assert rec.warnings[0] == W("input_truncated", (
        f"t.mtb is cut off in the middle of an Xbus message at byte offset {last.offset} (a MasterIndication "
        f"message): {last.frame_length - 3} of its {last.frame_length} bytes are there (3 missing), and the file ends "
        f"at byte offset {len(data) - 3}. That incomplete message was left out; the {len(scan(data).messages) - 1} "
        f"complete messages before it are read. The log's end (the station's 'recording stopped' message) is there, "
        f"so no measurement data are missing."))
    assert_matches(rec, lunge, nominal_rate(lunge))
    cut = [m for m in scan(data).messages if m.mid == MID.MT_DATA2][700].offset + 20
    with pytest.raises(FormatError, match=r"at least 5 s are needed; the log is cut off at byte offset \d+, in the "
                                          r"middle of an MTData2 message of MTw 00B4227[BC]"):
        read_mtb(data[:cut], thigh_id=T)


def test_single_sensor_logs_are_refused(lunge):
    mti = encode_mti_log(lunge.thigh_acc, lunge.thigh_gyr, rate_hz=100.0, device_id=0x03780123)
    first_data = [m for m in scan(mti).messages if m.mid == MID.MT_DATA2][0].offset
    with pytest.raises(FormatError) as e:
        read_mtb(mti, name="mti.mtb")
    assert str(e.value).startswith(f"mti.mtb: at byte offset {first_data}: this is a single-sensor log (device "
                                   f"03780123): MTData2 with acceleration and rate of turn from one device. A knee "
                                   f"recording needs two sensors")
    # a single MTw on an Awinda station
    one = encode_awinda_log({DEFAULT_THIGH_ID: (lunge.thigh_acc, lunge.thigh_gyr)}, rate_hz=100.0,
                            silent_devices=[DEFAULT_SHANK_ID])
    with pytest.raises(FormatError, match=f"at byte offset \\d+: only one MTw \\({T}\\) sent data; the Configuration "
                                          f"lists {T}, {S} but the others sent no data. A knee recording needs two"):
        read_mtb(one, thigh_id=T)
    # no measurement data at all
    cfg_only = b"".join(m.frame() for m in scan(one).messages if m.mid != MID.MT_DATA2)
    with pytest.raises(FormatError, match=r"no MTw measurement data: the log's \d+ Xbus messages \(Configuration ×1"):
        read_mtb(cfg_only)


def test_too_short_and_no_overlap(lunge):
    short = log_of(lunge, rate=100.0)[:0]
    n = 401                                            # 4 s
    r = lunge
    data = encode_mtb(r.thigh_acc[:n], r.thigh_gyr[:n], r.shank_acc[:n], r.shank_gyr[:n], rate_hz=100.0)
    with pytest.raises(FormatError, match=r"the recording is 4\.00 s long \(frames 1–401 where both MTws sent data, "
                                          r"100 Hz\), at least 5 s are needed"):
        read_mtb(data, thigh_id=T)
    a = aw.encode_data_messages(1, aw.SnapshotIntegrator(DEFAULT_THIGH_ID, 100.0).run_array(r.thigh_acc[:50],
                                                                                          r.thigh_gyr[:50]))
    b = aw.encode_data_messages(2, aw.SnapshotIntegrator(DEFAULT_SHANK_ID, 100.0, first_frame=1000).run_array(
        r.shank_acc[:50], r.shank_gyr[:50]))
    with pytest.raises(FormatError, match=f"the thigh MTw {T} and the shank MTw {S} have no frames in common "
                                          r"\(thigh frames 0–50; shank frames 1000–1050\)"):
        read_mtb(a.tobytes() + b.tobytes(), thigh_id=T, rate_hz=100.0)
    assert short == b""


def test_implausible_signals_are_refused(lunge):
    data = encode_mtb(lunge.thigh_acc / 9.81, lunge.thigh_gyr, lunge.shank_acc, np.degrees(lunge.shank_gyr),
                      rate_hz=100.0)
    with pytest.raises(FormatError, match=f"thigh MTw {T}: accelerometer median magnitude is 1.00: looks like g.*; "
                                          f"shank MTw {S}: gyroscope reaches"):
        read_mtb(data, thigh_id=T)


def test_damaged_bytes_are_skipped_and_reported(lunge):
    data = bytearray(log_of(lunge))
    msgs = scan(bytes(data)).messages
    victim = [m for m in msgs if m.mid == MID.MT_DATA2][500]
    data[victim.offset + 20] ^= 0xFF                   # one data message damaged
    garbage_at = msgs[1000].offset
    data[garbage_at:garbage_at] = b"\x13\x37\x00"      # three stray bytes between messages
    out = read_mtb(bytes(data), thigh_id=T)
    seg = "thigh" if victim.bid == 1 else "shank"
    assert out.warnings[0] == W("input_note", f"skipped 61 damaged bytes that are not part of a valid Xbus message, "
                                              f"at byte offsets {victim.offset} (58 bytes), {garbage_at} (3 bytes)")
    assert out.warnings[1].code == "input_samples_filled"
    assert out.warnings[1].text.startswith(f"{seg.capitalize()} sensor: 1 of ") and "MTw " in out.warnings[1].text
    assert out.n_samples == lunge.n_samples


def test_undecodable_mtdata2_is_ignored_with_a_warning(lunge):
    data = log_of(lunge)
    bad = encode_frame(MID.MT_DATA2, bytes.fromhex("4020 0c 0000"), bid=1)     # packet overruns the payload
    at = scan(data).messages[10].offset
    out = read_mtb(data[:at] + bad + data[at:], thigh_id=T)
    assert out.warnings == (W("input_note", f"ignored 1 MTData2 message that do not decode (first at byte offset "
                                          f"{at}: Acceleration (XDI 0x4020) says 12 data bytes, only 2 left)"),)


# ----------------------------------------------------------------------------------------------------
# fuzz: whatever the bytes, only FormatError
# ----------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def small_log():
    rec = simulate("squat", rate_hz=40.0, seed=2, duration_s=10.0).recording
    return log_of(rec, rate=40.0, lost={"thigh": [30, 31]})


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(st.data())
def test_fuzz_read_mtb_mutations(small_log, data):
    buf = bytearray(small_log)
    for _ in range(data.draw(st.integers(1, 6))):
        op = data.draw(st.sampled_from(["flip", "cut", "insert", "delete", "truncate"]))
        pos = data.draw(st.integers(0, max(0, len(buf) - 1)))
        if op == "flip" and buf:
            buf[pos] ^= data.draw(st.integers(1, 255))
        elif op == "insert":
            buf[pos:pos] = data.draw(st.binary(min_size=1, max_size=80))
        elif op == "delete":
            del buf[pos:pos + data.draw(st.integers(1, 300))]
        elif op == "cut":
            del buf[pos:pos + 58 * data.draw(st.integers(1, 40))]
        elif op == "truncate":
            del buf[pos:]
    try:
        rec = read_mtb(bytes(buf), thigh_id=data.draw(st.sampled_from([T, S, None, "00B40000"])),
                       rate_hz=data.draw(st.sampled_from([None, 40.0, 1e9])))
    except FormatError:
        return
    assert np.all(np.isfinite(rec.thigh_acc)) and rec.n_samples > 0


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=2000) | st.lists(st.sampled_from([b"\xfa\xff", b"\x36", b"\x35", b"\xc8\x10\x2e", b"\x00",
                                                            bytes(46), b"\xe0\x40\x01"]), max_size=60).map(b"".join))
def test_fuzz_read_mtb_random_bytes(raw):
    try:
        read_mtb(raw, thigh_id=T)
    except FormatError:
        pass
