"""The stream table: keys from common/keys.py, wildcards for readers only, and the Bus applying each row."""

from __future__ import annotations

import threading
import time
from typing import get_args

import numpy as np
import pytest
from progvlm.common import keys, streams
from progvlm.common import messages as m
from progvlm.common import session as session_module
from progvlm.common.bus import Bus
from progvlm.common.errors import KeyExprError
from progvlm.common.settings import SessionSettings

K = keys.RobotKeys("fr3")


def test_stream_keys_are_the_keys_module_s() -> None:
    assert streams.SCENE.key("fr3") == streams.SCENE.key(K) == K.scene
    assert streams.CAMERA.key(K, "wrist") == K.camera_jpeg("wrist")
    assert streams.CAMERA.key(K) == K.camera_jpeg(keys.ANY) == "progvlm/fr3/camera/*/jpeg"
    assert streams.CLOUD_ALIVE.key(None, "c1") == keys.cloud_alive("c1")
    assert streams.CLOUD_ALIVE.key(None) == keys.CLOUD_ALIVE_ANY
    assert streams.STATS.template == "progvlm/<robot>/stats/<process>"
    with pytest.raises(KeyExprError, match="per-robot"):
        streams.SCENE.key(None)
    with pytest.raises(KeyExprError, match="parameters"):
        streams.SCENE.key(K, "extra")
    with pytest.raises(KeyExprError):
        streams.CAMERA.key(K, "two/chunks")


def test_stream_names_are_unique_and_every_priority_maps_to_zenoh() -> None:
    names = [s.name for s in (*streams.STREAMS, *streams.BENCH_STREAMS)]
    assert len(names) == len(set(names))
    assert set(get_args(streams.Priority)) == set(session_module._PRIORITY)  # noqa: SLF001
    assert streams.by_name("scene") is streams.SCENE


def test_latest_only_streams_of_the_control_loop_share_no_priority_with_a_block_put() -> None:
    # Zenoh takes one lock per priority for every put, and a block put waiting for room keeps it: a drop put on
    # that priority would wait as long (common/streams.py; the cut-link test in test_sender.py shows it).
    blocking = {s.qos.priority for s in streams.STREAMS
                if s.kind == "query" or (s.kind == "put" and s.qos.congestion == "block")}
    assert "data" in blocking
    for s in (streams.STATE, streams.FEEDBACK, streams.STATS):
        assert s.qos.congestion == "drop" and s.qos.priority not in blocking, s.name
    # The camera preview keeps its scene's priority (one order); the edge queues it with the scenes.
    assert streams.CAMERA.qos.priority == streams.SCENE.qos.priority


def test_writers_need_every_parameter_and_no_wildcard_and_queries_their_schema() -> None:
    with Bus(SessionSettings()) as bus:
        with pytest.raises(KeyExprError, match="camera"):
            bus.publisher(streams.CAMERA, K)
        with pytest.raises(KeyExprError, match="wildcards"):
            bus.publisher(streams.CAMERA, K, at=keys.ANY)
        with pytest.raises(KeyExprError):
            bus.declare_token(streams.CLOUD_ALIVE, None)
        with pytest.raises(TypeError, match="action_goal"):
            bus.query(streams.GOAL, K, m.CancelRequest(goal_id="x"), timeout_s=0.2)


def _preview(camera: str) -> m.CameraPreview:
    return m.CameraPreview(camera=camera, width=2, height=2, jpeg=b"\xff\xd8\xff\xd9")


def test_a_reader_without_parameters_hears_every_value_and_a_late_joiner_gets_the_cache(port: int) -> None:
    endpoint = f"tcp/127.0.0.1:{port}"
    scene = m.SceneGraph(focus=[0, 0, 0.3], T_base_ee=np.eye(4), instruction="before you joined")
    with Bus(SessionSettings(listen=[endpoint])) as edge, Bus(SessionSettings(connect=[endpoint])) as cloud:
        edge.publisher(streams.SCENE, K).put(scene)  # before any reader exists
        cams = {name: edge.publisher(streams.CAMERA, K, at=name) for name in ("wrist", "side")}
        seen: dict[str, object] = {}
        cond = threading.Condition()

        def on(key: str, msg: object) -> None:
            with cond:
                seen[key] = msg
                cond.notify_all()

        cloud.subscribe(streams.SCENE, K, on)  # the Bus reads a cached stream with an advanced subscriber
        cloud.subscribe(streams.CAMERA, K, on)
        deadline = time.monotonic() + 10.0
        with cond:
            while len(seen) < 3 and time.monotonic() < deadline:
                for name, pub in cams.items():  # again until heard: a drop stream may lose a sample
                    pub.put(_preview(name))
                cond.wait(0.1)
            assert len(seen) == 3, sorted(seen)
    assert seen[K.scene].instruction == "before you joined"  # type: ignore[attr-defined]
    assert seen[K.camera_jpeg("side")].camera == "side"  # type: ignore[attr-defined]


def test_only_the_bus_declares_zenoh_entities() -> None:
    """No call site picks QoS: outside common/bus.py, nothing declares Zenoh publishers, subscribers or
    queryables itself, except the transport benchmark's raw-Zenoh baselines and the recorder's listening
    queryable (it never replies)."""
    import ast
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    allowed = {"common/bus.py", "bench/transport.py", "common/recorder.py"}
    declares = {"declare_publisher", "declare_subscriber", "declare_queryable", "declare_querier",
                "declare_advanced_publisher", "declare_advanced_subscriber"}
    offenders = []
    for folder in ("common", "edge", "cloud", "sim", "bench"):
        for path in (repo / folder).rglob("*.py"):
            rel = str(path.relative_to(repo))
            for node in ast.walk(ast.parse(path.read_text())):
                if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in declares
                        and rel not in allowed):
                    offenders.append(f"{rel}:{node.lineno}")
    assert not offenders, offenders
