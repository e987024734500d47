"""The ground station's Zenoh client: which vehicles are alive, what they say, and asking them things.

    with Fleet(FleetConfig(connect=("tcp/127.0.0.1:7447",))) as fleet:
        fleet.wait_for_vehicle("sim1", timeout_s=5)
        reply = fleet.upload("sim1", text, "grasp.yaml")          # MissionReply: accepted + id, or reasons
        fleet.command("sim1", "start", mission_id=reply.mission_id)

Discovery follows the vehicles' liveliness tokens (``<prefix>/*/alive``, with history, so
vehicles already up are seen at once; a killed vehicle's token goes within about 0.1 s, a
frozen one's after the Zenoh lease). Telemetry and events of every vehicle land in a cache
(latest sample, a history for plots, recent events), filled on Zenoh's threads behind a lock.
Missions and commands are Zenoh queries answered by the vehicle (companion/links/zenoh_contract.py);
no answer in time is a refusal with that reason. With ``heartbeat_hz`` the fleet tells every
live vehicle that a ground station is there (the vehicle's ground-link failsafe counts it).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import companion.links.zenoh_contract as zc

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclass(frozen=True, slots=True)
class FleetConfig:
    """How the ground station joins Zenoh. ``config_file`` (deploy/zenoh/*.json5) wins over the rest."""

    prefix: str = zc.DEFAULT_PREFIX
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ()
    # "peer" (default) keeps retrying its endpoints, so the panel may start before the vehicle; it
    # reaches a vehicle's peer session directly, and vehicles that are clients of a router. A
    # "client" needs its router up when it opens.
    mode: str = "peer"
    config_file: str = ""
    station: str = "gcs"
    heartbeat_hz: float = 0.0  # 0: never speak unasked (e.g. `mq-gcs vehicles`)
    history_s: float = 30.0  # telemetry kept per vehicle for plots
    reply_timeout_s: float = 5.0


def zenoh_config(config: FleetConfig):
    """The ``zenoh.Config``: the file, or the embedded default (no scouting, 2 s lease)."""
    import zenoh

    if config.config_file:
        return zenoh.Config.from_file(config.config_file)
    return zc.embedded_config(config.mode, config.listen, config.connect)


@dataclass(frozen=True, slots=True)
class VehicleView:
    """What the ground station knows of one vehicle (a snapshot: `Fleet.view` copies it)."""

    vehicle_id: str
    alive: bool
    seen_s: float  # monotonic time of the newest liveliness change or sample
    telemetry: zc.Telemetry | None = None
    telemetry_count: int = 0
    info: zc.VehicleInfo | None = None
    events: tuple[zc.EventMessage, ...] = ()
    arming: zc.ArmingStatus | None = None  # the vehicle's newest arming checks (None: none heard)
    arming_seen_s: float = -math.inf  # monotonic time it arrived


@dataclass(slots=True)
class _Vehicle:
    vehicle_id: str
    alive: bool = False
    seen_s: float = 0.0
    telemetry: zc.Telemetry | None = None
    telemetry_count: int = 0
    history: deque = field(default_factory=lambda: deque(maxlen=1500))
    events: deque = field(default_factory=lambda: deque(maxlen=200))
    info: zc.VehicleInfo | None = None
    info_pending: bool = False
    arming: zc.ArmingStatus | None = None
    arming_seen_s: float = -math.inf


@dataclass(slots=True)
class FleetStats:
    telemetry: int = 0
    events: int = 0
    malformed: int = 0


class Fleet:
    """A Zenoh session that follows every vehicle under ``prefix``. Use as a context manager."""

    def __init__(self, config: FleetConfig = FleetConfig()) -> None:
        self.config = config
        self.stats = FleetStats()
        self._lock = threading.Lock()
        self._vehicles: dict[str, _Vehicle] = {}
        self._event_listeners: list[Callable[[zc.EventMessage], None]] = []
        self._presence_listeners: list[Callable[[str, bool], None]] = []
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.session = None

    # --- life ----------------------------------------------------------------------------------

    def open(self) -> "Fleet":
        import zenoh

        self.session = zenoh.open(zenoh_config(self.config))
        keys = zc.fleet_keys(self.config.prefix)
        s = self.session
        self._subs = [
            s.liveliness().declare_subscriber(keys["alive"], self._on_alive, history=True),
            s.declare_subscriber(keys["telemetry"], self._on_telemetry),
            s.declare_subscriber(keys["events"], self._on_event),
            s.declare_subscriber(keys["arming"], self._on_arming),
        ]
        if self.config.heartbeat_hz > 0.0:
            t = threading.Thread(target=self._heartbeat_loop, name="gcs-heartbeat", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> "Fleet":
        return self.open()

    def __exit__(self, *_exc) -> None:
        self.close()

    # --- Zenoh threads ---------------------------------------------------------------------------

    def _vehicle(self, vehicle_id: str) -> _Vehicle:
        v = self._vehicles.get(vehicle_id)
        if v is None:
            v = self._vehicles[vehicle_id] = _Vehicle(vehicle_id, history=deque(maxlen=max(10, int(self.config.history_s * 60))))
        return v

    def _on_alive(self, sample) -> None:
        import zenoh

        vid = zc.vehicle_of_key(str(sample.key_expr), self.config.prefix)
        if vid is None:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            v = self._vehicle(vid)
            changed = v.alive != alive
            v.alive, v.seen_s = alive, time.monotonic()
            if not alive:
                v.info = None  # a vehicle that comes back may have another model or geofence
                v.arming = None
            listeners = list(self._presence_listeners)
        if changed:
            for f in listeners:
                _call(f, vid, alive)

    def _decode(self, sample, decode):
        """(vehicle id, message) of a sample, or None for a malformed payload (counted)."""
        try:
            msg = decode(bytes(sample.payload.to_bytes()))
        except zc.PayloadError:
            with self._lock:
                self.stats.malformed += 1
            return None
        return zc.vehicle_of_key(str(sample.key_expr), self.config.prefix) or msg.vehicle_id, msg

    def _on_telemetry(self, sample) -> None:
        decoded = self._decode(sample, zc.decode_telemetry)
        if decoded is None:
            return
        vid, msg = decoded
        with self._lock:
            v = self._vehicle(vid)
            v.telemetry, v.seen_s = msg, time.monotonic()
            v.telemetry_count += 1
            v.history.append(msg)
            self.stats.telemetry += 1

    def _on_arming(self, sample) -> None:
        decoded = self._decode(sample, zc.decode_arming)
        if decoded is None:
            return
        vid, msg = decoded
        with self._lock:
            v = self._vehicle(vid)
            v.arming, v.arming_seen_s = msg, time.monotonic()

    def _on_event(self, sample) -> None:
        decoded = self._decode(sample, zc.decode_event)
        if decoded is None:
            return
        vid, msg = decoded
        with self._lock:
            self._vehicle(vid).events.append(msg)
            self.stats.events += 1
            listeners = list(self._event_listeners)
        for f in listeners:
            _call(f, msg)

    def _heartbeat_loop(self) -> None:
        period = 1.0 / self.config.heartbeat_hz
        while not self._stop.wait(period):
            for vid in self.vehicles():
                try:
                    self.session.put(zc.VehicleKeys(self.config.prefix, vid).ground,
                                     zc.encode_ground(zc.GroundHeartbeat(self.config.station, time.time())),
                                     encoding=zc.ENCODING)
                except Exception:
                    pass

    # --- what is known -------------------------------------------------------------------------

    def on_event(self, listener: Callable[[zc.EventMessage], None]) -> None:
        with self._lock:
            self._event_listeners.append(listener)

    def on_presence(self, listener: Callable[[str, bool], None]) -> None:
        with self._lock:
            self._presence_listeners.append(listener)

    def vehicles(self) -> list[str]:
        """Ids of the vehicles alive now, sorted."""
        with self._lock:
            return sorted(v.vehicle_id for v in self._vehicles.values() if v.alive)

    def view(self, vehicle_id: str) -> VehicleView | None:
        with self._lock:
            v = self._vehicles.get(vehicle_id)
            if v is None:
                return None
            return VehicleView(v.vehicle_id, v.alive, v.seen_s, v.telemetry, v.telemetry_count, v.info, tuple(v.events),
                               v.arming, v.arming_seen_s)

    def latest(self, vehicle_id: str) -> zc.Telemetry | None:
        with self._lock:
            v = self._vehicles.get(vehicle_id)
            return v.telemetry if v else None

    def history(self, vehicle_id: str, since_s: float = -math.inf) -> list[zc.Telemetry]:
        """Telemetry kept for ``vehicle_id`` with ``time_s`` after ``since_s`` (vehicle clock)."""
        with self._lock:
            v = self._vehicles.get(vehicle_id)
            if v is None:
                return []
            return [t for t in v.history if t.time_s > since_s]

    def events(self, vehicle_id: str) -> list[zc.EventMessage]:
        with self._lock:
            v = self._vehicles.get(vehicle_id)
            return list(v.events) if v else []

    def info(self, vehicle_id: str, timeout_s: float = 2.0) -> zc.VehicleInfo | None:
        """The vehicle's static info (asked once, then cached while it stays alive)."""
        with self._lock:
            v = self._vehicles.get(vehicle_id)
            if v is not None and v.info is not None:
                return v.info
        for reply in self.session.get(zc.VehicleKeys(self.config.prefix, vehicle_id).info, timeout=timeout_s):
            if reply.ok is None:
                continue
            try:
                info = zc.decode_info(bytes(reply.ok.payload.to_bytes()))
            except zc.PayloadError:
                with self._lock:
                    self.stats.malformed += 1
                continue
            with self._lock:
                self._vehicle(vehicle_id).info = info
            return info
        return None

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
        """Poll ``predicate`` until it holds (True) or ``timeout_s`` passes (False)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)

    def wait_for_vehicle(self, vehicle_id: str, timeout_s: float = 10.0, telemetry: bool = True) -> bool:
        return self.wait_for(lambda: vehicle_id in self.vehicles() and (not telemetry or self.latest(vehicle_id) is not None),
                             timeout_s)

    # --- asking --------------------------------------------------------------------------------

    def _query(self, key: str, payload: bytes, timeout_s: float | None) -> tuple[bytes | None, str]:
        """(reply payload, "") or (None, why there is none)."""
        timeout = self.config.reply_timeout_s if timeout_s is None else timeout_s
        for reply in self.session.get(key, payload=payload, encoding=zc.ENCODING, timeout=timeout):
            if reply.ok is not None:
                return bytes(reply.ok.payload.to_bytes()), ""
            try:
                return None, zc.decode_error(bytes(reply.err.payload.to_bytes())).error
            except zc.PayloadError as exc:
                return None, f"error reply that does not decode ({exc})"
        return None, (f"no reply on {key} within {timeout:g} s: the vehicle is not alive, or this ground station "
                      "may not send it missions and commands (access control)")

    def upload(self, vehicle_id: str, text: str, file_name: str, *, start: bool = False, arm: bool = False,
               check_only: bool = False, mission_id: str = "", timeout_s: float | None = None) -> zc.MissionReply:
        """Send a mission file's text; the vehicle checks it whole and answers before anything moves."""
        request = zc.MissionRequest(file_name, text, start, arm, check_only, mission_id)
        data, why = self._query(zc.VehicleKeys(self.config.prefix, vehicle_id).mission,
                                zc.encode_mission_request(request), timeout_s)
        if data is None:
            return zc.MissionReply(False, "", "", 0, False, (why,))
        try:
            return zc.decode_mission_reply(data)
        except zc.PayloadError as exc:
            return zc.MissionReply(False, "", "", 0, False, (f"the vehicle's reply does not decode: {exc}",))

    def command(self, vehicle_id: str, name: str, *, altitude_m: float = 1.0, fold_rad: float = math.nan,
                rate_rad_s: float = math.nan, mission_id: str = "", timeout_s: float | None = None) -> zc.CommandReply:
        """One command (``zc.COMMANDS``); refused with reasons, or accepted."""
        try:
            request = zc.CommandRequest(name, altitude_m, fold_rad, rate_rad_s, mission_id)
        except ValueError as exc:
            return zc.CommandReply(name, False, (str(exc),))
        if name not in zc.COMMANDS:
            return zc.CommandReply(name, False, (f"unknown command {name!r}; one of {', '.join(zc.COMMANDS)}",))
        data, why = self._query(zc.VehicleKeys(self.config.prefix, vehicle_id).command,
                                zc.encode_command_request(request), timeout_s)
        if data is None:
            return zc.CommandReply(name, False, (why,))
        try:
            return zc.decode_command_reply(data)
        except zc.PayloadError as exc:
            return zc.CommandReply(name, False, (f"the vehicle's reply does not decode: {exc}",))


def alive_vehicles(config: FleetConfig, timeout_s: float = 1.0) -> list[str]:
    """The vehicles alive now, by a liveliness query (`mq-gcs vehicles`): no subscription kept."""
    import zenoh

    with zenoh.open(zenoh_config(config)) as session:
        found = set()
        for reply in session.liveliness().get(zc.fleet_keys(config.prefix)["alive"], timeout=timeout_s):
            if reply.ok is not None:
                vid = zc.vehicle_of_key(str(reply.ok.key_expr), config.prefix)
                if vid:
                    found.add(vid)
        return sorted(found)


def _call(f: Callable, *args) -> None:
    try:
        f(*args)
    except Exception as exc:  # a listener's bug must not kill Zenoh's thread
        print(f"mq-gcs: listener {getattr(f, '__name__', f)} failed: {exc!r}", flush=True)
