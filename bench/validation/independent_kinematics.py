"""Numerics of the independent simulation family (``independent_sim.py``): spline trajectories and a
rigid-body kinematic chain with exact derivatives.

Nothing here comes from ``estimator/``; the approach differs on purpose from ``estimator/simulate.py``
(analytic C³ keyframes differentiated by 5-point stencils on a 10× grid):

* every generalised coordinate (a joint angle, a pelvis coordinate, a soft-tissue displacement) is a
  **quintic B-spline** (C⁴) through samples of its defining function on a fine knot grid
  (:class:`Trajectory`).  The spline *is* the truth: its value, first and second derivatives are exact
  (``scipy.interpolate.BSpline.derivative``), so no differentiation error enters the signals;
* orientations, angular velocities and angular accelerations follow from a chain of elementary rotations by
  the recursion ``ω ← ω + u·θ̇``, ``α ← α + u·θ̈ + ω×u·θ̇`` (u = the rotation axis in the world);
  positions, velocities and accelerations from ``a ← a + α×d + ω×(ω×d) + 2ω×(R·ṙ) + R·r̈`` for each
  translation ``d = R·r(t)`` (:func:`run_chain`).  These are the rigid-body transport formulas, exact to
  rounding; the self-check in ``independent_sim.py`` confirms them against numerical differentiation and
  integration.

Units: SI (s, m, rad, m/s², rad/s, rad/s²).  Rotation matrices ``R`` map the frame's coordinates to world
coordinates; quaternions are scalar-first ``[w, x, y, z]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline

# ---------------------------------------------------------------------------------------------------------
# smooth primitives


def smooth_transition(x: np.ndarray) -> np.ndarray:
    """C∞ transition from 0 (x ≤ 0) to 1 (x ≥ 1): ``f(x) / (f(x) + f(1 − x))`` with ``f(x) = exp(−1/x)``.

    All derivatives vanish at both ends, so motion built from it starts and stops without a jerk of any
    order (unlike a polynomial smoothstep, which is only C^k).  Shape (...) → (...), dimensionless.
    """
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    with np.errstate(divide="ignore", over="ignore"):
        a = np.where(x > 0, np.exp(-1.0 / np.where(x > 0, x, 1.0)), 0.0)
        b = np.where(x < 1, np.exp(-1.0 / np.where(x < 1, 1.0 - x, 1.0)), 0.0)
    return a / (a + b)


def smooth_bump(t: np.ndarray, start: float, rise: float, end: float, fall: float) -> np.ndarray:
    """0 before ``start``, rises to 1 over ``rise`` s, stays 1, falls to 0 over ``fall`` s ending at ``end``."""
    t = np.asarray(t, dtype=float)
    return smooth_transition((t - start) / rise) * (1.0 - smooth_transition((t - (end - fall)) / fall))


# ---------------------------------------------------------------------------------------------------------
# trajectories


class Trajectory:
    """A scalar trajectory q(t) as a B-spline (quintic unless given); evaluated with exact derivatives.

    Build with :meth:`through` (interpolating samples on a knot grid) or from a ready ``BSpline``.
    ``eval(t)`` → (q, q̇, q̈), each shaped like ``t``; units are those of the samples (per s, per s²).
    """

    def __init__(self, spline: BSpline):
        self.spline = spline
        self._d1 = spline.derivative(1)
        self._d2 = spline.derivative(2)

    @classmethod
    def through(cls, t_grid: np.ndarray, values: np.ndarray) -> Trajectory:
        """Quintic interpolating spline through ``values`` (N,) at ``t_grid`` (N,) s (not-a-knot ends)."""
        return cls(make_interp_spline(np.asarray(t_grid, float), np.asarray(values, float), k=5))

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        return self.spline(t), self._d1(t), self._d2(t)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        return self.spline(np.asarray(t, dtype=float))


class Constant:
    """A constant "trajectory" (same interface as :class:`Trajectory`)."""

    def __init__(self, value: float):
        self.value = float(value)

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        return np.full(t.shape, self.value), np.zeros(t.shape), np.zeros(t.shape)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        return np.full(np.shape(t), self.value)


def as_trajectory(x) -> Trajectory | Constant:
    return x if hasattr(x, "eval") else Constant(float(x))


# ---------------------------------------------------------------------------------------------------------
# the kinematic chain


@dataclass(frozen=True)
class Rot:
    """Rotate the current frame about its own axis ``axis`` (0 = x, 1 = y, 2 = z) by ``sign · angle(t)`` rad."""

    axis: int
    angle: object
    sign: float = 1.0


@dataclass(frozen=True)
class Fix:
    """A constant rotation: new frame = current frame · ``matrix`` (3, 3)."""

    matrix: np.ndarray


@dataclass(frozen=True)
class Move:
    """Translate the origin by ``r(t)`` m, given in the current frame's coordinates (3 trajectories/floats)."""

    r: tuple


@dataclass(frozen=True)
class Tap:
    """Record the current frame's state under ``name``."""

    name: str


@dataclass
class FrameState:
    """Kinematic state of a frame at N instants, all in world coordinates.

    R : (N, 3, 3) frame → world; omega : (N, 3) rad/s; alpha : (N, 3) rad/s²; p, v, a : (N, 3) m, m/s, m/s².
    """

    R: np.ndarray
    omega: np.ndarray
    alpha: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray

    @classmethod
    def world(cls, n: int) -> FrameState:
        z = np.zeros((n, 3))
        return cls(np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), z, z.copy(), z.copy(), z.copy(), z.copy())

    def copy(self) -> FrameState:
        return FrameState(self.R.copy(), self.omega.copy(), self.alpha.copy(), self.p.copy(), self.v.copy(),
                          self.a.copy())

    def body_rate(self) -> np.ndarray:
        """(N, 3) angular velocity in the frame's own coordinates, rad/s (what a gyroscope measures)."""
        return np.einsum("nji,nj->ni", self.R, self.omega)

    def to_frame(self, vec_world: np.ndarray) -> np.ndarray:
        """(N, 3) world vectors → (N, 3) in this frame's coordinates."""
        return np.einsum("nji,nj->ni", self.R, vec_world)


