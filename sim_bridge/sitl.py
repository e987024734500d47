"""Software in the loop: the simulator plays the Arduino on a pseudo-terminal and the mocap on UDP.

    mq-sim sitl --lockstep --world deploy/worlds/circle-morph.toml --mocap-port 14560

prints the pty path (`serial: /dev/pts/N`) for the daemon to open as it would open
/dev/ttyUSB0, then flies the simulated airframe with whatever the daemon commands.

- `--realtime` (the demo): the plant runs at wall-clock pace; IMU frames go out at their
  rate and actuator frames are applied as they arrive. The simulated Arduino keeps the
  board's motor watchdog (sim_bridge/board.py, as the in-process runner's board does): no
  valid command for WATCHDOG_TIMEOUT_S and the motors stop.
- `--lockstep` (tests and CI): the daemon's clock follows the IMU timestamps (its config
  says `loop.clock = "sensor"`), and after each IMU frame the simulator waits for the
  actuator frames of the ticks that frame lets the daemon run, before it steps on. A run
  flies faster than real time and the same at any speed.

The daemon's tick rule in sensor-clock mode, which the simulator mirrors to know how many
frames to wait for (sim_bridge/board.py `SensorClockTicks`, also the firmware SITL's): the first
tick is at the first IMU sample's time; every sample at time t runs every tick due by then.

Faults (`--faults FILE`, or `[[faults]]` in the world file; sim_bridge/faults.py) are injected
here as the lab would see them: lost or offset mocap datagrams, IMU frames not sent or
biased, the pty silent or its commands ignored, the simulated pack's voltage sagging in the
Battery frames, the servo's feedback in the Status frames not following, a rotor weak, a wind
step, the payload slipping. A cut uplink (or an IMU dropout) in lockstep stops the daemon's
clock with it (it ticks on IMU samples): only the board's watchdog acts during it.
"""

from __future__ import annotations

import math
import os
import select
import socket
import time
import tty
from dataclasses import dataclass

from companion import vehicle as vm
from companion.links import arduino as wire
from companion.links.mavlink_mocap import MocapEncoder
from companion.messages import ActuatorCommand
from sim_bridge.battery import Battery
from sim_bridge.board import MotorWatchdog, SensorClockTicks
from sim_bridge.config import PlantConfig
from sim_bridge.faults import BoardClockJump, BoardRestart, Fault, check_sitl
from sim_bridge.injector import FaultInjector
from sim_bridge.plant import Plant
from sim_bridge.sensors import Imu, Mocap
from sim_bridge.worldfile import WorldFile


@dataclass(frozen=True, slots=True)
class SitlConfig:
    lockstep: bool = True
    mocap_host: str = "127.0.0.1"
    mocap_port: int = 14560  # deploy/config/sitl.toml mocap.listen_port; 14550 is QGroundControl's
    mocap_kind: str = "odometry"  # or "att_pos_mocap", "vision_position_estimate"
    loop_rate_hz: float = 400.0  # the daemon's loop rate (lockstep: how many frames to wait for)
    duration_s: float = 60.0
    seed: int = 0
    reply_timeout_s: float = 30.0  # lockstep: the daemon is gone if it says nothing this long (wall)


_RESET_OUTPUTS = ActuatorCommand((0.0, 0.0, 0.0, 0.0), 0.0, False)  # a board in reset drives nothing
# Real time: a simulator this far behind the wall clock says so. Real hardware never falls behind;
# a simulator held off the CPU (a busy machine) does, then runs fast to catch up, so the board's
# clock and the daemon's part for a while (late IMU samples; commands that seem far apart).
BEHIND_REPORT_S = 0.02


