"""Simulated accuracy bench: genulab vs the qmt/vqf peer (bench/peer_qmt.py) against the simulator's truth.

Every scenario is one ``estimator.simulate.simulate(...)`` call with its own fixed seed, so the figures are
reproducible for a given estimator version.  For each scenario both methods run on the same recording (the
peer is given the truth's standing window, as a knowledgeable user would know when the subject stood still);
both are timed.  Per angle (flexion, varus, internal rotation), over *all* samples of the recording (standing
included), errors = estimate − truth wrapped to ±180°:

* RMSE and max |error| for genulab and for the peer,
* genulab's ±2·sd coverage: % of samples with |error| ≤ 2·sd (a calibrated Gaussian sd gives ≈ 95 %),
* genulab's mean sd and mean error (bias), to tell an over-confident sd from a biased angle.

Targets (summary at the end; figures only, nothing is asserted, exit code 0):

* genulab RMSE flexion ≤ 1.0°, varus ≤ 1.5°, rotation ≤ 2.0° on every scenario without soft-tissue artefact,
  ≤ 2.0° / 2.0° / 3.0° with it;
* coverage 90–99 % per angle, pooled over the simulated recordings (each recording weighted equally): the
  15 scenarios here plus ``--seeds`` (default 4) more seeds of each (the peer runs on them too), whose
  seeds differ from both these and the ones the uncertainty model was fitted on
  (bench/calibrate_uncertainty.py).  Why pooled:
  a recording's error is dominated by one draw of its calibration error (the flexion axis is off by a
  fraction of a degree, a constant for the whole recording), so a calibrated band covers most recordings
  completely and a few only in part — per-recording coverage is printed (· outside 90–99 %) and summarised,
  but it is not the target;
* genulab RMSE lower than the peer's on every scenario and angle (a peer that fails — NaN angles from a failed
  step — counts as a peer failure, reported as such, and genulab is not held to a comparison there).

A genulab exception or NaN output misses every target of that scenario.

Run: ``python bench/accuracy.py`` (all 15 scenarios, several minutes), ``--quick`` (without the 10-minute
long_walk), ``--only lunge,gait_soft``, ``--seeds 0`` (no extra calibration seeds), ``--json figures.json``,
``--no-peer``.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

ANGLES = ("flexion", "varus", "internal_rotation")
SHORT = {"flexion": "flexion", "varus": "varus", "internal_rotation": "rotation"}
RMSE_TARGET = {False: {"flexion": 1.0, "varus": 1.5, "internal_rotation": 2.0},   # without soft tissue
               True: {"flexion": 2.0, "varus": 2.0, "internal_rotation": 3.0}}    # with soft tissue
COVERAGE_RANGE = (90.0, 99.0)
EXTRA_SEED_OFFSET = 20000  # extra calibration seeds: seed + 20000 + 1000·k (training uses + 1000·k, k ≤ 9)


@dataclass(frozen=True)
class Scenario:
    name: str
    task: str
    seed: int
    side: str = "right"
    noise: str = "mtw"
    mount: str = "lateral"
    soft_tissue: bool = False
    duration_s: float | None = None
    long: bool = False  # skipped by --quick

    def kwargs(self) -> dict:
        kw = dict(side=self.side, noise=self.noise, mount=self.mount, seed=self.seed, soft_tissue=self.soft_tissue)
        if self.duration_s is not None:
            kw["duration_s"] = self.duration_s
        return kw

    def describe(self) -> str:
        parts = [self.task, self.side, self.noise, f"{self.mount} mount"]
        if self.soft_tissue:
            parts.append("soft tissue")
        if self.duration_s is not None:
            parts.append(f"{self.duration_s:g} s")
        return ", ".join(parts) + f", seed {self.seed}"


# All at 120 Hz (the simulator's default).  Seeds are distinct and fixed: change them only on purpose.
SCENARIOS = (
    Scenario("lunge", "lunge", 101),
    Scenario("squat", "squat", 102),
    Scenario("gait", "gait", 103),
    Scenario("gait_turns", "gait_turns", 104),
    Scenario("bench", "bench", 105),
    Scenario("lunge_left", "lunge", 106, side="left"),
    Scenario("gait_random", "gait", 107, mount="random"),
    Scenario("squat_random", "squat", 108, mount="random"),
    Scenario("lunge_lowcost", "lunge", 109, noise="lowcost"),
    Scenario("gait_lowcost", "gait", 110, noise="lowcost"),
    Scenario("gait_turns_left_random_lowcost", "gait_turns", 111, side="left", noise="lowcost", mount="random"),
    Scenario("lunge_soft", "lunge", 112, soft_tissue=True),
    Scenario("gait_soft", "gait", 113, soft_tissue=True),
    Scenario("long_walk", "long_walk", 114, duration_s=600.0, long=True),
    Scenario("squat_lowcost", "squat", 115, noise="lowcost"),
)
BY_NAME = {s.name: s for s in SCENARIOS}


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return (a + 180.0) % 360.0 - 180.0


def error_metrics(est: np.ndarray, truth: np.ndarray, sd: np.ndarray | None = None) -> dict:
    """RMSE, max |err|, bias over finite samples; NaN fraction; coverage (|err| ≤ 2·sd, NaN counts as not covered)."""
    est = np.asarray(est, float).ravel()
    truth = np.asarray(truth, float).ravel()
    err = _wrap_deg(est - truth)
    ok = np.isfinite(err)
    out = {"nan_fraction": float(1.0 - np.mean(ok))}
    if not np.any(ok):
        out.update(rmse=math.nan, max_err=math.nan, bias=math.nan)
    else:
        e = err[ok]
        out.update(rmse=float(np.sqrt(np.mean(e**2))), max_err=float(np.max(np.abs(e))), bias=float(np.mean(e)))
        out["t_max_index"] = int(np.flatnonzero(ok)[np.argmax(np.abs(e))])
    if sd is not None:
        sd = np.asarray(sd, float).ravel()
        covered = np.isfinite(sd) & ok & (np.abs(np.where(ok, err, 0.0)) <= 2.0 * np.where(np.isfinite(sd), sd, 0.0))
        out["coverage_pct"] = float(100.0 * np.mean(covered))
        out["mean_sd"] = float(np.nanmean(sd)) if np.any(np.isfinite(sd)) else math.nan
    return out


def run_genulab(rec, side: str) -> dict:
    try:
        from estimator.analysis import analyze
    except Exception as exc:  # noqa: BLE001 - the estimator is being changed concurrently
        return {"failed": f"import: {type(exc).__name__}: {exc}", "time_s": 0.0}
    t0 = time.perf_counter()
    try:
        res = analyze(rec, side=side)
    except Exception as exc:  # noqa: BLE001 - report, do not crash
        return {"failed": f"{type(exc).__name__}: {exc}", "time_s": time.perf_counter() - t0,
                "traceback": traceback.format_exc(limit=4)}
    out = {"time_s": time.perf_counter() - t0, "result": res}
    try:
        out["warnings"] = [str(w) for w in res.quality.warnings]
    except AttributeError:
        out["warnings"] = []
    return out


def run_peer(rec, side: str, standing_window_s) -> dict:
    try:
        from peer_qmt import peer_knee_angles
    except Exception as exc:  # noqa: BLE001
        return {"unavailable": f"peer not available ({type(exc).__name__}: {exc}); pip install -e '.[bench]'"}
    t0 = time.perf_counter()
    try:
        out = peer_knee_angles(rec, side, standing_window_s=standing_window_s)
    except Exception as exc:  # noqa: BLE001 - the peer reports its own failures, but be safe
        return {"failed": f"{type(exc).__name__}: {exc}", "time_s": time.perf_counter() - t0}
    res = {"time_s": time.perf_counter() - t0, "out": out, "info": out["info"]}
    if out["info"].get("failed_step"):
        res["failed"] = f"step {out['info']['failed_step']}: {out['info']['error']}"
    return res


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


@dataclass
class ScenarioResult:
    scenario: Scenario
    n_samples: int = 0
    duration_s: float = 0.0
    sim_time_s: float = 0.0
    genulab: dict = field(default_factory=dict)   # per angle metrics, or {"failed": …}
    peer: dict = field(default_factory=dict)      # per angle metrics, or {"failed": …} / {"unavailable": …}
    genulab_time_s: float | None = None
    peer_time_s: float | None = None
    genulab_failed: str | None = None
    peer_failed: str | None = None
    peer_unavailable: str | None = None
    warnings: list = field(default_factory=list)
    peer_info: dict = field(default_factory=dict)
    max_err_time_s: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        s = self.scenario
        return _jsonable({
            "name": s.name, "simulate": {"task": s.task, **s.kwargs()}, "soft_tissue": s.soft_tissue,
            "n_samples": self.n_samples, "duration_s": self.duration_s, "simulate_time_s": self.sim_time_s,
            "genulab": {"time_s": self.genulab_time_s, "failed": self.genulab_failed, "warnings": self.warnings,
                        "angles": self.genulab, "max_err_time_s": self.max_err_time_s},
            "peer": {"time_s": self.peer_time_s, "failed": self.peer_failed, "unavailable": self.peer_unavailable,
                     "angles": self.peer,
                     "info": {k: v for k, v in self.peer_info.items() if k != "traceback"}},
        })


def run_scenario(sc: Scenario, with_peer: bool = True) -> ScenarioResult:
    from estimator.simulate import simulate

    r = ScenarioResult(sc)
    t0 = time.perf_counter()
    sim = simulate(sc.task, **sc.kwargs())
    r.sim_time_s = time.perf_counter() - t0
    rec, truth = sim.recording, sim.truth
    r.n_samples, r.duration_s = rec.n_samples, rec.duration_s

    g = run_genulab(rec, sc.side)
    r.genulab_time_s = g.get("time_s")
    r.warnings = g.get("warnings", [])
    if "failed" in g:
        r.genulab_failed = g["failed"]
    else:
        res = g["result"]
        for a in ANGLES:
            m = error_metrics(getattr(res, f"{a}_deg"), getattr(truth, f"{a}_deg"), getattr(res, f"{a}_sd_deg", None))
            if "t_max_index" in m:
                r.max_err_time_s[a] = float(rec.time_s[m.pop("t_max_index")])
            r.genulab[a] = m
        if all(r.genulab[a]["nan_fraction"] == 1.0 for a in ANGLES):
            r.genulab_failed = "all angles NaN"

    if with_peer:
        p = run_peer(rec, sc.side, truth.standing_window_s)
        r.peer_time_s = p.get("time_s")
        r.peer_info = p.get("info", {})
        if "unavailable" in p:
            r.peer_unavailable = p["unavailable"]
        elif "failed" in p:
            r.peer_failed = p["failed"]
        else:
            for a in ANGLES:
                m = error_metrics(p["out"][f"{a}_deg"], getattr(truth, f"{a}_deg"))
                m.pop("t_max_index", None)
                r.peer[a] = m
            if all(r.peer[a]["nan_fraction"] == 1.0 for a in ANGLES):
                r.peer_failed = "all angles NaN"
    return r


def check_targets(results: list[ScenarioResult]) -> tuple[list[str], list[str]]:
    """(misses, peer failures) as printable lines."""
    misses, peer_failures = [], []
    for r in results:
        name = r.scenario.name
        if r.genulab_failed:
            misses.append(f"{name}: genulab failed ({r.genulab_failed})")
            continue
        limits = RMSE_TARGET[r.scenario.soft_tissue]
        for a in ANGLES:
            m = r.genulab[a]
            tag = f"{name} / {SHORT[a]}"
            if m["nan_fraction"] > 0:
                misses.append(f"{tag}: genulab {100 * m['nan_fraction']:.1f}% NaN")
            if not (m["rmse"] <= limits[a]):
                misses.append(f"{tag}: RMSE {m['rmse']:.2f}° > {limits[a]:.1f}°")
        if r.peer_unavailable:
            continue
        if r.peer_failed:
            peer_failures.append(f"{name}: peer failed ({r.peer_failed}) — not compared")
            continue
        if not r.peer:  # --no-peer
            continue
        for a in ANGLES:
            pm = r.peer[a]
            if pm["nan_fraction"] == 1.0:
                peer_failures.append(f"{name} / {SHORT[a]}: peer all NaN — not compared")
                continue
            if pm["nan_fraction"] > 0:
                peer_failures.append(f"{name} / {SHORT[a]}: peer {100 * pm['nan_fraction']:.1f}% NaN "
                                     "(peer RMSE over its finite samples)")
            if not (r.genulab[a]["rmse"] < pm["rmse"]):
                misses.append(f"{name} / {SHORT[a]}: genulab RMSE {r.genulab[a]['rmse']:.2f}° not below "
                              f"peer {pm['rmse']:.2f}°")
    return misses, peer_failures


def run_extra_seeds(scenarios: list[Scenario], n_seeds: int, with_peer: bool) -> list[ScenarioResult]:
    """Each scenario again with seeds ``seed + EXTRA_SEED_OFFSET + 1000·k`` (k = 0…n−1), as :func:`run_scenario`."""
    out = []
    for k in range(n_seeds):
        out += [run_scenario(replace(sc, seed=sc.seed + EXTRA_SEED_OFFSET + 1000 * k), with_peer) for sc in scenarios]
        print(f"  calibration seeds {k + 1}/{n_seeds} done", flush=True)
    return out


def peer_comparison_over_seeds(extra: list[ScenarioResult]) -> dict:
    """genulab vs peer RMSE over the extra seeds: wins / compared, and the losses (scenario, angle, both RMSE)."""
    wins, compared, losses = 0, 0, []
    for r in extra:
        if r.genulab_failed or r.peer_failed or not r.peer:
            continue
        for a in ANGLES:
            mine, peer = r.genulab[a]["rmse"], r.peer[a]["rmse"]
            if not math.isfinite(peer):
                continue
            compared += 1
            if mine < peer:
                wins += 1
            else:
                losses.append((r.scenario.name, SHORT[a], mine, peer))
    return {"wins": wins, "compared": compared, "losses": losses}


def coverage_calibration(results: list[ScenarioResult], extra: list[ScenarioResult]) -> dict:
    """Per angle: pooled coverage (mean over recordings), per-recording min/max and share inside 90–99 %,
    mean sd and RMS error — over the benchmark recordings and the extra seeds."""
    per_recording = [r.genulab for r in results + extra if not r.genulab_failed]
    out = {}
    for a in ANGLES:
        cov = np.array([m[a]["coverage_pct"] for m in per_recording])
        bench_cov = np.array([r.genulab[a]["coverage_pct"] for r in results if not r.genulab_failed])
        out[a] = {"recordings": int(cov.size), "pooled_pct": float(cov.mean()) if cov.size else math.nan,
                  "bench_seeds_pooled_pct": float(bench_cov.mean()) if bench_cov.size else math.nan,
                  "min_pct": float(cov.min()) if cov.size else math.nan,
                  "max_pct": float(cov.max()) if cov.size else math.nan,
                  "inside_window_pct": float(100 * np.mean((cov >= COVERAGE_RANGE[0]) & (cov <= COVERAGE_RANGE[1])))
                  if cov.size else math.nan,
                  "mean_sd_deg": float(np.mean([m[a]["mean_sd"] for m in per_recording])),
                  "rms_error_deg": float(np.sqrt(np.mean([m[a]["rmse"] ** 2 for m in per_recording])))}
    out["failed_recordings"] = [r.scenario.name for r in extra if r.genulab_failed]
    return out


def print_calibration(cal: dict) -> None:
    n = cal[ANGLES[0]]["recordings"]
    print(f"\n±2·sd coverage, pooled over {n} simulated recordings (each weighted equally)")
    print(f"{'angle':9s} │ {'pooled':>6s} {'bench':>6s} │ {'min':>5s} {'max':>5s} {'in 90–99':>8s} │ "
          f"{'mean sd':>7s} {'RMS err':>7s}")
    for a in ANGLES:
        c = cal[a]
        mark = "*" if not (COVERAGE_RANGE[0] <= c["pooled_pct"] <= COVERAGE_RANGE[1]) else " "
        print(f"{SHORT[a]:9s} │ {_f(c['pooled_pct'], '5.1f')}{mark} {_f(c['bench_seeds_pooled_pct'], '6.1f')} │ "
              f"{_f(c['min_pct'], '5.1f')} {_f(c['max_pct'], '5.1f')} {_f(c['inside_window_pct'], '7.0f')}% │ "
              f"{_f(c['mean_sd_deg'], '7.2f')} {_f(c['rms_error_deg'], '7.2f')}")
    print("pooled = mean over all recordings (target 90–99 %); bench = the 15 benchmark recordings alone; "
          "in 90–99 = share of recordings whose own coverage is inside the window")
    if cal["failed_recordings"]:
        print(f"genulab FAILED on calibration seeds of: {', '.join(cal['failed_recordings'])}")


def calibration_misses(cal: dict) -> list[str]:
    misses = [f"calibration seeds: genulab failed on {name}" for name in cal["failed_recordings"]]
    for a in ANGLES:
        c = cal[a]
        if not (COVERAGE_RANGE[0] <= c["pooled_pct"] <= COVERAGE_RANGE[1]):
            misses.append(f"{SHORT[a]}: pooled coverage {c['pooled_pct']:.1f}% over {c['recordings']} recordings "
                          f"outside {COVERAGE_RANGE[0]:.0f}–{COVERAGE_RANGE[1]:.0f}%")
    return misses


def _f(x: float | None, fmt: str = "6.2f") -> str:
    """``format(x, fmt)``, or a dash of the same width for None/NaN."""
    if x is None or not math.isfinite(float(x)):
        width = int(re.match(r"[+\- ]?(\d*)", fmt).group(1) or 0)
        return format("—", f">{width}")
    return format(x, fmt)


def print_table(results: list[ScenarioResult]) -> None:
    w = max(len(r.scenario.name) for r in results)
    w = max(w, len("scenario"))
    head = (f"{'scenario':{w}s}  {'angle':8s} │ {'genulab':>6s} {'':>6s} {'cov':>6s} {'mean':>5s} {'':>6s} │ "
            f"{'peer':>6s} {'':>6s} │ {'time [s]':>14s}")
    head2 = (f"{'':{w}s}  {'':8s} │ {'RMSE':>6s} {'max':>6s} {'±2sd':>6s} {'sd':>5s} {'bias':>6s} │ "
             f"{'RMSE':>6s} {'max':>6s} │ {'genulab':>6s} {'peer':>7s}")
    print(head)
    print(head2)
    print("─" * len(head2))
    for r in results:
        for i, a in enumerate(ANGLES):
            name = r.scenario.name if i == 0 else ""
            if r.genulab_failed:
                gl = f"FAILED: {r.genulab_failed}"[:35] if i == 0 else ""
                gl = f"{gl:35s}"
            else:
                m = r.genulab[a]
                lim = RMSE_TARGET[r.scenario.soft_tissue][a]
                mark = "*" if not (m["rmse"] <= lim) else " "
                cov = m.get("coverage_pct", math.nan)
                cmark = "·" if not (COVERAGE_RANGE[0] <= cov <= COVERAGE_RANGE[1]) else " "
                gl = (f"{_f(m['rmse'])}{mark}{_f(m['max_err'], '6.1f')} {_f(cov, '5.1f')}{cmark}"
                      f"{_f(m.get('mean_sd'), '5.2f')} {_f(m['bias'], '+6.2f')}")
            if r.peer_unavailable:
                pe = f"{'n/a':>13s}"
            elif r.peer_failed:
                pe = f"{'FAILED':>13s}" if i == 0 else f"{'':13s}"
            elif r.peer:
                pm = r.peer[a]
                pe = f"{_f(pm['rmse'])} {_f(pm['max_err'], '6.1f')}"
            else:
                pe = f"{'':13s}"
            times = ""
            if i == 0:
                times = f"{_f(r.genulab_time_s, '6.1f')} {_f(r.peer_time_s, '7.1f')}"
            print(f"{name:{w}s}  {SHORT[a]:8s} │ {gl} │ {pe} │ {times}")
    print("errors in degrees over all samples (standing included); cov = % of samples with |err| ≤ 2·sd; "
          "* = misses its RMSE target; · = this recording's coverage is outside 90–99 % (the coverage target is "
          "pooled, see the calibration table)")


def _parse_args(argv: list[str] | None) -> tuple[argparse.Namespace, list]:
    ap = argparse.ArgumentParser(description="Simulated knee-angle accuracy: genulab vs the qmt/vqf peer")
    ap.add_argument("--only", default=None, help="comma-separated scenario names (default: all); "
                    f"names: {', '.join(BY_NAME)}")
    ap.add_argument("--quick", action="store_true", help="skip the 10-minute long_walk")
    ap.add_argument("--json", dest="json_path", default=None, help="write all figures to this JSON file")
    ap.add_argument("--no-peer", action="store_true", help="run only genulab (no comparison target)")
    ap.add_argument("--seeds", type=int, default=4, help="extra seeds per scenario for the pooled coverage "
                    "and the wider peer comparison (default 4)")
    args = ap.parse_args(argv)
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = [n for n in names if n not in BY_NAME]
        if unknown:
            ap.error(f"unknown scenario(s) {', '.join(unknown)}; known: {', '.join(BY_NAME)}")
        scenarios = [BY_NAME[n] for n in names]
    else:
        scenarios = list(SCENARIOS)
    if args.quick:
        scenarios = [s for s in scenarios if not s.long]
    return args, scenarios


def _warm_up() -> None:
    """Warm up genulab (numba JIT or its on-disk cache) so the first scenario's time is comparable."""
    try:
        from estimator.analysis import analyze
        from estimator.simulate import simulate

        warm = simulate("squat", seed=1, noise="mtw", repetitions=1)
        t0 = time.perf_counter()
        analyze(warm.recording, side="right")
        print(f"genulab warm-up on a {warm.recording.duration_s:.0f} s squat: {time.perf_counter() - t0:.1f} s "
              "(numba JIT / cache load; not in the times below)", flush=True)
    except Exception as exc:  # noqa: BLE001 - the scenarios will report it
        print(f"genulab warm-up failed: {type(exc).__name__}: {exc}", flush=True)


