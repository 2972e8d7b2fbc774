"""Xbus over a serial port (pyserial): port discovery by USB id, opening, baud-rate auto-detection,
request → acknowledge with time-outs, and device Error messages as exceptions that name the command.

Section numbers (§) refer to ``shared/reference/xsens-protocol-and-formats.md``.

* Discovery (§1.1): Xsens VID ``0x2639`` with any PID except ``0x0100`` (body pack), or the FTDI VID
  ``0x0403`` with PID ``0xD388..0xD38F`` (older Xsens hardware) — the rule of XDA's
  ``Scanner::isXsensUsbDevice``.
* Serial settings (§1.2): 8N1, no parity.  Baud rates are tried in XDA's auto-detect order
  (:data:`BAUD_RATES`); the Awinda station/dongle baud rate is not documented, so it is always detected.
  RTS/CTS flow control is switched on for the Awinda masters and firmware that XDA enables it for
  (:func:`wants_flow_control`).
* Every exception here is a :class:`LinkError` whose ``str()`` is one line for the user, naming the port
  and, for a refused or unanswered request, the command.

A device answers a request with ``MID + 1`` or with Error ``0x42`` (§3.1, §3.4).  Messages that arrive
while a request waits for its answer (streamed MTData2, indications) are kept, in order, for
:meth:`XbusLink.read_messages`.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import serial
from serial.tools import list_ports

from backend.devices.xbus import (
    BID_MASTER,
    MAX_PAYLOAD,
    MID,
    Message,
    XbusParser,
    decode_device_id,
    decode_error,
    encode_frame,
    mid_name,
)

XSENS_VID = 0x2639
FTDI_VID = 0x0403
BODY_PACK_PID = 0x0100

#: Known products (§1.1).  Any other Xsens-VID PID is still accepted, as XDA does.
USB_PRODUCTS: dict[tuple[int, int], str] = {
    (XSENS_VID, 0x0101): "Awinda Station",
    (XSENS_VID, 0x0102): "Awinda USB dongle",
    (XSENS_VID, 0x0200): "MTw (USB cable / dock)",
    (XSENS_VID, 0x0300): "MT development board",
    (XSENS_VID, 0x0301): "MTi USB converter",
    (XSENS_VID, 0xD00D): "Xsens USB-serial converter",
    (XSENS_VID, 0x0001): "MTi-10", (XSENS_VID, 0x0002): "MTi-20", (XSENS_VID, 0x0003): "MTi-30",
    (XSENS_VID, 0x0011): "MTi-100", (XSENS_VID, 0x0012): "MTi-200", (XSENS_VID, 0x0013): "MTi-300",
    (XSENS_VID, 0x0017): "MTi-G-700",
    (FTDI_VID, 0xD388): "Xsens USB converter (FTDI)",
    (FTDI_VID, 0xD389): "Xsens Wireless Receiver (FTDI)",
    (FTDI_VID, 0xD38B): "Xsens USB-serial converter (FTDI)",
    (FTDI_VID, 0xD38C): "Xsens Wireless Receiver (FTDI)",
    (FTDI_VID, 0xD38D): "Awinda Station (FTDI)",
}

#: XDA's auto-detect order (§1.2, XSPUB ``Scanner::xsScanPort``).
BAUD_RATES: tuple[int, ...] = (115200, 2000000, 921600, 460800, 230400, 57600, 38400, 19200, 9600)
DEFAULT_BAUDRATE = 115200


# ----------------------------------------------------------------------------------------------------
# errors
# ----------------------------------------------------------------------------------------------------

class LinkError(Exception):
    """A problem talking to a device.  ``str(err)`` is one line for the user and names the port."""


class PortOpenError(LinkError):
    """The serial port cannot be opened (missing, busy, no permission)."""


class LinkTimeout(LinkError):
    """The device did not answer a request in time.  ``command``: the request's name."""

    def __init__(self, message: str, command: str = "") -> None:
        super().__init__(message)
        self.command = command


class Disconnected(LinkError):
    """The port went away (unplugged, closed by the other end, I/O error)."""


class BaudRateNotFound(LinkError):
    """No baud rate of the list got an answer to GoToConfig + ReqDID."""


