"""Arming checks and the ranked failsafe state machine (pure: `now` and data in, data out).

Modelled on PX4's commander: each arming check is a small named function that returns the
reason a pilot reads when it fails, and each failsafe is a row of one table (`FAILSAFE_RULES`)
with its trigger, hold-off delay, action and how it clears. Actions are ranked

    NONE < WARN < HOLD < LAND < DESCEND < TERMINATE

and the machine's action is the highest of the active rules. The flight core (companion/
flight.py) builds a `Health` snapshot every tick, asks `arming_checks` before arming and
`FailsafeMachine.update` every tick, and flies the action. `deploy/SAFETY.md` documents the
table (generated from it) and the measured outcome of every fault (sim_bridge/safety_report.py).

Every threshold is a `SafetyConfig` field, hence a parameter (companion/params.py).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Callable

from mypy_extensions import mypyc_attr

from companion.messages import Vec3


class Action(enum.IntEnum):
    """Failsafe actions, ranked: a higher one always wins."""

    NONE = 0
    WARN = 1  # tell the pilot, keep flying
    HOLD = 2  # stop and hold the position (inside the geofence)
    LAND = 3  # descend where the vehicle is, with position control, and disarm on touchdown
    DESCEND = 4  # no position: level attitude, descend slowly on the IMU alone, disarm on touchdown
    TERMINATE = 5  # motors off now

    @property
    def label(self) -> str:
        return _ACTION_LABELS[self]  # every tick's telemetry: an enum's name is a slow descriptor


_ACTION_LABELS = {action: action.name.lower() for action in Action}


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """Every threshold of the arming checks and failsafes (SI units). Defaults are argued in deploy/SAFETY.md."""

    mocap_timeout_s: float = 0.3  # 30 missed frames at 100 Hz: two back-to-back dropouts are not a loss (the IMU coasts a hover 0.5 s)
    mocap_jump_poses: int = 5  # consecutive poses rejected by the estimator's gate (EstimatorConfig.gate_m)
    # The share of poses the estimator rejects as inconsistent with the IMU prediction (averaged
    # over 0.25 s) that means a second source or a corrupted stream: spoofed poses mixed in.
    mocap_inconsistent_share: float = 0.3
    imu_timeout_s: float = 0.05  # 20 missed samples at 400 Hz: land, coasting on the motion capture
    imu_terminate_s: float = 0.3  # no IMU this long (or no IMU and no mocap): motors off; the coasted attitude held 0.5 s, not 0.7 s
    serial_timeout_s: float = 0.1  # no valid frame from the Arduino (its own watchdog trips at 75 ms)
    ground_link_timeout_s: float = 5.0  # after a ground station has once spoken
    offboard_timeout_s: float = 0.5  # PX4's COM_OF_LOSS_T default is 1 s; our loop is in a small room
    geofence_margin_m: float = 0.2  # hold when the stopping point comes this close to the walls or ceiling; the hold point is this far inside
    geofence_brake_accel_m_s2: float = 3.0  # the deceleration the stopping point assumes (FlightConfig.max_accel_m_s2)
    geofence_hard_margin_m: float = 0.5  # this far beyond, the vehicle is flying away: motors off (the lab's net)
    battery_arm_v: float = 11.1  # 3.7 V/cell on a 3S pack
    battery_low_v: float = 10.8  # 3.6 V/cell: warn
    battery_critical_v: float = 10.5  # 3.5 V/cell: land
    battery_delay_s: float = 2.0  # voltage sags under load: it must stay low this long
    estimator_position_error_m: float = 0.1  # innovation that, held for estimator_delay_s, means divergence
    estimator_attitude_error_rad: float = 0.26  # 15°
    estimator_max_speed_m_s: float = 6.0  # beyond this the estimate is not believable in a lab
    estimator_delay_s: float = 0.15
    fold_error_rad: float = 0.17  # 10° between the servo's feedback and the command
    fold_delay_s: float = 0.5  # longer than a full fold at the servo's top speed
    payload_drop_fraction: float = 0.35  # mass estimate fell by this fraction of the carried mass
    payload_delay_s: float = 0.5
    saturation_delay_s: float = 1.5  # the mixer saturated continuously this long
    clear_s: float = 1.0  # a trigger must be gone this long before its failsafe clears
    arm_tilt_max_rad: float = 0.35  # mocap and IMU agree on the vehicle standing level within 20°
    arm_fold_error_rad: float = 0.09  # 5°: the arms must be where commanded to arm
    descend_speed_m_s: float = 0.4  # blind descent rate
    land_speed_m_s: float = 0.4  # failsafe land rate
    # Touchdown (FlightCore._land_detect, the one detector): near the floor, and either commanded down
    # faster than touchdown_command_m_s but descending slower than touchdown_descent_m_s, or the thrust
    # below touchdown_thrust_fraction of the weight while |vz| < touchdown_still_m_s, for touchdown_confirm_s
    touchdown_confirm_s: float = 0.1
    touchdown_command_m_s: float = 0.2
    touchdown_descent_m_s: float = 0.1
    touchdown_thrust_fraction: float = 0.5
    touchdown_still_m_s: float = 0.15
    touchdown_height_m: float = 0.15  # "near the floor": within this of the landed height (any height in a blind descent)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True, init=False, kw_only=True)
class Health:
    """Everything the checks and failsafes look at, for one tick (built by the flight core)."""

    time_s: float
    armed: bool
    in_air: bool
    mode: str
    mocap_age_s: float
    mocap_jumps: int  # consecutive poses the estimator rejected as jumps
    imu_age_s: float
    serial_age_s: float
    watchdog_tripped: bool
    estimator_converged: bool
    position_error_m: float  # the estimator's newest position innovation
    attitude_error_rad: float  # and attitude innovation
    speed_m_s: float
    tilt_rad: float  # the estimated attitude's tilt from level
    position_w_m: Vec3
    geofence_min_w_m: Vec3
    geofence_max_w_m: Vec3
    battery_v: float  # NaN: unknown
    ground_link_age_s: float
    ground_link_seen: bool
    offboard: bool
    offboard_age_s: float
    fold_error_rad: float  # servo feedback − command (NaN: no feedback)
    payload_kg: float  # mass the gripper holds, as the adaptation saw it at the grasp (0: none)
    mass_drop_kg: float  # how far the mass estimate fell since the grasp
    saturated: bool
    finite: bool  # no NaN or inf anywhere in the loop's state and outputs
    autonomous: bool  # a mission or a landing is running (ground-link loss does not interrupt it)
    settings_problems: tuple[str, ...] = ()
    velocity_w_m_s: Vec3 = (0.0, 0.0, 0.0)
    board_restarted: bool = False  # the Arduino restarted (BOOT) since the vehicle armed
    mocap_inconsistent_share: float = 0.0  # share of the poses rejected as inconsistent (0.25 s average)
    # How far the mass estimate may rest from the truth without any change of mass: the adaptive
    # law's dead zone K_p2,z / g (companion/control/asmc.py); a smaller fall is no evidence.
    payload_resolution_kg: float = 0.0

    def __init__(
        self, *, time_s: float, armed: bool, in_air: bool, mode: str, mocap_age_s: float, mocap_jumps: int,
        imu_age_s: float, serial_age_s: float, watchdog_tripped: bool, estimator_converged: bool,
        position_error_m: float, attitude_error_rad: float, speed_m_s: float, tilt_rad: float, position_w_m: Vec3,
        geofence_min_w_m: Vec3, geofence_max_w_m: Vec3, battery_v: float, ground_link_age_s: float,
        ground_link_seen: bool, offboard: bool, offboard_age_s: float, fold_error_rad: float, payload_kg: float,
        mass_drop_kg: float, saturated: bool, finite: bool, autonomous: bool, settings_problems: tuple[str, ...] = (),
        velocity_w_m_s: Vec3 = (0.0, 0.0, 0.0), board_restarted: bool = False, mocap_inconsistent_share: float = 0.0,
        payload_resolution_kg: float = 0.0,
    ) -> None:
        object.__setattr__(self, "time_s", time_s)
        object.__setattr__(self, "armed", armed)
        object.__setattr__(self, "in_air", in_air)
        object.__setattr__(self, "mode", mode)
        object.__setattr__(self, "mocap_age_s", mocap_age_s)
        object.__setattr__(self, "mocap_jumps", mocap_jumps)
        object.__setattr__(self, "imu_age_s", imu_age_s)
        object.__setattr__(self, "serial_age_s", serial_age_s)
        object.__setattr__(self, "watchdog_tripped", watchdog_tripped)
        object.__setattr__(self, "estimator_converged", estimator_converged)
        object.__setattr__(self, "position_error_m", position_error_m)
        object.__setattr__(self, "attitude_error_rad", attitude_error_rad)
        object.__setattr__(self, "speed_m_s", speed_m_s)
        object.__setattr__(self, "tilt_rad", tilt_rad)
        object.__setattr__(self, "position_w_m", position_w_m)
        object.__setattr__(self, "geofence_min_w_m", geofence_min_w_m)
        object.__setattr__(self, "geofence_max_w_m", geofence_max_w_m)
        object.__setattr__(self, "battery_v", battery_v)
        object.__setattr__(self, "ground_link_age_s", ground_link_age_s)
        object.__setattr__(self, "ground_link_seen", ground_link_seen)
        object.__setattr__(self, "offboard", offboard)
        object.__setattr__(self, "offboard_age_s", offboard_age_s)
        object.__setattr__(self, "fold_error_rad", fold_error_rad)
        object.__setattr__(self, "payload_kg", payload_kg)
        object.__setattr__(self, "mass_drop_kg", mass_drop_kg)
        object.__setattr__(self, "saturated", saturated)
        object.__setattr__(self, "finite", finite)
        object.__setattr__(self, "autonomous", autonomous)
        object.__setattr__(self, "settings_problems", settings_problems)
        object.__setattr__(self, "velocity_w_m_s", velocity_w_m_s)
        object.__setattr__(self, "board_restarted", board_restarted)
        object.__setattr__(self, "mocap_inconsistent_share", mocap_inconsistent_share)
        object.__setattr__(self, "payload_resolution_kg", payload_resolution_kg)


# --------------------------------------------------------------------------- arming checks
# Each returns None when it passes, or the reason, in words a pilot acts on.

def check_mocap_fresh(h: Health, c: SafetyConfig) -> str | None:
    if not math.isfinite(h.mocap_age_s):
        return "no motion-capture pose received: is the mocap bridge sending to this vehicle?"
    if h.mocap_age_s > c.mocap_timeout_s:
        return f"motion capture stale: newest pose {h.mocap_age_s * 1000:.0f} ms old (limit {c.mocap_timeout_s * 1000:.0f} ms)"
    return None


def check_mocap_consistent(h: Health, c: SafetyConfig) -> str | None:
    if h.mocap_jumps > 0:
        return f"motion capture jumping: {h.mocap_jumps} poses rejected in a row"
    if math.isfinite(h.attitude_error_rad) and h.attitude_error_rad > c.estimator_attitude_error_rad:
        return (f"motion capture and IMU disagree on the attitude by {math.degrees(h.attitude_error_rad):.0f}° "
                "(rigid body defined with the wrong axes?)")
    if h.tilt_rad > c.arm_tilt_max_rad:
        return f"vehicle tilted {math.degrees(h.tilt_rad):.0f}° (limit {math.degrees(c.arm_tilt_max_rad):.0f}°): not level on the ground"
    return None


def check_imu_fresh(h: Health, c: SafetyConfig) -> str | None:
    if not math.isfinite(h.imu_age_s):
        return "no IMU sample received from the Arduino"
    if h.imu_age_s > c.imu_timeout_s:
        return f"IMU stale: newest sample {h.imu_age_s * 1000:.0f} ms old (limit {c.imu_timeout_s * 1000:.0f} ms)"
    return None


def check_serial_link(h: Health, c: SafetyConfig) -> str | None:
    if h.serial_age_s > c.serial_timeout_s:
        return f"serial link to the Arduino silent for {h.serial_age_s * 1000:.0f} ms"
    if h.watchdog_tripped:
        return "the Arduino's motor watchdog is tripped: it is not receiving our commands"
    return None


def check_battery(h: Health, c: SafetyConfig) -> str | None:
    if not math.isfinite(h.battery_v):
        return "battery voltage unknown: no battery report from the Arduino"
    if h.battery_v < c.battery_arm_v:
        return f"battery {h.battery_v:.2f} V below the arming threshold {c.battery_arm_v:.2f} V"
    return None


def check_fold(h: Health, c: SafetyConfig) -> str | None:
    if math.isfinite(h.fold_error_rad) and abs(h.fold_error_rad) > c.arm_fold_error_rad:
        return f"fold servo {math.degrees(h.fold_error_rad):+.0f}° from its command"
    return None


def check_geofence(h: Health, c: SafetyConfig) -> str | None:
    outside = geofence_excess_m(h.position_w_m, h.geofence_min_w_m, h.geofence_max_w_m, -1e-9)
    if outside > 0.0:
        return f"outside the geofence by {outside:.2f} m"
    return None


def check_estimator(h: Health, c: SafetyConfig) -> str | None:
    if not h.finite:
        return "estimator state is not finite"
    if not h.estimator_converged:
        return "estimator not converged: waiting for consistent motion-capture poses"
    return None


def check_settings(h: Health, c: SafetyConfig) -> str | None:
    return "parameters invalid: " + "; ".join(h.settings_problems) if h.settings_problems else None


ARMING_CHECKS: tuple[tuple[str, Callable[[Health, SafetyConfig], str | None]], ...] = (
    ("mocap fresh", check_mocap_fresh),
    ("mocap consistent with the IMU", check_mocap_consistent),
    ("IMU fresh", check_imu_fresh),
    ("serial link and Arduino watchdog", check_serial_link),
    ("battery", check_battery),
    ("fold servo where commanded", check_fold),
    ("inside the geofence", check_geofence),
    ("estimator converged", check_estimator),
    ("parameters valid", check_settings),
)


def arming_checks(h: Health, c: SafetyConfig) -> tuple[str, ...]:
    """Every failing check's reason, in table order (empty: the vehicle may arm)."""
    reasons = []
    for _, check in ARMING_CHECKS:
        reason = check(h, c)
        if reason is not None:
            reasons.append(reason)
    return tuple(reasons)


