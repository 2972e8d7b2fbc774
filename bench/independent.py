"""Accuracy and band coverage on three simulation families, two of them not written with the estimator.

Families (bench/validation/records.py):

* ``genulab-sim`` — ``estimator/simulate.py`` (written with the estimator: the one the settings were tuned on);
* ``independent`` — ``bench/validation/independent_sim.py`` (other code and assumptions, secondary-motion models
  (a)–(d) with cited ranges; the estimator is never tuned or calibrated on it);
* ``ring`` — random kinematic-chain motion from the third-party ``imt-ring`` package
  (``bench/validation/ring_family.py``), which needs its own virtualenv (jax)::

      python -m venv ~/ring-venv && ~/ring-venv/bin/pip install -e '.[ring]'

  Point ``--ring-python`` (or ``GENULAB_RING_PYTHON``) at that interpreter; without it the ring family and the
  RING peer are skipped and the bench says so.

Methods: genulab (``estimator.analysis.analyze``), the qmt/VQF peer (``bench/peer_qmt.py``) and, where the ring
environment exists, the pretrained RING network (``bench/validation/ring_peer.py``; relative orientation only).

Printed per family, scenario and angle: RMSE, the range of each angle against the truth's, ±2·sd coverage, and
the convention-free residual (after removing two constant frame rotations) of each method; then, per family and
angle, the pooled coverage of the shipped band and of a band calibrated leave-one-family-out (fitted on the other
two families, scored on this one: :mod:`bench.validation.band_fit`), and the target checks of issue 13.

Run: ``python bench/independent.py [--noise none,mtw] [--seeds 2] [--families ...] [--quick]``
(≈ 10–15 min for everything with RING on 2 cores; ``--quick``: one seed, noise-free, no RING peer).
The figures are printed, never asserted; ``--json FILE`` keeps them.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench.validation import band_fit, records  # noqa: E402
from bench.validation.metrics import ANGLES, remove_constant_rotations  # noqa: E402
from bench.validation.scoring import score  # noqa: E402

SHORT = {"flexion": "flex", "varus": "var", "internal_rotation": "rot"}
DEFAULT_RING_PYTHONS = (os.environ.get("GENULAB_RING_PYTHON", ""), str(Path.home() / "ring-venv/bin/python"),
                        "/work/ring-venv/bin/python")


@dataclass
class Outcome:
    """One recording's figures for every method that ran on it."""

    rec: records.ValidationRecording
    genulab: dict = field(default_factory=dict)
    peer: dict = field(default_factory=dict)
    ring: dict = field(default_factory=dict)
    band_terms: object = None  # estimator.uncertainty.BandInputs of the genulab run
    errors_deg: np.ndarray | None = None  # (N, 3) genulab − truth (full truth, neutral-referenced)
    time_genulab_s: float = float("nan")
    time_peer_s: float = float("nan")
    warnings: tuple = ()
    sd_deg: np.ndarray | None = None  # (N, 3) genulab's shipped 1-sd band


# ------------------------------------------------------------------------------------------- recordings

def ring_python(explicit: str | None) -> str | None:
    for cand in ((explicit,) if explicit else DEFAULT_RING_PYTHONS):
        if cand and Path(cand).exists():
            return cand
    return None


