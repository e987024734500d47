"""The sans-IO MAVLink link for ground tools and the parameter registry, against a real FlightCore.

A pymavlink MAVLink object plays the ground station (packing its requests, parsing the
vehicle's frames); the flight core is fed a vehicle standing still on the floor in lockstep
(synthetic mocap poses at 100 Hz and IMU samples at 400 Hz) until its estimate converges.
"""

from __future__ import annotations

import dataclasses
import math
import re
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st
from pymavlink.dialects.v20 import common as mavlink

from companion.flight import FlightCore, FlightInputs, Settings
from companion.links import frames
from companion.links.geodesy import GeoOrigin
from companion.links.mavlink_codec import (
    MAV_CMD_FOLD,
    MODE_TO_PX4,
    int_to_param_float,
    param_float_to_int,
    px4_custom_mode,
    px4_mode_of,
)
from companion.links.mavlink_gcs import MavlinkGcs
from companion.links.mavlink_telemetry import FOLD_NAME
from companion.links.mavlink_wire import COMPONENT_ID, load_signing_key
from companion.messages import ImuSample, LinkStatus, MocapPose
from companion.params import (
    INT32,
    REAL32,
    GroundParams,
    ParamError,
    build_registry,
    markdown_table,
    overlay_from_text,
    overlay_text,
    shipped_settings,
)
from companion.config_file import ConfigError
from companion.vehicle import VehicleParams
from tests.fuzzing import examples

ROOT = Path(__file__).resolve().parents[1]
KEY = bytes(range(32))
DT = 0.0025
YAW_ENU = math.radians(30.0)  # the vehicle faces 30° left of east: NED yaw 60°
POSITION = (0.5, -0.25, 0.05)


def _pose_q() -> tuple[float, float, float, float]:
    return (math.cos(YAW_ENU / 2.0), 0.0, 0.0, math.sin(YAW_ENU / 2.0))


class Bench:
    """A FlightCore, the vehicle's MAVLink side with one link, and a ground station object."""

    def __init__(self, key: bytes | None = None, client_key: bytes | None = None, origin: GeoOrigin | None = None,
                 mission=None) -> None:
        self.core = FlightCore(VehicleParams())
        self.gcs = MavlinkGcs(build_registry(self.core.settings), origin=origin, mission=mission)
        self.link = self.gcs.link("test", signing_key=key, unix_offset_s=1.8e9)
        self.client = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        if client_key is not None:
            s = self.client.signing
            s.secret_key, s.sign_outgoing, s.link_id = client_key, True, 7
            s.timestamp = int((1.8e9 - 1420070400) * 1e5)
        self.parser = mavlink.MAVLink(None)
        self.k = 0
        self.now = 0.0
        self.out = None
        self.mocap_on = True

    def tick(self, n: int = 1) -> list:
        got = []
        for _ in range(n):
            t = self.k * DT
            mocap = (MocapPose(t - 0.01, POSITION, _pose_q()),) if self.k % 4 == 0 and self.mocap_on else ()
            imu = (ImuSample(t, (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0)),)
            self.out = self.core.step(t, FlightInputs(mocap, imu, LinkStatus(0.0, False, 12.4, None, 0.0, True)))
            self.gcs.observe(self.out.telemetry, self.core)
            self.now = t
            got += self.parse(self.link.service(t, self.out.telemetry, self.out.events, self.core))
            self.k += 1
        return got

    def parse(self, frames_out: list[bytes]) -> list:
        msgs = []
        for f in frames_out:
            msgs += self.parser.parse_buffer(f) or []
        return msgs

    def pack(self, msg) -> bytes:
        frame = msg.pack(self.client)
        self.client.seq = (self.client.seq + 1) & 0xFF
        return frame

    def send(self, msg) -> list:
        return self.send_bytes(self.pack(msg))

    def send_bytes(self, data: bytes) -> list:
        return self.parse(self.link.receive(self.now, data, self.core))

    def command(self, command: int, *params: float, confirmation: int = 0) -> list:
        p = list(params) + [0.0] * (7 - len(params))
        return self.send(mavlink.MAVLink_command_long_message(1, 1, command, confirmation, *p))

    def converge(self) -> "Bench":
        self.tick(400)  # 1 s: 100 poses
        assert self.out.telemetry.estimate.converged
        return self


def mavutil_mode(heartbeat) -> str:
    from pymavlink import mavutil
    return mavutil.mode_string_v10(heartbeat)


def _acks(msgs) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in msgs if m.get_type() == "COMMAND_ACK"]


def _texts(msgs) -> list[str]:
    return [m.text for m in msgs if m.get_type() == "STATUSTEXT"]


# --- the parameter registry -----------------------------------------------------------------


def _numeric_leaves(obj, path=()):
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            yield from _numeric_leaves(v, path + (f.name,))
        elif isinstance(v, (int, float)) or (isinstance(v, tuple) and v and all(isinstance(x, (int, float)) for x in v)):
            yield path + (f.name,), v


def test_every_numeric_setting_has_a_parameter() -> None:
    settings_ = FlightCore(VehicleParams()).settings
    registry = build_registry(settings_)
    covered = {(s.path, s.axis) for s in registry.specs}
    leaves = list(_numeric_leaves(settings_))
    assert len(leaves) > 100
    for path, value in leaves:
        axes = range(len(value)) if isinstance(value, tuple) else [None]
        for axis in axes:
            assert (path, axis) in covered, f"{'.'.join(path)} has no parameter"
    assert ("flight", "controller") in {s.path for s in registry.specs}  # the one string: an enum
    assert "MIS_TAKEOFF_ALT" in registry


