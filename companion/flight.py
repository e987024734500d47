"""FlightCore: the whole brain in one call per tick, the same object in the daemon and the simulator.

    outputs = core.step(now, FlightInputs(mocap=..., imu=...))

Each tick: fuse the sensor samples (in time order) into the estimate; advance the mission
executor (or hold); bring the centre-frame reference to the CoG the controller regulates;
run the controller and mixer; command the fold servo; report telemetry. Pure: it takes
`now` and data and returns data; no clock, no I/O, no threads.

The estimate and the mission speak of the centre frame {F_c} (where the mocap markers are);
the controller (paper §III) regulates the CoG, which moves in {F_c} as the arms fold (eq. 2).
The core converts both ways with the model's r_CoG(α), so folding does not move the body.

FlightCore coordinates; the parts are their own modules: what each command may do in each mode
(`command_table`), the settings (`settings`), the mission bookkeeping (`mission_run`), offboard
setpoints (`offboard`), the fold profile and servo model (`fold_profile`), the CoG frame
(`cog_frame`), the payload monitor (`payload_monitor`), the reference (`reference`), the
failsafe table (`safety`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from operator import attrgetter
from typing import Any, Callable

import numpy as np

from mypy_extensions import mypyc_attr

from companion import vehicle as vm
from companion.vehicle import GRAVITY_M_S2
from companion.command_table import NOOP, RUN, kind_of, subject_of
from companion.command_table import TABLE as COMMANDS
from companion.cog_frame import CogFrame
from companion.control.controller import Controller, make_controller
from companion.control.gains import ControlGains
from companion.control.types import ControlOutput, Setpoint, Vec4
from companion.estimation import Estimate, Estimator
from companion.fold_profile import FoldProfile
from companion.messages import ActuatorCommand, Event, EventKind, ImuSample, LinkStatus, MocapPose, Mode, Vec3
from companion.mission.envelope import Envelope, validate
from companion.mission.executor import ExecutorLimits, MissionCommand
from companion.commands import (ACCEPTED, Abort, Arm, Command, CommandResult, Disarm, Gripper, Hold, Kill, Land,
                                OffboardSetpoint, Resume, SetFold, SetOffboard, StartMission, Takeoff, refused)
from companion.mission.schema import Land as StepLand
from companion.mission.schema import Mission, MissionError
from companion.mission.schema import Takeoff as StepTakeoff
from companion.mission_run import MissionRun
from companion.offboard import FlyableVolume, Offboard
from companion.payload_monitor import PayloadMonitor
from companion.settings import FlightConfig as FlightConfig
from companion.settings import Settings as Settings
from companion.settings import settings_problems as settings_problems
from companion.reference import ReferenceGenerator, ReferenceLimits
from companion.safety import (Action, FailsafeMachine, FailsafeState, Health, arming_checks)

DISARMED, IDLE, TAKEOFF, MISSION, HOLD, LAND, OFFBOARD, DESCEND = (
    Mode.DISARMED, Mode.IDLE, Mode.TAKEOFF, Mode.MISSION, Mode.HOLD, Mode.LAND, Mode.OFFBOARD, Mode.DESCEND)
MODES = tuple(Mode)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class FlightInputs:
    """What arrived since the last tick."""

    mocap: tuple[MocapPose, ...] = ()
    imu: tuple[ImuSample, ...] = ()
    links: LinkStatus = LinkStatus()

    def __init__(
        self, mocap: tuple[MocapPose, ...] = (), imu: tuple[ImuSample, ...] = (), links: LinkStatus = LinkStatus(),
    ) -> None:
        object.__setattr__(self, "mocap", mocap)
        object.__setattr__(self, "imu", imu)
        object.__setattr__(self, "links", links)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False, kw_only=True)
class Telemetry:
    """One tick's view of the flight core, for logs, plots, MAVLink and Zenoh."""

    time_s: float
    mode: str
    armed: bool
    estimate: Estimate
    setpoint_w_m: Vec3
    setpoint_velocity_w_m_s: Vec3
    fold_rad: float  # the core's estimate of the arms' fold (servo model)
    fold_command_rad: float
    step_index: int
    step_kind: str
    phase: str
    mission_finished: bool
    control: ControlOutput | None
    mocap_age_s: float  # since the capture of the newest mocap pose (inf: none yet)
    imu_age_s: float  # since the newest IMU sample (inf: none yet)
    landed: bool = True  # on the ground: disarmed, idle, or touched down
    failsafe: str = "none"  # the action of the active failsafe (companion/safety.py Action names)
    failsafe_reasons: tuple[str, ...] = ()  # every active failsafe trigger, one line each
    battery_v: float = math.nan  # NaN: unknown
    battery_remaining: float = math.nan  # 0–1 from the voltage (NaN: unknown)
    serial_age_s: float = 0.0  # since the newest valid frame from the Arduino
    ground_link_age_s: float = math.inf  # since the newest message from a ground station
    mission_name: str = ""  # the mission flying or paused ("" none)
    mission_id: str = ""  # the id the ground station gave it
    step_count: int = 0  # steps in that mission
    rotor_speed_rad_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # commanded
    failsafe_rules: tuple[str, ...] = ()  # names of the active failsafe rules (companion/safety.py FAILSAFE_RULES)
    target_w_m: Vec3 = (0.0, 0.0, 0.0)  # what the mode asks for, before the reference generator (setpoint_w_m is after)

    def __init__(
        self, *, time_s: float, mode: str, armed: bool, estimate: Estimate, setpoint_w_m: Vec3,
        setpoint_velocity_w_m_s: Vec3, fold_rad: float, fold_command_rad: float, step_index: int, step_kind: str,
        phase: str, mission_finished: bool, control: ControlOutput | None, mocap_age_s: float, imu_age_s: float,
        landed: bool = True, failsafe: str = "none", failsafe_reasons: tuple[str, ...] = (),
        battery_v: float = math.nan, battery_remaining: float = math.nan, serial_age_s: float = 0.0,
        ground_link_age_s: float = math.inf, mission_name: str = "", mission_id: str = "", step_count: int = 0,
        rotor_speed_rad_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
        failsafe_rules: tuple[str, ...] = (), target_w_m: Vec3 = (0.0, 0.0, 0.0),
    ) -> None:
        object.__setattr__(self, "time_s", time_s)
        object.__setattr__(self, "mode", mode)
        object.__setattr__(self, "armed", armed)
        object.__setattr__(self, "estimate", estimate)
        object.__setattr__(self, "setpoint_w_m", setpoint_w_m)
        object.__setattr__(self, "setpoint_velocity_w_m_s", setpoint_velocity_w_m_s)
        object.__setattr__(self, "fold_rad", fold_rad)
        object.__setattr__(self, "fold_command_rad", fold_command_rad)
        object.__setattr__(self, "step_index", step_index)
        object.__setattr__(self, "step_kind", step_kind)
        object.__setattr__(self, "phase", phase)
        object.__setattr__(self, "mission_finished", mission_finished)
        object.__setattr__(self, "control", control)
        object.__setattr__(self, "mocap_age_s", mocap_age_s)
        object.__setattr__(self, "imu_age_s", imu_age_s)
        object.__setattr__(self, "landed", landed)
        object.__setattr__(self, "failsafe", failsafe)
        object.__setattr__(self, "failsafe_reasons", failsafe_reasons)
        object.__setattr__(self, "battery_v", battery_v)
        object.__setattr__(self, "battery_remaining", battery_remaining)
        object.__setattr__(self, "serial_age_s", serial_age_s)
        object.__setattr__(self, "ground_link_age_s", ground_link_age_s)
        object.__setattr__(self, "mission_name", mission_name)
        object.__setattr__(self, "mission_id", mission_id)
        object.__setattr__(self, "step_count", step_count)
        object.__setattr__(self, "rotor_speed_rad_s", rotor_speed_rad_s)
        object.__setattr__(self, "failsafe_rules", failsafe_rules)
        object.__setattr__(self, "target_w_m", target_w_m)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class FlightOutputs:
    actuators: ActuatorCommand
    telemetry: Telemetry
    events: tuple[Event, ...]

    def __init__(self, actuators: ActuatorCommand, telemetry: Telemetry, events: tuple[Event, ...]) -> None:
        object.__setattr__(self, "actuators", actuators)
        object.__setattr__(self, "telemetry", telemetry)
        object.__setattr__(self, "events", events)