def geofence_excess_m(p: Vec3, lo: Vec3, hi: Vec3, margin_m: float) -> float:
    """How far `p` is beyond the box [lo − margin, hi + margin] (0 inside)."""
    worst = 0.0
    for k in range(3):  # max(worst, below, above), without the builtin's ~1 300 instructions a call (100 Hz)
        below, above = lo[k] - margin_m - p[k], p[k] - hi[k] - margin_m
        worst = below if below > worst else worst
        worst = above if above > worst else worst
    return worst


# --------------------------------------------------------------------------- failsafes

Trigger = Callable[[Health, SafetyConfig], "str | None"]


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class FailsafeRule:
    """One row of the failsafe table."""

    name: str
    action: Action
    delay: Callable[[SafetyConfig], float]  # hold-off: the trigger must hold this long
    trigger: Trigger  # returns the reason while the condition holds
    trigger_text: str  # for deploy/SAFETY.md
    delay_text: str
    clears_text: str

    def __deepcopy__(self, memo: dict[int, object]) -> FailsafeRule:
        return self  # a row of a constant table: frozen, and its functions are not copied (compiled lambdas cannot be)


def _mocap_stale(h: Health, c: SafetyConfig) -> str | None:
    if h.mocap_age_s > c.mocap_timeout_s:
        age = "none since start" if not math.isfinite(h.mocap_age_s) else f"{h.mocap_age_s * 1000:.0f} ms"
        return f"motion capture lost ({age})"
    return None


