"""Which run of the edge the cloud follows: the newest edge epoch whose presence token is alive.

    follower = EdgeFollower()
    follower.on_token(key, alive)          # from the edge presence watch; True when it switched
    if follower.follows("scene", epoch):   # a sample's epoch (Bus.subscribe_tagged); others are counted
        ...

A sample counts only when it comes from the followed epoch: a third client's sample, an untagged one, or one
from an edge run that is not (or no longer) followed is ignored and counted in ``ignored[<stream>]``. A new
token with a newer epoch (an edge restart) switches the follow, and the switch is logged; the token of the
followed run going is logged too (the epoch stays followed until a newer one appears). See
:mod:`progvlm.common.epochs` for how epochs travel and what they do not protect against.
"""

from __future__ import annotations

import logging
from collections import Counter

from progvlm.common import epochs
from progvlm.common.epochs import Epoch

log = logging.getLogger("progvlm.cloud")


class EdgeFollower:
    """The followed edge epoch and what was ignored for not coming from it. Not thread-safe: its owner locks."""

    def __init__(self) -> None:
        self.epoch: Epoch | None = None
        """The edge run followed: None until an edge token is seen."""
        self.alive = False
        """The followed run's token is present."""
        self.ignored: Counter[str] = Counter()
        """Samples per stream name that were not from the followed run."""
        self.switches = 0
        """Runs followed so far."""

    def on_token(self, key: str, alive: bool) -> bool:
        """Take an edge presence event; True when the followed epoch changed."""
        epoch = epochs.from_key(key)
        if epoch is None:
            log.warning("ignoring edge presence token %s: its key names no epoch", key)
            return False
        if alive and epoch.newer_than(self.epoch):
            if self.epoch is None:
                log.info("following edge epoch %s", epoch)
            else:
                log.warning("a new edge epoch appeared: following %s (was %s)", epoch, self.epoch)
            self.epoch, self.alive = epoch, True
            self.switches += 1
            return True
        if epoch == self.epoch and alive != self.alive:
            self.alive = alive
            if alive:
                log.info("edge epoch %s is back", epoch)
            else:
                log.warning("edge epoch %s is gone (its presence token went)", epoch)
        return False

    def follows(self, stream: str, epoch: Epoch | None) -> bool:
        """True if a sample of ``stream`` tagged ``epoch`` is from the followed run; else count it ignored."""
        if epochs.same(epoch, self.epoch):
            return True
        self.ignored[stream] += 1
        return False
