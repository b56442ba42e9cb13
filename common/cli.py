"""The ``progvlm`` console script: a table of subcommands, each imported only when run.

``progvlm <command> --help`` shows a command's options. ``common`` never imports
the packages above it; the table names them as strings.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence

# name -> ("module:function", one-line help). The function takes argv (list[str]) and returns an exit code.
COMMANDS: dict[str, tuple[str, str]] = {
    "tap": ("progvlm.common.tap:main", "print every progvlm message on a key expression as JSON lines"),
    "record": ("progvlm.common.recorder:main", "record every message on a key expression into an MCAP file"),
    "mcap-json": ("progvlm.common.recording_json:main", "a JSON copy of a recording, for Foxglove (no msgpack)"),
    "replay": ("progvlm.common.replay:main", "play a recording's edge side into a fresh cloud and compare its goals"),
    "router": ("progvlm.common.router:main", "run a Zenoh session in router mode (zenohd stand-in)"),
    "demo": ("progvlm.common.demo:main", "publish a short synthetic stream of every progvlm schema"),
    "scene": ("progvlm.sim.scene_cli:main", "write scene/wrist RGB, depth and mask PNGs of a sim task"),
    "sim": ("progvlm.sim.launch:main", "run whole episodes on one host: sim+edge and cloud processes over Zenoh"),
    "edge": ("progvlm.edge.launch:main", "run the edge: perception, safety-checked action server, state"),
    "cloud": ("progvlm.cloud.node:main", "run the cloud planner (VLM, task memory, progressive planning); "
                                         "'cloud serve': a long-lived worker for many robots"),
    "task": ("progvlm.common.task_cli:main", "submit, cancel or ask about a robot's tasks at its cloud worker"),
    "view": ("progvlm.view.live:main", "log a robot's streams to Rerun, live and to an .rrd (the view extra)"),
    "ros-mirror": ("progvlm.view.ros_mirror:main", "mirror robot state and scene markers to ROS 2 over rmw_zenoh (ros)"),
}

# The benchmarks live in progvlm.bench (installed with the `bench` extra); nothing else imports them.
BENCHES: dict[str, tuple[str, str]] = {
    "tasks": ("progvlm.bench.tasks:main", "the paper's tables in sim: configurations x tasks, plots"),
    "transport": ("progvlm.bench.transport:main", "round trips: progvlm codec+bus vs raw Zenoh echo"),
    "control": ("progvlm.bench.control:main", "IK, Ruckig and fine-control per-cycle compute vs 1 ms"),
    "sim": ("progvlm.bench.sim:main", "simulator real-time factor (physics+control) and wrist-frame render time"),
    "spatial": ("progvlm.bench.spatial:main", "spatial pipeline per-stage cost, rate vs 30 Hz, vs Open3D"),
    "near-zone": ("progvlm.bench.near_zone:main", "near-zone envelope centre error over seeds, vs sim geometry"),
    "mid-zone": ("progvlm.bench.mid_zone:main", "SLPC, mid-zone centre error, relation classes over seeds, vs sim geometry"),
    "faults": ("progvlm.bench.faults:main", "fault campaigns: sensors, soak, hostile answers, spoofing, restarts, partitions"),
    "record": ("progvlm.bench.record:main", "recorder overhead: messages/s and CPU with and without it, MCAP size"),
    "masks": ("progvlm.bench.masks:main", "the edge's own instance masks: IoU to the renderer's, cost vs the oracle"),
    "prompts": ("progvlm.bench.prompts:main", "recorded planner prompts replayed to models: parse, within limits, agree"),
    "fleet": ("progvlm.bench.fleet:main", "robots cloud serve (P processes) serves: plan latency vs N, CPU and memory per robot"),
}


def version() -> str:
    """The installed distribution's version (what figures in docs/ are stated at)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("progvlm")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _load(target: str) -> Callable[[list[str]], int]:
    module, _, func = target.partition(":")
    fn: Callable[[list[str]], int] = getattr(importlib.import_module(module), func)
    return fn


def _usage(table: dict[str, tuple[str, str]], prog: str) -> str:
    width = max(len(n) for n in table)
    lines = [f"usage: {prog}{' [--version]' if prog == 'progvlm' else ''} <command> [options]", "", "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in sorted(table.items())]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    table = dict(COMMANDS)
    if BENCHES:
        table["bench"] = ("", "benchmarks: " + ", ".join(sorted(BENCHES)))
    if not args or args[0] in {"-h", "--help"}:
        print(_usage(table, "progvlm"))
        return 0
    if args[0] == "--version":
        print(f"progvlm {version()}")
        return 0
    name, rest = args[0], args[1:]
    if name == "bench":
        if not rest or rest[0] in {"-h", "--help"}:
            print(_usage(BENCHES, "progvlm bench"))
            return 0
        if rest[0] not in BENCHES:
            print(f"unknown benchmark {rest[0]!r}. Available: {', '.join(sorted(BENCHES))}", file=sys.stderr)
            return 2
        return _load(BENCHES[rest[0]][0])(rest[1:])
    if name not in COMMANDS:
        print(f"unknown command {name!r}. Available: {', '.join(sorted(table))}", file=sys.stderr)
        return 2
    return _load(COMMANDS[name][0])(rest)


if __name__ == "__main__":
    raise SystemExit(main())
