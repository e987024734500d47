"""What the simulator knows of the Arduino and of the daemon's clock, once for every runner.

- `MotorWatchdog`: the board's motor watchdog (deploy/arduino/PROTOCOL.md): no valid command
  for `WATCHDOG_TIMEOUT_S` and the motors stop; the board is tripped until its first command.
  The in-process runner's board (sim_bridge/injector.py `FaultInjector`) and SITL's Python board
  (sim_bridge/sitl.py `SimulatedArduino`) both keep it; the emulated firmware keeps its own.
- `SensorClockTicks`: how many ticks the daemon runs on each IMU sample when its clock is the
  sensor clock (companion/daemon/main.py `_run_sensor_clock`): the first tick is at the first
  sample's time; on a sample at t it runs every tick that fell due before t (at their own
  times), then the sample's own tick if one is due by t. Lockstep SITL, with the Python board
  or the firmware, waits for that many actuator frames before it steps on.
"""

from __future__ import annotations

import math
from typing import Any

from mypy_extensions import mypyc_attr

from companion.links.arduino import WATCHDOG_TIMEOUT_S

_EPS_S = 1e-9  # the daemon's tolerance on "due"


@mypyc_attr(serializable=True)
class MotorWatchdog:
    """The board's motor watchdog: `received` each valid command, ask `expired` before driving the
    motors. Each trip (motors stopped after a command had come) is recorded in `trips` as
    (time the motors stopped, time of the last valid command)."""

    def __init__(self) -> None:
        self.last_command: Any = None  # the newest valid command (the caller's type)
        self.last_command_s = -math.inf
        self.trips: list[tuple[float, float]] = []
        self.tripped = True  # PROTOCOL.md: "The board is tripped until the first command arrives"

    def received(self, command: Any, now_s: float) -> None:
        self.last_command, self.last_command_s = command, now_s
        self.tripped = False

    def restart(self) -> None:
        """The board comes out of a reset: no command yet, tripped."""
        self.last_command, self.last_command_s = None, -math.inf
        self.tripped = True

    def expired(self, now_s: float) -> bool:
        """Whether the motors are stopped at `now_s`: no command yet, or none for WATCHDOG_TIMEOUT_S."""
        if self.last_command is None:
            return True
        if now_s - self.last_command_s > WATCHDOG_TIMEOUT_S:
            if not self.tripped:
                self.tripped = True
                self.trips.append((now_s, self.last_command_s))
            return True
        return False


@mypyc_attr(serializable=True)
class SensorClockTicks:
    """The daemon's tick rule on the sensor clock, at `period_s`: `on_sample(t)` → how many ticks
    the sample at `t` lets it run."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.next_tick_s: float | None = None

    def on_sample(self, sample_s: float) -> int:
        if self.next_tick_s is None:
            self.next_tick_s = sample_s
        ticks = 0
        while self.next_tick_s < sample_s - _EPS_S:  # fell due before the sample: run without it
            ticks += 1
            self.next_tick_s += self.period_s
        if sample_s + _EPS_S >= self.next_tick_s:  # the sample's own tick
            ticks += 1
            self.next_tick_s += self.period_s
        return ticks
