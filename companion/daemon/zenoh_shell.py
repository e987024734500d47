"""The daemon's Zenoh shell: the contract (companion/links/zenoh_contract.py) mapped onto the flight core.

Opened by ``Daemon._open_shells`` when ``[zenoh] enabled``. It opens one Zenoh session
(``ZenohConfig``: peer mode on loopback with scouting off by default, or a JSON5 config file
for the lab's router and TLS) and declares:

- the liveliness token ``<prefix>/<id>/alive`` (ground stations see the vehicle come and go);
- queryables ``mission``, ``command`` and ``info``. Their callbacks run on Zenoh's threads and
  only queue the query (info, static bytes, is answered at once); ``service()``, on the loop
  thread, decodes each queued query, calls ``core.command(now, ...)`` and replies, so the
  vehicle has answered accepted or rejected before the next tick moves anything;
- publishers ``telemetry`` (at ``telemetry_hz``), ``events`` (every core event, plus one
  result event per mission) and ``arming`` (every arming check, at ``zc.ARMING_HZ``), all with
  ``CongestionControl.DROP``: the control loop never waits on the network;
- a subscriber on ``ground``: a ground station's heartbeat, which (like a mission or command
  query; not an info query, which anyone watching may send) refreshes ``last_ground_s``, the
  age the core's ground-link failsafe watches.

A payload that does not decode is counted and answered with a Zenoh error reply naming the
field; nothing a ground station sends can raise into the loop.
"""

from __future__ import annotations

import math
import os
import queue
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion import commands as cmds
from companion import safety
from companion import vehicle as vm
from companion.links import zenoh_contract as zc
from companion.messages import EventKind, Mode
from companion.mission import MissionRejected, load_and_validate

SOFTWARE = "morphquad 0.1.0"
MAX_QUERIES_PER_TICK = 8  # the rest wait a tick (2.5 ms): a flood cannot stall the loop
KEPT_MISSIONS = 16  # uploaded missions kept for `start`
MODEL_STEP_RAD = math.radians(2.0)  # the 3D model's fold table, every 2°


@dataclass(slots=True)
class ZenohStats:
    queries: int = 0
    malformed: int = 0
    rejected: int = 0
    telemetry_sent: int = 0
    events_sent: int = 0
    send_errors: int = 0
    heartbeats: int = 0
    dropped_queries: int = 0
    arming_sent: int = 0


def session_config(config, base_dir: Path | str = "."):
    """The ``zenoh.Config`` of ``ZenohConfig``: its file, or ``mode`` on the configured endpoints."""
    import zenoh

    if config.config_file:
        path = Path(config.config_file)
        if not path.is_absolute():
            path = Path(base_dir) / path
        return zenoh.Config.from_file(str(path))
    return zc.embedded_config(mode=config.mode, listen=config.listen, connect=config.connect)


def model_table(params: vm.VehicleParams) -> zc.VehicleModel:
    """The 3D model's points from the vehicle model (companion.vehicle, eqs. 1–2), every 2° of fold."""
    f = params.frame
    n = max(2, int(round((f.fold_max_rad - f.fold_min_rad) / MODEL_STEP_RAD)) + 1)
    poses = []
    for fold in np.linspace(f.fold_min_rad, f.fold_max_rad, n):
        by_name = {p.name: p for p in vm.parts(params, float(fold))}
        ja, jb, bases = [], [], []
        for i in range(4):
            arm = by_name[f"arm{i}"]
            axis = arm.rotation_c[:, 0] * (f.arm_length_m / 2.0)
            ja.append(tuple(float(x) for x in arm.centre_c_m - axis))
            jb.append(tuple(float(x) for x in arm.centre_c_m + axis))
            bases.append(tuple(float(x) for x in by_name[f"motor_base{i}"].centre_c_m))
        rotors = tuple(tuple(float(x) for x in r) for r in vm.rotor_positions_c_m(params, float(fold)))
        cog = tuple(float(x) for x in vm.mass_properties(params, float(fold)).cog_c_m)
        poses.append(zc.ModelPose(float(fold), tuple(ja), tuple(jb), tuple(bases), rotors, cog))
    return zc.VehicleModel(
        body_size_m=(f.body_length_m, f.body_length_m, f.body_height_m), arm_width_m=f.arm_width_m,
        arm_height_m=f.arm_height_m, motor_base_size_m=(f.motor_base_length_m, f.motor_base_width_m, f.motor_base_height_m),
        motor_radius_m=f.motor_radius_m, motor_height_m=f.motor_height_m, prop_radius_m=f.prop_diameter_m / 2.0,
        arm_azimuth_rad=tuple(vm.ROTOR_AZIMUTH_RAD), poses=tuple(poses))


