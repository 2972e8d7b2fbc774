"""The Awinda station → host data stream (§6.3, §6.4): MTw snapshots, their decoding to acc/gyr, encoding.

Every 1/rate s the station sends, for each MTw k (bus id k = its place in the Configuration's device list)::

    FA <k> 36 35 | C8 10 2E <46-byte AwindaSnapshot> | E0 40 01 <RSSI i8> | CS

XDI ``0xC811`` instead of ``0xC810`` marks a **retransmission** (only while recording): a sample that was
missed live, sent later.  All MTws share the frame number of a frame.

The 46-byte snapshot (big-endian, ``>II3i3i3hIHBB``)::

    deviceId u32 | frameNumber u32 | iQ 3×i32 | iV 3×i32 | mag 3×i16 | baro u32 | status u16 | accClip u8 | gyrClip u8

* ``iQ``: the MTw's strap-down-integrated orientation (sensor → an arbitrary start frame), compressed as
  *smallest three*: ``r = (status >> 11) & 3`` is the index (w, x, y, z) of the omitted, largest
  component ``c = sqrt(1 − Σt²)``, the others follow cyclically, ``t_i = iQ_i / 2³¹``.
  Verified byte-exact on 129 512 real snapshots [V].
* ``iV``: integrated velocity in that same frame, 2⁻¹⁶ m/s per count, wrapped as 28-bit two's complement.
* ``mag``: magnetic field, int16 / 4096 (a.u.).

Export row k (MT Manager's Acc/Gyr) is computed from snapshots k−1 and k (§6.3):

* gyro: ``dq = conj(q[k−1]) ⊗ q[k]`` (``dq.w ≥ 0``), ``ω = rotvec(dq) / dt`` — matches the export to its
  print precision [V];
* accelerometer: ``acc = R(q[k−1] ⊗ dq^½)ᵀ · wrap28(iV[k] − iV[k−1]) · 2⁻¹⁶ / dt`` — matches to a median
  4e-6 and at most 0.013 m/s²; XDA's exact formula (coning/sculling?) is **unknown [U]**, so it lives in
  :func:`acc_from_velocity_increments`, named as the approximation it is.

Uncertain parts are isolated in functions whose names end in ``_guess`` / say so in their docstring
(the meaning of MasterIndication subtypes ``0x13``/``0x18``/``0x1A``/``0x0C``, MasterSettings fields).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from backend.devices import mtdata2 as md
from backend.devices.xbus import MID, Message, encode_frame
from estimator import quaternion as qt

SNAPSHOT = struct.Struct(">II3i3i3hIHBB")
assert SNAPSHOT.size == md.AWINDA_SNAPSHOT_SIZE
SNAPSHOT_DTYPE = np.dtype([("device_id", ">u4"), ("frame", ">u4"), ("iq", ">i4", (3,)), ("iv", ">i4", (3,)),
                           ("mag", ">i2", (3,)), ("baro", ">u4"), ("status", ">u2"), ("acc_clip", "u1"),
                           ("gyr_clip", "u1")])
assert SNAPSHOT_DTYPE.itemsize == SNAPSHOT.size

# status bits (XSPUB xssnapshot.h)
STATUS_CLIP_ACC = 0x0007
STATUS_CLIP_GYR = 0x0038
STATUS_CLIP_MAG = 0x01C0
STATUS_MAG_IS_NEW = 0x0200
STATUS_BARO_IS_NEW = 0x0400
STATUS_ROTATION_MASK = 0x1800
STATUS_ROTATION_SHIFT = 11

IQ_SCALE = 2.0 ** 31                 # iQ counts per unit quaternion component
IV_SCALE = 2.0 ** 16                 # iV counts per m/s
IV_BITS = 28
MAG_SCALE = 4096.0                   # mag counts per a.u.

DATA_MESSAGE_LENGTH = 53             # payload of the standard data message: snapshot + RSSI packets
_FAST_HEAD = bytes((0xC8, 0x10, 0x2E))
_FAST_HEAD_RETX = bytes((0xC8, 0x11, 0x2E))
_RSSI_HEAD = bytes((0xE0, 0x40, 0x01))


@dataclass(frozen=True)
class Snapshot:
    """One AwindaSnapshot (46 bytes).  Integers exactly as on the wire."""

    device_id: int
    frame: int
    iq: tuple[int, int, int]
    iv: tuple[int, int, int]
    mag: tuple[int, int, int] = (0, 0, 0)
    baro: int = 0
    status: int = STATUS_MAG_IS_NEW
    acc_clip: int = 0
    gyr_clip: int = 0

    @property
    def rotation_index(self) -> int:
        """Index (0 = w … 3 = z) of the quaternion component left out of ``iq``."""
        return (self.status & STATUS_ROTATION_MASK) >> STATUS_ROTATION_SHIFT

    @property
    def packet_counter(self) -> int:
        """What MT Manager exports as PacketCounter: the low 16 bits of the frame number."""
        return self.frame & 0xFFFF

    def quaternion(self) -> np.ndarray:
        """The integrated orientation ``[w, x, y, z]`` (sensor → start frame), see :func:`decode_quaternion`."""
        return decode_quaternion(np.asarray(self.iq), self.rotation_index)

    def magnetic_field(self) -> np.ndarray:
        return np.asarray(self.mag, dtype=float) / MAG_SCALE


def decode_snapshot(data: bytes) -> Snapshot:
    """Decode 46 snapshot bytes.  Raises ValueError for another length."""
    if len(data) != SNAPSHOT.size:
        raise ValueError(f"an AwindaSnapshot has {SNAPSHOT.size} bytes, got {len(data)}")
    v = SNAPSHOT.unpack(data)
    return Snapshot(v[0], v[1], v[2:5], v[5:8], v[8:11], v[11], v[12], v[13], v[14])


def encode_snapshot(s: Snapshot) -> bytes:
    return SNAPSHOT.pack(s.device_id, s.frame, *s.iq, *s.iv, *s.mag, s.baro, s.status, s.acc_clip, s.gyr_clip)


def decode_snapshots(data: bytes) -> np.ndarray:
    """Many snapshots back to back (``46·N`` bytes) → a structured array with :data:`SNAPSHOT_DTYPE`."""
    return np.frombuffer(data, dtype=SNAPSHOT_DTYPE)


# ----------------------------------------------------------------------------------------------------
# quaternion compression (smallest three)
# ----------------------------------------------------------------------------------------------------

def decode_quaternion(iq: np.ndarray, rotation_index: np.ndarray | int) -> np.ndarray:
    """``iq`` (..., 3) int, ``rotation_index`` (...) → unit quaternions (..., 4) ``[w, x, y, z]``.

    ``q[r] = sqrt(max(0, 1 − Σt²))``, ``q[(r+1)%4], q[(r+2)%4], q[(r+3)%4] = t`` with ``t = iq / 2³¹``.
    The result is normalised (for corrupt input where Σt² > 1).
    """
    t = np.asarray(iq, dtype=float) / IQ_SCALE
    r = np.asarray(rotation_index, dtype=np.int64) & 3
    c = np.sqrt(np.maximum(0.0, 1.0 - np.sum(t * t, axis=-1)))
    full = np.concatenate([c[..., None], t], axis=-1)            # order (c, t0, t1, t2) = (q[r], q[r+1], …)
    # q[(r + k) % 4] = full[k]  <=>  q[j] = full[(j - r) % 4]
    idx = (np.arange(4) - r[..., None]) % 4
    q = np.take_along_axis(full, idx, axis=-1)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    return q / np.where(norm > 0, norm, 1.0)


def encode_quaternion(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit quaternions (..., 4) → (``iq`` (..., 3) int64, rotation index (...) int64).

    ``r = argmax |q_i|`` (first on ties), ``q`` negated if ``q[r] < 0``, the other three in cyclic order
    after ``r``, ``round(· 2³¹)`` clamped to int32 — byte-exact with the real snapshots (§6.3)."""
    q = np.asarray(q, dtype=float)
    r = np.argmax(np.abs(q), axis=-1)
    sign = np.where(np.take_along_axis(q, r[..., None], axis=-1) < 0, -1.0, 1.0)
    q = q * sign
    idx = (r[..., None] + np.arange(1, 4)) % 4
    t = np.take_along_axis(q, idx, axis=-1)
    iq = np.clip(np.rint(t * IQ_SCALE), -(2 ** 31), 2 ** 31 - 1).astype(np.int64)
    return iq, r.astype(np.int64)


