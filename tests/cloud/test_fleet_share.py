"""The fair share of robots a fleet worker may claim (:class:`~progvlm.cloud.fleet_share.FleetShare`)."""

from __future__ import annotations

from progvlm.cloud.fleet_share import FleetShare


def _seen(share: FleetShare, robots: int, workers: int) -> None:
    for k in range(robots):
        share.edge(f"fr3-{k}", "e1", True)
    for k in range(workers):
        share.worker(f"w-{k}", "c1", True)


def test_a_worker_claims_at_most_its_share_and_a_refused_slot_is_free_again() -> None:
    share = FleetShare()
    _seen(share, robots=5, workers=2)
    assert share.cap() == 3
    assert [share.reserve(f"fr3-{k}") for k in range(5)] == [True, True, True, False, False]
    assert share.reserve("fr3-0"), "a robot already held keeps its slot"
    share.release("fr3-1")
    assert share.reserve("fr3-4") and share.held() == 3


def test_a_sibling_s_death_raises_the_share_so_its_robots_can_be_taken_over() -> None:
    share = FleetShare()
    _seen(share, robots=4, workers=2)
    assert [share.reserve(f"fr3-{k}") for k in range(4)] == [True, True, False, False]
    share.worker("w-1", "c1", False)
    assert share.cap() == 4 and share.reserve("fr3-2") and share.reserve("fr3-3")


def test_until_the_expected_siblings_are_seen_the_share_assumes_them() -> None:
    share = FleetShare(expected_workers=2, grace_s=60.0)
    _seen(share, robots=4, workers=1)
    assert share.cap() == 2, "the first worker up must leave its sibling's share"
    share.worker("w-1", "c1", True)
    share.worker("w-1", "c1", False)
    assert share.cap() == 4, "once both were seen, a sibling that goes frees its share"


def test_a_sibling_that_never_comes_does_not_strand_its_share() -> None:
    share = FleetShare(expected_workers=2, grace_s=0.0)
    _seen(share, robots=4, workers=1)
    assert share.cap() == 4


def test_an_edge_counts_once_across_its_runs_and_goes_with_its_last_token() -> None:
    share = FleetShare()
    _seen(share, robots=1, workers=1)
    share.edge("fr3-0", "e2", True)
    assert share.cap() == 1
    share.edge("fr3-0", "e1", False)
    share.edge("fr3-0", "e2", False)
    assert share.cap() == 0 and not share.reserve("fr3-0")
