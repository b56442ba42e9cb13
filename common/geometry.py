"""An object's geometry read from its scene-graph envelope: extent, entry point, principal yaw.

The cloud (its coarse/fine switch on ``|entry - ee| <= tau`` and its prompts) and the edge (the
poses it executes and checks) both use this module, so they agree on where a target's entry is.

What ``Sigma`` means. The edge publishes each envelope scaled so that its 3-sigma surface is the
minimum-volume ellipsoid enclosing the object's points (``EnvelopeConfig.sigma_scale``; the paper's
envelope is that ellipsoid, its relation thresholds d_ij = 2, 3, 6 are in sigma). The enclosing
ellipsoid of a solid box, or of an upright cylinder, has semi-axes sqrt(3) times the body's
half-extents, and a uniform solid with half-extent h has standard deviation h / sqrt(3): so Sigma is
then the part's own covariance, and its faces lie at

    half_extent = sqrt(3) * sqrt(Sigma_kk)                       (:data:`EXTENT_SIGMA`)

from the centre. Every part in both tasks is such a prism (plug, bars, slot fixtures; the
receptacle is a plate under a tube, measured by its bore instead). Against the sim, the envelope
top ``mu_z + k sigma_z`` of the connector's plug (45 mm tall) is 0.2 mm low at k = sqrt(3), 3.3 mm
high at k = 2 and 16 mm high at k = 3 (the enclosing ellipsoid's top, above the part); the truss
slot fixtures' (19 mm) is 0.7-1.4 mm high at sqrt(3), 2-3 mm at 2. The enclosing ellipsoid itself
(k = 3) bounds any shape but puts a grasp above a plug's top, so it is not used for extents.

Entry point. A near-zone opening is measured, not inferred: the component analysis puts a bore's
and a slot's centre in the rim plane, at the rim's height (a receptacle's bore reads 19.9 mm for a
20 mm rim, where its plate-and-tube envelope's sqrt(3) top says 14.7 mm), so the entry is that
centre. A throat alone (its centre on the pocket floor) gives the entry's x, y at the envelope's
top; an object with no opening, its top face over its centre.

A far-zone placeholder envelope (``Sigma = s^2 I``, the paper's unit envelope) says nothing of the
shape: :func:`is_refined` is False for it, and its extent is the placeholder's (so that an obstacle
is not taken for smaller than it may be).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from progvlm.common.messages import Component, SceneObject

FloatArray = npt.NDArray[np.float64]

EXTENT_SIGMA = math.sqrt(3.0)
"""Half-extent / sigma of a solid box or cylinder whose enclosing ellipsoid is the 3-sigma surface."""
ENCLOSING_SIGMA = 3.0
"""The published envelope's enclosing ellipsoid is its ``ENCLOSING_SIGMA``-sigma surface."""
OPENINGS = ("bore", "slot", "throat")
"""Component kinds a part is inserted into, in the order an entry is looked for."""
PLACEHOLDER_EIG_M2 = 0.25
"""No real object has a 0.5 m standard deviation: an envelope that big has not been refined."""
DOWN = np.array([0.0, 0.0, -1.0])
DOWN.flags.writeable = False


class Extent(NamedTuple):
    """An object's axis-aligned box in the base frame."""

    center_base: FloatArray
    half_extents_m: FloatArray
    """(x, y, z) half sizes, m."""

    @property
    def top_z(self) -> float:
        return float(self.center_base[2] + self.half_extents_m[2])

    @property
    def bottom_z(self) -> float:
        return float(self.center_base[2] - self.half_extents_m[2])


class Entry(NamedTuple):
    """Where an insertion into an object starts, and which way it goes (both base frame)."""

    p_base: FloatArray
    into_base: FloatArray
    """Unit vector of the insertion's motion (into the opening)."""


class HorizontalAxes(NamedTuple):
    """The envelope's horizontal principal axes, as base-frame angles in [-pi/2, pi/2) (an axis has no sign)."""

    major_yaw_rad: float
    minor_yaw_rad: float
    """The narrowest horizontal direction (where fingers close)."""
    elongation: float
    """sqrt(lambda_max / lambda_min) of the horizontal covariance: 1 for round, large for a bar."""


def _fold(angle_rad: float) -> float:
    """An axis angle folded into [-pi/2, pi/2)."""
    return (angle_rad + math.pi / 2) % math.pi - math.pi / 2


def cov_of(obj: SceneObject) -> FloatArray:
    return np.asarray(obj.cov, dtype=np.float64)


def is_refined(obj: SceneObject) -> bool:
    """False for a far-zone placeholder envelope that cannot verify relations or give a shape: the unit
    envelope (Sigma = s^2 I, isotropic; the edge uses s = 2 cm) or anything implausibly large."""
    eig = np.linalg.eigvalsh(cov_of(obj))
    isotropic = float(eig.max()) <= 1.01 * float(eig.min())
    return not ((obj.zone == "far" and isotropic) or float(eig.max()) >= PLACEHOLDER_EIG_M2)


