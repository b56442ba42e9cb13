"""Every sim setting's range is enforced, and a bad value raises ConfigError naming it."""

from __future__ import annotations

import pytest
from config_cases import check_ranges
from progvlm.common.errors import ConfigError
from progvlm.sim.camera_model import CameraConfig
from progvlm.sim.depth_noise import DepthNoiseConfig
from progvlm.sim.faults import FaultConfig
from progvlm.sim.world import WorldConfig


@pytest.mark.parametrize("model", [CameraConfig, DepthNoiseConfig, FaultConfig, WorldConfig], ids=lambda c: c.__name__)
def test_each_range_is_enforced(model: type) -> None:
    assert check_ranges(model) > 0


def test_messages_name_the_path_value_and_range() -> None:
    with pytest.raises(ConfigError, match=r"^FaultConfig.drop_frame_prob must be in \[0, 1\), got 1.0$"):
        FaultConfig(drop_frame_prob=1.0)
    with pytest.raises(ConfigError, match=r"^FaultConfig.slip_mm must be in \[-20, 20\], got 25.0$"):
        FaultConfig(**{"slip_mm": 25.0})  # as the episode spec passes them
    with pytest.raises(ConfigError, match=r"^WorldConfig.camera.fovy_deg must be in \[10, 120\], got 5$"):
        WorldConfig(camera={"fovy_deg": 5})
    with pytest.raises(ConfigError, match=r"FaultConfig.slip is not a setting of FaultConfig"):
        FaultConfig(slip=2.0)  # type: ignore[call-arg]
    assert FaultConfig(slip_mm=2.0).any_active and not FaultConfig().any_active


def test_scaled_noise_is_validated() -> None:
    assert DepthNoiseConfig().scaled(2.0).scale == 2.0
    with pytest.raises(ConfigError, match=r"DepthNoiseConfig.scale must be in \[0, 100\], got -1.0"):
        DepthNoiseConfig().scaled(-1.0)
