"""What a pilot or a ground tool can ask of the flight core, and its answer.

Every link shell (MAVLink, Zenoh, the daemon's own --autostart) decodes its wire format into
these frozen dataclasses and calls ``FlightCore.command(now, cmd)``, which returns a
``CommandResult``: accepted or refused, with a reason a pilot understands. The core never
raises on a command; a refused command changes nothing.

Frames and units as everywhere in the core: world frame z up (ENU), SI units, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TypeAlias

from companion.messages import Vec3
from companion.mission.schema import Mission


@dataclass(frozen=True, slots=True)
class Arm:
    """Arm on the ground (rotors at idle) after every arming check passes (companion/safety.py)."""


@dataclass(frozen=True, slots=True)
class Disarm:
    """Disarm. Refused in flight: land first, or Kill."""


@dataclass(frozen=True, slots=True)
class Kill:
    """Stop the motors now, in any state (flight termination). Always accepted."""


@dataclass(frozen=True, slots=True)
class Takeoff:
    """Climb vertically from where the vehicle is to world z = ``altitude_m``, then hold."""

    altitude_m: float = 1.0


@dataclass(frozen=True, slots=True)
class Land:
    """Descend where the vehicle is until touchdown, then disarm."""


@dataclass(frozen=True, slots=True)
class Hold:
    """Stop where the reference is and hold it (pauses a mission; Resume continues it)."""


@dataclass(frozen=True, slots=True)
class Resume:
    """Continue the paused mission from where it was paused."""


@dataclass(frozen=True, slots=True)
class StartMission:
    """Fly ``mission`` from the current reference; accepted whole or refused whole with every reason."""

    mission: Mission
    mission_id: str = ""
    # The envelope `mission` was already checked against (off the loop thread): the core skips
    # its own check if it is the envelope it flies now (compared by identity), else checks again.
    checked_against: object | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True, slots=True)
class Abort:
    """End the mission and land where the vehicle is."""


@dataclass(frozen=True, slots=True)
class SetFold:
    """Move the arms to ``fold_rad`` (0 = stretched); ``rate_rad_s`` None: the default fold rate."""

    fold_rad: float
    rate_rad_s: float | None = None


@dataclass(frozen=True, slots=True)
class Gripper:
    """Close (fold fully, the motor bases close on the object) or open (stretch) the gripper."""

    close: bool


@dataclass(frozen=True, slots=True)
class SetOffboard:
    """Enter (``enabled``) or leave offboard control. Entering needs a fresh setpoint first."""

    enabled: bool


@dataclass(frozen=True, slots=True)
class OffboardSetpoint:
    """A position (and optional velocity and yaw) setpoint from an offboard program, at ``time_s``;
    ``position_w_m`` None: a velocity setpoint (the vehicle flies at ``velocity_w_m_s``)."""

    time_s: float
    position_w_m: Vec3 | None
    velocity_w_m_s: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float | None = None


Command: TypeAlias = (Arm | Disarm | Kill | Takeoff | Land | Hold | Resume | StartMission | Abort | SetFold
                      | Gripper | SetOffboard | OffboardSetpoint)


@dataclass(frozen=True, slots=True)
class CommandResult:
    """The core's answer. ``reasons`` holds every reason a command was refused (one line each)."""

    accepted: bool
    reasons: tuple[str, ...] = ()

    @property
    def reason(self) -> str:
        return "; ".join(self.reasons)


ACCEPTED = CommandResult(True)


def refused(*reasons: str) -> CommandResult:
    return CommandResult(False, tuple(reasons))
