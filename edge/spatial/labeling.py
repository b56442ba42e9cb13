"""Labels for segments: which are task objects, and what they are called.

A :class:`Labeler` sees each segment's appearance and geometry and the task
instruction, and returns one :class:`Label` per segment. The offline default,
:class:`AttributeLabeler`, reads the instruction's referring phrases
(:mod:`progvlm.common.phrases`: "the small blue hex nut", "the round hole in the
white block on the left") and matches what their words say against what is
measured of each segment: colour in CIELAB against the colour name's survey
colour, the footprint's cross-section (elongation, how much of its bounding box
it fills), a hole open to the top, height against width, graspable width for a
held part, and size and position relative to the other candidates. No size of
any particular part is assumed: a noun outside the vocabulary still names the
segment that best fits its other words. A VLM labeler driven by the cloud plugs
in through the same interface, registered in :data:`LABELERS`.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from progvlm.common.phrases import Phrase, instruction_phrases
from progvlm.common.registry import Registry
from progvlm.common.vocabulary import COLOUR_LAB, srgb_to_lab
from progvlm.edge.spatial.jit import njit
from scipy.optimize import linear_sum_assignment
from scipy.spatial import ConvexHull, QhullError

FloatArray = npt.NDArray[np.float64]

DISTRACTOR = "distractor"
LABEL_MAX_CHARS = 128
"""``SceneObject.label``'s limit on the wire: a longer phrase is cut (it then resolves by its words)."""


@dataclass(frozen=True)
class SegmentFeatures:
    """What a labeler may know about one segment (no ground truth)."""

    index: int
    mean_rgb: tuple[float, float, float]
    """Mean colour, 0-255."""
    length_m: float
    width_m: float
    """Footprint on the support plane: extents along its principal axes, length ≥ width."""
    height_m: float
    """Highest point above the support plane (or the vertical extent if there is none)."""
    center: tuple[float, float, float]
    """Centre of the registered points, base frame (for "left"/"right")."""
    n_pixels: int
    truncated: bool = False
    """The segment touches the image border: its length is a lower bound."""
    fill: float = -1.0
    """The footprint's convex hull area over its smallest enclosing box: 1 for a square or rectangle,
    pi/4 for a circle, about 0.75-0.87 for a hexagon or a D; -1 unknown."""
    hole: float = -1.0
    """0-1: how empty or sunk the middle of the footprint is below its top (a ring, a bored block);
    -1 unknown."""
    top_width: float = -1.0
    """The top band's width over the footprint's (both across the footprint's minor axis): near 1
    for a prism, small for a pin standing on a plate (a post); -1 unknown."""

    @property
    def elongation(self) -> float:
        return self.length_m / max(self.width_m, 1e-4)


def describe(
    index: int, points: FloatArray, rgb: npt.NDArray[np.uint8], up: FloatArray, up_offset: float | None, n_pixels: int
) -> SegmentFeatures:
    """Colour statistics and footprint dimensions of one segment's registered points."""
    mean_rgb = tuple(float(c) for c in rgb.reshape(-1, 3).mean(axis=0)) if len(rgb) else (0.0, 0.0, 0.0)
    h = points @ up + (up_offset if up_offset is not None else -float((points @ up).min()))
    flat = points - np.outer(points @ up, up)
    centred = flat - flat.mean(axis=0)
    if len(points) >= 3:
        _, vecs = np.linalg.eigh(centred.T @ centred)  # in-plane principal axes: the two largest
        ext = np.ptp(centred @ vecs[:, 1:], axis=0)
    else:
        ext = np.zeros(2)
    centre = points.mean(axis=0) if len(points) else np.zeros(3)
    fill, hole, top_width = footprint_form(points, up)
    return SegmentFeatures(
        index, mean_rgb, float(max(ext)), float(min(ext)), float(h.max()) if len(h) else 0.0,  # type: ignore[arg-type]
        (float(centre[0]), float(centre[1]), float(centre[2])), n_pixels, fill=fill, hole=hole, top_width=top_width,
    )


