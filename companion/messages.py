"""Data that crosses the flight core's boundary: sensor samples in, actuator commands out.

These are the core's own types, independent of any wire format: the daemon's link shells
decode Arduino frames and MAVLink into them, and the simulator builds them directly in
lockstep. World frame z up; body frame x forward, y left, z up (DESIGN.md §4).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Final

from mypy_extensions import mypyc_attr

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # (w, x, y, z), body → world


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class MocapPose:
    """A motion-capture pose of the centre frame {F_c}, valid at `time_s` (before latency)."""

    time_s: float
    position_w_m: Vec3
    attitude_wxyz: Quat

    def __init__(self, time_s: float, position_w_m: Vec3, attitude_wxyz: Quat) -> None:
        object.__setattr__(self, "time_s", time_s)
        object.__setattr__(self, "position_w_m", position_w_m)
        object.__setattr__(self, "attitude_wxyz", attitude_wxyz)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class ImuSample:
    """One IMU sample in the body frame: specific force and angular rate."""

    time_s: float
    accel_b_m_s2: Vec3
    gyro_b_rad_s: Vec3

    def __init__(self, time_s: float, accel_b_m_s2: Vec3, gyro_b_rad_s: Vec3) -> None:
        object.__setattr__(self, "time_s", time_s)
        object.__setattr__(self, "accel_b_m_s2", accel_b_m_s2)
        object.__setattr__(self, "gyro_b_rad_s", gyro_b_rad_s)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class ActuatorCommand:
    """What the flight core asks of the actuators for the next control period.

    `rotor_speed_rad_s` in rotor order front-left, rear-left, rear-right, front-right;
    `fold_servo_rad` is the central servo angle γ (the fold angle α ∝ γ).
    """

    rotor_speed_rad_s: tuple[float, float, float, float]
    fold_servo_rad: float
    armed: bool

    def __init__(self, rotor_speed_rad_s: tuple[float, float, float, float], fold_servo_rad: float, armed: bool) -> None:
        object.__setattr__(self, "rotor_speed_rad_s", rotor_speed_rad_s)
        object.__setattr__(self, "fold_servo_rad", fold_servo_rad)
        object.__setattr__(self, "armed", armed)


SEVERITIES = ("emergency", "alert", "critical", "error", "warning", "notice", "info", "debug")  # MAV_SEVERITY order


class Mode(StrEnum):
    """The flight modes. Members are their wire names (a `Mode` equals its string: "hold" on
    MAVLink's custom mode table, the Zenoh telemetry and the flight log stays "hold"), so code
    names a mode by `Mode.HOLD`, never by a string it could mistype.

    disarmed: motors off; idle: armed on the ground, rotors at idle; takeoff / land: climbing to
    / descending from a commanded height; mission: flying a mission; hold: holding a position
    (also a paused mission); offboard: following an offboard program's setpoints; descend: the
    blind descent of a failsafe (no position reference: level, thrust below hover).
    """

    DISARMED = "disarmed"
    IDLE = "idle"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    HOLD = "hold"
    LAND = "land"
    OFFBOARD = "offboard"
    DESCEND = "descend"


class EventKind:
    """What an event is, for code: the text is for people and may be reworded freely.

    Consumers (the Zenoh shell's mission results, the safety report, the soak test) decide on
    `Event.kind` and `Event.subject`, never on the text. Events without a kind are only to be read.
    """

    ARMED: Final = "armed"
    DISARMED: Final = "disarmed"  # subject: "" (the text says why)
    LANDED: Final = "landed"  # touched down and disarmed at the end of a landing
    TOUCHED_DOWN: Final = "touched_down"  # on the floor and disarmed at the end of a blind descent
    REFUSED: Final = "refused"  # subject: what was refused ("arming", "takeoff", "mission 'x'", ...)
    MISSION_STARTED: Final = "mission_started"  # subject: the mission's name
    MISSION_COMPLETE: Final = "mission_complete"  # subject: the mission's name (every step flown)
    MISSION_ENDED: Final = "mission_ended"  # subject: the mission's name (aborted, or ended by a disarm)
    FAILSAFE: Final = "failsafe"  # subject: the rule's name (companion/safety.py FAILSAFE_RULES)
    FAILSAFE_CLEARED: Final = "failsafe_cleared"  # subject: the rule's name


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class Event:
    """Something a pilot must see (arming refused, failsafe, mission step, fold done).

    `severity` is one of SEVERITIES (MAVLink's MAV_SEVERITY names, most severe first); the
    MAVLink shell sends it as STATUSTEXT, the Zenoh shell on the event stream, the log prints it.
    `kind` (EventKind) and `subject` say what it is to code; `text` says it to people.
    """

    time_s: float
    severity: str
    text: str
    kind: str = ""
    subject: str = ""

    def __init__(self, time_s: float, severity: str, text: str, kind: str = "", subject: str = "") -> None:
        object.__setattr__(self, "time_s", time_s)
        object.__setattr__(self, "severity", severity)
        object.__setattr__(self, "text", text)
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "subject", subject)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False)
class LinkStatus:
    """What the daemon's shells know about the links, handed to the core every tick.

    Ages are seconds on the core's clock since the newest valid input (inf: none yet).
    `battery_v` is NaN while unknown; `servo_feedback_rad` None when the board has no feedback.
    `ground_link_age_s` counts from the newest message of any ground station (MAVLink or
    Zenoh); `ground_link_seen` is False until one has ever spoken (no ground-link failsafe
    before that, as in PX4).
    """

    serial_age_s: float = 0.0
    arduino_watchdog_tripped: bool = False
    battery_v: float = float("nan")
    servo_feedback_rad: float | None = None
    ground_link_age_s: float = float("inf")
    ground_link_seen: bool = False
    board_restarts: int = 0  # times the Arduino restarted (BOOT) after the daemon had heard from it

    def __init__(
        self, serial_age_s: float = 0.0, arduino_watchdog_tripped: bool = False, battery_v: float = float("nan"),
        servo_feedback_rad: float | None = None, ground_link_age_s: float = float("inf"),
        ground_link_seen: bool = False, board_restarts: int = 0,
    ) -> None:
        object.__setattr__(self, "serial_age_s", serial_age_s)
        object.__setattr__(self, "arduino_watchdog_tripped", arduino_watchdog_tripped)
        object.__setattr__(self, "battery_v", battery_v)
        object.__setattr__(self, "servo_feedback_rad", servo_feedback_rad)
        object.__setattr__(self, "ground_link_age_s", ground_link_age_s)
        object.__setattr__(self, "ground_link_seen", ground_link_seen)
        object.__setattr__(self, "board_restarts", board_restarts)
