"""Compile, or load from numba's disk cache, every spatial kernel before the first real frame.

A kernel (:mod:`~progvlm.edge.spatial.jit`) compiles on its first call with new argument types:
cold, the pipeline's kernels take tens of seconds; from the cache, well under a second. The edge
process warms up before it serves scenes, so its first frame does not stall the control loop, and
``deploy/setup.sh`` runs this once so the cache is filled at install time:

    python -m progvlm.edge.spatial.warmup

The frames are synthetic (:mod:`~progvlm.edge.spatial.synthetic`), float32 depth and int32 masks
as cameras deliver them, from high views (every part in the mid zone) and from 4 cm over a plug
(the near zone, its views' union and components; last with the plug grasped), with and without
the camera's instance mask (the ``oracle`` segmenter) and with the edge's own (``rgbd``).
"""

from __future__ import annotations

import time

import numpy as np
from progvlm.edge.spatial.config import SpatialConfig
from progvlm.edge.spatial.pipeline import SpatialPipeline
from progvlm.edge.spatial.segments import Segment
from progvlm.edge.spatial.synthetic import T_EE_CAM, Box, Cylinder, ee_looking_down, frame_and_state
from progvlm.edge.spatial.visibility import occluded

_SCENE: list[Box | Cylinder] = [
    Cylinder((0.48, 0.0), 0.008, 0.0, 0.03, (200, 200, 205)),
    Box((0.56, 0.06, 0.012), (0.03, 0.02, 0.012), 0.3, (40, 160, 60)),
    Box((0.40, -0.08, 0.01), (0.06, 0.008, 0.01), -0.4, (204, 31, 26)),
]
_BEHIND = np.eye(4)
_BEHIND[2, 3] = -0.10  # camera 10 cm behind the tool, as a wrist camera sits
_VIEWS = [(ee_looking_down(0.48, 0.0, 0.40), T_EE_CAM), (ee_looking_down(0.48, 0.0, 0.35), T_EE_CAM),
          (ee_looking_down(0.48, 0.0, 0.07), _BEHIND), (ee_looking_down(0.481, 0.001, 0.07), _BEHIND)]
"""Two high views (every part in the mid zone), two from 4 cm over the plug (near zone)."""


def warm_up(instruction: str = "Dock the plug into the green receptacle.") -> float:
    """Run every kernel once; return the seconds it took (compiling, or loading the cache)."""
    t0 = time.perf_counter()
    for mask in ("oracle", "rgbd"):
        with_mask = mask == "oracle"
        pipe = SpatialPipeline(SpatialConfig(mask=mask), instruction=instruction)
        for k, (T, T_ee_cam) in enumerate(_VIEWS + [_VIEWS[-1]]):
            frame, state = frame_and_state(_SCENE, T, T_ee_cam, 320, 240, seq=k + 1, stamp_ns=(k + 1) * 33_333_333,
                                           noise_m=0.0005, with_mask=with_mask, grasped=k == len(_VIEWS))
            pipe.update(frame, state)
    _occlusion_ring()
    return time.perf_counter() - t0


def _occlusion_ring() -> None:
    """The occlusion test's ring pass runs only when something in a segment's box is nearer than
    the segment, which no view above has: one segment with a nearer bar across its outline."""
    mask = np.zeros((40, 40), dtype=np.int32)
    depth = np.full(mask.shape, 0.50, dtype=np.float32)
    mask[10:30, 10:30] = 1
    depth[10:30, 10:30] = 0.45
    depth[7:10, 5:35] = 0.30
    occluded(mask, depth, Segment(1, 400, slice(10, 30), slice(10, 30), (20.0, 20.0), 20 * 40 + 20))


if __name__ == "__main__":
    print(f"spatial kernels ready in {warm_up():.1f} s")
