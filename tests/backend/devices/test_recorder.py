"""recorder: live recording over real pseudo-terminals with real pyserial, against the device simulators.

The simulators stream a simulated lunge (every sample distinct), mostly faster than real time
(``speed``), and report exactly which samples they dropped or damaged; the recorded CSV must hold the
source samples — bit-exact for MTi Float32 data, to the snapshot quantisation for Awinda — except those,
which the recorder must report.
"""

from __future__ import annotations

import time
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from backend.devices.awinda_station import UncertainStepError
from backend.devices.fake_device import FakeRig
from backend.devices.recorder import CSV_COLUMNS, Recorder, RecorderError, estimate_slot_shift
from backend.devices.serial_link import DeviceReplyError
from backend.devices.xbus import MID, scan
from backend.formats.mtb import read_mtb
from backend.formats.open_csv import read_session_csv

pytestmark = pytest.mark.usefixtures("time_limit")

SEGMENTS = ("thigh", "shank")
MTI_IDS = ("03301A01", "03301A02")
MTW_IDS = ("00B4227B", "00B4227C")
ACC_Q = 2.5e-3      # Awinda acc: velocity increments in 2**-16 m/s counts, / 0.01 s, plus rounding
GYR_Q = 1e-6        # Awinda gyr: orientation in 2**-31 counts


def read_rows(path: Path, complete_only: bool = False):
    """(time (N,), values (N, 12), packet counters (N, 2) with -1 for none) of a recorded CSV."""
    text = path.read_text()
    lines = text.split("\n")
    if complete_only or text.endswith("\n"):
        lines = lines[:-1]
    assert lines[0].split(",") == list(CSV_COLUMNS)
    rows = [ln.split(",") for ln in lines[1:]]
    t = np.array([float(r[0]) for r in rows])
    v = np.array([[float(x) for x in r[1:13]] for r in rows]).reshape(-1, 12)
    pc = np.array([[int(x) if x else -1 for x in r[13:15]] for r in rows], dtype=np.int64).reshape(-1, 2)
    return t, v, pc


def source(rec, seg: str) -> np.ndarray:
    return np.hstack([getattr(rec, f"{seg}_acc"), getattr(rec, f"{seg}_gyr")])


def sensor(st: dict, seg: str) -> dict:
    return next(s for s in st["sensors"] if s["segment"] == seg)


def mti_recorder(rig, out: Path, **kw) -> Recorder:
    return Recorder(rig.paths["thigh"], *MTI_IDS, 100, out, port2=rig.paths["shank"], **kw)


# ----------------------------------------------------------------------------------------------------
# The MTi pair runs at 4x real time, not faster: the two-MTi clock offset is estimated from host arrival
# times, and at 1000 packets/s per pty a loaded CI machine jitters them enough to shift a sample.
# MTi pair
# ----------------------------------------------------------------------------------------------------

def test_mti_pair_records_20_s_exactly(lunge, tmp_path):
    rec = lunge.recording
    out = tmp_path / "s.csv"
    with FakeRig.mti_pair(rec, speed=4) as rig:
        r = mti_recorder(rig, out, duration_s=20).start()
        assert r.wait(15)
    st = r.status()
    assert (st["state"], st["stop_reason"], st["samples_written"], st["dropped_packets"]) == (
        "stopped", "duration reached", 2000, 0)
    assert abs(st["alignment"]["residual_samples"]) < 0.3     # the offset is close to whole samples
    t, v, pc = read_rows(out)
    assert t.size == 2000 and np.array_equal(t, np.arange(2000) / 100)
    idx = {}
    for si, seg in enumerate(SEGMENTS):
        dev = rig.devices[seg]
        idx[seg] = (pc[:, si] - dev.pc0) % 65536
        assert np.all(np.diff(idx[seg]) == 1)
        # Float32 on the wire: the recorded values are the source's float32 values, bit for bit
        want = source(rec, seg).astype(np.float32).astype(float)[idx[seg]]
        assert np.array_equal(v[:, 6 * si:6 * si + 6], want)
        assert sensor(st, seg)["samples_written"] == 2000 and sensor(st, seg)["lost_samples"] == 0
    # aligned by SampleTimeFine (+ the estimated clock offset): each row holds one instant of the session
    assert np.array_equal(idx["thigh"], idx["shank"])
    back = read_session_csv(out)
    assert back.n_samples == 2000 and back.warnings == ()
    for seg, raw in zip(SEGMENTS, r.raw_paths, strict=True):
        res = scan(raw.read_bytes())
        assert res.dropped_bytes == 0 and res.truncated is None
        mids = [m.mid for m in res.messages]
        assert mids[:6] == [MID.DEVICE_ID, MID.PRODUCT_CODE, MID.FIRMWARE_REV, MID.CONFIGURATION,
                            MID.OUTPUT_CONFIGURATION, MID.GOTO_MEASUREMENT_ACK]
        assert mids.count(MID.MT_DATA2) >= 2000 and mids[-1] == MID.GOTO_CONFIG_ACK
        if seg == "shank":                          # its SampleTimeFine wrapped at 2**32 during the recording
            stf = [int.from_bytes(m.payload[8:12], "big") for m in res.messages if m.mid == MID.MT_DATA2]
            assert any(b < a for a, b in pairwise(stf))


