"""The sans-IO MAVLink codec and wire, without a link or a vehicle: frames packed by pymavlink
(a ground station's ``MAVLink`` object) decoded into typed requests, and the vehicle's messages
encoded from data and parsed back by pymavlink."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.flight import FlightCore, FlightInputs
from companion.links import mavlink_codec as codec
from companion.links import mavlink_telemetry as telem
from companion.links.geodesy import GeoOrigin
from companion.links.mavlink_wire import COMPONENT_ID, REPLAY_WINDOW, MavlinkWire, signing_timestamp
from companion.messages import LinkStatus
from companion.vehicle import VehicleParams
from tests.test_import_rules import imports_of

C = mavlink
ROOT = Path(__file__).resolve().parents[1]
KEY = bytes(range(32))
UNIX_OFFSET_S = 1.8e9


def _client(key: bytes | None = None, link_id: int = 3, unix_s: float = UNIX_OFFSET_S) -> mavlink.MAVLink:
    client = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        s = client.signing
        s.secret_key, s.sign_outgoing, s.link_id = key, True, link_id
        s.timestamp = signing_timestamp(unix_s)
    return client


def _pack(client: mavlink.MAVLink, msg) -> bytes:
    frame = msg.pack(client)
    client.seq = (client.seq + 1) & 0xFF
    return frame


def _decoded(msg, system_id: int = 1):
    """``msg`` packed by a ground station, found by an unsigned wire, decoded."""
    wire = MavlinkWire(system_id)
    [(parsed, auth)] = list(wire.frames(_pack(_client(), msg)))
    assert auth is None
    return codec.decode(parsed, system_id)


def _telemetry(**changes):
    core = FlightCore(VehicleParams())
    out = core.step(0.0, FlightInputs((), (), LinkStatus(0.0, False, 12.4, None, 0.0, True)))
    return dataclasses.replace(out.telemetry, **changes)


def _parse(msg):
    """``msg`` packed by the vehicle and parsed back by pymavlink."""
    frame = _pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=COMPONENT_ID), msg)
    [parsed] = mavlink.MAVLink(None).parse_buffer(frame)
    return parsed


# --- decoding -------------------------------------------------------------------------------------

def test_command_int_in_a_global_frame_carries_degrees_as_command_long_does() -> None:
    msg = C.MAVLink_command_int_message(1, 1, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_CMD_DO_REPOSITION, 0, 0,
                                        2.0, 0.0, 0.0, 90.0, 473977420, 85455940, 3.5)
    request = _decoded(msg)
    assert isinstance(request, codec.CommandRequest)
    assert request.source == (255, 190) and request.command == C.MAV_CMD_DO_REPOSITION
    assert request.params[4] == pytest.approx(47.397742) and request.params[5] == pytest.approx(8.545594)
    assert request.params[6] == 3.5 and request.params[0] == 2.0 and request.relative_altitude
    local = _decoded(C.MAVLink_command_int_message(1, 1, C.MAV_FRAME_LOCAL_NED, C.MAV_CMD_DO_REPOSITION, 0, 0,
                                                   0, 0, 0, 0, 12, 34, 1.0))
    assert local.params[4:6] == (12.0, 34.0) and not local.relative_altitude


def test_command_long_keeps_its_confirmation_and_addressing_decides() -> None:
    arm = _decoded(C.MAVLink_command_long_message(1, 0, C.MAV_CMD_COMPONENT_ARM_DISARM, 2, 1, 21196, 0, 0, 0, 0, 0))
    assert arm == codec.CommandRequest((255, 190), C.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 21196.0) + (0.0,) * 5, 2)
    assert isinstance(_decoded(C.MAVLink_command_long_message(2, 1, C.MAV_CMD_NAV_LAND, 0, *[0.0] * 7)),
                      codec.NotForUs)
    assert isinstance(_decoded(C.MAVLink_command_long_message(1, 42, C.MAV_CMD_NAV_LAND, 0, *[0.0] * 7)),
                      codec.NotForUs)
    assert isinstance(_decoded(C.MAVLink_command_long_message(0, 0, C.MAV_CMD_NAV_LAND, 0, *[0.0] * 7), 7),
                      codec.CommandRequest)  # broadcast


def test_parameter_requests_decode_names_and_bit_cast_integers() -> None:
    as_int = _decoded(C.MAVLink_param_set_message(1, 1, b"MQ_CTRL", codec.int_to_param_float(2),
                                                  C.MAV_PARAM_TYPE_INT32))
    assert as_int == codec.ParamSet("MQ_CTRL", 2, "MQ_CTRL") and isinstance(as_int.value, int)
    as_real = _decoded(C.MAVLink_param_set_message(1, 1, b"MQ_KP1_XY", 2.5, C.MAV_PARAM_TYPE_REAL32))
    assert as_real.value == 2.5 and isinstance(as_real.value, float)
    assert _decoded(C.MAVLink_param_request_read_message(1, 1, b"MQ_CTRL", -1)) == codec.ParamRead(-1, "MQ_CTRL")
    assert _decoded(C.MAVLink_param_request_read_message(1, 1, b"", 4)) == codec.ParamRead(4, "")
    assert _decoded(C.MAVLink_param_request_list_message(1, 1)) == codec.ParamList()


def test_setpoints_arrive_in_the_world_frame_or_say_why_not() -> None:
    mask_no_accel = 0b100111000000  # accelerations and yaw rate ignored
    position = _decoded(C.MAVLink_set_position_target_local_ned_message(0, 1, 1, C.MAV_FRAME_LOCAL_NED, mask_no_accel,
                                                                        1.0, 2.0, -3.0, 0.5, 0.0, 0.0, 0, 0, 0,
                                                                        0.0, 0.0))
    assert isinstance(position, codec.Setpoint)
    assert position.position_w_m == (2.0, 1.0, 3.0) and position.velocity_w_m_s == (0.0, 0.5, 0.0)
    assert position.yaw_w_rad == pytest.approx(math.pi / 2.0)  # facing north is +90° from east
    velocity_only = _decoded(C.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, C.MAV_FRAME_LOCAL_NED, 0b110111000111 | C.POSITION_TARGET_TYPEMASK_YAW_IGNORE,
        0, 0, 0, 0.0, 1.0, -0.5, 0, 0, 0, 0, 0))
    assert velocity_only.position_w_m is None and velocity_only.velocity_w_m_s == (1.0, 0.0, 0.5)
    assert velocity_only.yaw_w_rad is None
    body = _decoded(C.MAVLink_set_position_target_local_ned_message(0, 1, 1, C.MAV_FRAME_BODY_NED, mask_no_accel,
                                                                    *[0.0] * 11))
    assert isinstance(body, codec.BadSetpoint) and body.cause == "frame"
    nan = _decoded(C.MAVLink_set_position_target_local_ned_message(0, 1, 1, C.MAV_FRAME_LOCAL_NED, mask_no_accel,
                                                                   math.nan, 0, 0, *[0.0] * 8))
    assert isinstance(nan, codec.BadSetpoint) and nan.cause == "finite"
    partial = _decoded(C.MAVLink_set_position_target_local_ned_message(0, 1, 1, C.MAV_FRAME_LOCAL_NED, 0b001,
                                                                       *[0.0] * 11))
    assert isinstance(partial, codec.BadSetpoint) and partial.cause == "mask"


def test_other_requests_and_what_needs_nothing() -> None:
    assert _decoded(C.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)) is None
    assert _decoded(C.MAVLink_timesync_message(0, 12345)) == codec.TimesyncRequest(12345)
    assert _decoded(C.MAVLink_timesync_message(99, 12345)) is None  # an answer to someone
    assert _decoded(C.MAVLink_mission_set_current_message(1, 1, 3)) == codec.SetCurrent(3)
    origin = _decoded(C.MAVLink_set_gps_global_origin_message(1, 473977420, 85455940, 488000, 0))
    assert isinstance(origin, codec.SetOrigin) and origin.altitude_m == 488.0
    assert (origin.latitude_deg, origin.longitude_deg) == pytest.approx((47.397742, 8.545594))
    count = _decoded(C.MAVLink_mission_count_message(1, 1, 3, 0))
    assert isinstance(count, codec.MissionMessage) and count.source == (255, 190) and count.msg.count == 3
    assert isinstance(_decoded(C.MAVLink_system_time_message(0, 0)), codec.Unhandled)


# --- the wire ------------------------------------------------------------------------------------

def test_wire_finds_frames_between_garbage_and_counts_it() -> None:
    wire = MavlinkWire(1)
    client = _client()
    a = _pack(client, C.MAVLink_param_request_list_message(1, 1))
    b = _pack(client, C.MAVLink_timesync_message(0, 7))
    found = [m.get_type() for m, _ in wire.frames(b"\x00\x11" + a + b"\xfd\x09garbage" + b + b"\xfe")]
    assert found == ["PARAM_REQUEST_LIST", "TIMESYNC"]
    assert wire.stats.frames_in == 2 and wire.stats.bad_frames == 3
    altered = bytearray(a)
    altered[-3] ^= 0xFF  # payload byte: the CRC no longer matches
    assert list(wire.frames(bytes(altered))) == [] and wire.stats.bad_frames == 4


def test_wire_signing_accepts_our_key_once_and_records_only_good_timestamps() -> None:
    now = 100.0
    wire = MavlinkWire(1, signing_key=KEY, unix_offset_s=UNIX_OFFSET_S - now)
    wire.tick(now)
    good = _pack(_client(KEY), C.MAVLink_command_long_message(1, 1, C.MAV_CMD_NAV_LAND, 0, *[0.0] * 7))
    [(msg, auth)] = list(wire.frames(good))
    assert auth is True and wire.permitted(msg, auth) and wire.trusted(auth)
    assert [a for _, a in wire.frames(good)] == [False] and wire.stats.replayed == 1  # the same frame again
    # a far-future timestamp under another key is refused and does not lock the real key out
    forged = _pack(_client(bytes(32), unix_s=UNIX_OFFSET_S + 3600.0),
                   C.MAVLink_command_long_message(1, 1, C.MAV_CMD_NAV_LAND, 0, *[0.0] * 7))
    assert [a for _, a in wire.frames(forged)] == [False] and wire.stats.bad_signature == 1
    later = _client(KEY, unix_s=UNIX_OFFSET_S + 1.0)
    assert [a for _, a in wire.frames(_pack(later, C.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))] == [True]
    # a new stream far behind our clock is a replay
    stale = _client(KEY, link_id=9, unix_s=UNIX_OFFSET_S - 2 * REPLAY_WINDOW / 1e5)
    assert [a for _, a in wire.frames(_pack(stale, C.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))] == [False]


def test_wire_policy_lets_only_reads_in_unsigned_on_a_signed_link() -> None:
    wire = MavlinkWire(1, signing_key=KEY)
    client = _client()
    [(read, auth)] = list(wire.frames(_pack(client, C.MAVLink_param_request_read_message(1, 1, b"MQ_CTRL", -1))))
    assert auth is None and wire.permitted(read, auth) and not wire.trusted(auth)
    [(arm, auth)] = list(wire.frames(_pack(client, C.MAVLink_command_long_message(
        1, 1, C.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))))
    assert not wire.permitted(arm, auth)
    assert wire.stats.unsigned_accepted == 1 and wire.stats.unsigned_rejected == 1


def test_wire_signs_what_it_sends_and_numbers_it() -> None:
    wire = MavlinkWire(1, signing_key=KEY, signing_link_id=4, unix_offset_s=UNIX_OFFSET_S)
    wire.tick(0.0)
    wire.emit(C.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    wire.emit(C.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
    frames = wire.take()
    assert wire.take() == [] and len(frames) == 2
    checker = mavlink.MAVLink(None)
    checker.signing.secret_key = KEY
    msgs = [checker.parse_buffer(f)[0] for f in frames]
    assert [m.get_seq() for m in msgs] == [0, 1] and all(m._signed for m in msgs)
    assert frames[0][-13] == 4  # the link id


# --- encoding ------------------------------------------------------------------------------------

def test_heartbeat_says_px4_mode_and_armed_state() -> None:
    hb = _parse(codec.heartbeat_message(_telemetry(mode="mission", armed=True, mission_id="x", failsafe="none")))
    assert (hb.type, hb.autopilot) == (C.MAV_TYPE_QUADROTOR, C.MAV_AUTOPILOT_PX4)
    assert codec.px4_mode_of(hb.custom_mode) == (codec.PX4_MAIN_AUTO, codec.PX4_SUB_MISSION)
    assert hb.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED and hb.base_mode & C.MAV_MODE_FLAG_AUTO_ENABLED
    assert hb.system_status == C.MAV_STATE_ACTIVE
    repositioning = _parse(codec.heartbeat_message(_telemetry(mode="mission", armed=True,
                                                              mission_id=codec.REPOSITION_ID)))
    assert codec.px4_mode_of(repositioning.custom_mode) == (codec.PX4_MAIN_AUTO, codec.PX4_SUB_LOITER)
    assert not repositioning.base_mode & C.MAV_MODE_FLAG_AUTO_ENABLED
    down = _parse(codec.heartbeat_message(_telemetry(mode="disarmed", armed=False, failsafe="terminate")))
    assert not down.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED and down.system_status == C.MAV_STATE_EMERGENCY


def test_telemetry_in_ned_from_world_enu() -> None:
    t = _telemetry()
    est = dataclasses.replace(t.estimate, position_w_m=(1.0, 2.0, 3.0), velocity_w_m_s=(0.5, -0.25, 1.0),
                              initialised=True)
    t = dataclasses.replace(t, estimate=est, battery_v=12.34, battery_remaining=0.5)
    origin = GeoOrigin(47.397742, 8.545594, 488.0)
    ctx = telem.StreamContext(2.5, 1500, UNIX_OFFSET_S, (1.0, 2.0, 0.5), origin)
    local = _parse(telem.telemetry_message(C.MAVLINK_MSG_ID_LOCAL_POSITION_NED, t, ctx))
    assert (local.x, local.y, local.z) == (2.0, 1.0, -3.0) and (local.vx, local.vy, local.vz) == (-0.25, 0.5, -1.0)
    assert local.time_boot_ms == 1500
    battery = _parse(telem.telemetry_message(C.MAVLINK_MSG_ID_BATTERY_STATUS, t, ctx))
    assert battery.voltages[0] == 12340 and battery.battery_remaining == 50
    glob = _parse(telem.telemetry_message(C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, t, ctx))
    assert glob.relative_alt == 2500 and glob.alt == 491000 and glob.lat > 473977420 and glob.lon > 85455940
    clock = _parse(telem.telemetry_message(C.MAVLINK_MSG_ID_SYSTEM_TIME, t, ctx))
    assert clock.time_unix_usec == int((2.5 + UNIX_OFFSET_S) * 1e6)
    no_origin = dataclasses.replace(ctx, origin=None, home_w_m=None)
    assert telem.telemetry_message(C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, t, no_origin) is None
    assert telem.telemetry_message(C.MAVLINK_MSG_ID_HOME_POSITION, t, no_origin) is None
    assert telem.telemetry_message(C.MAVLINK_MSG_ID_SYS_STATUS, t, ctx) is None  # needs the core's health
    # before the first fused pose the estimate is a placeholder: none of its streams is sent
    blind = dataclasses.replace(t, estimate=dataclasses.replace(est, initialised=False))
    for mid in (C.MAVLINK_MSG_ID_ATTITUDE, C.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, C.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                C.MAVLINK_MSG_ID_ODOMETRY, C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
        assert telem.telemetry_message(mid, blind, ctx) is None, mid
    assert _parse(telem.telemetry_message(C.MAVLINK_MSG_ID_BATTERY_STATUS, blind, ctx)).voltages[0] == 12340


def test_parameters_travel_bytewise() -> None:
    msg = _parse(codec.param_value_message("MQ_CTRL", 2, True, 40, 7))
    assert msg.param_type == C.MAV_PARAM_TYPE_INT32 and codec.param_float_to_int(msg.param_value) == 2
    assert (msg.param_count, msg.param_index, msg.param_id) == (40, 7, "MQ_CTRL")
    real = _parse(codec.param_value_message("MQ_KP1_XY", 2.5, False, 40, 8))
    assert real.param_type == C.MAV_PARAM_TYPE_REAL32 and real.param_value == 2.5


def test_statustext_is_ascii_and_chunked_with_one_id() -> None:
    text = codec.Statustext()
    [short] = text.messages("warning", "fold 70° ≥ limit")
    assert _parse(short).text == "fold 70 deg >= limit" and short.id == 0 and short.severity == C.MAV_SEVERITY_WARNING
    long = text.messages("info", "x" * 120)
    assert [len(m.text) for m in long] == [50, 50, 20] and {m.id for m in long} == {1}
    assert [m.chunk_seq for m in long] == [0, 1, 2]
    exact = text.messages("info", "y" * 100)
    assert [len(m.text) for m in exact] == [50, 50, 0] and {m.id for m in exact} == {2}  # the NUL needs a chunk


def test_streams_follow_interval_requests() -> None:
    origin = [False]
    streams = telem.Streams(lambda: origin[0])
    attitude, glob = C.MAVLINK_MSG_ID_ATTITUDE, C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert streams.interval_us(attitude) == 50_000 and streams.interval_us(glob) == -1
    assert streams.interval_us(C.MAVLINK_MSG_ID_HEARTBEAT) == 1_000_000 and streams.interval_us(9999) == 0
    sent: list[int] = []
    streams.service(0.0, lambda mid: sent.append(mid) or True)
    assert attitude in sent and glob not in sent
    assert streams.set_interval(0.0, attitude, 1000.0) and streams.interval_us(attitude) == 10_000  # 100 Hz at most
    assert streams.set_interval(0.0, attitude, -1.0) and streams.interval_us(attitude) == -1
    assert not streams.set_interval(0.0, attitude, math.nan)
    sent.clear()
    streams.service(1.0, lambda mid: sent.append(mid) or True)
    assert attitude not in sent
    origin[0] = True
    streams.start_global_position()
    assert streams.interval_us(glob) == 100_000
    assert streams.set_interval(1.0, attitude, 0.0) and streams.interval_us(attitude) == 50_000


# --- the rule -------------------------------------------------------------------------------------

#: The sans-IO MAVLink modules that never see a vehicle, and what they must not import to stay so.
CODEC_MODULES = ("mavlink_wire", "mavlink_pack", "mavlink_codec", "mavlink_telemetry", "mavlink_mission")
VEHICLE_SIDE = ("companion.commands", "companion.flight", "companion.links.mavlink_gcs",
                "companion.links.mavlink_commands", "companion.daemon")


def test_the_codec_never_imports_the_side_that_acts_on_the_vehicle() -> None:
    found = [(name, line, module) for name in CODEC_MODULES
             for line, module in imports_of(ROOT / "companion" / "links" / f"{name}.py")]
    assert len(found) > 20  # the walk saw the imports
    bad = [f"companion/links/{name}.py:{line} imports {module}" for name, line, module in found
           if module.startswith(VEHICLE_SIDE)]
    assert not bad, bad
