"""``progvlm bench transport``: progvlm's round trips against raw Zenoh, side by side.

    progvlm bench transport --runs 400 [--json]

Two processes on tcp loopback. For each of (a) a ~2 KB scene graph echoed
publisher -> subscriber -> publisher -> subscriber and (b) an action-goal
query and its reply, it measures progvlm's paths and a raw Zenoh echo of the
same bytes, interleaved run by run in a shuffled order so machine noise and
cache state hit all alike, and prints
median, p99 and the ratio of medians to raw:

* ``progvlm``: pydantic models at both ends (``codec.decode``), as before;
* ``compiled``: the sender encodes the pydantic model (as the edge does), the
  receivers take compiled views (``Bus.subscribe(..., view=True)``) and the echo
  re-publishes its view. The 1.3x goal is judged on this path: it is what a
  production stream costs when its receiver only reads or forwards;
* ``compiled, views both ends`` (scene): the sender publishes a view too, the
  floor of the compiled codec (every encode and decode in msgspec/msgpack C code);
* ``pydantic floor`` (scene): pydantic models at both ends, decoded through the
  compiled view and built without pydantic validation
  (:mod:`~progvlm.bench.decode_floor`), the least any decoder handing out
  pydantic instances pays;
* ``msgpack floor`` (scene): each side only unpacks and repacks the envelope
  (no validation, no model), the least any codec handing out Python values pays;
* ``msgspec floor`` (scene and goal): the same with msgspec, the fastest C msgpack
  library for Python, schema-less and in float64 (it has no float32 mode, so its
  echo is ~500 B longer): the least any receiver that decodes the payload into
  Python objects at all can pay here. Where this floor is above 1.3x, no codec
  that decodes can meet the goal on this machine.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import random
import socket
import statistics
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import msgpack
import msgspec
import numpy as np
import zenoh
from progvlm.bench import decode_floor
from progvlm.common import codec, keys, streams
from progvlm.common import messages as m
from progvlm.common.bus import Bus
from progvlm.common.demo import free_port
from progvlm.common.settings import SessionSettings

K_RAW_PING, K_RAW_PONG, K_RAW_GOAL = keys.bench("raw_ping"), keys.bench("raw_pong"), keys.bench("raw_goal")
K_MP_PING, K_MP_PONG = keys.bench("mp_ping"), keys.bench("mp_pong")
K_MS_PING, K_MS_PONG, K_MS_GOAL = keys.bench("ms_ping"), keys.bench("ms_pong"), keys.bench("ms_goal")
K_PF_PING, K_PF_PONG = keys.bench("pf_ping"), keys.bench("pf_pong")
JUDGED = {"scene": "scene_compiled", "goal": "goal_compiled"}
"""The path each 1.3x goal is judged on: a pydantic sender, as in production, and compiled receivers."""
SCENE, GOAL, READY = streams.BENCH_SCENE, streams.BENCH_GOAL, streams.BENCH_READY
"""progvlm's paths run on the bench streams (names pv_*, cv_* and ready); the raw ones on plain keys."""


def scene_2kb() -> m.SceneGraph:
    """A scene graph of about 2 KB on the wire, shaped like the truss scene: 7 objects with labels,
    colours and full covariances, two with near-zone components, and the pairs that are not separate."""
    rng = np.random.default_rng(7)
    objs = []
    for i in range(7):
        a = rng.normal(size=(3, 3)) * 0.01
        comps = [] if i >= 2 else [
            m.Component(name=f"bore{i}", kind="bore", center=rng.normal(size=3) * 0.1, axis=[0, 0, 1], radius_m=0.008,
                        key_dir=[1, 0, 0], n_voxels=420),
            m.Component(name=f"keyway{i}", kind="keyway", center=rng.normal(size=3) * 0.1, axis=[0, 0, 1], width_m=0.003,
                        n_voxels=35),
        ]
        objs.append(m.SceneObject(
            id=i, category="receptacle" if i < 2 else "distractor", label=f"object {i}", mean=rng.normal(size=3) * 0.2,
            cov=a @ a.T, zone="near" if i < 2 else "mid", state="free" if i < 4 else "obstacle",
            confidence=float(rng.uniform(0.5, 1.0)), last_seen_ns=1_765_584_000_000_000_000 + i,
            task_relevant=i < 4, n_points=int(rng.integers(100, 900)), color_rgb=[int(c) for c in rng.integers(0, 255, 3)],
            components=comps,
        ))
    rels = [m.Relation(i=i, j=i + 1, type="nearby", d_ij=float(rng.uniform(3, 6))) for i in range(6)]
    T = np.eye(4)
    T[:3, 3] = [0.45, 0.02, 0.31]
    return m.SceneGraph(frame_seq=1234, focus=[0.4, 0, 0.2], focus_object=1, T_base_ee=T, gripper_width_m=0.04,
                        objects=objs, relations=rels, instruction="Insert the long red truss bar into the left slot.")


