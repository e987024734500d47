"""The vehicle side of MAVLink for ground tools (QGroundControl, MAVProxy, MAVSDK): deploy/MAVLINK.md.

This module acts on the vehicle; the bytes and what they mean are elsewhere, and none of those
modules ever sees a vehicle: companion/links/mavlink_wire.py (framing, signing and its timestamps,
the counters), companion/links/mavlink_codec.py (messages decoded into typed requests; heartbeat,
parameters, acks, STATUSTEXT encoded from data), companion/links/mavlink_telemetry.py (the
telemetry streams from ``Telemetry`` and their schedule), companion/links/mavlink_mission.py (the
mission protocol's items and transfers).

``MavlinkGcs`` is the vehicle as the ground tools see it, shared by every link: its identity,
its parameters (companion/params.py), home, the mission the daemon holds and the mission
protocol's bookkeeping (which plan flies, its current item, the items reached). ``GcsLink`` is
one endpoint (one UDP socket in the shell, companion/daemon/mavlink_shell.py):
``receive(now, datagram, vehicle)`` hands the bytes to its wire, each request the codec decodes
to the vehicle (a ``FlightCore``: ``command``, ``settings``, ``apply_settings``, ``mode``) and
returns the frames to send back; ``service(now, telemetry, events, vehicle)`` returns what is due
(heartbeat, telemetry streams, STATUSTEXT, the parameter list being sent). The commands
(MAV_CMD) are carried out by ``CommandHandler``, the mission commands and the mission protocol's
outcomes by ``MissionCommands`` (both companion/links/mavlink_commands.py). No
sockets, no clock, no threads; neither call raises on any input bytes: what is bad is counted
(``LinkStats``) and dropped.
"""

from __future__ import annotations

import math
import struct
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from companion import commands as cmds
from companion.commands import CommandResult
from companion.links import mavlink_codec as codec
from companion.links import mavlink_telemetry as telem
from companion.links.geodesy import GeoOrigin
from companion.links.mavlink_codec import MISSION_ID_PREFIX, REPOSITION_ID
from companion.links.mavlink_commands import CommandHandler, MissionCommands
from companion.links.mavlink_mission import MissionItem, MissionTransfer, Plan, Site, items_from_mission
from companion.links.mavlink_pack import packer
from companion.links.mavlink_wire import LinkStats, MavlinkWire
from companion.messages import Event, Mode
from companion.params import INT32, GroundParams, ParamError, ParamRegistry

PARAMS_PER_SERVICE = 2  # parameter list pacing: at a 400 Hz loop, the whole list in ~0.2 s
_NAMED_VALUE_FLOAT = mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
#: The streams packed once for every link (companion/links/mavlink_pack.py), the fold state's too.
_SHARED = telem.SHARED_PAYLOADS | {_NAMED_VALUE_FLOAT}
_CRC_EXTRA = {mid: mavlink.mavlink_map[mid].crc_extra for mid in _SHARED}
#: What encoding a value a message cannot carry raises (pymavlink's struct, int() of NaN or inf).
_UNENCODABLE = (struct.error, ValueError, OverflowError, TypeError)


class Vehicle(Protocol):
    """What a link needs of the flight core (companion/flight.py FlightCore)."""

    mode: str

    @property
    def settings(self) -> Any: ...

    @property
    def params(self) -> Any: ...  # the vehicle model (``settings.vehicle``, without making a Settings)

    @property
    def mission(self) -> Any: ...

    def command(self, now: float, cmd: cmds.Command) -> CommandResult: ...

    def apply_settings(self, now: float, settings: Any) -> CommandResult: ...

    def health(self, now: float) -> Any: ...

    def arming_report(self, now: float) -> tuple[str, ...]: ...

    def check_mission(self, mission: Any) -> list[Any]: ...


