"""In-process lockstep: plant, sensors, a controller callable and a schedule, in simulated time.

A plain loop: step k is at time k·dt; sensors sample when due; the controller runs at its
own rate on the samples that arrived since its last tick and its command is held until the
next tick; scheduled actions fire at their times. No sleeps, no threads, no clock: the same
seed flies the same trajectory bit for bit, however fast the machine is.

Two things of the real vehicle can be switched on in the plant's config (both off by default):
the board's ESC outputs (`EscConfig`: refresh and pulse resolution, sim_bridge/actuation.py), and
the flight computer's loop timing (`LoopTiming`: ticks late by up to a period, stalls during
which the controller is not called and the board holds its last command — with an injector,
its motor watchdog cuts the motors past 75 ms; the first tick after a stall gets every sample
that queued up).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np
from mypy_extensions import mypyc_attr

from companion.messages import ActuatorCommand, ImuSample, LinkStatus, MocapPose
from sim_bridge.actuation import Esc
from sim_bridge.injector import FaultInjector
from sim_bridge.plant import Plant, PlantTruth
from sim_bridge.sensors import Imu, Mocap


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class Observation:
    """What reached the flight computer since the controller's last tick, and the links' state
    (`links`: the default LinkStatus when the run has no `injector` playing the board)."""

    time_s: float
    mocap: tuple[MocapPose, ...]
    imu: tuple[ImuSample, ...]
    links: LinkStatus = LinkStatus()

    def __init__(
        self, time_s: float, mocap: tuple[MocapPose, ...], imu: tuple[ImuSample, ...],
        links: LinkStatus = LinkStatus(),
    ) -> None:
        object.__setattr__(self, "time_s", time_s)
        object.__setattr__(self, "mocap", mocap)
        object.__setattr__(self, "imu", imu)
        object.__setattr__(self, "links", links)


Controller = Callable[[float, Observation], ActuatorCommand]


class Action(Protocol):
    """Something a schedule does to the simulation at a given time."""

    def apply(self, sim: "LockstepSim") -> None: ...


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class At:
    """One entry of a schedule: `action` at `time_s`."""

    time_s: float
    action: Action


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class Trajectory:
    """A logged run: arrays sampled at the log rate, plus what happened."""

    time_s: np.ndarray  # (N,)
    position_w_m: np.ndarray  # (N, 3) centre frame
    velocity_w_m_s: np.ndarray  # (N, 3)
    attitude_wxyz: np.ndarray  # (N, 4)
    rate_b_rad_s: np.ndarray  # (N, 3)
    rotor_speed_rad_s: np.ndarray  # (N, 4)
    fold_rad: np.ndarray  # (N,)
    mass_kg: np.ndarray  # (N,)
    events: tuple[tuple[float, str], ...]
    contacts: tuple[tuple[float, str, str], ...]
    min_clearance_m: float
    touchdowns: tuple[tuple[float, float], ...]
    final: PlantTruth


@mypyc_attr(serializable=True)
@dataclass(slots=True)
class LockstepSim:
    """The loop's state; `run` drives it. Actions in the schedule receive it."""

    plant: Plant
    controller: Controller
    controller_rate_hz: float = 400.0
    schedule: tuple[At, ...] = ()
    log_rate_hz: float = 100.0
    mocap: Mocap | None = None
    imu: Imu | None = None
    injector: FaultInjector | None = None  # the board, the links and a fault schedule (sim_bridge/injector.py)
    esc: Esc | None = None  # the board's ESC outputs (sim_bridge/actuation.py); from the plant's EscConfig if set
    ticks: list[float] = field(default_factory=list)  # times the controller was called, when the loop timing is perturbed
    _rows: list[PlantTruth] = field(default_factory=list)

    def __post_init__(self) -> None:
        config = self.plant.config
        if self.mocap is None:
            self.mocap = Mocap(config.mocap, self.plant.noise("mocap"))
        if self.imu is None:
            self.imu = Imu(config.imu, self.plant.noise("imu"))
        if self.esc is None and (config.esc.refresh_hz > 0.0 or config.esc.pulse_step_us > 0.0):
            self.esc = Esc(self.plant.params, config.esc, self.plant.noise("esc"))
        timing = config.loop
        if not 0.0 <= timing.late_max_s <= 1.0 / self.controller_rate_hz + 1e-12:
            raise ValueError(f"loop late_max_s must be within 0 and one period ({1.0 / self.controller_rate_hz:g} s), "
                             f"got {timing.late_max_s}")
        for stall in timing.stalls:
            if not (stall.at_s >= 0.0 and stall.duration_s > 0.0):
                raise ValueError(f"a loop stall needs at_s ≥ 0 and duration_s > 0, got {stall}")

    def run(self, duration_s: float, until: Callable[[], bool] | None = None) -> Trajectory:
        """Fly for `duration_s` of simulated time, or until `until()` is true (checked each tick)."""
        plant = self.plant
        dt = plant.dt_s
        steps = int(round(duration_s / dt))
        schedule = sorted(self.schedule, key=lambda entry: entry.time_s)
        next_action = 0
        tick_period = 1.0 / self.controller_rate_hz
        next_tick = plant.time_s
        log_period = 1.0 / self.log_rate_hz
        next_log = plant.time_s
        mocap_buf: list[MocapPose] = []
        imu_buf: list[ImuSample] = []
        command = ActuatorCommand((0.0, 0.0, 0.0, 0.0), 0.0, False)
        rows = self._rows
        n_actions = len(schedule)
        mocap, imu, controller = self.mocap, self.imu, self.controller
        assert mocap is not None and imu is not None  # __post_init__ made them
        injector = self.injector
        esc = self.esc
        timing = plant.config.loop
        stalls = sorted(timing.stalls, key=lambda s: s.at_s)
        late_max = timing.late_max_s
        jitter = plant.noise("loop").uniform if late_max > 0.0 else None
        perturbed = bool(stalls) or jitter is not None
        t_grid, k_tick, stalled = next_tick, 0, False  # ticks stay on the grid t_grid + k·period; lateness does not accumulate
        due = next_tick + (late_max * jitter() if jitter is not None else 0.0)
        for _ in range(steps):
            now = plant.time_s
            while next_action < n_actions and schedule[next_action].time_s <= now + 1e-12:
                schedule[next_action].action.apply(self)
                next_action += 1
            if injector is not None:
                injector.advance(now)
                poses = injector.mocap(mocap.poll(plant))
                samples = injector.imu(imu.poll(plant))
            else:
                poses = mocap.poll(plant)
                samples = imu.poll(plant)
            if poses:
                mocap_buf.extend(poses)
            if samples:
                imu_buf.extend(samples)
            if not perturbed:
                tick = now + 1e-12 >= next_tick
            elif now + 1e-12 < due:
                tick = False
            else:
                stall = next((s for s in stalls if s.at_s <= now + 1e-12 < s.at_s + s.duration_s), None)
                tick = stall is None
                if stall is not None:
                    due = stall.at_s + stall.duration_s  # the loop is stuck; it runs again when the stall ends
                    stalled = True
                else:
                    self.ticks.append(now)
                    # The next tick: the next grid point; after a stall, the next one after now (the ticks
                    # it missed are not made up).
                    k_tick = int((now - t_grid) / tick_period + 1e-9) + 1 if stalled else k_tick + 1
                    stalled = False
                    due = t_grid + k_tick * tick_period + (late_max * jitter() if jitter is not None else 0.0)
            if tick:
                if injector is not None:
                    command = controller(now, Observation(now, tuple(mocap_buf), tuple(imu_buf), injector.link_status(now)))
                    injector.sent(now, command)
                else:
                    command = controller(now, Observation(now, tuple(mocap_buf), tuple(imu_buf)))
                mocap_buf.clear()
                imu_buf.clear()
                next_tick += tick_period
                if until is not None and until():
                    break
            if now + 1e-12 >= next_log:
                rows.append(plant.truth())
                next_log += log_period
            board = command if injector is None else injector.applied(now)
            plant.step(board if esc is None else esc.output(now, board))
        rows.append(plant.truth())
        return self._trajectory()

    def _trajectory(self) -> Trajectory:
        rows = self._rows
        plant = self.plant
        return Trajectory(
            time_s=np.array([r.time_s for r in rows]),
            position_w_m=np.array([r.position_w_m for r in rows]),
            velocity_w_m_s=np.array([r.velocity_w_m_s for r in rows]),
            attitude_wxyz=np.array([r.attitude_wxyz for r in rows]),
            rate_b_rad_s=np.array([r.rate_b_rad_s for r in rows]),
            rotor_speed_rad_s=np.array([r.rotor_speed_rad_s for r in rows]),
            fold_rad=np.array([r.fold_rad for r in rows]),
            mass_kg=np.array([r.mass_kg for r in rows]),
            events=tuple(plant.events),
            contacts=tuple(plant.contacts.contacts),
            min_clearance_m=plant.contacts.min_clearance_m,
            touchdowns=tuple(plant.touchdowns),
            final=rows[-1],
        )


def hold_command(command: ActuatorCommand) -> Controller:
    """A controller that ignores its inputs and holds one command (open loop)."""

    def controller(now: float, observation: Observation) -> ActuatorCommand:
        return command

    return controller
