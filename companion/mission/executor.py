"""The mission executor: turns a validated mission's steps into setpoints and fold commands.

Steps run one after another; each starts from where the previous one's reference ended, so
the reference never jumps. A step with `at_s` starts no earlier than that mission time. A
`parallel` morph starts as soon as the step before it has started (and its own `at_s` has
come), while that step keeps flying; the next step that is not parallel waits for all of
them. Positions are of the centre frame {F_c} (what motion capture sees). Pure: `update`
takes `now` and the estimate and returns data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mypy_extensions import mypyc_attr

from companion.control.types import Setpoint
from companion.mission.schema import (
    Circle, Direction, Goto, Grasp, Hover, Land, Mission, Morph, Release, Step, Takeoff, TraverseGap,
)
from companion.mission.trajectory import Arc, Hold, Line, Sample, Vec3

_FOLD_DONE_RAD = math.radians(0.5)
_ZERO: Vec3 = (0.0, 0.0, 0.0)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class _Fold:
    """A leg that commands a fold angle and waits until it is reached, then `hold_s` more."""

    target_rad: float
    rate_rad_s: float | None
    hold_s: float


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class _Wait:
    """A leg that holds the reference still for `duration_s`."""

    duration_s: float


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class _Touchdown:
    """A leg that descends along `line` (to below the floor) and never ends by itself: the flight
    core's touchdown detector (`FlightCore._land_detect`, the one there is) disarms on the floor."""

    line: Line


_Leg = Line | Hold | Arc | _Fold | _Wait | _Touchdown


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class ExecutorLimits:
    """What the executor needs to know about the vehicle (built from the vehicle model)."""

    fold_min_rad: float
    fold_max_rad: float
    servo_max_rad: float
    width_stretched_m: float
    grasp_clearance_m: float  # centre-frame height above an object's top at which the gripper closes on it
    landed_height_m: float  # centre-frame height when standing on the floor
    gap_margin_m: float
    gap_speed_m_s: float = 0.3  # through a gap
    gap_standoff_m: float = 0.6  # entry and exit points, from the gap's centre
    settle_s: float = 0.5  # pause before closing the gripper and after a morph inside a gap


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class MissionCommand:
    """The executor's output for one tick."""

    setpoint: Setpoint
    fold_rad: float
    fold_rate_rad_s: float | None  # None: as fast as the servo allows
    step_index: int  # index into mission.steps of the step flying now (−1 before start)
    step_kind: str
    phase: str  # what the step is doing, for people
    finished: bool

    def __init__(
        self, setpoint: Setpoint, fold_rad: float, fold_rate_rad_s: float | None, step_index: int, step_kind: str,
        phase: str, finished: bool,
    ) -> None:
        object.__setattr__(self, "setpoint", setpoint)
        object.__setattr__(self, "fold_rad", fold_rad)
        object.__setattr__(self, "fold_rate_rad_s", fold_rate_rad_s)
        object.__setattr__(self, "step_index", step_index)
        object.__setattr__(self, "step_kind", step_kind)
        object.__setattr__(self, "phase", phase)
        object.__setattr__(self, "finished", finished)


@mypyc_attr(serializable=True)
class _Runner:
    """One step being flown. Subclasses fill in `update`."""

    def __init__(self, step: Step, start_w_m: Vec3, yaw_rad: float, now: float) -> None:
        self.step = step
        self.t0 = now
        self.yaw_rad = yaw_rad
        self.start_w_m = start_w_m
        self.phase = step.kind
        self.fold: float | None = None  # a fold target this step commands
        self.fold_rate: float | None = None
        self.done = False
        self.index = -1
        self.last: Sample = (start_w_m, _ZERO, _ZERO)  # the reference last returned

    def reference(self, now: float, estimate_w_m: Vec3, velocity_w_m_s: Vec3, fold_rad: float) -> Sample:
        raise NotImplementedError


@mypyc_attr(serializable=True)
class _Path(_Runner):
    """A list of legs (trajectories, holds and fold actions) flown in order."""

    def __init__(self, step: Step, start_w_m: Vec3, yaw_rad: float, now: float, legs: list[tuple[str, _Leg]]) -> None:
        super().__init__(step, start_w_m, yaw_rad, now)
        self.legs = legs
        self.leg = 0
        self.leg_t0 = now

    def reference(self, now: float, estimate_w_m: Vec3, velocity_w_m_s: Vec3, fold_rad: float) -> Sample:
        while self.leg < len(self.legs):
            name, leg = self.legs[self.leg]
            self.phase = name
            t = now - self.leg_t0
            if isinstance(leg, _Fold):
                self.fold, self.fold_rate = leg.target_rad, leg.rate_rad_s
                hold_s = leg.hold_s
                reached = abs(fold_rad - leg.target_rad) <= _FOLD_DONE_RAD
                if not reached:
                    self.leg_t0 = now
                    return self.last
                if t < hold_s:
                    return self.last
            elif isinstance(leg, _Wait):
                if t < leg.duration_s:
                    return self.last
            elif isinstance(leg, _Touchdown):
                self.last = leg.line.sample(t)
                return self.last
            else:
                sample = leg.sample(t)
                self.last = sample
                if t < leg.duration_s:
                    return sample
                self.last = (sample[0], _ZERO, _ZERO)
            self.leg += 1
            self.leg_t0 = now
        self.done = True
        return self.last


