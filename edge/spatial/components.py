"""Near-zone component analysis on the 1 mm voxel grid: bores, keyways, slots.

For a near-zone object (the paper's ``V_i = {Voxelize(P_j, 1 mm)}``):

1. The rim: points within ``rim_band_m`` of the object's highest surface (height
   measured from the support plane). A plane fit to them gives the rim normal,
   which is the opening's axis (``Component.axis`` points *out* of the opening;
   insertion moves along ``−axis``).
2. The rim's points are voxelised at 1 mm in the rim plane. Openings are the
   enclosed empty regions of that occupancy grid (``scipy.ndimage.binary_fill_holes``
   after a one-voxel closing that bridges depth dropouts).
3. A round opening is a **bore**: a circle is fit to its boundary voxels (algebraic
   Kåsa fit, then refit without the voxels more than 1 mm off the circle, which are
   the keyway notch). The **keyway** is a notch in the rim's inner radius around
   the axis (see :func:`_key_angle`); ``key_dir`` points from the axis towards it. A floor seen
   down the middle of the bore is its **throat** (``bore.center - throat.center``: the bore's depth).
4. An elongated opening is a **slot**: centre, length direction (``axis`` of the
   slot component is then its length direction, as the message documents) and the
   opening width; the **throat** component sits on the pocket floor (its centre is where the
   inserted part's bottom ends up, so ``slot.center - throat.center`` is the insertion depth)
   and its width is twice the distance from the slot's centre line to the nearest inner wall
   in the lower half of the pocket.

The survey over frames (:func:`survey_near`, :func:`keep_while_still`) decides what a track's
components are after each view: this view's analysis, else the still part's gathered views
(:mod:`~progvlm.edge.spatial.view_union`), else a rib from them, else what earlier views found
while the part has not moved; a mid- or far-zone view keeps them only while the object stays
within ``COMPONENTS_STILL_M`` of where they were measured.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from progvlm.common.messages import Component
from progvlm.edge.spatial.envelopes import SupportPlane
from progvlm.edge.spatial.network import Track
from progvlm.edge.spatial.view_union import Fused
from scipy import ndimage

FloatArray = npt.NDArray[np.float64]
VOXEL_M = 0.001
COMPONENTS_STILL_M = 0.01
"""A tracked object whose coarser envelope moved less than this keeps its near-zone components."""


def _plane_basis(normal: FloatArray) -> tuple[FloatArray, FloatArray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def _fit_circle(xy: FloatArray) -> tuple[FloatArray, float]:
    """Kåsa algebraic circle fit: x² + y² + D x + E y + F = 0."""
    A = np.column_stack([xy, np.ones(len(xy))])
    b = -(xy**2).sum(axis=1)
    (D, E, F), *_ = np.linalg.lstsq(A, b, rcond=None)
    c = np.array([-D / 2, -E / 2])
    return c, float(np.sqrt(max(c @ c - F, 0.0)))


def analyze(
    points: FloatArray, plane: SupportPlane | None, rim_band_m: float = 0.002, min_opening_voxels: int = 20
) -> list[Component]:
    """Component summaries of one object's near-zone points (base frame)."""
    if len(points) < 50:
        return []
    up = plane.normal if plane is not None else np.array([0.0, 0.0, 1.0])
    h = points @ up + (plane.offset if plane is not None else 0.0)
    top = float(np.percentile(h, 99.0))
    rim = points[h >= top - rim_band_m]
    if len(rim) < 30:
        return []
    c_rim = rim.mean(axis=0)
    h_center = float(h[h >= top - rim_band_m].mean())  # height of c_rim, where opening centres are placed
    _, _, vt = np.linalg.svd(rim - c_rim, full_matrices=False)
    axis = vt[2] if vt[2] @ up >= 0 else -vt[2]
    e1, e2 = _plane_basis(axis)
    uv = np.column_stack([(rim - c_rim) @ e1, (rim - c_rim) @ e2])
    ij = np.floor(uv / VOXEL_M).astype(np.int64)
    lo = ij.min(axis=0) - 2
    shape = ij.max(axis=0) - lo + 3
    if shape.prod() > 400_000:
        return []
    occ = np.zeros(tuple(shape), dtype=bool)
    occ[ij[:, 0] - lo[0], ij[:, 1] - lo[1]] = True
    occ = ndimage.binary_closing(occ, iterations=1)
    holes = ndimage.binary_fill_holes(occ) & ~occ
    labels, n = ndimage.label(holes)
    out: list[Component] = []
    for k in range(1, n + 1):
        cells = np.argwhere(labels == k)
        if len(cells) < min_opening_voxels:
            continue
        cuv = (cells + lo + 0.5) * VOXEL_M
        comp = _opening(cuv, labels == k, lo, c_rim, e1, e2, axis, points, h, top, len(out), uv, h_center)
        out.extend(comp)
    return out[:16]


def _to_base(uv: FloatArray, c_rim: FloatArray, e1: FloatArray, e2: FloatArray) -> FloatArray:
    out: FloatArray = c_rim + uv[..., 0:1] * e1 + uv[..., 1:2] * e2
    return out


