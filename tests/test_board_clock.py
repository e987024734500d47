"""The board's micros() on the daemon's clock: drift, wraps, odd stamps, jumps and restarts.

Each case was a bug report: one IMU frame with a jumped timestamp, or a board restart, left the
daemon's IMU clock offset wrong for good ("IMU stale: newest sample 9331 ms old" while samples
arrived at 400 Hz, and "IMU lost (312 ms): terminate" in flight).
"""

from __future__ import annotations

import random

import pytest

from companion.links.board_clock import JUMP_CONFIRM, BoardClock

PERIOD_US = 2500


def feed(clock: BoardClock, board_us: list[int], arrivals: list[float]) -> list[float | None]:
    return [clock.time_s(us % 0x100000000, t) for us, t in zip(board_us, arrivals)]


def samples(n: int, start_us: int = 1_000_000, start_s: float = 100.0, drift: float = 0.0, seed: int = 0):
    """A board at 400 Hz whose crystal runs `drift` fast, seen with 0.1–2 ms transport delay."""
    rng = random.Random(seed)
    board = [start_us + k * PERIOD_US for k in range(n)]
    arrivals = [start_s + k * PERIOD_US * 1e-6 * (1.0 - drift) + 1e-4 + rng.random() * 2e-3 for k in range(n)]
    return board, arrivals


def age_of_newest(clock_times: list[float | None], arrivals: list[float]) -> float:
    """How old the newest sample looks at its own arrival (what the IMU-stale check sees)."""
    last = [t for t in clock_times if t is not None][-1]
    return arrivals[-1] - last


def test_steady_samples_map_within_the_transport_delay() -> None:
    board, arrivals = samples(4000)
    times = feed(BoardClock(), board, arrivals)
    assert None not in times
    assert all(0.0 <= a - t <= 2.2e-3 for a, t in zip(arrivals[400:], times[400:]))


@pytest.mark.parametrize("drift", [-0.005, 0.005])
def test_a_drifting_crystal_is_followed_not_accumulated(drift: float) -> None:
    board, arrivals = samples(400 * 60, drift=drift)  # a minute: 300 ms of drift if accumulated
    times = feed(BoardClock(), board, arrivals)
    worst = max(a - t for a, t in zip(arrivals, times))
    assert worst < 0.015  # two windows of drift at most, far below the 50 ms IMU timeout


def test_a_wrap_of_micros_is_unwrapped() -> None:
    board, arrivals = samples(2000, start_us=0x100000000 - 1000 * PERIOD_US)
    times = feed(BoardClock(), board, arrivals)
    steps = [b - a for a, b in zip(times, times[1:])]
    assert min(steps) > 0.0 and max(steps) < 0.01


def test_one_odd_stamp_is_dropped_and_the_clock_stays() -> None:
    board, arrivals = samples(2000)
    board[1000] += 9_331_000  # one frame 9.3 s ahead, valid CRC
    clock = BoardClock()
    times = feed(clock, board, arrivals)
    assert times[1000] is None and clock.stats.dropped == 1 and clock.stats.jumps == 0
    assert age_of_newest(times, arrivals) < 0.003


def test_late_samples_after_a_stall_keep_their_times() -> None:
    """A daemon held off the CPU for 300 ms reads a burst of late samples: they are old, not a jump."""
    board, arrivals = samples(2000)
    arrivals = arrivals[:1000] + [max(a, arrivals[1000] + 0.3) for a in arrivals[1000:1120]] + arrivals[1120:]
    clock = BoardClock()
    times = feed(clock, board, arrivals)
    assert None not in times and clock.stats.jumps == 0
    assert arrivals[1000] - times[1000] == pytest.approx(0.3, abs=0.003)  # its age shows the stall


@pytest.mark.parametrize("jump_us", [9_331_000, -5_000_000, -(0x100000000 - 3_000_000)])
def test_a_jumped_time_base_is_re_synchronised(jump_us: int) -> None:
    board, arrivals = samples(2000, start_us=40_000_000)
    board = board[:1000] + [b + jump_us for b in board[1000:]]
    clock = BoardClock()
    times = feed(clock, board, arrivals)
    assert clock.stats.jumps == 1 and clock.stats.dropped == JUMP_CONFIRM - 1
    assert times[1000 + JUMP_CONFIRM] is not None
    assert all(0.0 <= a - t <= 2.2e-3 for a, t in zip(arrivals[1100:], times[1100:]))


def test_a_restart_with_boot_starts_a_new_time_base_at_once() -> None:
    board, arrivals = samples(2000, start_us=600_000_000)
    board = board[:1000] + [b - 600_000_000 + 300_000 - 1000 * PERIOD_US for b in board[1000:]]  # micros() from 0.3 s
    clock = BoardClock()
    times = feed(clock, board[:1000], arrivals[:1000])
    clock.restart()
    times += feed(clock, board[1000:], arrivals[1000:])
    assert clock.stats.restarts == 1 and clock.stats.dropped == 0
    assert all(0.0 <= a - t <= 2.2e-3 for a, t in zip(arrivals[1000:], times[1000:]))


def test_the_sensor_clock_is_the_board_clock() -> None:
    clock = BoardClock(sensor_clock=True)
    assert clock.time_s(2_500_000, 0.0) == pytest.approx(2.5)


def test_on_the_sensor_clock_a_restart_continues_the_time_and_shows_the_gap() -> None:
    """Lockstep with the emulated firmware: after a watchdog reset micros() counts from 0 again;
    the daemon's time must not go back (its ticks would stop for as long as it had flown), and
    the board's time since its restart shows as a gap the IMU-age failsafes see."""
    clock = BoardClock(sensor_clock=True)
    before = [clock.time_s(us, 0.0) for us in range(2_500, 9_000_001, 2_500)]
    clock.restart()
    after = [clock.time_s(us, 0.0) for us in range(45_000, 100_001, 2_500)]  # the first sample 45 ms after boot
    assert after[0] == pytest.approx(before[-1] + 0.045)
    assert all(b - a == pytest.approx(0.0025) for a, b in zip(after, after[1:]))
    assert clock.stats.restarts == 1 and clock.stats.dropped == 0
