"""Fit the estimator's uncertainty model (docs/method.md §3.8) and print its constants.

The model and the fit are :mod:`bench.validation.band_fit` (maximum Gaussian likelihood, then one factor per angle
to 95 % pooled ±2·sd coverage).  Training data: the ``genulab-sim`` family (``estimator/simulate.py`` scenarios of
``bench/validation/genulab_sim_family.py``) and the ``ring`` family (third-party RING random chains), noise-free
and MTw-class, ``--seeds`` seeds each.  The ``independent`` family is never used here: it stays held out for
``bench/independent.py``, which also prints the leave-one-family-out coverage of every family.

Run: ``python bench/calibrate_uncertainty.py [--seeds 2] [--ring-python PATH | --ring-dir DIR]`` (≈ 2–4 min);
prints the fitted constants as the ``EstimatorSettings`` fields they belong to and the coverage they give on the
training recordings.  Without a ring environment it fits on genulab-sim alone and says so.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import independent  # noqa: E402

from bench.validation import band_fit  # noqa: E402
from estimator.analysis import EstimatorSettings  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--noise", default="none,mtw")
    ap.add_argument("--ring-python", default=None)
    ap.add_argument("--ring-dir", default=None)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    ring_py = independent.ring_python(args.ring_python)
    with tempfile.TemporaryDirectory(prefix="genulab-calibrate-") as work:
        recs = independent.load_recordings(["genulab-sim", "ring"], args.noise.split(","), args.seeds, None,
                                           Path(work), ring_py, Path(args.ring_dir) if args.ring_dir else None)
    settings = EstimatorSettings()
    data = []
    for rec in recs:
        _, terms, err, _, _, _ = independent.run_genulab(rec, settings)
        data.append((terms, err))
    families = sorted({r.family for r in recs})
    print(f"{len(recs)} training recordings ({', '.join(families)}) in {time.perf_counter() - t0:.0f} s")
    model, cov = band_fit.fit(data)
    print("training coverage (pooled ±2·sd): " + ", ".join(f"{a} {c:.1f} %" for a, c in
                                                            zip(("flexion", "varus", "rotation"), cov, strict=True)))
    print("\nEstimatorSettings fields (estimator/analysis.py):")
    for line in band_fit.settings_lines(model):
        print("    " + line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
