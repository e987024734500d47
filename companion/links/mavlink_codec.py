"""MAVLink for ground tools, sans-IO and vehicle-free: what the messages mean (deploy/MAVLINK.md).

Two directions, both plain functions of data (no sockets, no clock, never a vehicle):

- **In**: ``decode(msg, system_id)`` turns a message the wire accepted (companion/links/mavlink_wire.py)
  into a typed request: ``CommandRequest`` (COMMAND_LONG or COMMAND_INT, with its seven params),
  ``ParamList``, ``ParamRead``, ``ParamSet``, ``Setpoint`` or ``BadSetpoint``, ``MissionMessage``,
  ``SetCurrent``, ``SetOrigin``, ``TimesyncRequest``; ``NotForUs`` for another system or component,
  ``Unhandled`` for a message this vehicle does not act on, None for one that needs nothing.
  The link (companion/links/mavlink_gcs.py) acts on them.
- **Out**: HEARTBEAT, AUTOPILOT_VERSION, PARAM_VALUE, COMMAND_ACK, STATUSTEXT (``Statustext``:
  ASCII, chunked), MISSION_CURRENT, TIMESYNC. The telemetry streams and their schedule are
  companion/links/mavlink_telemetry.py's, the mission protocol companion/links/mavlink_mission.py's.

Identity (why: deploy/MAVLINK.md): HEARTBEAT from component 1 (MAV_COMP_ID_AUTOPILOT1) as
``MAV_AUTOPILOT_PX4``, ``MAV_TYPE_QUADROTOR``, with PX4 custom modes ``main << 16 | sub << 24``
(PX4's px4_custom_mode.h layout, which MAVSDK and QGroundControl decode) and the
SAFETY_ARMED bit of base_mode for the armed state. Parameters are PX4 style: INT32 values
travel bit-cast in the float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).

Frames: every position, velocity and attitude goes through companion/links/frames.py (ENU/FLU
inside, NED/FRD on the wire), nowhere else.
"""

from __future__ import annotations

import math
import struct
import unicodedata
import zlib
from dataclasses import dataclass
from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink

from companion.links.frames import attitude_from_euler_ned_frd, euler_zyx_from_quat, ned_to_enu
from companion.links.mavlink_wire import COMPONENT_ID
from companion.messages import Mode, SEVERITIES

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
    return float(_FLOAT.unpack(_INT.pack(int(value)))[0])


def param_float_to_int(value: float) -> int:
    return int(_INT.unpack(_FLOAT.pack(value))[0])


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
        return int(mavlink.MAV_STATE_EMERGENCY)
    if failsafe in ("land", "descend", "hold"):
        return int(mavlink.MAV_STATE_CRITICAL)
    return int(mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY)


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


def timesync_message(now: float, ts1: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_timesync_message(int(now * 1e9), ts1)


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


__all__ = ["AUTOPILOT", "BadSetpoint", "CommandRequest", "FLIGHT_SW_VERSION", "MAV_CMD_FOLD", "MISSION_ID_PREFIX",
           "MODE_TO_PX4", "MissionMessage", "NotForUs", "PROJECT_VERSION", "ParamList", "ParamRead", "ParamSet",
           "REPOSITION_ID", "Request", "SetCurrent", "SetOrigin", "Setpoint", "Statustext", "TimesyncRequest",
           "Unhandled", "VEHICLE_TYPE", "ascii_text", "autopilot_version_message", "command_ack_message", "crc32_uid",
           "decode", "decode_setpoint", "heartbeat_message", "int_to_param_float", "mission_current_message",
           "param_float_to_int", "param_value_message", "px4_custom_mode", "px4_mode_of", "statustext_chunks",
           "timesync_message"]
