"""What ``progvlm tap`` and the zenoh-cli decoder print for a payload."""

from __future__ import annotations

import json

import numpy as np
from progvlm.common import codec, jsonview, zenoh_cli_codec
from progvlm.common import messages as m


def test_float32_message_prints_shortest_float32_decimals() -> None:
    scene = m.SceneGraph(focus=[0.3, 0.1, 1e-5], T_base_ee=np.eye(4), gripper_width_m=0.04,
                         objects=[m.SceneObject(id=3, category="plug", mean=[0.5, 0.0, 0.02], cov=np.eye(3) * 1e-4, zone="near")])
    wire = codec.encode(scene)
    view = json.loads(zenoh_cli_codec.decode("progvlm/fr3/scene", wire))
    assert view["schema"] == "scene_graph" and view["body"]["focus"] == [0.3, 0.1, 1e-5]
    assert view["body"]["objects"][0]["cov"] == [1e-4, 0.0, 0.0, 1e-4, 0.0, 1e-4]
    decoded = codec.decode_as(wire, m.SceneGraph)
    assert np.float32(view["body"]["focus"][0]) == np.float32(decoded.focus[0])  # the same float32 value


def test_float64_message_keeps_every_digit_and_bad_payload_gives_error_line() -> None:
    state = m.RobotStateMsg(q=np.full(7, 0.1234567890123), dq=np.zeros(7), T_base_ee=np.eye(4), wrench_ee=np.zeros(6),
                            gripper_width_m=0.04)
    view = jsonview.payload_view("k", codec.encode(state))
    assert view["body"]["q"][0] == 0.1234567890123
    bad = jsonview.payload_view("k", b"\xc1 not msgpack")
    assert bad["error"] == "MalformedPayloadError" and bad["key"] == "k"