def test_a_new_field_without_a_name_is_refused() -> None:
    @dataclasses.dataclass(frozen=True)
    class Extra:
        new_gain: float = 1.0

    @dataclasses.dataclass(frozen=True)
    class Bigger:
        gains: object
        flight: object
        vehicle: object
        extra: Extra = Extra()

    s = FlightCore(VehicleParams()).settings
    with pytest.raises(ValueError, match="extra.new_gain"):
        build_registry(Bigger(s.gains, s.flight, s.vehicle))


def test_names_are_stable_short_unique_and_the_shipped_values_are_in_range() -> None:
    shipped = shipped_settings()
    registry = build_registry(shipped)
    names = [s.name for s in registry.specs]
    assert len(set(names)) == len(names) and all(len(n) <= 16 and re.fullmatch(r"[A-Z0-9_]+", n) for n in names)
    assert names == sorted(names)
    for spec in registry.specs:
        value = registry.get(shipped, GroundParams(), spec.name)
        assert spec.minimum <= value <= spec.maximum, (spec.name, value)
        assert spec.type in (REAL32, INT32)
    for name in ("MQ_ASMC_KP1_X", "MQ_ASMC_KP1_Z", "FS_MOCAP_TO", "FS_OFFB_TO", "MQ_MOT_KF", "MQ_M_BODY", "MQ_CTRL"):
        assert name in registry
    assert registry.spec("MQ_CTRL").type == INT32 and registry.spec("MQ_FOLD_EN").type == INT32
    assert registry.spec("FS_MOCAP_JUMPS").type == INT32


def test_set_is_pure_range_checked_and_converts_degrees() -> None:
    s = FlightCore(VehicleParams()).settings
    registry, ground = build_registry(s), GroundParams()
    s2, g2 = registry.set(s, ground, "MQ_ASMC_KP1_Y", 4.5)
    assert s2.gains.asmc.k_p1 == (s.gains.asmc.k_p1[0], 4.5, s.gains.asmc.k_p1[2]) and s.gains.asmc.k_p1[1] != 4.5
    s3, _ = registry.set(s, ground, "MQ_ASMC_TILT", 30.0)
    assert s3.gains.asmc.tilt_max_rad == pytest.approx(math.radians(30.0))
    assert registry.get(s3, ground, "MQ_ASMC_TILT") == pytest.approx(30.0)
    s4, _ = registry.set(s, ground, "MQ_CTRL", 2)
    assert s4.flight.controller == "pid"
    _, g5 = registry.set(s, ground, "MIS_TAKEOFF_ALT", 1.5)
    assert g5.takeoff_altitude_m == 1.5 and ground.takeoff_altitude_m == 1.0
    for name, value, words in (("MQ_ASMC_TILT", 100.0, "outside"), ("MQ_CTRL", 1.5, "integer"),
                               ("MQ_ASMC_KP1_X", math.nan, "finite"), ("NO_SUCH", 1.0, "unknown")):
        with pytest.raises(ParamError, match=words):
            registry.set(s, ground, name, value)


def test_every_parameter_reads_back_what_is_set_through_float32() -> None:
    s = shipped_settings()
    registry, ground = build_registry(s), GroundParams()
    for spec in registry.specs:
        value = registry.get(s, ground, spec.name)
        wire = int_to_param_float(value) if spec.type == INT32 else struct.unpack("<f", struct.pack("<f", value))[0]
        back = param_float_to_int(wire) if spec.type == INT32 else wire
        s2, g2 = registry.set(s, ground, spec.name, back)
        again = registry.get(s2, g2, spec.name)
        assert struct.pack("<f", again) == struct.pack("<f", back) if spec.type == REAL32 else again == value


def test_int32_travels_bit_cast_in_the_float() -> None:
    assert int_to_param_float(2) != 2.0  # plain float(2) would be read as 1073741824 by MAVSDK
    assert struct.pack("<f", int_to_param_float(2)) == struct.pack("<i", 2)
    for v in (0, 1, -1, 5, 2**31 - 1):
        assert param_float_to_int(int_to_param_float(v)) == v


def test_overlay_round_trip_and_errors_name_file_line_and_key() -> None:
    s = FlightCore(VehicleParams()).settings
    registry = build_registry(s)
    text = overlay_text({"MQ_ASMC_KP1_X": 3.5, "MQ_CTRL": 2, "MIS_TAKEOFF_ALT": 1.2}, registry)
    s2, g2, applied = overlay_from_text(text, "params.toml", registry, s, GroundParams())
    assert s2.gains.asmc.k_p1[0] == 3.5 and s2.flight.controller == "pid" and g2.takeoff_altitude_m == 1.2
    assert set(applied) == {"MQ_ASMC_KP1_X", "MQ_CTRL", "MIS_TAKEOFF_ALT"}
    with pytest.raises(ConfigError) as info:
        overlay_from_text("# x\nMQ_ASMC_KP1_X = 3.0\nMQ_ASMC_KP1 = 2\n", "p.toml", registry, s, GroundParams())
    assert (info.value.file, info.value.line, info.value.key) == ("p.toml", 3, "MQ_ASMC_KP1")
    assert "unknown parameter" in info.value.message
    with pytest.raises(ConfigError) as info:
        overlay_from_text("MQ_ASMC_TILT = 120\n", "p.toml", registry, s, GroundParams())
    assert info.value.line == 1 and "outside" in info.value.message
    with pytest.raises(ConfigError) as info:
        overlay_from_text("MQ_ASMC_TILT = [1\n", "p.toml", registry, s, GroundParams())
    assert "invalid TOML" in str(info.value)