class DeviceReplyError(LinkError):
    """The device answered a request with an Error message (§3.4).

    ``command``: name of the refused request; ``code``/``text``: the device's error code and its meaning.
    """

    def __init__(self, port: str, command: str, code: int, text: str, who: str = "the device") -> None:
        super().__init__(f"{port}: {who} refused {command}: device error {code} (0x{code:02X}): {text}")
        self.port = port
        self.command = command
        self.code = code
        self.text = text


# ----------------------------------------------------------------------------------------------------
# discovery
# ----------------------------------------------------------------------------------------------------

def is_xsens_usb(vid: int | None, pid: int | None) -> bool:
    """XDA's rule (§1.1): Xsens VID with any PID but the body pack, or FTDI VID with PID D388..D38F."""
    if vid is None or pid is None:
        return False
    if vid == XSENS_VID:
        return pid != BODY_PACK_PID
    return vid == FTDI_VID and 0xD388 <= pid <= 0xD38F


@dataclass(frozen=True)
class XsensPort:
    """A serial port that belongs to an Xsens USB device."""

    device: str                 # e.g. /dev/ttyUSB0
    vid: int
    pid: int
    product: str                # from USB_PRODUCTS, else "Xsens device (PID xxxx)"
    serial_number: str | None = None
    description: str = ""

    @property
    def is_awinda_master(self) -> bool:
        return (self.vid, self.pid) in {(XSENS_VID, 0x0101), (XSENS_VID, 0x0102), (FTDI_VID, 0xD38D)}


def find_xsens_ports(ports: Iterable | None = None) -> list[XsensPort]:
    """The Xsens serial ports present (``serial.tools.list_ports.comports()``), sorted by device name.

    ``ports``: port-info objects with ``device``, ``vid``, ``pid`` (for tests); default: the system's.
    """
    found = []
    for p in (list_ports.comports() if ports is None else ports):
        vid, pid = getattr(p, "vid", None), getattr(p, "pid", None)
        if not is_xsens_usb(vid, pid):
            continue
        product = USB_PRODUCTS.get((vid, pid), f"Xsens device (PID {pid:04X})")
        found.append(XsensPort(p.device, vid, pid, product, getattr(p, "serial_number", None),
                               getattr(p, "description", "") or ""))
    return sorted(found, key=lambda x: x.device)


def wants_flow_control(device_id: int, firmware: Sequence[int] | None,
                       hardware: Sequence[int] | None = None) -> bool:
    """Whether XDA switches RTS/CTS on for this device (§1.2, XSPUB ``supportsFlowControl``):
    Awinda2 Station with firmware ≥ 4.2.1, Awinda2 Dongle with firmware ≥ 4.3.2 and hardware ≥ 2.3.

    The dongle-with-antenna rule (firmware ≥ 4.6.0) is not applied: how to tell that model apart from its
    device id is not known here.
    """
    if firmware is None:
        return False
    fw = tuple(firmware[:3])
    masked = device_id & 0x8FFF0000
    if masked == 0x01200000:
        return fw >= (4, 2, 1)
    if masked == 0x01210000:
        return fw >= (4, 3, 2) and hardware is not None and tuple(hardware[:2]) >= (2, 3)
    return False


# ----------------------------------------------------------------------------------------------------
# the link
# ----------------------------------------------------------------------------------------------------

def _reply_mid(mid: int) -> int:
    return (mid + 1) & 0xFF


