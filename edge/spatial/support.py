"""The support plane (table top) under the objects.

Source pixels: the background segment when the segmenter labels one, else the
pixels no instance claims (a sim or a real segmenter leaves the table and the
robot at 0). A sparse grid of them is back-projected; RANSAC (:func:`ransac_plane_model`,
seeded: the same points give the same plane in every run, which Open3D's multi-threaded
``segment_plane`` did not, even re-seeded) finds the dominant plane despite robot links and clutter, and a
least-squares (SVD) refit on its inliers, trimmed once, refines it. The normal is
oriented towards the camera, so "height above the support" is positive for
anything the camera can see resting on it.

:class:`SupportTracker` holds the plane across frames. The table does not move in the base
frame, so it is refit only every ``REFIT_EVERY`` frames, or when the camera is much closer than
at the last fit (stereo noise grows as z², so a closer view is a better plane); a fit that
tilts away from the held plane, or comes from a much farther view, is something else and is
not taken.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.config import FrameConfig
from progvlm.edge.spatial.envelopes import SupportPlane
from progvlm.edge.spatial.frames import in_hand_box
from progvlm.edge.spatial.projection import DepthArray, backproject

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
PLANE_MAX_DEPTH_M = 0.55
"""Stereo depth noise grows as z²; beyond this the table is too noisy to fit."""
REFIT_EVERY = 30
"""Frames between support-plane refits (the table is static in the base frame)."""
MIN_RANGE_SAMPLES = 50
"""Support pixels with usable depth needed to measure the view's range to the table."""
CLOSER_REFIT = 0.8
"""A view this much closer (range ratio) than the held plane's refits it."""
FARTHER_REJECT = 1.25
"""A fit from a view this much farther (range ratio) than the held plane's is not taken."""
MIN_NORMAL_DOT = 0.9
"""A fit whose normal is farther than this (cosine) from the held plane's is not the support."""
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


class SupportTracker:
    """The support plane across frames (see the module docstring for when it is refit)."""

    def __init__(self) -> None:
        self.plane: SupportPlane | None = None
        self.range_m = np.inf
        """Median range of the support pixels the held plane was fit from."""

    def update(self, depth_flat: DepthArray, pixels: IntArray, rays: FloatArray, T_base_cam: FloatArray,
               T_base_ee: FloatArray, frames: FrameConfig, frame_index: int) -> SupportPlane | None:
        """Refit from this frame's support ``pixels`` (flat indices,
        :func:`~progvlm.edge.spatial.segments.unclaimed_pixels`)
        if a refit is due, the robot's own hand left out; return the plane held now."""
        d = depth_flat[pixels]
        keep = np.isfinite(d) & (d > frames.min_depth_m) & (d < min(frames.max_depth_m, PLANE_MAX_DEPTH_M))
        range_m = float(np.median(d[keep])) if keep.sum() >= MIN_RANGE_SAMPLES else np.inf
        if self.plane is None or range_m < CLOSER_REFIT * self.range_m or frame_index % REFIT_EVERY == 0:
            p_base = backproject(depth_flat, rays, pixels[keep], T_base_cam)
            plane = ransac_plane(p_base[~in_hand_box(p_base, T_base_ee)], T_base_cam[:3, 3])
            tilted = plane is not None and self.plane is not None and float(plane.normal @ self.plane.normal) < MIN_NORMAL_DOT
            if plane is not None and not tilted and (self.plane is None or range_m <= FARTHER_REJECT * self.range_m):
                self.plane, self.range_m = plane, range_m
        return self.plane