def rotation_status(rotation_index: np.ndarray | int, base: int = STATUS_MAG_IS_NEW) -> np.ndarray:
    """The snapshot status word for a rotation index: ``base | (r << 11)``."""
    return np.asarray(base, dtype=np.int64) | (np.asarray(rotation_index, dtype=np.int64) << STATUS_ROTATION_SHIFT)


def wrap28(d: np.ndarray | int) -> np.ndarray:
    """Wrap integer differences into 28-bit two's complement, [−2²⁷, 2²⁷)."""
    d = np.asarray(d, dtype=np.int64)
    half = 1 << (IV_BITS - 1)
    return ((d + half) % (1 << IV_BITS)) - half


# ----------------------------------------------------------------------------------------------------
# snapshots → acc / gyr
# ----------------------------------------------------------------------------------------------------

def gyr_from_quaternions(q_prev: np.ndarray, q_cur: np.ndarray, dt: np.ndarray | float) -> np.ndarray:
    """Angular rate (..., 3) rad/s in the sensor frame from consecutive integrated orientations (..., 4):
    ``rotvec(conj(q_prev) ⊗ q_cur) / dt`` (the short rotation: ``dq.w ≥ 0``).  [V] §6.3."""
    dq = qt.multiply(qt.conjugate(q_prev), q_cur)
    return qt.to_rotvec(dq) / np.asarray(dt, dtype=float)[..., None] if np.ndim(dt) else qt.to_rotvec(dq) / dt


