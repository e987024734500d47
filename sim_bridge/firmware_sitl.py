"""Software in the loop with the real firmware: `mq-sim sitl --firmware [--lockstep|--realtime]`.

The same vehicle, pty and mocap as sim_bridge/sitl.py, but the board on the pty is the built
sketch in an emulated ATmega328P (sim_bridge/firmware.py), not the Python stand-in:

- the plant's IMU (sampled at the MPU-6050's 1 kHz) goes into the chip model on TWI; the
  firmware reads it at its own 400 Hz schedule and frames it;
- the pack voltage goes through the 10k:1k divider into ADC0, the servo's true angle through its
  pot into ADC1 (the Status feedback, as the Python stand-in reports it);
- the daemon's bytes go into UART0 at the line rate, the firmware's bytes come out of it;
- the rotors and the fold servo follow the pulses measured at the pins (width → throttle or
  angle; an ESC without pulses for 0.1 s stops).

Each plant step advances the AVR by exactly 16 MHz × dt cycles. In lockstep the simulator
waits, after each step's uplink bytes, for the actuator frames of the daemon ticks those bytes
let it run (the daemon's sensor-clock rule, sim_bridge/board.py `SensorClockTicks`), so a run is
deterministic; in real time the plant and the AVR keep pace with the wall clock if this machine
can (`firmware: ... real-time factor` at the end says how fast the emulation ran).

With `daemon_loss_s` (``--daemon-loss S``), a lockstep run whose daemon has said nothing for S
wall seconds (killed, say) goes on without waiting for it: the board's watchdog acts, and a
daemon started again gets the IMU stream as fast as the emulation runs.

Printed, besides sitl.py's lines: each BOOT of the board, TX_OVERRUN reports, and
``pins: every ESC at minimum at T s, G s after the last command frame in`` whenever the four ESC
outputs fall to minimum while they were driving a motor (measured at the pins).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

from companion import vehicle as vm
from companion.links import arduino as wire
from sim_bridge.faults import Fault
from sim_bridge.firmware import ELF, PHASES, FirmwareBoard
from sim_bridge.sensors import Imu
from sim_bridge.sitl import Sitl, SitlConfig
from sim_bridge.worldfile import WorldFile

MPU_RATE_HZ = 1000.0  # the sketch configures the chip's DLPF on and SMPLRT_DIV 0: 1 kHz


class _FirmwareLine:
    """What sitl.py's reader needs of the board: the daemon's bytes go into the AVR's UART; the
    actuator commands among them are counted (lockstep) and timed (the watchdog report)."""

    def __init__(self, board: FirmwareBoard) -> None:
        self.board = board
        self._count = wire.Decoder(wire.Direction.DOWN)
        self.last_command: wire.ActuatorCommand | None = None
        self.last_command_s = -math.inf

    def receive(self, data: bytes, now_s: float, deliver: bool = True) -> int:
        count = 0
        for msg in self._count.feed(data):
            if isinstance(msg, wire.ActuatorCommand):
                count += 1
                if deliver:
                    self.last_command, self.last_command_s = msg, now_s
        if deliver:
            self.board.fw.uart_write(data)
        return count


class FirmwareSitl(Sitl):
    """sitl.py's vehicle with the emulated firmware as its board."""

    def __init__(self, params: vm.VehicleParams, world: WorldFile, config: SitlConfig, master_fd: int,
                 truth_log: str | None = None, faults: tuple[Fault, ...] = (), elf: Path = ELF,
                 daemon_loss_s: float | None = None) -> None:
        if daemon_loss_s is not None:  # lockstep waits this long (wall) for a command before going on alone
            config = dataclasses.replace(config, reply_timeout_s=daemon_loss_s)
        super().__init__(params, world, config, master_fd, truth_log, faults)
        self.daemon_loss_s = daemon_loss_s
        self.alone = False  # lockstep: the daemon has gone; the board runs on without waiting for it
        # The same chip (its start-up biases) sampled at its own rate: the raw samples go through
        # the chip model's filter, and the firmware reads them at its 400 Hz.
        chip = self.imu
        self.imu = Imu(dataclasses.replace(chip.config, rate_hz=MPU_RATE_HZ), self.plant.noise("imu"))
        self.imu.gyro_bias, self.imu.accel_bias = list(chip.gyro_bias), list(chip.accel_bias)
        self.board = FirmwareBoard(params, elf)
        self.line = _FirmwareLine(self.board)
        self.arduino = self.line  # type: ignore[assignment]  # sitl.py's reader calls receive()
        self.uplink = wire.Decoder(wire.Direction.UP)
        self.boots: list[float] = []
        self.tx_overruns = 0
        self.esc_stops: list[tuple[float, float]] = []  # (all at minimum at, seconds after the last command)
        self._driving = False
        self._board_base_s = 0.0  # the daemon's time of the board's newest (re)start (sensor clock)
        self._last_sample_s = 0.0  # the newest IMU sample's time on the daemon's clock
        self.wall_s = 0.0

    def _watch(self, data: bytes, until_s: float) -> int:
        """Bookkeeping of the uplink: BOOTs, overruns; returns the daemon ticks it lets run."""
        expected = 0
        for msg in self.uplink.feed(data):
            if isinstance(msg, wire.ImuSample):
                self._last_sample_s = self._board_base_s + msg.time_us * 1e-6
                expected += self.daemon_ticks.on_sample(self._last_sample_s)  # sim_bridge/board.py
            elif isinstance(msg, wire.Error):
                if msg.code == wire.ErrorCode.BOOT:
                    # micros() starts again from 0; on the sensor clock the daemon continues its
                    # time from the last sample before the BOOT (companion/links/board_clock.py),
                    # and so does this model of its ticks (without it no sample after a watchdog
                    # reset looked due, the lockstep stopped reading the daemon's commands, and
                    # the board's motor watchdog tripped in flight).
                    self._board_base_s = self._last_sample_s
                    self.boots.append(until_s)
                    print(f"board: BOOT (protocol {msg.detail}) at {until_s:.4f} s", flush=True)
                elif msg.code == wire.ErrorCode.TX_OVERRUN:
                    self.tx_overruns = msg.detail
                    print(f"board: TX_OVERRUN, {msg.detail} uplink frames dropped since boot", flush=True)
        return expected

    def _lockstep_read(self, expected: int, now_s: float, last_out: bytes, deliver: bool) -> None:
        try:
            self._read_commands(expected, now_s, last_out, deliver=deliver)
        except TimeoutError as exc:
            if self.daemon_loss_s is None:
                raise
            self.alone = True
            print(f"lockstep: {exc}: the daemon is gone; the board runs on alone (at {now_s:.4f} s)", flush=True)

    def _check_escs(self, now_s: float) -> None:
        pins = self.board.pins
        driving = not pins.all_minimum(now_s)
        if self._driving and not driving:
            gap = now_s - self.line.last_command_s
            self.esc_stops.append((now_s, gap))
            print(f"pins: every ESC at minimum at {now_s:.4f} s, {gap:.4f} s after the last command frame in", flush=True)
        self._driving = driving

    def run(self) -> None:
        plant, cfg = self.plant, self.config
        dt = plant.dt_s
        steps = int(round(cfg.duration_s / dt))
        wall0 = time.monotonic()
        injector = self.injector
        battery = injector.battery
        previous = b""
        try:
            for _ in range(steps):
                now = plant.time_s
                injector.advance(now)
                while len(injector.log) > len(self._fault_log):
                    t_fault, text = injector.log[len(self._fault_log)]
                    self._fault_log.append((t_fault, text))
                    print(f"fault: {text} (at {t_fault:.4f} s)", flush=True)
                self._send_mocap(injector.mocap(self.mocap.poll(plant)))
                for sample in injector.imu(self.imu.poll(plant), wire=True):
                    self.board.fw.imu_push(sample.time_s, sample.accel_b_m_s2, sample.gyro_b_rad_s)
                up_cut, down_cut = injector.uplink_cut(now), injector.downlink_cut(now)
                out = self.board.step(now + dt, None, battery.voltage_v, servo_deg=math.degrees(plant.servo_rad))
                expected = self._watch(out, now + dt)
                if up_cut:
                    out, expected = b"", 0  # the cable is off: nothing reaches the daemon
                if out:
                    if not cfg.lockstep:
                        self._wait_reading(wall0 + now + dt, now, not down_cut)
                    self._write(out)
                    if expected and not cfg.lockstep and self.line.last_command is not None:
                        self._imu_written.append(time.monotonic())
                if cfg.lockstep and not self.alone:
                    if expected:
                        # a frame can span two steps: a resend (to a daemon that opened the port
                        # late) carries both, so it holds the whole newest sample
                        self._lockstep_read(expected, now, previous + out, not down_cut)
                    elif down_cut or up_cut:
                        self._read_commands(0, now, deliver=False)
                else:
                    self._read_commands(0, now, deliver=not down_cut)
                previous = out
                command = self.board.command(now + dt)
                self._check_escs(now + dt)
                self._step_plant(command, battery.voltage_v)
        finally:
            self.wall_s = time.monotonic() - wall0
            print(self.summary(), flush=True)
            self.say_world_summary()
            self.close()

    def summary(self) -> str:
        s = self.board.fw.stats()
        sim_s = self.plant.time_s
        parts = ", ".join(f"{PHASES[i]} {s.max_pass_phase_cycles[i]}" for i in range(1, 5))
        rtf = sim_s / self.wall_s if self.wall_s > 0 else math.inf
        return (f"firmware: {sim_s:.3f} s emulated in {self.wall_s:.3f} s (real-time factor {rtf:.2f}); "
                f"{s.boots} boots; longest loop() pass {s.max_pass_cycles} cycles ({parts}); "
                f"{s.imu_reads} IMU reads; {self.tx_overruns} TX overruns reported")

    def close(self) -> None:
        super().close()
        self.board.close()
