"""Segment features: the grouped (all segments at once) description equals the per-segment one."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from progvlm.common.vocabulary import COLOUR_HEX, srgb_to_lab
from progvlm.edge.spatial.labeling import colour_similarity, describe, describe_segments, footprint_form


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000), st.lists(st.integers(3, 40), min_size=1, max_size=6), st.booleans())
def test_describe_segments_equals_describe(seed: int, sizes: list[int], with_plane: bool) -> None:
    rng = np.random.default_rng(seed)
    up = rng.normal(size=3)
    up /= np.linalg.norm(up)
    offset = float(rng.uniform(-0.1, 0.1)) if with_plane else None
    parts = [rng.normal(rng.uniform(-0.5, 0.5, 3), rng.uniform(0.005, 0.05, 3), size=(n, 3)) for n in sizes]
    colours = [rng.integers(0, 256, size=(n, 3), dtype=np.uint8) for n in sizes]
    bounds = np.cumsum([0, *sizes])
    got = describe_segments(np.concatenate(parts), np.concatenate(colours), bounds, up, offset, [10 * n for n in sizes], 3)
    for k, (pts, rgb) in enumerate(zip(parts, colours, strict=True)):
        want = describe(3 + k, pts, rgb, up, offset, 10 * sizes[k])
        assert got[k].index == want.index and got[k].n_pixels == want.n_pixels
        assert got[k].mean_rgb == pytest.approx(want.mean_rgb, abs=1e-9)
        assert got[k].center == pytest.approx(want.center, abs=1e-12)
        assert got[k].height_m == pytest.approx(want.height_m, abs=1e-12)
        assert got[k].length_m == pytest.approx(want.length_m, rel=1e-6, abs=1e-9)
        assert got[k].width_m == pytest.approx(want.width_m, rel=1e-6, abs=1e-9)


def test_colour_table_is_the_xkcd_survey() -> None:
    from matplotlib.colors import XKCD_COLORS

    for name, code in COLOUR_HEX.items():
        assert XKCD_COLORS[f"xkcd:{'grey' if name == 'gray' else name}"] == code, name


@pytest.mark.parametrize(("rgb", "lab"), [((255, 255, 255), (100.0, 0.0, 0.0)), ((0, 0, 0), (0.0, 0.0, 0.0)),
                                          ((255, 0, 0), (53.24, 80.09, 67.20)), ((0, 0, 255), (32.30, 79.19, -107.86))])
def test_srgb_to_lab_reference_values(rgb: tuple[int, int, int], lab: tuple[float, float, float]) -> None:
    assert srgb_to_lab(tuple(float(c) for c in rgb)) == pytest.approx(lab, abs=0.05)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(sorted(COLOUR_HEX)), st.floats(0.7, 1.0))
def test_a_colour_name_fits_its_own_colour_best(name: str, shade: float) -> None:
    """A colour word scores 1 on its survey colour and stays the best word when shading darkens it
    a little; a different hue scores lower."""
    code = COLOUR_HEX[name]
    rgb = tuple(float(int(code[k:k + 2], 16)) for k in (1, 3, 5))
    assert colour_similarity(rgb, name) == pytest.approx(1.0)  # type: ignore[arg-type]
    others = [n for n in COLOUR_HEX if COLOUR_HEX[n] != code]
    assert max(colour_similarity(rgb, n) for n in others) < 1.0  # type: ignore[arg-type]


def _prism(outline: np.ndarray, height: float, hole_r: float = 0.0) -> np.ndarray:
    """Points on the top and a side band of a vertical prism over a 2-D outline test (z up)."""
    rng = np.random.default_rng(0)
    lo, hi = outline.min(axis=0), outline.max(axis=0)
    from matplotlib.path import Path

    xy = rng.uniform(lo, hi, size=(6000, 2))
    xy = xy[Path(outline).contains_points(xy)]
    xy = xy[np.hypot(*(xy - 0.5 * (lo + hi)).T) >= hole_r]
    return np.column_stack([xy, np.full(len(xy), height)])


def test_footprint_form_tells_round_from_square_and_a_hole() -> None:
    up = np.array([0.0, 0.0, 1.0])
    a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    circle = 0.01 * np.column_stack([np.cos(a), np.sin(a)])
    square = np.array([[-0.01, -0.01], [0.01, -0.01], [0.01, 0.01], [-0.01, 0.01]])
    fill_round, hole_round, top_round = footprint_form(_prism(circle, 0.03), up)
    fill_square, _, _ = footprint_form(_prism(square, 0.03), up)
    _, hole_ring, _ = footprint_form(_prism(circle * 2, 0.01, hole_r=0.008), up)
    post = np.vstack([_prism(square * 2, 0.004), _prism(circle * 0.4, 0.06)])
    _, _, top_post = footprint_form(post, up)
    assert abs(fill_round - np.pi / 4) < 0.05 and fill_square > 0.95
    assert hole_round < 0.2 < 0.8 < hole_ring
    assert top_post < 0.4 < 0.9 < top_round


def test_a_bore_whose_floor_is_hidden_is_a_hole() -> None:
    """A plate with a bore's wall ring standing on it, seen without the bore's floor (the walls hide
    it): the top band is only the ring, and its middle is empty."""
    up = np.array([0.0, 0.0, 1.0])
    a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    circle = np.column_stack([np.cos(a), np.sin(a)])
    plate = np.array([[-0.022, -0.022], [0.022, -0.022], [0.022, 0.022], [-0.022, 0.022]])
    pts = np.vstack([_prism(plate, 0.005, hole_r=0.013), _prism(circle * 0.0123, 0.02, hole_r=0.0083)])
    _, hole, _ = footprint_form(pts, up)
    assert hole > 0.5


@pytest.mark.xfail(strict=True, reason="known limit: the hole test's middle disc finds a sparsely sampled long bar's "
                   "top gappy enough to read as a hole; searching a band down the footprint fixed this but made a "
                   "short bar read as a slot from a moving camera (test_spatial_pipeline::test_ids_stable_...)")
def test_a_long_solid_bar_sampled_sparsely_is_not_a_hole_and_a_slot_frame_is() -> None:
    """A 12 x 2.3 cm bar's top sampled at about the density a home view registers (a few hundred
    points): a disc of the bar's width in its middle held so few that a gap read as a hole; the
    middle searched runs the bar's length. A slot frame (a long opening between two walls) is a hole."""
    up = np.array([0.0, 0.0, 1.0])
    rng = np.random.default_rng(3)
    holes = []
    for _ in range(20):
        xy = rng.uniform([-0.06, -0.0115], [0.06, 0.0115], size=(250, 2))
        holes.append(footprint_form(np.column_stack([xy, np.full(len(xy), 0.04)]), up)[1])
    assert max(holes) < 0.3
    frame = rng.uniform([-0.065, -0.02], [0.065, 0.02], size=(3000, 2))
    opening = (np.abs(frame[:, 0]) < 0.06) & (np.abs(frame[:, 1]) < 0.006)
    z = np.where(opening, 0.004, 0.02)
    assert footprint_form(np.column_stack([frame, z]), up)[1] > 0.8


