"""Obstacle avoidance for coarse moves from the scene graph's envelopes: via-points above them.

An object is in the way when the straight TCP segment passes, horizontally, within its
envelope radius plus ``clearance`` of its centre while the tool tip (the held object's
lowest point, or the TCP) is below the envelope's top plus ``clearance`` there. Then
the move goes up to a safe height, across, and down: three straight lines.

The top passed over is the enclosing ellipsoid's (:func:`~progvlm.common.geometry.enclosing_top_z`),
not the box top grasps use: the box top of a tall peg or a post on a plate is 2-3 cm below its
real top, which ate most of the clearance and put the fingers into a 113 mm plug.
"""

from __future__ import annotations

import math

import numpy as np
from progvlm.common import geometry
from progvlm.common.messages import SceneGraph
from progvlm.edge.control.kinematics import FloatArray
from progvlm.edge.control.targets import object_geometry


def via_poses(T_from: FloatArray, T_to: FloatArray, scene: SceneGraph | None, skip_ids: set[int],
              tip_below_tcp_m: float, clearance: float, floor_z: float | None = None) -> list[FloatArray]:
    """``[]`` when the way is clear, else the lift and traverse poses (the caller then descends to ``T_to``)."""
    if scene is None:
        return []
    a, b = T_from[:3, 3], T_to[:3, 3]
    ab = b[:2] - a[:2]
    z_safe = -math.inf
    for obj in scene.objects:  # every other object counts: distractors, neighbours, the other parts
        if obj.id in skip_ids:
            continue
        geo = object_geometry(obj, floor_z)
        if np.linalg.norm(geo.center - a) < 0.1 and geo.center[2] > a[2] - tip_below_tcp_m - 0.01:
            continue  # at the tool itself (a held part tracked under another id): not something to pass over
        top_z = max(geo.top_z, geometry.enclosing_top_z(obj)) if geometry.is_refined(obj) else geo.top_z
        s = float(np.clip(np.dot(geo.center[:2] - a[:2], ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0))
        p = a + s * (b - a)  # closest approach to the envelope centre, horizontally
        if np.linalg.norm(p[:2] - geo.center[:2]) < geo.radius_xy + clearance and \
                p[2] - tip_below_tcp_m < top_z + clearance:
            z_safe = max(z_safe, top_z + clearance + tip_below_tcp_m)
    if z_safe == -math.inf:
        return []
    z = max(z_safe, float(a[2]), float(b[2]))
    up, over = T_from.copy(), T_to.copy()
    up[2, 3], over[2, 3] = z, z
    return [up, over]
