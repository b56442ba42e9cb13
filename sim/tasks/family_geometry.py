"""Planar geometry for the task family: cross-section polygons and hollow parts as convex pieces.

MuJoCo collides convex shapes only (a mesh is replaced by its convex hull), so a block with
a bore, or a ring, is built as a set of convex prisms whose union is exactly the solid.
:func:`pie_pieces` cuts ``outline minus hole`` into one piece per hole edge: the wedge
from the hole's centre through that edge's two vertices, clipped by the edge's line and by
the outline. Each piece is an intersection of half-planes, hence convex, and the pieces tile
the solid without overlap. A non-convex hole (a round bore with a keyway notch) is the
convex hole plus convex notches that :func:`subtract_convex` cuts out of the pieces.

Polygons are ``(n, 2)`` float arrays, counter-clockwise, in metres, in the part's frame.
Hand-written rather than a polygon library: clipping a convex polygon by a line is a dozen
lines, and the installed environment has no shapely.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
from progvlm.sim.tasks.base import CONTACT_SOLREF, OBJECT_CONAFFINITY, OBJECT_FRICTION
from progvlm.sim.transforms import FloatArray

MIN_PIECE_AREA_M2 = 2e-7
"""Slivers below this area (0.2 mm^2) are dropped: they would be degenerate meshes."""


def regular_polygon(n: int, apothem_m: float, phase_rad: float = 0.0) -> FloatArray:
    """``n``-gon whose edges are tangent to the circle ``apothem_m``; edge 0's outward normal at ``phase_rad``."""
    r = apothem_m / np.cos(np.pi / n)
    a = phase_rad - np.pi / n + 2 * np.pi * np.arange(n) / n
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def circle_polygon(n: int, radius_m: float, phase_rad: float = 0.0) -> FloatArray:
    """``n``-gon with its vertices on the circle ``radius_m`` (inside the circle), vertex-aligned with
    :func:`regular_polygon` of the same ``n`` and phase: the gap between the two is exactly the radius
    difference at every vertex."""
    a = phase_rad - np.pi / n + 2 * np.pi * np.arange(n) / n
    return np.column_stack([radius_m * np.cos(a), radius_m * np.sin(a)])


def rectangle(half_x_m: float, half_y_m: float) -> FloatArray:
    return np.array([[half_x_m, -half_y_m], [half_x_m, half_y_m], [-half_x_m, half_y_m], [-half_x_m, -half_y_m]])


def clip(poly: FloatArray, normal: Sequence[float] | FloatArray, offset_m: float) -> FloatArray:
    """The part of convex ``poly`` where ``normal . p <= offset_m`` (Sutherland-Hodgman, one edge)."""
    if len(poly) == 0:
        return poly
    nrm = np.asarray(normal, dtype=float)
    s = poly @ nrm - offset_m
    out: list[FloatArray] = []
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        if s[i] <= 0:
            out.append(poly[i])
        if (s[i] < 0 < s[j]) or (s[j] < 0 < s[i]):
            t = s[i] / (s[i] - s[j])
            out.append(poly[i] + t * (poly[j] - poly[i]))
    return np.array(out) if len(out) >= 3 else np.zeros((0, 2))


def area(poly: FloatArray) -> float:
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def edge_lines(poly: FloatArray) -> list[tuple[FloatArray, float]]:
    """Outward unit normal and offset of every edge of CCW ``poly``: inside is ``n . p <= d``."""
    out = []
    for i in range(len(poly)):
        d = poly[(i + 1) % len(poly)] - poly[i]
        n = np.array([d[1], -d[0]]) / np.linalg.norm(d)
        out.append((n, float(n @ poly[i])))
    return out


def pie_pieces(outline: FloatArray, hole: FloatArray, centre: Sequence[float] = (0.0, 0.0)) -> list[FloatArray]:
    """Convex pieces tiling ``outline`` minus convex ``hole`` (``centre`` inside the hole)."""
    c = np.asarray(centre, dtype=float)
    pieces = []
    for i, (n, d) in enumerate(edge_lines(hole)):
        a, b = hole[i] - c, hole[(i + 1) % len(hole)] - c
        p = clip(outline, -n, -d)  # outside the edge's line
        p = clip(p, [a[1], -a[0]], float(np.array([a[1], -a[0]]) @ c))  # left of the ray c -> v_i
        p = clip(p, [-b[1], b[0]], float(np.array([-b[1], b[0]]) @ c))  # right of the ray c -> v_i+1
        if area(p) > MIN_PIECE_AREA_M2:
            pieces.append(p)
    return pieces


def subtract_convex(pieces: list[FloatArray], cut: FloatArray) -> list[FloatArray]:
    """``pieces`` minus convex ``cut``, each remainder split into disjoint convex parts."""
    out = []
    lines = edge_lines(cut)
    for q in pieces:
        inside = q
        for n, d in lines:
            inside = clip(inside, n, d)
        if area(inside) <= 1e-12:  # untouched by the cut: keep it whole
            out.append(q)
            continue
        rest = q
        for n, d in lines:
            part = clip(rest, -n, -d)
            if area(part) > MIN_PIECE_AREA_M2:
                out.append(part)
            rest = clip(rest, n, d)
            if area(rest) <= 0.0:
                break
    return out


def split_by_cut(piece: FloatArray, cut: FloatArray) -> list[FloatArray]:
    """``piece`` minus convex ``cut`` as one (possibly empty) convex part per edge of ``cut``, in edge order,
    so two levels of a bevelled wall cut by the same-shaped cut pair up part by part."""
    out = []
    rest = piece
    for n, d in edge_lines(cut):
        out.append(clip(rest, -n, -d))
        rest = clip(rest, n, d)
    return out


def voronoi_cell(outline: FloatArray, centres: FloatArray, k: int) -> FloatArray:
    """The part of ``outline`` nearer centre ``k`` than any other (for several holes in one block)."""
    cell = outline
    for j, cj in enumerate(centres):
        if j != k:
            n = cj - centres[k]
            cell = clip(cell, n, float(n @ (cj + centres[k]) / 2))
    return cell


def prism_vertices(bottom: FloatArray, z0_m: float, z1_m: float, top: FloatArray | None = None) -> list[float]:
    """Vertices of the convex solid between ``bottom`` at ``z0_m`` and ``top`` (default: same) at ``z1_m``;
    a smaller or larger ``top`` makes a frustum (a chamfer)."""
    top = bottom if top is None else top
    pts = [(x, y, z0_m) for x, y in bottom] + [(x, y, z1_m) for x, y in top]
    return [float(v) for p in pts for v in p]


class MeshAdder:
    """Adds convex mesh geoms with the task contact defaults; mesh names are unique within the spec."""

    def __init__(self, spec: mujoco.MjSpec) -> None:
        self.spec = spec
        self.count = 0

    def add(
        self, body: mujoco.MjsBody, name: str, vertices: list[float], rgba: Sequence[float], mass: float | None = None,
    ) -> mujoco.MjsGeom:
        mesh = f"mesh_{name}"
        self.spec.add_mesh(name=mesh, uservert=vertices)
        self.count += 1
        g = body.add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh, rgba=list(rgba), contype=1,
            conaffinity=OBJECT_CONAFFINITY, friction=list(OBJECT_FRICTION), solref=list(CONTACT_SOLREF),
        )
        if mass is not None:
            g.mass = mass
        return g
