"""Sans-IO MAVLink 2 for ground tools (QGroundControl, MAVProxy, MAVSDK): deploy/MAVLINK.md.

``MavlinkGcs`` is the vehicle as the ground tools see it, shared by every link: its identity,
its parameters (companion/params.py), home, the mission the daemon holds. ``GcsLink`` is one
endpoint (one UDP socket in the shell): ``receive(now, datagram, vehicle)`` parses and checks
the bytes, carries out what they ask of ``vehicle`` (a ``FlightCore``: ``command``,
``settings``, ``apply_settings``, ``mode``) and returns the frames to send back;
``service(now, telemetry, events, vehicle)`` returns what is due (heartbeat, telemetry streams,
STATUSTEXT, the parameter list being sent). No sockets, no clock, no threads; the codec is
pymavlink's generated dialect ``pymavlink.dialects.v20.common`` (never ``mavutil``). Neither
call raises on any input bytes: what is bad is counted (``LinkStats``) and dropped.

Identity (why: deploy/MAVLINK.md): HEARTBEAT from component 1 (MAV_COMP_ID_AUTOPILOT1) as
``MAV_AUTOPILOT_PX4``, ``MAV_TYPE_QUADROTOR``, with PX4 custom modes ``main << 16 | sub << 24``
(PX4's px4_custom_mode.h layout, which MAVSDK and QGroundControl decode) and the
SAFETY_ARMED bit of base_mode for the armed state. Parameters are PX4 style: INT32 values
travel bit-cast in the float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).

Frames: every position, velocity, attitude and rate goes through companion/links/frames.py
(ENU/FLU inside, NED/FRD on the wire), nowhere else.

Signing (https://mavlink.io/en/guide/message_signing.html): per link, from a 32-byte key.
Outgoing frames are signed by pymavlink's own signing on the link's transmit ``MAVLink``
object. Incoming signatures are checked here, not by pymavlink's ``decode``: pymavlink records
a stream's timestamp *before* it checks the signature (``check_signature``), so one forged frame
with a far-future timestamp would lock the real ground station out as "replayed". Here a
timestamp is recorded only for a frame whose signature is good. On a signed link, unsigned
frames are accepted only for reading (HEARTBEAT, parameter reads, MAV_CMD_REQUEST_MESSAGE), so
a tool without the key still sees telemetry; commands, parameter sets and setpoints must be
signed, and are rejected and counted otherwise (unsigned, bad signature, replayed).
"""

from __future__ import annotations

import hashlib
import math
import struct
import unicodedata
import zlib
from dataclasses import dataclass, fields, replace
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from companion import commands as cmds
from companion.commands import CommandResult
from companion.links.frames import (
    attitude_from_euler_ned_frd,
    enu_flu_to_ned_frd,
    enu_to_ned,
    euler_ned_frd_from_attitude,
    euler_zyx_from_quat,
    flu_to_frd,
    ned_to_enu,
)
from companion.links.geodesy import GeodesyError, GeoOrigin, check_origin, geodetic_from_ned, ned_from_geodetic, \
    to_deg_e7
from companion.links.mavlink_mission import (MissionItem, MissionTransfer, Plan, PlanRejected, Site, command_name,
                                             items_from_mission, mission_from_items, step_of_error)
from companion.messages import Event, Mode, SEVERITIES
from companion.mission.schema import DEFAULT_ACCEL_M_S2, DEFAULT_SPEED_M_S, Goto, Mission
from companion.params import INT32, GroundParams, ParamError, ParamRegistry
from companion.quaternion import quat_rotate
from companion.safety import (check_battery, check_estimator, check_geofence, check_imu_fresh, check_mocap_consistent,
                              check_mocap_fresh, check_serial_link)

# --- identity -------------------------------------------------------------------------------

COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1: MAVSDK only finds an autopilot on component 1
AUTOPILOT = mavlink.MAV_AUTOPILOT_PX4
VEHICLE_TYPE = mavlink.MAV_TYPE_QUADROTOR
# The PX4 release whose MAVLink interface this vehicle follows: 1.15.0, type official (PX4's
# major << 24 | minor << 16 | patch << 8 | type layout, FIRMWARE_VERSION_TYPE_OFFICIAL = 255). QGroundControl
# warns below 1.4.1. The project's own version travels in flight_custom_version (8 ASCII bytes).
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
PROJECT_VERSION = "0.1.0"  # pyproject.toml [project] version (a test keeps the two equal)

# PX4 custom modes (PX4 src/modules/commander/px4_custom_mode.h): main mode in bits 16-23,
# sub mode in bits 24-31 of HEARTBEAT.custom_mode.
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED = 5, 6, 7
PX4_SUB_READY, PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_MISSION, PX4_SUB_RTL, PX4_SUB_LAND = 1, 2, 3, 4, 5, 6

#: The core's modes (companion/flight.py MODES) as PX4 (main, sub) modes. On the ground the vehicle
#: is in Hold, as a PX4 multicopter without a stick: AUTO.READY has no name in pymavlink (UNKNOWN).
MODE_TO_PX4: dict[str, tuple[int, int]] = {
    "disarmed": (PX4_MAIN_AUTO, PX4_SUB_LOITER),
    "idle": (PX4_MAIN_AUTO, PX4_SUB_LOITER),
    "takeoff": (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF),
    "mission": (PX4_MAIN_AUTO, PX4_SUB_MISSION),
    "hold": (PX4_MAIN_AUTO, PX4_SUB_LOITER),
    "land": (PX4_MAIN_AUTO, PX4_SUB_LAND),
    "offboard": (PX4_MAIN_OFFBOARD, 0),
    "descend": (PX4_MAIN_AUTO, PX4_SUB_LAND),  # PX4 reports its Descend state as AUTO.LAND too
}


def px4_custom_mode(main: int, sub: int) -> int:
    return (main << 16) | (sub << 24)


def px4_mode_of(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# --- telemetry streams ----------------------------------------------------------------------

FOLD_NAME, FOLD_COMMAND_NAME = "FOLD_DEG", "FOLD_CMD"  # NAMED_VALUE_FLOAT names of the fold state

#: Streams and their default rates (Hz), per link; SET_MESSAGE_INTERVAL changes them.
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20.0,
    mavlink.MAVLINK_MSG_ID_ODOMETRY: 10.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 10.0,
    mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 5.0,  # the fold state: FOLD_DEG and FOLD_CMD
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.0,  # only with a geodetic origin (default rate then 10 Hz)
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.0,  # sent when it is set or changes, and on request
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,  # as PX4; and at once when the current item changes
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 0.0,
}
GLOBAL_RATE_HZ = 10.0
MAX_RATE_HZ = 100.0  # a faster request is clamped to this
HEARTBEAT_PERIOD_S = 1.0
PARAMS_PER_SERVICE = 2  # parameter list pacing: at a 400 Hz loop, the whole list in ~0.2 s
MAX_QUEUE = 2000  # frames queued for one link at most (older ones are dropped, counted)

#: Messages a tool without the key may send on a signed link: reading only.
UNSIGNED_READ_MESSAGES = frozenset((mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
                                    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mavlink.MAVLINK_MSG_ID_TIMESYNC))
UNSIGNED_READ_COMMANDS = frozenset((mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
                                    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES))

# Signing timestamps: units of 10 µs since 2015-01-01 00:00:00 UTC (message_signing.html).
SIGNING_EPOCH_UNIX_S = 1420070400.0
REPLAY_WINDOW = 6_000_000  # a new stream's first timestamp may be at most one minute behind ours

# Commands (MAV_CMD) handled; the rest are answered MAV_RESULT_UNSUPPORTED.
MAV_CMD_FOLD = mavlink.MAV_CMD_USER_1  # 31010: param1 fold angle in deg, param2 rate in deg/s (NaN: default)
DO_SET_ACTUATOR_FOLD = 0  # DO_SET_ACTUATOR actuator 1 (param1, param7 = 0) is the fold: −1 stretched … +1 folded
GRIPPER_RELEASE, GRIPPER_GRAB = mavlink.GRIPPER_ACTION_RELEASE, mavlink.GRIPPER_ACTION_GRAB

_SEVERITY = {name: i for i, name in enumerate(SEVERITIES)}  # MAV_SEVERITY values are this order
_MISSION_MESSAGES = frozenset((mavlink.MAVLINK_MSG_ID_MISSION_COUNT, mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
                               mavlink.MAVLINK_MSG_ID_MISSION_ITEM, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
                               mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
                               mavlink.MAVLINK_MSG_ID_MISSION_ACK, mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL))
