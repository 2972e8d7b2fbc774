"""Live recording over the API: `genulab record`-style captures held in the API process, their previews,
and storing a finished capture as a recording session exactly like an upload.

A capture (:class:`LiveCapture`) wraps one :class:`backend.devices.recorder.Recorder` writing the open CSV
and the raw Xbus log under ``data_dir/live/<capture id>/``.  The recorder runs in the API process that
started the capture (:class:`LiveRegistry`), so the sensors' station or dongle must be plugged into *that*
machine.  The capture's state is in the database (``live_capture``, :mod:`backend.services.live_shared`):
every API process shows, stops and discards it, and a capture whose process died is stored (or marked
interrupted) from its raw log by the next process that sees its directory.

Previews: a small thread per capture pulls the recorder's newest rows (:meth:`Recorder.latest_samples`)
four times a second and block-averages them to about :data:`PREVIEW_RATE_HZ` (the mean of each block of
``k`` samples: an anti-aliased decimation whose gyro means integrate exactly to the block's rotation).
The last :data:`HISTORY_S` of those blocks are kept for :func:`flexion_preview`.

The flexion preview is *not* the analysis (no smoother, no joint-centre model, no uncertainty): see
:func:`flexion_preview` for what it is and why.  It is computed on demand, at most once per new block,
and shared by every WebSocket watching the capture.
"""

from __future__ import annotations

import atexit
import glob
import hashlib
import logging
import math
import secrets
import shutil
import threading
import time
import weakref
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from backend.db.models import utcnow
from backend.services.uploads import api_message
from estimator.live_preview import REFERENCE_S, PreviewReference, flexion_preview, preview_reference
from estimator.recording import MIN_DURATION_S as MIN_STORE_S  # shorter recordings cannot be analysed
from estimator.warning_codes import AnalysisWarning

log = logging.getLogger("genulab.live")

PREVIEW_RATE_HZ = 25.0        # decimated rate of the raw previews and of the flexion preview
HISTORY_S = 60.0              # decimated history kept per capture (flexion preview input)
WINDOW_S = 10.0               # flexion preview sent: the last this many seconds, recomputed each time
MAX_CAPTURE_S = 1800.0        # a forgotten capture stops by itself after 30 min of data (still storable)
CONNECT_TIMEOUT_S = 10.0      # Awinda: wait this long for the two MTws to join the station
STORED_KEPT_S = 3600.0        # a stored capture stays listed (state "stored") this long
POLL_S = 0.2                  # the preview thread's period