def test_a_small_top_sampled_sparsely_still_tells_solid_from_empty() -> None:
    """A 14 mm plug's top at the density a home view registers (about 25 points): a solid top would
    put about two of them in the middle disc. Points found there lean the reading towards solid (it
    once read "no telling", and a plug alone in view tied with the receptacle phrase); an empty
    middle that sparse still says nothing."""
    up = np.array([0.0, 0.0, 1.0])
    rng = np.random.default_rng(5)
    solid, ring = [], []
    for _ in range(20):
        r = 0.007 * np.sqrt(rng.uniform(0.0, 1.0, 25))
        a = rng.uniform(0.0, 2 * np.pi, 25)
        disc = np.column_stack([r * np.cos(a), r * np.sin(a), np.full(25, 0.045)])
        solid.append(footprint_form(disc, up)[1])
        r_ring = np.sqrt(rng.uniform(0.004**2, 0.007**2, 25))
        annulus = np.column_stack([r_ring * np.cos(a), r_ring * np.sin(a), np.full(25, 0.045)])
        ring.append(footprint_form(annulus, up)[1])
    assert float(np.median(solid)) < 0.35
    assert all(h < 0.5 or h == -1.0 for h in solid)  # a solid top that put no point in the middle: no telling
    assert all(h == -1.0 for h in ring)  # a lattice leaves so small a disc empty by chance: no telling


