"""MAVLink commands (MAV_CMD) and the mission protocol's outcomes, carried out on the vehicle.

Both classes belong to one ``GcsLink`` (companion/links/mavlink_gcs.py) and answer through it.
``CommandHandler`` takes the ``CommandRequest`` the codec decoded (companion/links/mavlink_codec.py),
turns it into the flight core's commands (companion/commands.py) or into the link's or the shared
state (a stream's interval, a reboot request), and answers with COMMAND_ACK (a retransmission
with the first answer), plus STATUSTEXT saying why when it refuses: refusals from the core come
back as core events, which become STATUSTEXT; refusals here say why themselves. Commands in none
of its tables are answered MAV_RESULT_UNSUPPORTED. ``MissionCommands`` carries out the mission
commands (start, set current, reposition), what the mission protocol's transfers ask (a completed
upload, a clear, MISSION_SET_CURRENT) and SET_GPS_GLOBAL_ORIGIN, on ``MavlinkGcs``'s mission state.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any, Callable

from pymavlink.dialects.v20 import common as mavlink

from companion import commands as cmds
from companion.commands import CommandResult
from companion.links import mavlink_codec as codec
from companion.links import mavlink_telemetry as telem
from companion.links.frames import attitude_from_euler_ned_frd, enu_to_ned, euler_zyx_from_quat, ned_to_enu
from companion.links.geodesy import GeodesyError, GeoOrigin, check_origin, geodetic_from_ned, ned_from_geodetic
from companion.links.mavlink_codec import (GRIPPER_GRAB, GRIPPER_RELEASE, MAV_CMD_FOLD, MISSION_ID_PREFIX,
                                           PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, PX4_SUB_LAND, PX4_SUB_LOITER,
                                           PX4_SUB_MISSION, PX4_SUB_READY, PX4_SUB_TAKEOFF, REPOSITION_ID,
                                           CommandRequest)
from companion.links.mavlink_mission import MissionItem, Plan, PlanRejected, command_name, mission_from_items, \
    step_of_error
from companion.messages import Mode
from companion.mission.schema import DEFAULT_ACCEL_M_S2, DEFAULT_SPEED_M_S, Goto, Mission

if TYPE_CHECKING:
    from companion.links.mavlink_gcs import GcsLink, MavlinkGcs, Vehicle

RETRANSMISSION_S = 3.0  # a command with confirmation > 0 repeated within this is answered as the first was
FORCE_DISARM = 21196.0  # param2 of MAV_CMD_COMPONENT_ARM_DISARM: disarm in the air (here: kill)

C = mavlink
Answer = tuple[int, Any]  # (MAV_RESULT, a message to send after the ACK or None)
# The results, typed (pymavlink's generated constants are untyped).
ACCEPTED: int = C.MAV_RESULT_ACCEPTED
DENIED: int = C.MAV_RESULT_DENIED
UNSUPPORTED: int = C.MAV_RESULT_UNSUPPORTED
TEMPORARILY_REJECTED: int = C.MAV_RESULT_TEMPORARILY_REJECTED
MISSION_ACCEPTED: int = C.MAV_MISSION_ACCEPTED
MISSION_DENIED: int = C.MAV_MISSION_DENIED
MISSION_INVALID: int = C.MAV_MISSION_INVALID
MISSION_ERROR: int = C.MAV_MISSION_ERROR


class _OnLink:
    """What the link's command parts share: the link (answers), the vehicle side, results."""

    def __init__(self, link: GcsLink) -> None:
        self.link = link

    @property
    def gcs(self) -> MavlinkGcs:
        return self.link.gcs

    def _refuse(self, text: str) -> int:
        return self.link.refuse(text)

    @staticmethod
    def _result(result: CommandResult) -> int:
        return ACCEPTED if result.accepted else DENIED

    def _run(self, now: float, vehicle: Vehicle, cmd: cmds.Command) -> int:
        return self._result(vehicle.command(now, cmd))


