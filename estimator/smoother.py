"""Extended Rauch–Tung–Striebel smoother over the thigh and shank sensor orientations (paper §2.5–2.6).

State (multiplicative / error-state formulation, all errors in the **world** frame):
nominal ``q_world_thigh``, ``q_world_shank`` (scalar-first, sensor → world) and gyro biases
``b_thigh``, ``b_shank`` [rad/s, sensor frame]; error state ``δx = [δθ_A, δθ_B, δb_A, δb_B]`` (12,) with
``q_true = exp(δθ) ⊗ q_nominal``.  Why error-state: the paper propagates the 8 quaternion elements with a
numerically differentiated Jacobian and renormalises; the 3-parameter error of each orientation is the
minimal, well-conditioned parametrisation, and its Jacobians are exact and cheap.

Process model (gyroscopes as inputs, paper eq. 1): the filter runs on *nodes* Δt apart (every m-th
sample; m = 1 is the paper's filter at the full rate) and is driven by the gyro rotation pre-integrated
between nodes, ``Δq_k = ∏ exp((ω_i + ω_{i+1})/2 · δt)`` over the m samples in between:
``q_{k+1} = q_k ⊗ Δq_{k+1} ⊗ exp(−b Δt)``, so ``δθ_{k+1} = δθ_k − R_k Δt δb_k + noise``.  Why nodes: the
knee moves below ~10 Hz, so pseudo-measurements at 40–60 Hz carry the same information (their noise is
inflated for time correlation anyway), while the cost per second of data no longer grows with the
sensor's rate; the exact pre-integration keeps the gyro information of every sample.

Pseudo-measurements (paper §2.5.2), each a 3-vector with isotropic noise σ_k given per sample
(σ = inf skips the update at that sample):

(i)   gravity, per segment: ``R f̂ = e_up`` (f̂ the unit specific force), trusted when the segment is quiet;
(ii)  joint-centre acceleration: ``R_A â_jA − R_B â_jB = 0`` (unit vectors, as the paper recommends);
(iii) joint axis: ``R_A j_A − R_B j_B = 0``, tight near the reference flexion, loose when flexed;
(iv)  the paper's heading pseudo-measurement is deliberately **not** used: (i)–(iii) are invariant to a
      common rotation of both segments about the vertical, so the absolute heading is a free gauge that
      carries no information about the knee; pinning it (as the paper does) is what breaks turning gait.
      The common heading only accumulates variance, which never couples into the relative orientation.

Smoother (the paper's formula is missing the trailing Cᵀ and uses P_{k+1|k+1} for P^s_{k+1}):
``C_k = P_{k|k} F_kᵀ P_{k+1|k}⁻¹``, ``δx^s_k = C_k (x^s_{k+1} ⊖ x_{k+1|k})``,
``P^s_k = P_{k|k} + C_k (P^s_{k+1} − P_{k+1|k}) C_kᵀ``.  The paper's 10 % gain reduction is not needed
with exact Jacobians and is omitted.

Two implementations with identical arithmetic: :func:`smooth_reference` (readable numpy, one step at a
time) and :func:`smooth` (numba).  ``tests/estimator/test_smoother.py`` checks them against each other on
``tests/data/smoother_case.npz``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from estimator import quaternion as qt

E_UP = np.array([0.0, 0.0, 1.0])  # the estimator's world frame is z-up (heading arbitrary)
N_STATE = 12


@dataclass(frozen=True)
class SmootherInputs:
    """Everything the smoother needs, per sample (N samples, uniform Δt).

    dt : node spacing [s].
    increment_thigh, increment_shank : (N, 4) raw gyro rotation from node k−1 to node k (sensor frame,
        scalar-first, bias not removed; row 0 is unused).  See :func:`preintegrate`.
    grav_thigh, grav_shank : (N, 3) unit specific-force directions, sensor frames.
    jca_thigh, jca_shank : (N, 3) unit joint-centre specific-force directions, sensor frames.
    axis_thigh, axis_shank : (3,) unit flexion axis in each sensor frame (consistent sign).
    sigma_grav_thigh, sigma_grav_shank, sigma_jca, sigma_axis : (N,) rad, noise of (i), (ii), (iii);
        ``inf`` = no update.
    angle_noise_thigh, angle_noise_shank : (N,) rad/√s, angular random-walk density of the process
        noise at each step (gyro white noise plus the share of scale-factor error, which grows with |ω|).
    bias_walk : rad/s/√s gyro-bias random walk.
    q0_thigh, q0_shank : (4,) initial orientations; b0_thigh, b0_shank : (3,) initial biases;
    p0 : (12, 12) initial error covariance.
    """

    dt: float
    increment_thigh: np.ndarray
    increment_shank: np.ndarray
    grav_thigh: np.ndarray
    grav_shank: np.ndarray
    jca_thigh: np.ndarray
    jca_shank: np.ndarray
    axis_thigh: np.ndarray
    axis_shank: np.ndarray
    sigma_grav_thigh: np.ndarray
    sigma_grav_shank: np.ndarray
    sigma_jca: np.ndarray
    sigma_axis: np.ndarray
    angle_noise_thigh: np.ndarray
    angle_noise_shank: np.ndarray
    bias_walk: float
    q0_thigh: np.ndarray
    q0_shank: np.ndarray
    b0_thigh: np.ndarray
    b0_shank: np.ndarray
    p0: np.ndarray


@dataclass(frozen=True)
class SmootherResult:
    """q_world_thigh, q_world_shank : (N, 4) smoothed sensor orientations (world z-up).
    bias_thigh, bias_shank : (N, 3) rad/s smoothed gyro biases.
    cov_relative : (N, 3, 3) rad², smoothed covariance of the relative error δθ_B − δθ_A (world frame).
    """

    q_world_thigh: np.ndarray
    q_world_shank: np.ndarray
    bias_thigh: np.ndarray
    bias_shank: np.ndarray
    cov_relative: np.ndarray


# ----------------------------------------------------------------------------------------------------
# Reference implementation: plain numpy, one sample at a time.
# ----------------------------------------------------------------------------------------------------

def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _process(inp: SmootherInputs, k: int, q_a, q_b, b_a, b_b):
    """Propagate the nominal state from sample k−1 to k; returns new nominal, F and Q."""
    dt = inp.dt
    f = np.eye(N_STATE)
    f[0:3, 6:9] = -qt.to_matrix(q_a) * dt
    f[3:6, 9:12] = -qt.to_matrix(q_b) * dt
    q = np.zeros((N_STATE, N_STATE))
    q[0:3, 0:3] = np.eye(3) * inp.angle_noise_thigh[k] ** 2 * dt
    q[3:6, 3:6] = np.eye(3) * inp.angle_noise_shank[k] ** 2 * dt
    q[6:12, 6:12] = np.eye(6) * inp.bias_walk**2 * dt
    q_a = qt.normalize(qt.multiply(qt.multiply(q_a, inp.increment_thigh[k]), qt.from_rotvec(-b_a * dt)))
    q_b = qt.normalize(qt.multiply(qt.multiply(q_b, inp.increment_shank[k]), qt.from_rotvec(-b_b * dt)))
    return q_a, q_b, f, q


def _update(p, h, y, sigma):
    s = h @ p @ h.T + np.eye(3) * sigma**2
    k = np.linalg.solve(s, h @ p).T  # P Hᵀ S⁻¹ (P and S symmetric)
    dx = k @ y
    p = p - k @ s @ k.T
    return dx, 0.5 * (p + p.T)


def _inject(dx, q_a, q_b, b_a, b_b):
    q_a = qt.normalize(qt.multiply(qt.from_rotvec(dx[0:3]), q_a))
    q_b = qt.normalize(qt.multiply(qt.from_rotvec(dx[3:6]), q_b))
    return q_a, q_b, b_a + dx[6:9], b_b + dx[9:12]


def _measure(inp: SmootherInputs, k: int, p, q_a, q_b, b_a, b_b):
    """All pseudo-measurement updates at sample k, applied sequentially with re-linearisation."""
    if np.isfinite(inp.sigma_grav_thigh[k]):
        v = qt.rotate(q_a, inp.grav_thigh[k])
        h = np.zeros((3, N_STATE))
        h[:, 0:3] = -_skew(v)
        dx, p = _update(p, h, E_UP - v, inp.sigma_grav_thigh[k])
        q_a, q_b, b_a, b_b = _inject(dx, q_a, q_b, b_a, b_b)
    if np.isfinite(inp.sigma_grav_shank[k]):
        v = qt.rotate(q_b, inp.grav_shank[k])
        h = np.zeros((3, N_STATE))
        h[:, 3:6] = -_skew(v)
        dx, p = _update(p, h, E_UP - v, inp.sigma_grav_shank[k])
        q_a, q_b, b_a, b_b = _inject(dx, q_a, q_b, b_a, b_b)
    for pair, sig in (((inp.jca_thigh[k], inp.jca_shank[k]), inp.sigma_jca[k]),
                      ((inp.axis_thigh, inp.axis_shank), inp.sigma_axis[k])):
        if not np.isfinite(sig):
            continue
        va = qt.rotate(q_a, pair[0])
        vb = qt.rotate(q_b, pair[1])
        h = np.zeros((3, N_STATE))
        h[:, 0:3] = -_skew(va)
        h[:, 3:6] = _skew(vb)
        dx, p = _update(p, h, vb - va, sig)
        q_a, q_b, b_a, b_b = _inject(dx, q_a, q_b, b_a, b_b)
    return p, q_a, q_b, b_a, b_b


def smooth_reference(inp: SmootherInputs) -> SmootherResult:
    """Forward EKF + backward RTS, written for reading, not speed.  Same results as :func:`smooth`."""
    n = inp.increment_thigh.shape[0]
    qf_a = np.empty((n, 4))
    qf_b = np.empty((n, 4))
    bf = np.empty((n, 6))
    pf = np.empty((n, N_STATE, N_STATE))
    q_a, q_b = qt.normalize(inp.q0_thigh), qt.normalize(inp.q0_shank)
    b_a, b_b = np.array(inp.b0_thigh, float), np.array(inp.b0_shank, float)
    p = np.array(inp.p0, float)
    for k in range(n):
        if k > 0:
            q_a, q_b, f, qn = _process(inp, k, q_a, q_b, b_a, b_b)
            p = f @ p @ f.T + qn
        p, q_a, q_b, b_a, b_b = _measure(inp, k, p, q_a, q_b, b_a, b_b)
        qf_a[k], qf_b[k], bf[k, :3], bf[k, 3:], pf[k] = q_a, q_b, b_a, b_b, p

    qs_a = qf_a.copy()
    qs_b = qf_b.copy()
    bs = bf.copy()
    cov_rel = np.empty((n, 3, 3))
    ps = pf[n - 1].copy()
    cov_rel[n - 1] = _relative_cov(ps)
    for k in range(n - 2, -1, -1):
        qp_a, qp_b, f, qn = _process(inp, k + 1, qf_a[k], qf_b[k], bf[k, :3], bf[k, 3:])
        p_pred = f @ pf[k] @ f.T + qn
        c = np.linalg.solve(p_pred, f @ pf[k]).T  # P_{k|k} Fᵀ P_{k+1|k}⁻¹
        diff = np.concatenate([
            qt.to_rotvec(qt.multiply(qs_a[k + 1], qt.conjugate(qp_a))),
            qt.to_rotvec(qt.multiply(qs_b[k + 1], qt.conjugate(qp_b))),
            bs[k + 1] - bf[k],
        ])
        dx = c @ diff
        qs_a[k] = qt.normalize(qt.multiply(qt.from_rotvec(dx[0:3]), qf_a[k]))
        qs_b[k] = qt.normalize(qt.multiply(qt.from_rotvec(dx[3:6]), qf_b[k]))
        bs[k] = bf[k] + dx[6:12]
        ps = pf[k] + c @ (ps - p_pred) @ c.T
        ps = 0.5 * (ps + ps.T)
        cov_rel[k] = _relative_cov(ps)
    return SmootherResult(qs_a, qs_b, bs[:, :3], bs[:, 3:], cov_rel)


def _relative_cov(p: np.ndarray) -> np.ndarray:
    """Covariance of δθ_B − δθ_A from the full 12×12 covariance."""
    return p[3:6, 3:6] + p[0:3, 0:3] - p[0:3, 3:6] - p[3:6, 0:3]


# ----------------------------------------------------------------------------------------------------
# Fast implementation: the same arithmetic in numba.
# ----------------------------------------------------------------------------------------------------

@numba.njit(cache=True, fastmath=False)
def _nb_qmul(p, q):
    out = np.empty(4)
    out[0] = p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3]
    out[1] = p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2]
    out[2] = p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1]
    out[3] = p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0]
    return out


@numba.njit(cache=True)
def _nb_normalize(q):
    return q / np.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)


@numba.njit(cache=True)
def _nb_exp(v):
    angle = np.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    out = np.empty(4)
    out[0] = np.cos(0.5 * angle)
    if angle < 1e-8:
        k = 0.5 - angle * angle / 48.0
    else:
        k = np.sin(0.5 * angle) / angle
    out[1] = k * v[0]
    out[2] = k * v[1]
    out[3] = k * v[2]
    return out


@numba.njit(cache=True)
def _nb_log(q):
    q = _nb_normalize(q)
    if q[0] < 0:
        q = -q
    s = np.sqrt(q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    out = np.empty(3)
    if s < 1e-12:
        k = 2.0 / q[0]
    else:
        k = 2.0 * np.arctan2(s, q[0]) / s
    out[0] = k * q[1]
    out[1] = k * q[2]
    out[2] = k * q[3]
    return out


@numba.njit(cache=True)
def _nb_conj(q):
    out = np.empty(4)
    out[0] = q[0]
    out[1] = -q[1]
    out[2] = -q[2]
    out[3] = -q[3]
    return out


@numba.njit(cache=True)
def _nb_matrix(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    r = np.empty((3, 3))
    r[0, 0] = 1 - 2 * (y * y + z * z)
    r[0, 1] = 2 * (x * y - w * z)
    r[0, 2] = 2 * (x * z + w * y)
    r[1, 0] = 2 * (x * y + w * z)
    r[1, 1] = 1 - 2 * (x * x + z * z)
    r[1, 2] = 2 * (y * z - w * x)
    r[2, 0] = 2 * (x * z - w * y)
    r[2, 1] = 2 * (y * z + w * x)
    r[2, 2] = 1 - 2 * (x * x + y * y)
    return r


@numba.njit(cache=True)
def _nb_skew_into(h, row0, col0, v, sign):
    h[row0 + 0, col0 + 0] = 0.0
    h[row0 + 0, col0 + 1] = -sign * v[2]
    h[row0 + 0, col0 + 2] = sign * v[1]
    h[row0 + 1, col0 + 0] = sign * v[2]
    h[row0 + 1, col0 + 1] = 0.0
    h[row0 + 1, col0 + 2] = -sign * v[0]
    h[row0 + 2, col0 + 0] = -sign * v[1]
    h[row0 + 2, col0 + 1] = sign * v[0]
    h[row0 + 2, col0 + 2] = 0.0


@numba.njit(cache=True)
def _nb_predict_cov(p, ra, rb, dt, noise_a, noise_b, bias_walk):
    """F P Fᵀ + Q for F = I with −R dt in the (θ, b) blocks, without forming F (same value as the matrix
    product, fewer operations)."""
    return _nb_predict_cov_from_fp(_nb_f_times(p, ra, rb, dt), ra, rb, dt, noise_a, noise_b, bias_walk)


@numba.njit(cache=True)
def _nb_predict_cov_from_fp(m, ra, rb, dt, noise_a, noise_b, bias_walk):
    """(F P) Fᵀ + Q given ``m = F P`` (the backward pass needs F P itself too)."""
    out = m.copy()
    for i in range(N_STATE):
        for j in range(3):
            acc_a = 0.0
            acc_b = 0.0
            for inner in range(3):
                acc_a += m[i, 6 + inner] * ra[j, inner]
                acc_b += m[i, 9 + inner] * rb[j, inner]
            out[i, j] = m[i, j] - dt * acc_a
            out[i, 3 + j] = m[i, 3 + j] - dt * acc_b
    for i in range(3):
        out[i, i] += noise_a * noise_a * dt
        out[3 + i, 3 + i] += noise_b * noise_b * dt
    for i in range(6):
        out[6 + i, 6 + i] += bias_walk * bias_walk * dt
    return out


@numba.njit(cache=True)
def _nb_propagate(inc_a, inc_b, dt, q_a, q_b, b_a, b_b):
    return (_nb_normalize(_nb_qmul(_nb_qmul(q_a, inc_a), _nb_exp(-b_a * dt))),
            _nb_normalize(_nb_qmul(_nb_qmul(q_b, inc_b), _nb_exp(-b_b * dt))))


@numba.njit(cache=True)
def _nb_inv3(m):
    a, b, c = m[0, 0], m[0, 1], m[0, 2]
    d, e, f = m[1, 0], m[1, 1], m[1, 2]
    g, h, i = m[2, 0], m[2, 1], m[2, 2]
    co00, co01, co02 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co00 + b * co01 + c * co02
    out = np.empty((3, 3))
    out[0, 0] = co00 / det
    out[1, 0] = co01 / det
    out[2, 0] = co02 / det
    out[0, 1] = (c * h - b * i) / det
    out[1, 1] = (a * i - c * g) / det
    out[2, 1] = (b * g - a * h) / det
    out[0, 2] = (b * f - c * e) / det
    out[1, 2] = (c * d - a * f) / det
    out[2, 2] = (a * e - b * d) / det
    return out


@numba.njit(cache=True)
def _nb_symmetrize(p):
    n = p.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (p[i, j] + p[j, i])
            p[i, j] = v
            p[j, i] = v


@numba.njit(cache=True)
def _nb_f_times(p, ra, rb, dt):
    """F P for the structured F (rows 0–5 get −R dt times the bias rows)."""
    m = p.copy()
    for i in range(3):
        for j in range(N_STATE):
            acc_a = 0.0
            acc_b = 0.0
            for inner in range(3):
                acc_a += ra[i, inner] * p[6 + inner, j]
                acc_b += rb[i, inner] * p[9 + inner, j]
            m[i, j] = p[i, j] - dt * acc_a
            m[3 + i, j] = p[3 + i, j] - dt * acc_b
    return m


@numba.njit(cache=True)
def _nb_cholesky_solve(a, b):
    """Solve A X = B for symmetric positive-definite A (n×n) and B (n×m) by Cholesky."""
    n = a.shape[0]
    m = b.shape[1]
    low = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = a[i, j]
            for inner in range(j):
                acc -= low[i, inner] * low[j, inner]
            if i == j:
                low[i, i] = np.sqrt(acc)
            else:
                low[i, j] = acc / low[j, j]
    x = b.copy()
    for c in range(m):
        for i in range(n):
            acc = x[i, c]
            for inner in range(i):
                acc -= low[i, inner] * x[inner, c]
            x[i, c] = acc / low[i, i]
        for i in range(n - 1, -1, -1):
            acc = x[i, c]
            for inner in range(i + 1, n):
                acc -= low[inner, i] * x[inner, c]
            x[i, c] = acc / low[i, i]
    return x


@numba.njit(cache=True)
def _nb_update(p, h, y, sigma, state):
    """One 3-D measurement update; injects the correction into ``state`` (q_a, q_b, b_a, b_b packed).

    H only touches the orientation errors (columns 0–5), which the loops exploit.
    """
    ph_t = np.zeros((N_STATE, 3))
    for i in range(N_STATE):
        for r in range(3):
            acc = 0.0
            for inner in range(6):
                acc += p[i, inner] * h[r, inner]
            ph_t[i, r] = acc
    s = np.zeros((3, 3))
    for r in range(3):
        for c in range(3):
            acc = 0.0
            for inner in range(6):
                acc += h[r, inner] * ph_t[inner, c]
            s[r, c] = acc
        s[r, r] += sigma * sigma
    s_inv = _nb_inv3(s)
    k = np.zeros((N_STATE, 3))
    for i in range(N_STATE):
        for r in range(3):
            acc = 0.0
            for c in range(3):
                acc += ph_t[i, c] * s_inv[c, r]
            k[i, r] = acc
    dx = np.zeros(N_STATE)
    for i in range(N_STATE):
        dx[i] = k[i, 0] * y[0] + k[i, 1] * y[1] + k[i, 2] * y[2]
    # P − K S Kᵀ = P − K (P Hᵀ)ᵀ
    p_new = p.copy()
    for i in range(N_STATE):
        for j in range(N_STATE):
            acc = 0.0
            for r in range(3):
                acc += k[i, r] * ph_t[j, r]
            p_new[i, j] -= acc
    _nb_symmetrize(p_new)
    q_a = _nb_normalize(_nb_qmul(_nb_exp(dx[0:3]), state[0:4]))
    q_b = _nb_normalize(_nb_qmul(_nb_exp(dx[3:6]), state[4:8]))
    state[0:4] = q_a
    state[4:8] = q_b
    state[8:14] += dx[6:12]
    return p_new


@numba.njit(cache=True)
def _nb_rotate(q, v):
    return _nb_matrix(q) @ v


@numba.njit(cache=True)
def _nb_measure(k, p, state, grav_a, grav_b, jca_a, jca_b, axis_a, axis_b, s_ga, s_gb, s_jca, s_axis):
    e_up = np.array([0.0, 0.0, 1.0])
    h = np.zeros((3, N_STATE))
    if np.isfinite(s_ga[k]):
        v = _nb_rotate(state[0:4], grav_a[k])
        h[:, :] = 0.0
        _nb_skew_into(h, 0, 0, v, -1.0)
        p = _nb_update(p, h, e_up - v, s_ga[k], state)
    if np.isfinite(s_gb[k]):
        v = _nb_rotate(state[4:8], grav_b[k])
        h[:, :] = 0.0
        _nb_skew_into(h, 0, 3, v, -1.0)
        p = _nb_update(p, h, e_up - v, s_gb[k], state)
    if np.isfinite(s_jca[k]):
        va = _nb_rotate(state[0:4], jca_a[k])
        vb = _nb_rotate(state[4:8], jca_b[k])
        h[:, :] = 0.0
        _nb_skew_into(h, 0, 0, va, -1.0)
        _nb_skew_into(h, 0, 3, vb, 1.0)
        p = _nb_update(p, h, vb - va, s_jca[k], state)
    if np.isfinite(s_axis[k]):
        va = _nb_rotate(state[0:4], axis_a)
        vb = _nb_rotate(state[4:8], axis_b)
        h[:, :] = 0.0
        _nb_skew_into(h, 0, 0, va, -1.0)
        _nb_skew_into(h, 0, 3, vb, 1.0)
        p = _nb_update(p, h, vb - va, s_axis[k], state)
    return p


# Memory: the backward pass needs the filtered covariance P_{k|k} (12×12, 1152 B) of every node; kept for
# all nodes that is 415 MB for a 2 h recording at 40 Hz nodes, most of the analysis' peak (issue 15.6).  The
# kernel therefore keeps only a checkpoint (state and P) every SEGMENT_NODES nodes and, going backwards,
# re-runs the forward filter over one segment at a time from its checkpoint.  The re-run executes exactly the
# same arithmetic on the same inputs, so the result is bit-identical to storing every P (one extra forward
# pass, about a third of the smoother's time); memory per node is the 14-float state and the 3×3 relative
# covariance.  A recording of at most STORE_ALL_NODES nodes (27 min at 40 Hz nodes: 75 MB of P) is one
# segment whose P are kept from the only forward pass, so short recordings pay no time for this.
SEGMENT_NODES = 2048
STORE_ALL_NODES = 1 << 16


@numba.njit(cache=True)
def _nb_filter_step(k, state, p, dt, inc_a, inc_b, grav_a, grav_b, jca_a, jca_b, axis_a, axis_b, s_ga, s_gb,
                    s_jca, s_axis, noise_a, noise_b, bias_walk):
    """One forward EKF step at node k: predict from k−1 (k > 0), then the updates at k.  ``state`` is
    updated in place; returns P_{k|k}."""
    if k > 0:
        ra = _nb_matrix(state[0:4])
        rb = _nb_matrix(state[4:8])
        q_a, q_b = _nb_propagate(inc_a[k], inc_b[k], dt, state[0:4], state[4:8], state[8:11], state[11:14])
        state[0:4] = q_a
        state[4:8] = q_b
        p = _nb_predict_cov(p, ra, rb, dt, noise_a[k], noise_b[k], bias_walk)
    return _nb_measure(k, p, state, grav_a, grav_b, jca_a, jca_b, axis_a, axis_b, s_ga, s_gb, s_jca, s_axis)


@numba.njit(cache=True)
def _nb_rts_step(k, st, pk, ps, smoothed, dt, inc_a, inc_b, noise_a, noise_b, bias_walk, diff):
    """One backward RTS step at node k from its filtered state ``st`` and P_{k|k} ``pk`` and the smoothed
    node k+1 (``smoothed[k + 1]``, ``ps`` = P^s_{k+1}): writes ``smoothed[k]``, returns P^s_k.  ``diff`` is
    scratch (12,)."""
    qp_a, qp_b = _nb_propagate(inc_a[k + 1], inc_b[k + 1], dt, st[0:4], st[4:8], st[8:11], st[11:14])
    ra = _nb_matrix(st[0:4])
    rb = _nb_matrix(st[4:8])
    fp = _nb_f_times(pk, ra, rb, dt)
    p_pred = _nb_predict_cov_from_fp(fp, ra, rb, dt, noise_a[k + 1], noise_b[k + 1], bias_walk)
    c = _nb_cholesky_solve(p_pred, fp).T  # P_{k|k} Fᵀ P_{k+1|k}⁻¹ (P_pred symmetric)
    diff[0:3] = _nb_log(_nb_qmul(smoothed[k + 1, 0:4], _nb_conj(qp_a)))
    diff[3:6] = _nb_log(_nb_qmul(smoothed[k + 1, 4:8], _nb_conj(qp_b)))
    diff[6:12] = smoothed[k + 1, 8:14] - st[8:14]
    dx = np.zeros(N_STATE)
    for i in range(N_STATE):
        acc = 0.0
        for jj in range(N_STATE):
            acc += c[i, jj] * diff[jj]
        dx[i] = acc
    smoothed[k, 0:4] = _nb_normalize(_nb_qmul(_nb_exp(dx[0:3]), st[0:4]))
    smoothed[k, 4:8] = _nb_normalize(_nb_qmul(_nb_exp(dx[3:6]), st[4:8]))
    smoothed[k, 8:14] = st[8:14] + dx[6:12]
    # P^s_k = P_{k|k} + C (P^s_{k+1} − P_{k+1|k}) Cᵀ
    d = ps - p_pred
    cd = np.zeros((N_STATE, N_STATE))
    for i in range(N_STATE):
        for jj in range(N_STATE):
            acc = 0.0
            for inner in range(N_STATE):
                acc += c[i, inner] * d[inner, jj]
            cd[i, jj] = acc
    out = pk.copy()
    for i in range(N_STATE):
        for jj in range(i, N_STATE):
            acc = 0.0
            for inner in range(N_STATE):
                acc += cd[i, inner] * c[jj, inner]
            out[i, jj] += acc
            if jj != i:
                out[jj, i] = out[i, jj]
    return out


@numba.njit(cache=True)
def _nb_smooth(dt, inc_a, inc_b, grav_a, grav_b, jca_a, jca_b, axis_a, axis_b, s_ga, s_gb, s_jca, s_axis,
               noise_a, noise_b, bias_walk, q0_a, q0_b, b0_a, b0_b, p0, seg):
    n = inc_a.shape[0]
    seg = max(1, min(seg, n))
    n_seg = (n + seg - 1) // seg
    # checkpoint j: the filtered state and P at node j·seg − 1 (j = 0: the prior), from which the filter
    # resumes at node j·seg
    ck_state = np.empty((n_seg, 14))
    ck_p = np.empty((n_seg, N_STATE, N_STATE))
    smoothed = np.empty((n, 14))  # the filtered states first (q_a, q_b, b_a, b_b after the updates at k)
    seg_states = np.empty((seg, 14))
    pf = np.empty((seg, N_STATE, N_STATE))     # P_{k|k} of the segment being smoothed
    state = np.empty(14)
    state[0:4] = _nb_normalize(q0_a)
    state[4:8] = _nb_normalize(q0_b)
    state[8:11] = b0_a
    state[11:14] = b0_b
    p = p0.copy()
    for k in range(n):
        if k % seg == 0:
            ck_state[k // seg] = state
            ck_p[k // seg] = p
        p = _nb_filter_step(k, state, p, dt, inc_a, inc_b, grav_a, grav_b, jca_a, jca_b, axis_a, axis_b,
                            s_ga, s_gb, s_jca, s_axis, noise_a, noise_b, bias_walk)
        smoothed[k] = state
        if n_seg == 1:                         # one segment: keep its P now, no second forward pass
            seg_states[k] = state
            pf[k] = p

    cov_rel = np.empty((n, 3, 3))
    ps = p.copy()                              # P^s_{n−1} = P_{n−1|n−1}
    cov_rel[n - 1] = ps[3:6, 3:6] + ps[0:3, 0:3] - ps[0:3, 3:6] - ps[3:6, 0:3]
    diff = np.empty(N_STATE)
    for j in range(n_seg - 1, -1, -1):
        k0 = j * seg
        k1 = min(n, k0 + seg)
        if n_seg > 1:
            state[:] = ck_state[j]
            p = ck_p[j].copy()
            for k in range(k0, k1):            # the forward filter again, from the checkpoint
                p = _nb_filter_step(k, state, p, dt, inc_a, inc_b, grav_a, grav_b, jca_a, jca_b, axis_a, axis_b,
                                    s_ga, s_gb, s_jca, s_axis, noise_a, noise_b, bias_walk)
                seg_states[k - k0] = state
                pf[k - k0] = p
        for k in range(min(k1, n - 1) - 1, k0 - 1, -1):
            ps = _nb_rts_step(k, seg_states[k - k0], pf[k - k0], ps, smoothed, dt, inc_a, inc_b, noise_a, noise_b,
                              bias_walk, diff)
            cov_rel[k] = ps[3:6, 3:6] + ps[0:3, 0:3] - ps[0:3, 3:6] - ps[3:6, 0:3]
    return smoothed, cov_rel


def smooth(inp: SmootherInputs, segment_nodes: int | None = None) -> SmootherResult:
    """Forward EKF + backward RTS (numba kernel).  See the module docstring for the model.  ``segment_nodes``:
    nodes between the filter's checkpoints (memory only: any value ≥ 1 gives the same result); default: all
    nodes up to :data:`STORE_ALL_NODES`, else :data:`SEGMENT_NODES`."""
    n = inp.increment_thigh.shape[0]
    if segment_nodes is None:
        segment_nodes = n if n <= STORE_ALL_NODES else SEGMENT_NODES
    if segment_nodes < 1:
        raise ValueError(f"segment_nodes must be at least 1, got {segment_nodes}")
    c = np.ascontiguousarray
    f64 = lambda a: c(np.asarray(a, dtype=np.float64))  # noqa: E731
    smoothed, cov_rel = _nb_smooth(
        float(inp.dt), f64(inp.increment_thigh), f64(inp.increment_shank), f64(inp.grav_thigh), f64(inp.grav_shank),
        f64(inp.jca_thigh), f64(inp.jca_shank), f64(inp.axis_thigh), f64(inp.axis_shank),
        f64(inp.sigma_grav_thigh), f64(inp.sigma_grav_shank), f64(inp.sigma_jca), f64(inp.sigma_axis),
        f64(inp.angle_noise_thigh), f64(inp.angle_noise_shank), float(inp.bias_walk), f64(inp.q0_thigh),
        f64(inp.q0_shank),
        f64(inp.b0_thigh), f64(inp.b0_shank), f64(inp.p0), int(segment_nodes))
    return SmootherResult(smoothed[:, 0:4], smoothed[:, 4:8], smoothed[:, 8:11], smoothed[:, 11:14], cov_rel)


def preintegrate(gyr: np.ndarray, sample_dt: float, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Gyro rotation between nodes every ``step`` samples.

    gyr : (N, 3) rad/s (bias included).  Returns ``nodes`` (K,) sample indices ``0, step, 2·step, …`` and
    ``increments`` (K, 4): rotation from node k−1 to node k, the product of the per-sample midpoint
    rotations ``exp((ω_i + ω_{i+1})/2 · δt)`` (row 0 = identity).  With step = 1 this is exactly the
    full-rate midpoint integration.
    """
    nodes = np.arange(0, gyr.shape[0], step)
    per_sample = qt.from_rotvec(0.5 * (gyr[1:] + gyr[:-1]) * sample_dt)  # (N-1, 4): sample i → i+1
    increments = np.tile(qt.IDENTITY, (nodes.size, 1))
    starts = nodes[:-1]
    acc = np.tile(qt.IDENTITY, (starts.size, 1))
    for j in range(step):
        acc = qt.multiply(acc, per_sample[starts + j])
    increments[1:] = acc
    return nodes, increments


