"""Every spatial setting's range is enforced, and a bad value raises ConfigError naming it."""

from __future__ import annotations

import pytest
from config_cases import check_ranges, configs_in
from progvlm.common.errors import ConfigError
from progvlm.edge.spatial import config
from progvlm.edge.spatial.config import SpatialConfig, ZoneConfig


@pytest.mark.parametrize("model", configs_in(config), ids=lambda c: c.__name__)
def test_each_range_is_enforced(model: type) -> None:
    assert model == SpatialConfig or check_ranges(model) > 0


def test_messages_name_the_path_value_and_range() -> None:
    with pytest.raises(ConfigError, match=r"^ZoneConfig.r1_m must be in \(0, 1\], got -0.3$"):
        ZoneConfig(r1_m=-0.3)
    with pytest.raises(ConfigError, match=r"^SpatialConfig.zones: r1_m must be less than r2_m, got r1_m=0.5 and r2_m=0.4$"):
        SpatialConfig(zones={"r1_m": 0.5, "r2_m": 0.4})
    with pytest.raises(ConfigError, match="l1_m < l2_m < l3_m"):
        ZoneConfig(l1_m=0.01, l2_m=0.004)
    with pytest.raises(ConfigError, match=r"^SpatialConfig.envelopes.alpha must be in \[0, 1\), got 1.0$"):
        SpatialConfig.model_validate({"envelopes": {"alpha": 1.0}})
    with pytest.raises(ConfigError, match=r"SpatialConfig.frames.on_bad_frame must be 'raise' or 'skip', got 'drop'"):
        SpatialConfig(frames={"on_bad_frame": "drop"})
