"""The scripted pilot (companion/pilot.py): its phases, flown on the real FlightCore, in closed loop
with the simulated airframe and on a vehicle sitting still (where each refusal can be staged)."""

from __future__ import annotations

import pytest

from companion import vehicle as vm
from companion.commands import Arm, StartMission, Takeoff
from companion.flight import FlightCore, FlightInputs
from companion.messages import ImuSample, LinkStatus, MocapPose, Mode
from companion.mission import Goto, Hover, Mission
from companion.pilot import Phase, Pilot, drive
from sim_bridge.config import PlantConfig
from sim_bridge.lockstep import LockstepSim
from sim_bridge.plant import Plant

DT = 1.0 / 400.0
LINKS = LinkStatus(battery_v=12.4)
SHORT = Mission("short", (Goto((0.3, 0.0, 1.0), 0.4, 1.0), Hover(0.5)))


def test_converge_arm_take_off_settle_fly_done_in_closed_loop():
    params = vm.VehicleParams()
    core = FlightCore(params)
    lowest = float(min(vm.frame_points_c_m(params, 0.0)[:, 2]))
    plant = Plant(params, PlantConfig(seed=1), position_w_m=(0.0, 0.0, -lowest))
    pilot = Pilot(SHORT, take_off=1.0, settle_s=0.5)
    seen: list[tuple[Phase, float, float]] = []  # (phase, time it began, height then)

    def fly(now, observation):
        out = core.step(now, FlightInputs(observation.mocap, observation.imu, LINKS))
        drive(pilot, core, now, out.telemetry, check_arming=True)
        if not seen or seen[-1][0] != pilot.phase:
            seen.append((pilot.phase, now, plant.centre_position()[2]))
        return out.actuators

    LockstepSim(plant, fly).run(30.0, until=lambda: pilot.phase == Phase.DONE)
    phases = [p for p, _, _ in seen]
    assert phases == [Phase.CONVERGE, Phase.TAKE_OFF, Phase.SETTLE, Phase.FLY, Phase.DONE], seen
    begun = {p: t for p, t, _ in seen}
    heights = {p: z for p, _, z in seen}
    assert heights[Phase.TAKE_OFF] < 0.1  # armed on the floor
    assert heights[Phase.SETTLE] == pytest.approx(1.0, abs=0.05)  # the Takeoff finished at its height
    assert begun[Phase.FLY] - begun[Phase.SETTLE] == pytest.approx(0.5, abs=DT)  # settled settle_s
    assert pilot.flight_start_s == begun[Phase.FLY]
    assert begun[Phase.DONE] - begun[Phase.FLY] > 1.0  # the goto and the hover were flown
    assert plant.centre_position()[0] == pytest.approx(0.3, abs=0.05)
    assert core.mode == Mode.HOLD and not pilot.problem


class Still:
    """The real FlightCore on a vehicle sitting still at 1 m (a pose every 4th tick, an IMU sample every tick)."""

    def __init__(self, links: LinkStatus = LINKS) -> None:
        self.core = FlightCore(vm.VehicleParams())
        self.links, self.k = links, 0

    def tick(self):
        now = self.k * DT
        mocap = (MocapPose(now, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)),) if self.k % 4 == 0 else ()
        imu = (ImuSample(now, (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0)),)
        self.k += 1
        return now, self.core.step(now, FlightInputs(mocap, imu, self.links)).telemetry

    def converged(self):
        for _ in range(4000):
            now, telemetry = self.tick()
            if telemetry.estimate.converged:
                return now, telemetry
        raise AssertionError("the estimate never converged")


def test_it_waits_for_the_estimate_then_for_the_arming_checks_before_it_arms():
    still = Still()
    pilot = Pilot(SHORT)
    now, telemetry = still.tick()
    assert not telemetry.estimate.converged
    assert pilot.step(now, telemetry) == () and pilot.phase == Phase.CONVERGE
    now, telemetry = still.converged()
    assert pilot.needs_arming_report(telemetry)
    assert pilot.step(now, telemetry, ("battery low",)) == ()  # the checks refuse: nothing sent
    assert pilot.phase == Phase.ARM and pilot.waiting == ("battery low",)
    now, telemetry = still.tick()
    commands = pilot.step(now, telemetry, ())
    assert commands == (Arm(), StartMission(SHORT))  # no take-off: the mission takes off itself
    results = [still.core.command(now, c) for c in commands]
    pilot.replied(now, results)
    assert pilot.phase == Phase.FLY and pilot.flight_start_s == now and still.core.mode == Mode.MISSION


def test_an_arm_the_core_refuses_is_tried_again_and_nothing_else_is_sent():
    still = Still(LinkStatus(battery_v=9.0))  # a flat pack: the core refuses to arm
    pilot = Pilot(SHORT, take_off=1.0)
    now, telemetry = still.converged()
    results = drive(pilot, still.core, now, telemetry)
    assert len(results) == 1 and not results[0].accepted  # Arm refused: the Takeoff was not sent
    assert pilot.phase == Phase.ARM and pilot.waiting == results[0].reasons and still.core.mode == Mode.DISARMED
    now, telemetry = still.tick()
    assert pilot.step(now, telemetry) == (Arm(), Takeoff(1.0))  # and again next tick


def test_a_refused_mission_fails_the_script_with_the_cores_reasons():
    still = Still()
    outside = Mission("outside", (Goto((50.0, 0.0, 1.0), 0.4, 1.0),))
    pilot = Pilot(outside)
    now, telemetry = still.converged()
    drive(pilot, still.core, now, telemetry)
    assert pilot.phase == Phase.FAILED
    assert pilot.problem.startswith("StartMission refused: ") and pilot.reasons
    assert still.core.mode == Mode.IDLE  # armed, the mission refused
    now, telemetry = still.tick()
    assert pilot.step(now, telemetry) == ()  # a failed script sends nothing more


def test_the_flight_ends_after_mission_s_or_when_the_caller_says():
    still = Still()
    pilot = Pilot(Mission("long", (Hover(60.0),)), mission_s=0.1)
    now, telemetry = still.converged()
    drive(pilot, still.core, now, telemetry)
    start = pilot.flight_start_s
    while pilot.phase == Phase.FLY:
        now, telemetry = still.tick()
        drive(pilot, still.core, now, telemetry)
    assert pilot.phase == Phase.DONE and pilot.since_s == pytest.approx(start + 0.1, abs=DT)
    assert not telemetry.mission_finished
    own = Pilot(take_off=Mission("up", (Hover(0.01),)))  # no mission: the caller flies FLY and ends it
    other = Still()
    now, telemetry = other.converged()
    while own.phase != Phase.FLY:
        drive(own, other.core, now, telemetry)
        now, telemetry = other.tick()
        assert now < 5.0
    own.finish(now)
    assert own.phase == Phase.DONE
    with pytest.raises(ValueError):
        Pilot()