class MavlinkGcs:
    """The vehicle side shared by every ground link: identity, parameters, home, mission."""

    def __init__(self, registry: ParamRegistry, *, system_id: int = 1, uid: int = 0,
                 ground: GroundParams = GroundParams(), origin: GeoOrigin | None = None,
                 mission: Any = None) -> None:
        if not (isinstance(system_id, int) and 1 <= system_id <= 255):
            raise ValueError(f"system_id must be 1..255, got {system_id!r}")
        self.registry = registry
        self.system_id = system_id
        self.uid = uid & 0xFFFFFFFFFFFFFFFF
        self.ground = ground
        self.origin = origin
        self.mission = mission  # the mission MAV_CMD_MISSION_START flies (the daemon's --mission)
        self.links: list[GcsLink] = []
        self.overlay: dict[str, float | int] = {}  # parameters set over MAVLink (persisted by the shell)
        self.overlay_dirty = False
        self.home_w_m: tuple[float, float, float] | None = None
        self._armed = False
        self.reboot_requested = False
        # The mission protocol (companion/links/mavlink_mission.py): the plan uploaded over MAVLink,
        # the item a start begins at, and what the flying mission's progress looks like as items.
        self.plan: Plan | None = None
        self.plan_count = 0  # uploads accepted so far: the plan's mission id is MISSION_ID_PREFIX + this
        self.start_seq = 0
        self.active: Plan | None = None  # the plan of the mission flying now (uploaded, or mapped from the core's)
        self.active_offset = 0  # the step of ``active`` the flight started at
        self.current_seq = 0
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        self.reached: tuple[int, ...] = ()  # items reached this tick (every link sends MISSION_ITEM_REACHED)
        self.current_changed = False
        self.finished_plan: Plan | None = None
        self._last_step = -1
        self._was_flying = False
        self._reached_seq = -1
        self._mapped: tuple[Any, Plan, Site] | None = None
        self.vehicle_fold: tuple[float, float, float] = (0.0, math.radians(70.0), math.radians(50.0))
        self._fold_of: Any = None  # the vehicle model ``vehicle_fold`` was read from
        self._health: tuple[float, Any, tuple[Any, tuple[str, ...]]] | None = None  # (now, telemetry, health())
        # The streams' payloads last packed, for the next link due at the same moment (GcsLink._payloads):
        # message id → ((telemetry, boot ms, now, home, origin), payloads).
        self.payloads: dict[int, tuple[tuple[Any, int, float, Any, Any], tuple[bytes, ...] | None]] = {}

    def link(self, name: str = "gcs", *, signing_key: bytes | None = None, signing_link_id: int = 0,
             unix_offset_s: float = 0.0) -> GcsLink:
        link = GcsLink(self, name, signing_key=signing_key, signing_link_id=signing_link_id,
                       unix_offset_s=unix_offset_s)
        self.links.append(link)
        return link

    def observe(self, telemetry: Any, vehicle: Vehicle | None = None) -> None:
        """Once per tick: home (where the estimate is while disarmed, frozen at arming, as PX4) and
        the flying mission's progress as items (MISSION_CURRENT, MISSION_ITEM_REACHED)."""
        armed = bool(telemetry.armed)
        est = telemetry.estimate
        if not armed and est.converged:
            self.home_w_m = est.position_w_m
        self._armed = armed
        if vehicle is not None:
            params = vehicle.params
            if params is not self._fold_of:  # a new model (parameters set): ~1 µs a tick saved otherwise
                self._fold_of = params
                self.vehicle_fold = (params.frame.fold_min_rad, params.frame.fold_max_rad, params.servo.servo_max_rad)
            self._progress(telemetry, vehicle)

    def health(self, now: float, t: Any, vehicle: Vehicle) -> tuple[Any, tuple[str, ...]]:
        """The core's ``Health`` and arming failures (read only while disarmed) for SYS_STATUS: asked
        once for every link that sends it at ``now`` (on the wall clock each is a call through the
        loop thread's gate, companion/daemon/ground.py)."""
        last = self._health
        if last is not None and last[0] == now and last[1] is t:
            return last[2]
        found = (vehicle.health(now), () if t.armed else tuple(vehicle.arming_report(now)))
        self._health = (now, t, found)
        return found

    def site(self) -> Site:
        return Site(self.origin, self.home_w_m, *self.vehicle_fold)

    def _plan_of(self, mission: Any, mission_id: str) -> Plan | None:
        """The items of a mission the core flies: the uploaded plan's, or the mission mapped (cached)."""
        if mission is None or mission_id == REPOSITION_ID:
            return None
        if self.plan is not None and mission_id == MISSION_ID_PREFIX + str(self.plan_count):
            return self.plan
        mapped = self._mapped
        # home is frozen once armed: the site is compared (and made) only while disarmed
        if mapped is None or mapped[0] is not mission or (not self._armed and mapped[2] != self.site()):
            site = self.site()
            mapped = self._mapped = (mission, items_from_mission(mission, site), site)
        return mapped[1]

    def _progress(self, t: Any, vehicle: Vehicle) -> None:
        """MISSION_CURRENT / MISSION_ITEM_REACHED from the core's mission step (telemetry.step_index)."""
        self.reached = ()
        self.current_changed = False
        flying = t.mode == Mode.MISSION and t.mission_id != REPOSITION_ID and t.step_index >= 0
        if flying:
            plan = self._plan_of(vehicle.mission, t.mission_id)
            if plan is not None and plan is not self.active:
                self.active, self._last_step, self._reached_seq = plan, -1, -1
                # a plan started at an item (MISSION_SET_CURRENT) flies the steps from there: offset
                self.active_offset = max(0, len(plan.mission.steps) - t.step_count) if t.step_count else 0
        plan = self.active
        if plan is None:
            state = mavlink.MISSION_STATE_NOT_STARTED if self.plan is not None or self.mission is not None \
                else mavlink.MISSION_STATE_NO_MISSION
            self._set_state(state, self.start_seq)
            return
        owners = plan.step_items
        if flying:
            self._was_flying = True
            step = min(t.step_index + self.active_offset, len(owners) - 1)
            if self._last_step >= 0 and step > self._last_step:
                for k in range(self._last_step, step):
                    self._reach(owners[k])
            self._last_step = step
            if t.mission_finished:
                self._finish(plan)
            else:
                # the step's own item (a speed change before a waypoint is done at once, as in PX4)
                self._set_state(mavlink.MISSION_STATE_ACTIVE, owners[step][-1] if owners[step] else self.current_seq)
            return
        if not self._was_flying:
            return
        if t.mode == Mode.HOLD and vehicle.mission is not None:  # paused: Resume (or AUTO.MISSION) continues
            self._set_state(mavlink.MISSION_STATE_PAUSED, self.current_seq)
        elif self._last_step == len(owners) - 1 and t.failsafe in ("none", "warn") and (t.mission_finished
                                                                                       or t.landed):
            self._finish(plan)  # the last step completed: hovering at its end, or landed by it
        else:  # aborted (land, kill, failsafe): nothing more is reached; the plan stays
            self.active, self._was_flying, self._last_step = None, False, -1
            self._set_state(mavlink.MISSION_STATE_NOT_STARTED, self.current_seq)

    def _reach(self, items: tuple[int, ...]) -> None:
        """A step is done: its last item is reached (once: an item that made two steps, once)."""
        if items and items[-1] > self._reached_seq:
            self._reached_seq = items[-1]
            self.reached += (items[-1],)

    def _finish(self, plan: Plan) -> None:
        self._reach(plan.step_items[-1])
        self.active, self._was_flying, self._last_step, self._reached_seq = None, False, -1, -1
        self.finished_plan = plan
        self._set_state(mavlink.MISSION_STATE_COMPLETE, len(plan.items))

    def _set_state(self, state: int, seq: int) -> None:
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE and state == mavlink.MISSION_STATE_NOT_STARTED:
            return  # a completed plan stays complete until it is uploaded again, cleared or restarted
        if (state, seq) != (self.mission_state, self.current_seq):
            self.mission_state, self.current_seq = state, seq
            self.current_changed = True

    def plan_items(self) -> tuple[MissionItem, ...]:
        """What a mission download sends: the mission flying (as items), else the uploaded plan, else the
        daemon's --mission as items; empty when there is none."""
        if self.active is not None:
            return self.active.items
        if self.plan is not None:
            return self.plan.items
        if self.mission is not None:
            plan = self._plan_of(self.mission, "")
            return plan.items if plan is not None else ()
        return ()

    def total_items(self) -> int:
        return len(self.active.items) if self.active is not None else len(self.plan_items())

    def set_origin(self, origin: GeoOrigin) -> None:
        self.origin = origin
        self._mapped = None
        for link in self.links:
            link.origin_set()

    # --- parameters ---------------------------------------------------------------------------

    def param_value(self, vehicle: Vehicle, name: str) -> float | int:
        return self.registry.get(vehicle.settings, self.ground, name)

    def set_param(self, now: float, vehicle: Vehicle, name: str, value: float | int) -> tuple[bool, str]:
        """Range-check, hand to the core, record for persistence; (accepted, reason)."""
        try:
            settings, ground = self.registry.set(vehicle.settings, self.ground, name, value)
        except ParamError as exc:
            return False, str(exc)
        spec = self.registry.spec(name)
        if spec.path[0] == "ground":
            self.ground = ground
        else:
            result = vehicle.apply_settings(now, settings)
            if not result.accepted:
                return False, f"{name}: {result.reason}"
        self.overlay[name] = self.param_value(vehicle, name)
        self.overlay_dirty = True
        for link in self.links:
            link.queue_param(vehicle, name)
        return True, ""


