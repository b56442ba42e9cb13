"""The support plane (table top) under the objects.

Source pixels: the background segment when the segmenter labels one, else the
pixels no instance claims (a sim or a real segmenter leaves the table and the
robot at 0). A sparse grid of them is back-projected; RANSAC (:func:`ransac_plane_model`,
seeded: the same points give the same plane in every run, which Open3D's multi-threaded
``segment_plane`` did not, even re-seeded) finds the dominant plane despite robot links and clutter, and a
least-squares (SVD) refit on its inliers, trimmed once, refines it. The normal is
oriented towards the camera, so "height above the support" is positive for
anything the camera can see resting on it. The table does not move in the base
frame, so the pipeline refits it only every few frames.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.envelopes import SupportPlane

FloatArray = npt.NDArray[np.float64]
RANSAC_SEED = 0
"""Every RANSAC call draws its samples from a generator seeded with this: a frame folds the same way every run."""


def ransac_plane_model(points: FloatArray, threshold_m: float, iterations: int = 100,
                       seed: int = RANSAC_SEED) -> tuple[FloatArray, float, npt.NDArray[np.bool_]] | None:
    """The plane ``n . p + d = 0`` through three of ``points`` (N, 3) with the most inliers within
    ``threshold_m``, out of ``iterations`` seeded draws: ``(n, d, inlier mask)``, or None if degenerate."""
    if len(points) < 3:
        return None
    idx = np.random.default_rng(seed).integers(0, len(points), size=(iterations, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    if not ok.any():
        return None
    n, a = n[ok] / norm[ok, None], a[ok]
    d = -np.einsum("ij,ij->i", n, a)
    counts = (np.abs(points @ n.T + d) <= threshold_m).sum(axis=0)
    best = int(np.argmax(counts))  # the first of equal counts: no dependence on evaluation order
    return n[best], float(d[best]), np.abs(points @ n[best] + d[best]) <= threshold_m


def ransac_plane(points: FloatArray, camera_origin: FloatArray, threshold_m: float = 0.01) -> SupportPlane | None:
    """Dominant plane by RANSAC, refined by :func:`fit_plane` on its inliers."""
    if len(points) < 50:
        return None
    model = ransac_plane_model(points, threshold_m)
    if model is None or model[2].sum() < 0.2 * len(points):
        return None
    return fit_plane(points[model[2]], camera_origin)


def fit_plane(points: FloatArray, camera_origin: FloatArray, trim_m: float = 0.003) -> SupportPlane | None:
    """Least-squares plane through ``points`` (N, 3), trimmed once; None if under-determined."""
    if len(points) < 20:
        return None
    # Weights 1/σ² with stereo σ ∝ range²: far, noisy returns (and the bias a depth cut
    # puts on them) hardly move the plane.
    r = np.linalg.norm(points - camera_origin, axis=1)
    weights = (0.3 / np.maximum(r, 0.05)) ** 4
    pts, w = points, weights
    normal = np.zeros(3)
    offset = 0.0
    for _ in range(2):
        c = (w[:, None] * pts).sum(axis=0) / w.sum()
        centred = (pts - c) * np.sqrt(w)[:, None]
        _, sv, vt = np.linalg.svd(centred, full_matrices=False)
        if sv[1] < 1e-12:
            return None
        normal = vt[2]
        offset = -float(normal @ c)
        resid = np.abs(points @ normal + offset)
        # 3σ from the median absolute residual (σ ≈ 1.4826 · MAD): wide enough that
        # trimming does not bias a plane fit to noisy far-range depth.
        keep = resid <= max(trim_m, 3.0 * 1.4826 * float(np.median(resid)))
        if keep.sum() < 20:
            break
        pts, w = points[keep], weights[keep]
    if float(camera_origin @ normal + offset) < 0:
        normal, offset = -normal, -offset
    return SupportPlane(normal=normal, offset=offset)
