"""The ground side of the daemon, off the 400 Hz loop thread.

On the wall clock (the vehicle, real-time SITL) the loop thread only reads the uplink, steps the
FlightCore and writes the actuator frame. Everything that depends on what a ground station sends
or is merely reporting runs on one ground thread: the ground links (MAVLink and Zenoh: receive,
decode, answer, encode and send telemetry), the flight log, and the event lines on stderr. It is
fed every tick's outputs through a bounded queue (``GroundWorker.publish``: never blocks the loop;
a full queue drops the oldest rows and counts them).

The ground thread never touches the FlightCore itself: it holds a ``CoreProxy``. Reads of what
the core publishes as immutable values (mode, settings, the mission, the envelope) go straight
through; anything that acts on the core (commands, settings, reboot, notices) or reads its
moving state (health, the arming checks) becomes a request on the ``CoreGate``, which the loop
thread runs between ticks, at most ``MAX_CALLS_PER_TICK`` a tick, at that tick's time; the ground
thread waits for the answer (``CALL_TIMEOUT_S``). Mission files are parsed and checked against
the envelope on the ground thread, so a 300-step mission costs the loop nothing: the core skips
a second check of a mission checked against its current envelope (``StartMission.checked_against``).

On the sensor clock (lockstep SITL) time is the simulator's, a stall costs nothing, and the
ground work stays on the loop thread, tick by tick, as before (``inline``): the same classes,
called in place.
"""

from __future__ import annotations

import os
import select
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

from companion import commands as cmds
from companion.mission import validate

MAX_CALLS_PER_TICK = 8  # core requests run between two ticks; the rest wait for the next tick
CALL_TIMEOUT_S = 1.0  # a request the loop has not run by then is withdrawn ("the flight loop did not answer")
QUEUE_TICKS = 800  # 2 s of outputs at 400 Hz waiting for the ground thread; beyond, the oldest rows are dropped
POLL_S = 0.001  # after a round shorter than this the ground thread waits for the next wake-up
# The ground thread runs a round every WAKE_EVERY_TICKS ticks (100 Hz at 400 Hz), or at once when
# an event comes: every row is still written, and the links' streams are 50 Hz at most, but each
# round has a fixed cost (a wake-up, the links' schedules), which at 400 Hz was a fifth of the CPU.
WAKE_EVERY_TICKS = 4
DUTY_MAX = 0.5  # the ground thread works at most this share of the time (a flood then waits, counted)
# The GIL: the ground thread works in the loop's idle time (woken right after each hand-over) and
# gives the GIL back between pieces of work (`yield_gil`), so the loop, waking on an IMU sample,
# takes it within one piece. A long switch interval keeps the ground thread from forcing the GIL
# away from the loop in the middle of a tick (a 0.1 ms interval cost the loop 0.2 ms a tick).
GIL_SWITCH_INTERVAL_S = 0.002
YIELD_S = 5e-5  # a yield long enough for a waiting loop thread to take the GIL


def yield_gil() -> None:
    """Between two pieces of ground work: let a waiting loop thread have the GIL."""
    time.sleep(YIELD_S)


class LoopNotAnswering(RuntimeError):
    """The loop thread did not run a request within its time (stalled or stopping)."""


class _Call:
    __slots__ = ("fn", "claim", "result", "error", "done")

    def __init__(self, fn: Callable[[float], Any]) -> None:
        self.fn = fn
        # Whoever takes `claim` first decides: the loop (it runs the call) or the caller (it gives
        # up). Taken without blocking on either side: the loop thread never waits on a lock that a
        # lower-priority thread holds (no priority inversion).
        self.claim = threading.Lock()
        self.result: Any = None
        self.error: BaseException | None = None
        self.done = threading.Event()


class CoreGate:
    """Requests for the FlightCore from other threads, run by the loop thread between ticks."""

    def __init__(self, max_per_tick: int = MAX_CALLS_PER_TICK) -> None:
        self._queue: deque[_Call] = deque()  # append and popleft are atomic: no lock shared with the loop
        self.max_per_tick = max_per_tick
        self.loop_thread: int | None = None  # set by the loop thread; calls from it run at once
        self.now = 0.0  # the newest tick's time, for calls made on the loop thread
        self.calls = 0
        self.deferred = 0  # ticks that left requests for the next tick (the per-tick budget)
        self.withdrawn = 0

    def call(self, fn: Callable[[float], Any], timeout_s: float = CALL_TIMEOUT_S) -> Any:
        """``fn(now)`` on the loop thread at a tick boundary; its result, or its exception re-raised."""
        if threading.get_ident() == self.loop_thread or self.loop_thread is None:
            return fn(self.now)
        request = _Call(fn)
        self._queue.append(request)
        if not request.done.wait(timeout_s):
            if request.claim.acquire(blocking=False):  # the loop never took it: withdrawn
                self.withdrawn += 1
                raise LoopNotAnswering(f"the flight loop did not answer within {timeout_s:g} s")
            request.done.wait()  # it is running right now: its result is moments away
        if request.error is not None:
            raise request.error
        return request.result

    def run_pending(self, now: float) -> None:
        """On the loop thread, after a tick: up to ``max_per_tick`` requests, oldest first."""
        self.now = now
        queue = self._queue
        if not queue:  # most ticks (an empty popleft raises, and an exception costs the loop more)
            return
        for _ in range(self.max_per_tick):
            try:
                request = queue.popleft()
            except IndexError:
                return
            if not request.claim.acquire(blocking=False):
                continue  # withdrawn by its caller
            try:
                request.result = request.fn(now)
            except BaseException as exc:  # handed to the caller, who reports it
                request.error = exc
            self.calls += 1
            request.done.set()
        if queue:
            self.deferred += 1


