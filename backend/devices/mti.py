"""A stand-alone Xsens MTi on a serial port: the configuration sequence and MTData2 streaming.

The host sequence is §5.7 of the protocol reference (all steps [V]: ETHZ, EINRIDE, ETHZ issue #32)::

    GoToConfig (0x30)              -> 0x31
    ReqDID (0x00)                  -> 0x01 + u32
    ReqProductCode (0x1C)          -> 0x1D + 20 ASCII
    ReqFWRev (0x12)                -> 0x13 + 3 or 11 B
    ReqConfiguration (0x0C)        -> 0x0D (optional: only logged, so the raw log starts like an .mtb)
    SetOutputConfiguration (0xC0)  -> 0xC1 + the configuration actually applied
    GoToMeasurement (0x10)         -> 0x11, then MTData2 (0x36)
    GoToConfig (0x30)              -> 0x31 (stop)

The output configuration is PacketCounter and SampleTimeFine with every packet (frequency 0xFFFF) and
Acceleration and RateOfTurn at the chosen rate, in one number format (Float32 unless asked otherwise).
The applied configuration in the ack is checked: a device that applied another rate is an error, not a
silent surprise.

Samples: :class:`MtiSample` with the raw PacketCounter (u16) and SampleTimeFine (u32, 10 kHz ticks),
acceleration in m/s² and rate of turn in rad/s, both in the sensor frame (floats as decoded).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from backend.devices import mtdata2 as md
from backend.devices.serial_link import DeviceReplyError, LinkError, XbusLink
from backend.devices.xbus import (
    MID,
    Message,
    XbusError,
    decode_configuration,
    decode_device_id,
    decode_error,
    decode_firmware_rev,
    decode_output_configuration,
    decode_product_code,
    encode_output_configuration,
    format_device_id,
)

EVERY_PACKET = 0xFFFF               # output frequency "max / every packet" (§3.2)
STF_HZ = 10_000                     # SampleTimeFine ticks per second (§5.3, §7)
MAX_RATE_HZ = 2000                  # the highest rate any MTi offers; the device itself decides below it


class ConfigurationMismatch(LinkError):
    """The device acknowledged an output configuration other than the one requested."""


@dataclass(frozen=True)
class DeviceInfo:
    """What a device said about itself during connection."""

    port: str
    baudrate: int
    device_id: int
    product_code: str = ""
    firmware: tuple[int, ...] | None = None

    @property
    def id_text(self) -> str:
        return format_device_id(self.device_id)

    @property
    def is_wireless_master(self) -> bool:
        """An Awinda2 station, dongle, OEM board or sync station (§6.2: GPL 0x01, TYPEH 0x2, any TYPEL)."""
        return (self.device_id & 0x8FF00000) == 0x01200000


@dataclass(frozen=True, slots=True)
class MtiSample:
    """One MTData2 packet of the configured output."""

    packet_counter: int              # u16, wraps at 65536
    sample_time_fine: int            # u32, 10 kHz ticks, wraps at 2**32
    acc: tuple[float, float, float]  # m/s², sensor frame
    gyr: tuple[float, float, float]  # rad/s, sensor frame


def output_configuration(rate_hz: int, number_format: md.NumberFormat | int = md.NumberFormat.FLOAT32
                         ) -> list[tuple[int, int]]:
    """The requested output: ``[(XDI, frequency)]`` — PacketCounter and SampleTimeFine with every packet,
    Acceleration and RateOfTurn at ``rate_hz`` in ``number_format`` (ENU bits 0: sensor-frame data)."""
    rate = int(rate_hz)
    if rate != rate_hz or not (1 <= rate <= MAX_RATE_HZ):
        raise ValueError(f"the MTi output rate must be a whole number of Hz in 1..{MAX_RATE_HZ}, not {rate_hz!r}")
    return [(md.PACKET_COUNTER, EVERY_PACKET), (md.SAMPLE_TIME_FINE, EVERY_PACKET),
            (md.xdi_for("Acceleration", number_format), rate), (md.xdi_for("RateOfTurn", number_format), rate)]


def check_applied(requested: list[tuple[int, int]], applied: list[tuple[int, int]], port: str) -> None:
    """Raise :class:`ConfigurationMismatch` unless every requested item was applied at its frequency
    (a requested 0xFFFF accepts any frequency the device reports)."""
    got = {xdi: f for xdi, f in applied}
    for xdi, freq in requested:
        if xdi not in got:
            raise ConfigurationMismatch(f"{port}: the device did not apply {md.xdi_name(xdi)} "
                                        f"(XDI 0x{xdi:04X}); it applied "
                                        + (", ".join(f"{md.xdi_name(x)}@{f}" for x, f in applied) or "nothing"))
        if freq != EVERY_PACKET and got[xdi] != freq:
            raise ConfigurationMismatch(f"{port}: the device applied {md.xdi_name(xdi)} at {got[xdi]} Hz, not "
                                        f"the requested {freq} Hz (this model does not support that rate)")


def decode_sample(payload: bytes) -> MtiSample | None:
    """An :class:`MtiSample` from an MTData2 payload, or None when a needed item is missing.
    Raises :class:`~backend.devices.mtdata2.MTData2Error` for a malformed payload."""
    pc = stf = acc = gyr = None
    for it in md.decode_mtdata2(payload):
        t = it.type_id
        if t == md.PACKET_COUNTER:
            pc = it.value
        elif t == md.SAMPLE_TIME_FINE:
            stf = it.value
        elif t == md.ACCELERATION:
            acc = it.value
        elif t == md.RATE_OF_TURN:
            gyr = it.value
    if pc is None or stf is None or acc is None or gyr is None:
        return None
    return MtiSample(pc, stf, acc, gyr)


@dataclass
class StreamEvents:
    """What arrived besides data while streaming: device errors/warnings and undecodable payloads."""

    errors: list[str] = field(default_factory=list)
    bad_payloads: int = 0
    other_messages: int = 0


class Mti:
    """An MTi behind an :class:`XbusLink`.  Typical use::

        link = XbusLink("/dev/ttyUSB0").open()
        mti = Mti(link)
        info = mti.connect()              # baud rate, GoToConfig, ReqDID, product code, firmware
        mti.configure(100)                # SetOutputConfiguration (+ checks the applied config)
        mti.start()                       # GoToMeasurement
        samples = mti.read_samples(0.1)   # MTData2 → MtiSample
        mti.stop()                        # GoToConfig
    """

    def __init__(self, link: XbusLink, *, name: str = "the MTi") -> None:
        self.link = link
        self.name = name
        self.info: DeviceInfo | None = None
        self.applied: list[tuple[int, int]] = []
        self.events = StreamEvents()

    def connect(self, *, detect_baudrate: bool = True) -> DeviceInfo:
        """GoToConfig and ReqDID (detecting the baud rate unless told not to), ReqProductCode, ReqFWRev."""
        link = self.link
        if detect_baudrate:
            baud, _ = link.detect_baudrate()
        else:
            baud = link.baudrate or 0
            self._req(MID.GOTO_CONFIG)
        return self.identify(baud)

    def identify(self, baud: int | None = None) -> DeviceInfo:
        """ReqDID, ReqProductCode and ReqFWRev (the device must be in Config state)."""
        did = decode_device_id(self._req(MID.REQ_DID).payload)
        product = decode_product_code(self._req(MID.REQ_PRODUCT_CODE).payload)
        try:
            fw: tuple[int, ...] | None = decode_firmware_rev(self._req(MID.REQ_FW_REV).payload)
        except (DeviceReplyError, XbusError):
            fw = None                   # optional: some devices do not implement it
        self.info = DeviceInfo(self.link.port, baud or self.link.baudrate or 0, did, product, fw)
        return self.info

    def request_configuration(self):
        """ReqConfiguration (0x0C → 0x0D); None if the device does not implement it (Error 4)."""
        try:
            return decode_configuration(self._req(MID.REQ_CONFIGURATION).payload)
        except (DeviceReplyError, XbusError):
            return None

    def configure(self, rate_hz: int, number_format: md.NumberFormat | int = md.NumberFormat.FLOAT32
                  ) -> list[tuple[int, int]]:
        """SetOutputConfiguration; returns the applied configuration (checked against the request)."""
        want = output_configuration(rate_hz, number_format)
        ack = self._req(MID.SET_OUTPUT_CONFIGURATION, encode_output_configuration(want), timeout=2.0,
                        command="SetOutputConfiguration")
        try:
            applied = decode_output_configuration(ack.payload)
        except XbusError as exc:
            raise ConfigurationMismatch(f"{self.link.port}: unreadable OutputConfiguration ack ({exc})") from None
        check_applied(want, applied, self.link.port)
        self.applied = applied
        return applied

    def start(self) -> None:
        """GoToMeasurement; data older than the ack is discarded."""
        self.link.discard_backlog()
        self._req(MID.GOTO_MEASUREMENT)

    def stop(self) -> None:
        """GoToConfig (the device stops streaming)."""
        self._req(MID.GOTO_CONFIG, timeout=0.5)

    def _req(self, mid: int, payload: bytes = b"", *, timeout: float = 1.0, command: str | None = None) -> Message:
        return self.link.request(mid, payload, timeout=timeout, who=self.name, command=command)

    def samples_from(self, messages: list[Message]) -> list[MtiSample]:
        """The samples in ``messages``; device Error/Warning messages are kept in :attr:`events`."""
        out = []
        ev = self.events
        for m in messages:
            if m.mid == MID.MT_DATA2:
                try:
                    s = decode_sample(m.payload)
                except md.MTData2Error:
                    ev.bad_payloads += 1
                    continue
                if s is None:
                    ev.bad_payloads += 1
                else:
                    out.append(s)
            elif m.mid in (MID.ERROR, MID.WARNING):
                try:
                    ev.errors.append(f"{self.link.port}: {self.name} reported {decode_error(m.payload)}")
                except XbusError:
                    ev.errors.append(f"{self.link.port}: {self.name} sent an empty {m.name} message")
            else:
                ev.other_messages += 1
        return out

    def read_samples(self, timeout: float) -> list[MtiSample]:
        return self.samples_from(self.link.read_messages(timeout))


__all__ = ["EVERY_PACKET", "STF_HZ", "ConfigurationMismatch", "DeviceInfo", "MtiSample", "output_configuration",
           "check_applied", "decode_sample", "StreamEvents", "Mti"]
