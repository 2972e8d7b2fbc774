"""The Awinda station / dongle as an Xbus master: the host-side command sequence.

What is known and what is not (§6, §13 of the protocol reference) decides how each step is written:

* **Known [V]** — plain methods: baud-rate detection with GoToConfig/ReqDID, the device-id check
  (Awinda2 station ``(id & 0x8FFF0000) == 0x01200000``, dongle ``0x01210000``, §6.2), ReqProductCode,
  ReqFWRev, ReqHardwareVersion, RTS/CTS for the firmware XDA enables it for (§1.2), ReqConfiguration
  (master + device list; bus id k = the k-th device, §6.3), GoToMeasurement, GoToConfig, and the data
  stream itself (``FA <bid> 36 35 C8 10 …``, decoded by :mod:`backend.devices.awinda`).
* **Inferred [I]** — methods whose names end in ``_guess``: the update rate is set with
  SetOutputConfiguration ``[(0xC810, rate)]`` (that ack is what MT Manager logs), and the MTws that have
  connected over the radio appear in the Configuration's device list.
* **Unknown [U]** — methods whose names end in ``_uncertain``: the payloads of EnableMaster ``0xB2``
  (radio channel), DisableMaster ``0xB4``, StartRecording ``0xCC`` / StopRecording ``0xCE`` (needed for
  retransmissions) are not public (§13.1).  They send the simplest plausible payload and, if the station
  refuses or ignores it, raise :class:`UncertainStepError`, which names the step, the bytes sent and the
  station's own error, so that a user sees exactly which undocumented step failed.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass

from backend.devices import awinda as aw
from backend.devices import mtdata2 as md
from backend.devices.mti import DeviceInfo
from backend.devices.serial_link import DeviceReplyError, LinkError, LinkTimeout, XbusLink, wants_flow_control
from backend.devices.xbus import (
    MID,
    Configuration,
    Message,
    XbusError,
    decode_configuration,
    decode_device_id,
    decode_firmware_rev,
    decode_output_configuration,
    decode_product_code,
    encode_output_configuration,
    format_device_id,
)

RADIO_CHANNELS = range(11, 26)          # IEEE 802.15.4 channels XDA accepts (§6.1)
DEFAULT_RADIO_CHANNEL = 19              # the XDA MTw example's channel


class NotAnAwindaMaster(LinkError):
    """The device on the port is not an Awinda station or dongle."""


class UncertainStepError(LinkError):
    """An undocumented or inferred step of the Awinda host protocol failed.

    ``step``: its name (``"enable radio"``, …); ``sent``: the request bytes' description; ``reason``: the
    station's error text or "no answer".
    """

    def __init__(self, port: str, step: str, sent: str, reason: str, hint: str = "") -> None:
        msg = (f"{port}: the Awinda station did not accept the step '{step}' ({sent}): {reason}. "
               f"This step is not publicly documented (Xsens reference §13), so genulab's guess of its "
               f"message may be wrong for this station")
        super().__init__(msg + (f"; {hint}" if hint else ""))
        self.port = port
        self.step = step
        self.sent = sent
        self.reason = reason


class MtwsNotConnected(LinkError):
    """The MTws asked for did not appear in the station's device list in time."""


@dataclass(frozen=True)
class StationInfo(DeviceInfo):
    hardware: tuple[int, ...] | None = None
    flow_control: bool = False

    @property
    def kind(self) -> str:
        if aw.is_awinda_station_id(self.device_id):
            return "Awinda station"
        if aw.is_awinda_dongle_id(self.device_id):
            return "Awinda dongle"
        return "Awinda master"


