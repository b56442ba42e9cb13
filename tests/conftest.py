"""Shared fixtures: free loopback ports and spawned child processes, always cleaned up."""

from __future__ import annotations

import multiprocessing as mp
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import kinds
import pytest
from netns_util import namespaces  # noqa: F401 - the network-namespace fixture, for tests/common and tests/sim

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

REPO = Path(__file__).resolve().parent.parent


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark each test ``unit`` or ``integration`` from tests/kinds.py, unless it carries one of its own."""
    tests = Path(__file__).resolve().parent
    for item in items:
        if any(item.iter_markers(name="unit")) or any(item.iter_markers(name="integration")):
            continue
        name = getattr(item, "originalname", item.name)
        kind = kinds.kind_of(item.path.resolve().relative_to(tests).as_posix(), name)
        if kind is not None:
            item.add_marker(kind)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def spawn() -> Iterator[object]:
    """``spawn(target, *args)`` starts a spawn-context process (never fork after Zenoh opens)."""
    ctx = mp.get_context("spawn")
    procs: list[mp.process.BaseProcess] = []

    def start(target: object, *args: object) -> mp.process.BaseProcess:
        p = ctx.Process(target=target, args=args, daemon=True)  # type: ignore[attr-defined]
        p.start()
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.is_alive():
            p.terminate()
        p.join(5)
        if p.is_alive():
            p.kill()


@pytest.fixture
def run_cli() -> Iterator[object]:
    """``run_cli(*args)`` starts ``progvlm ARGS`` as a subprocess; killed at teardown."""
    procs: list[subprocess.Popen[str]] = []

    def start(*args: str, **kw: object) -> subprocess.Popen[str]:
        p = subprocess.Popen(
            [sys.executable, "-m", "progvlm.common.cli", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw,  # type: ignore[arg-type]
        )
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