def _scenario_line(r: ScenarioResult) -> str:
    bits = [f"{r.duration_s:.0f} s, {r.n_samples} samples"]
    if r.genulab_failed:
        bits.append(f"genulab FAILED ({r.genulab_failed}) after {r.genulab_time_s or 0:.1f} s")
    else:
        bits.append("genulab " + "/".join(f"{r.genulab[a]['rmse']:.2f}" for a in ANGLES)
                    + f"° in {r.genulab_time_s:.1f} s")
    if r.peer_unavailable:
        bits.append("peer n/a")
    elif r.peer_failed:
        bits.append(f"peer FAILED ({r.peer_failed}) after {r.peer_time_s:.1f} s")
    elif r.peer:
        bits.append("peer " + "/".join(f"{r.peer[a]['rmse']:.2f}" for a in ANGLES) + f"° in {r.peer_time_s:.1f} s")
    return "; ".join(bits) + " (RMSE flexion/varus/rotation)"


def _run_scenarios(scenarios: list, with_peer: bool) -> list[ScenarioResult]:
    results: list[ScenarioResult] = []
    t_all = time.perf_counter()
    for k, sc in enumerate(scenarios, 1):
        print(f"[{k}/{len(scenarios)}] {sc.name} ({sc.describe()}) …", end=" ", flush=True)
        try:
            r = run_scenario(sc, with_peer=with_peer)
        except Exception as exc:  # noqa: BLE001 - e.g. the simulator itself; report and go on
            print(f"SCENARIO FAILED: {type(exc).__name__}: {exc}", flush=True)
            results.append(ScenarioResult(sc, genulab_failed=f"scenario: {type(exc).__name__}: {exc}"))
            continue
        results.append(r)
        print(_scenario_line(r), flush=True)
        for w in r.warnings:
            print(f"    genulab warning: {w}", flush=True)
    print(f"\nall scenarios in {time.perf_counter() - t_all:.0f} s\n")
    return results