def _key_angle(uv_rim: FloatArray, c: FloatArray, r: float, bins: int = 72, min_depth_m: float = 0.0012) -> float | None:
    """Direction (rad, in the rim plane) of a keyway notch in a bore's rim, or None.

    For each 5° sector around the bore axis, the rim's inner radius is the nearest
    rim point; a 3-sector median removes single-sector dropouts. A notch is a run of
    sectors whose inner radius exceeds the median by ``min_depth_m``; its direction
    is the circular mean of those sectors weighted by their excess.
    """
    rel = uv_rim - c
    dist = np.linalg.norm(rel, axis=1)
    ring = (dist > r - 0.5 * VOXEL_M) & (dist < r + 0.006)
    if ring.sum() < bins:
        return None
    ang = np.arctan2(rel[ring, 1], rel[ring, 0])
    k = ((ang + np.pi) / (2 * np.pi) * bins).astype(int) % bins
    inner = np.full(bins, np.nan)
    np.fmin.at(inner, k, dist[ring])
    if np.isnan(inner).mean() > 0.3:
        return None
    stacked = np.stack([np.roll(inner, -1), inner, np.roll(inner, 1)])
    smooth = np.nanmedian(stacked, axis=0)
    excess = smooth - np.nanmedian(smooth)
    notch = np.nan_to_num(excess, nan=0.0) >= min_depth_m
    if not notch.any() or notch.sum() > bins // 6:
        return None
    centers = -np.pi + (np.arange(bins) + 0.5) * 2 * np.pi / bins
    w = np.where(notch, excess, 0.0)
    return float(np.arctan2((w * np.sin(centers)).sum(), (w * np.cos(centers)).sum()))


def _opening(
    cuv: FloatArray,
    region: npt.NDArray[np.bool_],
    lo: npt.NDArray[np.int64],
    c_rim: FloatArray,
    e1: FloatArray,
    e2: FloatArray,
    axis: FloatArray,
    points: FloatArray,
    h: FloatArray,
    top: float,
    index: int,
    uv_rim: FloatArray,
    h_center: float,
) -> list[Component]:
    centre = cuv.mean(axis=0)
    evals, evecs = np.linalg.eigh(np.cov((cuv - centre).T))
    elong = float(np.sqrt(evals[1] / max(evals[0], 1e-12)))
    if elong < 1.8:
        edge = region & ~ndimage.binary_erosion(region)
        bcells: FloatArray = ((np.argwhere(edge) + lo + 0.5) * VOXEL_M).astype(np.float64)
        c, r = _fit_circle(bcells)
        resid = np.abs(np.linalg.norm(bcells - c, axis=1) - r)
        keep = resid <= VOXEL_M
        if keep.sum() >= 8:
            c, r = _fit_circle(bcells[keep])
        r += 0.5 * VOXEL_M  # boundary voxel centres sit half a voxel inside the opening
        center3 = _to_base(c, c_rim, e1, e2)
        comps = [Component(name=f"bore{index}", kind="bore", center=center3, axis=axis, radius_m=r, n_voxels=len(cuv))]
        key = _key_angle(uv_rim, c, r)
        if key is not None:
            kd = np.cos(key) * e1 + np.sin(key) * e2
            comps[0] = comps[0].model_copy(update={"key_dir": kd})
            comps.append(
                Component(name=f"keyway{index}", kind="keyway", center=_to_base(c + (r + 1.5 * VOXEL_M) * np.array(
                    [np.cos(key), np.sin(key)]), c_rim, e1, e2), axis=axis, key_dir=kd, n_voxels=0)
            )
        # The bore's floor, as the slot's below: the lowest surface seen down the middle of the bore
        # (its walls and the table around the fixture are left out), so rim to floor is its depth.
        rel = points - center3
        radial = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
        inside = (radial < 0.5 * r) & (h < top - 0.003)
        if int(inside.sum()) >= 10:
            floor = float(np.median(h[inside]))
            comps.append(Component(name=f"throat{index}", kind="throat", center=center3 - axis * (h_center - floor),
                                   axis=axis, width_m=2.0 * r, n_voxels=int(inside.sum())))
        return comps
    major = evecs[:, 1]
    minor = evecs[:, 0]
    length_dir = major[0] * e1 + major[1] * e2
    width = float(np.ptp((cuv - centre) @ minor)) + VOXEL_M
    center3 = _to_base(centre, c_rim, e1, e2)
    comps = [Component(name=f"slot{index}", kind="slot", center=center3, axis=length_dir, width_m=width, n_voxels=len(cuv))]
    # Throat: the pocket floor is the lowest surface seen down the middle of the opening
    # (the table around the fixture is lower still, so it is not taken from all points); the
    # throat width is twice the distance from the centre line to the nearest inner wall
    # between the floor and half way up to the rim.
    lateral_dir = minor[0] * e1 + minor[1] * e2
    rel = points - center3
    along = rel @ length_dir
    across = np.abs(rel @ lateral_dir)
    half_len = 0.5 * float(np.ptp((cuv - centre) @ major))
    inside = (np.abs(along) < 0.8 * half_len) & (across < 0.25 * width) & (h < top - 0.003)
    if int(inside.sum()) < 10:
        return comps
    floor = float(np.median(h[inside]))  # depth noise spreads a flat floor by about a millimetre
    band = (h > floor + 0.003) & (h < top - 0.5 * (top - floor)) & (np.abs(along) < 0.8 * half_len)
    lateral = across[band]
    lateral = lateral[lateral < 0.5 * width]
    if len(lateral) >= 10:
        throat_half = float(np.percentile(lateral, 20.0))
        comps.append(
            Component(
                name=f"throat{index}", kind="throat", center=center3 - axis * (h_center - floor),
                axis=length_dir, width_m=2.0 * throat_half, n_voxels=int(len(lateral)),
            )
        )
    return comps