def vehicle_info(vehicle_id: str, params: vm.VehicleParams, flight_config, telemetry_hz: float) -> zc.VehicleInfo:
    f = params.frame
    return zc.VehicleInfo(
        vehicle_id=vehicle_id, software=SOFTWARE, telemetry_hz=telemetry_hz,
        geofence_min_w_m=tuple(flight_config.geofence_min_w_m), geofence_max_w_m=tuple(flight_config.geofence_max_w_m),
        fold_min_rad=f.fold_min_rad, fold_max_rad=f.fold_max_rad, servo_max_rad=params.servo.servo_max_rad,
        mass_kg=params.mass_kg, width_stretched_m=vm.overall_width_m(params, f.fold_min_rad),
        width_folded_m=vm.overall_width_m(params, f.fold_max_rad), model=model_table(params))


_NAN3 = (math.nan, math.nan, math.nan)


def telemetry_message(vehicle_id: str, t) -> zc.Telemetry:
    """The contract's telemetry from the core's (companion.flight.Telemetry). Positional, in the
    contract's field order (keywords cost a third more: 7.4 against 10.7 µs on the development
    machine); tests/test_zenoh_contract.py checks every field against the core's."""
    est, c = t.estimate, t.control
    return zc.Telemetry(
        vehicle_id, t.time_s, t.mode, t.armed, t.landed,
        est.position_w_m, est.velocity_w_m_s, est.attitude_wxyz, est.rate_b_rad_s, est.converged,
        t.setpoint_w_m, t.setpoint_velocity_w_m_s, t.fold_rad, t.fold_command_rad,
        t.failsafe, tuple(t.failsafe_reasons), t.battery_v, t.battery_remaining,
        t.mocap_age_s, t.imu_age_s, t.serial_age_s, t.ground_link_age_s,
        c.mass_estimate_kg if c else math.nan, c.force_disturbance_w_n if c else _NAN3,
        c.torque_disturbance_b_nm if c else _NAN3, bool(c.saturated) if c else False, t.rotor_speed_rad_s,
        t.mission_id, t.mission_name, t.step_index, t.step_count, t.step_kind, t.phase, t.mission_finished)


FAILSAFE_CHECK = "no failsafe active"


def arming_message(vehicle_id: str, core, now: float) -> zc.ArmingStatus:
    """Every arming check of the core's table at ``now`` (FlightCore.health), pass ("") or reason,
    and the failsafes ``FlightCore.arming_report`` adds; ``ready`` is that report being empty."""
    health, config = core.health(now), core.config.safety
    names, reasons = [], []
    for name, check in safety.ARMING_CHECKS:
        names.append(name)
        reasons.append(check(health, config) or "")
    report = core.arming_report(now)
    extra = [r for r in report if r not in reasons]
    names.append(FAILSAFE_CHECK)
    reasons.append("; ".join(extra))
    return zc.ArmingStatus(vehicle_id, now if math.isfinite(now) else 0.0, not report, tuple(names), tuple(reasons))



