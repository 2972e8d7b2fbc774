"""Repetition and stride segmentation against the simulator's truth (known repetitions, pauses, an
aborted repetition, heel strikes), and the cycle statistics."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.analysis import analyze
from estimator.repetitions import (
    Cycle,
    cycle_metrics,
    cycle_statistics,
    gait_events,
    normalise,
    segment_repetitions,
    segment_strides,
    shank_sagittal_rate,
    symmetry_index,
)
from estimator.simulate import simulate


def _angles(kin):
    return {"flexion": kin.flexion_deg, "varus": kin.varus_deg, "internal_rotation": kin.internal_rotation_deg}


@pytest.mark.parametrize("task,seed,aborted", [("lunge", 1, False), ("lunge", 2, True), ("squat", 3, True),
                                               ("squat", 4, False), ("lunge", 5, True)])
def test_repetitions_match_the_simulation(task, seed, aborted):
    sim = simulate(task, seed=seed, repetitions=5, aborted_repetition=aborted, noise="mtw")
    kin = analyze(sim.recording, side="right")
    reps = segment_repetitions(kin.time_s, kin.flexion_deg)
    complete = [c for c in reps if c.complete]
    truth = sim.truth.repetitions_s
    assert len(complete) == len(truth) == (4 if aborted else 5)
    for c, (a, b) in zip(complete, truth, strict=True):
        assert abs(c.start_s - a) < 0.35 and abs(c.end_s - b) < 0.35, (c, a, b)
        true_peak = sim.truth.flexion_deg[(sim.truth.time_s >= a) & (sim.truth.time_s <= b)].max()
        assert abs(cycle_metrics(_angles(kin), c)["peak_flexion_deg"] - true_peak) < 2.0
    incomplete = [c for c in reps if not c.complete]
    if aborted:
        assert len(incomplete) == 1 and "incomplete" in incomplete[0].note
        (a, b), = sim.truth.aborted_s
        assert a - 0.35 < incomplete[0].start_s and incomplete[0].end_s < b + 0.35
    else:
        assert incomplete == []
    assert [c.number for c in reps] == list(range(1, len(reps) + 1))


def test_continuous_squats_without_pauses_are_split():
    t = np.arange(0, 20, 0.01)
    flex = 45 * (1 - np.cos(2 * np.pi * np.clip(t - 2, 0, None) / 3.0)) * (t < 17)   # 5 back-to-back squats
    reps = segment_repetitions(t, flex)
    assert len(reps) == 5 and all(c.complete for c in reps)
    assert all(abs(c.duration_s - 3.0) < 0.4 for c in reps)


def test_no_repetitions_in_quiet_standing():
    t = np.arange(0, 10, 0.01)
    assert segment_repetitions(t, 0.3 * np.sin(t)) == []


@pytest.mark.parametrize("task,seed", [("gait", 1), ("gait", 7), ("gait_turns", 3)])
def test_strides_match_heel_strikes(task, seed):
    sim = simulate(task, seed=seed, noise="mtw")
    kin = analyze(sim.recording, side="right")
    rate = shank_sagittal_rate(sim.recording.shank_gyr, kin.q_shank_sensor_segment)
    strides = segment_strides(kin.time_s, gait_events(kin.time_s, rate))
    hs_true = np.array(sim.truth.heel_strikes_s)
    assert len(strides) == len(hs_true) - 1
    detected = np.array([c.start_s for c in strides] + [strides[-1].end_s])
    err = np.array([np.min(np.abs(hs_true - h)) for h in detected])
    # the simulator has no foot impact, so the local minimum after mid-swing (an impact spike in real
    # gait) comes at loading response, ~50 ms after the simulated contact; 80 ms bounds that
    assert np.all(err < 0.08), err
    assert all(0.9 < c.duration_s < 1.6 for c in strides)
    assert all(c.toe_off_pct is not None and 40 < c.toe_off_pct < 70 for c in strides)


def test_walking_with_pauses_keeps_strides_within_bouts():
    sim = simulate("long_walk", seed=4, noise="mtw", duration_s=120)
    kin = analyze(sim.recording, side="right")
    rate = shank_sagittal_rate(sim.recording.shank_gyr, kin.q_shank_sensor_segment)
    strides = segment_strides(kin.time_s, gait_events(kin.time_s, rate))
    hs = np.array(sim.truth.heel_strikes_s)
    inside = np.flatnonzero(np.diff(hs) <= 2.5)                    # true strides inside a walking bout
    starts = np.array([c.start_s for c in strides])
    found = [np.min(np.abs(starts - hs[i])) < 0.08 for i in inside]
    assert np.mean(found) >= 0.97, np.mean(found)
    assert all(c.duration_s <= 2.5 for c in strides)               # no stride spans a pause
    # extra strides are the slow first/last steps of a bout (below the simulator's stride-listing threshold)
    bouts = 1 + int(np.sum(np.diff(hs) > 2.5))
    unmatched = [c for c in strides if min(np.min(np.abs(hs - c.start_s)), np.min(np.abs(hs - c.end_s))) >= 0.08
                 or np.min(np.abs(hs - c.end_s)) >= 0.08]
    assert len(unmatched) <= 2 * bouts, unmatched


def test_left_leg_sign():
    sim = simulate("gait", side="left", seed=2, noise="mtw")
    kin = analyze(sim.recording, side="left")
    rate = shank_sagittal_rate(sim.recording.shank_gyr, kin.q_shank_sensor_segment)
    assert np.percentile(rate, 99) > 2 * -np.percentile(rate, 1) * 0.5      # swing (forward) is positive
    strides = segment_strides(kin.time_s, gait_events(kin.time_s, rate))
    assert len(strides) == len(sim.truth.heel_strikes_s) - 1


def test_statistics_and_exclusion():
    t = np.linspace(0, 10, 1001)
    flex = np.zeros_like(t)
    cycles = []
    for k, peak in enumerate((60.0, 70.0, 80.0)):
        a, b = 100 + 300 * k, 300 + 300 * k
        flex[a:b + 1] = peak * np.sin(np.linspace(0, np.pi, b - a + 1))
        cycles.append(Cycle(number=k + 1, kind="repetition", start_index=a, end_index=b, start_s=t[a], end_s=t[b]))
    angles = {"flexion": flex, "varus": 0.1 * flex, "internal_rotation": -0.05 * flex}
    st = cycle_statistics(t, angles, cycles)
    assert st.mean["peak_flexion_deg"] == pytest.approx(70.0, abs=0.01)
    assert st.sd["peak_flexion_deg"] == pytest.approx(10.0, abs=0.01)
    assert st.rows[2]["varus_at_peak_flexion_deg"] == pytest.approx(8.0, abs=0.01)
    assert st.curves["flexion"].shape == (3, 101)
    assert st.curve_mean["flexion"][50] == pytest.approx(70.0, abs=0.05)
    ex = cycle_statistics(t, angles, cycles, excluded=[3])
    assert ex.included == [1, 2] and ex.mean["peak_flexion_deg"] == pytest.approx(65.0, abs=0.01)
    assert ex.rows[2]["excluded"] and not ex.rows[2]["included"]
    one = cycle_statistics(t, angles, cycles, excluded=[1, 2])
    assert one.sd["peak_flexion_deg"] is None and np.isnan(one.curve_sd["flexion"]).all()
    assert normalise(t, flex, cycles[0])[0] == pytest.approx(0.0, abs=1e-9)


def test_symmetry_index():
    assert symmetry_index(110.0, 90.0) == pytest.approx(20.0)
    assert symmetry_index(90.0, 110.0) == pytest.approx(-20.0)
    assert symmetry_index(None, 3.0) is None and symmetry_index(1.0, -1.0) is None


def _walk_cycles(seed: int = 5):
    from estimator.repetitions import find_cycles

    sim = simulate("gait", side="right", seed=seed, noise="mtw")
    kin = analyze(sim.recording, side="right")
    cycles = find_cycles("gait", kin.time_s, kin.flexion_deg, shank_gyr=sim.recording.shank_gyr,
                         q_shank_sensor_segment=kin.q_shank_sensor_segment)
    return kin, cycles


def test_outlier_strides_are_flagged_with_the_reason():
    """Issue 14.5: a stride whose shape is off, and one whose band is far wider than the others', are flagged;
    a clean walk has none."""
    from estimator.repetitions import flag_outlier_cycles

    kin, cycles = _walk_cycles()
    assert len(cycles) >= 6
    clean = flag_outlier_cycles(kin.time_s, kin.flexion_deg, kin.flexion_sd_deg, cycles)
    assert [c.outlier for c in clean] == [""] * len(cycles)

    flexion, sd = kin.flexion_deg.copy(), kin.flexion_sd_deg.copy()
    bumped, wide = cycles[2], cycles[4]
    sl = slice(bumped.start_index, bumped.end_index + 1)
    flexion[sl] += 30.0 * np.hanning(sl.stop - sl.start)            # a 30° excursion in one stride
    sd[wide.start_index:wide.end_index + 1] = 15.0                    # ±30° there, ±1° elsewhere
    flagged = flag_outlier_cycles(kin.time_s, flexion, sd, cycles)
    reasons = {c.number: c.outlier for c in flagged if c.outlier}
    assert set(reasons) == {bumped.number, wide.number}, reasons
    assert "peak flexion" in reasons[bumped.number] or "flexion curve" in reasons[bumped.number]
    assert "uncertainty is ±30°" in reasons[wide.number]
    assert all(c.number == f.number and c.start_index == f.start_index for c, f in zip(cycles, flagged, strict=True))

    # a band that is wide on every stride is the recording's, not one stride's
    everywhere = flag_outlier_cycles(kin.time_s, kin.flexion_deg, np.full_like(sd, 12.0), cycles)
    assert not any(c.outlier for c in everywhere)


def test_the_real_dot_walk_flags_its_unsettled_first_stride():
    """The Xsens DOT walk of tests/data (no standing start): the first stride, before the estimate settled,
    is an outlier (issue 14.5 saw 95° there, unmarked, in the mean)."""
    from pathlib import Path

    from backend.formats.detect import read_recording
    from estimator.repetitions import find_cycles, flag_outlier_cycles

    data = Path(__file__).resolve().parents[1] / "data" / "xsens" / "imt-knee-tracking2"
    rec = read_recording([data / "femur.csv", data / "tibia.csv"])
    kin = analyze(rec, side="right")
    cycles = flag_outlier_cycles(kin.time_s, kin.flexion_deg, kin.flexion_sd_deg,
                                 find_cycles("gait", kin.time_s, kin.flexion_deg, shank_gyr=rec.shank_gyr,
                                             q_shank_sensor_segment=kin.q_shank_sensor_segment))
    assert cycles[0].outlier, [(c.number, c.outlier) for c in cycles]
    typical = [c for c in cycles if not c.outlier]
    assert len(typical) >= 0.7 * len(cycles)            # most strides stay in the statistics
