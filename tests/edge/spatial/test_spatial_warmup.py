"""Warm-up reaches every compiled kernel the spatial stages call, so no live frame waits for the compiler
(nor for numba's disk cache: a kernel loaded from it also gains an overload, which is what is checked)."""

from __future__ import annotations

import importlib
import pkgutil

import numpy as np
import progvlm.edge.spatial as spatial
from numba.core import event
from numba.core.registry import CPUDispatcher
from progvlm.edge.spatial.pipeline import SpatialPipeline
from progvlm.edge.spatial.synthetic import T_EE_CAM, Box, Cylinder, ee_looking_down, frame_and_state
from progvlm.edge.spatial.warmup import warm_up


def _overloads() -> dict[str, set[object]]:
    out = {}
    for info in pkgutil.iter_modules(spatial.__path__):
        module = importlib.import_module(f"{spatial.__name__}.{info.name}")
        for name, obj in vars(module).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == module.__name__:
                out[f"{info.name}.{name}"] = set(obj.overloads)
    return out


def test_after_warm_up_a_new_scene_needs_no_new_kernel() -> None:
    warm_up()
    before = _overloads()
    assert len(before) >= 8  # the stages' kernels are found at all
    scene: list[Box | Cylinder] = [Box((0.50, 0.03, 0.015), (0.02, 0.02, 0.015), 0.1, (31, 71, 204)),
                                   Cylinder((0.46, -0.05), 0.01, 0.0, 0.02, (220, 200, 30))]
    pipe = SpatialPipeline(instruction="Put the yellow plug next to the blue block.")
    behind = np.eye(4)
    behind[2, 3] = -0.10
    views = [(0.48, 0.40, T_EE_CAM), (0.47, 0.30, T_EE_CAM), (0.46, 0.065, behind), (0.461, 0.065, behind)]
    with event.install_recorder("numba:compile") as rec:
        for k, (x, z, T_ee_cam) in enumerate(views):
            for m, with_mask in enumerate((False, True)):
                seq = 2 * k + m + 1
                frame, state = frame_and_state(scene, ee_looking_down(x, -0.05 * (z < 0.1), z), T_ee_cam, 320, 240,
                                               seq=seq, stamp_ns=seq * 10**7, noise_m=0.0005, with_mask=with_mask)
                graph = pipe.update(frame, state)
    compiled = sorted({str(e.data["dispatcher"].py_func.__qualname__) for e in rec.buffer if e.is_start})
    assert pipe.counters["frames"] == 8 and "near" in {o.zone for o in graph.objects}  # every path ran
    assert not compiled, f"compiled on a live frame: {compiled}"
    grown = sorted(name for name, sigs in _overloads().items() if sigs != before[name])
    assert not grown, f"kernels first loaded on a live frame: {grown}"


def test_after_warm_up_an_occluded_segment_needs_no_new_kernel() -> None:
    """The occlusion ring pass runs only when something nearer is in a segment's box."""
    from progvlm.edge.spatial.segments import Segment
    from progvlm.edge.spatial.visibility import occluded

    warm_up()
    before = _overloads()
    mask = np.zeros((60, 80), dtype=np.int32)
    depth = np.full(mask.shape, 0.6, dtype=np.float32)
    mask[20:40, 30:60] = 7
    depth[20:40, 30:60] = 0.5
    depth[17:20, :] = 0.2  # a nearer bar along the top edge
    with event.install_recorder("numba:compile") as rec:
        assert occluded(mask, depth, Segment(7, 600, slice(20, 40), slice(30, 60), (45.0, 30.0), 30 * 80 + 45))
    assert not [e for e in rec.buffer if e.is_start]
    assert all(sigs == before[name] for name, sigs in _overloads().items())
