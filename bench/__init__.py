"""progvlm.bench: the benchmarks and measurement verbs, outside the runtime packages.

    progvlm bench --help                 # every benchmark, one line each
    progvlm bench spatial --json         # one of them; with --json the last line is one JSON object

Each module measures one thing: ``transport`` (round trips against raw Zenoh, with
``decode_floor`` as the least a pydantic decoder can cost), ``control`` (IK, Ruckig and the
fine controller's per-cycle compute, on the ``bore_plate`` contact model), ``spatial`` (the
perception's per-stage cost against an Open3D reference, on ``spatial_frames``), ``sim``
(simulator speed), ``tasks`` (the paper's tables over episodes), ``near_zone`` and ``mid_zone``
(perception accuracy over seeds, scored against the simulator's geometry).

This package imports the packages it measures; none of them imports it
(``tests/bench/test_bench_imports.py`` holds that).
"""


def parse_seeds(text: str) -> list[int]:
    """``"0-9"`` (inclusive) or ``"3,5,8"``: the seeds a measurement verb runs."""
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi) + 1)) if hi else [int(s) for s in text.split(",")]
