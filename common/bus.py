"""Zenoh sessions and typed pub/sub/query on top of the codec.

Use sessions in ``with``; start child processes with ``spawn`` (a fork after a
session is open breaks Zenoh); every query has a timeout. Subscribers decode
each sample, and a payload that does not decode is logged, counted in
``Bus.decode_errors`` by error class, and skipped.

Every entity is declared from a stream of :mod:`progvlm.common.streams`, which gives its key, schema and
QoS: ``bus.publisher(streams.SCENE, robot)``, ``bus.subscribe(streams.STATE, robot, callback)``,
``bus.query(streams.GOAL, robot, goal, timeout_s)``. Tools that watch any key (tap, recorder) use the
``..._raw`` methods.

Every bus has an :class:`~progvlm.common.epochs.Epoch` (``bus.epoch``: its session id and opening time) that
tags everything it sends (the attachment of every put, query and reply; the last key chunk of a presence
token). :meth:`Bus.subscribe_tagged` hands each sample's checked epoch to the callback and
``query(..., source=epoch)`` takes only the reply of that run (:mod:`progvlm.common.epochs`).

``view=True`` (subscribe, query, queryable) hands over the compiled read-only view
(:func:`~progvlm.common.codec.decode_view`) instead of the pydantic model: same
field names, arrays as tuples, several times cheaper to decode. Publishers and
replies take a model or a view.
"""

from __future__ import annotations

import functools
import itertools
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from types import TracebackType
from typing import Any, Self, TypeVar, overload

import msgspec
import zenoh
import zenoh.ext
from progvlm.common import codec, compiled, epochs, streams
from progvlm.common.epochs import Epoch
from progvlm.common.errors import DecodeError, QueryTimeoutError, TransportError
from progvlm.common.keys import RobotKeys
from progvlm.common.messages import Message
from progvlm.common.publisher import TypedPublisher, stamp_of
from progvlm.common.sender import Sender
from progvlm.common.session import ENCODING, WILDCARDS, make_config, open_session, stream_key, zenoh_qos
from progvlm.common.settings import SessionSettings

log = logging.getLogger(__name__)
M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)
__all__ = ["Bus", "TypedPublisher", "make_config", "open_session"]

RobotLike = RobotKeys | str | None
"""A robot's keys or name (``None`` for a stream of no robot, such as cloud presence)."""
At = str | tuple[str, ...]
"""The key's parameters (:attr:`~progvlm.common.streams.Stream.params`): one, or a tuple."""
@functools.cache
def _query_qos(qos: streams.QoS) -> dict[str, Any]:
    # Once per stream, not per query: a query's own Python is a measurable part of a loopback round trip.
    return zenoh_qos(qos, publisher=False)


