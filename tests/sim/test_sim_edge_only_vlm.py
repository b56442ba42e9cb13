"""The edge-only summary names the VLM the cloud ran with (from the cloud's stats), not the launcher's default."""

from __future__ import annotations

from progvlm.common import codec
from progvlm.common.messages import Stats
from progvlm.sim.launch import _vlm_of, build_parser


def test_edge_only_summary_takes_the_vlm_from_the_cloud_stats() -> None:
    args = build_parser().parse_args(["--task", "connector-docking", "--edge-only", "--connect", "tcp/127.0.0.1:1"])
    assert args.vlm == "offline"  # the launcher's default, which says nothing about a cloud started elsewhere
    ep = {"cloud_stats": {"counters": {}, "labels": {"vlm": "litellm:openai/gpt-4o"}}}
    assert _vlm_of(args, [ep]) == "litellm:openai/gpt-4o"
    assert _vlm_of(args, [{"cloud_stats": {}}]).startswith("unknown")
    full = build_parser().parse_args(["--task", "connector-docking", "--vlm", "litellm:x"])
    assert _vlm_of(full, [ep]) == "litellm:x"  # a full run knows its own cloud


def test_stats_labels_cross_the_wire() -> None:
    msg = Stats(process="cloud", counters={"goals_sent": 3}, labels={"vlm": "litellm:openai/gpt-4o"})
    assert codec.decode_as(codec.encode(msg), Stats).labels == {"vlm": "litellm:openai/gpt-4o"}
    assert codec.decode_view(codec.encode(msg), Stats).labels == {"vlm": "litellm:openai/gpt-4o"}
