"""Validated configuration of the edge controller: workspace, caps, staleness, fine-motion gains.

Every value is checked when the config is built; a bad one raises
:class:`~progvlm.common.errors.ConfigError` naming the field, the value and the valid range::

    >>> ControlConfig(caps={"max_speed_mps": 5})
    ConfigError: caps: max_speed_mps = 5 is outside [0.001, 1.0]
"""

from __future__ import annotations

from typing import Any, Self

from progvlm.common.errors import ConfigError
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

Vec3 = tuple[float, float, float]


def _bounds(model: type[BaseModel], loc: tuple[Any, ...]) -> str:
    """``[lo, hi]`` of the field at ``loc`` (nested models followed), or ``""``."""
    cls: Any = model
    info = None
    for part in loc:
        if not (isinstance(cls, type) and issubclass(cls, BaseModel)) or part not in cls.model_fields:
            break
        info = cls.model_fields[part]
        cls = info.annotation
    if info is None:
        return ""
    lo = hi = None
    for meta in info.metadata:
        lo = getattr(meta, "ge", None) if getattr(meta, "ge", None) is not None else lo
        lo = getattr(meta, "gt", None) if getattr(meta, "gt", None) is not None else lo
        hi = getattr(meta, "le", None) if getattr(meta, "le", None) is not None else hi
        hi = getattr(meta, "lt", None) if getattr(meta, "lt", None) is not None else hi
    return f" is outside [{lo}, {hi}]" if lo is not None or hi is not None else ""


class _Config(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            parts = []
            for err in exc.errors():
                loc = tuple(err["loc"])
                name = ".".join(str(p) for p in loc) or type(self).__name__
                rng = _bounds(type(self), loc)
                shown = f" = {err['input']!r}" if "input" in err and not isinstance(err["input"], dict) else ""
                msg = str(err["msg"]).removeprefix("Value error, ")
                if err["type"] == "value_error":
                    parts.append(f"{name}: {msg}" if loc else msg)
                else:
                    parts.append(f"{name}{shown}{rng or ': ' + msg}")
            raise ConfigError("; ".join(parts)) from None


def _r(lo: float, hi: float, default: float, doc: str = "") -> Any:
    return Field(default, ge=lo, le=hi, description=doc)


class WorkspaceBox(_Config):
    """Axis-aligned box in the base frame that every TCP target must lie in."""

    lo: Vec3 = (0.2, -0.6, 0.005)
    hi: Vec3 = (0.8, 0.6, 0.7)

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if any(a >= b for a, b in zip(self.lo, self.hi, strict=True)):
            raise ValueError(f"workspace lo {self.lo} must be below hi {self.hi} on every axis")
        return self

    def contains(self, p: Any, margin: float = 0.0) -> bool:
        return all(lo - margin <= float(v) <= hi + margin for v, lo, hi in zip(p, self.lo, self.hi, strict=True))


class Caps(_Config):
    """Hard limits no call may exceed, whatever it asks for."""

    max_speed_mps: float = _r(0.001, 1.0, 0.25, "TCP speed at speed=1.0")
    max_dynamics_factor: float = _r(0.01, 1.0, 0.4, "fraction of the FR3 joint vel/acc/jerk limits")
    max_insert_force_n: float = _r(1.0, 60.0, 30.0)
    max_grasp_force_n: float = _r(1.0, 140.0, 70.0)
    max_contact_force_n: float = _r(5.0, 150.0, 45.0, "abort any motion whose wrist force exceeds this")


class FineGains(_Config):
    """Force-guarded fine motion (guarded approach, spiral search, compliant insertion, jam back-off)."""

    approach_speed_mps: float = _r(0.0005, 0.05, 0.01)
    contact_force_n: float = _r(0.5, 20.0, 2.5, "axial force that counts as contact")
    max_approach_m: float = _r(0.001, 0.1, 0.04, "give up the guarded approach after this travel")
    search_force_n: float = _r(0.5, 30.0, 4.0, "axial force held while searching")
    search_speed_mps: float = _r(0.0005, 0.05, 0.006)
    spiral_pitch_m: float = _r(0.0001, 0.005, 0.0005, "radial growth per turn")
    drop_m: float = _r(0.0002, 0.01, 0.0015, "axial drop below the contact height that means entry")
    admittance_mps_per_n: float = _r(0.0, 0.05, 0.002, "axial force-error to velocity gain")
    lateral_compliance_mps_per_n: float = _r(0.0, 0.05, 0.0005, "lateral force to velocity gain")
    insert_speed_mps: float = _r(0.0005, 0.05, 0.008)
    jam_time_s: float = _r(0.02, 5.0, 0.4, "no depth progress for this long at the force limit = jam")
    jam_backoff_m: float = _r(0.0, 0.02, 0.002)
    bottom_tol_m: float = _r(0.0, 0.01, 0.0025, "a stall this close to the goal depth is the bottom, not a jam "
                             "(in-hand slip moves the tip along the tool axis by up to a few mm)")
    max_jams: int = Field(3, ge=0, le=20)
    max_fine_s: float = _r(0.5, 60.0, 20.0, "time budget of one fine primitive")


class ControlConfig(_Config):
    """Everything the executor, safety and server need; defaults suit the FR3 in the sim."""

    workspace: WorkspaceBox = WorkspaceBox()
    caps: Caps = Caps()
    fine: FineGains = FineGains()
    max_scene_age_s: float = _r(0.01, 60.0, 2.0, "refuse goals planned on older scenes")
    dynamics_factor: float = _r(0.01, 1.0, 0.3, "Ruckig limits = FR3 limits x this")
    cartesian_acc_mps2: float = _r(0.01, 10.0, 1.0)
    cartesian_jerk_mps3: float = _r(0.1, 1000.0, 20.0)
    obstacle_clearance_m: float = _r(0.0, 0.5, 0.05, "via-points pass this high above obstacles")
    envelope_sigma: float = _r(0.5, 5.0, 2.0, "object extent = this x sqrt(eig(Sigma))")
    tcp_offset_m: float = _r(0.0, 0.5, 0.1034)
    support_z_m: float | None = Field(0.0, ge=-1.0, le=1.0, description="work-surface height in the base frame")
    """Objects stand on this surface: envelopes are clipped to it (None: do not clip)."""
    reach_tol_m: float = _r(1e-5, 0.01, 0.0005, "coarse moves finish within this of the target")
    grasp_width_tol_m: float = _r(0.0005, 0.03, 0.008, "finger width must match the object within this")
    min_grasp_force_n: float = _r(0.0, 50.0, 1.0, "grasp holds only with at least this finger force")
    streaming: bool | None = None
    """True: send trajectories one control period at a time through ``servo_joints`` (the sim, any
    1 kHz driver); False: hand each whole trajectory to ``follow_joint_trajectory`` (franky);
    None: ask the robot (``supports_streaming``, default True)."""
    seen_goal_ids: int = Field(100_000, ge=10, le=10_000_000, description="duplicate-goal memory")
