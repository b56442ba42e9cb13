"""The spatial network over time: tracks with stable ids, ages and confidences.

A detection joins the track that minimises

    c = (m − μ)ᵀ (Σ_track + Σ_det)⁻¹ (m − μ) + assoc_gamma · [label differs]

over tracks with ``c ≤ assoc_gamma`` and ``‖m − μ‖ ≤ assoc_max_m`` (Hungarian
assignment, ``scipy.optimize.linear_sum_assignment``); ``m`` is the detection's
robust centre. ``reach = max(assoc_max_m, 2 sqrt(λ_max(Σ_track)))``. A label disagreement is a penalty
(half the gate) rather than a veto, so a
labeler that flips between two phrases does not split a track; the track's
category is the majority of its labels.

Unmatched detections open new tracks (ids count up and are never reused).
Unmatched tracks keep their last envelope; confidence decays as
``exp(−Δt/τ)``, faster (``in_view_miss_tau_s``) when the track's centre projects
into the current image and is not hidden behind nearer depth. A track that falls below
``min_confidence`` while in view is dropped; one out of view is kept, however stale. A grasped track rides with the end-effector:
each frame its envelope is moved by ``T_base_ee(t) · T_base_ee(t−1)⁻¹``.

What a detection may change (:meth:`SpatialNetwork.triage`): a **whole** view refits its
track's envelope; a **partial** view (cut by the image border on a track once seen whole,
occluded, or a surveyed target under a held part) only votes on the label, at
``TRUNCATED_VOTE``; an **in-hand** view (inside the held part's gate: the part seen past the
fingers) neither opens a track nor refits the held envelope, which rides with the
end-effector. A label votes by its confidence, at least ``MIN_LABEL_VOTE``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np
import numpy.typing as npt
from progvlm.common.messages import Component
from progvlm.edge.spatial.config import NetworkConfig
from progvlm.edge.spatial.envelopes import Envelope, transform_envelope
from progvlm.edge.spatial.jit import njit
from scipy.optimize import linear_sum_assignment

FloatArray = npt.NDArray[np.float64]
TRUNCATED_VOTE = 0.1
"""Label vote of a partial view (its footprint, so its length and shape, is cut short)."""
MIN_LABEL_VOTE = 0.05
"""Floor of a label's vote weight, so that a track's first label always counts."""


def label_vote(score: float, partial: bool) -> float:
    """A frame's label counts by its confidence: an ambiguous frame (two blue bars in view, one cut
    by the border) cannot outvote the confident views a track already has; a partial view counts less."""
    return (TRUNCATED_VOTE if partial else 1.0) * max(float(score), MIN_LABEL_VOTE)


class ViewUse(Enum):
    """What one detection may change in the network (see the module docstring)."""

    WHOLE = "whole"
    PARTIAL = "partial"
    IN_HAND = "in_hand"


@dataclass
class Track:
    id: int
    category: str
    task_relevant: bool
    envelope: Envelope
    first_seen_ns: int
    last_seen_ns: int
    confidence: float = 1.0
    grasped: bool = False
    seated: bool = False
    hits: int = 1
    color_rgb: tuple[int, int, int] | None = None
    components: list[Component] = field(default_factory=list)
    votes: Counter[str] = field(default_factory=Counter)
    seen_this_frame: bool = False
    complete: bool = False
    """The envelope comes from a view with the whole object inside the image."""
    components_at: FloatArray | None = None
    """Envelope centre when ``components`` were last measured: they hold while the object stays there."""
    surveyed: bool = False
    """``components`` come from a near-zone view taken while the gripper held nothing (whole, unoccluded)."""

    def age_s(self, now_ns: int) -> float:
        return max(0, now_ns - self.last_seen_ns) * 1e-9


@dataclass(frozen=True)
class Candidate:
    """A detection before its envelope is fit: enough to associate it."""

    category: str
    task_relevant: bool
    center: FloatArray
    """Robust centre (median of its registered points), base frame."""
    spread: FloatArray
    """(3, 3) covariance of its registered points."""


class SpatialNetwork:
    """Tracks keyed by stable id."""

    def __init__(self, config: NetworkConfig) -> None:
        self.config = config
        self.tracks: dict[int, Track] = {}
        self._next_id = 0
        self._T_base_ee_prev: FloatArray | None = None
        self._was_grasped = False

    # --- per-frame steps, called in this order by the pipeline ---------------------

    def predict(self, T_base_ee: FloatArray, is_grasped: bool, held: tuple[int, FloatArray] | None = None) -> None:
        """Move grasped tracks with the end-effector; start or end a grasp.

        ``held``: the controller's word on what it grasped (track id) and where the end-effector was
        when the fingers closed. Perception may not have seen the grasp (frames are not folded while
        a goal runs), so the part is moved from that pose, not from the last frame's."""
        if self._T_base_ee_prev is not None:
            T_delta = T_base_ee @ np.linalg.inv(self._T_base_ee_prev)
            for t in self.tracks.values():
                if t.grasped:
                    t.envelope = transform_envelope(t.envelope, T_delta)
        self._T_base_ee_prev = np.array(T_base_ee, dtype=np.float64)
        attach = self.tracks.get(held[0]) if held is not None and is_grasped else None
        if attach is not None and not attach.grasped:
            assert held is not None
            for t in self.tracks.values():
                t.grasped = False
            attach.grasped = True
            attach.envelope = transform_envelope(attach.envelope, T_base_ee @ np.linalg.inv(held[1]))
        elif is_grasped and not self._was_grasped and attach is None:
            tcp = T_base_ee[:3, 3]
            near = [
                (float(np.linalg.norm(t.envelope.mean - tcp)), t)
                for t in self.tracks.values()
                if t.task_relevant and np.linalg.norm(t.envelope.mean - tcp) <= self.config.grasp_radius_m
            ]
            if near:
                min(near, key=lambda x: x[0])[1].grasped = True
        if not is_grasped:
            for t in self.tracks.values():
                t.grasped = False
        self._was_grasped = is_grasped
        for t in self.tracks.values():
            t.seen_this_frame = False

    def associate(self, candidates: Sequence[Candidate]) -> list[int | None]:
        """The track id each candidate belongs to (None: new object)."""
        ids = list(self.tracks)
        out: list[int | None] = [None] * len(candidates)
        if not ids or not candidates:
            return out
        big = 1e9
        mu = np.array([self.tracks[t].envelope.mean for t in ids], dtype=np.float64)  # (T, 3)
        cov = np.array([self.tracks[t].envelope.cov for t in ids], dtype=np.float64)  # (T, 3, 3)
        centers = np.array([c.center for c in candidates], dtype=np.float64)  # (C, 3)
        spread = np.array([c.spread for c in candidates], dtype=np.float64)  # (C, 3, 3)
        cats = [self.tracks[t].category for t in ids]
        mismatch = np.array([[c.category != k for k in cats] for c in candidates], dtype=np.bool_)
        cost = _association_costs(centers, spread, mu, cov, mismatch, float(self.config.assoc_gamma),
                                  float(self.config.assoc_max_m), big)
        rows, cols = linear_sum_assignment(cost)
        for r, c in zip(rows, cols, strict=True):
            if cost[r, c] < big:
                out[r] = ids[c]
        return out

    def held_track(self) -> Track | None:
        """The grasped track, if any."""
        return next((t for t in self.tracks.values() if t.grasped), None)

    def triage(self, owner: int | None, candidate: Candidate, truncated: bool, occluded: bool) -> ViewUse:
        """How a detection associated to ``owner`` (None: no track) folds in; ``truncated``: cut by
        the image border, ``occluded``: cut by something nearer."""
        held = self.held_track()
        if held is not None and owner in (None, held.id) and inside_gate(held.envelope, candidate,
                                                                         self.config.assoc_gamma):
            return ViewUse.IN_HAND
        known = self.tracks.get(owner) if owner is not None else None
        # A partial view would drag a whole-object envelope towards the visible part. While the
        # gripper holds a part, a target under it is seen only around the part (its outline is
        # not always cut where the occluder test looks), so a target surveyed in the near zone
        # keeps that survey.
        if known is not None and ((truncated and known.complete) or (occluded and not known.grasped)
                                  or (held is not None and known.surveyed and not known.grasped)):
            return ViewUse.PARTIAL
        return ViewUse.WHOLE

    def vote_in_hand(self, held: Track, stamp_ns: int) -> Track:
        """Fold an in-hand view (:meth:`triage`): the held track counts as seen and keeps its envelope,
        which rides with the end-effector, and its label."""
        return self.observe(held.id, held.category, held.task_relevant, held.envelope, stamp_ns, weight=0.0)

    def vote_partial(self, track_id: int, category: str, task_relevant: bool, score: float, stamp_ns: int) -> Track:
        """Fold a partial view (:meth:`triage`): the track keeps its envelope; the view votes on its label."""
        known = self.tracks[track_id]
        return self.observe(known.id, category, task_relevant, known.envelope, stamp_ns,
                            weight=label_vote(score, partial=True))

    def new_track(self, category: str, task_relevant: bool, envelope: Envelope, stamp_ns: int, weight: float = 1.0) -> Track:
        track = Track(self._next_id, category, task_relevant, envelope, stamp_ns, stamp_ns)
        track.votes[category] += weight  # type: ignore[assignment]
        track.seen_this_frame = True
        self.tracks[track.id] = track
        self._next_id += 1
        return track

    def observe(
        self, track_id: int, category: str, task_relevant: bool, envelope: Envelope, stamp_ns: int, weight: float = 1.0
    ) -> Track:
        """Fold a detection in; ``weight`` is its label vote (a partial view votes less)."""
        track = self.tracks[track_id]
        track.envelope = envelope
        track.votes[category] += weight  # type: ignore[assignment]
        track.category = track.votes.most_common(1)[0][0]
        if track.category == category:
            track.task_relevant = task_relevant
        track.last_seen_ns = stamp_ns
        track.hits += 1
        track.confidence = 1.0 - 0.5 * (1.0 - track.confidence)
        track.seen_this_frame = True
        return track

    def age(self, stamp_ns: int, dt_s: float, in_view: Callable[[FloatArray], bool]) -> None:
        """Decay unseen tracks and drop the ones below ``min_confidence``."""
        for tid in list(self.tracks):
            t = self.tracks[tid]
            if t.seen_this_frame:
                continue
            looked = in_view(t.envelope.mean) and not t.grasped
            tau = self.config.in_view_miss_tau_s if looked else self.config.confidence_tau_s
            t.confidence *= float(np.exp(-dt_s / tau))
            if looked and t.confidence < self.config.min_confidence:
                # Only a part missing where the camera looks is gone; one out of view keeps its last
                # envelope (a fixture seen at the start is still there minutes later), growing stale.
                del self.tracks[tid]

    def state_of(self, track: Track, now_ns: int) -> str:
        if track.grasped:
            return "grasped"
        if not track.task_relevant:
            return "obstacle"
        if track.seated:
            return "seated"
        if track.age_s(now_ns) > self.config.confidence_tau_s:
            return "unknown"
        return "free"

    def snapshot(self) -> list[Track]:
        return [replace(t) for t in sorted(self.tracks.values(), key=lambda t: t.id)]


