"""Mission file (YAML text) -> ``Mission``, rejecting the whole file with every problem found.

The YAML is composed into nodes with ``yaml.SafeLoader`` and the mission is built from those
nodes, so every value keeps its line, and duplicate keys (which SafeLoader silently accepts)
are detected. Only scalar nodes are ever turned into Python values, so nothing in a file can
instantiate objects. Problems of form (types, units, signs, references, unknown keys, step
order) are found here; whether the vehicle can fly the mission is ``envelope.validate``'s job.
"""

from __future__ import annotations

import dataclasses
import datetime
import difflib
import math
from types import MappingProxyType
from typing import Any, Callable

import yaml
from yaml.constructor import SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from companion.config_file import ConfigError, read_text_file

from .limits import MAX_DESCRIPTION_CHARS, MAX_DURATION_S, MAX_LAPS, MAX_MISSION_BYTES, MAX_NAME_CHARS, MAX_NAMED, MAX_STEPS
from .schema import (
    DEFAULT_APPROACH_HEIGHT_M,
    DEFAULT_DESCEND_SPEED_M_S,
    DEFAULT_GRASP_HOLD_S,
    DEFAULT_RELEASE_HOLD_S,
    FORMAT,
    STEP_KINDS,
    VERSION,
    Circle,
    Direction,
    FoldPreset,
    Gap,
    Goto,
    Grasp,
    Hover,
    Land,
    Mission,
    MissionDefaults,
    MissionError,
    MissionObject,
    MissionRejected,
    Morph,
    Release,
    SourceMap,
    SourceRef,
    Step,
    Takeoff,
    TraverseGap,
)

_MAP_TAG = "tag:yaml.org,2002:map"
_SEQ_TAG = "tag:yaml.org,2002:seq"
_STR_TAG = "tag:yaml.org,2002:str"
_MERGE_TAG = "tag:yaml.org,2002:merge"

TOP_KEYS = ("format", "version", "name", "description", "defaults", "objects", "gaps", "steps")
DEFAULT_KEYS = ("speed_m_s", "accel_m_s2", "vertical_speed_m_s", "land_speed_m_s", "yaw_deg", "fold_rate_deg_s")
OBJECT_KEYS = ("position_m", "size_m")
GAP_KEYS = ("centre_m", "width_m", "height_m", "normal_deg", "wall_thickness_m")
COMMON_STEP_KEYS = ("kind", "at_s")
STEP_KEYS: dict[str, tuple[str, ...]] = {
    "takeoff": ("altitude_m", "speed_m_s"),
    "goto": ("position_m", "speed_m_s", "accel_m_s2", "yaw_deg"),
    "hover": ("duration_s", "position_m"),
    "morph": ("fold_deg", "servo_deg", "rate_deg_s", "parallel"),
    "circle": ("centre_m", "altitude_m", "radius_m", "period_s", "laps", "direction", "start_phase_deg"),
    "grasp": ("object", "approach_height_m", "descend_speed_m_s", "hold_s"),
    "release": ("hold_s",),
    "traverse_gap": ("gap", "margin_m"),
    "land": ("speed_m_s",),
}
_MASS_WORDS = ("mass", "mass_kg", "mass_g", "weight", "weight_kg", "weight_g", "weight_n")
_MISSING = object()

Pairs = dict[str, tuple[Node, Node]]


def read_mission_file(path: str) -> str:
    """The text of mission file ``path``: at most MAX_MISSION_BYTES, UTF-8. Raises ``MissionRejected``
    with one error (cannot read, too large, not UTF-8 at line / byte offset) otherwise."""
    try:
        return read_text_file(path, MAX_MISSION_BYTES, "MAX_MISSION_BYTES")
    except ConfigError as exc:
        raise MissionRejected((MissionError(str(path), exc.line or None, "", exc.message),)) from None


def load_mission(text: str, filename: str = "<mission>") -> Mission:
    """Parse mission YAML ``text``; raise ``MissionRejected`` listing every problem found."""
    mission, errors = parse_mission(text, filename)
    if errors or mission is None:
        raise MissionRejected(errors)
    return mission


