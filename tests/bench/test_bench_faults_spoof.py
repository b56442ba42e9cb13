"""The spoofing campaign of ``progvlm bench faults`` on the simulator's edge, the cloud's link and a third
client (real MuJoCo, real Zenoh on loopback): nothing spoofed is acted on, a restarted edge refuses nothing."""

from __future__ import annotations

import argparse

import pytest

faults_spoof = pytest.importorskip("progvlm.bench.faults_spoof", reason="needs the bench extra")


def test_the_spoofing_campaign_acts_on_nothing_spoofed_and_follows_the_restarted_edge() -> None:
    p = argparse.ArgumentParser()
    faults_spoof.add_args(p)
    r = faults_spoof.run(p.parse_args(["--spoofs", "3", "--goals", "3"]))
    assert r["spoofed_scene"]["reached_cloud"] and r["spoofed_scene"]["goal_on_it_reason"] == "stale_scene"
    assert r["spoofed_result"]["ignored"] == 3 and r["spoofed_result"]["real_result"] == "succeeded"
    assert r["spoofed_acted_on"] == 0
    restart = r["edge_restart"]
    assert restart["followed_new_epoch"] and restart["accepted"] == 3 and restart["edge_epochs_followed"] == 2
    assert r["refusals_after_restart"] == 0
