"""FlightCore: the whole brain in one call per tick, the same object in the daemon and the simulator.

    outputs = core.step(now, FlightInputs(mocap=..., imu=...))

Each tick: fuse the sensor samples (in time order) into the estimate; advance the mission
executor (or hold); bring the centre-frame reference to the CoG the controller regulates;
run the controller and mixer; command the fold servo; report telemetry. Pure: it takes
`now` and data and returns data; no clock, no I/O, no threads.

The estimate and the mission speak of the centre frame {F_c} (where the mocap markers are);
the controller (paper §III) regulates the CoG, which moves in {F_c} as the arms fold (eq. 2).
The core converts both ways with the model's r_CoG(α), so folding does not move the body.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from companion import vehicle as vm
from companion.control.controller import make_controller
from companion.control.gains import ControlGains
from companion.control.types import ControlOutput, Setpoint, VehicleState
from companion.estimation import Estimate, Estimator, EstimatorConfig
from companion.messages import ActuatorCommand, ImuSample, MocapPose, Vec3
from companion.mission.envelope import Envelope, validate
from companion.mission.executor import ExecutorLimits, MissionCommand, MissionExecutor
from companion.mission.schema import Mission, MissionError

DISARMED, IDLE, MISSION, HOLD = "disarmed", "idle", "mission", "hold"


@dataclass(frozen=True, slots=True)
class FlightConfig:
    """The flight core's settings: controller, site and envelope."""

    controller: str = "asmc"
    geofence_min_w_m: Vec3 = (-3.0, -3.0, 0.0)
    geofence_max_w_m: Vec3 = (3.0, 3.0, 2.5)
    max_speed_m_s: float = 2.0
    max_accel_m_s2: float = 3.0
    max_vertical_speed_m_s: float = 1.0
    gap_margin_m: float = 0.03  # the least total clearance allowed through a gap
    fold_allowed: bool = True
    default_fold_rate_rad_s: float = math.radians(140.0)  # a morph without a rate: the whole fold in ~0.7 s
    fold_accel_rad_s2: float = math.radians(700.0)  # the fold command's acceleration limit
    grasp_gap_m: float = 0.0175  # between the body's bottom and an object's top when the gripper closes
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)


@dataclass(frozen=True, slots=True)
class FlightInputs:
    """What arrived since the last tick."""

    mocap: tuple[MocapPose, ...] = ()
    imu: tuple[ImuSample, ...] = ()


@dataclass(frozen=True, slots=True)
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


@dataclass(frozen=True, slots=True)
class FlightOutputs:
    actuators: ActuatorCommand
    telemetry: Telemetry
    events: tuple[str, ...]


@functools.lru_cache(maxsize=8)
def _cog_heights(params: vm.VehicleParams) -> tuple[float, ...]:
    """Height of the CoG in {F_c} (eq. 2) on a 1° fold grid."""
    frame = params.frame
    return tuple(float(vm.mass_properties(params, float(a)).cog_c_m[2])
                 for a in np.linspace(frame.fold_min_rad, frame.fold_max_rad, 71))