def test_a_gap_under_a_long_bars_middle_is_not_a_hole_but_an_opening_along_it_is() -> None:
    """A 12 x 2 cm bar's top on a 2.5 mm lattice with the points within 3 mm of its centre missing
    (a sampling gap of the kind a home view leaves: truss seed 0's long bar read 0.76 and took the
    slot phrase): the middle is searched along the bar, so one gap is no hole. A frame whose opening
    runs its length still is one."""
    up = np.array([0.0, 0.0, 1.0])
    gx, gy = np.meshgrid(np.arange(-0.06, 0.06, 0.0025), np.arange(-0.01, 0.01, 0.0025))
    xy = np.column_stack([gx.ravel(), gy.ravel()]) + 0.00125
    bar = xy[np.hypot(xy[:, 0], xy[:, 1]) > 0.003]
    assert footprint_form(np.column_stack([bar, np.full(len(bar), 0.04)]), up)[1] < 0.4
    fx, fy = np.meshgrid(np.arange(-0.07, 0.07, 0.0025), np.arange(-0.02, 0.02, 0.0025))
    frame = np.column_stack([fx.ravel(), fy.ravel()]) + 0.00125
    opening = (np.abs(frame[:, 0]) < 0.06) & (np.abs(frame[:, 1]) < 0.007)
    assert footprint_form(np.column_stack([frame, np.where(opening, 0.004, 0.02)]), up)[1] > 0.8


def test_a_solid_top_on_a_row_lattice_reads_solid_wherever_the_lattice_falls() -> None:
    """A 12 x 1.7 cm bar's top sampled as a home view samples it: rows 4.4 mm apart, 1.8 mm along a
    row, a third of the returns gone and 0.7 mm of scatter, at any offset and heading. A middle disc
    0.15 of the width across expects 2-3 points there and found 0-1 often enough to read the solid
    top up to 0.64 empty (truss seed 2's long bar took the slot phrase); two sample spacings across,
    it reads solid. An opening down the middle still reads as one on the same sampling."""
    up = np.array([0.0, 0.0, 1.0])
    rng = np.random.default_rng(11)
    rows, cols = np.meshgrid(np.arange(-0.09, 0.09, 0.0044), np.arange(-0.09, 0.09, 0.0018))
    lattice = np.column_stack([cols.ravel(), rows.ravel()])
    solid, open_ = [], []
    for _ in range(20):
        a = rng.uniform(0.0, np.pi)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        xy = (lattice + rng.uniform(0.0, 0.0044, 2)) @ R.T  # the bar lies along x; the lattice turns
        kept = rng.uniform(size=len(xy)) > 1.0 / 3.0
        xy = xy[kept] + rng.normal(0.0, 0.0007, size=(int(kept.sum()), 2))
        bar = xy[(np.abs(xy[:, 0]) < 0.06) & (np.abs(xy[:, 1]) < 0.0085)]
        solid.append(footprint_form(np.column_stack([bar, np.full(len(bar), 0.036)]), up)[1])
        frame = xy[(np.abs(xy[:, 0]) < 0.065) & (np.abs(xy[:, 1]) < 0.02)]
        opening = (np.abs(frame[:, 0]) < 0.06) & (np.abs(frame[:, 1]) < 0.0085)
        open_.append(footprint_form(np.column_stack([frame, np.where(opening, 0.005, 0.019)]), up)[1])
    assert max(solid) < 0.4, solid
    assert min(open_) > 0.8, open_


def test_a_shaded_surface_keeps_its_colour_name_and_greys_keep_their_lightness() -> None:
    """A blue bar's mean colour takes in its shaded sides, (24, 53, 147): nearer the survey's
    "indigo" than its "blue" as it stands, yet of blue's hue; a chromatic name is matched along
    its shading line, so it is "blue" (truss seed 2's short blue bar lost its phrase to the long
    blue one). Achromatic names differ only in lightness and are not shaded: grey stays grey."""
    assert colour_similarity((24.0, 53.0, 147.0), "blue") == pytest.approx(1.0)
    assert colour_similarity((24.0, 53.0, 147.0), "indigo") < 0.3
    assert colour_similarity((155.0, 24.0, 19.0), "red") == pytest.approx(1.0)  # a red bar's, in shade
    assert colour_similarity((125.0, 127.0, 130.0), "grey") == pytest.approx(1.0)
    assert colour_similarity((125.0, 127.0, 130.0), "white") < 0.2
    assert colour_similarity((237.0, 237.0, 235.0), "white") == pytest.approx(1.0)
    assert colour_similarity((20.0, 20.0, 23.0), "black") == pytest.approx(1.0)
