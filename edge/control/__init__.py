"""progvlm.edge.control: the edge's moving half.

One module per stage: ``kinematics`` (FR3 on Pinocchio), ``motion`` (Ruckig),
``targets``/``calls`` (scene graph -> TCP poses), ``safety`` (checks before motion),
``obstacles`` (via-points), ``fine`` (force-guarded insertion), ``executor`` (calls ->
robot) and ``report`` (its results), ``server`` (Zenoh action server), ``config``.
The names below are re-exported lazily, so importing one stage does
not import the others.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ActionServer": "server", "ControlConfig": "config", "Executor": "executor", "Fr3Kinematics": "kinematics",
    "IKResult": "kinematics", "JointTrajectory": "motion", "Report": "report", "Safety": "safety",
    "SceneStore": "safety", "plan_cartesian_line": "motion", "plan_joint_trajectory": "motion",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}. Available: {', '.join(__all__)}")
