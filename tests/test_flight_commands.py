"""The flight core's commands, flown in closed loop (in-process lockstep with the simulated airframe):
each is accepted or refused with its reasons, and a refused command changes nothing."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from companion import vehicle as vm
from companion.commands import (Abort, Arm, Disarm, Gripper, Hold, Kill, Land, OffboardSetpoint, Resume, SetFold,
                                SetOffboard, StartMission, Takeoff)
from companion.flight import FlightCore, FlightInputs
from companion.messages import EventKind, LinkStatus, MocapPose
from companion.mission import Goto, Hover, Mission
from companion.mission.schema import Takeoff as TakeoffStep
from sim_bridge.config import PlantConfig
from sim_bridge.lockstep import LockstepSim
from sim_bridge.plant import Plant

LINKS = LinkStatus(battery_v=12.4)


class Pilot:
    """A FlightCore flying the simulated airframe; `script(now, telemetry)` may send commands each tick."""

    def __init__(self, seed: int = 0) -> None:
        self.params = vm.VehicleParams()
        self.core = FlightCore(self.params)
        lowest = float(min(vm.frame_points_c_m(self.params, 0.0)[:, 2]))
        self.plant = Plant(self.params, PlantConfig(seed=seed), position_w_m=(0.0, 0.0, -lowest))
        self.events: list[str] = []  # their texts, for people
        self.records: list = []  # the Events themselves: kind and subject for code
        self.telemetry = []
        self.script = None
        self.blind = False  # True: the motion capture is cut (no poses reach the core)
        self.sim = LockstepSim(self.plant, self._fly)

    def _fly(self, now, observation):
        out = self.core.step(now, FlightInputs(() if self.blind else observation.mocap, observation.imu, LINKS))
        self.events.extend(e.text for e in out.events)
        self.records.extend(out.events)
        self.telemetry.append(out.telemetry)
        if self.script is not None:
            self.script(now, out.telemetry)
        return out.actuators

    def fly(self, duration_s: float, script=None, until=None):
        self.script = script
        return self.sim.run(duration_s, until)

    def converge(self) -> None:
        self.fly(3.0, until=lambda: bool(self.telemetry) and self.telemetry[-1].estimate.converged)
        assert self.telemetry[-1].estimate.converged

    def command(self, cmd):
        return self.core.command(self.plant.time_s, cmd)


def test_arm_take_off_hold_land_and_disarm():
    pilot = Pilot()
    pilot.converge()
    assert pilot.command(Arm()).accepted
    assert pilot.core.mode == "idle"
    assert pilot.command(Takeoff(1.0)).accepted
    pilot.fly(6.0)
    assert pilot.core.mode == "hold"
    assert "takeoff complete: holding" in pilot.events
    assert pilot.plant.centre_position()[2] == pytest.approx(1.0, abs=0.03)
    assert pilot.command(Land()).accepted
    traj = pilot.fly(8.0)
    assert pilot.core.mode == "disarmed" and "landed" in pilot.events
    assert [e.kind for e in pilot.records if e.kind] == [EventKind.ARMED, EventKind.LANDED]
    assert traj.touchdowns and max(speed for _, speed in traj.touchdowns) < 0.5


def test_refused_commands_say_why_and_change_nothing():
    pilot = Pilot()
    pilot.converge()
    for cmd, words in ((Takeoff(1.0), "disarmed: arm first"), (Land(), "on the ground"), (Hold(), "on the ground"),
                       (Resume(), "no paused mission"), (SetOffboard(True), "disarmed: arm first")):
        result = pilot.command(cmd)
        assert not result.accepted and words in result.reason, (cmd, result)
        assert pilot.core.mode == "disarmed"
    assert pilot.command(Arm()).accepted
    assert pilot.command(Takeoff(1.0)).accepted
    pilot.fly(6.0)
    outside = Mission("too-far", (Goto((5.0, 0.0, 1.0)),))
    result = pilot.command(StartMission(outside))
    assert not result.accepted and "geofence" in result.reason
    for cmd, words in ((Disarm(), "in flight: land first, or kill"), (Arm(), "already armed"),
                       (Takeoff(1.5), "already flying"), (SetFold(math.radians(90.0)), "within 0–70°"),
                       (OffboardSetpoint(0.0, (0.0, math.nan, 1.0)), "not finite")):
        result = pilot.command(cmd)
        assert not result.accepted and words in result.reason, (cmd, result)
    assert pilot.core.mode == "hold"
    pilot.fly(1.0)
    assert pilot.plant.centre_position()[2] == pytest.approx(1.0, abs=0.03)
    assert any(e.startswith("mission 'too-far' refused") for e in pilot.events)


def test_hold_pauses_a_mission_and_resume_finishes_it():
    pilot = Pilot()
    pilot.converge()
    mission = Mission("square", (TakeoffStep(1.0), Goto((1.0, 0.0, 1.0)), Goto((1.0, 1.0, 1.0)), Hover(1.0)))
    assert pilot.command(Arm()).accepted and pilot.command(StartMission(mission, "m-1")).accepted
    pilot.fly(20.0, until=lambda: pilot.telemetry[-1].step_index == 2)
    assert pilot.telemetry[-1].mission_id == "m-1" and pilot.telemetry[-1].step_count == 4
    assert pilot.command(Hold()).accepted
    pilot.fly(2.0)
    paused_at = pilot.plant.centre_position()
    pilot.fly(1.0)
    assert pilot.core.mode == "hold"
    assert math.dist(paused_at, pilot.plant.centre_position()) < 0.03  # it stays put
    assert pilot.command(Resume()).accepted
    pilot.fly(15.0, until=lambda: pilot.core.mode == "hold")
    assert "mission 'square' complete" in pilot.events
    assert "mission 'square' resumed at step 3" in pilot.events
    assert [(e.kind, e.subject) for e in pilot.records if e.kind.startswith("mission")] == [
        (EventKind.MISSION_STARTED, "square"), (EventKind.MISSION_COMPLETE, "square")]
    assert math.dist(pilot.plant.centre_position(), (1.0, 1.0, 1.0)) < 0.05


def test_offboard_follows_setpoints_and_holds_when_they_stop():
    pilot = Pilot()
    pilot.converge()
    assert pilot.command(Arm()).accepted and pilot.command(Takeoff(1.0)).accepted
    pilot.fly(6.0)
    result = pilot.command(SetOffboard(True))
    assert not result.accepted and "send setpoints first" in result.reason
    target = (0.5, -0.5, 1.2)
    stop_at = pilot.plant.time_s + 6.0

    def stream(now, telemetry):
        if now < stop_at:
            pilot.core.command(now, OffboardSetpoint(now, target))

    pilot.fly(0.1, stream)
    assert pilot.command(SetOffboard(True)).accepted and pilot.core.mode == "offboard"
    pilot.fly(6.0, stream)
    assert math.dist(pilot.plant.centre_position(), target) < 0.05
    pilot.fly(1.0, stream)
    assert pilot.core.mode == "hold"
    assert any(e.startswith("failsafe: offboard setpoints stopped") for e in pilot.events)
    raised = [e for e in pilot.records if e.kind == EventKind.FAILSAFE]
    assert [e.subject for e in raised] == ["offboard_lost"]
    held = [t for t in pilot.telemetry if t.mode == "hold" and t.time_s > stop_at]
    assert held[0].time_s - stop_at == pytest.approx(0.5, abs=0.01)


def test_an_offboard_target_outside_the_fence_is_clipped_and_the_client_told_once():
    """A client streaming a target 6 m past the fence is neither ignored (the vehicle then declared
    it silent and held) nor followed: the target is clipped to the flyable volume, the client is
    told once, and told again when its targets come back inside."""
    pilot = Pilot()
    pilot.converge()
    assert pilot.command(Arm()).accepted and pilot.command(Takeoff(1.0)).accepted
    pilot.fly(6.0)
    state = {"target": (0.0, 9.0, 1.0)}

    def stream(now, telemetry):
        pilot.core.command(now, OffboardSetpoint(now, state["target"]))

    pilot.fly(0.1, stream)
    assert pilot.command(SetOffboard(True)).accepted
    pilot.fly(6.0, stream)
    fence_y = pilot.core.flyable_max_w_m[1]
    assert pilot.core.mode == "offboard" and not any("offboard setpoints stopped" in e for e in pilot.events)
    assert pilot.plant.centre_position()[1] == pytest.approx(fence_y, abs=0.05)
    assert pilot.plant.centre_position()[1] <= pilot.core.config.geofence_max_w_m[1]
    told = [e for e in pilot.events if "outside the flyable volume" in e and "clipped" in e]
    assert len(told) == 1 and f"({0.0:.2f}, {fence_y:.2f}, 1.00)" in told[0]
    state["target"] = (0.0, 1.0, 1.0)
    pilot.fly(3.0, stream)
    assert "offboard target inside the flyable volume again" in pilot.events
    assert math.dist(pilot.plant.centre_position(), (0.0, 1.0, 1.0)) < 0.05


def test_offboard_velocity_setpoints_fly_at_the_velocity_and_stop_at_the_flyable_volume():
    """MAVSDK's set_velocity_ned: a setpoint with no position. The vehicle flies at the velocity,
    holds where it is when the velocity is zero, and stops at the wall of the flyable volume."""
    pilot = Pilot()
    pilot.converge()
    assert pilot.command(Arm()).accepted and pilot.command(Takeoff(1.0)).accepted
    pilot.fly(6.0)
    state = {"velocity": (0.0, 0.0, 0.0)}

    def stream(now, telemetry):
        pilot.core.command(now, OffboardSetpoint(now, None, state["velocity"]))

    pilot.fly(0.1, stream)
    assert pilot.command(SetOffboard(True)).accepted
    x0 = pilot.plant.centre_position()[0]
    state["velocity"] = (0.5, 0.0, 0.0)
    start = len(pilot.telemetry)
    pilot.fly(3.0, stream)
    cruise = [t.estimate.velocity_w_m_s[0] for t in pilot.telemetry[start:]][-200:]
    assert np.mean(cruise) == pytest.approx(0.5, abs=0.03)
    state["velocity"] = (0.0, 0.0, 0.0)
    pilot.fly(2.0, stream)
    stopped = pilot.plant.centre_position()
    assert stopped[0] - x0 == pytest.approx(0.5 * 3.0, abs=0.15)
    pilot.fly(2.0, stream)
    assert math.dist(stopped, pilot.plant.centre_position()) < 0.02  # it holds
    state["velocity"] = (0.0, 1.0, 0.0)  # toward the wall
    pilot.fly(5.0, stream)
    wall = pilot.core.flyable_max_w_m[1]
    assert pilot.plant.centre_position()[1] == pytest.approx(wall, abs=0.05)
    assert pilot.core.mode == "offboard" and not any(e.startswith("failsafe") for e in pilot.events)
    assert sum("offboard velocity stopped at the flyable volume" in e for e in pilot.events) == 1


def test_an_offboard_velocity_beyond_the_limits_is_capped():
    """A setpoint with a velocity feed-forward of 1e9 m/s reaches the controller at the vehicle's speed limit."""
    pilot = Pilot()
    pilot.converge()
    assert pilot.command(Arm()).accepted and pilot.command(Takeoff(1.0)).accepted
    pilot.fly(6.0)

    def stream(now, telemetry):
        pilot.core.command(now, OffboardSetpoint(now, (1.5, 0.0, 1.0), (1e9, 0.0, 0.0)))

    pilot.fly(0.1, stream)
    assert pilot.command(SetOffboard(True)).accepted
    start = len(pilot.telemetry)
    pilot.fly(4.0, stream)
    speeds = [math.hypot(*t.estimate.velocity_w_m_s[:2]) for t in pilot.telemetry[start:]]
    limit = pilot.core.config.max_speed_m_s
    assert max(t.setpoint_velocity_w_m_s[0] for t in pilot.telemetry[start:]) <= limit + 1e-9
    assert max(speeds) <= 1.1 * limit
    assert pilot.core.mode == "offboard" and pilot.core.failsafes.update  # still flying, nothing tripped
    assert not any(e.startswith("failsafe") for e in pilot.events)