class CoreProxy:
    """The FlightCore as the ground thread may use it (the ``Vehicle`` protocol of the links)."""

    def __init__(self, core, gate: CoreGate, timeout_s: float = CALL_TIMEOUT_S) -> None:
        self._core = core
        self._gate = gate
        self._timeout_s = timeout_s

    # Values the core replaces whole (immutable): read at once.
    @property
    def mode(self) -> str:
        return self._core.mode

    @property
    def settings(self):
        return self._core.settings

    @property
    def params(self):
        return self._core.params

    @property
    def config(self):
        return self._core.config

    @property
    def mission(self):
        return self._core.mission

    @property
    def envelope(self):
        return self._core.envelope

    def check_mission(self, mission) -> list:
        """Checked here, on the ground thread, against the envelope the core flies now."""
        return validate(mission, self._core.envelope)

    # What acts on the core or reads its moving state: on the loop thread, between ticks.
    def command(self, now: float, cmd: cmds.Command) -> cmds.CommandResult:
        if isinstance(cmd, cmds.StartMission) and cmd.checked_against is None:
            envelope = self._core.envelope
            if not validate(cmd.mission, envelope):  # the long part, here rather than on the loop
                cmd = cmds.StartMission(cmd.mission, cmd.mission_id, envelope)
            # else unchanged: the core checks it again and refuses it with every reason
        core = self._core
        return self._act(lambda t: core.command(t, cmd))

    def apply_settings(self, now: float, settings) -> cmds.CommandResult:
        core = self._core
        return self._act(lambda t: core.apply_settings(t, settings))

    def reboot(self, now: float, why: str) -> cmds.CommandResult:
        core = self._core
        return self._act(lambda t: core.reboot(t, why))

    def _act(self, fn: Callable[[float], cmds.CommandResult]) -> cmds.CommandResult:
        """`fn` on the loop thread; a loop that does not answer in time is a refusal that says so."""
        try:
            return self._gate.call(fn, self._timeout_s)
        except LoopNotAnswering as exc:
            return cmds.refused(str(exc))

    def notify(self, severity: str, text: str) -> None:
        core = self._core
        try:
            self._gate.call(lambda t: core.notify(severity, text), self._timeout_s)
        except LoopNotAnswering:
            pass

    def health(self, now: float):
        core = self._core
        return self._gate.call(lambda t: core.health(t), self._timeout_s)

    def arming_report(self, now: float) -> tuple[str, ...]:
        core = self._core
        try:
            return self._gate.call(lambda t: core.arming_report(t), self._timeout_s)
        except LoopNotAnswering as exc:
            return (str(exc),)


@dataclass(slots=True)
class GroundStats:
    batches: int = 0
    rows: int = 0
    dropped_rows: int = 0  # outputs the ground thread never saw (it fell behind by QUEUE_TICKS)
    dropped_frames: int = 0  # mocap datagrams not logged (the ground thread fell behind by 4 × QUEUE_TICKS)
    errors: int = 0
    busy_s: float = 0.0  # CPU time of the ground thread's work
    log_s: float = 0.0  # of which the flight log's rows


def _no_clock() -> float:
    return 0.0