class SimulatedArduino:
    """The board's behaviour, on the same sans-IO codec as the daemon: decode commands, keep the
    motor watchdog, frame IMU, battery and status messages."""

    def __init__(self, params: vm.VehicleParams) -> None:
        self.params = params
        self.decoder = wire.Decoder(wire.Direction.DOWN)
        self.encoder = wire.Encoder()
        self.watchdog = MotorWatchdog()  # sim_bridge/board.py, as the in-process runner's board keeps it
        self.epoch_s = 0.0  # simulated time of the board's last (re)start: micros() counts from it
        self.clock_jump_s = 0.0  # added to its stamps (a board_clock_jump fault)

    def restart(self, now_s: float) -> bytes:
        """The board comes out of a reset: micros() from zero, no command yet, BOOT on the wire."""
        self.epoch_s = now_s
        self.watchdog.restart()
        self.decoder = wire.Decoder(wire.Direction.DOWN)
        return self.encoder.encode(wire.Error(wire.ErrorCode.BOOT, wire.PROTOCOL_VERSION))

    def receive(self, data: bytes, now_s: float, deliver: bool = True) -> int:
        """Take downlink bytes; returns how many actuator commands they held.

        `deliver` False (a cut downlink): the bytes are read off the line and lost, so the
        commands are counted (the lockstep still knows the daemon ticked) but never reach the
        board, whose watchdog then trips."""
        if not deliver:
            lost = wire.Decoder(wire.Direction.DOWN)
            return sum(isinstance(msg, wire.ActuatorCommand) for msg in lost.feed(data))
        count = 0
        for msg in self.decoder.feed(data):
            if isinstance(msg, wire.ActuatorCommand):
                self.watchdog.received(msg, now_s)
                count += 1
        return count

    def command(self, now_s: float) -> ActuatorCommand:
        """What the ESCs and servo do now: the last command, or motors off once the watchdog trips."""
        cmd: wire.ActuatorCommand | None = self.watchdog.last_command
        if self.watchdog.expired(now_s) or cmd is None:
            servo = math.radians(cmd.fold_servo_deg) if cmd is not None else 0.0
            return ActuatorCommand((0.0, 0.0, 0.0, 0.0), servo, False)
        speeds = tuple(vm.speed_from_throttle(self.params, t) for t in cmd.throttle)
        return ActuatorCommand(speeds, math.radians(cmd.fold_servo_deg), cmd.armed)  # type: ignore[arg-type]

    @property
    def last_command(self) -> wire.ActuatorCommand | None:  # the newest valid command (None: none yet)
        return self.watchdog.last_command

    def imu_frame(self, time_s: float, accel: tuple, gyro: tuple) -> bytes:
        clip = lambda v, lim: max(-lim, min(lim, v))  # noqa: E731 - the sensor saturates, it does not wrap
        sample = wire.ImuSample(int(round((time_s - self.epoch_s + self.clock_jump_s) * 1e6)) & 0xFFFFFFFF,
                                tuple(clip(a, 163.0) for a in accel), tuple(clip(g, 40.9) for g in gyro))  # type: ignore[arg-type]
        return self.encoder.encode(sample)

    def status_frames(self, voltage_v: float, current_a: float | None = None, servo_deg: float | None = None) -> bytes:
        """Battery and Status, as the sketch sends them at 10 Hz (`servo_deg`: the servo
        potentiometer's reading, None for a board without feedback)."""
        stats = self.decoder.stats
        tripped = self.watchdog.tripped
        status = wire.Status(self.last_command is not None and self.last_command.armed and not tripped, tripped,
                             min(stats.frames_ok, 0xFFFF), min(stats.bad_crc + stats.truncated, 0xFFFF),
                             min(stats.seq_gaps, 0xFFFF), min(stats.malformed + stats.unknown_id, 0xFFFF), servo_deg)
        current = None if current_a is None else min(max(current_a, -327.0), 327.0)
        return (self.encoder.encode(wire.Battery(min(max(voltage_v, 0.0), 65.0), current))
                + self.encoder.encode(status))


def open_pty() -> tuple[int, int, str]:
    """A raw pseudo-terminal pair: (master fd, slave fd, slave path for the daemon).

    The simulator keeps the slave end open too, so that, as with a real Arduino, a daemon that
    has not opened the port yet, or has died, is silence on the line, not an error.
    """
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)


