"""Validated settings shared by every process (a bad value raises ConfigError, see common/config.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from progvlm.common.config import Config
from pydantic import Field, field_validator

# The deploy/ folder of a source checkout; installed wheels pass paths explicitly.
DEPLOY_DIR = Path(__file__).resolve().parent.parent / "deploy"


class SessionSettings(Config):
    """How a process opens its Zenoh session.

    ``config_file`` is a Zenoh JSON5 config (see deploy/); the other fields
    override it, so ``--connect tcp/10.0.0.2:7447`` works without editing files.
    """

    config_file: Path | None = None
    mode: Literal["peer", "client", "router"] | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False
    """Off unless asked for: tests and multi-robot cells must not discover strangers."""
    lease_ms: Annotated[int, Field(ge=100, le=60_000)] = 1000
    """Link lease: a peer that goes silent is declared gone after this long."""

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for ep in value:
            proto, sep, rest = ep.partition("/")
            if not sep or not rest or proto not in {"tcp", "udp", "tls", "quic", "ws", "unixsock-stream"}:
                raise ValueError(
                    f"endpoint {ep!r} must look like tcp/127.0.0.1:7447 (protocols: tcp, udp, tls, quic, ws, unixsock-stream)"
                )
        return value

    @field_validator("config_file")
    @classmethod
    def _exists(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"config_file {str(value)!r} does not exist")
        return value