def parse_mission(text: str, filename: str = "<mission>") -> tuple[Mission | None, tuple[MissionError, ...]]:
    """Parse as much of ``text`` as possible: (mission of the well-formed parts or None, errors).

    With errors, the mission holds only the steps that had none; it is for reporting (so that
    envelope problems can be listed alongside format problems) and must never be flown.
    """
    if len(text) > MAX_MISSION_BYTES // 4 and len(text.encode("utf-8", "surrogatepass")) > MAX_MISSION_BYTES:
        return None, (MissionError(filename, None, "", f"larger than the limit of {MAX_MISSION_BYTES} bytes "
                                   "(MAX_MISSION_BYTES)"),)
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        detail = exc.problem or "syntax error"
        if exc.context:
            at = f" (line {exc.context_mark.line + 1})" if exc.context_mark else ""
            detail = f"{exc.context}{at}: {detail}"
        return None, (MissionError(filename, mark.line + 1 if mark else None, "", f"invalid YAML: {detail}"),)
    except yaml.reader.ReaderError as exc:  # characters that YAML does not allow
        line = text.count("\n", 0, exc.position) + 1 if isinstance(exc.position, int) else None
        char = f" #x{exc.character:04x}" if isinstance(exc.character, int) else ""
        return None, (MissionError(filename, line, "", f"invalid YAML: character{char} is not allowed "
                                   f"({exc.reason})"),)
    except yaml.YAMLError as exc:
        return None, (MissionError(filename, None, "", f"invalid YAML: {exc}"),)
    except RecursionError:
        return None, (MissionError(filename, None, "", "invalid YAML: nested too deeply"),)
    if root is None:
        return None, (MissionError(filename, 1, "", "the file is empty; expected a mission"),)
    reader = _Reader(filename)
    try:
        mission = reader.mission(root)
    except RecursionError:  # only a very long chain of merge keys gets here
        return None, (MissionError(filename, None, "", "merge keys ('<<') nested too deeply"),)
    return mission, tuple(sorted(reader.errors, key=lambda e: e.line or 0))


def _describe(value: Any) -> str:
    """How a wrongly typed value is named in a message."""
    if value is _MISSING:
        return "an unreadable value"
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, (int, float)):
        return _short(f"the number {value:g}" if isinstance(value, float) else f"the number {value}")
    if isinstance(value, str):
        return f"the text {_short(value)}"
    if isinstance(value, (datetime.date, datetime.datetime)):
        return f"a date ({value})"
    return f"a value of type {type(value).__name__}"


def _short(text: str, limit: int = 40) -> str:
    """``repr(text)``, cut to about ``limit`` characters for messages."""
    return repr(text) if len(text) <= limit else repr(text[:limit]) + "..."


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _rad(deg: float | None) -> float | None:
    return None if deg is None else math.radians(deg)


