"""Awinda snapshots: byte layout, smallest-three quaternion, 28-bit velocity wrap, encoder ↔ decoder,
gap means, merging retransmissions and duplicates, master messages."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from backend.devices import awinda as aw
from backend.devices import mtdata2 as md
from backend.devices.xbus import MID, Message, decode_frame, scan
from estimator import quaternion as qt

u32 = st.integers(0, 2 ** 32 - 1)
i32 = st.integers(-(2 ** 31), 2 ** 31 - 1)
i16 = st.integers(-(2 ** 15), 2 ** 15 - 1)


@st.composite
def snapshots(draw):
    return aw.Snapshot(draw(u32), draw(u32), tuple(draw(i32) for _ in range(3)), tuple(draw(i32) for _ in range(3)),
                       tuple(draw(i16) for _ in range(3)), draw(u32), draw(st.integers(0, 0xFFFF)),
                       draw(st.integers(0, 255)), draw(st.integers(0, 255)))


@settings(max_examples=200, deadline=None)
@given(snapshots())
def test_property_snapshot_bytes_round_trip(s):
    b = aw.encode_snapshot(s)
    assert len(b) == 46 and aw.decode_snapshot(b) == s
    arr = aw.decode_snapshots(b + b)
    assert aw.snapshot_from_record(arr[1]) == s
    assert aw.snapshots_to_array([s]).tobytes() == b


def test_snapshot_layout_and_data_message():
    s = aw.Snapshot(0x10B426DB, 0x01020304, (1, -2, 3), (4, -5, 6), (7, -8, 9), 0, 0x1A00, 1, 2)
    b = aw.encode_snapshot(s)
    assert b[:8] == bytes.fromhex("10B426DB 01020304") and b[8:12] == (1).to_bytes(4, "big")
    assert b[42:46] == bytes.fromhex("1A00 01 02")
    assert s.rotation_index == 3 and s.packet_counter == 0x0304
    f = aw.encode_data_message(5, s, rssi=-48)
    assert len(f) == 58 and f[:7] == bytes.fromhex("FA 05 36 35 C8 10 2E") and f[53:57] == bytes.fromhex("E0 40 01 D0")
    assert sum(f[1:]) % 256 == 0
    r = aw.encode_data_message(5, s, rssi=-48, retransmitted=True)
    assert r[4:6] == bytes.fromhex("C8 11")
    # vectorised encoder == scalar encoder
    arr = aw.snapshots_to_array([s, s])
    rows = aw.encode_data_messages(5, arr, rssi=-48, retransmitted=np.array([False, True]))
    assert rows[0].tobytes() == f and rows[1].tobytes() == r
    sample = aw.decode_data_message(decode_frame(r))
    assert sample.snapshot == s and sample.rssi == -48 and sample.retransmitted and sample.bid == 5
    # a non-standard payload (extra item, no RSSI) still decodes
    extra = md.encode_mtdata2([(md.PACKET_COUNTER, 9), (md.AWINDA_SNAPSHOT, b)])
    assert not aw.is_fast_data_payload(extra) and aw.is_fast_data_payload(decode_frame(f).payload)
    got = aw.decode_data_message(Message(2, MID.MT_DATA2, extra, 77))
    assert got.snapshot == s and got.rssi is None and not got.retransmitted and got.offset == 77
    assert aw.decode_data_message(Message(2, MID.MT_DATA2, md.encode_mtdata2([(md.PACKET_COUNTER, 1)]))) is None


unit_quats = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda v: sum(x * x for x in v) > 0.01).map(lambda v: np.asarray(v) / np.linalg.norm(v))


@settings(max_examples=300, deadline=None)
@given(unit_quats)
def test_property_smallest_three(q):
    iq, r = aw.encode_quaternion(q)
    assert int(r) == int(np.argmax(np.abs(q)))
    back = aw.decode_quaternion(iq, r)
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 2e-9          # same rotation, ±q
    assert back[int(r)] >= 0
    # re-encoding the decoded quaternion is byte-exact (as on the 129 512 real snapshots)
    a = np.sort(np.abs(q))
    assume(a[-1] - a[-2] > 1e-6)
    iq2, r2 = aw.encode_quaternion(back)
    assert int(r2) == int(r) and np.array_equal(iq2, iq)
    status = int(aw.rotation_status(r))
    assert status & 0x0200 and (status >> 11) & 3 == int(r)


def test_decode_quaternion_cyclic_order():
    # r = 2 (y omitted): q[3] = t0, q[0] = t1, q[1] = t2
    t = np.array([0.5, -0.25, 0.125])
    q = aw.decode_quaternion(np.rint(t * 2 ** 31).astype(np.int64), 2)
    c = np.sqrt(1 - np.sum(t * t))
    assert np.allclose(q, [-0.25, 0.125, c, 0.5], atol=1e-12)


@given(st.integers(-(2 ** 40), 2 ** 40))
def test_property_wrap28(d):
    w = int(aw.wrap28(d))
    assert -(2 ** 27) <= w < 2 ** 27 and (w - d) % (2 ** 28) == 0


@st.composite
def motions(draw):
    n = draw(st.integers(2, 60))
    rate = draw(st.sampled_from([40.0, 60.0, 100.0, 120.0, 1000.0]))
    seed = draw(st.integers(0, 2 ** 32 - 1))
    rng = np.random.default_rng(seed)
    acc = rng.normal(0, draw(st.sampled_from([0.1, 5.0, 40.0])), (n, 3)) + [0, 0, 9.81]
    max_rate = 0.9 * np.pi * rate / np.sqrt(3)          # keep |ω·dt| < π (else the short rotation is ambiguous)
    gyr = np.clip(rng.normal(0, draw(st.sampled_from([0.01, 3.0, 20.0])), (n, 3)), -max_rate, max_rate)
    q0 = qt.normalize(rng.normal(size=4))
    v0 = rng.uniform(-2048, 2048, 3)                    # anywhere in the 28-bit range, near the wrap too
    return rate, acc, gyr, q0, v0


@settings(max_examples=150, deadline=None)
@given(motions())
def test_property_encoder_decoder_round_trip(case):
    """acc/gyr → strap-down snapshots → acc/gyr within the quantisation: gyro 2⁻³¹ per quaternion
    component, acc 2⁻¹⁶ m/s per velocity component (≤ √3 · 2⁻¹⁶ · rate in the sensor frame)."""
    rate, acc, gyr, q0, v0 = case
    arr = aw.SnapshotIntegrator(0x00B4227B, rate, q0=q0, v0=v0, first_frame=2 ** 32 - 5).run_array(acc, gyr)
    assert arr.shape == (acc.shape[0] + 1,)
    assert np.all(arr["iv"] >= -(2 ** 27)) and np.all(arr["iv"] < 2 ** 27)
    frame = aw.unwrap_u32(arr["frame"])
    assert np.array_equal(np.diff(frame), np.ones(acc.shape[0]))             # frames wrap at 2^32
    a, g, span = aw.imu_from_snapshots(arr["iq"], arr["status"], arr["iv"], frame, rate)
    assert np.all(span == 1)
    assert np.linalg.norm(a - acc, axis=1).max() <= np.sqrt(3) * 2.0 ** -16 * rate * (1 + 1e-6) + 1e-9 * rate
    assert np.abs(g - gyr).max() <= 2e-8 * rate


def test_decoded_quaternions_are_the_integrated_orientation():
    rate = 100.0
    gyr = np.tile([0.0, 0.0, np.pi / 2], (100, 1))          # 90°/s about z for 1 s
    arr = aw.SnapshotIntegrator(1, rate).run_array(np.tile([0, 0, 9.81], (100, 1)), gyr)
    q = aw.decode_quaternion(arr["iq"], (arr["status"] >> 11) & 3)
    assert qt.angle_between(q[-1], np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])) < 1e-8
    # at rest the velocity grows by g per second along the start frame's up axis
    assert np.allclose(arr["iv"][-1] / 2 ** 16, [0, 0, 9.81], atol=2 ** -16)


def test_gap_rows_are_the_exact_mean():
    """Without frames 10..12 the pair (9, 13) spans 4 intervals: its row is the mean rate / specific force,
    so the 4 filled rows integrate to exactly the orientation and velocity change."""
    rate = 100.0
    rng = np.random.default_rng(3)
    acc = rng.normal(0, 2, (30, 3)) + [0, 0, 9.81]
    gyr = rng.normal(0, 1.0, (30, 3))
    arr = aw.SnapshotIntegrator(1, rate).run_array(acc, gyr)
    keep = np.r_[0:10, 13:31]
    a, g, span = aw.imu_from_snapshots(arr["iq"][keep], arr["status"][keep], arr["iv"][keep], keep, rate)
    assert span.tolist() == [1] * 9 + [4] + [1] * 17
    q = aw.decode_quaternion(arr["iq"], (arr["status"] >> 11) & 3)
    dq = qt.multiply(qt.conjugate(q[9]), q[13])
    assert np.allclose(qt.from_rotvec(g[9] * 4 / rate) * np.sign(dq[0]), dq, atol=1e-8)
    # the mean of a constant rate is the rate
    arr2 = aw.SnapshotIntegrator(1, rate).run_array(np.tile([1.0, 2.0, 9.0], (30, 1)),
                                                    np.tile([0.3, -0.2, 0.1], (30, 1)))
    a2, g2, _ = aw.imu_from_snapshots(arr2["iq"][keep], arr2["status"][keep], arr2["iv"][keep], keep, rate)
    assert np.allclose(g2[9], [0.3, -0.2, 0.1], atol=1e-6) and np.allclose(a2[9], [1.0, 2.0, 9.0], atol=1e-3)


def test_merge_snapshots():
    frames = np.array([5, 6, 8, 9, 7, 8, 10, 10], dtype=np.int64)        # 7 retransmitted, 8 twice, 10 twice
    retx = np.array([0, 0, 0, 0, 1, 1, 0, 0], dtype=bool)
    raw = np.zeros((8, 46), dtype=np.uint8)
    raw[:, 0] = frames
    raw[7, 10] = 1                                                       # the second 10 differs
    m = aw.merge_snapshots(frames, retx, raw)
    assert m.frame.tolist() == [5, 6, 7, 8, 9, 10]
    assert m.index.tolist() == [0, 1, 4, 2, 3, 6]                       # first arrival kept
    assert (m.duplicates, m.conflicts, m.retransmissions_used) == (2, 1, 1)
    # u32 wrap: frames continue across 2^32
    w = aw.merge_snapshots(np.array([2 ** 32 - 2, 2 ** 32 - 1, 0, 1]), np.zeros(4, bool))
    assert np.diff(w.frame).tolist() == [1, 1, 1]


def test_master_indications():
    p = aw.encode_recording_indication(True, 123456, 70000)
    assert p == bytes.fromhex("11 0001E240 1170")
    mi = aw.decode_master_indication(p)
    assert mi.certain and mi.name == "recording started" and mi.fields == {"timestamp_ms_guess": 123456,
                                                                           "frame_low16": 70000 & 0xFFFF}
    assert aw.decode_master_indication(aw.encode_recording_indication(False, 1, 2)).name == "recording stopped"
    f = aw.decode_master_indication(aw.encode_flushed_indication_guess(0x1234))
    assert not f.certain and f.fields == {"frame_low16": 0x1234} and len(f.raw) == 6
    s = aw.encode_link_statistics_guess({0x00B4227B: 3, 0x00B4227C: 0})
    assert len(s) == 161
    assert aw.decode_master_indication(s).fields == {"per_device": {0x00B4227B: 3, 0x00B4227C: 0}}
    assert aw.decode_master_indication(bytes.fromhex("1A 00B4227B 05")).fields == {"device_id": 0x00B4227B,
                                                                                   "value": 5}
    assert aw.decode_master_indication(bytes.fromhex("0C 78")).fields == {"value": 0x78}
    assert aw.decode_master_indication(bytes.fromhex("77 01")).name == "unknown"
    assert aw.decode_master_indication(b"").name == "empty"


def test_master_settings_and_rate_guesses():
    rest = bytes.fromhex("02 05 01 00 0C 00 00 64 07 00 40") + bytes(112)
    p = aw.encode_master_settings(0x012012B9, "AW-A2", rest)
    assert len(p) == 147
    ms = aw.decode_master_settings(p)
    assert ms.master_id == 0x012012B9 and ms.product_code == "AW-A2"
    assert aw.master_settings_update_rate_guess(ms) == 100
    assert aw.update_rate_from_output_configuration_guess([(0xC810, 100)]) == 100.0
    assert aw.update_rate_from_output_configuration_guess([(0xC810, 0xFFFF), (0x1020, 60)]) is None
    assert aw.is_awinda_station_id(0x012005D6) and aw.is_awinda_dongle_id(0x01210001)
    assert aw.is_mtw2_id(0x00B4227C) and aw.is_mtw2_id(0x10B426DB) and not aw.is_mtw2_id(0x012005D6)


def test_stream_of_two_mtws_parses_back():
    rate = 120.0
    rng = np.random.default_rng(0)
    arrs = {bid: aw.SnapshotIntegrator(0x00B40000 + bid, rate).run_array(rng.normal(0, 1, (50, 3)),
                                                                        rng.normal(0, 1, (50, 3)))
            for bid in (1, 2)}
    rows = {bid: aw.encode_data_messages(bid, a, rssi=-60) for bid, a in arrs.items()}
    data = b"".join(rows[2][k].tobytes() + rows[1][k].tobytes() for k in range(51))
    res = scan(data)
    assert len(res.messages) == 102 and res.dropped_bytes == 0
    samples = [aw.decode_data_message(m) for m in res.messages]
    assert all(s.snapshot.device_id == 0x00B40000 + s.bid for s in samples)
    assert [s.snapshot.frame for s in samples[::2]] == list(range(51))