def test_mavlink_md_lists_every_parameter() -> None:
    """deploy/MAVLINK.md carries the table `python -m companion.params` prints (regenerate it with that)."""
    doc = (ROOT / "deploy" / "MAVLINK.md").read_text()
    table = markdown_table(build_registry(shipped_settings()), shipped_settings())
    begin, end = "<!-- parameters: begin (python -m companion.params) -->\n", "<!-- parameters: end -->"
    assert begin in doc and end in doc
    assert doc.split(begin, 1)[1].split(end, 1)[0] == table


# --- identity, modes, telemetry -------------------------------------------------------------


def test_heartbeat_identity_and_modes_follow_the_core() -> None:
    b = Bench()
    msgs = b.tick(2)
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert len(hb) == 1
    h = hb[0]
    assert (h.get_srcSystem(), h.get_srcComponent()) == (1, COMPONENT_ID) and COMPONENT_ID == 1
    assert (h.type, h.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and h.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert px4_mode_of(h.custom_mode) == (4, 3)  # AUTO.LOITER: Hold on the ground, as a PX4 without a stick
    assert h.base_mode == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # disarmed: neither guided nor auto
    assert mavutil_mode(h) == "LOITER"  # pymavlink's name (AUTO.READY would be UNKNOWN)
    assert h.system_status == mavlink.MAV_STATE_STANDBY
    beats = [m for m in b.tick(800) if m.get_type() == "HEARTBEAT"]
    assert len(beats) == 2  # 1 Hz over 2 s
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(mavlink.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
    beats = [m for m in b.tick(401) if m.get_type() == "HEARTBEAT"]
    assert beats[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert px4_mode_of(beats[-1].custom_mode) == (4, 2)  # AUTO.TAKEOFF
    flags = beats[-1].base_mode
    assert flags & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED and flags & mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    assert not flags & mavlink.MAV_MODE_FLAG_AUTO_ENABLED  # AUTO only while flying a mission
    assert mavutil_mode(beats[-1]) == "TAKEOFF"
    assert px4_custom_mode(*MODE_TO_PX4["offboard"]) == 6 << 16 and set(MODE_TO_PX4) == {
        "disarmed", "idle", "takeoff", "mission", "hold", "land", "offboard", "descend"}


def test_telemetry_is_converted_to_ned_frd() -> None:
    b = Bench().converge()
    msgs = b.tick(800)  # 2 s: every stream at least once (HOME_POSITION is 0.5 Hz)
    last = {m.get_type(): m for m in msgs}
    est = b.out.telemetry.estimate
    lp = last["LOCAL_POSITION_NED"]
    assert (lp.x, lp.y, lp.z) == pytest.approx(frames.enu_to_ned(est.position_w_m), abs=1e-6)
    assert (lp.x, lp.y, lp.z) == pytest.approx((POSITION[1], POSITION[0], -POSITION[2]), abs=0.01)
    att = last["ATTITUDE"]
    assert math.degrees(att.yaw) == pytest.approx(60.0, abs=0.5)  # 30° left of east = 60° from north
    assert abs(att.roll) < 0.01 and abs(att.pitch) < 0.01
    q = last["ATTITUDE_QUATERNION"]
    assert (q.q1, q.q2, q.q3, q.q4) == pytest.approx(frames.enu_flu_to_ned_frd(est.attitude_wxyz), abs=1e-6)
    odo = last["ODOMETRY"]
    assert (odo.frame_id, odo.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD)
    assert (odo.x, odo.y, odo.z) == pytest.approx((lp.x, lp.y, lp.z), abs=1e-6)
    bat = last["BATTERY_STATUS"]
    assert bat.voltages[0] == 12400 and bat.voltages[1] == 65535 and bat.battery_remaining == 90
    sys_ = last["SYS_STATUS"]
    assert sys_.voltage_battery == 12400 and sys_.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_AHRS
    assert last["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    home = last["HOME_POSITION"]
    assert (home.x, home.y, home.z) == pytest.approx((lp.x, lp.y, lp.z), abs=0.01)
    fold = [m for m in msgs if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == FOLD_NAME]
    assert fold and fold[-1].value == pytest.approx(0.0)
    assert last["ACTUATOR_OUTPUT_STATUS"].active == 0b111111
    counts = {}
    for m in msgs:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert counts["ATTITUDE"] == pytest.approx(40, abs=1) and counts["ODOMETRY"] == pytest.approx(20, abs=1)
    assert "GLOBAL_POSITION_INT" not in counts  # no geodetic origin configured


def test_a_geodetic_origin_adds_global_position() -> None:
    b = Bench(origin=GeoOrigin(47.0, 8.0, 400.0)).converge()
    msgs = b.tick(400)
    g = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    # 0.5 m east, 0.25 m south of the origin
    assert g.lat == pytest.approx(47.0e7 - 0.25 / 111_200 * 1e7, abs=5) and g.lon > 8.0e7
    assert g.alt == pytest.approx(400_050, abs=10) and g.relative_alt == pytest.approx(0, abs=10)


def test_no_attitude_or_position_is_streamed_before_the_first_pose() -> None:
    # What was seen (CI, test_mavlink_sitl): MAVSDK's first LOCAL_POSITION_NED came before the motion
    # capture's first pose reached the core and said (0, 0, 0), the estimator's placeholder, while the
    # vehicle stood with its centre 3.6 cm up. PX4 streams it only while its local position is valid.
    b = Bench(origin=GeoOrigin(47.0, 8.0, 400.0))
    b.mocap_on = False
    names = {m.get_type() for m in b.tick(800)}  # 2 s without a pose: every stream due at least once
    assert {"HEARTBEAT", "SYS_STATUS", "BATTERY_STATUS", "EXTENDED_SYS_STATE"} <= names
    estimate_streams = {"ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY", "GLOBAL_POSITION_INT"}
    assert not names & estimate_streams
    asked = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert _acks(asked) == [(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)]
    assert [m.get_type() for m in asked] == ["COMMAND_ACK"]
    b.mocap_on = True
    msgs = b.tick(200)
    assert estimate_streams <= {m.get_type() for m in msgs}
    first = next(m for m in msgs if m.get_type() == "LOCAL_POSITION_NED")  # from the first pose on: where it is
    assert (first.x, first.y, first.z) == pytest.approx((POSITION[1], POSITION[0], -POSITION[2]), abs=1e-3)
    asked = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert [m.get_type() for m in asked] == ["COMMAND_ACK", "LOCAL_POSITION_NED"]


def test_request_message_and_message_intervals() -> None:
    b = Bench().converge()
    msgs = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert _acks(msgs) == [(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_ACCEPTED)]
    av = [m for m in msgs if m.get_type() == "AUTOPILOT_VERSION"][0]
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    home = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert [m.get_type() for m in home] == ["COMMAND_ACK", "HOME_POSITION"]
    sync = b.send(mavlink.MAVLink_timesync_message(0, 123456789))
    assert [(m.tc1, m.ts1) for m in sync] == [(int(b.now * 1e9), 123456789)]
    unknown = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999)
    assert _acks(unknown) == [(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_DENIED)]

    def rate(name: str) -> int:
        return sum(1 for m in b.tick(400) if m.get_type() == name)

    assert rate("ATTITUDE") == pytest.approx(20, abs=1)
    ack = b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20_000)
    assert _acks(ack) == [(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED)]
    assert rate("ATTITUDE") == pytest.approx(50, abs=1)
    got = b.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE)
    assert [m.interval_us for m in got if m.get_type() == "MESSAGE_INTERVAL"] == [20_000]
    b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
    assert rate("ATTITUDE") == 0
    b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0)
    assert rate("ATTITUDE") == pytest.approx(20, abs=1)
    b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1)  # 1 MHz: clamped
    assert rate("ATTITUDE") == pytest.approx(100, abs=2)
    assert _acks(b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)) == [
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_DENIED)]


