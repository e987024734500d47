"""The replay's clock (pure): log time from wall time, with play, pause, seek and speed.

Every method takes the wall time (``time.monotonic()`` in the shell, numbers in tests). Log time
runs at ``speed`` × wall time while playing and stops at the end of the log.
"""

from __future__ import annotations

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)


class ReplayClock:
    def __init__(self, start_s: float, end_s: float) -> None:
        if not end_s >= start_s:
            raise ValueError(f"replay: the log ends ({end_s}) before it starts ({start_s})")
        self.start_s, self.end_s = float(start_s), float(end_s)
        self.speed = 1.0
        self.playing = False
        self._at_s = self.start_s  # log time at the anchor
        self._anchor_wall_s = 0.0

    def now(self, wall_s: float) -> float:
        if not self.playing:
            return self._at_s
        return min(self.end_s, self._at_s + (wall_s - self._anchor_wall_s) * self.speed)

    def _anchor(self, wall_s: float, at_s: float) -> None:
        self._at_s, self._anchor_wall_s = min(self.end_s, max(self.start_s, at_s)), wall_s

    def play(self, wall_s: float) -> None:
        at = self.now(wall_s)
        self._anchor(wall_s, self.start_s if at >= self.end_s else at)  # play at the end starts again
        self.playing = True

    def pause(self, wall_s: float) -> None:
        self._anchor(wall_s, self.now(wall_s))
        self.playing = False

    def seek(self, t_s: float, wall_s: float) -> None:
        self._anchor(wall_s, t_s)

    def set_speed(self, speed: float, wall_s: float) -> None:
        if speed not in SPEEDS:
            raise ValueError(f"replay speed {speed}: one of {', '.join(f'{s:g}×' for s in SPEEDS)}")
        self._anchor(wall_s, self.now(wall_s))
        self.speed = speed

    def finished(self, wall_s: float) -> bool:
        return self.now(wall_s) >= self.end_s