def _print_targets(args: argparse.Namespace, scenarios: list, results: list, misses: list[str],
                   peer_failures: list[str]) -> None:
    print("\ntargets: genulab RMSE flexion/varus/rotation ≤ 1.0/1.5/2.0° (≤ 2.0/2.0/3.0° with soft tissue), "
          "pooled ±2·sd coverage 90–99 % per angle, genulab RMSE < peer on every scenario and angle")
    if args.no_peer:
        print("  (--no-peer: the comparison with the peer was not run)")
    elif any(r.peer_unavailable for r in results):
        reason = next(r.peer_unavailable for r in results if r.peer_unavailable)
        print(f"  peer unavailable, comparison not run: {reason}")
    if peer_failures:
        print(f"peer failures ({len(peer_failures)}):")
        for line in peer_failures:
            print(f"  {line}")
    if args.quick or args.only:
        print(f"  (subset: {len(scenarios)} of {len(SCENARIOS)} scenarios)")
    if misses:
        print(f"TARGETS MISSED: {len(misses)}")
        for line in misses:
            print(f"  {line}")
    else:
        print("TARGETS MET")


def _write_json(path: str, results: list, cal, versus, misses: list[str], peer_failures: list[str]) -> None:
    doc = {"scenarios": [r.to_dict() for r in results], "coverage_calibration": _jsonable(cal),
           "peer_comparison_calibration_seeds": _jsonable(versus), "targets": {
        "rmse_deg": {"no_soft_tissue": RMSE_TARGET[False], "soft_tissue": RMSE_TARGET[True]},
        "pooled_coverage_pct": list(COVERAGE_RANGE), "beat_peer": True},
        "misses": misses, "peer_failures": peer_failures, "targets_met": not misses}
    try:
        from estimator import __version__ as version
        doc["estimator_version"] = version
    except Exception:  # noqa: BLE001
        pass
    Path(path).write_text(json.dumps(doc, indent=1, ensure_ascii=False))
    print(f"figures written to {path}")


