"""How much of each sensor's signal a reader filled in, said in one warning per sensor.

Every reader fills short holes (at most :data:`~backend.formats.open_csv.MAX_FILL_S`, 100 ms) and reports
them here, per sensor: the share of the sensor's samples that were filled, the longest gap (samples and
ms), the user's file name (never a server path) and where the gaps are.  Above the limits below the warning
is the louder ``input_mostly_filled``: the curves in the filled parts are interpolated, not measured.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import PurePath

import numpy as np

from estimator.warning_codes import AnalysisWarning

# Why 10 %: the band's coverage was measured on recordings where every sample is measured (in simulated
# tests the true angle lay inside it in ~93 % of samples, 80 % at worst: estimator.uncertainty.BAND_MEANING).
# A filled sample carries no measurement, but the smoother treats it as one, so the band is no wider there.
# Once a sensor's filled share reaches 10 % — more than the ~7 % of samples the band already misses on
# average — the coverage figure no longer describes this recording, and a tenth of the curve is drawn from
# neighbours rather than measured.  Below it the fills are scattered single samples inside what the band
# allows for.
MOSTLY_FILLED_SHARE = 0.10
# Why 50 ms: filling a gap of length T straight across a changing angular rate misses the angle by about
# α·T³/12 (α the angular acceleration).  For a knee in swing (α ≈ 150 rad/s²) that is ~0.1° at 50 ms, ~0.3°
# — a good recording's whole band — at 75 ms, and ~0.7° at the 100 ms fill limit.  Beyond half the fill
# limit, the curve across the gap may lie outside its band.
LONG_GAP_S = 0.050


def runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and stop (exclusive) indexes of the runs of True in a 1-D boolean mask."""
    d = np.diff(np.concatenate(([0], np.asarray(mask, dtype=np.int8), [0])))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def display_name(file: str | None) -> str | None:
    """The file's base name: what the user calls it (a server's or a shell's directories are not shown)."""
    if not file:
        return None
    return PurePath(str(file).replace("\\", "/")).name or str(file)


def percent(share: float) -> str:
    """'45 %', '0.4 %', '< 0.1 %' (never '0 %' for a share above zero)."""
    pct = 100.0 * share
    if pct >= 9.95:
        return f"{pct:.0f} %"
    if pct >= 0.05:
        return f"{pct:.1f} %"
    return "< 0.1 %" if pct > 0 else "0 %"


@dataclass(frozen=True)
class SensorFill:
    """What a reader filled in for one sensor.

    segment : "thigh" or "shank"; file : the file the sensor's data came from (shown by base name);
    filled : samples filled; total : the sensor's samples in the recording; longest : the longest run of
    filled samples; rate_hz : the sampling rate; where : the reader's detail (lines, packets or frames and
    times), appended as it is; how : how the holes were filled.
    """

    segment: str
    file: str | None
    filled: int
    total: int
    longest: int
    rate_hz: float
    where: str = ""
    how: str = "interpolated from the samples around each gap"

    @property
    def share(self) -> float:
        return self.filled / self.total if self.total else 0.0

    @property
    def longest_s(self) -> float:
        return self.longest / self.rate_hz

    @property
    def mostly_filled(self) -> bool:
        # (1 + 1e-3): 3 samples at 59.999 Hz are 50 ms
        return self.share >= MOSTLY_FILLED_SHARE or self.longest_s > LONG_GAP_S * (1 + 1e-3)

    def warning(self) -> AnalysisWarning:
        name = display_name(self.file)
        who = f"{self.segment.capitalize()} sensor" + (f" ({name})" if name else "")
        verb = "were" if self.filled != 1 else "was"
        text = (f"{who}: {self.filled} of {self.total} samples ({percent(self.share)}) {verb} missing and "
                f"{verb} filled in, {self.how}; the longest gap is {self.longest} "
                f"sample{'s' if self.longest != 1 else ''} ({1000 * self.longest_s:.0f} ms).")
        if self.mostly_filled:
            text += (f" The {self.segment}'s curves in the filled parts are interpolated, not measured, and the "
                     f"uncertainty band does not account for them.")
        if self.where:
            text += f" Where: {self.where}."
        return AnalysisWarning("input_mostly_filled" if self.mostly_filled else "input_samples_filled", text)


def from_mask(segment: str, file: str | None, mask: np.ndarray, rate_hz: float, where: str = "",
              how: str | None = None) -> SensorFill | None:
    """A :class:`SensorFill` from a (N,) mask of the sensor's filled samples; None when nothing was filled."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return None
    a, b = runs(mask)
    kw = {} if how is None else {"how": how}
    return SensorFill(segment=segment, file=file, filled=int(mask.sum()), total=int(mask.size),
                      longest=int((b - a).max()), rate_hz=float(rate_hz), where=where, **kw)


__all__ = ["SensorFill", "from_mask", "runs", "display_name", "percent", "MOSTLY_FILLED_SHARE", "LONG_GAP_S"]
