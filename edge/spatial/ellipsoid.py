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
Khachiyan's algorithm with Todd–Yıldırım away steps, on the convex-hull
vertices only (``scipy.spatial.ConvexHull``; the MVEE of a set equals the MVEE
of its hull), and with rank-one (Sherman–Morrison) updates so an iteration
costs one (n × 4) mat-vec.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

FloatArray = npt.NDArray[np.float64]


class Ellipsoid(NamedTuple):
    center: FloatArray
    """(3,)"""
    shape: FloatArray
    """(3, 3) S with the ellipsoid {x : (x − c)ᵀ S⁻¹ (x − c) ≤ 1}."""
    iterations: int
    gap: float
    """Final duality gap ε: S is a (1 + ε)^{d/2} volume approximation before the containment rescale."""


def hull_vertices(points: FloatArray) -> FloatArray:
    """The convex-hull vertices of ``points``; all points if the hull is degenerate."""
    if len(points) <= 4:
        return points
    try:
        out: FloatArray = points[ConvexHull(points).vertices]
        return out
    except (QhullError, ValueError):
        return points


def khachiyan(points: FloatArray, tol: float = 1e-3, max_iter: int = 5000) -> Ellipsoid:
    """MVEE of ``points`` (n, d) by Khachiyan / Todd–Yıldırım with away steps.

    Stops when the duality gap ``max(ε+, ε−) ≤ tol``; the returned ellipsoid is then
    scaled to contain every point exactly.
    """
    P = np.asarray(points, dtype=np.float64)
    n, d = P.shape
    if n < d + 1:
        raise ValueError(f"need at least {d + 1} points for a {d}-D ellipsoid, got {n}")
    Q = np.hstack([P, np.ones((n, 1))])  # lifted points q_i = [p_i; 1], (n, d+1)
    u, X = _kumar_yildirim_start(P, Q)
    m = float(d + 1)
    # The iteration keeps G = Q Y and N_i = q_iᵀ Y q_i, where X⁻¹ = c Y and M_i = c N_i: the
    # scale a step puts on X⁻¹ goes into the scalar c instead of two array passes, and with
    # G the rank-one update needs no separate X⁻¹ q_j product (w = X⁻¹ q_j is c G[j]).
    G = Q @ np.linalg.inv(X)
    N = np.einsum("ij,ij->i", G, Q)
    c = 1.0
    it = 0
    gap = np.inf
    pen = np.where(u > 0.0, 0.0, np.inf)  # 0 on the support, inf off it: argmin(N + pen) is the away point
    buf = np.empty(n)
    rows = list(Q)  # row views, indexed without numpy's per-index overhead
    for it in range(1, max_iter + 1):  # noqa: B007 - it is reported
        # Scalars are Python floats and arrays are updated in place: at n ~ 50
        # hull vertices the cost of an iteration is numpy call overhead.
        j_plus = int(N.argmax())
        M_plus = c * float(N[j_plus])
        j_minus = int(np.add(N, pen, out=buf).argmin())
        M_minus = c * float(N[j_minus])
        eps_plus = M_plus / m - 1.0
        eps_minus = 1.0 - M_minus / m
        gap = max(eps_plus, eps_minus)
        if gap <= tol:
            break
        if eps_plus >= eps_minus:  # towards step: move weight onto the most outlying point
            j, Mj = j_plus, M_plus
            beta = (Mj - m) / (m * (Mj - 1.0))
            scale, kappa = 1.0 / (1.0 - beta), beta / (1.0 - beta)
            u *= 1.0 - beta
            u[j] += beta
            pen[j] = 0.0
        else:  # away step: take weight off the least outlying support point
            j, Mj = j_minus, M_minus
            uj = float(u[j])
            beta = min((m - Mj) / (m * (Mj - 1.0)), uj / (1.0 - uj))
            scale, kappa = 1.0 / (1.0 + beta), -beta / (1.0 + beta)
            u *= 1.0 + beta
            u[j] -= beta
            if u[j] < 1e-14:
                u[j] = 0.0
                pen[j] = np.inf
        # X' = (X + kappa q_j q_jᵀ) / scale, so by Sherman–Morrison
        # X'⁻¹ = scale (X⁻¹ − f w wᵀ) with w = X⁻¹ q_j, f = kappa / (1 + kappa M_j); in the
        # scaled terms Y' = Y − f c y yᵀ (y = Y q_j = G[j]), G' = G − f c s yᵀ (s = G q_j),
        # N' = N − f c s², c' = scale c.
        g = c * kappa / (1.0 + kappa * Mj)
        s = G @ rows[j]
        gs = g * s
        G -= np.multiply.outer(gs, G[j])  # the product is formed before G changes: no copy of G[j]
        gs *= s
        N -= gs
        c *= scale
        if it % 64 == 0:  # re-anchor the rank-one updates against round-off
            G = Q @ np.linalg.inv((Q * u[:, None]).T @ Q)
            N = np.einsum("ij,ij->i", G, Q)
            c = 1.0
    center = u @ P
    S = d * ((P * u[:, None]).T @ P - np.outer(center, center))
    S = 0.5 * (S + S.T)
    diff = P - center
    maha = np.einsum("ij,ij->i", diff @ np.linalg.inv(S), diff)
    S *= max(1.0, float(maha.max()))
    return Ellipsoid(center=center, shape=S, iterations=it, gap=float(gap))


