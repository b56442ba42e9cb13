"""The edge's hard limits as the cloud sees them: the workspace box and the force and speed caps.

The edge is the source: it builds :class:`Limits` from its control configuration
(``progvlm.edge.control.safety.limits_of``) and sends it in every scene graph
(``SceneGraph.limits``). The cloud bounds the catalogue it shows the VLM, and the
arguments it accepts, with the limits of the scene it plans on; a scene without the
field means the edge's defaults (``Limits()``, equal to ``ControlConfig()``'s, which a
test keeps true). The edge still re-checks every goal: these bounds only stop the cloud
from proposing what the edge would refuse.

Narrowed arguments (function, argument -> interval):

* ``move_to`` ``x``, ``y``, ``z``: the workspace box (m, base frame);
* ``insert`` ``max_force``: up to ``max_insert_force_n``; ``grasp`` ``force``: up to ``max_grasp_force_n``.

``max_speed_mps`` is the TCP speed at ``speed=1.0``: shown in the prompt so the fraction has a meaning.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

Coord = Annotated[float, Field(ge=-10.0, le=10.0, allow_inf_nan=False)]
Force = Annotated[float, Field(ge=0.0, le=1000.0, allow_inf_nan=False)]
Speed = Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)]

Interval = tuple[float | None, float | None]


class Limits(BaseModel):
    """Workspace box and caps; defaults are the edge's ``ControlConfig()`` defaults.

    Scalar fields and no cross-field validator, because the scene graph's compiled twin
    (common/compiled.py) carries neither tuples nor validators: the edge's ``WorkspaceBox``
    orders its corners, and a box received unordered only makes every bounded argument fail."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    x_min_m: Coord = 0.2
    x_max_m: Coord = 0.8
    y_min_m: Coord = -0.6
    y_max_m: Coord = 0.6
    z_min_m: Coord = 0.005
    z_max_m: Coord = 0.7
    max_insert_force_n: Force = 30.0
    max_grasp_force_n: Force = 70.0
    max_speed_mps: Speed = 0.25

    @property
    def workspace_lo_m(self) -> tuple[float, float, float]:
        return self.x_min_m, self.y_min_m, self.z_min_m

    @property
    def workspace_hi_m(self) -> tuple[float, float, float]:
        return self.x_max_m, self.y_max_m, self.z_max_m

    @classmethod
    def of_box(cls, lo: tuple[float, float, float], hi: tuple[float, float, float], **caps: float) -> Limits:
        """From a workspace box's corners and the caps (keyword names as the fields)."""
        return cls(x_min_m=lo[0], y_min_m=lo[1], z_min_m=lo[2], x_max_m=hi[0], y_max_m=hi[1], z_max_m=hi[2], **caps)

    def intervals(self) -> dict[tuple[str, str], Interval]:
        """``{(function, argument): (lo, hi)}`` the limits impose (None: that side is not limited)."""
        # Rounded to 1 um / 1 mN: the scene graph carries floats as float32, and 0.2 m arriving as
        # 0.20000000298 must not refuse a move to exactly 0.2 m that the edge's float64 box allows.
        lo = [round(v, 6) for v in self.workspace_lo_m]
        hi = [round(v, 6) for v in self.workspace_hi_m]
        return {
            ("move_to", "x"): (lo[0], hi[0]),
            ("move_to", "y"): (lo[1], hi[1]),
            ("move_to", "z"): (lo[2], hi[2]),
            ("insert", "max_force"): (None, round(self.max_insert_force_n, 3)),
            ("grasp", "force"): (None, round(self.max_grasp_force_n, 3)),
        }


DEFAULT_LIMITS = Limits()