def acc_from_velocity_increments(q_prev: np.ndarray, q_cur: np.ndarray, d_iv: np.ndarray,
                                 dt: np.ndarray | float) -> np.ndarray:
    """Specific force (..., 3) m/s² in the sensor frame from a velocity increment ``d_iv`` (..., 3) counts
    (already wrapped, :func:`wrap28`) between orientations ``q_prev`` and ``q_cur``.

    APPROXIMATION [U]: ``R(q_prev ⊗ dq^½)ᵀ · d_iv · 2⁻¹⁶ / dt`` — the increment rotated back from the
    integration frame with the mid-interval orientation.  It reproduces MT Manager's exported Acc to a
    median 4e-6 and at most 0.013 m/s² (§6.3); XDA's exact reconstruction is not public.  The encoder
    (:class:`SnapshotIntegrator`) uses the exact inverse of this formula, so genulab's own round trip is
    exact to the 2⁻¹⁶ m/s quantisation.
    """
    half = qt.to_rotvec(qt.multiply(qt.conjugate(q_prev), q_cur)) * 0.5
    q_mid = qt.multiply(q_prev, qt.from_rotvec(half))
    dv_nav = np.asarray(d_iv, dtype=float) / IV_SCALE
    acc = qt.rotate(qt.conjugate(q_mid), dv_nav)
    return acc / np.asarray(dt, dtype=float)[..., None] if np.ndim(dt) else acc / dt