def _kumar_yildirim_start(P: FloatArray, Q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Initial weights on the 2d extreme points along d directions (Kumar & Yıldırım, 2005),
    and the moment matrix ``X = Σ u_i q_i q_iᵀ`` of the lifted points ``Q`` under them.

    Fewer iterations than uniform weights; falls back to uniform if the extremes
    do not span the space.
    """
    n, d = P.shape
    centred = P - P.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    proj = centred @ vt.T
    picks = np.unique(np.concatenate([proj.argmax(axis=0), proj.argmin(axis=0)]))
    u = np.zeros(n)
    if len(picks) >= d + 1:
        Qp = Q[picks]
        X = Qp.T @ Qp / len(picks)
        # X is symmetric positive semi-definite, so its 2-norm condition number is the ratio of
        # its extreme eigenvalues: eigvalsh, not an SVD (np.linalg.cond).
        ev = np.linalg.eigvalsh(X)
        if ev[0] > 0.0 and ev[-1] <= 1e12 * ev[0]:
            u[picks] = 1.0 / len(picks)
            return u, X
    u[:] = 1.0 / n
    return u, Q.T @ Q / n


def enclosing_ellipsoid(points: FloatArray, tol: float = 1e-3, min_semi_axis_m: float = 0.0) -> Ellipsoid:
    """MVEE of a 3-D point set via its hull, robust to flat and tiny sets.

    A flat set (one view of a planar face) has a zero-volume MVEE; it is
    thickened by ``min_semi_axis_m`` along its thinnest direction first, and every
    semi-axis of the result is at least ``min_semi_axis_m`` (a point is only known
    to lie within its space element, so half an element edge is the right floor).
    """
    P = np.asarray(points, dtype=np.float64)
    if len(P) == 0:
        raise ValueError("cannot enclose an empty point set")
    centred = P - P.mean(axis=0)
    _, sv, vt = np.linalg.svd(centred, full_matrices=False) if len(P) > 1 else (None, np.zeros(3), np.eye(3))
    floor = max(min_semi_axis_m, 1e-6)
    sv_full = np.zeros(3)
    sv_full[: len(sv)] = sv
    thin = sv_full / np.sqrt(max(len(P), 1)) < 0.5 * floor
    if len(P) < 4 or thin.any():
        axes = vt if vt.shape[0] == 3 else np.eye(3)
        offsets = [np.zeros(3)]
        for k in np.flatnonzero(thin) if len(P) >= 4 else range(3):
            offsets += [floor * axes[k], -floor * axes[k]]
        P = (P[:, None, :] + np.asarray(offsets)[None, :, :]).reshape(-1, 3)
    ell = khachiyan(hull_vertices(P), tol=tol)
    if min_semi_axis_m > 0.0:
        evals, evecs = np.linalg.eigh(ell.shape)
        evals = np.maximum(evals, min_semi_axis_m**2)
        ell = ell._replace(shape=(evecs * evals) @ evecs.T)
    return ell


def mahalanobis_sq(points: FloatArray, center: FloatArray, matrix: FloatArray) -> FloatArray:
    """``(p − c)ᵀ M⁻¹ (p − c)`` for each row of ``points``."""
    diff = np.atleast_2d(points) - center
    out: FloatArray = np.einsum("ij,ij->i", diff @ np.linalg.inv(matrix), diff)
    return out


def volume(shape: FloatArray) -> float:
    """Volume of ``{x : xᵀ S⁻¹ x ≤ 1}``: (4/3)π sqrt(det S)."""
    return float(4.0 / 3.0 * np.pi * np.sqrt(max(np.linalg.det(shape), 0.0)))
