"""Each catalogue function's meaning as TCP poses: ``resolve(call, scene, predicted) -> CallPlan``.

==============  ===================================================================
function        key poses (TCP pointing down; all from the perceived scene graph)
==============  ===================================================================
move_to         the target pose
move_linear     the current pose offset by (dx, dy, dz)
approach        above the object's envelope top by ``standoff``; when holding, the held
                tip above the object's entry (bore/slot, else envelope top), key aligned
grasp           above the object, at the grasp height, then lifted by ``lift``
release         (no motion)
align           held tip ``standoff`` above the entry, offset and key yaw applied
insert          held tip just above the entry, then ``depth`` past it (plus search)
retreat         the current pose raised by ``dz``
observe         (no motion)
==============  ===================================================================
"""

from __future__ import annotations

import math

import numpy as np
from progvlm.common.actions import ValidatedCall
from progvlm.common.errors import SafetyRefusal
from progvlm.common.messages import SceneGraph
from progvlm.edge.control.kinematics import FloatArray
from progvlm.edge.control.obstacles import FINGER_CLEAR_M, finger_clearance_m
from progvlm.edge.control.targets import (
    INSERT_STANDOFF_M,
    ROUND_ELONGATION,
    CallPlan,
    Held,
    ObjectGeometry,
    Predicted,
    aligned_yaw,
    entry_point,
    find_object,
    grasp_height,
    grasp_yaw,
    look_yaw,
    object_geometry,
    open_width,
    tcp_down,
    tcp_yaw,
)

PREGRASP_M = 0.04
"""Height above the grasp pose from which grasp descends."""


def _geometry(scene: SceneGraph | None, object_id: int, floor_z: float | None) -> ObjectGeometry:
    if scene is None:
        raise SafetyRefusal("no_scene", f"object {object_id} needs a scene graph, and none has arrived")
    return object_geometry(find_object(scene, object_id), floor_z)


def entry_pose(
    geo: ObjectGeometry, pred: Predicted, standoff: float, offset_xy: tuple[float, float], yaw_offset: float,
) -> tuple[np.ndarray, np.ndarray]:
    """TCP pose with the held tip ``standoff`` above the entry (corrected laterally), and the insertion direction."""
    p_entry, into = entry_point(geo)
    yaw = aligned_yaw(tcp_yaw(pred.T_base_tcp), pred.held, geo, yaw_offset)
    tip = pred.held.tip_below_tcp_m if pred.held is not None else 0.0
    p = p_entry + np.array([offset_xy[0], offset_xy[1], 0.0]) - into * (standoff + tip)
    return tcp_down(p, yaw), into


def _over_centre(geo: ObjectGeometry, T0: FloatArray, pred: Predicted, standoff: float, yaw_deg: float) -> FloatArray:
    """Tool over the object's centre, ``standoff`` above its top (plus a held part's length), fingers
    across its narrow side turned ``yaw_deg`` more (the nearer of the two equivalent yaws)."""
    yaw = grasp_yaw(tcp_yaw(T0), geo, math.radians(yaw_deg))
    tip = pred.held.tip_below_tcp_m if pred.held is not None else 0.0
    return tcp_down(np.array([geo.center[0], geo.center[1], geo.top_z + standoff + tip]), yaw)


def _clear_grasp_yaw(yaw: float, geo: ObjectGeometry, z: float, width: float, scene: SceneGraph | None,
                     floor_z: float | None) -> float:
    """``yaw``, unless the open fingers there would come down on another object: then, for a footprint
    that is as wide one way as the other (round, square, hexagonal: ``ROUND_ELONGATION``), a quarter turn
    when that is clearer. (The path down is checked for the hand's box; the fingers' footprint at the
    grasp pose is what lands on a neighbour standing close, family seed 0's distractor.)"""
    skip = {geo.id}
    p = np.array([geo.center[0], geo.center[1], z])
    gap = finger_clearance_m(p, yaw, open_width(width), scene, skip, floor_z)
    if gap >= FINGER_CLEAR_M or geo.elongation >= ROUND_ELONGATION:
        return yaw
    turned = yaw + math.pi / 2
    return turned if finger_clearance_m(p, turned, open_width(width), scene, skip, floor_z) > gap else yaw


