"""The union of a still object's near-zone views: its envelope and components see every side looked at.

One view of a part shows its top and the sides facing the camera. The wrist camera sits 65 mm
behind the tool, so from over a connector plug it never sees the far side, where the plug's key
rib may be: an envelope fit to one view encloses only the visible part (1.0-1.7 mm off the true
part's enclosing centre), and a component search sees no rib. The paper's envelope encloses
"all its observed points" P_i^t; this module keeps, per track, the 1 mm elements of every near-zone
view taken while the object stays put, and the envelope is fit over their union.

* Elements are the partition's base-frame grid (:mod:`~progvlm.edge.spatial.partition`), so an
  element seen in two views is one element, and the union is a set of packed keys. Each element
  stands for the mean of the points registered to it (in every frame that saw it), not for its
  cube's centre: the surface crosses a 1 mm cube anywhere, and the enclosing ellipsoid of cube
  centres was up to 0.7 mm wider and 1 mm off-centre on a plug (its rib's corner cubes stick out);
  the points' means are on the surface, and averaging over frames also averages the depth noise.
* Still: each view is also fit alone (its own envelope, tracked from view to view like any
  other); while that single-view centre stays within ``still_m`` of where the union started,
  measured along the support, the object has not moved. Beyond it the union restarts from this view. A grasped track, a track no
  longer in the network and a view outside the near zone never join a union (the pipeline drops
  the first two, see :meth:`ViewUnion.keep`).
* Noise: an element of an earlier frame joins the fit only once seen in ``min_frames`` frames
  (a one-frame speckle at a silhouette would otherwise stay for good and widen the enclosing
  ellipsoid); the current frame's elements always count, so the fit never covers less than a
  single-view fit would.
* The raw points of the views (newest ``max_points``) are kept for the component analysis
  (:func:`~progvlm.edge.spatial.components.rib` wants the part from several sides).

Nothing here reads ground truth; a union is only this pipeline's own registered points.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.config import EnvelopeConfig, ViewUnionConfig
from progvlm.edge.spatial.envelopes import Envelope, SupportPlane, fit
from progvlm.edge.spatial.partition import Elements, Zone

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass
class _Union:
    anchor: FloatArray
    """Single-view envelope centre when the union started (base frame)."""
    single: Envelope
    """The object's envelope from its latest view alone (the stillness check follows it)."""
    keys: IntArray
    """Sorted packed element keys of every view so far."""
    sums: FloatArray
    """(M, 3) sum of the points registered to each element, over the frames that saw it."""
    n_points: IntArray
    frames: IntArray
    """Frames in which each element was seen."""
    last: IntArray
    """Index of the frame that last saw each element."""
    points: FloatArray
    n_frames: int
    n_fit: int = 0
    """Elements the last fused envelope was fit to."""


class Fused(NamedTuple):
    envelope: Envelope
    """Fit over the union (or over this view alone when the union just started)."""
    single: Envelope
    """Fit over this view alone."""
    centers: FloatArray
    """The element means the envelope was fit to."""
    still: bool
    """The object has not moved since an earlier view: the union spans more than this frame."""