def test_an_offboard_velocity_setpoint_of_1e9_m_s_is_clipped_to_the_limits_and_the_client_told_once():
    """Issue 16 item 5: a velocity setpoint (no position) of 1e9 m/s flew at 4.2 m/s against a 2 m/s
    limit. It is clipped to max_speed_m_s / max_vertical_speed_m_s, and the client is told once."""
    pilot = Pilot()
    pilot.converge()
    assert pilot.command(Arm()).accepted and pilot.command(Takeoff(1.0)).accepted
    pilot.fly(6.0)
    answers = []

    def stream(now, telemetry):
        answers.append(pilot.core.command(now, OffboardSetpoint(now, None, (1e9, 0.0, -1e9))))

    pilot.fly(0.1, stream)
    assert pilot.command(SetOffboard(True)).accepted
    start = len(pilot.telemetry)
    pilot.fly(1.0, stream)
    config = pilot.core.config
    flown = pilot.telemetry[start:]
    assert max(abs(t.setpoint_velocity_w_m_s[0]) for t in flown) <= config.max_speed_m_s + 1e-9
    assert max(abs(t.setpoint_velocity_w_m_s[2]) for t in flown) <= config.max_vertical_speed_m_s + 1e-9
    assert max(math.hypot(*t.estimate.velocity_w_m_s[:2]) for t in flown) <= 1.1 * config.max_speed_m_s
    told = [e for e in pilot.events if e.startswith("offboard velocity") and "beyond the limits" in e]
    assert len(told) == 1 and "horizontal 2 m/s, vertical 1 m/s" in told[0], told
    assert answers[-1].accepted and "clipped to (2.00, 0.00, -1.00)" in answers[-1].reason


