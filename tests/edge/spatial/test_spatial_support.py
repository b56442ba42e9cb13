"""The support plane's seeded RANSAC: the dominant plane despite clutter, the same in every run."""

from __future__ import annotations

import numpy as np
from progvlm.edge.spatial.support import ransac_plane, ransac_plane_model


def _table_with_clutter(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    table = np.column_stack([rng.uniform(0.2, 0.8, 600), rng.uniform(-0.3, 0.3, 600), rng.normal(0.0, 0.001, 600)])
    clutter = rng.uniform([0.3, -0.2, 0.02], [0.6, 0.2, 0.15], size=(300, 3))
    return np.vstack([table, clutter])


def test_ransac_finds_the_table_under_a_third_of_clutter() -> None:
    pts = _table_with_clutter(0)
    plane = ransac_plane(pts, np.array([0.5, 0.0, 0.5]))
    assert plane is not None
    assert plane.normal[2] > 0.999  # oriented towards the camera above
    assert abs(plane.offset) < 0.001


def test_ransac_is_a_function_of_its_points() -> None:
    pts = _table_with_clutter(1)
    models = [ransac_plane_model(pts, 0.01) for _ in range(5)]
    assert all(m is not None for m in models)
    for m in models[1:]:
        np.testing.assert_array_equal(m[0], models[0][0])  # type: ignore[index]
        np.testing.assert_array_equal(m[2], models[0][2])  # type: ignore[index]
    assert models[0][2][:600].mean() > 0.95 and models[0][2][600:].mean() < 0.2  # type: ignore[index]
