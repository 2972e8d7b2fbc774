"""Fitting the band model (:mod:`estimator.uncertainty`) on validation recordings, and the leave-one-family-out
check of issue 13: fitted on the other families, scored on the held-out one.

The model, per angle i (flexion, varus, internal rotation), :func:`estimator.uncertainty.angle_uncertainty`::

    sd_i = u_i · hypot(a_i · sd_smoothed_i, sqrt(b_i² + d_i² + (c_i · α)²) · chord),   u_i = (1 + misfit/0.1)^e_i

d_i is the axis-definition prior (``EstimatorSettings.uncertainty_axis_definition``), held fixed: no simulation
knows where a real knee's axis is.  Fit: (log a_i, log b_i, log c_i, e_i) by maximum Gaussian likelihood of the
errors (a proper scoring rule: it rewards a band as narrow as the errors allow), every recording weighted
equally; then one factor ≥ 1 per angle scales a_i, b_i, c_i until the ±2·sd band covers 95 % of the pooled
training samples (≥ 1: where the prior already over-covers the easy recordings, the pooled target must not
narrow the fitted terms that the hard ones need).  ``misfit_max`` is the largest
training misfit.  Inputs are :class:`estimator.uncertainty.BandInputs` with the errors (N, 3) degrees, as kept by
``bench/independent.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import minimize

from estimator.analysis import EstimatorSettings
from estimator.uncertainty import BandInputs, BandModel, angle_uncertainty

MAX_SAMPLES = 2000  # per recording, evenly strided: enough for the fit, keeps it quick
TARGET_COVERAGE = 95.0
MISFIT_REFERENCE = 0.1


@dataclass
class FittedBand:
    model: BandModel
    trained_on: set
    training_coverage: tuple[float, float, float]


def _subsample(terms: BandInputs, errors_deg: np.ndarray) -> tuple[BandInputs, np.ndarray]:
    step = max(1, len(terms.chord) // MAX_SAMPLES)
    return (replace(terms, smoothed_sd=terms.smoothed_sd[::step], chord=terms.chord[::step]),
            np.radians(errors_deg[::step]))


def _model(params: np.ndarray, misfit_max: float, out_of_domain: float, axis_definition, scale=(1.0, 1.0, 1.0)
           ) -> BandModel:
    """params (3, 4): per angle log a, log b, log c, e."""
    p = np.asarray(params)
    k = np.asarray(scale)
    return BandModel(smoother=tuple(k * np.exp(p[:, 0])), axis=tuple(k * np.exp(p[:, 1])),
                     ambiguity=tuple(k * np.exp(p[:, 2])), misfit_reference=MISFIT_REFERENCE,
                     # a misfit never narrows the band: the exponent is kept ≥ 0
                     misfit_exponent=tuple(np.maximum(p[:, 3], 0.0)), misfit_max=misfit_max,
                     out_of_domain=out_of_domain, axis_definition=tuple(axis_definition))


def coverage(model: BandModel, data: list[tuple[BandInputs, np.ndarray]]) -> np.ndarray:
    """Pooled % (3,) of samples with |error| ≤ 2·sd."""
    hit = np.zeros(3)
    n = np.zeros(3)
    for terms, err in data:
        sd = angle_uncertainty(terms, model)
        ok = np.isfinite(err) & np.isfinite(sd)
        hit += np.sum(ok & (np.abs(np.where(ok, err, 0)) <= 2.0 * np.where(ok, sd, 0)), axis=0)
        n += ok.sum(axis=0)
    return 100.0 * hit / np.maximum(n, 1)


def fit(data: list[tuple[BandInputs, np.ndarray]], out_of_domain: float | None = None,
        axis_definition: tuple[float, float, float] | None = None) -> tuple[BandModel, np.ndarray]:
    """Fit on ``data`` [(BandInputs, errors (N, 3) deg)] → (model, training coverage (3,) %).  The fixed parts
    (out-of-domain factor, axis-definition prior) default to the shipped settings'."""
    shipped = EstimatorSettings()
    out_of_domain = shipped.out_of_domain_factor if out_of_domain is None else out_of_domain
    axis_definition = shipped.uncertainty_axis_definition if axis_definition is None else axis_definition
    data = [_subsample(t, e) for t, e in data]
    misfit_max = float(np.ceil(max(t.misfit for t, _ in data) * 10) / 10)
    params = np.tile(np.array([np.log(0.3), np.log(0.1 * np.pi / 180), np.log(0.1), 0.5]), (3, 1))

    for i in range(3):
        def nll(x, i=i):
            p = params.copy()
            p[i] = x
            m = _model(p, misfit_max, out_of_domain, axis_definition)
            total = 0.0
            for terms, err in data:
                sd = np.maximum(angle_uncertainty(terms, m)[:, i], 1e-6)
                e = err[:, i]
                ok = np.isfinite(e)
                total += np.mean(np.log(sd[ok]) + 0.5 * (e[ok] / sd[ok]) ** 2)
            return total / len(data)

        best = min((minimize(nll, x0, method="Nelder-Mead", options={"maxiter": 400, "xatol": 1e-3,
                                                                      "fatol": 1e-5})
                    for x0 in (params[i], np.array([np.log(1.0), np.log(1.0 * np.pi / 180), np.log(1.0), 0.2]))),
                   key=lambda r: r.fun)
        params[i] = best.x

    # one factor ≥ 1 per angle to 95 % pooled coverage (bisection on the factor's log)
    scale = np.ones(3)
    for i in range(3):
        if coverage(_model(params, misfit_max, out_of_domain, axis_definition), data)[i] >= TARGET_COVERAGE:
            continue
        lo, hi = 0.0, np.log(50.0)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            k = scale.copy()
            k[i] = np.exp(mid)
            cov = coverage(_model(params, misfit_max, out_of_domain, axis_definition, k), data)[i]
            lo, hi = (mid, hi) if cov < TARGET_COVERAGE else (lo, mid)
        scale[i] = np.exp(hi)
    model = _model(params, misfit_max, out_of_domain, axis_definition, scale)
    return model, coverage(model, data)