class XbusLink:
    """One serial port speaking Xbus.

    ``raw_sink``: called with every chunk of bytes exactly as received (a raw log); it can be set later
    with :meth:`set_raw_sink`.  ``max_payload``: the parser's bound on payload lengths (§2.1; a live reader
    that expects only short messages can lower it so that a corrupted length byte never delays later
    frames — see :meth:`set_max_payload`).

    Not thread-safe: one thread reads and writes a link.
    """

    def __init__(self, port: str, baudrate: int | None = None, *, rtscts: bool = False,
                 raw_sink: Callable[[bytes], None] | None = None, max_payload: int = MAX_PAYLOAD,
                 serial_factory: Callable[..., serial.Serial] = serial.Serial, settle_s: float = 0.1) -> None:
        self.port = str(port)
        self._requested_baud = baudrate
        self._rtscts = rtscts
        self._raw_sink = raw_sink
        self._factory = serial_factory
        self._settle_s = settle_s
        self._ser: serial.Serial | None = None
        self.parser = XbusParser(max_payload=max_payload)
        self._backlog: deque[Message] = deque()
        self.bytes_received = 0
        self.last_receive_time: float | None = None
        self.baudrate: int | None = None

    # -------------------------------------------------------------------------------- open / close
    def open(self) -> XbusLink:
        """Open the port at the requested baud rate (or 115200; call :meth:`detect_baudrate` next)."""
        baud = self._requested_baud or DEFAULT_BAUDRATE
        try:
            self._ser = self._factory(self.port, baud, bytesize=serial.EIGHTBITS, parity=serial.PARITY_NONE,
                                      stopbits=serial.STOPBITS_ONE, timeout=0.05, write_timeout=2.0,
                                      rtscts=self._rtscts, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise PortOpenError(f"{self.port}: cannot open the serial port ({_reason(exc)})") from None
        self.baudrate = baud
        # ETHZ MTDevice: let the port settle, then drop whatever was pending (§1.2)
        if self._settle_s:
            time.sleep(self._settle_s)
        self._reset_input()
        return self

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def __enter__(self) -> XbusLink:
        return self.open() if self._ser is None else self

    def __exit__(self, *exc) -> None:
        self.close()

    def set_raw_sink(self, sink: Callable[[bytes], None] | None) -> None:
        self._raw_sink = sink

    def set_max_payload(self, n: int) -> None:
        self.parser.max_payload = int(n)

    def set_lookahead(self, on: bool) -> None:
        """Streaming: return a frame only once the byte after it has arrived, so that a live parse gives
        exactly the messages of a whole-file :func:`~backend.devices.xbus.scan` (off for request/ack
        traffic, where an answer must come out at once)."""
        self.parser.lookahead = bool(on)

    def finish(self) -> list[Message]:
        """The messages still held by the parser when no more bytes will come (unplug, close)."""
        try:
            return self.parser.finish()
        except RuntimeError:
            return []

    def set_flow_control(self, rtscts: bool) -> None:
        if self._ser is not None:
            self._ser.rtscts = bool(rtscts)
        self._rtscts = bool(rtscts)

    def _need(self) -> serial.Serial:
        if self._ser is None:
            raise Disconnected(f"{self.port}: the port is not open")
        return self._ser

    def _reset_input(self) -> None:
        ser = self._need()
        try:
            ser.reset_input_buffer()
            ser.reset_output_buffer()
        except (serial.SerialException, OSError) as exc:
            raise Disconnected(f"{self.port}: the device was disconnected ({_reason(exc)})") from None
        self.parser = XbusParser(max_payload=self.parser.max_payload, lookahead=self.parser.lookahead)
        self._backlog.clear()

    # -------------------------------------------------------------------------------- bytes
    def write(self, data: bytes) -> None:
        ser = self._need()
        try:
            ser.write(data)
            ser.flush()
        except serial.SerialTimeoutException:
            raise LinkTimeout(f"{self.port}: the device does not accept data (write timed out)") from None
        except (serial.SerialException, OSError) as exc:
            raise Disconnected(f"{self.port}: the device was disconnected ({_reason(exc)})") from None

    def read_bytes(self, timeout: float) -> bytes:
        """Whatever arrives within ``timeout`` seconds (returns as soon as some bytes are there)."""
        ser = self._need()
        try:
            timeout = max(0.0, timeout)
            if ser.timeout != timeout:          # pyserial re-reads the termios on every change
                ser.timeout = timeout
            data = ser.read(max(1, ser.in_waiting))
            if data:
                more = ser.in_waiting
                if more:
                    data += ser.read(more)
        except (serial.SerialException, OSError) as exc:
            raise Disconnected(f"{self.port}: the device was disconnected ({_reason(exc)})") from None
        if data:
            self.bytes_received += len(data)
            self.last_receive_time = time.monotonic()
            if self._raw_sink is not None:
                self._raw_sink(data)
        return data

    # -------------------------------------------------------------------------------- messages
    def send(self, mid: int, payload: bytes = b"", *, bid: int = BID_MASTER) -> None:
        self.write(encode_frame(mid, payload, bid=bid))

    def read_messages(self, timeout: float) -> list[Message]:
        """Messages kept from earlier requests, else the messages that arrive within ``timeout`` s."""
        if self._backlog:
            out = list(self._backlog)
            self._backlog.clear()
            return out
        data = self.read_bytes(timeout)
        return self.parser.feed(data) if data else []

    def discard_backlog(self) -> None:
        self._backlog.clear()

    def request(self, mid: int, payload: bytes = b"", *, reply: int | None = None, timeout: float = 1.0,
                retries: int = 2, bid: int = BID_MASTER, command: str | None = None,
                who: str = "the device") -> Message:
        """Send a request and return its answer (``reply``, default ``mid + 1``).

        Raises :class:`DeviceReplyError` if the device answers with an Error message (naming ``command``,
        default the MID's name), :class:`LinkTimeout` after ``retries + 1`` unanswered attempts, and
        :class:`Disconnected` if the port goes away.  Other messages received meanwhile are kept for
        :meth:`read_messages`; those after the answer too.
        """
        reply = _reply_mid(mid) if reply is None else reply
        command = command or mid_name(mid)
        for _attempt in range(retries + 1):
            self.send(mid, payload, bid=bid)
            deadline = time.monotonic() + timeout
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                data = self.read_bytes(min(left, 0.05))
                if not data:
                    continue
                msgs = self.parser.feed(data)
                for i, m in enumerate(msgs):
                    if m.mid == reply and m.bid in (bid, BID_MASTER):
                        self._backlog.extend(msgs[i + 1:])
                        return m
                    if m.mid == MID.ERROR and m.bid in (bid, BID_MASTER):
                        self._backlog.extend(msgs[i + 1:])
                        err = decode_error(m.payload) if m.payload else None
                        code, text = (err.code, err.text) if err else (0, "no error code")
                        raise DeviceReplyError(self.port, command, code, text, who=who)
                    self._backlog.append(m)
        raise LinkTimeout(f"{self.port}: no answer to {command} within {timeout:g} s "
                          f"({retries + 1} attempt{'s' if retries else ''}); is the device connected and "
                          f"switched on?", command)

    # -------------------------------------------------------------------------------- baud rate
    def detect_baudrate(self, rates: Sequence[int] | None = None, *, timeout: float = 0.25) -> tuple[int, int]:
        """Find the baud rate by sending GoToConfig then ReqDID at each rate (§1.2, §13.2).

        Returns ``(baudrate, device_id)``; the port stays at that rate and the device in Config state.
        ``rates``: default the requested rate first (if any), then :data:`BAUD_RATES`.
        """
        ser = self._need()
        order: list[int] = []
        for r in ([self._requested_baud] if self._requested_baud else []) + list(rates or BAUD_RATES):
            if r not in order:
                order.append(r)
        sink, self._raw_sink = self._raw_sink, None          # bytes at a wrong rate are noise, not data
        try:
            for rate in order:
                try:
                    ser.baudrate = rate
                except (serial.SerialException, OSError, ValueError) as exc:
                    if not self.is_open:
                        raise Disconnected(f"{self.port}: the device was disconnected ({_reason(exc)})") from None
                    continue
                self.baudrate = rate
                self._reset_input()
                try:
                    self.request(MID.GOTO_CONFIG, timeout=timeout, retries=1)
                    did = self.request(MID.REQ_DID, timeout=timeout, retries=1)
                    device_id = decode_device_id(did.payload)
                except (LinkTimeout, DeviceReplyError, ValueError):
                    continue
                self._backlog.clear()
                return rate, device_id
        finally:
            self._raw_sink = sink
        raise BaudRateNotFound(f"{self.port}: no Xsens device answered at any baud rate "
                               f"({', '.join(str(r) for r in order)}); is it connected and switched on?")


def _reason(exc: BaseException) -> str:
    text = " ".join(str(getattr(exc, "strerror", None) or str(exc) or type(exc).__name__).split())
    if "returned no data" in text:          # pyserial's wording for end-of-file on a tty
        return "end of data: the port was closed or unplugged"
    return text


__all__ = ["XSENS_VID", "FTDI_VID", "USB_PRODUCTS", "BAUD_RATES", "DEFAULT_BAUDRATE", "LinkError", "PortOpenError",
           "LinkTimeout", "Disconnected", "BaudRateNotFound", "DeviceReplyError", "is_xsens_usb", "XsensPort",
           "find_xsens_ports", "wants_flow_control", "XbusLink"]