def _mocap_jump(h: Health, c: SafetyConfig) -> str | None:
    if h.mocap_jumps >= c.mocap_jump_poses:
        return f"motion capture jumped: {h.mocap_jumps} poses in a row far from the estimate"
    return None


def _mocap_inconsistent(h: Health, c: SafetyConfig) -> str | None:
    if h.mocap_inconsistent_share > c.mocap_inconsistent_share:
        return (f"motion capture inconsistent with the IMU: {h.mocap_inconsistent_share * 100:.0f} % of the poses "
                f"rejected (limit {c.mocap_inconsistent_share * 100:.0f} %): a second pose source?")
    return None


def _imu_stale(h: Health, c: SafetyConfig) -> str | None:
    if h.imu_age_s > c.imu_timeout_s and h.mocap_age_s <= c.mocap_timeout_s:
        return f"IMU lost ({h.imu_age_s * 1000:.0f} ms): landing on the motion capture"
    return None


def _imu_gone(h: Health, c: SafetyConfig) -> str | None:
    if h.imu_age_s > c.imu_terminate_s or (h.imu_age_s > c.imu_timeout_s and h.mocap_age_s > c.mocap_timeout_s):
        return f"IMU lost for good ({h.imu_age_s * 1000:.0f} ms{'' if h.mocap_age_s <= c.mocap_timeout_s else ', no motion capture either'})"
    return None


