"""MAVLink telemetry for ground tools, sans-IO and vehicle-free: the streams and their schedule.

``telemetry_fields(mid, telemetry, ctx)`` gives one telemetry message's fields (in the order of
pymavlink's constructor) from the core's ``Telemetry`` and a ``StreamContext`` (the times, home
and the geodetic origin); SYS_STATUS comes from the core's ``Health`` (``sys_status_fields``),
the fold state as NAMED_VALUE_FLOAT (``fold_fields``). ``telemetry_payload`` packs them without
a pymavlink object (companion/links/mavlink_pack.py: a payload the link frames for every ground
link), ``telemetry_message`` makes pymavlink's message of them (an answer to
MAV_CMD_REQUEST_MESSAGE; the tests). ``Streams`` is one link's schedule of them, which SET_MESSAGE_INTERVAL
changes. Every position, velocity, attitude and rate goes through companion/links/frames.py
(ENU/FLU inside, NED/FRD on the wire), every latitude and longitude through
companion/links/geodesy.py. The requests and the other messages are companion/links/mavlink_codec.py's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from companion.links.frames import enu_flu_to_ned_frd, enu_to_ned, euler_ned_frd_from_attitude, flu_to_frd
from companion.links.geodesy import GeoOrigin, geodetic_from_ned, to_deg_e7
from companion.links.mavlink_codec import UINT16_MAX
from companion.links.mavlink_pack import packer
from companion.links.mavlink_wire import LinkStats
from companion.messages import Mode
from companion.quaternion import quat_rotate
from companion.safety import (check_battery, check_estimator, check_geofence, check_imu_fresh, check_mocap_consistent,
                              check_mocap_fresh, check_serial_link)

_UINT64 = 0xFFFFFFFFFFFFFFFF

Fields = Sequence[Any]  # one message's field values, in the order of pymavlink's constructor

# --- streams ----------------------------------------------------------------------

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


def origin_fields(origin: GeoOrigin | None, now: float) -> Fields | None:
    if origin is None:
        return None
    return (to_deg_e7(origin.latitude_deg), to_deg_e7(origin.longitude_deg), int(round(origin.altitude_m * 1000.0)),
            int(now * 1e6) & _UINT64)


def origin_message(origin: GeoOrigin | None, now: float) -> mavlink.MAVLink_message | None:
    fields = origin_fields(origin, now)
    return mavlink.MAVLink_gps_global_origin_message(*fields) if fields is not None else None


_FOLD_NAME, _FOLD_COMMAND_NAME = FOLD_NAME.encode(), FOLD_COMMAND_NAME.encode()


def fold_fields(boot_ms: int, t: Any, command_too: bool = True) -> list[Fields]:
    """NAMED_VALUE_FLOAT FOLD_DEG (and FOLD_CMD) from ``Telemetry`` ``t``."""
    out: list[Fields] = [(boot_ms, _FOLD_NAME, math.degrees(t.fold_rad))]
    if command_too:
        out.append((boot_ms, _FOLD_COMMAND_NAME, math.degrees(t.fold_command_rad)))
    return out


def fold_messages(boot_ms: int, t: Any, command_too: bool = True) -> list[mavlink.MAVLink_message]:
    return [mavlink.MAVLink_named_value_float_message(*f) for f in fold_fields(boot_ms, t, command_too)]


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


# The estimate's streams (attitude, position, odometry) start with the first fused mocap pose and stop
# while the estimator restarts: before it the estimate is a placeholder (the origin, level, facing
# east), and a ground tool shown it would take it for the vehicle's pose. PX4 likewise streams
# LOCAL_POSITION_NED only while its local position is valid (xy_valid and v_xy_valid).

def _attitude(t: Any, ctx: StreamContext) -> Fields | None:
    est = t.estimate
    if not est.initialised:
        return None
    roll, pitch, yaw = euler_ned_frd_from_attitude(est.attitude_wxyz)
    p, q, r = flu_to_frd(est.rate_b_rad_s)
    return (ctx.boot_ms, roll, pitch, yaw, p, q, r)


def _attitude_quaternion(t: Any, ctx: StreamContext) -> Fields | None:
    est = t.estimate
    if not est.initialised:
        return None
    qn = enu_flu_to_ned_frd(est.attitude_wxyz)
    p, q, r = flu_to_frd(est.rate_b_rad_s)
    return (ctx.boot_ms, qn[0], qn[1], qn[2], qn[3], p, q, r, (0.0, 0.0, 0.0, 0.0))


def _local_position_ned(t: Any, ctx: StreamContext) -> Fields | None:
    est = t.estimate
    if not est.initialised:
        return None
    x, y, z = enu_to_ned(est.position_w_m)
    vx, vy, vz = enu_to_ned(est.velocity_w_m_s)
    return (ctx.boot_ms, x, y, z, vx, vy, vz)


_UNKNOWN_COVARIANCE = (math.nan,) + (0.0,) * 20  # ODOMETRY: NaN first means "unknown"


def _odometry(t: Any, ctx: StreamContext) -> Fields | None:
    c, est = mavlink, t.estimate
    if not est.initialised:
        return None
    x, y, z = enu_to_ned(est.position_w_m)
    q_wb = est.attitude_wxyz
    v_b = quat_rotate((q_wb[0], -q_wb[1], -q_wb[2], -q_wb[3]), est.velocity_w_m_s)  # world → body (FLU)
    vx, vy, vz = flu_to_frd(v_b)
    p, q, r = flu_to_frd(est.rate_b_rad_s)
    unknown = _UNKNOWN_COVARIANCE
    return (ctx.now_us, c.MAV_FRAME_LOCAL_NED, c.MAV_FRAME_BODY_FRD, x, y, z, enu_flu_to_ned_frd(q_wb), vx, vy, vz,
            p, q, r, unknown, unknown, 0, c.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100 if est.converged else 0)


def _battery_status(t: Any, ctx: StreamContext) -> Fields:
    c = mavlink
    volts = t.battery_v
    cells = [UINT16_MAX] * 10
    if math.isfinite(volts):
        cells[0] = min(int(volts * 1000.0), UINT16_MAX - 1)
    remaining = _remaining_percent(t)
    state = c.MAV_BATTERY_CHARGE_STATE_UNDEFINED if remaining < 0 else c.MAV_BATTERY_CHARGE_STATE_OK
    return (0, c.MAV_BATTERY_FUNCTION_ALL, c.MAV_BATTERY_TYPE_LIPO, 0x7FFF, cells, -1, -1, -1, remaining, 0, state,
            (0, 0, 0, 0), 0, 0)


def _remaining_percent(t: Any) -> int:
    return int(round(t.battery_remaining * 100.0)) if math.isfinite(t.battery_remaining) else -1


def _extended_sys_state(t: Any, ctx: StreamContext) -> Fields:
    c = mavlink
    if t.mode == Mode.TAKEOFF:
        landed = c.MAV_LANDED_STATE_TAKEOFF
    elif t.mode in (Mode.LAND, Mode.DESCEND) and not t.landed:
        landed = c.MAV_LANDED_STATE_LANDING
    elif t.landed:
        landed = c.MAV_LANDED_STATE_ON_GROUND
    else:
        landed = c.MAV_LANDED_STATE_IN_AIR
    return (c.MAV_VTOL_STATE_UNDEFINED, landed)


def _home_position(t: Any, ctx: StreamContext) -> Fields | None:
    home = ctx.home_w_m
    if home is None:
        return None
    x, y, z = enu_to_ned(home)
    lat, lon, alt = geodetic(ctx.origin, home)
    return (lat, lon, alt, x, y, z, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, ctx.now_us)


def _actuator_output_status(t: Any, ctx: StreamContext) -> Fields:
    outputs = list(t.rotor_speed_rad_s) + [math.degrees(t.fold_rad), math.degrees(t.fold_command_rad)]
    outputs += [0.0] * (32 - len(outputs))
    return (ctx.now_us, 0b111111, outputs)


def _global_position_int(t: Any, ctx: StreamContext) -> Fields | None:
    est = t.estimate
    if ctx.origin is None or not est.initialised:
        return None
    lat, lon, alt = geodetic(ctx.origin, est.position_w_m)
    home_z = ctx.home_w_m[2] if ctx.home_w_m is not None else 0.0
    vn, ve, vd = enu_to_ned(est.velocity_w_m_s)
    yaw = euler_ned_frd_from_attitude(est.attitude_wxyz)[2]
    heading = int(math.degrees(yaw) % 360.0 * 100.0) % 36000
    return (ctx.boot_ms, lat, lon, alt, int((est.position_w_m[2] - home_z) * 1000.0), _cm_s(vn), _cm_s(ve), _cm_s(vd),
            heading)


def _cm_s(v_m_s: float) -> int:
    """A speed in cm/s as GLOBAL_POSITION_INT's int16 carries it (clipped)."""
    return max(-32767, min(32767, int(v_m_s * 100.0)))