def goal() -> m.ActionGoal:
    return m.ActionGoal(goal_id="bench-goal-0001", scene_seq=42, subtask_id="dock", mode="fine",
                        calls=[m.ActionCall(name="insert", args={"target_id": 2, "depth": 0.012, "max_force": 15.0})])


def echo_server(endpoint: str, seconds: float) -> None:
    with Bus(SessionSettings(listen=[endpoint])) as bus:
        s = bus.session
        raw_pong = s.declare_publisher(K_RAW_PONG, congestion_control=zenoh.CongestionControl.BLOCK)
        bus.subscribe_raw(K_RAW_PING, lambda smp: raw_pong.put(smp.payload.to_bytes()))
        mp_pong = s.declare_publisher(K_MP_PONG, congestion_control=zenoh.CongestionControl.BLOCK)
        bus.subscribe_raw(K_MP_PING, lambda smp: mp_pong.put(_repack(smp.payload.to_bytes())))
        pf_pong = s.declare_publisher(K_PF_PONG, congestion_control=zenoh.CongestionControl.BLOCK)
        bus.subscribe_raw(K_PF_PING, lambda smp: pf_pong.put(codec.encode(_floor_decode(smp))))
        ms_pong = s.declare_publisher(K_MS_PONG, congestion_control=zenoh.CongestionControl.BLOCK)
        bus.subscribe_raw(K_MS_PING, lambda smp: ms_pong.put(msgspec.msgpack.encode(msgspec.msgpack.decode(
            smp.payload.to_bytes()))))
        reply_bytes = codec.encode(m.GoalReply(goal_id="bench-goal-0001", accepted=True, seq=1, stamp_ns=1))
        reply_env = msgpack.unpackb(reply_bytes)
        q = s.declare_queryable(K_RAW_GOAL, lambda qu: qu.reply(K_RAW_GOAL, reply_bytes))

        def on_ms_goal(qu: zenoh.Query) -> None:
            msgspec.msgpack.decode(qu.payload.to_bytes() if qu.payload is not None else b"")
            qu.reply(K_MS_GOAL, msgspec.msgpack.encode(reply_env))

        q_ms = s.declare_queryable(K_MS_GOAL, on_ms_goal)
        pv_pong = bus.publisher(SCENE, None, at="pv_pong")
        bus.subscribe(SCENE, None, lambda _k, msg: pv_pong.put(msg), at="pv_ping")
        bus.queryable(GOAL, None, lambda g: m.GoalReply(goal_id=g.goal_id, accepted=True), at="pv_goal")
        cv_pong = bus.publisher(SCENE, None, at="cv_pong")
        bus.subscribe(SCENE, None, lambda _k, view: cv_pong.put(view), at="cv_ping", view=True)
        bus.queryable(GOAL, None, lambda g: m.GoalReply(goal_id=g.goal_id, accepted=True), at="cv_goal", view=True)
        bus.declare_token(READY, None, at="ready")
        time.sleep(seconds)
        q.undeclare()  # type: ignore[no-untyped-call]
        q_ms.undeclare()  # type: ignore[no-untyped-call]
        raw_pong.undeclare()  # type: ignore[no-untyped-call]


def _floor_decode(sample: zenoh.Sample) -> m.Message:
    msg: m.Message = decode_floor.decode_unchecked(sample.payload.to_bytes(), m.SceneGraph)
    return msg


def _repack(payload: bytes) -> bytes:
    packed: bytes = msgpack.packb(msgpack.unpackb(payload), use_single_float=True)
    return packed


def _stats(xs: list[float]) -> dict[str, float]:
    xs_us = sorted(x * 1e6 for x in xs)
    return {"median_us": statistics.median(xs_us), "p99_us": xs_us[min(len(xs_us) - 1, int(0.99 * len(xs_us)))],
            "n": float(len(xs_us))}


