"""The spatial pipeline scored against the simulator's geometry: envelope centres, object matching, relations.

    ids = match_objects(world, graph)                         # true body name -> graph object id
    err_m = np.linalg.norm(obj.mean - envelope_centre(world, "plug"))

Ground truth, for scoring only (the perception tests and ``progvlm bench near-zone`` /
``mid-zone``); nothing the edge runs reads it. Object poses and SLPC are :mod:`progvlm.sim.scoring`'s.
"""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
from progvlm.common.messages import SceneGraph
from progvlm.edge.spatial.ellipsoid import enclosing_ellipsoid
from progvlm.sim import scoring
from progvlm.sim.world import World


def geometry_points(world: World, body: str) -> np.ndarray:
    """Vertices of a body's box geoms and rim samples of its cylinders, base frame."""
    m, d = world.model, world.data
    bid = int(m.body(body).id)
    out = []
    for g in range(m.ngeom):
        if int(m.geom_bodyid[g]) != bid:
            continue
        R, p, size = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g], m.geom_size[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            local = np.array(list(itertools.product(*[(-s, s) for s in size])))
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            a = np.linspace(0, 2 * np.pi, 48, endpoint=False)
            ring = np.column_stack([size[0] * np.cos(a), size[0] * np.sin(a)])
            local = np.vstack([np.column_stack([ring, np.full(48, z)]) for z in (-size[1], size[1])])
        else:
            continue
        out.append(local @ R.T + p)
    return np.vstack(out)


def envelope_centre(world: World, body: str) -> np.ndarray:
    """Centre of the minimum-volume ellipsoid around the true geometry: what a perfect envelope gives."""
    return enclosing_ellipsoid(geometry_points(world, body), tol=1e-5).center


def match_objects(world: World, graph: SceneGraph) -> dict[str, int]:
    """GT body name -> graph object id, by nearest centre (each used once)."""
    poses = scoring.object_poses(world)
    pairs = sorted(
        (float(np.linalg.norm(o.mean - p.center_base)), name, o.id)
        for name, p in poses.items() for o in graph.objects
    )
    out: dict[str, int] = {}
    used: set[int] = set()
    for dist, name, oid in pairs:
        if name not in out and oid not in used and dist < 0.03:
            out[name] = oid
            used.add(oid)
    return out


def contact_pairs(world: World) -> set[frozenset[str]]:
    """Pairs of task bodies with a MuJoCo contact between them now."""
    m, d = world.model, world.data
    names = {int(m.body(o.name).id): o.name for o in world.scene.objects}
    out: set[frozenset[str]] = set()
    for k in range(d.ncon):
        b1, b2 = int(m.geom_bodyid[d.contact[k].geom1]), int(m.geom_bodyid[d.contact[k].geom2])
        if b1 in names and b2 in names and b1 != b2:
            out.add(frozenset((names[b1], names[b2])))
    return out


def relation_agreement(world: World, graph: SceneGraph, ids: dict[str, int]) -> tuple[int, int]:
    """Pairs of matched objects whose relation class (directional metric: containing or contact, or
    not) agrees with whether the simulator has them touching; and the number of pairs."""
    from progvlm.edge.spatial.scene_graph import classify, normalized_distances

    objs = {o.id: o for o in graph.objects}
    contacts = contact_pairs(world)
    names = list(ids)
    D = normalized_distances(np.array([objs[ids[n]].mean for n in names]).reshape(-1, 3),
                             np.array([objs[ids[n]].cov for n in names]).reshape(-1, 3, 3), "directional")
    agree = total = 0
    for a, b in itertools.combinations(range(len(names)), 2):
        touching = frozenset((names[a], names[b])) in contacts
        agree += (classify(float(D[a, b])) in ("containing", "contact")) == touching
        total += 1
    return agree, total


def mask_ious(predicted: np.ndarray, truth: np.ndarray, min_pixels: int = 40) -> dict[int, float]:
    """Instance IoU of a predicted mask against the renderer's: each true instance of at least
    ``min_pixels`` pixels is matched to one predicted instance (Hungarian, on IoU) and scored by it
    (0 if none). Ids in either mask are arbitrary; 0 is no instance in both."""
    from scipy.optimize import linear_sum_assignment

    t_ids, t_inv = np.unique(truth.ravel(), return_inverse=True)
    p_ids, p_inv = np.unique(predicted.ravel(), return_inverse=True)
    pairs = t_inv.ravel() * len(p_ids) + p_inv.ravel()
    inter = np.bincount(pairs, minlength=len(t_ids) * len(p_ids)).reshape(len(t_ids), len(p_ids)).astype(np.float64)
    t_area, p_area = inter.sum(axis=1), inter.sum(axis=0)
    keep_t = (t_ids > 0) & (t_area >= min_pixels)
    keep_p = p_ids > 0
    if not keep_t.any():
        return {}
    inter = inter[keep_t][:, keep_p]
    iou = inter / (t_area[keep_t, None] + p_area[None, keep_p] - inter)
    out = dict.fromkeys((int(i) for i in t_ids[keep_t]), 0.0)
    if iou.shape[1]:
        rows, cols = linear_sum_assignment(-iou)
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            out[int(t_ids[keep_t][r])] = float(iou[r, c])
    return out
