"""``progvlm tap``: print every progvlm message on a key expression, one JSON line each.

    progvlm tap 'progvlm/**' --connect tcp/127.0.0.1:7447

Reads: any key matching KEYEXPR (default ``progvlm/**``), and liveliness tokens
under it. Writes: nothing. Each sample becomes
``{"key", "schema", "version", "seq", "stamp_ns", "body"}``; a payload that
does not decode becomes ``{"key", "error", "detail", "bytes"}`` and tapping goes
on; liveliness changes become ``{"liveliness": "up"|"down", "key"}``. Goals and their replies are
queries, which no subscriber sees; the edge publishes each answered goal on ``action/log``
(``goal_log``), so they show here too.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import zenoh
from progvlm.common import keys
from progvlm.common.bus import Bus
from progvlm.common.cliargs import add_session_args, session_settings
from progvlm.common.jsonview import dumps, payload_view


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="progvlm tap", description=__doc__.split("\n\n")[0])
    p.add_argument("keyexpr", nargs="?", default=keys.ALL, help="key expression (default: progvlm/**)")
    p.add_argument("--count", type=int, default=0, help="exit after this many lines (0: run until Ctrl-C)")
    p.add_argument("--duration", type=float, default=0.0, help="exit after this many seconds (0: no limit)")
    p.add_argument("--no-liveliness", action="store_true", help="do not print liveliness changes")
    add_session_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    lock = threading.Lock()
    printed = 0
    done = threading.Event()

    def emit(line: str) -> None:
        nonlocal printed
        with lock:
            if done.is_set():
                return
            try:
                print(line, flush=True)
            except BrokenPipeError:  # the reader went away (e.g. `| head`): stop quietly
                done.set()
                return
            printed += 1
            if args.count and printed >= args.count:
                done.set()

    def on_sample(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            emit(dumps(payload_view(str(sample.key_expr), sample.payload.to_bytes())))

    def on_alive(key: str, alive: bool) -> None:
        emit(dumps({"liveliness": "up" if alive else "down", "key": key}))

    with Bus(session_settings(args)) as bus:
        bus.subscribe_raw(args.keyexpr, on_sample)
        if not args.no_liveliness:
            bus.watch_liveliness_raw(args.keyexpr, on_alive)
        deadline = time.monotonic() + args.duration if args.duration > 0 else None
        try:
            while not done.wait(0.1):
                if deadline is not None and time.monotonic() >= deadline:
                    break
        except KeyboardInterrupt:
            pass
        done.set()
    return 0


if __name__ == "__main__":
    sys.exit(main())