# The failsafe table is evaluated at 100 Hz (PX4's commander runs at about that rate): a
# trigger is seen within its delay + 10 ms. A NaN is also acted on at the very tick it appears
# (the motor command is zeroed at once and the table runs).
SAFETY_PERIOD_S = 0.01
FLYABLE_TRACKING_ALLOWANCE_M = 0.05  # the flyable volume's extra inset from the geofence rule's boundary

_TIME_OF = attrgetter("time_s")  # a sample's time: the sort key of `_fuse` (no lambda built and called per sample)

_FAILSAFE_SEVERITY = {Action.WARN: "warning", Action.HOLD: "error", Action.LAND: "critical",
                      Action.DESCEND: "critical", Action.TERMINATE: "emergency"}


def _battery_remaining(voltage_v: float) -> float:
    """Charge left of a 3S LiPo from its voltage, linear between 10.5 V (empty) and 12.6 V (full); NaN unknown."""
    if not math.isfinite(voltage_v):
        return math.nan
    share = (voltage_v - 10.5) / 2.1
    share = share if share > 0.0 else 0.0  # max(0.0, share) and min(1.0, share) as conditionals (below)
    return share if share < 1.0 else 1.0


@mypyc_attr(serializable=True)
class FlightCore:
    """The vehicle's brain. See the module docstring."""

    def __init__(self, params: vm.VehicleParams, gains: ControlGains | None = None,
                 config: FlightConfig = FlightConfig()) -> None:
        self.reference = ReferenceGenerator(ReferenceLimits(1.0, 1.0, 1.0, 1.0))  # limits set by _build
        self._build(params, gains if gains is not None else ControlGains(), config)
        self._pending_gains: ControlGains | None = None
        self._now = 0.0
        self._events: list[Event] = []
        self._start_afresh()

    def _start_afresh(self) -> None:
        """The state of a core that has just started, disarmed, from its settings: a new estimator,
        failsafe machine and reference, and nothing flown (at start, and on `reboot`)."""
        self.estimator = Estimator(self.config.estimator)
        self.failsafes = FailsafeMachine()
        self.reference = ReferenceGenerator(self.reference.limits)
        frame = self.params.frame
        self.mode = DISARMED
        self.missions = MissionRun()
        self._hold_w_m: Vec3 = (0.0, 0.0, 0.0)
        self._yaw_sp = 0.0
        self._held = Setpoint(self._hold_w_m, yaw_rad=self._yaw_sp)  # the hold setpoint last flown (`_setpoint`)
        self.fold = FoldProfile(frame.fold_min_rad)
        self._last_pose_s = -math.inf
        self._last_imu_s = -math.inf
        self._last_now: float | None = None
        self._links = LinkStatus()
        self._board_restarts_at_arm = 0  # the board's restart count when the vehicle armed
        self.offboard = Offboard()
        self._failsafe = FailsafeState(Action.NONE, (), (), ())
        self._next_safety_s = -math.inf
        self._yaw_cmd = 0.0
        self._descend_z = 0.0
        self._touchdown_since: float | None = None
        self.payload = PayloadMonitor()
        self._finite = True
        self._saturated_since: float | None = None
        self._mass_estimate = self.params.mass_kg
        self._finite_out = True

    def _build(self, params: vm.VehicleParams, gains: ControlGains, config: FlightConfig,
               controller: Controller | None = None) -> None:
        """Everything derived from the settings (at start, and when a parameter changes);
        `controller`: keep this one (and its adaptive state) instead of building a new one."""
        self.params, self.gains, self.config = params, gains, config
        self.controller = controller if controller is not None else make_controller(config.controller, params, gains)
        frame = params.frame
        limits = ReferenceLimits(config.max_speed_m_s, config.max_vertical_speed_m_s, config.max_accel_m_s2,
                                 config.max_jerk_m_s3)
        self.reference.limits = limits  # keeps its state: a limit set in flight applies from the next tick
        self.cog_frame = CogFrame(params, config.regulated_point_above_cog_m)
        self._slew = vm.fold_rate_max_rad_s(params)
        self._gripper_closed_rad = frame.fold_max_rad - math.radians(1.0)  # the payload monitor's "gripper closed"
        # Missions must keep the geofence failsafe's margin from the walls and the ceiling (the
        # floor is no wall): the flyable volume is the fence less `safety.geofence_margin_m` and a
        # tracking allowance, so that hovering at its edge keeps the stopping point inside the rule's
        # boundary (an offboard target clipped to the bare margin tripped the geofence hold).
        m = config.safety.geofence_margin_m + FLYABLE_TRACKING_ALLOWANCE_M
        lo, hi = config.geofence_min_w_m, config.geofence_max_w_m
        self.flyable_min_w_m: Vec3 = (lo[0] + m, lo[1] + m, lo[2])
        self.flyable_max_w_m: Vec3 = (hi[0] - m, hi[1] - m, hi[2] - m)
        self.flyable = FlyableVolume(self.flyable_min_w_m, self.flyable_max_w_m, m, config.max_speed_m_s,
                                     config.max_vertical_speed_m_s)
        self.envelope = Envelope(
            geofence_min_w_m=self.flyable_min_w_m, geofence_max_w_m=self.flyable_max_w_m,
            max_speed_m_s=config.max_speed_m_s, max_accel_m_s2=config.max_accel_m_s2,
            max_vertical_speed_m_s=config.max_vertical_speed_m_s,
            fold_min_rad=frame.fold_min_rad, fold_max_rad=frame.fold_max_rad,
            servo_max_rad=params.servo.servo_max_rad, max_fold_rate_rad_s=self._slew,
            width_stretched_m=vm.overall_width_m(params, frame.fold_min_rad),
            width_folded_m=vm.overall_width_m(params, frame.fold_max_rad),
            gap_margin_m=config.gap_margin_m, min_altitude_m=config.geofence_min_w_m[2],
            fold_allowed=config.fold_allowed)
        lowest = float(np.min(vm.frame_points_c_m(params, frame.fold_min_rad)[:, 2]))
        self.limits = ExecutorLimits(
            fold_min_rad=frame.fold_min_rad, fold_max_rad=frame.fold_max_rad,
            servo_max_rad=params.servo.servo_max_rad,
            width_stretched_m=self.envelope.width_stretched_m,
            grasp_clearance_m=frame.body_height_m / 2.0 + config.grasp_gap_m,
            landed_height_m=-lowest, gap_margin_m=config.gap_margin_m)
        self._settings_problems = settings_problems(Settings(gains, config, params))

    # --- settings (parameters) ---------------------------------------------------------------

    @property
    def settings(self) -> Settings:
        return Settings(self._pending_gains or self.gains, self.config, self.params)

    def apply_settings(self, now: float, settings: Settings) -> CommandResult:
        """Apply new settings at this tick boundary, where it is safe.

        The vehicle model, the controller's kind and the estimator only change while disarmed
        (they rebuild the controller). Gains change on the ground at once; set in flight they
        wait for the landing (a gain swap resets the adaptive estimates, which must not happen
        mid-manoeuvre). Limits and failsafe thresholds apply at the next tick.
        """
        problems = settings_problems(settings)
        if problems:
            return refused(*problems)
        on_ground = self.mode in (DISARMED, IDLE)
        structural = (settings.vehicle != self.params or settings.flight.controller != self.config.controller
                      or settings.flight.estimator != self.config.estimator)
        if structural and self.mode != DISARMED:
            return refused("the vehicle model, the controller and the estimator change only while disarmed")
        if structural:
            self.estimator = Estimator(settings.flight.estimator) if settings.flight.estimator != self.config.estimator else self.estimator
            self._build(settings.vehicle, settings.gains, settings.flight)
            self._pending_gains = None
            return ACCEPTED
        gains_changed = settings.gains != (self._pending_gains or self.gains)
        self._build_limits(settings.flight)
        if gains_changed:
            if on_ground:
                self.gains = settings.gains
                self.controller = make_controller(self.config.controller, self.params, settings.gains)
                self._pending_gains = None
            else:
                self._pending_gains = settings.gains
                self._event("notice", "new controller gains take effect after landing")
                return CommandResult(True, ("new controller gains take effect after landing",))
        return ACCEPTED

    def _build_limits(self, config: FlightConfig) -> None:
        if config != self.config:
            self._build(self.params, self.gains, config, self.controller)

    # --- commands ------------------------------------------------------------------------

    @property
    def mission(self) -> Mission | None:
        """The mission flying or paused (None: none), read-only: what a ground tool downloads."""
        return self.missions.mission

    def check_mission(self, mission: Mission) -> list[MissionError]:
        """Every reason this vehicle cannot fly `mission` here (empty: it can)."""
        return validate(mission, self.envelope)

    def arming_report(self, now: float) -> tuple[str, ...]:
        """Every failing arming check's reason (companion/safety.py); empty: ready to arm."""
        reasons = arming_checks(self.health(now), self.config.safety)
        if self._failsafe.active:
            reasons += tuple(f"failsafe active: {r}" for r in self._failsafe.active)
        return reasons

    def reboot(self, now: float, why: str) -> CommandResult:
        """Start the core afresh from its current settings (new estimator, controller and failsafe
        state), keeping the object every shell refers to. Disarmed only."""
        if self.mode != DISARMED:
            return refused("armed: disarm first")
        if self._pending_gains is not None:
            self.gains, self._pending_gains = self._pending_gains, None
        self.controller = make_controller(self.config.controller, self.params, self.gains)
        self._start_afresh()
        self._now = now
        self._event("notice", f"flight core restarted: {why}")
        return ACCEPTED

    def notify(self, severity: str, text: str) -> None:
        """Queue an event from the shell (a restart, a link problem) so every ground tool sees it."""
        self._event(severity, text)

    def _event(self, severity: str, text: str, kind: str = "", subject: str = "") -> None:
        self._events.append(Event(self._now, severity, text, kind, subject))

    def _refuse(self, what: str, *reasons: str) -> CommandResult:
        self._event("warning", f"{what} refused: {'; '.join(reasons)}", EventKind.REFUSED, what)
        return refused(*reasons)

    def _flying_blocked(self) -> tuple[str, ...]:
        """Reasons a flying command (take off, mission, resume, offboard) must wait."""
        if self._failsafe.action >= Action.HOLD:
            return tuple(f"failsafe active: {r}" for r in self._failsafe.active)
        return ()

    def command(self, now: float, cmd: Command) -> CommandResult:
        """Carry out one command (companion/commands.py) at `now`; never raises.

        A refused command changes nothing, and its reasons are also an event (so every ground
        tool sees why). What each command may do in each mode: deploy/SAFETY.md.
        """
        self._now = now
        try:
            return self._command(now, cmd)
        except Exception as exc:  # a bug must not take the loop down; it is reported, not hidden
            return self._refuse(type(cmd).__name__, f"internal error: {exc!r}")

    def _command(self, now: float, cmd: Command) -> CommandResult:
        """One command through the mode × command table (companion/command_table.py)."""
        rule = COMMANDS.get(kind_of(cmd))
        if rule is None:
            return refused(f"unknown command {type(cmd).__name__}")
        what = subject_of(cmd, rule)
        if rule.check:
            check: Callable[[Any], tuple[str, ...]] = getattr(self, rule.check)
            problems = check(cmd)
            if problems:
                return self._refuse(what, *problems)
        cell = rule.cell(self.mode)
        if cell == NOOP:
            return ACCEPTED
        if cell != RUN:
            return self._refuse(what, cell)
        if rule.flies:
            blocked = self._flying_blocked()
            if blocked:
                return self._refuse(what, *blocked)
        handler: Callable[[float, Any], CommandResult] = getattr(self, rule.handler)
        return handler(now, cmd)

    # The table's handlers: each runs only in a mode where its row says RUN (and, for a row that
    # flies, with no failsafe at hold or above active).

    def _kill(self, now: float, cmd: Kill) -> CommandResult:
        self._disarm("critical", "killed: motors stopped by command")
        return ACCEPTED

    def _arm(self, now: float, cmd: Arm) -> CommandResult:
        reasons = self.arming_report(now)
        if reasons:
            return self._refuse("arming", *reasons)
        self.mode = IDLE
        self._board_restarts_at_arm = self._links.board_restarts
        self.controller.reset()
        self._hold_w_m = self.estimator.estimate().position_w_m
        self._yaw_sp = self._yaw_now()
        self._event("info", "armed", EventKind.ARMED)
        return ACCEPTED

    def _disarm_command(self, now: float, cmd: Disarm) -> CommandResult:
        self._disarm("info", "disarmed")
        return ACCEPTED

    def _takeoff(self, now: float, cmd: Takeoff) -> CommandResult:
        mission = Mission("takeoff", (StepTakeoff(cmd.altitude_m, speed_m_s=0.5),))
        errors = self.check_mission(mission)
        if errors:
            return self._refuse("takeoff", *(e.message for e in errors))
        self._run(now, mission, TAKEOFF)
        self._event("info", f"taking off to {cmd.altitude_m:.2f} m")
        return ACCEPTED

    def _mission_problems(self, cmd: StartMission) -> tuple[str, ...]:
        """Every reason the mission does not fit here (none: it was checked against this envelope)."""
        if cmd.checked_against is self.envelope:
            return ()
        return tuple(str(e) for e in self.check_mission(cmd.mission))

    def _start_mission(self, now: float, cmd: StartMission) -> CommandResult:
        mission = cmd.mission
        self._run(now, mission, MISSION)
        self.missions.adopt(mission, cmd.mission_id)
        self._event("info", f"mission '{mission.name}' started", EventKind.MISSION_STARTED, mission.name)
        return ACCEPTED

    def _hold_command(self, now: float, cmd: Hold) -> CommandResult:
        self._hold(now, "holding")
        return ACCEPTED

    def _resume(self, now: float, cmd: Resume) -> CommandResult:
        run = self.missions
        if run.mission is None or not run.paused:
            return self._refuse("resume", "no paused mission")
        at = run.resume(now, self.limits, self._hold_w_m, self._yaw_sp, self.fold.command_rad)
        self.mode = MISSION
        self._event("info", f"mission '{run.mission.name}' resumed at step {at + 1}")
        return ACCEPTED

    def _land_command(self, now: float, cmd: Land) -> CommandResult:
        self.missions.forget()
        self._land(now)
        return ACCEPTED

    def _abort(self, now: float, cmd: Abort) -> CommandResult:
        if self.mode == IDLE:
            self._disarm("info", "aborted on the ground: disarmed")
            return ACCEPTED
        mission = self.missions.mission
        if mission is not None:
            self._event("warning", f"mission '{mission.name}' aborted", EventKind.MISSION_ENDED, mission.name)
        return self._land_command(now, Land())

    def _fold_problems(self, cmd: SetFold) -> tuple[str, ...]:
        frame = self.params.frame
        if not (math.isfinite(cmd.fold_rad) and frame.fold_min_rad - 1e-9 <= cmd.fold_rad <= frame.fold_max_rad + 1e-9):
            return (f"fold angle must be within {math.degrees(frame.fold_min_rad):.0f}–"
                    f"{math.degrees(frame.fold_max_rad):.0f}°",)
        if cmd.rate_rad_s is not None and not (math.isfinite(cmd.rate_rad_s) and cmd.rate_rad_s > 0.0):
            return ("fold rate must be positive",)
        return ()

    def _fold_command(self, now: float, cmd: SetFold | Gripper) -> CommandResult:
        frame = self.params.frame
        if isinstance(cmd, Gripper):
            target, rate = (frame.fold_max_rad if cmd.close else frame.fold_min_rad), None
        else:
            target, rate = cmd.fold_rad, cmd.rate_rad_s
        self.fold.aim(target, rate)
        if isinstance(cmd, Gripper):  # closing on an object: track the payload from the estimate now
            self.payload.start(self._mass_estimate if cmd.close else None)
        self._event("info", f"folding to {math.degrees(target):.0f}°" if not isinstance(cmd, Gripper)
                    else ("closing the gripper" if cmd.close else "opening the gripper"))
        return ACCEPTED

    def _offboard_on(self, now: float, cmd: SetOffboard) -> CommandResult:
        timeout = self.config.safety.offboard_timeout_s
        if self.offboard.setpoint is None or now - self.offboard.time_s > timeout:
            return self._refuse("offboard", f"send setpoints first (none in the last {timeout:g} s)")
        self.missions.stop()
        self.missions.forget()
        self.mode = OFFBOARD
        self._event("info", "offboard control")
        return ACCEPTED

    def _offboard_off(self, now: float, cmd: SetOffboard) -> CommandResult:
        self._hold(now, "offboard ended: holding")
        return ACCEPTED

    def _offboard_setpoint(self, now: float, cmd: OffboardSetpoint) -> CommandResult:
        """Keep an offboard setpoint (companion/offboard.py: clipped to the flyable volume and the
        speed limits, the client told once; only a non-finite one is refused)."""
        return self.offboard.take(now, cmd, yaw_rad=self._yaw_sp, reference_w_m=self.reference.position_w_m,
                                  volume=self.flyable, notify=self._event)

    def _run(self, now: float, mission: Mission, mode: Mode) -> None:
        self.missions.fly(now, mission, self.limits, self._hold_w_m, self._yaw_sp, self.fold.command_rad)
        self.mode = mode

    def _land(self, now: float) -> None:
        speed = self.config.safety.land_speed_m_s
        self._run(now, Mission("land", (StepLand(speed_m_s=speed),)), LAND)
        self._event("info", "landing")

    def _leave_mission(self) -> None:
        """Stop the executor; a running mission is remembered at its step for Resume."""
        if self.mode == MISSION:
            self.missions.pause()
        self.missions.stop()

    def _hold(self, now: float, text: str) -> None:
        self._leave_mission()
        if self.mode != HOLD:  # hold where the reference can stop, not where it was told to go
            self._hold_w_m = self.reference.stopping_point_w_m()
        self.mode = HOLD
        self._event("info", text)

    def _disarm(self, severity: str, text: str, kind: str = EventKind.DISARMED) -> None:
        self.mode = DISARMED
        run = self.missions
        run.stop()
        if run.mission is not None and not run.paused and severity != "info":
            self._event("warning", f"mission '{run.mission.name}' ended: {text}", EventKind.MISSION_ENDED, run.mission.name)
        run.forget()
        self._touchdown_since = None
        self.payload.start(None)
        if self._pending_gains is not None:
            self.gains, self._pending_gains = self._pending_gains, None
            self.controller = make_controller(self.config.controller, self.params, self.gains)
            self._event("info", "new controller gains applied")
        self._event(severity, text, kind)

    # --- the tick ----------------------------------------------------------------------

    def _yaw_now(self) -> float:
        w, x, y, z = self.estimator.estimate().attitude_wxyz
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    def health(self, now: float) -> Health:
        """What the arming checks and failsafes see now (companion/safety.py Health)."""
        return self._health(now, self.estimator.estimate())

    def _health(self, now: float, est: Estimate) -> Health:
        """`health` from `est`, the estimator's estimate now (the tick's, already built)."""
        links = self._links
        qw, qx, qy, qz = est.attitude_wxyz
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)
        cos_tilt = cos_tilt if cos_tilt < 1.0 else 1.0
        tilt = math.acos(cos_tilt if cos_tilt > -1.0 else -1.0)
        v = est.velocity_w_m_s
        fold_error = math.nan
        if links.servo_feedback_rad is not None and math.isfinite(links.servo_feedback_rad):
            fold_error = vm.fold_from_servo(self.params, links.servo_feedback_rad) - self.fold.fold_rad
        innovation = est.last_innovation_m if math.isfinite(est.last_innovation_m) else 0.0
        mode = self.mode
        config = self.config
        return Health(
            time_s=now, armed=mode != DISARMED, in_air=mode not in (DISARMED, IDLE), mode=mode,
            mocap_age_s=now - self._last_pose_s, mocap_jumps=self.estimator.jumps_in_a_row,
            imu_age_s=now - self._last_imu_s, serial_age_s=links.serial_age_s,
            watchdog_tripped=links.arduino_watchdog_tripped, estimator_converged=est.converged,
            position_error_m=innovation, attitude_error_rad=est.last_attitude_innovation_rad,
            speed_m_s=math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]), tilt_rad=tilt,
            position_w_m=est.position_w_m, geofence_min_w_m=config.geofence_min_w_m,
            geofence_max_w_m=config.geofence_max_w_m, battery_v=links.battery_v,
            ground_link_age_s=links.ground_link_age_s, ground_link_seen=links.ground_link_seen,
            offboard=mode == OFFBOARD, offboard_age_s=now - self.offboard.time_s, fold_error_rad=fold_error,
            payload_kg=self.payload.payload_kg(), mass_drop_kg=self.payload.drop_kg(),
            saturated=self._saturated_since is not None, finite=self._finite,
            autonomous=mode in (MISSION, TAKEOFF, LAND, DESCEND), settings_problems=self._settings_problems,
            velocity_w_m_s=v, board_restarted=mode != DISARMED and links.board_restarts > self._board_restarts_at_arm,
            mocap_inconsistent_share=self.estimator.inconsistent_share,
            payload_resolution_kg=self.controller.law.mass_resolution_kg)

    def _react(self, now: float, state: FailsafeState, est: Estimate) -> None:
        """Fly the failsafe action that was just raised (never a lower one than is being flown)."""
        action = state.action
        if action <= Action.WARN:
            return
        if action == Action.TERMINATE:
            self._disarm("emergency", f"failsafe: {state.active[0]}: motors off")
            return
        if self.mode == IDLE:
            if action >= Action.LAND:
                self._disarm("critical", f"failsafe on the ground: {state.active[0]}: disarmed")
            return
        if self.mode == DISARMED:
            return
        if action == Action.DESCEND:
            if self.mode != DESCEND:
                self._leave_mission()
                self.mode = DESCEND
                self._descend_z = est.position_w_m[2]
                self._touchdown_since = None
            return
        if action == Action.LAND:
            if self.mode not in (LAND, DESCEND):
                self._leave_mission()
                self._land(now)
            return
        if self.mode not in (HOLD, LAND, DESCEND):  # HOLD
            self._hold(now, "failsafe: holding")
        if "geofence" in state.names:
            lo, hi, m = self.config.geofence_min_w_m, self.config.geofence_max_w_m, self.config.safety.geofence_margin_m
            p = self.reference.stopping_point_w_m()
            self._hold_w_m = tuple(min(max(p[k], lo[k] + m), hi[k] - m) for k in range(3))  # type: ignore[assignment]

    def step(self, now: float, inputs: FlightInputs) -> FlightOutputs:
        """One tick: fuse, failsafes, the setpoint, the reference, the fold, the controller, telemetry."""
        # Clamps on the tick's path are conditionals with the exact semantics of min and max (the
        # second argument when it compares less, or greater, else the first): a builtin min or max
        # of two floats costs ~1 300 instructions, the comparison ~130 (callgrind, Python 3.11).
        dt = 0.0
        if self._last_now is not None:
            dt = now - self._last_now
            dt = 0.1 if 0.1 < dt else dt
            dt = dt if dt > 0.0 else 0.0
        self._last_now = now
        self._now = now
        self._links = inputs.links
        est = self._fuse(inputs)
        fs = self._safety(now, est)
        mode = self.mode  # the mode this tick's setpoint was flown in
        command, setpoint = self._setpoint(now, dt, est)
        target = setpoint.position_w_m
        if self.mode in (DISARMED, IDLE):
            self._yaw_cmd = self._yaw_now()
            self.reference.reset(est.position_w_m)
        else:
            # Every setpoint, whatever asked for it, reaches the controller through the reference
            # generator: within the speed, acceleration and jerk limits (companion/reference.py).
            setpoint = self._limit_yaw(dt, self.reference.update(dt, setpoint))
        self._step_fold(now, dt, fs)
        control, rotors, armed = self._control(now, est, setpoint, command)
        actuators = ActuatorCommand(rotors, vm.servo_from_fold(self.params, self.fold.command_rad), armed)
        telemetry = self._telemetry(now, est, fs, setpoint, target, command, mode, control, rotors, armed)
        events, self._events = tuple(self._events), []
        return FlightOutputs(actuators, telemetry, events)

    def _fuse(self, inputs: FlightInputs) -> Estimate:
        """The samples that arrived, in time order, into the estimate."""
        estimator = self.estimator
        if inputs.mocap:
            t = inputs.mocap[-1].time_s
            self._last_pose_s = t if t > self._last_pose_s else self._last_pose_s
        if inputs.imu:
            t = inputs.imu[-1].time_s
            self._last_imu_s = t if t > self._last_imu_s else self._last_imu_s
        samples = sorted(inputs.mocap + inputs.imu, key=_TIME_OF) if inputs.mocap else inputs.imu
        for sample in samples:
            if isinstance(sample, MocapPose):
                estimator.correct(sample)
            else:
                estimator.predict(sample)
        if self.mode == DISARMED and estimator.jumps_in_a_row >= 100:
            # On the ground the motion capture has moved for good (re-zeroed, the body redefined):
            # start over from it rather than refuse to arm forever.
            estimator.reset()
            self._event("warning", "motion capture moved by more than the gate for 1 s: estimator restarted from it")
        est = estimator.estimate()
        p, v, q = est.position_w_m, est.velocity_w_m_s, est.attitude_wxyz
        self._finite = math.isfinite(p[0] + p[1] + p[2] + v[0] + v[1] + v[2] + q[0] + q[1] + q[2] + q[3]) and self._finite_out
        return est

    def _safety(self, now: float, est: Estimate) -> FailsafeState:
        """The failsafe table at SAFETY_PERIOD_S (at once on a NaN); what it raised is flown now."""
        if now >= self._next_safety_s or not self._finite:
            self._next_safety_s = now + SAFETY_PERIOD_S - 1e-9
            fs = self._failsafe = self.failsafes.update(self._health(now, est), self.config.safety)
        else:
            fs = self._failsafe
            fs = self._failsafe = FailsafeState(fs.action, fs.active, (), (), fs.names) if fs.raised or fs.cleared else fs
        if fs.raised or fs.cleared:
            for (action, reason), name in zip(fs.raised, fs.raised_names):
                self._event(_FAILSAFE_SEVERITY[action], f"failsafe: {reason}: {action.label}", EventKind.FAILSAFE, name)
            for name in fs.cleared:
                self._event("notice", f"failsafe cleared: {name}", EventKind.FAILSAFE_CLEARED, name)
            if "estimator_diverged" in fs.raised_names and now - self._last_pose_s <= self.config.safety.mocap_timeout_s:
                # PX4's EKF resets a state whose innovations fail: restart from the next pose.
                self.estimator.reset()
                self._event("warning", "estimator restarted from the motion capture")
            if fs.raised:
                self._react(now, fs, est)
        return fs

    def _setpoint(self, now: float, dt: float, est: Estimate) -> tuple[MissionCommand | None, Setpoint]:
        """This tick's setpoint in the current mode: the mission executor's, the offboard program's,
        the blind descent's, or the hold point."""
        p = est.position_w_m
        mode = self.mode
        executor = self.missions.executor
        if mode in (MISSION, TAKEOFF, LAND) and executor is not None:
            command = executor.update(now, p, est.velocity_w_m_s, self.fold.fold_rad)
            self._follow_mission(mode, command)
            return command, command.setpoint
        if mode == OFFBOARD and self.offboard.setpoint is not None:
            setpoint = self.offboard.target(dt, reference_w_m=self.reference.position_w_m, limits=self.reference.limits,
                                            volume=self.flyable, notify=self._event)
            self._yaw_sp = setpoint.yaw_rad
        elif mode == DESCEND:
            rate = self.config.safety.descend_speed_m_s
            self._descend_z -= rate * dt
            setpoint = Setpoint((p[0], p[1], self._descend_z), (0.0, 0.0, -rate), yaw_rad=self._yaw_sp)
        else:
            if mode == IDLE:
                self._yaw_sp = self._yaw_now()
            # The last hold setpoint while its point and heading are the same objects (a frozen
            # dataclass costs ~1 700 instructions a field to build).
            held = self._held
            if held.position_w_m is not self._hold_w_m or held.yaw_rad is not self._yaw_sp:
                held = self._held = Setpoint(self._hold_w_m, yaw_rad=self._yaw_sp)
            return None, held
        self._hold_w_m = setpoint.position_w_m
        return None, setpoint

    def _follow_mission(self, mode: Mode, command: MissionCommand) -> None:
        """The mission executor's step: its fold, its progress events, its end."""
        self._yaw_sp = command.setpoint.yaw_rad
        run = self.missions
        progress = run.follow(command)
        if mode == MISSION:
            self.fold.aim(command.fold_rad, command.fold_rate_rad_s)
            if progress:
                self._event("info", progress)
        self._hold_w_m = command.setpoint.position_w_m
        if command.finished:
            run.stop()
            self.mode = HOLD
            if mode == MISSION and run.mission is not None:
                self._event("info", f"mission '{run.mission.name}' complete", EventKind.MISSION_COMPLETE,
                            run.mission.name)
                run.forget()
            elif mode == TAKEOFF:
                self._event("info", "takeoff complete: holding")

    def _step_fold(self, now: float, dt: float, fs: FailsafeState) -> None:
        """The fold command and the servo model, kept within reach of the servo's feedback."""
        fold = self.fold
        feedback = self._links.servo_feedback_rad
        if feedback is not None and math.isfinite(feedback):
            fold.bound_by_feedback(now, vm.fold_from_servo(self.params, feedback))
        if feedback is not None and "fold_servo" in fs.names:
            # The servo does not follow: believe its feedback, so the mixer and the CoG use the real
            # geometry, and stop pushing it (it may be jammed on something).
            fold.stop_at(vm.fold_from_servo(self.params, feedback))
        moving_before = fold.moving
        fold.advance(dt, self.config.default_fold_rate_rad_s, self.config.fold_accel_rad_s2, self._slew)
        if moving_before and not fold.moving:
            self._event("info", f"fold at {math.degrees(fold.target_rad):.0f}°")

    def _control(self, now: float, est: Estimate, setpoint: Setpoint,
                 command: MissionCommand | None) -> tuple[ControlOutput | None, Vec4, bool]:
        """The controller and mixer in the air (idle or stopped rotors on the ground), the touchdown
        detector, and no NaN to the wire: (control, rotor speeds, armed)."""
        control = None
        if self.mode in (DISARMED, IDLE):
            speed = 0.0 if self.mode == DISARMED else self.params.rotor.omega_idle_rad_s
            rotors: Vec4 = (speed, speed, speed, speed)
            armed = self.mode == IDLE
            self._saturated_since = None
        else:
            fold = self.fold
            state, cog_setpoint = self.cog_frame.to_cog(est, setpoint, fold.fold_rad, fold.command_rate_rad_s,
                                                        fold.command_accel_rad_s2)
            control = self.controller.update(now, state, cog_setpoint, fold.fold_rad)
            rotors = control.rotor_speed_rad_s
            armed = True
            self._track_flight(now, control, est, command is not None and command.step_kind == "grasp")
            if (self.mode in (LAND, DESCEND) or (command is not None and command.step_kind == "land")) \
                    and self._land_detect(now, control, est, setpoint):
                if self.mode != DESCEND:
                    self._disarm("info", "landed", EventKind.LANDED)
                else:
                    self._disarm("info", "touched down (blind descent): disarmed", EventKind.TOUCHED_DOWN)
                rotors = (0.0, 0.0, 0.0, 0.0)
                armed = False
        self._finite_out = math.isfinite(rotors[0] + rotors[1] + rotors[2] + rotors[3])
        if not self._finite_out:  # never send a NaN down the wire; the failsafe terminates next tick
            rotors = (0.0, 0.0, 0.0, 0.0)
        return control, rotors, armed

    def _telemetry(self, now: float, est: Estimate, fs: FailsafeState, setpoint: Setpoint, target: Vec3,
                   command: MissionCommand | None, mode: Mode, control: ControlOutput | None, rotors: Vec4,
                   armed: bool) -> Telemetry:
        """This tick's Telemetry (`mode`: the mode its setpoint was flown in)."""
        links = self._links
        mission = self.missions.mission
        if command is not None and mode == MISSION:
            step_index, step_kind, phase, finished = (self.missions.step_of(command), command.step_kind,
                                                      command.phase, command.finished)
        elif command is not None:
            step_index, step_kind, phase, finished = -1, self.mode, command.phase, command.finished
        else:
            step_index, step_kind, phase, finished = -1, self.mode, self.mode, False
        return Telemetry(
            time_s=now, mode=self.mode, armed=armed, estimate=est, setpoint_w_m=setpoint.position_w_m,
            setpoint_velocity_w_m_s=setpoint.velocity_w_m_s, fold_rad=self.fold.fold_rad,
            fold_command_rad=self.fold.command_rad, step_index=step_index, step_kind=step_kind, phase=phase,
            mission_finished=finished, control=control, mocap_age_s=now - self._last_pose_s,
            imu_age_s=now - self._last_imu_s, landed=self.mode in (DISARMED, IDLE), failsafe=fs.action.label,
            failsafe_reasons=fs.active, battery_v=links.battery_v, battery_remaining=_battery_remaining(links.battery_v),
            serial_age_s=links.serial_age_s, ground_link_age_s=links.ground_link_age_s,
            mission_name=mission.name if mission is not None else "",
            mission_id=self.missions.mission_id if mission is not None else "",
            step_count=len(mission.steps) if mission is not None else 0, rotor_speed_rad_s=rotors,
            failsafe_rules=fs.names, target_w_m=target)

    def _track_flight(self, now: float, control: ControlOutput, est: Estimate, grasping: bool) -> None:
        """Saturation time and the payload's mass (for the failsafes; companion/payload_monitor.py)."""
        if control.saturated:
            if self._saturated_since is None:
                self._saturated_since = now
        else:
            self._saturated_since = None
        mass = self._mass_estimate = control.mass_estimate_kg
        gripper_closed = self.fold.command_rad >= self._gripper_closed_rad
        self.payload.update(now, mass, gripper_closed=gripper_closed, grasping=grasping, adapting=control.adapting)

    def _limit_yaw(self, dt: float, setpoint: Setpoint) -> Setpoint:
        """The heading reference turns toward the setpoint's at `max_yaw_rate_rad_s` at most: a
        mission may ask for a new heading in one step (a gap's normal), the vehicle must not."""
        error = math.remainder(setpoint.yaw_rad - self._yaw_cmd, math.tau)
        step = self.config.max_yaw_rate_rad_s * dt
        if abs(error) <= step:
            self._yaw_cmd = setpoint.yaw_rad
            return setpoint
        self._yaw_cmd = math.remainder(self._yaw_cmd + math.copysign(step, error), math.tau)
        return replace(setpoint, yaw_rad=self._yaw_cmd,
                       yaw_rate_rad_s=math.copysign(self.config.max_yaw_rate_rad_s, error))

    def _land_detect(self, now: float, control: ControlOutput, est: Estimate, setpoint: Setpoint) -> bool:
        """Touchdown, PX4-style (its land detector: no vertical motion while commanded down, or low
        thrust): commanded down but no longer descending, or the thrust well below the weight, while not
        moving vertically, near the floor, for `touchdown_confirm_s` (the `touchdown_*` thresholds of
        SafetyConfig). Then the motors stop at once: a controller left pushing against the floor winds
        up its integrators and can flip the vehicle."""
        s = self.config.safety
        vz = est.velocity_w_m_s[2]
        weight = self.params.mass_kg * GRAVITY_M_S2
        stopped = vz > -s.touchdown_descent_m_s and setpoint.velocity_w_m_s[2] < -s.touchdown_command_m_s
        light = sum(control.rotor_thrust_n) < s.touchdown_thrust_fraction * weight and abs(vz) < s.touchdown_still_m_s
        near_floor = self.mode == DESCEND or est.position_w_m[2] <= self.limits.landed_height_m + s.touchdown_height_m
        if (stopped or light) and near_floor:
            if self._touchdown_since is None:
                self._touchdown_since = now
            return now - self._touchdown_since >= s.touchdown_confirm_s
        self._touchdown_since = None
        return False