def _line(a: Vec3, b: Vec3, speed: float, accel: float) -> Line:
    return Line(a, b, speed, accel)


@mypyc_attr(serializable=True)
class MissionExecutor:
    """Flies one mission. Create it when the mission starts; call `update` every tick."""

    def __init__(self, mission: Mission, limits: ExecutorLimits, now: float, start_w_m: Vec3,
                 yaw_rad: float = 0.0, fold_rad: float = 0.0) -> None:
        self.mission = mission
        self.limits = limits
        self.t0 = now
        self._index = 0
        self._blocking: _Runner | None = None
        self._parallel: list[_Runner] = []
        self._parallel_pending: list[tuple[int, Morph]] = []  # (index into the steps, the step)
        self._ref_w_m = start_w_m
        self._yaw = yaw_rad
        self._fold = fold_rad
        self._fold_rate: float | None = None
        self._last: Sample = (start_w_m, _ZERO, _ZERO)
        self._next_index = 0
        self.finished = False
        self._command: MissionCommand | None = None  # the last tick's (see the end of `update`)

    # --- step construction ---------------------------------------------------------------

    def _fold_target(self, step: Morph) -> float:
        lim = self.limits
        return step.target_fold_rad(lim.fold_min_rad, lim.fold_max_rad, lim.servo_max_rad)

    def _make(self, step: Step, now: float) -> _Runner:
        lim, mission, start = self.limits, self.mission, self._ref_w_m
        d = mission.defaults
        yaw = self._yaw
        legs: list[tuple[str, _Leg]]
        if isinstance(step, Takeoff):
            target = (start[0], start[1], step.altitude_m)
            legs = [("climb", _line(start, target, step.speed_m_s, d.accel_m_s2))]
        elif isinstance(step, Goto):
            if step.yaw_rad is not None:
                yaw = step.yaw_rad
            legs = [("fly", _line(start, step.position_w_m, step.speed_m_s, step.accel_m_s2))]
        elif isinstance(step, Hover):
            point = step.position_w_m or start
            legs = []
            if math.dist(point, start) > 1e-6:
                legs.append(("move", _line(start, point, d.speed_m_s, d.accel_m_s2)))
            legs.append(("hold", Hold(point, step.duration_s)))
        elif isinstance(step, Morph):
            legs = [("fold", _Fold(self._fold_target(step), step.rate_rad_s, 0.0))]
        elif isinstance(step, Circle):
            arc = Arc(step.centre_w_m, step.altitude_m, step.radius_m, step.period_s, step.laps,
                      step.direction is Direction.CCW, step.start_phase_rad)
            legs = []
            if math.dist(arc.start_w_m, start) > 0.01:
                legs.append(("to start", _line(start, arc.start_w_m, d.speed_m_s, d.accel_m_s2)))
            legs.append((f"circle ({step.laps:g} laps)", arc))
        elif isinstance(step, Grasp):
            obj = mission.object_named(step.object_name)
            if obj is None:  # the loader and the validator reject such a mission
                raise ValueError(f"grasp of an unknown object {step.object_name!r}")
            top = obj.top_w_m
            grasp_at = (top[0], top[1], top[2] + lim.grasp_clearance_m)
            above = (top[0], top[1], grasp_at[2] + step.approach_height_m)
            legs = []
            if math.dist(start, above) > 0.01:
                legs.append(("approach", _line(start, above, d.speed_m_s, d.accel_m_s2)))
            if step.approach_height_m > 0.0:
                legs.append(("descend", _line(above, grasp_at, step.descend_speed_m_s, d.accel_m_s2)))
            legs += [("settle", _Wait(lim.settle_s)),
                     ("close gripper", _Fold(lim.fold_max_rad, None, step.hold_s))]
            if step.approach_height_m > 0.0:
                legs.append(("lift", _line(grasp_at, above, step.descend_speed_m_s, d.accel_m_s2)))
        elif isinstance(step, Release):
            legs = [("open gripper", _Fold(lim.fold_min_rad, None, step.hold_s))]
        elif isinstance(step, TraverseGap):
            gap = mission.gap_named(step.gap_name)
            if gap is None:  # the loader and the validator reject such a mission
                raise ValueError(f"traverse of an unknown gap {step.gap_name!r}")
            margin = lim.gap_margin_m if step.margin_m is None else step.margin_m
            direction = (math.cos(gap.normal_rad), math.sin(gap.normal_rad), 0.0)
            cx, cy, cz = gap.centre_w_m
            off = lim.gap_standoff_m + gap.wall_thickness_m / 2.0
            entry = (cx - direction[0] * off, cy - direction[1] * off, cz)
            exit_ = (cx + direction[0] * off, cy + direction[1] * off, cz)
            yaw = gap.normal_rad  # body x along the passage: the narrow side (side + D) faces the walls
            needs_fold = lim.width_stretched_m + margin > gap.width_m
            legs = [("to gap", _line(start, entry, d.speed_m_s, d.accel_m_s2))]
            if needs_fold:
                legs.append(("contract", _Fold(lim.fold_max_rad, None, lim.settle_s)))
            legs.append(("pass", _line(entry, exit_, lim.gap_speed_m_s, d.accel_m_s2)))
            if needs_fold:
                legs.append(("recover", _Fold(lim.fold_min_rad, None, lim.settle_s)))
        elif isinstance(step, Land):
            floor = (start[0], start[1], lim.landed_height_m - 0.1)
            line = _line(start, floor, step.speed_m_s, d.accel_m_s2)
            legs = [("descend", _Touchdown(line))]
        else:  # pragma: no cover - the loader admits no other kind
            raise ValueError(f"unknown step {step!r}")
        self._yaw = yaw
        return _Path(step, start, yaw, now, legs)

    # --- the tick ----------------------------------------------------------------------

    def _ready(self, step: Step, now: float) -> bool:
        return step.at_s is None or now - self.t0 >= step.at_s - 1e-9  # the mission time against at_s

    def update(self, now: float, position_w_m: Vec3, velocity_w_m_s: Vec3, fold_rad: float) -> MissionCommand:
        """Advance the mission; `fold_rad` is the flight core's estimate of the arms' fold angle."""
        steps = self.mission.steps
        # Parallel morphs: start when due, retire when done.
        if self._parallel_pending:
            for entry in list(self._parallel_pending):
                if self._ready(entry[1], now):
                    self._parallel_pending.remove(entry)
                    self._parallel.append(self._make_parallel(entry[1], now))
        if self._parallel:
            for runner in self._parallel:
                runner.reference(now, position_w_m, velocity_w_m_s, fold_rad)
                if runner.fold is not None:
                    self._fold, self._fold_rate = runner.fold, runner.fold_rate
            self._parallel = [r for r in self._parallel if not r.done]

        while not self.finished:
            if self._blocking is None:
                if self._index >= len(steps):
                    if not self._parallel and not self._parallel_pending:
                        self.finished = True
                    break
                step = steps[self._index]
                if self._parallel or self._parallel_pending or not self._ready(step, now):
                    break
                self._blocking = self._make(step, now)
                self._blocking.index = self._index
                # Morphs marked parallel right after it fly alongside it.
                k = self._index + 1
                while k < len(steps) and isinstance(morph := steps[k], Morph) and morph.parallel:
                    self._parallel_pending.append((k, morph))
                    k += 1
                self._next_index = k
            runner = self._blocking
            self._last = runner.reference(now, position_w_m, velocity_w_m_s, fold_rad)
            if runner.fold is not None:
                self._fold, self._fold_rate = runner.fold, runner.fold_rate
            if not runner.done:
                break
            self._ref_w_m = runner.last[0]  # the next step starts where this reference ended
            self._blocking = None
            self._index = self._next_index
            # The pending parallel morphs may be due right now.
            for entry in list(self._parallel_pending):
                if self._ready(entry[1], now):
                    self._parallel_pending.remove(entry)
                    self._parallel.append(self._make_parallel(entry[1], now))

        position, velocity, accel = self._last
        if self._blocking is None and (self.finished or self._parallel or self._parallel_pending):
            position, velocity, accel = self._ref_w_m, _ZERO, _ZERO
        current = self._blocking
        index = current.index if current else (len(steps) if self.finished else self._index)
        kind = current.step.kind if current else ("done" if self.finished else "waiting")
        phase = current.phase if current else ("mission complete" if self.finished else "waiting")
        # While nothing in it changed (a hold, a fold, a wait: the same objects as on the last tick),
        # the last tick's command is the command: a frozen dataclass costs ~1 700 instructions a
        # field to build, and this one and its setpoint (12 fields) were 4 % of a hovering step.
        last = self._command
        if last is not None:
            sp = last.setpoint
            if (sp.position_w_m is position and sp.velocity_w_m_s is velocity and sp.accel_w_m_s2 is accel
                    and sp.yaw_rad is self._yaw and last.fold_rad is self._fold and last.fold_rate_rad_s is self._fold_rate
                    and last.step_index is index and last.step_kind is kind and last.phase is phase
                    and last.finished is self.finished):
                return last
        self._command = MissionCommand(
            setpoint=Setpoint(position, velocity, accel, self._yaw, 0.0),
            fold_rad=self._fold, fold_rate_rad_s=self._fold_rate, step_index=index, step_kind=kind, phase=phase,
            finished=self.finished)
        return self._command

    def _make_parallel(self, step: Morph, now: float) -> _Runner:
        runner = _Path(step, self._ref_w_m, self._yaw, now, [("fold", _Fold(self._fold_target(step), step.rate_rad_s, 0.0))])
        return runner
