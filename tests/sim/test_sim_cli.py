"""``progvlm scene`` writes viewable PNGs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from progvlm.common.cli import main


def test_scene_writes_rgb_depth_and_mask_pngs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "scene"
    assert main(["scene", "--task", "connector-docking", "--seed", "1", "--out", str(out),
                 "--width", "160", "--height", "120"]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"scene_rgb.png", "closeup_rgb.png", "wrist_rgb.png", "wrist_depth.png", "wrist_mask.png"} <= names
    depth = np.asarray(Image.open(out / "wrist_depth.png"))
    assert depth.shape == (120, 160) and depth.dtype == np.uint16
    assert 0.1 < np.median(depth[depth > 0]) * 1e-4 < 1.0  # 0.1 mm units -> metres
    mask = np.asarray(Image.open(out / "wrist_mask.png"))
    assert mask.max() > 0
    assert np.asarray(Image.open(out / "wrist_rgb.png")).shape == (120, 160, 3)
    assert str(out / "scene_rgb.png") in capsys.readouterr().out