class AwindaStation:
    """An Awinda2 station or dongle behind an :class:`XbusLink`.  Typical use::

        st = AwindaStation(XbusLink("/dev/ttyUSB0").open())
        st.connect()                                   # [V]
        st.set_update_rate_guess(100)                  # [I]
        st.enable_radio_uncertain(19)                  # [U]
        cfg = st.wait_for_mtws_guess([0x00B4227B, 0x00B4227C])   # [I]
        st.start()                                     # [V] GoToMeasurement
        st.start_recording_uncertain()                 # [U] retransmissions on
        ...
        st.stop()                                      # [U] StopRecording, [V] GoToConfig
    """

    def __init__(self, link: XbusLink, *, name: str = "the Awinda station") -> None:
        self.link = link
        self.name = name
        self.info: StationInfo | None = None
        self.configuration: Configuration | None = None
        self.update_rate: float | None = None
        self.recording = False
        self.radio_channel: int | None = None

    # ---------------------------------------------------------------------------------------- [V]
    def connect(self, *, detect_baudrate: bool = True) -> StationInfo:
        """Baud rate, GoToConfig, ReqDID (must be an Awinda master), product code, firmware, hardware;
        switches RTS/CTS on where XDA does."""
        link = self.link
        if detect_baudrate:
            link.detect_baudrate()
        else:
            self._req(MID.GOTO_CONFIG)
        info = self.identify()
        if info.flow_control:
            link.set_flow_control(True)
        return info

    def identify(self) -> StationInfo:
        did = decode_device_id(self._req(MID.REQ_DID).payload)
        if not (aw.is_awinda_station_id(did) or aw.is_awinda_dongle_id(did)):
            raise NotAnAwindaMaster(f"{self.link.port}: device {format_device_id(did)} is not an Awinda station or "
                                    f"dongle (their ids are 0120xxxx / 0121xxxx)")
        product = decode_product_code(self._req(MID.REQ_PRODUCT_CODE).payload)
        fw = self._optional(MID.REQ_FW_REV, decode_firmware_rev)
        hw = self._optional(MID.REQ_HARDWARE_VERSION, lambda p: tuple(p[:2]) if len(p) >= 2 else None)
        self.info = StationInfo(self.link.port, self.link.baudrate or 0, did, product, fw, hw,
                                wants_flow_control(did, fw, hw))
        return self.info

    def request_configuration(self) -> Configuration:
        """ReqConfiguration → the master id, period and device list (bus id k = k-th device)."""
        msg = self._req(MID.REQ_CONFIGURATION)
        try:
            self.configuration = decode_configuration(msg.payload)
        except XbusError as exc:
            raise LinkError(f"{self.link.port}: unreadable Configuration from {self.name} ({exc})") from None
        return self.configuration

    def bus_ids(self) -> dict[int, int]:
        """``{device id: bus id}`` from the last Configuration (§6.3: bus id k = k-th device, from 1)."""
        cfg = self.configuration
        return {} if cfg is None else {d: k + 1 for k, d in enumerate(cfg.device_ids)}

    def start(self) -> None:
        """GoToMeasurement; MTw data (``FA <bid> 36 …``) follows."""
        self.link.discard_backlog()
        self._req(MID.GOTO_MEASUREMENT)

    def stop(self) -> None:
        """Stop recording (if it was started) and GoToConfig."""
        try:
            if self.recording:
                self.stop_recording_uncertain()
        finally:
            self._req(MID.GOTO_CONFIG, timeout=0.5)

    # ---------------------------------------------------------------------------------------- [I]
    def set_update_rate_guess(self, rate_hz: int) -> float:
        """INFERRED [I] (§6.3): SetOutputConfiguration ``[(0xC810 AwindaSnapshot, rate)]``; the ack is
        what MT Manager logs.  Returns the applied rate.  Which rates a network allows depends on the
        number of MTws (§7, the table is unknown)."""
        rate = int(rate_hz)
        if rate != rate_hz or not (1 <= rate <= 0xFFFE):
            raise ValueError(f"the Awinda update rate must be a whole number of Hz, not {rate_hz!r}")
        payload = encode_output_configuration([(md.AWINDA_SNAPSHOT, rate)])
        sent = f"SetOutputConfiguration AwindaSnapshot@{rate} Hz"
        try:
            ack = self.link.request(MID.SET_OUTPUT_CONFIGURATION, payload, who=self.name,
                                    command="SetOutputConfiguration")
        except (DeviceReplyError, LinkTimeout) as exc:
            raise UncertainStepError(self.link.port, "set update rate", sent, _why(exc),
                                     "the rates a station allows depend on the number of MTws") from None
        try:
            applied = aw.update_rate_from_output_configuration_guess(decode_output_configuration(ack.payload))
        except XbusError:
            applied = None
        if applied != rate:
            raise UncertainStepError(self.link.port, "set update rate", sent,
                                     f"it acknowledged {ack.payload.hex(' ') or 'an empty configuration'}")
        self.update_rate = applied
        return applied

    def wait_for_mtws_guess(self, device_ids: Iterable[int], timeout: float = 20.0, poll_s: float = 0.25
                            ) -> Configuration:
        """INFERRED [I] (§13.1: how MTw connections are signalled is unknown): poll ReqConfiguration until
        every id in ``device_ids`` is in the device list.  Raises :class:`MtwsNotConnected` naming the
        missing and the present MTws."""
        want = [int(d) for d in device_ids]
        deadline = time.monotonic() + timeout
        while True:
            cfg = self.request_configuration()
            missing = [d for d in want if d not in cfg.device_ids]
            if not missing:
                return cfg
            if time.monotonic() >= deadline:
                seen = ", ".join(format_device_id(d) for d in cfg.device_ids) or "none"
                raise MtwsNotConnected(
                    f"{self.link.port}: MTw {', '.join(format_device_id(d) for d in missing)} did not connect to "
                    f"{self.name} within {timeout:g} s (connected: {seen}); are they switched on, undocked and "
                    f"in range?")
            time.sleep(poll_s)

    # ---------------------------------------------------------------------------------------- [U]
    def enable_radio_uncertain(self, channel: int = DEFAULT_RADIO_CHANNEL) -> None:
        """UNKNOWN [U] (§13.1): EnableMaster ``0xB2`` with the channel as one byte (XDA's
        ``enableRadio(channel)`` takes 11..25).  The real encoding is not public."""
        if channel not in RADIO_CHANNELS:
            raise ValueError(f"radio channel must be 11..25, not {channel}")
        self._uncertain("enable radio", MID.ENABLE_MASTER, bytes((channel,)), f"EnableMaster 0xB2 {channel:02X}")
        self.radio_channel = channel

    def disable_radio_uncertain(self) -> None:
        """UNKNOWN [U]: DisableMaster ``0xB4`` with an empty payload."""
        self._uncertain("disable radio", MID.DISABLE_MASTER, b"", "DisableMaster 0xB4 (empty)")
        self.radio_channel = None

    def start_recording_uncertain(self) -> None:
        """UNKNOWN [U]: StartRecording ``0xCC`` with an empty payload — recording state turns the MTws'
        retransmissions on (XDA ``XDS_Recording``)."""
        self._uncertain("start recording (retransmissions)", MID.START_RECORDING, b"",
                        "StartRecording 0xCC (empty)")
        self.recording = True

    def stop_recording_uncertain(self) -> None:
        """UNKNOWN [U]: StopRecording ``0xCE`` with an empty payload."""
        self.recording = False
        self._uncertain("stop recording", MID.STOP_RECORDING, b"", "StopRecording 0xCE (empty)", timeout=0.5)

    # ---------------------------------------------------------------------------------------- helpers
    def _req(self, mid: int, payload: bytes = b"", *, timeout: float = 1.0) -> Message:
        return self.link.request(mid, payload, timeout=timeout, who=self.name)

    def _optional(self, mid: int, decode):
        try:
            return decode(self._req(mid).payload)
        except (DeviceReplyError, XbusError):
            return None

    def _uncertain(self, step: str, mid: int, payload: bytes, sent: str, timeout: float = 1.0) -> Message:
        try:
            return self._req(mid, payload, timeout=timeout)
        except (DeviceReplyError, LinkTimeout) as exc:
            raise UncertainStepError(self.link.port, step, sent, _why(exc)) from None


def _why(exc: Exception) -> str:
    if isinstance(exc, DeviceReplyError):
        return f"device error {exc.code} (0x{exc.code:02X}): {exc.text}"
    return "no answer"


__all__ = ["RADIO_CHANNELS", "DEFAULT_RADIO_CHANNEL", "NotAnAwindaMaster", "UncertainStepError", "MtwsNotConnected",
           "StationInfo", "AwindaStation"]