def test_mti_pair_with_loss_and_corruption(lunge, tmp_path):
    rec = lunge.recording
    out = tmp_path / "s.csv"
    with FakeRig.mti_pair(rec, speed=4, loss=0.01, corrupt=0.001, seed=3) as rig:
        r = mti_recorder(rig, out, duration_s=20).start()
        assert r.wait(15)
    st = r.status()
    t, v, pc = read_rows(out)
    assert t.size == 2000 and np.array_equal(t, np.arange(2000) / 100)
    i0 = (pc[0, 0] - rig.devices["thigh"].pc0) % 65536
    rows_idx = i0 + np.arange(t.size)
    total_lost = 0
    for si, seg in enumerate(SEGMENTS):
        intact = rig.devices[seg].stats.intact(seg)
        have = np.array([i in intact for i in rows_idx])
        vals = v[:, 6 * si:6 * si + 6]
        assert np.array_equal(~np.isnan(vals[:, 0]), have)                # lost ⇔ dropped or damaged
        assert np.array_equal(vals[have], source(rec, seg).astype(np.float32).astype(float)[rows_idx[have]])
        assert np.array_equal(pc[have, si], (rig.devices[seg].pc0 + rows_idx[have]) % 65536)
        s = sensor(st, seg)
        assert s["lost_samples"] == int((~have).sum()) > 20
        assert s["lost_times_s"] == [round(x, 6) for x in t[~have][:100].tolist()]
        total_lost += s["lost_samples"]
    assert st["dropped_packets"] == total_lost and st["skipped_bytes"] > 0
    back = read_session_csv(out)                     # the reader fills the holes and says so
    assert any(w.code == "input_samples_filled" and "interpolated" in w.text for w in back.warnings)


# ----------------------------------------------------------------------------------------------------
# Awinda station with two MTws
# ----------------------------------------------------------------------------------------------------

def test_awinda_with_loss_and_corruption(lunge, tmp_path):
    rec = lunge.recording
    out = tmp_path / "s.csv"
    with FakeRig.awinda(rec, speed=20, loss=0.01, corrupt=0.001, seed=3) as rig:
        r = Recorder(rig.paths["station"], *MTW_IDS, 100, out, duration_s=20).start()
        assert r.wait(15)
    dev = rig.devices["station"]
    st = r.status()
    assert (st["state"], st["samples_written"], st["kind"]) == ("stopped", 2000, "awinda")
    t, v, pc = read_rows(out)
    k = int(np.flatnonzero((pc >= 0).all(axis=1))[0])
    j0 = (pc[k, 0] - dev.first_frame) % 65536 - k
    j = j0 + np.arange(t.size)                       # row ↔ snapshot j (= source sample j − 1)
    assert np.array_equal(t, np.arange(t.size) / 100)
    for si, seg in enumerate(SEGMENTS):
        intact = dev.stats.intact(seg)
        exact = np.array([(x in intact) and (x - 1 in intact) for x in j])
        has = pc[:, si] >= 0
        assert np.array_equal(has, exact)            # a row is exact iff both its snapshots arrived intact
        assert np.array_equal(pc[has, si], (dev.first_frame + j[has]) % 65536)
        err = np.abs(v[has, 6 * si:6 * si + 6] - source(rec, seg)[j[has] - 1])
        assert err[:, :3].max() < ACC_Q and err[:, 3:].max() < GYR_Q
        s = sensor(st, seg)
        assert s["bus_id"] == si + 1 and -60 <= s["rssi_dbm"] <= -40
        assert s["retransmissions_used"] > 5          # live losses came back while recording
        assert s["filled_samples"] + s["lost_samples"] == int((~has).sum()) > 0
        reported = sorted(s["filled_times_s"] + s["lost_times_s"])
        assert reported[:50] == [round(x, 6) for x in t[~has][:50].tolist()]
    back = read_session_csv(out)
    assert back.n_samples == 2000
    # the raw log is an .mtb that the file reader turns into the very same samples
    mtb = read_mtb(r.raw_paths[0], thigh_id=MTW_IDS[0], shank_id=MTW_IDS[1])
    assert mtb.rate_hz == pytest.approx(100) and mtb.n_samples >= 2000
    assert np.array_equal(mtb.thigh_acc[:2000], back.thigh_acc) and np.array_equal(mtb.shank_gyr[:2000],
                                                                                   back.shank_gyr)