_GLOBAL_COMMAND_FRAMES = frozenset((mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
_STATUSTEXT_LEN = 50
_V1, _V2 = 0xFE, 0xFD
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_SIG_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_INT32_MAX = 2**31 - 1
_UINT16_MAX = 0xFFFF
_FLOAT = struct.Struct("<f")
_INT = struct.Struct("<i")


def int_to_param_float(value: int) -> float:
    """An INT32 parameter as the float that carries its bytes (PX4's bytewise encoding)."""
    return _FLOAT.unpack(_INT.pack(int(value)))[0]


def param_float_to_int(value: float) -> int:
    return _INT.unpack(_FLOAT.pack(value))[0]


def load_signing_key(path: str) -> bytes:
    """A 32-byte signing key from a file: 64 hex digits (one line) or 32 raw bytes.

    Raises ValueError (what and where) on anything else; OSError if unreadable.
    """
    with open(path, "rb") as f:
        data = f.read(4096)
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise ValueError(f"{path}: a signing key must be 64 hex digits or 32 raw bytes, got {len(data)} bytes")


def signing_timestamp(unix_s: float) -> int:
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


class Vehicle(Protocol):
    """What a link needs of the flight core (companion/flight.py FlightCore)."""

    mode: str

    @property
    def settings(self) -> Any: ...

    @property
    def mission(self) -> Any: ...

    def command(self, now: float, cmd: cmds.Command) -> CommandResult: ...

    def apply_settings(self, now: float, settings: Any) -> CommandResult: ...

    def health(self, now: float) -> Any: ...

    def arming_report(self, now: float) -> tuple[str, ...]: ...

    def check_mission(self, mission: Any) -> list: ...


_ASCII = {"°": " deg", "−": "-", "–": "-", "—": "-", "…": "...", "×": "x", "·": "*", "≥": ">=", "≤": "<=",
          "±": "+/-", "²": "^2", "³": "^3", "µ": "u", "μ": "u", "α": "alpha", "γ": "gamma", "Γ": "Gamma",
          "ω": "omega", "Δ": "delta", "→": "->", "←": "<-", "↔": "<->", "‘": "'", "’": "'", "“": '"', "”": '"',
          "⁻¹": "^-1", "⁻": "^-", "¹": "^1", "≈": "~", "≠": "!=", "∞": "inf"}


def ascii_text(text: str) -> str:
    """``text`` in plain ASCII for STATUSTEXT (MAVLink's char[50] is ASCII; tools print UTF-8 as garbage):
    units spelled out (``°`` → `` deg``), typography simplified, accents dropped, anything else ``?``."""
    if text.isascii():
        return text
    out = []
    for ch in text:
        if ch.isascii():
            out.append(ch)
        elif ch in _ASCII:
            out.append(_ASCII[ch])
        else:
            plain = unicodedata.normalize("NFKD", ch).encode("ascii", "ignore").decode()
            out.append(plain or "?")
    return "".join(out).replace("  deg", " deg")


MISSION_ID_PREFIX = "mavlink-plan-"  # mission ids of plans uploaded over MAVLink (MavlinkGcs.plan_id)
REPOSITION_ID = "mavlink-reposition"  # a DO_REPOSITION flight: reported as Hold, as PX4 does


@dataclass(slots=True)
class LinkStats:
    """Counters of one link since it opened."""

    datagrams_in: int = 0
    bytes_in: int = 0
    frames_in: int = 0  # well-formed frames (CRC good), before signing checks
    bad_frames: int = 0  # runs of bytes that were no well-formed frame
    unknown_messages: int = 0  # ids outside the common dialect (no CRC to check them by)
    unsigned_rejected: int = 0  # on a signed link: an unsigned frame that needed a signature
    bad_signature: int = 0  # signed with another key, or altered
    replayed: int = 0  # good signature, old timestamp
    unsigned_accepted: int = 0  # on a signed link: unsigned reads (HEARTBEAT, parameter reads)
    not_for_us: int = 0  # addressed to another system or component
    ignored: int = 0  # well-formed messages this vehicle does not act on
    rejected_values: int = 0  # messages with values out of range or not finite
    commands: int = 0
    commands_accepted: int = 0
    commands_refused: int = 0
    param_sets: int = 0
    param_sets_refused: int = 0
    setpoints: int = 0
    frames_out: int = 0
    bytes_out: int = 0
    queue_dropped: int = 0

    def summary(self) -> str:
        return " ".join(f"{f.name}={getattr(self, f.name)}" for f in fields(self))


@dataclass(slots=True)
class _Stream:
    interval_s: float  # 0: off
    due_s: float


class MavlinkGcs:
    """The vehicle side shared by every ground link: identity, parameters, home, mission."""

    def __init__(self, registry: ParamRegistry, *, system_id: int = 1, uid: int = 0,
                 ground: GroundParams = GroundParams(), origin: GeoOrigin | None = None,
                 mission: Any = None) -> None:
        if not (isinstance(system_id, int) and 1 <= system_id <= 255):
            raise ValueError(f"system_id must be 1..255, got {system_id!r}")
        self.registry = registry
        self.system_id = system_id
        self.uid = uid & 0xFFFFFFFFFFFFFFFF
        self.ground = ground
        self.origin = origin
        self.mission = mission  # the mission MAV_CMD_MISSION_START flies (the daemon's --mission)
        self.links: list[GcsLink] = []
        self.overlay: dict[str, float | int] = {}  # parameters set over MAVLink (persisted by the shell)
        self.overlay_dirty = False
        self.home_w_m: tuple[float, float, float] | None = None
        self._armed = False
        self.reboot_requested = False
        # The mission protocol (companion/links/mavlink_mission.py): the plan uploaded over MAVLink,
        # the item a start begins at, and what the flying mission's progress looks like as items.
        self.plan: Plan | None = None
        self.plan_count = 0  # uploads accepted so far: the plan's mission id is MISSION_ID_PREFIX + this
        self.start_seq = 0
        self.active: Plan | None = None  # the plan of the mission flying now (uploaded, or mapped from the core's)
        self.active_offset = 0  # the step of ``active`` the flight started at
        self.current_seq = 0
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        self.reached: tuple[int, ...] = ()  # items reached this tick (every link sends MISSION_ITEM_REACHED)
        self.current_changed = False
        self.finished_plan: Plan | None = None
        self._last_step = -1
        self._was_flying = False
        self._reached_seq = -1
        self._mapped: tuple[Any, Plan, Site] | None = None
        self.vehicle_fold: tuple[float, float, float] = (0.0, math.radians(70.0), math.radians(50.0))

    def link(self, name: str = "gcs", *, signing_key: bytes | None = None, signing_link_id: int = 0,
             unix_offset_s: float = 0.0) -> GcsLink:
        link = GcsLink(self, name, signing_key=signing_key, signing_link_id=signing_link_id,
                       unix_offset_s=unix_offset_s)
        self.links.append(link)
        return link

    def observe(self, telemetry: Any, vehicle: Vehicle | None = None) -> None:
        """Once per tick: home (where the estimate is while disarmed, frozen at arming, as PX4) and
        the flying mission's progress as items (MISSION_CURRENT, MISSION_ITEM_REACHED)."""
        armed = bool(telemetry.armed)
        est = telemetry.estimate
        if not armed and est.converged:
            self.home_w_m = est.position_w_m
        self._armed = armed
        if vehicle is not None:
            params = vehicle.settings.vehicle
            self.vehicle_fold = (params.frame.fold_min_rad, params.frame.fold_max_rad, params.servo.servo_max_rad)
            self._progress(telemetry, vehicle)

    def site(self) -> Site:
        return Site(self.origin, self.home_w_m, *self.vehicle_fold)

    def _plan_of(self, mission: Any, mission_id: str) -> Plan | None:
        """The items of a mission the core flies: the uploaded plan's, or the mission mapped (cached)."""
        if mission is None or mission_id == REPOSITION_ID:
            return None
        if self.plan is not None and mission_id == MISSION_ID_PREFIX + str(self.plan_count):
            return self.plan
        site = self.site()
        if self._mapped is None or self._mapped[0] is not mission or (self._mapped[2] != site and not self._armed):
            self._mapped = (mission, items_from_mission(mission, site), site)  # home is frozen once armed
        return self._mapped[1]

    def _progress(self, t: Any, vehicle: Vehicle) -> None:
        """MISSION_CURRENT / MISSION_ITEM_REACHED from the core's mission step (telemetry.step_index)."""
        self.reached = ()
        self.current_changed = False
        flying = t.mode == Mode.MISSION and t.mission_id != REPOSITION_ID and t.step_index >= 0
        if flying:
            plan = self._plan_of(vehicle.mission, t.mission_id)
            if plan is not None and plan is not self.active:
                self.active, self._last_step, self._reached_seq = plan, -1, -1
                # a plan started at an item (MISSION_SET_CURRENT) flies the steps from there: offset
                self.active_offset = max(0, len(plan.mission.steps) - t.step_count) if t.step_count else 0
        plan = self.active
        if plan is None:
            state = mavlink.MISSION_STATE_NOT_STARTED if self.plan is not None or self.mission is not None \
                else mavlink.MISSION_STATE_NO_MISSION
            self._set_state(state, self.start_seq)
            return
        owners = plan.step_items
        if flying:
            self._was_flying = True
            step = min(t.step_index + self.active_offset, len(owners) - 1)
            if self._last_step >= 0 and step > self._last_step:
                for k in range(self._last_step, step):
                    self._reach(owners[k])
            self._last_step = step
            if t.mission_finished:
                self._finish(plan)
            else:
                # the step's own item (a speed change before a waypoint is done at once, as in PX4)
                self._set_state(mavlink.MISSION_STATE_ACTIVE, owners[step][-1] if owners[step] else self.current_seq)
            return
        if not self._was_flying:
            return
        if t.mode == Mode.HOLD and vehicle.mission is not None:  # paused: Resume (or AUTO.MISSION) continues
            self._set_state(mavlink.MISSION_STATE_PAUSED, self.current_seq)
        elif self._last_step == len(owners) - 1 and t.failsafe in ("none", "warn") and (t.mission_finished
                                                                                       or t.landed):
            self._finish(plan)  # the last step completed: hovering at its end, or landed by it
        else:  # aborted (land, kill, failsafe): nothing more is reached; the plan stays
            self.active, self._was_flying, self._last_step = None, False, -1
            self._set_state(mavlink.MISSION_STATE_NOT_STARTED, self.current_seq)

    def _reach(self, items: tuple[int, ...]) -> None:
        """A step is done: its last item is reached (once: an item that made two steps, once)."""
        if items and items[-1] > self._reached_seq:
            self._reached_seq = items[-1]
            self.reached += (items[-1],)

    def _finish(self, plan: Plan) -> None:
        self._reach(plan.step_items[-1])
        self.active, self._was_flying, self._last_step, self._reached_seq = None, False, -1, -1
        self.finished_plan = plan
        self._set_state(mavlink.MISSION_STATE_COMPLETE, len(plan.items))

    def _set_state(self, state: int, seq: int) -> None:
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE and state == mavlink.MISSION_STATE_NOT_STARTED:
            return  # a completed plan stays complete until it is uploaded again, cleared or restarted
        if (state, seq) != (self.mission_state, self.current_seq):
            self.mission_state, self.current_seq = state, seq
            self.current_changed = True

    def plan_items(self) -> tuple[MissionItem, ...]:
        """What a mission download sends: the mission flying (as items), else the uploaded plan, else the
        daemon's --mission as items; empty when there is none."""
        if self.active is not None:
            return self.active.items
        if self.plan is not None:
            return self.plan.items
        if self.mission is not None:
            plan = self._plan_of(self.mission, "")
            return plan.items if plan is not None else ()
        return ()

    def total_items(self) -> int:
        return len(self.active.items) if self.active is not None else len(self.plan_items())

    def set_origin(self, origin: GeoOrigin) -> None:
        self.origin = origin
        self._mapped = None
        for link in self.links:
            link.origin_set()

    # --- parameters ---------------------------------------------------------------------------

    def param_value(self, vehicle: Vehicle, name: str) -> float | int:
        return self.registry.get(vehicle.settings, self.ground, name)

    def set_param(self, now: float, vehicle: Vehicle, name: str, value: float | int) -> tuple[bool, str]:
        """Range-check, hand to the core, record for persistence; (accepted, reason)."""
        try:
            settings, ground = self.registry.set(vehicle.settings, self.ground, name, value)
        except ParamError as exc:
            return False, str(exc)
        spec = self.registry.spec(name)
        if spec.path[0] == "ground":
            self.ground = ground
        else:
            result = vehicle.apply_settings(now, settings)
            if not result.accepted:
                return False, f"{name}: {result.reason}"
        self.overlay[name] = self.param_value(vehicle, name)
        self.overlay_dirty = True
        for link in self.links:
            link.queue_param(vehicle, name)
        return True, ""


class GcsLink:
    """One MAVLink endpoint: its own sequence numbers, signing state, streams and parameter transfer."""

    def __init__(self, gcs: MavlinkGcs, name: str, *, signing_key: bytes | None, signing_link_id: int,
                 unix_offset_s: float) -> None:
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("a signing key is 32 bytes")
        if not 0 <= signing_link_id <= 255:
            raise ValueError("signing_link_id must be 0..255")
        self.gcs, self.name = gcs, name
        self._rx = mavlink.MAVLink(file=None)  # never given the key: signatures are checked here
        self._tx = mavlink.MAVLink(file=None, srcSystem=gcs.system_id, srcComponent=COMPONENT_ID)
        self.signing_key = signing_key
        if signing_key is not None:
            s = self._tx.signing
            s.secret_key, s.sign_outgoing, s.link_id = signing_key, True, signing_link_id
        self._unix_offset_s = unix_offset_s  # daemon clock → Unix time, for signing timestamps
        self._sign_ts = 0
        self._streams_ts: dict[tuple[int, int, int], int] = {}
        self.stats = LinkStats()
        self.last_ground_s = -math.inf
        self._t0: float | None = None
        self._streams = {mid: _Stream(1.0 / hz if hz > 0.0 else 0.0, 0.0) for mid, hz in self._defaults().items()}
        self._next_heartbeat = -math.inf
        self._next_due = -math.inf  # the earliest stream due (the tick skips the streams before it)
        self._queue: list[bytes] = []
        self._param_cursor: int | None = None
        self._statustext_id = 0
        self._setpoint_told: set[str] = set()  # why offboard setpoints were refused, each told once (STATUSTEXT)
        self._last_command: tuple[tuple[int, int, int], float, int] | None = None  # (source+cmd, time, result)
        self._cmd_frame = mavlink.MAV_FRAME_GLOBAL  # the frame of the command being handled (COMMAND_INT's)
        self._last_mode, self._last_mission_id = "", ""
        self._ctx: tuple[float, Any] = (0.0, None)  # (now, vehicle) of the message being handled
        self.missions = MissionTransfer(self.gcs.plan_items, self._plan_uploaded, self._plan_cleared,
                                        lambda text: self.statustext("warning", text))

    def _defaults(self) -> dict[int, float]:
        rates = dict(DEFAULT_RATES_HZ)
        if self.gcs.origin is not None:
            rates[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] = GLOBAL_RATE_HZ
        return rates

    # --- time -----------------------------------------------------------------------------

    def _boot_ms(self, now: float) -> int:
        if self._t0 is None:
            self._t0 = now
        return int((now - self._t0) * 1000.0) & 0xFFFFFFFF

    def _tick_signing(self, now: float) -> None:
        ts = signing_timestamp(now + self._unix_offset_s)
        if ts > self._sign_ts:
            self._sign_ts = ts
        if self.signing_key is not None and self._tx.signing.timestamp < self._sign_ts:
            self._tx.signing.timestamp = self._sign_ts

    # --- sending ----------------------------------------------------------------------------

    def _pack(self, msg: mavlink.MAVLink_message) -> bytes:
        frame = msg.pack(self._tx)
        self._tx.seq = (self._tx.seq + 1) & 0xFF  # pymavlink's pack() does not advance it
        self.stats.frames_out += 1
        self.stats.bytes_out += len(frame)
        return frame

    def _emit(self, msg: mavlink.MAVLink_message) -> None:
        if len(self._queue) >= MAX_QUEUE:
            self._queue.pop(0)
            self.stats.queue_dropped += 1
        self._queue.append(self._pack(msg))

    def _take(self) -> list[bytes]:
        out, self._queue = self._queue, []
        return out

    # --- receiving ------------------------------------------------------------------------

    def receive(self, now: float, data: bytes, vehicle: Vehicle) -> list[bytes]:
        """One datagram in; the frames to send back out. Never raises on ``data``."""
        self.stats.datagrams_in += 1
        try:
            buf = bytes(data)
        except TypeError:
            self.stats.bad_frames += 1
            return self._take()
        self.stats.bytes_in += len(buf)
        self._tick_signing(now)
        for msg, signed_ok in self._frames(buf):
            try:
                self._handle(now, msg, signed_ok, vehicle)
            except Exception:  # noqa: BLE001 - a message we cannot handle is counted, never fatal
                self.stats.rejected_values += 1
        return self._take()

    def _frames(self, buf: bytes):
        """(message, authenticated) for each well-formed frame; counts the rest."""
        size, i, bad_run = len(buf), 0, False
        while i < size:
            b = buf[i]
            if b != _V2 and b != _V1:
                bad_run = True
                i += 1
                continue
            if size - i < 3:
                break
            if b == _V2:
                flags = buf[i + 2]
                if flags & ~_SIGNED:
                    bad_run = True
                    i += 1
                    continue
                end = i + buf[i + 1] + 12 + (_SIG_LEN if flags & _SIGNED else 0)
            else:
                flags = 0
                end = i + buf[i + 1] + 8
            if end > size:
                bad_run = True
                i += 1
                continue
            frame = buf[i:end]
            try:
                msg = self._rx.decode(bytearray(frame))
            except Exception:  # noqa: BLE001 - MAVError, and others on odd bytes
                bad_run = True
                i += 1
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):
                self.stats.unknown_messages += 1
                i += 1
                continue
            if bad_run:
                self.stats.bad_frames += 1
                bad_run = False
            self.stats.frames_in += 1
            yield msg, self._authenticate(frame, flags, msg)
            i = end
        if bad_run or i < size:
            self.stats.bad_frames += 1

    def _authenticate(self, frame: bytes, flags: int, msg: mavlink.MAVLink_message) -> bool | None:
        """True: signed with our key, fresh; None: unsigned (or the link is unsigned); False: rejected."""
        key = self.signing_key
        if key is None:
            return None
        if not flags & _SIGNED:
            return None
        link_id = frame[-13]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        digest = hashlib.sha256(key + frame[:-6]).digest()[:6]
        if digest != frame[-6:]:
            self.stats.bad_signature += 1
            return False
        stream = (link_id, msg.get_srcSystem(), msg.get_srcComponent())
        last = self._streams_ts.get(stream)
        if (last is not None and timestamp <= last) or (last is None and timestamp + REPLAY_WINDOW < self._sign_ts):
            self.stats.replayed += 1
            return False
        if len(self._streams_ts) > 256 and stream not in self._streams_ts:
            self._streams_ts.clear()  # bounded: a flood of made-up streams costs their history, not memory
        self._streams_ts[stream] = timestamp
        if timestamp > self._sign_ts:
            self._sign_ts = timestamp
        return True

    def _permitted(self, msg: mavlink.MAVLink_message, auth: bool | None) -> bool:
        """Signing policy: on a signed link only reads may come unsigned."""
        if self.signing_key is None:
            return True
        if auth is True:
            return True
        if auth is False:
            return False  # counted as bad signature or replay already
        mid = msg.get_msgId()
        if mid in UNSIGNED_READ_MESSAGES or (mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG
                                             and msg.command in UNSIGNED_READ_COMMANDS):
            self.stats.unsigned_accepted += 1
            return True
        self.stats.unsigned_rejected += 1
        return False

    def _for_us(self, target_system: int, target_component: int | None) -> bool:
        ok = target_system in (0, self.gcs.system_id) and (target_component is None
                                                            or target_component in (0, COMPONENT_ID))
        if not ok:
            self.stats.not_for_us += 1
        return ok

    def _handle(self, now: float, msg: mavlink.MAVLink_message, auth: bool | None, vehicle: Vehicle) -> None:
        if not self._permitted(msg, auth):
            return
        if msg.get_srcSystem() == self.gcs.system_id and msg.get_srcComponent() == COMPONENT_ID:
            self.stats.ignored += 1  # our own frames echoed back
            return
        if self.signing_key is None or auth is True:
            self.last_ground_s = now  # a ground station that may command us is there
        mid = msg.get_msgId()
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return
        if mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            if self._for_us(msg.target_system, msg.target_component):
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
                self._command(now, msg, msg.command, params, msg.confirmation, vehicle)
        elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_INT:
            if self._for_us(msg.target_system, msg.target_component):
                x, y = float(msg.x), float(msg.y)
                if msg.frame in _GLOBAL_COMMAND_FRAMES:
                    x, y = x / 1e7, y / 1e7  # degrees × 10⁷ → degrees, as COMMAND_LONG carries them
                params = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
                self._cmd_frame = msg.frame
                try:
                    self._command(now, msg, msg.command, params, 0, vehicle)
                finally:
                    self._cmd_frame = mavlink.MAV_FRAME_GLOBAL
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._for_us(msg.target_system, msg.target_component):
                self._param_cursor = 0
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self._for_us(msg.target_system, msg.target_component):
                self._param_read(msg, vehicle)
        elif mid == mavlink.MAVLINK_MSG_ID_PARAM_SET:
            if self._for_us(msg.target_system, msg.target_component):
                self._param_set(now, msg, vehicle)
        elif mid == mavlink.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:  # a request: our time in ns beside theirs (https://mavlink.io/en/services/timesync.html)
                self._emit(mavlink.MAVLink_timesync_message(int(now * 1e9), msg.ts1))
        elif mid == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            if self._for_us(msg.target_system, msg.target_component):
                self._setpoint(now, msg, vehicle)
        elif mid in _MISSION_MESSAGES:
            if self._for_us(msg.target_system, msg.target_component):
                self._ctx = (now, vehicle)
                for reply in self.missions.handle(now, msg, (msg.get_srcSystem(), msg.get_srcComponent())):
                    self._emit(reply)
        elif mid == mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT:
            if self._for_us(msg.target_system, msg.target_component):
                self._set_current(now, int(msg.seq), vehicle)
        elif mid == mavlink.MAVLINK_MSG_ID_SET_GPS_GLOBAL_ORIGIN:
            if self._for_us(msg.target_system, None):
                self._set_origin(msg, vehicle)
        else:
            self.stats.ignored += 1

    # --- commands ---------------------------------------------------------------------------

    def _ack(self, msg: mavlink.MAVLink_message, command: int, result: int) -> None:
        self._emit(mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                       msg.get_srcComponent()))

    def _command(self, now: float, msg: mavlink.MAVLink_message, command: int, p: tuple, confirmation: int,
                 vehicle: Vehicle) -> None:
        self.stats.commands += 1
        source = (msg.get_srcSystem(), msg.get_srcComponent(), command)
        last = self._last_command
        if confirmation > 0 and last is not None and last[0] == source and now - last[1] < 3.0:
            self._ack(msg, command, last[2])  # a retransmission: the first one's answer, not a second try
            return
        try:
            result, reply = self._dispatch(now, command, p, vehicle)
        except (TypeError, ValueError, OverflowError):
            result, reply = mavlink.MAV_RESULT_DENIED, None
            self.stats.rejected_values += 1
            self.statustext("warning", f"command {command} denied: a parameter is not a number or out of range "
                                       f"({', '.join(f'{v:g}' for v in p)})")
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self.stats.commands_accepted += 1
        else:
            self.stats.commands_refused += 1
        self._last_command = (source, now, result)
        self._ack(msg, command, result)
        if reply is not None:
            self._emit(reply)

    def _result(self, result: CommandResult) -> int:
        return mavlink.MAV_RESULT_ACCEPTED if result.accepted else mavlink.MAV_RESULT_DENIED

    def _refuse(self, text: str) -> int:
        self.statustext("warning", text)
        return mavlink.MAV_RESULT_DENIED

    def _dispatch(self, now: float, command: int, p: tuple, vehicle: Vehicle) -> tuple[int, Any]:
        """(MAV_RESULT, a message to send after the ACK or None). Refusals from the core come
        back as core events, which become STATUSTEXT; refusals here say why themselves."""
        c = mavlink
        run = lambda cmd: self._result(vehicle.command(now, cmd))  # noqa: E731
        if command == c.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return run(cmds.Arm()), None  # the force code 21196 does not skip any check
            if p[0] == 0.0:
                return run(cmds.Kill() if p[1] == 21196.0 else cmds.Disarm()), None
            return self._refuse(f"arm/disarm: param1 must be 0 or 1, got {p[0]}"), None
        if command == c.MAV_CMD_NAV_TAKEOFF:
            return run(cmds.Takeoff(self._takeoff_altitude(p[6]))), None
        if command == c.MAV_CMD_NAV_LAND:
            return run(cmds.Land()), None
        if command == c.MAV_CMD_NAV_LOITER_UNLIM:
            return run(cmds.Hold()), None
        if command == c.MAV_CMD_DO_PAUSE_CONTINUE:
            return run(cmds.Resume() if p[0] == 1.0 else cmds.Hold()), None
        if command == c.MAV_CMD_MISSION_START:
            return self._mission_start(now, vehicle), None
        if command == c.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not math.isfinite(p[0]) or p[0] < -1:
                return self._refuse(f"set mission current: param1 must be an item number, got {p[0]}"), None
            return self._set_current(now, int(p[0]) if p[0] >= 0 else self.gcs.current_seq, vehicle), None
        if command == c.MAV_CMD_DO_REPOSITION:
            return self._reposition(now, p, vehicle), None
        if command == c.MAV_CMD_DO_SET_MODE:
            return self._set_mode(now, p, vehicle), None
        if command == c.MAV_CMD_DO_FLIGHTTERMINATION:
            return (run(cmds.Kill()) if p[0] >= 0.5 else c.MAV_RESULT_ACCEPTED), None
        if command == c.MAV_CMD_DO_SET_ACTUATOR:
            return self._actuator(now, p, vehicle), None
        if command == MAV_CMD_FOLD:
            if not math.isfinite(p[0]):
                return self._refuse("fold: param1 (angle, deg) must be a number"), None
            rate = math.radians(p[1]) if math.isfinite(p[1]) and p[1] > 0.0 else None
            return run(cmds.SetFold(math.radians(p[0]), rate)), None
        if command == c.MAV_CMD_DO_GRIPPER:
            if p[1] not in (GRIPPER_RELEASE, GRIPPER_GRAB):
                return self._refuse(f"gripper: param2 must be 0 (release) or 1 (grab), got {p[1]}"), None
            return run(cmds.Gripper(close=p[1] == GRIPPER_GRAB)), None
        if command == c.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            return self._reboot(p, vehicle), None
        if command in (c.MAV_CMD_REQUEST_MESSAGE, c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = int(p[0]) if command == c.MAV_CMD_REQUEST_MESSAGE else c.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            reply = self._requested(now, mid, vehicle)
            return (c.MAV_RESULT_ACCEPTED, reply) if reply is not None else (c.MAV_RESULT_DENIED, None)
        if command == c.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(now, int(p[0]), p[1]), None
        if command == c.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            stream = self._streams.get(mid)
            if mid == c.MAVLINK_MSG_ID_HEARTBEAT:
                interval = int(HEARTBEAT_PERIOD_S * 1e6)
            elif stream is None:
                interval = 0  # 0: not available
            else:
                interval = int(stream.interval_s * 1e6) if stream.interval_s > 0.0 else -1
            return c.MAV_RESULT_ACCEPTED, c.MAVLink_message_interval_message(mid & 0xFFFF, interval)
        return c.MAV_RESULT_UNSUPPORTED, None

    def _takeoff_altitude(self, param7: float) -> float:
        """World z to climb to: MIS_TAKEOFF_ALT above home, or param7 AMSL when given with an origin."""
        home_z = self.gcs.home_w_m[2] if self.gcs.home_w_m is not None else 0.0
        if math.isfinite(param7) and self.gcs.origin is not None:
            return param7 - self.gcs.origin.altitude_m  # QGroundControl sends home AMSL + relative
        return home_z + self.gcs.ground.takeoff_altitude_m

    def _mission_start(self, now: float, vehicle: Vehicle) -> int:
        """Fly the uploaded plan (else the daemon's --mission) from the current item (MISSION_SET_CURRENT)."""
        gcs = self.gcs
        if gcs.plan is not None:
            plan, mission_id = gcs.plan, MISSION_ID_PREFIX + str(gcs.plan_count)
        elif gcs.mission is not None:
            plan, mission_id = gcs._plan_of(gcs.mission, "mavlink-file"), "mavlink-file"
        else:
            return self._refuse("mission start refused: no mission (upload one, or mq-companion --mission FILE)")
        mission = plan.mission
        first = next((k for k, owners in enumerate(plan.step_items) if owners and owners[-1] >= gcs.start_seq), 0)
        if first > 0:
            mission = replace(mission, steps=tuple(replace(step, at_s=None) for step in mission.steps[first:]))
        result = vehicle.command(now, cmds.StartMission(mission, mission_id))
        if result.accepted:
            gcs.active, gcs.mission_state = None, mavlink.MISSION_STATE_NOT_STARTED
        return self._result(result)

    def _set_current(self, now: float, seq: int, vehicle: Vehicle) -> int:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: the item a start begins at; in a mission, a jump."""
        gcs = self.gcs
        total = len(gcs.plan_items())
        if not 0 <= seq < total:
            self._emit(self._mission_current())
            return self._refuse(f"set mission current: no item {seq} (the plan has {total})")
        flying = vehicle.mode == Mode.MISSION and gcs.active is not None
        if flying and gcs.active is not gcs.plan and not (gcs.plan is None and gcs.mission is vehicle.mission):
            self._emit(self._mission_current())
            return self._refuse("set mission current refused: the mission flying did not come over MAVLink "
                                "(hold, then start the plan)")
        gcs.start_seq = seq
        result = mavlink.MAV_RESULT_ACCEPTED
        if flying:  # a jump: hold, then fly the plan from that item
            vehicle.command(now, cmds.Hold())
            result = self._mission_start(now, vehicle)
        elif gcs.mission_state in (mavlink.MISSION_STATE_COMPLETE, mavlink.MISSION_STATE_NOT_STARTED,
                                   mavlink.MISSION_STATE_PAUSED):
            gcs.mission_state, gcs.current_seq = mavlink.MISSION_STATE_NOT_STARTED, seq
            gcs.active = None if vehicle.mode != Mode.HOLD else gcs.active
        for link in gcs.links:
            link._emit(link._mission_current())
        return result

    def _plan_uploaded(self, items: tuple[MissionItem, ...], partner: tuple[int, int]) -> int:
        """A completed upload: a morphquad mission checked by the envelope, or the reasons it is not."""
        now, vehicle = self._ctx
        gcs = self.gcs
        if vehicle is None:
            return mavlink.MAV_MISSION_ERROR
        if vehicle.mode == Mode.MISSION and gcs.active is not None:
            self.statustext("warning", "mission upload refused: a mission is flying (hold or land first)")
            return mavlink.MAV_MISSION_DENIED
        try:
            plan = mission_from_items(items, gcs.site(), f"MAVLink plan {gcs.plan_count + 1}")
        except PlanRejected as exc:
            for reason in exc.reasons:
                self.statustext("warning", f"mission rejected: {reason}")
            return exc.result
        errors = vehicle.check_mission(plan.mission)
        if errors:
            for error in errors:
                k = step_of_error(error.field)
                seq = plan.step_items[k][-1] if k is not None and k < len(plan.step_items) and plan.step_items[k] \
                    else None
                where = f"item {seq} ({command_name(items[seq].command)})" if seq is not None else "plan"
                self.statustext("warning", f"mission rejected: {where}: {error.message}")
            return mavlink.MAV_MISSION_INVALID
        gcs.plan_count += 1
        gcs.plan, gcs.start_seq, gcs.active = plan, 0, None
        gcs.mission_state, gcs.current_seq = mavlink.MISSION_STATE_NOT_STARTED, 0
        for link in gcs.links:
            link._emit(link._mission_current())
        self.statustext("info", f"mission plan accepted: {len(items)} items, {len(plan.mission.steps)} steps")
        return mavlink.MAV_MISSION_ACCEPTED

    def _plan_cleared(self, partner: tuple[int, int]) -> int:
        now, vehicle = self._ctx
        gcs = self.gcs
        if vehicle is not None and vehicle.mode == Mode.MISSION and gcs.active is not None:
            self.statustext("warning", "mission clear refused: a mission is flying (hold or land first)")
            return mavlink.MAV_MISSION_DENIED
        gcs.plan, gcs.mission, gcs.start_seq, gcs.active = None, None, 0, None
        gcs.mission_state, gcs.current_seq = mavlink.MISSION_STATE_NO_MISSION, 0
        return mavlink.MAV_MISSION_ACCEPTED

    def _mission_current(self) -> mavlink.MAVLink_message:
        gcs = self.gcs
        mode = 1 if self._last_mode == Mode.MISSION else 2 if self._last_mode else 0  # 1: in mission mode, 2: not
        return mavlink.MAVLink_mission_current_message(min(gcs.current_seq, _UINT16_MAX), gcs.total_items(),
                                                       gcs.mission_state, mode)

    def _reposition(self, now: float, p: tuple, vehicle: Vehicle) -> int:
        """MAV_CMD_DO_REPOSITION: fly to a latitude/longitude/altitude and hold there (PX4's Hold)."""
        gcs = self.gcs
        if gcs.origin is None:
            return self._refuse("reposition refused: no geodetic origin ([mavlink] geodetic_origin or "
                                "SET_GPS_GLOBAL_ORIGIN)")
        if vehicle.mode not in (Mode.HOLD, Mode.MISSION) or (vehicle.mode == Mode.MISSION
                                                        and self._last_mission_id != REPOSITION_ID):
            return self._refuse(f"reposition refused: the vehicle is in {vehicle.mode} (reposition from hold)")
        telemetry = getattr(self, "_last_telemetry", None)
        here = telemetry.setpoint_w_m if telemetry is not None else gcs.home_w_m or (0.0, 0.0, 0.0)
        lat, lon, alt = p[4], p[5], p[6]
        try:
            if not (math.isfinite(lat) and math.isfinite(lon)):
                lat, lon, _ = geodetic_from_ned(gcs.origin, *enu_to_ned(here))
            if not math.isfinite(alt):
                z = here[2]
            elif self._cmd_frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                z = (gcs.home_w_m[2] if gcs.home_w_m is not None else 0.0) + alt
            else:
                z = alt - gcs.origin.altitude_m
            north, east, _ = ned_from_geodetic(gcs.origin, lat, lon, gcs.origin.altitude_m)
        except GeodesyError as exc:
            return self._refuse(f"reposition refused: {exc}")
        x, y, _ = ned_to_enu((north, east, 0.0))
        speed = p[0] if math.isfinite(p[0]) and p[0] > 0.0 else DEFAULT_SPEED_M_S
        yaw = euler_zyx_from_quat(attitude_from_euler_ned_frd(0.0, 0.0, math.radians(p[3])))[2] \
            if math.isfinite(p[3]) else None
        mission = Mission("reposition", (Goto((x, y, z), speed, DEFAULT_ACCEL_M_S2, yaw),))
        errors = vehicle.check_mission(mission)
        if errors:
            return self._refuse("reposition refused: " + "; ".join(e.message for e in errors))
        if vehicle.mode == Mode.MISSION:
            vehicle.command(now, cmds.Hold())
        return self._result(vehicle.command(now, cmds.StartMission(mission, REPOSITION_ID)))

    def _set_origin(self, msg: mavlink.MAVLink_message, vehicle: Vehicle) -> None:
        """SET_GPS_GLOBAL_ORIGIN (degrees × 10⁷, mm AMSL): on the ground only; answered with GPS_GLOBAL_ORIGIN."""
        lat, lon, alt = msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0
        problems = check_origin(lat, lon, alt)
        if problems:
            self.stats.rejected_values += 1
            self.statustext("warning", "set origin refused: " + "; ".join(problems))
        elif vehicle.mode != Mode.DISARMED:
            self.statustext("warning", "set origin refused: armed (the origin moves only on the ground)")
        else:
            self.gcs.set_origin(GeoOrigin(lat, lon, alt))
            self.statustext("info", f"geodetic origin set: {lat:.7f}, {lon:.7f}, {alt:.3f} m AMSL")
            return
        reply = self._origin_message(0.0)
        if reply is not None:
            self._emit(reply)

    def _origin_message(self, now: float) -> mavlink.MAVLink_message | None:
        origin = self.gcs.origin
        if origin is None:
            return None
        return mavlink.MAVLink_gps_global_origin_message(to_deg_e7(origin.latitude_deg), to_deg_e7(origin.longitude_deg),
                                                         int(round(origin.altitude_m * 1000.0)),
                                                         int(now * 1e6) & 0xFFFFFFFFFFFFFFFF)

    def origin_set(self) -> None:
        """The origin was set or moved: tell this link's tool, and start global position if it was off."""
        reply = self._origin_message(0.0)
        if reply is not None:
            self._emit(reply)
        stream = self._streams[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
        if stream.interval_s == 0.0:
            stream.interval_s, stream.due_s, self._next_due = 1.0 / GLOBAL_RATE_HZ, 0.0, -math.inf

    def _set_mode(self, now: float, p: tuple, vehicle: Vehicle) -> int:
        if not all(math.isfinite(v) and 0.0 <= v < 1 << 32 for v in p[:3]):
            self.stats.rejected_values += 1
            return self._refuse(f"set mode: param1-3 (base mode, main mode, sub mode) must be whole numbers, "
                                f"got {p[0]:g}, {p[1]:g}, {p[2]:g}")
        base = int(p[0])
        if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._refuse("set mode: only PX4 custom modes are supported (base mode CUSTOM_MODE_ENABLED)")
        main, sub = int(p[1]), int(p[2])
        run = lambda cmd: self._result(vehicle.command(now, cmd))  # noqa: E731
        if main == PX4_MAIN_AUTO and sub == PX4_SUB_LOITER:
            if vehicle.mode in (Mode.HOLD, Mode.DISARMED, Mode.IDLE):
                return mavlink.MAV_RESULT_ACCEPTED  # on the ground the vehicle is in Hold already
            return run(cmds.Hold())
        if main == PX4_MAIN_AUTO and sub == PX4_SUB_LAND:
            return run(cmds.Land())
        if main == PX4_MAIN_AUTO and sub == PX4_SUB_TAKEOFF:
            return run(cmds.Takeoff(self._takeoff_altitude(math.nan)))
        if main == PX4_MAIN_AUTO and sub == PX4_SUB_MISSION:
            if vehicle.mode == Mode.MISSION:
                return mavlink.MAV_RESULT_ACCEPTED
            resumed = vehicle.command(now, cmds.Resume()) if vehicle.mode == Mode.HOLD and vehicle.mission is not None \
                else None
            if resumed is not None and resumed.accepted:
                return mavlink.MAV_RESULT_ACCEPTED
            return self._mission_start(now, vehicle)
        if main == PX4_MAIN_AUTO and sub == PX4_SUB_READY:
            ok = vehicle.mode in (Mode.DISARMED, Mode.IDLE)
            return mavlink.MAV_RESULT_ACCEPTED if ok else self._refuse("set mode Ready: only on the ground")
        if main == PX4_MAIN_OFFBOARD:
            return run(cmds.SetOffboard(True))
        return self._refuse(f"set mode: PX4 mode {main}.{sub} is not supported "
                            "(Hold, Land, Takeoff, Mission, Offboard are)")

    def _actuator(self, now: float, p: tuple, vehicle: Vehicle) -> int:
        """MAV_CMD_DO_SET_ACTUATOR: actuator 1 of set 0 is the fold, −1 stretched … +1 folded."""
        if p[6] != 0.0 or not math.isfinite(p[0]):
            return self._refuse("set actuator: only actuator 1 (the fold) exists, param1 in −1..1")
        if not -1.0 <= p[0] <= 1.0:
            return self._refuse(f"set actuator: the fold takes −1..1, got {p[0]:g}")
        frame = vehicle.params.frame if hasattr(vehicle, "params") else vehicle.settings.vehicle.frame
        fold = frame.fold_min_rad + (p[0] + 1.0) * 0.5 * (frame.fold_max_rad - frame.fold_min_rad)
        return self._result(vehicle.command(now, cmds.SetFold(fold)))

    def _reboot(self, p: tuple, vehicle: Vehicle) -> int:
        """param1 = 1 (autopilot) or param2 = 1 (onboard computer): rebuild the flight core, disarmed only."""
        if p[0] in (2.0, 3.0) or p[1] in (2.0, 3.0):
            return self._refuse("shutdown and bootloader are not supported; reboot is (param1 = 1)")
        if p[0] != 1.0 and p[1] != 1.0:
            return mavlink.MAV_RESULT_ACCEPTED  # nothing asked
        if vehicle.mode != Mode.DISARMED:
            return self._refuse("reboot refused: armed (disarm first)")
        self.gcs.reboot_requested = True
        self.statustext("notice", "rebooting the flight core")
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_interval(self, now: float, mid: int, interval_us: float) -> int:
        stream = self._streams.get(mid)
        if stream is None:
            if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                return self._refuse("HEARTBEAT stays at 1 Hz")
            return self._refuse(f"message {mid} is not streamed by this vehicle")
        if not math.isfinite(interval_us):
            return mavlink.MAV_RESULT_DENIED
        if interval_us == 0.0:  # the default rate
            hz = self._defaults()[mid]
            stream.interval_s = 1.0 / hz if hz > 0.0 else 0.0
        elif interval_us < 0.0:  # −1: stop
            stream.interval_s = 0.0
        else:
            stream.interval_s = max(interval_us * 1e-6, 1.0 / MAX_RATE_HZ)
        stream.due_s = now
        self._next_due = now
        return mavlink.MAV_RESULT_ACCEPTED

    # --- parameters -------------------------------------------------------------------------

    def _param_message(self, vehicle: Vehicle, name: str) -> mavlink.MAVLink_message:
        registry = self.gcs.registry
        spec = registry.spec(name)
        value = self.gcs.param_value(vehicle, name)
        if spec.type == INT32:
            wire, kind = int_to_param_float(int(value)), mavlink.MAV_PARAM_TYPE_INT32
        else:
            wire, kind = float(value), mavlink.MAV_PARAM_TYPE_REAL32
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), wire, kind, len(registry),
                                                   registry.index(name))

    def queue_param(self, vehicle: Vehicle, name: str) -> None:
        self._emit(self._param_message(vehicle, name))

    def _param_name(self, raw: Any) -> str | None:
        name = raw.decode("ascii", "replace") if isinstance(raw, (bytes, bytearray)) else str(raw)
        name = name.split("\x00", 1)[0]
        return name if name in self.gcs.registry else None

    def _param_read(self, msg: mavlink.MAVLink_message, vehicle: Vehicle) -> None:
        registry = self.gcs.registry
        if msg.param_index >= 0:
            if msg.param_index >= len(registry):
                self.stats.rejected_values += 1
                return
            name = registry.specs[msg.param_index].name
        else:
            name = self._param_name(msg.param_id)
            if name is None:
                self.stats.rejected_values += 1  # unknown names get no answer (the protocol's way)
                return
        self._emit(self._param_message(vehicle, name))

    def _param_set(self, now: float, msg: mavlink.MAVLink_message, vehicle: Vehicle) -> None:
        self.stats.param_sets += 1
        name = self._param_name(msg.param_id)
        if name is None:
            self.stats.param_sets_refused += 1
            self.statustext("warning", f"param set refused: unknown parameter {str(msg.param_id)[:16]!r}")
            return
        if msg.param_type in (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_REAL64):
            value: float | int = msg.param_value
        else:
            value = param_float_to_int(msg.param_value)  # every integer type travels bit-cast
        ok, reason = self.gcs.set_param(now, vehicle, name, value)
        if not ok:
            self.stats.param_sets_refused += 1
            self.statustext("warning", f"param set refused: {reason}")
            self.queue_param(vehicle, name)  # the protocol's answer to a refused set: the current value

    def _send_param_list(self, vehicle: Vehicle) -> None:
        cursor = self._param_cursor
        if cursor is None:
            return
        specs = self.gcs.registry.specs
        for i in range(cursor, min(cursor + PARAMS_PER_SERVICE, len(specs))):
            self._emit(self._param_message(vehicle, specs[i].name))
        cursor += PARAMS_PER_SERVICE
        self._param_cursor = cursor if cursor < len(specs) else None

    # --- offboard -----------------------------------------------------------------------------

    def _setpoint(self, now: float, msg: mavlink.MAVLink_message, vehicle: Vehicle) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED: a position (velocity and yaw optional),
        or a velocity alone (the position bits ignored: MAVSDK's set_velocity_ned)."""
        self.stats.setpoints += 1
        mask = msg.type_mask
        position_ignored = mask & 0b111 == 0b111
        velocity_ignored = mask & 0b111000 == 0b111000
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            self._setpoint_refused("frame", f"offboard setpoint ignored: frame {msg.coordinate_frame}; only "
                                            "MAV_FRAME_LOCAL_NED (1) is supported")
            return
        if (mask & 0b111 and not position_ignored) or (position_ignored and (mask & 0b111000)):
            self._setpoint_refused("mask", f"offboard setpoint ignored: type_mask 0x{mask:04x}; give a whole "
                                           "position (velocity optional) or a whole velocity")
            return
        position = None if position_ignored else ned_to_enu((msg.x, msg.y, msg.z))
        velocity = (0.0, 0.0, 0.0) if velocity_ignored else ned_to_enu((msg.vx, msg.vy, msg.vz))
        yaw = None
        if not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE and math.isfinite(msg.yaw):
            # yaw clockwise from north (NED) → our world yaw, through the attitude conversion of frames.py
            yaw = euler_zyx_from_quat(attitude_from_euler_ned_frd(0.0, 0.0, msg.yaw))[2]
        values = (position or ()) + velocity
        if not all(math.isfinite(v) for v in values):
            self._setpoint_refused("finite", "offboard setpoint ignored: a position or velocity is not finite "
                                             "(the last good one stands)")
            return
        result = vehicle.command(now, cmds.OffboardSetpoint(now, position, velocity, yaw))
        if not result.accepted:
            self._setpoint_refused("core", f"offboard setpoint refused: {result.reason}")
        else:
            self._setpoint_told.clear()  # a good setpoint: the next refusal is told again

    def _setpoint_refused(self, cause: str, text: str) -> None:
        """Count a refused setpoint; the client hears why once per cause (setpoints stream at 20-50 Hz)."""
        self.stats.rejected_values += 1
        if cause not in self._setpoint_told:
            self._setpoint_told.add(cause)
            self.statustext("warning", text)

    # --- STATUSTEXT ---------------------------------------------------------------------------

    def statustext(self, severity: str, text: str) -> None:
        """Queue ``text``, in 50-byte chunks with a shared id when longer (the STATUSTEXT rules)."""
        level = _SEVERITY.get(severity, mavlink.MAV_SEVERITY_INFO)
        data = ascii_text(text).encode("ascii", "replace")
        if len(data) <= _STATUSTEXT_LEN:
            self._emit(mavlink.MAVLink_statustext_message(level, data, 0, 0))
            return
        self._statustext_id = self._statustext_id % 0xFFFF + 1  # never 0: 0 means "not chunked"
        chunks, start = [], 0
        while start < len(data):
            end = min(start + _STATUSTEXT_LEN, len(data))
            while end < len(data) and end > start and (data[end] & 0xC0) == 0x80:
                end -= 1  # never split a UTF-8 character
            chunks.append(data[start:end])
            start = end
        if len(chunks[-1]) == _STATUSTEXT_LEN:
            chunks.append(b"")  # the last chunk must carry the terminating NUL
        for seq, chunk in enumerate(chunks[:256]):
            self._emit(mavlink.MAVLink_statustext_message(level, chunk, self._statustext_id, seq))

    # --- the tick -------------------------------------------------------------------------

    def service(self, now: float, telemetry: Any, events: tuple[Event, ...], vehicle: Vehicle) -> list[bytes]:
        """What is due at ``now``: heartbeat, events, telemetry streams, the parameter list."""
        self._tick_signing(now)
        for event in events:
            self.statustext(event.severity, event.text)
        gcs = self.gcs
        self._last_mode, self._last_mission_id = telemetry.mode, telemetry.mission_id
        if gcs.current_changed:  # first, so that a client sees COMPLETE by the time it sees the last item reached
            self._emit(self._mission_current())
        for seq in gcs.reached:
            self._emit(mavlink.MAVLink_mission_item_reached_message(seq))
        for msg in self.missions.service(now):
            self._emit(msg)
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + HEARTBEAT_PERIOD_S if now - self._next_heartbeat > HEARTBEAT_PERIOD_S \
                else self._next_heartbeat + HEARTBEAT_PERIOD_S
            self._emit(self.heartbeat(telemetry))
        if now >= self._next_due:
            self._service_streams(now, telemetry, vehicle)
        self._send_param_list(vehicle)
        return self._take()

    def _service_streams(self, now: float, telemetry: Any, vehicle: Vehicle) -> None:
        for mid, stream in self._streams.items():
            if stream.interval_s <= 0.0 or now < stream.due_s:
                continue
            if self._stream(now, mid, telemetry, vehicle):
                stream.due_s = stream.due_s + stream.interval_s if now - stream.due_s < stream.interval_s \
                    else now + stream.interval_s
            else:  # nothing to send yet (HOME_POSITION before the estimate converged): look again soon
                stream.due_s = now + min(stream.interval_s, 0.1)
        self._next_due = min((s.due_s for s in self._streams.values() if s.interval_s > 0.0), default=math.inf)

    def _stream(self, now: float, mid: int, telemetry: Any, vehicle: Vehicle) -> bool:
        if mid == mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            t = self._boot_ms(now)
            self._emit(mavlink.MAVLink_named_value_float_message(t, FOLD_NAME.encode(), math.degrees(telemetry.fold_rad)))
            self._emit(mavlink.MAVLink_named_value_float_message(t, FOLD_COMMAND_NAME.encode(),
                                                                 math.degrees(telemetry.fold_command_rad)))
            return True
        msg = self.encode(now, mid, telemetry, vehicle)
        if msg is not None:
            self._emit(msg)
        return msg is not None

    def _requested(self, now: float, mid: int, vehicle: Vehicle) -> mavlink.MAVLink_message | None:
        if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.autopilot_version()
        telemetry = getattr(self, "_last_telemetry", None)
        if telemetry is None:
            return None
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat(telemetry)
        if mid == mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            return mavlink.MAVLink_named_value_float_message(self._boot_ms(now), FOLD_NAME.encode(),
                                                             math.degrees(telemetry.fold_rad))
        return self.encode(now, mid, telemetry, vehicle) if mid in self._streams else None

    # --- encoders (every frame conversion through companion/links/frames.py) -------------------

    def heartbeat(self, telemetry: Any) -> mavlink.MAVLink_message:
        self._last_telemetry = telemetry
        mode = telemetry.mode
        repositioning = mode == Mode.MISSION and telemetry.mission_id == REPOSITION_ID
        main, sub = (PX4_MAIN_AUTO, PX4_SUB_LOITER) if repositioning else MODE_TO_PX4.get(mode, (PX4_MAIN_AUTO,
                                                                                                 PX4_SUB_LOITER))
        # base_mode says what is true (deploy/MAVLINK.md): GUIDED whenever armed (the vehicle has no
        # manual mode: armed, it always flies itself), STABILIZE while the controller flies it, AUTO only
        # while it flies a mission.
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if telemetry.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            if mode not in (Mode.DISARMED, Mode.IDLE):
                base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            if mode == Mode.MISSION and not repositioning:
                base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        failsafe = telemetry.failsafe
        if failsafe == "terminate":
            state = mavlink.MAV_STATE_EMERGENCY
        elif failsafe in ("land", "descend", "hold"):
            state = mavlink.MAV_STATE_CRITICAL
        elif telemetry.armed:
            state = mavlink.MAV_STATE_ACTIVE
        else:
            state = mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(VEHICLE_TYPE, AUTOPILOT, base, px4_custom_mode(main, sub), state, 3)

    def autopilot_version(self) -> mavlink.MAVLink_message:
        c = mavlink
        caps = (c.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | c.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | c.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | c.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | c.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION | c.MAV_PROTOCOL_CAPABILITY_GRIPPER
                | c.MAV_PROTOCOL_CAPABILITY_MISSION_INT | c.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT)
        custom = PROJECT_VERSION.encode("ascii")[:8].ljust(8, b"\0")
        return c.MAVLink_autopilot_version_message(caps, FLIGHT_SW_VERSION, 0, 0, 0, custom, bytes(8), bytes(8),
                                                   0, 0, self.gcs.uid, bytes(18))

    def encode(self, now: float, mid: int, t: Any, vehicle: Vehicle) -> mavlink.MAVLink_message | None:
        """One telemetry message from ``Telemetry`` ``t`` (None if it cannot be sent now)."""
        c = mavlink
        self._last_telemetry = t
        est = t.estimate
        ms = self._boot_ms(now)
        if mid == c.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = euler_ned_frd_from_attitude(est.attitude_wxyz)
            p, q, r = flu_to_frd(est.rate_b_rad_s)
            return c.MAVLink_attitude_message(ms, roll, pitch, yaw, p, q, r)
        if mid == c.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            qn = enu_flu_to_ned_frd(est.attitude_wxyz)
            p, q, r = flu_to_frd(est.rate_b_rad_s)
            return c.MAVLink_attitude_quaternion_message(ms, qn[0], qn[1], qn[2], qn[3], p, q, r, (0.0, 0.0, 0.0, 0.0))
        if mid == c.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            x, y, z = enu_to_ned(est.position_w_m)
            vx, vy, vz = enu_to_ned(est.velocity_w_m_s)
            return c.MAVLink_local_position_ned_message(ms, x, y, z, vx, vy, vz)
        if mid == c.MAVLINK_MSG_ID_ODOMETRY:
            x, y, z = enu_to_ned(est.position_w_m)
            q_wb = est.attitude_wxyz
            v_b = quat_rotate((q_wb[0], -q_wb[1], -q_wb[2], -q_wb[3]), est.velocity_w_m_s)  # world → body (FLU)
            vx, vy, vz = flu_to_frd(v_b)
            p, q, r = flu_to_frd(est.rate_b_rad_s)
            unknown = (math.nan,) + (0.0,) * 20
            return c.MAVLink_odometry_message(int(now * 1e6) & 0xFFFFFFFFFFFFFFFF, c.MAV_FRAME_LOCAL_NED,
                                              c.MAV_FRAME_BODY_FRD, x, y, z, enu_flu_to_ned_frd(q_wb), vx, vy, vz,
                                              p, q, r, unknown, unknown, 0, c.MAV_ESTIMATOR_TYPE_AUTOPILOT,
                                              100 if est.converged else 0)
        if mid == c.MAVLINK_MSG_ID_SYS_STATUS:
            return self._sys_status(now, t, vehicle)
        if mid == c.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self._mission_current()
        if mid == c.MAVLINK_MSG_ID_BATTERY_STATUS:
            volts = t.battery_v
            cells = [_UINT16_MAX] * 10
            if math.isfinite(volts):
                cells[0] = min(int(volts * 1000.0), _UINT16_MAX - 1)
            remaining = int(round(t.battery_remaining * 100.0)) if math.isfinite(t.battery_remaining) else -1
            state = c.MAV_BATTERY_CHARGE_STATE_UNDEFINED if remaining < 0 else c.MAV_BATTERY_CHARGE_STATE_OK
            return c.MAVLink_battery_status_message(0, c.MAV_BATTERY_FUNCTION_ALL, c.MAV_BATTERY_TYPE_LIPO, 0x7FFF,
                                                    cells, -1, -1, -1, remaining, 0, state, [0, 0, 0, 0], 0, 0)
        if mid == c.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if t.mode == Mode.TAKEOFF:
                landed = c.MAV_LANDED_STATE_TAKEOFF
            elif t.mode in (Mode.LAND, Mode.DESCEND) and not t.landed:
                landed = c.MAV_LANDED_STATE_LANDING
            elif t.landed:
                landed = c.MAV_LANDED_STATE_ON_GROUND
            else:
                landed = c.MAV_LANDED_STATE_IN_AIR
            return c.MAVLink_extended_sys_state_message(c.MAV_VTOL_STATE_UNDEFINED, landed)
        if mid == c.MAVLINK_MSG_ID_HOME_POSITION:
            home = self.gcs.home_w_m
            if home is None:
                return None
            x, y, z = enu_to_ned(home)
            lat, lon, alt = self._geodetic(home)
            return c.MAVLink_home_position_message(lat, lon, alt, x, y, z, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0,
                                                   int(now * 1e6) & 0xFFFFFFFFFFFFFFFF)
        if mid == c.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
            outputs = list(t.rotor_speed_rad_s) + [math.degrees(t.fold_rad), math.degrees(t.fold_command_rad)]
            outputs += [0.0] * (32 - len(outputs))
            return c.MAVLink_actuator_output_status_message(int(now * 1e6) & 0xFFFFFFFFFFFFFFFF, 0b111111, outputs)
        if mid == c.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if self.gcs.origin is None:
                return None
            lat, lon, alt = self._geodetic(est.position_w_m)
            home_z = self.gcs.home_w_m[2] if self.gcs.home_w_m is not None else 0.0
            vn, ve, vd = enu_to_ned(est.velocity_w_m_s)
            yaw = euler_ned_frd_from_attitude(est.attitude_wxyz)[2]
            heading = int(math.degrees(yaw) % 360.0 * 100.0) % 36000
            clip = lambda v: max(-32767, min(32767, int(v * 100.0)))  # noqa: E731
            return c.MAVLink_global_position_int_message(ms, lat, lon, alt, int((est.position_w_m[2] - home_z) * 1000.0),
                                                         clip(vn), clip(ve), clip(vd), heading)
        if mid == c.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return self._origin_message(now)
        if mid == c.MAVLINK_MSG_ID_SYSTEM_TIME:
            unix_us = int((now + self._unix_offset_s) * 1e6)
            return c.MAVLink_system_time_message(max(0, unix_us) & 0xFFFFFFFFFFFFFFFF, ms)
        return None

    def _geodetic(self, p_w_m: tuple[float, float, float]) -> tuple[int, int, int]:
        """Lat, lon (degE7) and altitude AMSL (mm) of a world point (companion/links/geodesy.py); 0s without an origin."""
        origin = self.gcs.origin
        if origin is None:
            return 0, 0, 0
        lat, lon, alt = geodetic_from_ned(origin, *enu_to_ned(p_w_m))
        return to_deg_e7(lat), to_deg_e7(lon), int(round(alt * 1000.0))

    def _sys_status(self, now: float, t: Any, vehicle: Vehicle) -> mavlink.MAVLink_message:
        """Present / enabled / healthy bits that are true (deploy/MAVLINK.md, "Health"): each health bit
        is the arming check of that part, so PREARM_CHECK is healthy exactly when the vehicle may arm."""
        c = mavlink
        h = vehicle.health(now)
        cfg = vehicle.settings.flight.safety
        imu = c.MAV_SYS_STATUS_SENSOR_3D_GYRO | c.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        # no magnetometer and no GNSS: the heading and the global position both come from the mocap
        # (with the lab origin), reported in the bits ground tools read for them (MAVSDK, QGC)
        mocap = c.MAV_SYS_STATUS_SENSOR_VISION_POSITION | c.MAV_SYS_STATUS_SENSOR_3D_MAG
        gps = c.MAV_SYS_STATUS_SENSOR_GPS if self.gcs.origin is not None else 0
        control = (c.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | c.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                   | c.MAV_SYS_STATUS_SENSOR_YAW_POSITION | c.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                   | c.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
        present = (imu | mocap | gps | control | c.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | c.MAV_SYS_STATUS_SENSOR_BATTERY
                   | c.MAV_SYS_STATUS_AHRS | c.MAV_SYS_STATUS_GEOFENCE | c.MAV_SYS_STATUS_PREARM_CHECK)
        enabled = present
        health = 0
        if check_imu_fresh(h, cfg) is None:
            health |= imu
        estimator_ok = check_estimator(h, cfg) is None
        mocap_ok = check_mocap_fresh(h, cfg) is None and check_mocap_consistent(h, cfg) is None
        if mocap_ok:
            health |= c.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if mocap_ok and estimator_ok:
            health |= c.MAV_SYS_STATUS_SENSOR_3D_MAG | gps
        if estimator_ok:
            health |= c.MAV_SYS_STATUS_AHRS
        if t.failsafe in ("none", "warn"):
            health |= control
        if check_serial_link(h, cfg) is None:
            health |= c.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        if check_battery(h, cfg) is None and "battery_critical" not in t.failsafe_rules:
            health |= c.MAV_SYS_STATUS_SENSOR_BATTERY
        if check_geofence(h, cfg) is None and not {"geofence", "geofence_hard"} & set(t.failsafe_rules):
            health |= c.MAV_SYS_STATUS_GEOFENCE
        if t.armed:  # armed: "could arm" means the flight is not in a failsafe above a warning
            prearm = t.failsafe in ("none", "warn")
        else:
            prearm = not vehicle.arming_report(now)
        if prearm:
            health |= c.MAV_SYS_STATUS_PREARM_CHECK
        volts = t.battery_v
        millivolts = min(int(volts * 1000.0), _UINT16_MAX - 1) if math.isfinite(volts) else _UINT16_MAX
        remaining = int(round(t.battery_remaining * 100.0)) if math.isfinite(t.battery_remaining) else -1
        bad = self.stats.bad_frames + self.stats.bad_signature + self.stats.replayed + self.stats.unsigned_rejected
        total = max(1, self.stats.frames_in + self.stats.bad_frames)
        drop = min(10000, int(10000 * self.stats.bad_frames / total))
        return c.MAVLink_sys_status_message(present, enabled, health, 0, millivolts, -1, remaining, drop,
                                            min(bad, _UINT16_MAX), 0, 0, 0, 0, 0, 0, 0)


def crc32_uid(text: str) -> int:
    """A stable 64-bit UID for AUTOPILOT_VERSION from the vehicle id."""
    data = text.encode()
    return (zlib.crc32(data) << 32) | zlib.crc32(data[::-1])


__all__ = ["AUTOPILOT", "COMPONENT_ID", "DEFAULT_RATES_HZ", "FLIGHT_SW_VERSION", "FOLD_COMMAND_NAME", "FOLD_NAME",
           "GcsLink", "GeoOrigin", "MISSION_ID_PREFIX", "PROJECT_VERSION", "REPOSITION_ID", "ascii_text",
           "LinkStats", "MAV_CMD_FOLD", "MODE_TO_PX4", "MavlinkGcs", "VEHICLE_TYPE", "crc32_uid", "int_to_param_float",
           "load_signing_key", "param_float_to_int", "px4_custom_mode", "px4_mode_of", "signing_timestamp"]