def principal_sigmas_m(obj: SceneObject) -> FloatArray:
    """Standard deviations along the envelope's principal axes, largest first."""
    sigmas: FloatArray = np.sqrt(np.clip(np.linalg.eigvalsh(cov_of(obj)), 0.0, None))[::-1].copy()
    return sigmas


class PrincipalAxes(NamedTuple):
    """The envelope's principal standard deviations and the rotation whose columns are their axes."""

    sigmas_m: FloatArray
    """(3,) largest first."""
    R_base_axes: FloatArray
    """(3, 3) a proper rotation (det +1): column k is the axis of ``sigmas_m[k]`` in the base frame."""


def principal_axes(obj: SceneObject) -> PrincipalAxes:
    """:func:`principal_sigmas_m` with their axes: the ellipsoid ``EXTENT_SIGMA * sigmas_m`` along
    ``R_base_axes`` is the object's solid as the edge sees it (a viewer draws it)."""
    w, v = np.linalg.eigh(cov_of(obj))
    order = np.argsort(w)[::-1]
    R = v[:, order].copy()
    if np.linalg.det(R) < 0:
        R[:, 2] *= -1.0
    return PrincipalAxes(np.sqrt(np.clip(w[order], 0.0, None)), R)


def extent(obj: SceneObject, floor_z: float | None = None) -> Extent:
    """The box of half-extents ``EXTENT_SIGMA * sqrt(diag(Sigma))`` around the envelope's centre.

    ``floor_z`` (the work surface) clips the bottom: a Gaussian envelope of a part seen only from
    above can reach below the surface it stands on. The top is never moved.
    """
    half = EXTENT_SIGMA * np.sqrt(np.clip(np.diag(cov_of(obj)), 0.0, None))
    center = np.asarray(obj.mean, dtype=np.float64).copy()
    if floor_z is not None and center[2] - half[2] < floor_z < center[2] + half[2]:
        top = center[2] + half[2]
        center[2], half[2] = (top + floor_z) / 2, (top - floor_z) / 2
    return Extent(center, half)


def enclosing_top_z(obj: SceneObject) -> float:
    """The highest point of the envelope's enclosing ellipsoid (``mu_z + ENCLOSING_SIGMA * sigma_z``): above
    every point of the object, whatever its shape. The box top of :func:`extent` is exact for prisms
    but low for a part whose top is narrower than its base (a post on a plate, a peg leaning in a
    block): its points reach the ellipsoid's pole, up to ``3 / sqrt(3)`` times as far from the centre."""
    return float(obj.mean[2]) + ENCLOSING_SIGMA * math.sqrt(max(float(cov_of(obj)[2, 2]), 0.0))


def horizontal_axes(obj: SceneObject) -> HorizontalAxes:
    w, v = np.linalg.eigh(cov_of(obj)[:2, :2])
    minor = _fold(math.atan2(float(v[1, 0]), float(v[0, 0])))
    major = _fold(math.atan2(float(v[1, 1]), float(v[0, 1])))
    return HorizontalAxes(major, minor, math.sqrt(max(float(w[1]), 0.0) / max(float(w[0]), 1e-12)))


def principal_yaw_deg(obj: SceneObject) -> float:
    """Yaw of the envelope's longest horizontal axis, degrees in [-90, 90)."""
    return (math.degrees(horizontal_axes(obj).major_yaw_rad) + 90.0) % 180.0 - 90.0


def opening(obj: SceneObject) -> Component | None:
    """The component a part is inserted into: the first bore, else slot, else throat, or None."""
    for kind in OPENINGS:
        for c in obj.components:
            if c.kind == kind:
                return c
    return None


def entry_point(obj: SceneObject) -> Entry:
    """The entry of an insertion into ``obj`` (see the module docstring for why these rules)."""
    comp = opening(obj)
    top = extent(obj)
    if comp is None or comp.kind == "throat":
        xy = top.center_base[:2] if comp is None else np.asarray(comp.center, dtype=np.float64)[:2]
        return Entry(np.array([xy[0], xy[1], top.top_z]), DOWN.copy())
    c = np.asarray(comp.center, dtype=np.float64).copy()
    if comp.kind == "slot":  # its axis runs along the slot's length; insertion is down into it
        return Entry(c, DOWN.copy())
    axis = np.asarray(comp.axis, dtype=np.float64)
    axis = axis / max(float(np.linalg.norm(axis)), 1e-9)
    return Entry(c, -axis if axis[2] > 0 else axis)  # a bore's axis points out of it
