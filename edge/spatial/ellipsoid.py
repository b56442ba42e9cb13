"""Minimum-volume enclosing ellipsoid (MVEE) of a point set.

Result convention: the ellipsoid ``{x : (x − c)ᵀ S⁻¹ (x − c) ≤ 1}``, returned as
centre ``c`` and shape matrix ``S`` (semi-axes² are the eigenvalues of S).

The paper's objective reads ``argmin tr(Σ)`` while its text says
"minimal-volume"; we minimise volume (``log det S``). Volume is affine
invariant, has a fast first-order dual (Khachiyan), and is what "enclosing
envelope" means for collision checks. A minimum-trace ellipsoid is a
semidefinite programme with no comparably cheap algorithm, so it is not offered.

Written by hand rather than taken from a library: scipy and Open3D have no
MVEE, and a general SDP solver is ~1000× slower than this. The solver is
Khachiyan's algorithm with Todd–Yıldırım away steps, compiled with numba
(:mod:`~progvlm.edge.spatial.jit`), with rank-one (Sherman–Morrison) updates and
Harman–Pronzato elimination of points that cannot support the optimum. It runs on
all the points: the MVEE of a set is that of its convex hull, but a qhull call
(~1 µs a point) costs more than the compiled solver spends on the interior points
it drops within a few steps.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.jit import njit

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


class Ellipsoid(NamedTuple):
    center: FloatArray
    """(3,)"""
    shape: FloatArray
    """(3, 3) S with the ellipsoid {x : (x − c)ᵀ S⁻¹ (x − c) ≤ 1}."""
    iterations: int
    gap: float
    """Final duality gap ε: S is a (1 + ε)^{d/2} volume approximation before the containment rescale."""


def khachiyan(points: FloatArray, tol: float = 1e-3, max_iter: int = 5000) -> Ellipsoid:
    """MVEE of ``points`` (n, 3) by Khachiyan / Todd–Yıldırım with away steps.

    Stops when the duality gap ``max(ε+, ε−) ≤ tol``; the returned ellipsoid is then
    scaled to contain every point exactly.
    """
    P = np.ascontiguousarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"need (n, 3) points, got shape {P.shape}")
    if len(P) < 4:
        raise ValueError(f"need at least 4 points for a 3-D ellipsoid, got {len(P)}")
    center, S, it, gap = _khachiyan_kernel(P, float(tol), int(max_iter))
    return Ellipsoid(center=center, shape=S, iterations=int(it), gap=float(gap))


@njit
def _khachiyan_kernel(P: FloatArray, tol: float, max_iter: int) -> tuple[FloatArray, FloatArray, int, float]:
    """The solver's loop, compiled (:mod:`~progvlm.edge.spatial.jit`): centre, S, iterations, gap.

    Lifted points ``q_i = [p_i; 1]``; weights ``u`` start on the Kumar–Yıldırım extremes. Each step
    moves weight onto the most outlying point ``argmax M`` (towards) or off the least outlying
    support point (away), ``M_i = q_iᵀ X⁻¹ q_i`` with ``X = Σ u_i q_i q_iᵀ``. X⁻¹ and M follow by a
    Sherman–Morrison rank-one update, in one pass over the points that also finds the next step's
    two candidates; they are re-anchored from u every 64 steps against round-off. ``u = a v``: the
    scale a step puts on every weight goes into the scalar ``a``.
    """
    n = P.shape[0]
    m = 4.0
    Q = np.ones((n, 4))
    Q[:, :3] = P
    v = _kumar_yildirim_weights(P, Q)
    a = 1.0
    Xi = _moment_inverse(Q, v)
    N = _lifted_norms(Q, Xi)
    j_plus, j_minus = _candidates(N, v, np.arange(n))
    w = np.empty(4)
    active = np.arange(n)  # the points not yet ruled out of the optimum's support
    n_active = n
    it = 0
    gap = np.inf
    for it in range(1, max_iter + 1):  # noqa: B007 - it is reported
        eps_plus = N[j_plus] / m - 1.0
        eps_minus = 1.0 - N[j_minus] / m
        gap = max(eps_plus, eps_minus)
        if gap <= tol:
            break
        if eps_plus >= eps_minus:  # towards: u ← (1 − β) u + β e_j
            j = j_plus
            Mj = N[j]
            beta = (Mj - m) / (m * (Mj - 1.0))
            a *= 1.0 - beta
            v[j] += beta / a
            scale, kappa = 1.0 / (1.0 - beta), beta / (1.0 - beta)
        else:  # away: u ← (1 + β) u − β e_j
            j = j_minus
            Mj = N[j]
            uj = a * v[j]
            beta = min((m - Mj) / (m * (Mj - 1.0)), uj / (1.0 - uj))
            a *= 1.0 + beta
            v[j] -= beta / a
            if a * v[j] < 1e-14:
                v[j] = 0.0
            scale, kappa = 1.0 / (1.0 + beta), -beta / (1.0 + beta)
        # X' = (X + κ q_j q_jᵀ) / scale: X'⁻¹ = scale (X⁻¹ − f w wᵀ), w = X⁻¹ q_j, f = κ / (1 + κ M_j),
        # and M'_i = scale (M_i − f (q_i · w)²).
        f = kappa / (1.0 + kappa * Mj)
        for r in range(4):
            w[r] = Xi[r, 0] * Q[j, 0] + Xi[r, 1] * Q[j, 1] + Xi[r, 2] * Q[j, 2] + Xi[r, 3]
        for r in range(4):
            for c in range(4):
                Xi[r, c] = scale * (Xi[r, c] - f * w[r] * w[c])
        if it % 64 == 0:
            v *= a
            a = 1.0
            Xi = _moment_inverse(Q, v)
            N = _lifted_norms(Q, Xi)
            j_plus, j_minus = _candidates(N, v, active[:n_active])
            continue
        # Harman & Pronzato (2007): under any weights, a point with M_i below this bound (ε = ε+) is
        # not in the support of the optimum, so it can be dropped for good. Only points without
        # weight are dropped; the final containment scale still checks every point.
        bound = m * (1.0 + 0.5 * eps_plus - 0.5 * math.sqrt(eps_plus * (4.0 + eps_plus - 4.0 / m)))
        w0, w1, w2, w3 = w[0], w[1], w[2], w[3]
        j_plus, j_minus = -1, -1
        best, least = -np.inf, np.inf
        kept = 0
        for k in range(n_active):
            i = active[k]
            s = Q[i, 0] * w0 + Q[i, 1] * w1 + Q[i, 2] * w2 + w3
            Ni = scale * (N[i] - f * s * s)
            N[i] = Ni
            if v[i] > 0.0:
                if Ni < least:
                    least, j_minus = Ni, i
            elif Ni < bound:
                continue
            if Ni > best:
                best, j_plus = Ni, i
            active[kept] = i
            kept += 1
        n_active = kept
    u = a * v
    center = u @ P
    S = 3.0 * ((P * u.reshape(-1, 1)).T @ P - np.outer(center, center))
    S = 0.5 * (S + S.T)
    Si = np.linalg.inv(S)
    worst = 1.0
    for i in range(n):
        x, y, z = P[i, 0] - center[0], P[i, 1] - center[1], P[i, 2] - center[2]
        s = (x * (Si[0, 0] * x + Si[0, 1] * y + Si[0, 2] * z) + y * (Si[1, 0] * x + Si[1, 1] * y + Si[1, 2] * z)
             + z * (Si[2, 0] * x + Si[2, 1] * y + Si[2, 2] * z))
        worst = max(worst, s)
    return center, S * worst, it, gap


@njit
def _candidates(N: FloatArray, v: FloatArray, among: IntArray) -> tuple[int, int]:
    """``argmax M`` and ``argmin M`` over the support (``v > 0``), both among the indices ``among``."""
    j_plus, j_minus = among[0], -1
    for i in among:
        if N[i] > N[j_plus]:
            j_plus = i
        if v[i] > 0.0 and (j_minus < 0 or N[i] < N[j_minus]):
            j_minus = i
    return j_plus, j_minus


@njit
def _moment_inverse(Q: FloatArray, v: FloatArray) -> FloatArray:
    """``X⁻¹`` with ``X = Σ v_i q_i q_iᵀ``."""
    return np.linalg.inv(Q.T @ (Q * v.reshape(-1, 1))).astype(np.float64)


@njit
def _lifted_norms(Q: FloatArray, Xi: FloatArray) -> FloatArray:
    """``M_i = q_iᵀ X⁻¹ q_i`` for every row of Q (n, 4), written out: four independent dot products."""
    N = np.empty(len(Q))
    for i in range(len(Q)):
        x, y, z = Q[i, 0], Q[i, 1], Q[i, 2]
        t0 = Xi[0, 0] * x + Xi[0, 1] * y + Xi[0, 2] * z + Xi[0, 3]
        t1 = Xi[1, 0] * x + Xi[1, 1] * y + Xi[1, 2] * z + Xi[1, 3]
        t2 = Xi[2, 0] * x + Xi[2, 1] * y + Xi[2, 2] * z + Xi[2, 3]
        t3 = Xi[3, 0] * x + Xi[3, 1] * y + Xi[3, 2] * z + Xi[3, 3]
        N[i] = x * t0 + y * t1 + z * t2 + t3
    return N


@njit
def _kumar_yildirim_weights(P: FloatArray, Q: FloatArray) -> FloatArray:
    """Initial weights, uniform on the 6 extreme points along the 3 principal directions
    (Kumar & Yıldırım, 2005): fewer iterations than uniform weights on all points, which is the
    fallback when the extremes do not span the space (their moment matrix is near singular)."""
    n = len(P)
    mx, my, mz = P[:, 0].mean(), P[:, 1].mean(), P[:, 2].mean()
    cxx = cxy = cxz = cyy = cyz = czz = 0.0  # scalar accumulators: no store-to-load chains
    for i in range(n):
        x, y, z = P[i, 0] - mx, P[i, 1] - my, P[i, 2] - mz
        cxx += x * x
        cxy += x * y
        cxz += x * z
        cyy += y * y
        cyz += y * z
        czz += z * z
    C = np.array([[cxx, cxy, cxz], [cxy, cyy, cyz], [cxz, cyz, czz]])
    _, V = np.linalg.eigh(C)  # the right singular vectors of the centred set
    arg_hi = np.zeros(3, dtype=np.intp)
    arg_lo = np.zeros(3, dtype=np.intp)
    for k in range(3):
        vx, vy, vz = V[0, k], V[1, k], V[2, k]
        hi, lo = -np.inf, np.inf
        for i in range(n):
            t = (P[i, 0] - mx) * vx + (P[i, 1] - my) * vy + (P[i, 2] - mz) * vz
            if t > hi:
                hi, arg_hi[k] = t, i
            if t < lo:
                lo, arg_lo[k] = t, i
    picked = np.unique(np.concatenate((arg_hi, arg_lo)))
    u = np.zeros(n)
    if len(picked) >= 4:
        Qp = Q[picked]
        ev = np.linalg.eigvalsh(Qp.T @ Qp / len(picked))
        if ev[0] > 0.0 and ev[-1] <= 1e12 * ev[0]:
            u[picked] = 1.0 / len(picked)
            return u
    u[:] = 1.0 / n
    return u


def enclosing_ellipsoid(points: FloatArray, tol: float = 1e-3, min_semi_axis_m: float = 0.0) -> Ellipsoid:
    """MVEE of a 3-D point set, robust to flat and tiny sets.

    A flat set (one view of a planar face) has a zero-volume MVEE; it is
    thickened by ``min_semi_axis_m`` along its thin principal directions first, and every
    semi-axis of the result is at least ``min_semi_axis_m`` (a point is only known
    to lie within its space element, so half an element edge is the right floor).
    """
    P = np.ascontiguousarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        raise ValueError(f"need a non-empty (n, 3) point set, got shape {P.shape}")
    center, S, it, gap = enclose_kernel(P, float(tol), float(min_semi_axis_m))
    return Ellipsoid(center=center, shape=S, iterations=int(it), gap=float(gap))


@njit
def enclose_kernel(P: FloatArray, tol: float, min_semi_axis_m: float) -> tuple[FloatArray, FloatArray, int, float]:
    """:func:`enclosing_ellipsoid`'s work, compiled, for kernels that call it in a loop."""
    n = len(P)
    floor = max(min_semi_axis_m, 1e-6)
    thin = np.ones(3, dtype=np.bool_)
    axes = np.eye(3)
    if n >= 4:
        centred = P - P.sum(axis=0) / n
        spread, axes = np.linalg.eigh(centred.T @ centred)  # columns: the centred set's singular vectors
        for k in range(3):
            thin[k] = math.sqrt(max(spread[k], 0.0) / n) < 0.5 * floor
    n_thin = thin.sum()
    if n_thin > 0:
        grown = np.empty((n * (1 + 2 * n_thin), 3))
        grown[:n] = P
        row = n
        for k in range(3):
            if thin[k]:
                for sign in (1.0, -1.0):
                    grown[row:row + n] = P + sign * floor * axes[:, k]
                    row += n
        P = grown
    center, S, it, gap = _khachiyan_kernel(P, tol, 5000)
    if min_semi_axis_m > 0.0:
        evals, evecs = np.linalg.eigh(S)
        evals = np.maximum(evals, min_semi_axis_m**2)
        S = (evecs * evals) @ evecs.T
    return center, S, it, gap