class Sitl:
    """One simulated vehicle served over a pty and UDP."""

    def __init__(self, params: vm.VehicleParams, world: WorldFile, config: SitlConfig, master_fd: int,
                 truth_log: str | None = None, faults: tuple[Fault, ...] = ()) -> None:
        self.params, self.world, self.config = params, world, config
        plant_config = PlantConfig(seed=config.seed, mismatch=world.mismatch)
        self.plant = Plant(params, plant_config, world.world(), position_w_m=world.ground_position_m(),
                           yaw_rad=world.start_yaw_rad)
        self.mocap = Mocap(plant_config.mocap, self.plant.noise("mocap"))
        self.imu = Imu(plant_config.imu, self.plant.noise("imu"))
        self.arduino = SimulatedArduino(params)
        faults = tuple(world.faults) + tuple(faults)
        check_sitl(faults, lockstep=config.lockstep)
        # The battery, the plant's faults and the sensors' faults; the wire's faults are here.
        self.injector = FaultInjector(faults, self.plant, Battery(world.battery))
        self.encoder = MocapEncoder()
        self.master = master_fd
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.target = (config.mocap_host, config.mocap_port)
        self._period = 1.0 / config.loop_rate_hz
        self.daemon_ticks = SensorClockTicks(self._period)  # lockstep: the frames each IMU sample lets come
        self._next_status = 0.0
        self._truth = open(truth_log, "w", encoding="utf-8") if truth_log else None
        if self._truth:
            self._truth.write("time_s,x_m,y_m,z_m,fold_deg,armed,on_ground,qw,qx,qy,qz,battery_v\n")
        self.uplink_bytes_dropped = 0
        self._resetting = False
        self._restarted: dict[int, float] = {}
        self._fault_log: list[tuple[float, str]] = []
        self._world_events = 0  # the plant's events (grasped, released, dropped) printed so far
        self._contacts = 0  # the plant's contacts printed so far
        self.latencies_s: list[float] = []
        self._imu_written: list[float] = []
        self.behind_times = 0  # real time: how often the simulator fell BEHIND_REPORT_S behind the wall clock
        self.behind_max_s = 0.0
        self._behind = False
        os.set_blocking(master_fd, False)

    def _send_mocap(self, poses) -> None:
        for pose in poses:
            frame = self.encoder.encode(pose, int(round(pose.time_s * 1e6)), self.config.mocap_kind)
            try:
                self.udp.sendto(frame, self.target)
            except OSError:
                pass  # nobody listening yet: the lab's mocap does not wait either

    def _write(self, data: bytes) -> None:
        """Send uplink bytes. Like the board's UART, a line nobody reads never blocks the
        simulator: in real time the bytes are dropped (counted); in lockstep it waits a while."""
        view = memoryview(data)
        while view:
            try:
                written = os.write(self.master, view)
            except BlockingIOError:
                if not self.config.lockstep:
                    self.uplink_bytes_dropped += len(view)
                    return
                select.select([], [self.master], [], 1.0)
                continue
            view = view[written:]

    def _read_commands(self, wait_for: int, now_s: float, last_out: bytes = b"", deliver: bool = True) -> None:
        """Read downlink bytes; in lockstep block until `wait_for` commands have come.

        Until the daemon has said anything, the last uplink bytes are sent again every
        0.2 s: a daemon that opens the port late (or flushes it on opening) still gets the
        sample that starts its clock; a repeated sample does not tick it again.
        """
        got = 0
        deadline = time.monotonic() + self.config.reply_timeout_s
        while True:
            timeout = 0.0 if got >= wait_for else min(0.2, max(0.0, deadline - time.monotonic()))
            ready, _, _ = select.select([self.master], [], [], timeout)
            if not ready:
                if got >= wait_for:
                    return
                if time.monotonic() >= deadline:
                    raise TimeoutError(f"no actuator frame from the daemon for {self.config.reply_timeout_s:g} s "
                                       f"(simulated time {now_s:.3f} s)")
                if self.arduino.last_command is None and last_out:
                    self._write(last_out)
                continue
            try:
                data = os.read(self.master, 4096)
            except OSError:  # the daemon closed the port
                data = b""
            if not data:
                if got < wait_for:
                    raise TimeoutError("the daemon closed the serial port")
                return
            commands = self.arduino.receive(data, now_s, deliver)
            if commands and self._imu_written:
                arrived = time.monotonic()
                self.latencies_s.extend(arrived - w for w in self._imu_written)
                self._imu_written.clear()
            got += commands
            if got >= wait_for and not select.select([self.master], [], [], 0.0)[0]:
                return

    def _wait_reading(self, until_wall_s: float, now_s: float, deliver: bool = True) -> None:
        """Real time: pass the time until `until_wall_s` reading actuator frames as they arrive,
        so each is taken (and timed) when it comes, not when the simulator next looks."""
        behind = time.monotonic() - until_wall_s
        if behind > BEHIND_REPORT_S:
            self.behind_max_s = max(self.behind_max_s, behind)
            if not self._behind:
                self._behind = True
                self.behind_times += 1
                if self.behind_times in (1, 10, 100, 1000):
                    print(f"real time: the simulator is {behind * 1000:.0f} ms behind the wall clock at {now_s:.3f} s "
                          f"({self.behind_times} times so far): this machine does not give it the CPU it needs "
                          f"(mq-sim stack --hardware-priority); it catches up, so for a while the board's time "
                          f"runs faster than the daemon's", flush=True)
        elif behind <= 0.0:
            self._behind = False
        while True:
            left = until_wall_s - time.monotonic()
            if left <= 0.0:
                return
            if select.select([self.master], [], [], left)[0]:
                self._read_commands(0, now_s, deliver=deliver)

    def latency_summary(self) -> str:
        """Sensor in to actuator frame out, as the simulator sees it (real time only)."""
        if not self.latencies_s:
            return "latency: no samples"
        values = sorted(self.latencies_s)
        pick = lambda q: values[min(len(values) - 1, int(q * len(values)))] * 1000.0  # noqa: E731
        behind = (f"; fell behind real time {self.behind_times} times, at most {self.behind_max_s * 1000:.0f} ms"
                  if self.behind_times else "; kept real time")
        return (f"latency: imu to actuator frame p50 {pick(0.5):.3f} ms p99 {pick(0.99):.3f} ms over {len(values)} samples"
                + behind)

    def run(self) -> None:
        """Fly until `duration_s` of simulated time have passed (or Ctrl-C), then say what the
        world saw and close."""
        try:
            self._fly()
        finally:
            self.say_world_summary()
            self.close()

    def _fly(self) -> None:
        plant, cfg = self.plant, self.config
        dt = plant.dt_s
        steps = int(round(cfg.duration_s / dt))
        wall0 = time.monotonic()
        injector = self.injector
        battery = injector.battery
        for _ in range(steps):
            now = plant.time_s
            injector.advance(now)
            while len(injector.log) > len(self._fault_log):
                t_fault, text = injector.log[len(self._fault_log)]
                self._fault_log.append((t_fault, text))
                print(f"fault: {text} (at {t_fault:.4f} s)", flush=True)
            self._send_mocap(injector.mocap(self.mocap.poll(plant)))
            samples = injector.imu(self.imu.poll(plant), wire=True)
            up_cut, down_cut = injector.uplink_cut(now), injector.downlink_cut(now)
            out = self._board_faults(now)
            resetting = self._resetting
            if up_cut or resetting:
                samples = []  # the cable is off (or the board in reset): nothing reaches the daemon
            down_cut = down_cut or resetting
            expected = 0
            for sample in samples:
                out += self.arduino.imu_frame(sample.time_s, sample.accel_b_m_s2, sample.gyro_b_rad_s)
                expected += self.daemon_ticks.on_sample(sample.time_s)
            if now >= self._next_status:
                status = self.arduino.status_frames(battery.voltage_v, battery.current_a, math.degrees(plant.servo_rad))
                if not up_cut and not resetting:
                    out += status
                self._next_status += 0.1
            if out:
                if samples and not cfg.lockstep:
                    # Real time: an IMU frame leaves when its sample is taken, not early in a batch.
                    self._wait_reading(wall0 + now, now, not down_cut)
                self._write(out)
                if samples and not cfg.lockstep and self.arduino.last_command is not None:
                    self._imu_written.append(time.monotonic())  # once the daemon is talking
            if cfg.lockstep:
                if expected:
                    self._read_commands(expected, now, out, deliver=not down_cut)
                elif down_cut or up_cut:
                    self._read_commands(0, now, deliver=False)  # drain the line: what the daemon sends is lost
            else:
                self._read_commands(0, now, deliver=not down_cut)
            trips = self.arduino.watchdog.trips
            seen = len(trips)
            command = self.arduino.command(now) if not resetting else _RESET_OUTPUTS
            if len(trips) > seen:
                stopped, last = trips[-1]
                print(f"watchdog: motors stopped at {stopped:.4f} s, {stopped - last:.4f} s after the last valid command",
                      flush=True)
            self._step_plant(command, self.injector.battery.voltage_v)

    def _board_faults(self, now: float) -> bytes:
        """The board's own faults (sim_bridge/faults.py BoardRestart, BoardClockJump) at `now`;
        the bytes it sends for them (BOOT when a reset ends)."""
        out = b""
        resetting = False
        jump = 0.0
        for fault in self.injector.board_faults:
            if isinstance(fault, BoardRestart):
                if fault.active(now):
                    resetting = True
                elif self._restarted.get(id(fault)) is None and now >= fault.end_s:
                    self._restarted[id(fault)] = now
                    out += self.arduino.restart(now)
                    print(f"fault: board restarted at {now:.4f} s (BOOT sent, micros() from 0)", flush=True)
            elif isinstance(fault, BoardClockJump) and fault.active(now):
                jump += fault.jump_s
        self._resetting = resetting
        self.arduino.clock_jump_s = jump
        return out

    def _step_plant(self, command, battery_v: float) -> None:
        """One plant step under `command`: a touchdown is printed, the truth log gets a row at 100 Hz."""
        plant = self.plant
        touchdowns = len(plant.touchdowns)
        plant.step(command)
        if len(plant.touchdowns) > touchdowns:
            at, speed = plant.touchdowns[-1]
            print(f"touchdown: at {at:.4f} s, {speed:.3f} m/s down", flush=True)
        while len(plant.events) > self._world_events:  # what only the world knows: say it as it happens
            at, text = plant.events[self._world_events]
            print(f"world: {text} at {at:.4f} s", flush=True)
            self._world_events += 1
        while len(plant.contacts.contacts) > self._contacts:
            at, obstacle, what = plant.contacts.contacts[self._contacts]
            print(f"contact: {what} touched {obstacle} at {at:.4f} s", flush=True)
            self._contacts += 1
        if self._truth and plant.steps % 10 == 0:
            if plant.steps % 1000 == 0:
                self._truth.flush()
            x, y, z = plant.centre_position()
            qw, qx, qy, qz = plant.attitude_wxyz
            self._truth.write(f"{plant.time_s:.4f},{x:.6f},{y:.6f},{z:.6f},{math.degrees(plant.fold_rad):.3f},"
                              f"{int(command.armed)},{int(plant.on_ground)},{qw:.6f},{qx:.6f},{qy:.6f},{qz:.6f},"
                              f"{battery_v:.3f}\n")

    def world_summary(self) -> str:
        """One line for the end of a run: contacts and the closest approach (worlds with obstacles),
        and what the gripper holds (worlds with payload)."""
        plant, parts = self.plant, []
        if self.world.wall:
            clearance = plant.contacts.min_clearance_m
            parts.append(f"{len(plant.contacts.contacts)} contacts, closest approach "
                         + (f"{clearance:.4f} m" if math.isfinite(clearance) else "none within range"))
        if self.world.payload:
            held = plant.payload
            parts.append(f"holding {held.name}" if held else "holding nothing")
        return "world: " + "; ".join(parts) if parts else ""

    def say_world_summary(self) -> None:
        summary = self.world_summary()
        if summary:
            print(summary, flush=True)

    def close(self) -> None:
        if self._truth:
            self._truth.close()
            self._truth = None
        self.udp.close()
