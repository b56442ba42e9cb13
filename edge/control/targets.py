"""From catalogue calls and the perceived scene graph to TCP poses (base frame).

Only the scene graph is used, read through :mod:`progvlm.common.geometry` (the cloud reads it
the same way, so its coarse/fine switch and these poses agree on where a target's entry is):
an object's extent and principal axes from its envelope, its entry from its near-zone
opening (bore, slot) or its top, and its key direction from its components. Safety and the
executor both call :func:`~progvlm.edge.control.calls.resolve`, so what is checked is what
will be executed.

The TCP points down for every pose made here: ``R_base_tcp = Rz(yaw) diag(1, -1, -1)``
(the Franka ready pose has yaw 0). A held object's *heading* is the angle, in that
TCP frame, of its key (or long axis); a target's heading is its key direction (or
slot axis) in the base frame; :func:`aligned_yaw` turns one onto the other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from progvlm.common import geometry
from progvlm.common.errors import SafetyRefusal
from progvlm.common.messages import Component, SceneGraph, SceneObject
from progvlm.edge.control.kinematics import FloatArray

TABLE_CLEARANCE_M = 0.012
"""Lowest TCP height over the object's base: the Franka Hand's fingertips reach about 9 mm below the TCP."""
INSERT_STANDOFF_M = 0.004
"""Where the guarded approach of ``insert`` starts: the held tip this far above the expected entry."""


def tcp_down(p_base: FloatArray, yaw_rad: float) -> FloatArray:
    """``T_base_tcp`` at ``p_base`` with the TCP pointing down and turned ``yaw_rad`` about base z."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    T[:3, 3] = p_base
    return T


def tcp_yaw(T_base_tcp: FloatArray) -> float:
    """Yaw of a (roughly) down-pointing TCP, the inverse of :func:`tcp_down`."""
    return math.atan2(float(T_base_tcp[1, 0]), float(T_base_tcp[0, 0]))


def wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class ObjectGeometry:
    id: int
    center: FloatArray
    half_extents: FloatArray
    """Axis-aligned half sizes of the object (x, y, z) in the base frame (:func:`geometry.extent`)."""
    minor_yaw: float
    """Base-frame angle of the narrowest horizontal direction (where fingers close)."""
    major_yaw: float
    elongation: float
    """sqrt(lambda_max / lambda_min) of the horizontal covariance: 1 for round, large for a bar."""
    heading: float | None
    """Angle of the object's key direction, when perception reports one."""
    entry: Component | None
    """The bore or slot to insert into, when the object has one."""
    entry_base: geometry.Entry
    """Where an insertion into the object starts and its direction (:func:`geometry.entry_point`)."""
    opening_depth_m: float | None = None
    """Rim to floor of the opening, when perception measures both (a bore or slot and its throat)."""

    @property
    def top_z(self) -> float:
        return float(self.center[2] + self.half_extents[2])

    @property
    def bottom_z(self) -> float:
        return float(self.center[2] - self.half_extents[2])

    @property
    def radius_xy(self) -> float:
        return float(np.hypot(self.half_extents[0], self.half_extents[1]))


def object_geometry(obj: SceneObject, floor_z: float | None = None) -> ObjectGeometry:
    """Extent from the envelope; ``floor_z`` (the work surface) clips the bottom, since a Gaussian
    envelope of a partly seen object reaches below the surface it stands on."""
    box = geometry.extent(obj, floor_z)
    axes = geometry.horizontal_axes(obj)
    key = next((c.key_dir for c in obj.components if c.key_dir is not None), None)
    heading = None if key is None else math.atan2(float(key[1]), float(key[0]))
    entry = geometry.opening(obj)
    floor = next((c for c in obj.components if c.kind == "throat"), None)
    depth = None
    if entry is not None and entry.kind != "throat" and floor is not None:
        d = float(entry.center[2]) - float(floor.center[2])
        depth = d if d > 0.0 else None
    return ObjectGeometry(obj.id, box.center_base, box.half_extents_m, axes.minor_yaw_rad, axes.major_yaw_rad,
                          axes.elongation, heading, entry, geometry.entry_point(obj), depth)


def find_object(scene: SceneGraph, object_id: int) -> SceneObject:
    for obj in scene.objects:
        if obj.id == object_id:
            return obj
    known = ", ".join(f"{o.id} ({o.category})" for o in scene.objects) or "none"
    raise SafetyRefusal("unknown_object", f"object {object_id} is not in scene {scene.seq}. Known objects: {known}")


