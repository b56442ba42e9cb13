"""The action-function catalogue: the ROS-style functions a VLM may call.

One table, shared by the cloud (prompts list the functions with their bounds,
the parser validates against them) and the edge (safety re-validates before
anything moves). All lengths are metres in the robot base frame, angles are
degrees where the name says ``_deg``, forces newtons, speeds a fraction of the
configured cap. Bump ``CATALOG_VERSION`` on any change that alters a call's meaning.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from progvlm.common.errors import ArgumentError, BoundsError, UnknownFunctionError
from progvlm.common.limits import Limits
from progvlm.common.messages import ActionCall, ArgValue

CATALOG_VERSION = "1.2"

ArgType = Literal["float", "int", "bool", "str", "object_id"]


@dataclass(frozen=True)
class ArgSpec:
    name: str
    type: ArgType
    description: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    default: ArgValue | None = None
    choices: tuple[str, ...] = ()

    @property
    def required(self) -> bool:
        return self.default is None

    def check(self, fn: str, value: Any) -> ArgValue:
        where = f"{fn}({self.name}=...)"
        if self.type in ("int", "object_id"):
            if isinstance(value, bool) or not isinstance(value, int | float) or float(value) != int(value):
                raise ArgumentError(f"{where}: expected an integer, got {value!r}")
            value = int(value)
        elif self.type == "float":
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ArgumentError(f"{where}: expected a number, got {value!r}")
            value = float(value)
            if not math.isfinite(value):
                raise ArgumentError(f"{where}: must be finite, got {value!r}")
        elif self.type == "bool":
            if not isinstance(value, bool):
                raise ArgumentError(f"{where}: expected true or false, got {value!r}")
            return value
        elif self.type == "str":
            if not isinstance(value, str):
                raise ArgumentError(f"{where}: expected a string, got {value!r}")
            if self.choices and value not in self.choices:
                raise ArgumentError(f"{where}: {value!r} is not one of {', '.join(self.choices)}")
            return value
        if self.type == "object_id" and value < 0:
            raise ArgumentError(f"{where}: object ids are non-negative, got {value}")
        number: int | float = value
        if (self.lo is not None and number < self.lo) or (self.hi is not None and number > self.hi):
            raise BoundsError(f"{where}: {number} {self.unit} is outside [{self.lo}, {self.hi}] {self.unit}".rstrip())
        return number

    def narrowed(self, lo: float | None, hi: float | None) -> ArgSpec:
        """This argument with its interval intersected with ``[lo, hi]``; a float default is moved inside."""
        new_lo = self.lo if lo is None else lo if self.lo is None else max(self.lo, lo)
        new_hi = self.hi if hi is None else hi if self.hi is None else min(self.hi, hi)
        default = self.default
        if isinstance(default, float) and new_lo is not None and new_hi is not None and new_lo <= new_hi:
            default = min(max(default, new_lo), new_hi)
        return replace(self, lo=new_lo, hi=new_hi, default=default)

    def json_schema(self) -> dict[str, Any]:
        kind = {"float": "number", "int": "integer", "object_id": "integer", "bool": "boolean", "str": "string"}
        desc = self.description + (f" [{self.unit}]" if self.unit else "")
        out: dict[str, Any] = {"type": kind[self.type], "description": desc}
        if self.lo is not None:
            out["minimum"] = self.lo
        if self.hi is not None:
            out["maximum"] = self.hi
        if self.choices:
            out["enum"] = list(self.choices)
        if self.default is not None:
            out["default"] = self.default
        return out


@dataclass(frozen=True)
class FunctionSpec:
    name: str
    description: str
    args: tuple[ArgSpec, ...] = ()
    modes: frozenset[str] = field(default_factory=lambda: frozenset({"coarse", "fine"}))
    moves: bool = True
    """False for calls that never move the arm (observe)."""

    def arg(self, name: str) -> ArgSpec:
        for spec in self.args:
            if spec.name == name:
                return spec
        raise KeyError(name)

    def signature(self) -> str:
        """One line for prompts: ``insert(target_id:int, depth:float[0.001,0.15] m=...)``."""
        parts = []
        for a in self.args:
            rng = f"[{a.lo:g},{a.hi:g}]" if a.lo is not None and a.hi is not None else ""
            ch = "{" + "|".join(a.choices) + "}" if a.choices else ""
            dflt = f"={a.default}" if a.default is not None else ""
            parts.append(f"{a.name}:{a.type}{rng}{ch}{(' ' + a.unit) if a.unit else ''}{dflt}")
        return f"{self.name}({', '.join(parts)})  # {self.description}"

    def tool_schema(self) -> dict[str, Any]:
        """OpenAI-style tool definition (litellm passes it to any provider)."""
        return {
            "type": "function",
            "function": {
                "name": self.name,
                "description": self.description,
                "parameters": {
                    "type": "object",
                    "properties": {a.name: a.json_schema() for a in self.args},
                    "required": [a.name for a in self.args if a.required],
                    "additionalProperties": False,
                },
            },
        }


def _f(name: str, desc: str, unit: str, lo: float, hi: float, default: float | None = None) -> ArgSpec:
    return ArgSpec(name, "float", desc, unit, lo, hi, default)


_SPEED = _f("speed", "fraction of the speed cap", "", 0.05, 1.0, 0.5)
_OBJ = ArgSpec("object_id", "object_id", "scene-graph object id")
_TARGET = ArgSpec("target_id", "object_id", "scene-graph id of the receptacle or slot")

FUNCTIONS: tuple[FunctionSpec, ...] = (
    FunctionSpec(
        "move_to",
        "move the gripper (pointing down) to a base-frame position and yaw, avoiding obstacles",
        (_f("x", "x", "m", -0.9, 0.9), _f("y", "y", "m", -0.9, 0.9), _f("z", "z", "m", -0.1, 1.2),
         _f("yaw_deg", "gripper yaw about base z", "deg", -180.0, 180.0, 0.0), _SPEED),
        modes=frozenset({"coarse"}),
    ),
    FunctionSpec(
        "move_linear",
        "straight-line Cartesian move of the gripper by an offset, orientation kept",
        (_f("dx", "offset x", "m", -0.3, 0.3, 0.0), _f("dy", "offset y", "m", -0.3, 0.3, 0.0),
         _f("dz", "offset z", "m", -0.3, 0.3, 0.0), _SPEED),
    ),
    FunctionSpec(
        "approach",
        "move above an object at a standoff, aligned to its grasp or insertion axis",
        (_OBJ, _f("standoff", "height above the object's top", "m", 0.0, 0.3, 0.05),
         _f("yaw_deg", "extra yaw about the approach axis", "deg", -180.0, 180.0, 0.0), _SPEED),
    ),
    FunctionSpec(
        "look_at",
        "hover the wrist camera over an object to measure it up close (its bore, keyway, slot or key rib); "
        "the camera sits off the tool axis, so each yaw sees a different side",
        (_TARGET, _f("standoff", "height above the target's top", "m", 0.05, 0.3, 0.2),
         _f("yaw_deg", "wrist heading about the vertical: from base +x if the object is round (each "
                       "heading sees another side), else from its narrow side", "deg", -180.0, 180.0, 0.0), _SPEED),
    ),
    FunctionSpec(
        "grasp",
        "descend onto an object, close the gripper with a force, verify by finger width and force, lift",
        (_OBJ, _f("width", "expected object width at the grasp", "m", 0.0, 0.08, 0.0),
         _f("force", "grasp force", "N", 5.0, 70.0, 20.0),
         _f("yaw_deg", "extra yaw of the grasp", "deg", -180.0, 180.0, 0.0),
         _f("lift", "lift after grasping", "m", 0.0, 0.2, 0.06)),
    ),
    FunctionSpec("release", "open the gripper", (_f("width", "opening", "m", 0.0, 0.08, 0.08),)),
    FunctionSpec(
        "align",
        "above a target, align the held object's axis and key with the target's axis and key direction",
        (_TARGET, _f("standoff", "height of the held object's tip above the target's entry", "m", 0.002, 0.15, 0.02),
         _f("offset_x", "lateral correction x", "m", -0.01, 0.01, 0.0),
         _f("offset_y", "lateral correction y", "m", -0.01, 0.01, 0.0),
         _f("yaw_offset_deg", "key yaw correction", "deg", -180.0, 180.0, 0.0)),
        modes=frozenset({"fine"}),
    ),
    FunctionSpec(
        "insert",
        "force-guarded insertion: approach until contact, search for the entry, insert compliantly, back off on jam",
        (_TARGET, _f("depth", "insertion depth past the entry", "m", 0.001, 0.15),
         _f("max_force", "axial force limit", "N", 1.0, 40.0, 15.0),
         ArgSpec("search", "str", "entry search pattern", choices=("none", "spiral", "lateral", "slot", "twist"),
                 default="spiral"),
         _f("search_radius", "largest search offset", "m", 0.0, 0.006, 0.002),
         _f("twist_deg", "largest turn about the insertion axis of the twist search", "deg", 0.0, 180.0, 30.0),
         _f("offset_x", "lateral correction x", "m", -0.01, 0.01, 0.0),
         _f("offset_y", "lateral correction y", "m", -0.01, 0.01, 0.0),
         _f("yaw_offset_deg", "key yaw correction", "deg", -180.0, 180.0, 0.0)),
        modes=frozenset({"fine"}),
    ),
    FunctionSpec("retreat", "move the gripper straight up", (_f("dz", "distance up", "m", 0.0, 0.3, 0.08), _SPEED)),
    FunctionSpec("observe", "hold still and re-observe the scene", (_f("hold_s", "hold time", "s", 0.0, 2.0, 0.2),),
                 moves=False),
)
CATALOG: dict[str, FunctionSpec] = {f.name: f for f in FUNCTIONS}


@functools.lru_cache(maxsize=16)
def _bounded_functions(limits: Limits) -> tuple[FunctionSpec, ...]:
    intervals = limits.intervals()
    out = []
    for f in FUNCTIONS:
        args = tuple(a.narrowed(*intervals[(f.name, a.name)]) if (f.name, a.name) in intervals else a for a in f.args)
        out.append(replace(f, args=args))
    return tuple(out)


def functions(limits: Limits | None = None) -> tuple[FunctionSpec, ...]:
    """The catalogue, with every argument the edge limits narrowed to its limits (None: catalogue bounds only)."""
    return FUNCTIONS if limits is None else _bounded_functions(limits)


@dataclass(frozen=True)
class ValidatedCall:
    """A call whose arguments are typed, in bounds, and completed with defaults."""

    name: str
    args: dict[str, ArgValue]

    @property
    def spec(self) -> FunctionSpec:
        return CATALOG[self.name]

    def number(self, name: str, default: float | None = None) -> float:
        """Argument ``name`` as a float (a catalogue ``float`` or ``int``), or ``default`` if it is absent."""
        value = self.args[name] if default is None else self.args.get(name, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ArgumentError(f"{self.name}({name}=...): expected a number, got {value!r}")
        return float(value)

    def integer(self, name: str) -> int:
        """Argument ``name`` as an int (a catalogue ``int`` or ``object_id``)."""
        value = self.args[name]
        if isinstance(value, bool) or not isinstance(value, int):
            raise ArgumentError(f"{self.name}({name}=...): expected an integer, got {value!r}")
        return value

    def text(self, name: str) -> str:
        """Argument ``name`` as a string (a catalogue ``str``)."""
        value = self.args[name]
        if not isinstance(value, str):
            raise ArgumentError(f"{self.name}({name}=...): expected a string, got {value!r}")
        return value

    def to_call(self) -> ActionCall:
        return ActionCall(name=self.name, args=dict(self.args))


def validate_call(call: ActionCall | dict[str, Any], mode: str | None = None,
                  limits: Limits | None = None) -> ValidatedCall:
    """Check a call against the catalogue (narrowed to ``limits`` when given); raise a typed
    :class:`ActionError` naming the fault (:class:`BoundsError` for a value outside its interval)."""
    name = call.name if isinstance(call, ActionCall) else call.get("name")
    args = call.args if isinstance(call, ActionCall) else call.get("args", {})
    if not isinstance(name, str) or name not in CATALOG:
        raise UnknownFunctionError(f"unknown function {str(name)[:40]!r}. Available: {', '.join(CATALOG)}")
    spec = CATALOG[name] if limits is None else next(f for f in _bounded_functions(limits) if f.name == name)
    if mode is not None and mode not in spec.modes:
        raise UnknownFunctionError(f"{name} is not available in {mode} mode (only {', '.join(sorted(spec.modes))})")
    if not isinstance(args, dict):
        raise ArgumentError(f"{name}: args must be a map, got {type(args).__name__}")
    known = {a.name for a in spec.args}
    extra = set(args) - known
    if extra:
        shown = sorted(str(k)[:32] for k in extra)[:8]
        raise ArgumentError(f"{name}: unknown argument(s) {shown}; takes {sorted(known) or 'none'}")
    out: dict[str, ArgValue] = {}
    for a in spec.args:
        if a.name in args:
            out[a.name] = a.check(name, args[a.name])
        elif a.default is not None:
            out[a.name] = a.default
        else:
            raise ArgumentError(f"{name}: missing required argument {a.name!r}")
    return ValidatedCall(name, out)


def prompt_catalogue(limits: Limits | None = None) -> str:
    """The catalogue as prompt text: version and one signature line per function, bounded by ``limits``."""
    lines = [f"# action catalogue v{CATALOG_VERSION} (units: m, N, deg; base frame, z up)"]
    if limits is not None:
        lines.append(f"# speed=1.0 is {limits.max_speed_mps:g} m/s at the tool")
    lines += [f.signature() for f in functions(limits)]
    return "\n".join(lines)


def tool_schemas(mode: str | None = None, limits: Limits | None = None) -> list[dict[str, Any]]:
    return [f.tool_schema() for f in functions(limits) if mode is None or mode in f.modes]
