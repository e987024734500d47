"""The fault injector: applies a fault schedule (sim_bridge/faults.py) to one simulated vehicle,
and plays the board and the links as the daemon's shells would see them.

The in-process lockstep runner (sim_bridge/lockstep.py) asks it every plant step and every
tick, so it is part of the simulator's compiled hot path (sim_bridge/native.py); the faults
themselves stay in sim_bridge/faults.py, pure, because the world-file loader binds them by their
annotations. Pure and deterministic: no clock, no threads, no random numbers.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Sequence

from mypy_extensions import mypyc_attr

from companion.messages import ActuatorCommand, ImuSample, LinkStatus, MocapPose
from sim_bridge.battery import Battery
from sim_bridge.board import MotorWatchdog
from sim_bridge.config import AeroConfig
from sim_bridge.faults import (BatteryCritical, BatteryLow, EstimatorDivergence, Fault, GeofencePush, GroundLinkLoss,
                               ImuDropout, ImuNan, MocapDropout, MocapJump, OffboardStop, PayloadDrop, RotorWeak,
                               SerialCut, ServoStall)

if TYPE_CHECKING:
    from sim_bridge.plant import Plant

_NAN = float("nan")
_STOPPED = ActuatorCommand((0.0, 0.0, 0.0, 0.0), 0.0, False)
BATTERY_PERIOD_S = 0.01


@mypyc_attr(serializable=True)
class FaultInjector:
    """Applies a fault schedule to one simulated vehicle, and plays the board and the links.

    Call `advance(now)` once per plant step before sensing (it starts and ends the plant's
    faults and draws the battery), filter what the sensors deliver with `mocap` and `imu`,
    give the core `link_status(now)` each tick, record each command the core sends with
    `sent(now, command)`, and apply `applied(now)` to the plant.
    """

    def __init__(self, faults: Sequence[Fault], plant: Plant, battery: Battery | None = None, *,
                 ground_station: bool = False, ground_period_s: float = 1.0, status_period_s: float = 0.1) -> None:
        self.faults = tuple(sorted(faults, key=lambda f: f.at_s))
        self.plant = plant
        self.board_faults = tuple(f for f in self.faults if not f.IN_PROCESS)  # the SITL board plays these
        self.battery = battery if battery is not None else Battery()
        self.ground_station = ground_station
        self._ground_period = ground_period_s
        self._status_period = status_period_s
        self.log: list[tuple[float, str]] = []  # (time_s, "injected …" / "cleared …")
        self._pending = list(self.faults)  # not started yet, by start time
        self._running: list[Fault] = []
        self._index(self.faults)
        self._winds: list[tuple[GeofencePush, AeroConfig]] = []  # each push and the air it replaced
        # The board (what the Arduino knows: its motor watchdog, sim_bridge/board.py) and what has
        # reached the flight computer from it.
        self.watchdog = MotorWatchdog()
        self._uplink_s = -math.inf  # newest uplink frame the flight computer has
        self._next_status = 0.0
        self._status: tuple[float, float | None, bool] = (_NAN, None, False)  # battery_v, servo_rad, tripped
        self._ground_s = -math.inf
        self._next_heartbeat = 0.0
        self._last_advance: float | None = None
        self._battery_dt = 0.0  # drawn from the pack since its last step

    # -- the schedule --

    def add(self, fault: Fault) -> None:
        """Schedule one more fault (one that has not started yet), e.g. relative to a flight phase."""
        if fault.at_s < (self._last_advance if self._last_advance is not None else 0.0):
            raise ValueError(f"{fault.describe()}: starts in the past")
        self.faults = tuple(sorted(self.faults + (fault,), key=lambda f: f.at_s))
        self._pending = sorted(self._pending + [fault], key=lambda f: f.at_s)
        self._index(self.faults)

    def _index(self, faults: tuple[Fault, ...]) -> None:
        self._mocap_faults = [f for f in faults if isinstance(f, (MocapDropout, MocapJump, EstimatorDivergence))
                              and (not isinstance(f, EstimatorDivergence) or any(f.mocap_drift_w_m_s))]
        self._imu_faults = [f for f in faults if isinstance(f, (ImuDropout, ImuNan, EstimatorDivergence, SerialCut))]
        self._cuts = [f for f in faults if isinstance(f, SerialCut)]
        self._ground_losses = [f for f in faults if isinstance(f, GroundLinkLoss)]
        self._offboard_stops = [f for f in faults if isinstance(f, OffboardStop)]

    def active(self, kind: str, time_s: float) -> list[Fault]:
        return [f for f in self.faults if f.KIND == kind and f.active(time_s)]

    def uplink_cut(self, time_s: float) -> bool:
        return bool(self._cuts) and any(f.uplink and f.active(time_s) for f in self._cuts)  # asked every tick

    def downlink_cut(self, time_s: float) -> bool:
        return bool(self._cuts) and any(f.downlink and f.active(time_s) for f in self._cuts)

    def offboard_stopped(self, time_s: float) -> bool:
        return any(f.active(time_s) for f in self._offboard_stops)

    def advance(self, now: float) -> None:
        """Start and end faults due by `now`, draw the battery since the last call, sample the board's Status."""
        dt = 0.0 if self._last_advance is None else now - self._last_advance
        self._last_advance = now
        while self._pending and self._pending[0].at_s <= now + 1e-12:
            fault = self._pending.pop(0)
            self._start(fault, now)
            self._running.append(fault)
        if self._running:
            for fault in [f for f in self._running if f.end_s <= now + 1e-12]:
                self._running.remove(fault)
                self._end(fault, now)
        if dt > 0.0:
            # The pack is drawn at 100 Hz with the power of the moment (its state changes over
            # minutes; a plant step's worth costs as much as the rest of the injector).
            self._battery_dt += dt
            if self._battery_dt >= BATTERY_PERIOD_S - 1e-12:
                self.battery.step(self._battery_dt, self.plant.rotor_shaft_power_w())
                self._battery_dt = 0.0
        if now + 1e-12 >= self._next_status:
            self._next_status += self._status_period
            if not self.uplink_cut(now):
                feedback = self.plant.servo_rad
                self._status = (self.battery.voltage_v, feedback, self.watchdog.tripped)
                self._uplink_s = max(self._uplink_s, now)

    def _start(self, fault: Fault, now: float) -> None:
        plant = self.plant
        text = f"injected {fault.describe()}"
        if isinstance(fault, ServoStall):
            plant.servo_stalled = True
        elif isinstance(fault, RotorWeak):
            scale = list(plant.rotor_thrust_scale or (1.0, 1.0, 1.0, 1.0))
            scale[fault.rotor] *= fault.thrust_scale
            plant.rotor_thrust_scale = (scale[0], scale[1], scale[2], scale[3])
        elif isinstance(fault, GeofencePush):
            aero = plant.config.aero
            self._winds.append((fault, aero))
            plant.config = dataclasses.replace(plant.config, aero=dataclasses.replace(
                aero, wind_mean_w_m_s=fault.wind_w_m_s, wind_gust_std_m_s=fault.gust_std_m_s))
        elif isinstance(fault, (BatteryLow, BatteryCritical)):
            self.battery.sag_v += fault.sag_v
        elif isinstance(fault, PayloadDrop):
            if not plant.drop_payload():
                text += ": nothing was held"
        self.log.append((now, text))

    def _end(self, fault: Fault, now: float) -> None:
        plant = self.plant
        if isinstance(fault, ServoStall):
            plant.servo_stalled = any(isinstance(f, ServoStall) for f in self._running)
        elif isinstance(fault, RotorWeak):
            scale = list(plant.rotor_thrust_scale or (1.0, 1.0, 1.0, 1.0))
            scale[fault.rotor] = scale[fault.rotor] / fault.thrust_scale if fault.thrust_scale > 0.0 else 1.0
            plant.rotor_thrust_scale = None if all(s == 1.0 for s in scale) else (scale[0], scale[1], scale[2], scale[3])
        elif isinstance(fault, GeofencePush):
            for k, (f, aero) in enumerate(self._winds):
                if f is fault:
                    del self._winds[k]
                    plant.config = dataclasses.replace(plant.config, aero=aero)
                    break
        elif isinstance(fault, (BatteryLow, BatteryCritical)):
            self.battery.sag_v = max(0.0, self.battery.sag_v - fault.sag_v)
        self.log.append((now, f"cleared {fault.KIND}"))

    # -- sensors --

    def mocap(self, poses: list[MocapPose]) -> list[MocapPose]:
        """What the motion-capture system delivers: frames captured during a dropout are lost,
        a jump offsets them, a drift ramps them (all by capture time)."""
        if not self._mocap_faults or not poses:
            return poses
        out = []
        for pose in poses:
            t = pose.time_s
            dx = dy = dz = 0.0
            lost = False
            for f in self._mocap_faults:
                if not f.active(t):
                    continue
                if isinstance(f, MocapDropout):
                    lost = True
                elif isinstance(f, MocapJump):
                    dx, dy, dz = dx + f.offset_w_m[0], dy + f.offset_w_m[1], dz + f.offset_w_m[2]
                else:
                    ramp = t - f.at_s
                    d = f.mocap_drift_w_m_s
                    dx, dy, dz = dx + d[0] * ramp, dy + d[1] * ramp, dz + d[2] * ramp
            if lost:
                continue
            if dx or dy or dz:
                p = pose.position_w_m
                pose = MocapPose(t, (p[0] + dx, p[1] + dy, p[2] + dz), pose.attitude_wxyz)
            out.append(pose)
        return out

    def imu(self, samples: list[ImuSample], wire: bool = False) -> list[ImuSample]:
        """What the board sends of its IMU samples (`wire`: for SITL, which cuts the link itself)."""
        if self._imu_faults and samples:
            out = []
            for s in samples:
                t = s.time_s
                accel, gyro = s.accel_b_m_s2, s.gyro_b_rad_s
                keep = True
                for f in self._imu_faults:
                    if not f.active(t):
                        continue
                    if isinstance(f, ImuDropout) or (isinstance(f, SerialCut) and f.uplink and not wire):
                        keep = False
                    elif isinstance(f, ImuNan):
                        accel, gyro = (_NAN, _NAN, _NAN), (_NAN, _NAN, _NAN)
                    elif isinstance(f, EstimatorDivergence):
                        g, a = f.gyro_bias_b_rad_s, f.accel_bias_b_m_s2
                        gyro = (gyro[0] + g[0], gyro[1] + g[1], gyro[2] + g[2])
                        accel = (accel[0] + a[0], accel[1] + a[1], accel[2] + a[2])
                if keep:
                    out.append(s if (accel is s.accel_b_m_s2 and gyro is s.gyro_b_rad_s) else ImuSample(t, accel, gyro))
            samples = out
        if samples:
            self._uplink_s = max(self._uplink_s, samples[-1].time_s)
        return samples

    # -- links --

    def link_status(self, now: float) -> LinkStatus:
        """The links as the daemon's shells would report them at `now`."""
        ground_seen = False
        if self.ground_station:
            period = self._ground_period
            while self._next_heartbeat <= now + 1e-12:
                t = self._next_heartbeat
                if not any(f.active(t) for f in self._ground_losses):
                    self._ground_s = t
                self._next_heartbeat += period
            ground_seen = self._ground_s > -math.inf
        battery_v, servo_rad, tripped = self._status
        return LinkStatus(now - self._uplink_s, tripped, battery_v, servo_rad,
                          now - self._ground_s if ground_seen else math.inf, ground_seen)

    # -- actuators --

    def sent(self, now: float, command: ActuatorCommand) -> None:
        """The core sent `command` at `now`; the board gets it unless the downlink is cut."""
        if not self.downlink_cut(now):
            self.watchdog.received(command, now)

    def applied(self, now: float) -> ActuatorCommand:
        """What the ESCs and the servo do at `now`: the board's last command, or motors off once
        no valid command has come for WATCHDOG_TIMEOUT_S (deploy/arduino/PROTOCOL.md, motor watchdog)."""
        cmd: ActuatorCommand | None = self.watchdog.last_command
        if cmd is None:
            return _STOPPED
        if self.watchdog.expired(now):
            return ActuatorCommand((0.0, 0.0, 0.0, 0.0), cmd.fold_servo_rad, False)
        return cmd

    @property
    def last_command(self) -> ActuatorCommand | None:
        cmd: ActuatorCommand | None = self.watchdog.last_command
        return cmd

    @property
    def trips(self) -> list[tuple[float, float]]:
        """(motors stopped, last valid command) for each trip of the board's watchdog."""
        return self.watchdog.trips
