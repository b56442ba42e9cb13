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


FINGER_HALF_M = np.array([0.011, 0.0045, 0.027])
"""Half sizes of one Franka Hand finger (along the TCP's x, y, z), about those of its drawing, and ..."""
FINGER_CENTER_ABOVE_TCP_M = 0.018
"""... the height of a finger's centre over the TCP (the fingertip centre)."""
FINGER_CLEAR_M = 0.003
"""Least gap between an open finger and another object's envelope box for a grasp pose to count as clear."""


def finger_clearance_m(p_tcp: FloatArray, yaw: float, open_width_m: float, scene: SceneGraph | None,
                       skip_ids: set[int], floor_z: float | None = None) -> float:
    """The least horizontal gap between the open fingers at a grasp pose (TCP at ``p_tcp`` turned ``yaw``,
    fingers ``open_width_m`` apart along the TCP's y) and any other object whose envelope box reaches up
    to them; negative when a finger overlaps one, ``inf`` when nothing is near."""
    if scene is None:
        return math.inf
    c, s = math.cos(yaw), math.sin(yaw)
    x_dir, y_dir = np.array([c, s]), np.array([s, -c])  # the TCP's x and y in the base frame (tcp_down)
    # A finger's footprint as points on its outline and inside it: an envelope box is convex, so a
    # box that overlaps the footprint contains one of these or lies within the sample spacing of one.
    u = np.linspace(-1.0, 1.0, 5)[:, None, None] * FINGER_HALF_M[0] * x_dir
    v = np.linspace(-1.0, 1.0, 3)[None, :, None] * FINGER_HALF_M[1] * y_dir
    pad = (u + v).reshape(-1, 2)
    offset = (open_width_m / 2 + FINGER_HALF_M[1]) * y_dir
    points = np.vstack([p_tcp[:2] + offset + pad, p_tcp[:2] - offset + pad])
    tip_z = float(p_tcp[2]) + FINGER_CENTER_ABOVE_TCP_M - FINGER_HALF_M[2]
    gap = math.inf
    for obj in scene.objects:
        if obj.id in skip_ids:
            continue
        box = geometry.extent(obj, floor_z)
        if box.top_z <= tip_z:
            continue  # below the fingertips
        outside = np.abs(points - box.center_base[:2]) - box.half_extents_m[:2]
        d = np.where(np.all(outside < 0.0, axis=1), outside.max(axis=1),
                     np.linalg.norm(np.clip(outside, 0.0, None), axis=1))
        gap = min(gap, float(d.min()))
    return gap
