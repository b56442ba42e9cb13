"""Association: the compiled cost matrix is the documented formula; tracks take their own detections."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.edge.spatial.config import NetworkConfig
from progvlm.edge.spatial.envelopes import Envelope
from progvlm.edge.spatial.network import Candidate, SpatialNetwork, _association_costs
from progvlm.edge.spatial.partition import Zone


def _spd(rng: np.random.Generator, scale: float) -> np.ndarray:
    A = rng.normal(size=(3, 3)) * scale
    return A @ A.T + np.eye(3) * scale**2 * 0.1


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 6), st.integers(1, 6))
def test_association_costs_are_the_gated_mahalanobis_formula(seed: int, n_c: int, n_t: int) -> None:
    rng = np.random.default_rng(seed)
    centers, mu = rng.normal(size=(n_c, 3)) * 0.05, rng.normal(size=(n_t, 3)) * 0.05
    spread = np.array([_spd(rng, 0.01) for _ in range(n_c)])
    cov = np.array([_spd(rng, 0.02) for _ in range(n_t)])
    mismatch = rng.random((n_c, n_t)) < 0.3
    gamma, max_m, big = 25.0, 0.04, 1e9
    got = _association_costs(centers, spread, mu, cov, mismatch, gamma, max_m, big)
    for c in range(n_c):
        for t in range(n_t):
            diff = centers[c] - mu[t]
            maha = diff @ np.linalg.inv(cov[t] + spread[c] + np.eye(3) * 1e-8) @ diff
            value = maha + 0.5 * gamma * mismatch[c, t]
            reach = max(max_m, 2.0 * np.sqrt(np.linalg.eigvalsh(cov[t])[-1]))
            if np.linalg.norm(diff) > reach or value > gamma:
                assert got[c, t] == big
            else:
                assert abs(got[c, t] - value) <= 1e-9 * max(1.0, value)


def test_each_detection_joins_its_own_track_and_a_far_one_opens_a_new_one() -> None:
    net = SpatialNetwork(NetworkConfig())
    cov = np.eye(3) * 0.01**2
    for k, (x, cat) in enumerate([(0.40, "plug"), (0.50, "receptacle")]):
        net.new_track(cat, True, Envelope(np.array([x, 0.0, 0.02]), cov, Zone.MID), stamp_ns=k + 1)
    ids = sorted(net.tracks)
    cands = [Candidate("receptacle", True, np.array([0.503, 0.002, 0.02]), cov * 0.5),
             Candidate("plug", True, np.array([0.398, -0.001, 0.02]), cov * 0.5),
             Candidate("plug", True, np.array([0.70, 0.2, 0.02]), cov * 0.5)]
    assert net.associate(cands) == [ids[1], ids[0], None]


def test_triage_in_hand_partial_and_whole_views_and_what_a_vote_changes() -> None:
    from progvlm.edge.spatial.network import MIN_LABEL_VOTE, TRUNCATED_VOTE, ViewUse, label_vote

    net = SpatialNetwork(NetworkConfig())
    cov = np.eye(3) * 1e-4
    bar = net.new_track("red bar", True, Envelope(np.array([0.4, 0.0, 0.02]), cov, Zone.MID), 0)
    slot = net.new_track("left slot", True, Envelope(np.array([0.5, 0.1, 0.01]), cov, Zone.MID), 0)
    at = lambda p: Candidate("red bar", True, np.asarray(p, dtype=float), cov)  # noqa: E731
    # Nothing held: a whole view refits; a truncated one only once the track was seen whole.
    assert net.triage(bar.id, at(bar.envelope.mean), truncated=True, occluded=False) is ViewUse.WHOLE
    bar.complete = True
    assert net.triage(bar.id, at(bar.envelope.mean), truncated=True, occluded=False) is ViewUse.PARTIAL
    assert net.triage(slot.id, at(slot.envelope.mean), truncated=False, occluded=True) is ViewUse.PARTIAL
    assert net.triage(None, at([0.2, -0.2, 0.0]), truncated=False, occluded=False) is ViewUse.WHOLE
    # Held: a view inside its gate is the part past the fingers; a surveyed target under it is partial.
    bar.grasped, slot.surveyed = True, True
    assert net.held_track() is bar
    assert net.triage(None, at(bar.envelope.mean + 0.001), truncated=False, occluded=False) is ViewUse.IN_HAND
    assert net.triage(slot.id, at(slot.envelope.mean), truncated=False, occluded=False) is ViewUse.PARTIAL
    env_before, votes_before = bar.envelope, dict(bar.votes)
    net.vote_in_hand(bar, 5)
    assert bar.envelope is env_before and dict(bar.votes) == votes_before and bar.last_seen_ns == 5
    net.vote_partial(slot.id, "right slot", True, 0.8, 6)
    assert slot.votes["right slot"] == TRUNCATED_VOTE * 0.8 and slot.category == "left slot"
    assert label_vote(0.0, partial=False) == MIN_LABEL_VOTE
