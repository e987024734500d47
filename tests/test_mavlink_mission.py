"""Issue 14 in lockstep against a real FlightCore: the geodetic origin, SYS_STATUS health, version and
ASCII text, and the MAVLink mission protocol (upload, download, clear, set-current, fence and rally).

The ground station is pymavlink's generated dialect packing its messages (tests/test_mavlink_gcs.py's
``Bench``); the vehicle stands still on the floor, so flying plans is left to the SITL tests
(tests/test_mavlink_tools_sitl.py).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as C

from companion.links.geodesy import GeoOrigin, GeodesyError, from_deg_e7, geodetic_from_ned, ned_from_geodetic, \
    to_deg_e7
from companion.links.mavlink_codec import FLIGHT_SW_VERSION, PROJECT_VERSION, ascii_text
from companion.mission import load_mission
from tests.test_mavlink_gcs import POSITION, Bench, _acks


def _texts(msgs) -> list[str]:
    """STATUSTEXT, chunks joined (a chunked text shares its id; MAVLink's STATUSTEXT rules)."""
    out, parts = [], {}
    for m in msgs:
        if m.get_type() != "STATUSTEXT":
            continue
        if m.id == 0:
            out.append(m.text)
        else:
            parts.setdefault(m.id, []).append(m.text)
            if len(m.text) < 50:
                out.append("".join(parts.pop(m.id)))
    return out

ROOT = Path(__file__).resolve().parents[1]
ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
M_PER_DEG_LAT = 111_194.9  # at 47.4°: WGS84 meridian radius 6 370 977 m (an independent figure)


def latlon_of(north_m: float, east_m: float) -> tuple[int, int]:
    """degE7 of a point north/east of ORIGIN, by the textbook WGS84 radii (written here independently)."""
    a, e2 = 6378137.0, 6.69437999014e-3
    s = math.sin(math.radians(ORIGIN.latitude_deg))
    m = a * (1 - e2) / (1 - e2 * s * s) ** 1.5
    n = a / math.sqrt(1 - e2 * s * s)
    lat = ORIGIN.latitude_deg + math.degrees(north_m / m)
    lon = ORIGIN.longitude_deg + math.degrees(east_m / (n * math.cos(math.radians(ORIGIN.latitude_deg))))
    return round(lat * 1e7), round(lon * 1e7)


def test_geodesy_is_an_exact_inverse_and_quantises_to_millimetres() -> None:
    assert 6_370_000 < M_PER_DEG_LAT * 180 / math.pi < 6_372_000
    for ned in ((0.0, 0.0, 0.0), (2.5, -1.25, -1.0), (-40.0, 30.0, 5.0)):
        lat, lon, alt = geodetic_from_ned(ORIGIN, *ned)
        assert ned_from_geodetic(ORIGIN, lat, lon, alt) == pytest.approx(ned, abs=1e-9)
        back = ned_from_geodetic(ORIGIN, from_deg_e7(to_deg_e7(lat)), from_deg_e7(to_deg_e7(lon)), alt)
        assert abs(back[0] - ned[0]) <= 0.0056 and abs(back[1] - ned[1]) <= 0.0056
        assert (to_deg_e7(lat), to_deg_e7(lon)) == latlon_of(ned[0], ned[1])
    with pytest.raises(GeodesyError, match="latitude"):
        GeoOrigin(91.0, 0.0, 0.0)
    with pytest.raises(GeodesyError, match="not finite"):
        ned_from_geodetic(ORIGIN, math.nan, 8.5, 400.0)


def _sys_status(b: Bench):
    return [m for m in b.tick(400) if m.get_type() == "SYS_STATUS"][-1]


def _ok(s, bit: int) -> bool:
    return bool(s.onboard_control_sensors_present & bit and s.onboard_control_sensors_enabled & bit
                and s.onboard_control_sensors_health & bit)


def test_sys_status_health_is_the_arming_checks_and_falls_when_the_mocap_stops() -> None:
    b = Bench(origin=ORIGIN)
    first = [m for m in b.tick(8) if m.get_type() == "SYS_STATUS"][0]
    assert not _ok(first, C.MAV_SYS_STATUS_PREARM_CHECK) and not _ok(first, C.MAV_SYS_STATUS_SENSOR_GPS)
    b.converge()
    s = _sys_status(b)
    assert b.core.arming_report(b.now) == ()
    for bit in (C.MAV_SYS_STATUS_SENSOR_3D_GYRO, C.MAV_SYS_STATUS_SENSOR_3D_ACCEL, C.MAV_SYS_STATUS_SENSOR_3D_MAG,
                C.MAV_SYS_STATUS_SENSOR_GPS, C.MAV_SYS_STATUS_SENSOR_VISION_POSITION, C.MAV_SYS_STATUS_AHRS,
                C.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, C.MAV_SYS_STATUS_GEOFENCE, C.MAV_SYS_STATUS_SENSOR_BATTERY,
                C.MAV_SYS_STATUS_PREARM_CHECK):
        assert _ok(s, bit), hex(bit)
    b.mocap_on = False
    s = _sys_status(b)
    assert b.core.arming_report(b.now)  # the core refuses to arm now …
    assert not _ok(s, C.MAV_SYS_STATUS_PREARM_CHECK)  # … and the prearm bit says so
    for bit in (C.MAV_SYS_STATUS_SENSOR_VISION_POSITION, C.MAV_SYS_STATUS_SENSOR_GPS, C.MAV_SYS_STATUS_SENSOR_3D_MAG):
        assert not _ok(s, bit), hex(bit)
    assert _ok(s, C.MAV_SYS_STATUS_SENSOR_3D_GYRO) and _ok(s, C.MAV_SYS_STATUS_SENSOR_BATTERY)
    # without an origin there is no global position source at all
    s = _sys_status(Bench().converge())
    assert not s.onboard_control_sensors_present & C.MAV_SYS_STATUS_SENSOR_GPS
    assert _ok(s, C.MAV_SYS_STATUS_PREARM_CHECK)


def test_version_capabilities_and_ascii_statustext() -> None:
    b = Bench().converge()
    v = [m for m in b.command(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
         if m.get_type() == "AUTOPILOT_VERSION"][0]
    major, minor, patch = v.flight_sw_version >> 24, (v.flight_sw_version >> 16) & 0xFF, (v.flight_sw_version >> 8) & 0xFF
    assert (major, minor, patch) >= (1, 4, 1) and v.flight_sw_version == FLIGHT_SW_VERSION  # QGC: no warning
    assert bytes(v.flight_custom_version).rstrip(b"\0").decode() == PROJECT_VERSION
    assert PROJECT_VERSION == tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert v.capabilities & C.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert ascii_text("fold servo +12° from its command") == "fold servo +12 deg from its command"
    assert ascii_text("limit 20°/s, −1…+1, α ≤ 70°") == "limit 20 deg/s, -1...+1, alpha <= 70 deg"
    b.core.notify("warning", "tilted 25° (limit 20°)")
    texts = [m for m in b.tick(1) if m.get_type() == "STATUSTEXT"]
    assert [t.text for t in texts] == ["tilted 25 deg (limit 20 deg)"]


def test_set_gps_global_origin_on_the_ground_only() -> None:
    b = Bench().converge()
    msgs = b.send(C.MAVLink_set_gps_global_origin_message(1, 473977420, 85455940, 488000, 0))
    got = [m for m in msgs if m.get_type() == "GPS_GLOBAL_ORIGIN"]
    assert got and (got[0].latitude, got[0].longitude, got[0].altitude) == (473977420, 85455940, 488000)
    g = [m for m in b.tick(200) if m.get_type() == "GLOBAL_POSITION_INT"][-1]  # now streamed
    assert (g.lat, g.lon) == pytest.approx(latlon_of(POSITION[1], POSITION[0]), abs=2)
    assert g.alt == pytest.approx(488_000 + POSITION[2] * 1000, abs=5)
    msgs = b.send(C.MAVLink_set_gps_global_origin_message(1, 950000000, 0, 0, 0))
    assert any("set origin refused: latitude" in t for t in _texts(msgs))
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    msgs = b.send(C.MAVLink_set_gps_global_origin_message(1, 0, 0, 0, 0))
    assert any("set origin refused: armed" in t for t in _texts(msgs))
    assert b.gcs.origin == GeoOrigin(47.397742, 8.545594, 488.0)


# --- the mission protocol -----------------------------------------------------------------------


def item(seq, command, p=(math.nan,) * 4, x=0, y=0, z=math.nan, frame=C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    p = tuple(p) + (math.nan,) * (4 - len(p))
    return C.MAVLink_mission_item_int_message(1, 1, seq, frame, command, int(seq == 0), 1, *p, x, y, z,
                                              C.MAV_MISSION_TYPE_MISSION)


def fold_plan(north_m: float = 1.0) -> list:
    lat, lon = latlon_of(north_m, 0.5)
    home = latlon_of(POSITION[1], POSITION[0])
    return [item(0, C.MAV_CMD_NAV_TAKEOFF, z=1.0, x=home[0], y=home[1]),
            item(1, C.MAV_CMD_DO_CHANGE_SPEED, (1.0, 0.4, -1.0, 0.0), frame=C.MAV_FRAME_MISSION),
            item(2, C.MAV_CMD_NAV_WAYPOINT, (0.0, 0.2, 0.0, 90.0), lat, lon, 1.2),
            item(3, C.MAV_CMD_DO_SET_ACTUATOR, (1.0, math.nan, math.nan, math.nan), z=0.0, frame=C.MAV_FRAME_MISSION),
            item(4, C.MAV_CMD_NAV_LOITER_TIME, (2.0, 0.0, 0.0, math.nan), lat, lon, 1.2),
            item(5, C.MAV_CMD_DO_GRIPPER, (1.0, 1.0), frame=C.MAV_FRAME_MISSION),
            item(6, C.MAV_CMD_NAV_LAND, z=0.0)]


def upload(b: Bench, items: list, mission_type: int = C.MAV_MISSION_TYPE_MISSION) -> tuple[list, list]:
    """pymavlink's side of an upload: COUNT, then each requested item; (requests seen, final messages)."""
    msgs = b.send(C.MAVLink_mission_count_message(1, 1, len(items), mission_type))
    asked = []
    while True:
        req = [m for m in msgs if m.get_type() == "MISSION_REQUEST_INT"]
        if not req:
            return asked, msgs
        asked.append(req[-1].seq)
        msgs = b.send(items[req[-1].seq])


def download(b: Bench, mission_type: int = C.MAV_MISSION_TYPE_MISSION) -> list:
    msgs = b.send(C.MAVLink_mission_request_list_message(1, 1, mission_type))
    count = [m for m in msgs if m.get_type() == "MISSION_COUNT"][0]
    got = []
    for seq in range(count.count):
        got += [m for m in b.send(C.MAVLink_mission_request_int_message(1, 1, seq, mission_type))
                if m.get_type() == "MISSION_ITEM_INT"]
    b.send(C.MAVLink_mission_ack_message(1, 1, C.MAV_MISSION_ACCEPTED, mission_type))
    return got


def _mission_acks(msgs) -> list[int]:
    return [m.type for m in msgs if m.get_type() == "MISSION_ACK"]


def test_upload_becomes_a_morphquad_mission_and_downloads_as_uploaded() -> None:
    b = Bench(origin=ORIGIN).converge()
    plan = fold_plan()
    asked, msgs = upload(b, plan)
    assert asked == list(range(len(plan))) and _mission_acks(msgs) == [C.MAV_MISSION_ACCEPTED], _texts(msgs)
    mission = b.gcs.plan.mission
    assert [s.kind for s in mission.steps] == ["takeoff", "goto", "morph", "goto", "hover", "morph", "land"]
    takeoff, goto, fold, _, hover, grab, land = mission.steps
    assert takeoff.altitude_m == pytest.approx(POSITION[2] + 1.0, abs=1e-6)  # relative to home
    assert goto.position_w_m == pytest.approx((0.5, 1.0, POSITION[2] + 1.2), abs=0.006)  # east = x, north = y
    assert goto.speed_m_s == pytest.approx(0.4) and goto.yaw_rad == pytest.approx(0.0, abs=1e-9)  # heading east
    assert math.degrees(fold.fold_rad) == pytest.approx(70.0) and hover.duration_s == 2.0
    assert hover.position_w_m == goto.position_w_m
    assert grab.preset.value == "folded"
    assert b.gcs.plan.step_items == ((0,), (1, 2), (3,), (4,), (4,), (5,), (6,))
    got = download(b)
    assert [(m.seq, m.command, m.frame, m.x, m.y) for m in got] == [(m.seq, m.command, m.frame, m.x, m.y) for m in plan]
    assert got[0].current == 1 and all(m.current == 0 for m in got[1:])
    current = [m for m in b.tick(400) if m.get_type() == "MISSION_CURRENT"]
    assert current and (current[-1].seq, current[-1].total, current[-1].mission_state) == (
        0, len(plan), C.MISSION_STATE_NOT_STARTED)
    assert len(current) <= 2  # 1 Hz (and on a change), not every tick
    # set-current answers MISSION_CURRENT; clear empties the list
    msgs = b.send(C.MAVLink_mission_set_current_message(1, 1, 2))
    assert [m.seq for m in msgs if m.get_type() == "MISSION_CURRENT"] == [2]
    assert _mission_acks(b.send(C.MAVLink_mission_clear_all_message(1, 1, C.MAV_MISSION_TYPE_MISSION))) == [
        C.MAV_MISSION_ACCEPTED]
    assert download(b) == [] and b.gcs.plan is None


def test_a_plan_outside_the_fence_or_with_unknown_items_is_rejected_with_reasons() -> None:
    b = Bench(origin=ORIGIN).converge()
    _, msgs = upload(b, fold_plan(north_m=5.0))  # 5 m north: beyond the 3 m geofence
    assert _mission_acks(msgs) == [C.MAV_MISSION_INVALID]
    texts = _texts(msgs)
    assert any("mission rejected: item 2 (NAV_WAYPOINT): waypoint y = 5.00 m is outside the geofence" in t
               for t in texts), texts
    assert b.gcs.plan is None
    bad = fold_plan()[:2] + [item(2, C.MAV_CMD_NAV_LOITER_UNLIM, x=1, y=1, z=1.0)]
    _, msgs = upload(b, bad)
    assert _mission_acks(msgs) == [C.MAV_MISSION_UNSUPPORTED]
    assert any("item 2 (NAV_LOITER_UNLIM): not supported by this vehicle" in t for t in _texts(msgs))
    # without an origin a global plan cannot be placed
    b2 = Bench().converge()
    _, msgs = upload(b2, fold_plan())
    assert _mission_acks(msgs) == [C.MAV_MISSION_INVALID]
    assert any("global frames need the lab's geodetic origin" in t for t in _texts(msgs))


def test_fence_and_rally_are_empty_and_a_lost_item_is_requested_again() -> None:
    b = Bench(origin=ORIGIN).converge()
    for kind in (C.MAV_MISSION_TYPE_FENCE, C.MAV_MISSION_TYPE_RALLY):
        msgs = b.send(C.MAVLink_mission_request_list_message(1, 1, kind))
        assert [(m.count, m.mission_type) for m in msgs if m.get_type() == "MISSION_COUNT"] == [(0, kind)]
        assert _mission_acks(upload(b, [], kind)[1]) == [C.MAV_MISSION_ACCEPTED]
        msgs = b.send(C.MAVLink_mission_count_message(1, 1, 3, kind))
        assert _mission_acks(msgs) == [C.MAV_MISSION_UNSUPPORTED] and _texts(msgs)
    plan = fold_plan()
    msgs = b.send(C.MAVLink_mission_count_message(1, 1, len(plan), C.MAV_MISSION_TYPE_MISSION))
    assert [m.seq for m in msgs if m.get_type() == "MISSION_REQUEST_INT"] == [0]
    again = [m.seq for m in b.tick(480) if m.get_type() == "MISSION_REQUEST_INT"]  # 1.2 s, no answer
    assert again == [0]
    # nobody answers: after the retries the vehicle cancels the upload and says why
    msgs = b.tick(2800)
    assert _mission_acks(msgs) == [C.MAV_MISSION_OPERATION_CANCELLED]
    assert any("mission upload cancelled" in t for t in _texts(msgs))


def test_a_file_mission_downloads_as_the_items_it_maps_to() -> None:
    text = (ROOT / "deploy" / "missions" / "circle-morph-flight.yaml").read_text()
    mission = load_mission(text, "circle-morph-flight.yaml")
    b = Bench(origin=ORIGIN, mission=mission).converge()
    got = download(b)
    plan = b.gcs._plan_of(mission, "")
    expect = {"takeoff": ["NAV_TAKEOFF"], "goto": ["NAV_WAYPOINT"], "hover": ["NAV_DELAY"], "land": ["NAV_LAND"],
              "circle": ["NAV_LOITER_TURNS"]}
    names = [C.enums["MAV_CMD"][m.command].name.removeprefix("MAV_CMD_") for m in got]
    for step, seqs in zip(mission.steps, plan.step_items):
        # a morph in parallel with the flight is our fold item (USER_1, p3 = 1); one in sequence DO_SET_ACTUATOR
        want = expect.get(step.kind) or (["USER_1"] if step.parallel else ["DO_SET_ACTUATOR"])
        assert [n for n in (names[k] for k in seqs) if n != "DO_CHANGE_SPEED"] == want, step
    circle = next(s for s in mission.steps if s.kind == "circle")
    loiter = next(m for m in got if m.command == C.MAV_CMD_NAV_LOITER_TURNS)
    speed = [m for m in got[:loiter.seq] if m.command == C.MAV_CMD_DO_CHANGE_SPEED][-1]
    assert speed.param2 == pytest.approx(circle.speed_m_s) and loiter.param1 == circle.laps
    assert abs(loiter.param3) == pytest.approx(circle.radius_m)
    assert (loiter.x, loiter.y) == latlon_of(circle.centre_w_m[1], circle.centre_w_m[0])
    assert loiter.z == pytest.approx(circle.altitude_m - POSITION[2], abs=1e-3)  # above home
    # and the items upload back as the same flight (times of parallel morphs aside: MAVLink has no at_s)
    _, msgs = upload(b, [C.MAVLink_mission_item_int_message(1, 1, m.seq, m.frame, m.command, m.current,
                                                            m.autocontinue, m.param1, m.param2, m.param3,
                                                            m.param4, m.x, m.y, m.z, 0) for m in got])
    assert _mission_acks(msgs) == [C.MAV_MISSION_ACCEPTED], _texts(msgs)
    back = b.gcs.plan.mission.steps
    assert [s.kind for s in back] == [s.kind for s in mission.steps]
    c2 = next(s for s in back if s.kind == "circle")
    assert (c2.radius_m, c2.laps, c2.direction) == (pytest.approx(circle.radius_m), circle.laps, circle.direction)
    assert c2.period_s == pytest.approx(circle.period_s, rel=1e-6)
    assert c2.centre_w_m == pytest.approx(circle.centre_w_m, abs=0.006)


def test_reposition_and_takeoff_in_global_terms_are_checked_and_refused_with_reasons() -> None:
    b = Bench(origin=ORIGIN).converge()
    lat, lon = latlon_of(1.0, 1.0)
    msgs = b.send(C.MAVLink_command_int_message(1, 1, C.MAV_FRAME_GLOBAL_INT, C.MAV_CMD_DO_REPOSITION, 0, 0,
                                                -1.0, 0, 0, math.nan, lat, lon, 489.0))
    assert _acks(msgs) == [(C.MAV_CMD_DO_REPOSITION, C.MAV_RESULT_DENIED)]
    assert any("reposition refused: the vehicle is in disarmed" in t for t in _texts(msgs))
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    # take-off to an AMSL altitude above the geofence (2.5 m): refused by the core, with its reason
    msgs = b.command(C.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, ORIGIN.altitude_m + 3.0)
    assert _acks(msgs) == [(C.MAV_CMD_NAV_TAKEOFF, C.MAV_RESULT_DENIED)]
    assert any("takeoff refused" in t and "geofence" in t for t in _texts(msgs + b.tick(2))), _texts(msgs)
    assert b.core.mode == "idle"
    b2 = Bench().converge()  # no origin: a global command cannot be placed
    msgs = b2.send(C.MAVLink_command_int_message(1, 1, C.MAV_FRAME_GLOBAL_INT, C.MAV_CMD_DO_REPOSITION, 0, 0,
                                                 -1.0, 0, 0, math.nan, lat, lon, 489.0))
    assert any("no geodetic origin" in t for t in _texts(msgs))


def test_a_mission_started_elsewhere_downloads_as_its_items_while_it_flies() -> None:
    from companion.commands import StartMission
    from companion.mission.schema import Goto, Land, Mission, Morph, Takeoff

    b = Bench(origin=ORIGIN).converge()
    _, msgs = upload(b, fold_plan())  # a plan is stored, but the flight comes from elsewhere
    mission = Mission("zenoh-hop", (Takeoff(1.0), Goto((0.5, 0.5, 1.0)), Morph(fold_rad=math.radians(35.0)), Land()))
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert b.core.command(b.now, StartMission(mission, "zenoh-7")).accepted  # as companion/daemon/zenoh_shell.py does
    current = [m for m in b.tick(20) if m.get_type() == "MISSION_CURRENT"]
    assert (current[-1].seq, current[-1].total, current[-1].mission_state) == (0, 4, C.MISSION_STATE_ACTIVE)
    got = download(b)
    names = [C.enums["MAV_CMD"][m.command].name.removeprefix("MAV_CMD_") for m in got]
    assert names == ["NAV_TAKEOFF", "NAV_WAYPOINT", "DO_SET_ACTUATOR", "NAV_LAND"]
    assert (got[1].x, got[1].y) == latlon_of(0.5, 0.5) and got[1].z == pytest.approx(1.0 - POSITION[2], abs=1e-3)
    assert got[2].param1 == pytest.approx(0.0)  # 35° of the 0–70° range: the middle of −1 … +1


def test_the_config_origin_is_checked_with_file_line_and_key(tmp_path) -> None:
    from companion.daemon.config import ConfigError, load_daemon_config

    text = (ROOT / "deploy" / "config" / "sitl.toml").read_text()
    config = load_daemon_config(ROOT / "deploy" / "config" / "sitl.toml")
    m = config.mavlink
    assert m.geodetic_origin and (m.origin_lat_deg, m.origin_lon_deg, m.origin_alt_m) == (47.397742, 8.545594, 488.0)
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("origin_lat_deg = 47.397742", "origin_lat_deg = 95.0"))
    with pytest.raises(ConfigError, match=r"bad\.toml:\d+: mavlink\.origin_lat_deg: latitude must be within"):
        load_daemon_config(bad)
    bad.write_text(text.replace('formats = ["csv", "ulog"]', 'formats = ["csv", "json"]'))
    with pytest.raises(ConfigError, match=r"logs\.formats: must be one or both"):
        load_daemon_config(bad)