def test_fold_and_gripper_commands_move_the_arms_in_hold_but_not_in_a_mission():
    pilot = Pilot()
    pilot.converge()
    assert pilot.command(Arm()).accepted and pilot.command(Takeoff(1.0)).accepted
    result = pilot.command(SetFold(math.radians(35.0)))
    assert not result.accepted and "hold first" in result.reason
    pilot.fly(6.0)
    assert pilot.command(SetFold(math.radians(35.0))).accepted
    pilot.fly(2.0)
    assert math.degrees(pilot.plant.fold_rad) == pytest.approx(35.0, abs=0.5)
    assert "fold at 35°" in pilot.events
    assert pilot.command(Gripper(close=True)).accepted
    pilot.fly(2.0)
    assert math.degrees(pilot.plant.fold_rad) == pytest.approx(70.0, abs=0.5)
    assert pilot.plant.centre_position()[2] == pytest.approx(1.0, abs=0.04)  # folding does not move the body


def test_kill_stops_the_motors_in_flight_and_abort_lands():
    pilot = Pilot()
    pilot.converge()
    assert pilot.command(Arm()).accepted and pilot.command(Takeoff(1.0)).accepted
    pilot.fly(6.0)
    assert pilot.command(Abort()).accepted and pilot.core.mode == "land"
    pilot.fly(8.0)
    assert pilot.core.mode == "disarmed"
    pilot.converge()
    assert pilot.command(Arm()).accepted and pilot.command(Takeoff(1.0)).accepted
    pilot.fly(3.0)
    assert pilot.command(Kill()).accepted and pilot.core.mode == "disarmed"
    pilot.fly(0.01)
    assert "killed: motors stopped by command" in pilot.events
    assert pilot.telemetry[-1].rotor_speed_rad_s == (0.0, 0.0, 0.0, 0.0)


