"""``rgbd``: class-agnostic instance masks from colour and depth alone.

    seg = RGBDSegmenter(MaskConfig())
    mask = seg.segment(frame, T_base_ee)     # (H, W) int32, 0 = support, robot, background

Per frame, in order:

1. **Support plane.** Seeded RANSAC (:func:`~progvlm.edge.spatial.support.ransac_plane_model`) on a
   stride-8 sample of the valid depth, refined by :func:`~progvlm.edge.spatial.support.fit_plane`. The
   plane is held in the base frame: the table does not move, and a close view where a block's top
   fills the image must not take that top for the support. A fresh fit replaces the held plane when
   it is the same plane (a closer, better view) or lies below it (the held one was a raised top); a
   fit above it, or tilted, is ignored. Pixels within the band ``plane_m + plane_noise_per_m2 · z²``
   of it, or behind it, are support (0), except, in the band's upper half, those whose colour is
   further than ``colour_delta_e`` from the support's (a thin plate on the table).
2. **Edges.** Between 4-neighbours: a depth jump of more than ``edge_rel · z`` (the farther pixel is
   marked, so an occluder keeps its silhouette), or a CIELAB distance above ``colour_delta_e``
   whose linear-RGB vectors are more than ``shading_deg`` apart (two paints, not one paint in
   light and shadow).
3. **Components** of the above-support, non-edge pixels (``scipy.ndimage.label``, 4-connected),
   those under ``min_pixels`` dropped. A component enclosed by one other and deeper than it (a
   bore's floor seen through its mouth) joins it. Edge pixels then take a 4-neighbour's label if
   their depths agree (two rounds), so the outline is not lost. A hole in a component that looks
   like it (CIELAB, nearer its colour than the support's) is part of it: a slot's floor.
4. **Self mask.** A component mostly inside the gripper's box (:data:`~progvlm.edge.spatial.frames.HAND_BOX_HALF_M`)
   is the robot's own hand: 0.
5. **Ids.** Each component's centroid, in the base frame and in the tool frame, is matched
   (``scipy.optimize.linear_sum_assignment``) to the tracks of earlier frames within ``track_gate_m``
   (or half the track's radius, if larger): a still part is still in the base frame, a held one in
   the tool frame. Unmatched components get new ids.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from progvlm.edge.interfaces import RGBDFrame
from progvlm.edge.spatial.colour import srgb_to_lab
from progvlm.edge.spatial.config import MaskConfig
from progvlm.edge.spatial.frames import HAND_BOX_CENTER_EE, HAND_BOX_HALF_M
from progvlm.edge.spatial.masks import Mask, Segmenter
from progvlm.edge.spatial.projection import RayCache
from progvlm.edge.spatial.rgbd_kernels import component_sums, fill_edges, pixel_classes
from progvlm.edge.spatial.support import fit_plane, ransac_plane_model
from scipy import ndimage
from scipy.optimize import linear_sum_assignment

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
MIN_PLANE_INLIERS = 0.2
"""A fresh support fit needs this fraction of the sampled pixels as inliers."""
MIN_UP_DOT = 0.9
"""A fresh support fit whose normal is farther than this (cosine) from base +z is not the table."""
ENCLOSED_OPEN = 0.1
"""A component whose surround has more support pixels than this fraction is not enclosed."""
ENCLOSED_BY_ONE = 0.8
"""... and it is enclosed by one component if that one holds this fraction of its labelled surround."""
SELF_FRACTION = 0.5
"""A component with more of its pixels than this inside the gripper's box is the hand."""


@dataclass
class _Track:
    id: int
    c_base: FloatArray
    c_ee: FloatArray
    radius_m: float
    last_frame: int


