"""The MAVLink mission protocol, sans-IO: plans as mission items, and morphquad missions made of them.

Two halves (deploy/MAVLINK.md, "Missions"):

- **Conversion** between MAVLink mission items (``MissionItem``, the fields of ``MISSION_ITEM_INT``)
  and a morphquad ``Mission`` (companion/mission/schema.py): ``mission_from_items`` turns an uploaded
  plan into the steps the vehicle flies, or every reason it cannot (``PlanRejected``);
  ``items_from_mission`` turns a mission started from Zenoh or a file into the items it maps to, for
  download. Both also return, for each step, the item sequence numbers that made it (``step_items``),
  for MISSION_CURRENT and MISSION_ITEM_REACHED. Global frames go through companion/links/geodesy.py
  (the lab origin), NED ↔ ENU through companion/links/frames.py.
- **Transfer** (``MissionTransfer``): one link's upload, download, clear and set-current handshakes
  (https://mavlink.io/en/services/mission.html), as messages in and messages out; the link validates
  a completed upload and answers the final MISSION_ACK itself.

Geofence and rally plans: this vehicle's geofence is the box of parameters ``MQ_GF_*`` and it has no
rally points, so both lists download as empty and an upload of a non-empty one is answered
``MAV_MISSION_UNSUPPORTED`` (an empty one is accepted: nothing to store).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink

from companion.links.frames import attitude_from_euler_ned_frd, enu_to_ned, euler_ned_frd_from_attitude, \
    euler_zyx_from_quat, ned_to_enu
from companion.links.geodesy import GeoOrigin, GeodesyError, from_deg_e7, geodetic_from_ned, \
    ned_from_geodetic, to_deg_e7
from companion.mission.schema import (DEFAULT_ACCEL_M_S2, DEFAULT_LAND_SPEED_M_S, DEFAULT_RELEASE_HOLD_S,
                                      DEFAULT_SPEED_M_S, DEFAULT_VERTICAL_SPEED_M_S, Circle, Direction,
                                      FoldPreset, Goto, Grasp, Hover, Land, Mission, Morph, Release, Step, Takeoff,
                                      TraverseGap)
from companion.messages import Vec3

C = mavlink
MAV_CMD_FOLD = C.MAV_CMD_USER_1  # 31010: p1 fold angle deg, p2 rate deg/s (0: default), p3 1 = parallel
MAV_CMD_GRASP = C.MAV_CMD_USER_2  # 31011: download only, at the object's top: p1 approach m, p2 descent m/s, p3 hold s
MAV_CMD_GAP = C.MAV_CMD_USER_3  # 31012: download only, at the gap's centre: p1 margin m (NaN: the vehicle's)
MAX_ITEMS = 500  # a longer plan is answered MAV_MISSION_NO_SPACE
RETRY_S = 1.0  # an item not received this long after its request is requested again …
RETRIES = 5  # … this many times, then the upload is cancelled
DOWNLOAD_IDLE_S = 5.0  # a download nobody continues for this long is forgotten

GLOBAL_FRAMES = frozenset((C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_INT))  # altitude AMSL
RELATIVE_FRAMES = frozenset((C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))  # above home
LOCAL_FRAMES = frozenset((C.MAV_FRAME_LOCAL_NED,))  # metres from the world origin, NED (MISSION_ITEM_INT: × 10⁴)
POSITION_FRAMES = GLOBAL_FRAMES | RELATIVE_FRAMES | LOCAL_FRAMES
FLOAT_FRAMES = frozenset((C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_LOCAL_NED))


def command_name(command: int) -> str:
    entry = C.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else str(command)


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MISSION_ITEM_INT: x, y are degrees × 10⁷ in global frames, metres × 10⁴ in local ones."""

    seq: int
    frame: int
    command: int
    param1: float = math.nan
    param2: float = math.nan
    param3: float = math.nan
    param4: float = math.nan
    x: int = 0
    y: int = 0
    z: float = math.nan
    autocontinue: int = 1

    @classmethod
    def of(cls, msg: Any) -> "MissionItem":
        """From a MISSION_ITEM_INT, or a (deprecated) float MISSION_ITEM."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            scale = 1e4 if msg.frame in LOCAL_FRAMES else 1e7
            x, y = (int(round(v * scale)) if math.isfinite(v) else 0 for v in (x, y))
        return cls(msg.seq, msg.frame, msg.command, msg.param1, msg.param2, msg.param3, msg.param4, int(x), int(y),
                   msg.z, msg.autocontinue)

    def message(self, target: tuple[int, int], current: bool, as_int: bool = True) -> Any:
        args = (target[0], target[1], self.seq, self.frame, self.command, int(current), self.autocontinue,
                self.param1, self.param2, self.param3, self.param4)
        if as_int:
            return C.MAVLink_mission_item_int_message(*args, self.x, self.y, self.z, C.MAV_MISSION_TYPE_MISSION)
        scale = 1e4 if self.frame in LOCAL_FRAMES else 1e7
        return C.MAVLink_mission_item_message(*args, self.x / scale, self.y / scale, self.z, C.MAV_MISSION_TYPE_MISSION)


@dataclass(frozen=True, slots=True)
class Site:
    """What converting positions needs: the lab origin, home, the fold range."""

    origin: GeoOrigin | None
    home_w_m: tuple[float, float, float] | None
    fold_min_rad: float
    fold_max_rad: float
    servo_max_rad: float  # the servo angle that folds fully (a morph given as a servo angle)

    @property
    def home_z_m(self) -> float:
        return self.home_w_m[2] if self.home_w_m is not None else 0.0


class PlanRejected(Exception):
    """An uploaded plan that cannot become a mission: every reason, each naming its item, and the
    MAV_MISSION_RESULT of the first (UNSUPPORTED, UNSUPPORTED_FRAME or INVALID)."""

    def __init__(self, reasons: list[str], result: int = C.MAV_MISSION_INVALID) -> None:
        super().__init__("; ".join(reasons))
        self.reasons = tuple(reasons)
        self.result = result


class _Unsupported(ValueError):
    result = C.MAV_MISSION_UNSUPPORTED


class _BadFrame(ValueError):
    result = C.MAV_MISSION_UNSUPPORTED_FRAME


@dataclass(frozen=True, slots=True)
class Plan:
    """A mission as MAVLink items, with the items of each step (step k ↔ ``step_items[k]``)."""

    items: tuple[MissionItem, ...]
    mission: Mission
    step_items: tuple[tuple[int, ...], ...]


# --- items → mission ---------------------------------------------------------------------------


def _has_position(item: MissionItem) -> bool:
    return item.frame in LOCAL_FRAMES or item.x != 0 or item.y != 0


def item_position_w_m(item: MissionItem, site: Site) -> tuple[float, float, float]:
    """The world (ENU) point of an item with a position; GeodesyError / ValueError with the reason."""
    if not math.isfinite(item.z):
        raise ValueError("altitude (z) is not a number")
    if item.frame in LOCAL_FRAMES:
        return ned_to_enu((item.x / 1e4, item.y / 1e4, item.z))
    if item.frame not in GLOBAL_FRAMES | RELATIVE_FRAMES:
        raise _BadFrame(f"frame {item.frame} is not supported (global, global relative-altitude or local NED)")
    if site.origin is None:
        raise ValueError("global frames need the lab's geodetic origin ([mavlink] geodetic_origin, or "
                         "SET_GPS_GLOBAL_ORIGIN)")
    amsl = item.z if item.frame in GLOBAL_FRAMES else site.origin.altitude_m + site.home_z_m + item.z
    return ned_to_enu(ned_from_geodetic(site.origin, from_deg_e7(item.x), from_deg_e7(item.y), amsl))


def _altitude_w_m(item: MissionItem, site: Site) -> float:
    if not math.isfinite(item.z):
        raise ValueError("altitude (z) is not a number")
    if item.frame in LOCAL_FRAMES:
        return -item.z
    if item.frame in RELATIVE_FRAMES:
        return site.home_z_m + item.z
    if item.frame in GLOBAL_FRAMES:
        if site.origin is None:
            raise ValueError("an AMSL altitude needs the lab's geodetic origin")
        return item.z - site.origin.altitude_m
    raise _BadFrame(f"frame {item.frame} is not supported")


def _yaw_w_rad(heading_deg: float) -> float | None:
    """A MAVLink heading (deg clockwise from north; NaN: keep) as the world yaw, through frames.py."""
    if not math.isfinite(heading_deg):
        return None
    return euler_zyx_from_quat(attitude_from_euler_ned_frd(0.0, 0.0, math.radians(heading_deg)))[2]


def _heading_deg(yaw_w_rad: float | None) -> float:
    if yaw_w_rad is None:
        return math.nan
    q = (math.cos(yaw_w_rad / 2.0), 0.0, 0.0, math.sin(yaw_w_rad / 2.0))
    return math.degrees(euler_ned_frd_from_attitude(q)[2]) % 360.0


def fold_from_actuator(value: float, site: Site) -> float:
    return site.fold_min_rad + (value + 1.0) * 0.5 * (site.fold_max_rad - site.fold_min_rad)


def actuator_from_fold(fold_rad: float, site: Site) -> float:
    span = site.fold_max_rad - site.fold_min_rad
    return 2.0 * (fold_rad - site.fold_min_rad) / span - 1.0 if span > 0.0 else -1.0


def mission_from_items(items: tuple[MissionItem, ...], site: Site, name: str = "MAVLink plan") -> Plan:
    """The morphquad mission an uploaded plan means, or PlanRejected with every reason (by item).

    The envelope (geofence, speeds, fold range) is not checked here: the caller hands the mission to
    ``FlightCore.check_mission``, like every other mission."""
    steps: list[Step] = []
    owners: list[list[int]] = []
    pending: list[int] = []  # items that make no step (a speed change) belong to the next step
    reasons: list[str] = []
    speed = DEFAULT_SPEED_M_S
    z = site.home_z_m
    result = C.MAV_MISSION_INVALID

    def add(step: Step, seq: int) -> None:
        steps.append(step)
        owners.append(pending + [seq])
        pending.clear()

    for item in items:
        seq, cmd = item.seq, item.command
        where = f"item {seq} ({command_name(cmd)})"
        try:
            if cmd == C.MAV_CMD_NAV_TAKEOFF:
                z = _altitude_w_m(item, site)
                add(Takeoff(z, speed_m_s=DEFAULT_VERTICAL_SPEED_M_S), seq)
            elif cmd in (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME):
                hold = item.param1 if math.isfinite(item.param1) else 0.0
                if hold < 0.0:
                    raise ValueError(f"hold time {hold:g} s is negative")
                if _has_position(item):
                    p = item_position_w_m(item, site)
                    z = p[2]
                    add(Goto(p, speed, DEFAULT_ACCEL_M_S2, _yaw_w_rad(item.param4)), seq)
                    if hold > 0.0:
                        add(Hover(hold, p), seq)
                elif cmd == C.MAV_CMD_NAV_WAYPOINT:
                    raise ValueError("a waypoint needs a position (latitude and longitude are 0)")
                else:
                    add(Hover(hold), seq)
            elif cmd == C.MAV_CMD_NAV_DELAY:
                if not (math.isfinite(item.param1) and item.param1 >= 0.0):
                    raise ValueError("only a delay in seconds (param1 ≥ 0) is supported, not a time of day")
                add(Hover(item.param1), seq)
            elif cmd == C.MAV_CMD_NAV_LOITER_TURNS:
                radius, laps = item.param3, item.param1
                if not (math.isfinite(radius) and radius != 0.0 and math.isfinite(laps) and laps > 0.0):
                    raise ValueError("needs turns (param1 > 0) and a radius (param3, non-zero)")
                p = item_position_w_m(item, site)
                z = p[2]
                direction = Direction.CW if radius > 0.0 else Direction.CCW  # MAVLink: positive = clockwise
                add(Circle((p[0], p[1]), p[2], abs(radius), 2.0 * math.pi * abs(radius) / speed, laps, direction), seq)
            elif cmd == C.MAV_CMD_NAV_LAND:
                if _has_position(item):
                    p = item_position_w_m(replace(item, z=0.0), site)  # only its latitude and longitude count
                    add(Goto((p[0], p[1], z), speed, DEFAULT_ACCEL_M_S2), seq)
                add(Land(DEFAULT_LAND_SPEED_M_S), seq)
            elif cmd == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                home = site.home_w_m
                if home is None:
                    raise ValueError("no home position yet")
                add(Goto((home[0], home[1], z), speed, DEFAULT_ACCEL_M_S2), seq)
                add(Land(DEFAULT_LAND_SPEED_M_S), seq)
            elif cmd == C.MAV_CMD_DO_CHANGE_SPEED:
                if math.isfinite(item.param2) and item.param2 > 0.0:
                    speed = item.param2
                elif item.param2 != -1.0:
                    raise ValueError(f"speed (param2) must be positive or −1 (no change), got {item.param2:g}")
                pending.append(seq)
            elif cmd == C.MAV_CMD_DO_SET_ACTUATOR:
                value = item.param1
                others = (item.param2, item.param3, item.param4, float(item.x), float(item.y))
                if math.isfinite(item.z) and item.z != 0.0:
                    raise ValueError("only actuator set 0 (param7 = 0) exists")
                if any(math.isfinite(v) and v != 0.0 for v in others):
                    raise ValueError("only actuator 1 (the fold) exists: params 2-6 must be NaN")
                if not (math.isfinite(value) and -1.0 <= value <= 1.0):
                    raise ValueError(f"the fold (actuator 1) takes −1 … +1, got {value:g}")
                add(Morph(fold_rad=fold_from_actuator(value, site)), seq)
            elif cmd == MAV_CMD_FOLD:
                if not math.isfinite(item.param1):
                    raise ValueError("param1 (fold angle, deg) must be a number")
                rate = math.radians(item.param2) if math.isfinite(item.param2) and item.param2 > 0.0 else None
                add(Morph(fold_rad=math.radians(item.param1), rate_rad_s=rate, parallel=item.param3 == 1.0), seq)
            elif cmd == C.MAV_CMD_DO_GRIPPER:
                if item.param2 == C.GRIPPER_ACTION_GRAB:
                    add(Morph(preset=FoldPreset.FOLDED), seq)
                elif item.param2 == C.GRIPPER_ACTION_RELEASE:
                    add(Release(DEFAULT_RELEASE_HOLD_S), seq)
                else:
                    raise ValueError(f"param2 must be 0 (release) or 1 (grab), got {item.param2:g}")
            elif cmd in (MAV_CMD_GRASP, MAV_CMD_GAP):
                raise _Unsupported("grasp and gap steps need their object or gap: send such missions over Zenoh")
            else:
                raise _Unsupported("not supported by this vehicle (deploy/MAVLINK.md lists the mission items)")
        except (ValueError, GeodesyError) as exc:
            reasons.append(f"{where}: {exc}")
            result = result if reasons[:-1] else getattr(exc, "result", C.MAV_MISSION_INVALID)
    if not steps and not reasons:
        reasons.append("the plan has no flight item")
    if reasons:
        raise PlanRejected(reasons, result)
    if pending:
        owners[-1].extend(pending)
    return Plan(tuple(items), Mission(name, tuple(steps)), tuple(tuple(o) for o in owners))


def step_of_error(field: str) -> int | None:
    """The step index of a MissionError field like ``steps[3].position_m[2]``."""
    if field.startswith("steps["):
        try:
            return int(field[6:field.index("]")])
        except ValueError:
            return None
    return None


# --- mission → items ---------------------------------------------------------------------------


def items_from_mission(mission: Mission, site: Site) -> Plan:
    """The MAVLink items a morphquad mission maps to (for download), with each step's items."""
    items: list[MissionItem] = []
    owners: list[tuple[int, ...]] = []
    speed = DEFAULT_SPEED_M_S

    def position(p_w_m: Vec3) -> tuple[int, int, int, float]:
        """(frame, x, y, z) of a world point: global relative-altitude with an origin, local NED without."""
        ned = enu_to_ned(p_w_m)
        if site.origin is None:
            return C.MAV_FRAME_LOCAL_NED, int(round(ned[0] * 1e4)), int(round(ned[1] * 1e4)), ned[2]
        lat, lon, _ = geodetic_from_ned(site.origin, ned[0], ned[1], ned[2])
        return C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, to_deg_e7(lat), to_deg_e7(lon), p_w_m[2] - site.home_z_m

    def add(command: int, *params: float, at: Vec3 | None = None, frame: int = C.MAV_FRAME_MISSION) -> int:
        p = list(params) + [math.nan] * (4 - len(params))
        x = y = 0
        z = math.nan
        if at is not None:
            frame, x, y, z = position(at)
        items.append(MissionItem(len(items), frame, command, p[0], p[1], p[2], p[3], x, y, z))
        return len(items) - 1

    def set_speed(v: float) -> list[int]:
        nonlocal speed
        if abs(v - speed) < 1e-6:
            return []
        speed = v
        return [add(C.MAV_CMD_DO_CHANGE_SPEED, 1.0, v, -1.0, 0.0)]

    here = site.home_w_m or (0.0, 0.0, 0.0)
    for step in mission.steps:
        seqs: list[int] = []
        if isinstance(step, Takeoff):
            seqs.append(add(C.MAV_CMD_NAV_TAKEOFF, at=(here[0], here[1], step.altitude_m)))
        elif isinstance(step, Goto):
            seqs += set_speed(step.speed_m_s)
            seqs.append(add(C.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, _heading_deg(step.yaw_rad), at=step.position_w_m))
            here = step.position_w_m
        elif isinstance(step, Hover):
            if step.position_w_m is not None:
                seqs.append(add(C.MAV_CMD_NAV_LOITER_TIME, step.duration_s, 0.0, 0.0, math.nan, at=step.position_w_m))
            else:
                seqs.append(add(C.MAV_CMD_NAV_DELAY, step.duration_s, -1.0, -1.0, -1.0))
        elif isinstance(step, Morph):
            fold = step.target_fold_rad(site.fold_min_rad, site.fold_max_rad, site.servo_max_rad)
            if step.rate_rad_s is None and not step.parallel:
                seqs.append(add(C.MAV_CMD_DO_SET_ACTUATOR, actuator_from_fold(fold, site), math.nan, math.nan,
                                math.nan))
                items[-1] = replace(items[-1], z=0.0)
            else:
                rate = math.degrees(step.rate_rad_s) if step.rate_rad_s is not None else 0.0
                seqs.append(add(MAV_CMD_FOLD, math.degrees(fold), rate, 1.0 if step.parallel else 0.0))
        elif isinstance(step, Circle):
            seqs += set_speed(step.speed_m_s)
            radius = step.radius_m if step.direction is Direction.CW else -step.radius_m
            seqs.append(add(C.MAV_CMD_NAV_LOITER_TURNS, step.laps, 0.0, radius, 0.0,
                            at=(step.centre_w_m[0], step.centre_w_m[1], step.altitude_m)))
        elif isinstance(step, Grasp):
            obj = mission.object_named(step.object_name)
            top = obj.top_w_m if obj is not None else here
            seqs.append(add(MAV_CMD_GRASP, step.approach_height_m, step.descend_speed_m_s, step.hold_s, at=top))
        elif isinstance(step, TraverseGap):
            gap = mission.gap_named(step.gap_name)
            seqs.append(add(MAV_CMD_GAP, step.margin_m if step.margin_m is not None else math.nan,
                            at=gap.centre_w_m if gap is not None else here))
        elif isinstance(step, Release):
            seqs.append(add(C.MAV_CMD_DO_GRIPPER, 1.0, float(C.GRIPPER_ACTION_RELEASE)))
        elif isinstance(step, Land):
            seqs.append(add(C.MAV_CMD_NAV_LAND, math.nan, math.nan, math.nan, math.nan))
            frame = C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if site.origin is not None else C.MAV_FRAME_LOCAL_NED
            items[-1] = replace(items[-1], frame=frame, z=0.0)
        owners.append(tuple(seqs))
    return Plan(tuple(items), mission, tuple(owners))