def test_gains_apply_on_the_ground_at_once_and_in_flight_after_landing():
    pilot = Pilot()
    pilot.converge()
    core = pilot.core
    stiffer = dataclasses.replace(core.gains.asmc, k_p1=tuple(1.25 * k for k in core.gains.asmc.k_p1))
    new = dataclasses.replace(core.settings, gains=dataclasses.replace(core.gains, asmc=stiffer))
    assert core.apply_settings(0.0, new).accepted
    assert core.controller.law.gains.k_p1 == stiffer.k_p1  # in use
    assert pilot.command(Arm()).accepted and pilot.command(Takeoff(1.0)).accepted
    pilot.fly(6.0)
    softer = dataclasses.replace(stiffer, k_p1=tuple(k / 1.25 for k in stiffer.k_p1))
    result = core.apply_settings(pilot.plant.time_s, dataclasses.replace(core.settings, gains=dataclasses.replace(core.gains, asmc=softer)))
    assert result.accepted and "after landing" in result.reason
    assert core.controller.law.gains.k_p1 == stiffer.k_p1  # not mid-flight
    assert core.settings.gains.asmc.k_p1 == softer.k_p1  # but reported as the set value
    heavier = dataclasses.replace(core.settings, vehicle=dataclasses.replace(core.params))
    bad = dataclasses.replace(core.settings, flight=dataclasses.replace(
        core.config, safety=dataclasses.replace(core.config.safety, battery_low_v=13.0)))
    assert not core.apply_settings(pilot.plant.time_s, bad).accepted
    assert core.apply_settings(pilot.plant.time_s, heavier).accepted  # unchanged model: nothing structural
    assert pilot.command(Land()).accepted
    pilot.fly(8.0)
    assert core.mode == "disarmed"
    assert core.controller.law.gains.k_p1 == softer.k_p1
    assert "new controller gains applied" in pilot.events


