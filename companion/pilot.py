"""The scripted pilot: converge → arm → take off → settle → fly → done, in typed phases.

What an operator does before a flight, and what every simulated flight and the daemon's
``--autostart`` did each in its own words: wait for the estimate to converge (and, if asked,
for the arming checks), arm, take off (a take-off mission, the Takeoff command, or none when
the mission takes off itself), hover a while at the start point, then fly the mission (or hand
the vehicle to the caller's own program: an offboard program, a fault case) until it is done.

Pure, like the rest of the core: `Pilot.step(now, telemetry)` returns the commands to send,
in order, and `Pilot.replied(now, results)` takes the core's answers to those that were sent
(sending stops at the first refused one, as an operator stops: `drive` does both on a core).
No clock, no I/O; a refused command the script needs ends it in `Phase.FAILED` with the reasons.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import TYPE_CHECKING, Protocol, Sequence

from mypy_extensions import mypyc_attr

from companion.commands import Arm, Command, CommandResult, StartMission, Takeoff
from companion.messages import Mode
from companion.mission import Mission

if TYPE_CHECKING:
    from companion.flight import Telemetry


class Phase(StrEnum):
    """Where the pilot is. Values are what people read (logs, errors)."""

    CONVERGE = "converge"  # the estimate has not converged yet
    ARM = "arm"  # converged: arming (waiting while the arming checks or the core refuse it)
    TAKE_OFF = "take-off"  # armed; the take-off is flying
    SETTLE = "settle"  # at the start point, hovering `settle_s`
    FLY = "fly"  # the flight proper: the mission, or the caller's own program
    DONE = "done"  # the mission finished (or ran its time), or the caller said so
    FAILED = "failed"  # a command the script needs was refused: `problem` and `reasons` say why


class _Core(Protocol):
    def command(self, now: float, cmd: Command) -> CommandResult: ...

    def arming_report(self, now: float) -> tuple[str, ...]: ...


@mypyc_attr(serializable=True)
class Pilot:
    """One scripted flight.

    `mission`: flown once the vehicle is up (None: the caller flies phase FLY itself and ends it
    with `finish` or `fail`); `take_off`: a mission (flown with StartMission until it finishes), a
    height (the Takeoff command) or None (the mission takes off itself: arm and start it);
    `settle_s`: hovered after the take-off before FLY; `mission_s`: FLY ends after this long even
    if the mission has not finished; `mission_id`: the StartMission's id.
    """

    def __init__(self, mission: Mission | None = None, *, take_off: Mission | float | None = None,
                 settle_s: float = 0.0, mission_s: float = math.inf, mission_id: str = "") -> None:
        if take_off is None and mission is None:
            raise ValueError("a pilot needs a take-off or a mission to start")
        self.mission, self.take_off, self.settle_s, self.mission_s = mission, take_off, settle_s, mission_s
        self.mission_id = mission_id
        self.phase = Phase.CONVERGE
        self.since_s = math.nan  # when the phase began
        self.flight_start_s = math.nan  # when FLY began: the flight's time 0
        self.waiting: tuple[str, ...] = ()  # why ARM waits (the arming checks' or the Arm command's reasons)
        self.problem = ""  # FAILED: which command was refused, and why
        self.reasons: tuple[str, ...] = ()  # FAILED: the core's reasons, one a line
        self._sent: tuple[Command, ...] = ()
        self._next: Phase = self.phase  # the phase the sent commands lead to when all are accepted

    # --- what the caller asks ---------------------------------------------------------------------

    def needs_arming_report(self, telemetry: Telemetry) -> bool:
        """Whether `step` would arm on this telemetry, so the caller's arming checks matter now."""
        return self.phase in (Phase.CONVERGE, Phase.ARM) and telemetry.estimate.converged \
            and telemetry.mode == Mode.DISARMED

    @property
    def flying(self) -> bool:
        """Armed by the pilot and not yet done: the take-off, the settle or the flight."""
        return self.phase in (Phase.TAKE_OFF, Phase.SETTLE, Phase.FLY)

    def step(self, now: float, telemetry: Telemetry, arming_refusals: Sequence[str] = ()) -> tuple[Command, ...]:
        """The commands to send at `now`, given the core's telemetry of this tick (in order; stop
        sending at the first refused one and give the answers to `replied`).

        `arming_refusals`: the arming checks' reasons at `now` (the core's arming_report), for a
        pilot that waits for them before it sends Arm; empty leaves them to the Arm command."""
        self._sent = ()
        phase = self.phase
        if phase == Phase.CONVERGE and telemetry.estimate.converged:
            self._enter(Phase.ARM, now)
        if self.phase == Phase.ARM:
            return self._arm(now, telemetry, tuple(arming_refusals))
        if phase == Phase.TAKE_OFF and telemetry.mission_finished:
            if self.settle_s > 0.0:
                self._enter(Phase.SETTLE, now)
            else:
                return self._fly(now)
        elif phase == Phase.SETTLE and now >= self.since_s + self.settle_s - 1e-9:
            return self._fly(now)
        elif phase == Phase.FLY and self.mission is not None and (
                telemetry.mission_finished or now >= self.flight_start_s + self.mission_s):
            self._enter(Phase.DONE, now)
        return ()

    def replied(self, now: float, results: Sequence[CommandResult]) -> None:
        """The core's answers to the commands `step` returned, in order, up to the first refused."""
        sent, self._sent = self._sent, ()
        if not sent:
            return
        if len(results) == len(sent) and all(r.accepted for r in results):
            self._enter(self._next, now)
            return
        refused = next((k for k, r in enumerate(results) if not r.accepted), len(results))
        command = sent[min(refused, len(sent) - 1)]
        reasons = results[refused].reasons if refused < len(results) else ("not sent",)
        if isinstance(command, Arm):  # not ready to arm yet: try again next tick
            self.waiting = reasons
            return
        self.fail(now, f"{type(command).__name__} refused: {'; '.join(reasons)}", reasons)

    def finish(self, now: float) -> None:
        """The caller's flight (FLY without a mission) is over."""
        self._enter(Phase.DONE, now)

    def fail(self, now: float, problem: str, reasons: tuple[str, ...] = ()) -> None:
        self.problem, self.reasons = problem, reasons
        self._enter(Phase.FAILED, now)

    # --- the script -------------------------------------------------------------------------------

    def _enter(self, phase: Phase, now: float) -> None:
        self.phase, self.since_s = phase, now
        if phase == Phase.FLY:
            self.flight_start_s = now

    def _arm(self, now: float, telemetry: Telemetry, refusals: tuple[str, ...]) -> tuple[Command, ...]:
        mode = telemetry.mode
        if mode == Mode.DISARMED and refusals:
            self.waiting = refusals
            return ()
        if mode not in (Mode.DISARMED, Mode.IDLE):  # someone else is flying it: wait
            return ()
        first: tuple[Command, ...] = (Arm(),) if mode == Mode.DISARMED else ()
        take_off = self.take_off
        if take_off is None:
            assert self.mission is not None  # the constructor admits no pilot with neither
            return self._send(first + (StartMission(self.mission, self.mission_id),), Phase.FLY)
        start: Command = StartMission(take_off) if isinstance(take_off, Mission) else Takeoff(float(take_off))
        return self._send(first + (start,), Phase.TAKE_OFF)

    def _fly(self, now: float) -> tuple[Command, ...]:
        if self.mission is None:  # the caller flies it
            self._enter(Phase.FLY, now)
            return ()
        return self._send((StartMission(self.mission, self.mission_id),), Phase.FLY)

    def _send(self, commands: tuple[Command, ...], then: Phase) -> tuple[Command, ...]:
        self._sent, self._next = commands, then
        return commands


def drive(pilot: Pilot, core: _Core, now: float, telemetry: Telemetry,
          check_arming: bool = False) -> tuple[CommandResult, ...]:
    """One tick of `pilot` on `core` (a FlightCore): its commands sent in order until one is
    refused, and the answers given back. `check_arming`: wait for the core's arming checks
    before sending Arm (as an operator reads the pre-flight checks), rather than letting the
    Arm command refuse."""
    refusals = core.arming_report(now) if check_arming and pilot.needs_arming_report(telemetry) else ()
    commands = pilot.step(now, telemetry, refusals)
    results: list[CommandResult] = []
    for command in commands:
        result = core.command(now, command)
        results.append(result)
        if not result.accepted:
            break
    if commands:
        pilot.replied(now, results)
    return tuple(results)