class GroundWorker:
    """Runs ``work(now, outputs)`` for every tick's outputs; on its own thread, or ``inline``."""

    def __init__(self, write_row: Callable[[Any, tuple], None], service: Callable[[float, Any], None],
                 log: Callable[[str], None], inline: bool, nice: int = 0,
                 write_frame: Callable[[float, bytes], None] | None = None, cpu_clock: bool = True) -> None:
        self._write_row = write_row
        self.cpu_clock(cpu_clock)
        self._service = service
        self._write_frame = write_frame  # the mocap tlog: each datagram the loop took (`frame`)
        self._frames: deque = deque()
        self._log = log
        self.inline = inline
        self.nice = nice
        self.stats = GroundStats()
        # The loop appends, this thread pops: deque operations are atomic, so the loop thread
        # shares no lock with this one. This thread polls (a lock or an Event would be one).
        self._queue: deque = deque()
        self._stop = False
        self._wake_r, self._wake_w = os.pipe()  # a byte per round: a wake-up that takes no Python lock
        self._handed = 0  # hand-overs since the last wake-up
        os.set_blocking(self._wake_w, False)
        os.set_blocking(self._wake_r, False)  # drained after select: a timeout must not block in read
        self._thread: threading.Thread | None = None

    def cpu_clock(self, on: bool) -> None:
        """Measure `stats.busy_s` and `log_s` (on) or not (they stay 0), before `start`: from the
        thread's CPU clock, a system call of several µs on a VM, so the daemon asks for it with
        --profile only."""
        self._cpu_clock = time.thread_time if on else _no_clock

    def start(self) -> None:
        """Before the loop thread takes SCHED_FIFO: a thread inherits its creator's policy."""
        if self.inline or self._thread is not None:
            return
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        self._thread = threading.Thread(target=self._run, name="mq-ground", daemon=True)
        self._thread.start()

    def frame(self, time_s: float, data: bytes) -> None:
        """The loop thread's hand-over of a datagram it took, to be logged here with the next
        outputs: a file write (and its flush once a second, an fsync if configured) is I/O the
        loop must not wait for."""
        if len(self._frames) < QUEUE_TICKS * 4:
            self._frames.append((time_s, data))
        else:
            self.stats.dropped_frames += 1

    def publish(self, now: float, outputs) -> None:
        """The loop thread's hand-over: O(1), never blocks on the ground thread."""
        if self.inline:
            self._do([(now, outputs)])
            return
        queue = self._queue
        queue.append((now, outputs))
        if len(queue) > QUEUE_TICKS:
            try:
                queue.popleft()
                self.stats.dropped_rows += 1
            except IndexError:
                pass
        self._handed += 1
        if self._handed >= WAKE_EVERY_TICKS or outputs.events:
            self._handed = 0
            try:
                os.write(self._wake_w, b"w")
            except (BlockingIOError, OSError):
                pass  # the pipe is full: the ground thread has wake-ups enough

    def _run(self) -> None:
        # The GIL is shared with the loop thread: whenever this thread holds it, the loop waits for
        # it to run again, so it must not be held off the CPU by other processes (nice below 0),
        # yet it must not be real-time either: a flood would spend the kernel's real-time budget
        # and the kernel would then stop the loop too. Its duty is capped (DUTY_MAX) for the same
        # reason: under a flood it sleeps as long as it worked.
        if self.nice:
            try:
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)
            except OSError as exc:
                self._log(f"ground thread: cannot take nice {self.nice}: {exc.strerror or exc}")
        queue = self._queue
        while True:
            stop = self._stop
            items = []
            try:
                while True:
                    items.append(queue.popleft())
            except IndexError:
                pass
            if items:
                t0 = time.perf_counter()
                self._do(items)
                worked = time.perf_counter() - t0
                if worked > POLL_S:
                    time.sleep(worked * (1.0 - DUTY_MAX) / DUTY_MAX)
            elif stop:
                return
            else:
                select.select([self._wake_r], [], [], 0.05)  # until the next hand-over
                try:
                    os.read(self._wake_r, 4096)
                except OSError:  # BlockingIOError after a timeout: nothing to drain
                    pass

    def _write_frames(self) -> None:
        frames, write_frame = self._frames, self._write_frame
        while frames:
            time_s, data = frames.popleft()
            if write_frame is not None:
                try:
                    write_frame(time_s, data)
                except Exception as exc:
                    self._error("the mocap tlog", exc)

    def _do(self, items: list) -> None:
        clock = self._cpu_clock
        t0 = clock()
        self._write_frames()
        events: list = []
        for now, out in items:
            try:
                self._write_row(out.telemetry, out.events)
            except Exception as exc:
                self._error("the flight log", exc)
            events.extend(out.events)
        self.stats.log_s += clock() - t0
        if not self.inline:
            yield_gil()
        for event in events:
            self._log(f"{event.severity}: {event.text}")
        now, last = items[-1]
        batch = last if len(items) == 1 else _Outputs(last.telemetry, tuple(events), last)
        try:
            self._service(now, batch)
        except Exception as exc:
            self._error("a ground link", exc)
        self.stats.batches += 1
        self.stats.rows += len(items)
        self.stats.busy_s += clock() - t0

    def _error(self, what: str, exc: Exception) -> None:
        self.stats.errors += 1
        if self.stats.errors in (1, 10, 100, 1000):
            self._log(f"{what} failed: {exc!r} ({self.stats.errors} ground errors)")

    def stop(self, pump: Callable[[], None] = lambda: None, timeout_s: float = 5.0) -> None:
        """Finish what is queued, then end the thread; ``pump`` serves the core gate meanwhile
        (the ground thread may be waiting on it)."""
        if self._thread is None:
            return
        self._stop = True
        deadline = time.monotonic() + timeout_s
        while self._thread.is_alive() and time.monotonic() < deadline:
            pump()
            self._thread.join(timeout=0.002)
        if not self._thread.is_alive():
            self._write_frames()  # any handed over after the last outputs
        self._thread = None
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass


class _Outputs:
    """Several ticks' outputs seen as one: the newest telemetry and every event, in order."""

    __slots__ = ("telemetry", "events", "_last")

    def __init__(self, telemetry, events: tuple, last) -> None:
        self.telemetry, self.events, self._last = telemetry, events, last

    def __getattr__(self, name: str):
        return getattr(self._last, name)


__all__ = ["CoreGate", "CoreProxy", "GroundWorker", "LoopNotAnswering", "MAX_CALLS_PER_TICK"]