def _serial_lost(h: Health, c: SafetyConfig) -> str | None:
    if h.serial_age_s > c.serial_timeout_s:
        return f"serial link to the Arduino lost ({h.serial_age_s * 1000:.0f} ms)"
    return None


def _watchdog(h: Health, c: SafetyConfig) -> str | None:
    return "the Arduino's motor watchdog stopped the motors: our commands are not reaching it" if h.watchdog_tripped else None


def _board_restart(h: Health, c: SafetyConfig) -> str | None:
    return "the Arduino restarted in flight (BOOT): its motors stopped while it restarted" if h.board_restarted else None


def _ground_lost(h: Health, c: SafetyConfig) -> str | None:
    if h.ground_link_seen and h.ground_link_age_s > c.ground_link_timeout_s:
        return f"ground link lost ({h.ground_link_age_s:.1f} s)"
    return None


def _ground_lost_autonomous(h: Health, c: SafetyConfig) -> str | None:
    return _ground_lost(h, c) if h.autonomous else None


def _ground_lost_attended(h: Health, c: SafetyConfig) -> str | None:
    return _ground_lost(h, c) if not h.autonomous else None


def _offboard_lost(h: Health, c: SafetyConfig) -> str | None:
    if h.offboard and h.offboard_age_s > c.offboard_timeout_s:
        return f"offboard setpoints stopped ({h.offboard_age_s:.2f} s)"
    return None