class CommandHandler(_OnLink):
    """One link's commands: ``handle`` a ``CommandRequest``, from ``TABLE``, ``ANSWERING`` and the
    mission commands' ``MissionCommands.TABLE``."""

    def __init__(self, link: GcsLink, plans: MissionCommands) -> None:
        super().__init__(link)
        self.plans = plans
        self._last: tuple[tuple[int, int, int], float, int] | None = None  # (source + command, time, result)

    # --- one command --------------------------------------------------------------------------

    def handle(self, now: float, request: CommandRequest, vehicle: Vehicle) -> None:
        """Carry out ``request`` and answer it: COMMAND_ACK, then the message it asked for if any."""
        link, stats = self.link, self.link.stats
        stats.commands += 1
        source = request.source + (request.command,)
        last = self._last
        if request.confirmation > 0 and last is not None and last[0] == source and now - last[1] < RETRANSMISSION_S:
            link.send(codec.command_ack_message(request.command, last[2], request.source))  # not a second try
            return
        try:
            result, reply = self.dispatch(now, request, vehicle)
        except (TypeError, ValueError, OverflowError):
            result, reply = DENIED, None
            stats.rejected_values += 1
            link.statustext("warning", f"command {request.command} denied: a parameter is not a number or out of "
                                       f"range ({', '.join(f'{v:g}' for v in request.params)})")
        if result == ACCEPTED:
            stats.commands_accepted += 1
        else:
            stats.commands_refused += 1
        self._last = (source, now, result)
        link.send(codec.command_ack_message(request.command, result, request.source))
        link.send(reply)

    def dispatch(self, now: float, request: CommandRequest, vehicle: Vehicle) -> Answer:
        """(MAV_RESULT, a message to send after the ACK or None)."""
        answering = self.ANSWERING.get(request.command)
        if answering is not None:
            return answering(self, now, request.params, vehicle)
        handler = self.TABLE.get(request.command)
        if handler is not None:
            return handler(self, now, request, vehicle), None
        mission = MissionCommands.TABLE.get(request.command)
        if mission is not None:
            return mission(self.plans, now, request, vehicle), None
        return UNSUPPORTED, None

    # --- flight commands ---------------------------------------------------------------------------

    def _arm_disarm(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        p = r.params
        if p[0] == 1.0:
            return self._run(now, vehicle, cmds.Arm())  # the force code 21196 does not skip any check
        if p[0] == 0.0:
            return self._run(now, vehicle, cmds.Kill() if p[1] == FORCE_DISARM else cmds.Disarm())
        return self._refuse(f"arm/disarm: param1 must be 0 or 1, got {p[0]}")

    def _takeoff(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        return self._run(now, vehicle, cmds.Takeoff(self.takeoff_altitude(r.params[6])))

    def _land(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        return self._run(now, vehicle, cmds.Land())

    def _hold(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        return self._run(now, vehicle, cmds.Hold())

    def _pause_continue(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        return self._run(now, vehicle, cmds.Resume() if r.params[0] == 1.0 else cmds.Hold())

    def _terminate(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        return self._run(now, vehicle, cmds.Kill()) if r.params[0] >= 0.5 else ACCEPTED

    def _fold(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        p = r.params
        if not math.isfinite(p[0]):
            return self._refuse("fold: param1 (angle, deg) must be a number")
        rate = math.radians(p[1]) if math.isfinite(p[1]) and p[1] > 0.0 else None
        return self._run(now, vehicle, cmds.SetFold(math.radians(p[0]), rate))

    def _gripper(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        p = r.params
        if p[1] not in (GRIPPER_RELEASE, GRIPPER_GRAB):
            return self._refuse(f"gripper: param2 must be 0 (release) or 1 (grab), got {p[1]}")
        return self._run(now, vehicle, cmds.Gripper(close=p[1] == GRIPPER_GRAB))

    def _actuator(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        """MAV_CMD_DO_SET_ACTUATOR: actuator 1 of set 0 is the fold, −1 stretched … +1 folded."""
        p = r.params
        if p[6] != 0.0 or not math.isfinite(p[0]):
            return self._refuse("set actuator: only actuator 1 (the fold) exists, param1 in −1..1")
        if not -1.0 <= p[0] <= 1.0:
            return self._refuse(f"set actuator: the fold takes −1..1, got {p[0]:g}")
        frame = vehicle.params.frame if hasattr(vehicle, "params") else vehicle.settings.vehicle.frame
        fold = frame.fold_min_rad + (p[0] + 1.0) * 0.5 * (frame.fold_max_rad - frame.fold_min_rad)
        return self._run(now, vehicle, cmds.SetFold(fold))

    def _reboot(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        """param1 = 1 (autopilot) or param2 = 1 (onboard computer): rebuild the flight core, disarmed only."""
        p = r.params
        if p[0] in (2.0, 3.0) or p[1] in (2.0, 3.0):
            return self._refuse("shutdown and bootloader are not supported; reboot is (param1 = 1)")
        if p[0] != 1.0 and p[1] != 1.0:
            return ACCEPTED  # nothing asked
        if vehicle.mode != Mode.DISARMED:
            return self._refuse("reboot refused: armed (disarm first)")
        self.gcs.reboot_requested = True
        self.link.statustext("notice", "rebooting the flight core")
        return ACCEPTED

    def takeoff_altitude(self, param7: float) -> float:
        """World z to climb to: MIS_TAKEOFF_ALT above home, or param7 AMSL when given with an origin."""
        gcs = self.gcs
        home_z = gcs.home_w_m[2] if gcs.home_w_m is not None else 0.0
        if math.isfinite(param7) and gcs.origin is not None:
            return param7 - gcs.origin.altitude_m  # QGroundControl sends home AMSL + relative
        return home_z + gcs.ground.takeoff_altitude_m

    # --- modes (PX4 custom modes) ------------------------------------------------------------------

    def _set_mode(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        p = r.params
        if not all(math.isfinite(v) and 0.0 <= v < 1 << 32 for v in p[:3]):
            self.link.stats.rejected_values += 1
            return self._refuse(f"set mode: param1-3 (base mode, main mode, sub mode) must be whole numbers, "
                                f"got {p[0]:g}, {p[1]:g}, {p[2]:g}")
        if not int(p[0]) & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._refuse("set mode: only PX4 custom modes are supported (base mode CUSTOM_MODE_ENABLED)")
        main, sub = int(p[1]), int(p[2])
        if main == PX4_MAIN_OFFBOARD:
            return self._run(now, vehicle, cmds.SetOffboard(True))
        mode = self.AUTO_MODES.get(sub) if main == PX4_MAIN_AUTO else None
        if mode is None:
            return self._refuse(f"set mode: PX4 mode {main}.{sub} is not supported "
                                "(Hold, Land, Takeoff, Mission, Offboard are)")
        return mode(self, now, vehicle)

    def _mode_hold(self, now: float, vehicle: Vehicle) -> int:
        if vehicle.mode in (Mode.HOLD, Mode.DISARMED, Mode.IDLE):
            return ACCEPTED  # on the ground the vehicle is in Hold already
        return self._run(now, vehicle, cmds.Hold())

    def _mode_land(self, now: float, vehicle: Vehicle) -> int:
        return self._run(now, vehicle, cmds.Land())

    def _mode_takeoff(self, now: float, vehicle: Vehicle) -> int:
        return self._run(now, vehicle, cmds.Takeoff(self.takeoff_altitude(math.nan)))

    def _mode_mission(self, now: float, vehicle: Vehicle) -> int:
        if vehicle.mode == Mode.MISSION:
            return ACCEPTED
        resumed = vehicle.command(now, cmds.Resume()) if vehicle.mode == Mode.HOLD and vehicle.mission is not None \
            else None
        if resumed is not None and resumed.accepted:
            return ACCEPTED
        return self.plans.start(now, vehicle)

    def _mode_ready(self, now: float, vehicle: Vehicle) -> int:
        ok = vehicle.mode in (Mode.DISARMED, Mode.IDLE)
        return ACCEPTED if ok else self._refuse("set mode Ready: only on the ground")

    # --- messages and their intervals --------------------------------------------------------------

    def _set_interval(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        mid, interval_us = int(r.params[0]), r.params[1]
        if mid not in self.link.streams:
            if mid == C.MAVLINK_MSG_ID_HEARTBEAT:
                return self._refuse("HEARTBEAT stays at 1 Hz")
            return self._refuse(f"message {mid} is not streamed by this vehicle")
        ok = self.link.streams.set_interval(now, mid, interval_us)
        return ACCEPTED if ok else DENIED

    def _get_interval(self, now: float, p: tuple[float, ...], vehicle: Vehicle) -> Answer:
        mid = int(p[0])
        return ACCEPTED, C.MAVLink_message_interval_message(mid & 0xFFFF,
                                                                         self.link.streams.interval_us(mid))

    def _request_message(self, now: float, p: tuple[float, ...], vehicle: Vehicle) -> Answer:
        mid = int(p[0])
        reply = self.link.requested(now, mid, vehicle)
        if reply is not None:
            return ACCEPTED, reply
        # A stream this vehicle has but cannot fill yet (no pose fused, no home, no origin): ask again later.
        return (TEMPORARILY_REJECTED if mid in self.link.streams else DENIED), None

    def _request_capabilities(self, now: float, p: tuple[float, ...], vehicle: Vehicle) -> Answer:
        return ACCEPTED, self.link.requested(now, C.MAVLINK_MSG_ID_AUTOPILOT_VERSION, vehicle)

    #: Commands answered with their result alone.
    TABLE: dict[int, Callable[[CommandHandler, float, CommandRequest, Any], int]] = {
        C.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
        C.MAV_CMD_NAV_TAKEOFF: _takeoff,
        C.MAV_CMD_NAV_LAND: _land,
        C.MAV_CMD_NAV_LOITER_UNLIM: _hold,
        C.MAV_CMD_DO_PAUSE_CONTINUE: _pause_continue,
        C.MAV_CMD_DO_SET_MODE: _set_mode,
        C.MAV_CMD_DO_FLIGHTTERMINATION: _terminate,
        C.MAV_CMD_DO_SET_ACTUATOR: _actuator,
        MAV_CMD_FOLD: _fold,
        C.MAV_CMD_DO_GRIPPER: _gripper,
        C.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _reboot,
        C.MAV_CMD_SET_MESSAGE_INTERVAL: _set_interval,
    }
    #: Commands answered with a message after the ACK.
    ANSWERING: dict[int, Callable[[CommandHandler, float, tuple[float, ...], Any], Answer]] = {
        C.MAV_CMD_REQUEST_MESSAGE: _request_message,
        C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_capabilities,
        C.MAV_CMD_GET_MESSAGE_INTERVAL: _get_interval,
    }
    #: DO_SET_MODE's PX4 AUTO sub modes.
    AUTO_MODES: dict[int, Callable[[CommandHandler, float, Any], int]] = {
        PX4_SUB_LOITER: _mode_hold,
        PX4_SUB_LAND: _mode_land,
        PX4_SUB_TAKEOFF: _mode_takeoff,
        PX4_SUB_MISSION: _mode_mission,
        PX4_SUB_READY: _mode_ready,
    }


class MissionCommands(_OnLink):
    """One link's mission commands (start, set current, reposition), the mission protocol's outcomes
    (an upload completed, a clear) and SET_GPS_GLOBAL_ORIGIN, on ``MavlinkGcs``'s mission state."""

    def _start(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        return self.start(now, vehicle)

    def start(self, now: float, vehicle: Vehicle) -> int:
        """Fly the uploaded plan (else the daemon's --mission) from the current item (MISSION_SET_CURRENT)."""
        gcs = self.gcs
        plan: Plan | None
        if gcs.plan is not None:
            plan, mission_id = gcs.plan, MISSION_ID_PREFIX + str(gcs.plan_count)
        elif gcs.mission is not None:
            plan, mission_id = gcs._plan_of(gcs.mission, "mavlink-file"), "mavlink-file"
        else:
            plan, mission_id = None, ""
        if plan is None:
            return self._refuse("mission start refused: no mission (upload one, or mq-companion --mission FILE)")
        mission = plan.mission
        first = next((k for k, owners in enumerate(plan.step_items) if owners and owners[-1] >= gcs.start_seq), 0)
        if first > 0:
            mission = replace(mission, steps=tuple(replace(step, at_s=None) for step in mission.steps[first:]))
        result = vehicle.command(now, cmds.StartMission(mission, mission_id))
        if result.accepted:
            gcs.active, gcs.mission_state = None, C.MISSION_STATE_NOT_STARTED
        return self._result(result)

    def _set_mission_current(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        p = r.params
        if not math.isfinite(p[0]) or p[0] < -1:
            return self._refuse(f"set mission current: param1 must be an item number, got {p[0]}")
        return self.set_current(now, int(p[0]) if p[0] >= 0 else self.gcs.current_seq, vehicle)

    def set_current(self, now: float, seq: int, vehicle: Vehicle) -> int:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: the item a start begins at; in a mission, a jump."""
        gcs, link = self.gcs, self.link
        total = len(gcs.plan_items())
        if not 0 <= seq < total:
            link.send_mission_current()
            return self._refuse(f"set mission current: no item {seq} (the plan has {total})")
        flying = vehicle.mode == Mode.MISSION and gcs.active is not None
        if flying and gcs.active is not gcs.plan and not (gcs.plan is None and gcs.mission is vehicle.mission):
            link.send_mission_current()
            return self._refuse("set mission current refused: the mission flying did not come over MAVLink "
                                "(hold, then start the plan)")
        gcs.start_seq = seq
        result = ACCEPTED
        if flying:  # a jump: hold, then fly the plan from that item
            vehicle.command(now, cmds.Hold())
            result = self.start(now, vehicle)
        elif gcs.mission_state in (C.MISSION_STATE_COMPLETE, C.MISSION_STATE_NOT_STARTED, C.MISSION_STATE_PAUSED):
            gcs.mission_state, gcs.current_seq = C.MISSION_STATE_NOT_STARTED, seq
            gcs.active = None if vehicle.mode != Mode.HOLD else gcs.active
        for other in gcs.links:
            other.send_mission_current()
        return result

    def plan_uploaded(self, items: tuple[MissionItem, ...], vehicle: Vehicle | None) -> int:
        """A completed upload: a morphquad mission checked by the envelope, or the reasons it is not."""
        gcs, link = self.gcs, self.link
        if vehicle is None:
            return MISSION_ERROR
        if vehicle.mode == Mode.MISSION and gcs.active is not None:
            link.statustext("warning", "mission upload refused: a mission is flying (hold or land first)")
            return MISSION_DENIED
        try:
            plan = mission_from_items(items, gcs.site(), f"MAVLink plan {gcs.plan_count + 1}")
        except PlanRejected as exc:
            for reason in exc.reasons:
                link.statustext("warning", f"mission rejected: {reason}")
            return exc.result
        errors = vehicle.check_mission(plan.mission)
        if errors:
            for error in errors:
                link.statustext("warning", f"mission rejected: {_where(error.field, plan, items)}: {error.message}")
            return MISSION_INVALID
        gcs.plan_count += 1
        gcs.plan, gcs.start_seq, gcs.active = plan, 0, None
        gcs.mission_state, gcs.current_seq = C.MISSION_STATE_NOT_STARTED, 0
        for other in gcs.links:
            other.send_mission_current()
        link.statustext("info", f"mission plan accepted: {len(items)} items, {len(plan.mission.steps)} steps")
        return MISSION_ACCEPTED

    def plan_cleared(self, vehicle: Vehicle | None) -> int:
        gcs = self.gcs
        if vehicle is not None and vehicle.mode == Mode.MISSION and gcs.active is not None:
            self.link.statustext("warning", "mission clear refused: a mission is flying (hold or land first)")
            return MISSION_DENIED
        gcs.plan, gcs.mission, gcs.start_seq, gcs.active = None, None, 0, None
        gcs.mission_state, gcs.current_seq = C.MISSION_STATE_NO_MISSION, 0
        return MISSION_ACCEPTED

    # --- reposition and the origin -----------------------------------------------------------------

    def _reposition(self, now: float, r: CommandRequest, vehicle: Vehicle) -> int:
        """MAV_CMD_DO_REPOSITION: fly to a latitude/longitude/altitude and hold there (PX4's Hold)."""
        gcs = self.gcs
        if gcs.origin is None:
            return self._refuse("reposition refused: no geodetic origin ([mavlink] geodetic_origin or "
                                "SET_GPS_GLOBAL_ORIGIN)")
        if vehicle.mode not in (Mode.HOLD, Mode.MISSION) or (vehicle.mode == Mode.MISSION
                                                             and self.link.last_mission_id != REPOSITION_ID):
            return self._refuse(f"reposition refused: the vehicle is in {vehicle.mode} (reposition from hold)")
        try:
            target = self._reposition_target(gcs.origin, r)
        except GeodesyError as exc:
            return self._refuse(f"reposition refused: {exc}")
        p = r.params
        speed = p[0] if math.isfinite(p[0]) and p[0] > 0.0 else DEFAULT_SPEED_M_S
        yaw = euler_zyx_from_quat(attitude_from_euler_ned_frd(0.0, 0.0, math.radians(p[3])))[2] \
            if math.isfinite(p[3]) else None
        mission = Mission("reposition", (Goto(target, speed, DEFAULT_ACCEL_M_S2, yaw),))
        errors = vehicle.check_mission(mission)
        if errors:
            return self._refuse("reposition refused: " + "; ".join(e.message for e in errors))
        if vehicle.mode == Mode.MISSION:
            vehicle.command(now, cmds.Hold())
        return self._result(vehicle.command(now, cmds.StartMission(mission, REPOSITION_ID)))

    def _reposition_target(self, origin: GeoOrigin, r: CommandRequest) -> tuple[float, float, float]:
        """The world point of a reposition's lat, lon, alt (params 5-7; NaN: where the setpoint is)."""
        gcs = self.gcs
        telemetry = self.link.last_telemetry
        here = telemetry.setpoint_w_m if telemetry is not None else gcs.home_w_m or (0.0, 0.0, 0.0)
        lat, lon, alt = r.params[4], r.params[5], r.params[6]
        if not (math.isfinite(lat) and math.isfinite(lon)):
            lat, lon, _ = geodetic_from_ned(origin, *enu_to_ned(here))
        if not math.isfinite(alt):
            z = here[2]
        elif r.relative_altitude:
            z = (gcs.home_w_m[2] if gcs.home_w_m is not None else 0.0) + alt
        else:
            z = alt - origin.altitude_m
        north, east, _ = ned_from_geodetic(origin, lat, lon, origin.altitude_m)
        x, y, _ = ned_to_enu((north, east, 0.0))
        return x, y, z

    def set_origin(self, request: codec.SetOrigin, vehicle: Vehicle) -> None:
        """SET_GPS_GLOBAL_ORIGIN: on the ground only; answered with GPS_GLOBAL_ORIGIN."""
        link = self.link
        lat, lon, alt = request.latitude_deg, request.longitude_deg, request.altitude_m
        problems = check_origin(lat, lon, alt)
        if problems:
            link.stats.rejected_values += 1
            link.statustext("warning", "set origin refused: " + "; ".join(problems))
        elif vehicle.mode != Mode.DISARMED:
            link.statustext("warning", "set origin refused: armed (the origin moves only on the ground)")
        else:
            self.gcs.set_origin(GeoOrigin(lat, lon, alt))
            link.statustext("info", f"geodetic origin set: {lat:.7f}, {lon:.7f}, {alt:.3f} m AMSL")
            return
        link.send(telem.origin_message(self.gcs.origin, 0.0))

    TABLE: dict[int, Callable[[MissionCommands, float, CommandRequest, Any], int]] = {
        C.MAV_CMD_MISSION_START: _start,
        C.MAV_CMD_DO_SET_MISSION_CURRENT: _set_mission_current,
        C.MAV_CMD_DO_REPOSITION: _reposition,
    }


def _where(field: str, plan: Any, items: tuple[MissionItem, ...]) -> str:
    """The item an envelope error of a plan's mission is about ("plan" when it is about none)."""
    k = step_of_error(field)
    seq = plan.step_items[k][-1] if k is not None and k < len(plan.step_items) and plan.step_items[k] else None
    return f"item {seq} ({command_name(items[seq].command)})" if seq is not None else "plan"


__all__ = ["CommandHandler", "FORCE_DISARM", "MissionCommands", "RETRANSMISSION_S"]