class GcsLink:
    """One MAVLink endpoint: its wire (sequence numbers, signing), streams, parameter transfer and answers."""

    def __init__(self, gcs: MavlinkGcs, name: str, *, signing_key: bytes | None, signing_link_id: int,
                 unix_offset_s: float) -> None:
        self.wire = MavlinkWire(gcs.system_id, signing_key=signing_key, signing_link_id=signing_link_id,
                                unix_offset_s=unix_offset_s)
        self.gcs, self.name = gcs, name
        self.signing_key = signing_key
        self.stats: LinkStats = self.wire.stats
        self.last_ground_s = -math.inf
        self._t0: float | None = None
        self.streams = telem.Streams(lambda: self.gcs.origin is not None)
        self._next_heartbeat = -math.inf
        self._param_cursor: int | None = None
        self._statustext = codec.Statustext()
        self._setpoint_told: set[str] = set()  # why offboard setpoints were refused, each told once (STATUSTEXT)
        self.last_mode, self.last_mission_id = "", ""
        self.last_telemetry: Any = None  # the telemetry the last heartbeat or stream was made from
        self._ctx: tuple[float, Any] = (0.0, None)  # (now, vehicle) of the message being handled
        self._stream_ctx: telem.StreamContext | None = None  # the last streams' context (_payloads)
        self.plans = MissionCommands(self)  # mission commands and what a transfer's outcome asks of the vehicle
        self.commands = CommandHandler(self, self.plans)  # every other MAV_CMD
        self.missions = MissionTransfer(self.gcs.plan_items, self._plan_uploaded, self._plan_cleared,
                                        lambda text: self.statustext("warning", text))  # the handshakes

    # --- answering --------------------------------------------------------------------------

    def send(self, msg: mavlink.MAVLink_message | None) -> None:
        """Queue ``msg`` for this link's ground station (None: nothing)."""
        if msg is not None:
            self.wire.emit(msg)

    def statustext(self, severity: str, text: str) -> None:
        """Queue ``text``, in 50-byte chunks with a shared id when longer (the STATUSTEXT rules)."""
        for msg in self._statustext.messages(severity, text):
            self.wire.emit(msg)

    def refuse(self, text: str) -> int:
        """Tell the ground station why (a warning); MAV_RESULT_DENIED."""
        self.statustext("warning", text)
        return int(mavlink.MAV_RESULT_DENIED)

    def boot_ms(self, now: float) -> int:
        if self._t0 is None:
            self._t0 = now
        return int((now - self._t0) * 1000.0) & 0xFFFFFFFF

    # --- receiving ------------------------------------------------------------------------

    def receive(self, now: float, data: bytes, vehicle: Vehicle) -> list[bytes]:
        """One datagram in; the frames to send back out. Never raises on ``data``."""
        self.stats.datagrams_in += 1
        try:
            buf = bytes(data)
        except TypeError:
            self.stats.bad_frames += 1
            return self.wire.take()
        self.stats.bytes_in += len(buf)
        self.wire.tick(now)
        for msg, auth in self.wire.frames(buf):
            try:
                self._handle(now, msg, auth, vehicle)
            except Exception:  # noqa: BLE001 - a message we cannot handle is counted, never fatal
                self.stats.rejected_values += 1
        return self.wire.take()

    def _handle(self, now: float, msg: mavlink.MAVLink_message, auth: bool | None, vehicle: Vehicle) -> None:
        wire = self.wire
        if not wire.permitted(msg, auth) or wire.echoed(msg):
            return
        if wire.trusted(auth):
            self.last_ground_s = now  # a ground station that may command us is there
        request = codec.decode(msg, self.gcs.system_id)
        if request is None:
            return
        handler = self._HANDLERS.get(type(request))
        if handler is not None:
            handler(self, now, request, vehicle)

    def _not_for_us(self, now: float, request: codec.NotForUs, vehicle: Vehicle) -> None:
        self.stats.not_for_us += 1

    def _unhandled(self, now: float, request: codec.Unhandled, vehicle: Vehicle) -> None:
        self.stats.ignored += 1

    def _command(self, now: float, request: codec.CommandRequest, vehicle: Vehicle) -> None:
        self.commands.handle(now, request, vehicle)

    def _timesync(self, now: float, request: codec.TimesyncRequest, vehicle: Vehicle) -> None:
        self.send(codec.timesync_message(now, request.ts1))

    def _mission_message(self, now: float, request: codec.MissionMessage, vehicle: Vehicle) -> None:
        self._ctx = (now, vehicle)
        for reply in self.missions.handle(now, request.msg, request.source):
            self.send(reply)

    def _set_current(self, now: float, request: codec.SetCurrent, vehicle: Vehicle) -> None:
        self.plans.set_current(now, request.seq, vehicle)

    def _set_origin(self, now: float, request: codec.SetOrigin, vehicle: Vehicle) -> None:
        self.plans.set_origin(request, vehicle)

    # --- the mission protocol's callbacks (companion/links/mavlink_mission.py MissionTransfer) ---

    def _plan_uploaded(self, items: tuple[MissionItem, ...], partner: tuple[int, int]) -> int:
        now, vehicle = self._ctx
        return self.plans.plan_uploaded(items, vehicle)

    def _plan_cleared(self, partner: tuple[int, int]) -> int:
        now, vehicle = self._ctx
        return self.plans.plan_cleared(vehicle)

    def mission_current(self) -> mavlink.MAVLink_message:
        gcs = self.gcs
        return codec.mission_current_message(gcs.current_seq, gcs.total_items(), gcs.mission_state, self.last_mode)

    def send_mission_current(self) -> None:
        self.send(self.mission_current())

    def origin_set(self) -> None:
        """The origin was set or moved: tell this link's tool, and start global position if it was off."""
        self.send(telem.origin_message(self.gcs.origin, 0.0))
        self.streams.start_global_position()

    # --- parameters -------------------------------------------------------------------------

    def queue_param(self, vehicle: Vehicle, name: str) -> None:
        registry = self.gcs.registry
        self.send(codec.param_value_message(name, self.gcs.param_value(vehicle, name),
                                            registry.spec(name).type == INT32, len(registry),
                                            registry.index(name)))

    def _param_list(self, now: float, request: codec.ParamList, vehicle: Vehicle) -> None:
        self._param_cursor = 0

    def _param_read(self, now: float, request: codec.ParamRead, vehicle: Vehicle) -> None:
        registry = self.gcs.registry
        if request.index >= 0:
            if request.index >= len(registry):
                self.stats.rejected_values += 1
                return
            name = registry.specs[request.index].name
        else:
            name = request.name
            if name not in registry:
                self.stats.rejected_values += 1  # unknown names get no answer (the protocol's way)
                return
        self.queue_param(vehicle, name)

    def _param_set(self, now: float, request: codec.ParamSet, vehicle: Vehicle) -> None:
        self.stats.param_sets += 1
        name = request.name
        if name not in self.gcs.registry:
            self.stats.param_sets_refused += 1
            self.statustext("warning", f"param set refused: unknown parameter {request.raw_id!r}")
            return
        ok, reason = self.gcs.set_param(now, vehicle, name, request.value)
        if not ok:
            self.stats.param_sets_refused += 1
            self.statustext("warning", f"param set refused: {reason}")
            self.queue_param(vehicle, name)  # the protocol's answer to a refused set: the current value

    def _send_param_list(self, vehicle: Vehicle) -> None:
        cursor = self._param_cursor
        if cursor is None:
            return
        specs = self.gcs.registry.specs
        for i in range(cursor, min(cursor + PARAMS_PER_SERVICE, len(specs))):
            self.queue_param(vehicle, specs[i].name)
        cursor += PARAMS_PER_SERVICE
        self._param_cursor = cursor if cursor < len(specs) else None

    # --- offboard -----------------------------------------------------------------------------

    def _setpoint(self, now: float, request: codec.Setpoint, vehicle: Vehicle) -> None:
        self.stats.setpoints += 1
        result = vehicle.command(now, cmds.OffboardSetpoint(now, request.position_w_m, request.velocity_w_m_s,
                                                            request.yaw_w_rad))
        if not result.accepted:
            self._setpoint_refused("core", f"offboard setpoint refused: {result.reason}")
        else:
            self._setpoint_told.clear()  # a good setpoint: the next refusal is told again

    def _bad_setpoint(self, now: float, request: codec.BadSetpoint, vehicle: Vehicle) -> None:
        self.stats.setpoints += 1
        self._setpoint_refused(request.cause, request.text)

    def _setpoint_refused(self, cause: str, text: str) -> None:
        """Count a refused setpoint; the client hears why once per cause (setpoints stream at 20-50 Hz)."""
        self.stats.rejected_values += 1
        if cause not in self._setpoint_told:
            self._setpoint_told.add(cause)
            self.statustext("warning", text)

    _HANDLERS: dict[type, Any] = {
        codec.NotForUs: _not_for_us, codec.Unhandled: _unhandled, codec.CommandRequest: _command,
        codec.ParamList: _param_list, codec.ParamRead: _param_read, codec.ParamSet: _param_set,
        codec.TimesyncRequest: _timesync, codec.Setpoint: _setpoint, codec.BadSetpoint: _bad_setpoint,
        codec.MissionMessage: _mission_message, codec.SetCurrent: _set_current, codec.SetOrigin: _set_origin,
    }

    # --- the tick -------------------------------------------------------------------------

    def service(self, now: float, telemetry: Any, events: tuple[Event, ...], vehicle: Vehicle) -> list[bytes]:
        """What is due at ``now``: heartbeat, events, telemetry streams, the parameter list."""
        self.wire.tick(now)
        for event in events:
            self.statustext(event.severity, event.text)
        gcs = self.gcs
        self.last_mode, self.last_mission_id = telemetry.mode, telemetry.mission_id
        if gcs.current_changed:  # first, so that a client sees COMPLETE by the time it sees the last item reached
            self.send_mission_current()
        for seq in gcs.reached:
            self.send(mavlink.MAVLink_mission_item_reached_message(seq))
        for msg in self.missions.service(now):
            self.send(msg)
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + telem.HEARTBEAT_PERIOD_S if now - self._next_heartbeat > \
                telem.HEARTBEAT_PERIOD_S else self._next_heartbeat + telem.HEARTBEAT_PERIOD_S
            self.send(self.heartbeat(telemetry))
        if now >= self.streams.next_due:
            self.streams.service(now, lambda mid: self._stream(now, mid, telemetry, vehicle))
        if self._param_cursor is not None:
            self._send_param_list(vehicle)
        return self.wire.take()

    def _stream(self, now: float, mid: int, telemetry: Any, vehicle: Vehicle) -> bool:
        """Queue stream ``mid``; False if it has nothing to send yet. A value the message cannot
        carry drops that message (counted: ``unencodable``), never the link's other streams."""
        try:
            if mid in _SHARED:
                payloads = self._payloads(now, mid, telemetry)
                if payloads is None:
                    return False
                emit, crc_extra = self.wire.emit_payload, _CRC_EXTRA[mid]
                for payload in payloads:
                    emit(mid, crc_extra, payload)
                return True
            msg = self.encode(now, mid, telemetry, vehicle)  # SYS_STATUS, MISSION_CURRENT: this link's own
            self.send(msg)
            return msg is not None
        except _UNENCODABLE:
            self.stats.unencodable += 1
            return True  # the stream's next period tries again

    def _payloads(self, now: float, mid: int, t: Any) -> tuple[bytes, ...] | None:
        """Stream ``mid``'s payloads at ``now``: packed once for every link that sends it with the same
        telemetry, boot time, home and origin (the links of one round, whose boot times agree)."""
        self.last_telemetry = t
        ms = self.boot_ms(now)
        gcs = self.gcs
        home, origin = gcs.home_w_m, gcs.origin
        last = gcs.payloads.get(mid)
        if last is not None:
            key = last[0]
            if key[0] is t and key[1] == ms and key[2] == now and key[3] is home and key[4] is origin:
                return last[1]
        payloads: tuple[bytes, ...] | None
        if mid == _NAMED_VALUE_FLOAT:
            nvf = packer(mid)
            payloads = tuple(nvf.pack(fields) for fields in telem.fold_fields(ms, t))
        else:
            ctx = self._stream_ctx  # one for the streams of a round (a frozen dataclass costs ~1 µs to make)
            if ctx is None or ctx.now_s != now or ctx.boot_ms != ms or ctx.home_w_m is not home \
                    or ctx.origin is not origin:
                ctx = self._stream_ctx = telem.StreamContext(now, ms, self.wire.unix_offset_s, home, origin)
            fields = telem.TELEMETRY_FIELDS[mid](t, ctx)  # telemetry_payload, one call less
            payloads = (packer(mid).pack(fields),) if fields is not None else None
        gcs.payloads[mid] = ((t, ms, now, home, origin), payloads)
        return payloads

    def requested(self, now: float, mid: int, vehicle: Vehicle) -> mavlink.MAVLink_message | None:
        """MAV_CMD_REQUEST_MESSAGE's answer: the message ``mid`` now (None: this vehicle has none)."""
        if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return codec.autopilot_version_message(self.gcs.uid)
        telemetry = self.last_telemetry
        if telemetry is None:
            return None
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat(telemetry)
        if mid == mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            return telem.fold_messages(self.boot_ms(now), telemetry, command_too=False)[0]
        return self.encode(now, mid, telemetry, vehicle) if mid in self.streams else None

    # --- encoders (companion/links/mavlink_codec.py, mavlink_telemetry.py) ------------------------

    def heartbeat(self, telemetry: Any) -> mavlink.MAVLink_message:
        self.last_telemetry = telemetry
        return codec.heartbeat_message(telemetry)

    def encode(self, now: float, mid: int, t: Any, vehicle: Vehicle) -> mavlink.MAVLink_message | None:
        """One telemetry message from ``Telemetry`` ``t`` (None if it cannot be sent now)."""
        self.last_telemetry = t
        ms = self.boot_ms(now)  # first: the link's boot time starts at its first message of any kind
        if mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            health, failures = self.gcs.health(now, t, vehicle)
            return telem.sys_status_message(t, health, vehicle.settings.flight.safety, failures,
                                            self.gcs.origin is not None, self.stats)
        if mid == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self.mission_current()
        ctx = telem.StreamContext(now, ms, self.wire.unix_offset_s, self.gcs.home_w_m, self.gcs.origin)
        return telem.telemetry_message(mid, t, ctx)


__all__ = ["GcsLink", "MavlinkGcs", "PARAMS_PER_SERVICE", "Vehicle"]
