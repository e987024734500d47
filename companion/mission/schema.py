"""Mission data: what a mission file says, in SI units and the world frame (z up).

These frozen dataclasses are the only mission representation passed between modules (the
loader builds them, the envelope check and the executor read them, the ground station shows
them). Angles are radians, lengths metres, times seconds; the file format's ``*_deg`` keys are
converted by the loader. Every step may carry ``at_s``: start no earlier than this mission time
(seconds since the mission started). Defaults are resolved by the loader, so a step holds the
value that will be flown; ``None`` is kept only where it has a meaning of its own (documented
per field).

``MissionError`` and ``MissionRejected`` live here too, because both the loader and the
envelope check produce them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from types import MappingProxyType
from typing import ClassVar, Mapping, TypeAlias

FORMAT = "morphquad-mission"
VERSION = 1

Vec2: TypeAlias = tuple[float, float]
Vec3: TypeAlias = tuple[float, float, float]

# Built-in defaults, used when neither the step nor the file's `defaults:` sets a value.
DEFAULT_SPEED_M_S = 0.5
DEFAULT_ACCEL_M_S2 = 1.0
DEFAULT_VERTICAL_SPEED_M_S = 0.5
DEFAULT_LAND_SPEED_M_S = 0.3
DEFAULT_APPROACH_HEIGHT_M = 0.3
DEFAULT_DESCEND_SPEED_M_S = 0.2
DEFAULT_GRASP_HOLD_S = 1.0
DEFAULT_RELEASE_HOLD_S = 1.0


# --------------------------------------------------------------------------- errors


@dataclass(frozen=True, slots=True)
class MissionError:
    """One problem with a mission: where it is (file, 1-based line, field path) and what it is.

    ``line`` is None when the mission was not loaded from text. ``field`` is a path in the
    file's own terms, e.g. ``steps[3].position_m[2]``; it is empty for whole-file problems
    such as a YAML syntax error.
    """

    file: str
    line: int | None
    field: str
    message: str

    def __str__(self) -> str:
        where = self.file if self.line is None else f"{self.file}:{self.line}"
        return f"{where}: {self.field}: {self.message}" if self.field else f"{where}: {self.message}"


class MissionRejected(Exception):
    """A mission is accepted whole or rejected whole; this carries every reason it was rejected."""

    def __init__(self, errors: tuple[MissionError, ...]) -> None:
        self.errors = tuple(errors)
        super().__init__(self.errors)

    def __str__(self) -> str:
        return "\n".join(str(e) for e in self.errors)


# --------------------------------------------------------------------------- provenance


@dataclass(frozen=True, slots=True)
class SourceRef:
    """Where a value of a loaded mission came from.

    ``field`` is the path in the file (``defaults.speed_m_s`` when a step inherited it);
    ``implicit`` is True for a built-in default that the file does not mention at all.
    """

    field: str
    line: int | None
    implicit: bool = False


@dataclass(frozen=True, slots=True)
class SourceMap:
    """Maps a mission path (``steps[k].field``, k indexing ``Mission.steps``) to its ``SourceRef``.

    Missions built in code have an empty map; lookups then return the path itself, line None.
    """

    file: str = "<mission>"
    refs: Mapping[str, SourceRef] = field(default_factory=lambda: MappingProxyType({}))

    def __deepcopy__(self, memo: dict[int, object]) -> "SourceMap":
        return self  # immutable all the way down (a read-only mapping of frozen refs); copy.deepcopy cannot copy a mappingproxy

    def ref(self, path: str) -> SourceRef:
        """Return the source of ``path``, falling back to its nearest recorded parent."""
        tail = ""
        head = path
        while head:
            found = self.refs.get(head)
            if found is not None:
                return SourceRef(found.field + tail, found.line, found.implicit and not tail)
            cut = max(head.rfind("."), head.rfind("["))
            if cut <= 0:
                break
            head, tail = head[:cut], head[cut:] + tail
        return SourceRef(path, None)


# --------------------------------------------------------------------------- world


@dataclass(frozen=True, slots=True)
class MissionObject:
    """An object to grasp. ``position_w_m`` is the centre of its base (on the floor); no mass, ever."""

    name: str
    position_w_m: Vec3
    size_m: Vec3

    @property
    def top_w_m(self) -> Vec3:
        """Centre of the object's top face."""
        x, y, z = self.position_w_m
        return (x, y, z + self.size_m[2])