HOLE_CORE = 0.15
"""Radius of the footprint's middle, as a fraction of its width, where :func:`footprint_form` looks
for a hole (inside any bore a fixture's walls leave, for walls up to a third of its width)."""
HOLE_CORE_SPACINGS = 2.0
"""... and at least this many sample spacings (the square root of the footprint's area per
point): a disc a cell or two of the sampling lattice across holds 0-3 points by where the lattice
falls (a 12 cm bar's solid top from the home view read 0.6 empty); at two spacings a lattice puts
0.8-1.1 of the expected count in it, wherever it falls."""
HOLE_CORE_MAX = 0.25
"""... but never wider than this fraction of the footprint's width (inside a slot's opening between
its walls); a disc held there by a coarse lattice expects few points and its reading is weighed as such."""
HOLE_EVIDENCE = 8.0
"""Points a solid top would put in that middle for the hole reading to count in full: randomly
scattered samples leave a solid top's count at half of that or less about one time in ten, at
half of 3 about one time in two."""


def footprint_form(points: FloatArray, up: FloatArray) -> tuple[float, float, float]:
    """``(fill, hole, top_width)`` of one segment's points (see :class:`SegmentFeatures`): the
    flattened footprint's convex hull against its smallest enclosing box; how few of the points in
    its middle reach the top band, against how many a solid top of the same density would put
    there; and the top band's width against the footprint's."""
    if len(points) < 8:
        return -1.0, -1.0, -1.0
    h = points @ up
    flat = points - np.outer(h, up)
    centred = flat - flat.mean(axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    uv = centred @ vecs[:, 1:]
    try:
        hull = ConvexHull(uv)
    except QhullError:
        return -1.0, -1.0, -1.0
    area = float(hull.volume)  # 2-D hull: "volume" is the area
    # The smallest box around the hull has a side along one of its edges (rotating calipers; the
    # principal axes of a square or a hexagon are arbitrary, so they cannot give its box).
    corners = uv[hull.vertices]
    edges = np.diff(np.vstack([corners, corners[:1]]), axis=0)
    dirs = edges / np.maximum(np.linalg.norm(edges, axis=1, keepdims=True), 1e-12)
    along, across = corners @ dirs.T, corners @ np.column_stack([-dirs[:, 1], dirs[:, 0]]).T
    areas = np.ptp(along, axis=0) * np.ptp(across, axis=0)
    box = float(areas.min())
    fill = min(area / box, 1.0) if box > 0 else -1.0
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    ext = hi - lo
    mid = 0.5 * (lo + hi)
    top, span = float(h.max()), float(np.ptp(h))
    high = h >= top - 0.25 * span
    # A solid top would put this many of the top band's points in the middle disc: the band's own
    # density over its own hull (a bore's rim or a post's tip may be a small part of the footprint).
    try:
        top_area = float(ConvexHull(uv[high]).volume) if high.sum() >= 3 else 0.0
    except QhullError:
        top_area = 0.0
    spacing = math.sqrt(area / len(uv))  # over the whole footprint: an opening in the top has floor points
    r = min(max(HOLE_CORE * float(ext.min()), HOLE_CORE_SPACINGS * spacing), HOLE_CORE_MAX * float(ext.min()))
    # Along a long footprint the middle is searched at three discs, their counts pooled (three
    # times the points a lone disc expects, so a sampling gap under one reads as no hole). The
    # side discs stay inside any opening the walls leave (walls up to a third of the width at
    # the ends too): a compact footprint is searched at its centre only.
    major = 1 - int(np.argmin(ext))
    reach = max(0.0, 0.5 * float(ext[major]) - float(ext.min()) / 3.0 - r)
    step = np.zeros(2)
    step[major] = 0.5 * reach
    centres = [mid] if reach < 4.0 * r else [mid - step, mid, mid + step]  # apart: they do not overlap
    core = np.zeros(len(uv), dtype=bool)
    for c in centres:
        core |= np.sum((uv - c) ** 2, axis=1) <= r * r
    core_area = math.pi * r * r * len(centres)
    minor = int(np.argmin(ext))
    top_width = float(np.ptp(uv[high, minor]) / max(float(ext[minor]), 1e-9)) if high.sum() >= 3 else -1.0
    expected = float(high.sum()) * core_area / max(top_area, core_area)
    if expected <= 0.0:
        return fill, -1.0, top_width
    hole = float(np.clip(1.0 - float((core & high).sum()) / expected, 0.0, 1.0))
    if expected >= HOLE_EVIDENCE:
        return fill, hole, top_width
    # Fewer points expected in the middle than that: sampling (pixel strides, voxels, scattered
    # returns) leaves so small a count empty by chance, so an empty middle says nothing, but it
    # never fills one by chance: top points found there are evidence of a solid top, in proportion
    # to how many were expected (a 14 mm plug's top seen from 20 cm: about seven).
    if hole >= 0.5:
        return fill, -1.0, top_width
    return fill, 0.5 + (hole - 0.5) * expected / HOLE_EVIDENCE, top_width


def describe_segments(
    points: FloatArray, rgb: npt.NDArray[np.uint8], bounds: npt.NDArray[np.intp], up: FloatArray,
    up_offset: float | None, n_pixels: Sequence[int], first_index: int = 0, truncated: Sequence[bool] | None = None,
) -> list[SegmentFeatures]:
    """:func:`describe` for many segments at once: segment ``k`` is ``points[bounds[k]:bounds[k+1]]``
    (each with at least 3 points), in one compiled pass a segment (:func:`_segment_features`); the
    features leave as Python floats in one ``tolist`` each. ``truncated[k]`` fills the feature's flag
    (so the caller need not ``dataclasses.replace`` each one)."""
    mean_rgb, length, width, top, centre = (col.tolist() for col in _segment_features(
        np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(rgb, dtype=np.uint8),
        np.ascontiguousarray(bounds, dtype=np.intp), np.asarray(up, dtype=np.float64),
        0.0 if up_offset is None else float(up_offset), up_offset is not None))
    cut = [False] * len(length) if truncated is None else [bool(t) for t in truncated]
    up_v = np.asarray(up, dtype=np.float64)
    forms = [footprint_form(points[bounds[k]:bounds[k + 1]], up_v) for k in range(len(length))]
    return [
        SegmentFeatures(first_index + k, tuple(rgb_k), length[k], width[k], top[k], tuple(centre[k]),
                        int(n_pixels[k]), cut[k], *forms[k])
        for k, rgb_k in enumerate(mean_rgb)
    ]


@njit
def _segment_features(points: FloatArray, rgb: npt.NDArray[np.uint8], bounds: npt.NDArray[np.intp], up: FloatArray,
                      up_offset: float, on_plane: bool
                      ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per segment: mean colour, footprint length and width (extents along the two largest principal
    axes of the points flattened onto the plane normal to ``up``), top height (above the plane with
    ``on_plane``, else above the segment's lowest point) and centre."""
    n_seg = len(bounds) - 1
    mean_rgb, centre = np.zeros((n_seg, 3)), np.zeros((n_seg, 3))
    length, width, top = np.zeros(n_seg), np.zeros(n_seg), np.zeros(n_seg)
    ux, uy, uz = up[0], up[1], up[2]
    for k in range(n_seg):
        a, b = bounds[k], bounds[k + 1]
        n = b - a
        # pass 1: sums, the flattened points' mean, the height range (scalars: no temporaries)
        sr = sg = sb = sx = sy = sz = fx = fy = fz = 0.0
        h_lo, h_hi = np.inf, -np.inf
        for i in range(a, b):
            x, y, z = points[i, 0], points[i, 1], points[i, 2]
            h = x * ux + y * uy + z * uz
            sr += rgb[i, 0]
            sg += rgb[i, 1]
            sb += rgb[i, 2]
            sx += x
            sy += y
            sz += z
            fx += x - h * ux
            fy += y - h * uy
            fz += z - h * uz
            h_lo, h_hi = min(h_lo, h), max(h_hi, h)
        mean_rgb[k, 0], mean_rgb[k, 1], mean_rgb[k, 2] = sr / n, sg / n, sb / n
        centre[k, 0], centre[k, 1], centre[k, 2] = sx / n, sy / n, sz / n
        mx, my, mz = fx / n, fy / n, fz / n
        top[k] = h_hi + up_offset if on_plane else h_hi - h_lo
        # pass 2: the flattened points' scatter
        cxx = cxy = cxz = cyy = cyz = czz = 0.0
        for i in range(a, b):
            x, y, z = points[i, 0], points[i, 1], points[i, 2]
            h = x * ux + y * uy + z * uz
            dx, dy, dz = x - h * ux - mx, y - h * uy - my, z - h * uz - mz
            cxx += dx * dx
            cxy += dx * dy
            cxz += dx * dz
            cyy += dy * dy
            cyz += dy * dz
            czz += dz * dz
        _, V = np.linalg.eigh(np.array([[cxx, cxy, cxz], [cxy, cyy, cyz], [cxz, cyz, czz]]))
        # pass 3: extents along the two largest axes (in-plane: the flattening zeroes the third)
        lo1 = lo2 = np.inf
        hi1 = hi2 = -np.inf
        for i in range(a, b):
            x, y, z = points[i, 0], points[i, 1], points[i, 2]
            h = x * ux + y * uy + z * uz
            dx, dy, dz = x - h * ux - mx, y - h * uy - my, z - h * uz - mz
            q1 = dx * V[0, 1] + dy * V[1, 1] + dz * V[2, 1]
            q2 = dx * V[0, 2] + dy * V[1, 2] + dz * V[2, 2]
            lo1, hi1, lo2, hi2 = min(lo1, q1), max(hi1, q1), min(lo2, q2), max(hi2, q2)
        length[k], width[k] = max(hi1 - lo1, hi2 - lo2), min(hi1 - lo1, hi2 - lo2)
    return mean_rgb, length, width, top, centre


@dataclass(frozen=True)
class Label:
    category: str
    """Noun phrase naming the object ("red truss bar"), or ``"distractor"``."""
    task_relevant: bool
    score: float = 1.0
    """Confidence in this label, 0-1: a phrase's match score, or for a distractor one minus the best
    score any phrase had (a segment that nearly matched is weak evidence of being a distractor), 0
    for a distractor cut by the image border."""


class Labeler(abc.ABC):
    """Contract: ``len(label(features, instruction)) == len(features)``, in the same order."""

    name: str = "labeler"

    @abc.abstractmethod
    def label(self, features: Sequence[SegmentFeatures], instruction: str) -> list[Label]:
        """One label per segment."""


LABELERS: Registry[Labeler] = Registry("labeler", Labeler)
LABELERS.register("attributes", "progvlm.edge.spatial.labeling:AttributeLabeler")

# --- segment attributes -------------------------------------------------------------

MAX_GRASP_WIDTH_M = 0.08
"""The gripper's widest opening (Franka Hand): a held part must be narrower somewhere."""
ELONGATED = 2.0
"""Length over width above which a footprint reads as long and narrow ("bar", "slot")."""
RECT_ELONGATION = 1.35
"""Length over width above which a cross-section reads as rectangular rather than square or round."""
SQUARE_FILL = 0.9
"""Hull fill above which a compact footprint reads as square (a circle fills pi/4 ~ 0.79)."""


HOLE_STEP = 0.5
"""Hole reading (the fraction of the footprint's middle found empty) at which "has a hole" and
"solid" are equally likely."""
HOLE_SOFT = 0.1
"""How soft that step is: a reading 0.2 from it is 7:1 odds."""


def _sig(x: FloatArray | float, edge: float, soft: float) -> FloatArray:
    return 1.0 / (1.0 + np.exp(-np.clip((np.asarray(x, dtype=np.float64) - edge) / soft, -30.0, 30.0)))


def _lab_table() -> tuple[list[str], FloatArray]:
    names = sorted(COLOUR_LAB)
    return names, np.array([COLOUR_LAB[n] for n in names])


_NAMES, _NAME_LAB = _lab_table()
COLOUR_SOFT = 8.0
"""Colour distance (weighted CIELAB units, about one just-noticeable step per 2) by which a colour
word may be worse than the best word for a segment's colour before its score falls by 1/e."""


SHADE_RANGE = (0.6, 1.1)
"""Cube roots of the light a surface may get against the colour name's (a fifth to 1.3 times):
the range of shading over which a surface keeps a chromatic colour name."""
ACHROMATIC_CHROMA = 10.0
"""CIELAB chroma below which a colour name is achromatic (white, grey, silver, black): such names
differ only in lightness, so they are taken as they are, with no shading."""
_LAB_BLACK = np.array([-16.0, 0.0, 0.0])
"""Where CIELAB's cube-root branch puts zero light: a surface under ``g`` times the light has
``Lab - _LAB_BLACK`` scaled by the cube root of ``g``."""
_LAB_WEIGHTS = np.array([0.5, 1.0, 1.0])
"""Lightness weighted by half against the chromatic axes."""


def colour_similarity(rgb: tuple[float, float, float], name: str) -> float:
    """How well a colour word names a 0-255 sRGB colour (0-1): 1 when it is the nearest of the
    vocabulary's colour names in CIELAB, each name taken at the shading (within
    :data:`SHADE_RANGE`) that brings it closest, falling with how much farther it is than the
    nearest."""
    return float(_colour_scores(np.array([srgb_to_lab(rgb)]), name)[0])


def _shaded_distances(lab: FloatArray) -> FloatArray:
    """(segments, names): weighted CIELAB distance from each segment's colour to each colour name's
    shading line (the name's colour under less or more light, :data:`SHADE_RANGE`). A segment's mean
    colour takes in its shaded sides: a blue bar's read (24, 53, 147), nearer the survey's "indigo"
    than its "blue" though of blue's hue; under a shade it is nearest "blue". Achromatic names are
    not shaded (:data:`ACHROMATIC_CHROMA`)."""
    x = (lab - _LAB_BLACK) * _LAB_WEIGHTS
    n = (_NAME_LAB - _LAB_BLACK) * _LAB_WEIGHTS
    chromatic = np.hypot(_NAME_LAB[:, 1], _NAME_LAB[:, 2]) >= ACHROMATIC_CHROMA
    lo, hi = np.where(chromatic, SHADE_RANGE[0], 1.0), np.where(chromatic, SHADE_RANGE[1], 1.0)
    s = np.clip((x @ n.T) / np.sum(n * n, axis=1)[None, :], lo, hi)  # the best shading per pair
    d: FloatArray = np.linalg.norm(x[:, None, :] - s[:, :, None] * n[None, :, :], axis=2)
    return d


def _colour_scores(lab: FloatArray, name: str) -> FloatArray:
    d = _shaded_distances(lab)
    mine = d[:, _NAMES.index(name)]
    scores: FloatArray = np.exp(-(mine - d.min(axis=1)) / COLOUR_SOFT)
    return scores


def _shape_scores(elong: FloatArray, fill: FloatArray, shape: str) -> FloatArray:
    known = fill >= 0.0
    rect = _sig(elong, RECT_ELONGATION, 0.1)
    if shape == "rectangular":
        return rect
    square = _sig(fill, SQUARE_FILL, 0.03)
    if shape == "square":
        return np.where(known, (1.0 - rect) * square, 1.0 - rect)
    if shape in ("round", "hexagonal", "d-shaped", "keyed"):
        return np.where(known, (1.0 - rect) * (1.0 - square), 1.0 - rect)
    return np.ones_like(elong)


class AttributeLabeler(Labeler):
    """Offline labeler: the instruction's referring phrases against measured segment attributes."""

    name = "attributes"

    def __init__(self, min_score: float = 0.15, floor: float = 0.1) -> None:
        self.min_score = min_score
        self.floor = floor
        """The least a single cue (a shape word, a noun's form) leaves of a score: each is measured
        noisily, so no one cue rules a segment out alone."""

    def score(self, features: Sequence[SegmentFeatures], phrase: Phrase) -> FloatArray:
        """The phrase's score (0-1) for each segment."""
        return self._score(list(features), phrase)

    def _score(self, feats: list[SegmentFeatures], p: Phrase) -> FloatArray:
        n = len(feats)
        length = np.array([f.length_m for f in feats])
        width = np.array([f.width_m for f in feats])
        height = np.array([f.height_m for f in feats])
        fill = np.array([f.fill for f in feats])
        hole = np.array([f.hole for f in feats])
        top_width = np.array([f.top_width for f in feats])
        cut = np.array([f.truncated for f in feats], dtype=bool)
        elong = length / np.maximum(width, 1e-4)
        out = np.ones(n)

        def cue(x: FloatArray) -> None:
            out[:] *= self.floor + (1.0 - self.floor) * x

        m = p.meaning
        if p.colour is not None:
            lab = np.array([srgb_to_lab(f.mean_rgb) for f in feats]).reshape(-1, 3)
            out *= np.maximum(_colour_scores(lab, p.colour), 0.01)
        if p.role == "part":  # a held part is narrower than the open gripper somewhere
            out *= 1.0 - _sig(width, MAX_GRASP_WIDTH_M, 0.003)
        if m is not None:
            if m.hole is not None:
                # A footprint cut by the image border has its middle elsewhere than the part's: an
                # empty middle there may be the border or an occluder (a held part seen between the
                # fingers reads empty), so it is no evidence of a hole; a full one is still a solid top.
                # The reading is a fraction of the middle found empty; sampling leaves a solid top
                # 0.1-0.3 empty and an opening 0.6-1: the cue is a soft step between them, so a
                # solid bar's 0.1 does not leave it a plausible slot.
                read = _sig(np.where(cut, np.minimum(hole, 0.5), hole), HOLE_STEP, HOLE_SOFT)
                cue(np.where(hole >= 0.0, read if m.hole else 1.0 - read, 0.5))
            if m.elongated:
                cue(_sig(elong, ELONGATED, 0.3))
            elif m.elongated is False or m.tall:
                cue(1.0 - _sig(elong, ELONGATED, 0.3))
            if m.tall:  # a pin standing up from its footprint (on a plate or alone)
                spire = np.maximum(_sig(height / np.maximum(width, 1e-4), 1.0, 0.2),
                                   np.where(top_width >= 0.0, 1.0 - _sig(top_width, 0.6, 0.08), 0.0))
                cue(spire)
            elif m.role == "part" and m.hole is False:  # a solid part's top is as wide as it is
                cue(np.where(top_width >= 0.0, _sig(top_width, 0.6, 0.08), 1.0))
        if p.shape is not None and not (m is not None and m.elongated):  # a bar's shape word is its section
            cue(_shape_scores(elong, fill, p.shape))
        plausible = out > self.min_score
        if p.size != 0 and n > 1 and plausible.sum() > 1:
            # "long"/"tall"/"small" compare the plausible parts in view; a part cut by the image
            # border is at least as long as it looks, so it sets no reference and cannot look short.
            tall = m is not None and bool(m.tall)
            dim = height if tall else length
            lower_bound = cut & (not tall)  # a cut part's length is a lower bound (its height is not)
            whole = plausible & ~lower_bound
            if whole.any():
                # Each is compared with the other plausible whole ones: the one that is larger (or
                # smaller) than all of them keeps its score, the others lose by how much they are not.
                # The reference is the largest (smallest) other, not their median: with a long and a
                # short bar and a barely plausible stub in view, the median of the short bar's rivals
                # is about its own length, and it scored as long as the long one.
                others = [whole & (np.arange(n) != k) for k in range(n)]
                pick = np.max if p.size > 0 else np.min
                refs = np.array([float(pick(dim[o])) if o.any() else float(dim[k]) for k, o in enumerate(others)])
                rel = np.clip(p.size * (dim - refs) / np.maximum(refs, 1e-3) * 4.0, -3.0, 3.0)
                rel = np.where(lower_bound, np.maximum(rel, 0.0) if p.size > 0 else np.minimum(rel, 0.0), rel)
                out *= np.minimum(1.0, 2.0 / (1.0 + np.exp(-rel)))
                plausible = out > self.min_score
        if p.position is not None:
            # "left"/"right"/"nearest" compare the plausible parts in view; a lone one is judged by its
            # own side of the robot (x: its distance ahead of the base), not promoted by having no rival.
            axis, sign = p.position
            pos = np.array([f.center[axis] for f in feats])
            many = plausible.sum() > 1
            ref_pos = float(np.median(pos[plausible])) if many else (0.0 if axis == 1 else float(np.median(pos)))
            scale = 0.02 if many else 0.05
            out *= 1.0 / (1.0 + np.exp(-np.clip(sign * (pos - ref_pos) / scale, -30.0, 30.0)))
        return out

    def label(self, features: Sequence[SegmentFeatures], instruction: str) -> list[Label]:
        labels = [Label(DISTRACTOR, False, 1.0) for _ in features]
        phrases = instruction_phrases(instruction)
        if not features or not phrases:
            return labels
        feats = list(features)
        slots = [p for p in phrases for _ in range(p.count)]
        by_phrase = {p.text: self._score(feats, p) for p in phrases}  # a phrase's slots share its scores
        scores = np.stack([by_phrase[p.text] for p in slots], axis=1)  # (segments, slots)
        # A segment cut by the image border is no evidence of being a distractor (its shape is not
        # all there): its "none of these" carries no confidence.
        labels = [Label(DISTRACTOR, False, 0.0 if f.truncated else float(1.0 - min(1.0, best)))
                  for f, best in zip(features, scores.max(axis=1), strict=True)]
        # One "none of these" column per segment, at the acceptance score: a segment that fits no
        # phrase stays a distractor instead of being forced onto a leftover phrase, which would
        # push the part that phrase fits onto another.
        none = np.full((len(features), len(features)), self.min_score)
        cost = -np.log(np.maximum(np.hstack([scores, none]), 1e-9))
        rows, cols = linear_sum_assignment(cost)
        for r, c in zip(rows, cols, strict=True):
            if c < len(slots) and scores[r, c] >= self.min_score:
                labels[r] = Label(slots[c].category[:LABEL_MAX_CHARS], True, float(scores[r, c]))
        return labels
