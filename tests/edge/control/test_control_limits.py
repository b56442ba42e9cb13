"""The edge is the source of the limits the cloud is shown: built from its control config, enforced by safety."""

from __future__ import annotations

import pytest
from progvlm.common.errors import SafetyRefusal
from progvlm.common.limits import DEFAULT_LIMITS
from progvlm.common.messages import ActionCall
from progvlm.edge.control.config import ControlConfig
from progvlm.edge.control.safety import Safety, check_call, limits_of


def test_default_limits_are_the_default_control_config() -> None:
    assert limits_of(ControlConfig()) == DEFAULT_LIMITS  # a cloud shown no limits assumes these


def test_limits_follow_the_config() -> None:
    cfg = ControlConfig(workspace={"lo": (0.3, -0.4, 0.01), "hi": (0.7, 0.4, 0.5)},
                        caps={"max_insert_force_n": 18.0, "max_grasp_force_n": 40.0, "max_speed_mps": 0.1})
    lim = limits_of(cfg)
    assert lim.workspace_lo_m == (0.3, -0.4, 0.01) and lim.workspace_hi_m == (0.7, 0.4, 0.5)
    assert (lim.max_insert_force_n, lim.max_grasp_force_n, lim.max_speed_mps) == (18.0, 40.0, 0.1)


def test_safety_enforces_the_limits_it_publishes() -> None:
    safety = Safety(ControlConfig(caps={"max_insert_force_n": 18.0}))
    assert safety.limits.max_insert_force_n == 18.0
    call = check_call(ActionCall(name="insert", args={"target_id": 1, "depth": 0.01, "max_force": 20.0}), "fine")
    with pytest.raises(SafetyRefusal) as err:
        safety._check_caps([call])
    assert err.value.code == "force"