@dataclass(frozen=True, slots=True)
class Gap:
    """An opening in a wall. ``normal_rad`` is the heading (yaw about z) of the passage direction."""

    name: str
    centre_w_m: Vec3
    width_m: float
    height_m: float
    normal_rad: float
    wall_thickness_m: float


@dataclass(frozen=True, slots=True)
class MissionDefaults:
    """The file's ``defaults:`` block after applying the built-in defaults.

    ``yaw_rad`` None: a goto keeps the current heading. ``fold_rate_rad_s`` None: morph as fast
    as the servo allows.
    """

    speed_m_s: float = DEFAULT_SPEED_M_S
    accel_m_s2: float = DEFAULT_ACCEL_M_S2
    vertical_speed_m_s: float = DEFAULT_VERTICAL_SPEED_M_S
    land_speed_m_s: float = DEFAULT_LAND_SPEED_M_S
    yaw_rad: float | None = None
    fold_rate_rad_s: float | None = None


# --------------------------------------------------------------------------- steps


class Direction(str, Enum):
    """Sense of a circle seen from above (z up): counter-clockwise or clockwise."""

    CCW = "ccw"
    CW = "cw"


class FoldPreset(str, Enum):
    """Named fold targets: the ends of the vehicle's fold range."""

    STRETCHED = "stretched"
    FOLDED = "folded"


@dataclass(frozen=True, slots=True)
class Takeoff:
    """Climb vertically from where the vehicle is to world z = ``altitude_m``."""

    kind: ClassVar[str] = "takeoff"
    altitude_m: float
    speed_m_s: float = DEFAULT_VERTICAL_SPEED_M_S
    at_s: float | None = None


@dataclass(frozen=True, slots=True)
class Goto:
    """Fly smoothly to ``position_w_m`` with limited speed and acceleration; yaw None keeps heading."""

    kind: ClassVar[str] = "goto"
    position_w_m: Vec3
    speed_m_s: float = DEFAULT_SPEED_M_S
    accel_m_s2: float = DEFAULT_ACCEL_M_S2
    yaw_rad: float | None = None
    at_s: float | None = None


@dataclass(frozen=True, slots=True)
class Hover:
    """Hold a position for ``duration_s``; ``position_w_m`` None holds where the vehicle is."""

    kind: ClassVar[str] = "hover"
    duration_s: float
    position_w_m: Vec3 | None = None
    at_s: float | None = None


@dataclass(frozen=True, slots=True)
class Morph:
    """Move the arms to a fold angle, given exactly one way: fold angle, servo angle or preset.

    ``rate_rad_s`` is the fold-angle rate (None: as fast as the servo allows). ``parallel``
    starts the morph as soon as the previous step has started instead of after it has finished,
    so a fold can happen during a circle or hover; the step after it waits for both.
    """

    kind: ClassVar[str] = "morph"
    fold_rad: float | None = None
    servo_rad: float | None = None
    preset: FoldPreset | None = None
    rate_rad_s: float | None = None
    parallel: bool = False
    at_s: float | None = None

    def __post_init__(self) -> None:
        given = sum(v is not None for v in (self.fold_rad, self.servo_rad, self.preset))
        if given != 1:
            raise ValueError("Morph needs exactly one of fold_rad, servo_rad, preset")

    def target_fold_rad(self, fold_min_rad: float, fold_max_rad: float, servo_max_rad: float) -> float:
        """Fold angle alpha commanded by this step; the servo map is linear, alpha = gamma * fold_max / servo_max."""
        if self.preset is FoldPreset.FOLDED:
            return fold_max_rad
        if self.preset is FoldPreset.STRETCHED:
            return fold_min_rad
        if self.servo_rad is not None:
            return self.servo_rad * fold_max_rad / servo_max_rad
        assert self.fold_rad is not None
        return self.fold_rad