def rib(points: FloatArray, plane: SupportPlane | None, min_proud_m: float = 0.001, min_points: int = 5,
        max_spread_rad: float = 0.45) -> Component | None:
    """A key rib on a round, upright part (a connector plug), or None.

    ``points`` should cover the part from several sides (a rib on the far side is hidden
    from any one view). The top cap (points within 2 mm of the highest surface) gives the
    part's axis position; its lower body (below 60 % of its height, clear of the support)
    is round at the body radius (the median radial distance) except where a rib stands
    proud. Points more than ``min_proud_m`` outside the body radius are the rib's; when
    they bunch in one direction (circular spread under ``max_spread_rad``) their circular
    mean is ``key_dir``, from the axis towards the rib. ``axis`` points up the part.
    """
    if len(points) < 200:
        return None
    up = plane.normal if plane is not None else np.array([0.0, 0.0, 1.0])
    h = points @ up + (plane.offset if plane is not None else 0.0)
    top = float(np.percentile(h, 99.0))
    if top < 0.01:
        return None
    cap = points[h >= top - 0.002]
    if len(cap) < 30:
        return None
    e1, e2 = _plane_basis(up)
    c = cap.mean(axis=0)
    cuv = np.column_stack([(cap - c) @ e1, (cap - c) @ e2])
    ev = np.linalg.eigvalsh(np.cov(cuv.T))
    if ev[0] <= 0 or ev[1] / ev[0] > 1.6:  # the cap is not round: not a cylinder seen end-on
        return None
    band = (h > 0.002) & (h < 0.6 * top)
    rel = points[band] - c
    uv = np.column_stack([rel @ e1, rel @ e2])
    r = np.linalg.norm(uv, axis=1)
    if len(r) < 30:
        return None
    r_body = float(np.median(r))
    out = uv[(r > r_body + min_proud_m) & (r < r_body + 0.006)]
    if len(out) < min_points:
        return None
    ang = np.arctan2(out[:, 1], out[:, 0])
    s, co = float(np.sin(ang).mean()), float(np.cos(ang).mean())
    R = math.hypot(s, co)
    if R <= 0 or math.sqrt(max(-2.0 * math.log(R), 0.0)) > max_spread_rad:
        return None
    key = math.atan2(s, co)
    kd = math.cos(key) * e1 + math.sin(key) * e2
    centre = c - up * (top - float(np.median(h[band])))
    return Component(name="rib0", kind="rib", center=centre + kd * (r_body + min_proud_m), axis=up, key_dir=kd,
                     radius_m=r_body, n_voxels=int(len(out)))


def survey_near(track: Track, points: FloatArray, plane: SupportPlane | None, *, gathered: FloatArray | None,
                fused: Fused | None, holding: bool, fuse_envelopes: bool) -> None:
    """Set ``track``'s components from a near-zone view: ``points`` are this view's, ``gathered``
    and ``fused`` the still part's union of views (None: no union, e.g. a grasped part), ``holding``
    whether the gripper holds a part (then what shows is only what the held part leaves in view)."""
    still = fused is not None and fused.still
    found = analyze(points, plane)
    if not track.grasped and gathered is not None:
        if not found and still and not holding:
            # One noisy frame may leave gaps in a rim 20 cm away, so the opening is not
            # enclosed; the views gathered while the part stays put fill them.
            found = analyze(gathered, plane)
        if not found and fused is not None:
            # The rib from every view's element means, each surface millimetre once: the raw
            # points hold only the newest few views and weigh the side facing the camera most.
            found_rib = rib(fused.centers if fuse_envelopes else gathered, plane)
            found = [found_rib] if found_rib is not None else []
        if not found and still:
            # Nothing seen now on a part that has not moved (a held part over the bore
            # hides its rim): what the earlier views found still holds.
            found = track.components
    track.components = found
    track.components_at = track.envelope.mean.copy() if found else None
    track.surveyed = bool(found) and (track.surveyed or not holding)


def keep_while_still(track: Track) -> None:
    """After a mid- or far-zone view: such a view cannot refine near-zone components, but while the
    object stays where they were measured they still hold (a slot surveyed before the pick)."""
    if track.components_at is None or float(np.linalg.norm(
            track.envelope.mean[:2] - track.components_at[:2])) > COMPONENTS_STILL_M:
        track.components, track.components_at, track.surveyed = [], None, False
