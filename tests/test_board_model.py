"""The simulator's board model (sim_bridge/board.py): the motor watchdog and the daemon's sensor-clock ticks."""

from __future__ import annotations

from companion.links.arduino import WATCHDOG_TIMEOUT_S
from sim_bridge.board import MotorWatchdog, SensorClockTicks

P = 1.0 / 400.0


def test_the_watchdog_is_tripped_until_the_first_command_and_records_each_trip_once():
    dog = MotorWatchdog()
    assert dog.tripped and dog.expired(0.0) and dog.trips == []  # no command yet: not a trip
    dog.received("cmd", 1.0)
    assert not dog.tripped and not dog.expired(1.0 + WATCHDOG_TIMEOUT_S)  # at the limit: still driving
    assert dog.expired(1.0 + WATCHDOG_TIMEOUT_S + 0.001) and dog.expired(2.0)
    assert dog.trips == [(1.0 + WATCHDOG_TIMEOUT_S + 0.001, 1.0)]  # once, at the first expired tick
    dog.received("cmd", 3.0)
    assert not dog.expired(3.01)
    dog.restart()
    assert dog.last_command is None and dog.tripped and dog.expired(3.02) and len(dog.trips) == 1


def test_each_sample_runs_the_ticks_due_by_then_and_a_gap_runs_the_missed_ones():
    ticks = SensorClockTicks(P)
    assert [ticks.on_sample(k * P) for k in range(3)] == [1, 1, 1]  # the first at the first sample
    assert ticks.on_sample(12 * P) == 10  # 3P..11P fell due in the silence, then the sample's own
    fast = SensorClockTicks(P)  # samples twice as fast as the loop
    assert [fast.on_sample(k * P / 2) for k in range(5)] == [1, 0, 1, 0, 1]
    late = SensorClockTicks(P)
    assert late.on_sample(5.0) == 1 and late.on_sample(5.0 + P - 1e-10) == 1  # within the daemon's 1e-9 s