def test_awinda_real_time_flushes_and_previews(lunge, tmp_path):
    out = tmp_path / "s.csv"
    with FakeRig.awinda(lunge.recording, speed=1) as rig:
        r = Recorder(rig.paths["station"], *MTW_IDS, 100, out).start()
        t_start = time.monotonic()
        time.sleep(2.6)
        st = r.status()
        t_disk, _v, _pc = read_rows(out, complete_only=True)
        preview = r.latest_samples(1.0)
        r.stop()
        elapsed = time.monotonic() - t_start
        dev = rig.devices["station"]
        assert dev.requests[-2:] == [MID.STOP_RECORDING, MID.GOTO_CONFIG] and not dev.measuring
    assert st["state"] == "recording" and 1.6 <= st["duration_s"] <= 2.6
    # on disk: all but at most the last second (rows held ≤ 0.5 s, flushed every 0.5 s)
    assert t_disk.size and t_disk[-1] >= elapsed - 0.4 - 1.0 - 0.5
    assert preview["time_s"].size == 100 and np.all(np.diff(preview["time_s"]) > 0)
    assert preview["thigh_acc"].shape == (100, 3) and np.isfinite(preview["shank_gyr"]).all()
    st = r.status()
    assert (st["state"], st["stop_reason"], st["error"]) == ("stopped", "stopped", None)
    t, v, _pc = read_rows(out)
    assert t.size == st["samples_written"] and np.isfinite(v).all() and t[-1] >= 2.0


def test_awinda_without_retransmissions_warns(lunge, tmp_path):
    out = tmp_path / "s.csv"
    with FakeRig.awinda(lunge.recording, speed=20, fail={MID.START_RECORDING: 4}) as rig:
        r = Recorder(rig.paths["station"], *MTW_IDS, 100, out, duration_s=6).start()
        assert r.wait(10)
    st = r.status()
    assert st["samples_written"] == 600
    assert any(w["code"] == "input_no_retransmissions" and "'start recording (retransmissions)'" in w["text"]
               and "recording without retransmissions" in w["text"] for w in st["warnings"])


# ----------------------------------------------------------------------------------------------------
# unplug, errors, stop
# ----------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["mti", "awinda"])
def test_unplug_leaves_a_valid_partial_recording(lunge, tmp_path, kind):
    out = tmp_path / "s.csv"
    if kind == "mti":
        rig = FakeRig.mti_pair(lunge.recording, speed=20, unplug_after=8).start()
        r = mti_recorder(rig, out)
    else:
        rig = FakeRig.awinda(lunge.recording, speed=20, unplug_after=8).start()
        r = Recorder(rig.paths["station"], *MTW_IDS, 100, out)
    try:
        r.start()
        assert r.wait(10)
    finally:
        rig.stop()
    st = r.status()
    assert st["state"] == "disconnected" and "was disconnected" in st["error"]
    assert any(not s["connected"] for s in st["sensors"])
    back = read_session_csv(out)
    assert 7.0 <= back.duration_s <= 8.0 and back.n_samples == st["samples_written"]
    for raw in r.raw_paths:
        res = scan(raw.read_bytes())
        assert sum(m.mid == MID.MT_DATA2 for m in res.messages) >= 700 * (2 if kind == "awinda" else 1)
        assert res.dropped_bytes == 0