def elementary(axis: int, angle: np.ndarray) -> np.ndarray:
    """(N,) rad → (N, 3, 3) right-handed rotation matrices about coordinate axis ``axis``."""
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m[..., axis, axis] = 1.0
    m[..., i, i] = c
    m[..., j, j] = c
    m[..., i, j] = -s
    m[..., j, i] = s
    return m


def run_chain(ops: list, t: np.ndarray, start: FrameState | None = None) -> tuple[FrameState, dict]:
    """Propagate a frame through ``ops`` at times ``t`` (N,) s.

    Returns the final state and ``{name: FrameState}`` for every :class:`Tap`.  Exact rigid-body transport:
    for a rotation about the current axis u (world) by θ(t): ω += u θ̇, α += u θ̈ + (ω × u) θ̇ with the ω of
    the frame before the rotation (u̇ = ω × u); for a translation by d = R r(t): p += d,
    v += ω×d + R ṙ, a += α×d + ω×(ω×d) + 2 ω×(R ṙ) + R r̈.
    """
    t = np.asarray(t, dtype=float)
    state = FrameState.world(t.size) if start is None else start.copy()
    taps: dict[str, FrameState] = {}
    for op in ops:
        if isinstance(op, Rot):
            q, qd, qdd = as_trajectory(op.angle).eval(t)
            q, qd, qdd = op.sign * q, op.sign * qd, op.sign * qdd
            u = state.R[:, :, op.axis].copy()
            state.alpha = state.alpha + u * qdd[:, None] + np.cross(state.omega, u) * qd[:, None]
            state.omega = state.omega + u * qd[:, None]
            state.R = state.R @ elementary(op.axis, q)
        elif isinstance(op, Fix):
            state.R = state.R @ np.asarray(op.matrix, dtype=float)
        elif isinstance(op, Move):
            comps = [as_trajectory(c).eval(t) for c in op.r]
            r = np.stack([c[0] for c in comps], axis=-1)
            rd = np.stack([c[1] for c in comps], axis=-1)
            rdd = np.stack([c[2] for c in comps], axis=-1)
            d = np.einsum("nij,nj->ni", state.R, r)
            dd = np.einsum("nij,nj->ni", state.R, rd)
            ddd = np.einsum("nij,nj->ni", state.R, rdd)
            w, al = state.omega, state.alpha
            state.a = state.a + np.cross(al, d) + np.cross(w, np.cross(w, d)) + 2.0 * np.cross(w, dd) + ddd
            state.v = state.v + np.cross(w, d) + dd
            state.p = state.p + d
        elif isinstance(op, Tap):
            taps[op.name] = state.copy()
        else:
            raise TypeError(f"unknown chain operation {op!r}")
    return state, taps


def chain_positions(ops: list, t: np.ndarray, start: tuple | None = None) -> tuple[tuple, dict]:
    """Orientations and positions only, by plain forward kinematics (no derivatives).

    Used by the self-check as an independent reference: it shares nothing with :func:`run_chain`'s
    derivative recursion, only the trajectories' values.  ``start`` = (R (N, 3, 3), p (N, 3)) or None for
    the world frame.  Returns ((R, p) of the final frame, {tap: (R, p)}).
    """
    t = np.asarray(t, dtype=float)
    if start is None:
        R, p = np.broadcast_to(np.eye(3), (t.size, 3, 3)).copy(), np.zeros((t.size, 3))
    else:
        R, p = start[0].copy(), start[1].copy()
    taps = {}
    for op in ops:
        if isinstance(op, Rot):
            R = R @ elementary(op.axis, op.sign * as_trajectory(op.angle)(t))
        elif isinstance(op, Fix):
            R = R @ np.asarray(op.matrix, dtype=float)
        elif isinstance(op, Move):
            r = np.stack([as_trajectory(c)(t) for c in op.r], axis=-1)
            p = p + np.einsum("nij,nj->ni", R, r)
        elif isinstance(op, Tap):
            taps[op.name] = (R.copy(), p.copy())
    return (R, p), taps


# ---------------------------------------------------------------------------------------------------------
# small quaternion helpers (scalar-first), for the outputs and the self-check


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices → (..., 4) unit quaternions [w, x, y, z] with w ≥ 0."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=float)
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    q = q * np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(R.shape[:-2] + (4,))


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) scalar-first quaternions."""
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw], axis=-1)


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors [rad] → (..., 4) quaternions."""
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x → 1/2 for small x (series), avoids 0/0
    k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48.0)
    return np.concatenate([np.cos(half), k * rotvec], axis=-1)


def rotation_angle_between(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """(N, 3, 3) × (N, 3, 3) → (N,) angle of R1ᵀR2, rad (robust near 0 via the skew part)."""
    D = np.einsum("nji,njk->nik", R1, R2)
    skew = 0.5 * np.stack([D[:, 2, 1] - D[:, 1, 2], D[:, 0, 2] - D[:, 2, 0], D[:, 1, 0] - D[:, 0, 1]], axis=-1)
    cos = 0.5 * (np.trace(D, axis1=1, axis2=2) - 1.0)
    return np.arctan2(np.linalg.norm(skew, axis=-1), cos)