def test_long_statustext_is_chunked_per_the_rules() -> None:
    b = Bench()
    text = "arming refused: " + "mocap stale; " * 9  # 133 bytes
    b.link.statustext("warning", text)
    b.link.statustext("info", "x" * 100)  # an exact multiple of 50: a terminating empty chunk
    b.link.statustext("notice", "short")
    msgs = [m for m in b.tick(1) if m.get_type() == "STATUSTEXT"]
    first = [m for m in msgs if m.id == msgs[0].id]
    assert [m.chunk_seq for m in first] == [0, 1, 2] and msgs[0].id != 0
    assert "".join(m.text for m in first) == text and all(m.severity == mavlink.MAV_SEVERITY_WARNING for m in first)
    second = [m for m in msgs if m.id == first[0].id + 1]
    assert [len(m.text) for m in second] == [50, 50, 0]
    assert [(m.id, m.text) for m in msgs if m.id == 0] == [(0, "short")]


# --- commands -------------------------------------------------------------------------------


def test_arming_refused_before_the_estimate_converges_with_the_reason_in_statustext() -> None:
    b = Bench()
    b.tick(2)
    acks = _acks(b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    assert acks == [(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_DENIED)]
    assert b.core.mode == "disarmed"
    texts = _texts(b.tick(1))
    assert any(t.startswith("arming refused") for t in texts), texts


def test_commands_are_acknowledged_with_the_true_result() -> None:
    b = Bench().converge()
    C = mavlink
    assert _acks(b.command(C.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)) == [(C.MAV_CMD_NAV_TAKEOFF, C.MAV_RESULT_DENIED)]
    assert _acks(b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == [(C.MAV_CMD_COMPONENT_ARM_DISARM, C.MAV_RESULT_ACCEPTED)]
    assert b.core.mode == "idle"
    # a retransmission (confirmation > 0) gets the first answer, not a second "already armed"
    assert _acks(b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1, confirmation=1))[0][1] == C.MAV_RESULT_ACCEPTED
    assert _acks(b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1))[0][1] == C.MAV_RESULT_DENIED  # a new one: already armed
    b.tick(1)
    assert _acks(b.command(C.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7))[0][1] == C.MAV_RESULT_ACCEPTED
    b.tick(1)
    assert b.core.mode == "takeoff"
    sp = b.out.telemetry
    assert b.out.telemetry.mode == "takeoff"
    b.tick(200)
    assert b.out.telemetry.setpoint_w_m[2] > POSITION[2]  # climbing toward home z + MIS_TAKEOFF_ALT
    hold = _acks(b.command(C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3))
    assert hold == [(C.MAV_CMD_DO_SET_MODE, C.MAV_RESULT_ACCEPTED)] and b.core.mode == "hold"
    assert _acks(b.command(C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 0))[0][1] == C.MAV_RESULT_DENIED
    assert _acks(b.command(C.MAV_CMD_DO_SET_MODE, 0, 0, 0))[0][1] == C.MAV_RESULT_DENIED  # no custom mode flag
    msgs = b.command(C.MAV_CMD_MISSION_START)
    assert _acks(msgs) == [(C.MAV_CMD_MISSION_START, C.MAV_RESULT_DENIED)]  # no mission loaded, and it says so
    assert any("no mission (upload one" in t for t in _texts(msgs))
    assert _acks(b.command(MAV_CMD_FOLD, 35.0, math.nan))[0][1] == C.MAV_RESULT_ACCEPTED
    b.tick(400)
    assert math.degrees(b.out.telemetry.fold_command_rad) == pytest.approx(35.0, abs=0.1)
    assert _acks(b.command(C.MAV_CMD_DO_SET_ACTUATOR, -1.0, *[math.nan] * 5, 0))[0][1] == C.MAV_RESULT_ACCEPTED
    assert _acks(b.command(C.MAV_CMD_DO_SET_ACTUATOR, 2.0))[0][1] == C.MAV_RESULT_DENIED
    assert _acks(b.command(C.MAV_CMD_DO_GRIPPER, 1, C.GRIPPER_ACTION_GRAB))[0][1] == C.MAV_RESULT_ACCEPTED
    b.tick(400)
    assert b.out.telemetry.fold_command_rad == pytest.approx(b.core.params.frame.fold_max_rad)
    assert _acks(b.command(C.MAV_CMD_DO_GRIPPER, 1, 7))[0][1] == C.MAV_RESULT_DENIED
    assert _acks(b.command(C.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1))[0][1] == C.MAV_RESULT_DENIED  # armed
    assert not b.gcs.reboot_requested
    assert _acks(b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 0))[0][1] == C.MAV_RESULT_DENIED  # in flight
    assert _acks(b.command(C.MAV_CMD_NAV_LAND))[0][1] == C.MAV_RESULT_ACCEPTED and b.core.mode == "land"
    assert _acks(b.command(C.MAV_CMD_NAV_RETURN_TO_LAUNCH))[0][1] == C.MAV_RESULT_UNSUPPORTED
    assert _acks(b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196))[0][1] == C.MAV_RESULT_ACCEPTED  # kill
    assert b.core.mode == "disarmed"
    assert _acks(b.command(C.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1))[0][1] == C.MAV_RESULT_ACCEPTED
    assert b.gcs.reboot_requested
    # addressed to another system: no answer at all
    assert b.send(mavlink.MAVLink_command_long_message(2, 1, C.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)) == []
    assert b.link.stats.not_for_us == 1
    del sp


