"""Signal conditioning (paper §2.2): zero-phase low-pass, angular acceleration, quiet-window detection."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfiltfilt

from estimator.recording import GRAVITY

# The paper filters at "30 % of the sampling frequency" (0.6 × Nyquist): it removes only the top of the
# band, which is what the axis identification needs (sharp features of ω̇ must survive).
DEFAULT_CUTOFF_FRACTION = 0.3


def lowpass(x: np.ndarray, rate_hz: float, cutoff_hz: float | None = None, order: int = 3) -> np.ndarray:
    """Zero-phase Butterworth low-pass along axis 0.

    x : (N, ...) samples; rate_hz : sampling rate; cutoff_hz : default 0.3 × rate_hz (the paper), clipped
    below Nyquist.  Returns an array of the same shape.  ``sosfiltfilt`` runs the 3rd-order filter forward
    and backward, so the effective response is 6th order with zero phase.
    """
    if cutoff_hz is None:
        cutoff_hz = DEFAULT_CUTOFF_FRACTION * rate_hz
    wn = min(cutoff_hz / (0.5 * rate_hz), 0.99)
    sos = butter(order, wn, btype="low", output="sos")
    x = np.asarray(x, dtype=float)
    padlen = min(3 * (2 * len(sos) + 1), x.shape[0] - 1)
    return sosfiltfilt(sos, x, axis=0, padlen=padlen)


def angular_acceleration(gyr: np.ndarray, rate_hz: float) -> np.ndarray:
    """Angular acceleration [rad/s²] ``(N, 3)`` from angular rate [rad/s] ``(N, 3)``.

    Five-point central difference  ω̇_k ≈ (ω_{k−2} − 8ω_{k−1} + 8ω_{k+1} − ω_{k+2}) / (12 Δt).
    The paper prints the stencil without the 1/Δt factor, which makes ω̇ wrong by the factor rate_hz;
    the stencil is the standard 4th-order derivative, so we divide by 12 Δt.  Second-order one-sided
    differences at the two samples at each end.
    """
    w = np.asarray(gyr, dtype=float)
    n = w.shape[0]
    out = np.empty_like(w)
    if n < 5:
        return np.gradient(w, 1.0 / rate_hz, axis=0)
    out[2:-2] = (w[:-4] - 8.0 * w[1:-3] + 8.0 * w[3:-1] - w[4:]) * (rate_hz / 12.0)
    edge = np.gradient(w[:5], 1.0 / rate_hz, axis=0, edge_order=2)
    out[:2] = edge[:2]
    edge = np.gradient(w[-5:], 1.0 / rate_hz, axis=0, edge_order=2)
    out[-2:] = edge[-2:]
    return out


def vibration(gyr: np.ndarray, rate_hz: float, above_hz: float = 5.0) -> tuple[float, float, float]:
    """How much a sensor rotates faster than a segment can: ``(share, rms, peak_hz)`` of its angular rate
    ``gyr`` (N, 3) rad/s above ``above_hz``.

    share = fraction of the (mean-removed) rate power above ``above_hz``; rms = that band's RMS rate,
    rad/s; peak_hz = the band's strongest frequency.  Knee motion, walking included, has almost all its
    power below 5 Hz (simulated gait ≤ 2 %, real DOT/MTw walks 2–9 %); a sensor rattling on a loose strap
    puts most of it above (the qmt full-body example: 74 % at 9–10 Hz, 3.6 rad/s RMS).  A still segment's
    share is high too (white noise), which is why the caller also looks at the RMS.
    """
    w = np.asarray(gyr, dtype=float)
    w = w - w.mean(axis=0)
    n = w.shape[0]
    if n < 8:
        return 0.0, 0.0, 0.0
    power = np.sum(np.abs(np.fft.rfft(w, axis=0)) ** 2, axis=1)
    freq = np.fft.rfftfreq(n, 1.0 / rate_hz)
    high = freq > above_hz
    total = float(power[1:].sum())
    if total <= 0.0 or not high.any():
        return 0.0, 0.0, 0.0
    # Parseval: mean square of the band = 2·Σ|X_k|² / N² over the one-sided spectrum
    rms = float(np.sqrt(2.0 * power[high].sum() / n**2))
    return float(power[high].sum() / total), rms, float(freq[high][np.argmax(power[high])])


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centered moving average along axis 0 with a window of ``window`` samples (edges shrink)."""
    x = np.asarray(x, dtype=float)
    window = max(1, int(window))
    c = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), x], axis=0), axis=0)
    n = x.shape[0]
    half = window // 2
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) - half + window, 0, n)
    cnt = (hi - lo).reshape((-1,) + (1,) * (x.ndim - 1))
    return (c[hi] - c[lo]) / cnt