def test_arming_is_refused_with_every_failing_check_and_accepted_when_all_pass():
    pilot = Pilot()
    core = pilot.core
    result = pilot.command(Arm())
    assert not result.accepted
    assert any("no motion-capture pose" in r for r in result.reasons)
    assert any("no IMU sample" in r for r in result.reasons)
    pilot.fly(0.01)
    assert any(e.startswith("arming refused: no motion-capture pose") for e in pilot.events)  # every ground tool sees it
    pilot.converge()
    assert core.arming_report(pilot.plant.time_s) == ()
    assert pilot.command(Arm()).accepted


def test_a_mocap_jump_is_not_flown_to_and_on_the_ground_the_estimator_restarts_from_it():
    from companion.messages import MocapPose
    core = FlightCore(vm.VehicleParams())
    events = []

    def tick(k, offset):
        now = k * 0.0025
        mocap = (MocapPose(now, (offset, 0.0, 0.05), (1.0, 0.0, 0.0, 0.0)),) if k % 4 == 0 else ()
        imu = (companion_imu(now),)
        out = core.step(now, FlightInputs(mocap, imu, LINKS))
        events.extend(e.text for e in out.events)
        return out.telemetry

    k = 0
    while not tick(k, 0.0).estimate.converged:
        k += 1
    for _ in range(40):  # 10 poses 1 m away: rejected, the estimate stays
        k += 1
        t = tick(k, 1.0)
    assert t.estimate.position_w_m[0] == pytest.approx(0.0, abs=0.01)
    assert "motion capture jumping" in core.arming_report(t.time_s)[0]
    for _ in range(400):  # it stays there: after 100 rejected poses the estimator restarts from it
        k += 1
        t = tick(k, 1.0)
    assert any(e.startswith("motion capture moved") for e in events)
    assert t.estimate.position_w_m[0] == pytest.approx(1.0, abs=0.01)


def companion_imu(now):
    from companion.messages import ImuSample
    return ImuSample(now, (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0))