# --- transfer ----------------------------------------------------------------------------------


@dataclass(slots=True)
class _Upload:
    partner: tuple[int, int]
    items: list[MissionItem | None]  # None: not received yet
    next_seq: int
    asked_s: float
    retries: int


@dataclass(slots=True)
class _Download:
    partner: tuple[int, int]
    items: tuple[MissionItem, ...]
    last_s: float


class MissionTransfer:
    """One link's mission protocol state. Each call returns the messages to send.

    ``plan_items`` (a callable) gives the items a download sends; ``on_uploaded(items, partner)`` is
    called with a completed upload and returns the MISSION_ACK result (MAV_MISSION_ACCEPTED or an
    error) — the caller validates and says why; ``on_clear(partner)`` likewise for MISSION_CLEAR_ALL.
    """

    def __init__(self, plan_items: Callable[[], tuple[MissionItem, ...]],
                 on_uploaded: Callable[[tuple[MissionItem, ...], tuple[int, int]], int],
                 on_clear: Callable[[tuple[int, int]], int], warn: Callable[[str], None]) -> None:
        self._plan_items, self._on_uploaded, self._on_clear, self._warn = plan_items, on_uploaded, on_clear, warn
        self.upload: _Upload | None = None
        self.download: _Download | None = None

    @staticmethod
    def _ack(partner: tuple[int, int], result: int, mission_type: int = C.MAV_MISSION_TYPE_MISSION) -> Any:
        return C.MAVLink_mission_ack_message(partner[0], partner[1], result, mission_type)

    def _request(self, now: float) -> Any:
        up = self.upload
        assert up is not None, "a request is only made during an upload"
        up.asked_s = now
        return C.MAVLink_mission_request_int_message(up.partner[0], up.partner[1], up.next_seq,
                                                     C.MAV_MISSION_TYPE_MISSION)

    def handle(self, now: float, msg: Any, partner: tuple[int, int]) -> list[Any]:
        kind = msg.get_type()
        mission_type = getattr(msg, "mission_type", C.MAV_MISSION_TYPE_MISSION)
        if kind == "MISSION_COUNT":
            return self._count(now, msg, partner, mission_type)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(now, msg, partner)
        if kind == "MISSION_REQUEST_LIST":
            if mission_type != C.MAV_MISSION_TYPE_MISSION:  # no polygon fence, no rally points: empty lists
                return [C.MAVLink_mission_count_message(partner[0], partner[1], 0, mission_type)]
            items = self._plan_items()
            self.download = _Download(partner, items, now) if items else None
            return [C.MAVLink_mission_count_message(partner[0], partner[1], len(items), mission_type)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if mission_type != C.MAV_MISSION_TYPE_MISSION:
                return [self._ack(partner, C.MAV_MISSION_INVALID_SEQUENCE, mission_type)]
            down = self.download
            items = down.items if down is not None and down.partner == partner else self._plan_items()
            if not 0 <= msg.seq < len(items):
                return [self._ack(partner, C.MAV_MISSION_INVALID_SEQUENCE)]
            if down is not None:
                down.last_s = now
            return [items[msg.seq].message(partner, msg.seq == 0, as_int=kind == "MISSION_REQUEST_INT")]
        if kind == "MISSION_ACK":
            if self.download is not None and self.download.partner == partner:
                self.download = None  # the download is complete (or the client gave up)
            if self.upload is not None and self.upload.partner == partner and msg.type != C.MAV_MISSION_ACCEPTED:
                self.upload = None  # the client cancelled its upload
            return []
        if kind == "MISSION_CLEAR_ALL":
            if mission_type in (C.MAV_MISSION_TYPE_FENCE, C.MAV_MISSION_TYPE_RALLY):
                return [self._ack(partner, C.MAV_MISSION_ACCEPTED, mission_type)]  # nothing to clear
            return [self._ack(partner, self._on_clear(partner), mission_type)]
        return []

    def _count(self, now: float, msg: Any, partner: tuple[int, int], mission_type: int) -> list[Any]:
        if mission_type in (C.MAV_MISSION_TYPE_FENCE, C.MAV_MISSION_TYPE_RALLY):
            if msg.count == 0:
                return [self._ack(partner, C.MAV_MISSION_ACCEPTED, mission_type)]
            self._warn("geofence and rally plans are not supported: the geofence is the box of parameters "
                       "MQ_GF_MIN_* / MQ_GF_MAX_*" if mission_type == C.MAV_MISSION_TYPE_FENCE
                       else "rally points are not supported")
            return [self._ack(partner, C.MAV_MISSION_UNSUPPORTED, mission_type)]
        if mission_type != C.MAV_MISSION_TYPE_MISSION:
            return [self._ack(partner, C.MAV_MISSION_UNSUPPORTED, mission_type)]
        if self.upload is not None and self.upload.partner != partner:
            self._warn("mission upload refused: another upload is in progress on this link")
            return [self._ack(partner, C.MAV_MISSION_DENIED)]
        if msg.count == 0:
            self.upload = None
            return [self._ack(partner, self._on_clear(partner))]
        if msg.count > MAX_ITEMS:
            self._warn(f"mission upload refused: {msg.count} items, at most {MAX_ITEMS}")
            return [self._ack(partner, C.MAV_MISSION_NO_SPACE)]
        self.upload = _Upload(partner, [None] * msg.count, 0, now, 0)
        return [self._request(now)]

    def _item(self, now: float, msg: Any, partner: tuple[int, int]) -> list[Any]:
        up = self.upload
        if up is None or up.partner != partner:
            return []  # not uploading: a stray or late item (the protocol says ignore)
        if getattr(msg, "mission_type", 0) != C.MAV_MISSION_TYPE_MISSION:
            return []
        if msg.seq != up.next_seq:
            return [self._request(now)] if msg.seq > up.next_seq else []  # ask again for the one we need
        up.items[msg.seq] = MissionItem.of(msg)
        up.next_seq += 1
        up.retries = 0
        if up.next_seq < len(up.items):
            return [self._request(now)]
        self.upload = None
        items = tuple(item for item in up.items if item is not None)  # all of them: received in order
        return [self._ack(partner, self._on_uploaded(items, partner))]

    def service(self, now: float) -> list[Any]:
        """Re-request an item that did not come; give up after ``RETRIES``; forget stale downloads."""
        out = []
        up = self.upload
        if up is not None and now - up.asked_s > RETRY_S:
            if up.retries >= RETRIES:
                self.upload = None
                self._warn(f"mission upload cancelled: item {up.next_seq} never came")
                out.append(self._ack(up.partner, C.MAV_MISSION_OPERATION_CANCELLED))
            else:
                up.retries += 1
                out.append(self._request(now))
        if self.download is not None and now - self.download.last_s > DOWNLOAD_IDLE_S:
            self.download = None
        return out


__all__ = ["MAV_CMD_FOLD", "MAV_CMD_GAP", "MAV_CMD_GRASP", "MAX_ITEMS", "MissionItem", "MissionTransfer", "Plan",
           "PlanRejected", "Site", "actuator_from_fold", "command_name", "fold_from_actuator", "item_position_w_m",
           "items_from_mission", "mission_from_items", "step_of_error"]
