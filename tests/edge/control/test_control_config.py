"""Every control setting's range is enforced, and a bad value raises ConfigError naming it."""

from __future__ import annotations

import pytest
from config_cases import check_ranges, configs_in
from progvlm.common.errors import ConfigError
from progvlm.edge.control import config
from progvlm.edge.control.config import ControlConfig, WorkspaceBox


@pytest.mark.parametrize("model", configs_in(config), ids=lambda c: c.__name__)
def test_each_range_is_enforced(model: type) -> None:
    assert model is WorkspaceBox or check_ranges(model) > 0


def test_messages_name_the_path_value_and_range() -> None:
    with pytest.raises(ConfigError, match=r"^ControlConfig.max_scene_age_s must be in \[0.01, 60\], got -1$"):
        ControlConfig(max_scene_age_s=-1)
    with pytest.raises(ConfigError, match=r"^ControlConfig.caps.max_speed_mps must be in \[0.001, 1\], got 5$"):
        ControlConfig(caps={"max_speed_mps": 5})
    with pytest.raises(ConfigError, match=r"^ControlConfig.workspace: workspace lo \(1.0, 0.0, 0.0\) must be below hi"):
        ControlConfig(workspace={"lo": (1, 0, 0), "hi": (0, 1, 1)})
    assert ControlConfig(support_z_m=None).support_z_m is None