def stopping_point_w_m(p: Vec3, v: Vec3, brake_m_s2: float) -> Vec3:
    """Where the vehicle would stop braking at `brake_m_s2` from velocity `v` (per axis)."""
    d = 2.0 * brake_m_s2
    return (p[0] + v[0] * abs(v[0]) / d, p[1] + v[1] * abs(v[1]) / d, p[2] + v[2] * abs(v[2]) / d)


def _geofence(h: Health, c: SafetyConfig) -> str | None:
    # PX4's GF_PREDICT: the stopping point, not the position, must stay inside the fence less
    # its margin, so the hold starts early enough to stop inside. The floor is the lower z
    # bound and is not a wall: standing on it is no breach.
    stop = stopping_point_w_m(h.position_w_m, h.velocity_w_m_s, c.geofence_brake_accel_m_s2)
    lo, hi, m = h.geofence_min_w_m, h.geofence_max_w_m, c.geofence_margin_m
    excess = max(lo[0] + m - stop[0], stop[0] - (hi[0] - m), lo[1] + m - stop[1], stop[1] - (hi[1] - m),
                 stop[2] - (hi[2] - m), lo[2] - h.position_w_m[2])
    if excess > 0.0:
        return f"geofence: the stopping point is {m - excess:+.2f} m from the fence (margin {m:.2f} m)"
    return None


