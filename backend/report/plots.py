"""The report's figures as vector SVG (matplotlib's SVG backend; no browser, no display).

Every function takes numbers that were already computed (the stored angles, ``cycles_view`` and
``comparison_view`` of backend/services/cycles.py) and only draws them.  Text stays text
(``svg.fonttype = "none"``, family "DejaVu Sans"): WeasyPrint sets it in the report's embedded DejaVu Sans
(backend/report/render.py declares that family with @font-face), so the PDF's figure labels are real,
searchable text and the figures parse about twice as fast as with every glyph drawn as a path.

Colours follow the dashboard (frontend/js/plots.js, Okabe–Ito, colour-blind safe): right leg blue,
left leg vermillion; the normative band grey.  Bands: ±2 sd of the estimate on the time curves, ±1 SD
between cycles on the 0–100 % curves (the same as on screen).
"""

from __future__ import annotations

import io
import threading
from collections.abc import Sequence
from contextlib import contextmanager

import numpy as np
from matplotlib import rc_context
from matplotlib.backends.backend_svg import FigureCanvasSVG
from matplotlib.figure import Figure

from backend.services.series import decimated_indices, decimation_step

SIDE_COLOURS = {"right": "#0072B2", "left": "#D55E00"}
CYCLE_COLOURS = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#F0E442", "#000000")
EXCLUDED_COLOUR = "#8c8c8c"
NORM_COLOUR = "#787878"
MM = 1 / 25.4                    # inch per millimetre

ANGLE_TITLES = {"flexion": "Flexion (+) / extension (−)", "varus": "Varus (+) / valgus (−)",
                "internal_rotation": "Internal (+) / external (−) rotation"}
MAX_BUCKETS = 900                # long time curves: min/max per bucket (peaks kept), see envelope_line
# A recording of any length draws a bounded number of things (issue 15.6: a 1.85 h walk took 106 s and
# 2.7 GB, most of it drawing and laying out its thousands of strides one by one).  Beyond these counts the
# repetitions/strides drawn one by one are every k-th (backend/services/series.py, the API's max_points
# rule); the mean ± SD are always of all included ones.
MAX_CYCLE_CURVES = 80            # per panel: included ones drawn thin; as many again excluded ones
MAX_CYCLE_SPANS = 150            # the time curves shade each cycle only up to this many (then each is < 1 mm)

_STYLE = {
    "svg.fonttype": "none", "svg.hashsalt": "genulab-report", "font.family": "DejaVu Sans", "font.size": 7.5,
    "axes.titlesize": 8, "axes.labelsize": 7.5, "xtick.labelsize": 7, "ytick.labelsize": 7,
    "legend.fontsize": 6.5, "axes.linewidth": 0.6, "xtick.major.width": 0.6, "ytick.major.width": 0.6,
    "axes.spines.top": False, "axes.spines.right": False, "axes.grid": True, "grid.color": "#e3e3e3",
    "grid.linewidth": 0.5, "lines.solid_capstyle": "round", "path.simplify": True,
    # SVG units are 1/72 in: merge segments deviating < 0.3 pt (0.1 mm) from a straight line
    "path.simplify_threshold": 0.3,
}


_LOCK = threading.Lock()


@contextmanager
def _style():
    """The report style, for one figure at a time: rcParams are process-global and the service draws
    reports in worker threads, so building and saving a figure holds a lock."""
    with _LOCK, rc_context(_STYLE):
        yield


def _svg(fig: Figure) -> bytes:
    buf = io.BytesIO()
    FigureCanvasSVG(fig).print_svg(buf, metadata={"Date": None, "Creator": "genulab"})
    fig.clear()                  # drop the artists now (the figure is referenced from its canvas: a cycle)
    return buf.getvalue()


def _figure(width_mm: float, height_mm: float) -> Figure:
    return Figure(figsize=(width_mm * MM, height_mm * MM), dpi=72)


def _buckets(n: int, max_buckets: int) -> np.ndarray:
    """Start indices of at most ``max_buckets`` runs of k samples (one sample per run when fewer): the
    samples ``GET /api/sessions/{id}/angles?max_points=max_buckets`` returns (backend/services/series.py),
    each run reaching to the next."""
    return np.arange(0, n, decimation_step(n, max_buckets))


def envelope_line(t: np.ndarray, y: np.ndarray, max_buckets: int = MAX_BUCKETS) -> tuple[np.ndarray, np.ndarray]:
    """A long curve reduced for drawing without losing its peaks: per bucket of samples the minimum and the
    maximum, in time order (≤ 2·max_buckets points; the curve itself when it is shorter)."""
    n = t.shape[0]
    if n <= 2 * max_buckets:
        return t, y
    starts = _buckets(n, max_buckets)
    ends = np.append(starts[1:], n)
    i_min = starts + np.array([np.argmin(y[a:b]) for a, b in zip(starts, ends, strict=True)])
    i_max = starts + np.array([np.argmax(y[a:b]) for a, b in zip(starts, ends, strict=True)])
    idx = np.sort(np.unique(np.concatenate([i_min, i_max, [0, n - 1]])))
    return t[idx], y[idx]


