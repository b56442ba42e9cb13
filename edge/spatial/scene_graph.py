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

The graph is built as it travels: each object's ``category`` is the canonical category of its
label phrase (:mod:`progvlm.common.vocabulary`), the phrase itself is its ``label``, and every
float is rounded to float32, which is what the wire carries (``SceneGraph.WIRE_FLOAT32``). The
edge that acts on the graph and the cloud that plans on it so hold the same numbers, with no
encode and decode in between.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt
from progvlm.common.messages import Component, Relation, RelationType, SceneGraph, SceneObject
from progvlm.common.vocabulary import canonical_category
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
    metric: RelationMetric = "lambda_max", wire: bool = False,
) -> list[Relation]:
    """The pairs' relations (classified on float64 d_ij); ``wire=True`` rounds d_ij to float32."""
    D = normalized_distances(means, covs, metric)
    out: list[Relation] = []
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            kind = classify(float(D[a, b]))
            if kind != "separate" or include_separate:
                d_ij = _f32(float(D[a, b])) if wire else float(D[a, b])
                out.append(Relation(i=ids[a], j=ids[b], type=kind, d_ij=d_ij))
    return out


def _f32(x: float) -> float:
    """``x`` as the wire carries it (float32), back as a Python float."""
    return float(np.float32(x))


def _f32_array(a: npt.ArrayLike) -> FloatArray:
    out: FloatArray = np.asarray(a, dtype=np.float64).astype(np.float32).astype(np.float64)
    return out


def wire_component(c: Component) -> Component:
    """``c`` with every float as the wire carries it (float32)."""
    update: dict[str, object] = {"center": _f32_array(c.center), "axis": _f32_array(c.axis),
                                 "radius_m": _f32(c.radius_m), "width_m": _f32(c.width_m)}
    if c.key_dir is not None:
        update["key_dir"] = _f32_array(c.key_dir)
    return c.model_copy(update=update)


def empty_scene_graph(T_base_ee: FloatArray, gripper_width_m: float, stamp_ns: int, instruction: str = "") -> SceneGraph:
    """The graph of no objects, focused on the tool (before any frame could be used)."""
    T = _f32_array(T_base_ee)
    return SceneGraph(focus=T[:3, 3], T_base_ee=T, instruction=instruction,
                      gripper_width_m=_f32(max(0.0, gripper_width_m)), stamp_ns=max(0, stamp_ns))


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
    """The graph of the network's tracks, as the wire carries it (see the module docstring); each
    object's zone is its distance from ``focus`` now (``zoned=False``, the no-dual-layer ablation:
    every object is far)."""
    zones = zones or ZoneConfig()
    tracks: list[Track] = sorted(network.tracks.values(), key=lambda t: t.id)
    means = np.array([t.envelope.mean for t in tracks]).reshape(-1, 3)
    covs = np.array([t.envelope.cov for t in tracks]).reshape(-1, 3, 3)
    # Covariances go in as their upper triangle (the wire form) of (Σ + Σᵀ)/2, which is what the
    # field makes of a 3×3 matrix after checking it is symmetric: the same values, without a
    # per-object np.allclose (Σ is symmetric by construction here), and lists, not arrays, so
    # pydantic-core reads them without a Python call per array.
    sym = 0.5 * (covs + covs.transpose(0, 2, 1))
    tri = _f32_array(sym.reshape(-1, 9)[:, _TRIU]).tolist()
    mean_lists = _f32_array(means).tolist()
    if zoned:
        wires = [Zone(int(z)).wire for z in zone_of(np.linalg.norm(means - focus, axis=1), zones)]
    else:
        wires = [Zone.FAR.wire] * len(tracks)
    objects = [
        SceneObject(
            id=t.id,
            category=canonical_category(t.category),
            label=t.category,
            mean=mean_lists[k],
            cov=tri[k],
            zone=wires[k],
            state=network.state_of(t, stamp_ns),
            confidence=_f32(min(max(float(t.confidence), 0.0), 1.0)),
            last_seen_ns=t.last_seen_ns,
            task_relevant=t.task_relevant,
            n_points=t.envelope.n_points,
            color_rgb=list(t.color_rgb) if t.color_rgb is not None else None,
            components=[wire_component(c) for c in t.components],
        )
        for k, t in enumerate(tracks)
    ]
    rels = relations([t.id for t in tracks], means, covs, include_separate, metric, wire=True)
    return SceneGraph(
        seq=seq,
        stamp_ns=stamp_ns,
        frame_seq=frame_seq,
        focus=_f32_array(focus).tolist(),
        focus_object=focus_object,
        T_base_ee=_f32_array(T_base_ee).tolist(),
        gripper_width_m=_f32(max(0.0, float(gripper_width_m))),
        objects=objects,
        relations=rels,
        instruction=instruction,
    )
