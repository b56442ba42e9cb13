"""The union of a still part's near-zone views (view_union), on a plug seen from two opposite sides."""

from __future__ import annotations

import numpy as np
from progvlm.edge.spatial.config import EnvelopeConfig, ViewUnionConfig, ZoneConfig
from progvlm.edge.spatial.ellipsoid import enclosing_ellipsoid
from progvlm.edge.spatial.envelopes import Envelope, SupportPlane, complete_to_support, fit
from progvlm.edge.spatial.partition import Zone, partition
from progvlm.edge.spatial.view_union import ViewUnion

PLANE = SupportPlane(normal=np.array([0.0, 0.0, 1.0]), offset=0.0)
AXIS_XY = np.array([0.5, 0.1])
EDGE_M = 0.001


def _plug_surface(rng: np.random.Generator, n: int = 6000) -> np.ndarray:
    """An upright Ø16 x 45 mm cylinder at AXIS_XY with a 3 mm wide, 2 mm proud, 16 mm tall rib on its +x side."""
    a = rng.uniform(-np.pi, np.pi, n)
    side = np.column_stack([0.008 * np.cos(a), 0.008 * np.sin(a), rng.uniform(0.0, 0.045, n)])
    side = side[~((np.abs(side[:, 1]) < 0.0015) & (side[:, 0] > 0) & (side[:, 2] < 0.016))]
    r = 0.008 * np.sqrt(rng.uniform(0, 1, n // 2))
    b = rng.uniform(-np.pi, np.pi, n // 2)
    cap = np.column_stack([r * np.cos(b), r * np.sin(b), np.full(n // 2, 0.045)])
    m = n // 10
    face = np.column_stack([np.full(m, 0.0099), rng.uniform(-0.0015, 0.0015, m), rng.uniform(0.0, 0.016, m)])
    flank = np.column_stack([rng.uniform(0.008, 0.010, m), rng.choice([-0.0015, 0.0015], m), rng.uniform(0.0, 0.016, m)])
    top = np.column_stack([rng.uniform(0.008, 0.010, m), rng.uniform(-0.0015, 0.0015, m), np.full(m, 0.016)])
    return np.vstack([side, cap, face, flank, top]) + np.array([*AXIS_XY, 0.0])


def _view(points: np.ndarray, towards_x: float, rng: np.random.Generator, noise_m: float = 0.0002) -> np.ndarray:
    """What a camera over the plug, off to the side ``towards_x`` (+1 or -1), sees: the cap and a little
    more than its own half of the sides (the two views overlap by 4 mm)."""
    seen = (points[:, 2] >= 0.0449) | ((points[:, 0] - AXIS_XY[0]) * towards_x >= -0.002)
    out = points[seen]
    return out + rng.normal(0.0, noise_m, out.shape)


def _look(union: ViewUnion, envelope: Envelope | None, p_base: np.ndarray, track_id: int = 0) -> Envelope:
    """One frame of a near-zone view through the union, as the pipeline folds it."""
    elements = partition(p_base, np.array([*AXIS_XY, 0.02]), ZoneConfig())
    fused = union.fit(track_id if envelope is not None else None, envelope, elements, p_base, p_base.mean(axis=0),
                      EnvelopeConfig(), EDGE_M, PLANE)
    union.add(track_id, fused, elements, p_base)
    return fused.envelope


def _true_centre(surface: np.ndarray) -> np.ndarray:
    return enclosing_ellipsoid(complete_to_support(surface, PLANE, 0.08), tol=1e-5).center


def test_two_opposite_views_enclose_the_whole_plug_and_one_view_does_not() -> None:
    rng = np.random.default_rng(0)
    surface = _plug_surface(rng)
    truth = _true_centre(surface)
    union = ViewUnion(ViewUnionConfig())
    env = None
    for _ in range(3):  # the side away from the rib, as the wrist camera sees it from the approach pose
        env = _look(union, env, _view(surface, -1.0, rng))
    assert env is not None
    one_view = float(np.linalg.norm(env.mean - truth))
    for _ in range(3):  # the wrist turned a half turn: the rib's side
        env = _look(union, env, _view(surface, +1.0, rng))
    both = float(np.linalg.norm(env.mean - truth))
    assert union.frames_of(0) == 6
    assert one_view > 0.0008, one_view  # the rib, unseen, is outside the envelope
    assert both < 0.0003, both


def test_the_union_restarts_when_the_part_moves_and_ends_with_keep() -> None:
    rng = np.random.default_rng(1)
    surface = _plug_surface(rng)
    union = ViewUnion(ViewUnionConfig())
    env = None
    for _ in range(2):
        env = _look(union, env, _view(surface, -1.0, rng))
    moved = surface + np.array([0.010, 0.0, 0.0])  # pushed 10 mm along x
    env = _look(union, env, _view(moved, +1.0, rng))
    assert union.frames_of(0) == 1  # the first view after the push starts a new union
    for _ in range(2):
        env = _look(union, env, _view(moved, +1.0, rng))
    assert union.frames_of(0) == 3
    assert float(np.linalg.norm(env.mean - _true_centre(moved))) < 0.0008  # nothing of the old place
    union.keep(set())  # e.g. grasped: it moves with the hand
    assert union.frames_of(0) == 0


def test_fuse_envelopes_off_is_the_single_view_fit() -> None:
    """Switched off, the envelope is exactly what fitting each view's element means alone gives."""
    rng = np.random.default_rng(2)
    surface = _plug_surface(rng)
    off = ViewUnion(ViewUnionConfig(fuse_envelopes=False))
    env = plain = None
    for side in (+1.0, +1.0, -1.0, -1.0):
        p_base = _view(surface, side, rng)
        env = _look(off, env, p_base)
        elements = partition(p_base, np.array([*AXIS_XY, 0.02]), ZoneConfig())
        means = np.column_stack([np.bincount(elements.inverse, weights=p_base[:, a]) for a in range(3)])
        means /= np.bincount(elements.inverse)[:, None]
        plain = fit(plain, means, p_base.mean(axis=0), Zone.NEAR, EnvelopeConfig(), EDGE_M, PLANE)[0]
        assert np.allclose(env.mean, plain.mean, atol=1e-12) and np.allclose(env.cov, plain.cov, atol=1e-15)
