"""The panel's pure parts, without a browser: the flight-log reader, the replay clock, the preflight
checklist, the outcome beside a control, the planned path, the camera framing, the flight record."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import companion.links.zenoh_contract as zc
from companion.mission import load_mission
from groundstation.camera import follow_pose, frame_pose
from groundstation.feedback import Outcome, outcome_html, outcome_of
from groundstation.figures import FlightRecord, x_range
from groundstation.fleet import VehicleView
from groundstation.flight_log import REQUIRED, FlightLogError, read_flight_log
from groundstation.mission_path import planned_path
from groundstation.preflight import checklist, checklist_html
from groundstation.replay_clock import ReplayClock

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "deploy" / "missions"
CHECKS = ("mocap fresh", "IMU fresh", "battery", "inside the geofence", "estimator converged", "no failsafe active")


# --- the flight log ----------------------------------------------------------------------------------


def _log(tmp_path: Path, rows: list[dict], header=REQUIRED + ("battery_v",)) -> Path:
    path = tmp_path / "flight.csv"
    lines = [",".join(header)]
    for r in rows:
        lines.append(",".join(str(r.get(c, "0")) for c in header))
    path.write_text("\n".join(lines) + "\n")
    return path


def _row(t: float, **kw) -> dict:
    r = {"time_s": t, "mode": "mission", "armed": 1, "step_index": 0, "phase": "circle", "x_m": t, "y_m": 2 * t, "z_m": 1.0,
         "qw": 1, "sp_x_m": t, "sp_y_m": 2 * t, "sp_z_m": 1.0, "fold_deg": 10 * t, "mass_est_kg": "", "failsafe": "none",
         "events": ""}
    r.update(kw)
    return r


def test_the_reader_gives_the_row_at_or_before_a_time(tmp_path):
    path = _log(tmp_path, [_row(0.0, armed=0, step_index=-1), _row(0.5, events="info: armed | info: taking off"),
                           _row(1.0), _row(1.5)])
    log = read_flight_log(path)
    assert log.index_at(0.99) == 1 and log.index_at(1.0) == 2 and log.index_at(-5.0) == 0 and log.index_at(99.0) == 3
    assert tuple(log.position_w_m[2]) == (1.0, 2.0, 1.0)
    assert math.isnan(log.mass_est_kg[0])  # an empty field: no value
    assert log.events == ((0.5, "info: armed"), (0.5, "info: taking off"))
    assert log.mission_start_s == 0.5
    assert log.flight_window_s == (0.0, 1.5)


@pytest.mark.parametrize("content, where", [
    ("", "empty file"),
    ("a,b,c\n1,2,3\n", "flight.csv:1: not a flight log"),
    ("\x89PNG\r\n\x1a\n\x00\x00", "not a flight log"),
])
def test_a_file_that_is_not_a_flight_log_is_refused_saying_what(tmp_path, content, where):
    path = tmp_path / "flight.csv"
    path.write_bytes(content.encode("latin-1"))
    with pytest.raises(FlightLogError, match=where):
        read_flight_log(path)


def test_a_bad_row_is_refused_with_its_line_and_column(tmp_path):
    with pytest.raises(FlightLogError, match=r"flight.csv:3: column z_m: 'high' is not a number"):
        read_flight_log(_log(tmp_path, [_row(0.0), _row(0.1, z_m="high")]))
    with pytest.raises(FlightLogError, match=r"flight.csv:3: column time_s: 0.05 is before"):
        read_flight_log(_log(tmp_path, [_row(0.1), _row(0.05)]))
    with pytest.raises(FlightLogError, match="cannot open"):
        read_flight_log(tmp_path / "missing.csv")


# --- the replay clock --------------------------------------------------------------------------------


def test_the_replay_clock_plays_pauses_seeks_and_scales():
    c = ReplayClock(10.0, 20.0)
    assert c.now(100.0) == 10.0  # paused at the start
    c.play(100.0)
    assert c.now(102.0) == 12.0
    c.set_speed(8.0, 102.0)
    assert c.now(102.5) == 16.0
    assert c.now(200.0) == 20.0 and c.finished(200.0)  # stops at the end
    c.pause(103.0)
    assert c.now(500.0) == 20.0
    c.seek(11.0, 500.0)
    c.set_speed(0.25, 500.0)
    c.play(500.0)
    assert c.now(504.0) == 12.0
    c.seek(-5.0, 504.0)
    assert c.now(504.0) == 10.0  # clamped
    with pytest.raises(ValueError, match="replay speed 3"):
        c.set_speed(3.0, 0.0)


# --- the preflight checklist -------------------------------------------------------------------------


def _telemetry(**kw) -> zc.Telemetry:
    t = zc.Telemetry("sim1", 5.0, "disarmed", False, True, (0.0, 0.0, 0.04), (0.0,) * 3, (1.0, 0.0, 0.0, 0.0), (0.0,) * 3, True,
                     (0.0,) * 3, (0.0,) * 3, 0.0, 0.0, "none", (), 12.4, 0.9, 0.01, 0.002, 0.002, 0.1, math.nan,
                     (math.nan,) * 3, (math.nan,) * 3, False, (0.0,) * 4, "", "", -1, 0, "", "disarmed", False)
    return replace(t, **kw)


def _view(reasons: dict[str, str] | None, now: float = 100.0, seen: float = 99.95, arming_seen: float = 99.8, **kw):
    arming = None
    if reasons is not None:
        rs = tuple(reasons.get(n, "") for n in CHECKS)
        arming = zc.ArmingStatus("sim1", 5.0, not any(rs), CHECKS, rs)
    return VehicleView("sim1", True, seen, _telemetry(**kw), 300, None, (), arming, arming_seen)


def test_the_checklist_shows_the_vehicles_reason_red_and_disables_arm():
    reason = "no motion-capture pose received: is the mocap bridge sending to this vehicle?"
    c = checklist(_view({"mocap fresh": reason}), 100.0)
    assert not c.arm_enabled
    (row,) = [r for r in c.rows if r.name == "mocap fresh"]
    assert not row.ok and row.detail == reason and row.source == "vehicle"
    html = checklist_html(c, "sim1")
    assert 'data-check="mocap fresh" data-ok="0"' in html and reason in html
    battery = next(r for r in c.rows if r.name == "battery")
    assert battery.ok and battery.detail == "12.40 V (90 %)"  # passing rows say what the telemetry shows


def test_arm_is_enabled_only_when_every_row_is_green_and_the_vehicle_disarmed():
    assert checklist(_view({}), 100.0).arm_enabled
    assert not checklist(_view({}, arming_seen=80.0), 100.0).arm_enabled  # the vehicle's checks stopped
    assert not checklist(_view({}, time_s=8.0), 100.0).arm_enabled  # 3 s behind the telemetry (vehicle clock)
    assert checklist(_view({}, arming_seen=97.0), 100.0).arm_enabled  # a slow simulator: late on the wall, not behind
    assert not checklist(_view({}, seen=98.0), 100.0).arm_enabled  # the Zenoh link is stale
    assert not checklist(_view({}, armed=True, mode="idle"), 100.0).arm_enabled  # already armed
    none = checklist(_view(None), 100.0)  # a vehicle that publishes no arming checks
    assert not none.arm_enabled and any("published no arming checks" in r.detail for r in none.failing)
    assert checklist(None, 100.0).failing[0].detail == "no vehicle selected"


def test_the_checklist_escapes_what_the_vehicle_says():
    html = checklist_html(checklist(_view({"battery": "<script>x</script>"}), 100.0), "sim1")
    assert "<script>" not in html and "&lt;script&gt;" in html


def test_arming_status_travels_and_bad_ones_are_refused():
    msg = zc.ArmingStatus("sim1", 1.5, False, ("mocap fresh", "battery"), ("no pose", ""))
    back = zc.decode_arming(zc.encode_arming(msg))
    assert back == msg and back.failing == (("mocap fresh", "no pose"),)
    with pytest.raises(zc.PayloadError, match="arming"):
        zc.decode_arming(b'{"v":1,"vehicle_id":"a","time_s":0,"ready":true,"check_names":["x"],"check_reasons":["bad"]}')
    with pytest.raises(zc.PayloadError, match="arming"):
        zc.decode_arming(b'{"v":1,"vehicle_id":"a","time_s":0,"ready":false,"check_names":["x"],"check_reasons":[]}')
    assert zc.fleet_keys()["arming"] == "morphquad/*/arming" and zc.VehicleKeys("morphquad", "a").arming == "morphquad/a/arming"


# --- the outcome beside a control ---------------------------------------------------------------------


def test_an_outcome_shows_in_its_own_slot_only():
    o = outcome_of("mission", "sim1: Start circle-morph", False, ("'sim1' refused to arm:", "no motion-capture <pose>"))
    html = outcome_html(o, "mission")
    assert 'data-state="refused"' in html and "no motion-capture &lt;pose&gt;" in html
    assert outcome_html(o, "arming") == '<div data-feedback="arming"></div>'
    assert 'data-state="accepted"' in outcome_html(outcome_of("arming", "Arm", True), "arming")
    with pytest.raises(ValueError):
        Outcome("arming", "Arm", "maybe")


# --- the planned path and the camera -----------------------------------------------------------------


def test_the_planned_path_of_circle_morph_climbs_then_circles():
    mission = load_mission((MISSIONS / "circle-morph.yaml").read_text(), "circle-morph.yaml")
    pts = planned_path(mission, (0.0, 0.0, 0.0), takeoff_altitude_m=1.0)
    assert tuple(pts[1]) == (0.0, 0.0, 1.0)  # the panel's take-off first
    ring = pts[2:]
    assert np.allclose(ring[:, 2], 1.2) and np.allclose(np.hypot(ring[:, 0], ring[:, 1] - 0.6), 0.6)
    assert np.allclose(ring[0], (0.0, 0.0, 1.2), atol=1e-9)  # starts at phase −90°: the origin's side


def test_the_planned_path_of_traverse_gap_goes_through_the_gap():
    mission = load_mission((MISSIONS / "traverse-gap.yaml").read_text(), "traverse-gap.yaml")
    gap = mission.gaps[0]
    pts = planned_path(mission, (0.0, 0.0, 1.0))
    n = np.array([math.cos(gap.normal_rad), math.sin(gap.normal_rad), 0.0])
    side = (pts - np.array(gap.centre_w_m)) @ n
    assert side.min() < -0.3 and side.max() > 0.3  # from before the wall to beyond it


def _in_view(position, look_at, point, fov_rad: float) -> bool:
    forward = np.subtract(look_at, position)
    forward /= np.linalg.norm(forward)
    d = np.subtract(point, position)
    angle = math.acos(float(d @ forward) / np.linalg.norm(d))
    return angle < fov_rad / 2.0


def test_framing_the_mission_sees_every_point_and_follow_looks_at_the_vehicle():
    points = [(-1.0, -1.0, 0.0), (2.0, 1.5, 1.8), (0.5, 3.0, 0.5)]
    position, look_at = frame_pose(points, math.radians(50.0))
    assert all(_in_view(position, look_at, p, math.radians(50.0)) for p in points)
    position, look_at = follow_pose((1.0, 2.0, 1.2))
    assert look_at == (1.0, 2.0, 1.2) and position[2] > look_at[2]


# --- the flight record -------------------------------------------------------------------------------


def test_the_record_keeps_the_last_flight_in_mission_time():
    r = FlightRecord()
    r.feed(_telemetry(time_s=1.0))
    assert not r.samples and r.data() is None and len(r.ground) == 1  # on the ground
    for k in range(60):
        t = 2.0 + 0.05 * k
        mission = {"mission_id": "m1", "mission_name": "circle", "step_index": 0} if t >= 2.5 else {}
        r.feed(_telemetry(time_s=t, armed=True, mode="mission", **mission))
    r.feed(_telemetry(time_s=5.5))  # disarmed: the flight ends, it stays
    assert not r.flying and r.t0_s == 2.5 and "last mission 'circle'" in r.title()
    x = r.data()["altitude"][0]
    assert x[0] == pytest.approx(-0.5) and x[-1] == pytest.approx(3.0)
    assert x_range(x) == (-1.0, 10.0)


def test_mq_gcs_replay_refuses_a_file_that_is_not_a_flight_log(tmp_path):
    from tests.helpers import mq_gcs

    bad = tmp_path / "notes.csv"
    bad.write_text("when,what\n1,hello\n")
    r = mq_gcs("replay", str(bad), "--port", "0")
    assert r.returncode == 2
    assert f"{bad}:1: not a flight log" in r.stderr and "time_s" in r.stderr


def test_a_long_flight_is_thinned_not_cut():
    from groundstation.figures import MAX_RECORD

    r = FlightRecord()
    for k in range(3 * MAX_RECORD):
        r.feed(_telemetry(time_s=0.05 * k, armed=True, mode="hold"))
    assert len(r.samples) <= MAX_RECORD
    assert r.samples[0].time_s == 0.0 and r.samples[-1].time_s > 0.05 * (3 * MAX_RECORD - 10)
