"""The Arduino's clock (``micros()``) mapped onto the daemon's clock, through jumps and restarts.

The board stamps each IMU sample with ``micros()`` (uint32, wraps every 71.6 min). On the wall
clock the daemon maps board time onto its own: ``daemon time = board time + offset``, where the
offset is the least ``arrival − board time`` seen (the least transport delay is the best estimate
of it), over a sliding window so that the board's crystal drift (a Nano's resonator: up to
±0.5 %, 5 ms a second) is followed rather than accumulated.

What the board's clock can do, and what this does about it:

- **wrap** (every 71.6 min): unwrapped;
- **restart** (a watchdog reset, a brown-out, a flash): the board sends BOOT first; ``restart()``
  forgets the old time base, and the next sample starts a new one;
- **jump** (a corrupted stamp that passed the CRC, a restart whose BOOT was lost): a sample that
  looks earlier than any transport allows (its offset ``JUMP_S`` below the estimate: board time
  jumped ahead), or more than ``LATE_JUMP_S`` late (board time went back), is not used; if
  ``JUMP_CONFIRM`` samples in a row agree on a new offset (within ``AGREE_S``), the clock
  re-synchronises on it and counts a jump, otherwise the odd sample is dropped and counted. Never
  a permanent wrong offset. Samples that are merely late (the daemon was held off the CPU) keep
  their true, older times, so the IMU-age failsafes see the delay; a sample older than the one
  before it is dropped (the core's samples stay in time order).

On the sensor clock (lockstep with a simulator) board time is the daemon's time, and there is no
arrival time to map with: after a BOOT the new ``micros()`` count continues from the last sample
before it, so the daemon's clock never goes back and the gap shows as at least the board's time
since its restart (a watchdog reset of the emulated firmware: 60 ms of hang, then its start-up).

Pure: no I/O, no clock of its own (arrival times are the caller's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

WRAP_US = 0x100000000
JUMP_S = 0.05  # a sample this much earlier than the least delay allows: the board's time jumped ahead
LATE_JUMP_S = 1.0  # this much later: its time went back (a stalled daemon sees late samples, not jumps)
AGREE_S = 0.005  # samples of one new time base agree on the offset this closely
JUMP_CONFIRM = 3  # this many in a row make a new time base (7.5 ms at 400 Hz)
WINDOW_S = 1.0  # the offset is the least delay over the last one to two windows


@dataclass(slots=True)
class BoardClockStats:
    restarts: int = 0  # BOOT messages (time base forgotten)
    jumps: int = 0  # re-synchronisations on a new time base without a BOOT
    dropped: int = 0  # samples not used: an odd stamp, or one of a new time base not yet confirmed
    last_jump_s: float = 0.0  # the size of the newest jump (new offset − old)


class BoardClock:
    """``time_s(time_us, arrival_s)`` → the sample's time on the daemon's clock, or None (dropped)."""

    def __init__(self, sensor_clock: bool = False) -> None:
        self.sensor_clock = sensor_clock  # lockstep: board time is the daemon's time (no offset)
        self.stats = BoardClockStats()
        self._sensor_base_s = 0.0  # sensor clock: daemon time of the board's newest (re)start
        self._sensor_last_s = 0.0  # sensor clock: the newest sample's time
        self._reset()

    def _reset(self) -> None:
        self._last_us: int | None = None
        self._wraps = 0
        self.offset_s: float | None = None
        self._window_min = math.inf  # the least offset in the current window
        self._previous_min = math.inf  # and in the one before
        self._window_end = -math.inf
        self._candidates: list[float] = []
        self._last_board_s = -math.inf
        self._before_odd: tuple[int | None, int] = (None, 0)

    def restart(self) -> None:
        """The board said BOOT: its micros() starts again from zero."""
        self.stats.restarts += 1
        self._sensor_base_s = self._sensor_last_s
        self._reset()

    def _unwrap(self, time_us: int) -> float:
        last = self._last_us
        if last is not None and time_us < last and last - time_us > WRAP_US // 2:
            self._wraps += 1
        self._last_us = time_us
        return (time_us + self._wraps * WRAP_US) * 1e-6

    def time_s(self, time_us: int, arrival_s: float) -> float | None:
        if self.sensor_clock:
            t = self._sensor_last_s = self._sensor_base_s + self._unwrap(time_us)
            return t
        last_us, wraps = self._last_us, self._wraps
        board_s = self._unwrap(time_us)
        offset = arrival_s - board_s
        if self.offset_s is None:
            self._start(offset, arrival_s)
            self._last_board_s = board_s
            return board_s + offset
        if offset < self.offset_s - JUMP_S or offset > self.offset_s + LATE_JUMP_S:
            if not self._candidates:  # an odd stamp must not move the unwrapping either
                self._before_odd = (last_us, wraps)
            agree = not self._candidates or abs(offset - self._candidates[-1]) <= AGREE_S
            self._candidates = self._candidates + [offset] if agree else [offset]
            if len(self._candidates) < JUMP_CONFIRM:
                self.stats.dropped += 1
                return None
            self.stats.jumps += 1
            self.stats.last_jump_s = min(self._candidates) - self.offset_s
            self._start(min(self._candidates), arrival_s)
            self._last_board_s = board_s
            return board_s + self.offset_s
        if self._candidates:  # the odd samples were odd: back on the old time base
            self._candidates = []
            self._last_us, self._wraps = self._before_odd
            board_s = self._unwrap(time_us)
            offset = arrival_s - board_s
        if arrival_s >= self._window_end:
            self._previous_min, self._window_min = self._window_min, math.inf
            self._window_end = arrival_s + WINDOW_S
        self._window_min = min(self._window_min, offset)
        self.offset_s = min(self._window_min, self._previous_min)
        if board_s <= self._last_board_s:
            self.stats.dropped += 1  # a repeated or out-of-order stamp
            return None
        self._last_board_s = board_s
        return board_s + self.offset_s

    def _start(self, offset: float, arrival_s: float) -> None:
        self.offset_s = offset
        self._window_min, self._previous_min = offset, math.inf
        self._window_end = arrival_s + WINDOW_S
        self._candidates = []


__all__ = ["BoardClock", "BoardClockStats", "JUMP_S", "JUMP_CONFIRM"]
