"""Process epochs: which run of which process a sample comes from.

An :class:`Epoch` is a Zenoh session's id (``zid``, 128 random bits, new at every open) and the wall-clock
nanoseconds at which it opened. Every :class:`~progvlm.common.bus.Bus` has one (``bus.epoch``) and tags
everything it sends with it:

* every put and every query reply carries ``str(epoch)`` as its Zenoh attachment (queries too);
* the liveliness tokens of edge and cloud carry it as their last key chunk
  (``progvlm/<robot>/alive/edge/<epoch>``, ``progvlm/cloud/alive/<id>/<epoch>``), so a watcher knows which
  run appeared or went, and the mTLS ACL decides who may declare which token;
* a reader checks a sample's tag against where Zenoh says the sample came from: a put's HLC timestamp id
  (timestamping is on in every session) and a reply's replier id must be the tag's ``zid``
  (:func:`of_sample`, :func:`of_reply`). A tag that names another session is dropped as forged.

    edge = epochs.from_key(key)                  # from a token key; None if it has no epoch
    if edge is not None and edge.newer_than(followed): followed = edge
    bus.subscribe_tagged(streams.SCENE, robot, lambda key, scene, epoch: ...)   # epoch: Epoch | None
    bus.query(streams.GOAL, robot, goal, 2.0, source=followed)                  # only its reply counts

What it does not protect against: a client that copies both tags (a Rust client can set a put's timestamp
to another session's id), or declares a token with a newer epoch. Telling clients apart is the job of
mTLS and the router's access control (deploy/tls/): only the edge's certificate may publish what the edge
publishes and declare the edge's token. Epochs make the processes follow one run of their peer and ignore
the samples of any other, so a stray or restarted process cannot be mistaken for the current one.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

_TEXT = re.compile(r"^([0-9a-f]{1,32})-([0-9]{1,19})$")


@dataclass(frozen=True)
class Epoch:
    """One run of one process: its session id (lowercase hex) and the wall-clock ns at which it opened."""

    zid: str
    start_ns: int

    def __post_init__(self) -> None:
        if not _TEXT.match(f"{self.zid}-{self.start_ns}"):
            raise ValueError(f"an epoch is a hex session id and a non-negative start stamp, got "
                             f"{self.zid!r}, {self.start_ns!r}")

    def __str__(self) -> str:
        """``<zid>-<start_ns>``: a key chunk, and the attachment every sample carries."""
        return f"{self.zid}-{self.start_ns}"

    @property
    def wire(self) -> bytes:
        return str(self).encode("ascii")

    @classmethod
    def parse(cls, text: str | bytes) -> Epoch | None:
        """The epoch ``text`` spells, or None if it spells none."""
        if isinstance(text, bytes):
            try:
                text = text.decode("ascii")
            except UnicodeDecodeError:
                return None
        m = _TEXT.match(text)
        return cls(m.group(1), int(m.group(2))) if m else None

    def newer_than(self, other: Epoch | None) -> bool:
        """Started later than ``other`` (any epoch is newer than None); same start: ordered by id, so two
        processes comparing the same pair agree."""
        return other is None or (self.start_ns, self.zid) > (other.start_ns, other.zid)


def same(a: Epoch | None, b: Epoch | None) -> bool:
    """Both known and equal: a sample of no epoch is from no run anyone follows."""
    return a is not None and a == b


def from_key(key: str) -> Epoch | None:
    """The epoch a liveliness token's key ends with, or None."""
    return Epoch.parse(key.rsplit("/", 1)[-1])


def _attached(attachment: Any) -> Epoch | None:
    return None if attachment is None else Epoch.parse(attachment.to_bytes())


def of_sample(sample: Any) -> tuple[Epoch | None, bool]:
    """A put sample's epoch and whether its tag is forged: ``(epoch, False)`` when its attachment names an
    epoch whose session id is the id of the sample's HLC timestamp, ``(None, True)`` when they differ,
    ``(None, False)`` for an untagged sample."""
    epoch = _attached(sample.attachment)
    if epoch is None:
        return None, False
    ts = sample.timestamp
    if ts is None or str(ts.get_id()) != epoch.zid:
        return None, True
    return epoch, False


def of_reply(reply: Any) -> tuple[Epoch | None, bool]:
    """:func:`of_sample` for a query reply: its tag is checked against the replier's session id."""
    epoch = _attached(reply.ok.attachment) if reply.ok is not None else None
    if epoch is None:
        return None, False
    replier = reply.replier_id
    if replier is None or str(replier.zid) != epoch.zid:
        return None, True
    return epoch, False