def mahalanobis_sq(points: FloatArray, center: FloatArray, matrix: FloatArray) -> FloatArray:
    """``(p − c)ᵀ M⁻¹ (p − c)`` for each row of ``points`` (3-D)."""
    return mahalanobis_sq_kernel(np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64),
                                 np.asarray(center, dtype=np.float64), np.asarray(matrix, dtype=np.float64))


@njit
def mahalanobis_sq_kernel(P: FloatArray, c: FloatArray, M: FloatArray) -> FloatArray:
    """:func:`mahalanobis_sq`, compiled: M⁻¹ once, then one pass over the points."""
    Mi = np.linalg.inv(M)
    out = np.empty(len(P))
    for i in range(len(P)):
        x, y, z = P[i, 0] - c[0], P[i, 1] - c[1], P[i, 2] - c[2]
        out[i] = (x * (Mi[0, 0] * x + Mi[0, 1] * y + Mi[0, 2] * z) + y * (Mi[1, 0] * x + Mi[1, 1] * y + Mi[1, 2] * z)
                  + z * (Mi[2, 0] * x + Mi[2, 1] * y + Mi[2, 2] * z))
    return out


def eigvals_sym_3x3(M: FloatArray) -> tuple[float, float, float]:
    """Eigenvalues of a symmetric 3 × 3 matrix, ascending, in closed form (Smith, 1961).

    Hand-written: ``np.linalg.eigvalsh`` is ~11 µs of call overhead for 9 numbers and the envelope
    checks take a few per object per frame, this ~3 µs. Accurate to ~1e-8 of the largest eigenvalue (the arccos keeps about
    half the digits where two eigenvalues coincide), far finer than the envelope checks' thresholds.
    """
    (a, b, c), (_, e, f), (_, _, i) = M.tolist()
    p1 = b * b + c * c + f * f
    q = (a + e + i) / 3.0
    p2 = (a - q) ** 2 + (e - q) ** 2 + (i - q) ** 2 + 2.0 * p1
    if p2 <= 0.0:
        return q, q, q
    p = math.sqrt(p2 / 6.0)
    # det((M − q I) / p) / 2, clamped against round-off
    x, y, z = (a - q) / p, (e - q) / p, (i - q) / p
    bb, cc, ff = b / p, c / p, f / p
    r = 0.5 * (x * (y * z - ff * ff) - bb * (bb * z - ff * cc) + cc * (bb * ff - y * cc))
    phi = math.acos(min(1.0, max(-1.0, r))) / 3.0
    hi = q + 2.0 * p * math.cos(phi)
    lo = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return lo, 3.0 * q - hi - lo, hi


def volume(shape: FloatArray) -> float:
    """Volume of ``{x : xᵀ S⁻¹ x ≤ 1}``: (4/3)π sqrt(det S)."""
    return float(4.0 / 3.0 * np.pi * np.sqrt(max(np.linalg.det(shape), 0.0)))