def _system_time(t: Any, ctx: StreamContext) -> Fields:
    unix_us = int((ctx.now_s + ctx.unix_offset_s) * 1e6)
    return (max(0, unix_us) & _UINT64, ctx.boot_ms)


#: The telemetry messages made from ``Telemetry`` alone (SYS_STATUS and MISSION_CURRENT need more):
#: each gives the message's fields, or None when there is nothing to send (no home, no origin yet).
TELEMETRY_FIELDS: dict[int, Callable[[Any, StreamContext], Fields | None]] = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
    mavlink.MAVLINK_MSG_ID_ODOMETRY: _odometry,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: _actuator_output_status,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: lambda t, ctx: origin_fields(ctx.origin, ctx.now_s),
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
}


#: The streams whose payload depends on the link only through its boot time (``StreamContext``'s
#: other fields are the vehicle's): one payload serves every link that sends it at that moment.
#: SYSTEM_TIME carries the link's own Unix offset.
SHARED_PAYLOADS = frozenset(TELEMETRY_FIELDS) - {mavlink.MAVLINK_MSG_ID_SYSTEM_TIME}


def telemetry_fields(mid: int, t: Any, ctx: StreamContext) -> Fields | None:
    """One telemetry message's fields from ``Telemetry`` ``t`` (None if there is none for ``mid``, or not yet)."""
    encoder = TELEMETRY_FIELDS.get(mid)
    return encoder(t, ctx) if encoder is not None else None