def load_recordings(families: list[str], noises: list[str], seeds: int, scenarios: set[str] | None,
                    work: Path, ring_py: str | None, ring_dir: Path | None) -> list[records.ValidationRecording]:
    out: list[records.ValidationRecording] = []
    if "genulab-sim" in families:
        from bench.validation import genulab_sim_family as gsf
        for name in gsf.SCENARIOS:
            if scenarios and name not in scenarios:
                continue
            for seed in range(seeds):
                for noise in noises:
                    out.append(gsf.generate(name, seed=100 + seed, noise=noise))
    if "independent" in families:
        from bench.validation import independent_sim as ind
        for sc in ind.scenarios():
            name = sc["name"]
            if scenarios and name not in scenarios:
                continue
            for seed in range(seeds):
                for noise in noises:
                    out.append(ind.generate(name, seed=seed, noise=noise))
    if "ring" in families:
        src = ring_dir
        if src is None and ring_py is not None:
            src = work / "ring"
            src.mkdir(parents=True, exist_ok=True)
            cmd = [ring_py, str(ROOT / "bench/validation/ring_family.py"), "--out", str(src), "--seeds", str(seeds),
                   "--noise", ",".join(noises)]
            print("generating the ring family:", " ".join(cmd), flush=True)
            subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        if src is None:
            print("ring family skipped: no ring virtualenv (--ring-python or GENULAB_RING_PYTHON; see the module "
                  "docstring)", flush=True)
        else:
            found = [r for r in records.load_dir(src) if r.family == "ring" and r.noise in noises
                     and not (scenarios and r.scenario not in scenarios)]
            keep = set(sorted({r.seed for r in found})[:seeds])
            out += [r for r in found if r.seed in keep]
    return out


# -------------------------------------------------------------------------------------------- methods

def run_genulab(rec: records.ValidationRecording, settings) -> tuple:
    from estimator.analysis import analyze
    from estimator.angles import knee_rotation

    t0 = time.perf_counter()
    kin = analyze(rec.to_recording(), side=rec.side, settings=settings)
    elapsed = time.perf_counter() - t0
    angles = np.stack([kin.flexion_deg, kin.varus_deg, kin.internal_rotation_deg], axis=1)
    sd = np.stack([kin.flexion_sd_deg, kin.varus_sd_deg, kin.internal_rotation_sd_deg], axis=1)
    q = knee_rotation(*np.radians(angles).T, rec.side)
    window = kin.quality.standing_window_s
    fig = score(rec, angles, sd, q, neutral_window_s=window)
    from bench.validation.scoring import neutral_slice, truth_angles
    full, _ = truth_angles(rec, neutral_slice(rec.time_s, window))
    err = (angles - full + 180.0) % 360.0 - 180.0
    return fig, getattr(kin, "band_inputs", None), err, sd, elapsed, tuple(w.code for w in kin.quality.warnings)


def run_peer(rec: records.ValidationRecording) -> tuple[dict, float]:
    from peer_qmt import peer_knee_angles

    from estimator.angles import knee_rotation

    t0 = time.perf_counter()
    window = tuple(rec.standing_window_s) if np.all(np.isfinite(rec.standing_window_s)) else None
    out = peer_knee_angles(rec.to_recording(), rec.side, standing_window_s=window)
    elapsed = time.perf_counter() - t0
    angles = np.stack([out["flexion_deg"], out["varus_deg"], out["internal_rotation_deg"]], axis=1)
    if not np.any(np.isfinite(angles)):
        return {"failed": out["info"].get("error")}, elapsed
    q = knee_rotation(*np.radians(angles).T, rec.side)
    return score(rec, angles, None, q, neutral_window_s=window), elapsed


def run_ring_peer(outcomes: list[Outcome], ring_py: str | None, work: Path) -> None:
    if ring_py is None:
        return
    src, dst = work / "ring_inputs", work / "ring_outputs"
    src.mkdir(exist_ok=True)
    dst.mkdir(exist_ok=True)
    stems = {}
    for i, o in enumerate(outcomes):
        stem = f"{i:03d}_{o.rec.family}_{o.rec.scenario}_{o.rec.seed}_{o.rec.noise}"
        records.save(o.rec, src / f"{stem}.npz")
        stems[stem] = o
    cmd = [ring_py, str(ROOT / "bench/validation/ring_peer.py"), str(src), "--out", str(dst)]
    print(f"RING peer on {len(stems)} recordings …", flush=True)
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        print("RING peer failed:", proc.stderr[-2000:], flush=True)
        return
    for stem, o in stems.items():
        path = dst / f"{stem}.ring.npz"
        if not path.exists():
            continue
        with np.load(path) as z:
            q = z["q_thigh_shank_sensor"]
            t = z["time_s"]
        if len(t) != len(o.rec.time_s):
            continue
        o.ring = {"residual_deg": remove_constant_rotations(q, o.rec.q_thigh_shank)[2]}


