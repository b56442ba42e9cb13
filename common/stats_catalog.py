"""What each counter and gauge on ``progvlm/<robot>/stats/<process>`` means (rendered in docs/wire.md).

Counters are totals since the process started; gauges are the latest value. A name with ``<...>`` stands for
a family (``decode_errors.<error>``: one counter per :class:`~progvlm.common.errors.DecodeError` class).
Tests hold the names the edge and the cloud really publish to this catalogue.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping

COUNTERS: Mapping[str, Mapping[str, str]] = {
    "edge": {
        "scenes": "scene graphs published",
        "stale_frames": "camera reads that found no frame younger than --max-frame-age-ms",
        "device_errors": "camera or robot errors the edge loop survived",
        "scene_camera_frames": "frames of the fixed scene camera folded in before a wrist frame (0 without one)",
        "scene_camera_stale": "folds that found no scene-camera frame younger than --max-frame-age-ms",
        "frames": "camera frames perception folded into the scene graph",
        "bad_frames": "frames perception rejected (the scene graph keeps its last state)",
        "bad_frame.<error>": "the same, by the BadFrameError class that rejected them",
        "segments_without_points": "segmented objects dropped for having fewer than 4 registered points",
        "in_hand_views": "views of the held part, seen past the fingers, that left its envelope alone",
        "truncated_views": "partial views (cut by the image edge or occluded) that kept a whole-object envelope",
        "decode_errors.<error>": "received payloads dropped, by DecodeError class",
    },
    "cloud": {
        "iterations": "planning iterations (one scene read, one decision)",
        "plan_attempts": "VLM answers asked for a plan (re-asks included): TPSR's denominator",
        "plan_valid": "answers that parsed and validated into a plan: TPSR's numerator",
        "goals_sent": "goals queried on action/goal",
        "goals_refused": "goals the edge refused",
        "motions_ok": "results the planner judged a success for their subtask",
        "motions_failed": "results it judged a failure",
        "reconciled": "goals whose result never came, settled from a fresh scene",
        "results_fetched": "results the cloud missed and fetched from the edge's result store (action/results)",
        "goals_not_received": "goals left in flight that the edge never accepted (its store did not know them)",
        "scene_timeouts": "waits for the scene after a result that ran out (--scene-timeout)",
        "prompt_tokens.<mode>": "prompt tokens sent to the VLM, coarse or fine",
        "ignored.<stream>": "samples not from the edge run followed (another client, an old run), by stream; "
        "ignored.stale_goal: goals planned on a scene of an edge run no longer followed, not sent",
        "forged_epoch": "samples dropped because their epoch tag names another session than the one that sent them",
        "edge_epochs": "edge runs followed so far (1, plus one per edge restart seen)",
    },
}

GAUGES: Mapping[str, Mapping[str, str]] = {
    "edge": {
        "t_<stage>_s": "CPU seconds of the last frame in each perception stage (check, segments, support, register, "
        "label, envelopes, components, network, graph)",
    },
    "cloud": {
        "t_planning_s": "wall seconds spent planning (prompts, VLM, parsing), summed",
        "t_transport_s": "wall seconds in the codec and Zenoh calls, summed",
        "final": "1 on the last message, sent as the cloud exits; else 0",
    },
}


def _pattern(name: str) -> re.Pattern[str]:
    return re.compile("^" + re.sub(r"<[a-z]+>", r"[A-Za-z0-9_]+", re.escape(name).replace(r"\<", "<").replace(r"\>", ">"))
                      + "$")


def undocumented(process: str, counters: Iterable[str], gauges: Iterable[str] = ()) -> list[str]:
    """The names among ``counters`` and ``gauges`` that the catalogue of ``process`` does not describe."""
    known_c = [_pattern(n) for n in COUNTERS[process]]
    known_g = [_pattern(n) for n in GAUGES[process]]
    out = [c for c in counters if not any(p.match(c) for p in known_c)]
    return out + [g for g in gauges if not any(p.match(g) for p in known_g)]