def telemetry_message(mid: int, t: Any, ctx: StreamContext) -> mavlink.MAVLink_message | None:
    """pymavlink's message of ``telemetry_fields`` (None as there)."""
    fields = telemetry_fields(mid, t, ctx)
    return mavlink.mavlink_map[mid](*fields) if fields is not None else None


def telemetry_payload(mid: int, t: Any, ctx: StreamContext) -> bytes | None:
    """The packed payload of ``telemetry_fields`` (None as there); raises what packing them raises
    (``struct.error``, ValueError or OverflowError on a value the message cannot carry)."""
    fields = telemetry_fields(mid, t, ctx)
    return packer(mid).pack(fields) if fields is not None else None


def sys_status_message(t: Any, health: Any, safety: Any, arming_failures: tuple[str, ...], origin_set: bool,
                       stats: LinkStats) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_sys_status_message(*sys_status_fields(t, health, safety, arming_failures, origin_set,
                                                                 stats))


def sys_status_fields(t: Any, health: Any, safety: Any, arming_failures: tuple[str, ...], origin_set: bool,
                      stats: LinkStats) -> Fields:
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
    return (present, present, healthy, 0, millivolts, -1, _remaining_percent(t), drop, min(bad, UINT16_MAX), 0, 0, 0, 0,
            0, 0, 0)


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

    @property
    def next_due(self) -> float:
        """The earliest time a stream is due (+inf: none is on)."""
        return self._next_due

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
        next_due = math.inf  # found in the same pass (a second pass over the streams cost ~2 µs a round)
        for mid, stream in self._streams.items():
            interval = stream.interval_s
            if interval <= 0.0:
                continue
            due = stream.due_s
            if now >= due:
                if send(mid):
                    due = due + interval if now - due < interval else now + interval
                else:  # nothing to send yet (HOME_POSITION before the estimate converged): look again soon
                    due = now + min(interval, 0.1)
                stream.due_s = due
            if due < next_due:
                next_due = due
        self._next_due = next_due


__all__ = ["DEFAULT_RATES_HZ", "FOLD_COMMAND_NAME", "FOLD_NAME", "Fields", "GLOBAL_RATE_HZ", "HEARTBEAT_PERIOD_S",
           "MAX_RATE_HZ", "SHARED_PAYLOADS", "StreamContext", "Streams", "TELEMETRY_FIELDS", "fold_fields",
           "fold_messages", "geodetic", "origin_fields", "origin_message", "sys_status_fields", "sys_status_message",
           "telemetry_fields", "telemetry_message", "telemetry_payload"]