# --------------------------------------------------------------------------------------------- printing

def _f(x, fmt="5.2f") -> str:
    return format(x, fmt) if x is not None and np.isfinite(x) else "  -  "


def print_table(outcomes: list[Outcome]) -> None:
    head = (f"{'family/scenario':34s} {'noise':5s} {'seed':>4s} | {'resid g/p/R':>17s} | "
            + " | ".join(f"{SHORT[a]:>4s} rmse g/p   range est/true  cov" for a in ANGLES))
    print(head)
    print("-" * len(head))
    for o in outcomes:
        g, p = o.genulab, o.peer
        cols = []
        for a in ANGLES:
            ga, pa = g.get(a, {}), p.get(a, {})
            cols.append(f"{_f(ga.get('rmse'))}/{_f(pa.get('rmse'))}  {_f(ga.get('range_est'), '5.1f')}/"
                        f"{_f(ga.get('range_true'), '5.1f')} {_f(ga.get('coverage'), '4.0f')}")
        print(f"{o.rec.family + '/' + o.rec.scenario:34s} {o.rec.noise:5s} {o.rec.seed:4d} | "
              f"{_f(g.get('residual_deg'))}/{_f(p.get('residual_deg'))}/{_f(o.ring.get('residual_deg'))} | "
              + " | ".join(cols))


def pooled_coverage(outcomes: list[Outcome], sd_of) -> dict:
    """{family: {angle: % of pooled samples within ±2·sd}} with ``sd_of(outcome)`` (N, 3) deg."""
    out: dict = {}
    for fam in sorted({o.rec.family for o in outcomes}):
        sel = [o for o in outcomes if o.rec.family == fam and o.errors_deg is not None]
        cov = {}
        for i, a in enumerate(ANGLES):
            hit = n = 0
            for o in sel:
                sd = sd_of(o)
                if sd is None:
                    continue
                e = o.errors_deg[:, i]
                ok = np.isfinite(e) & np.isfinite(sd[:, i])
                hit += int(np.sum(np.abs(e[ok]) <= 2.0 * sd[ok, i]))
                n += int(ok.sum())
            cov[a] = 100.0 * hit / n if n else float("nan")
        out[fam] = cov
    return out