def _geofence_hard(h: Health, c: SafetyConfig) -> str | None:
    excess = geofence_excess_m(h.position_w_m, h.geofence_min_w_m, h.geofence_max_w_m, c.geofence_hard_margin_m)
    return f"fly-away: {excess + c.geofence_hard_margin_m:.2f} m beyond the geofence" if excess > 0.0 else None


def _battery_low(h: Health, c: SafetyConfig) -> str | None:
    if math.isfinite(h.battery_v) and h.battery_v < c.battery_low_v:
        return f"battery low ({h.battery_v:.2f} V)"
    return None


def _battery_critical(h: Health, c: SafetyConfig) -> str | None:
    if math.isfinite(h.battery_v) and h.battery_v < c.battery_critical_v:
        return f"battery critical ({h.battery_v:.2f} V)"
    return None


def _estimator(h: Health, c: SafetyConfig) -> str | None:
    if h.speed_m_s > c.estimator_max_speed_m_s:
        return f"estimator diverged: speed {h.speed_m_s:.1f} m/s"
    if h.mocap_age_s <= c.mocap_timeout_s:  # innovations only mean something while poses arrive
        if h.position_error_m > c.estimator_position_error_m:
            return f"estimator diverged: {h.position_error_m:.2f} m from the motion capture"
        if h.attitude_error_rad > c.estimator_attitude_error_rad:
            return f"estimator diverged: attitude {math.degrees(h.attitude_error_rad):.0f}° from the motion capture"
    return None


def _not_finite(h: Health, c: SafetyConfig) -> str | None:
    return None if h.finite else "NaN or infinity in the control loop"


def _fold(h: Health, c: SafetyConfig) -> str | None:
    if math.isfinite(h.fold_error_rad) and abs(h.fold_error_rad) > c.fold_error_rad:
        return f"fold servo not following its command ({math.degrees(h.fold_error_rad):+.0f}°)"
    return None


def _payload(h: Health, c: SafetyConfig) -> str | None:
    if h.payload_kg > 0.0 and h.mass_drop_kg > max(c.payload_drop_fraction * h.payload_kg, h.payload_resolution_kg):
        return f"payload lost: mass estimate fell {h.mass_drop_kg * 1000:.0f} g (carrying {h.payload_kg * 1000:.0f} g)"
    return None


def _saturated(h: Health, c: SafetyConfig) -> str | None:
    return "rotors saturated" if h.saturated else None


_CLEARS = "the trigger gone for clear_s; the action then stays flown until the pilot commands otherwise"