def motion_intensity(acc: np.ndarray, gyr: np.ndarray) -> np.ndarray:
    """A per-sample 'how much is this segment moving' score ``(N,)`` (dimensionless).

    |ω| in rad/s plus the specific-force deviation from gravity in units of g.  Quiet standing gives
    ~0.01; walking gives ≥ 0.5.
    """
    return np.linalg.norm(gyr, axis=1) + np.abs(np.linalg.norm(acc, axis=1) - GRAVITY) / GRAVITY


@dataclass(frozen=True)
class QuietWindow:
    start: int  # first sample index
    stop: int  # one past the last sample
    found_standing: bool  # True if a still period at the start of the recording was found
    score: float  # mean motion intensity inside the window (both segments)


def local_variability(acc: np.ndarray, gyr: np.ndarray, rate_hz: float, window_s: float = 0.25) -> np.ndarray:
    """How much a segment moves around ``(N,)``: moving std of the gyro [rad/s] plus moving std of the
    specific-force magnitude in units of g, over ``window_s``.

    Why spread and not magnitude: a consumer gyroscope's bias (1–3 °/s) makes a still sensor look like a
    slowly turning one, but it does not add scatter.
    """
    win = max(3, int(round(window_s * rate_hz)))
    g_mean = moving_average(gyr, win)
    g_var = np.maximum(moving_average(gyr**2, win) - g_mean**2, 0.0).sum(axis=1)
    a = np.linalg.norm(acc, axis=1)
    a_var = np.maximum(moving_average(a**2, win) - moving_average(a, win) ** 2, 0.0)
    return np.sqrt(g_var) + np.sqrt(a_var) / GRAVITY


def find_standing_window(thigh_acc: np.ndarray, thigh_gyr: np.ndarray, shank_acc: np.ndarray,
                         shank_gyr: np.ndarray, rate_hz: float, *, search_s: float = 20.0,
                         min_s: float = 1.0, max_s: float = 3.0, quiet_threshold: float = 0.06) -> QuietWindow:
    """Locate the initial quiet standing: the first ≥ ``min_s`` stretch within ``search_s`` where both
    segments are still (local variability below ``quiet_threshold`` and no sustained turning), extended up
    to ``max_s``.

    If there is none, the quietest ``min_s`` window of the whole recording is returned with
    ``found_standing=False`` (the caller warns).  Inputs (N, 3) SI units.
    """
    intensity = (local_variability(thigh_acc, thigh_gyr, rate_hz) + local_variability(shank_acc, shank_gyr, rate_hz))
    # a slow, steady turn has little scatter: also require the rate to stay below ~10 °/s (bias ≤ 3 °/s)
    turning = np.maximum(np.linalg.norm(thigh_gyr, axis=1), np.linalg.norm(shank_gyr, axis=1))
    smooth_turn = moving_average(turning, max(3, int(0.25 * rate_hz)))
    n = intensity.shape[0]
    win = max(2, int(round(min_s * rate_hz)))
    quiet = (intensity < quiet_threshold) & (smooth_turn < 0.17)
    limit = min(n, int(search_s * rate_hz))
    run_start = None
    for i in range(limit):
        if quiet[i]:
            if run_start is None:
                run_start = i
            if i - run_start + 1 >= win:
                stop = run_start + win
                max_len = int(round(max_s * rate_hz))
                while stop < n and quiet[stop] and stop - run_start < max_len:
                    stop += 1
                # trim 0.15 s at the end: the moving windows see the first movement late
                stop = max(run_start + win // 2, stop - int(0.15 * rate_hz))
                return QuietWindow(run_start, stop, True, float(np.mean(intensity[run_start:stop])))
        else:
            run_start = None
    # fallback: quietest window anywhere
    means = moving_average(intensity + smooth_turn, win)
    half = win // 2
    centre = int(np.argmin(means[half:n - half])) + half if n > win else n // 2
    start = max(0, centre - half)
    stop = min(n, start + win)
    return QuietWindow(start, stop, False, float(np.mean(intensity[start:stop])))
