"""The fold command's profile and the flight core's model of the fold servo.

Folding moves the body 2–3 cm relative to the CoG (eq. 2). To keep the body still the CoG has to
move the other way, so the fold command is a smooth profile (limited rate and acceleration, the
flight config's `default_fold_rate_rad_s` when a mission gives no rate) whose velocity and
acceleration the flight core feeds forward to the position loop (`companion/cog_frame.py`). The
servo itself is modelled as a slew toward the command at the servo's top speed (`fold_rad`, what
the mixer and the CoG conversion use), kept within reach of the servo's own feedback.

Pure: `advance(dt, …)` and `bound_by_feedback(now, …)` take the time and data, no clock.
"""

from __future__ import annotations

import math
from collections import deque

from mypy_extensions import mypyc_attr

FOLD_FEEDBACK_WINDOW_S = 0.2  # the servo feedback's latency window (10 Hz reports + transport)
FOLD_FEEDBACK_TOL_RAD = math.radians(3.0)


@mypyc_attr(serializable=True)
class FoldProfile:
    """The fold command (`command_rad` and its rate and acceleration), its target, and the modelled
    fold `fold_rad`; all start stretched at `fold_min_rad`."""

    __slots__ = ("fold_rad", "command_rad", "command_rate_rad_s", "command_accel_rad_s2", "target_rad",
                 "target_rate_rad_s", "_history", "_span_rad")

    def __init__(self, fold_min_rad: float) -> None:
        self.fold_rad = self.command_rad = self.target_rad = fold_min_rad
        self.target_rate_rad_s: float | None = None  # None: the default fold rate
        self.command_rate_rad_s = self.command_accel_rad_s2 = 0.0
        self._history: deque[tuple[float, float]] = deque()
        self._span_rad = 0.0  # max - min of the fold over `_history`

    def aim(self, target_rad: float, rate_rad_s: float | None) -> None:
        """Fold toward `target_rad` at `rate_rad_s` (None: the default rate)."""
        self.target_rad, self.target_rate_rad_s = target_rad, rate_rad_s

    @property
    def moving(self) -> bool:
        """The command has not reached its target yet."""
        return abs(self.command_rad - self.target_rad) > 1e-6

    def stop_at(self, fold_rad: float) -> None:
        """The servo does not follow (stalled, jammed on something): believe `fold_rad`, its feedback,
        and stop pushing it there."""
        self.fold_rad = self.command_rad = self.target_rad = fold_rad
        self.command_rate_rad_s = self.command_accel_rad_s2 = 0.0
        self.target_rate_rad_s = None

    def advance(self, dt: float, default_rate_rad_s: float, accel_rad_s2: float, slew_rad_s: float) -> None:
        """One tick: the command toward the target along the time-optimal profile within the rate
        (never above the servo's `slew_rad_s`) and `accel_rad_s2`, and the modelled servo toward the
        command at `slew_rad_s`."""
        if dt <= 0.0:
            return
        rate = self.target_rate_rad_s
        # min and max as conditionals with their exact semantics (a builtin min of two floats costs
        # ~1 300 instructions, the comparison ~130; this runs every tick)
        v_max = default_rate_rad_s if rate is None else rate
        v_max = slew_rad_s if slew_rad_s < v_max else v_max
        a_max = accel_rad_s2
        gap = self.target_rad - self.command_rad
        v = self.command_rate_rad_s
        if abs(gap) < 1e-6 and abs(v) < a_max * dt:
            self.command_rad, v, accel = self.target_rad, 0.0, -v / dt
        else:
            # Time-optimal approach: the fastest rate from which the target can still be met.
            v_want = math.sqrt(2.0 * a_max * abs(gap))
            v_want = math.copysign(v_want if v_want < v_max else v_max, gap)
            accel = (v_want - v) / dt
            accel = accel if accel < a_max else a_max
            accel = accel if accel > -a_max else -a_max
            v += accel * dt
            step = v * dt
            if abs(step) > abs(gap) and step * gap > 0.0:
                step, v = gap, 0.0
            self.command_rad += step
        self.command_rate_rad_s, self.command_accel_rad_s2 = v, accel
        slew = slew_rad_s * dt
        move = self.command_rad - self.fold_rad
        move = move if move < slew else slew
        self.fold_rad += move if move > -slew else -slew

    def bound_by_feedback(self, now: float, measured_rad: float) -> None:
        """Keep the servo model within reach of the servo's own feedback.

        The board reports the servo angle at 10 Hz, so the feedback lags the model by up to
        ~0.15 s while the arms move. The model may lead it by what it moved in that window
        (+ FOLD_FEEDBACK_TOL_RAD), never more: a servo that stalls or slips cannot leave the
        mixer and the CoG conversion on a geometry the airframe does not have (a 40° error
        made the position loop oscillate through the CoG lever arm).
        """
        history = self._history
        if not history or now - history[-1][0] >= 0.02:
            history.append((now, self.fold_rad))
            while history and now - history[0][0] > FOLD_FEEDBACK_WINDOW_S:
                history.popleft()
            # The window's span, only when it changes (one tick in eight at 400 Hz).
            self._span_rad = max(f for _, f in history) - min(f for _, f in history)
        tol = FOLD_FEEDBACK_TOL_RAD + self._span_rad
        low, high = measured_rad - tol, measured_rad + tol
        fold = low if low > self.fold_rad else self.fold_rad  # max and min, as conditionals (`advance`)
        self.fold_rad = high if high < fold else fold