class ViewUnion:
    """Per track, the near-zone elements and points of its views while it stays still."""

    def __init__(self, config: ViewUnionConfig) -> None:
        self.config = config
        self._unions: dict[int, _Union] = {}

    def fit(
        self,
        track_id: int | None,
        previous: Envelope | None,
        elements: Elements,
        points: FloatArray,
        centroid_point: FloatArray,
        config: EnvelopeConfig,
        element_edge_m: float,
        plane: SupportPlane | None,
    ) -> Fused:
        """The near-zone envelope of one view of ``track_id`` (None: a new object), fused with the
        track's earlier views while it is still. ``points`` are the view's registered points
        (``elements.inverse`` maps them to ``elements``). Nothing is stored: :meth:`add` records the view."""
        u = self._unions.get(track_id) if track_id is not None else None
        sums, n = _element_sums(elements, points)
        means = sums / n[:, None]
        if u is None:  # the first near-zone view: fit as any view, from the track's own prior
            env, _ = fit(previous, means, centroid_point, Zone.NEAR, config, element_edge_m, plane)
            return Fused(env, env, means, False)
        # This view alone, unsmoothed: where the part is now, for the stillness check (a smoothed
        # centre would trail a pushed part by half its move and restart the union twice).
        single, _ = fit(u.single, means, centroid_point, Zone.NEAR, config, element_edge_m, plane, smooth=False)
        still = self._still(u, single, plane)
        if not still or not self.config.fuse_envelopes:
            env = fit(previous, means, centroid_point, Zone.NEAR, config, element_edge_m, plane)[0]
            return Fused(env, single, means, still)
        earlier = u.frames >= self.config.min_frames
        keys, sums_u, n_u = _merge(u.keys[earlier], u.sums[earlier], u.n_points[earlier], elements.keys, sums, n)[:3]
        union = sums_u / n_u[:, None]
        if previous is not None and len(union) != u.n_fit:
            # The union gained (or lost) elements: refit rather than only check that the envelope still
            # encloses them; a converged envelope of fewer views encloses the rib's few elements loosely.
            previous = replace(previous, converged=False)
        env, _ = fit(previous, union, centroid_point, Zone.NEAR, config, element_edge_m, plane, smooth=False)
        return Fused(env, single, union, True)

    def add(self, track_id: int, fused: Fused, elements: Elements, points: FloatArray) -> FloatArray:
        """Record this view of ``track_id`` (restarting its union if it moved); the union's raw points."""
        u = self._unions.get(track_id)
        sums, n = _element_sums(elements, points)
        if u is None or not fused.still:
            keys = elements.keys.astype(np.int64)
            order = np.argsort(keys, kind="stable")
            m = len(order)
            self._unions[track_id] = _Union(
                fused.single.mean.copy(), fused.single, keys[order], sums[order], n[order],
                np.ones(m, dtype=np.int64), np.zeros(m, dtype=np.int64), points[-self.config.max_points:], 1)
            return self._unions[track_id].points
        keys, sums_u, n_u, frames, last = _merge(u.keys, u.sums, u.n_points, elements.keys, sums, n, u.frames, u.last,
                                                 u.n_frames)
        if len(keys) > self.config.max_elements:  # the elements seen longest ago go first
            keep = np.sort(np.argsort(-last, kind="stable")[: self.config.max_elements])
            keys, sums_u, n_u, frames, last = keys[keep], sums_u[keep], n_u[keep], frames[keep], last[keep]
        u.keys, u.sums, u.n_points, u.frames, u.last = keys, sums_u, n_u, frames, last
        u.points = np.concatenate([u.points, points])[-self.config.max_points:]
        u.single = fused.single
        u.n_fit = len(fused.centers) if fused.still else 0
        u.n_frames += 1
        return u.points

    def keep(self, track_ids: set[int]) -> None:
        """Forget the unions of every other track (gone from the network, or grasped: it moves)."""
        for tid in [t for t in self._unions if t not in track_ids]:
            del self._unions[tid]

    def frames_of(self, track_id: int) -> int:
        """Frames in the track's current union (0: none)."""
        u = self._unions.get(track_id)
        return 0 if u is None else u.n_frames

    def _still(self, u: _Union, single: Envelope, plane: SupportPlane | None) -> bool:
        """Along the support only: a part seen from its rib's side has its single-view centre up to
        2 mm lower (the rib's foot joins the view), while a part pushed across the table moves along it."""
        up = plane.normal if plane is not None else np.array([0.0, 0.0, 1.0])
        d = single.mean - u.anchor
        return bool(float(np.linalg.norm(d - (d @ up) * up)) <= self.config.still_m)


def _element_sums(elements: Elements, points: FloatArray) -> tuple[FloatArray, IntArray]:
    """Per element, the sum of its registered points and their number."""
    m = len(elements.keys)
    n = np.bincount(elements.inverse, minlength=m)
    sums: FloatArray = np.column_stack([np.bincount(elements.inverse, weights=points[:, a], minlength=m)
                                        for a in range(3)]).astype(np.float64)
    count: IntArray = np.maximum(n, 1).astype(np.int64)
    return sums, count


def _merge(
    keys: IntArray, sums: FloatArray, n: IntArray, new_keys: IntArray, new_sums: FloatArray, new_n: IntArray,
    frames: IntArray | None = None, last: IntArray | None = None, frame_index: int = 0,
) -> tuple[IntArray, FloatArray, IntArray, IntArray, IntArray]:
    """Join a view's elements to a union's: sorted keys, point sums and counts, frames that saw each
    element and the last of them (``frame_index`` for this view's)."""
    all_keys = np.concatenate([keys, np.asarray(new_keys, dtype=np.int64)])
    uniq: IntArray = np.unique(all_keys)
    inverse = np.searchsorted(uniq, all_keys)
    m = len(uniq)
    both = np.vstack([sums, new_sums])
    sums_out: FloatArray = np.column_stack([np.bincount(inverse, weights=both[:, a], minlength=m)
                                            for a in range(3)]).astype(np.float64)
    n_out: IntArray = np.bincount(inverse, weights=np.concatenate([n, new_n]), minlength=m).astype(np.int64)
    old_frames = frames if frames is not None else np.ones(len(keys), dtype=np.int64)
    frames_out: IntArray = np.bincount(inverse, weights=np.concatenate([old_frames, np.ones(len(new_keys))]),
                             minlength=m).astype(np.int64)
    last_out: IntArray = np.zeros(m, dtype=np.int64)
    if last is not None:
        last_out[inverse[: len(keys)]] = last
    last_out[inverse[len(keys):]] = frame_index
    return uniq, sums_out, n_out, frames_out, last_out