class _Reader:
    """Builds a Mission from YAML nodes, collecting errors and the source of every value.

    Mission paths (keys of the SourceMap) use the file's key names and index ``steps`` by the
    position in ``Mission.steps``; the recorded ``SourceRef.field`` is the path in the file.
    """

    def __init__(self, filename: str) -> None:
        self.file = filename
        self.errors: list[MissionError] = []
        self.refs: dict[str, SourceRef] = {}
        self._constructor = SafeConstructor()
        self.defaults = MissionDefaults()
        self.default_refs: dict[str, SourceRef] = {}
        self.objects: dict[str, MissionObject | None] = {}
        self.gaps: dict[str, Gap | None] = {}

    # ---------------------------------------------------------------- primitives

    def error(self, where: Node | int | None, path: str, message: str) -> None:
        """Record a problem at a node's line (or at a line number)."""
        line = where.start_mark.line + 1 if isinstance(where, Node) else where
        self.errors.append(MissionError(self.file, line, path, message))

    def note(self, key: str, path: str, node: Node, implicit: bool = False) -> None:
        """Record that mission path ``key`` comes from file path ``path``, written at ``node``."""
        self.refs[key] = SourceRef(path, node.start_mark.line + 1, implicit)

    def construct(self, node: Node) -> Any:
        """Python value of a scalar node; raises whatever the constructor raises."""
        return self._constructor.construct_object(node, deep=True)

    def shown(self, node: Node) -> str:
        """A short description of what a node holds, for 'expected X, got Y' messages."""
        if isinstance(node, MappingNode):
            return "a mapping"
        if isinstance(node, SequenceNode):
            return "a list"
        try:
            return _describe(self.construct(node))
        except Exception:  # noqa: BLE001 - only for a message
            return f"the value {_short(node.value)}"

    def scalar(self, node: Node, path: str) -> Any:
        """The Python value of a scalar node, or _MISSING (with an error) if there is none."""
        if not isinstance(node, ScalarNode):
            self.error(node, path, f"expected a single value, got {self.shown(node)}")
            return _MISSING
        try:
            return self.construct(node)
        except Exception as exc:  # noqa: BLE001 - any constructor failure is a problem of the file
            self.error(node, path, f"cannot read this value: {getattr(exc, 'problem', None) or exc}")
            return _MISSING

    def number(self, node: Node, path: str, *, low: float | None = None, strict: bool = False,
               why: str = "", high: float | None = None, limit: str = "", unit: str = "") -> float | None:
        """A finite number (int or float, never bool), >= low (> low if strict) when low is given,
        <= high (the limit named ``limit``) when high is given."""
        value = self.scalar(node, path)
        if value is _MISSING:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            hint = ""
            if isinstance(value, str):
                try:
                    float(value)
                    hint = " (YAML reads this as text; write numbers unquoted with a '.', e.g. 1000.0 or 1.0e+3)"
                except ValueError:
                    pass
            self.error(node, path, f"expected a number, got {_describe(value)}{hint}")
            return None
        try:
            number = float(value)
        except OverflowError:
            self.error(node, path, "expected a finite number, got one too large for a float")
            return None
        if not math.isfinite(number):
            self.error(node, path, f"expected a finite number, got {node.value[:40]}")
            return None
        if low is not None and (number <= low if strict else number < low):
            reason = f"; {why}" if why else ""
            self.error(node, path, f"must be {'>' if strict else '>='} {low:g}, got {number:g}{reason}")
            return None
        if high is not None and number > high:
            self.error(node, path, f"must be at most {high:g}{unit} ({limit}), got {number:g}")
            return None
        return number

    def positive(self, node: Node, path: str) -> float | None:
        """A number > 0."""
        return self.number(node, path, low=0.0, strict=True)

    def nonnegative(self, node: Node, path: str) -> float | None:
        """A number >= 0."""
        return self.number(node, path, low=0.0)

    def duration(self, node: Node, path: str) -> float | None:
        """A time span in seconds, >= 0."""
        return self.number(node, path, low=0.0, why="a duration cannot be negative", high=MAX_DURATION_S,
                           limit="MAX_DURATION_S", unit=" s")

    def text(self, node: Node, path: str, *, allow_empty: bool = False, max_chars: int = MAX_NAME_CHARS,
             limit: str = "MAX_NAME_CHARS") -> str | None:
        """A string value of at most ``max_chars`` characters (the limit named ``limit``)."""
        value = self.scalar(node, path)
        if value is _MISSING:
            return None
        if not isinstance(value, str):
            self.error(node, path, f"expected text, got {_describe(value)}")
            return None
        if not allow_empty and not value.strip():
            self.error(node, path, "must not be empty")
            return None
        if len(value) > max_chars:
            self.error(node, path, f"{len(value)} characters; at most {max_chars} ({limit})")
            return None
        return value

    def boolean(self, node: Node, path: str) -> bool | None:
        """true or false."""
        value = self.scalar(node, path)
        if value is _MISSING:
            return None
        if not isinstance(value, bool):
            self.error(node, path, f"expected true or false, got {_describe(value)}")
            return None
        return value

    def vector(self, node: Node, path: str, size: int, names: str, positive: bool = False) -> tuple[float, ...] | None:
        """A list of exactly ``size`` numbers, e.g. [x, y, z]."""
        if not isinstance(node, SequenceNode) or node.tag != _SEQ_TAG:
            self.error(node, path, f"expected a list of {size} numbers {names}, got {self.shown(node)}")
            return None
        if len(node.value) != size:
            self.error(node, path, f"expected {size} numbers {names}, got {len(node.value)}")
            return None
        read = self.positive if positive else self.number
        values = [read(item, f"{path}[{i}]") for i, item in enumerate(node.value)]
        numbers = [v for v in values if v is not None]
        return tuple(numbers) if len(numbers) == len(values) else None

    def xyz(self, node: Node, path: str) -> tuple[float, float, float] | None:
        """A world point [x, y, z] in metres."""
        v = self.vector(node, path, 3, "[x, y, z]")
        return None if v is None else (v[0], v[1], v[2])

    def mapping(self, node: Node, path: str, what: str) -> Pairs | None:
        """Key -> (key node, value node), reporting duplicate and non-text keys.

        YAML merge keys (``<<: *anchor``) are honoured; keys written in the mapping itself win.
        """
        if not isinstance(node, MappingNode) or node.tag != _MAP_TAG:
            got = f"a mapping tagged {node.tag}" if isinstance(node, MappingNode) else self.shown(node)
            self.error(node, path, f"expected {what} (a mapping of key: value), got {got}")
            return None
        pairs: Pairs = {}
        merged: Pairs = {}
        for key_node, value_node in node.value:
            if key_node.tag == _MERGE_TAG:
                self._merge(value_node, path, merged, {id(node)})
            elif not isinstance(key_node, ScalarNode) or key_node.tag != _STR_TAG:
                self.error(key_node, path, f"keys must be text, got {self.shown(key_node)}")
            elif key_node.value in pairs:
                first = pairs[key_node.value][0].start_mark.line + 1
                self.error(key_node, _join(path, key_node.value),
                           f"duplicate key {_short(key_node.value)} (first given at line {first})")
            else:
                pairs[key_node.value] = (key_node, value_node)
        return {**merged, **pairs}

    def _merge(self, node: Node, path: str, into: Pairs, seen: set[int]) -> None:
        for source in node.value if isinstance(node, SequenceNode) else [node]:
            if not isinstance(source, MappingNode) or id(source) in seen:
                self.error(source, path, "a merge key '<<' must refer to other mappings")
                continue
            seen.add(id(source))
            for key_node, value_node in source.value:
                if key_node.tag == _MERGE_TAG:
                    self._merge(value_node, path, into, seen)
                elif isinstance(key_node, ScalarNode) and key_node.tag == _STR_TAG:
                    into.setdefault(key_node.value, (key_node, value_node))

    def unknown_keys(self, pairs: Pairs, allowed: tuple[str, ...], path: str, where: str) -> None:
        """Report every key not in ``allowed``, suggesting the closest allowed one."""
        for name, (key_node, _) in pairs.items():
            if name in allowed:
                continue
            if name.lower() in _MASS_WORDS:
                self.error(key_node, _join(path, name), "a mission never states an object's mass: the "
                           "controller must not be told it (it adapts to the payload); remove it")
                continue
            close = difflib.get_close_matches(name, allowed, n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}?" if close else f"allowed keys: {', '.join(allowed)}"
            self.error(key_node, _join(path, name), f"unknown key {_short(name)} in {where}; {hint}")

    # ---------------------------------------------------------------- the mission

    def mission(self, root: Node) -> Mission | None:
        """Build the Mission from the document's root node (partial if there were errors)."""
        top = self.mapping(root, "", "a mission")
        if top is None:
            return None
        top = {k: v for k, v in top.items() if not k.startswith("x-")}  # extension keys, e.g. for anchors
        self.unknown_keys(top, TOP_KEYS, "", "the mission")
        f = _Fields(self, root, top, "", "", "the mission")
        fmt = f.get("format", self.scalar, required=True)
        if fmt not in (None, _MISSING, FORMAT):
            self.error(top["format"][1], "format", f"expected {FORMAT!r}, got {_describe(fmt)}")
        version = f.get("version", self.scalar, required=True)
        if version not in (None, _MISSING) and (type(version) is not int or version != VERSION):
            self.error(top["version"][1], "version",
                       f"unsupported version {_short(top['version'][1].value)}; this loader reads version {VERSION}")
            return None  # the fields of another version cannot be interpreted
        name = f.get("name", self.text, required=True)
        description = f.get("description", lambda n, p: self.text(n, p, allow_empty=True, max_chars=MAX_DESCRIPTION_CHARS,
                                                                  limit="MAX_DESCRIPTION_CHARS"))
        if "defaults" in top:
            self.read_defaults(top["defaults"][1])
        if "objects" in top:
            self.objects = self.named_map(top["objects"][1], "objects", "object", self.mission_object)
        if "gaps" in top:
            self.gaps = self.named_map(top["gaps"][1], "gaps", "gap", self.gap)
        steps = self.steps(top["steps"][1]) if "steps" in top else ()
        if "steps" not in top:
            self.error(root, "steps", "missing required field 'steps' (the list of steps)")
        return Mission(
            name=name or "",
            steps=steps,
            description=description or "",
            defaults=self.defaults,
            objects=tuple(o for o in self.objects.values() if o is not None),
            gaps=tuple(g for g in self.gaps.values() if g is not None),
            source=SourceMap(self.file, MappingProxyType(dict(self.refs))),
        )

    def read_defaults(self, node: Node) -> None:
        """The ``defaults:`` block, and where each default was written."""
        pairs = self.mapping(node, "defaults", "the defaults")
        if pairs is None:
            return
        self.unknown_keys(pairs, DEFAULT_KEYS, "defaults", "defaults")
        f = _Fields(self, node, pairs, "defaults", "defaults", "defaults")
        values = {
            "speed_m_s": f.get("speed_m_s", self.positive),
            "accel_m_s2": f.get("accel_m_s2", self.positive),
            "vertical_speed_m_s": f.get("vertical_speed_m_s", self.positive),
            "land_speed_m_s": f.get("land_speed_m_s", self.positive),
            "yaw_rad": _rad(f.get("yaw_deg", self.number)),
            "fold_rate_rad_s": _rad(f.get("fold_rate_deg_s", self.positive)),
        }
        self.defaults = MissionDefaults(**{k: v for k, v in values.items() if v is not None})
        self.default_refs = {k: self.refs[f"defaults.{k}"] for k in DEFAULT_KEYS if f"defaults.{k}" in self.refs}

    def named_map(self, node: Node, path: str, what: str, build: Callable[[str, Node, str], Any]) -> dict[str, Any]:
        """An ``objects:`` or ``gaps:`` map of name -> definition; a broken definition maps to None."""
        pairs = self.mapping(node, path, f"a map of names to {what} definitions")
        if pairs is not None and len(pairs) > MAX_NAMED:
            self.error(node, path, f"{len(pairs)} entries; at most {MAX_NAMED} (MAX_NAMED)")
            return {}
        built: dict[str, Any] = {}
        for name, (key_node, value) in (pairs or {}).items():
            if len(name) > MAX_NAME_CHARS:
                self.error(key_node, f"{path}.{_short(name)}", f"a name of {len(name)} characters; at most "
                           f"{MAX_NAME_CHARS} (MAX_NAME_CHARS)")
                built[name] = None
                continue
            built[name] = build(name, value, f"{path}.{name}")
        return built

    def mission_object(self, name: str, node: Node, path: str) -> MissionObject | None:
        """One entry of ``objects:``."""
        pairs = self.mapping(node, path, f"object {name!r}")
        if pairs is None:
            return None
        self.unknown_keys(pairs, OBJECT_KEYS, path, f"object {name!r}")
        f = _Fields(self, node, pairs, path, path, f"object {name!r}")
        position = f.get("position_m", self.xyz, required=True)
        size = f.get("size_m", lambda n, p: self.vector(n, p, 3, "[sx, sy, sz]", positive=True), required=True)
        return None if position is None or size is None else MissionObject(name, position, size)

    def gap(self, name: str, node: Node, path: str) -> Gap | None:
        """One entry of ``gaps:``."""
        pairs = self.mapping(node, path, f"gap {name!r}")
        if pairs is None:
            return None
        self.unknown_keys(pairs, GAP_KEYS, path, f"gap {name!r}")
        f = _Fields(self, node, pairs, path, path, f"gap {name!r}")
        centre = f.get("centre_m", self.xyz, required=True)
        width = f.get("width_m", self.positive, required=True)
        height = f.get("height_m", self.positive, required=True)
        normal = _rad(f.get("normal_deg", self.number, required=True))
        wall = f.get("wall_thickness_m", self.nonnegative, required=True)
        if centre is None or width is None or height is None or normal is None or wall is None:
            return None
        return Gap(name, centre, width, height, normal, wall)

    # ---------------------------------------------------------------- steps

    def steps(self, node: Node) -> tuple[Step, ...]:
        """Every well-formed step, with the checks that span steps (at_s order, grasp/release pairs)."""
        if not isinstance(node, SequenceNode) or node.tag != _SEQ_TAG:
            self.error(node, "steps", f"expected a list of steps, got {self.shown(node)}")
            return ()
        if not node.value:
            self.error(node, "steps", "a mission needs at least one step")
            return ()
        if len(node.value) > MAX_STEPS:
            self.error(node, "steps", f"{len(node.value)} steps; at most {MAX_STEPS} (MAX_STEPS)")
            return ()
        built: list[Step] = []
        last_at: tuple[float, str] | None = None
        holding: tuple[str, str] | None = None  # (object, path of its grasp step)
        for i, step_node in enumerate(node.value):
            path, key = f"steps[{i}]", f"steps[{len(built)}]"
            before = len(self.errors)
            kind, step = self.step(step_node, path, key)
            if step is not None and step.at_s is not None:
                if last_at is not None and step.at_s < last_at[0]:
                    self.error(self.refs[f"{key}.at_s"].line, f"{path}.at_s", f"at_s = {step.at_s:g} s is "
                               f"earlier than {last_at[1]}.at_s = {last_at[0]:g} s; at_s must not decrease "
                               "from step to step")
                last_at = (step.at_s, path)
            if kind == "grasp":
                if holding is not None:
                    self.error(step_node, path, f"grasp while still holding {holding[0]!r} (grasped at "
                               f"{holding[1]}); release it first")
                holding = (step.object_name if isinstance(step, Grasp) else "?", path)
            elif kind == "release":
                if holding is None:
                    self.error(step_node, path, "release without a grasp before it: nothing is held")
                holding = None
            elif kind == "morph" and holding is not None:
                self.error(step_node, path, f"morph while holding {holding[0]!r} (grasped at {holding[1]}) "
                           "would open the gripper; use a release step to let go")
            if step is not None and len(self.errors) == before:
                self.note(key, path, step_node)
                built.append(step)
            else:  # forget what was recorded for a step that is not kept
                for k in [k for k in self.refs if k == key or k.startswith((key + ".", key + "["))]:
                    del self.refs[k]
        return tuple(built)

    def step(self, node: Node, path: str, key: str) -> tuple[str | None, Step | None]:
        """(kind, step) of one step; the step is None if anything in it is wrong."""
        pairs = self.mapping(node, path, "a step")
        if pairs is None:
            return None, None
        if "kind" not in pairs:
            self.error(node, f"{path}.kind", f"missing required field 'kind' (one of {', '.join(STEP_KINDS)})")
            return None, None
        kind_node = pairs["kind"][1]
        kind = self.text(kind_node, f"{path}.kind")
        if kind is None:
            return None, None
        if kind not in STEP_KEYS:
            close = difflib.get_close_matches(kind, STEP_KINDS, n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}? " if close else ""
            self.error(kind_node, f"{path}.kind", f"unknown step kind {_short(kind)}; {hint}known kinds: "
                       f"{', '.join(STEP_KINDS)}")
            return None, None
        before = len(self.errors)
        self.unknown_keys(pairs, COMMON_STEP_KEYS + STEP_KEYS[kind], path, f"a {kind} step")
        f = _Fields(self, node, pairs, path, key, f"a {kind} step", self.default_refs)
        at_s = f.get("at_s", lambda n, p: self.number(n, p, low=0.0, why="seconds since the mission started",
                                                      high=MAX_DURATION_S, limit="MAX_DURATION_S", unit=" s"))
        step = getattr(self, f"step_{kind}")(f)
        if step is None or len(self.errors) != before:
            return kind, None
        return kind, dataclasses.replace(step, at_s=at_s)

    def step_takeoff(self, f: _Fields) -> Step | None:
        """takeoff { altitude_m, speed_m_s? }"""
        altitude = f.get("altitude_m", self.positive, required=True)
        speed = f.get("speed_m_s", self.positive, inherit=("vertical_speed_m_s", self.defaults.vertical_speed_m_s))
        return None if altitude is None else Takeoff(altitude, speed)

    def step_goto(self, f: _Fields) -> Step | None:
        """goto { position_m, speed_m_s?, accel_m_s2?, yaw_deg? }"""
        position = f.get("position_m", self.xyz, required=True)
        speed = f.get("speed_m_s", self.positive, inherit=("speed_m_s", self.defaults.speed_m_s))
        accel = f.get("accel_m_s2", self.positive, inherit=("accel_m_s2", self.defaults.accel_m_s2))
        yaw = _rad(f.get("yaw_deg", self.number, inherit=("yaw_deg", None)))
        if "yaw_deg" not in f.pairs:
            yaw = self.defaults.yaw_rad
        return None if position is None else Goto(position, speed, accel, yaw)

    def step_hover(self, f: _Fields) -> Step | None:
        """hover { duration_s, position_m? }"""
        duration = f.get("duration_s", self.duration, required=True)
        position = f.get("position_m", self.xyz)
        return None if duration is None else Hover(duration, position)

    def step_morph(self, f: _Fields) -> Step | None:
        """morph { fold_deg | servo_deg, rate_deg_s?, parallel? }"""
        fold = f.get("fold_deg", self.fold_value)
        servo = _rad(f.get("servo_deg", self.number))
        rate = _rad(f.get("rate_deg_s", self.positive, inherit=("fold_rate_deg_s", None)))
        if "rate_deg_s" not in f.pairs:
            rate = self.defaults.fold_rate_rad_s
        parallel = f.get("parallel", self.boolean)
        if "fold_deg" in f.pairs and "servo_deg" in f.pairs:
            self.error(f.pairs["servo_deg"][0], f"{f.path}.servo_deg",
                       "fold_deg and servo_deg are mutually exclusive; give one of them")
            return None
        if fold is None and servo is None:
            if "fold_deg" not in f.pairs and "servo_deg" not in f.pairs:
                self.error(f.node, f"{f.path}.fold_deg",
                           "a morph step needs fold_deg (degrees, 'folded' or 'stretched') or servo_deg")
            return None
        if isinstance(fold, FoldPreset):
            return Morph(preset=fold, rate_rad_s=rate, parallel=bool(parallel))
        return Morph(_rad(fold), servo, None, rate, bool(parallel))

    def step_circle(self, f: _Fields) -> Step | None:
        """circle { centre_m, altitude_m, radius_m, period_s, laps, direction?, start_phase_deg? }"""
        centre = f.get("centre_m", lambda n, p: self.vector(n, p, 2, "[x, y]"), required=True)
        altitude = f.get("altitude_m", self.positive, required=True)
        radius = f.get("radius_m", self.positive, required=True)
        period = f.get("period_s", lambda n, p: self.number(n, p, low=0.0, strict=True, high=MAX_DURATION_S,
                                                            limit="MAX_DURATION_S", unit=" s"), required=True)
        laps = f.get("laps", lambda n, p: self.number(n, p, low=0.0, strict=True, high=MAX_LAPS, limit="MAX_LAPS"),
                     required=True)
        direction = f.get("direction", self.direction, builtin=Direction.CCW)
        phase = _rad(f.get("start_phase_deg", self.number, builtin=0.0))
        if (centre is None or altitude is None or radius is None or period is None or laps is None or direction is None
                or phase is None):
            return None
        if laps * period > MAX_DURATION_S:
            self.error(f.pairs["laps"][1], f"{f.path}.laps", f"laps × period_s = {laps * period:g} s is longer "
                       f"than {MAX_DURATION_S:g} s (MAX_DURATION_S)")
            return None
        return Circle(centre, altitude, radius, period, laps, direction, phase)

    def step_grasp(self, f: _Fields) -> Step | None:
        """grasp { object, approach_height_m?, descend_speed_m_s?, hold_s? }"""
        name = f.get("object", lambda n, p: self.reference(n, p, self.objects, "object", "objects"), required=True)
        approach = f.get("approach_height_m", self.nonnegative, builtin=DEFAULT_APPROACH_HEIGHT_M)
        descend = f.get("descend_speed_m_s", self.positive, builtin=DEFAULT_DESCEND_SPEED_M_S)
        hold = f.get("hold_s", self.duration, builtin=DEFAULT_GRASP_HOLD_S)
        return None if name is None else Grasp(name, approach, descend, hold)

    def step_release(self, f: _Fields) -> Step | None:
        """release { hold_s? }"""
        return Release(f.get("hold_s", self.duration, builtin=DEFAULT_RELEASE_HOLD_S))

    def step_traverse_gap(self, f: _Fields) -> Step | None:
        """traverse_gap { gap, margin_m? }"""
        name = f.get("gap", lambda n, p: self.reference(n, p, self.gaps, "gap", "gaps"), required=True)
        margin = f.get("margin_m", self.nonnegative)
        return None if name is None else TraverseGap(name, margin)

    def step_land(self, f: _Fields) -> Step | None:
        """land { speed_m_s? }"""
        return Land(f.get("speed_m_s", self.positive, inherit=("land_speed_m_s", self.defaults.land_speed_m_s)))

    # ---------------------------------------------------------------- special values

    def fold_value(self, node: Node, path: str) -> float | FoldPreset | None:
        """fold_deg: a number of degrees or one of the words folded / stretched."""
        value = self.scalar(node, path)
        if isinstance(value, str):
            if value in FoldPreset._value2member_map_:
                return FoldPreset(value)
            self.error(node, path, f"expected a fold angle in degrees or 'folded' / 'stretched', got {_short(value)}")
            return None
        return None if value is _MISSING else self.number(node, path)

    def direction(self, node: Node, path: str) -> Direction | None:
        """ccw or cw."""
        value = self.text(node, path)
        if value is not None and value not in Direction._value2member_map_:
            self.error(node, path, f"expected 'ccw' or 'cw', got {_short(value)}")
            return None
        return None if value is None else Direction(value)

    def reference(self, node: Node, path: str, table: dict[str, Any], what: str, section: str) -> str | None:
        """A name that must be defined in the ``objects:`` or ``gaps:`` map."""
        name = self.text(node, path)
        if name is None:
            return None
        if name not in table:
            known = ", ".join(repr(n) for n in table) if table else f"none (the mission has no '{section}:' map)"
            close = difflib.get_close_matches(name, list(table), n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}? " if close else ""
            self.error(node, path, f"undefined {what} {_short(name)}; {hint}defined {section}: {known}")
            return None
        return None if table[name] is None else name  # a broken definition is reported where it is


