"""The task family: every generated property checked against the compiled MuJoCo model.

Development seeds only (far below ``HELD_OUT_SEED_MIN``); the held-out split is tested by
asking for a held-out seed and checking it is refused before anything is built.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
from progvlm.common.cli import main
from progvlm.common.errors import ConfigError
from progvlm.sim.robot import SimRobot
from progvlm.sim.scoring import seated_state
from progvlm.sim.tasks import HELD_OUT_SEED_MIN, check_seeds
from progvlm.sim.tasks.family import FamilyScene
from progvlm.sim.tasks.family_instruction import NOUN_WORDS, SHAPE_WORDS
from progvlm.sim.transforms import FloatArray, inv_T, make_T, mat_to_quat, rot_y, rot_z
from progvlm.sim.world import World
from scipy.spatial import ConvexHull

SEEDS = range(6)
assert max(SEEDS) < HELD_OUT_SEED_MIN


def family(seed: int, **knobs: float) -> tuple[World, FamilyScene]:
    w = World("family", seed, **knobs)
    assert isinstance(w.scene, FamilyScene)
    return w, w.scene


def set_pose(w: World, body: str, T_base: FloatArray) -> None:
    adr = w.model.joint(f"{body}_free").qposadr[0]
    w.data.qpos[adr:adr + 3] = T_base[:3, 3]
    w.data.qpos[adr + 3:adr + 7] = mat_to_quat(T_base[:3, :3])
    w.data.qvel[w.model.joint(f"{body}_free").dofadr[0]:][:6] = 0.0
    mujoco.mj_forward(w.model, w.data)


# --- footprints: each geom's cross-section at height z, in a fixture's frame -----------------------------

Footprint = tuple[str, FloatArray, float]  # ("poly", vertices, 0) or ("circle", centre, radius)


def _geom_points(w: World, g: int) -> tuple[FloatArray, FloatArray]:
    """Vertices of a box or mesh geom, world frame (as two arrays)."""
    m, d = w.model, w.data
    R, p = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g]
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
        hx, hy, hz = m.geom_size[g]
        ring = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        lo = np.column_stack([ring, np.full(4, -hz)])
        hi = np.column_stack([ring, np.full(4, hz)])
    else:
        adr, n = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
        v = m.mesh_vert[adr:adr + n].astype(float)
        lo, hi = v[: n // 2], v[n // 2:]
    return lo @ R.T + p, hi @ R.T + p


def footprints(w: World, body: str, T_base_frame: FloatArray, z: float) -> list[Footprint]:
    T_frame_base = inv_T(T_base_frame)
    out: list[Footprint] = []
    b = w.model.body(body).id
    for g in range(w.model.ngeom):
        if w.model.geom_bodyid[g] != b:
            continue
        if w.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            c = T_frame_base[:3, :3] @ w.data.geom_xpos[g] + T_frame_base[:3, 3]
            half = w.model.geom_size[g][1]
            if c[2] - half <= z <= c[2] + half:
                out.append(("circle", c[:2], float(w.model.geom_size[g][0])))
            continue
        lo, hi = (x @ T_frame_base[:3, :3].T + T_frame_base[:3, 3] for x in _geom_points(w, g))
        v = np.vstack([lo, hi])
        if not v[:, 2].min() < z < v[:, 2].max():
            continue
        # The slice of a convex hull: the hull of where segments between vertices cross the plane.
        i, j = np.nonzero((v[:, None, 2] <= z) & (v[None, :, 2] > z))
        t = ((z - v[i, 2]) / (v[j, 2] - v[i, 2]))[:, None]
        pts = (v[i] + t * (v[j] - v[i]))[:, :2]
        out.append(("poly", pts[ConvexHull(pts).vertices], 0.0))
    return out


def _edges(P: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
    return [(P[i], P[(i + 1) % len(P)]) for i in range(len(P))]


def _point_seg(q: FloatArray, a: FloatArray, b: FloatArray) -> float:
    t = np.clip(np.dot(q - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(q - (a + t * (b - a))))


def _inside(q: FloatArray, P: FloatArray) -> bool:
    return all(np.cross(b - a, q - a) >= 0 for a, b in _edges(P))


def _poly_gap(A: FloatArray, B: FloatArray) -> float:
    for P in (A, B):
        for a, b in _edges(P):
            n = np.array([b[1] - a[1], a[0] - b[0]])
            if (A @ n).max() <= (B @ n).min() + 1e-12 or (B @ n).max() <= (A @ n).min() + 1e-12:
                break
        else:
            continue
        return min(min(_point_seg(q, a, b) for q in X for a, b in _edges(Y)) for X, Y in ((A, B), (B, A)))
    return -1.0  # overlapping


def gap(a: Footprint, b: Footprint) -> float:
    if a[0] == "circle" and b[0] == "circle":
        return float(np.linalg.norm(a[1] - b[1]) - a[2] - b[2])
    if a[0] == "circle" or b[0] == "circle":
        (_, c, r), (_, P, _) = (a, b) if a[0] == "circle" else (b, a)
        return -1.0 if _inside(c, P) else min(_point_seg(c, p, q) for p, q in _edges(P)) - r
    return _poly_gap(a[1], b[1])


def min_gap(w: World, part: str, fixture: str, z: float) -> float:
    T_fix = w.body_pose(fixture)
    fa, fb = footprints(w, part, T_fix, z), footprints(w, fixture, T_fix, z)
    assert fa and fb, f"no geometry of {part} / {fixture} at z = {z * 1e3:.2f} mm"
    return min(gap(a, b) for a in fa for b in fb)


def seat(w: World, part: str, fixture: str, yaw: float = 0.0, lift_m: float = 0.0) -> None:
    goal = next(g for g in w.scene.goals if g.obj == part)
    T = w.body_pose(fixture) @ goal.T_fixture_obj @ make_T(rot_z(yaw), [0, 0, lift_m])
    set_pose(w, part, T)


# --- generator properties against the model -------------------------------------------------------------

@pytest.mark.parametrize("seed", SEEDS)
def test_clearance_is_bore_minus_part_in_the_model(seed: int) -> None:
    w, scene = family(seed)
    for step in scene.steps:
        ins = scene.geometry[step.part]
        seat(w, step.part, step.receptacle)
        ch = ins.chamfer_m if ins.kind != "connector" else min(ins.chamfer_m, ins.section.radius_m / 2)
        z_part = ins.height_m / 2 if ins.kind == "ring" else ch + 0.3 * (ins.depth_m - 2 * ch)
        g = min_gap(w, step.part, step.receptacle, ins.seat_z_m + z_part)
        assert g == pytest.approx(ins.clearance_m / 2, abs=2e-6), f"{ins.kind} {ins.section.shape}"
        assert 0.1e-3 - 1e-9 <= ins.clearance_m <= 1.0e-3 + 1e-9


def test_key_and_polygon_bores_fit_only_aligned() -> None:
    checked = set()
    for seed in range(12):
        w, scene = family(seed, weight_bar=0, weight_connector=0, weight_ring=0)
        for step in scene.steps:
            ins = scene.geometry[step.part]
            if ins.section.shape == "round":
                continue
            z = ins.seat_z_m + ins.chamfer_m + 0.3 * (ins.depth_m - 2 * ins.chamfer_m)
            seat(w, step.part, step.receptacle, yaw=np.pi / 2 if ins.section.shape != "square" else np.pi / 4)
            assert min_gap(w, step.part, step.receptacle, z) < 0, f"turned {ins.section.shape} peg still fits"
            seat(w, step.part, step.receptacle)
            assert min_gap(w, step.part, step.receptacle, z) > 0
            if ins.section.shape == "keyed":
                assert any(w.model.geom(i).name == f"{step.part}_key" for i in range(w.model.ngeom))
            checked.add(ins.section.shape)
    assert {"keyed", "hexagonal", "d-shaped"} <= checked


def test_chamfers_bevel_the_tip_and_the_lip() -> None:
    found = 0
    for seed in range(8):
        w, scene = family(seed, chamfer_prob=1.0, weight_ring=0, weight_connector=0)
        for step in scene.steps:
            ins = scene.geometry[step.part]
            seat(w, step.part, step.receptacle)
            z_floor, ch = ins.seat_z_m, ins.chamfer_m
            assert ch >= 0.8e-3
            tip = min_gap(w, step.part, step.receptacle, z_floor + 0.1e-3)
            mid = min_gap(w, step.part, step.receptacle, z_floor + ch + 0.3 * (ins.depth_m - 2 * ch))
            assert tip >= mid + 0.8 * ch, "tip not bevelled"
            # the lip: lifted so the part's straight side faces the top of the bore
            seat(w, step.part, step.receptacle, lift_m=ins.depth_m - ch - 0.2e-3)
            lip = min_gap(w, step.part, step.receptacle, z_floor + ins.depth_m - 0.1e-3)
            assert lip >= ins.clearance_m / 2 + 0.8 * ch, "lip not bevelled"
            found += 1
    assert found >= 4


@pytest.mark.parametrize("seed", SEEDS)
def test_every_part_fits_the_franka_hand(seed: int) -> None:
    w, scene = family(seed)
    for o in scene.objects:
        if not o.movable:
            continue
        T = w.body_pose(o.name)
        z_mid = scene.geometry[o.name].part_extent_m()[2] * 0.75
        fps = footprints(w, o.name, T, z_mid)
        pts = np.vstack([p if k == "poly" else c + r * np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])
                         for k, p, r in [(f[0], f[1], f[2]) for f in fps] for c in [p]])
        width = min(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]))
        assert width < 0.07, f"{o.name} is {width * 1e3:.1f} mm across its narrow side"
        mass = w.model.body_subtreemass[w.model.body(o.name).id]
        assert 0.001 < mass < 0.5


# --- sequence, instruction, distractors --------------------------------------------------------------

@pytest.mark.parametrize("seed", range(10))
def test_instruction_names_every_target_in_goal_order(seed: int) -> None:
    _, scene = family(seed)
    assert 1 <= len(scene.steps) <= 4
    assert [(g.obj, g.fixture) for g in scene.goals] == [(s.part, s.receptacle) for s in scene.steps]
    text, at = scene.instruction.lower(), -1
    for s in scene.steps:
        for phrase, name in ((s.part_phrase, s.part), (s.receptacle_phrase, s.receptacle)):
            i = text.find(phrase.text.lower(), at + 1)
            assert i > at, f"{phrase.text!r} missing or out of order in {scene.instruction!r}"
            at = i
            a = scene.attributes[name]
            assert a.colour in phrase.text
            assert any(n in phrase.text for n in NOUN_WORDS[a.noun])
            if name == s.part:
                assert any(sh in phrase.text for sh in SHAPE_WORDS[a.shape])


def test_instructions_use_synonyms_and_sequences_of_every_length() -> None:
    texts, lengths = [], set()
    for seed in range(16):
        _, scene = family(seed)
        texts.append(scene.instruction)
        lengths.add(len(scene.steps))
    joined = " ".join(texts)
    assert lengths == {1, 2, 3, 4}
    for pair in (("hex ", "hexagonal"), ("peg", "plug")):
        assert all(w in joined for w in pair), pair


@pytest.mark.parametrize("seed", SEEDS)
def test_distractors_include_same_shape_other_colour_and_same_colour_other_shape(seed: int) -> None:
    _, scene = family(seed, min_distractors=2)
    first = scene.attributes["part0"]
    dis = [scene.attributes[o.name] for o in scene.objects if o.role == "distractor"]
    assert 2 <= len(dis) <= 8
    assert any(d.shape == first.shape and d.noun == first.noun and d.colour != first.colour for d in dis)
    assert any(d.colour == first.colour and (d.shape, d.noun) != (first.shape, first.noun) for d in dis)


def test_same_seed_same_scene_and_knobs_are_validated() -> None:
    (_, a), (_, b) = family(4), family(4)
    assert a.instruction == b.instruction and a.geometry == b.geometry
    with pytest.raises(ConfigError, match="clearance_max_mm"):
        World("family", 0, clearance_max_mm=5.0)
    with pytest.raises(ConfigError, match="min_insertions"):
        World("family", 0, min_insertions=3, max_insertions=2)


# --- physics: seated stays seated; tilted on the rim is not seated -------------------------------------

@pytest.mark.parametrize("seed", range(4))
def test_part_dropped_onto_its_seat_stays_seated_and_tilted_on_rim_is_not(seed: int) -> None:
    w, scene = family(seed)
    step = scene.steps[0]
    goal = scene.goals[0]
    ins = scene.geometry[step.part]
    seat(w, step.part, step.receptacle, lift_m=0.001)
    w.step(800)
    s = seated_state(w, goal)
    assert s.seated, f"{ins.kind} {ins.section.shape} dropped onto its seat: {s}"
    assert abs(s.depth_err_m) < 0.3e-3, "the part did not come down onto its seat"

    # Tilted 20 deg with its tip in the mouth: resting on the rim, far above the seat.
    half_x = ins.part_extent_m()[0] / 2
    T_rim = (w.body_pose(step.receptacle) @ goal.T_fixture_obj
             @ make_T(np.eye(3), [0.0, 0.0, ins.depth_m + 0.002]) @ make_T(rot_y(np.radians(20.0)), [0, 0, 0])
             @ make_T(np.eye(3), [0.3 * half_x, 0.0, 0.0]))
    set_pose(w, step.part, T_rim)
    s = seated_state(w, goal)
    assert not s.seated and s.depth_err_m > goal.depth_axis_tol_m and s.tilt_deg > goal.tilt_tol_deg


# --- command line ---------------------------------------------------------------------------------------

def test_held_out_seeds_are_refused_without_the_flag(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ConfigError, match="held out"):
        check_seeds("family", [HELD_OUT_SEED_MIN])
    check_seeds("family", [HELD_OUT_SEED_MIN - 1])
    check_seeds("connector-docking", [HELD_OUT_SEED_MIN])  # the paper tasks have no split
    with pytest.raises(ConfigError, match="held out"):
        SimRobot("family", HELD_OUT_SEED_MIN)  # what `progvlm edge --robot sim --task family` builds
    for argv in (["scene", "--task", "family", "--seed", str(HELD_OUT_SEED_MIN), "--out", "/nonexistent"],
                 ["sim", "--task", "family", "--seed", str(HELD_OUT_SEED_MIN - 1), "--episodes", "2"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        assert "held out" in capsys.readouterr().err


def test_scene_renders(tmp_path: Path) -> None:
    out = tmp_path / "family"
    assert main(["scene", "--task", "family", "--seed", "2", "--out", str(out), "--width", "160",
                 "--height", "120"]) == 0
    from PIL import Image

    rgb = np.asarray(Image.open(out / "scene_rgb.png"))
    mask = np.asarray(Image.open(out / "wrist_mask.png"))
    assert rgb.std() > 10 and len(np.unique(mask)) > 2


def test_describe_steps_reports_kind_and_clearance_for_benchmarks() -> None:
    from progvlm.sim.tasks.family import describe_steps

    _, scene = family(3)
    rows = describe_steps(scene)
    assert [r["part"] for r in rows] == [s.part for s in scene.steps]
    for r, s in zip(rows, scene.steps, strict=True):
        assert r["clearance_mm"] == pytest.approx(scene.geometry[s.part].clearance_m * 1e3, abs=1e-3)
    assert describe_steps(World("connector-docking", 0).scene) == []
