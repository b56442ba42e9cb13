"""Gaussian envelopes: one (μ, Σ) per object, updated by zone.

Σ is a covariance in m². Its ``k``-σ surface (``k = sigma_scale``, default 3)
is the minimum-volume ellipsoid enclosing the object's gated points:
``(p − μ)ᵀ Σ⁻¹ (p − μ) ≤ k²`` for every point. The gate admits a point when
``(p − μ)ᵀ Σ⁻¹ (p − μ) ≤ γ`` under the previous envelope.

Zone strategies (the paper's "Zone-Specific Processing Strategies"):

* far: ``μ = Pixel2Space(centroid pixel)``, ``Σ = unit`` (``unit_sigma_m² · I``);
* mid: gate, enclose (Khachiyan tolerance ``tol_mid``), smooth μ with α; once
  ``‖Δμ‖ ≤ δ_mid`` and ``‖ΔΣ‖_F ≤ ε_mid ‖Σ‖_F`` the envelope is *converged* and later
  frames only check that it still encloses the points tightly (no refit);
* near: the same with ``tol_near`` and ``ε_max``; component voxel grids are
  built separately (:mod:`progvlm.edge.spatial.components`).

Centre smoothing uses the enclosing ellipsoid's centre rather than the points'
mean: a camera samples the face towards it densely, so the mean is biased
towards the camera while the enclosing centre is not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
from progvlm.edge.spatial.config import EnvelopeConfig
from progvlm.edge.spatial.ellipsoid import eigvals_sym_3x3, enclose_kernel, mahalanobis_sq, mahalanobis_sq_kernel
from progvlm.edge.spatial.jit import njit
from progvlm.edge.spatial.partition import Zone

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Envelope:
    mean: FloatArray
    """(3,) centre μ, base frame, m."""
    cov: FloatArray
    """(3, 3) Σ, m²."""
    zone: Zone
    n_points: int = 0
    converged: bool = False
    refits: int = 0
    """How many enclosing-ellipsoid solves this envelope has had."""
    points_mean: FloatArray | None = None
    """Mean of the gated points when the envelope converged: the cheap drift check's reference."""


@dataclass(frozen=True)
class SupportPlane:
    """``normal · p + offset = 0``, normal pointing up (away from the support)."""

    normal: FloatArray
    offset: float

    def height(self, p_base: FloatArray) -> FloatArray:
        out: FloatArray = np.atleast_2d(p_base) @ self.normal + self.offset
        return out


def unit_envelope(center: FloatArray, zone: Zone, config: EnvelopeConfig) -> Envelope:
    """The paper's initial envelope: μ⁰ at the centroid pixel's point, Σ⁰ = unit."""
    return Envelope(mean=np.asarray(center, dtype=np.float64).copy(), cov=np.eye(3) * config.unit_sigma_m**2, zone=zone)


def gate(points: FloatArray, envelope: Envelope, gamma: float) -> BoolArray:
    """Points with Mahalanobis² ≤ γ under the envelope."""
    out: BoolArray = mahalanobis_sq(points, envelope.mean, envelope.cov) <= gamma
    return out


def complete_to_support(points: FloatArray, plane: SupportPlane | None, gap_m: float) -> FloatArray:
    """The points and their shadow on the support plane, for an object resting on it (else
    ``points`` unchanged).

    One view sees the top and the camera-facing sides of an object; an object
    whose lowest visible point is within ``gap_m`` of the support fills the space
    down to it. Adding the points projected onto the plane encloses that
    space, which removes the half-height bias a one-sided envelope has.
    """
    if plane is None:
        return points
    P = np.ascontiguousarray(points, dtype=np.float64)
    out = _with_shadows(P, np.asarray(plane.normal, dtype=np.float64), float(plane.offset), float(gap_m))
    return points if out is P else out


