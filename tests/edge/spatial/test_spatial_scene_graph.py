"""Relations: the paper's thresholds, monotone in d_ij, and the graph's size on the wire."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.edge.spatial.scene_graph import classify, normalized_distances

ORDER = {"containing": 0, "contact": 1, "nearby": 2, "separate": 3}


def test_threshold_boundaries() -> None:
    assert classify(0.0) == "containing" and classify(2.0) == "containing"
    assert classify(2.0001) == "contact" and classify(3.0) == "contact"
    assert classify(3.0001) == "nearby" and classify(6.0) == "nearby"
    assert classify(6.0001) == "separate"


@settings(max_examples=200, deadline=None)
@given(a=st.floats(0, 50, allow_nan=False), b=st.floats(0, 50, allow_nan=False))
def test_relation_class_is_monotone_in_distance(a: float, b: float) -> None:
    lo, hi = sorted((a, b))
    assert ORDER[classify(lo)] <= ORDER[classify(hi)]


@settings(max_examples=50, deadline=None)
@given(scale=st.floats(1.01, 10.0), seed=st.integers(0, 1000))
def test_moving_apart_never_tightens_the_relation(scale: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(2, 3, 3)) * 0.01
    covs = A @ A.transpose(0, 2, 1) + np.eye(3) * 1e-6
    means = rng.normal(size=(2, 3)) * 0.05
    for metric in ("lambda_max", "directional"):
        d0 = normalized_distances(means, covs, metric)[0, 1]
        far = means.copy()
        far[1] = means[0] + scale * (means[1] - means[0])
        d1 = normalized_distances(far, covs, metric)[0, 1]
        assert d1 >= d0 - 1e-12
        assert ORDER[classify(d1)] >= ORDER[classify(d0)]


def test_d_ij_formula() -> None:
    means = np.array([[0.0, 0, 0], [0.03, 0, 0]])
    covs = np.array([np.diag([1e-4, 4e-4, 1e-4]), np.diag([1e-4, 1e-4, 1e-4])])
    D = normalized_distances(means, covs)
    assert np.isclose(D[0, 1], 0.03 / np.sqrt(5e-4))
    assert np.isclose(normalized_distances(means, covs, "directional")[0, 1], 0.03 / np.sqrt(2e-4))


def test_the_graph_is_built_as_the_wire_carries_it() -> None:
    """Canonical categories with the labeler's phrase as the label, and every float already float32: the
    decoded copy is the graph itself, so the edge acts on the numbers the cloud plans on."""
    from progvlm.common.codec import decode_as, encode
    from progvlm.common.messages import Component, SceneGraph
    from progvlm.edge.spatial.config import EnvelopeConfig, NetworkConfig
    from progvlm.edge.spatial.envelopes import unit_envelope
    from progvlm.edge.spatial.network import SpatialNetwork
    from progvlm.edge.spatial.partition import Zone
    from progvlm.edge.spatial.scene_graph import build_scene_graph

    rng = np.random.default_rng(7)
    net = SpatialNetwork(NetworkConfig())
    for k, phrase in enumerate(("aviation connector plug", "receptacle", "long red truss bar")):
        env = unit_envelope(rng.normal(size=3) * 0.01 + [0.4 + 0.01 * k, 0.0, 0.02], Zone.NEAR, EnvelopeConfig())
        track = net.new_track(phrase, True, env, 1_000)
        track.confidence = float(rng.uniform(0.2, 0.9))
        track.components = [Component(name="bore0", kind="bore", center=rng.normal(size=3) * 0.1,
                                      axis=[0.0, 0.0, 1.0], radius_m=float(rng.uniform(0.004, 0.006)),
                                      key_dir=[0.6, 0.8, 0.0])]
    T = np.eye(4)
    T[:3, 3] = rng.normal(size=3) * 0.3
    graph = build_scene_graph(net, focus=rng.normal(size=3) * 0.3, T_base_ee=T, gripper_width_m=0.0123456789,
                              frame_seq=3, stamp_ns=5_000, seq=2)
    assert [(o.category, o.label) for o in graph.objects] == [
        ("plug", "aviation connector plug"), ("receptacle", "receptacle"), ("truss_bar", "long red truss bar")]
    assert graph.relations, "the parts are close: the graph must list relations for this test to cover d_ij"
    stamped = graph.model_copy(update={"seq": 9, "stamp_ns": 5_000})
    assert decode_as(encode(stamped, 9, 5_000), SceneGraph).model_dump_json() == stamped.model_dump_json()
    assert graph.objects[0].mean[0] != float(net.tracks[0].envelope.mean[0])  # rounded, not the track's float64
