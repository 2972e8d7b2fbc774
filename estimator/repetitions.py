"""Repetitions and gait cycles: segmentation, 0–100 % normalisation, per-cycle metrics and their statistics.

Pure functions over arrays; angles in degrees (the estimator's edge), time in seconds, angular rate in
rad/s.  The same functions feed the dashboard and the PDF report (computed once, in one place).

Lunges and squats (:func:`segment_repetitions`)
    A repetition is one excursion of knee flexion away from the standing baseline and back.  Baseline =
    5th percentile of flexion; the session amplitude A = 95th percentile − baseline.  Samples above
    ``baseline + max(3°, 0.08·A)`` form excursions (gaps < 0.15 s bridged, blips < 0.3 s dropped).  An
    excursion holding several prominent flexion peaks (prominence ≥ half its height and ≥ 0.4·A:
    continuous squats without a pause) is split at the deepest point between them.  Each repetition runs from
    the last sample at ≤ baseline + 1° before it (the start of the movement) to the first such sample after
    it.  A repetition whose peak excursion is below 60 % of the session's median peak is *incomplete* (an
    aborted repetition): listed, flagged, and left out of the statistics.

Gait (:func:`gait_events`, :func:`segment_strides`)
    Events from the shank's sagittal angular rate (about the segment's +Z, the flexion axis; positive when
    the shank swings forward), following Aminian et al. (2002) and Salarian et al. (2004): mid-swing =
    the prominent positive peaks (≥ max(50°/s, 30 % of the 99th percentile), ≥ 0.5 s apart, on the rate
    low-passed at 6 Hz); heel strike = the first local minimum within 0.45 s after a mid-swing peak,
    toe-off = the deepest minimum within 0.6 s before it (both on the rate low-passed at 15 Hz).  A stride
    is heel strike to the next heel strike of the same leg, 0.6–2.5 s long (longer: a pause or a turn in
    between, not a stride).

    Aminian K, Najafi B, Büla C, Leyvraz PF, Robert P. Spatio-temporal parameters of gait measured by an
    ambulatory system using miniature gyroscopes. J Biomech 2002;35:689–699.
    Salarian A, Russmann H, Vingerhoets FJ, et al. Gait assessment in Parkinson's disease: toward an
    ambulatory system for long-term monitoring. IEEE Trans Biomed Eng 2004;51:1434–1443.

Symmetry index (:func:`symmetry_index`): Robinson RO, Herzog W, Nigg BM. Use of force platform variables
to quantify the effects of chiropractic manipulation on gait symmetry. J Manipulative Physiol Ther
1987;10:172–176:  SI = 100 · (right − left) / (½ · (right + left)), in %; 0 = symmetric.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from scipy.signal import butter, filtfilt, find_peaks

from estimator import quaternion as qu

ANGLES = ("flexion", "varus", "internal_rotation")
METRICS = ("peak_flexion_deg", "flexion_rom_deg", "varus_rom_deg", "internal_rotation_rom_deg",
           "varus_at_peak_flexion_deg", "internal_rotation_at_peak_flexion_deg", "duration_s")
REPETITION_TASKS = ("lunge", "squat")
GAIT_TASKS = ("gait",)
NORMALISED_POINTS = 101      # 0, 1, …, 100 % of the cycle


@dataclass(frozen=True)
class Cycle:
    """One repetition or stride: samples ``start_index`` … ``end_index`` inclusive.

    complete : False for an aborted repetition (see ``note``); incomplete cycles are never in the statistics.
    toe_off_pct : strides only, toe-off as % of the stride (the stance phase), else None.
    outlier : why the cycle is an outlier, or "" (:func:`flag_outlier_cycles`).
    """

    number: int                 # 1-based, in time order, as the clinician sees it
    kind: str                   # "repetition" | "stride"
    start_index: int
    end_index: int
    start_s: float
    end_s: float
    complete: bool = True
    note: str = ""
    toe_off_pct: float | None = None
    # why this cycle is an outlier (:func:`flag_outlier_cycles`), "" when it is not: excluded from the
    # statistics by default, the clinician can include it again
    outlier: str = ""

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Cycle:
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


def _lowpass(x: np.ndarray, rate_hz: float, cutoff_hz: float) -> np.ndarray:
    if cutoff_hz >= 0.45 * rate_hz or x.shape[0] < 20:
        return np.asarray(x, dtype=float)
    b, a = butter(2, cutoff_hz / (0.5 * rate_hz))
    return filtfilt(b, a, x, axis=0)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) inclusive index runs where ``mask`` is True."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(int))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


# ---- lunges and squats -------------------------------------------------------------------------------------

def segment_repetitions(time_s: np.ndarray, flexion_deg: np.ndarray, *, min_amplitude_deg: float = 10.0,
                        incomplete_fraction: float = 0.6) -> list[Cycle]:
    """Repetitions of a lunge or squat session from knee flexion (module docstring).

    time_s, flexion_deg : (N,).  Returns the repetitions in time order (incomplete ones flagged).
    """
    t = np.asarray(time_s, dtype=float)
    f = np.asarray(flexion_deg, dtype=float)
    n = f.shape[0]
    if n < 10:
        return []
    rate = (n - 1) / (t[-1] - t[0])
    base = float(np.percentile(f, 5))
    amp = float(np.percentile(f, 95)) - base
    if amp < min_amplitude_deg:
        return []
    level = base + max(3.0, 0.08 * amp)
    runs = _runs(f > level)
    # bridge short dips (noise around the level), drop blips
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and (a - merged[-1][1]) / rate < 0.15:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    runs = [(a, b) for a, b in merged if (b - a) / rate >= 0.3]

    # split excursions holding several prominent peaks at the deepest point between them
    pieces: list[tuple[int, int]] = []
    for a, b in runs:
        seg = f[a:b + 1]
        height = float(seg.max()) - level
        # prominent relative to the excursion and to the session (a lunge's step-out bumps are not peaks)
        prominence = max(0.5 * height, 0.4 * amp, min_amplitude_deg)
        peaks, _ = find_peaks(seg, prominence=prominence, distance=max(1, int(0.5 * rate)))
        cuts = [a + int(p0 + np.argmin(seg[p0:p1 + 1])) for p0, p1 in zip(peaks[:-1], peaks[1:], strict=True)]
        bounds = [a] + cuts + [b]
        pieces.extend((bounds[i], bounds[i + 1]) for i in range(len(bounds) - 1))
    if not pieces:
        return []

    # extend each piece to where the movement starts and ends (flexion back within 1° of the baseline),
    # never into the neighbouring repetition
    quiet = f <= base + 1.0
    reps = []
    for k, (a, b) in enumerate(pieces):
        lo = pieces[k - 1][1] if k > 0 else 0
        hi = pieces[k + 1][0] if k + 1 < len(pieces) else n - 1
        s = a
        if k == 0 or a != pieces[k - 1][1]:           # not a split point: walk back to the quiet baseline
            before = np.flatnonzero(quiet[lo:a + 1])
            s = lo + int(before[-1]) if before.size else lo
        e = b
        if k + 1 == len(pieces) or b != pieces[k + 1][0]:
            after = np.flatnonzero(quiet[b:hi + 1])
            e = b + int(after[0]) if after.size else hi
        reps.append((s, e))

    peaks = np.array([float(f[s:e + 1].max()) - base for s, e in reps])
    typical = float(np.median(peaks))
    out = []
    for i, ((s, e), pk) in enumerate(zip(reps, peaks, strict=True)):
        complete = pk >= incomplete_fraction * typical
        note = "" if complete else (f"incomplete: peak flexion {pk + base:.0f}° is below "
                                    f"{100 * incomplete_fraction:.0f}% of the typical {typical + base:.0f}°")
        out.append(Cycle(number=i + 1, kind="repetition", start_index=int(s), end_index=int(e),
                         start_s=float(t[s]), end_s=float(t[e]), complete=bool(complete), note=note))
    return out


# ---- gait --------------------------------------------------------------------------------------------------

def shank_sagittal_rate(shank_gyr: np.ndarray, q_shank_sensor_segment: np.ndarray) -> np.ndarray:
    """(N,) rad/s: the shank's angular rate about its segment +Z (the flexion axis, pointing to the subject's
    right on both legs); positive while the shank swings forward (its distal end moving anteriorly).

    shank_gyr : (N, 3) rad/s in the sensor frame; q_shank_sensor_segment : (4,) segment → sensor.
    """
    w_seg = qu.rotate(qu.conjugate(np.asarray(q_shank_sensor_segment, dtype=float)), np.asarray(shank_gyr, float))
    return w_seg[:, 2]


@dataclass(frozen=True)
class GaitEvents:
    """Indices into the recording (int arrays, increasing)."""

    mid_swing: np.ndarray
    heel_strike: np.ndarray      # one per mid-swing (−1 where none was found)
    toe_off: np.ndarray          # one per mid-swing (−1 where none was found)


def gait_events(time_s: np.ndarray, shank_rate_rad_s: np.ndarray) -> GaitEvents:
    """Mid-swing, heel strike and toe-off of the measured leg from its shank sagittal rate (module docstring)."""
    t = np.asarray(time_s, dtype=float)
    w = np.degrees(np.asarray(shank_rate_rad_s, dtype=float))
    n = w.shape[0]
    empty = np.zeros(0, dtype=int)
    if n < 20:
        return GaitEvents(empty, empty, empty)
    rate = (n - 1) / (t[-1] - t[0])
    smooth = _lowpass(w, rate, 6.0)
    detail = _lowpass(w, rate, 15.0)
    height = max(50.0, 0.3 * float(np.percentile(smooth, 99)))
    ms, _ = find_peaks(smooth, height=height, distance=max(1, int(0.5 * rate)), prominence=0.5 * height)
    hs, to = [], []
    after, before = int(round(0.45 * rate)), int(round(0.6 * rate))
    for p in ms:
        seg = detail[p:min(n, p + after + 1)]
        mins = np.flatnonzero((seg[1:-1] < seg[:-2]) & (seg[1:-1] <= seg[2:])) + 1 if seg.size >= 3 else empty
        hs.append(int(p + mins[0]) if mins.size else -1)
        lo = max(0, p - before)
        seg = detail[lo:p + 1]
        to.append(int(lo + np.argmin(seg)) if seg.size and np.argmin(seg) > 0 else -1)
    return GaitEvents(ms.astype(int), np.array(hs, dtype=int), np.array(to, dtype=int))


def segment_strides(time_s: np.ndarray, events: GaitEvents, *, min_stride_s: float = 0.6,
                    max_stride_s: float = 2.5) -> list[Cycle]:
    """Strides (heel strike → next heel strike) from :func:`gait_events`; the toe-off inside each stride
    gives ``toe_off_pct`` (stance phase in % of the stride)."""
    t = np.asarray(time_s, dtype=float)
    out: list[Cycle] = []
    hs, to = events.heel_strike, events.toe_off
    for k in range(len(hs) - 1):
        a, b = int(hs[k]), int(hs[k + 1])
        if a < 0 or b <= a:
            continue
        dur = t[b] - t[a]
        if not (min_stride_s <= dur <= max_stride_s):
            continue
        toe = int(to[k + 1])       # the toe-off before the next mid-swing lies inside this stride
        pct = 100.0 * (t[toe] - t[a]) / dur if a < toe < b else None
        out.append(Cycle(number=len(out) + 1, kind="stride", start_index=a, end_index=b, start_s=float(t[a]),
                         end_s=float(t[b]), toe_off_pct=None if pct is None else float(pct)))
    return out


def find_cycles(task: str, time_s: np.ndarray, flexion_deg: np.ndarray, *, shank_gyr: np.ndarray | None = None,
                q_shank_sensor_segment: np.ndarray | None = None) -> list[Cycle]:
    """Repetitions (lunge, squat) or strides (gait) of a session; [] for other tasks."""
    if task in REPETITION_TASKS:
        return segment_repetitions(time_s, flexion_deg)
    if task in GAIT_TASKS:
        if shank_gyr is None or q_shank_sensor_segment is None:
            raise ValueError("gait cycles need the shank gyroscope and the shank segment frame")
        rate = shank_sagittal_rate(shank_gyr, q_shank_sensor_segment)
        return segment_strides(time_s, gait_events(time_s, rate))
    return []


# ---- outliers ----------------------------------------------------------------------------------------------

# A cycle's flexion band (median ±2·sd over the cycle) wider than this is not a measurement a clinician can
# compare: 10° is a sixth of a walking knee's flexion range (~60°) and twice the smallest change that gait
# studies treat as clinically meaningful (~5°, McGinley et al. 2009, Gait Posture 29:360).
OUTLIER_BAND_DEG = 10.0
# ... and wider than the other cycles' (median) by this factor: a band that is wide on every cycle is the
# recording's (its warning says so), not one cycle's
OUTLIER_BAND_RATIO = 1.5
# a cycle whose peak flexion or whose flexion curve is this many robust SDs from the median of the cycles
# (MAD·1.4826, Iglewicz & Hoaglin 1993's modified z-score > 3.5), and at least the floor away, is an outlier
OUTLIER_Z = 3.5
OUTLIER_PEAK_FLOOR_DEG = 10.0
OUTLIER_SHAPE_FLOOR_DEG = 8.0
OUTLIER_MIN_CYCLES = 4          # fewer: no "typical" cycle to compare with


def flag_outlier_cycles(time_s: np.ndarray, flexion_deg: np.ndarray, flexion_sd_deg: np.ndarray,
                        cycles: Sequence[Cycle]) -> list[Cycle]:
    """``cycles`` with :attr:`Cycle.outlier` set where a complete cycle is not comparable with the others.

    Two reasons, each with its justification above: the estimate's own band is too wide there, in absolute
    terms and against the other cycles' (the estimate had not settled, e.g. a walk with no standing start), or its peak
    flexion or its normalised flexion curve (RMS from the median curve) is a robust outlier among the complete
    cycles.  time_s (N,) s; flexion_deg, flexion_sd_deg (N,) degrees."""
    complete = [c for c in cycles if c.complete]
    band = {c.number: float(np.median(2.0 * np.asarray(flexion_sd_deg)[c.start_index:c.end_index + 1]))
            for c in complete}
    reasons: dict[int, str] = {}
    typical_band = float(np.median(list(band.values()))) if band else 0.0
    for c in complete:
        if band[c.number] > OUTLIER_BAND_DEG and band[c.number] > OUTLIER_BAND_RATIO * typical_band:
            reasons[c.number] = (f"its flexion uncertainty is ±{band[c.number]:.0f}° (the other cycles' ±"
                                 f"{typical_band:.0f}°): the estimate had not settled")
    if len(complete) >= OUTLIER_MIN_CYCLES:
        peaks = np.array([float(np.max(np.asarray(flexion_deg)[c.start_index:c.end_index + 1])) for c in complete])
        curves = np.array([normalise(time_s, flexion_deg, c) for c in complete])
        median_curve = np.median(curves, axis=0)
        shape = np.sqrt(np.mean((curves - median_curve) ** 2, axis=1))
        for values, floor, what in ((peaks, OUTLIER_PEAK_FLOOR_DEG, "peak"), (shape, OUTLIER_SHAPE_FLOOR_DEG, "shape")):
            centre = float(np.median(values))
            spread = 1.4826 * float(np.median(np.abs(values - centre)))
            limit = max(OUTLIER_Z * spread, floor)
            for c, v in zip(complete, values, strict=True):
                if abs(v - centre) > limit and c.number not in reasons:
                    reasons[c.number] = (
                        f"its peak flexion of {v:.0f}° is far from the typical {centre:.0f}° of these cycles"
                        if what == "peak" else
                        f"its flexion curve differs from the typical cycle by {v:.0f}° RMS (typical "
                        f"{centre:.0f}°)")
    return [replace(c, outlier=reasons.get(c.number, "")) for c in cycles]


# ---- normalisation, metrics, statistics -------------------------------------------------------------------

def normalise(time_s: np.ndarray, values: np.ndarray, cycle: Cycle, points: int = NORMALISED_POINTS) -> np.ndarray:
    """(points,) values of one cycle resampled at 0 … 100 % of its duration (linear interpolation)."""
    t = np.asarray(time_s, dtype=float)[cycle.start_index:cycle.end_index + 1]
    v = np.asarray(values, dtype=float)[cycle.start_index:cycle.end_index + 1]
    grid = np.linspace(t[0], t[-1], points)
    return np.interp(grid, t, v)


def cycle_metrics(angles: dict[str, np.ndarray], cycle: Cycle) -> dict[str, float]:
    """The clinician's numbers for one cycle (:data:`METRICS`), degrees and seconds.

    angles : {"flexion": (N,), "varus": (N,), "internal_rotation": (N,)} in degrees.
    """
    sl = slice(cycle.start_index, cycle.end_index + 1)
    f, v, r = (np.asarray(angles[k], dtype=float)[sl] for k in ANGLES)
    i = int(np.argmax(f))
    return {"peak_flexion_deg": float(f[i]), "flexion_rom_deg": float(np.ptp(f)), "varus_rom_deg": float(np.ptp(v)),
            "internal_rotation_rom_deg": float(np.ptp(r)), "varus_at_peak_flexion_deg": float(v[i]),
            "internal_rotation_at_peak_flexion_deg": float(r[i]), "duration_s": float(cycle.duration_s)}


@dataclass(frozen=True)
class CycleStatistics:
    """Per-cycle rows and mean ± SD over the included cycles (complete and not excluded by the clinician).

    rows : one dict per cycle: number, start_s, end_s, complete, excluded, included, note, toe_off_pct and
        every :data:`METRICS` value.
    mean, sd : {metric: value} over the included cycles (sd with ddof=1; None with fewer than 2 cycles;
        mean None with none).
    curves : {angle: (n_cycles, 101)} normalised curves of every cycle (same order as rows), degrees.
    curve_mean, curve_sd : {angle: (101,)} over the included cycles (NaN when too few).
    """

    rows: list[dict]
    mean: dict[str, float | None]
    sd: dict[str, float | None]
    included: list[int]
    curves: dict[str, np.ndarray] = field(repr=False)
    curve_mean: dict[str, np.ndarray] = field(repr=False)
    curve_sd: dict[str, np.ndarray] = field(repr=False)


def cycle_statistics(time_s: np.ndarray, angles: dict[str, np.ndarray], cycles: Sequence[Cycle],
                     excluded: Iterable[int] = ()) -> CycleStatistics:
    """Metrics and normalised curves of ``cycles``; ``excluded`` = cycle numbers the clinician left out."""
    excluded = set(int(x) for x in excluded)
    rows, curves = [], {k: [] for k in ANGLES}
    for c in cycles:
        m = cycle_metrics(angles, c)
        inc = c.complete and c.number not in excluded
        rows.append({"number": c.number, "kind": c.kind, "start_s": c.start_s, "end_s": c.end_s,
                     "complete": c.complete, "excluded": c.number in excluded, "included": inc, "note": c.note,
                     "toe_off_pct": c.toe_off_pct, "outlier": c.outlier, **m})
        for k in ANGLES:
            curves[k].append(normalise(time_s, angles[k], c))
    included = [r["number"] for r in rows if r["included"]]
    mean, sd = {}, {}
    for metric in METRICS + ("toe_off_pct",):
        vals = np.array([r[metric] for r in rows if r["included"] and r[metric] is not None], dtype=float)
        mean[metric] = float(vals.mean()) if vals.size else None
        sd[metric] = float(vals.std(ddof=1)) if vals.size >= 2 else None
    arr = {k: (np.array(v) if v else np.zeros((0, NORMALISED_POINTS))) for k, v in curves.items()}
    mask = np.array([r["included"] for r in rows], dtype=bool)
    cmean, csd = {}, {}
    for k in ANGLES:
        sel = arr[k][mask] if mask.size else arr[k]
        cmean[k] = sel.mean(axis=0) if sel.shape[0] else np.full(NORMALISED_POINTS, np.nan)
        csd[k] = sel.std(axis=0, ddof=1) if sel.shape[0] >= 2 else np.full(NORMALISED_POINTS, np.nan)
    return CycleStatistics(rows=rows, mean=mean, sd=sd, included=included, curves=arr, curve_mean=cmean,
                           curve_sd=csd)


def symmetry_index(right: float | None, left: float | None) -> float | None:
    """Robinson symmetry index in %: 100·(R − L)/(½(R + L)); None when undefined (missing or R + L ≈ 0)."""
    if right is None or left is None:
        return None
    denom = 0.5 * (right + left)
    if abs(denom) < 1e-9:
        return None
    return float(100.0 * (right - left) / denom)


__all__ = ["Cycle", "CycleStatistics", "GaitEvents", "METRICS", "ANGLES", "segment_repetitions",
           "shank_sagittal_rate", "gait_events", "segment_strides", "find_cycles", "normalise", "cycle_metrics",
           "cycle_statistics", "symmetry_index"]