def imu_from_snapshots(iq: np.ndarray, status: np.ndarray, iv: np.ndarray, frame: np.ndarray,
                       rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """acc/gyr rows from one MTw's snapshots, sorted by (unwrapped, unique) ``frame`` (N,).

    Row j (j = 1..N−1) uses snapshots j−1 and j; it belongs to frame ``frame[j]``.  When frames are
    missing between them (``frame[j] − frame[j−1] = s > 1``) the pair spans s intervals and the row is the
    **mean** rate / specific force over them (exact in integral: integrating the filled rows gives back
    the orientation and velocity of snapshot j); the caller repeats it for the s frames it covers.

    Returns ``acc`` (N−1, 3) m/s², ``gyr`` (N−1, 3) rad/s and ``span`` (N−1,) = frames covered by each row.
    """
    q = decode_quaternion(iq, (np.asarray(status, dtype=np.int64) & STATUS_ROTATION_MASK) >> STATUS_ROTATION_SHIFT)
    frame = np.asarray(frame, dtype=np.int64)
    span = np.diff(frame)
    dt = span / float(rate_hz)
    d_iv = wrap28(np.diff(np.asarray(iv, dtype=np.int64), axis=0))
    gyr = gyr_from_quaternions(q[:-1], q[1:], dt)
    acc = acc_from_velocity_increments(q[:-1], q[1:], d_iv, dt)
    return acc, gyr, span


# ----------------------------------------------------------------------------------------------------
# acc / gyr → snapshots (the encoder; also the live-device simulator later)
# ----------------------------------------------------------------------------------------------------

class SnapshotIntegrator:
    """One MTw's on-board strap-down integration, the exact inverse of the decoding above.

    State: orientation ``q`` (start: ``q0``, identity by default) and velocity ``v`` m/s (start ``v0``).
    Each :meth:`step` with the sample's specific force ``acc`` (3,) m/s² and rate ``gyr`` (3,) rad/s
    (sensor frame, constant over the interval) does ``q ← q ⊗ exp(ω·dt)``,
    ``v ← v + R(q_prev ⊗ dq^½)·acc·dt`` and returns the snapshot integers.  :meth:`run` does many.
    """

    def __init__(self, device_id: int, rate_hz: float, *, q0: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
                 v0: Sequence[float] = (0.0, 0.0, 0.0), first_frame: int = 0) -> None:
        self.device_id = int(device_id)
        self.rate_hz = float(rate_hz)
        self.q = qt.normalize(np.asarray(q0, dtype=float))
        self.v = np.asarray(v0, dtype=float).copy()
        self.frame = int(first_frame)

    def snapshot(self, mag: Sequence[float] = (0.0, 0.0, 0.0)) -> Snapshot:
        """The snapshot of the current state (frame number :attr:`frame`)."""
        iq, r = encode_quaternion(self.q)
        iv = wrap28(np.rint(self.v * IV_SCALE).astype(np.int64))
        m = np.clip(np.rint(np.asarray(mag, dtype=float) * MAG_SCALE), -32768, 32767).astype(int)
        return Snapshot(self.device_id, self.frame & 0xFFFFFFFF, tuple(int(x) for x in iq),
                        tuple(int(x) for x in iv), tuple(int(x) for x in m), 0,
                        int(rotation_status(r)), 0, 0)

    def run_array(self, acc: np.ndarray, gyr: np.ndarray, mag: np.ndarray | None = None) -> np.ndarray:
        """Integrate N samples (``acc``, ``gyr`` (N, 3); ``mag`` (N, 3) a.u. or None); returns N + 1
        snapshots as a :data:`SNAPSHOT_DTYPE` array: the current state, then the state after each sample
        (frames ``frame … frame + N``).  The state advances to the last one."""
        acc = np.asarray(acc, dtype=float).reshape(-1, 3)
        gyr = np.asarray(gyr, dtype=float).reshape(-1, 3)
        n = acc.shape[0]
        if gyr.shape[0] != n:
            raise ValueError(f"acc has {n} samples, gyr {gyr.shape[0]}")
        dt = 1.0 / self.rate_hz
        dq = qt.from_rotvec(gyr * dt)
        q = np.empty((n + 1, 4))
        q[0] = self.q
        for k in range(n):                     # sequential by nature; plain floats are fastest here
            q[k + 1] = _qmul(q[k], dq[k])
            if (k & 1023) == 1023:
                q[k + 1] /= np.linalg.norm(q[k + 1])
        q_mid = qt.multiply(q[:-1], qt.from_rotvec(gyr * dt * 0.5))
        v = np.empty((n + 1, 3))
        v[0] = self.v
        np.cumsum(qt.rotate(q_mid, acc) * dt, axis=0, out=v[1:])
        v[1:] += self.v
        out = np.zeros(n + 1, dtype=SNAPSHOT_DTYPE)
        out["device_id"] = self.device_id
        out["frame"] = (self.frame + np.arange(n + 1, dtype=np.int64)) & 0xFFFFFFFF
        iq, r = encode_quaternion(q)
        out["iq"] = iq
        out["iv"] = wrap28(np.rint(v * IV_SCALE).astype(np.int64))
        if mag is not None:
            mag = np.asarray(mag, dtype=float).reshape(-1, 3)
            mag = np.vstack([mag[:1], mag]) if mag.shape[0] == n else mag
            out["mag"] = np.clip(np.rint(mag * MAG_SCALE), -32768, 32767).astype(np.int64)
        out["status"] = rotation_status(r)
        self.q = q[-1] / np.linalg.norm(q[-1])
        self.v = v[-1].copy()
        self.frame += n
        return out

    def run(self, acc: np.ndarray, gyr: np.ndarray, mag: np.ndarray | None = None) -> list[Snapshot]:
        """:meth:`run_array` as a list of :class:`Snapshot`."""
        return [snapshot_from_record(r) for r in self.run_array(acc, gyr, mag)]


def snapshot_from_record(r: np.void) -> Snapshot:
    """One element of a :data:`SNAPSHOT_DTYPE` array → :class:`Snapshot`."""
    return Snapshot(int(r["device_id"]), int(r["frame"]), tuple(int(x) for x in r["iq"]),
                    tuple(int(x) for x in r["iv"]), tuple(int(x) for x in r["mag"]), int(r["baro"]),
                    int(r["status"]), int(r["acc_clip"]), int(r["gyr_clip"]))


def snapshots_to_array(snapshots: Sequence[Snapshot]) -> np.ndarray:
    return decode_snapshots(b"".join(encode_snapshot(s) for s in snapshots))


def _qmul(p: np.ndarray, q: np.ndarray) -> list[float]:
    pw, px, py, pz = p.tolist()
    qw, qx, qy, qz = q.tolist()
    return [pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw]


# ----------------------------------------------------------------------------------------------------
# the data message
# ----------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class AwindaSample:
    """One decoded Awinda data message: which bus id sent it, the snapshot, RSSI (dBm, None if absent),
    whether it was a retransmission (XDI 0xC811), and the byte offset of the message."""

    bid: int
    snapshot: Snapshot
    rssi: int | None
    retransmitted: bool
    offset: int = 0


def encode_data_payload(snapshot: Snapshot, *, rssi: int | None = -50, retransmitted: bool = False) -> bytes:
    """MTData2 payload ``C8 10 2E <snapshot> E0 40 01 <rssi>`` (``C8 11`` for a retransmission)."""
    xdi = md.AWINDA_SNAPSHOT_RETRANSMITTED if retransmitted else md.AWINDA_SNAPSHOT
    items: list[tuple[int, object]] = [(xdi, encode_snapshot(snapshot))]
    if rssi is not None:
        items.append((md.RSSI, int(rssi)))
    return md.encode_mtdata2(items)


def encode_data_message(bid: int, snapshot: Snapshot, *, rssi: int | None = -50,
                        retransmitted: bool = False) -> bytes:
    """The whole frame ``FA <bid> 36 35 … CS`` of one MTw sample."""
    return encode_frame(MID.MT_DATA2, encode_data_payload(snapshot, rssi=rssi, retransmitted=retransmitted),
                        bid=bid)


def encode_data_messages(bid: int, snapshots: np.ndarray, *, rssi: int | np.ndarray = -50,
                         retransmitted: bool | np.ndarray = False) -> np.ndarray:
    """Vectorised :func:`encode_data_message` for a :data:`SNAPSHOT_DTYPE` array (N,): returns the N
    frames as an (N, 58) uint8 array (each row one frame)."""
    snaps = np.ascontiguousarray(snapshots, dtype=SNAPSHOT_DTYPE)
    n = snaps.shape[0]
    out = np.zeros((n, 58), dtype=np.uint8)
    out[:, 0:4] = (0xFA, bid, MID.MT_DATA2, DATA_MESSAGE_LENGTH)
    out[:, 4:7] = tuple(_FAST_HEAD)
    out[:, 5] = np.where(np.asarray(retransmitted, dtype=bool), 0x11, 0x10)
    out[:, 7:53] = snaps.view(np.uint8).reshape(n, SNAPSHOT.size)
    out[:, 53:56] = tuple(_RSSI_HEAD)
    out[:, 56] = np.asarray(rssi, dtype=np.int64) & 0xFF
    out[:, 57] = (-out[:, 1:57].sum(axis=1, dtype=np.int64)) & 0xFF
    return out


def is_fast_data_payload(payload: bytes) -> bool:
    """True for the standard 53-byte layout (snapshot + RSSI), which can be decoded in bulk."""
    return (len(payload) == DATA_MESSAGE_LENGTH and payload[49:52] == _RSSI_HEAD
            and (payload[:3] == _FAST_HEAD or payload[:3] == _FAST_HEAD_RETX))


def decode_data_message(msg: Message) -> AwindaSample | None:
    """An MTData2 message carrying an AwindaSnapshot → :class:`AwindaSample`; None if it has no snapshot.
    Raises :class:`~backend.devices.mtdata2.MTData2Error` for a malformed payload."""
    snap = None
    rssi = None
    retx = False
    for it in md.decode_mtdata2(msg.payload):
        if it.type_id == md.AWINDA_SNAPSHOT and snap is None:
            snap = decode_snapshot(it.value)
            retx = it.retransmitted
        elif it.type_id == md.RSSI:
            rssi = it.value
    if snap is None:
        return None
    return AwindaSample(msg.bid, snap, rssi, retx, msg.offset)


# ----------------------------------------------------------------------------------------------------
# merging live data and retransmissions
# ----------------------------------------------------------------------------------------------------

def unwrap_u32(frames: np.ndarray, reference: int | None = None) -> np.ndarray:
    """u32 frame numbers → int64 on a continuous scale, each taken as the value nearest ``reference``
    (default: the first frame) modulo 2³²: works while all frames lie within ±2³¹ of it (> 8 months)."""
    f = np.asarray(frames, dtype=np.int64)
    if f.size == 0:
        return f
    ref = int(f[0]) if reference is None else int(reference)
    d = (f - ref) % (1 << 32)
    d = np.where(d >= (1 << 31), d - (1 << 32), d)
    return ref + d


@dataclass
class MergedStream:
    """One MTw's snapshots after merging: sorted by unwrapped ``frame``, one per frame.

    ``index`` (N,) are the positions of the kept snapshots in the input; ``duplicates``: snapshots dropped
    because their frame was already present (``conflicts`` of them with different content);
    ``retransmissions_used``: retransmitted snapshots that filled a gap of the live stream.
    """

    frame: np.ndarray
    index: np.ndarray
    duplicates: int
    conflicts: int
    retransmissions_used: int


def merge_snapshots(frame_u32: np.ndarray, retransmitted: np.ndarray, raw: np.ndarray | None = None) -> MergedStream:
    """Merge one MTw's live and retransmitted snapshots (in arrival order).

    The first snapshot received for a frame is kept — live data normally, a retransmission when the live
    sample was lost; later ones for the same frame are duplicates and dropped.  ``raw`` (N, 46) uint8,
    optional, lets duplicates with different content be counted as conflicts.
    """
    frame = unwrap_u32(frame_u32)
    retx = np.asarray(retransmitted, dtype=bool)
    order = np.argsort(frame, kind="stable")            # stable: the first arrival of a frame comes first
    f_sorted = frame[order]
    first = np.ones(f_sorted.size, dtype=bool)
    first[1:] = f_sorted[1:] != f_sorted[:-1]
    keep = order[first]
    dup = order[~first]
    conflicts = 0
    if raw is not None and dup.size:
        # compare each duplicate with the kept snapshot of its frame
        kept_of = np.searchsorted(f_sorted[first], frame[dup])
        conflicts = int(np.count_nonzero(np.any(raw[dup] != raw[keep[kept_of]], axis=1)))
    return MergedStream(frame[keep], keep, int(dup.size), conflicts, int(np.count_nonzero(retx[keep])))


# ----------------------------------------------------------------------------------------------------
# master messages (§6.4): known bytes, partly guessed meaning
# ----------------------------------------------------------------------------------------------------

INDICATION_RECORDING_STARTED = 0x11
INDICATION_RECORDING_STOPPED = 0x12
INDICATION_FLUSHED = 0x13            # [I]
INDICATION_LINK_STATISTICS = 0x18    # [I]
INDICATION_MTW_0x1A = 0x1A           # [U]
INDICATION_MTW_0x0C = 0x0C           # [U]


@dataclass(frozen=True)
class MasterIndication:
    """A decoded MasterIndication (``0x46``).  ``certain`` is False where the meaning is a guess."""

    subtype: int
    name: str
    fields: dict
    certain: bool
    raw: bytes


def decode_master_indication(payload: bytes) -> MasterIndication:
    """Decode a MasterIndication payload (first byte = subtype).

    * ``0x11`` recording started: ``u32 timestamp (ms? [I]), u16 first frame (low 16 bits)`` — the bytes and
      the frame meaning are [V], the timestamp unit [I];
    * ``0x12`` recording stopped: same layout, the last frame;
    * ``0x13`` flushed/end [I]: ``00 00 <u16 last frame> 00``;
    * ``0x18`` per-MTw link statistics [I]: 32 × ``(u32 device id, u8 value)``, value probably missed packets;
    * ``0x1A`` (``u32 device id, u8``) and ``0x0C`` (``u8``): meaning unknown [U].

    Unknown subtypes and lengths are returned with ``name='unknown'`` and the raw bytes.
    """
    payload = bytes(payload)
    if not payload:
        return MasterIndication(-1, "empty", {}, False, payload)
    sub = payload[0]
    body = payload[1:]
    if sub in (INDICATION_RECORDING_STARTED, INDICATION_RECORDING_STOPPED) and len(body) == 6:
        ts, fr = struct.unpack(">IH", body)
        name = "recording started" if sub == INDICATION_RECORDING_STARTED else "recording stopped"
        return MasterIndication(sub, name, {"timestamp_ms_guess": ts, "frame_low16": fr}, True, payload)
    if sub == INDICATION_FLUSHED and len(body) == 5:
        return MasterIndication(sub, "flushed (guess)", {"frame_low16": struct.unpack(">H", body[2:4])[0]},
                                False, payload)
    if sub == INDICATION_LINK_STATISTICS and len(body) % 5 == 0:
        stats = {}
        for k in range(0, len(body), 5):
            dev, val = struct.unpack_from(">IB", body, k)
            if dev:
                stats[dev] = val
        return MasterIndication(sub, "link statistics (guess)", {"per_device": stats}, False, payload)
    if sub == INDICATION_MTW_0x1A and len(body) == 5:
        dev, val = struct.unpack(">IB", body)
        return MasterIndication(sub, "unknown MTw indication 0x1A", {"device_id": dev, "value": val}, False,
                                payload)
    if sub == INDICATION_MTW_0x0C and len(body) == 1:
        return MasterIndication(sub, "unknown MTw indication 0x0C", {"value": body[0]}, False, payload)
    return MasterIndication(sub, "unknown", {}, False, payload)


def encode_recording_indication(started: bool, timestamp_ms: int, frame: int) -> bytes:
    """Payload of MasterIndication ``0x11`` (started) / ``0x12`` (stopped)."""
    sub = INDICATION_RECORDING_STARTED if started else INDICATION_RECORDING_STOPPED
    return bytes((sub,)) + struct.pack(">IH", timestamp_ms & 0xFFFFFFFF, frame & 0xFFFF)


def encode_flushed_indication_guess(last_frame: int) -> bytes:
    """Payload of MasterIndication ``0x13`` as observed (``13 00 00 <u16 last frame> 00``); meaning [I]."""
    return bytes((INDICATION_FLUSHED, 0, 0)) + struct.pack(">H", last_frame & 0xFFFF) + b"\0"


def encode_link_statistics_guess(values: dict[int, int]) -> bytes:
    """Payload of MasterIndication ``0x18`` as observed (161 bytes: 32 slots of ``u32 id, u8 value``)."""
    slots = list(values.items())[:32]
    slots += [(0, 0)] * (32 - len(slots))
    return bytes((INDICATION_LINK_STATISTICS,)) + b"".join(struct.pack(">IB", d, v & 0xFF) for d, v in slots)


@dataclass(frozen=True)
class MasterSettings:
    """MasterSettings (``0x8B``): master id and product code are [V]; the rest is kept raw [U]."""

    master_id: int
    product_code: str
    rest: bytes


def decode_master_settings(payload: bytes) -> MasterSettings:
    if len(payload) < 24:
        raise ValueError(f"a MasterSettings message has at least 24 bytes, this one {len(payload)}")
    master = struct.unpack_from(">I", payload, 0)[0]
    code = payload[4:24].decode("ascii", errors="replace").rstrip(" \x00")
    return MasterSettings(master, code, bytes(payload[24:]))


def encode_master_settings(master_id: int, product_code: str = "AW-A2", rest: bytes = bytes(123)) -> bytes:
    """A MasterSettings payload (147 bytes by default, as observed); the bytes after the product code
    are unknown [U] and zero unless given."""
    return struct.pack(">I", master_id) + product_code.encode("ascii").ljust(20, b" ")[:20] + bytes(rest)


def master_settings_update_rate_guess(settings: MasterSettings) -> int | None:
    """UNCERTAIN [U] (§6.4): in the one log seen, bytes 6–7 after the product code were ``00 64`` = 100,
    the update rate.  Returns that u16 (or None if too short).  Do not rely on it; use the output
    configuration (:data:`~backend.devices.mtdata2.AWINDA_SNAPSHOT` frequency) instead."""
    if len(settings.rest) < 8:
        return None
    return struct.unpack_from(">H", settings.rest, 6)[0]


def update_rate_from_output_configuration_guess(config: Iterable[tuple[int, int]]) -> float | None:
    """INFERRED [I] (§6.3): the station's OutputConfiguration ack ``[(0xC810, rate)]`` gives the update
    rate in Hz.  Returns it, or None if there is no AwindaSnapshot entry with a real frequency."""
    for xdi, freq in config:
        if (xdi & md.XDI_TYPE_MASK) == md.AWINDA_SNAPSHOT and 0 < freq < 0xFFFF:
            return float(freq)
    return None


def is_awinda_station_id(device_id: int) -> bool:
    """Awinda2 station (``(id & 0x8FFF0000) == 0x01200000``), §6.2."""
    return (device_id & 0x8FFF0000) == 0x01200000


def is_awinda_dongle_id(device_id: int) -> bool:
    return (device_id & 0x8FFF0000) == 0x01210000


def is_mtw2_id(device_id: int) -> bool:
    """MTw2 (``(id & 0x00FF0000) == 0x00B40000``, e.g. 00B4227C, 10B426DB), §6.2."""
    return (device_id & 0x00FF0000) == 0x00B40000


__all__ = [
    "SNAPSHOT", "SNAPSHOT_DTYPE", "Snapshot", "decode_snapshot", "encode_snapshot", "decode_snapshots",
    "snapshot_from_record", "snapshots_to_array", "encode_data_messages",
    "decode_quaternion", "encode_quaternion", "rotation_status", "wrap28", "gyr_from_quaternions",
    "acc_from_velocity_increments", "imu_from_snapshots", "SnapshotIntegrator", "AwindaSample",
    "encode_data_payload", "encode_data_message", "decode_data_message", "is_fast_data_payload", "unwrap_u32",
    "MergedStream", "merge_snapshots", "MasterIndication", "decode_master_indication",
    "encode_recording_indication", "encode_flushed_indication_guess", "encode_link_statistics_guess",
    "MasterSettings", "decode_master_settings", "encode_master_settings", "master_settings_update_rate_guess",
    "update_rate_from_output_configuration_guess", "is_awinda_station_id", "is_awinda_dongle_id", "is_mtw2_id",
    "IQ_SCALE", "IV_SCALE", "MAG_SCALE",
]