@dataclass(frozen=True, slots=True)
class Circle:
    """Fly ``laps`` turns of a horizontal circle at constant speed 2*pi*r/period.

    The start point is at ``start_phase_rad`` from +x about the centre (0: centre + (r, 0)).
    """

    kind: ClassVar[str] = "circle"
    centre_w_m: Vec2
    altitude_m: float
    radius_m: float
    period_s: float
    laps: float
    direction: Direction = Direction.CCW
    start_phase_rad: float = 0.0
    at_s: float | None = None

    @property
    def speed_m_s(self) -> float:
        """Tangential speed needed to fly the circle in ``period_s``."""
        return 2.0 * math.pi * self.radius_m / self.period_s

    @property
    def centripetal_accel_m_s2(self) -> float:
        """Horizontal acceleration needed to stay on the circle."""
        return (2.0 * math.pi / self.period_s) ** 2 * self.radius_m

    @property
    def duration_s(self) -> float:
        """Time on the circle, excluding the flight to its start point."""
        return self.laps * self.period_s


@dataclass(frozen=True, slots=True)
class Grasp:
    """Pick up the named object with the motor-base gripper.

    Fly to ``approach_height_m`` above the object's top, descend at ``descend_speed_m_s`` onto
    it, fold to close the gripper, wait ``hold_s``, climb back to the approach point.
    """

    kind: ClassVar[str] = "grasp"
    object_name: str
    approach_height_m: float = DEFAULT_APPROACH_HEIGHT_M
    descend_speed_m_s: float = DEFAULT_DESCEND_SPEED_M_S
    hold_s: float = DEFAULT_GRASP_HOLD_S
    at_s: float | None = None


@dataclass(frozen=True, slots=True)
class Release:
    """Open the gripper (unfold) where the vehicle is, then wait ``hold_s``."""

    kind: ClassVar[str] = "release"
    hold_s: float = DEFAULT_RELEASE_HOLD_S
    at_s: float | None = None


@dataclass(frozen=True, slots=True)
class TraverseGap:
    """Pass through the named gap: fold before it if stretched width + margin does not fit, unfold after.

    ``margin_m`` None uses the vehicle's minimum margin (``Envelope.gap_margin_m``).
    """

    kind: ClassVar[str] = "traverse_gap"
    gap_name: str
    margin_m: float | None = None
    at_s: float | None = None


@dataclass(frozen=True, slots=True)
class Land:
    """Descend vertically where the vehicle is until touchdown, then disarm."""

    kind: ClassVar[str] = "land"
    speed_m_s: float = DEFAULT_LAND_SPEED_M_S
    at_s: float | None = None


Step: TypeAlias = Takeoff | Goto | Hover | Morph | Circle | Grasp | Release | TraverseGap | Land
STEP_TYPES: tuple[type[Step], ...] = (Takeoff, Goto, Hover, Morph, Circle, Grasp, Release, TraverseGap, Land)
STEP_KINDS: tuple[str, ...] = tuple(t.kind for t in STEP_TYPES)


# --------------------------------------------------------------------------- mission


@dataclass(frozen=True, slots=True)
class Mission:
    """A whole mission. Equality ignores ``source`` (where it was loaded from)."""

    name: str
    steps: tuple[Step, ...]
    description: str = ""
    defaults: MissionDefaults = MissionDefaults()
    objects: tuple[MissionObject, ...] = ()
    gaps: tuple[Gap, ...] = ()
    source: SourceMap = field(default_factory=SourceMap, compare=False)

    def object_named(self, name: str) -> MissionObject | None:
        """The object called ``name``, or None."""
        return next((o for o in self.objects if o.name == name), None)

    def gap_named(self, name: str) -> Gap | None:
        """The gap called ``name``, or None."""
        return next((g for g in self.gaps if g.name == name), None)