class RGBDSegmenter(Segmenter):
    """Support-plane removal, depth and colour edges, components, tracked ids (module docstring)."""

    def __init__(self, config: MaskConfig | None = None) -> None:
        super().__init__(config)
        self._rays = RayCache(2)
        self._plane: tuple[FloatArray, float] | None = None
        """The support ``n · p + d = 0`` in the base frame, ``n`` towards the camera."""
        self._tracks: list[_Track] = []
        self._next_id = 1
        self._frame_index = 0

    def reset(self) -> None:
        self._plane, self._tracks, self._next_id, self._frame_index = None, [], 1, 0

    def segment(self, frame: RGBDFrame, T_base_ee: FloatArray | None = None) -> Mask:
        """The frame's instance mask; ``T_base_ee`` is the tool pose with it when the frame carries none."""
        cfg = self.config
        h, w = frame.height, frame.width
        T_base_ee = frame.T_base_ee if frame.T_base_ee is not None else T_base_ee
        # A camera without a pose (a fixed camera, none given) holds its plane and tracks in its own frame.
        T_base_cam = T_base_ee @ frame.T_ee_cam if T_base_ee is not None else np.eye(4)
        depth = np.asarray(frame.depth_m, dtype=np.float64)
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
        rays = self._rays.rays(frame.K, h, w)
        plane_cam = self._support(rays, depth, T_base_cam, T_base_ee is not None)
        self._frame_index += 1
        if plane_cam is None:
            return np.zeros((h, w), dtype=np.int32)
        lab_support = self._support_colour(frame.rgb, rays, depth, plane_cam)
        above, edge, support = pixel_classes(
            np.ascontiguousarray(frame.rgb), depth, rays, plane_cam[0], plane_cam[1], cfg.plane_m,
            cfg.plane_noise_per_m2, cfg.edge_rel, cfg.colour_delta_e, float(np.cos(np.radians(cfg.shading_deg))),
            lab_support)
        labels = self._components(depth, above, edge, support)
        labels = self._fill_holes(labels, frame.rgb, lab_support)
        counts, sums = component_sums(labels, rays, depth, np.ascontiguousarray(frame.T_ee_cam, dtype=np.float64),
                                      HAND_BOX_CENTER_EE, HAND_BOX_HALF_M, int(labels.max(initial=0)))
        return self._track(labels, counts, sums, T_base_cam)

    # --- 1. support ---------------------------------------------------------------------

    def _support(self, rays: FloatArray, depth: FloatArray, T_base_cam: FloatArray,
                 posed: bool) -> tuple[FloatArray, float] | None:
        """The support plane in the camera frame (``n · p + d = 0``, ``d > 0``), updating the held one."""
        cfg = self.config
        w = depth.shape[1]
        vv, uu = np.nonzero(depth[::8, ::8] > 0)
        idx = vv * 8 * w + uu * 8
        pts = rays[idx] * depth.ravel()[idx, None]
        R, t = T_base_cam[:3, :3], T_base_cam[:3, 3]
        held = None
        if self._plane is not None:
            n_b, d_b = self._plane
            held = (R.T @ n_b, float(d_b + n_b @ t))
        if len(pts) >= 50:
            thr = cfg.plane_m + cfg.plane_noise_per_m2 * float(np.median(pts[:, 2])) ** 2
            model = ransac_plane_model(pts, thr, iterations=100)
            fresh = fit_plane(pts[model[2]], np.zeros(3)) if model is not None and model[2].mean() >= MIN_PLANE_INLIERS else None
            if fresh is not None and (not posed or float((R @ fresh.normal)[2]) >= MIN_UP_DOT):
                n_c, d_c = fresh.normal, fresh.offset
                inl = np.abs(pts @ n_c + d_c) <= thr
                offset = float(np.median(pts[inl] @ held[0] + held[1])) if held is not None else 0.0
                if held is None or abs(offset) < 0.5 * thr or offset < -2 * thr:
                    # the same plane as the held one (a refit), or clearly below it (the held one was a
                    # raised top): take it, in the base frame. A fit a little above it is a thin plate's top.
                    n_b = R @ n_c
                    self._plane = (n_b, float(d_c - n_b @ t))
                    held = (n_c, d_c)
        return held

    def _support_colour(self, rgb: npt.NDArray[np.uint8], rays: FloatArray, depth: FloatArray,
                        plane_cam: tuple[FloatArray, float]) -> FloatArray:
        """The support's CIELAB colour: the median over a stride-8 sample of the pixels within a
        plane_m of it (NaN-free; a view with none gives a colour no pixel is near)."""
        w = depth.shape[1]
        vv, uu = np.nonzero(depth[::8, ::8] > 0)
        idx = vv * 8 * w + uu * 8
        height = (rays[idx] @ plane_cam[0]) * depth.ravel()[idx] + plane_cam[1]
        on = np.abs(height) <= self.config.plane_m
        if not on.any():
            return np.full(3, 1e6)
        lab: FloatArray = np.median(srgb_to_lab(rgb[vv[on] * 8, uu[on] * 8]), axis=0)
        return lab

    # --- 2-3. edges and components --------------------------------------------------------

    def _components(self, depth: FloatArray, above: BoolArray, edge: BoolArray,
                    support: BoolArray) -> npt.NDArray[np.int32]:
        cfg = self.config
        labels, n = ndimage.label(above & ~edge)
        labels = labels.astype(np.int32)
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        small = sizes < cfg.min_pixels
        small[0] = False
        labels[small[labels]] = 0
        labels = self._merge_enclosed(labels, depth, support, sizes)
        fill_edges(labels, depth, above, cfg.edge_rel, 2)  # the outline back, where the depths agree
        return labels

    def _merge_enclosed(self, labels: npt.NDArray[np.int32], depth: FloatArray, support: BoolArray,
                        sizes: npt.NDArray[np.intp]) -> npt.NDArray[np.int32]:
        """Join each component enclosed by one larger, nearer component to it (a bore's floor to its block)."""
        boxes = ndimage.find_objects(labels)
        h, w = labels.shape
        pad = 3
        for k in np.argsort(sizes[1:], kind="stable") + 1:  # smallest first
            box = boxes[k - 1] if k - 1 < len(boxes) else None
            if box is None:
                continue
            rs = slice(max(box[0].start - pad, 0), min(box[0].stop + pad, h))
            cs = slice(max(box[1].start - pad, 0), min(box[1].stop + pad, w))
            win = labels[rs, cs]
            own = win == k
            if not own.any():
                continue
            ring = ndimage.binary_dilation(own, iterations=pad) & ~own
            ring_labels = win[ring]
            n_open = int(support[rs, cs][ring].sum())
            labelled = ring_labels[ring_labels > 0]
            if len(labelled) == 0 or n_open > ENCLOSED_OPEN * ring.sum():
                continue
            ids, counts = np.unique(labelled, return_counts=True)
            best = int(ids[np.argmax(counts)])
            if counts.max() < ENCLOSED_BY_ONE * len(labelled) or sizes[best] <= sizes[k]:
                continue
            d_win = depth[rs, cs]
            if float(np.median(d_win[own])) > float(np.median(d_win[ring & (win == best)])):
                win[own] = best
                sizes[best] += sizes[k]
                sizes[k] = 0
        return labels

    def _fill_holes(self, labels: npt.NDArray[np.int32], rgb: npt.NDArray[np.uint8],
                    lab_support: FloatArray) -> npt.NDArray[np.int32]:
        """Give a component the holes in it that look like it rather than like the support (a slot's
        floor, a few mm over the table, is inside the plane band; the table seen through a ring is not)."""
        for k, box in enumerate(ndimage.find_objects(labels), start=1):
            if box is None:
                continue
            win = labels[box]
            own = win == k
            holes, n = ndimage.label(ndimage.binary_fill_holes(own) & (win == 0))
            if n == 0:
                continue
            rgb_box = rgb[box]
            lab_own = np.median(srgb_to_lab(rgb_box[own][::4]), axis=0)
            for j in range(1, n + 1):
                hole = holes == j
                lab_hole = np.median(srgb_to_lab(rgb_box[hole]), axis=0)
                if np.linalg.norm(lab_hole - lab_own) < np.linalg.norm(lab_hole - lab_support):
                    win[hole] = k
        return labels

    # --- 4-5. self mask and ids --------------------------------------------------------------

    def _track(self, labels: npt.NDArray[np.int32], counts: FloatArray, sums: FloatArray, T_base_cam: FloatArray) -> Mask:
        n = counts[:, 0]
        # the robot's own hand: mostly inside the gripper's box
        keep = (n > 0) & (counts[:, 1] <= SELF_FRACTION * n)
        keep[0] = False
        ids = np.flatnonzero(keep)
        out = np.zeros_like(labels)
        if len(ids) == 0:
            return out
        c_cam = sums[ids, 0:3] / n[ids, None]
        c_ee = sums[ids, 4:7] / n[ids, None]
        radius = np.sqrt(np.maximum(sums[ids, 3] / n[ids] - (c_cam * c_cam).sum(axis=1), 0.0))
        c_base = c_cam @ T_base_cam[:3, :3].T + T_base_cam[:3, 3]
        cost = np.full((len(ids), max(len(self._tracks), 1)), np.inf)
        for j, tr in enumerate(self._tracks):
            d = np.linalg.norm(c_base - tr.c_base, axis=1)
            if tr.last_frame == self._frame_index - 1:
                d = np.minimum(d, np.linalg.norm(c_ee - tr.c_ee, axis=1))
            cost[:, j] = np.where(d <= max(self.config.track_gate_m, 0.5 * tr.radius_m), d, np.inf)
        assigned = np.zeros(len(ids), dtype=np.int32)
        if self._tracks and np.isfinite(cost).any():
            rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e9))
            for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
                if np.isfinite(cost[i, j]):
                    tr = self._tracks[j]
                    tr.c_base, tr.c_ee, tr.radius_m, tr.last_frame = c_base[i], c_ee[i], float(radius[i]), self._frame_index
                    assigned[i] = tr.id
        for i in np.flatnonzero(assigned == 0).tolist():
            self._tracks.append(_Track(self._next_id, c_base[i], c_ee[i], float(radius[i]), self._frame_index))
            assigned[i] = self._next_id
            self._next_id += 1
        lut = np.zeros(len(n), dtype=np.int32)
        lut[ids] = assigned
        out[:] = lut[labels]
        return out
