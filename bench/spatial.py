"""``progvlm bench spatial``: the spatial pipeline's cost, side by side with an Open3D reference.

    progvlm bench spatial [--json]                     # frames recorded now from the simulator (progvlm[sim])
    progvlm bench spatial --save-frames rec.npz        # ... and kept, for a machine without the simulator
    progvlm bench spatial --frames rec.npz             # a recording
    progvlm bench spatial --synthetic                  # analytic boxes on a table, no simulator

Which frames were measured is the first line printed and ``frames`` in the JSON
(:mod:`~progvlm.bench.spatial_frames`); without the simulator and without ``--frames`` the
bench measures synthetic frames and says why.

Runs on one core: every thread of the process is pinned to one CPU (BLAS/OpenMP
are also asked for one thread, which takes effect when this module is imported
before numpy). Prints per-stage times, the update rate
as a multiple of 30 Hz, the ratio against an Open3D reference doing the same
work on the same frames (``create_from_rgbd_image`` + ``voxel_down_sample`` +
per-segment covariance), scene-graph bytes against raw RGB-D bytes, and how the
cost grows from 5 to 50 objects (synthetic scenes: the MuJoCo tasks have at most 8).

Times are CPU time of this process (``time.process_time``), so time the core
spends on other processes is not counted; but jobs on the other core still slow
this one (shared caches and memory bandwidth, and on a VM the hypervisor), by up
to ~1.7x on the 2-core development machine. So the reference runs right after
the pipeline on every frame (both see the same load), the whole comparison is
repeated ``--rounds`` times with a fresh pipeline, and the median round is
reported; every round is in the JSON. With ``--json`` the last line is one JSON object.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from progvlm.bench import spatial_frames  # noqa: E402
from progvlm.common.codec import encode  # noqa: E402
from progvlm.edge.interfaces import RGBDFrame, RobotState  # noqa: E402
from progvlm.edge.spatial.pipeline import STAGES, SpatialPipeline  # noqa: E402


def run_pipeline(frames: list[tuple[RGBDFrame, RobotState]], instruction: str, warmup: int,
                 reference_voxel_m: float | None = None) -> dict[str, Any]:
    """Fold the frames into a fresh pipeline, timing each update (CPU time) after ``warmup`` frames.

    With ``reference_voxel_m``, the Open3D reference (:func:`open3d_step`) runs on each frame right
    after the pipeline, so both are measured under the same load from other processes; its mean is
    ``open3d_ms``.
    """
    pipe = SpatialPipeline(instruction=instruction)
    stage = {s: 0.0 for s in STAGES}
    total = ref_total = 0.0
    n = 0
    graph = None
    for k, (frame, state) in enumerate(frames):
        t = time.process_time()
        graph = pipe.update(frame, state)
        dt = time.process_time() - t
        if reference_voxel_m is not None:
            t = time.process_time()
            open3d_step(frame, state, reference_voxel_m)
            ref_dt = time.process_time() - t
        if k >= warmup:
            total += dt
            n += 1
            for s in STAGES:
                stage[s] += pipe.timings[s]
            if reference_voxel_m is not None:
                ref_total += ref_dt
    assert graph is not None
    return {"update_ms": 1e3 * total / max(n, 1), "stages_ms": {s: 1e3 * v / max(n, 1) for s, v in stage.items()},
            "graph": graph, "objects": len(graph.objects), "bad_frames": pipe.counters["bad_frames"],
            "open3d_ms": 1e3 * ref_total / max(n, 1) if reference_voxel_m is not None else None}


def open3d_step(frame: RGBDFrame, state: RobotState, voxel_m: float) -> None:
    """The reference on one frame: full-frame back-projection, voxel down-sampling and covariance per segment."""
    import open3d as o3d

    h, w = frame.height, frame.width
    K = frame.K
    intr = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(frame.rgb)),  # type: ignore[call-overload]
        o3d.geometry.Image(np.ascontiguousarray(frame.depth_m)),  # type: ignore[call-overload]
        depth_scale=1.0, depth_trunc=3.0, convert_rgb_to_intensity=False)
    T_base_ee = frame.T_base_ee if frame.T_base_ee is not None else state.T_base_ee
    extrinsic = np.linalg.inv(T_base_ee @ frame.T_ee_cam)
    pcd = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intr, extrinsic, project_valid_depth_only=False)
    mask = frame.mask.reshape(-1) if frame.mask is not None else np.zeros(h * w, dtype=np.int32)
    order = np.argsort(mask, kind="stable")
    # The ids' run starts in the sorted mask. np.unique(mask[order], return_index=True) gave the
    # same, but sorted the 307k ids again: 2.7 ms a frame (11 % of the reference) of bookkeeping
    # that is not the reference's work, which flattered the ratio.
    sorted_ids = mask[order]
    new = np.empty(len(sorted_ids), dtype=bool)
    new[:1] = True
    np.not_equal(sorted_ids[1:], sorted_ids[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    ids = sorted_ids[starts]
    bounds = list(starts[1:]) + [len(order)]
    for mid, a, b in zip(ids, starts, bounds, strict=True):
        if mid == 0:
            continue
        seg = pcd.select_by_index(order[a:b].tolist()).remove_non_finite_points()
        seg.voxel_down_sample(voxel_m).compute_mean_and_covariance()


def run_open3d(frames: list[tuple[RGBDFrame, RobotState]], voxel_m: float, warmup: int) -> float:
    """Mean CPU ms of :func:`open3d_step` over the frames after ``warmup``."""
    total, n = 0.0, 0
    for k, (frame, state) in enumerate(frames):
        t = time.process_time()
        open3d_step(frame, state, voxel_m)
        dt = time.process_time() - t
        if k >= warmup:
            total += dt
            n += 1
    return 1e3 * total / max(n, 1)


def pin_to_one_cpu() -> int:
    """Pin every thread of this process to one CPU; return how many CPUs it may then use.

    ``sched_setaffinity(0, ...)`` moves only the calling thread, and numpy is already imported
    (with its BLAS threads started) by the time this module's environment settings run when
    the package is imported first, so each existing thread is pinned by its id; threads started
    later (Open3D's) inherit the mask.
    """
    if not hasattr(os, "sched_setaffinity"):
        return os.cpu_count() or 1
    cpu = {min(os.sched_getaffinity(0))}
    for tid in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else ["0"]:
        try:
            os.sched_setaffinity(int(tid), cpu)
        except OSError:  # a thread that has just exited
            pass
    return len(os.sched_getaffinity(0))


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="progvlm bench spatial", description=__doc__.split("\n\n")[0])
    frames_from = parser.add_mutually_exclusive_group()
    frames_from.add_argument("--frames", type=Path, help="measure on this recording (.npz, see --save-frames)")
    frames_from.add_argument("--synthetic", action="store_true", help="measure on synthetic frames (no simulator)")
    parser.add_argument("--save-frames", type=Path, help="write the frames recorded from the simulator here (.npz)")
    parser.add_argument("--sim-task", default="truss-assembly", help="task to record from")
    parser.add_argument("--sim-seed", type=int, default=0, help="seed to record from")
    parser.add_argument("--frames-per-pose", type=int, default=20, help="frames recorded at each survey pose")
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    parser.add_argument("--scaling-objects", default="5,10,20,50", help="object counts of the synthetic scaling scenes")
    parser.add_argument("--scaling-frames", type=int, default=12, help="frames per synthetic scaling scene")
    parser.add_argument("--rounds", type=int, default=3, help="measurement rounds (the median is reported)")
    args = parser.parse_args(argv)
    if args.save_frames is not None and (args.frames is not None or args.synthetic or not spatial_frames.sim_available()):
        parser.error("--save-frames keeps frames recorded from the simulator: it needs progvlm[sim], "
                     "and not --frames or --synthetic")
    chosen = spatial_frames.choose(args.frames, args.synthetic, args.save_frames, args.sim_task, args.sim_seed,
                                   args.frames_per_pose)  # before pinning: recording renders and steps physics on any core
    source = chosen.describe()
    print(f"frames: {source}", flush=True)
    cpus = pin_to_one_cpu()
    frames, instruction = chosen.frames, chosen.instruction
    warmup = min(5, len(frames) // 4)
    # Rounds, each a fresh pipeline with the reference interleaved frame by frame: other jobs on
    # the machine load both alike, and the median round is reported (every round is in the JSON).
    rounds = [run_pipeline(frames, instruction, warmup, reference_voxel_m=0.004) for _ in range(args.rounds)]
    ours = sorted(rounds, key=lambda r: r["update_ms"])[len(rounds) // 2]
    ratios = sorted(r["update_ms"] / r["open3d_ms"] for r in rounds)
    ref_ms = sorted(r["open3d_ms"] for r in rounds)[len(rounds) // 2]
    f0 = frames[0][0]
    raw = f0.rgb.nbytes + f0.depth_m.nbytes
    raw_z16 = f0.rgb.nbytes + f0.depth_m.size * 2
    graph_bytes = len(encode(ours["graph"]))
    scaling = {}
    for n in (int(x) for x in args.scaling_objects.split(",")):
        scene = spatial_frames.synthetic(n, args.scaling_frames, seed=n).frames
        res = run_pipeline(scene, "Pick up the red bar.", warmup=min(4, args.scaling_frames // 2))
        scaling[n] = {"update_ms": res["update_ms"], "objects": res["objects"]}
    rate_hz = 1e3 / ours["update_ms"]
    report = {
        "source": source, "frames": chosen.source, "cpus": cpus, "stages_ms": ours["stages_ms"], "update_ms": ours["update_ms"],
        "rate_hz": rate_hz, "rate_x30hz": rate_hz / 30.0, "open3d_ms": ref_ms, "ratio_vs_open3d": ratios[len(ratios) // 2],
        "rounds": [{"update_ms": r["update_ms"], "open3d_ms": r["open3d_ms"]} for r in rounds],
        "graph_bytes": graph_bytes, "raw_frame_bytes": raw, "bytes_ratio": graph_bytes / raw,
        "bytes_ratio_z16": graph_bytes / raw_z16, "objects": ours["objects"], "scaling": scaling,
    }
    print("per-stage (ms): " + ", ".join(f"{s} {v:.2f}" for s, v in ours["stages_ms"].items()))
    print(f"update: {ours['update_ms']:.2f} ms -> {rate_hz:.0f} Hz on one core = {rate_hz / 30:.1f}x 30 Hz (goal >= 5x)")
    print(f"open3d reference: {ref_ms:.2f} ms; ratio ours/open3d = {report['ratio_vs_open3d']:.2f} (goal <= 0.5)")
    print("rounds (ours / open3d ms): " + ", ".join(f"{r['update_ms']:.2f} / {r['open3d_ms']:.2f}" for r in rounds))
    print(f"scene graph: {graph_bytes} B for {ours['objects']} objects vs raw RGB-D {raw} B (rgb8 + float32 depth): "
          f"1/{raw / graph_bytes:.0f} (goal <= 1/1000); vs rgb8 + z16: 1/{raw_z16 / graph_bytes:.0f}")
    print("scaling (synthetic 640x480): " + ", ".join(
        f"{n} objects {v['update_ms']:.2f} ms" for n, v in scaling.items()))
    if args.json:
        print(json.dumps(report, default=float))
    return 0
