"""One geometry on both sides: properties of common/geometry.py, and the cloud's and the edge's
entry point for the same object are the same point."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.cloud import sections
from progvlm.common import geometry
from progvlm.common.messages import Component, SceneObject
from progvlm.edge.control.targets import entry_point as edge_entry_point
from progvlm.edge.control.targets import object_geometry

size = st.floats(0.004, 0.15)
angle = st.floats(-math.pi, math.pi)
coord = st.floats(-0.5, 0.5)


def Rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def box(half: tuple[float, float, float], yaw: float = 0.0, center: tuple[float, float, float] = (0.5, 0.0, 0.0),
        components: list[Component] | None = None, zone: str = "near") -> SceneObject:
    """A solid box's envelope as the edge publishes it: Sigma = its covariance, diag(h^2 / 3)."""
    R = Rz(yaw)
    cov = R @ np.diag(np.square(half) / 3.0) @ R.T
    c = list(center) if center[2] else [center[0], center[1], half[2]]  # standing on z = 0
    return SceneObject(id=7, category="slot", mean=c, cov=cov, zone=zone, components=components or [])  # type: ignore[arg-type]


@settings(max_examples=60, deadline=None)
@given(hx=size, hy=size, hz=size)
def test_extent_of_an_upright_box_is_its_half_sizes(hx: float, hy: float, hz: float) -> None:
    e = geometry.extent(box((hx, hy, hz)))
    np.testing.assert_allclose(e.half_extents_m, [hx, hy, hz], rtol=1e-5)
    assert e.top_z == pytest.approx(2 * hz, rel=1e-5) and e.bottom_z == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(hx=size, hy=size, hz=size, yaw=angle, floor=st.floats(-0.2, 0.2))
def test_floor_clips_the_bottom_and_never_moves_the_top(hx: float, hy: float, hz: float, yaw: float, floor: float) -> None:
    obj = box((hx, hy, hz), yaw)
    free, clipped = geometry.extent(obj), geometry.extent(obj, floor)
    assert clipped.top_z == pytest.approx(free.top_z, abs=1e-9)
    if free.bottom_z < floor < free.top_z:
        assert clipped.bottom_z == pytest.approx(floor, abs=1e-9)
    else:
        assert clipped.bottom_z == pytest.approx(free.bottom_z, abs=1e-9)
    assert np.all(clipped.half_extents_m >= 0)
    np.testing.assert_allclose(clipped.center_base[:2], free.center_base[:2])


@settings(max_examples=80, deadline=None)
@given(hx=st.floats(0.03, 0.15), ratio=st.floats(1.3, 8.0), hz=size, yaw=angle)
def test_principal_yaw_is_the_long_axis_folded_to_a_half_turn(hx: float, ratio: float, hz: float, yaw: float) -> None:
    obj = box((hx, hx / ratio, hz), yaw)
    want = (math.degrees(yaw) + 90.0) % 180.0 - 90.0
    got = geometry.principal_yaw_deg(obj)
    assert -90.0 <= got < 90.0
    assert abs(math.remainder(got - want, 180.0)) < 1e-6
    axes = geometry.horizontal_axes(obj)
    assert axes.elongation == pytest.approx(ratio, rel=1e-6)
    assert abs(math.remainder(axes.major_yaw_rad - axes.minor_yaw_rad, math.pi)) == pytest.approx(math.pi / 2)


@settings(max_examples=60, deadline=None)
@given(half=st.tuples(size, size, size), yaw=angle, t=st.tuples(coord, coord, coord),
       kind=st.sampled_from(["bore", "slot", "throat", None]), axis_tilt=st.floats(-0.3, 0.3))
def test_entry_moves_with_the_object(half: tuple[float, float, float], yaw: float, t: tuple[float, float, float],
                                     kind: str | None, axis_tilt: float) -> None:
    """Translating an object (envelope and components) translates its entry; the direction is unit and downward."""
    top = 2 * half[2]

    def make(shift: np.ndarray) -> SceneObject:
        comps = [] if kind is None else [Component(name="c", kind=kind, center=np.array([0.51, 0.01, top - 0.01]) + shift,  # type: ignore[arg-type]
                                                   axis=[math.sin(axis_tilt), 0.0, math.cos(axis_tilt)])]
        o = box(half, yaw, components=comps)
        return o.model_copy(update={"mean": np.asarray(o.mean) + shift})

    shift = np.array(t)
    a, b = geometry.entry_point(make(np.zeros(3))), geometry.entry_point(make(shift))
    np.testing.assert_allclose(b.p_base - a.p_base, shift, atol=1e-6)
    np.testing.assert_allclose(b.into_base, a.into_base, atol=1e-9)
    assert np.linalg.norm(a.into_base) == pytest.approx(1.0) and a.into_base[2] < 0