def envelope_band(t: np.ndarray, lo: np.ndarray, hi: np.ndarray, max_buckets: int = MAX_BUCKETS // 2):
    """(t, lower, upper) of a band reduced to ``max_buckets`` points that still contains every sample's
    band: per bucket the lowest lower and the highest upper bound, at the bucket's middle time."""
    n = t.shape[0]
    if n <= max_buckets:
        return t, lo, hi
    starts = _buckets(n, max_buckets)
    ends = np.append(starts[1:], n)
    tb = 0.5 * (t[starts] + t[ends - 1])
    tb[0], tb[-1] = t[0], t[-1]
    return tb, np.minimum.reduceat(lo, starts), np.maximum.reduceat(hi, starts)


def _joined(x: np.ndarray, ys: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Several curves over the same ``x`` as one NaN-separated polyline (one SVG path, simplified as a whole)."""
    gap = np.array([np.nan])
    xs = np.concatenate([np.concatenate([x, gap]) for _ in ys]) if ys else x[:0]
    return xs, (np.concatenate([np.concatenate([y, gap]) for y in ys]) if ys else x[:0])


def _arr(x: Sequence[float | None]) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in x], dtype=float)


def thinned(items: Sequence, max_items: int) -> list:
    """``items`` when there are at most ``max_items``, else every k-th and the last (the API's rule)."""
    return list(items) if len(items) <= max_items else [items[i] for i in decimated_indices(len(items), max_items)]


def angle_curves_svg(angles: dict[str, np.ndarray], side: str, *, width_mm: float = 178,
                     height_mm: float = 118, cycles: Sequence[dict] = ()) -> bytes:
    """Three stacked panels (flexion, varus, internal rotation) over time, each with its ±2·sd band.

    angles : the stored result arrays (``time_s`` and ``{angle}_deg``, ``{angle}_sd_deg``, degrees).
    cycles : rows of ``cycles_view`` (start_s, end_s, number, included); drawn as light spans with their
        number on the flexion panel, excluded ones hatched grey, so the table can be read against the curve.
    """
    with _style():
        fig = _figure(width_mm, height_mm)
        axes = fig.subplots(3, 1, sharex=True)
        t = np.asarray(angles["time_s"], dtype=float)
        colour = SIDE_COLOURS.get(side, SIDE_COLOURS["right"])
        for ax, name in zip(axes, ("flexion", "varus", "internal_rotation"), strict=True):
            y = np.asarray(angles[f"{name}_deg"], dtype=float)
            sd = np.asarray(angles[f"{name}_sd_deg"], dtype=float)
            ax.fill_between(*envelope_band(t, y - 2 * sd, y + 2 * sd), color=colour, alpha=0.22, linewidth=0,
                            label="±2 sd (estimate)")
            ax.plot(*envelope_line(t, y), color=colour, linewidth=0.9, label="angle")
            ax.set_ylabel("degrees")
            # the top panel's title sits higher: the cycle numbers go between it and the axes
            ax.set_title(ANGLE_TITLES[name], loc="left", pad=9 if name == "flexion" and len(cycles) else 2)
            ax.axhline(0.0, color="#b0b0b0", linewidth=0.5, zorder=0)
        label_every = max(1, int(np.ceil(len(cycles) / 20)))     # at most ~20 numbers fit above the curve
        shade = len(cycles) <= MAX_CYCLE_SPANS
        for k, row in enumerate(cycles):
            if shade:
                for ax in axes:
                    ax.axvspan(row["start_s"], row["end_s"],
                               color=EXCLUDED_COLOUR if not row["included"] else colour,
                               alpha=0.07 if row["included"] else 0.12, linewidth=0, zorder=0)
            # every excluded one is numbered while they fit; beyond, every label_every-th of all
            if k % label_every and (row["included"] or not shade) and k != len(cycles) - 1:
                continue
            axes[0].text(0.5 * (row["start_s"] + row["end_s"]), 1.0, str(row["number"]), ha="center",
                         va="bottom", fontsize=6, transform=axes[0].get_xaxis_transform(),
                         color="#333333" if row["included"] else EXCLUDED_COLOUR)
        axes[0].legend(loc="lower right", frameon=False, ncols=2, bbox_to_anchor=(1.0, 1.08), borderaxespad=0)
        axes[-1].set_xlabel("time, s")
        axes[-1].set_xlim(t[0], t[-1])
        fig.subplots_adjust(left=0.075, right=0.985, top=0.94, bottom=0.09, hspace=0.42)
        return _svg(fig)


def cycles_drawn(view: dict) -> dict[str, list[int]]:
    """Indices into ``view["rows"]`` of the cycles :func:`cycles_svg` draws one by one: ``included`` and
    ``left_out`` (excluded or incomplete), each all of them up to :data:`MAX_CYCLE_CURVES`, else every k-th;
    ``n_included``/``n_left_out``: how many there are."""
    rows = view["rows"]
    inc = [i for i, r in enumerate(rows) if r["included"]]
    out = [i for i, r in enumerate(rows) if not r["included"]]
    return {"included": thinned(inc, MAX_CYCLE_CURVES), "left_out": thinned(out, MAX_CYCLE_CURVES),
            "n_included": len(inc), "n_left_out": len(out)}


def cycles_svg(view: dict, *, width_mm: float = 178, height_mm: float = 62) -> bytes:
    """The repetition/stride view: three panels at 0–100 %; every cycle thin (of many, the ones
    :func:`cycles_drawn` picks), excluded and incomplete ones dotted grey (labelled "excluded"), mean ± 1 SD
    of all included cycles, and for walking the normative flexion band in grey behind (``view`` =
    ``cycles_view(...)`` with curves)."""
    curves = view["curves"]
    pct = np.asarray(curves["percent"], dtype=float)
    colour = SIDE_COLOURS.get(view.get("side") or "right", SIDE_COLOURS["right"])
    drawn = cycles_drawn(view)
    with _style():
        fig = _figure(width_mm, height_mm)
        axes = fig.subplots(1, 3)
        for ax, name in zip(axes, ("flexion", "varus", "internal_rotation"), strict=True):
            norm = view.get("normative")
            if norm and name == norm.get("angle"):
                m, s = _arr(norm["mean_deg"]), _arr(norm["sd_deg"])
                ax.fill_between(_arr(norm["percent"]), m - s, m + s, color=NORM_COLOUR, alpha=0.25, linewidth=0,
                                label="normative ±1 SD")
            included = [_arr(curves["cycles"][name][i]) for i in drawn["included"]]
            if len(included) <= len(CYCLE_COLOURS):       # few: each its own colour, as on screen
                for i, y in enumerate(included):
                    ax.plot(pct, y, color=CYCLE_COLOURS[i], linewidth=0.6, alpha=0.6)
            else:                                          # many (walking): one light path, NaN-separated
                ax.plot(*_joined(pct, included), color=colour, linewidth=0.4, alpha=0.35)
            left_out = [_arr(curves["cycles"][name][i]) for i in drawn["left_out"]]
            if left_out:
                ax.plot(*_joined(pct, left_out), color=EXCLUDED_COLOUR, linewidth=0.7, linestyle=(0, (1.2, 1.2)),
                        alpha=0.9, label="excluded")
            m, s = _arr(curves["mean"][name]), _arr(curves["sd"][name])
            if np.all(np.isfinite(m)):
                s = np.where(np.isfinite(s), s, 0.0)
                ax.fill_between(pct, m - s, m + s, color=colour, alpha=0.25, linewidth=0, label="mean ± SD")
                ax.plot(pct, m, color=colour, linewidth=1.6, label="mean")
            ax.set_xlim(0, 100)
            ax.set_title(ANGLE_TITLES[name], loc="left", pad=2, fontsize=7)
            ax.set_xlabel("% of stride" if view.get("kind") == "stride" else "% of repetition")
        axes[0].set_ylabel("degrees")
        handles, labels = [], []
        for ax in axes:
            for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
                if lab not in labels:
                    handles.append(h)
                    labels.append(lab)
        if handles:
            fig.legend(handles, labels, loc="lower center", ncols=len(handles), frameon=False,
                       bbox_to_anchor=(0.5, 0.0))
        fig.subplots_adjust(left=0.06, right=0.975, top=0.9, bottom=0.3, wspace=0.28)
        return _svg(fig)


def comparison_svg(comparison: dict, *, width_mm: float = 178, height_mm: float = 52) -> bytes:
    """Left vs right: each leg's mean ± 1 SD cycle curve per angle (``comparison_view(...)``)."""
    with _style():
        fig = _figure(width_mm, height_mm)
        axes = fig.subplots(1, 3)
        for ax, name in zip(axes, ("flexion", "varus", "internal_rotation"), strict=True):
            for side in ("right", "left"):
                v = comparison.get(side)
                if not v:
                    continue
                pct = np.asarray(v["curves"]["percent"], dtype=float)
                m, s = _arr(v["curves"]["mean"][name]), _arr(v["curves"]["sd"][name])
                if not np.all(np.isfinite(m)):
                    continue
                s = np.where(np.isfinite(s), s, 0.0)
                ax.fill_between(pct, m - s, m + s, color=SIDE_COLOURS[side], alpha=0.2, linewidth=0)
                ax.plot(pct, m, color=SIDE_COLOURS[side], linewidth=1.4, label=f"{side} knee (mean ± SD)")
            ax.set_xlim(0, 100)
            ax.set_title(ANGLE_TITLES[name], loc="left", pad=2, fontsize=7)
            ax.set_xlabel("% of cycle")
        axes[0].set_ylabel("degrees")
        handles, labels = axes[0].get_legend_handles_labels()
        if handles:
            fig.legend(handles, labels, loc="lower center", ncols=len(handles), frameon=False,
                       bbox_to_anchor=(0.5, 0.0))
        fig.subplots_adjust(left=0.06, right=0.975, top=0.88, bottom=0.3, wspace=0.28)
        return _svg(fig)
