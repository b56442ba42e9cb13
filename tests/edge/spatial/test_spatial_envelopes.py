"""Gaussian envelopes: gating, zone strategies, convergence and rigid motion."""

from __future__ import annotations

import numpy as np
from progvlm.edge.spatial.config import EnvelopeConfig
from progvlm.edge.spatial.ellipsoid import mahalanobis_sq
from progvlm.edge.spatial.envelopes import Envelope, fit, gate, transform_envelope, unit_envelope
from progvlm.edge.spatial.partition import Zone

CFG = EnvelopeConfig(support_completion=False)


def _box_points(center: np.ndarray, half: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return center + rng.uniform(-1, 1, size=(n, 3)) * half


def test_new_object_grows_from_unit_envelope_to_enclose_it() -> None:
    c = np.array([0.5, 0.0, 0.02])
    pts = _box_points(c, np.array([0.06, 0.008, 0.018]), 3000)  # a 120 mm bar, wider than the unit gate
    env, inside = fit(None, pts, pts[0], Zone.MID, CFG, 0.004)
    assert inside.all()
    k2 = CFG.sigma_scale**2
    assert mahalanobis_sq(pts, env.mean, env.cov).max() <= k2 * (1 + 1e-6)
    assert np.linalg.norm(env.mean - c) < 0.003


def test_injected_outlier_cluster_is_rejected_by_the_gate() -> None:
    c = np.array([0.4, 0.1, 0.02])
    obj = _box_points(c, np.array([0.01, 0.01, 0.02]), 1500)
    prior, _ = fit(None, obj, c, Zone.NEAR, CFG, 0.001)
    cluster = _box_points(c + np.array([0.08, 0.0, 0.0]), np.array([0.005, 0.005, 0.005]), 300, seed=1)
    pts = np.vstack([obj, cluster])
    env, inside = fit(prior, pts, c, Zone.NEAR, CFG, 0.001)
    assert not inside[len(obj):].any() and inside[: len(obj)].mean() > 0.99
    assert np.linalg.norm(env.mean - c) < 0.0015
    assert not gate(cluster, env, CFG.gamma).any()


def test_far_zone_is_unit_envelope_at_centroid_point() -> None:
    p = np.array([0.9, 0.3, 0.05])
    env, _ = fit(None, _box_points(p, np.array([0.02] * 3), 100), p, Zone.FAR, CFG, 0.016)
    assert np.allclose(env.mean, p) and np.allclose(env.cov, np.eye(3) * CFG.unit_sigma_m**2)
    assert env.zone == Zone.FAR


def test_converged_envelope_is_kept_without_refit() -> None:
    c = np.array([0.5, 0.0, 0.02])
    env: Envelope | None = None
    for k in range(6):
        pts = _box_points(c, np.array([0.02, 0.01, 0.01]), 2000, seed=k)
        env, _ = fit(env, pts, c, Zone.MID, CFG, 0.004)
    assert env is not None and env.converged
    refits = env.refits
    env2, _ = fit(env, _box_points(c, np.array([0.02, 0.01, 0.01]), 2000, seed=99), c, Zone.MID, CFG, 0.004)
    assert env2.refits == refits
    moved = _box_points(c + [0.02, 0, 0], np.array([0.02, 0.01, 0.01]), 2000, seed=7)
    env3, _ = fit(env2, moved, c, Zone.MID, CFG, 0.004)
    assert env3.refits > refits


def test_transform_moves_mean_and_rotates_cov() -> None:
    env = Envelope(np.array([0.1, 0.0, 0.0]), np.diag([4e-4, 1e-4, 1e-4]), Zone.NEAR)
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [0.0, 0.0, 0.2]
    out = transform_envelope(env, T)
    assert np.allclose(out.mean, [0.0, 0.1, 0.2]) and np.allclose(np.diag(out.cov), [1e-4, 4e-4, 1e-4])
    assert unit_envelope(out.mean, Zone.FAR, CFG).cov[0, 0] == CFG.unit_sigma_m**2


def test_support_completion_adds_each_points_shadow_on_the_plane() -> None:
    from progvlm.edge.spatial.envelopes import SupportPlane, complete_to_support

    normal = np.array([0.01, -0.02, 1.0]) / np.linalg.norm([0.01, -0.02, 1.0])
    plane = SupportPlane(normal=normal, offset=-0.001)
    pts = _box_points(np.array([0.5, 0.0, 0.02]), np.array([0.03, 0.01, 0.015]), 400, seed=0)
    out = complete_to_support(pts, plane, 0.08)
    assert out.shape == (2 * len(pts), 3) and np.array_equal(out[: len(pts)], pts)
    assert np.allclose(plane.height(out[len(pts):]), 0.0, atol=1e-15)  # on the plane ...
    shift = out[len(pts):] - pts
    assert np.allclose(np.cross(shift, normal), 0.0, atol=1e-15)  # ... straight below each point
    lifted = pts + [0.0, 0.0, 0.2]  # far above the support: not completed
    assert np.array_equal(complete_to_support(lifted, plane, 0.08), lifted)
    assert complete_to_support(pts, None, 0.08) is pts