@njit
def _with_shadows(P: FloatArray, normal: FloatArray, offset: float, gap_m: float) -> FloatArray:
    """:func:`complete_to_support`, compiled: ``P`` itself when it is not completed."""
    n = len(P)
    if n < 4:
        return P
    h = P @ normal + offset
    if h.min() > gap_m or h.max() <= 0.0:
        return P
    out = np.empty((2 * n, 3))
    out[:n] = P
    out[n:] = P - np.outer(h, normal)
    return out


@njit
def _gate_and_enclose(points: FloatArray, inside: BoolArray, gamma: float, k2: float, rounds: int, complete: bool,
                      normal: FloatArray, offset: float, gap_m: float, tol: float, min_semi_axis_m: float
                      ) -> tuple[FloatArray, FloatArray, BoolArray, int, int]:
    """Gate-fit rounds, compiled: enclose the gated points (and their shadows with ``complete``), gate
    again under the new envelope, until the gated count repeats; ``inside`` is the first gate.

    Returns the last fit's centre and Σ (shape / k²), the gate under it, the count of points the last
    fit enclosed (−1, or below 4: no fit) and the number of solves.
    """
    center, cov = np.zeros(3), np.eye(3)
    count, solves = -1, 0
    for _ in range(rounds):
        n_in = int(inside.sum())
        if n_in < 4 or n_in == count:
            break
        count = n_in
        pts = points[inside]
        if complete:
            pts = _with_shadows(pts, normal, offset, gap_m)
        center, S, _, _ = enclose_kernel(pts, tol, min_semi_axis_m)
        solves += 1
        cov = S / k2
        inside = mahalanobis_sq_kernel(points, center, cov) <= gamma
    return center, cov, inside, count, solves


def _tol(zone: Zone, config: EnvelopeConfig) -> float:
    return float(config.tol_near if zone == Zone.NEAR else config.tol_mid)


def _eps(zone: Zone, config: EnvelopeConfig) -> float:
    return float(config.eps_max if zone == Zone.NEAR else config.eps_mid)


def still_fits(envelope: Envelope, max_maha_sq: float, points_mean: FloatArray, config: EnvelopeConfig,
               element_edge_m: float) -> bool:
    """A converged envelope is kept while it still encloses the new points.

    Containment allows one element edge of slack on the smallest semi-axis: points
    are element centres, so an element flickering in or out with depth noise moves
    the hull by up to one edge without the object moving. The view must still reach
    ¾ of the envelope (else the part shrank or was swapped) and the visible points'
    mean may wander by the larger of δ_mid and a third of the smallest semi-axis: a
    moving camera sees other faces of a part that has not moved. The points are given by
    their largest Mahalanobis² under the envelope and their mean (:func:`_gate_summary`).
    """
    k = config.sigma_scale
    r_max = math.sqrt(max_maha_sq) / k
    a_min = k * math.sqrt(max(eigvals_sym_3x3(envelope.cov)[0], 1e-12))
    slack = element_edge_m / a_min + 2.0 * _tol(envelope.zone, config)
    reference = envelope.mean if envelope.points_mean is None else envelope.points_mean
    drift = float(np.linalg.norm(points_mean - reference))
    return 0.75 <= r_max <= 1.0 + slack and drift <= max(config.delta_mid_m, a_min / 3.0)


@njit
def _gate_summary(points: FloatArray, mean: FloatArray, cov: FloatArray, gamma: float
                  ) -> tuple[BoolArray, int, float, FloatArray]:
    """The gate (Mahalanobis² ≤ γ) in one pass: its mask, count, largest Mahalanobis² and mean of the
    points it admits."""
    maha = mahalanobis_sq_kernel(points, mean, cov)
    inside = maha <= gamma
    count, worst = 0, 0.0
    total = np.zeros(3)
    for i in range(len(points)):
        if inside[i]:
            count += 1
            worst = max(worst, maha[i])
            total += points[i]
    return inside, count, worst, total / max(count, 1)


