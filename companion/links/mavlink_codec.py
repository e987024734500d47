"""MAVLink for ground tools, sans-IO and vehicle-free: what the messages mean (deploy/MAVLINK.md).

Two directions, both plain functions of data (no sockets, no clock, never a vehicle):

- **In**: ``decode(msg, system_id)`` turns a message the wire accepted (companion/links/mavlink_wire.py)
  into a typed request: ``CommandRequest`` (COMMAND_LONG or COMMAND_INT, with its seven params),
  ``ParamList``, ``ParamRead``, ``ParamSet``, ``Setpoint`` or ``BadSetpoint``, ``MissionMessage``,
  ``SetCurrent``, ``SetOrigin``, ``TimesyncRequest``; ``NotForUs`` for another system or component,
  ``Unhandled`` for a message this vehicle does not act on, None for one that needs nothing.
  The link (companion/links/mavlink_gcs.py) acts on them.
- **Out**: HEARTBEAT, AUTOPILOT_VERSION, the telemetry streams (``telemetry_message``, from
  ``Telemetry`` and a ``StreamContext``), SYS_STATUS (from the core's ``Health``), PARAM_VALUE,
  COMMAND_ACK, STATUSTEXT (``Statustext``: ASCII, chunked), MISSION_CURRENT, GPS_GLOBAL_ORIGIN,
  MESSAGE_INTERVAL; and ``Streams``, the per-link schedule of the telemetry streams that
  SET_MESSAGE_INTERVAL changes.

Identity (why: deploy/MAVLINK.md): HEARTBEAT from component 1 (MAV_COMP_ID_AUTOPILOT1) as
``MAV_AUTOPILOT_PX4``, ``MAV_TYPE_QUADROTOR``, with PX4 custom modes ``main << 16 | sub << 24``
(PX4's px4_custom_mode.h layout, which MAVSDK and QGroundControl decode) and the
SAFETY_ARMED bit of base_mode for the armed state. Parameters are PX4 style: INT32 values
travel bit-cast in the float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).

Frames: every position, velocity, attitude and rate goes through companion/links/frames.py
(ENU/FLU inside, NED/FRD on the wire), nowhere else.
"""

from __future__ import annotations

import math
import struct
import unicodedata
import zlib
from dataclasses import dataclass
from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink

from companion.links.frames import (
    attitude_from_euler_ned_frd,
    enu_flu_to_ned_frd,
    enu_to_ned,
    euler_ned_frd_from_attitude,
    euler_zyx_from_quat,
    flu_to_frd,
    ned_to_enu,
)
from companion.links.geodesy import GeoOrigin, geodetic_from_ned, to_deg_e7
from companion.links.mavlink_wire import COMPONENT_ID, LinkStats
from companion.messages import Mode, SEVERITIES
from companion.quaternion import quat_rotate
from companion.safety import (check_battery, check_estimator, check_geofence, check_imu_fresh, check_mocap_consistent,
                              check_mocap_fresh, check_serial_link)

# --- identity -------------------------------------------------------------------------------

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

MISSION_ID_PREFIX = "mavlink-plan-"  # mission ids of plans uploaded over MAVLink (MavlinkGcs.plan_id)
REPOSITION_ID = "mavlink-reposition"  # a DO_REPOSITION flight: reported as Hold, as PX4 does


def px4_custom_mode(main: int, sub: int) -> int:
    return (main << 16) | (sub << 24)