FAILSAFE_RULES: tuple[FailsafeRule, ...] = (
    FailsafeRule("mocap_lost", Action.DESCEND, lambda c: 0.0, _mocap_stale,
                 "no pose for mocap_timeout_s", "0 (the timeout is the delay)", _CLEARS),
    FailsafeRule("mocap_jump", Action.DESCEND, lambda c: 0.0, _mocap_jump,
                 "mocap_jump_poses poses in a row beyond EstimatorConfig.gate_m (not fused)", "0 (counted in poses)", _CLEARS),
    FailsafeRule("mocap_inconsistent", Action.DESCEND, lambda c: 0.0, _mocap_inconsistent,
                 "more than mocap_inconsistent_share of the poses (0.25 s average) rejected by the estimator's"
                 " consistency gate (EstimatorConfig.consistency_gate_m: spoofed poses mixed with the real ones, a"
                 " second rigid body): the rejected poses are never fused, and the vehicle descends on the rest",
                 "0 (the average is the delay)", _CLEARS),
    FailsafeRule("imu_lost", Action.LAND, lambda c: 0.0, _imu_stale,
                 "no IMU sample for imu_timeout_s while the motion capture is fresh: the estimator coasts on the poses"
                 " (attitude corrected at the mocap rate, body rates held) and the vehicle lands", "0", _CLEARS),
    FailsafeRule("imu_lost_long", Action.TERMINATE, lambda c: 0.0, _imu_gone,
                 "no IMU sample for imu_terminate_s, or for imu_timeout_s with the motion capture lost too: nothing"
                 " measures the attitude any more", "0", "never in flight: motors are off"),
    FailsafeRule("serial_lost", Action.LAND, lambda c: 0.0, _serial_lost,
                 "no valid frame from the Arduino for serial_timeout_s: land while commands may still reach it (if they"
                 " do not, its watchdog stops the motors at 75 ms; the IMU rides the same link, so imu_lost_long"
                 " terminates at imu_terminate_s)", "0", _CLEARS),
    FailsafeRule("arduino_watchdog", Action.TERMINATE, lambda c: 0.0, _watchdog,
                 "the Arduino reports its 75 ms motor watchdog tripped (commands lost on the way down)", "0",
                 "never in flight: we disarm too, so the board cannot restart the motors when the link returns"),
    FailsafeRule("board_restart", Action.LAND, lambda c: 0.0, _board_restart,
                 "the Arduino sends BOOT while armed (a watchdog reset, a brown-out): its outputs stopped for the restart"
                 " and drive the motors again from our next frame; its IMU time is re-synchronised on the BOOT", "0",
                 "never in flight: land, then disarm"),
    FailsafeRule("ground_link_lost", Action.LAND, lambda c: 0.0, _ground_lost_attended,
                 "no MAVLink or Zenoh message from any ground station for ground_link_timeout_s, after one has spoken,"
                 " outside a mission", "0", _CLEARS),
    FailsafeRule("ground_link_lost_in_mission", Action.WARN, lambda c: 0.0, _ground_lost_autonomous,
                 "the same during a mission or a landing: the accepted mission goes on", "0", "a ground message"),
    FailsafeRule("offboard_lost", Action.HOLD, lambda c: 0.0, _offboard_lost,
                 "in offboard mode, no setpoint for offboard_timeout_s", "0", _CLEARS),
    FailsafeRule("geofence", Action.HOLD, lambda c: 0.0, _geofence,
                 "the stopping point (braking at geofence_brake_accel_m_s2) within geofence_margin_m of a wall or"
                 " the ceiling, or below the floor", "0",
                 "back inside; the hold point is geofence_margin_m inside the fence"),
    FailsafeRule("geofence_hard", Action.TERMINATE, lambda c: 0.0, _geofence_hard,
                 "estimate beyond the geofence by geofence_hard_margin_m: a fly-away that HOLD did not stop", "0",
                 "never in flight: motors are off"),
    FailsafeRule("battery_low", Action.WARN, lambda c: c.battery_delay_s, _battery_low,
                 "voltage below battery_low_v", "battery_delay_s", _CLEARS),
    FailsafeRule("battery_critical", Action.LAND, lambda c: c.battery_delay_s, _battery_critical,
                 "voltage below battery_critical_v", "battery_delay_s", _CLEARS),
    FailsafeRule("estimator_diverged", Action.LAND, lambda c: c.estimator_delay_s, _estimator,
                 "innovation beyond estimator_position_error_m or estimator_attitude_error_rad, or speed beyond"
                 " estimator_max_speed_m_s; the estimator restarts from the motion capture when it is fresh"
                 " (else the mocap rules descend)", "estimator_delay_s", _CLEARS),
    FailsafeRule("not_finite", Action.TERMINATE, lambda c: 0.0, _not_finite,
                 "NaN or infinity in the estimate, the controller or the motor commands", "0", "never in flight"),
    FailsafeRule("fold_servo", Action.HOLD, lambda c: c.fold_delay_s, _fold,
                 "servo feedback more than fold_error_rad from the command", "fold_delay_s", _CLEARS),
    FailsafeRule("payload_lost", Action.HOLD, lambda c: c.payload_delay_s, _payload,
                 "mass estimate fell by payload_drop_fraction of the carried mass, and by more than the estimate's"
                 " resolution (the adaptive law's dead zone K_p2,z / g)", "payload_delay_s", _CLEARS),
    FailsafeRule("saturation", Action.LAND, lambda c: c.saturation_delay_s, _saturated,
                 "the mixer saturated continuously", "saturation_delay_s", _CLEARS),
)


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class FailsafeState:
    """The machine's output for one tick."""

    action: Action  # the highest active rule's action
    active: tuple[str, ...]  # reasons of every active rule, highest action first
    raised: tuple[tuple[Action, str], ...]  # rules that became active this tick
    cleared: tuple[str, ...]  # rules that cleared this tick
    names: tuple[str, ...] = ()  # names of the active rules
    raised_names: tuple[str, ...] = ()  # names of the rules in `raised`


