"""The compact scene graph the edge publishes: objects, geometric relations, components.

Relations follow the paper's spatial verification:

    d_ij = ‖μ_i − μ_j‖ / sqrt(λ_max(Σ_i + Σ_j))

    containing  d ≤ 2,   contact  2 < d ≤ 3,   nearby  3 < d ≤ 6,   separate  d > 6.

``metric="directional"`` replaces λ_max by the combined variance along the
centre line, ``uᵀ(Σ_i + Σ_j)u`` with ``u = (μ_i − μ_j)/‖μ_i − μ_j‖``. λ_max is the
paper's conservative bound: for elongated parts (a 120 mm truss bar) it makes
parts side by side a bar-length apart look in contact; the directional variance
measures the extent actually facing the other object. It is an option, and the
default stays the paper's, which is also what ``Relation.d_ij`` documents.

Only non-separate pairs are listed (a pair that is absent is separate), which
keeps the graph linear in the number of objects in a typical scene.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt
from progvlm.common.messages import Relation, RelationType, SceneGraph, SceneObject
from progvlm.edge.spatial.config import ZoneConfig
from progvlm.edge.spatial.jit import njit
from progvlm.edge.spatial.network import SpatialNetwork, Track
from progvlm.edge.spatial.partition import Zone, zone_of

FloatArray = npt.NDArray[np.float64]

_TRIU = [0, 1, 2, 4, 5, 8]
"""Flat row-major indices of a 3×3 matrix's upper triangle: xx, xy, xz, yy, yz, zz (the wire form)."""
RelationMetric = Literal["lambda_max", "directional"]
THRESHOLDS: tuple[tuple[float, RelationType], ...] = ((2.0, "containing"), (3.0, "contact"), (6.0, "nearby"))


def classify(d_ij: float) -> RelationType:
    """The paper's relation class for one normalised distance."""
    for upper, name in THRESHOLDS:
        if d_ij <= upper:
            return name
    return "separate"


def normalized_distances(means: FloatArray, covs: FloatArray, metric: RelationMetric = "lambda_max") -> FloatArray:
    """``(n, n)`` matrix of d_ij for ``means (n, 3)`` and ``covs (n, 3, 3)``; diagonal 0."""
    if len(means) == 0:
        return np.zeros((0, 0))
    return _distances(np.ascontiguousarray(means, dtype=np.float64), np.ascontiguousarray(covs, dtype=np.float64),
                      metric == "directional")


@njit
def _distances(means: FloatArray, covs: FloatArray, directional: bool) -> FloatArray:
    """:func:`normalized_distances`, compiled: a loop over the pairs instead of a dozen batched numpy calls."""
    n = len(means)
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            diff = means[i] - means[j]
            dist = np.sqrt(diff @ diff)
            combined = covs[i] + covs[j]
            if directional:
                u = diff / max(dist, 1e-12)
                lam = u @ combined @ u
            else:
                lam = np.linalg.eigvalsh(combined)[-1]
            out[i, j] = out[j, i] = dist / np.sqrt(max(lam, 1e-12))
    return out


def relations(
    ids: Sequence[int], means: FloatArray, covs: FloatArray, include_separate: bool = False,
    metric: RelationMetric = "lambda_max",
) -> list[Relation]:
    D = normalized_distances(means, covs, metric)
    out: list[Relation] = []
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            kind = classify(float(D[a, b]))
            if kind != "separate" or include_separate:
                out.append(Relation(i=ids[a], j=ids[b], type=kind, d_ij=float(D[a, b])))
    return out


def build_scene_graph(
    network: SpatialNetwork,
    *,
    focus: FloatArray,
    T_base_ee: FloatArray,
    gripper_width_m: float,
    frame_seq: int,
    stamp_ns: int,
    seq: int,
    instruction: str = "",
    focus_object: int | None = None,
    include_separate: bool = False,
    metric: RelationMetric = "lambda_max",
    zones: ZoneConfig | None = None,
    zoned: bool = True,
) -> SceneGraph:
    """The graph of the network's tracks; each object's zone is its distance from ``focus`` now
    (``zoned=False``, the no-dual-layer ablation: every object is far)."""
    zones = zones or ZoneConfig()
    tracks: list[Track] = sorted(network.tracks.values(), key=lambda t: t.id)
    means = np.array([t.envelope.mean for t in tracks]).reshape(-1, 3)
    covs = np.array([t.envelope.cov for t in tracks]).reshape(-1, 3, 3)
    # Covariances go in as their upper triangle (the wire form) of (Σ + Σᵀ)/2, which is what the
    # field makes of a 3×3 matrix after checking it is symmetric: the same values, without a
    # per-object np.allclose (Σ is symmetric by construction here), and lists, not arrays, so
    # pydantic-core reads them without a Python call per array.
    sym = 0.5 * (covs + covs.transpose(0, 2, 1))
    tri = sym.reshape(-1, 9)[:, _TRIU].tolist()
    mean_lists = means.tolist()
    if zoned:
        wires = [Zone(int(z)).wire for z in zone_of(np.linalg.norm(means - focus, axis=1), zones)]
    else:
        wires = [Zone.FAR.wire] * len(tracks)
    objects = [
        SceneObject(
            id=t.id,
            category=t.category,
            mean=mean_lists[k],
            cov=tri[k],
            zone=wires[k],
            state=network.state_of(t, stamp_ns),
            confidence=min(max(float(t.confidence), 0.0), 1.0),
            last_seen_ns=t.last_seen_ns,
            task_relevant=t.task_relevant,
            n_points=t.envelope.n_points,
            color_rgb=list(t.color_rgb) if t.color_rgb is not None else None,
            components=t.components,
        )
        for k, t in enumerate(tracks)
    ]
    rels = relations([t.id for t in tracks], means, covs, include_separate, metric)
    return SceneGraph(
        seq=seq,
        stamp_ns=stamp_ns,
        frame_seq=frame_seq,
        focus=np.asarray(focus, dtype=np.float64).tolist(),
        focus_object=focus_object,
        T_base_ee=np.asarray(T_base_ee, dtype=np.float64).tolist(),
        gripper_width_m=max(0.0, float(gripper_width_m)),
        objects=objects,
        relations=rels,
        instruction=instruction,
    )
