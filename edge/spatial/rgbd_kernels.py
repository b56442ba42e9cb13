"""Compiled per-pixel passes of the ``rgbd`` segmenter (:mod:`~progvlm.edge.spatial.rgbd_masks`).

Why compiled: each pass is a few dozen operations per pixel over 307 k pixels. Written as numpy,
every operation is a full-image temporary (the CIELAB conversion alone made ten), and a frame
cost about a second on the edge CPU; fused into one loop per pass it is a few milliseconds. The
formulas are :mod:`~progvlm.edge.spatial.colour`'s (the tests hold the two equal).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.colour import LAB_EPS, LINEAR_LUT, M_XYZ, WHITE_D65
from progvlm.edge.spatial.jit import njit

FloatArray = npt.NDArray[np.float64]
_M_NORM = np.ascontiguousarray(M_XYZ / WHITE_D65[:, None])
_LUT = np.ascontiguousarray(LINEAR_LUT)


@njit
def _f(t: float) -> float:
    return np.cbrt(t) if t > LAB_EPS else t / (3 * (6.0 / 29.0) ** 2) + 4.0 / 29.0


@njit
def pixel_classes(rgb: npt.NDArray[np.uint8], depth: FloatArray, rays: FloatArray, n_cam: FloatArray, d_cam: float,
                  plane_m: float, noise_per_m2: float, edge_rel: float, delta_e: float, cos_shade: float,
                  lab_support: FloatArray) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Per pixel: above the support band, on an edge between two pixels above it (a depth jump or a
    paint boundary; see :mod:`~progvlm.edge.spatial.rgbd_masks`), and support (valid depth inside
    the band or behind it). In the upper half of the band, a pixel whose colour is further than
    ``delta_e`` from the support's (``lab_support``) is above it too: a thin plate on the table.
    Colour is converted only there and above the band: most of a view is table."""
    h, w = depth.shape
    lab = np.empty((h, w, 3))
    unit = np.empty((h, w, 3))
    above = np.zeros((h, w), dtype=np.bool_)
    support = np.zeros((h, w), dtype=np.bool_)
    edge = np.zeros((h, w), dtype=np.bool_)
    for v in range(h):
        for u in range(w):
            i = v * w + u
            z = depth[v, u]
            if z <= 0:
                continue
            height = (rays[i, 0] * n_cam[0] + rays[i, 1] * n_cam[1] + rays[i, 2] * n_cam[2]) * z + d_cam
            band = plane_m + noise_per_m2 * z * z
            if height <= 0.5 * band:
                support[v, u] = True
                continue  # colour matters only between pixels that may belong to a component
            r, g, b = _LUT[rgb[v, u, 0]], _LUT[rgb[v, u, 1]], _LUT[rgb[v, u, 2]]
            x = _f(_M_NORM[0, 0] * r + _M_NORM[0, 1] * g + _M_NORM[0, 2] * b)
            y = _f(_M_NORM[1, 0] * r + _M_NORM[1, 1] * g + _M_NORM[1, 2] * b)
            zz = _f(_M_NORM[2, 0] * r + _M_NORM[2, 1] * g + _M_NORM[2, 2] * b)
            lab[v, u, 0], lab[v, u, 1], lab[v, u, 2] = 116.0 * y - 16.0, 500.0 * (x - y), 200.0 * (y - zz)
            if height <= band:
                d0 = lab[v, u, 0] - lab_support[0]
                d1 = lab[v, u, 1] - lab_support[1]
                d2 = lab[v, u, 2] - lab_support[2]
                if d0 * d0 + d1 * d1 + d2 * d2 <= delta_e * delta_e:
                    support[v, u] = True
                    continue
            above[v, u] = True
            r, g, b = r + 1e-3, g + 1e-3, b + 1e-3
            norm = np.sqrt(r * r + g * g + b * b)
            unit[v, u, 0], unit[v, u, 1], unit[v, u, 2] = r / norm, g / norm, b / norm
    de2 = delta_e * delta_e
    for v in range(h):
        for u in range(w):
            if not above[v, u]:
                continue
            za = depth[v, u]
            for dv, du in ((0, 1), (1, 0)):
                vb, ub = v + dv, u + du
                if vb >= h or ub >= w or not above[vb, ub]:
                    continue
                zb = depth[vb, ub]
                if abs(za - zb) > edge_rel * max(za, zb):
                    if zb >= za:  # the farther pixel is the edge: an occluder keeps its silhouette
                        edge[vb, ub] = True
                    else:
                        edge[v, u] = True
                    continue
                d0 = lab[v, u, 0] - lab[vb, ub, 0]
                d1 = lab[v, u, 1] - lab[vb, ub, 1]
                d2 = lab[v, u, 2] - lab[vb, ub, 2]
                if d0 * d0 + d1 * d1 + d2 * d2 > de2:
                    cos = unit[v, u, 0] * unit[vb, ub, 0] + unit[v, u, 1] * unit[vb, ub, 1] + unit[v, u, 2] * unit[vb, ub, 2]
                    if cos < cos_shade:
                        edge[vb, ub] = True
    return above, edge, support


