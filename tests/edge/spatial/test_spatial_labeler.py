"""The offline attribute labeler on hand-made segment features: comparatives ("short", "left") in
one frame, a segment cut by the image border, segments that fit no phrase, and nouns, shapes and
colours it has never been told about."""

from __future__ import annotations

from progvlm.edge.spatial.labeling import DISTRACTOR, AttributeLabeler, SegmentFeatures

TRUSS = "Insert the long red truss bar into the left slot and the short blue truss bar into the right slot."
BLUE, RED, GREY = (25.0, 60.0, 170.0), (160.0, 26.0, 22.0), (138.0, 140.0, 143.0)


def _bar(k: int, rgb: tuple[float, float, float], length: float, y: float, truncated: bool = False) -> SegmentFeatures:
    return SegmentFeatures(k, rgb, length, 0.018, 0.038, (0.5, y, 0.026), 2000, truncated, fill=0.97, hole=0.0)


def _slot(k: int, y: float, truncated: bool = False) -> SegmentFeatures:
    return SegmentFeatures(k, GREY, 0.13, 0.040, 0.021, (0.62, y, 0.011), 5000, truncated, fill=0.95, hole=0.8)


def _names(feats: list[SegmentFeatures]) -> list[str]:
    return [lab.category for lab in AttributeLabeler().label(feats, TRUSS)]


def test_a_longer_bar_cut_by_the_border_does_not_take_short_from_the_whole_short_one() -> None:
    # Truss seed 100's slot survey: the short blue bar (8.1 cm, whole) and a 12 cm blue distractor
    # whose visible part, cut by the border, is 8.9 cm. Judged on lengths alone the cut one looked
    # as short, and the whole one lost its label for the rest of the pick.
    feats = [_bar(0, BLUE, 0.081, 0.06), _slot(1, 0.20), _bar(2, BLUE, 0.089, 0.227, truncated=True)]
    assert _names(feats) == ["short blue truss bar", "left slot", DISTRACTOR]
    # The same two bars both whole and the longer one really longer: the comparison still works.
    feats = [_bar(0, BLUE, 0.081, 0.06), _bar(2, BLUE, 0.12, 0.227)]
    assert _names(feats) == ["short blue truss bar", DISTRACTOR]


def test_a_lone_slot_is_named_by_its_own_side_of_the_robot() -> None:
    assert _names([_slot(0, -0.25)]) == ["right slot"]  # base -y is the robot's right
    assert _names([_slot(0, 0.20)]) == ["left slot"]
    assert _names([_slot(0, 0.20), _slot(1, -0.25)]) == ["left slot", "right slot"]


def test_a_segment_fitting_no_phrase_is_not_forced_onto_a_leftover_one() -> None:
    # Four phrases, four segments, one a lone red fragment: the blue bar keeps "short blue truss
    # bar" rather than being pushed onto "right slot" by a one-to-one assignment.
    feats = [_bar(0, BLUE, 0.081, 0.06), _slot(1, 0.20), _bar(2, BLUE, 0.12, 0.227), _bar(3, RED, 0.13, -0.1)]
    names = _names(feats)
    assert names[0] == "short blue truss bar" and names[3] == "long red truss bar"
    assert names.count("right slot") == 0


def test_confidence_of_a_distractor_label() -> None:
    labels = AttributeLabeler().label([_bar(0, (40.0, 140.0, 50.0), 0.12, 0.0),
                                       _bar(1, (40.0, 140.0, 50.0), 0.12, 0.1, truncated=True)], TRUSS)
    assert [lab.category for lab in labels] == [DISTRACTOR, DISTRACTOR]
    assert labels[0].score > 0.9  # a green bar fits no phrase: a confident distractor
    assert labels[1].score == 0.0  # cut by the border: no evidence either way


def _part(k: int, rgb: tuple[float, float, float], length: float, width: float, height: float, y: float,
          fill: float, hole: float) -> SegmentFeatures:
    return SegmentFeatures(k, rgb, length, width, height, (0.5, y, height / 2), 3000, fill=fill, hole=hole)


BROWN, ORANGE, WHITE = (110.0, 62.0, 25.0), (235.0, 120.0, 20.0), (230.0, 230.0, 228.0)


def test_colour_and_shape_confusers() -> None:
    """Same shape in another colour and same colour in another shape: only the named one fits."""
    feats = [_part(0, ORANGE, 0.02, 0.02, 0.04, 0.1, 0.79, 0.0),   # orange round peg: the colour confuser
             _part(1, BROWN, 0.02, 0.02, 0.04, -0.1, 0.99, 0.0),   # brown square peg: the shape confuser
             _part(2, BROWN, 0.02, 0.02, 0.04, 0.0, 0.79, 0.0),    # brown round peg: the one
             _part(3, WHITE, 0.06, 0.06, 0.03, 0.2, 0.98, 0.7)]    # white block with a hole
    got = [lab.category for lab in AttributeLabeler().label(feats, "Fit the brown cylindrical plug into the round "
                                                                    "hole in the white block.")]
    assert got == [DISTRACTOR, DISTRACTOR, "brown cylindrical plug", "round hole in the white block"]