def leave_one_family_out(outcomes) -> dict:
    """{family: (FittedBand, {angle: held-out pooled coverage %})} for every family of ``outcomes`` (objects with
    ``.rec.family``, ``.band_terms`` and ``.errors_deg``), when there are at least two families."""
    usable = [o for o in outcomes if o.band_terms is not None and o.errors_deg is not None]
    families = sorted({o.rec.family for o in usable})
    if len(families) < 2:
        return {}
    out = {}
    for held in families:
        train = [(o.band_terms, o.errors_deg) for o in usable if o.rec.family != held]
        test = [_subsample(o.band_terms, o.errors_deg) for o in usable if o.rec.family == held]
        model, train_cov = fit(train)
        cov = coverage(model, test)
        out[held] = (FittedBand(model, set(families) - {held}, tuple(train_cov)),
                     dict(zip(("flexion", "varus", "internal_rotation"), cov, strict=True)))
    return out


def settings_lines(model: BandModel) -> list[str]:
    """The fitted constants as the ``EstimatorSettings`` fields they belong to."""
    deg = np.pi / 180
    return [
        f"uncertainty_smoother = ({', '.join(f'{x:.3f}' for x in model.smoother)})",
        f"uncertainty_axis = ({', '.join(f'{x / deg:.3f} * DEG' for x in model.axis)})",
        f"uncertainty_ambiguity = ({', '.join(f'{x:.3f}' for x in model.ambiguity)})",
        f"(uncertainty_axis_definition, fixed: ({', '.join(f'{x / deg:.1f} * DEG' for x in model.axis_definition)}))",
        f"misfit_reference = {model.misfit_reference:g}",
        f"misfit_exponent = ({', '.join(f'{x:.3f}' for x in model.misfit_exponent)})",
        f"misfit_max = {model.misfit_max:.1f}",
    ]