class FlightCore:
    """The vehicle's brain. See the module docstring."""

    def __init__(self, params: vm.VehicleParams, gains: ControlGains | None = None,
                 config: FlightConfig = FlightConfig()) -> None:
        self.params = params
        self.config = config
        self.estimator = Estimator(config.estimator)
        self.controller = make_controller(config.controller, params, gains)
        frame = params.frame
        self._fold_grid = np.linspace(frame.fold_min_rad, frame.fold_max_rad, 71)
        self._cog_z = _cog_heights(params)
        self._slew = vm.fold_rate_max_rad_s(params)
        self.envelope = Envelope(
            geofence_min_w_m=config.geofence_min_w_m, geofence_max_w_m=config.geofence_max_w_m,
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
        self.mode = DISARMED
        self._executor: MissionExecutor | None = None
        self._hold_w_m: Vec3 = (0.0, 0.0, 0.0)
        self._yaw_sp = 0.0
        self._fold = frame.fold_min_rad
        self._fold_cmd = frame.fold_min_rad
        self._fold_cmd_rate = 0.0
        self._fold_cmd_accel = 0.0
        self._cog_fold = math.nan
        self._last_pose_s = -math.inf
        self._last_imu_s = -math.inf
        self._cog_terms = (0.0, 0.0, 0.0)
        self._last_now: float | None = None
        self._events: list[str] = []
        self._last_step = -1

    # --- commands ------------------------------------------------------------------------

    def check_mission(self, mission: Mission) -> list[MissionError]:
        """Every reason this vehicle cannot fly `mission` here (empty: it can)."""
        return validate(mission, self.envelope)

    def arm(self, now: float) -> tuple[bool, str]:
        """Arm on the spot (rotors at idle). Refused while the estimate has not converged."""
        if self.mode != DISARMED:
            return False, "already armed"
        estimate = self.estimator.estimate()
        if not estimate.converged:
            return False, "estimator not converged: no consistent motion-capture poses yet"
        self.mode = IDLE
        self.controller.reset()
        self._hold_w_m = estimate.position_w_m
        self._events.append("armed")
        return True, "armed"

    def disarm(self, reason: str = "disarmed") -> None:
        self.mode = DISARMED
        self._executor = None
        self._events.append(reason)

    def start_mission(self, now: float, mission: Mission) -> list[MissionError]:
        """Start a mission from where the reference is now; returns the reasons if it is refused."""
        errors = self.check_mission(mission)
        if errors:
            return errors
        if self.mode == DISARMED:
            return [MissionError(mission.source.file, None, "", "vehicle is disarmed")]
        start = self._hold_w_m
        self._executor = MissionExecutor(mission, self.limits, now, start, self._yaw_now(), self._fold_cmd)
        self.mode = MISSION
        self._last_step = -1
        self._events.append(f"mission '{mission.name}' started")
        return []

    def hold(self) -> None:
        """Stop the mission and hold the current reference."""
        if self.mode == MISSION:
            self._executor = None
            self.mode = HOLD
            self._events.append("holding")

    # --- the tick ----------------------------------------------------------------------

    def _yaw_now(self) -> float:
        w, x, y, z = self.estimator.estimate().attitude_wxyz
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    def _cog_c_z(self, fold: float) -> float:
        grid = self._fold_grid
        x = (fold - grid[0]) / (grid[-1] - grid[0]) * (len(grid) - 1)
        x = min(max(x, 0.0), len(grid) - 1.0)
        i = min(int(x), len(grid) - 2)
        f = x - i
        return self._cog_z[i] + f * (self._cog_z[i + 1] - self._cog_z[i])

    def _advance_fold(self, dt: float, target: float, rate: float | None) -> None:
        """Move the fold command smoothly toward `target`, and model the servo to estimate the fold.

        Folding moves the body 2–3 cm relative to the CoG (eq. 2). To keep the body still the
        CoG has to move the other way, so the fold command is a smooth profile (limited rate and
        acceleration, `default_fold_rate_rad_s` when the mission gives no rate) whose velocity
        and acceleration are fed forward to the position loop (`_to_cog`).
        """
        if dt <= 0.0:
            return
        v_max = min(self.config.default_fold_rate_rad_s if rate is None else rate, self._slew)
        a_max = self.config.fold_accel_rad_s2
        gap = target - self._fold_cmd
        v = self._fold_cmd_rate
        if abs(gap) < 1e-6 and abs(v) < a_max * dt:
            self._fold_cmd, v, accel = target, 0.0, -v / dt
        else:
            # Time-optimal approach: the fastest rate from which the target can still be met.
            v_want = math.copysign(min(v_max, math.sqrt(2.0 * a_max * abs(gap))), gap)
            accel = max(-a_max, min(a_max, (v_want - v) / dt))
            v += accel * dt
            step = v * dt
            if abs(step) > abs(gap) and step * gap > 0.0:
                step, v = gap, 0.0
            self._fold_cmd += step
        self._fold_cmd_rate, self._fold_cmd_accel = v, accel
        slew = self._slew * dt
        self._fold += max(-slew, min(slew, self._fold_cmd - self._fold))

    def step(self, now: float, inputs: FlightInputs) -> FlightOutputs:
        dt = 0.0 if self._last_now is None else max(0.0, min(now - self._last_now, 0.1))
        self._last_now = now
        estimator = self.estimator
        if inputs.mocap:
            self._last_pose_s = max(self._last_pose_s, inputs.mocap[-1].time_s)
        if inputs.imu:
            self._last_imu_s = max(self._last_imu_s, inputs.imu[-1].time_s)
        samples = sorted(inputs.mocap + inputs.imu, key=lambda s: s.time_s) if inputs.mocap else inputs.imu
        for sample in samples:
            if isinstance(sample, MocapPose):
                estimator.correct(sample)
            else:
                estimator.predict(sample)
        est = estimator.estimate()

        command: MissionCommand | None = None
        fold_target, fold_rate = self._fold_cmd, None
        if self.mode == MISSION and self._executor is not None:
            command = self._executor.update(now, est.position_w_m, est.velocity_w_m_s, self._fold)
            setpoint = command.setpoint
            self._yaw_sp = setpoint.yaw_rad
            fold_target, fold_rate = command.fold_rad, command.fold_rate_rad_s
            if command.step_index != self._last_step and not command.finished and command.step_kind != "waiting":
                self._last_step = command.step_index
                self._events.append(f"step {command.step_index + 1}/{len(self._executor.mission.steps)}: {command.step_kind}")
            self._hold_w_m = setpoint.position_w_m
            if command.landed:
                self.disarm("landed")
            elif command.finished:
                self.mode = HOLD
                self._events.append("mission complete")
        else:
            if self.mode == IDLE:
                self._yaw_sp = self._yaw_now()
            setpoint = Setpoint(self._hold_w_m, yaw_rad=self._yaw_sp)
        self._advance_fold(dt, fold_target, fold_rate)

        control = None
        if self.mode in (DISARMED, IDLE):
            speed = 0.0 if self.mode == DISARMED else self.params.rotor.omega_idle_rad_s
            rotors = (speed, speed, speed, speed)
            armed = self.mode == IDLE
        else:
            state, cog_setpoint = self._to_cog(est, setpoint)
            control = self.controller.update(now, state, cog_setpoint, self._fold)
            rotors = control.rotor_speed_rad_s
            armed = True
        actuators = ActuatorCommand(rotors, vm.servo_from_fold(self.params, self._fold_cmd), armed)
        mocap_age, imu_age = now - self._last_pose_s, now - self._last_imu_s
        if command is not None:
            telemetry = Telemetry(now, self.mode, armed, est, setpoint.position_w_m, setpoint.velocity_w_m_s,
                                  self._fold, self._fold_cmd, command.step_index, command.step_kind, command.phase,
                                  command.finished, control, mocap_age, imu_age)
        else:
            telemetry = Telemetry(now, self.mode, armed, est, setpoint.position_w_m, setpoint.velocity_w_m_s,
                                  self._fold, self._fold_cmd, -1, self.mode, self.mode, False, control, mocap_age, imu_age)
        events, self._events = tuple(self._events), []
        return FlightOutputs(actuators, telemetry, events)

    def _to_cog(self, est: Estimate, setpoint: Setpoint) -> tuple[VehicleState, Setpoint]:
        """The centre-frame estimate and reference, brought to the CoG the controller regulates.

        p_CoG = p_c + R r_CoG(α) and ṗ_CoG = ṗ_c + R (ω × r_CoG + ṙ_CoG): while the arms fold the
        CoG moves in {F_c} at ṙ_CoG = r'(α) α̇. The reference moves the same way, with its
        velocity and acceleration fed forward, ċ = c'(α) α̇ and c̈ = c''(α) α̇² + c'(α) α̈
        (derivatives of the tabulated eq. 2), so that folding does not move the body.
        """
        q = est.attitude_wxyz
        fold = self._fold
        if fold != self._cog_fold:  # most ticks the arms are still: reuse
            h = 1e-3
            cz = self._cog_c_z(fold)
            c_lo, c_hi = self._cog_c_z(fold - h), self._cog_c_z(fold + h)
            self._cog_fold = fold
            self._cog_terms = (cz, (c_hi - c_lo) / (2.0 * h), (c_hi - 2.0 * cz + c_lo) / (h * h))
        cz, d1, d2 = self._cog_terms
        rate, accel = self._fold_cmd_rate, self._fold_cmd_accel
        qw, qx, qy, qz = q
        # Columns of R(q): R (0, 0, c_z) = c_z r₃; R (ω × (0, 0, c_z) + ṙ) = c_z (ω_y r₁ − ω_x r₂) + ṙ_z r₃
        r1 = (1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qw * qz), 2.0 * (qx * qz - qw * qy))
        r2 = (2.0 * (qx * qy - qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz + qw * qx))
        r3 = (2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))
        ox, oy, oz = cz * r3[0], cz * r3[1], cz * r3[2]
        wx, wy, _ = est.rate_b_rad_s
        a, b, c = cz * wy, -cz * wx, d1 * rate
        vx = a * r1[0] + b * r2[0] + c * r3[0]
        vy = a * r1[1] + b * r2[1] + c * r3[1]
        vz = a * r1[2] + b * r2[2] + c * r3[2]
        p, v = est.position_w_m, est.velocity_w_m_s
        state = VehicleState((p[0] + ox, p[1] + oy, p[2] + oz), (v[0] + vx, v[1] + vy, v[2] + vz), q, est.rate_b_rad_s)
        sp, sv, sa = setpoint.position_w_m, setpoint.velocity_w_m_s, setpoint.accel_w_m_s2
        cog_setpoint = Setpoint((sp[0], sp[1], sp[2] + cz), (sv[0], sv[1], sv[2] + d1 * rate),
                                (sa[0], sa[1], sa[2] + d2 * rate * rate + d1 * accel),
                                setpoint.yaw_rad, setpoint.yaw_rate_rad_s)
        return state, cog_setpoint