def _start_echo(attempts: int = 3) -> tuple[Any, str]:
    """Start the echo process on a free port; on a machine where other jobs open ports, the port may be
    taken between free_port() and the echo's listen, and the echo dies: try another."""
    ctx = mp.get_context("spawn")
    for _ in range(attempts):
        port = free_port()
        proc = ctx.Process(target=echo_server, args=(f"tcp/127.0.0.1:{port}", 600.0), daemon=True)
        proc.start()
        deadline = time.monotonic() + 30.0
        while proc.is_alive() and time.monotonic() < deadline:
            with socket.socket() as probe:
                if probe.connect_ex(("127.0.0.1", port)) == 0:
                    return proc, f"tcp/127.0.0.1:{port}"
            time.sleep(0.05)
        proc.terminate()
        proc.join(5)
    raise RuntimeError(f"echo server did not come up in {attempts} attempts")


def run(runs: int, warmup: int = 50) -> dict[str, object]:
    proc, endpoint = _start_echo()
    try:
        with Bus(SessionSettings(connect=[endpoint])) as bus:
            if not bus.wait_alive(READY, None, timeout_s=30, at="ready"):
                raise RuntimeError("echo server did not come up")
            s = bus.session
            got = threading.Event()
            bus.subscribe_raw(K_RAW_PONG, lambda _s: got.set())

            def on_mp_pong(smp: zenoh.Sample) -> None:
                msgpack.unpackb(smp.payload.to_bytes())
                got.set()

            bus.subscribe_raw(K_MP_PONG, on_mp_pong)

            def on_ms_pong(smp: zenoh.Sample) -> None:
                msgspec.msgpack.decode(smp.payload.to_bytes())
                got.set()

            bus.subscribe_raw(K_MS_PONG, on_ms_pong)
            ms_ping = s.declare_publisher(K_MS_PING, congestion_control=zenoh.CongestionControl.BLOCK)

            def on_pf_pong(smp: zenoh.Sample) -> None:
                _floor_decode(smp)
                got.set()

            bus.subscribe_raw(K_PF_PONG, on_pf_pong)
            pf_ping = s.declare_publisher(K_PF_PING, congestion_control=zenoh.CongestionControl.BLOCK)
            mp_ping = s.declare_publisher(K_MP_PING, congestion_control=zenoh.CongestionControl.BLOCK)
            bus.subscribe(SCENE, None, lambda _k, _m: got.set(), at="pv_pong")
            bus.subscribe(SCENE, None, lambda _k, _v: got.set(), at="cv_pong", view=True)
            raw_ping = s.declare_publisher(K_RAW_PING, congestion_control=zenoh.CongestionControl.BLOCK)
            pv_ping = bus.publisher(SCENE, None, at="pv_ping")
            cv_ping = bus.publisher(SCENE, None, at="cv_ping")
            scene = scene_2kb()
            scene_bytes = codec.encode(scene)
            scene_view = codec.decode_view(scene_bytes, m.SceneGraph)
            scene_env = msgpack.unpackb(scene_bytes)
            g = goal()
            goal_bytes = codec.encode(g)
            goal_env = msgpack.unpackb(goal_bytes)
            time.sleep(0.5)
            t: dict[str, list[float]] = {k: [] for k in PATHS}

            def timed(fn: object) -> float:
                got.clear()
                t0 = time.perf_counter()
                fn()  # type: ignore[operator]
                if not got.wait(5.0):
                    raise RuntimeError("echo lost")
                return time.perf_counter() - t0

            def first_reply(key: str, payload: bytes) -> bytes:
                # The first reply, as Bus.query takes it: not waiting for the query's end-of-replies.
                for reply in s.get(key, payload=payload, timeout=5.0):
                    assert reply.ok is not None
                    return reply.ok.payload.to_bytes()
                raise RuntimeError("query lost")

            def raw_query() -> float:
                t0 = time.perf_counter()
                first_reply(K_RAW_GOAL, goal_bytes)
                return time.perf_counter() - t0

            def ms_query() -> float:
                t0 = time.perf_counter()
                msgspec.msgpack.decode(first_reply(K_MS_GOAL, msgspec.msgpack.encode(goal_env)))
                return time.perf_counter() - t0

            def pv_query() -> float:
                t0 = time.perf_counter()
                bus.query(GOAL, None, g, timeout_s=5.0, at="pv_goal")
                return time.perf_counter() - t0

            def cv_query() -> float:
                t0 = time.perf_counter()
                bus.query(GOAL, None, g, timeout_s=5.0, at="cv_goal", view=True)
                return time.perf_counter() - t0

            paths: dict[str, Callable[[], float]] = {
                "scene_raw": lambda: timed(lambda: raw_ping.put(scene_bytes)),
                "scene_progvlm": lambda: timed(lambda: pv_ping.put(scene)),
                "scene_compiled": lambda: timed(lambda: cv_ping.put(scene)),
                "scene_compiled_views": lambda: timed(lambda: cv_ping.put(scene_view)),
                "scene_pydantic_floor": lambda: timed(lambda: pf_ping.put(codec.encode(scene))),
                "scene_msgpack": lambda: timed(lambda: mp_ping.put(msgpack.packb(scene_env, use_single_float=True))),
                "scene_msgspec": lambda: timed(lambda: ms_ping.put(msgspec.msgpack.encode(scene_env))),
                "goal_raw": raw_query,
                "goal_progvlm": pv_query,
                "goal_compiled": cv_query,
                "goal_msgspec": ms_query,
            }
            order, rng = list(paths), random.Random(0)
            for i in range(warmup + runs):
                rng.shuffle(order)  # a fresh order each run: no path always follows the same (cache-cold) one
                for name in order:
                    dt = paths[name]()
                    if i >= warmup:
                        t[name].append(dt)
            raw_ping.undeclare()  # type: ignore[no-untyped-call]
            mp_ping.undeclare()  # type: ignore[no-untyped-call]
            ms_ping.undeclare()  # type: ignore[no-untyped-call]
    finally:
        proc.terminate()
        proc.join(5)
    out: dict[str, object] = {"runs": runs, "scene_bytes": len(scene_bytes), "goal_bytes": len(goal_bytes)}
    stats = {k: _stats(v) for k, v in t.items()}
    out.update(stats)
    for path in PATHS:
        what, _, kind = path.partition("_")
        if kind != "raw":  # scene_ratio, scene_compiled_ratio, ...: median over raw's median
            name = f"{what}_ratio" if kind == "progvlm" else f"{path}_ratio"
            out[name] = stats[path]["median_us"] / stats[f"{what}_raw"]["median_us"]
    # The scene goal: views at both ends against the msgspec floor of the same run (no codec that decodes can
    # go below that floor, see the module docstring).
    out["scene_views_over_msgspec"] = stats["scene_compiled_views"]["median_us"] / stats["scene_msgspec"]["median_us"]
    out["judged_on"] = dict(JUDGED)
    return out