def test_mission_start_and_pause_fly_the_daemons_mission() -> None:
    from companion.mission import load_and_validate

    text = (ROOT / "deploy" / "missions" / "hover-morph.yaml").read_text()
    b = Bench()
    mission = load_and_validate(text, "hover-morph.yaml", b.core.envelope)
    b.gcs.mission = mission
    b.converge()
    C = mavlink
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert _acks(b.command(C.MAV_CMD_MISSION_START, 0, 0))[0][1] == C.MAV_RESULT_ACCEPTED
    b.tick(2)
    assert b.core.mode == "mission"
    b.tick(800)
    assert _acks(b.command(C.MAV_CMD_DO_PAUSE_CONTINUE, 0))[0][1] == C.MAV_RESULT_ACCEPTED and b.core.mode == "hold"
    b.tick(4)
    assert _acks(b.command(C.MAV_CMD_DO_PAUSE_CONTINUE, 1))[0][1] == C.MAV_RESULT_ACCEPTED and b.core.mode == "mission"


def test_offboard_setpoints_are_converted_and_followed() -> None:
    b = Bench().converge()
    C = mavlink
    assert _acks(b.command(C.MAV_CMD_DO_SET_MODE, 1, 6, 0))[0][1] == C.MAV_RESULT_DENIED  # disarmed
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert _acks(b.command(C.MAV_CMD_DO_SET_MODE, 1, 6, 0))[0][1] == C.MAV_RESULT_DENIED  # no setpoint yet
    mask = C.POSITION_TARGET_TYPEMASK_VX_IGNORE | C.POSITION_TARGET_TYPEMASK_VY_IGNORE | \
        C.POSITION_TARGET_TYPEMASK_VZ_IGNORE | C.POSITION_TARGET_TYPEMASK_AX_IGNORE | \
        C.POSITION_TARGET_TYPEMASK_AY_IGNORE | C.POSITION_TARGET_TYPEMASK_AZ_IGNORE | \
        C.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

    def setpoint(north: float, east: float, down: float, yaw: float) -> None:
        b.send(C.MAVLink_set_position_target_local_ned_message(0, 1, 1, C.MAV_FRAME_LOCAL_NED, mask, north, east, down,
                                                                0, 0, 0, 0, 0, 0, yaw, 0))

    setpoint(-0.25, 0.5, -0.8, math.radians(60.0))  # above where it stands, facing as it does
    assert _acks(b.command(C.MAV_CMD_DO_SET_MODE, 1, 6, 0))[0][1] == C.MAV_RESULT_ACCEPTED
    b.tick(2)
    assert b.core.mode == "offboard"
    assert b.out.telemetry.target_w_m == pytest.approx((0.5, -0.25, 0.8), abs=1e-6)  # before the reference generator
    b.send(C.MAVLink_set_position_target_local_ned_message(0, 1, 1, C.MAV_FRAME_BODY_NED, mask, 0, 0, -1, 0, 0, 0,
                                                            0, 0, 0, 0, 0))
    assert b.link.stats.rejected_values == 1  # only MAV_FRAME_LOCAL_NED
    b.tick(2)
    assert b.out.telemetry.target_w_m == pytest.approx((0.5, -0.25, 0.8), abs=1e-6)