def target_checks(outcomes: list[Outcome]) -> list[str]:
    """Issue 13's targets, one line each: 'ok' or 'MISS'."""
    lines = []
    for o in outcomes:
        g, p = o.genulab, o.peer
        name = f"{o.rec.name}/{o.rec.noise}"
        res = g.get("residual_deg", np.nan)
        limit = 0.3 if o.rec.noise == "none" else 0.8
        if o.rec.soft_tissue:
            limit = max(limit, 2.0)  # skin motion is not tracking error the method can remove
        lines.append(f"{'ok  ' if res <= limit else 'MISS'} {name}: residual {res:.2f}° ≤ {limit}°")
        rr = o.ring.get("residual_deg")
        if rr is not None and np.isfinite(rr):
            lines.append(f"{'ok  ' if res <= rr else 'MISS'} {name}: residual {res:.2f}° below RING {rr:.2f}°")
        limits = (2.0, 2.0, 3.0) if o.rec.soft_tissue else (1.0, 1.5, 2.0)
        for a, lim in zip(ANGLES, limits, strict=True):
            ga, pa = g.get(a, {}), p.get(a, {})
            rm = ga.get("rmse", np.nan)
            lines.append(f"{'ok  ' if rm <= lim else 'MISS'} {name} {a}: RMSE {rm:.2f}° ≤ {lim}°")
            if np.isfinite(pa.get("rmse", np.nan)):
                lines.append(f"{'ok  ' if rm <= pa['rmse'] else 'MISS'} {name} {a}: RMSE {rm:.2f}° below the "
                             f"peer's {pa['rmse']:.2f}°")
            if a != "flexion" and o.rec.noise == "none" and ga.get("range_true", 0) > 1.0:
                ratio = ga["range_ratio"]
                lines.append(f"{'ok  ' if abs(ratio - 1) <= 0.1 else 'MISS'} {name} {a}: range "
                             f"{ga['range_est']:.1f}° vs true {ga['range_true']:.1f}° (ratio {ratio:.2f})")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--families", default="genulab-sim,independent,ring")
    ap.add_argument("--noise", default="none,mtw")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--scenarios", default=None, help="comma-separated subset")
    ap.add_argument("--ring-python", default=None)
    ap.add_argument("--ring-dir", default=None, help="pre-generated ring__*.npz (skips generation)")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--no-ring-peer", action="store_true")
    ap.add_argument("--quick", action="store_true", help="one seed, noise-free, no RING peer")
    ap.add_argument("--set", action="append", default=[], help="EstimatorSettings override NAME=PYTHON_VALUE")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.noise, args.no_ring_peer = 1, "none", True
    from estimator.analysis import EstimatorSettings
    overrides = {k: eval(v, {"np": np, "DEG": np.pi / 180}) for k, v in (s.split("=", 1) for s in args.set)}
    settings = EstimatorSettings(**overrides)
    families = args.families.split(",")
    ring_py = ring_python(args.ring_python)
    work = Path(tempfile.mkdtemp(prefix="genulab-independent-"))
    try:
        recs = load_recordings(families, args.noise.split(","), args.seeds,
                               set(args.scenarios.split(",")) if args.scenarios else None, work,
                               ring_py if "ring" in families else None,
                               Path(args.ring_dir) if args.ring_dir else None)
        print(f"{len(recs)} recordings: " + ", ".join(f"{f} {sum(r.family == f for r in recs)}" for f in families),
              flush=True)
        outcomes = []
        for rec in recs:
            o = Outcome(rec)
            o.genulab, o.band_terms, o.errors_deg, o.sd_deg, o.time_genulab_s, o.warnings = run_genulab(rec, settings)
            if not args.no_peer:
                o.peer, o.time_peer_s = run_peer(rec)
            outcomes.append(o)
        if not args.no_ring_peer:
            run_ring_peer(outcomes, ring_py, work)
            if ring_py is None:
                print("RING peer skipped: no ring virtualenv", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    print()
    print_table(outcomes)
    print("\nresidual = RMS relative-orientation error after removing two constant frame rotations (g genulab, "
          "p qmt/VQF peer, R RING network); RMSE against the truth re-referenced to genulab's neutral pose, with "
          "the flexion-proportional part of (c) removed; range = 1st–99th percentile; cov = % within ±2·sd.")
    shipped = pooled_coverage(outcomes, lambda o: o.sd_deg)
    print("\npooled ±2·sd coverage of the shipped band (target 90–99 %):")
    for fam, cov in shipped.items():
        print(f"  {fam:12s} " + "  ".join(f"{SHORT[a]} {_f(cov[a], '5.1f')} %" for a in ANGLES))
    lofo = band_fit.leave_one_family_out(outcomes)
    if lofo:
        print("\nleave-one-family-out: band fitted on the other families, coverage on this one:")
        for fam, (model, cov) in lofo.items():
            print(f"  {fam:12s} " + "  ".join(f"{SHORT[a]} {_f(cov[a], '5.1f')} %" for a in ANGLES)
                  + f"   (fitted on {', '.join(sorted(model.trained_on))})")
    t_g = np.nansum([o.time_genulab_s for o in outcomes])
    t_p = np.nansum([o.time_peer_s for o in outcomes])
    if t_p > 0:
        print(f"\nspeed: genulab {t_g:.1f} s, peer {t_p:.1f} s in this run: ratio {t_g / t_p:.2f} × peer")
    lines = target_checks(outcomes)
    misses = [ln for ln in lines if ln.startswith("MISS")]
    print(f"\ntargets: {len(lines) - len(misses)} of {len(lines)} met")
    for ln in misses:
        print("  " + ln)
    if args.json:
        Path(args.json).write_text(json.dumps([{"name": o.rec.name, "noise": o.rec.noise, "genulab": o.genulab,
                                                "peer": o.peer, "ring": o.ring, "warnings": o.warnings}
                                               for o in outcomes], default=float, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