class _Fields:
    """Reads the keys of one mapping, recording where each value came from."""

    def __init__(self, reader: _Reader, node: Node, pairs: Pairs, path: str, key: str, where: str,
                 default_refs: dict[str, SourceRef] | None = None) -> None:
        self.reader, self.node, self.pairs = reader, node, pairs
        self.path, self.key, self.where = path, key, where
        self.default_refs = default_refs or {}

    def get(self, name: str, read: Callable[[Node, str], Any], *, required: bool = False,
            inherit: tuple[str, Any] | None = None, builtin: Any = None) -> Any:
        """Key ``name`` read with ``read``; if absent, the value of ``defaults.<inherit[0]>`` or ``builtin``."""
        path, key = _join(self.path, name), _join(self.key, name)
        entry = self.pairs.get(name)
        if entry is not None:
            self.reader.note(key, path, entry[1])
            return read(entry[1], path)
        if required:
            self.reader.error(self.node, path, f"missing required field {name!r} in {self.where}")
            return None
        if inherit is not None and inherit[0] in self.default_refs:
            self.reader.refs[key] = self.default_refs[inherit[0]]
        elif inherit is not None or builtin is not None:
            self.reader.note(key, path, self.node, implicit=True)
        return inherit[1] if inherit is not None else builtin
