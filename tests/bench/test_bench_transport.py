"""``progvlm bench transport`` measures what it says: every path, the message sizes the issue names."""

from __future__ import annotations

import numpy as np
from progvlm.bench import decode_floor
from progvlm.bench import transport as bench_transport
from progvlm.common import codec
from progvlm.common import messages as m


def test_bench_scene_is_about_2kb_and_valid() -> None:
    scene = bench_transport.scene_2kb()
    raw = codec.encode(scene)
    assert 1900 <= len(raw) <= 2300
    out = codec.decode_as(raw, m.SceneGraph)
    assert len(out.objects) == len(scene.objects) and sum(len(o.components) for o in out.objects) == 4


def test_pydantic_floor_builds_the_same_models() -> None:
    """The floor skips pydantic's validation, not its result: the models equal codec.decode's and encode alike."""
    raw = codec.encode(bench_transport.scene_2kb())
    floor, ref = decode_floor.decode_unchecked(raw, m.SceneGraph), codec.decode_as(raw, m.SceneGraph)
    assert type(floor) is m.SceneGraph and type(floor.objects[0]) is m.SceneObject
    assert np.array_equal(floor.objects[1].cov, ref.objects[1].cov) and floor.objects[1].cov.shape == (3, 3)
    assert floor.objects[0].components[0].key_dir.dtype == np.float64
    assert codec.encode(floor) == codec.encode(ref) == raw
    assert repr(floor) == repr(ref)


def test_bench_runs_every_path_side_by_side() -> None:
    res = bench_transport.run(runs=5, warmup=2)
    for path in bench_transport.PATHS:
        stats = res[path]
        assert isinstance(stats, dict) and stats["n"] == 5 and 0 < stats["median_us"] <= stats["p99_us"]
    for ratio in ("scene_ratio", "goal_ratio", "scene_msgpack_ratio", "scene_compiled_ratio", "scene_compiled_views_ratio",
                  "goal_compiled_ratio", "scene_pydantic_floor_ratio", "scene_msgspec_ratio", "goal_msgspec_ratio"):
        assert isinstance(res[ratio], float) and res[ratio] > 0
    assert res["judged_on"] == {"scene": "scene_compiled", "goal": "goal_compiled"}
    assert res["scene_bytes"] == len(codec.encode(bench_transport.scene_2kb()))