def test_a_velocity_setpoint_without_a_position_flies_at_the_velocity() -> None:
    """MAVSDK's set_velocity_ned sends the position bits ignored: a velocity setpoint, not a rejected frame."""
    b = Bench().converge()
    C = mavlink
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    mask = (C.POSITION_TARGET_TYPEMASK_X_IGNORE | C.POSITION_TARGET_TYPEMASK_Y_IGNORE | C.POSITION_TARGET_TYPEMASK_Z_IGNORE
            | C.POSITION_TARGET_TYPEMASK_AX_IGNORE | C.POSITION_TARGET_TYPEMASK_AY_IGNORE
            | C.POSITION_TARGET_TYPEMASK_AZ_IGNORE | C.POSITION_TARGET_TYPEMASK_YAW_IGNORE
            | C.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    b.send(C.MAVLink_set_position_target_local_ned_message(0, 1, 1, C.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0,
                                                            0.2, 0.0, -0.1, 0, 0, 0, 0, 0))
    assert b.link.stats.rejected_values == 0
    assert _acks(b.command(C.MAV_CMD_DO_SET_MODE, 1, 6, 0))[0][1] == C.MAV_RESULT_ACCEPTED
    targets = []
    for _ in range(40):
        b.send(C.MAVLink_set_position_target_local_ned_message(0, 1, 1, C.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0,
                                                                0.2, 0.0, -0.1, 0, 0, 0, 0, 0))
        b.tick(1)
        targets.append(b.out.telemetry.target_w_m)
    assert b.core.mode == "offboard"
    moved = [a - s for a, s in zip(targets[-1], targets[10])]
    assert moved[1] > 0.0 and moved[2] > 0.0 and abs(moved[0]) < 1e-9  # north → world y, up → world z
    # a position ignored on some axes only is not a setpoint we can fly: rejected and counted
    b.send(C.MAVLink_set_position_target_local_ned_message(0, 1, 1, C.MAV_FRAME_LOCAL_NED,
                                                            C.POSITION_TARGET_TYPEMASK_X_IGNORE, 0, 0, 0,
                                                            0, 0, 0, 0, 0, 0, 0, 0))
    assert b.link.stats.rejected_values == 1


# --- parameters over the link ---------------------------------------------------------------


def test_parameter_list_read_and_set() -> None:
    b = Bench().converge()
    registry = b.gcs.registry
    b.send(mavlink.MAVLink_param_request_list_message(1, 1))
    values = [m for m in b.tick(200) if m.get_type() == "PARAM_VALUE"]
    assert sorted(m.param_index for m in values) == list(range(len(registry)))
    assert {m.param_count for m in values} == {len(registry)}
    by_name = {m.param_id: m for m in values}
    assert by_name["MQ_CTRL"].param_type == mavlink.MAV_PARAM_TYPE_INT32 and param_float_to_int(by_name["MQ_CTRL"].param_value) == 0
    assert by_name["MQ_ASMC_KP1_X"].param_value == pytest.approx(b.core.settings.gains.asmc.k_p1[0])
    read = b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", registry.index("FS_OFFB_TO")))
    assert [(m.param_id, m.param_index) for m in read] == [("FS_OFFB_TO", registry.index("FS_OFFB_TO"))]
    assert b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NOPE", -1)) == []
    echo = b.send(mavlink.MAVLink_param_set_message(1, 1, b"MQ_ASMC_KP1_X", 4.25, mavlink.MAV_PARAM_TYPE_REAL32))
    assert [(m.param_id, m.param_value, m.param_index) for m in echo] == [("MQ_ASMC_KP1_X", 4.25, registry.index("MQ_ASMC_KP1_X"))]
    assert b.core.settings.gains.asmc.k_p1[0] == 4.25 and b.core.gains.asmc.k_p1[0] == 4.25  # on the ground: at once
    assert b.gcs.overlay == {"MQ_ASMC_KP1_X": 4.25} and b.gcs.overlay_dirty
    echo = b.send(mavlink.MAVLink_param_set_message(1, 1, b"MQ_CTRL", int_to_param_float(2), mavlink.MAV_PARAM_TYPE_INT32))
    assert param_float_to_int(echo[0].param_value) == 2 and b.core.settings.flight.controller == "pid"
    refused = b.send(mavlink.MAVLink_param_set_message(1, 1, b"MQ_ASMC_TILT", 120.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert [m.get_type() for m in refused][-1] == "PARAM_VALUE" and set(m.get_type() for m in refused[:-1]) == {"STATUSTEXT"}
    assert refused[-1].param_value == pytest.approx(35.0) and "outside" in "".join(_texts(refused))
    # the vehicle model changes only while disarmed: refused, with the core's reason
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    refused = b.send(mavlink.MAVLink_param_set_message(1, 1, b"MQ_M_BODY", 0.6, mavlink.MAV_PARAM_TYPE_REAL32))
    assert "only while disarmed" in "".join(_texts(refused)) and refused[-1].param_value == pytest.approx(0.505)
    assert b.core.settings.vehicle.mass.body_kg == 0.505
    alt = b.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 1.5, mavlink.MAV_PARAM_TYPE_REAL32))
    assert alt[0].param_value == 1.5 and b.gcs.ground.takeoff_altitude_m == 1.5
    assert _acks(b.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7))[0][1] == mavlink.MAV_RESULT_ACCEPTED
    assert "taking off to 1.55 m" in _texts(b.tick(1))  # home z 0.05 + MIS_TAKEOFF_ALT 1.5