class LiveError(Exception):
    """A live-recording request that cannot be done; ``kind`` picks the HTTP status in the router:
    ``"not_found"`` (404), ``"busy"`` / ``"conflict"`` (409), ``"invalid"`` (422)."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


# ----------------------------------------------------------------------------------------------------
# ports
# ----------------------------------------------------------------------------------------------------

def port_patterns(globs: str) -> list[str]:
    return [g.strip() for g in (globs or "").split(",") if g.strip()]


def available_ports(globs: str) -> list[str]:
    """The serial ports that exist now and match one of the comma-separated ``globs``, sorted."""
    found: set[str] = set()
    for pattern in port_patterns(globs):
        found.update(p for p in glob.glob(pattern) if not Path(p).is_dir())
    return sorted(found)


def usb_products() -> dict[str, str]:
    """Port → Xsens product name, for ports that are Xsens USB devices (empty if pyserial cannot tell)."""
    try:
        from backend.devices.serial_link import find_xsens_ports

        return {p.device: p.product for p in find_xsens_ports()}
    except Exception:            # no /sys, no permissions: the list is only a hint
        return {}


# ----------------------------------------------------------------------------------------------------
# the flexion preview is science: estimator/live_preview.py

def block_means(rows: np.ndarray, k: int) -> np.ndarray:
    """Means of consecutive blocks of ``k`` rows of ``rows`` (M, C) → (M // k, C), nan-aware (a column
    is nan only where the whole block is)."""
    m = (rows.shape[0] // k) * k
    blocks = rows[:m].reshape(-1, k, rows.shape[1])
    counts = np.sum(np.isfinite(blocks), axis=1)
    sums = np.nansum(blocks, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


# ----------------------------------------------------------------------------------------------------
# the preview buffer
# ----------------------------------------------------------------------------------------------------

_COLS = ("thigh_acc", "thigh_gyr", "shank_acc", "shank_gyr")


class PreviewBuffer:
    """Decimated rows of one capture: ``time_s`` + the 12 signal columns per block, the newest
    :data:`HISTORY_S`, numbered from 0 so that each WebSocket keeps its own cursor."""

    def __init__(self, rate_hz: int) -> None:
        self.k = max(1, int(round(rate_hz / PREVIEW_RATE_HZ)))
        self.rate_hz = rate_hz / self.k
        self.source_rate = rate_hz
        self._lock = threading.Lock()
        self._blocks: deque[np.ndarray] = deque(maxlen=max(2, int(HISTORY_S * self.rate_hz)))
        self._next_block = 0                 # number of the next block to append
        self._pending: list[np.ndarray] = []
        self._pending_block: int | None = None
        self._last_index = -1                # recorder row index last taken
        self._ref_rows: list[np.ndarray] = []
        self.reference: PreviewReference | None = None
        self._flex_cache: tuple[int, dict | None] | None = None
        self.gaps = 0

    # rows come from Recorder.latest_samples(): time_s (N,), four (N, 3) arrays
    def add(self, samples: dict[str, np.ndarray]) -> None:
        t = samples["time_s"]
        if t.size == 0:
            return
        idx = np.rint(t * self.source_rate).astype(np.int64)
        new = idx > self._last_index
        if not new.any():
            return
        rows = np.column_stack([t] + [samples[c] for c in _COLS])[new]
        idx = idx[new]
        with self._lock:
            if self._last_index >= 0 and idx[0] > self._last_index + 1:
                self.gaps += 1            # the thread was starved for longer than the recorder keeps
            self._last_index = int(idx[-1])
            for i, row in zip(idx.tolist(), rows, strict=True):
                b = i // self.k
                if self._pending_block is not None and b != self._pending_block:
                    self._emit()
                self._pending_block = b
                self._pending.append(row)
                if len(self._pending) == self.k:
                    self._emit()

    def _emit(self) -> None:
        if self._pending:
            block = block_means(np.array(self._pending), len(self._pending))[0]
            self._blocks.append(block)
            self._next_block += 1
            if self.reference is None:
                self._ref_rows.append(block)
                if len(self._ref_rows) >= max(2, int(round(REFERENCE_S * self.rate_hz))):
                    ref = np.array(self._ref_rows)
                    self.reference = preview_reference(ref[:, 1:4], ref[:, 4:7], ref[:, 7:10], ref[:, 10:13])
                    self._ref_rows = []
        self._pending, self._pending_block = [], None

    @property
    def blocks(self) -> int:
        return self._next_block

    def cursor_for_window(self, seconds: float) -> int:
        """The cursor of a new watcher: it first gets the last ``seconds``."""
        with self._lock:
            return max(self._next_block - len(self._blocks), self._next_block - int(seconds * self.rate_hz))

    def since(self, cursor: int) -> tuple[np.ndarray, int]:
        """Blocks numbered ≥ ``cursor`` still held, (M, 13), and the next cursor."""
        with self._lock:
            first = self._next_block - len(self._blocks)
            start = max(cursor, first)
            rows = list(self._blocks)[start - first:]
            return (np.array(rows) if rows else np.empty((0, 13))), self._next_block

    def flexion(self) -> dict | None:
        """The flexion preview of the last :data:`WINDOW_S` (JSON-ready), None before the reference
        second is complete; recomputed only when new blocks arrived."""
        with self._lock:
            n = self._next_block
            if self._flex_cache is not None and self._flex_cache[0] == n:
                return self._flex_cache[1]
            ref = self.reference
            rows = np.array(self._blocks) if self._blocks else np.empty((0, 13))
        out = None
        if ref is not None and rows.shape[0] >= 2:
            fp = flexion_preview(rows[:, 1:4], rows[:, 4:7], rows[:, 7:10], rows[:, 10:13], self.rate_hz, ref)
            keep = rows[:, 0] >= rows[-1, 0] - WINDOW_S
            out = {"time_s": _rounded(rows[keep, 0], 3),
                   "flexion_deg": _rounded(np.degrees(fp.flexion_rad[keep]), 1),
                   "settled": fp.settled, "motion_s": round(fp.motion_s, 2)}
        with self._lock:
            self._flex_cache = (n, out)
        return out


def _rounded(x: np.ndarray, digits: int) -> list:
    """A JSON list: floats rounded, nan → None."""
    x = np.round(np.asarray(x, dtype=float), digits)
    if x.ndim == 1:
        return [None if not math.isfinite(v) else v for v in x.tolist()]
    return [[None if not math.isfinite(v) else v for v in row] for row in x.tolist()]


FLEXION_METHOD = ("preview, not the analysis: each sensor's rotation about its principal angular-rate axis "
                  "(gyro integral blended with the gravity angle, 1 s time constant), shank minus thigh; "
                  "zero = the posture of the capture's first second; the sign that makes the knee bend "
                  "one way. Can be wrong until the first full movement (settled).")


# ----------------------------------------------------------------------------------------------------
# a capture
# ----------------------------------------------------------------------------------------------------

@dataclass
class CaptureRequest:
    port: str
    port2: str | None
    patient_id: int
    side: str
    task: str
    thigh_id: str
    shank_id: str
    rate_hz: int
    kind: str = "auto"


@dataclass
class LiveCapture:
    id: str
    clinic_id: int
    user_id: int
    request: CaptureRequest
    directory: Path
    started_at: datetime = field(default_factory=utcnow)
    recorder: Any = None
    buffer: PreviewBuffer | None = None
    session_id: int | None = None
    analysis_id: int | None = None
    stored_at: float | None = None
    discarded: bool = False
    store_lock: threading.Lock = field(default_factory=threading.Lock)
    owner_lock: Any = None                # the flocked .owner.lock while this process owns it (live_shared)
    _thread: threading.Thread | None = None

    def release_ownership(self) -> None:
        if self.owner_lock is not None:
            self.owner_lock.close()
            self.owner_lock = None

    @property
    def csv_path(self) -> Path:
        return self.directory / "live.csv"

    @property
    def ports(self) -> list[str]:
        return [p for p in (self.request.port, self.request.port2) if p]

    @property
    def finished(self) -> bool:
        return self.recorder is None or self.recorder.finished

    def _state(self, recorder_status: dict) -> str:
        if self.discarded:
            return "discarded"
        if self.session_id is not None:
            return "stored"
        return recorder_status.get("state", "connecting")

    @property
    def stored_filename(self) -> str:
        return f"live-{self.started_at:%Y%m%d-%H%M%S}.csv"

    def start_preview(self) -> None:
        self.buffer = PreviewBuffer(self.recorder.rate)
        self._thread = threading.Thread(target=self._poll, name=f"genulab-live-{self.id}", daemon=True)
        self._thread.start()

    def _poll(self) -> None:
        rec = self.recorder
        try:
            while True:
                done = rec.wait(POLL_S)
                self.buffer.add(rec.latest_samples())
                if done:
                    return
        except Exception:                # the preview must never take the recording down
            log.exception("live preview of capture %s stopped", self.id)

    def stop_recorder(self) -> None:
        if self.recorder is not None:
            self.recorder.stop()
            self.recorder.wait(15.0)
        if self._thread is not None:
            self._thread.join(2.0)

    def status(self) -> dict[str, Any]:
        st = self.recorder.status() if self.recorder is not None else {}
        duration = float(st.get("duration_s", 0.0))
        raw = [Path(p).name for p in st.get("raw_files", [])]
        sensors = [{k: s.get(k) for k in ("segment", "device_id", "port", "connected", "rssi_dbm",
                                          "samples_received", "samples_written", "lost_samples", "duplicates",
                                          "late", "filled_samples", "bus_id")} for s in st.get("sensors", [])]
        return {
            "id": self.id, "state": self._state(st), "kind": st.get("kind", self.request.kind),
            "port": self.request.port, "port2": self.request.port2, "patient_id": self.request.patient_id,
            "side": self.request.side, "task": self.request.task, "thigh_id": self.request.thigh_id,
            "shank_id": self.request.shank_id, "rate_hz": self.request.rate_hz, "started_at": self.started_at,
            "started_by": self.user_id, "duration_s": round(duration, 3), "samples": int(st.get("samples_written", 0)),
            "dropped_packets": int(st.get("dropped_packets", 0)), "skipped_bytes": int(st.get("skipped_bytes", 0)),
            "sensors": sensors, "devices": st.get("devices", []), "alignment": st.get("alignment"),
            "warnings": list(st.get("warnings", [])), "error": st.get("error"), "stop_reason": st.get("stop_reason"),
            "can_store": self.session_id is None and not self.discarded and duration >= MIN_STORE_S,
            "session_id": self.session_id, "raw_files": raw, "ws_path": f"/api/live/{self.id}/ws",
        }

    def preview_message(self, cursor: int) -> tuple[dict, int]:
        """The next WebSocket message for a watcher at ``cursor``: the decimated rows since then, the
        flexion preview of the last :data:`WINDOW_S`, and a compact status."""
        rows, cursor = self.buffer.since(cursor)
        st = self.status()
        msg = {
            "type": "preview", "capture_id": self.id, "state": st["state"], "duration_s": st["duration_s"],
            "samples": st["samples"], "dropped_packets": st["dropped_packets"], "error": st["error"],
            "sensors": [{k: s[k] for k in ("segment", "device_id", "connected", "rssi_dbm", "lost_samples")}
                        for s in st["sensors"]],
            "rate_hz": round(self.buffer.rate_hz, 6), "time_s": _rounded(rows[:, 0], 3),
            "thigh_acc": _rounded(rows[:, 1:4], 3), "thigh_gyr": _rounded(rows[:, 4:7], 4),
            "shank_acc": _rounded(rows[:, 7:10], 3), "shank_gyr": _rounded(rows[:, 10:13], 4),
            "flexion_preview": None,
        }
        flex = self.buffer.flexion()
        if flex is not None:
            msg["flexion_preview"] = {**flex, "label": "preview", "method": FLEXION_METHOD}
        return msg, cursor

    def end_message(self) -> dict:
        st = self.status()
        return {"type": "end", "capture_id": self.id, "state": st["state"], "duration_s": st["duration_s"],
                "samples": st["samples"], "error": st["error"], "stop_reason": st["stop_reason"],
                "can_store": st["can_store"], "session_id": st["session_id"]}

    def drained(self, cursor: int) -> bool:
        return self.finished and (self._thread is None or not self._thread.is_alive()) and cursor >= self.buffer.blocks


# ----------------------------------------------------------------------------------------------------
# the registry
# ----------------------------------------------------------------------------------------------------


def check_capture_request(req: CaptureRequest, offered: list[str]) -> None:
    """Validate and normalise ``req`` in place (device ids in their canonical form): :class:`LiveError`
    "invalid" naming the field, before any port is touched."""
    from backend.devices.xbus import format_device_id, parse_device_id

    ids = {}
    for name in ("thigh_id", "shank_id"):
        try:
            ids[name] = parse_device_id(getattr(req, name))
        except ValueError as exc:
            raise LiveError("invalid", f"{name}: {exc}") from None
    if ids["thigh_id"] == ids["shank_id"]:
        raise LiveError("invalid", f"shank_id: the thigh and shank ids are the same ({req.shank_id})")
    req.thigh_id, req.shank_id = format_device_id(ids["thigh_id"]), format_device_id(ids["shank_id"])
    if req.port2 is not None and req.port2 == req.port:
        raise LiveError("invalid", "port2: the second MTi must be on another port than port")
    for name, p in (("port", req.port), ("port2", req.port2)):
        if p is not None and p not in offered:
            listing = ", ".join(offered) if offered else "none are connected"
            raise LiveError("invalid", f"{name}: {p} is not a serial port offered for live recording "
                                       f"on this server (offered: {listing})")


class LiveRegistry:
    """The captures of this API process.  One capture per serial port while it records; every look-up is
    by clinic (another clinic's capture does not exist: :class:`LiveError` "not_found")."""

    def __init__(self, root: Path, shared=None) -> None:
        self.root = root
        self.shared = shared                      # SharedCaptures: the database side (None: this process only)
        self._lock = threading.Lock()
        self._captures: dict[str, LiveCapture] = {}
        self._ports: dict[str, str] = {}          # port → capture id, while connecting or recording
        _REGISTRIES.add(self)

    # ---- look-ups
    def _prune(self) -> None:
        now = time.monotonic()
        for cid, cap in list(self._captures.items()):
            if cap.stored_at is not None and now - cap.stored_at > STORED_KEPT_S:
                del self._captures[cid]
        for port, cid in list(self._ports.items()):
            cap = self._captures.get(cid)
            if cap is None or (cap.recorder is not None and cap.finished):
                del self._ports[port]

    def get(self, capture_id: str, clinic_id: int) -> LiveCapture:
        with self._lock:
            self._prune()
            cap = self._captures.get(capture_id)
        if cap is None or cap.clinic_id != clinic_id or cap.discarded or cap.recorder is None:
            raise LiveError("not_found", f"no live capture {capture_id}")
        return cap

    def of_clinic(self, clinic_id: int) -> list[LiveCapture]:
        with self._lock:
            self._prune()
            caps = [c for c in self._captures.values()
                    if c.clinic_id == clinic_id and not c.discarded and c.recorder is not None]
        return sorted(caps, key=lambda c: c.started_at)

    def busy_ports(self) -> dict[str, LiveCapture]:
        with self._lock:
            self._prune()
            return {p: self._captures[cid] for p, cid in self._ports.items() if cid in self._captures}

    def open_captures(self) -> list[LiveCapture]:
        """This process' captures that are neither stored nor discarded (their rows are ours to update)."""
        with self._lock:
            return [c for c in self._captures.values()
                    if not c.discarded and c.session_id is None and c.owner_lock is not None]

    def local(self, capture_id: str) -> LiveCapture | None:
        with self._lock:
            return self._captures.get(capture_id)

    # ---- start / discard
    def start(self, req: CaptureRequest, *, clinic_id: int, user_id: int, offered: list[str]) -> LiveCapture:
        """Reserve the port(s), connect and start recording (blocks while the device is configured:
        run it in a worker thread).  :class:`LiveError` with a one-line reason on failure."""
        check_capture_request(req, offered)
        ports = [p for p in (req.port, req.port2) if p]
        cap = LiveCapture(id=secrets.token_hex(8), clinic_id=clinic_id, user_id=user_id, request=req,
                          directory=self.root / "pending")
        self._reserve_ports(cap, ports)
        claimed = False
        try:
            cap.directory = self.root / cap.id
            cap.directory.mkdir(parents=True, exist_ok=False)
            if self.shared is not None:
                self._claim_shared(cap)
                claimed = True
            self._connect(cap)
        except BaseException:
            self._undo_start(cap, ports, claimed)
            raise
        log.info("live capture %s started on %s (clinic %s)", cap.id, ", ".join(ports), clinic_id)
        return cap

    def _reserve_ports(self, cap: LiveCapture, ports: list[str]) -> None:
        with self._lock:
            self._prune()
            for p in ports:
                if p in self._ports:
                    raise LiveError("busy", f"port: {p} is already recording (another capture is running on it; "
                                            f"stop that one first)")
            for p in ports:
                self._ports[p] = cap.id
            self._captures[cap.id] = cap

    def _claim_shared(self, cap: LiveCapture) -> None:
        # owned from before its row exists (so no other process takes it for an orphan), and the row with its
        # ports committed before the device is touched (a second start on a port from any process is a 409)
        from backend.services.live_shared import take_owner_lock

        cap.owner_lock = take_owner_lock(cap.directory)
        for other in list(self._captures.values()):       # finished here: their ports are free
            if other is not cap and other.recorder is not None and other.finished:
                self.shared.release_ports(other.id)
        self.shared.claim(cap)

    def _connect(self, cap: LiveCapture) -> None:
        from backend.devices.recorder import Recorder, RecorderError
        from backend.devices.serial_link import LinkError

        req = cap.request
        try:
            rec = Recorder(req.port, req.thigh_id, req.shank_id, req.rate_hz, cap.csv_path, port2=req.port2,
                           duration_s=MAX_CAPTURE_S, kind=req.kind, connect_timeout_s=CONNECT_TIMEOUT_S)
            rec.start()
        except ValueError as exc:              # kind (the schema already restricts it)
            raise LiveError("invalid", f"kind: {exc}") from None
        except (RecorderError, LinkError) as exc:
            raise LiveError("invalid", api_message(str(exc))) from None
        cap.started_at = utcnow()
        cap.recorder = rec
        cap.start_preview()
        if self.shared is not None:
            self.shared.publish(cap)

    def _undo_start(self, cap: LiveCapture, ports: list[str], claimed: bool) -> None:
        """A start that failed part-way leaves nothing behind: ports, registry entry, row, lock, directory."""
        with self._lock:
            self._captures.pop(cap.id, None)
            for p in ports:
                if self._ports.get(p) == cap.id:
                    del self._ports[p]
        if claimed:
            try:
                self.shared.forget(cap)
            except Exception:
                log.warning("live capture %s: could not remove its row", cap.id, exc_info=True)
        cap.release_ownership()
        if cap.directory.name == cap.id:
            shutil.rmtree(cap.directory, ignore_errors=True)

    def discard(self, cap: LiveCapture) -> None:
        """Stop it and forget it; its files are deleted unless it was stored (then the raw logs stay)."""
        cap.stop_recorder()
        with self._lock:
            cap.discarded = True
            self._captures.pop(cap.id, None)
            self._prune()
        if self.shared is not None:
            self.shared.mark_discarded(cap.id)
        cap.release_ownership()
        if cap.session_id is None:
            shutil.rmtree(cap.directory, ignore_errors=True)

    def mark_stored(self, cap: LiveCapture, session_id: int, analysis_id: int) -> None:
        with self._lock:
            cap.session_id, cap.analysis_id, cap.stored_at = session_id, analysis_id, time.monotonic()
        cap.release_ownership()

    def stop_all(self) -> None:
        with self._lock:
            caps = list(self._captures.values())
        for cap in caps:
            try:
                cap.stop_recorder()
            except Exception:
                log.warning("stopping live capture %s failed", cap.id, exc_info=True)


_REGISTRIES: weakref.WeakSet[LiveRegistry] = weakref.WeakSet()


@atexit.register
def _stop_everything() -> None:
    # `genulab serve` ending (Ctrl-C, SIGTERM): tell the devices to stop and close the files cleanly
    for reg in list(_REGISTRIES):
        reg.stop_all()


# ----------------------------------------------------------------------------------------------------
# storing a capture as a session (the upload path)
# ----------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RawFile:
    filename: str
    size_bytes: int
    sha256: str


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def store_capture(db, cap: LiveCapture, *, user, tmp_root: Path, client: str):
    """Stop ``cap`` (if still recording) and add its open CSV, verbatim, as a recording session with a
    queued analysis to ``db`` — the upload's own functions (:func:`stage_bytes`, :func:`parse_staged`,
    :func:`create_session`) and audit event.  The caller commits, then :meth:`LiveRegistry.mark_stored`
    and enqueues the analysis.  Returns ``(analysis, warnings, raw_files)``; ``warnings`` are
    :class:`~estimator.warning_codes.AnalysisWarning`s: the reader's, the recorder's and, for a capture that
    ended by itself, ``input_capture_ended_early``.

    :class:`LiveError` "conflict" if it was stored already, "invalid" if it is too short or unreadable
    (the capture and its files stay, so the user can still discard it)."""
    from backend.services import audit
    from backend.services.staging import stage_bytes
    from backend.services.uploads import UploadRejected, create_session, parse_staged

    if cap.session_id is not None:
        raise LiveError("conflict", f"live capture {cap.id} was already stored as session {cap.session_id}")
    cap.stop_recorder()
    st = cap.status()
    if st["duration_s"] < MIN_STORE_S:
        why = f" ({st['error']})" if st["error"] else ""
        raise LiveError("invalid", f"live capture {cap.id} has only {st['duration_s']:.1f} s of data from both "
                                   f"sensors{why}; at least {MIN_STORE_S:g} s are needed for an analysis. "
                                   f"Discard it (DELETE /api/live/{cap.id}) and record again")
    content = cap.csv_path.read_bytes()
    staging, staged = stage_bytes(tmp_root, [(cap.stored_filename, content)])
    try:
        try:
            fmt, recording = parse_staged(staged, thigh_id=cap.request.thigh_id, shank_id=cap.request.shank_id)
        except UploadRejected as exc:
            raise LiveError("invalid", f"live capture {cap.id} cannot be stored: {exc}") from None
        req = cap.request
        analysis = create_session(db, clinic_id=cap.clinic_id, patient_id=req.patient_id, user_id=user.id, fmt=fmt,
                                  recording=recording, side=req.side, task=req.task, files=staged,
                                  thigh_id=req.thigh_id, shank_id=req.shank_id, recorded_at=cap.started_at)
    finally:
        staging.cleanup()
    raw = [RawFile(p.name, p.stat().st_size, _sha256(p)) for p in
           (Path(x) for x in cap.recorder.status()["raw_files"]) if p.exists()]
    audit.record(db, user, "session_uploaded", patient_id=req.patient_id, session_id=analysis.session_id,
                 client=client, files=[s.filename for s in staged], source="live", capture_id=cap.id,
                 ports=cap.ports, duration_s=st["duration_s"], dropped_packets=st["dropped_packets"],
                 stop_reason=st["stop_reason"], error=st["error"],
                 raw_files=[{"filename": r.filename, "size_bytes": r.size_bytes, "sha256": r.sha256,
                             "kept_in": f"live/{cap.id}/"} for r in raw])
    ended = [AnalysisWarning("input_capture_ended_early", f"the capture ended early: {st['error']}")] \
        if st["error"] else []
    warnings = list(dict.fromkeys(list(recording.warnings) + [AnalysisWarning.from_dict(w) for w in st["warnings"]]
                                  + ended))
    return analysis, warnings, raw


def forget_stored_csv(cap: LiveCapture) -> None:
    """After the commit: the CSV is in the database; only the raw logs stay on disk."""
    try:
        cap.csv_path.unlink()
    except OSError:
        pass


__all__ = ["LiveRegistry", "LiveCapture", "LiveError", "CaptureRequest", "PreviewBuffer", "block_means",
           "available_ports", "store_capture", "forget_stored_csv", "MIN_STORE_S"]