@pytest.mark.parametrize("error_m", [-0.015, 0.0, 0.015])
def test_hover_survives_a_cog_height_model_error_of_a_centimetre_and_a_half(error_m):
    # The airframe's CoG is not where the model says: the regulated point stays above it
    # (FlightConfig.regulated_point_above_cog_m), so the position loop stays minimum-phase.
    pilot = Pilot()
    pilot.plant = Plant(pilot.params, PlantConfig(seed=0, mismatch=dataclasses.replace(
        PlantConfig().mismatch, cog_offset_c_m=(0.0, 0.0, error_m))), position_w_m=pilot.plant.centre_position())
    pilot.sim = LockstepSim(pilot.plant, pilot._fly)
    pilot.converge()
    assert pilot.command(Arm()).accepted and pilot.command(Takeoff(1.0)).accepted
    pilot.fly(10.0)
    assert math.dist(pilot.plant.centre_position(), (0.0, 0.0, 1.0)) < 0.03


def test_a_heading_step_is_turned_at_the_yaw_rate_limit():
    pilot = Pilot()
    pilot.converge()
    mission = Mission("about-turn", (TakeoffStep(1.0), Goto((0.0, 0.0, 1.0), yaw_rad=math.pi), Hover(1.0)))
    assert pilot.command(Arm()).accepted and pilot.command(StartMission(mission)).accepted
    pilot.fly(15.0, until=lambda: pilot.core.mode == "hold")
    assert "mission 'about-turn' complete" in pilot.events
    traj = pilot.fly(4.0)  # the hold keeps turning to the mission's last heading
    yaw_rate = traj.rate_b_rad_s[:, 2]
    limit = pilot.core.config.max_yaw_rate_rad_s
    assert max(abs(yaw_rate)) < 1.3 * limit  # a ramp, not a step (a step spun it at several rad/s)
    assert max(abs(yaw_rate)) > 0.7 * limit
    w, x, y, z = pilot.plant.attitude_wxyz
    assert abs(math.remainder(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) - math.pi, math.tau)) < 0.05
    assert math.dist(pilot.plant.centre_position(), (0.0, 0.0, 1.0)) < 0.05


class SpoofedPilot(Pilot):
    """A second pose source mixed into the real one (the configured sender, so no filter in the
    daemon can tell them apart): every tick a pose `offset_m` east of the truth."""

    def __init__(self, offset_m: float) -> None:
        super().__init__()
        self.offset_m = offset_m
        self.spoofing = False

    def _fly(self, now, observation):
        if self.spoofing:
            x, y, z = self.plant.centre_position()
            fake = MocapPose(now - 0.01, (x + self.offset_m, y, z), tuple(self.plant.attitude_wxyz))
            observation = dataclasses.replace(observation, mocap=tuple(observation.mocap) + (fake,))
        return super()._fly(now, observation)


def test_spoofed_poses_mixed_with_the_real_ones_are_detected_and_the_vehicle_descends_without_flying_away():
    """Bug report: poses 0.15 m off the truth at 500 Hz mixed with the real ones flew the vehicle at
    7.9 m/s 3.7 m out of the geofence (the "jumps in a row" rule never counted: the two streams
    alternate). Now the fused poses' innovation against the IMU prediction gives it away."""
    pilot = SpoofedPilot(0.15)
    pilot.converge()
    assert pilot.command(Arm()).accepted and pilot.command(Takeoff(1.0)).accepted
    pilot.fly(6.0)
    hover = pilot.plant.centre_position()
    pilot.spoofing = True
    traj = pilot.fly(8.0)
    assert any("motion capture inconsistent with the IMU" in e for e in pilot.events), pilot.events
    assert pilot.core.mode == "disarmed" and "touched down" in " ".join(pilot.events)
    assert not any("terminate" in e or "fly-away" in e for e in pilot.events), pilot.events
    drift = float(np.max(np.linalg.norm(traj.position_w_m[:, :2] - np.array(hover[:2]), axis=1)))
    assert drift < 0.3, drift  # it descended where it was: no fly-away
    assert traj.touchdowns and traj.touchdowns[0][1] < 1.0, traj.touchdowns  # a soft landing, not a fall


