"""The input of the estimator: two synchronised 6-axis IMU streams, thigh and shank.

Units (the API contract): time in seconds, specific force in m/s² in the sensor frame (≈ +9.81 along the
axis pointing up at rest), angular rate in rad/s in the sensor frame.  No file I/O here: readers in
``backend.formats`` build a :class:`Recording`; the estimator only checks that the arrays are physically
plausible.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np

from estimator.warning_codes import AnalysisWarning

GRAVITY = 9.81  # m/s², the value used across genulab (simulator and estimator alike)

MIN_RATE_HZ = 40.0
MAX_RATE_HZ = 1000.0
MIN_DURATION_S = 5.0


class RecordingError(ValueError):
    """Input that cannot be analysed.  ``str(err)`` is a one-line reason meant for the user."""


@dataclass(frozen=True)
class Recording:
    """Thigh and shank IMU signals on one common, uniformly sampled time base.

    Attributes
    ----------
    time_s : (N,) seconds, strictly increasing, uniform spacing (readers resample small gaps).
    thigh_acc, shank_acc : (N, 3) specific force, m/s², sensor frame.
    thigh_gyr, shank_gyr : (N, 3) angular rate, rad/s, sensor frame.
    warnings : notes from reading (interpolated gaps, …), each an
        :class:`~estimator.warning_codes.AnalysisWarning` (an ``input_*`` code and the full text), carried
        into the analysis summary.  Plain strings are accepted at construction (a bare string is one note)
        and become ``AnalysisWarning("input_note", text)``, so code that builds a Recording by hand keeps
        working; the field always holds a tuple of ``AnalysisWarning`` afterwards.
    source : where it came from (a file name), for messages.
    recorded_at : when the recording started, timezone-aware and normalised to UTC, as the file states it
        (Xsens DOT ``StartTime``, MT Manager ``UTC_*`` columns or ``Start Time``, the .mtb Configuration's
        date and time); None when the file does not say.  A naive datetime is refused: a wall-clock time
        without its zone is not an instant.
    """

    time_s: np.ndarray
    thigh_acc: np.ndarray
    thigh_gyr: np.ndarray
    shank_acc: np.ndarray
    shank_gyr: np.ndarray
    warnings: tuple[AnalysisWarning, ...] = field(default=())
    source: str = "recording"
    recorded_at: datetime | None = None

    def __post_init__(self) -> None:
        if self.recorded_at is not None:
            if not isinstance(self.recorded_at, datetime) or self.recorded_at.utcoffset() is None:
                raise RecordingError(f"{self.source}: recorded_at must be a timezone-aware datetime, "
                                     f"not {self.recorded_at!r}")
            object.__setattr__(self, "recorded_at", self.recorded_at.astimezone(UTC))
        n = np.asarray(self.time_s).shape[0] if np.ndim(self.time_s) == 1 else -1
        if n < 0:
            raise RecordingError(f"{self.source}: time must be a 1-D array")
        for name in ("thigh_acc", "thigh_gyr", "shank_acc", "shank_gyr"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (n, 3):
                raise RecordingError(f"{self.source}: {name} has shape {arr.shape}, expected ({n}, 3)")
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "time_s", np.asarray(self.time_s, dtype=float))
        notes = (self.warnings,) if isinstance(self.warnings, str) else tuple(self.warnings)
        object.__setattr__(self, "warnings", tuple(
            w if isinstance(w, AnalysisWarning) else AnalysisWarning("input_note", str(w)) for w in notes))

    @property
    def n_samples(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def rate_hz(self) -> float:
        """Sampling rate from the median sample spacing, Hz."""
        return float(1.0 / np.median(np.diff(self.time_s)))

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])


def check_plausible(rec: Recording) -> None:
    """Raise :class:`RecordingError` when the recording cannot be knee-IMU data in SI units.

    Checks: finite values, rate 40–1000 Hz, ≥ 5 s, accelerometer in m/s² (not g), gyroscope in rad/s
    (not deg/s).  Column-level checks with line numbers belong to the file readers; this is the
    last line of defence for arrays built in code.
    """
    src = rec.source
    if rec.n_samples < 2:
        raise RecordingError(f"{src}: fewer than 2 samples")
    dt = np.diff(rec.time_s)
    if np.any(~np.isfinite(rec.time_s)) or np.any(dt <= 0):
        bad = int(np.argmax(~(dt > 0))) + 1
        raise RecordingError(f"{src}: time is not strictly increasing at sample {bad}")
    rate = rec.rate_hz
    # 1/median(dt) of exactly 40 or 1000 Hz timestamps comes out a few ulps off: allow 1e-6 relative
    if not (MIN_RATE_HZ * (1 - 1e-6) <= rate <= MAX_RATE_HZ * (1 + 1e-6)):
        raise RecordingError(f"{src}: sampling rate {rate:.1f} Hz is outside {MIN_RATE_HZ:.0f}–{MAX_RATE_HZ:.0f} Hz")
    if rec.duration_s < MIN_DURATION_S:
        raise RecordingError(f"{src}: recording is {rec.duration_s:.2f} s long, at least {MIN_DURATION_S:.0f} s needed")
    for seg in ("thigh", "shank"):
        acc = getattr(rec, f"{seg}_acc")
        gyr = getattr(rec, f"{seg}_gyr")
        if not (np.all(np.isfinite(acc)) and np.all(np.isfinite(gyr))):
            raise RecordingError(f"{src}: {seg} signals contain NaN or infinite values")
        unit_problem = units_problem(acc, gyr)
        if unit_problem:
            raise RecordingError(f"{src}: {seg}: {unit_problem}")


def units_problem(acc: np.ndarray, gyr: np.ndarray) -> str | None:
    """A sentence if ``acc`` (N,3) does not look like m/s² or ``gyr`` (N,3) not like rad/s, else None.

    Why these thresholds: a body-worn sensor is close to rest much of the time, so the median specific
    force magnitude is ≈ 9.81 m/s² (≈ 1 if the file is in g); knee segments never turn faster than
    ~25 rad/s (≈ 1400 °/s) and shank peaks in sprinting are ~20 rad/s, while deg/s data of ordinary
    movement exceed 30 within the first swing.
    """
    acc_norm = np.linalg.norm(acc, axis=1)
    med = float(np.median(acc_norm))
    if 0.5 <= med <= 2.0:
        return f"accelerometer median magnitude is {med:.2f}: looks like g, expected m/s² (≈ 9.81 at rest)"
    if not (4.0 <= med <= 20.0):
        return f"accelerometer median magnitude is {med:.2f}, expected m/s² (≈ 9.81 at rest)"
    gyr_p99 = float(np.percentile(np.linalg.norm(gyr, axis=1), 99.5))
    if gyr_p99 > 30.0:
        return f"gyroscope reaches {gyr_p99:.0f} (99.5th percentile): looks like deg/s, expected rad/s"
    return None