@njit
def fill_edges(labels: npt.NDArray[np.int32], depth: FloatArray, above: npt.NDArray[np.bool_], edge_rel: float,
               rounds: int) -> None:
    """In place: an unlabelled pixel above the support takes a 4-neighbour's label (the first labelled
    one, in the order up, down, left, right, of the previous round) whose depth agrees within ``edge_rel``."""
    h, w = labels.shape
    for _ in range(rounds):
        prev = labels.copy()
        for v in range(h):
            for u in range(w):
                if prev[v, u] != 0 or not above[v, u]:
                    continue
                z = depth[v, u]
                for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    vb, ub = v + dv, u + du
                    if 0 <= vb < h and 0 <= ub < w and prev[vb, ub] > 0 and abs(depth[vb, ub] - z) <= edge_rel * z:
                        labels[v, u] = prev[vb, ub]
                        break


@njit
def component_sums(labels: npt.NDArray[np.int32], rays: FloatArray, depth: FloatArray, T_ee_cam: FloatArray,
                   hand_center: FloatArray, hand_half: FloatArray, n_labels: int) -> tuple[FloatArray, FloatArray]:
    """Per label 0..n_labels: ``(count, pixels in the hand box)`` and the sums of camera-frame x, y, z,
    x² + y² + z² and tool-frame x, y, z of its pixels (shape (n + 1, 7))."""
    h, w = labels.shape
    counts = np.zeros((n_labels + 1, 2))
    sums = np.zeros((n_labels + 1, 7))
    for v in range(h):
        for u in range(w):
            k = labels[v, u]
            if k <= 0:
                continue
            i = v * w + u
            z = depth[v, u]
            x, y, zc = rays[i, 0] * z, rays[i, 1] * z, rays[i, 2] * z
            e0 = T_ee_cam[0, 0] * x + T_ee_cam[0, 1] * y + T_ee_cam[0, 2] * zc + T_ee_cam[0, 3]
            e1 = T_ee_cam[1, 0] * x + T_ee_cam[1, 1] * y + T_ee_cam[1, 2] * zc + T_ee_cam[1, 3]
            e2 = T_ee_cam[2, 0] * x + T_ee_cam[2, 1] * y + T_ee_cam[2, 2] * zc + T_ee_cam[2, 3]
            counts[k, 0] += 1
            if (abs(e0 - hand_center[0]) <= hand_half[0] and abs(e1 - hand_center[1]) <= hand_half[1]
                    and abs(e2 - hand_center[2]) <= hand_half[2]):
                counts[k, 1] += 1
            sums[k, 0] += x
            sums[k, 1] += y
            sums[k, 2] += zc
            sums[k, 3] += x * x + y * y + zc * zc
            sums[k, 4] += e0
            sums[k, 5] += e1
            sums[k, 6] += e2
    return counts, sums