def _modes_flown() -> dict:
    """A flight core in each mode, reached by flying as a pilot does (copied with its airframe, so
    each command is tried on its own): disarmed, idle, takeoff, hold, mission, land, offboard, and
    descend (the motion capture cut in hold)."""
    pilot = Pilot()
    pilot.converge()
    snapshots = {"disarmed": copy.deepcopy(pilot)}
    assert pilot.command(Arm()).accepted
    snapshots["idle"] = copy.deepcopy(pilot)
    assert pilot.command(Takeoff(1.0)).accepted
    pilot.fly(0.5)
    snapshots["takeoff"] = copy.deepcopy(pilot)
    pilot.fly(6.0, until=lambda: pilot.core.mode == "hold")
    snapshots["hold"] = hold = copy.deepcopy(pilot)
    mission = Mission("out-and-back", (Goto((0.5, 0.0, 1.0)), Goto((0.0, 0.0, 1.0))))
    assert pilot.command(StartMission(mission)).accepted
    pilot.fly(0.3)
    snapshots["mission"] = copy.deepcopy(pilot)
    assert pilot.command(Land()).accepted
    pilot.fly(0.3)
    snapshots["land"] = pilot
    pilot = copy.deepcopy(hold)
    pilot.fly(0.1, lambda now, t: pilot.core.command(now, OffboardSetpoint(now, (0.0, 0.0, 1.0))))
    assert pilot.command(SetOffboard(True)).accepted
    snapshots["offboard"] = pilot
    pilot = copy.deepcopy(hold)
    pilot.blind = True
    pilot.fly(1.0, until=lambda: pilot.core.mode == "descend")
    snapshots["descend"] = pilot
    cores = {mode: p.core for mode, p in snapshots.items()}
    assert {mode: core.mode for mode, core in cores.items()} == {mode: mode for mode in cores}
    return cores


def test_every_command_in_every_mode_does_what_the_table_says():
    """The mode × command table (companion/command_table.py, deploy/SAFETY.md) is what the core does:
    a refusal there is this refusal here and changes no mode; an accepted no-op changes nothing."""
    from companion.command_table import NOOP, RUN, TABLE, kind_of
    cores = _modes_flown()
    mission = Mission("short", (TakeoffStep(1.0), Hover(1.0)))
    commands = (Kill(), Arm(), Disarm(), Takeoff(1.0), StartMission(mission), Hold(), Resume(), Land(), Abort(),
                SetFold(math.radians(30.0)), Gripper(True), SetOffboard(True), SetOffboard(False),
                OffboardSetpoint(0.0, (0.0, 0.0, 1.0)))
    assert sorted(kind_of(c) for c in commands) == sorted(TABLE), "every row of the table is tried"
    handler_refusals = {("Resume", "hold"): "no paused mission"}
    tried = 0
    for mode, flown in cores.items():
        for cmd in commands:
            core = copy.deepcopy(flown)
            now = core._now
            if isinstance(cmd, SetOffboard) and cmd.enabled:
                core.command(now, OffboardSetpoint(now, (0.0, 0.0, 1.0)))
            cell = TABLE[kind_of(cmd)].cell(core.mode)
            result = core.command(now, dataclasses.replace(cmd, time_s=now) if isinstance(cmd, OffboardSetpoint) else cmd)
            tried += 1
            if cell == NOOP:
                assert result.accepted and core.mode == mode, (mode, cmd, result)
            elif cell == RUN:
                expected = handler_refusals.get((kind_of(cmd), mode))
                if expected is None:
                    assert result.accepted, (mode, cmd, result)
                else:
                    assert not result.accepted and expected in result.reason, (mode, cmd, result)
            else:
                assert not result.accepted and cell in result.reasons, (mode, cmd, result)
                assert core.mode == mode, (mode, cmd)
    assert tried == len(cores) * len(commands)