def px4_mode_of(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def crc32_uid(text: str) -> int:
    """A stable 64-bit UID for AUTOPILOT_VERSION from the vehicle id."""
    data = text.encode()
    return (zlib.crc32(data) << 32) | zlib.crc32(data[::-1])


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

# Commands (MAV_CMD) with a meaning of this vehicle's own.
MAV_CMD_FOLD = mavlink.MAV_CMD_USER_1  # 31010: param1 fold angle in deg, param2 rate in deg/s (NaN: default)
DO_SET_ACTUATOR_FOLD = 0  # DO_SET_ACTUATOR actuator 1 (param1, param7 = 0) is the fold: −1 stretched … +1 folded
GRIPPER_RELEASE, GRIPPER_GRAB = mavlink.GRIPPER_ACTION_RELEASE, mavlink.GRIPPER_ACTION_GRAB

_SEVERITY = {name: i for i, name in enumerate(SEVERITIES)}  # MAV_SEVERITY values are this order
MISSION_MESSAGES = frozenset((mavlink.MAVLINK_MSG_ID_MISSION_COUNT, mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
                              mavlink.MAVLINK_MSG_ID_MISSION_ITEM, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
                              mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST,
                              mavlink.MAVLINK_MSG_ID_MISSION_ACK, mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL))
GLOBAL_COMMAND_FRAMES = frozenset((mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                                   mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
RELATIVE_COMMAND_FRAMES = frozenset((mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
STATUSTEXT_LEN = 50
UINT16_MAX = 0xFFFF
_UINT64 = 0xFFFFFFFFFFFFFFFF
_FLOAT = struct.Struct("<f")
_INT = struct.Struct("<i")


def int_to_param_float(value: int) -> float:
    """An INT32 parameter as the float that carries its bytes (PX4's bytewise encoding)."""
    return _FLOAT.unpack(_INT.pack(int(value)))[0]


def param_float_to_int(value: float) -> int:
    return _INT.unpack(_FLOAT.pack(value))[0]


# --- requests (messages in) -----------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class CommandRequest:
    """COMMAND_LONG or COMMAND_INT. COMMAND_INT's x, y arrive in params 5, 6 as COMMAND_LONG carries
    them (degrees in global frames, not degrees × 10⁷); ``frame`` is COMMAND_INT's (GLOBAL for LONG)."""

    source: tuple[int, int]  # (system, component) of the sender: the ACK's target
    command: int
    params: tuple[float, float, float, float, float, float, float]
    confirmation: int = 0
    frame: int = mavlink.MAV_FRAME_GLOBAL

    @property
    def relative_altitude(self) -> bool:
        """param7 is above home (a GLOBAL_RELATIVE_ALT frame), not AMSL."""
        return self.frame in RELATIVE_COMMAND_FRAMES


@dataclass(frozen=True, slots=True)
class ParamList:
    """PARAM_REQUEST_LIST: every parameter, paced."""


@dataclass(frozen=True, slots=True)
class ParamRead:
    """PARAM_REQUEST_READ: by ``index`` when it is ≥ 0, else by ``name``."""

    index: int
    name: str


@dataclass(frozen=True, slots=True)
class ParamSet:
    """PARAM_SET: ``value`` already decoded (an integer type travels bit-cast in the float)."""

    name: str
    value: float | int
    raw_id: str  # the param_id as sent, for a refusal's text


@dataclass(frozen=True, slots=True)
class Setpoint:
    """SET_POSITION_TARGET_LOCAL_NED in world ENU: a position (velocity and yaw optional), or a velocity alone."""

    position_w_m: tuple[float, float, float] | None
    velocity_w_m_s: tuple[float, float, float]
    yaw_w_rad: float | None


@dataclass(frozen=True, slots=True)
class BadSetpoint:
    """A setpoint that cannot be flown: ``cause`` (each is told once) and the text that says why."""

    cause: str
    text: str


@dataclass(frozen=True, slots=True)
class MissionMessage:
    """One of the mission protocol's messages, for companion/links/mavlink_mission.py MissionTransfer."""

    msg: Any
    source: tuple[int, int]


@dataclass(frozen=True, slots=True)
class SetCurrent:
    """MISSION_SET_CURRENT."""

    seq: int


@dataclass(frozen=True, slots=True)
class SetOrigin:
    """SET_GPS_GLOBAL_ORIGIN, in degrees and metres AMSL (not checked yet: geodesy.check_origin)."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float


@dataclass(frozen=True, slots=True)
class TimesyncRequest:
    """TIMESYNC with tc1 = 0: answer with our time beside ``ts1``."""

    ts1: int


@dataclass(frozen=True, slots=True)
class NotForUs:
    """Addressed to another system or component."""


@dataclass(frozen=True, slots=True)
class Unhandled:
    """Well-formed, and nothing this vehicle acts on."""


Request = (CommandRequest | ParamList | ParamRead | ParamSet | Setpoint | BadSetpoint | MissionMessage | SetCurrent
           | SetOrigin | TimesyncRequest | NotForUs | Unhandled)


def for_us(system_id: int, target_system: int, target_component: int | None) -> bool:
    return target_system in (0, system_id) and (target_component is None or target_component in (0, COMPONENT_ID))


def source_of(msg: Any) -> tuple[int, int]:
    return msg.get_srcSystem(), msg.get_srcComponent()


def param_name(raw: Any) -> str:
    """A param_id as text, up to its first NUL."""
    name = raw.decode("ascii", "replace") if isinstance(raw, (bytes, bytearray)) else str(raw)
    return name.split("\x00", 1)[0]


def _command_long(msg: Any) -> CommandRequest:
    params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    return CommandRequest(source_of(msg), msg.command, params, msg.confirmation)


def _command_int(msg: Any) -> CommandRequest:
    x, y = float(msg.x), float(msg.y)
    if msg.frame in GLOBAL_COMMAND_FRAMES:
        x, y = x / 1e7, y / 1e7  # degrees × 10⁷ → degrees, as COMMAND_LONG carries them
    params = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
    return CommandRequest(source_of(msg), msg.command, params, 0, msg.frame)


def _param_read(msg: Any) -> ParamRead:
    return ParamRead(msg.param_index, param_name(msg.param_id) if msg.param_index < 0 else "")


def _param_set(msg: Any) -> ParamSet:
    if msg.param_type in (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_REAL64):
        value: float | int = msg.param_value
    else:
        value = param_float_to_int(msg.param_value)  # every integer type travels bit-cast
    return ParamSet(param_name(msg.param_id), value, str(msg.param_id)[:16])


def decode_setpoint(msg: Any) -> Setpoint | BadSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED: a position (velocity and yaw optional),
    or a velocity alone (the position bits ignored: MAVSDK's set_velocity_ned)."""
    mask = msg.type_mask
    position_ignored = mask & 0b111 == 0b111
    velocity_ignored = mask & 0b111000 == 0b111000
    if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
        return BadSetpoint("frame", f"offboard setpoint ignored: frame {msg.coordinate_frame}; only "
                                    "MAV_FRAME_LOCAL_NED (1) is supported")
    if (mask & 0b111 and not position_ignored) or (position_ignored and (mask & 0b111000)):
        return BadSetpoint("mask", f"offboard setpoint ignored: type_mask 0x{mask:04x}; give a whole "
                                   "position (velocity optional) or a whole velocity")
    position = None if position_ignored else ned_to_enu((msg.x, msg.y, msg.z))
    velocity = (0.0, 0.0, 0.0) if velocity_ignored else ned_to_enu((msg.vx, msg.vy, msg.vz))
    yaw = None
    if not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE and math.isfinite(msg.yaw):
        # yaw clockwise from north (NED) → our world yaw, through the attitude conversion of frames.py
        yaw = euler_zyx_from_quat(attitude_from_euler_ned_frd(0.0, 0.0, msg.yaw))[2]
    if not all(math.isfinite(v) for v in (position or ()) + velocity):
        return BadSetpoint("finite", "offboard setpoint ignored: a position or velocity is not finite "
                                     "(the last good one stands)")
    return Setpoint(position, velocity, yaw)


def _set_origin(msg: Any) -> SetOrigin:
    return SetOrigin(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)


#: Message id → its request, for messages addressed to a target system and component.
_ADDRESSED: dict[int, Callable[[Any], Request]] = {
    mavlink.MAVLINK_MSG_ID_COMMAND_LONG: _command_long,
    mavlink.MAVLINK_MSG_ID_COMMAND_INT: _command_int,
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: lambda msg: ParamList(),
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _param_read,
    mavlink.MAVLINK_MSG_ID_PARAM_SET: _param_set,
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: decode_setpoint,
    mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT: lambda msg: SetCurrent(int(msg.seq)),
    **{mid: lambda msg: MissionMessage(msg, source_of(msg)) for mid in MISSION_MESSAGES},
}


def decode(msg: Any, system_id: int) -> Request | None:
    """What ``msg`` asks of the vehicle ``system_id`` (None: nothing, as for a HEARTBEAT). May raise on
    a message whose fields are not what the dialect says (the link counts it as a rejected value)."""
    mid = msg.get_msgId()
    if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
        return None
    if mid == mavlink.MAVLINK_MSG_ID_TIMESYNC:
        # a request: our time in ns beside theirs (https://mavlink.io/en/services/timesync.html)
        return TimesyncRequest(msg.ts1) if msg.tc1 == 0 else None
    if mid == mavlink.MAVLINK_MSG_ID_SET_GPS_GLOBAL_ORIGIN:
        return _set_origin(msg) if for_us(system_id, msg.target_system, None) else NotForUs()
    request = _ADDRESSED.get(mid)
    if request is None:
        return Unhandled()
    if not for_us(system_id, msg.target_system, msg.target_component):
        return NotForUs()
    return request(msg)


# --- messages out -----------------------------------------------------------------------------

def heartbeat_message(t: Any) -> mavlink.MAVLink_message:
    """HEARTBEAT from ``Telemetry`` ``t``: PX4 custom mode, base_mode flags, system state."""
    mode = t.mode
    repositioning = mode == Mode.MISSION and t.mission_id == REPOSITION_ID
    main, sub = (PX4_MAIN_AUTO, PX4_SUB_LOITER) if repositioning else MODE_TO_PX4.get(mode, (PX4_MAIN_AUTO,
                                                                                             PX4_SUB_LOITER))
    # base_mode says what is true (deploy/MAVLINK.md): GUIDED whenever armed (the vehicle has no
    # manual mode: armed, it always flies itself), STABILIZE while the controller flies it, AUTO only
    # while it flies a mission.
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if t.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if mode not in (Mode.DISARMED, Mode.IDLE):
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if mode == Mode.MISSION and not repositioning:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    return mavlink.MAVLink_heartbeat_message(VEHICLE_TYPE, AUTOPILOT, base, px4_custom_mode(main, sub),
                                             _system_state(t.failsafe, t.armed), 3)


def _system_state(failsafe: str, armed: bool) -> int:
    if failsafe == "terminate":
        return mavlink.MAV_STATE_EMERGENCY
    if failsafe in ("land", "descend", "hold"):
        return mavlink.MAV_STATE_CRITICAL
    return mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY


def autopilot_version_message(uid: int) -> mavlink.MAVLink_message:
    c = mavlink
    caps = (c.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | c.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | c.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | c.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | c.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION | c.MAV_PROTOCOL_CAPABILITY_GRIPPER
            | c.MAV_PROTOCOL_CAPABILITY_MISSION_INT | c.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT)
    custom = PROJECT_VERSION.encode("ascii")[:8].ljust(8, b"\0")
    return c.MAVLink_autopilot_version_message(caps, FLIGHT_SW_VERSION, 0, 0, 0, custom, bytes(8), bytes(8),
                                               0, 0, uid, bytes(18))


def command_ack_message(command: int, result: int, target: tuple[int, int]) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_command_ack_message(command, result, 0, 0, target[0], target[1])


def param_value_message(name: str, value: float | int, int32: bool, count: int,
                        index: int) -> mavlink.MAVLink_message:
    """PARAM_VALUE: an INT32 parameter bit-cast into the float (PX4's bytewise encoding)."""
    if int32:
        wire, kind = int_to_param_float(int(value)), mavlink.MAV_PARAM_TYPE_INT32
    else:
        wire, kind = float(value), mavlink.MAV_PARAM_TYPE_REAL32
    return mavlink.MAVLink_param_value_message(name.encode("ascii"), wire, kind, count, index)


def mission_current_message(seq: int, total: int, state: int, mode: str) -> mavlink.MAVLink_message:
    """MISSION_CURRENT; ``mode`` the core's last mode ("" before the first telemetry)."""
    in_mission = 1 if mode == Mode.MISSION else 2 if mode else 0  # 1: in mission mode, 2: not, 0: unknown
    return mavlink.MAVLink_mission_current_message(min(seq, UINT16_MAX), total, state, in_mission)


def origin_message(origin: GeoOrigin | None, now: float) -> mavlink.MAVLink_message | None:
    if origin is None:
        return None
    return mavlink.MAVLink_gps_global_origin_message(to_deg_e7(origin.latitude_deg), to_deg_e7(origin.longitude_deg),
                                                     int(round(origin.altitude_m * 1000.0)),
                                                     int(now * 1e6) & _UINT64)


def timesync_message(now: float, ts1: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_timesync_message(int(now * 1e9), ts1)


def fold_messages(boot_ms: int, t: Any, command_too: bool = True) -> list[mavlink.MAVLink_message]:
    """NAMED_VALUE_FLOAT FOLD_DEG (and FOLD_CMD) from ``Telemetry`` ``t``."""
    out = [mavlink.MAVLink_named_value_float_message(boot_ms, FOLD_NAME.encode(), math.degrees(t.fold_rad))]
    if command_too:
        out.append(mavlink.MAVLink_named_value_float_message(boot_ms, FOLD_COMMAND_NAME.encode(),
                                                             math.degrees(t.fold_command_rad)))
    return out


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


def statustext_chunks(data: bytes) -> list[bytes]:
    """``data`` in STATUSTEXT chunks of at most 50 bytes; the last one short (it carries the NUL)."""
    chunks, start = [], 0
    while start < len(data):
        end = min(start + STATUSTEXT_LEN, len(data))
        while end < len(data) and end > start and (data[end] & 0xC0) == 0x80:
            end -= 1  # never split a UTF-8 character
        chunks.append(data[start:end])
        start = end
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")  # the last chunk must carry the terminating NUL
    return chunks[:256]


class Statustext:
    """STATUSTEXT for one link: ASCII, in 50-byte chunks with a shared id when longer (the STATUSTEXT rules)."""

    def __init__(self) -> None:
        self._chunk_id = 0

    def messages(self, severity: str, text: str) -> list[mavlink.MAVLink_message]:
        level = _SEVERITY.get(severity, mavlink.MAV_SEVERITY_INFO)
        data = ascii_text(text).encode("ascii", "replace")
        if len(data) <= STATUSTEXT_LEN:
            return [mavlink.MAVLink_statustext_message(level, data, 0, 0)]
        self._chunk_id = self._chunk_id % 0xFFFF + 1  # never 0: 0 means "not chunked"
        return [mavlink.MAVLink_statustext_message(level, chunk, self._chunk_id, seq)
                for seq, chunk in enumerate(statustext_chunks(data))]


# --- telemetry ------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class StreamContext:
    """What a telemetry message needs besides ``Telemetry``: the times and where home and the origin are."""

    now_s: float  # daemon time
    boot_ms: int  # the link's time since its first message
    unix_offset_s: float  # daemon time → Unix time
    home_w_m: tuple[float, float, float] | None
    origin: GeoOrigin | None

    @property
    def now_us(self) -> int:
        return int(self.now_s * 1e6) & _UINT64


def geodetic(origin: GeoOrigin | None, p_w_m: tuple[float, float, float]) -> tuple[int, int, int]:
    """Lat, lon (degE7) and altitude AMSL (mm) of a world point (companion/links/geodesy.py); 0s without an origin."""
    if origin is None:
        return 0, 0, 0
    lat, lon, alt = geodetic_from_ned(origin, *enu_to_ned(p_w_m))
    return to_deg_e7(lat), to_deg_e7(lon), int(round(alt * 1000.0))


def _attitude(t: Any, ctx: StreamContext) -> mavlink.MAVLink_message:
    est = t.estimate
    roll, pitch, yaw = euler_ned_frd_from_attitude(est.attitude_wxyz)
    p, q, r = flu_to_frd(est.rate_b_rad_s)
    return mavlink.MAVLink_attitude_message(ctx.boot_ms, roll, pitch, yaw, p, q, r)


def _attitude_quaternion(t: Any, ctx: StreamContext) -> mavlink.MAVLink_message:
    est = t.estimate
    qn = enu_flu_to_ned_frd(est.attitude_wxyz)
    p, q, r = flu_to_frd(est.rate_b_rad_s)
    return mavlink.MAVLink_attitude_quaternion_message(ctx.boot_ms, qn[0], qn[1], qn[2], qn[3], p, q, r,
                                                       (0.0, 0.0, 0.0, 0.0))


def _local_position_ned(t: Any, ctx: StreamContext) -> mavlink.MAVLink_message:
    est = t.estimate
    x, y, z = enu_to_ned(est.position_w_m)
    vx, vy, vz = enu_to_ned(est.velocity_w_m_s)
    return mavlink.MAVLink_local_position_ned_message(ctx.boot_ms, x, y, z, vx, vy, vz)


def _odometry(t: Any, ctx: StreamContext) -> mavlink.MAVLink_message:
    c, est = mavlink, t.estimate
    x, y, z = enu_to_ned(est.position_w_m)
    q_wb = est.attitude_wxyz
    v_b = quat_rotate((q_wb[0], -q_wb[1], -q_wb[2], -q_wb[3]), est.velocity_w_m_s)  # world → body (FLU)
    vx, vy, vz = flu_to_frd(v_b)
    p, q, r = flu_to_frd(est.rate_b_rad_s)
    unknown = (math.nan,) + (0.0,) * 20
    return c.MAVLink_odometry_message(ctx.now_us, c.MAV_FRAME_LOCAL_NED, c.MAV_FRAME_BODY_FRD, x, y, z,
                                      enu_flu_to_ned_frd(q_wb), vx, vy, vz, p, q, r, unknown, unknown, 0,
                                      c.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100 if est.converged else 0)


def _battery_status(t: Any, ctx: StreamContext) -> mavlink.MAVLink_message:
    c = mavlink
    volts = t.battery_v
    cells = [UINT16_MAX] * 10
    if math.isfinite(volts):
        cells[0] = min(int(volts * 1000.0), UINT16_MAX - 1)
    remaining = _remaining_percent(t)
    state = c.MAV_BATTERY_CHARGE_STATE_UNDEFINED if remaining < 0 else c.MAV_BATTERY_CHARGE_STATE_OK
    return c.MAVLink_battery_status_message(0, c.MAV_BATTERY_FUNCTION_ALL, c.MAV_BATTERY_TYPE_LIPO, 0x7FFF,
                                            cells, -1, -1, -1, remaining, 0, state, [0, 0, 0, 0], 0, 0)


def _remaining_percent(t: Any) -> int:
    return int(round(t.battery_remaining * 100.0)) if math.isfinite(t.battery_remaining) else -1


def _extended_sys_state(t: Any, ctx: StreamContext) -> mavlink.MAVLink_message:
    c = mavlink
    if t.mode == Mode.TAKEOFF:
        landed = c.MAV_LANDED_STATE_TAKEOFF
    elif t.mode in (Mode.LAND, Mode.DESCEND) and not t.landed:
        landed = c.MAV_LANDED_STATE_LANDING
    elif t.landed:
        landed = c.MAV_LANDED_STATE_ON_GROUND
    else:
        landed = c.MAV_LANDED_STATE_IN_AIR
    return c.MAVLink_extended_sys_state_message(c.MAV_VTOL_STATE_UNDEFINED, landed)


def _home_position(t: Any, ctx: StreamContext) -> mavlink.MAVLink_message | None:
    home = ctx.home_w_m
    if home is None:
        return None
    x, y, z = enu_to_ned(home)
    lat, lon, alt = geodetic(ctx.origin, home)
    return mavlink.MAVLink_home_position_message(lat, lon, alt, x, y, z, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0,
                                                 ctx.now_us)


def _actuator_output_status(t: Any, ctx: StreamContext) -> mavlink.MAVLink_message:
    outputs = list(t.rotor_speed_rad_s) + [math.degrees(t.fold_rad), math.degrees(t.fold_command_rad)]
    outputs += [0.0] * (32 - len(outputs))
    return mavlink.MAVLink_actuator_output_status_message(ctx.now_us, 0b111111, outputs)


def _global_position_int(t: Any, ctx: StreamContext) -> mavlink.MAVLink_message | None:
    if ctx.origin is None:
        return None
    est = t.estimate
    lat, lon, alt = geodetic(ctx.origin, est.position_w_m)
    home_z = ctx.home_w_m[2] if ctx.home_w_m is not None else 0.0
    vn, ve, vd = enu_to_ned(est.velocity_w_m_s)
    yaw = euler_ned_frd_from_attitude(est.attitude_wxyz)[2]
    heading = int(math.degrees(yaw) % 360.0 * 100.0) % 36000
    clip = lambda v: max(-32767, min(32767, int(v * 100.0)))  # noqa: E731
    return mavlink.MAVLink_global_position_int_message(ctx.boot_ms, lat, lon, alt,
                                                       int((est.position_w_m[2] - home_z) * 1000.0),
                                                       clip(vn), clip(ve), clip(vd), heading)


def _system_time(t: Any, ctx: StreamContext) -> mavlink.MAVLink_message:
    unix_us = int((ctx.now_s + ctx.unix_offset_s) * 1e6)
    return mavlink.MAVLink_system_time_message(max(0, unix_us) & _UINT64, ctx.boot_ms)


#: The telemetry messages made from ``Telemetry`` alone (SYS_STATUS and MISSION_CURRENT need more).
TELEMETRY_ENCODERS: dict[int, Callable[[Any, StreamContext], mavlink.MAVLink_message | None]] = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
    mavlink.MAVLINK_MSG_ID_ODOMETRY: _odometry,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: _actuator_output_status,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: lambda t, ctx: origin_message(ctx.origin, ctx.now_s),
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
}


def telemetry_message(mid: int, t: Any, ctx: StreamContext) -> mavlink.MAVLink_message | None:
    """One telemetry message from ``Telemetry`` ``t`` (None if there is none for ``mid``, or not yet)."""
    encoder = TELEMETRY_ENCODERS.get(mid)
    return encoder(t, ctx) if encoder is not None else None


def sys_status_message(t: Any, health: Any, safety: Any, arming_failures: tuple[str, ...], origin_set: bool,
                       stats: LinkStats) -> mavlink.MAVLink_message:
    """Present / enabled / healthy bits that are true (deploy/MAVLINK.md, "Health"): each health bit
    is the arming check of that part (``health`` the core's ``Health``, ``safety`` its ``SafetyConfig``),
    so PREARM_CHECK is healthy exactly when the vehicle may arm (``arming_failures`` empty; read only
    while disarmed). The link's error counters fill drop_rate_comm and errors_comm."""
    c = mavlink
    imu = c.MAV_SYS_STATUS_SENSOR_3D_GYRO | c.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    # no magnetometer and no GNSS: the heading and the global position both come from the mocap
    # (with the lab origin), reported in the bits ground tools read for them (MAVSDK, QGC)
    mocap = c.MAV_SYS_STATUS_SENSOR_VISION_POSITION | c.MAV_SYS_STATUS_SENSOR_3D_MAG
    gps = c.MAV_SYS_STATUS_SENSOR_GPS if origin_set else 0
    control = (c.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | c.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
               | c.MAV_SYS_STATUS_SENSOR_YAW_POSITION | c.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
               | c.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
    present = (imu | mocap | gps | control | c.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | c.MAV_SYS_STATUS_SENSOR_BATTERY
               | c.MAV_SYS_STATUS_AHRS | c.MAV_SYS_STATUS_GEOFENCE | c.MAV_SYS_STATUS_PREARM_CHECK)
    healthy = _health_bits(t, health, safety, imu, gps, control)
    flying_ok = t.failsafe in ("none", "warn")
    # armed: "could arm" means the flight is not in a failsafe above a warning
    if (flying_ok if t.armed else not arming_failures):
        healthy |= c.MAV_SYS_STATUS_PREARM_CHECK
    volts = t.battery_v
    millivolts = min(int(volts * 1000.0), UINT16_MAX - 1) if math.isfinite(volts) else UINT16_MAX
    bad = stats.bad_frames + stats.bad_signature + stats.replayed + stats.unsigned_rejected
    total = max(1, stats.frames_in + stats.bad_frames)
    drop = min(10000, int(10000 * stats.bad_frames / total))
    return c.MAVLink_sys_status_message(present, present, healthy, 0, millivolts, -1, _remaining_percent(t), drop,
                                        min(bad, UINT16_MAX), 0, 0, 0, 0, 0, 0, 0)


def _health_bits(t: Any, h: Any, cfg: Any, imu: int, gps: int, control: int) -> int:
    c = mavlink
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
    return health


# --- the streams' schedule --------------------------------------------------------------------

@dataclass(slots=True)
class _Stream:
    interval_s: float  # 0: off
    due_s: float


class Streams:
    """One link's telemetry streams: their intervals (SET/GET_MESSAGE_INTERVAL) and when each is due."""

    def __init__(self, global_position: Callable[[], bool]) -> None:
        self._global_position = global_position  # whether GLOBAL_POSITION_INT is on by default (an origin is set)
        self._streams = {mid: _Stream(1.0 / hz if hz > 0.0 else 0.0, 0.0) for mid, hz in self.defaults().items()}
        self._next_due = -math.inf  # the earliest stream due (a tick before it skips the streams)

    def defaults(self) -> dict[int, float]:
        """The default rates (Hz): GLOBAL_POSITION_INT is on only with a geodetic origin."""
        rates = dict(DEFAULT_RATES_HZ)
        if self._global_position():
            rates[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] = GLOBAL_RATE_HZ
        return rates

    def __contains__(self, mid: int) -> bool:
        return mid in self._streams

    def interval_us(self, mid: int) -> int:
        """MESSAGE_INTERVAL's answer: µs, −1 for a stream that is off, 0 for one that does not exist."""
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return int(HEARTBEAT_PERIOD_S * 1e6)
        stream = self._streams.get(mid)
        if stream is None:
            return 0
        return int(stream.interval_s * 1e6) if stream.interval_s > 0.0 else -1

    def set_interval(self, now: float, mid: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL for a stream that exists: 0 the default, negative off; False if not finite."""
        stream = self._streams[mid]
        if not math.isfinite(interval_us):
            return False
        if interval_us == 0.0:  # the default rate
            hz = self.defaults()[mid]
            stream.interval_s = 1.0 / hz if hz > 0.0 else 0.0
        elif interval_us < 0.0:  # −1: stop
            stream.interval_s = 0.0
        else:
            stream.interval_s = max(interval_us * 1e-6, 1.0 / MAX_RATE_HZ)
        stream.due_s = now
        self._next_due = now
        return True

    def start_global_position(self) -> None:
        """A geodetic origin was set: GLOBAL_POSITION_INT at its default rate, unless a client chose one."""
        stream = self._streams[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
        if stream.interval_s == 0.0:
            stream.interval_s, stream.due_s, self._next_due = 1.0 / GLOBAL_RATE_HZ, 0.0, -math.inf

    def service(self, now: float, send: Callable[[int], bool]) -> None:
        """Call ``send(mid)`` for every stream due at ``now``; one that sent nothing (False) is due again soon."""
        if now < self._next_due:
            return
        for mid, stream in self._streams.items():
            if stream.interval_s <= 0.0 or now < stream.due_s:
                continue
            if send(mid):
                stream.due_s = stream.due_s + stream.interval_s if now - stream.due_s < stream.interval_s \
                    else now + stream.interval_s
            else:  # nothing to send yet (HOME_POSITION before the estimate converged): look again soon
                stream.due_s = now + min(stream.interval_s, 0.1)
        self._next_due = min((s.due_s for s in self._streams.values() if s.interval_s > 0.0), default=math.inf)


__all__ = ["AUTOPILOT", "BadSetpoint", "CommandRequest", "DEFAULT_RATES_HZ", "FLIGHT_SW_VERSION", "FOLD_COMMAND_NAME",
           "FOLD_NAME", "GLOBAL_RATE_HZ", "HEARTBEAT_PERIOD_S", "MAV_CMD_FOLD", "MAX_RATE_HZ", "MISSION_ID_PREFIX",
           "MODE_TO_PX4", "MissionMessage", "NotForUs", "PROJECT_VERSION", "ParamList", "ParamRead", "ParamSet",
           "REPOSITION_ID", "Request", "SetCurrent", "SetOrigin", "Setpoint", "Statustext", "StreamContext",
           "Streams", "TimesyncRequest", "Unhandled", "VEHICLE_TYPE", "ascii_text", "autopilot_version_message",
           "command_ack_message", "crc32_uid", "decode", "decode_setpoint", "fold_messages", "heartbeat_message",
           "int_to_param_float", "mission_current_message", "origin_message", "param_float_to_int",
           "param_value_message", "px4_custom_mode", "px4_mode_of", "statustext_chunks", "sys_status_message",
           "telemetry_message", "timesync_message"]
