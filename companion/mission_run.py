"""The flight core's mission bookkeeping: the pilot's mission (flying or paused), the executor that
flies it (or a take-off or a landing), where a hold paused it, and its progress.

A mission paused by a hold or a failsafe is remembered at the step it was flying; Resume flies the
rest from there (step numbers stay those of the whole mission). Pure: no clock, no I/O.
"""

from __future__ import annotations

from dataclasses import replace

from mypy_extensions import mypyc_attr

from companion.messages import Vec3
from companion.mission.executor import ExecutorLimits, MissionCommand, MissionExecutor
from companion.mission.schema import Mission


@mypyc_attr(serializable=True)
class MissionRun:
    """`mission` (the pilot's, flying or paused; None: none) and its `mission_id`; `executor`
    (flying a mission, a take-off or a landing; None: nothing)."""

    __slots__ = ("mission", "mission_id", "executor", "paused_step", "_offset", "_announced", "_index")

    def __init__(self) -> None:
        self.mission: Mission | None = None
        self.mission_id = ""
        self.executor: MissionExecutor | None = None
        self.paused_step = -1  # the step a hold paused (Resume continues from it); −1: none
        self._offset = 0  # the executor flies the mission from this step on (after a Resume)
        self._announced = -1  # the executor's step last announced
        self._index = -1  # the executor's step now

    def fly(self, now: float, flown: Mission, limits: ExecutorLimits, start_w_m: Vec3, yaw_rad: float,
            fold_rad: float, offset: int = 0) -> None:
        """Start an executor on `flown` (the pilot's mission, a take-off or a landing) from `start_w_m`."""
        self.executor = MissionExecutor(flown, limits, now, start_w_m, yaw_rad, fold_rad)
        self._offset = offset
        self._announced = -1

    def adopt(self, mission: Mission, mission_id: str) -> None:
        """`mission` is the pilot's now (the executor flies it)."""
        self.mission, self.mission_id, self.paused_step = mission, mission_id, -1

    def forget(self) -> None:
        """No pilot's mission any more (landed, aborted, replaced by offboard)."""
        self.mission, self.mission_id, self.paused_step = None, "", -1

    def stop(self) -> None:
        """The executor stops (a hold, a failsafe, a disarm); the mission is kept if paused."""
        self.executor = None

    def pause(self) -> None:
        """Leaving a running mission (hold, or a failsafe): remember its step for Resume."""
        if self.executor is not None and self.mission is not None:
            self.paused_step = self._offset + max(self._index, 0)

    @property
    def paused(self) -> bool:
        return self.mission is not None and self.paused_step >= 0

    def resume(self, now: float, limits: ExecutorLimits, start_w_m: Vec3, yaw_rad: float, fold_rad: float) -> int:
        """Fly the paused mission's remaining steps (their start times dropped); the step it resumed at."""
        assert self.mission is not None and self.paused_step >= 0, "resume only a paused mission"
        at = self.paused_step
        rest = tuple(replace(step, at_s=None) for step in self.mission.steps[at:])
        self.fly(now, replace(self.mission, steps=rest), limits, start_w_m, yaw_rad, fold_rad, offset=at)
        self.paused_step = -1
        return at

    def follow(self, command: MissionCommand) -> str:
        """Take the executor's command for this tick; the progress line to announce ("step k/N: kind")
        when the mission has moved on to a new step ("" otherwise)."""
        self._index = command.step_index
        if command.step_index == self._announced or command.finished or command.step_kind == "waiting":
            return ""
        self._announced = command.step_index
        total = len(self.mission.steps) if self.mission is not None else (
            len(self.executor.mission.steps) if self.executor is not None else 0)
        return f"step {command.step_index + self._offset + 1}/{total}: {command.step_kind}"

    def step_of(self, command: MissionCommand) -> int:
        """The command's step as a step of the whole mission (after a Resume too)."""
        return command.step_index + self._offset