def test_device_error_reaches_the_user(lunge, tmp_path):
    out = tmp_path / "s.csv"
    with FakeRig.mti_pair(lunge.recording, fail={MID.SET_OUTPUT_CONFIGURATION: 33}) as rig:
        r = mti_recorder(rig, out)
        with pytest.raises(DeviceReplyError) as ei:
            r.start()
    assert str(ei.value) == (f"{rig.paths['thigh']}: the thigh MTi refused SetOutputConfiguration: device error 33 "
                             f"(0x21): invalid parameter")
    assert r.status()["state"] == "failed" and list(tmp_path.iterdir()) == []     # no files left behind

    with FakeRig.awinda(lunge.recording, fail={MID.ENABLE_MASTER: 4}) as rig:
        r = Recorder(rig.paths["station"], *MTW_IDS, 100, out)
        with pytest.raises(UncertainStepError, match="'enable radio'.*device error 4 .0x04.: message invalid"):
            r.start()
        assert not rig.devices["station"].measuring
    assert list(tmp_path.iterdir()) == []


def test_setup_errors(lunge, tmp_path):
    out = tmp_path / "s.csv"
    with FakeRig.mti_pair(lunge.recording) as rig:
        with pytest.raises(RecorderError, match=r"no MTi has the shank id 00B4FFFF \(.* is 03301A01, .* is 03301A02\)"):
            Recorder(rig.paths["thigh"], "03301A01", "00B4FFFF", 100, out, port2=rig.paths["shank"]).start()
        with pytest.raises(RecorderError, match="is an MTi; a knee needs two MTis"):
            Recorder(rig.paths["thigh"], *MTI_IDS, 100, out).start()
    out.write_text("precious\n")
    with pytest.raises(RecorderError, match="s.csv: the file exists"):
        Recorder("/dev/null", *MTI_IDS, 100, out).start()
    assert out.read_text() == "precious\n"
    with pytest.raises(RecorderError, match="whole number of Hz"):
        Recorder("/dev/null", *MTI_IDS, 99.5, out)
    with pytest.raises(RecorderError, match="not a device id"):
        Recorder("/dev/null", "thigh", "00B4227C", 100, out)


def test_estimate_slot_shift():
    rng = np.random.default_rng(0)
    for speed, true_shift in ((1.0, 3), (20.0, -2), (10.0, 0)):
        tau = np.arange(200) / 100                                  # device seconds, 100 Hz
        b = 1 / speed
        t0 = 50.0
        ref_host = t0 + b * tau + rng.exponential(2e-4 * b, tau.size)
        # the other device's local slot k is the reference's slot k + true_shift
        oth_host = t0 + b * (tau + true_shift / 100) + rng.exponential(2e-4 * b, tau.size)
        k, resid, scale = estimate_slot_shift(np.c_[tau, ref_host], np.c_[tau, oth_host], 100)
        assert k == true_shift and abs(resid) < 0.1 and scale == pytest.approx(b, rel=1e-3)


def test_estimate_slot_shift_ignores_one_early_packet():
    # What the serial link does: every frame waits ~0.9 packet interval for the next frame's first byte
    # (look-ahead), except the reference's first one, which comes with the GoToMeasurement acknowledgement.
    # With the minimum as the envelope that one packet moved the reference's line by 0.9 sample
    # (measured on the device simulators: residual 0.2–0.45 sample for a true offset of exactly 1).
    rng = np.random.default_rng(1)
    tau = np.arange(150) / 100
    ref_host = 10.0 + tau + 0.0088 + rng.exponential(2e-4, tau.size)
    ref_host[0] = 10.0
    oth_host = 10.0 + tau + 0.01 + 0.0088 + rng.exponential(2e-4, tau.size)
    k, resid, scale = estimate_slot_shift(np.c_[tau, ref_host], np.c_[tau, oth_host], 100)
    assert k == 1 and abs(resid) < 0.1 and scale == pytest.approx(1.0, rel=1e-3)
