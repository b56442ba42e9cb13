"""Validated configuration of the edge controller: workspace, caps, staleness, fine-motion gains.

Every value is checked when the config is built; a bad one raises
:class:`~progvlm.common.errors.ConfigError` naming the field, the valid range and the value
(:mod:`progvlm.common.config`)::

    >>> ControlConfig(caps={"max_speed_mps": 5})
    ConfigError: ControlConfig.caps.max_speed_mps must be in [0.001, 1], got 5

How fast coarse motion goes is one number, the *dynamics factor*: the fraction of the FR3's joint and
Cartesian velocity, acceleration and jerk limits that coarse moves and straight lines may use
(:func:`at_dynamics`). ``ControlConfig()`` is the conservative real-robot default (0.3 of the joint
limits, a 0.25 m/s TCP speed cap, 1 m/s^2); the simulator runs at ``SIM_DYNAMICS_FACTOR`` by default
(``progvlm sim --dynamics-factor``), ``progvlm edge --dynamics-factor`` sets it on a robot. Fine motion
(contact, search, insertion) has its own gains (``FineGains``) and is not scaled.
"""

from __future__ import annotations

from typing import Any, Self

from progvlm.common.config import Config
from pydantic import Field, model_validator

Vec3 = tuple[float, float, float]


class WorkspaceBox(Config):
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


class Caps(Config):
    """Hard limits no call may exceed, whatever it asks for."""

    max_speed_mps: float = Field(0.25, ge=0.001, le=1.0)
    """TCP speed at speed=1.0."""
    max_dynamics_factor: float = Field(0.4, ge=0.01, le=1.0)
    """Fraction of the FR3 joint vel/acc/jerk limits."""
    max_insert_force_n: float = Field(30.0, ge=1.0, le=60.0)
    max_grasp_force_n: float = Field(70.0, ge=1.0, le=140.0)
    max_contact_force_n: float = Field(45.0, ge=5.0, le=150.0)
    """Abort any motion whose wrist force exceeds this."""


class FineGains(Config):
    """Force-guarded fine motion (guarded approach, spiral search, compliant insertion, jam back-off)."""

    approach_speed_mps: float = Field(0.01, ge=0.0005, le=0.05)
    contact_force_n: float = Field(2.5, ge=0.5, le=20.0)
    """Axial force that counts as contact."""
    max_approach_m: float = Field(0.04, ge=0.001, le=0.1)
    """Give up the guarded approach after this travel."""
    search_force_n: float = Field(4.0, ge=0.5, le=30.0)
    """Axial force held while searching."""
    search_speed_mps: float = Field(0.006, ge=0.0005, le=0.05)
    twist_speed_rps: float = Field(1.0, ge=0.05, le=3.0)
    """Turn rate of the ``twist`` search about the insertion axis."""
    spiral_pitch_m: float = Field(0.0005, ge=0.0001, le=0.005)
    """Radial growth per turn."""
    drop_m: float = Field(0.0015, ge=0.0002, le=0.01)
    """Axial drop below the contact height that means entry."""
    admittance_mps_per_n: float = Field(0.002, ge=0.0, le=0.05)
    """Axial force-error to velocity gain."""
    lateral_compliance_mps_per_n: float = Field(0.0005, ge=0.0, le=0.05)
    """Lateral force to velocity gain."""
    insert_speed_mps: float = Field(0.008, ge=0.0005, le=0.05)
    jam_time_s: float = Field(0.4, ge=0.02, le=5.0)
    """No depth progress for this long at the force limit = jam."""
    jam_backoff_m: float = Field(0.002, ge=0.0, le=0.02)
    bottom_tol_m: float = Field(0.0025, ge=0.0, le=0.01)
    """A stall this close to the goal depth is the bottom, not a jam (in-hand slip moves the tip along
    the tool axis by up to a few mm)."""
    max_jams: int = Field(3, ge=0, le=20)
    max_fine_s: float = Field(20.0, ge=0.5, le=60.0)
    """Time budget of one fine primitive."""


class ControlConfig(Config):
    """Everything the executor, safety and server need; defaults suit the FR3 in the sim."""

    workspace: WorkspaceBox = WorkspaceBox()
    caps: Caps = Caps()
    fine: FineGains = FineGains()
    max_scene_age_s: float = Field(2.0, ge=0.01, le=60.0)
    """Refuse goals planned on older scenes."""
    dynamics_factor: float = Field(0.3, ge=0.01, le=1.0)
    """Ruckig limits = FR3 limits x this."""
    cartesian_acc_mps2: float = Field(1.0, ge=0.01, le=10.0)
    cartesian_jerk_mps3: float = Field(20.0, ge=0.1, le=4500.0)
    obstacle_clearance_m: float = Field(0.05, ge=0.0, le=0.5)
    """Via-points pass this high above obstacles."""
    coarse_dip_tol_m: float = Field(0.02, ge=0.0, le=0.5)
    """A joint-space coarse move whose tool point would sag more than this below the straight line
    between its ends goes as a straight Cartesian line instead: the obstacle model reasons about
    straight lines, and a wrist turning the long way round can sweep the fingers 10 cm down."""
    tcp_offset_m: float = Field(0.1034, ge=0.0, le=0.5)
    support_z_m: float | None = Field(0.0, ge=-1.0, le=1.0)
    """Work-surface height in the base frame. Objects stand on it: envelopes are clipped to it (None: do
    not clip)."""
    reach_tol_m: float = Field(0.0005, ge=1e-5, le=0.01)
    """Coarse moves finish within this of the target."""
    grasp_width_tol_m: float = Field(0.008, ge=0.0005, le=0.03)
    """Finger width must match the object within this."""
    min_grasp_force_n: float = Field(1.0, ge=0.0, le=50.0)
    """Grasp holds only with at least this finger force."""
    streaming: bool | None = None
    """True: send trajectories one control period at a time through ``servo_joints`` (the sim, any
    1 kHz driver); False: hand each whole trajectory to ``follow_joint_trajectory`` (franky);
    None: ask the robot (``supports_streaming``, default True)."""
    seen_goal_ids: int = Field(100_000, ge=10, le=10_000_000)
    """Goal ids remembered to refuse duplicates."""


FR3_CARTESIAN_LIMITS: tuple[float, float, float] = (3.0, 9.0, 4500.0)
"""The FR3's Cartesian translation limits (Franka's datasheet, as libfranka enforces them): velocity m/s,
acceleration m/s^2, jerk m/s^3. The joint limits are in :mod:`progvlm.edge.control.motion`."""
SIM_DYNAMICS_FACTOR = 0.7
"""The simulator's default dynamics factor: higher than a real robot's conservative default (0.3), since
nothing can be hurt there; fine motion is unchanged by it."""


def at_dynamics(factor: float, base: ControlConfig | None = None) -> ControlConfig:
    """``base`` (default ``ControlConfig()``) with coarse moves and lines at ``factor`` of the FR3's limits:
    joint limits x factor (``dynamics_factor``, and the cap on it), TCP speed cap, line acceleration and jerk
    = FR3 Cartesian limits x factor (the speed cap at most 1 m/s). Raises ``ConfigError`` outside (0, 1]."""
    ControlConfig(dynamics_factor=factor)  # a bad factor raises the ConfigError naming this field first
    fields = (base or ControlConfig()).model_dump()
    v, a, j = FR3_CARTESIAN_LIMITS
    fields["caps"].update(max_speed_mps=min(1.0, v * factor), max_dynamics_factor=factor)
    fields.update(dynamics_factor=factor, cartesian_acc_mps2=a * factor, cartesian_jerk_mps3=j * factor)
    return ControlConfig(**fields)
