"""awinda_station: the known [V] steps, the inferred [I] and undocumented [U] ones, and their errors,
against a simulated Awinda station on a real pseudo-terminal."""

from __future__ import annotations

import pytest

from backend.devices import awinda as aw
from backend.devices.awinda_station import AwindaStation, MtwsNotConnected, NotAnAwindaMaster, UncertainStepError
from backend.devices.fake_device import FakeRig
from backend.devices.serial_link import XbusLink
from backend.devices.xbus import MID

pytestmark = pytest.mark.usefixtures("time_limit")

THIGH, SHANK = 0x00B4227B, 0x00B4227C


def test_station_sequence_and_stream(lunge):
    with FakeRig.awinda(lunge.recording, speed=20) as rig:
        dev = rig.devices["station"]
        with XbusLink(rig.paths["station"]) as link:
            st = AwindaStation(link)
            info = st.connect()
            assert (info.id_text, info.product_code, info.kind, info.firmware) == (
                "012005D6", "AW-A2", "Awinda station", (4, 6, 2))
            assert info.flow_control                      # firmware ≥ 4.2.1 (§1.2)
            assert st.request_configuration().device_ids == ()      # radio off: no MTw yet
            assert st.set_update_rate_guess(100) == 100
            st.enable_radio_uncertain(19)
            cfg = st.wait_for_mtws_guess([THIGH, SHANK], timeout=3)
            assert cfg.device_ids == (THIGH, SHANK) and st.bus_ids() == {THIGH: 1, SHANK: 2}
            st.start()
            st.start_recording_uncertain()
            seen: dict[int, list[int]] = {1: [], 2: []}
            indications = []
            while min(len(v) for v in seen.values()) < 100:
                for m in link.read_messages(0.5):
                    if m.mid == MID.MT_DATA2:
                        s = aw.decode_data_message(m)
                        assert s.snapshot.device_id == {1: THIGH, 2: SHANK}[m.bid]
                        assert -60 <= s.rssi <= -40 and not s.retransmitted
                        seen[m.bid].append(s.snapshot.frame)
                    elif m.mid == MID.MASTER_INDICATION:
                        indications.append(aw.decode_master_indication(m.payload).name)
            st.stop()
        assert dev.requests[-2:] == [MID.STOP_RECORDING, MID.GOTO_CONFIG]
        assert not dev.measuring and not dev.recording
    assert "recording started" in indications and "link statistics (guess)" in indications
    for frames in seen.values():                       # one shared frame counter, +1 per frame
        assert frames[:100] == list(range(dev.first_frame, dev.first_frame + 100))


def test_uncertain_step_errors_name_the_step(lunge):
    with FakeRig.awinda(lunge.recording, fail={MID.ENABLE_MASTER: 4}) as rig:
        with XbusLink(rig.paths["station"]) as link:
            st = AwindaStation(link)
            st.connect()
            with pytest.raises(UncertainStepError) as ei:
                st.enable_radio_uncertain(19)
            msg = str(ei.value)
            assert ei.value.step == "enable radio"
            assert "did not accept the step 'enable radio' (EnableMaster 0xB2 13)" in msg
            assert "device error 4 (0x04): message invalid or not implemented" in msg
            assert "not publicly documented" in msg
            with pytest.raises(UncertainStepError, match="'set update rate'.*device error 33"):
                st.set_update_rate_guess(33)           # not a rate of the simulated station
            with pytest.raises(MtwsNotConnected, match="MTw 00B4227B, 00B4227C did not connect .* within 0.3 s "
                                                       r"\(connected: none\)"):
                st.wait_for_mtws_guess([THIGH, SHANK], timeout=0.3, poll_s=0.1)
            with pytest.raises(ValueError, match="radio channel must be 11..25"):
                st.enable_radio_uncertain(26)


def test_an_mti_is_not_a_station(lunge):
    with FakeRig.mti_pair(lunge.recording, segments=("thigh",)) as rig:
        with XbusLink(rig.paths["thigh"]) as link:
            with pytest.raises(NotAnAwindaMaster, match="device 03301A01 is not an Awinda station or dongle"):
                AwindaStation(link).connect()


def test_retransmissions_fill_live_losses(lunge):
    with FakeRig.awinda(lunge.recording, speed=20, loss=0.05, seed=7) as rig:
        dev = rig.devices["station"]
        with XbusLink(rig.paths["station"]) as link:
            st = AwindaStation(link)
            st.connect()
            st.set_update_rate_guess(100)
            st.enable_radio_uncertain(11)
            st.wait_for_mtws_guess([THIGH, SHANK], timeout=3)
            st.start()
            st.start_recording_uncertain()
            live, retx = set(), set()
            while len(live) < 400:
                for m in link.read_messages(0.5):
                    s = aw.decode_data_message(m) if m.mid == MID.MT_DATA2 else None
                    if s is not None and m.bid == 1:
                        (retx if s.retransmitted else live).add(s.snapshot.frame - dev.first_frame)
            st.stop()
    dropped = {j for j in dev.stats.dropped["thigh"] if j < 400}
    assert dropped and not (dropped & live)
    # every live loss while recording (retransmitted 3..20 frames later) came back as a retransmission;
    # losses before StartRecording did not
    while_recording = {j for j in dropped if dev.recording_started_index <= j < max(live) - 25}
    assert while_recording and while_recording <= retx
    assert not ({j for j in dropped if j < dev.recording_started_index} & retx)