def resolve(call: ValidatedCall, scene: SceneGraph | None, pred: Predicted, floor_z: float | None = None) -> CallPlan:
    """The poses ``call`` will move through from ``pred``, and the state it leaves (object extents
    clipped at the work surface ``floor_z``)."""
    a = call
    T0 = pred.T_base_tcp
    name = call.name
    if name == "move_to":
        T = tcp_down(np.array([a.number("x"), a.number("y"), a.number("z")], dtype=float), math.radians(a.number("yaw_deg")))
        return CallPlan(name, [T], Predicted(T, pred.held))
    if name in ("move_linear", "retreat"):
        d = [a.number("dx"), a.number("dy"), a.number("dz")] if name == "move_linear" else [0.0, 0.0, a.number("dz")]
        T = T0.copy()
        T[:3, 3] += np.asarray(d, dtype=float)
        return CallPlan(name, [T], Predicted(T, pred.held))
    if name in ("release", "observe"):
        held = None if name == "release" else pred.held
        return CallPlan(name, [], Predicted(T0, held))
    if name == "look_at":  # over the target's centre at a wrist heading, held part or not
        geo = _geometry(scene, a.integer("target_id"), floor_z)
        tip = pred.held.tip_below_tcp_m if pred.held is not None else 0.0
        p = np.array([geo.center[0], geo.center[1], geo.top_z + a.number("standoff") + tip])
        T = tcp_down(p, look_yaw(tcp_yaw(T0), geo, math.radians(a.number("yaw_deg"))))
        return CallPlan(name, [T], Predicted(T, pred.held), geo)
    if name == "approach":
        geo = _geometry(scene, a.integer("object_id"), floor_z)
        if pred.held is not None:  # carrying a part: over the target's entry (its envelope top if none is seen)
            T, _ = entry_pose(geo, pred, a.number("standoff"), (0.0, 0.0), math.radians(a.number("yaw_deg")))
        else:
            T = _over_centre(geo, T0, pred, a.number("standoff"), a.number("yaw_deg"))
        return CallPlan(name, [T], Predicted(T, pred.held), geo)
    if name == "grasp":
        if pred.held is not None:
            raise SafetyRefusal("bad_argument", f"grasp: the gripper already holds object {pred.held.object_id}")
        geo = _geometry(scene, a.integer("object_id"), floor_z)
        z = grasp_height(geo)
        yaw = _clear_grasp_yaw(grasp_yaw(tcp_yaw(T0), geo, math.radians(a.number("yaw_deg"))), geo, z,
                               a.number("width"), scene, floor_z)
        T_grasp = tcp_down(np.array([geo.center[0], geo.center[1], z]), yaw)
        T_pre, T_lift = T_grasp.copy(), T_grasp.copy()
        T_pre[2, 3] += PREGRASP_M
        T_lift[2, 3] += a.number("lift")
        # key base angle = yaw - heading_tcp; without a key, an elongated object's long axis (period pi)
        if geo.heading is not None:
            heading_tcp, period = yaw - geo.heading, 2 * math.pi
        elif geo.elongation > 2.5:  # a bar (a partly seen cylinder can look 1.5-2x elongated)
            heading_tcp, period = yaw - geo.major_yaw, math.pi
        else:
            heading_tcp, period = None, 2 * math.pi
        held = Held(geo.id, z - geo.bottom_z, heading_tcp, a.number("width"), period)
        return CallPlan(name, [T_pre, T_grasp, T_lift], Predicted(T_lift, held), geo)
    if name in ("align", "insert"):
        if pred.held is None:
            raise SafetyRefusal("bad_argument", f"{name}: the gripper holds nothing to insert")
        geo = _geometry(scene, a.integer("target_id"), floor_z)
        off = (a.number("offset_x"), a.number("offset_y"))
        yaw_off = math.radians(a.number("yaw_offset_deg"))
        standoff = a.number("standoff") if name == "align" else INSERT_STANDOFF_M
        T, into = entry_pose(geo, pred, standoff, off, yaw_off)
        if name == "align":
            return CallPlan(name, [T], Predicted(T, pred.held), geo)
        T_deep = T.copy()
        T_deep[:3, 3] += into * (INSERT_STANDOFF_M + a.number("depth"))
        # After an insert the arm sits at depth, still holding (release is a separate call).
        return CallPlan(name, [T, T_deep], Predicted(T_deep, pred.held), geo)
    raise SafetyRefusal("unknown_function", f"no executor semantics for {name!r}")