def converged_between(old: Envelope, mean: FloatArray, cov: FloatArray, config: EnvelopeConfig, element_edge_m: float) -> bool:
    """The paper's convergence test: ‖Δμ‖ ≤ δ and ‖ΔΣ‖_F ≤ ε ‖Σ‖_F, plus the change one
    element of quantisation makes on the largest axis (Δ(a²) = 2 a l, in Σ units / k²)."""
    k = config.sigma_scale
    a_max = k * math.sqrt(max(eigvals_sym_3x3(cov)[-1], 0.0))
    floor = 2.0 * a_max * element_edge_m / k**2
    moved = float(np.linalg.norm(mean - old.mean))
    changed = float(np.linalg.norm(cov - old.cov))
    return bool(moved <= config.delta_mid_m and changed <= _eps(old.zone, config) * float(np.linalg.norm(cov)) + floor)


def fit_far(centroid_point: FloatArray, config: EnvelopeConfig) -> Envelope:
    """Far zone: unit envelope at the centroid pixel's point."""
    return unit_envelope(centroid_point, Zone.FAR, config)


def fit(
    previous: Envelope | None,
    points: FloatArray,
    centroid_point: FloatArray,
    zone: Zone,
    config: EnvelopeConfig,
    element_edge_m: float,
    plane: SupportPlane | None = None,
    smooth: bool = True,
) -> tuple[Envelope, BoolArray]:
    """Update one object's envelope from this frame's points; return it and the gate mask.

    ``previous`` is the tracked envelope (None for a new object, which starts as the
    unit envelope at ``centroid_point``). ``smooth=False`` takes the enclosing centre as it is
    (α = 0): for points that already gather every view (:mod:`~progvlm.edge.spatial.view_union`),
    blending with the previous centre only keeps the bias of the fewer views it was fit to.
    """
    if zone == Zone.FAR:
        return fit_far(centroid_point, config), np.ones(len(points), dtype=bool)
    prior = previous if previous is not None else unit_envelope(centroid_point, zone, config)
    if previous is not None and previous.zone == Zone.FAR:
        # Coming in from the far zone: the unit size is a guess, the position is not.
        prior = unit_envelope(previous.mean, zone, config)
    points = np.ascontiguousarray(points, dtype=np.float64)
    inside, n_in, worst, points_mean = _gate_summary(points, prior.mean, prior.cov, float(config.gamma))
    if previous is not None and previous.converged and previous.zone == zone and n_in >= 4:
        # prior is previous here, so the gate's Mahalanobis² are the containment check's too.
        if still_fits(previous, worst, points_mean, config, element_edge_m):
            return replace(previous, n_points=n_in), inside
    plane_on = config.support_completion and plane is not None
    normal = plane.normal if plane is not None else np.zeros(3)
    offset = plane.offset if plane is not None else 0.0
    center, cov, inside, count, solves = _gate_and_enclose(
        points, inside, float(config.gamma), float(config.sigma_scale**2),
        int(config.gate_iterations), plane_on, np.asarray(normal, dtype=np.float64), float(offset),
        float(config.support_gap_m), _tol(zone, config), 0.5 * element_edge_m)
    refits = solves + (0 if previous is None else previous.refits)
    if count < 4:
        return replace(prior, zone=zone, n_points=int(inside.sum())), inside
    if previous is not None and previous.zone != Zone.FAR:
        # Entering a finer zone restarts the smoothing: the coarse centre only adds its bias.
        alpha = config.alpha if previous.zone <= zone and smooth else 0.0
        center = alpha * previous.mean + (1.0 - alpha) * center
        converged = converged_between(previous, center, cov, config, element_edge_m)
    else:
        converged = False
    reference = points[inside].mean(axis=0) if converged else None
    env = Envelope(center, cov, zone, int(inside.sum()), converged, refits, reference)
    return env, inside


def transform_envelope(envelope: Envelope, T_new_old: FloatArray) -> Envelope:
    """Move an envelope rigidly (a grasped object following the end-effector)."""
    R, t = T_new_old[:3, :3], T_new_old[:3, 3]
    return replace(envelope, mean=R @ envelope.mean + t, cov=R @ envelope.cov @ R.T, converged=False)