PATHS = ("scene_raw", "scene_progvlm", "scene_compiled", "scene_compiled_views", "scene_pydantic_floor", "scene_msgpack",
         "scene_msgspec", "goal_raw", "goal_progvlm", "goal_compiled", "goal_msgspec")
LABELS = {"raw": "raw zenoh", "progvlm": "progvlm (pydantic)", "compiled": "compiled views",
          "compiled_views": "compiled, views both ends", "pydantic_floor": "pydantic floor (no checks)",
          "msgpack": "msgpack floor", "msgspec": "msgspec floor (f64)"}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="progvlm bench transport", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=400, help="measured round trips per path (after 50 warm-up)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = p.parse_args(argv)
    res = run(args.runs)
    print(f"transport round trips over tcp loopback, {res['runs']} runs each, interleaved; ratio = median / raw median")
    for what, label in (("scene", f"scene graph ({res['scene_bytes']} B) pub/sub echo"),
                        ("goal", f"action goal ({res['goal_bytes']} B) query+reply")):
        print(f"  {label}:")
        for path in (p for p in PATHS if p.startswith(what + "_")):
            kind = path.partition("_")[2]
            st = res[path]
            ratio = "" if kind == "raw" else f"   ratio {res[f'{what}_ratio' if kind == 'progvlm' else f'{path}_ratio']:.2f}"
            mark = "   <- the 1.3x goal is judged here" if path == JUDGED[what] else ""
            print(f"    {LABELS[kind]:26s}: median {st['median_us']:8.1f} us   p99 {st['p99_us']:8.1f} us"  # type: ignore[index]
                  f"{ratio}{mark}")
    print(f"  scene, views at both ends over the msgspec floor: {res['scene_views_over_msgspec']:.2f}")
    print("  the goal is judged on the compiled path with a pydantic sender: the edge builds and publishes pydantic\n"
          "  messages, and a receiver that only reads or forwards takes the compiled view.")
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
