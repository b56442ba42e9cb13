"""The 2D topology graph G = (V, E, F) of the paper's scene understanding (Sec. III-D).

* V: one vertex per scene object, ``(id, category, spatial_index, state)``; the
  spatial index is the object's envelope in the edge's spatial network (its id
  in the scene graph, since the edge keeps one envelope per object).
* E: edges ``(type, constraints)`` from the VLM's semantic relations SR(i, j),
  each added only if :func:`validate_geometry` holds for the envelope distance
  ``d_ij = |mu_i - mu_j| / sqrt(lambda_max(Sigma_i + Sigma_j))`` (Sigma in m^2; the edge's 3-sigma
  surface encloses the object)::

      containing  d <= 2      contact  2 < d <= 3
      nearby      3 < d <= 6  separate d > 6

* F: per-object feature JSON from VLM perception (properties, constraints).

The graph is kept current with :meth:`TopologyGraph.update_scene`: vertices
follow the newest scene, edges whose objects vanished are dropped, and every
kept edge is re-validated against the new envelopes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from progvlm.common.geometry import is_refined
from progvlm.common.messages import RelationType, SceneGraph, SceneObject

THRESHOLDS: tuple[tuple[RelationType, float, float], ...] = (
    ("containing", 0.0, 2.0),
    ("contact", 2.0, 3.0),
    ("nearby", 3.0, 6.0),
    ("separate", 6.0, math.inf),
)
RELATION_TYPES: tuple[RelationType, ...] = tuple(t for t, _, _ in THRESHOLDS)


def envelope_distance(mu_i: np.ndarray, cov_i: np.ndarray, mu_j: np.ndarray, cov_j: np.ndarray) -> float:
    """``d_ij = |mu_i - mu_j| / sqrt(lambda_max(Sigma_i + Sigma_j))``."""
    lam = float(np.linalg.eigvalsh(np.asarray(cov_i) + np.asarray(cov_j)).max())
    gap = float(np.linalg.norm(np.asarray(mu_i) - np.asarray(mu_j)))
    if lam <= 0.0:
        return 0.0 if gap == 0.0 else math.inf
    return gap / math.sqrt(lam)


def relation_for_distance(d_ij: float) -> RelationType:
    """The one relation type the geometry supports at normalized distance ``d_ij``."""
    if not d_ij >= 0.0:
        raise ValueError(f"d_ij must be a non-negative number, got {d_ij!r}")
    for rel, _lo, hi in THRESHOLDS:
        if d_ij <= hi:
            return rel
    return "separate"


def validate_geometry(d_ij: float, relation: str) -> bool:
    """ValidateGeometry(s_i, s_j, SR(i, j)): 1 iff ``relation`` is the class of ``d_ij``."""
    if relation not in RELATION_TYPES or not d_ij >= 0.0:
        return False
    return relation_for_distance(d_ij) == relation


@dataclass(frozen=True)
class Vertex:
    id: int
    category: str
    spatial_index: int
    state: str


@dataclass(frozen=True)
class SemanticRelation:
    """SR(i, j) as the VLM states it: a relation type and optional physical constraints."""

    i: int
    j: int
    type: str
    constraints: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Edge:
    i: int
    j: int
    type: RelationType
    constraints: dict[str, Any]
    d_ij: float


@dataclass(frozen=True)
class Verdict:
    """What happened to one proposed relation, for logs and tests."""

    relation: SemanticRelation
    kept: bool
    d_ij: float | None
    reason: str


class TopologyGraph:
    """G = (V, E, F), kept current from scene graphs and VLM relations."""

    def __init__(self) -> None:
        self.vertices: dict[int, Vertex] = {}
        self.edges: dict[tuple[int, int], Edge] = {}
        self.features: dict[int, dict[str, Any]] = {}
        self._objects: dict[int, SceneObject] = {}
        self.scene_seq = -1

    # --- V ----------------------------------------------------------------------
    def update_scene(self, scene: SceneGraph) -> list[Verdict]:
        """Take the newest scene: refresh V, drop edges of vanished objects, re-validate the rest."""
        self.scene_seq = scene.seq
        self._objects = {o.id: o for o in scene.objects}
        self.vertices = {o.id: Vertex(o.id, o.category, o.id, o.state) for o in scene.objects}
        self.features = {k: v for k, v in self.features.items() if k in self.vertices}
        for oid, obj in self._objects.items():
            self.features.setdefault(oid, {"category": obj.category})
        old = list(self.edges.values())
        self.edges = {}
        return [self.propose(SemanticRelation(e.i, e.j, e.type, e.constraints)) for e in old]

    # --- E ----------------------------------------------------------------------
    def propose(self, rel: SemanticRelation) -> Verdict:
        """Add the edge for SR(i, j) iff ValidateGeometry holds; return the verdict."""
        key = (min(rel.i, rel.j), max(rel.i, rel.j))
        a, b = self._objects.get(rel.i), self._objects.get(rel.j)
        if a is None or b is None:
            missing = [x for x, o in ((rel.i, a), (rel.j, b)) if o is None]
            return Verdict(rel, False, None, f"unknown object id(s) {missing}; scene has {sorted(self._objects)}")
        if rel.i == rel.j:
            return Verdict(rel, False, None, "a relation needs two different objects")
        if rel.type not in RELATION_TYPES:
            return Verdict(rel, False, None, f"unknown relation {rel.type!r}; one of {', '.join(RELATION_TYPES)}")
        if not (is_refined(a) and is_refined(b)):
            self.edges.pop(key, None)
            return Verdict(rel, False, None, "an envelope is a far-zone placeholder (Sigma = I); cannot verify")
        d = envelope_distance(a.mean, a.cov, b.mean, b.cov)
        if not validate_geometry(d, rel.type):
            self.edges.pop(key, None)
            return Verdict(rel, False, d, f"d_ij = {d:.2f} supports {relation_for_distance(d)!r}, not {rel.type!r}")
        self.edges[key] = Edge(key[0], key[1], rel.type, dict(rel.constraints), d)
        return Verdict(rel, True, d, "consistent")

    def propose_all(self, rels: list[SemanticRelation]) -> list[Verdict]:
        return [self.propose(r) for r in rels]

    def edges_of(self, oid: int) -> list[Edge]:
        return [e for e in self.edges.values() if oid in (e.i, e.j)]

    # --- F ----------------------------------------------------------------------
    def set_features(self, oid: int, features: dict[str, Any]) -> bool:
        """Merge VLM perception JSON into ``F[oid]``; False if the object is not in the scene."""
        if oid not in self.vertices:
            return False
        merged = dict(self.features.get(oid, {}))
        merged.update({str(k): v for k, v in features.items()})
        self.features[oid] = merged
        return True

    def to_json(self) -> dict[str, Any]:
        """E_motion for prompts: vertices, validated edges and features."""
        return {
            "vertices": [
                {"id": v.id, "category": v.category, "spatial_index": v.spatial_index, "state": v.state}
                for v in self.vertices.values()
            ],
            "edges": [
                {"i": e.i, "j": e.j, "type": e.type, "d_ij": round(e.d_ij, 2), "constraints": e.constraints}
                for e in self.edges.values()
            ],
            "features": {str(k): v for k, v in self.features.items()},
        }


def associate(lost: dict[int, SceneObject], scene: SceneGraph, taken: set[int], radius_m: float) -> dict[int, int]:
    """Re-identify objects the edge stopped reporting under their old id: for each lost object (as last
    seen), the nearest object in ``scene`` of the same category, within ``radius_m``, whose id is neither
    ``taken`` (named elsewhere) nor one the lost objects had. A lost object that was grasped matches the
    one now grasped, wherever it is. Returns ``{old_id: new_id}``."""
    out: dict[int, int] = {}
    used = set(taken) | set(lost)
    for old, was in sorted(lost.items()):
        cands = [o for o in scene.objects if o.category == was.category and o.id not in used]
        if was.state == "grasped":
            held = [o for o in cands if o.state == "grasped"]
            if len(held) == 1:
                out[old] = held[0].id
                used.add(held[0].id)
                continue
        near = [(float(np.linalg.norm(o.mean - was.mean)), o.id) for o in cands]
        near = [x for x in near if x[0] <= radius_m]
        if near:
            out[old] = min(near)[1]
            used.add(out[old])
    return out
