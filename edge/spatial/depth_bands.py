"""The depth-outlier denoiser of ray registration (:mod:`progvlm.edge.spatial.registration`).

A segment's depths along its rays cluster around their median; a return farther
than ``max(mad_k · 1.4826 · MAD, depth_band_m)`` from it is a mixed pixel at a
silhouette edge or a return from behind the object, and is dropped before the
rays are registered to space elements.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.config import RegistrationConfig
from progvlm.edge.spatial.projection import DepthArray

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


def depth_inliers_by_segment(
    depth: DepthArray, owner: IntArray, n_segments: int, config: RegistrationConfig, sample: int = 512
) -> npt.NDArray[np.bool_]:
    """Rays whose depth is within their own segment's robust depth band (median ± band, see the module).

    ``owner`` must be grouped (each segment's rays together, segments in ascending order).
    """
    return depth_inliers_in_bounds(depth, np.searchsorted(owner, np.arange(n_segments + 1)), config, sample)


def depth_inliers_in_bounds(
    depth: DepthArray, bounds: IntArray, config: RegistrationConfig, sample: int = 512
) -> npt.NDArray[np.bool_]:
    """:func:`depth_inliers_by_segment` for rays grouped by segment, segment ``k`` being
    ``depth[bounds[k]:bounds[k + 1]]``."""
    med, band = depth_bands(depth, bounds, config, sample)
    counts = bounds[1:] - bounds[:-1]
    dev = depth - np.repeat(med, counts)
    np.abs(dev, out=dev)
    out: npt.NDArray[np.bool_] = dev <= np.repeat(band, counts)
    return out


def depth_bands(
    depth: DepthArray, bounds: IntArray, config: RegistrationConfig, sample: int = 512
) -> tuple[FloatArray, FloatArray]:
    """Each segment's median depth and the half-width of its inlier band (0 and ``depth_band_m``
    for a segment with no rays); segment ``k`` is ``depth[bounds[k]:bounds[k + 1]]``.

    The median and MAD come from every ``max(n // sample, 1)``-th ray of each segment (a few
    hundred: robust statistics need no more, and the sorts are the costly part). The samples
    are laid out one segment a row in an ``inf``-padded table, so both order statistics are
    one row-wise ``np.sort`` each, exact (a sort of float keys
    offset per segment could round a value by an ulp), and the sample is picked by
    multiplies, not a modulo over every ray (integer division is the slowest numpy loop).
    Up to ``_LOOP_SEGMENTS`` segments, a loop of two sorts per segment is cheaper than the
    table's two dozen calls, and gives the same values (:func:`_depth_bands_looped`).
    """
    n = len(bounds) - 1
    if n <= _LOOP_SEGMENTS:
        return _depth_bands_looped(depth, bounds.tolist(), config, sample)
    rows = np.arange(n)
    starts = bounds[:-1]
    counts = bounds[1:] - starts
    step = counts // sample
    np.maximum(step, 1, out=step)
    subsampled = int(step.max(initial=1)) > 1
    s_counts = (counts + step - 1) // step if subsampled else counts
    width = max(int(s_counts.max(initial=1)), 1)
    s_starts = np.cumsum(s_counts) - s_counts
    i = np.arange(int(s_counts.sum()))
    # Sample j of segment k is ray starts[k] + j·step[k], and goes to cell k·width + j.
    vals = depth[i * np.repeat(step, s_counts) + np.repeat(starts - s_starts * step, s_counts)] if subsampled else depth
    table = np.full(n * width, np.inf)
    table[i + np.repeat(rows * width - s_starts, s_counts)] = vals
    grid = table.reshape(n, width)
    grid.sort(axis=1)
    empty = s_counts == 0
    lo = np.where(empty, 0, rows * width + (s_counts - 1) // 2)
    hi = np.where(empty, 0, rows * width + s_counts // 2)
    med = np.where(empty, 0.0, 0.5 * (table[lo] + table[hi]))
    grid -= med[:, None]
    np.abs(grid, out=grid)
    grid.sort(axis=1)
    mad = np.where(empty, 0.0, 0.5 * (table[lo] + table[hi]))
    band: FloatArray = np.maximum(config.mad_k * 1.4826 * mad, config.depth_band_m)
    return med, band


_LOOP_SEGMENTS = 16


def _depth_bands_looped(
    depth: DepthArray, bounds: list[int], config: RegistrationConfig, sample: int
) -> tuple[FloatArray, FloatArray]:
    """:func:`depth_bands` one segment at a time: the same samples, order statistics and arithmetic
    (the median of two float32 middles summed in float64, deviations taken in float64)."""
    n = len(bounds) - 1
    med, mad = np.zeros(n), np.zeros(n)
    scale = config.mad_k * 1.4826
    for k in range(n):
        a, b = bounds[k], bounds[k + 1]
        if b == a:
            continue
        sample_k = depth[a:b:max((b - a) // sample, 1)]
        m = len(sample_k)
        srt = np.sort(sample_k)
        med_k = 0.5 * (float(srt[(m - 1) // 2]) + float(srt[m // 2]))
        dev = np.abs(np.subtract(sample_k, med_k, dtype=np.float64))
        dev.sort()
        med[k], mad[k] = med_k, 0.5 * (dev[(m - 1) // 2] + dev[m // 2])
    band: FloatArray = np.maximum(scale * mad, config.depth_band_m)
    return med, band
