"""A report of a long recording draws a bounded number of points (issue 15.6: a 1.85 h walk's report took
106 s and 2.7 GB): the time curves are thinned by the API's max_points rule (backend/services/series.py,
each run's minimum and maximum kept), and of thousands of strides the report draws, shades and tabulates
a bounded number, while its mean ± SD stay those of all of them."""

from __future__ import annotations

import numpy as np
import pytest

from backend.report import plots, render

RATE_HZ = 100.0
HOURS = 2.0
STRIDE_S = 1.1
# per figure: what a 2 h report may draw at most (each 178 mm wide: ~10 points per mm would already be more
# than the eye or the printer can tell apart)
MAX_POINTS_PER_FIGURE = 60_000
MAX_ARTISTS_PER_FIGURE = 400


def long_walk_input(hours: float = HOURS) -> render.ReportInput:
    """The report input of a simulated-looking walk of ``hours`` at 100 Hz, one stride every 1.1 s, every
    50th an outlier left out (no analysis needed: the stored result's arrays and the cycles view as the
    service builds them)."""
    from backend.db.models import Analysis, RecordingSession
    from backend.services.cycles import cycles_view

    n = int(hours * 3600 * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    phase = 2 * np.pi * t / STRIDE_S
    arrays = {"time_s": t, "flexion_deg": 30 + 30 * np.sin(phase), "varus_deg": 3 * np.sin(phase + 1),
              "internal_rotation_deg": 8 * np.sin(phase + 2)}
    for a in ("flexion", "varus", "internal_rotation"):
        arrays[f"{a}_sd_deg"] = np.full(n, 1.5)
    cycles, start = [], 3.0
    while start + STRIDE_S < t[-1]:
        i0, i1 = int(round(start * RATE_HZ)), int(round((start + STRIDE_S) * RATE_HZ))
        k = len(cycles)
        cycles.append({"number": k + 1, "kind": "stride", "start_index": i0, "end_index": i1,
                       "start_s": float(t[i0]), "end_s": float(t[i1]), "complete": True, "note": "",
                       "toe_off_pct": 60.0, "outlier": "stride duration" if k % 50 == 7 else ""})
        start += STRIDE_S
    excluded = [c["number"] for c in cycles if c["outlier"]]
    sess = RecordingSession(task="gait", side="right")
    analysis = Analysis(cycles=cycles, excluded_cycles=excluded)
    view = cycles_view(sess, analysis, arrays=arrays, age_years=40.0)
    return render.ReportInput(
        clinic_name="Long Clinic", patient_name="Long Walker", pseudonym="P-LONG", task="gait", side="right",
        angles=arrays, cycles=view, sampling_rate_hz=RATE_HZ, duration_s=float(t[-1]), n_samples=n,
        estimator_version="test", session_id=1, analysis_id=1, warnings=[], quality={})


def _points(fig) -> tuple[int, int]:
    """(points drawn, artists) of a matplotlib figure: line vertices, filled areas' vertices, patches."""
    points = artists = 0
    for ax in fig.axes:
        for line in ax.lines:
            points += len(line.get_xdata())
            artists += 1
        for coll in ax.collections:
            points += sum(len(p.vertices) for p in coll.get_paths())
            artists += 1
        for patch in ax.patches:
            points += len(patch.get_path().vertices)
            artists += 1
        artists += len(ax.texts)
    return points, artists


@pytest.fixture(scope="module")
def long_input():
    return long_walk_input()


def test_a_long_recordings_figures_and_table_are_bounded(long_input, monkeypatch):
    drawn = []
    real_svg = plots._svg

    def counting_svg(fig):
        drawn.append(_points(fig))
        return real_svg(fig)

    monkeypatch.setattr(plots, "_svg", counting_svg)
    view = long_input.cycles
    n_strides = len(view["rows"])
    assert n_strides > 6000 and long_input.n_samples == 720_000
    ctx = render.build_context(long_input)
    assert len(drawn) == 2              # the angles over time and the strides at 0–100 %
    for (points, artists), name in zip(drawn, ("angle curves", "strides"), strict=True):
        assert points <= MAX_POINTS_PER_FIGURE, f"{name}: {points} points drawn for a {HOURS:g} h recording"
        assert artists <= MAX_ARTISTS_PER_FIGURE, f"{name}: {artists} artists drawn for a {HOURS:g} h recording"

    cycles = ctx["cycles"]
    assert len(cycles["rows"]) <= render.MAX_TABLE_ROWS + 1
    assert cycles["rows"][-1]["number"] == n_strides           # the last one is listed
    assert f"of the {n_strides}" in cycles["rows_note"]
    assert len(cycles["outliers"]) <= render.MAX_LISTED and cycles["outliers_more"] > 0
    # the statistics are still those of every included stride
    assert cycles["n_included"] == len(view["included"]) == n_strides - len(view["excluded"])


def test_the_time_curves_keep_every_peak():
    """Thinned by the API's rule (every k-th sample), a 1 s peak in 2 h would mostly vanish; the report keeps
    each run's minimum and maximum, so the highest and lowest samples are drawn."""
    from backend.services.series import decimation_step

    n = 720_000
    t = np.arange(n) / RATE_HZ
    y = np.zeros(n)
    y[123_457] = 91.0                  # one sample's peak, between two of the API's samples
    y[654_321] = -17.0
    tx, yx = plots.envelope_line(t, y)
    assert len(tx) <= 2 * plots.MAX_BUCKETS + 2
    assert yx.max() == 91.0 and yx.min() == -17.0
    step = decimation_step(n, plots.MAX_BUCKETS)
    assert 123_457 % step and 654_321 % step       # neither is one of the API's samples


def test_a_short_sessions_report_draws_everything():
    """Below the limits nothing is left out: every stride shaded, drawn and in the table."""
    short = long_walk_input(hours=0.01)         # 36 s, 30 strides
    ctx = render.build_context(short)
    cycles = ctx["cycles"]
    assert 20 <= len(cycles["rows"]) == len(short.cycles["rows"])
    assert cycles["rows_note"] == "" and cycles["curves_note"] == "" and cycles["shaded"]
    assert len(plots.cycles_drawn(short.cycles)["included"]) == len(short.cycles["included"])
