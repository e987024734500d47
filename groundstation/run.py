"""`mq-gcs run FILE --vehicle ID`: fly one mission file and follow it to the end.

1. The file is checked offline (the same loader as the vehicle), then by the vehicle itself
   (``check_only``: its envelope, geofence, fold range), before anything moves.
2. A vehicle on the ground whose mission does not begin with a take-off is armed and taken
   off to ``--takeoff-altitude`` first (the paper's experiments start in the air).
3. The mission is uploaded and started; progress is printed as ``step k/n: kind — phase``
   with an estimate of the time left, until the vehicle's result event for this mission.

Exit status: 0 the mission completed (or landed); 1 refused or aborted, with the vehicle's
reasons; 2 the file does not load; 3 the vehicle is not there or went away; 4 timed out.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from companion.mission import MissionRejected, load_mission, read_mission_file
from companion.mission.schema import Circle, Goto, Grasp, Hover, Land, Mission, Morph, Release, Takeoff, TraverseGap
import companion.links.zenoh_contract as zc
from groundstation.fleet import Fleet

EXIT_OK, EXIT_REFUSED, EXIT_FILE, EXIT_VEHICLE, EXIT_TIMEOUT = 0, 1, 2, 3, 4
FOLD_RATE_RAD_S = math.radians(140.0)  # the vehicle's default fold rate (companion.flight.FlightConfig)
GAP_STANDOFF_M, GAP_SPEED_M_S, SETTLE_S = 0.6, 0.3, 0.5  # the executor's gap and settle legs (ExecutorLimits)


def _travel_s(distance_m: float, speed_m_s: float, accel_m_s2: float) -> float:
    """A trapezoidal (or triangular) speed profile over ``distance_m``."""
    if distance_m <= 0.0 or speed_m_s <= 0.0:
        return 0.0
    ramp = speed_m_s / accel_m_s2
    if accel_m_s2 * ramp * ramp >= distance_m:  # never reaches cruise
        return 2.0 * math.sqrt(distance_m / accel_m_s2)
    return distance_m / speed_m_s + ramp


def step_durations(mission: Mission, start_w_m: tuple[float, float, float], fold_range_rad: float = math.radians(70.0)) -> list[float]:
    """Rough seconds per step (for the ETA), following the reference from ``start_w_m``."""
    d = mission.defaults
    fold_s = fold_range_rad / FOLD_RATE_RAD_S + 0.2
    here = tuple(start_w_m)
    out: list[float] = []
    elapsed = 0.0
    for step in mission.steps:
        t = 0.0
        if isinstance(step, Takeoff):
            target = (here[0], here[1], step.altitude_m)
            t, here = _travel_s(math.dist(here, target), step.speed_m_s, d.accel_m_s2), target
        elif isinstance(step, Goto):
            t, here = _travel_s(math.dist(here, step.position_w_m), step.speed_m_s, step.accel_m_s2), step.position_w_m
        elif isinstance(step, Hover):
            point = step.position_w_m or here
            t, here = _travel_s(math.dist(here, point), d.speed_m_s, d.accel_m_s2) + step.duration_s, point
        elif isinstance(step, Morph):
            t = 0.0 if step.parallel else fold_s
        elif isinstance(step, Circle):
            c = step.centre_w_m
            start = (c[0] + step.radius_m * math.cos(step.start_phase_rad), c[1] + step.radius_m * math.sin(step.start_phase_rad),
                     step.altitude_m)
            t, here = _travel_s(math.dist(here, start), d.speed_m_s, d.accel_m_s2) + step.duration_s, start
        elif isinstance(step, Grasp):
            obj = mission.object_named(step.object_name)
            if obj is not None:
                top = obj.top_w_m
                above = (top[0], top[1], top[2] + 0.04 + step.approach_height_m)
                t = _travel_s(math.dist(here, above), d.speed_m_s, d.accel_m_s2) + 2.0 * step.approach_height_m / step.descend_speed_m_s
                here = above
            t += SETTLE_S + fold_s + step.hold_s
        elif isinstance(step, Release):
            t = fold_s + step.hold_s
        elif isinstance(step, TraverseGap):
            gap = mission.gap_named(step.gap_name)
            if gap is not None:
                c, n = gap.centre_w_m, (math.cos(gap.normal_rad), math.sin(gap.normal_rad))
                off = GAP_STANDOFF_M + gap.wall_thickness_m / 2.0
                entry = (c[0] - n[0] * off, c[1] - n[1] * off, c[2])
                exit_ = (c[0] + n[0] * off, c[1] + n[1] * off, c[2])
                t = _travel_s(math.dist(here, entry), d.speed_m_s, d.accel_m_s2) + _travel_s(2 * off, GAP_SPEED_M_S, d.accel_m_s2)
                t += 2.0 * (fold_s + SETTLE_S)
                here = exit_
        elif isinstance(step, Land):
            t = _travel_s(here[2], step.speed_m_s, d.accel_m_s2) + 0.5
            here = (here[0], here[1], 0.0)
        if step.at_s is not None and not (isinstance(step, Morph) and step.parallel):
            t += max(0.0, step.at_s - elapsed)  # the step waits for its mission time
        elapsed += t
        out.append(t)
    return out


@dataclass(frozen=True, slots=True)
class RunOptions:
    vehicle_id: str
    takeoff_altitude_m: float = 1.0
    timeout_s: float = 600.0
    find_timeout_s: float = 10.0


def say(text: str) -> None:
    print(f"mq-gcs: {text}", flush=True)


def fail(code: int, text: str) -> int:
    print(f"mq-gcs: {text}", file=sys.stderr, flush=True)
    return code


SERIOUS = ("emergency", "alert", "critical", "error")  # MAV_SEVERITY names that stop a take-off


def run_mission(fleet: Fleet, path: str, options: RunOptions) -> int:
    """The whole `mq-gcs run` (see the module docstring); returns the exit status."""
    vid = options.vehicle_id
    try:
        text = read_mission_file(path)
        mission = load_mission(text, path)
    except MissionRejected as exc:
        return fail(EXIT_FILE, f"mission rejected offline:\n{exc}")
    if not fleet.wait_for_vehicle(vid, options.find_timeout_s):
        alive = fleet.vehicles()
        return fail(EXIT_VEHICLE, f"vehicle '{vid}' not found within {options.find_timeout_s:g} s "
                                  f"(alive: {', '.join(alive) if alive else 'none'})")
    code, reply, message = launch(fleet, vid, text, Path(path).name, mission, options.takeoff_altitude_m,
                                  options.timeout_s, say)
    if code != EXIT_OK:
        return fail(code, message)
    return _follow(fleet, vid, mission, reply.mission_id, options)


def launch(fleet: Fleet, vid: str, text: str, file_name: str, mission: Mission, takeoff_altitude_m: float,
           timeout_s: float, progress=say) -> tuple[int, zc.MissionReply | None, str]:
    """Check, take off if needed, upload and start: (exit status, the vehicle's reply, what went wrong).

    Shared by `mq-gcs run` and the panel's Start button. Nothing moves before the vehicle has
    accepted the mission (``check_only``); a take-off it refuses leaves it disarmed again.
    """
    check = fleet.upload(vid, text, file_name, check_only=True)
    if not check.accepted:
        return EXIT_REFUSED, check, f"'{vid}' rejected {file_name}:\n" + "\n".join(f"  {r}" for r in check.reasons)
    progress(f"'{vid}' accepts '{mission.name}' ({len(mission.steps)} steps)")
    t = fleet.latest(vid)
    if t is not None and t.landed and mission.steps[0].kind != "takeoff":
        code, message = _take_off(fleet, vid, takeoff_altitude_m, timeout_s, progress)
        if code != EXIT_OK:
            return code, None, message
    reply = fleet.upload(vid, text, file_name, start=True, arm=True)
    if not reply.accepted:
        return EXIT_REFUSED, reply, f"'{vid}' refused to start '{mission.name}':\n" + "\n".join(f"  {r}" for r in reply.reasons)
    progress(f"mission '{reply.name}' started as {reply.mission_id}")
    return EXIT_OK, reply, ""


def _take_off(fleet: Fleet, vid: str, altitude_m: float, timeout_s: float, progress) -> tuple[int, str]:
    t = fleet.latest(vid)
    events = fleet.events(vid)
    last_seq = events[-1].sequence if events else -1
    if not t.armed:
        r = fleet.command(vid, "arm")
        if not r.accepted:
            return EXIT_REFUSED, f"'{vid}' refused to arm:\n" + "\n".join(f"  {x}" for x in r.reasons)
    r = fleet.command(vid, "takeoff", altitude_m=altitude_m)
    if not r.accepted:
        fleet.command(vid, "disarm")
        return EXIT_REFUSED, f"'{vid}' refused to take off:\n" + "\n".join(f"  {x}" for x in r.reasons)
    progress(f"taking off to {altitude_m:.2f} m")
    # A reply can overtake telemetry the vehicle sent before it acted on the command: a sample
    # that still says disarmed or idle is not the end of the take-off (seen with the emulated
    # firmware in lockstep: "take-off ended in mode disarmed" a second after arming). Wait to see
    # the take-off begin (or anything serious the vehicle says after the command), then end.
    deadline = time.monotonic() + timeout_s

    def gone() -> bool:
        return vid not in fleet.vehicles()

    def serious() -> list[str]:
        return [e.text for e in fleet.events(vid) if e.sequence > last_seq and e.severity in SERIOUS]

    def mode() -> str:
        x = fleet.latest(vid)
        return x.mode if x is not None else ""

    began = fleet.wait_for(lambda: gone() or bool(serious()) or mode() not in ("disarmed", "idle"), timeout_s)
    if began and not gone() and mode() in ("disarmed", "idle"):
        return EXIT_REFUSED, f"take-off did not begin: {'; '.join(serious())}"
    ok = began and fleet.wait_for(lambda: gone() or mode() != "takeoff", max(0.0, deadline - time.monotonic()))
    t = fleet.latest(vid)
    if vid not in fleet.vehicles():
        return EXIT_VEHICLE, f"'{vid}' went away during take-off"
    if not ok:
        return EXIT_TIMEOUT, f"take-off did not finish within {timeout_s:g} s"
    if t.mode != "hold":
        return EXIT_REFUSED, f"take-off ended in mode {t.mode}" + (f": {'; '.join(t.failsafe_reasons)}" if t.failsafe_reasons else "")
    return EXIT_OK, ""


def _follow(fleet: Fleet, vid: str, mission: Mission, mission_id: str, options: RunOptions) -> int:
    t0 = fleet.latest(vid)
    durations = step_durations(mission, t0.position_w_m)
    start_s = t0.time_s
    shown = None
    deadline = time.monotonic() + options.timeout_s
    before = fleet.events(vid)
    last_seq = before[-1].sequence if before else -1
    problems: list[str] = []
    while True:
        if vid not in fleet.vehicles():
            return fail(EXIT_VEHICLE, f"'{vid}' went away during the mission")
        fresh = [e for e in fleet.events(vid) if e.sequence > last_seq]
        if fresh:
            last_seq = fresh[-1].sequence
        for e in fresh:
            if e.severity in SERIOUS or e.severity == "warning":
                problems.append(e.text)
                say(f"{e.severity}: {e.text}")
            if e.mission_id == mission_id and e.result in ("completed", "landed"):
                t = fleet.latest(vid)
                say(f"mission '{mission.name}' {e.result} in {t.time_s - start_s:.1f} s")
                return EXIT_OK
            if e.mission_id == mission_id and e.result in ("aborted", "interrupted"):
                why = "; ".join(p for p in problems if p != e.text) or e.text
                return fail(EXIT_REFUSED, f"mission '{mission.name}' {e.result}: {why}")
        t = fleet.latest(vid)
        if t is not None and t.mission_id == mission_id and t.step_index >= 0:
            k = t.step_index
            left = sum(durations[k + 1:]) + max(0.0, sum(durations[:k + 1]) - (t.time_s - start_s))
            key = (k, t.phase)
            if key != shown:
                shown = key
                say(f"step {k + 1}/{t.step_count}: {t.step_kind} — {t.phase}  (ETA {left:.0f} s)")
        if time.monotonic() > deadline:
            return fail(EXIT_TIMEOUT, f"mission '{mission.name}' did not finish within {options.timeout_s:g} s")
        time.sleep(0.05)
