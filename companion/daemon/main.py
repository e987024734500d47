"""`mq-companion --config FILE`: the flight daemon on the vehicle.

A fixed-rate loop runs the FlightCore: each tick drains the serial port (IMU samples and the
Arduino's status) and the mocap UDP socket without blocking, steps the core, sends the
actuator frame, and writes the logs. The clock is the wall clock on the vehicle; with
`loop.clock = "sensor"` (software in the loop, lockstep) time follows the IMU timestamps
instead, and that is the only difference between the lab and the simulator.

Safe by construction: the daemon starts disarmed, disarms and stops the motors on SIGTERM,
and never resumes a mission by itself after a restart (a crash is detected from the state
file it leaves while running, and reported).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, replace

from companion import vehicle as vm
from companion.config_file import ConfigError
from companion.control.gains import load_gains
from companion.daemon.config import DaemonConfig, load_daemon_config
from companion.daemon.ground import CoreGate, CoreProxy, GroundWorker, yield_gil
from companion.daemon.logs import open_run_logs, run_label
from companion.daemon.sdnotify import Notifier
from companion.commands import Kill
from companion import native
from companion.flight import FlightCore, FlightInputs
from companion.links import arduino as wire
from companion.links.board_clock import BoardClock
from companion.links.mavlink_mocap import MocapDecoder
from companion.messages import ImuSample, LinkStatus, Mode
from companion.mission import MissionRejected, load_and_validate, read_mission_file
from companion.pilot import Phase, Pilot, drive


class LogDirError(OSError):
    """The log directory cannot be written: the daemon does not start (it says which folder and why)."""


SERIAL_RETRY_S = 0.1  # a hung-up serial port is tried again this often
OTHER_THREADS_NICE = -10  # the ground and Zenoh threads: ahead of other processes, behind the real-time loop
MOCAP_DATAGRAMS_PER_TICK = 8  # decoded per tick (the mocap sends 100–400 poses a second)
MOCAP_RELATCH_S = 1.0  # a silent source may be replaced (disarmed only) after this long
MOCAP_DISCARD_PER_TICK = 64  # read and dropped beyond that, per tick (a flood costs the loop this much)
MOCAP_BACKLOG_MAX = 100_000  # datagrams dropped at most before the first tick (a socket buffer holds far fewer)


@dataclass(slots=True)
class LoopStats:
    """What the loop measured about itself."""

    ticks: int = 0
    overruns: int = 0
    worst_late_s: float = 0.0
    imu_samples: int = 0  # IMU samples taken (time-stamped and not dropped)


STAGES = ("inputs", "core", "actuators", "mocap", "ground")  # what a tick's work is made of (--profile)


class StageClock:
    """Wall time of each stage of the loop's work per tick (perf_counter, ~0.1 µs a mark):
    total and worst, and the work of the current report window, to name the cause of a slow loop.
    With `cpu` (--profile) also the loop thread's CPU time per stage (thread_time, ~1 µs a mark):
    the wall time counts waiting for the GIL and being preempted, the CPU time only the work."""

    __slots__ = ("total_s", "worst_s", "cpu_s", "window_work_s", "ticks", "_t", "_c", "cpu")

    def __init__(self, cpu: bool = False) -> None:
        self.total_s = [0.0] * len(STAGES)
        self.worst_s = [0.0] * len(STAGES)
        self.cpu_s = [0.0] * len(STAGES)
        self.window_work_s = 0.0
        self.ticks = 0
        self._t = 0.0
        self._c = 0.0
        self.cpu = cpu

    def start(self) -> None:
        self._t = time.perf_counter()
        if self.cpu:
            self._c = time.thread_time()

    def mark(self, stage: int) -> None:
        t = time.perf_counter()
        dt = t - self._t
        self._t = t
        self.total_s[stage] += dt
        if dt > self.worst_s[stage]:
            self.worst_s[stage] = dt
        self.window_work_s += dt
        if self.cpu:
            c = time.thread_time()
            self.cpu_s[stage] += c - self._c
            self._c = c

    def report(self, ticks: int, cpu_s: float, ground_cpu_s: float, loop_cpu_s: float) -> str:
        """The --profile table: per stage the mean wall and CPU time and the worst wall time; then
        where the whole process's CPU went: the loop thread (its stages and its waiting between
        ticks), the ground thread, and the rest (Zenoh's threads, the start-up of threads)."""
        n = max(ticks, 1)
        rows = [f"  {name:<10} wall {self.total_s[k] / n * 1e6:7.1f} µs   CPU {self.cpu_s[k] / n * 1e6:7.1f} µs   "
                f"worst wall {self.worst_s[k] * 1e3:6.2f} ms" for k, name in enumerate(STAGES)]
        work, work_cpu = sum(self.total_s) / n, sum(self.cpu_s) / n
        other = cpu_s - loop_cpu_s - ground_cpu_s
        return ("profile of the loop thread's work per tick:\n" + "\n".join(rows)
                + f"\n  {'all':<10} wall {work * 1e6:7.1f} µs   CPU {work_cpu * 1e6:7.1f} µs"
                + f"\n  CPU per tick, whole process (every thread): {cpu_s / n * 1e6:.1f} µs = loop thread "
                + f"{loop_cpu_s / n * 1e6:.1f} (its stages {work_cpu * 1e6:.1f}, the wait and the wake-up "
                + f"{(loop_cpu_s / n - work_cpu) * 1e6:.1f}) + ground thread {ground_cpu_s / n * 1e6:.1f} "
                + f"+ other threads {other / n * 1e6:.1f}")


class Daemon:
    """The shell around one FlightCore. `run()` until `stop()` (or a signal)."""

    log_lost = 0  # log lines that could not be written (`log`); a class default: `log` may run before __init__ ends

    def __init__(self, config: DaemonConfig, params: vm.VehicleParams, core: FlightCore, mission=None,
                 autostart: bool = False, serial_port: str | None = None, mocap_port: int | None = None) -> None:
        import serial  # pyserial: the shell's dependency, not the core's

        self.config, self.params, self.core = config, params, core
        self.mission, self.autostart = mission, autostart
        self.sensor_clock = config.loop.clock == "sensor"
        self.period = 1.0 / config.loop.rate_hz
        port = serial_port or config.serial.port
        self.serial = serial.Serial(port, baudrate=config.serial.baud, timeout=0, write_timeout=0.05)
        self._serial_fd = self.serial.fileno()  # non-blocking (pyserial opens it O_NONBLOCK): read and written directly
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind((config.mocap.listen_host, config.mocap.listen_port if mocap_port is None else mocap_port))
        self.udp.setblocking(False)
        self._udp_poll = select.poll()  # is a datagram waiting? (an empty recvfrom raises: ~4x the cost)
        self._udp_poll.register(self.udp.fileno(), select.POLLIN)
        self.uplink = wire.Decoder(wire.Direction.UP)
        self.downlink = wire.Encoder()
        m = config.mocap
        self.mocap = MocapDecoder(m.latency_s, (m.source_system, m.source_component),
                                  own_system=config.mavlink.system_id if config.mavlink.enabled else 0)
        self._mocap_source = (socket.gethostbyname(m.source_host) if m.source_host else "", m.source_port)
        if not m.source_host and m.listen_host not in ("127.0.0.1", "localhost"):
            self.log(f"warning: mocap poses are taken from any sender on {m.listen_host}:{m.listen_port}: set "
                     f"mocap.source_host to the motion-capture PC's address")
        self.mocap_foreign = 0  # datagrams from another sender than mocap.source_host/port
        self._mocap_latched: tuple | None = None  # the sender taken when source_port is 0
        self._mocap_latched_s = -math.inf
        self.mocap_flood = 0  # datagrams beyond MOCAP_DATAGRAMS_PER_TICK, read and dropped
        self.board_clock = BoardClock(self.sensor_clock)  # the Arduino's micros() on our clock
        self._board_clock_seen = (0, 0)  # (restarts, jumps) already reported
        self._board_boots = 0  # BOOT messages heard; the first one is the board's start, later ones restarts
        self._board_restarts = 0  # restarts after we had heard from the board (LinkStatus: a failsafe in flight)
        self._board_errors: dict[str, int] = {}
        self._serial_errors = 0  # reads that found the port hung up
        self._write_errors = 0
        self._serial_quiet_until = -math.inf
        self.notifier = Notifier.from_environment()
        self.stats = LoopStats()
        self.stages = StageClock()
        self.profile = False  # --profile: print the stage table at the end
        self._cpu0 = time.process_time()
        self._loop_cpu_s = 0.0  # the loop thread's CPU time while it ran (--profile)
        self.stopped = False
        self.mission_started = False
        # --autostart: converge, arm once the arming checks pass, start the mission (it takes off itself)
        self.pilot = Pilot(mission, mission_id="autostart") if mission is not None else None
        self._arm_wait: tuple[str, ...] = ()
        self._pending_imu: list[ImuSample] = []
        self._pending_mocap: list = []
        self._next_watchdog = 0.0
        state_dir = config.path(config.logs.directory)
        self.state_file = state_dir / "companion.state"
        try:
            state_dir.mkdir(parents=True, exist_ok=True)
            self.restart_reason = self._check_previous_run()
            label = run_label(time.time(), config.vehicle_id)
            self.tlog, self.flight_log, self.run_dir = open_run_logs(state_dir, label, config.logs.flush_s,
                                                                     formats=config.logs.formats)
        except OSError as exc:  # a permission, a full disk, a file where the folder should be
            raise LogDirError(f"logs.directory {state_dir}: cannot write the logs there: {exc.strerror or exc}") from None
        unclean = not self.restart_reason.startswith(("first start", "restart after a clean"))
        core.notify("warning" if unclean else "info", f"companion {self.restart_reason}: disarmed")
        # tlog times are Unix time on the vehicle (real dates in mavlogdump and QGroundControl);
        # on the simulator's clock they are simulated seconds.
        self.tlog_epoch_s = 0.0 if self.sensor_clock else time.time() - time.monotonic()
        # What the Arduino last told us, for LinkStatus (the failsafes and telemetry see it).
        self._serial_last_s = -math.inf
        self._watchdog_tripped = False
        self._battery_v = math.nan
        self._servo_feedback_rad: float | None = None
        self.last_tick_s = 0.0  # the time of the newest tick (shells stamp their commands with it)
        # The ground side (companion/daemon/ground.py): on the wall clock the ground links and the
        # flight log run on their own thread, fed each tick's outputs, and reach the core only
        # through the gate the loop serves between ticks; on the sensor clock they run in place.
        self.gate = CoreGate()
        self.shell_core = core if self.sensor_clock else CoreProxy(core, self.gate)
        self.ground = GroundWorker(self._write_row, self._service_shells, self.log, inline=self.sensor_clock,
                                   nice=OTHER_THREADS_NICE if config.loop.realtime_priority > 0 else 0,
                                   write_frame=self.tlog.write, cpu_clock=False)
        # The ground-link shells (MAVLink, Zenoh): each is serviced with every tick's outputs
        # (`service(now, outputs)`) and says when it last heard a ground station
        # (`last_ground_s`, on the daemon's clock; −inf: never).
        self.shells: list = []
        self.zenoh_error = ""  # why the Zenoh shell did not open ("" : it did, or it is off)
        self._open_shells()
        self._shell_cpu_s = [0.0] * len(self.shells)  # --profile: each ground-link shell's CPU time
        self._write_state(running=True)

    def _open_shells(self) -> None:
        """Open the MAVLink and Zenoh shells the configuration enables (each opens its own sockets)."""
        if self.config.mavlink.enabled:  # issue 5: companion/daemon/mavlink_shell.py, deploy/MAVLINK.md
            # First: a bad signing key or parameter overlay stops the start (MavlinkShellError is an
            # OSError, reported by main() as "cannot open a link: ...") before other shells open.
            from companion.daemon.mavlink_shell import MavlinkShell
            self.shells.append(MavlinkShell(self, self.config.mavlink))
        if self.config.zenoh.enabled:  # issue 6: companion/daemon/zenoh_shell.py, deploy/ZENOH.md
            from companion.daemon.zenoh_shell import ZenohShell
            try:
                self.shells.append(ZenohShell.for_daemon(self))
            except OSError as exc:  # as PX4 with a taken MAVLink port: say so loudly, fly on the other links
                self.zenoh_error = str(exc)
                self.log(f"error: {exc}; the Zenoh ground link is off")

    # --- bookkeeping ------------------------------------------------------------------------

    def _check_previous_run(self) -> str:
        if not self.state_file.exists():
            return "first start"
        try:
            previous = json.loads(self.state_file.read_text())
        except (OSError, ValueError):
            return "restart after an unreadable state file"
        if previous.get("running"):
            return f"restart after an unclean stop (previous pid {previous.get('pid')}, mode {previous.get('mode')})"
        return "restart after a clean stop"

    def _write_state(self, running: bool) -> None:
        state = {"pid": os.getpid(), "running": running, "mode": self.core.mode,
                 "mission": self.mission.name if self.mission else None}
        tmp = self.state_file.with_suffix(".tmp")
        tmp.write_text(json.dumps(state))
        tmp.replace(self.state_file)

    def log(self, text: str) -> None:
        """One line on stderr (the journal, under systemd). A line that cannot be written (its
        reader gone: EPIPE; stderr closed) is counted in `log_lost` and dropped: a log line must
        never stop the loop (before, the first line after the reader went raised BrokenPipeError
        on the loop thread, the actuator frames stopped, and the daemon then hung on SIGTERM)."""
        try:
            print(f"mq-companion: {text}", file=sys.stderr, flush=True)
        except (OSError, ValueError):
            self.log_lost += 1

    def stop(self, *_args) -> None:
        self.stopped = True

    # --- inputs -------------------------------------------------------------------------------

    def _read_serial(self, now: float) -> list:
        try:
            data = os.read(self.serial.fileno(), 4096)  # the port is non-blocking: what has come, no more
        except BlockingIOError:
            return []
        except OSError as exc:
            data, error = b"", exc.strerror or str(exc)
        else:
            error = "end of file"
        if not data:  # the far end hung up (a USB cable out, the simulator gone): the failsafes see the silence
            self._serial_errors += 1
            self._serial_quiet_until = now + SERIAL_RETRY_S  # do not spin on a port that is always "readable"
            if self._serial_errors in (1, 10, 100, 1000, 10000):
                self.log(f"serial port {self.serial.port}: no data ({error}); retrying every "
                         f"{SERIAL_RETRY_S * 1000:.0f} ms ({self._serial_errors} times)")
            return []
        return self.uplink.feed(data)

    def _imu_time(self, sample: wire.ImuSample, arrival_s: float) -> float | None:
        """The sample's time on the daemon's clock; None: an odd stamp, dropped (and counted)."""
        t = self.board_clock.time_s(sample.time_us, arrival_s)
        stats = self.board_clock.stats
        if stats.jumps != self._board_clock_seen[1]:
            self._board_clock_seen = (stats.restarts, stats.jumps)
            self.core.notify("warning", f"the Arduino's clock jumped by {stats.last_jump_s:+.3f} s: IMU time "
                                        f"re-synchronised ({stats.jumps} jumps, {stats.dropped} samples dropped)")
        return t

    def _board_error(self, msg: wire.Error, arrival_s: float) -> None:
        """What the board reports about itself: a (re)start, or a fault it counted."""
        if msg.code == wire.ErrorCode.BOOT:
            self._board_boots += 1
            self.board_clock.restart()
            if self._serial_last_s > -math.inf:  # we had heard from it: it restarted under us
                self._board_restarts += 1
                self.core.notify("critical" if self.core.mode != Mode.DISARMED else "warning",
                                 f"the Arduino restarted (BOOT, protocol {msg.detail}): its motors stopped; "
                                 f"IMU time re-synchronised")
            return
        name = msg.code.name.lower()
        count = self._board_errors.get(name, 0) + 1
        self._board_errors[name] = count
        if count in (1, 10, 100, 1000, 10000):
            self.log(f"the Arduino reports {name} (detail {msg.detail}; {count} so far)")

    def _take_imu(self, msg: wire.ImuSample, time_s: float, arrival_s: float) -> None:
        self.stats.imu_samples += 1
        self._pending_imu.append(ImuSample(time_s, msg.accel_b_m_s2, msg.gyro_b_rad_s))
        self._serial_last_s = time_s if self.sensor_clock else arrival_s

    def _take_uplink(self, messages, arrival_s: float) -> None:
        for msg in messages:
            if isinstance(msg, wire.ImuSample):
                t = self._imu_time(msg, arrival_s)
                if t is not None:
                    self._take_imu(msg, t, arrival_s)
            elif isinstance(msg, wire.Error):
                self._board_error(msg, arrival_s)
            elif isinstance(msg, wire.Status):
                self._watchdog_tripped = msg.watchdog_tripped
                if msg.servo_feedback_deg is not None:
                    self._servo_feedback_rad = math.radians(msg.servo_feedback_deg)
                if not self.sensor_clock:
                    self._serial_last_s = arrival_s
            elif isinstance(msg, wire.Battery):
                self._battery_v = msg.voltage_v

    def link_status(self, now: float) -> LinkStatus:
        """The links as the core sees them this tick."""
        ground = max((shell.last_ground_s for shell in self.shells), default=-math.inf)
        return LinkStatus(now - self._serial_last_s, self._watchdog_tripped, self._battery_v,
                          self._servo_feedback_rad, now - ground, ground > -math.inf, self._board_restarts)

    def _mocap_sender(self, sender: tuple, arrival_s: float) -> bool:
        """Without mocap.source_port, the first sender heard is the source for as long as it keeps
        sending: another port on the same host is a spoofer, counted and dropped. It may change
        only while disarmed and after the source has been silent for MOCAP_RELATCH_S."""
        if self._mocap_source[1]:
            return True
        latched = self._mocap_latched
        if latched is not None and sender != latched:
            if self.core.mode != Mode.DISARMED or arrival_s - self._mocap_latched_s < MOCAP_RELATCH_S:
                return False
            latched = None
        if latched is None:
            self._mocap_latched = sender
            self.log(f"mocap: taking poses from {sender[0]}:{sender[1]} (the first sender; others are dropped)")
        self._mocap_latched_s = arrival_s
        return True

    def _drain_udp(self, arrival_s: float) -> None:
        """The mocap socket, bounded: MOCAP_DATAGRAMS_PER_TICK decoded (a mocap sends one or two a
        tick), up to MOCAP_DISCARD_PER_TICK more read and dropped (counted); a flood beyond that
        waits in the kernel's buffer, which drops it. Only the configured sender is heard."""
        if not self._udp_poll.poll(0):  # most ticks: mocap runs at a quarter of the loop's rate
            return
        host, port = self._mocap_source
        for k in range(MOCAP_DATAGRAMS_PER_TICK + MOCAP_DISCARD_PER_TICK):
            try:
                data, sender = self.udp.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if (host and sender[0] != host) or (port and sender[1] != port) or not self._mocap_sender(sender, arrival_s):
                self.mocap_foreign += 1
                continue
            if k >= MOCAP_DATAGRAMS_PER_TICK:
                self.mocap_flood += 1
                continue
            self.ground.frame(arrival_s + self.tlog_epoch_s, data)  # the tlog is written on the ground thread
            self._pending_mocap.extend(self.mocap.feed(data, arrival_s))
            if not self._udp_poll.poll(0):  # the usual one datagram: an empty recvfrom would raise (2× the cost)
                return

    # --- the tick -------------------------------------------------------------------------

    def tick(self, now: float) -> None:
        stages = self.stages
        inputs = FlightInputs(tuple(self._pending_mocap), tuple(self._pending_imu), self.link_status(now))
        self._pending_mocap.clear()
        self._pending_imu.clear()
        self.last_tick_s = now
        stages.mark(0)
        out = self.core.step(now, inputs)
        stages.mark(1)
        act, params, throttle = out.actuators, self.params, vm.throttle_from_speed
        w0, w1, w2, w3 = act.rotor_speed_rad_s
        frame = self.downlink.encode(wire.ActuatorCommand(
            (throttle(params, w0), throttle(params, w1), throttle(params, w2), throttle(params, w3)),
            min(max(math.degrees(act.fold_servo_rad), 0.0), wire.FOLD_MAX_DEG), act.armed))
        # A plain write on the non-blocking fd (pyserial's write waits in select for its timeout:
        # ~70 µs a tick here). A full buffer or a vanished port must not hold or kill the loop: the
        # frame is lost and counted, and the Arduino's watchdog is the last line.
        try:
            written = os.write(self._serial_fd, frame)
            error = None if written == len(frame) else f"{written} of {len(frame)} bytes written (buffer full)"
        except BlockingIOError:
            error = "the port's buffer is full"
        except OSError as exc:
            error = exc.strerror or str(exc)
        if error is not None:
            self._write_errors += 1
            if self._write_errors in (1, 10, 100, 1000, 10000):
                self.log(f"serial write failed: {error} ({self._write_errors} times)")
        stages.mark(2)
        # On the wall clock the mocap socket is read once the frame is out: a pose that came in
        # is fused on the next tick (2.5 ms later; the estimator fuses it at its capture time,
        # from its history), and the IMU sample's way to the actuators does not wait for the
        # decode of one. In lockstep it is read before the tick (_run_sensor_clock): once the
        # frame is out the simulator runs on and sends the next poses, and which of them a read
        # after the write would find depends on the machine's timing, not on the flight.
        if not self.sensor_clock:
            self._drain_udp(now)
        stages.mark(3)
        self.gate.run_pending(now)  # what the ground links asked of the core, between two ticks
        self.ground.publish(now, out)
        if self.autostart and not self.mission_started and self.mission is not None:
            self._autostart(now, out.telemetry)
        stages.mark(4)
        self.stats.ticks += 1

    # --- the ground side (its own thread on the wall clock) -------------------------------------

    def _write_row(self, telemetry, events) -> None:
        self.flight_log.write(telemetry, None, events)

    def _service_shells(self, now: float, outputs) -> None:
        for k, shell in enumerate(self.shells):
            t0 = time.thread_time() if self.profile else 0.0
            try:
                shell.service(now, outputs)
            except Exception as exc:  # a ground link must never take the loop down
                self.log(f"{type(shell).__name__} failed: {exc!r}")
            if self.profile:
                self._shell_cpu_s[k] += time.thread_time() - t0
            if not self.sensor_clock:
                yield_gil()

    def _autostart(self, now: float, telemetry) -> None:
        if self.restart_reason.startswith("restart after an unclean"):
            self.log(f"{self.restart_reason}: not resuming the mission; the vehicle stays disarmed")
            self.mission_started = True  # never try again in this run
            return
        if telemetry.mode != self.core.mode:  # a ground link armed or disarmed it since this tick's telemetry
            telemetry = replace(telemetry, mode=self.core.mode)
        pilot = self.pilot
        drive(pilot, self.core, now, telemetry, check_arming=True)  # arm once the checks pass, then start it
        if pilot.phase == Phase.ARM and pilot.waiting and pilot.waiting != self._arm_wait:
            self.log(f"autostart waiting to arm: {'; '.join(pilot.waiting)}")  # the link or the estimate is settling
            self._arm_wait = pilot.waiting
        if pilot.phase in (Phase.FLY, Phase.FAILED):
            for reason in pilot.reasons:
                self.log(f"mission refused: {reason}")
            self.mission_started = True
            self._write_state(running=True)

    # --- loops ----------------------------------------------------------------------------

    def run(self, max_ticks: int | None = None) -> LoopStats:
        signal.signal(signal.SIGTERM, self.stop)
        signal.signal(signal.SIGINT, self.stop)
        self.log(f"up ({self.restart_reason}); serial {self.serial.port}, mocap UDP {self.udp.getsockname()[1]}, "
                 f"{self.config.loop.rate_hz:g} Hz on the {'sensor' if self.sensor_clock else 'wall'} clock; logs in {self.run_dir}; "
                 f"{native.describe()}")
        self._cpu0 = time.process_time()
        self.gate.loop_thread = threading.get_ident()
        self.ground.start()  # before SCHED_FIFO, which a new thread would inherit
        self._realtime_setup()
        if not self.sensor_clock:
            self._discard_mocap_backlog()
        self.notifier.ready()
        loop_cpu0 = time.thread_time()
        try:
            if self.sensor_clock:
                self._run_sensor_clock(max_ticks)
            else:
                self._run_wall_clock(max_ticks)
        finally:
            self._loop_cpu_s = time.thread_time() - loop_cpu0
            self.shutdown()
        return self.stats

    def _discard_mocap_backlog(self) -> None:
        """The datagrams that queued in the mocap socket while the daemon started (a second of poses,
        stale by now): dropped before the first tick, and said once. The first tick would otherwise
        fuse the oldest of them and count the rest as a flood (`flood_dropped`), which it is not. On
        the sensor clock the simulator sends nothing before the first tick: nothing to drop."""
        stale = 0
        while stale < MOCAP_BACKLOG_MAX:
            try:
                self.udp.recvfrom(2048)
            except OSError:  # BlockingIOError: the socket is empty
                break
            stale += 1
        if stale:
            self.log(f"mocap: {stale} datagrams that came before the loop started dropped (stale)")

    def _realtime_setup(self) -> None:
        """CPU affinity and SCHED_FIFO when configured; the garbage collector kept off the loop.

        Everything built at start-up is frozen out of the collector's reach (gc.freeze), so
        the collections the loop triggers only walk the little it allocates per tick.
        """
        import gc

        loop = self.config.loop
        if loop.cpu >= 0:
            try:
                os.sched_setaffinity(0, {loop.cpu})
            except (OSError, AttributeError) as exc:
                self.log(f"cannot pin the loop to CPU {loop.cpu}: {exc}")
        if loop.realtime_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(loop.realtime_priority))
            except (OSError, AttributeError) as exc:
                self.log(f"cannot use SCHED_FIFO priority {loop.realtime_priority}: {exc}")
            else:
                self._other_threads_ahead()
        gc.collect()
        gc.freeze()

    def _other_threads_ahead(self) -> None:
        """Every other thread of the process (Zenoh's) at nice OTHER_THREADS_NICE: first among the
        normal threads of the machine, never real-time. They share the GIL with the loop: a thread
        preempted by another process while it holds the GIL stalls the loop until it runs again.
        Not SCHED_FIFO: a flood of queries would then spend the kernel's real-time budget (95 % of
        each second) and the kernel would stop every real-time thread, the loop's too, for the
        rest of the second (40–53 ms gaps were seen that way)."""
        me = threading.get_native_id()
        try:
            tasks = [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            return
        for tid in tasks:
            if tid != me:
                try:
                    os.setpriority(os.PRIO_PROCESS, tid, OTHER_THREADS_NICE)
                except OSError:
                    pass  # gone, or not allowed: it stays as it was

    def _run_wall_clock(self, max_ticks: int | None) -> None:
        """Ticks on the arrival of each IMU sample (the Arduino sends them at the loop rate), so
        the controller acts on a sample as soon as it is in, as PX4's rate controller does on gyro
        data; the wall clock is the fallback.

        Slots follow a schedule one period apart, phase-locked onto the IMU arrivals. A sample
        ticks when half a period has passed since the last tick, or when its slot is due, so a
        late sample and the next one arriving together still make two ticks and the rate holds.
        If no sample comes by a whole period after its slot, the loop ticks on the clock anyway
        (the IMU's age then grows and the failsafes see it) and counts an overrun, a missed slot. The systemd watchdog is fed
        only while the loop has held its rate for a watchdog interval.
        """
        period = self.period
        fd = self.serial.fileno()
        last_tick = time.monotonic()
        next_slot = last_tick + period  # the schedule the IMU samples are expected to keep
        last_overrun = -math.inf
        report_at, reported = last_tick + self.config.loop.overrun_report_s, 0
        ticks_at_report = samples_at_report = 0
        worst_gap = 0.0
        while not self.stopped and (max_ticks is None or self.stats.ticks < max_ticks):
            wait = next_slot + period - time.monotonic()
            watched = [fd] if time.monotonic() >= self._serial_quiet_until else []
            readable = select.select(watched, [], [], wait)[0] if wait > 0.0 else []
            now = time.monotonic()
            self.stages.start()
            before = len(self._pending_imu)
            if readable:
                self._take_uplink(self._read_serial(now), now)
            fresh = len(self._pending_imu) > before
            if fresh:
                # A sample ticks if half a period has passed since the last tick, or if its slot
                # is due (the second of a late pair); otherwise it waits for the next tick.
                if now - last_tick < 0.5 * period and now < next_slot - 0.5 * period:
                    continue
                # Phase-lock the slots onto the IMU: a fifth of the phase error per tick.
                error = max(-period, min(period, now - next_slot))
                next_slot += period + 0.2 * error
            else:
                if now < next_slot + period:
                    continue
                self.stats.overruns += 1  # no IMU sample in its slot: ticking on the clock
                last_overrun = now
                next_slot += period
            if next_slot < now - period:  # far behind (the process was stopped): start the schedule again
                next_slot = now + period
            self.stats.worst_late_s = max(self.stats.worst_late_s, now - last_tick - period)
            worst_gap = max(worst_gap, now - last_tick)
            self.tick(now)
            last_tick = now
            interval = self.notifier.watchdog_interval_s or 0.5
            if self.notifier.enabled and now >= self._next_watchdog and now - last_overrun > interval:
                self.notifier.watchdog()  # only while the loop holds its rate
                self._next_watchdog = now + interval
            if now >= report_at:  # overruns are summarised, not printed one by one
                window = self.config.loop.overrun_report_s + (now - report_at)
                rate = (self.stats.ticks - ticks_at_report) / window
                samples = (self.stats.imu_samples - samples_at_report) / window
                if abs(rate - self.config.loop.rate_hz) > 0.05 * self.config.loop.rate_hz:
                    self.log(self._slow_loop_cause(rate, samples, window, worst_gap))
                ticks_at_report, samples_at_report, worst_gap = self.stats.ticks, self.stats.imu_samples, 0.0
                self.stages.window_work_s = 0.0
                if self.stats.overruns > reported:
                    self.log(f"{self.stats.overruns - reported} overruns in the last {self.config.loop.overrun_report_s:g} s "
                             f"(worst tick interval so far {(self.stats.worst_late_s + period) * 1000:.2f} ms)")
                    reported = self.stats.overruns
                report_at = now + self.config.loop.overrun_report_s

    def _slow_loop_cause(self, rate: float, samples: float, window: float, worst_gap: float) -> str:
        """Why the loop did not hold its rate, from what it measured (not a guess at the config)."""
        target = self.config.loop.rate_hz
        head = f"the loop ran at {rate:.0f} Hz, not {target:g}"
        busy = self.stages.window_work_s / window
        if busy > 0.6:
            worst = max(range(len(STAGES)), key=lambda k: self.stages.total_s[k])
            return (f"{head}: short of CPU, its own work took {busy * 100:.0f} % of the time (most in "
                    f"'{STAGES[worst]}'; mq-companion --profile shows each stage)")
        if worst_gap > 4.0 * self.period:
            return (f"{head}: the process was held off the CPU (a gap of {worst_gap * 1000:.0f} ms between ticks, "
                    f"while its own work took {busy * 100:.0f} % of the time; system load "
                    f"{os.getloadavg()[0]:.1f}): other processes took the CPU; the systemd unit runs the loop "
                    f"with SCHED_FIFO (loop.realtime_priority) for this")
        if abs(samples - target) > 0.05 * target:
            return (f"{head}: the Arduino's IMU samples came at {samples:.0f} Hz; the loop ticks on them, so "
                    f"loop.rate_hz must match the sketch's IMU rate")
        return f"{head}: IMU samples came at {samples:.0f} Hz and the loop's work took {busy * 100:.0f} % of the time"

    def _wall_check(self, sensor_s: float, backlog: bool) -> None:
        """On the sensor clock, watch the wall clock too: a simulator in real time (the sensor clock
        advancing as fast as the wall) with stalls between ticks is a lab-like run that should be on
        the wall clock, where a stall is seen and counted; say so once, with what was seen."""
        wall = time.monotonic()
        last = self._wall_last
        self._wall_last = wall
        if last is None:
            self._wall_window = (wall, sensor_s, 0, 0.0)
            return
        gap = wall - last
        start_wall, start_sensor, stalls, worst = self._wall_window
        if gap > 4.0 * self.period and backlog:  # held while samples piled up (in lockstep none pile up)
            stalls, worst = stalls + 1, max(worst, gap)
        self._wall_window = (start_wall, start_sensor, stalls, worst)
        if wall - start_wall >= 5.0:
            ratio = (sensor_s - start_sensor) / (wall - start_wall)
            if 0.9 < ratio < 1.1 and stalls and not self._wall_warned:
                self._wall_warned = True
                self.log(f"warning: the simulator runs in real time on the sensor clock, and the daemon was held "
                         f"{stalls} times over {4.0 * self.period * 1000:.0f} ms (worst {worst * 1000:.0f} ms) in "
                         f"{wall - start_wall:.0f} s: on the sensor clock the IMU timeouts cannot see these stalls; "
                         f"real-time SITL belongs on the wall clock (loop.clock = \"wall\", as demo.toml)")
            self._wall_window = (wall, sensor_s, 0, 0.0)

    def _run_sensor_clock(self, max_ticks: int | None) -> None:
        next_tick: float | None = None
        self._wall_last: float | None = None
        self._wall_warned = False
        while not self.stopped and (max_ticks is None or self.stats.ticks < max_ticks):
            ready, _, _ = select.select([self.serial.fileno()], [], [], 1.0)
            if not ready:
                continue
            try:
                data = os.read(self.serial.fileno(), 4096)
            except OSError:
                data = b""
            if not data:
                self.log("serial port closed: the simulator stopped")
                return
            messages = self.uplink.feed(data)
            backlog = sum(isinstance(m, wire.ImuSample) for m in messages) >= 3  # a simulator that did not wait for us
            for msg in messages:
                if not isinstance(msg, wire.ImuSample):
                    self._take_uplink((msg,), 0.0)  # on the sensor clock the arrival time is unused
                    continue
                t = self._imu_time(msg, 0.0)  # on the sensor clock: the sample's own time
                if t is None:
                    continue
                if next_tick is None:
                    next_tick = t
                # Ticks that fell due before this sample (the uplink was silent) run at their own
                # times without it, as they would have on the vehicle: the input ages grow through
                # the gap and the failsafes see it. Then the sample's own tick.
                while next_tick < t - 1e-9:
                    self.stages.start()
                    self._drain_udp(next_tick)
                    self.tick(next_tick)
                    next_tick += self.period
                self._take_imu(msg, t, 0.0)
                if t + 1e-9 >= next_tick:
                    self.stages.start()
                    self._drain_udp(t)
                    self.tick(t)
                    self._wall_check(t, backlog)
                    next_tick += self.period
                if self.notifier.enabled:
                    self.notifier.watchdog()

    def shutdown(self) -> None:
        """Disarm, stop the motors, close the logs (SIGTERM, SIGINT, or the end of the run)."""
        self.notifier.stopping()
        if self.core.mode != Mode.DISARMED:
            self.core.command(self.last_tick_s, Kill())
            self.log("disarmed: daemon stopping")
        stop = self.downlink.encode(wire.ActuatorCommand((0.0, 0.0, 0.0, 0.0), 0.0, False))
        try:
            for _ in range(3):
                self.serial.write(stop)
            self.serial.flush()
        except Exception:
            pass
        self.ground.stop(lambda: self.gate.run_pending(self.last_tick_s))
        for shell in self.shells:
            try:
                shell.close()
            except Exception as exc:
                self.log(f"closing {type(shell).__name__}: {exc!r}")
        self.tlog.close()
        self.flight_log.close()
        self._write_state(running=False)
        self.serial.close()
        self.udp.close()
        up = self.uplink.stats
        mocap = self.mocap.stats
        self.log(f"serial uplink: frames_ok={up.frames_ok} bad_crc={up.bad_crc} truncated={up.truncated} "
                 f"malformed={up.malformed} unknown_id={up.unknown_id} seq_gaps={up.seq_gaps} garbage_bytes={up.garbage_bytes}")
        clock = self.board_clock.stats
        self.log(f"board: boots={self._board_boots} restarts={self._board_restarts} clock_jumps={clock.jumps} "
                 f"odd_stamps_dropped={clock.dropped}" + "".join(f" {k}={v}" for k, v in sorted(self._board_errors.items())))
        foreign_frames = dict((r.value, n) for r, n in mocap.by_reason).get("foreign_source", 0)
        self.log(f"mocap: poses={mocap.poses} bad_frames={mocap.bad_frames} ignored={mocap.ignored_messages} "
                 f"rejected={mocap.rejected_values} foreign_senders={self.mocap_foreign} "
                 f"foreign_systems={foreign_frames} flood_dropped={self.mocap_flood}")
        g = self.ground.stats
        if not self.ground.inline:
            self.log(f"ground thread: {g.rows} ticks in {g.batches} batches, "
                     f"{f'{g.busy_s:.2f} s CPU, ' if self.profile else ''}"
                     f"{g.dropped_rows} ticks dropped{f', {g.dropped_frames} mocap frames not logged' if g.dropped_frames else ''}, "
                     f"{g.errors} errors; core requests: {self.gate.calls} run, "
                     f"{self.gate.deferred} ticks deferred some, {self.gate.withdrawn} withdrawn")
        if self.profile:
            n = max(self.stats.ticks, 1)
            shells = ", ".join(f"{type(shell).__name__} {cpu_s / n * 1e6:.1f}" for shell, cpu_s in zip(self.shells, self._shell_cpu_s))
            self.log(self.stages.report(self.stats.ticks, time.process_time() - self._cpu0, g.busy_s,
                                        self._loop_cpu_s)
                     + f"\n  the ground thread's CPU per tick: flight log {g.log_s / n * 1e6:.1f} µs, {shells or 'no shells'} µs")
        self.log(f"stopped after {self.stats.ticks} ticks, {self.stats.overruns} overruns "
                 f"(worst tick interval {(self.stats.worst_late_s + self.period) * 1000:.2f} ms); motors off")


def _fail(message: str) -> int:
    print(f"mq-companion: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mq-companion", description="morphquad flight daemon")
    parser.add_argument("--config", required=True, help="daemon configuration (deploy/config/lab.toml)")
    parser.add_argument("--check", action="store_true", help="validate the configuration and the links, then exit")
    parser.add_argument("--mission", help="a mission file to fly (with --autostart)")
    parser.add_argument("--autostart", action="store_true", help="arm and start --mission once the estimate has converged")
    parser.add_argument("--serial-port", help="override serial.port (SITL prints its pty path)")
    parser.add_argument("--mocap-port", type=int, help="override mocap.listen_port")
    parser.add_argument("--profile", action="store_true",
                        help="at the end, print where each tick's time went, stage by stage, and the CPU per tick")
    parser.add_argument("--max-ticks", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    try:
        config = load_daemon_config(args.config)
        params = vm.load_vehicle_params(str(config.path(config.vehicle_file))) if config.vehicle_file else vm.VehicleParams()
        gains = load_gains(str(config.path(config.gains_file))) if config.gains_file else None
    except ConfigError as exc:
        return _fail(str(exc))
    core = FlightCore(params, gains, config.flight)
    mission = None
    if args.mission:
        try:
            mission = load_and_validate(read_mission_file(args.mission), args.mission, core.envelope)
        except MissionRejected as exc:
            return _fail(f"mission rejected:\n{exc}")
    if args.autostart and mission is None:
        return _fail("--autostart needs --mission")
    try:
        daemon = Daemon(config, params, core, mission, args.autostart, args.serial_port, args.mocap_port)
    except LogDirError as exc:
        return _fail(str(exc))
    except OSError as exc:
        return _fail(f"cannot open a link: {exc}")
    except ConfigError as exc:  # the parameter overlay or a signing key
        return _fail(str(exc))
    except Exception as exc:  # pyserial raises its own SerialException
        if type(exc).__name__ == "SerialException":
            return _fail(f"cannot open the serial port: {exc}")
        return _fail(f"cannot start: {type(exc).__name__}: {exc}")
    if args.check:
        zenoh_error = daemon.zenoh_error
        daemon.shutdown()
        if zenoh_error:  # flying on without it is a choice for the vehicle, not a passed check
            return _fail(f"configuration {args.config}: the Zenoh ground link cannot open: {zenoh_error}")
        daemon.log(f"configuration {args.config} ok; serial {daemon.serial.port} open; mocap UDP bound")
        return 0
    daemon.profile = args.profile
    daemon.stages.cpu = args.profile  # the CPU time of each stage too (~1 µs a mark)
    daemon.ground.cpu_clock(args.profile)  # and the ground thread's
    daemon.run(args.max_ticks)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