# --- signing --------------------------------------------------------------------------------


def test_signing_key_file_formats(tmp_path) -> None:
    (tmp_path / "hex").write_text(KEY.hex() + "\n")
    (tmp_path / "raw").write_bytes(KEY)
    (tmp_path / "bad").write_text("swordfish\n")
    assert load_signing_key(str(tmp_path / "hex")) == KEY == load_signing_key(str(tmp_path / "raw"))
    with pytest.raises(ValueError, match="64 hex digits"):
        load_signing_key(str(tmp_path / "bad"))
    with pytest.raises(OSError):
        load_signing_key(str(tmp_path / "missing"))


def test_signed_link_rejects_unsigned_bad_and_replayed_commands() -> None:
    b = Bench(key=KEY, client_key=KEY).converge()
    C = mavlink
    unsigned = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    arm = C.MAVLink_command_long_message(1, 1, C.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert b.send_bytes(arm.pack(unsigned)) == [] and b.core.mode == "disarmed"
    assert b.link.stats.unsigned_rejected == 1
    wrong = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    wrong.signing.secret_key, wrong.signing.sign_outgoing = bytes(32), True
    wrong.signing.timestamp = b.client.signing.timestamp + 10**9  # far future: must not lock the real key out
    assert b.send_bytes(arm.pack(wrong)) == [] and b.core.mode == "disarmed"
    assert b.link.stats.bad_signature == 1
    param = C.MAVLink_param_set_message(1, 1, b"MQ_ASMC_KP1_X", 9.0, C.MAV_PARAM_TYPE_REAL32)
    assert b.send_bytes(param.pack(unsigned)) == [] and b.core.settings.gains.asmc.k_p1[0] != 9.0
    setpoint = C.MAVLink_set_position_target_local_ned_message(0, 1, 1, C.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                               0, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0)
    assert b.send_bytes(setpoint.pack(unsigned)) == [] and b.link.stats.setpoints == 0
    assert b.link.stats.unsigned_rejected == 3 and b.link.last_ground_s == -math.inf  # none of it counts as a ground station
    signed = b.pack(arm)
    assert _acks(b.send_bytes(signed)) == [(C.MAV_CMD_COMPONENT_ARM_DISARM, C.MAV_RESULT_ACCEPTED)]
    assert b.core.mode == "idle"
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert b.core.mode == "disarmed"
    assert b.send_bytes(signed) == [] and b.core.mode == "disarmed"  # the same signed frame again
    assert b.link.stats.replayed == 1
    # reading stays open to a tool without the key; what the vehicle sends is signed
    out = b.link.receive(b.now, C.MAVLink_param_request_read_message(1, 1, b"MQ_CTRL", -1).pack(unsigned), b.core)
    heard = b.parse(out)
    assert [m.param_id for m in heard] == ["MQ_CTRL"] and b.link.stats.unsigned_accepted == 1
    out += b.link.service(b.now + 1.0, b.out.telemetry, (), b.core)
    assert out and all(f[2] & C.MAVLINK_IFLAG_SIGNED for f in out)
    checker = mavlink.MAVLink(None)
    checker.signing.secret_key = KEY
    assert all(checker.decode(bytearray(f)) for f in out)  # pymavlink verifies our signatures
    assert b.parse(out)  # and a parser without the key still reads them


# --- fuzzing --------------------------------------------------------------------------------


def _valid_frames() -> list[bytes]:
    sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    C = mavlink
    msgs = [C.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
            C.MAVLink_command_long_message(1, 1, C.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
            C.MAVLink_command_long_message(1, 1, C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 1.0),
            C.MAVLink_command_long_message(1, 1, C.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 1000, 0, 0, 0, 0, 0),
            C.MAVLink_command_int_message(1, 1, 0, C.MAV_CMD_DO_SET_MODE, 0, 0, 1, 4, 3, 0, 0, 0, 0),
            C.MAVLink_param_set_message(1, 1, b"MQ_ASMC_KP1_X", 1.0, 9),
            C.MAVLink_param_request_list_message(1, 1),
            C.MAVLink_param_request_read_message(1, 1, b"", 3),
            C.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, 0, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0),
            C.MAVLink_statustext_message(4, b"hello", 0, 0)]
    return [m.pack(sender) for m in msgs]


VALID = _valid_frames()
SIGNED = []
_signer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
_signer.signing.secret_key, _signer.signing.sign_outgoing = KEY, True
_signer.signing.timestamp = int((1.8e9 - 1420070400) * 1e5)
for _f in VALID:
    SIGNED.append(mavlink.MAVLink(None).decode(bytearray(_f)).pack(_signer))


def _mutated(draw, frame: bytes) -> bytes:
    """``frame`` with 1-4 bytes changed or a run of bytes inserted inside it: never intact."""
    data = bytearray(frame)
    if draw(st.booleans()):
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= draw(st.integers(1, 255))
    else:
        cut = draw(st.integers(1, len(data) - 1))
        data[cut:cut] = draw(st.binary(min_size=1, max_size=20))
    assume(frame not in data)  # e.g. b"\xfd" inserted after the magic byte leaves the frame whole
    return bytes(data)


@st.composite
def _datagrams(draw):
    if draw(st.integers(0, 3)) == 0:
        return draw(st.binary(max_size=300))
    count = draw(st.integers(1, 3))
    return b"".join(_mutated(draw, draw(st.sampled_from(VALID + SIGNED))) for _ in range(count))


def _snapshot(b: Bench):
    return b.core.mode, b.out.telemetry.armed, b.core.settings, b.gcs.ground


@pytest.mark.slow
def test_fuzzed_frames_never_raise_nor_change_the_vehicle() -> None:
    """10 000 random, mutated and spliced datagrams into a signed link (the mutations that keep a
    valid CRC still break the signature) and the unsigned link beside it: nothing raises, and
    neither the mode, the armed state nor any setting changes."""
    signed = Bench(key=KEY).converge()
    plain = Bench()
    plain.tick(2)  # its estimate has not converged: nothing can arm it
    before = (_snapshot(signed), _snapshot(plain))

    @settings(max_examples=examples(10_000), deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(_datagrams())
    def run(data: bytes) -> None:
        signed.link.receive(signed.now, data, signed.core)
        plain.link.receive(plain.now, data, plain.core)

    run()
    signed.tick(1)
    plain.tick(1)
    assert _snapshot(signed)[:2] == before[0][:2] and _snapshot(signed)[2] == before[0][2]
    assert _snapshot(plain)[0] == before[1][0] and _snapshot(plain)[1] == before[1][1]
    s = signed.link.stats
    assert s.bad_frames > 1000 and s.unsigned_rejected + s.bad_signature + s.replayed > 100


def test_receive_never_raises_on_odd_inputs() -> None:
    b = Bench()
    b.tick(1)
    for data in (b"", b"\xfd", b"\xfd\xff\x01", b"\xfe\x00", bytes(600), b"\xfd" * 300, bytearray(b"\xfe\x09"),
                 memoryview(VALID[1])):
        b.link.receive(b.now, data, b.core)
    assert b.link.stats.bad_frames >= 5 and b.core.mode == "disarmed"
    assert isinstance(b.core.settings, Settings)


def test_link_urls_are_checked() -> None:
    from companion.daemon.mavlink_shell import parse_url

    assert parse_url("udpout:127.0.0.1:14550") == ("udpout", "127.0.0.1", 14550)
    assert parse_url("udpin:0.0.0.0:14540") == ("udpin", "0.0.0.0", 14540)
    for bad in ("udp:1.2.3.4:5", "udpout:127.0.0.1", "udpin:host:port", "udpout:127.0.0.1:0", "udpin::14550",
                "tcp:127.0.0.1:5760", "udpin:127.0.0.1:70000"):
        with pytest.raises(ValueError):
            parse_url(bad)


def test_refused_offboard_setpoints_say_why_once_per_cause() -> None:
    """Issue 16 item 6: refused setpoints were only counted (the operator saw "offboard setpoints
    stopped … hold"). Each cause is told in STATUSTEXT once, until a good setpoint arrives."""
    b = Bench().converge()
    C = mavlink
    position_only = C.POSITION_TARGET_TYPEMASK_VX_IGNORE | C.POSITION_TARGET_TYPEMASK_VY_IGNORE | \
        C.POSITION_TARGET_TYPEMASK_VZ_IGNORE | C.POSITION_TARGET_TYPEMASK_AX_IGNORE | \
        C.POSITION_TARGET_TYPEMASK_AY_IGNORE | C.POSITION_TARGET_TYPEMASK_AZ_IGNORE | \
        C.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

    def send(frame: int, mask: int, north: float) -> list:
        return b.send(C.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, north, 0.5, -0.8,
                                                                       0, 0, 0, 0, 0, 0, 0, 0)) + b.tick(1)

    got = []
    for _ in range(5):
        got += send(C.MAV_FRAME_BODY_NED, position_only, -0.25)
        got += send(C.MAV_FRAME_LOCAL_NED, position_only | C.POSITION_TARGET_TYPEMASK_X_IGNORE, -0.25)
        got += send(C.MAV_FRAME_LOCAL_NED, position_only, math.nan)
    told = "".join(_texts(got))  # long texts come in 50-character chunks
    assert b.link.stats.rejected_values == 15
    assert told.count("offboard setpoint ignored: frame 8; only MAV_FRAME_LOCAL_NED (1) is supported") == 1, told
    assert told.count("offboard setpoint ignored: type_mask") == 1, told
    assert told.count("offboard setpoint ignored: a position or velocity is not finite") == 1, told
    send(C.MAV_FRAME_LOCAL_NED, position_only, -0.25)  # a good one: the next refusal is told again
    assert "".join(_texts(send(C.MAV_FRAME_BODY_NED, position_only, -0.25))).count("frame 8") == 1


def test_set_mode_with_nan_is_denied_with_the_reason() -> None:
    """Issue 16 item 6: DO_SET_MODE with NaN was denied without a reason."""
    b = Bench().converge()
    C = mavlink
    got = b.command(C.MAV_CMD_DO_SET_MODE, math.nan, 4, 3) + b.tick(1)
    assert _acks(got) == [(C.MAV_CMD_DO_SET_MODE, C.MAV_RESULT_DENIED)]
    told = "".join(_texts(got))
    assert "set mode: param1-3 (base mode, main mode, sub mode) must be whole numbers, got nan, 4, 3" in told, told
    assert b.core.mode == "disarmed"
