"""Scene-graph geometry -> TCP poses: entry points, key and slot yaw alignment, grasp yaw, and the
TCP-down frame."""

from __future__ import annotations

import math

import numpy as np
import pytest
from progvlm.common.messages import Component, SceneObject
from progvlm.edge.control.targets import (
    Held,
    aligned_yaw,
    entry_point,
    grasp_yaw,
    look_yaw,
    object_geometry,
    tcp_down,
    tcp_yaw,
)


def _obj(components: list[Component], cov: np.ndarray | None = None) -> SceneObject:
    return SceneObject(id=2, category="receptacle", mean=[0.5, 0.1, 0.01], zone="near",
                       cov=np.diag([0.011**2, 0.011**2, 0.005**2]) if cov is None else cov, components=components)


@pytest.mark.parametrize("center_z", [0.020, 0.0125, 0.024], ids=["above-top", "below-top", "well-above-top"])
def test_a_bore_entry_is_its_measured_mouth_whatever_the_envelope_says(center_z: float) -> None:
    bore = Component(name="bore0", kind="bore", center=[0.501, 0.099, center_z], axis=[0, 0, 1], radius_m=0.0083)
    geo = object_geometry(_obj([bore]))
    p, into = entry_point(geo)
    np.testing.assert_allclose(p, [0.501, 0.099, center_z], atol=1e-12)
    np.testing.assert_allclose(into, [0, 0, -1])
    p[2] += 1.0  # the caller's copy, not the geometry's
    assert entry_point(geo)[0][2] == pytest.approx(center_z)


def test_slot_and_throat_insert_downwards_and_give_a_half_turn_heading() -> None:
    for kind in ("slot", "throat"):
        comp = Component(name="s", kind=kind, center=[0.5, 0.1, 0.019], axis=[0.6, 0.8, 0.0], width_m=0.017)
        geo = object_geometry(_obj([comp]))
        _, into = entry_point(geo)
        np.testing.assert_allclose(into, [0, 0, -1])
        held = Held(10, 0.024, heading_tcp=0.3, heading_period=math.pi)
        yaw = aligned_yaw(0.0, held, geo, 0.0)
        key_base = yaw - held.heading_tcp
        assert math.isclose(math.cos(2 * key_base), math.cos(2 * math.atan2(0.8, 0.6)), abs_tol=1e-9)
        assert abs(yaw) <= math.pi / 2 + 0.3 + 1e-9  # the nearer of the two equivalent yaws


def test_key_alignment_puts_the_held_key_on_the_keyway() -> None:
    bore = Component(name="b", kind="bore", center=[0.5, 0.1, 0.02], axis=[0, 0, 1], key_dir=[0.0, 1.0, 0.0])
    geo = object_geometry(_obj([bore]))
    held = Held(1, 0.03, heading_tcp=math.radians(40.0))
    yaw = aligned_yaw(0.0, held, geo, math.radians(5.0))
    assert math.degrees(yaw - held.heading_tcp) == pytest.approx(95.0)
    assert aligned_yaw(0.7, Held(1, 0.03), geo, 0.1) == pytest.approx(0.8)  # unknown key: offset only


def test_grasp_yaw_closes_the_fingers_across_the_narrow_side() -> None:
    a = math.radians(30.0)
    R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    bar = SceneObject(id=3, category="truss_bar", mean=[0.5, 0, 0.018], zone="near",
                      cov=R @ np.diag([0.03**2, 0.004**2, 0.009**2]) @ R.T)
    geo = object_geometry(bar)
    assert geo.elongation > 5
    T = tcp_down(np.zeros(3), grasp_yaw(0.0, geo, 0.0))
    finger_axis = T[:3, 1]  # the fingers close along the TCP's y
    across = R[:, 1]
    assert abs(abs(finger_axis @ across) - 1.0) < 1e-6


def test_tcp_down_round_trips_its_yaw() -> None:
    for yaw in np.linspace(-3.0, 3.0, 13):
        T = tcp_down(np.array([0.4, 0.0, 0.2]), float(yaw))
        assert tcp_yaw(T) == pytest.approx(yaw)
        np.testing.assert_allclose(T[:3, 2], [0, 0, -1])
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_look_yaw_walks_round_a_round_part_but_folds_onto_the_nearer_side_of_a_long_one() -> None:
    plug = SceneObject(id=4, category="plug", mean=[0.5, 0, 0.022], zone="near",
                       cov=np.diag([0.0034**2, 0.0035**2, 0.013**2]))  # round from above: its narrow side is noise
    geo = object_geometry(plug)
    headings = [math.radians(h) for h in (0.0, 60.0, 120.0, 180.0, -120.0, -60.0)]
    # From base +x and unfolded: from the same start, six headings are six different sides (a
    # grasp-style fold would put 180 onto 0 and 120 onto -60, one half of the part seen twice).
    yaws = [look_yaw(0.0, geo, h) for h in headings]
    np.testing.assert_allclose(yaws, headings, atol=1e-12)
    assert grasp_yaw(0.0, geo, math.pi) != pytest.approx(math.pi)
    bar = SceneObject(id=3, category="truss_bar", mean=[0.5, 0, 0.018], zone="near",
                      cov=np.diag([0.004**2, 0.03**2, 0.009**2]))  # long along y: narrow side along x
    long_geo = object_geometry(bar)
    for current in (0.0, 2.5, -2.5):
        yaw = look_yaw(current, long_geo, math.radians(90.0))
        assert yaw == pytest.approx(grasp_yaw(current, long_geo, math.radians(90.0)))
        assert abs(math.remainder(yaw - current, 2 * math.pi)) <= math.pi / 2 + 1e-9