def inside_gate(env: Envelope, cand: Candidate, gamma: float) -> bool:
    """The candidate's centre lies within the envelope's association gate."""
    diff = cand.center - env.mean
    S = env.cov + cand.spread + np.eye(3) * 1e-8
    return float(diff @ np.linalg.solve(S, diff)) <= gamma


@njit
def _association_costs(centers: FloatArray, spread: FloatArray, mu: FloatArray, cov: FloatArray,
                       mismatch: npt.NDArray[np.bool_], gamma: float, max_m: float, big: float) -> FloatArray:
    """The (C, T) assignment costs of the module docstring, compiled (a dozen batched numpy calls on a
    few tracks cost more than the arithmetic); ``big`` where the hard gates fail.

    A part seen whole, then cut by the image border, moves its visible centre along itself: the
    hard gate ``reach`` grows with the track's own extent.
    """
    n_c, n_t = len(centers), len(mu)
    cost = np.empty((n_c, n_t))
    reach = np.empty(n_t)
    for t in range(n_t):
        reach[t] = max(max_m, 2.0 * np.sqrt(np.linalg.eigvalsh(cov[t])[-1]))
    for c in range(n_c):
        for t in range(n_t):
            diff = centers[c] - mu[t]
            S = cov[t] + spread[c] + np.eye(3) * 1e-8
            maha = diff @ np.linalg.solve(S, diff)
            value = maha + 0.5 * gamma * mismatch[c, t]
            if np.sqrt(diff @ diff) > reach[t] or value > gamma:
                value = big
            cost[c, t] = value
    return cost
