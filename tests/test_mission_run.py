"""The flight core's mission bookkeeping (companion/mission_run.py): pause at a step, resume the rest
with the whole mission's step numbers, progress announced once per step."""

from __future__ import annotations

import math

from companion.mission import Goto, Hover, Mission
from companion.mission.executor import ExecutorLimits
from companion.mission_run import MissionRun

LIMITS = ExecutorLimits(fold_min_rad=0.0, fold_max_rad=math.radians(70), servo_max_rad=math.radians(50),
                        width_stretched_m=0.41, grasp_clearance_m=0.04, landed_height_m=0.06, gap_margin_m=0.03)
MISSION = Mission("square", (Goto((1.0, 0.0, 1.0)), Hover(0.5), Goto((1.0, 1.0, 1.0)), Hover(0.5)))


def _follow(run: MissionRun, t0: float, seconds: float, start=(0.0, 0.0, 1.0), until: str = "") -> tuple[list[str], float]:
    """Follow the executor perfectly for `seconds` (or until it announces `until`); the progress lines it announced."""
    said, position, now = [], start, t0
    while now < t0 + seconds:
        assert run.executor is not None
        command = run.executor.update(now, position, (0.0, 0.0, 0.0), 0.0)
        position = command.setpoint.position_w_m
        line = run.follow(command)
        if line:
            said.append(line)
        if command.finished or (until and line == until):
            break
        now += 0.01
    return said, now


def test_a_paused_mission_resumes_at_its_step_with_the_whole_missions_numbers():
    run = MissionRun()
    run.fly(0.0, MISSION, LIMITS, (0.0, 0.0, 1.0), 0.0, 0.0)
    run.adopt(MISSION, "m-1")
    said, now = _follow(run, 0.0, 20.0, until="step 2/4: hover")
    assert said[0] == "step 1/4: goto" and said[-1] == "step 2/4: hover" and len(said) == len(set(said))
    run.pause()
    run.stop()
    assert run.paused and run.paused_step == 1 and run.executor is None and run.mission_id == "m-1"
    at = run.resume(now, LIMITS, (1.0, 0.0, 1.0), 0.0, 0.0)
    assert at == 1 and not run.paused and run.executor is not None
    said, _ = _follow(run, now, 10.0, start=(1.0, 0.0, 1.0))
    assert said == ["step 2/4: hover", "step 3/4: goto", "step 4/4: hover"]
    run.forget()
    assert run.mission is None and run.mission_id == "" and not run.paused


def test_nothing_is_paused_without_a_mission_of_the_pilots():
    run = MissionRun()
    run.fly(0.0, Mission("takeoff", (Hover(1.0),)), LIMITS, (0.0, 0.0, 1.0), 0.0, 0.0)
    _follow(run, 0.0, 0.5)
    run.pause()
    assert not run.paused
