"""Signal conditioning helpers (estimator.conditioning)."""

from __future__ import annotations

import numpy as np

from estimator.conditioning import vibration


def test_vibration_share_rms_and_peak_of_known_signals():
    rate = 100.0
    t = np.arange(0, 20, 1 / rate)
    slow = np.stack([2.0 * np.sin(2 * np.pi * 1.0 * t), np.zeros_like(t), np.zeros_like(t)], axis=1)  # knee-like
    rattle = np.stack([np.zeros_like(t), 3.0 * np.sin(2 * np.pi * 9.5 * t), np.zeros_like(t)], axis=1)
    share, rms, peak = vibration(slow + 5.0, rate)  # a constant (bias) does not count
    assert share < 1e-6 and rms < 1e-6
    share, rms, peak = vibration(rattle, rate)
    assert share > 0.999 and abs(rms - 3.0 / np.sqrt(2)) < 1e-3 and abs(peak - 9.5) < 0.06
    share, rms, peak = vibration(slow + rattle, rate)
    assert abs(share - 9.0 / 13.0) < 1e-3 and abs(peak - 9.5) < 0.06  # power 3² vs 2² + 3²
    assert vibration(np.zeros((4, 3)), rate) == (0.0, 0.0, 0.0)