# Memory: the interpolation below makes about twenty (N, 4) temporaries; over a whole 2 h recording at 100 Hz
# they peaked at +456 MB (issue 15.6).  It therefore runs over blocks of FULL_RATE_BLOCK samples, each
# starting at a node, into preallocated outputs.  Every operation is per sample (quaternion products, rotation
# vectors, interpolation), so the result does not depend on the block length (tested).
FULL_RATE_BLOCK = 1 << 16


def to_full_rate(result: SmootherResult, nodes: np.ndarray, gyr_thigh: np.ndarray, gyr_shank: np.ndarray,
                 sample_dt: float, n_samples: int, block_samples: int = FULL_RATE_BLOCK) -> SmootherResult:
    """Orientations, biases and covariance at every sample from a node-rate smoother result.

    Between two nodes the gyros are integrated forward from the earlier node; the small mismatch with
    the later node's smoothed orientation is spread linearly over the interval (both ends are exact
    at the nodes).  Biases and covariance are interpolated linearly.  ``nodes`` must be
    ``0, step, 2·step, …`` (as :func:`preintegrate` makes them); ``block_samples``: memory only.
    """
    step = int(nodes[1] - nodes[0]) if nodes.size > 1 else 1
    if step == 1 and nodes.size == n_samples:
        return result
    if block_samples < 1:
        raise ValueError(f"block_samples must be at least 1, got {block_samples}")
    out = SmootherResult(np.empty((n_samples, 4)), np.empty((n_samples, 4)), np.empty((n_samples, 3)),
                         np.empty((n_samples, 3)), np.empty((n_samples, 3, 3)))
    block = max(1, block_samples // step) * step          # whole node intervals per block
    for a in range(0, n_samples, block):
        _full_rate_block(result, nodes, step, gyr_thigh, gyr_shank, sample_dt, n_samples, a,
                         min(n_samples, a + block), out)
    return out


def _full_rate_block(result: SmootherResult, nodes: np.ndarray, step: int, gyr_thigh: np.ndarray,
                     gyr_shank: np.ndarray, sample_dt: float, n_samples: int, a: int, b: int,
                     out: SmootherResult) -> None:
    """:func:`to_full_rate` for the samples ``a:b`` (``a`` a node), written into ``out``."""
    idx = np.arange(a, b)
    k = np.minimum(idx // step, nodes.size - 1)  # node at or before each sample
    j = idx - nodes[k]
    has_next = k + 1 < nodes.size
    frac = np.where(has_next, j / step, 0.0)
    k_next = np.minimum(k + 1, nodes.size - 1)
    # the per-sample rotations i → i+1 this block uses: i from nodes[k[0]] = a to nodes[k[-1]] + step − 1
    lo, hi = a, min(n_samples - 1, int(nodes[k[-1]]) + step)
    for q_out, bias_out, q_nodes, bias_nodes, gyr in (
            (out.q_world_thigh, out.bias_thigh, result.q_world_thigh, result.bias_thigh, gyr_thigh),
            (out.q_world_shank, out.bias_shank, result.q_world_shank, result.bias_shank, gyr_shank)):
        per_sample = qt.from_rotvec(0.5 * (gyr[lo + 1:hi + 1] + gyr[lo:hi]) * sample_dt)   # row r: lo + r
        # forward integration within each interval, bias of the earlier node removed
        q_fwd = q_nodes[k].copy()
        partial = np.tile(qt.IDENTITY, (idx.size, 1))
        for jj in range(1, step + 1):
            sel = j >= jj
            partial[sel] = qt.multiply(partial[sel], per_sample[idx[sel] - j[sel] + jj - 1 - lo])
        q_fwd = qt.multiply(qt.multiply(q_fwd, partial), qt.from_rotvec(-bias_nodes[k] * (j * sample_dt)[:, None]))
        del partial
        # mismatch at the next node, from a full-interval forward integration
        full = np.tile(qt.IDENTITY, (idx.size, 1))
        for jj in range(step):
            sel = has_next
            src = np.minimum(nodes[k] + jj, n_samples - 2) - lo
            full[sel] = qt.multiply(full[sel], per_sample[src[sel]])
        end_fwd = qt.multiply(qt.multiply(q_nodes[k], full), qt.from_rotvec(-bias_nodes[k] * step * sample_dt))
        mismatch = qt.to_rotvec(qt.multiply(q_nodes[k_next], qt.conjugate(end_fwd)))
        q_out[a:b] = qt.normalize(qt.multiply(qt.from_rotvec(frac[:, None] * mismatch), q_fwd))
        bias_out[a:b] = bias_nodes[k] + frac[:, None] * (bias_nodes[k_next] - bias_nodes[k])
    cov = result.cov_relative
    out.cov_relative[a:b] = cov[k] + frac[:, None, None] * (cov[k_next] - cov[k])