def test_an_unknown_noun_goes_to_the_best_fitting_segment() -> None:
    """"Gizmo" and "widget" are in no vocabulary: their colour words and roles still place them."""
    feats = [_part(0, ORANGE, 0.03, 0.02, 0.02, 0.1, 0.95, 0.0), _part(1, WHITE, 0.07, 0.07, 0.03, -0.1, 0.97, 0.6),
             _part(2, BROWN, 0.03, 0.02, 0.02, 0.0, 0.95, 0.0)]
    got = [lab.category for lab in AttributeLabeler().label(feats, "Put the orange gizmo into the white widget.")]
    assert got == ["orange gizmo", "white widget", DISTRACTOR]


def test_an_empty_middle_cut_by_the_border_is_no_hole() -> None:
    """Docking seed 0 over the receptacle with the plug held: the plug, seen between the fingers
    and cut by the border, has an empty middle; the whole bored block beneath is the receptacle."""
    held = SegmentFeatures(0, (79.0, 79.0, 82.0), 0.0153, 0.006, 0.21, (0.54, -0.11, 0.195), 11168, True,
                           fill=0.74, hole=1.0, top_width=0.9)
    block = SegmentFeatures(1, (63.0, 69.0, 90.0), 0.059, 0.058, 0.021, (0.55, -0.11, 0.008), 5216,
                            fill=0.98, hole=0.74, top_width=0.41)
    got = [lab.category for lab in AttributeLabeler().label(
        [held, block], "Dock the aviation connector plug into the receptacle, aligning its key with the keyway.")]
    assert got[1] == "receptacle" and got[0] != "receptacle"


def test_a_ring_goes_onto_the_tall_post_not_into_a_hole() -> None:
    feats = [_part(0, WHITE, 0.03, 0.03, 0.008, 0.1, 0.80, 0.9),  # white ring (hole in the middle)
             _part(1, WHITE, 0.03, 0.03, 0.008, -0.1, 0.80, 0.0),  # white disc
             _part(2, BROWN, 0.012, 0.012, 0.09, 0.0, 0.79, 0.0)]  # brown post
    got = [lab.category for lab in AttributeLabeler().label(feats, "Slide the white round nut onto the brown post.")]
    assert got == ["white round nut", DISTRACTOR, "brown post"]


def test_short_goes_to_the_shorter_of_two_whole_bars_of_its_colour() -> None:
    """Truss seed 0: a whole 12 cm blue distractor and the whole 8 cm short blue bar."""
    feats = [_bar(0, BLUE, 0.121, -0.2), _bar(1, BLUE, 0.082, 0.09)]
    assert [lab.category for lab in AttributeLabeler().label(feats, TRUSS)] == [DISTRACTOR, "short blue truss bar"]


def test_long_goes_to_the_longest_red_bar_with_a_short_one_and_a_stub_in_view() -> None:
    # Truss seed 1's home view as measured: the long red bar (12.7 cm seen), the short red distractor
    # bar (8.2 cm) and a red cylinder (3.2 cm, barely plausible as a bar), among blue and green bars
    # and two slots. Against the median of its rivals (the long bar and the stub) the short bar looked
    # as long as the long one, and took its label.
    def seg(k: int, rgb: tuple[float, float, float], lwh_mm: tuple[float, float, float], c: tuple[float, float, float],
            fill: float, hole: float) -> SegmentFeatures:
        return SegmentFeatures(k, rgb, lwh_mm[0] / 1e3, lwh_mm[1] / 1e3, lwh_mm[2] / 1e3, c, 2000, fill=fill, hole=hole)

    feats = [seg(0, (164, 26, 21), (127, 22, 44), (0.566, 0.02, 0.028), 0.92, 0.08),
             seg(1, (160, 24, 19), (82, 21, 41), (0.409, 0.254, 0.027), 0.92, 0.0),
             seg(2, (121, 123, 126), (108, 39, 17), (0.625, 0.235, 0.01), 0.71, 1.0),
             seg(3, (171, 26, 21), (32, 27, 40), (0.483, 0.213, 0.028), 0.82, 0.02),
             seg(4, (50, 180, 68), (126, 16, 41), (0.477, -0.245, 0.033), 0.92, 0.0),
             seg(5, (24, 56, 158), (79, 20, 43), (0.438, 0.135, 0.028), 0.94, 0.0),
             seg(6, (43, 88, 233), (124, 17, 42), (0.421, -0.061, 0.035), 0.95, 0.0),
             seg(7, (126, 129, 132), (102, 42, 27), (0.586, -0.126, 0.011), 0.96, 1.0)]
    assert _names(feats) == ["long red truss bar", DISTRACTOR, "left slot", DISTRACTOR, DISTRACTOR,
                             "short blue truss bar", DISTRACTOR, "right slot"]