class Bus:
    """A Zenoh session plus the codec. ``with Bus(settings) as bus: ...``"""

    def __init__(
        self,
        settings: SessionSettings | None = None,
        clock: Callable[[], int] = time.time_ns,
        max_payload: int = codec.DEFAULT_MAX_BYTES,
    ) -> None:
        self.settings = settings or SessionSettings()
        self.clock = clock
        self.max_payload = max_payload
        self.counters: Counter[str] = Counter()
        self.decode_errors: Counter[str] = Counter()
        self.timings: dict[str, float] = {"encode_s": 0.0, "decode_s": 0.0, "zenoh_s": 0.0}
        """Wall seconds in the codec (encode, decode) and in Zenoh calls (put; a query from send to its
        reply, which includes the replier's handler), summed over every thread of this bus."""
        self._timing_lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self._sender: Sender | None = None
        self._epoch: Epoch | None = None
        self._attachment: bytes | None = None

    def add_time(self, **seconds: float) -> None:
        with self._timing_lock:
            for k, v in seconds.items():
                self.timings[k] += v

    @property
    def transport_s(self) -> float:
        """All transport time of this bus: codec plus Zenoh."""
        with self._timing_lock:
            return sum(self.timings.values())

    # --- lifecycle -----------------------------------------------------------
    def __enter__(self) -> Self:
        self._session = open_session(self.settings)
        # Wall-clock, not self.clock: a simulator's clock starts again at 0 when its process restarts.
        self._epoch = Epoch(str(self._session.zid()), time.time_ns())
        self._attachment = self._epoch.wire
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        if self._sender is not None:  # what queued publishers put leaves before the session closes
            self._sender.close(timeout_s=2.0)
            self._sender = None
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                log.debug("undeclare failed", exc_info=True)
        self._entities.clear()
        if self._session is not None:
            self._session.close()  # type: ignore[no-untyped-call]
            self._session = None

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise TransportError("bus is not open; use it in a with block")
        return self._session

    @property
    def epoch(self) -> Epoch:
        """This process's run: the session's id and the wall-clock ns it opened at (see
        :mod:`progvlm.common.epochs`); every sample this bus sends carries it."""
        if self._epoch is None:
            raise TransportError("bus is not open; use it in a with block")
        return self._epoch

    def _keep(self, ent: Any) -> Any:
        self._entities.append(ent)
        return ent

    # --- streams -------------------------------------------------------------------
    @staticmethod
    def _key(stream: streams.Stream, robot: RobotLike, at: At, *, concrete: bool) -> str:
        name = robot.robot if isinstance(robot, RobotKeys) else robot  # a str hashes once, a dataclass every time
        return stream_key(stream, name, (at,) if isinstance(at, str) else tuple(at), concrete)

    # --- pub/sub ---------------------------------------------------------------
    @property
    def sender(self) -> Sender:
        """This bus's one sender thread (started on first use): queued publishers put from it, in order."""
        if self._sender is None:
            self._sender = Sender(self.counters)
        return self._sender

    def publisher(self, stream: streams.Topic[M], robot: RobotLike, *, at: At = (),
                  queued: bool = False) -> TypedPublisher[M]:
        """Declare the typed publisher of ``stream`` for ``robot`` (``at``: the key's parameters, such as the
        camera name), with the stream's QoS; a stream with a late-joiner cache gets an advanced publisher.
        ``queued``: ``put`` stamps and encodes at once and leaves the network call to :attr:`sender`, so the
        caller never waits on the network (every queued publisher of a bus keeps one order)."""
        key = self._key(stream, robot, at, concrete=True)
        qos = zenoh_qos(stream.qos)
        handle: Any
        if stream.cache > 0:
            handle = zenoh.ext.declare_advanced_publisher(
                self.session, key, encoding=ENCODING, cache=zenoh.ext.CacheConfig(stream.cache),
                publisher_detection=True, **qos,
            )
        else:
            handle = self.session.declare_publisher(key, encoding=ENCODING, **qos)
        self._keep(handle)
        return TypedPublisher(self, key, stream.schema, handle, self.clock, self.epoch.wire,
                              self.sender if queued else None)

    def _decode_sample(self, key: str, payload: bytes, cls: type[M] | None, view: bool = False,
                       counter: str | None = None) -> Any:
        t0 = time.perf_counter()
        try:
            if view and cls is not None:
                msg = codec.decode_view(payload, cls, self.max_payload)
            else:
                msg = codec.decode(payload, cls, self.max_payload)
        except DecodeError as exc:
            self.add_time(decode_s=time.perf_counter() - t0)
            self.decode_errors[type(exc).__name__] += 1
            log.warning("dropped bad payload on %s: %s: %s", key, type(exc).__name__, exc)
            return None
        self.add_time(decode_s=time.perf_counter() - t0)
        self.counters[counter or f"sub:{key}"] += 1
        return msg

    def subscribe(
        self,
        stream: streams.Topic[M],
        robot: RobotLike,
        callback: Callable[[str, Any], None],
        *,
        at: At = (),
        view: bool = False,
        history: bool | None = None,
    ) -> Any:
        """Call ``callback(key, msg)`` for every sample of ``stream`` that decodes (its compiled view if
        ``view``). A parameter left out of ``at`` matches any value. A stream with a late-joiner cache is read
        with an advanced subscriber that first fetches the writers' cached samples (``history=False``: only
        what is published from now on)."""
        key = self._key(stream, robot, at, concrete=False)
        cached = stream.cache if history is None or history else 0
        return self._subscribe(key, callback, stream.schema, cached, view)

    def subscribe_tagged(
        self,
        stream: streams.Topic[M],
        robot: RobotLike,
        callback: Callable[[str, Any, Epoch | None], None],
        *,
        at: At = (),
        view: bool = False,
        history: bool | None = None,
    ) -> Any:
        """:meth:`subscribe`, with each sample's epoch: ``callback(key, msg, epoch)``, ``epoch`` None for a sample
        that carries none. A sample whose tag names another session than the one Zenoh says sent it is
        dropped, logged and counted in ``counters["forged_epoch"]``."""
        key = self._key(stream, robot, at, concrete=False)
        cached = stream.cache if history is None or history else 0
        return self._subscribe(key, callback, stream.schema, cached, view, tagged=True)

    def subscribe_any(self, keyexpr: str, callback: Callable[[str, Message], None]) -> Any:
        """Decode every sample on ``keyexpr`` as the schema its envelope names (for monitors)."""
        return self._subscribe(keyexpr, callback, None, 0, False)

    def _subscribe(self, key: str, callback: Callable[..., None], cls: type[Message] | None, history: int,
                   view: bool, tagged: bool = False) -> Any:
        # A key without wildcards is every sample's key: its str and counter name are built once, not per sample.
        fixed = None if WILDCARDS.intersection(key) else key
        fixed_counter = f"sub:{key}" if fixed else None

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            k = fixed or str(sample.key_expr)
            epoch: Epoch | None = None
            if tagged:
                epoch, forged = epochs.of_sample(sample)
                if forged:
                    self.counters["forged_epoch"] += 1
                    n = self.counters["forged_epoch"]
                    if n & (n - 1) == 0:  # the 1st, 2nd, 4th...: a flood of forgeries must not flood the log
                        log.warning("dropped a sample on %s whose epoch tag names another session (%d so far)", k, n)
                    return
            msg = self._decode_sample(k, sample.payload.to_bytes(), cls, view, fixed_counter)
            if msg is not None:
                try:
                    callback(k, msg, epoch) if tagged else callback(k, msg)
                except Exception:  # noqa: BLE001 - a bad callback must not kill the subscriber
                    log.exception("subscriber callback for %s failed", k)

        sub: Any
        if history > 0:
            sub = zenoh.ext.declare_advanced_subscriber(
                self.session,
                key,
                on_sample,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=history),
            )
        else:
            sub = self.session.declare_subscriber(key, on_sample)
        return self._keep(sub)

    def subscribe_raw(self, key: str, callback: Callable[[zenoh.Sample], None]) -> Any:
        """Undecoded samples, for tools such as ``progvlm tap``."""
        return self._keep(self.session.declare_subscriber(key, callback))

    # --- queries ---------------------------------------------------------------
    @overload
    def query(self, stream: streams.Service[Any, R], robot: RobotLike, request: Message | msgspec.Struct,
              timeout_s: float, *, at: At = (), source: Epoch | None = None) -> R: ...

    @overload
    def query(self, stream: streams.Service[Any, R], robot: RobotLike, request: Message | msgspec.Struct,
              timeout_s: float, *, at: At = (), view: bool, source: Epoch | None = None) -> Any: ...

    def query(self, stream: streams.Service[Any, R], robot: RobotLike, request: Message | msgspec.Struct,
              timeout_s: float, *, at: At = (), view: bool = False, source: Epoch | None = None) -> Any:
        """Send ``request`` (a model or a view of the stream's request schema) as a query payload, with the
        stream's QoS, and return the first valid reply (its view if ``view``). ``source``: only a reply from
        that epoch counts (checked against the replier's session id); any other is skipped and counted in
        ``counters["foreign_reply"]``."""
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        key = self._key(stream, robot, at, concrete=True)
        request_cls = compiled.model_of(type(request)) if isinstance(request, msgspec.Struct) else type(request)
        if request_cls is not stream.schema:
            raise TypeError(f"{stream.name} queries carry {stream.schema.SCHEMA}, got {type(request).__name__}")
        t0 = time.perf_counter()
        raw = codec.encode(request)
        t1 = time.perf_counter()
        encode_s = t1 - t0
        # No consolidation: every replier's reply arrives as it comes (the default keeps one per key, which would
        # let a stray queryable's reply hide the edge's).
        replies = self.session.get(key, payload=raw, timeout=timeout_s, target=zenoh.QueryTarget.ALL,
                                   consolidation=zenoh.ConsolidationMode.NONE, attachment=self._attachment,
                                   **_query_qos(stream.qos))
        errors: list[str] = []
        for reply in replies:
            self.add_time(encode_s=encode_s, zenoh_s=time.perf_counter() - t1)
            encode_s = 0.0
            if reply.ok is None:
                errors.append(reply.err.payload.to_bytes().decode("utf-8", "replace") if reply.err else "error")
                continue
            if source is not None and not epochs.same(epochs.of_reply(reply)[0], source):
                self.counters["foreign_reply"] += 1
                errors.append(f"a reply not from {source}")
                continue
            msg = self._decode_sample(key, reply.ok.payload.to_bytes(), stream.reply, view)
            if msg is not None:
                return msg
            t1 = time.perf_counter()
        detail = f": {'; '.join(errors)}" if errors else ""
        raise QueryTimeoutError(f"no valid reply on {key} within {timeout_s:.3f} s{detail}")

    def queryable(
        self,
        stream: streams.Service[M, Any],
        robot: RobotLike,
        handler: Callable[[Any], Message | msgspec.Struct],
        *,
        at: At = (),
        complete: bool = True,
        view: bool = False,
        on_replied: Callable[[Any, Any], object] | None = None,
    ) -> Any:
        """Answer queries of ``stream``: decode the request (its view if ``view``), reply with ``handler(msg)``
        (a model or a view) with the stream's QoS, then call ``on_replied(request, reply)``, after the reply
        left (off the querier's wait). A parameter left out of ``at`` answers every value. A request that
        does not decode is answered with an error reply naming the error."""
        key = self._key(stream, robot, at, concrete=False)
        request_cls = stream.schema
        qos = _query_qos(stream.qos)
        seqs = itertools.count(1)  # next() on a count is atomic under the GIL: no lock per reply
        decode = codec.decode_view if view else codec.decode_as
        # A key without wildcards is the reply key and the counter name of every query: built once, as a
        # query costs ~150 us and each str(key_expr)/f-string round trip into zenoh-python was ~10 us of it.
        fixed = None if WILDCARDS.intersection(key) else key
        fixed_counter = f"query:{key}"

        def on_query(query: zenoh.Query) -> None:
            k = fixed or str(query.key_expr)
            payload = query.payload.to_bytes() if query.payload is not None else b""
            t0 = time.perf_counter()
            try:
                request = decode(payload, request_cls, self.max_payload)
            except DecodeError as exc:
                self.add_time(decode_s=time.perf_counter() - t0)
                self.decode_errors[type(exc).__name__] += 1
                query.reply_err(f"{type(exc).__name__}: {exc}".encode())
                return
            t1 = time.perf_counter()
            self.counters[fixed_counter if fixed else f"query:{k}"] += 1
            try:
                reply = handler(request)
            except Exception as exc:  # noqa: BLE001 - the caller gets an error reply, not a hang
                log.exception("queryable handler for %s failed", k)
                query.reply_err(f"{type(exc).__name__}: {exc}".encode())
                return
            t2 = time.perf_counter()
            # A reply that already carries a seq (a scene graph the edge published) keeps it: the querier
            # orders it among the published samples by that seq.
            own_seq = getattr(reply, "seq", 0)
            own_seq = 0 if own_seq is msgspec.UNSET else int(own_seq)
            raw = codec.encode(reply, own_seq or next(seqs), stamp_of(reply) or self.clock())
            t3 = time.perf_counter()
            query.reply(k, raw, attachment=self._attachment, **qos)
            self.add_time(decode_s=t1 - t0, encode_s=t3 - t2, zenoh_s=time.perf_counter() - t3)
            if on_replied is not None:
                try:
                    on_replied(request, reply)
                except Exception:  # noqa: BLE001 - the reply is out; a failing hook must not hide that
                    log.exception("on_replied for %s failed", k)

        return self._keep(self.session.declare_queryable(key, on_query, complete=complete))

    # --- liveliness --------------------------------------------------------------
    def declare_token(self, stream: streams.Presence, robot: RobotLike, *, at: At = ()) -> Any:
        """Hold the liveliness token of ``stream`` until the bus closes (or ``undeclare()``). A stream whose key
        ends with the ``epoch`` parameter gets this bus's epoch there: give the other parameters only."""
        params = (at,) if isinstance(at, str) else tuple(at)
        if stream.params[-1:] == ("epoch",) and len(params) == len(stream.params) - 1:
            params = (*params, str(self.epoch))
        return self._keep(self.session.liveliness().declare_token(self._key(stream, robot, params, concrete=True)))

    def watch_liveliness(self, stream: streams.Presence, robot: RobotLike, callback: Callable[[str, bool], None], *,
                         at: At = (), history: bool = True) -> Any:
        """Call ``callback(key, alive)`` when a token of ``stream`` appears or goes (a parameter left out of
        ``at`` matches any value); ``history``: also for the tokens alive now."""
        return self.watch_liveliness_raw(self._key(stream, robot, at, concrete=False), callback, history=history)

    def watch_liveliness_raw(self, keyexpr: str, callback: Callable[[str, bool], None], *,
                             history: bool = True) -> Any:
        """:meth:`watch_liveliness` on any key expression, for tools such as ``progvlm tap``."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        return self._keep(self.session.liveliness().declare_subscriber(keyexpr, on_sample, history=history))

    def wait_alive(self, stream: streams.Presence, robot: RobotLike, timeout_s: float, *, at: At = ()) -> bool:
        """Block until a token of ``stream`` exists, or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.alive(stream, robot, at=at, timeout_s=min(0.5, max(0.05, deadline - time.monotonic()))):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)

    def alive(self, stream: streams.Presence, robot: RobotLike, *, at: At = (), timeout_s: float = 1.0) -> list[str]:
        """Keys of the tokens of ``stream`` alive now."""
        key = self._key(stream, robot, at, concrete=False)
        return [str(r.ok.key_expr) for r in self.session.liveliness().get(key, timeout=timeout_s) if r.ok is not None]