def main(argv: list[str] | None = None) -> int:
    args, scenarios = _parse_args(argv)
    if not scenarios:
        print("no scenarios selected")
        return 0
    _warm_up()
    results = _run_scenarios(scenarios, with_peer=not args.no_peer)
    print_table(results)
    if args.seeds > 0:
        print(f"\ncalibration: {args.seeds} more seed(s) of each selected scenario …", flush=True)
    extra = run_extra_seeds(scenarios, max(0, args.seeds), with_peer=not args.no_peer)
    cal = coverage_calibration(results, extra)
    print_calibration(cal)
    versus = peer_comparison_over_seeds(extra)
    if versus["compared"]:
        print(f"\ngenulab vs peer on the {args.seeds} calibration seed(s) (not a target, the same comparison on "
              f"more recordings): genulab RMSE lower on {versus['wins']} of {versus['compared']} angles")
        for name, angle, mine, peer in versus["losses"]:
            print(f"  not lower: {name} / {angle}: genulab {mine:.2f}° vs peer {peer:.2f}°")
    misses, peer_failures = check_targets(results)
    misses += calibration_misses(cal)
    _print_targets(args, scenarios, results, misses, peer_failures)
    if args.json_path:
        _write_json(args.json_path, results, cal, versus, misses, peer_failures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
