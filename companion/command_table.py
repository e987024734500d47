"""What each command may do in each flight mode: one table, read by the flight core and written into
deploy/SAFETY.md (`markdown`, between its `<!-- commands:begin -->` markers).

A command's own arguments are checked first, in every mode (a row's `check`: a fold angle out of
range, a mission that does not fit here: the pilot learns what is wrong with it whatever the
vehicle is doing). Then a cell is `RUN` (the command is carried out; its handler in
`companion/flight.py` may still refuse it for the state it finds: no setpoints yet, no paused
mission), `NOOP` (accepted: the vehicle is already so, nothing changes) or the reason it is refused
there, as the pilot reads it (`{mode}` is the mode's name). A row that `flies` is also refused
while a failsafe at *hold* or above is active (with the active reasons): a failsafe's action is
flown until the pilot commands something that does not fly on.

PX4's commander is the model: its arming state machine and its mode/command checks answer every
command with accepted or a denial and the reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

from companion.commands import Command, SetOffboard, StartMission
from companion.messages import Mode

RUN = "run"
NOOP = "accepted"

_ON_GROUND = (Mode.DISARMED, Mode.IDLE)
_AUTONOMOUS = (Mode.MISSION, Mode.TAKEOFF, Mode.LAND, Mode.DESCEND)


@dataclass(frozen=True, slots=True)
class CommandRule:
    """One row: `kind` names the command (`kind_of`), `subject` what a refusal names ("takeoff
    refused: …"), `cells` the mode → RUN / NOOP / reason map, `handler` the FlightCore method that
    carries it out, `flies` refused under an active failsafe at hold or above, `check` the FlightCore
    method that checks the command's own arguments first (its reasons, or none)."""

    kind: str
    subject: str
    cells: Mapping[Mode, str]
    handler: str
    flies: bool = False
    check: str = ""
    note: str = ""  # for SAFETY.md: what the handler itself may still refuse

    def cell(self, mode: Mode) -> str:
        """RUN, NOOP, or the refusal reason in `mode` (with the mode's name filled in)."""
        return self.cells[mode].format(mode=mode.value)


def _row(kind: str, subject: str, handler: str, default: str, cells: Mapping[Mode, str] | None = None, *,
         flies: bool = False, check: str = "", note: str = "") -> CommandRule:
    """A row: `default` in every mode but those `cells` names."""
    by_mode = {m: (cells or {}).get(m, default) for m in Mode}
    return CommandRule(kind, subject, MappingProxyType(by_mode), handler, flies, check, note)


def _each(modes: tuple[Mode, ...], cell: str) -> dict[Mode, str]:
    return {m: cell for m in modes}


_HOLD_FIRST = "the vehicle is in {mode}: hold first"
_BLIND_LAND = "descending blind: no position to land with"
D, I, H, L, O, DESC = Mode.DISARMED, Mode.IDLE, Mode.HOLD, Mode.LAND, Mode.OFFBOARD, Mode.DESCEND

RULES: tuple[CommandRule, ...] = (
    _row("Kill", "kill", "_kill", RUN, {D: NOOP}),
    _row("Arm", "arming", "_arm", "already armed", {D: RUN},
         note="every failing arming check (companion/safety.py) refuses it, each with its reason"),
    _row("Disarm", "disarming", "_disarm_command", "in flight: land first, or kill", {D: NOOP, I: RUN}),
    _row("Takeoff", "takeoff", "_takeoff", "already flying", {D: "disarmed: arm first", I: RUN}, flies=True,
         note="refused when the climb leaves the flyable volume"),
    _row("StartMission", "mission", "_start_mission", _HOLD_FIRST, {D: "disarmed: arm first", I: RUN, H: RUN},
         flies=True, check="_mission_problems",
         note="in every mode, refused with every reason the mission does not fit this vehicle here"),
    _row("Hold", "hold", "_hold_command", RUN,
         {**_each(_ON_GROUND, "on the ground"), DESC: "descending blind: no position to hold"}),
    _row("Resume", "resume", "_resume", "no paused mission", {H: RUN}, flies=True,
         note="refused in hold when no mission is paused"),
    _row("Land", "land", "_land_command", RUN, {**_each(_ON_GROUND, "on the ground"), L: NOOP, DESC: _BLIND_LAND}),
    _row("Abort", "abort", "_abort", RUN, {D: "on the ground", L: NOOP, DESC: _BLIND_LAND},
         note="armed on the ground it disarms; in the air it ends the mission and lands"),
    _row("SetFold", "fold", "_fold_command", RUN, _each(_AUTONOMOUS, _HOLD_FIRST), check="_fold_problems",
         note="in every mode, refused outside the fold range or with a rate that is not positive"),
    _row("Gripper", "gripper", "_fold_command", RUN, _each(_AUTONOMOUS, _HOLD_FIRST)),
    _row("SetOffboard on", "offboard", "_offboard_on", RUN,
         {D: "disarmed: arm first", L: "the vehicle is in {mode}", DESC: "the vehicle is in {mode}"}, flies=True,
         note="refused without a setpoint in the last offboard_timeout_s"),
    _row("SetOffboard off", "offboard", "_offboard_off", NOOP, {O: RUN}),
    _row("OffboardSetpoint", "offboard setpoint", "_offboard_setpoint", RUN,
         note="kept in every mode (flown in offboard); outside the flyable volume clipped and the client told once; "
              "not finite: refused"),
)
TABLE: Mapping[str, CommandRule] = MappingProxyType({r.kind: r for r in RULES})

def kind_of(cmd: Command) -> str:
    """The table row of `cmd` ("" for an unknown command)."""
    if isinstance(cmd, SetOffboard):
        return "SetOffboard on" if cmd.enabled else "SetOffboard off"
    name = type(cmd).__name__  # the other rows are named after their command's class
    return name if name in TABLE else ""


def subject_of(cmd: Command, rule: CommandRule) -> str:
    """What a refusal of `cmd` names: the rule's subject (a mission by its name)."""
    return f"mission '{cmd.mission.name}'" if isinstance(cmd, StartMission) else rule.subject


def markdown() -> str:
    """The mode × command table for deploy/SAFETY.md (generated, never typed)."""
    modes = tuple(Mode)
    lines = ["| Command | " + " | ".join(m.value for m in modes) + " | refused in a failsafe ≥ hold | also refused |",
             "|---|" + "---|" * (len(modes) + 2)]
    for rule in RULES:
        cells = []
        for m in modes:
            c = rule.cell(m)
            cells.append("✓" if c == RUN else ("= (no change)" if c == NOOP else f"✗ {c}"))
        lines.append(f"| `{rule.kind}` | " + " | ".join(cells) + f" | {'yes' if rule.flies else 'no'} | "
                     f"{rule.note or '–'} |")
    return "\n".join(lines)