def test_entry_rules() -> None:
    bore = Component(name="bore0", kind="bore", center=[0.55, 0.12, 0.0199], axis=[0, 0, 1], radius_m=0.0083)
    throat = Component(name="throat0", kind="throat", center=[0.6, 0.1, 0.005], axis=[1, 0, 0], width_m=0.017)
    slot = Component(name="slot0", kind="slot", center=[0.6, 0.1, 0.019], axis=[1, 0, 0], width_m=0.03)
    plate = box((0.022, 0.022, 0.006))
    np.testing.assert_allclose(geometry.entry_point(plate.model_copy(update={"components": [bore]})).p_base, bore.center)
    # the slot wins over a throat listed before it; a throat alone gives its x, y at the top
    both = plate.model_copy(update={"components": [throat, slot]})
    np.testing.assert_allclose(geometry.entry_point(both).p_base, slot.center)
    alone = geometry.entry_point(plate.model_copy(update={"components": [throat]})).p_base
    np.testing.assert_allclose(alone, [0.6, 0.1, geometry.extent(plate).top_z])
    np.testing.assert_allclose(geometry.entry_point(plate).p_base, [0.5, 0.0, 0.012], atol=1e-9)


def test_placeholder_envelope_is_not_refined_but_keeps_its_size() -> None:
    far = SceneObject(id=1, category="slot", mean=[0.7, 0.3, 0.02], cov=np.eye(3) * 0.02**2, zone="far")
    assert not geometry.is_refined(far)
    assert geometry.is_refined(far.model_copy(update={"zone": "mid"}))  # a round object nearby is a shape
    assert not geometry.is_refined(far.model_copy(update={"cov": np.eye(3), "zone": "mid"}))
    np.testing.assert_allclose(geometry.extent(far).half_extents_m, [math.sqrt(3) * 0.02] * 3)


def _scene_objects() -> list[SceneObject]:
    bore = Component(name="bore0", kind="bore", center=[0.55, 0.12, 0.0199], axis=[0.02, 0, 1], radius_m=0.0083)
    slot = Component(name="slot0", kind="slot", center=[0.6, -0.1, 0.019], axis=[0.9, 0.1, 0], width_m=0.017)
    throat = Component(name="throat0", kind="throat", center=[0.6, -0.1, 0.005], axis=[1, 0, 0], width_m=0.017)
    return [
        box((0.022, 0.022, 0.01), 0.3, (0.55, 0.12, 0.0056), [bore]),
        box((0.07, 0.02, 0.0095), -0.2, (0.6, -0.1, 0.0098), [slot, throat]),
        box((0.07, 0.02, 0.0095), -0.2, (0.6, -0.1, 0.0098), [throat]),
        box((0.06, 0.008, 0.018), 1.0, (0.4, -0.2, 0.0183)),
        SceneObject(id=6, category="slot", mean=[0.7, 0.3, 0.02], cov=np.eye(3) * 0.02**2, zone="far"),
    ]


@pytest.mark.parametrize("obj", _scene_objects(), ids=["bore", "slot", "throat", "none", "far"])
def test_cloud_and_edge_take_the_same_entry(obj: SceneObject) -> None:
    cloud = sections.entry_point(obj)
    edge, _ = edge_entry_point(object_geometry(obj, floor_z=0.0))
    np.testing.assert_array_equal(cloud, edge)


def _post_on_plate() -> tuple[SceneObject, float]:
    """The envelope the edge publishes for a 71 mm post (6 mm radius) on a 58 x 58 x 10 mm plate:
    the enclosing ellipsoid of its surface points as its 3-sigma surface. Returns it and the post top."""
    from progvlm.edge.spatial.ellipsoid import khachiyan

    g = np.linspace(-0.029, 0.029, 15)
    plate = np.array([(x, y, z) for x in g for y in g for z in (0.0, 0.010)])
    a = np.linspace(0.0, 2 * math.pi, 16, endpoint=False)
    post = np.array([(0.006 * math.cos(t), 0.006 * math.sin(t), z) for t in a for z in np.linspace(0.010, 0.071, 12)])
    pts = np.vstack([plate, post]) + np.array([0.5, 0.0, 0.0])
    e = khachiyan(pts)
    cov = e.shape / geometry.ENCLOSING_SIGMA**2
    return SceneObject(id=3, category="receptacle", mean=list(e.center), cov=cov, zone="near"), 0.071  # type: ignore[arg-type]


def test_enclosing_top_is_above_a_post_whose_box_top_is_low() -> None:
    obj, top = _post_on_plate()
    assert geometry.enclosing_top_z(obj) >= top - 1e-4
    assert geometry.extent(obj).top_z < top - 0.01  # the prism rule puts the top 1 cm or more low here


@settings(max_examples=40, deadline=None)
@given(hx=size, hy=size, hz=size)
def test_enclosing_top_is_never_below_the_box_top(hx: float, hy: float, hz: float) -> None:
    obj = box((hx, hy, hz))
    assert geometry.enclosing_top_z(obj) >= geometry.extent(obj).top_z - 1e-12