_QUIET = FailsafeState(Action.NONE, (), (), ())


@mypyc_attr(serializable=True)
class FailsafeMachine:
    """Table-driven: a rule is active once its trigger has held for its delay, and clears once the
    trigger has been gone for `clear_s`. Rules only run while armed; disarming resets them."""

    def __init__(self, rules: tuple[FailsafeRule, ...] = FAILSAFE_RULES) -> None:
        self.rules = rules
        self._since: list[float | None] = [None] * len(rules)  # trigger holding since
        self._gone: list[float | None] = [None] * len(rules)  # trigger gone since (while active)
        self._active: list[str | None] = [None] * len(rules)  # the reason, while active
        self._config: SafetyConfig | None = None
        self._any = False  # some rule is active
        self._delays: list[float] = []

    def reset(self) -> None:
        n = len(self.rules)
        self._since, self._gone, self._active = [None] * n, [None] * n, [None] * n
        self._any = False

    def update(self, h: Health, c: SafetyConfig) -> FailsafeState:
        if not h.armed:
            self.reset()
            return _QUIET
        now = h.time_s
        raised: list[tuple[Action, str]] = []
        raised_names: list[str] = []
        cleared: list[str] = []
        if c is not self._config:
            self._config, self._delays = c, [rule.delay(c) for rule in self.rules]
        delays, since_s, gone_since, active = self._delays, self._since, self._gone, self._active  # 19 rules at 100 Hz
        for i, rule in enumerate(self.rules):
            reason = rule.trigger(h, c)
            if reason is not None:
                gone_since[i] = None
                since = since_s[i]
                if since is None:
                    since_s[i] = since = now
                if active[i] is None:
                    if now - since >= delays[i] - 1e-9:
                        active[i] = reason
                        raised.append((rule.action, reason))
                        raised_names.append(rule.name)
                else:
                    active[i] = reason  # keep the newest figures in the reason
            else:
                since_s[i] = None
                if active[i] is not None:
                    gone = gone_since[i]
                    if gone is None:
                        gone_since[i] = gone = now
                    if now - gone >= c.clear_s - 1e-9:
                        cleared.append(rule.name)
                        active[i] = None
                        gone_since[i] = None
        if not (raised or cleared or self._any):
            return _QUIET
        order = sorted((rule.action, reason, rule.name) for rule, reason in zip(self.rules, self._active)
                       if reason is not None)
        order.reverse()
        self._any = bool(order)
        action = order[0][0] if order else Action.NONE
        return FailsafeState(action, tuple(r for _, r, _ in order), tuple(raised), tuple(cleared),
                             tuple(n for _, _, n in order), tuple(raised_names))


def rules_markdown() -> str:
    """The failsafe table for deploy/SAFETY.md (generated, never typed)."""
    lines = ["| Failsafe | Trigger | Delay | Action | Clears |", "|---|---|---|---|---|"]
    for rule in FAILSAFE_RULES:
        lines.append(f"| `{rule.name}` | {rule.trigger_text} | {rule.delay_text} | **{rule.action.label}** | {rule.clears_text} |")
    return "\n".join(lines)


def arming_markdown() -> str:
    lines = ["| Arming check | Function |", "|---|---|"]
    for name, fn in ARMING_CHECKS:
        lines.append(f"| {name} | `companion.safety.{fn.__name__}` |")
    return "\n".join(lines)
