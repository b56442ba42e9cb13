"""No part-specific constants in edge/ and cloud/: every number and category name there is justified.

The check walks every module of ``edge/`` and ``cloud/`` and lists

* every module-level UPPER_CASE constant holding a number (``SLOT_DEPTH_M = 0.014`` is the kind
  of line this is for);
* every string literal, outside docstrings, that is a category or noun of the vocabulary
  (``"plug"``, ``"slot"``, ``"bar"``: a rule keyed on a category name is a rule for one task);
* in the modules that reason about parts (:data:`PART_MODULES`: the labeler, the decomposer, the
  offline reasoner, the executor's target geometry), every number written inline in a function.

Each must be on an allow-list below with a one-line reason; a new one fails the test until it is
justified (a shape or colour vocabulary, a robot or sensor limit, a unit conversion, a tolerance
of a measurement) or removed. Entries marked ``TODO`` are part-specific constants that are still
there: they are listed so that nobody mistakes them for general ones.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from progvlm.common.vocabulary import CATEGORIES, NOUNS

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("edge", "cloud")
PART_MODULES = ("edge/spatial/labeling.py", "cloud/decompose.py", "cloud/vlm/offline.py", "edge/control/targets.py")
TRIVIAL = frozenset({0, 1, 2, -1, 0.5, 3, 4, 1e-9, 1e-12, 1e-6, 1e-4, 1e-3})
"""Inline numbers that are arithmetic, not properties (halves, counts, guards against division by zero)."""
NAMES = frozenset(NOUNS) | frozenset(CATEGORIES) - {"distractor", "unknown"}

# (module, constant) -> reason
CONSTANTS: dict[tuple[str, str], str] = {
    ("edge/control/kinematics.py", "LIMIT_MARGIN_RAD"): "joint targets stay this far inside the FR3 limits",
    ("edge/spatial/colour.py", "_S"): "sRGB code values 0-255 (the colour standard)",
    ("edge/spatial/colour.py", "LINEAR_LUT"): "sRGB transfer function (IEC 61966-2-1)",
    ("edge/spatial/colour.py", "M_XYZ"): "linear sRGB to XYZ matrix (IEC 61966-2-1)",
    ("edge/spatial/colour.py", "WHITE_D65"): "D65 white point (CIE)",
    ("edge/spatial/colour.py", "LAB_EPS"): "CIELAB's cube-root knee (CIE)",
    ("edge/spatial/rgbd_masks.py", "MIN_PLANE_INLIERS"): "inlier fraction a support-plane fit needs",
    ("edge/spatial/rgbd_masks.py", "MIN_UP_DOT"): "support normal agreement with base +z",
    ("edge/spatial/rgbd_masks.py", "ENCLOSED_OPEN"): "fraction of a component's surround that is support",
    ("edge/spatial/rgbd_masks.py", "ENCLOSED_BY_ONE"): "fraction of a surround one enclosing component holds",
    ("edge/spatial/rgbd_masks.py", "SELF_FRACTION"): "fraction of a component inside the hand's box",
    ("cloud/answer_extras.py", "MAX_RELATIONS"): "size limit of a VLM answer's relations",
    ("cloud/answer_extras.py", "MAX_FEATURE_OBJECTS"): "size limit of a VLM answer's features",
    ("cloud/answer_extras.py", "MAX_CONSTRAINTS"): "size limit of a VLM answer's constraints",
    ("cloud/answer_extras.py", "MAX_REASON"): "size limit of a VLM answer's reason",
    ("cloud/answer_text.py", "MAX_FENCES"): "size limit of a VLM answer's fenced blocks",
    ("cloud/answer_text.py", "MAX_MODULE_LINES"): "size limit of a VLM answer's code",
    ("cloud/answer_text.py", "MAX_CALL_CHARS"): "size limit of one call in a VLM answer",
    ("cloud/node.py", "EXIT_CODES"): "process exit codes",
    ("cloud/parsing.py", "MAX_ANSWER"): "size limit of a VLM answer",
    ("cloud/parsing.py", "MAX_LOGGED"): "characters of an answer logged",
    ("cloud/fleet.py", "MAX_PROCESSES"): "most worker processes one supervisor starts: a host limit",
    ("cloud/fleet_processes.py", "START_DEADLINE_S"): "how long a worker process may take to start: process supervision",
    ("cloud/fleet_processes.py", "BACKOFF_S"): "first restart back-off of a worker process: process supervision",
    ("cloud/fleet_processes.py", "BACKOFF_MAX_S"): "longest restart back-off of a worker process: process supervision",
    ("cloud/fleet_processes.py", "STEADY_S"): "service time after which a restart starts its back-off over: process supervision",
    ("cloud/fleet_processes.py", "STOP_TIMEOUT_S"): "how long a worker process may take to stop: process supervision",
    ("edge/control/executor.py", "WITHDRAW_CLEAR_M"): "height over the rim a failed insert leaves a part at: a motion margin",
    ("edge/control/executor.py", "WITHDRAW_SPEED_MPS"): "speed pulling an entered part out along its axis: a motion limit",
    ("edge/control/calls.py", "PREGRASP_M"): "height above a grasp the fingers open at: a robot motion margin",
    ("edge/control/kinematics.py", "TCP_OFFSET_M"): "Franka Hand flange-to-TCP distance (datasheet)",
    ("edge/control/kinematics.py", "Q_HOME"): "FR3 home joint configuration (Franka's)",
    ("edge/control/kinematics.py", "_REACH_M"): "FR3 link lengths (DH parameters)",
    ("edge/control/kinematics.py", "_SHOULDER"): "FR3 shoulder height (DH parameters)",
    ("edge/control/motion.py", "FR3_V_MAX"): "FR3 joint velocity limits (datasheet)",
    ("edge/control/motion.py", "FR3_A_MAX"): "FR3 joint acceleration limits (datasheet)",
    ("edge/control/motion.py", "FR3_J_MAX"): "FR3 joint jerk limits (datasheet)",
    ("edge/control/motion.py", "_ROT_RADIUS_M"): "lever arm converting rotation to Cartesian distance for timing",
    ("edge/control/targets.py", "TABLE_CLEARANCE_M"): "fingertip clearance above the support plane: a robot margin",
    ("edge/control/targets.py", "INSERT_STANDOFF_M"): "height above the entry an insertion starts from: a motion margin",
    ("edge/control/targets.py", "MAX_OPEN_M"): "Franka Hand maximum opening (datasheet)",
    ("edge/control/targets.py", "OPEN_MARGIN_M"): "how much wider than the part the fingers open: a motion margin",
    ("edge/control/obstacles.py", "FINGER_HALF_M"): "Franka Hand finger size (its drawing)",
    ("edge/control/obstacles.py", "FINGER_CENTER_ABOVE_TCP_M"): "Franka Hand finger position over the TCP (its drawing)",
    ("edge/control/obstacles.py", "FINGER_CLEAR_M"): "least finger gap to a neighbour at a grasp pose: a motion margin",
    ("edge/control/targets.py", "ROUND_ELONGATION"): "principal-sigma ratio below which a footprint has no heading",
    ("edge/devices/franky_robot.py", "MAX_WIDTH_M"): "Franka Hand maximum opening (datasheet)",
    ("edge/loops.py", "OBSERVE_FRAMES"): "frames an observe call waits for",
    ("edge/loops.py", "STATS_PERIOD_S"): "statistics publishing period",
    ("edge/spatial/components.py", "VOXEL_M"): "the paper's 1 mm component voxel",
    ("edge/spatial/components.py", "COMPONENTS_STILL_M"): "motion below which measured components are kept",
    ("edge/spatial/depth_bands.py", "_LOOP_SEGMENTS"): "loop unrolling count of a kernel",
    ("edge/spatial/frames.py", "HAND_BOX_CENTER_EE"): "Franka Hand's bounding box in the flange frame",
    ("edge/spatial/frames.py", "HAND_BOX_HALF_M"): "Franka Hand's bounding box in the flange frame",
    ("edge/spatial/labeling.py", "LABEL_MAX_CHARS"): "the wire's limit on a label",
    ("edge/spatial/labeling.py", "HOLE_CORE"): "fraction of a footprint's width searched for a hole: scale-free",
    ("edge/spatial/labeling.py", "HOLE_CORE_SPACINGS"): "least hole-test disc radius in sample spacings: a count",
    ("edge/spatial/labeling.py", "HOLE_CORE_MAX"): "largest hole-test disc radius as a fraction of the width: scale-free",
    ("edge/spatial/labeling.py", "SHADE_RANGE"): "range of shading (cube root of light) a colour name survives",
    ("edge/spatial/labeling.py", "ACHROMATIC_CHROMA"): "CIELAB chroma below which a colour name is achromatic",
    ("edge/spatial/labeling.py", "_LAB_BLACK"): "CIELAB's zero-light point on its cube-root branch (CIE formula)",
    ("edge/spatial/labeling.py", "_LAB_WEIGHTS"): "lightness weighted by half in colour naming distances",
    ("edge/spatial/labeling.py", "HOLE_EVIDENCE"): "expected points in the hole test's middle for a full-weight reading: a count",
    ("edge/spatial/labeling.py", "HOLE_STEP"): "a hole reading's even-odds point: half the middle empty, scale-free",
    ("edge/spatial/labeling.py", "HOLE_SOFT"): "the softness of that step, in the same scale-free reading",
    ("edge/spatial/labeling.py", "MAX_GRASP_WIDTH_M"): "Franka Hand maximum opening: what a held part must fit",
    ("edge/spatial/labeling.py", "ELONGATED"): "aspect ratio meant by 'long and narrow' (a word's meaning, scale-free)",
    ("edge/spatial/labeling.py", "RECT_ELONGATION"): "aspect ratio telling rectangular from square (scale-free)",
    ("edge/spatial/labeling.py", "SQUARE_FILL"): "hull fill telling a square from a circle (pi/4) or hexagon",
    ("edge/spatial/labeling.py", "COLOUR_SOFT"): "CIELAB distance scale of colour naming",
    ("edge/spatial/network.py", "TRUNCATED_VOTE"): "label vote weight of a border-cut segment",
    ("edge/spatial/network.py", "MIN_LABEL_VOTE"): "least label vote a segment casts",
    ("edge/spatial/partition.py", "_BITS"): "bit packing of element keys",
    ("edge/spatial/partition.py", "ELEMENT_KEY_BITS"): "bit packing of element keys",
    ("edge/spatial/partition.py", "ZONE_HYSTERESIS_M"): "zone boundary hysteresis",
    ("edge/spatial/partition.py", "_OFFSET"): "bit packing of element keys",
    ("edge/spatial/partition.py", "_MASK"): "bit packing of element keys",
    ("edge/spatial/registration.py", "_NEIGHBOURS_26"): "voxel neighbourhood stencil",
    ("edge/spatial/registration.py", "_NEIGHBOURS_6"): "voxel neighbourhood stencil",
    ("edge/spatial/scene_graph.py", "_TRIU"): "indices of a 3x3 upper triangle",
    ("edge/spatial/scene_graph.py", "THRESHOLDS"): "the paper's relation classes d_ij 2 / 3 / 6",
    ("edge/spatial/segments.py", "_DISCOVERY_STRIDE"): "pixel stride of segment discovery",
    ("edge/spatial/support.py", "PLANE_MAX_DEPTH_M"): "camera range searched for the support plane (a sensor range)",
    ("edge/spatial/support.py", "REFIT_EVERY"): "frames between support-plane refits",
    ("edge/spatial/support.py", "MIN_RANGE_SAMPLES"): "samples a range estimate needs",
    ("edge/spatial/support.py", "CLOSER_REFIT"): "range ratio that triggers a refit",
    ("edge/spatial/support.py", "FARTHER_REJECT"): "range ratio that rejects a plane",
    ("edge/spatial/support.py", "MIN_NORMAL_DOT"): "plane normal agreement",
    ("edge/spatial/support.py", "RANSAC_SEED"): "RNG seed",
    ("edge/spatial/synthetic.py", "T_EE_CAM"): "synthetic test frames' camera mount",
    ("edge/spatial/visibility.py", "BORDER_PX"): "image border band",
    ("edge/spatial/visibility.py", "OCCLUDER_NEARER_M"): "depth margin of an occluder (sensor noise scale)",
    ("edge/spatial/visibility.py", "OCCLUDED_RING_FRACTION"): "fraction of an occluded outline",
    ("edge/spatial/visibility.py", "HIDDEN_BEHIND_M"): "depth margin of a hidden object (sensor noise scale)",
    ("edge/spatial/warmup.py", "_SCENE"): "a synthetic scene that compiles the kernels at start-up",
    ("edge/spatial/warmup.py", "_BEHIND"): "a synthetic scene that compiles the kernels at start-up",
    ("edge/spatial/warmup.py", "_VIEWS"): "a synthetic scene that compiles the kernels at start-up",
    ("cloud/outcomes.py", "HELD_REACH_M"): "held-part reach the coarse/fine insert height allows for: a motion margin",
    ("cloud/outcomes.py", "OPEN_GRIPPER_M"): "gripper width read as open (Franka Hand)",
    ("cloud/parsing.py", "MAX_CALLS"): "calls accepted per answer",
    ("cloud/planner.py", "WORKSPACE_LOOKS"): "poses over the robot's workspace to look from",
    ("cloud/prompts.py", "IMAGE_TOKENS"): "token cost of an image",
    ("cloud/prompts.py", "MESSAGE_OVERHEAD_TOKENS"): "token cost of a message",
    ("cloud/sections.py", "NOMINAL_K"): "nominal intrinsics of the 2D-only ablation",
    ("cloud/store.py", "SCHEMA_VERSION"): "database schema version",
    ("cloud/store.py", "_ROW_CACHE"): "cache size",
    ("cloud/topology.py", "THRESHOLDS"): "the paper's relation classes d_ij 2 / 3 / 6",
    ("cloud/vlm/offline.py", "FLOOR_AGREEMENT_M"): "depth agreement of two jams read as one floor: a measurement tolerance",
    ("cloud/vlm/offline.py", "SAFE_CLEARANCE_M"): "height above an object coarse moves travel at: a motion margin",
    ("cloud/vlm/offline.py", "LOOK_OFFSETS_M"): "where to look from for a lost object: a search pattern",
    ("cloud/vlm/offline.py", "LOOK_AROUND_YAW_DEG"): "six wrist headings a hexagon apart: a viewing pattern",
    ("cloud/vlm/offline.py", "LOOK_STANDOFF_M"): "camera height over a part while looking round it: a viewing margin",
    ("cloud/vlm/offline.py", "ROUND_ELONGATION"): "principal-sigma ratio below which a footprint has no heading",
    ("cloud/vlm/offline.py", "LONG_ELONGATION"): "principal-sigma ratio above which a part is long (scale-free)",
    ("cloud/vlm/offline.py", "WRIST_VIEW_RATIO"): "the wrist camera's field of view (a sensor property)",
    ("cloud/vlm/offline.py", "SURVEY_MARGIN"): "view width over a target's length when surveying it: a viewing margin",
    ("cloud/vlm/offline.py", "SURVEY_STANDOFF_RANGE_M"): "heights the near zone covers: a sensor range",
    ("cloud/vlm/offline.py", "PICK_VIEW_MAX_M"): "highest pick approach the fine grasp follows from (planner tau_m)",
    ("cloud/vlm/offline.py", "PICK_STANDOFF_M"): "pick approach height over a part's top: a motion margin",
    ("cloud/vlm/offline.py", "INSERT_APPROACH_M"): "held tip's height over the entry after coarse insert: a motion margin",
    ("cloud/vlm/offline.py", "QUARTER_TURN_DEG"): "a quarter turn (geometry, not a part)",
    ("cloud/vlm/offline.py", "HALF_TURN_DEG"): "a half turn (geometry, not a part)",
    ("cloud/vlm/offline.py", "MAX_DEPTH_M"): "the catalogue's deepest insertion",
    ("cloud/vlm/offline.py", "FLOOR_MARGIN_M"): "an unmeasured floor's least height over the envelope bottom: a bound",
    ("cloud/vlm/offline.py", "SYMMETRY_DEG"): "the turn mapping each shape class's cross-section onto itself (geometry)",
    ("cloud/vlm/offline.py", "UNKNOWN_SYMMETRY_DEG"): "the finest of those turns, for an unnamed cross-section",
    ("cloud/vlm/offline.py", "YAW_STEPS_PER_PERIOD"): "yaw steps per symmetry turn: a search resolution",
    ("cloud/vlm/offline.py", "KEYED_SWEEP_DEG"): "yaw steps spanning the perception error of a measured keyway",
    ("cloud/vlm/offline.py", "RELEASE_CALLS"): "open to the Franka hand's full 8 cm and back off 10 cm: robot motion margins",
    ("cloud/vlm/offline.py", "LOOKS_PER_ANSWER"): "headings asked for per answer: planning cadence, not a part",
    ("edge/control/config.py", "FR3_CARTESIAN_LIMITS"): "the FR3 datasheet's Cartesian speed, acceleration, jerk",
    ("edge/control/config.py", "SIM_DYNAMICS_FACTOR"): "the sim's fraction of the FR3 limits for coarse motion",
    ("cloud/answer_schema.py", "REASON_CHARS"): "length of the reason a strict answer carries (logged only)",
    ("cloud/robot_desk.py", "CLAIM_PERIOD_S"): "how often a worker without a robot's lease asks for it again",
}

# (module, string) -> reason
CATEGORY_NAMES: dict[tuple[str, str], str] = {
    ("cloud/decompose.py", "plug"): "SYNONYMS: a word table mapping nouns to canonical categories",
    ("cloud/decompose.py", "receptacle"): "SYNONYMS / TARGET_CATEGORIES: the canonical category vocabulary",
    ("cloud/decompose.py", "slot"): "SYNONYMS / TARGET_CATEGORIES: the canonical category vocabulary",
    ("cloud/decompose.py", "truss_bar"): "SYNONYMS: the canonical category vocabulary",
    ("cloud/decompose.py", "connector"): "SYNONYMS: a word table",
    ("cloud/decompose.py", "socket"): "SYNONYMS: a word table",
    ("cloud/decompose.py", "jack"): "SYNONYMS: a word table",
    ("cloud/decompose.py", "bar"): "SYNONYMS: a word table",
    ("cloud/decompose.py", "truss"): "SYNONYMS: a word table",
    ("cloud/decompose.py", "beam"): "SYNONYMS: a word table",
    ("cloud/decompose.py", "rod"): "SYNONYMS: a word table",
    ("cloud/decompose.py", "funnel"): "SYNONYMS: a word table",
    ("cloud/decompose.py", "groove"): "SYNONYMS: a word table",
    ("edge/control/fine.py", "slot"): "a search pattern's name (the line search a slot's guides call for)",
    ("edge/control/targets.py", "slot"): "Component.kind: a measured opening's kind, not a part category",
    ("edge/spatial/components.py", "slot"): "Component.kind: a measured opening's kind, not a part category",
    ("edge/spatial/components.py", "bore"): "Component.kind: a measured opening's kind, not a part category",
    ("cloud/vlm/offline.py", "slot"): "Component.kind: the slot search for a measured slot opening, not a category",
}

# (module, function) -> (numbers, reason)
INLINE: dict[tuple[str, str], tuple[frozenset[float], str]] = {
    ("edge/spatial/labeling.py", "footprint_form"): (
        frozenset({0.25, 3.0, 8}), "top band a quarter of the height span; least points for a hull / hole test"),
    ("edge/spatial/labeling.py", "_sig"): (frozenset({30.0}), "overflow guard of exp"),
    ("edge/spatial/labeling.py", "_shape_scores"): (frozenset({0.03, 0.1}), "softness of the shape-word sigmoids"),
    ("edge/spatial/labeling.py", "__init__"): (frozenset({0.15, 0.1}), "acceptance score and single-cue floor"),
    ("edge/spatial/labeling.py", "_score"): (
        frozenset({0.003, 0.01, 0.02, 0.05, 0.2, 0.3, 30.0, 4.0, 0.6, 0.08}),
        "sigmoid softness (gripper-width 3 mm, aspect 0.3), a pin's top under 0.6 of its footprint, "
        "colour-score floor, position scale among "
        "parts in view (2 cm) and alone (5 cm), relative-size gain; no part size"),
    ("cloud/decompose.py", "decompose_messages"): (frozenset(), "rounding digits"),
    ("cloud/vlm/offline.py", "_relations"): (frozenset({3, 6}), "the paper's relation classes"),
    ("cloud/vlm/offline.py", "_looks"): (frozenset({0.3, 0.2}), "look speed and the hold that lets a view fold"),
    ("cloud/vlm/offline.py", "_survey"): (
        frozenset({0.1, 0.3, 0.6, 0.9, 1.2, 90.0}),
        "workspace clamps, mid-zone look height 30 cm, speeds, a quarter turn to put a long axis across"),
    ("cloud/vlm/offline.py", "_coarse"): (
        frozenset({0.1, 0.15, 0.25, 0.3, 0.4, 0.6, 0.9, 1.2, 180}),
        "workspace clamps, look heights over a lost object, speeds"),
    ("cloud/vlm/offline.py", "_fine_pick"): (
        frozenset({0.003, 0.005, 0.05, 0.06, 0.075, 0.078, 0.08, 0.3, 5.0, 10.0, 20.0, 70.0, 180}),
        "gripper range 0-8 cm (widths read as closed-on-nothing / wide open), forces 20 +10 N up to 70 N, "
        "lift and retreat 5-6 cm: robot limits and motion margins; the width is the envelope's"),
    ("cloud/vlm/offline.py", "_fine_insert"): (
        frozenset({0.0005, 0.001, 0.002, 0.004, 0.006, 0.01, 0.4, 0.8, 1.5, 5, 15.0, 40.0}),
        "catalogue limits (search radius 6 mm, offsets 1 cm, force 40 N), a 2 mm first spiral "
        "widened x1.5, forces 15 +5 N: search and force limits; the depth is the scene's (_insert_depth)"),
    ("cloud/vlm/offline.py", "_insert_depth"): (frozenset({0.001}), "the catalogue's shallowest insertion"),
    ("cloud/vlm/offline.py", "_decompose"): (frozenset({0.0001}), "placeholder covariance of a decomposition scene"),
    ("edge/control/targets.py", "grasp_height"): (
        frozenset({0.005, 0.015, 0.33}), "finger pad margins: grasp a third of the way down, 5-15 mm clear"),
    ("edge/control/targets.py", "tcp_down"): (frozenset(), "matrix indices"),
    ("edge/control/targets.py", "open_width"): (frozenset({0.04}), "the fingers open at least 4 cm: a motion margin"),
}


def _docstrings(tree: ast.AST) -> set[int]:
    out: set[int] = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list):
            for stmt in body:
                if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str):
                    out.add(id(stmt.value))
    return out


def _numbers(node: ast.AST) -> list[float]:
    out: list[float] = []
    for n in ast.walk(node):
        if isinstance(n, ast.UnaryOp) and isinstance(n.op, ast.USub) and isinstance(n.operand, ast.Constant):
            continue  # the operand is visited on its own
        if isinstance(n, ast.Constant) and isinstance(n.value, int | float) and not isinstance(n.value, bool):
            out.append(n.value)
    return out


def findings(module: str, source: str) -> list[str]:
    """Every number and category name in ``source`` (the module at ``module``) not on an allow-list."""
    tree = ast.parse(source)
    out: list[str] = []
    for stmt in tree.body:
        target = stmt.targets[0] if isinstance(stmt, ast.Assign) else stmt.target if isinstance(stmt, ast.AnnAssign) else None
        value = stmt.value if isinstance(stmt, ast.Assign | ast.AnnAssign) else None
        if isinstance(target, ast.Name) and target.id.lstrip("_").isupper() and value is not None and _numbers(value):
            if (module, target.id) not in CONSTANTS:
                out.append(f"{module}: constant {target.id} = {ast.unparse(value)[:60]}")
    docs = _docstrings(tree)
    for node in ast.walk(tree):
        if (isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs
                and node.value in NAMES and (module, node.value) not in CATEGORY_NAMES):
            out.append(f"{module}:{node.lineno}: category name {node.value!r}")
    if module in PART_MODULES:
        for fn in ast.walk(tree):
            if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                allowed = INLINE.get((module, fn.name), (frozenset(), ""))[0]
                inner = {id(n) for f in ast.walk(fn) if f is not fn and isinstance(f, ast.FunctionDef)
                         for n in ast.walk(f)}
                for n in ast.walk(fn):
                    if id(n) in inner or not isinstance(n, ast.Constant):
                        continue
                    v = n.value
                    if isinstance(v, int | float) and not isinstance(v, bool) and v not in TRIVIAL and v not in allowed:
                        out.append(f"{module}:{n.lineno}: number {v} in {fn.name}")
    return out


def _modules() -> list[tuple[str, str]]:
    return [(p.relative_to(ROOT).as_posix(), p.read_text()) for root in SCANNED for p in sorted((ROOT / root).rglob("*.py"))]


def test_walk_reaches_the_part_modules() -> None:
    names = {m for m, _ in _modules()}
    assert set(PART_MODULES) <= names
    assert len(names) > 40


def test_no_unjustified_part_constants() -> None:
    found = [f for m, src in _modules() for f in findings(m, src)]
    assert not found, "part-specific constants (justify in tests/test_no_task_constants.py or remove):\n" + "\n".join(found)


def test_allow_list_has_no_stale_entries() -> None:
    """An allow-list entry whose constant is gone is removed with it (so TODOs are current)."""
    sources = dict(_modules())
    stale = [k for k in CONSTANTS if k[0] not in sources or not re.search(rf"^{k[1]}\s*[:=]", sources[k[0]], re.M)]
    stale += [k for k in CATEGORY_NAMES if k[0] not in sources or f'"{k[1]}"' not in sources[k[0]]]
    assert not stale, stale


def _todos() -> list[str]:
    return sorted([f"{m}: {c}" for (m, c), why in CONSTANTS.items() if why.startswith("TODO")]
                  + [f"{m}: {c!r}" for (m, c), why in CATEGORY_NAMES.items() if why.startswith("TODO")]
                  + [f"{m}: numbers in {f}" for (m, f), (_, why) in INLINE.items() if why.startswith("TODO")])


def test_no_part_constant_is_left() -> None:
    """Every allow-list entry is general: a TODO is a part-specific constant still there (when the last goes,
    this test passes, and strict xfail makes that a failure until the mark is removed)."""
    assert _todos() == []


def test_a_new_part_constant_fails() -> None:
    """The check catches the kinds of line it is for."""
    src = ('SLOT_DEPTH_M = 0.014\n'
           'def depth(cat):\n    return 0.009 if cat == "peg" else 0.0\n')
    found = findings("cloud/vlm/offline.py", src)
    assert any("SLOT_DEPTH_M" in f for f in found)
    assert any("'peg'" in f for f in found)
    assert any("number 0.009" in f for f in found)
    assert findings("cloud/vlm/offline.py", 'def f():\n    """A plug: 0.014."""\n    return 1\n') == []
