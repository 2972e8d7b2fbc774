"""serial_link: USB-id discovery, request/ack, device errors and baud-rate detection over a real
pseudo-terminal with real pyserial (the device end is backend.devices.fake_device)."""

from __future__ import annotations

import os
import tempfile
import types

import pytest

from backend.devices.fake_device import FakeRig
from backend.devices.serial_link import (
    BAUD_RATES,
    BaudRateNotFound,
    DeviceReplyError,
    LinkTimeout,
    PortOpenError,
    XbusLink,
    find_xsens_ports,
    is_xsens_usb,
    wants_flow_control,
)
from backend.devices.xbus import MID, decode_device_id

pytestmark = pytest.mark.usefixtures("time_limit")


def _port(device, vid, pid):
    return types.SimpleNamespace(device=device, vid=vid, pid=pid, serial_number=None, description="")


def test_discovery_by_usb_ids():
    ports = [_port("/dev/ttyUSB3", 0x2639, 0x0101), _port("/dev/ttyUSB0", 0x2639, 0x0301),
             _port("/dev/ttyUSB1", 0x0403, 0x6001),          # a plain FTDI cable: not Xsens
             _port("/dev/ttyUSB2", 0x0403, 0xD38D), _port("/dev/ttyUSB4", 0x2639, 0x0100),   # body pack: excluded
             _port("/dev/ttyS0", None, None), _port("/dev/ttyUSB5", 0x2639, 0x0999)]
    found = find_xsens_ports(ports)
    assert [p.device for p in found] == ["/dev/ttyUSB0", "/dev/ttyUSB2", "/dev/ttyUSB3", "/dev/ttyUSB5"]
    assert [p.product for p in found] == ["MTi USB converter", "Awinda Station (FTDI)", "Awinda Station",
                                          "Xsens device (PID 0999)"]
    assert [p.is_awinda_master for p in found] == [False, True, True, False]
    assert is_xsens_usb(0x0403, 0xD388) and is_xsens_usb(0x0403, 0xD38F) and not is_xsens_usb(0x0403, 0xD390)
    find_xsens_ports()        # the real system list works (on this machine: no Xsens hardware)


def test_flow_control_rule():
    assert wants_flow_control(0x012005D6, (4, 2, 1)) and not wants_flow_control(0x012005D6, (4, 2, 0))
    assert wants_flow_control(0x01210001, (4, 3, 2), (2, 3)) and not wants_flow_control(0x01210001, (4, 3, 2), (2, 2))
    assert not wants_flow_control(0x03301A01, (9, 9, 9)) and not wants_flow_control(0x012005D6, None)


def test_open_error_names_the_port():
    missing = os.path.join(tempfile.mkdtemp(), "ttyUSB9")
    with pytest.raises(PortOpenError, match="ttyUSB9: cannot open the serial port"):
        XbusLink(missing).open()


def test_request_ack_and_raw_sink(lunge):
    got = bytearray()
    with FakeRig.mti_pair(lunge.recording, segments=("thigh",)) as rig:
        with XbusLink(rig.paths["thigh"], raw_sink=got.extend) as link:
            assert link.request(MID.GOTO_CONFIG).mid == MID.GOTO_CONFIG_ACK
            did = link.request(MID.REQ_DID)
            assert decode_device_id(did.payload) == 0x03301A01
    # the raw sink saw exactly the device's bytes: GoToConfigAck then DeviceID (§2.2 frames)
    assert bytes(got) == bytes.fromhex("FA FF 31 00 D0") + bytes.fromhex("FA FF 01 04 03 30 1A 01") + bytes(
        [(-(0xFF + 0x01 + 0x04 + 0x03 + 0x30 + 0x1A + 0x01)) & 0xFF])


def test_device_error_names_the_command(lunge):
    with FakeRig.mti_pair(lunge.recording, segments=("thigh",), fail={0x1C: 33}) as rig:
        with XbusLink(rig.paths["thigh"]) as link:
            with pytest.raises(DeviceReplyError) as ei:
                link.request(MID.REQ_PRODUCT_CODE, who="the thigh MTi")
            # an unknown request is answered with Error 4 (FA FF 42 01 04 BA)
            with pytest.raises(DeviceReplyError, match="refused MID 0x77: device error 4 .*not implemented"):
                link.request(0x77)
    e = ei.value
    assert (e.command, e.code) == ("ReqProductCode", 33)
    assert str(e) == (f"{rig.paths['thigh']}: the thigh MTi refused ReqProductCode: device error 33 (0x21): "
                      f"invalid parameter")


def test_timeout_names_the_command(lunge):
    # the device runs at 921600 baud, the host stays at 115200: nothing intelligible comes back
    with FakeRig.mti_pair(lunge.recording, segments=("thigh",), baudrate=921600) as rig:
        with XbusLink(rig.paths["thigh"], 115200) as link:
            with pytest.raises(LinkTimeout, match=r"no answer to GoToConfig within 0.2 s \(2 attempts\)"):
                link.request(MID.GOTO_CONFIG, timeout=0.2, retries=1)


def test_baud_rate_detection(lunge):
    assert BAUD_RATES[:3] == (115200, 2000000, 921600)          # XDA's order (§1.2)
    with FakeRig.mti_pair(lunge.recording, segments=("thigh",), baudrate=921600) as rig:
        with XbusLink(rig.paths["thigh"]) as link:
            baud, device_id = link.detect_baudrate(timeout=0.15)
            assert (baud, device_id) == (921600, 0x03301A01)
            assert link.request(MID.REQ_DID).payload == bytes.fromhex("03301A01")
        with XbusLink(rig.paths["thigh"]) as link:
            with pytest.raises(BaudRateNotFound, match="no Xsens device answered at any baud rate"):
                link.detect_baudrate([9600, 19200], timeout=0.1)
