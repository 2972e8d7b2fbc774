"""mti: the §5.7 host sequence against a simulated MTi on a real pseudo-terminal, the applied-configuration
check, and MTData2 → samples."""

from __future__ import annotations

import numpy as np
import pytest

from backend.devices import mtdata2 as md
from backend.devices.fake_device import FakeRig
from backend.devices.mti import ConfigurationMismatch, Mti, check_applied, decode_sample, output_configuration
from backend.devices.serial_link import DeviceReplyError, XbusLink
from backend.devices.xbus import MID, encode_output_configuration

pytestmark = pytest.mark.usefixtures("time_limit")


def test_output_configuration_bytes():
    cfg = output_configuration(100)
    assert cfg == [(0x1020, 0xFFFF), (0x1060, 0xFFFF), (0x4020, 100), (0x8020, 100)]
    # the same items as the §2.2 example frame, without the quaternion
    assert encode_output_configuration(cfg) == bytes.fromhex("10 20 FF FF 10 60 FF FF 40 20 00 64 80 20 00 64")
    assert output_configuration(400, md.NumberFormat.FP1632)[2:] == [(0x4022, 400), (0x8022, 400)]
    for bad in (0, 120.5, 5000):
        with pytest.raises(ValueError, match="whole number of Hz"):
            output_configuration(bad)


def test_check_applied():
    want = output_configuration(100)
    check_applied(want, [(0x1020, 0xFFFF), (0x1060, 0xFFFF), (0x4020, 100), (0x8020, 100)], "p")
    with pytest.raises(ConfigurationMismatch, match="applied Acceleration at 50 Hz, not the requested 100 Hz"):
        check_applied(want, [(0x1020, 0xFFFF), (0x1060, 0xFFFF), (0x4020, 50), (0x8020, 100)], "p")
    with pytest.raises(ConfigurationMismatch, match="did not apply RateOfTurn"):
        check_applied(want, [(0x1020, 0xFFFF), (0x1060, 0xFFFF), (0x4020, 100)], "p")


def test_decode_sample_reference_frame():
    # §5.6's synthetic frame: PacketCounter 1234, SampleTimeFine 123456789, Acc, Gyr, Quat (ignored)
    payload = bytes.fromhex(
        "10 20 02 04 D2 10 60 04 07 5B CD 15 40 20 0C 3D CC CC CD BE 4C CC CD 41 1C F5 C3"
        " 80 20 0C 3C 23 D7 0A 3C A3 D7 0A BC F5 C2 8F 20 10 10 3F 80 00 00 00 00 00 00 00 00 00 00 00 00 00 00")
    s = decode_sample(payload)
    assert (s.packet_counter, s.sample_time_fine) == (1234, 123456789)
    assert np.allclose(s.acc, (0.1, -0.2, 9.81), atol=1e-6) and np.allclose(s.gyr, (0.01, 0.02, -0.03), atol=1e-8)
    assert decode_sample(payload[:27]) is None            # no RateOfTurn: not a sample


@pytest.mark.parametrize("fmt", [md.NumberFormat.FLOAT32, md.NumberFormat.FP1632, md.NumberFormat.FLOAT64])
def test_configure_and_stream(lunge, fmt):
    rec = lunge.recording
    with FakeRig.mti_pair(rec, segments=("shank",), speed=20) as rig:
        dev = rig.devices["shank"]
        with XbusLink(rig.paths["shank"]) as link:
            mti = Mti(link)
            info = mti.connect()
            assert (info.id_text, info.product_code, info.firmware, info.baudrate) == (
                "03301A02", "MTi-3-8A7G6", (1, 12, 0), 115200)
            assert not info.is_wireless_master
            assert mti.request_configuration().device_ids == (0x03301A02,)
            applied = mti.configure(100, fmt)
            assert applied == output_configuration(100, fmt)
            mti.start()
            samples = []
            while len(samples) < 300:
                samples += mti.read_samples(0.5)
            mti.stop()
        # the §5.7 sequence, in order (baud-rate detection = GoToConfig + ReqDID, then the identification)
        assert dev.requests == [MID.GOTO_CONFIG, MID.REQ_DID, MID.REQ_DID, MID.REQ_PRODUCT_CODE, MID.REQ_FW_REV,
                                MID.REQ_CONFIGURATION, MID.SET_OUTPUT_CONFIGURATION, MID.GOTO_MEASUREMENT,
                                MID.GOTO_CONFIG]
    pc = np.array([s.packet_counter for s in samples])
    stf = np.array([s.sample_time_fine for s in samples], dtype=np.int64)
    assert np.all(np.diff(pc) % 65536 == 1)                       # +1 per packet, wrapping at 2**16
    assert np.all(np.diff(stf) % 2 ** 32 == 100)                  # 10 kHz ticks at 100 Hz, wrapping at 2**32
    first = (pc[0] - dev.pc0) % 65536
    want = np.hstack([rec.shank_acc, rec.shank_gyr])[first:first + len(samples)]
    got = np.array([s.acc + s.gyr for s in samples])
    assert np.abs(got - np.array(md.quantize(want.ravel(), fmt)).reshape(want.shape)).max() == 0.0


def test_refused_rate_is_a_clear_error(lunge):
    with FakeRig.mti_pair(lunge.recording, segments=("thigh",)) as rig:
        with XbusLink(rig.paths["thigh"]) as link:
            mti = Mti(link, name="the thigh MTi")
            mti.connect()
            with pytest.raises(DeviceReplyError, match="the thigh MTi refused SetOutputConfiguration: device "
                                                       "error 33 .0x21.: invalid parameter"):
                mti.configure(1000)                # above the simulated MTi's 400 Hz
            assert mti.configure(400)[2] == (0x4020, 400)