@dataclass(frozen=True)
class Held:
    """What the gripper holds, as the executor learned it at grasp time."""

    object_id: int
    tip_below_tcp_m: float
    """Distance from the TCP down to the held object's lowest point."""
    heading_tcp: float | None = None
    """Angle of the object's key (or long axis) in the TCP frame (see module docstring), when known."""
    width_m: float = 0.0
    heading_period: float = 2 * math.pi
    """2 pi for a key; pi for a long axis (a bar is the same turned half a turn)."""
    T_base_tcp_grasp: FloatArray | None = field(default=None, compare=False)
    """Where the TCP was when the fingers closed (perception moves the part's envelope from there)."""


@dataclass(frozen=True)
class Predicted:
    """The state a call leaves behind, for checking the next call of the same goal."""

    T_base_tcp: FloatArray
    held: Held | None


@dataclass(frozen=True)
class CallPlan:
    """Key TCP poses of one call, in order; the executor moves through them, safety checks them."""

    name: str
    poses: list[FloatArray] = field(default_factory=list)
    after: Predicted | None = None
    geometry: ObjectGeometry | None = None


def entry_point(geo: ObjectGeometry) -> tuple[FloatArray, FloatArray]:
    """Expected entry point and the insertion direction (into the opening), base frame."""
    return geo.entry_base.p_base.copy(), geo.entry_base.into_base.copy()


def target_heading(geo: ObjectGeometry) -> tuple[float | None, float]:
    """The target's heading and its period: a key (2 pi) or a slot's axis (pi)."""
    if geo.heading is not None:
        return geo.heading, 2 * math.pi
    if geo.entry is not None and geo.entry.kind in ("slot", "throat") and abs(float(geo.entry.axis[2])) < 0.5:
        # (a slot's and its throat's axis is the slot's length; a bore's throat has the bore's axis, no heading)
        return math.atan2(float(geo.entry.axis[1]), float(geo.entry.axis[0])), math.pi
    return None, 2 * math.pi


def aligned_yaw(current_yaw: float, held: Held | None, geo: ObjectGeometry, yaw_offset: float) -> float:
    """TCP yaw that puts the held object's heading onto the target's (key base angle = yaw - heading_tcp)."""
    theta, period = target_heading(geo)
    if theta is None or held is None or held.heading_tcp is None:
        return wrap(current_yaw + yaw_offset)
    if held.heading_period < period:
        # The held part only has a long axis (period pi) but the target is keyed: nothing to align.
        return wrap(current_yaw + yaw_offset)
    yaw = theta + held.heading_tcp + yaw_offset
    # Among the equivalent yaws (period), take the one nearest the current wrist yaw.
    k = round((current_yaw - yaw) / period)
    return yaw + k * period


def grasp_yaw(current_yaw: float, geo: ObjectGeometry, extra: float) -> float:
    """Fingers (TCP y) across the object's narrowest direction, the nearer of the two equivalent yaws."""
    yaw = geo.minor_yaw - math.pi / 2 + extra
    k = round((current_yaw - yaw) / math.pi)
    return yaw + k * math.pi


ROUND_ELONGATION = 1.5
"""Below this major/minor sigma ratio an object seen from above is round: its narrow side is noise."""


def look_yaw(current_yaw: float, geo: ObjectGeometry, heading: float) -> float:
    """Wrist yaw for a look at ``geo``. A round object (its narrow side is noise): ``heading`` from
    base +x, not folded by a half turn, since the wrist camera sits off the tool axis and yaw and
    yaw + pi look at opposite sides of the part (a key rib is on one). An elongated one: ``heading``
    from its narrow side, the nearer of the two yaws (its narrow axis has no sign, both sides mirror)."""
    if geo.elongation < ROUND_ELONGATION:
        return heading
    return grasp_yaw(current_yaw, geo, heading)


MAX_OPEN_M = 0.08
"""The Franka Hand's largest opening."""
OPEN_MARGIN_M = 0.03
"""How much wider than the part the fingers open before a grasp (and no narrower than 4 cm): a margin."""


def open_width(width_m: float) -> float:
    """How wide the fingers open over a part ``width_m`` wide (0: unknown, fully open)."""
    return min(MAX_OPEN_M, max(width_m + OPEN_MARGIN_M, 0.04)) if width_m > 0 else MAX_OPEN_M


def grasp_height(geo: ObjectGeometry) -> float:
    height = 2.0 * float(geo.half_extents[2])
    return max(geo.top_z - float(np.clip(0.33 * height, 0.005, 0.015)), geo.bottom_z + TABLE_CLEARANCE_M)
