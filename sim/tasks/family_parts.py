"""Parts of the task family: a cross-section, an insert made from it, and the receptacle it fits.

Every insert's body origin is the centre of its lowest face (a connector's: its pin tips), z
up; every receptacle is a mocap fixture whose origin is on the table below the seat. The
seated pose is ``T_fixture_obj = translate(0, 0, seat_z_m)``: the insert's origin on the
bore floor (a ring's on the post's base plate, a connector's with its housing on the socket's
top face).

Clearance is the total gap, bore minus part, across every pair of faces (a round bore's
diameter minus the peg's diameter): each side gets ``clearance_m / 2``. A round bore is a
24-gon whose edges touch the circle ``r + clearance / 2``; polygonal approximations of a
round *part* have their vertices on the circle ``r``, so the gap is exact at every vertex.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
from progvlm.sim.tasks.base import add_box, add_cylinder, add_fixture_body, add_free_body
from progvlm.sim.tasks.family_geometry import (
    MIN_PIECE_AREA_M2,
    MeshAdder,
    area,
    circle_polygon,
    clip,
    edge_lines,
    pie_pieces,
    prism_vertices,
    rectangle,
    regular_polygon,
    split_by_cut,
    subtract_convex,
    voronoi_cell,
)
from progvlm.sim.transforms import FloatArray

Shape = Literal["round", "square", "rectangular", "hexagonal", "d-shaped", "keyed"]
Kind = Literal["peg", "bar", "connector", "ring"]
SHAPES: tuple[Shape, ...] = ("round", "square", "rectangular", "hexagonal", "d-shaped", "keyed")
KINDS: tuple[Kind, ...] = ("peg", "bar", "connector", "ring")
N_ROUND = 24
"""Edges of a round bore (and vertices of a round part's polygon); pins under 4 mm radius get half."""
FLOOR_M = 0.005
"""Thickness of a receptacle's floor plate."""
PART_DENSITY_KG_M3 = 1200.0
"""Plastic; a 30 mm x 100 mm peg weighs about 85 g."""


@dataclass(frozen=True)
class Section:
    """A prism's cross-section in its own frame (x, y), centred on the insertion axis."""

    shape: Shape
    width_m: float
    """Diameter, or across flats, or the x side of a rectangle."""
    length_m: float
    """The y side of a rectangle; equal to ``width_m`` for every other shape."""
    flat_m: float = 0.0
    """D-shaped: how far the flat (at +x) cuts into the circle."""
    key_proud_m: float = 0.0
    """Keyed: how far the key rib (along +x) stands proud of the circle."""
    key_width_m: float = 0.0

    @property
    def radius_m(self) -> float:
        return self.width_m / 2

    def part_polygon(self, shrink_m: float = 0.0) -> FloatArray:
        """The part's footprint (without a key rib), inset by ``shrink_m`` (for a chamfer's tip)."""
        return self._polygon(-shrink_m, part=True)

    def bore_polygon(self, clearance_m: float, grow_m: float = 0.0) -> FloatArray:
        """The convex part of the bore that fits this section with total ``clearance_m``."""
        return self._polygon(clearance_m / 2 + grow_m, part=False)

    def bore_notches(self, clearance_m: float, grow_m: float = 0.0) -> list[FloatArray]:
        """Keyway channels cut into the bore (keyed only), from inside the bore to beyond the rib."""
        if self.shape != "keyed":
            return []
        g = clearance_m / 2 + grow_m
        x_end = self.radius_m + self.key_proud_m + g
        half_w = self.key_width_m / 2 + g
        return [np.array([[x_end, -half_w], [x_end, half_w], [0.0, half_w], [0.0, -half_w]])]

    def _polygon(self, g: float, part: bool) -> FloatArray:
        r = self.radius_m
        if self.shape in ("round", "keyed", "d-shaped"):
            n = N_ROUND if r >= 0.004 else N_ROUND // 2
            poly = circle_polygon(n, r + g) if part else regular_polygon(n, r + g)
            if self.shape == "d-shaped":
                poly = clip(poly, [1.0, 0.0], r - self.flat_m + g)
            return poly
        if self.shape == "hexagonal":
            return regular_polygon(6, r + g)
        return rectangle(self.width_m / 2 + g, self.length_m / 2 + g)

    def extent_m(self) -> tuple[float, float]:
        """Bounding box (x, y) of the part's footprint, key rib included."""
        if self.shape == "hexagonal":
            return (self.width_m / np.cos(np.pi / 6), self.width_m)
        if self.shape == "keyed":
            return (self.width_m + 2 * self.key_proud_m, self.width_m)
        return (self.width_m, self.length_m)


@dataclass(frozen=True)
class Insert:
    """One insertion's geometry: the part and the receptacle made to fit it."""

    kind: Kind
    section: Section
    """Peg or bar: its own section; connector: one pin's; ring: the standing peg's (the ring's hole fits it)."""
    height_m: float
    """Peg / bar / ring: the part's height; connector: the housing's (pins below it)."""
    clearance_m: float
    chamfer_m: float
    """Tip chamfer on the part (pegs, bars, pins) or on the standing peg's top (rings), and the bore's lip."""
    depth_m: float
    """Bore depth (connector: pin length; ring: standing peg's height)."""
    wall_m: float
    raised_m: float
    """Height of the pedestal under the receptacle (0 = on the table)."""
    pins: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    housing_half_m: tuple[float, float] = (0.0, 0.0)
    ring_outer: Literal["round", "hexagonal"] = "round"
    ring_outer_m: float = 0.0
    """Ring: outer diameter (or across flats)."""

    @property
    def seat_z_m(self) -> float:
        if self.kind == "ring":
            return self.raised_m + FLOOR_M
        if self.kind == "connector":
            return self.raised_m + FLOOR_M + 0.001  # pin holes are 1 mm deeper than the pins
        return self.raised_m + FLOOR_M

    def part_extent_m(self) -> tuple[float, float, float]:
        """Bounding box of the part (x, y, z) in its body frame."""
        if self.kind == "connector":
            return (2 * self.housing_half_m[0], 2 * self.housing_half_m[1], self.depth_m + self.height_m)
        if self.kind == "ring":
            w = self.ring_outer_m / (np.cos(np.pi / 6) if self.ring_outer == "hexagonal" else 1.0)
            return (w, self.ring_outer_m, self.height_m)
        x, y = self.section.extent_m()
        return (x, y, self.height_m)

    def grasp_width_m(self) -> float:
        """The narrowest horizontal width, across which the gripper closes."""
        return float(min(self.part_extent_m()[:2]))

    def receptacle_outline(self) -> FloatArray:
        if self.kind == "ring":
            half = self.ring_outer_m / 2 + self.wall_m
            return rectangle(half, half)
        if self.kind == "connector":
            hx, hy = self.housing_half_m
            return rectangle(hx + self.wall_m, hy + self.wall_m)
        bx, by = self.section.extent_m()
        return rectangle(bx / 2 + self.wall_m, by / 2 + self.wall_m)

    def receptacle_extent_m(self) -> tuple[float, float, float]:
        o = self.receptacle_outline()
        return (float(np.ptp(o[:, 0])), float(np.ptp(o[:, 1])), self.seat_z_m + self.depth_m)


def _volume_mass(area_m2: float, height_m: float) -> float:
    return PART_DENSITY_KG_M3 * area_m2 * height_m


def _add_prism(meshes: MeshAdder, body: mujoco.MjsBody, name: str, sec: Section, z0: float, z1: float,
               chamfer_m: float, rgba: tuple[float, ...], mass: float, xy: tuple[float, float] = (0.0, 0.0)) -> None:
    """A prism of ``sec`` centred at ``xy``, from ``z0`` to ``z1``, its bottom ``chamfer_m`` bevelled;
    MuJoCo primitives where they are exact (box, cylinder), convex meshes elsewhere."""
    zc = z0 + chamfer_m
    c = np.asarray(xy, dtype=float)
    if chamfer_m > 0:
        verts = prism_vertices(sec.part_polygon(chamfer_m) + c, z0, zc, top=sec.part_polygon() + c)
        meshes.add(body, f"{name}_chamfer", verts, rgba, mass=0.1 * mass)
    if sec.shape in ("round", "keyed"):
        add_cylinder(body, f"{name}_body", sec.radius_m, (z1 - zc) / 2, [*c, (z1 + zc) / 2], rgba, mass=mass)
    elif sec.shape in ("square", "rectangular"):
        add_box(body, f"{name}_body", [sec.width_m / 2, sec.length_m / 2, (z1 - zc) / 2], [*c, (z1 + zc) / 2],
                rgba, mass=mass)
    else:
        meshes.add(body, f"{name}_body", prism_vertices(sec.part_polygon() + c, zc, z1), rgba, mass=mass)
    if sec.shape == "keyed":
        rib_z1 = min(z1, zc + 0.02)
        rib_half = [sec.key_proud_m / 2 + 0.0005, sec.key_width_m / 2, (rib_z1 - zc) / 2]
        add_box(body, f"{name}_key", rib_half,
                [c[0] + sec.radius_m + sec.key_proud_m / 2 - 0.0005, c[1], (rib_z1 + zc) / 2], rgba, mass=0.02 * mass)


def build_part(spec: mujoco.MjSpec, meshes: MeshAdder, name: str, ins: Insert, x: float, y: float, yaw: float,
               rgba: tuple[float, ...]) -> None:
    """The free part, standing on the table at (x, y) with heading ``yaw``."""
    body = add_free_body(spec, name, x, y, 0.0, yaw)
    sec = ins.section
    if ins.kind in ("peg", "bar"):
        x_m, y_m = sec.extent_m()
        _add_prism(meshes, body, name, sec, 0.0, ins.height_m, ins.chamfer_m, rgba,
                   _volume_mass(0.8 * x_m * y_m, ins.height_m))
    elif ins.kind == "connector":
        hx, hy = ins.housing_half_m
        add_box(body, f"{name}_housing", [hx, hy, ins.height_m / 2], [0, 0, ins.depth_m + ins.height_m / 2], rgba,
                mass=_volume_mass(4 * hx * hy, ins.height_m))
        pin_rgba = (0.80, 0.68, 0.30, 1.0)  # brass, whatever the housing's colour
        for k, (px, py) in enumerate(ins.pins):
            _add_prism(meshes, body, f"{name}_pin{k}", sec, 0.0, ins.depth_m + 0.0005, ins.chamfer_m, pin_rgba,
                       mass=0.002, xy=(px, py))
    else:
        hole = sec.bore_polygon(ins.clearance_m)
        r_out = ins.ring_outer_m / 2
        outline = (regular_polygon(6, r_out) if ins.ring_outer == "hexagonal"
                   else circle_polygon(N_ROUND, r_out))
        pieces = pie_pieces(outline, hole)
        mass = _volume_mass(0.8 * np.pi * (r_out**2 - sec.radius_m**2), ins.height_m) / len(pieces)
        for k, p in enumerate(pieces):
            meshes.add(body, f"{name}_seg{k}", prism_vertices(p, 0.0, ins.height_m), rgba, mass=mass)


def _lip_pieces(outline: FloatArray, hole: FloatArray, notches: list[tuple[FloatArray, FloatArray]],
                chamfer_m: float, centre: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
    """(bottom, top) polygon pairs of the bore wall's lip layer: the same wedges as the straight wall,
    each edge's line (and each keyway notch, given as its (bottom, top) outline) moved out by
    ``chamfer_m`` at the top, so the lip is a 45-degree countersink. Each solid between the two levels
    is an intersection of half-spaces, so the hull of its two slices lies inside it."""
    pairs = []
    for i, (n, d) in enumerate(edge_lines(hole)):
        a, b = hole[i] - centre, hole[(i + 1) % len(hole)] - centre
        wedge = clip(outline, [a[1], -a[0]], float(np.array([a[1], -a[0]]) @ centre))
        wedge = clip(wedge, [-b[1], b[0]], float(np.array([-b[1], b[0]]) @ centre))
        los, his = [clip(wedge, -n, -d)], [clip(wedge, -n, -(d + chamfer_m))]
        for cut_lo, cut_hi in notches:
            los = [p for q in los for p in split_by_cut(q, cut_lo)]
            his = [p for q in his for p in split_by_cut(q, cut_hi)]
        # A part that vanishes before the top (a sliver beside a keyway) is left out: a notch in the bevel.
        pairs += [(lo, hi) for lo, hi in zip(los, his, strict=True)
                  if area(lo) > MIN_PIECE_AREA_M2 and area(hi) > MIN_PIECE_AREA_M2]
    return pairs


def build_receptacle(spec: mujoco.MjSpec, meshes: MeshAdder, name: str, ins: Insert, x: float, y: float,
                     yaw: float, rgba: tuple[float, ...]) -> None:
    """The fixture that receives ``ins``: a block with bore(s), a slot frame or a standing peg."""
    body = add_fixture_body(spec, name, x, y, yaw)
    outline = ins.receptacle_outline()
    hx, hy = float(outline[:, 0].max()), float(outline[:, 1].max())
    z_floor = ins.raised_m + FLOOR_M
    if ins.raised_m > 0:
        add_box(body, f"{name}_pedestal", [0.7 * hx, 0.7 * hy, ins.raised_m / 2], [0, 0, ins.raised_m / 2],
                (0.45, 0.45, 0.47, 1.0))
    add_box(body, f"{name}_floor", [hx, hy, FLOOR_M / 2], [0, 0, ins.raised_m + FLOOR_M / 2], rgba)
    sec = ins.section
    if ins.kind == "ring":
        ch = min(ins.chamfer_m, 0.5 * sec.radius_m)
        post_top = z_floor + ins.depth_m
        add_cylinder(body, f"{name}_post", sec.radius_m, (ins.depth_m - ch) / 2, [0, 0, z_floor + (ins.depth_m - ch) / 2],
                     rgba)
        if ch > 0:
            meshes.add(body, f"{name}_post_chamfer",
                       prism_vertices(sec.part_polygon(), post_top - ch, post_top, top=sec.part_polygon(ch)), rgba)
        return
    wall_depth = ins.depth_m + (0.001 if ins.kind == "connector" else 0.0)
    centres = np.array(ins.pins, dtype=float)
    ch = min(ins.chamfer_m, 0.5 * wall_depth)
    z_lip = z_floor + wall_depth - ch
    k_piece = 0
    for k, c in enumerate(centres):
        cell = voronoi_cell(outline, centres, k) if len(centres) > 1 else outline
        hole = sec.bore_polygon(ins.clearance_m) + c
        notches = [n + c for n in sec.bore_notches(ins.clearance_m)]
        pieces = subtract_convex(pie_pieces(cell, hole, c), notches[0]) if notches else pie_pieces(cell, hole, c)
        for p in pieces:
            meshes.add(body, f"{name}_wall{k_piece}", prism_vertices(p, z_floor, z_lip), rgba)
            k_piece += 1
        if ch > 0:
            lip_notches = [(n + c, g + c) for n, g in zip(sec.bore_notches(ins.clearance_m),
                                                          sec.bore_notches(ins.clearance_m, grow_m=ch), strict=True)]
            for lo, hi in _lip_pieces(cell, hole, lip_notches, ch, c):
                meshes.add(body, f"{name}_wall{k_piece}", prism_vertices(lo, z_lip, z_lip + ch, top=hi), rgba)
                k_piece += 1