class ZenohShell:
    """One vehicle on Zenoh. ``service(now, outputs)`` once per loop tick; ``close()`` at the end."""

    def __init__(self, core, vehicle_id: str, params: vm.VehicleParams, config, base_dir: Path | str = ".",
                 log=lambda text: None) -> None:
        import zenoh

        self.core, self.vehicle_id, self.params, self.config, self.log = core, vehicle_id, params, config, log
        self.keys = zc.VehicleKeys(config.prefix, vehicle_id)
        self.stats = ZenohStats()
        self.last_ground_s = -math.inf
        self._period = 1.0 / config.telemetry_hz
        self._next_telemetry = -math.inf
        self._next_arming = -math.inf
        self._queries: queue.SimpleQueue = queue.SimpleQueue()
        self._ground_count = 0  # heartbeats and queries heard (Zenoh threads); the loop compares
        self._ground_seen = 0
        self._lock = threading.Lock()
        self._event_seq = 0
        self._missions: OrderedDict[str, object] = OrderedDict()
        self._mission_count = 0
        self._run_token = os.urandom(2).hex()
        self._flying_mission = ""  # the mission id the telemetry showed last tick
        self._flying_name = ""
        self._info_bytes = zc.encode_info(vehicle_info(vehicle_id, params, core.config, config.telemetry_hz))
        try:
            self.session = zenoh.open(session_config(config, base_dir))
        except Exception as exc:  # zenoh.ZError: a taken port, a bad config file or certificate
            raise OSError(f"zenoh: cannot open the session ({config.config_file or ', '.join(config.listen)}): {exc}") from None
        try:
            s = self.session
            self.token = s.liveliness().declare_token(self.keys.alive)
            drop = zenoh.CongestionControl.DROP
            self.telemetry_pub = s.declare_publisher(self.keys.telemetry, encoding=zc.ENCODING, congestion_control=drop,
                                                     priority=zenoh.Priority.DATA_HIGH)
            self.events_pub = s.declare_publisher(self.keys.events, encoding=zc.ENCODING, congestion_control=drop,
                                                  priority=zenoh.Priority.INTERACTIVE_HIGH,
                                                  reliability=zenoh.Reliability.RELIABLE)
            self.queryables = [
                s.declare_queryable(self.keys.mission, lambda q: self._enqueue("mission", q)),
                s.declare_queryable(self.keys.command, lambda q: self._enqueue("command", q)),
                s.declare_queryable(self.keys.info, self._answer_info),
            ]
            self.arming_pub = s.declare_publisher(self.keys.arming, encoding=zc.ENCODING, congestion_control=drop,
                                                  priority=zenoh.Priority.DATA)
            self.ground_sub = s.declare_subscriber(self.keys.ground, self._on_ground)
        except Exception as exc:
            self.session.close()
            raise OSError(f"zenoh: cannot declare the vehicle's keys under {self.keys.base}: {exc}") from None

    @classmethod
    def for_daemon(cls, daemon) -> "ZenohShell":
        """The shell of a ``companion.daemon.main.Daemon`` (its core, config and log)."""
        config = daemon.config
        return cls(daemon.shell_core, config.vehicle_id, daemon.params, config.zenoh, config.base_dir, daemon.log)

    # --- Zenoh threads: queue, count, never touch the core --------------------------------------

    def _enqueue(self, kind: str, query) -> None:
        with self._lock:
            self._ground_count += 1
        self._queries.put((kind, query))

    def _answer_info(self, query) -> None:
        # Not counted as the ground link: anyone allowed to watch may ask (deploy/zenoh/router.json5).
        try:
            query.reply(self.keys.info, self._info_bytes, encoding=zc.ENCODING)
        except Exception:
            pass
        finally:
            query.drop()

    def _on_ground(self, sample) -> None:
        try:
            zc.decode_ground(bytes(sample.payload.to_bytes()))
        except zc.PayloadError:
            with self._lock:
                self.stats.malformed += 1
            return
        with self._lock:
            self._ground_count += 1
            self.stats.heartbeats += 1

    # --- the loop thread ------------------------------------------------------------------------

    def service(self, now: float, outputs) -> None:
        with self._lock:
            heard = self._ground_count
        if heard != self._ground_seen:
            self._ground_seen = heard
            self.last_ground_s = now
        queries = self._queries
        for _ in range(MAX_QUERIES_PER_TICK if not queries.empty() else 0):  # raising Empty every tick cost 0.5 µs
            try:
                kind, query = queries.get_nowait()
            except queue.Empty:
                break
            self._answer(now, kind, query)
        for event in outputs.events:
            self._publish_event(event.time_s, event.severity, event.text)
        self._track_mission(outputs)
        if now >= self._next_telemetry:
            late = now - self._next_telemetry
            # On schedule: exactly telemetry_hz; far behind (or the first): start again from now.
            self._next_telemetry = self._next_telemetry + self._period if late < self._period else now + self._period
            try:
                self.telemetry_pub.put(zc.encode_telemetry(telemetry_message(self.vehicle_id, outputs.telemetry)))
                self.stats.telemetry_sent += 1
            except Exception as exc:
                self._send_failed("telemetry", exc)
        if now >= self._next_arming:
            self._next_arming = now + 1.0 / zc.ARMING_HZ
            try:
                self.arming_pub.put(zc.encode_arming(arming_message(self.vehicle_id, self.core, now)))
                self.stats.arming_sent += 1
            except Exception as exc:
                self._send_failed("the arming checks", exc)

    def _send_failed(self, what: str, exc: Exception) -> None:
        self.stats.send_errors += 1
        if self.stats.send_errors in (1, 10, 100, 1000):
            self.log(f"zenoh: cannot send {what}: {exc!r} ({self.stats.send_errors} send errors)")

    def _publish_event(self, time_s: float, severity: str, text: str, mission_id: str = "", result: str = "") -> None:
        if severity not in zc.SEVERITIES:
            severity = "info"
        msg = zc.EventMessage(self.vehicle_id, time_s if math.isfinite(time_s) else 0.0, self._event_seq, severity, text,
                              mission_id, result)
        self._event_seq += 1
        try:
            self.events_pub.put(zc.encode_event(msg))
            self.stats.events_sent += 1
        except Exception as exc:
            self._send_failed("an event", exc)

    def _track_mission(self, outputs) -> None:
        """One result event when the mission the telemetry shows ends (or another replaces it)."""
        t = outputs.telemetry
        current = t.mission_id if t.mission_name else ""
        before = self._flying_mission
        if current == before:
            return
        if before:
            kinds = {e.kind for e in outputs.events}  # what the core says happened, never its wording
            if current:
                result = "interrupted"
            elif EventKind.LANDED in kinds and t.mode == Mode.DISARMED:
                result = "landed"
            elif EventKind.MISSION_COMPLETE in kinds:
                result = "completed"
            else:
                result = "aborted"
            severity = "info" if result in ("completed", "landed") else "warning"
            self._publish_event(t.time_s, severity, f"mission '{self._flying_name}' ({before}) {result}", before, result)
        if current:
            self._publish_event(t.time_s, "info", f"mission '{t.mission_name}' ({current}) started", current, "started")
        self._flying_mission, self._flying_name = current, t.mission_name

    def _answer(self, now: float, kind: str, query) -> None:
        self.stats.queries += 1
        key = self.keys.mission if kind == "mission" else self.keys.command
        try:
            payload = query.payload
            data = bytes(payload.to_bytes()) if payload is not None else b""
            if kind == "mission":
                reply = self._mission(now, zc.decode_mission_request(data))
                body = zc.encode_mission_reply(reply)
            else:
                reply = self._command(now, zc.decode_command_request(data))
                body = zc.encode_command_reply(reply)
            if not reply.accepted:
                self.stats.rejected += 1
            query.reply(key, body, encoding=zc.ENCODING)
        except zc.PayloadError as exc:
            self.stats.malformed += 1
            self._reply_error(query, str(exc))
        except Exception as exc:  # a bug here must not take the loop down; the ground station hears it
            self.stats.malformed += 1
            self._reply_error(query, f"internal error: {exc!r}")
        finally:
            try:
                query.drop()
            except Exception:
                pass

    def _reply_error(self, query, text: str) -> None:
        try:
            query.reply_err(zc.encode_error(zc.ErrorReply(text)), encoding=zc.ENCODING)
        except Exception:
            pass

    # --- missions and commands ------------------------------------------------------------------

    def _mission(self, now: float, req: zc.MissionRequest) -> zc.MissionReply:
        name = req.file_name or "mission.yaml"
        try:
            envelope = self.core.envelope  # the check runs here, off the loop thread; the core trusts it
            mission = load_and_validate(req.text, name, envelope)
        except MissionRejected as exc:
            return zc.MissionReply(False, "", "", 0, False, tuple(str(e) for e in exc.errors) or ("rejected",))
        if req.mission_id and not all(c.isalnum() or c in "-_." for c in req.mission_id):
            return zc.MissionReply(False, "", mission.name, len(mission.steps), False,
                                   (f"mission_id {req.mission_id[:40]!r}: letters, digits, '-', '_' and '.' only",))
        if req.check_only:
            return zc.MissionReply(True, "", mission.name, len(mission.steps), False, ())
        self._mission_count += 1
        mission_id = req.mission_id or f"{self.vehicle_id}-{self._run_token}-{self._mission_count}"
        if req.start:
            result = self._start(now, mission, mission_id, req.arm, envelope)
            if not result.accepted:
                return zc.MissionReply(False, mission_id, mission.name, len(mission.steps), False, tuple(result.reasons) or ("refused",))
        self._missions[mission_id] = mission
        self._missions.move_to_end(mission_id)
        while len(self._missions) > KEPT_MISSIONS:
            self._missions.popitem(last=False)
        return zc.MissionReply(True, mission_id, mission.name, len(mission.steps), req.start, ())

    def _start(self, now: float, mission, mission_id: str, arm: bool, checked_against=None) -> cmds.CommandResult:
        """Start a mission, arming first when asked and disarmed; a refusal leaves the vehicle as it was."""
        armed_here = False
        if arm and self.core.mode == Mode.DISARMED:
            result = self.core.command(now, cmds.Arm())
            if not result.accepted:
                return result
            armed_here = True
        result = self.core.command(now, cmds.StartMission(mission, mission_id, checked_against))
        if not result.accepted and armed_here:
            self.core.command(now, cmds.Disarm())
        return result

    def _command(self, now: float, req: zc.CommandRequest) -> zc.CommandReply:
        name = req.command
        if name == "start":
            if not self._missions:
                return zc.CommandReply(name, False, ("no mission uploaded: send one on the mission key first",))
            mission_id = req.mission_id or next(reversed(self._missions))
            mission = self._missions.get(mission_id)
            if mission is None:
                return zc.CommandReply(name, False, (f"no uploaded mission {mission_id[:40]!r}",))
            result = self._start(now, mission, mission_id, arm=True)
        else:
            rate = req.rate_rad_s if math.isfinite(req.rate_rad_s) else None
            command = {
                "arm": cmds.Arm, "disarm": cmds.Disarm, "land": cmds.Land, "hold": cmds.Hold, "pause": cmds.Hold,
                "resume": cmds.Resume, "abort": cmds.Abort, "kill": cmds.Kill,
                "takeoff": lambda: cmds.Takeoff(req.altitude_m),
                "fold": lambda: cmds.SetFold(req.fold_rad, rate),
                "grasp": lambda: cmds.Gripper(True), "release": lambda: cmds.Gripper(False),
            }[name]()
            result = self.core.command(now, command)
        return zc.CommandReply(name, result.accepted, () if result.accepted else (tuple(result.reasons) or ("refused",)))

    # --- the end --------------------------------------------------------------------------------

    def close(self) -> None:
        # Queries still queued get an answer rather than a timeout.
        while True:
            try:
                _, query = self._queries.get_nowait()
            except queue.Empty:
                break
            self._reply_error(query, "vehicle shutting down")
            query.drop()
        try:
            self.token.undeclare()
        except Exception:
            pass
        self.session.close()
        self.log(f"zenoh: {self.stats.queries} queries ({self.stats.rejected} refused, {self.stats.malformed} malformed), "
                 f"{self.stats.telemetry_sent} telemetry, {self.stats.events_sent} events, "
                 f"{self.stats.heartbeats} ground heartbeats, {self.stats.send_errors} send errors")
