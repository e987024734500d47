"""`mq-gcs panel`: the browser panel (Viser) for every vehicle the fleet sees.

    mq-gcs panel [--host 127.0.0.1] [--port 8080] [--missions deploy/missions] [--connect tcp/HOST:PORT]
                 [--token T] [--observer-token T] [--observer] [--allow-origin URL]

Open http://127.0.0.1:8080. Who may use it (panel_access.py): on loopback anyone on this machine,
off loopback only a browser holding the operator's or the observer's token (printed at start when
not given); every websocket's Origin is checked; an observer (``--observer``, or the observer
token) sees everything and commands nothing. Viser listens on a free loopback port behind the
panel's front (panel_front.py), which is the only socket a browser reaches. The 3D view (world ENU, z up, 1 grid cell = 0.5 m) shows each
vehicle's model, with arms, motor bases and propellers folding at the live fold angle (the
vehicle's own model table from its ``info``) and the angle in its label, its trail and setpoint.
That part of the scene is shared by every browser. Everything an operator chooses is per browser
(operator_view.py): the selected vehicle, the camera mode (follow it, frame the mission, free), the
mission chooser with its world and planned path, the geofence, the preflight checklist, and the
outcome of the last command shown next to its control.

This module is the shared half: the Viser server, the vehicles in the scene, the per-vehicle flight
records the plots draw (figures.py), and the frame loop that updates every browser.
"""


from __future__ import annotations

import asyncio
import collections
import contextlib
import io
import math
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import companion.links.zenoh_contract as zc
from groundstation.figures import FlightRecord
from groundstation.fleet import Fleet
from groundstation.operator_view import OperatorView
from groundstation.panel_access import OBSERVER, OPERATOR, AccessPolicy, is_loopback, make_policy
from groundstation.panel_front import FrontClient, PanelFront
from groundstation.scene_geometry import arm_pose, quat_z

TRAIL_S = 15.0
COLOURS = ((40, 110, 220), (220, 120, 30), (40, 160, 80), (170, 60, 170), (200, 50, 50), (30, 160, 170),
           (120, 120, 30), (90, 90, 90), (230, 90, 150), (60, 60, 160))
PROBLEMS = ("emergency", "alert", "critical", "error", "warning")


def fold_label(vehicle_id: str, fold_rad: float) -> str:
    """The vehicle's label in the view: its id and fold angle α in whole degrees."""
    return f"{vehicle_id}  α {math.degrees(fold_rad):.0f}°"


def _posed(t: zc.Telemetry) -> bool:
    """The vehicle has had a motion-capture pose (its newest one's age is inf before the first)."""
    return math.isfinite(t.mocap_age_s)


@dataclass(frozen=True, slots=True)
class PanelClient:
    """Who a browser is: Viser's client id, the front's admission (address, role)."""

    client_id: int
    address: str
    role: str

    def describe(self) -> str:
        return f"client {self.client_id} ({self.address}, {self.role})"


@dataclass(frozen=True, slots=True)
class CommandRecord:
    """One command sent from the panel, as logged: who, to which vehicle, what, and the answer."""

    wall_time_s: float
    client: PanelClient
    vehicle_id: str
    command: str
    arguments: str
    accepted: bool
    reasons: tuple[str, ...]

    def line(self) -> str:
        answer = "accepted" if self.accepted else "refused: " + "; ".join(self.reasons)
        args = f" ({self.arguments})" if self.arguments else ""
        return f"mq-gcs panel: command {self.command}{args} to {self.vehicle_id} from {self.client.describe()}: {answer}"


def _viser_peer_port(server, client) -> int | None:
    """The local port of the connection Viser holds for ``client`` (the front's, when it came through it).

    Viser 1.1 exposes no peer address; its websocket server keeps each client's connection in
    ``_live_connections`` (its own ``disconnect_all_clients`` reads it). Checked at start()."""
    conn = server._websock_server._live_connections.get(client.client_id)
    if conn is None or not conn.remote_address:
        return None
    return int(conn.remote_address[1])


def _drop_viser_client(server, client) -> None:
    ws = server._websock_server
    conn, loop = ws._live_connections.get(client.client_id), ws._background_event_loop
    if conn is not None and loop is not None:
        asyncio.run_coroutine_threadsafe(conn.close(1008, "connect through the panel's front"), loop)


# --- one vehicle in the scene ------------------------------------------------------------------------


@dataclass(slots=True)
class _Model:
    vehicle_id: str
    colour: tuple
    frame: object = None
    arms: list = field(default_factory=list)
    bases: list = field(default_factory=list)
    motors: list = field(default_factory=list)
    props: list = field(default_factory=list)
    setpoint: object = None
    trail: object = None
    label: object = None
    info: zc.VehicleInfo | None = None
    shown_fold: float = math.nan
    info_asked_s: float = -math.inf
    trail_n: int = -1
    shown_label: str = ""
    shown_posed: bool = True  # a new scene node is visible


class Panel:
    """The Viser server and its update loop. ``start()``, then ``stop()``."""

    def __init__(self, fleet: Fleet, missions_dir: str | Path, host: str = "127.0.0.1", port: int = 8080,
                 frame_hz: float = 30.0, takeoff_altitude_m: float = 1.0, access: AccessPolicy | None = None,
                 log=print) -> None:
        self.fleet = fleet
        self.access = access if access is not None else make_policy(host)
        if not is_loopback(host) and not self.access.require_credential:
            raise ValueError(f"the panel on {host!r} (not loopback) must require a credential")
        self.log = log
        self.front: PanelFront | None = None
        self.clients: dict[int, PanelClient] = {}  # Viser client id → who it is
        self.command_log: collections.deque[CommandRecord] = collections.deque(maxlen=2000)
        self.missions_dir = Path(missions_dir)
        self.host, self.port, self.frame_hz = host, port, frame_hz
        self.takeoff_altitude_m = takeoff_altitude_m
        self.frames = 0  # scene updates done (the benchmark reads it)
        self.frame_busy_s = 0.0  # time spent in them
        self.server = None
        self._models: dict[str, _Model] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.RLock()
        self.mission_started: dict[str, tuple[str, float, list[float]]] = {}  # vid → (mission id, start, durations)
        self.results: dict[str, zc.EventMessage] = {}  # vid → the last mission result event
        self.records: dict[str, FlightRecord] = {}  # vid → its current or last flight (plots)
        self.views: dict[int, OperatorView] = {}  # client id → that browser's view
        self._last_slow = 0.0

    # --- life --------------------------------------------------------------------------------------

    def start(self) -> "Panel":
        import viser

        # Viser on a free loopback port; the front (credential, Origin, roles) on the asked address.
        # Viser prints a banner with its own (internal) address whatever ``verbose`` says; a browser must
        # not be sent there, so it is held back and the backend is named for what it is.
        with contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host="127.0.0.1", port=0, label="morphquad ground station", verbose=False)
        self.log(f"mq-gcs panel: viewer backend on 127.0.0.1:{self.server.get_port()} (reached only through the panel's front)")
        if not hasattr(self.server._websock_server, "_live_connections"):
            self.server.stop()
            raise RuntimeError(f"viser {viser.__version__}: its websocket server keeps no _live_connections; the panel "
                               "cannot tell who a browser is (groundstation/panel.py, _viser_peer_port)")
        self.front = PanelFront(self.access, self.host, self.port, self.server.get_port(), log=self.log)
        try:
            self.front.start()
        except Exception:
            self.server.stop()
            raise
        self.port = self.front.port
        s = self.server
        s.scene.set_up_direction("+z")
        s.initial_camera.position = (-2.6, -3.2, 2.4)  # behind and left of the origin, looking along +x
        s.initial_camera.look_at = (0.6, 0.0, 0.7)
        s.scene.add_grid("/grid", width=8.0, height=8.0, cell_size=0.5, section_size=1.0, plane="xy")
        s.scene.add_frame("/origin", axes_length=0.3, axes_radius=0.008)
        s.gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        self.fleet.on_presence(self._on_presence)
        self.fleet.on_event(self._on_event)
        for vid in self.fleet.vehicles():
            self._on_presence(vid, True)
        s.on_client_connect(self._on_connect)
        s.on_client_disconnect(self._on_disconnect)
        self._thread = threading.Thread(target=self._loop, name="panel-frames", daemon=True)
        self._thread.start()
        return self

    @property
    def url(self) -> str:
        """A URL a browser on this machine can open (the addresses really listened on: ``listening``)."""
        host = self.host
        if host in ("0.0.0.0", "", "::"):
            host = socket.gethostname()
        elif ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}"

    @property
    def listening(self) -> list[str]:
        """Every address:port the front listens on (0.0.0.0 is every IPv4 interface)."""
        bound = self.front.bound if self.front is not None else []
        return [f"[{h}]:{p}" if ":" in h else f"{h}:{p}" for h, p in bound]

    def login_urls(self) -> list[tuple[str, str]]:
        """(role, URL) for each credential: the URL logs a browser in (``?token=``)."""
        a = self.access
        if not a.require_credential:
            return [(a.default_role, self.url)]
        out = []
        if a.operator_token:
            out.append((OPERATOR, f"{self.url}/?token={a.operator_token}"))
        if a.observer_token:
            out.append((OBSERVER, f"{self.url}/?token={a.observer_token}"))
        return out

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
        if self.front is not None:
            self.front.stop()
        if self.server is not None:
            self.server.stop()

    def _on_connect(self, client) -> None:
        port = _viser_peer_port(self.server, client)
        admitted: FrontClient | None = self.front.client_for(port) if port is not None else None
        if admitted is None:  # straight to Viser's loopback port, past the front: no panel for it
            self.log(f"mq-gcs panel: dropped viewer client {client.client_id}: it did not come through the panel's front")
            _drop_viser_client(self.server, client)
            return
        who = PanelClient(client.client_id, admitted.address, admitted.role)
        self.log(f"mq-gcs panel: {who.describe()} connected")
        view = OperatorView(self, client, who)
        with self._lock:
            self.clients[client.client_id] = who
            self.views[client.client_id] = view

    def _on_disconnect(self, client) -> None:
        with self._lock:
            self.views.pop(client.client_id, None)
            who = self.clients.pop(client.client_id, None)
        if who is not None:
            self.log(f"mq-gcs panel: {who.describe()} left")

    def record_command(self, record: CommandRecord) -> None:
        """Every command sent from the panel: kept (``command_log``) and printed with its client."""
        with self._lock:
            self.command_log.append(record)
        self.log(record.line())

    def view_list(self) -> list["OperatorView"]:
        with self._lock:
            return list(self.views.values())

    def mission_files(self) -> list[str]:
        if not self.missions_dir.is_dir():
            return []
        return sorted(p.name for p in self.missions_dir.glob("*.yaml"))

    # --- notifications ---------------------------------------------------------------------------

    def notify(self, client, title: str, body: str, colour: str = "red") -> None:
        clients = [client] if client is not None else [v.client for v in self.view_list()]
        for c in clients:
            try:
                c.add_notification(title, body, auto_close_seconds=12.0, color=colour)
            except Exception:
                pass

    def _on_event(self, e: zc.EventMessage) -> None:
        if e.result in ("completed", "landed", "aborted", "interrupted"):
            with self._lock:
                self.results[e.vehicle_id] = e
        if e.severity in PROBLEMS:
            self.notify(None, f"{e.vehicle_id}: {e.severity}", e.text, "red" if e.severity != "warning" else "yellow")
        elif e.result in ("completed", "landed"):
            self.notify(None, f"{e.vehicle_id}: mission {e.result}", e.text, "green")

    # --- vehicles ---------------------------------------------------------------------------------

    def _on_presence(self, vid: str, alive: bool) -> None:
        with self._lock:
            if alive and vid not in self._models:
                self._models[vid] = _Model(vid, COLOURS[len(self._models) % len(COLOURS)])
                self.records.setdefault(vid, FlightRecord())
            elif not alive and vid in self._models:
                self._remove_model(self._models.pop(vid))
        for view in self.view_list():
            view.vehicles_changed()

    def _remove_model(self, model: _Model) -> None:
        # The body frame takes its children with it (the boxes, discs and the label under
        # /vehicles/VID); removing the label again made viser warn of a node already removed.
        for handle in [model.frame, model.setpoint, model.trail]:
            if handle is not None:
                try:
                    handle.remove()
                except Exception:
                    pass

    def _build_model(self, model: _Model, info: zc.VehicleInfo) -> None:
        """The vehicle's boxes and discs, children of its body frame (the vehicle's model table)."""
        scene, m, vid = self.server.scene, info.model, model.vehicle_id
        base = f"/vehicles/{vid}"
        model.frame = scene.add_frame(base, show_axes=False)
        body = tuple(m.body_size_m)
        scene.add_box(f"{base}/body", color=model.colour, dimensions=body)
        scene.add_frame(f"{base}/axes", axes_length=0.12, axes_radius=0.004, origin_radius=0.0)
        pose = m.pose_at(0.0)
        grey, dark = (90, 90, 90), (40, 40, 40)
        model.arms, model.bases, model.motors, model.props = [], [], [], []
        for i in range(4):
            centre, q, length = arm_pose(pose.joint_a_c_m[i], pose.joint_b_c_m[i], m.arm_azimuth_rad[i])
            model.arms.append(scene.add_box(f"{base}/arm{i}", color=grey, dimensions=(length, m.arm_width_m, m.arm_height_m),
                                            position=centre, wxyz=q))
            model.bases.append(scene.add_box(f"{base}/base{i}", color=dark, dimensions=tuple(m.motor_base_size_m),
                                             position=pose.motor_base_c_m[i], wxyz=quat_z(m.arm_azimuth_rad[i])))
            rc = pose.rotor_c_m[i]
            model.motors.append(scene.add_cylinder(f"{base}/motor{i}", radius=m.motor_radius_m, height=m.motor_height_m,
                                                   color=dark, position=(rc[0], rc[1], rc[2] - m.motor_height_m / 2.0)))
            prop_colour = (220, 60, 60) if i in (0, 3) else (200, 200, 200)  # front rotors red, as on the airframe
            model.props.append(scene.add_cylinder(f"{base}/prop{i}", radius=m.prop_radius_m, height=0.003, color=prop_colour,
                                                  opacity=0.55, position=(rc[0], rc[1], rc[2] + 0.003)))
        model.label = scene.add_label(f"{base}/label", fold_label(vid, 0.0), position=(0.0, 0.0, 0.12))
        model.setpoint = scene.add_icosphere(f"/setpoints/{vid}", radius=0.025, color=model.colour, opacity=0.6)
        model.trail = None
        model.info = info
        model.shown_fold = 0.0
        model.shown_label = fold_label(vid, 0.0)

    def _fold_model(self, model: _Model, fold_rad: float) -> None:
        m = model.info.model
        pose = m.pose_at(fold_rad)
        for i in range(4):
            centre, q, _ = arm_pose(pose.joint_a_c_m[i], pose.joint_b_c_m[i], m.arm_azimuth_rad[i])
            model.arms[i].position, model.arms[i].wxyz = centre, q
            model.bases[i].position = pose.motor_base_c_m[i]
            rc = pose.rotor_c_m[i]
            model.motors[i].position = (rc[0], rc[1], rc[2] - m.motor_height_m / 2.0)
            model.props[i].position = (rc[0], rc[1], rc[2] + 0.003)
        model.shown_fold = fold_rad

    # --- the update loop ----------------------------------------------------------------------------

    def _loop(self) -> None:
        period = 1.0 / self.frame_hz
        next_at = time.monotonic()
        while not self._stop.is_set():
            try:
                self.update_frame()
            except Exception as exc:  # a bad sample must not stop the panel
                print(f"mq-gcs panel: frame failed: {exc!r}", flush=True)
            next_at += period
            delay = next_at - time.monotonic()
            if delay < -period:
                next_at = time.monotonic()
            elif delay > 0:
                self._stop.wait(delay)

    def update_frame(self) -> None:
        """One scene update: every vehicle's pose and fold, every browser's camera; the widgets 5 times a second."""
        now = time.monotonic()
        try:
            self._update_frame(now)
        finally:
            self.frames += 1
            self.frame_busy_s += time.monotonic() - now

    def _update_frame(self, now: float) -> None:
        slow = now - self._last_slow >= 0.2
        with self._lock:
            models = list(self._models.values())
        for model in models:
            t = self.fleet.latest(model.vehicle_id)
            if model.info is None:
                if t is None or now - model.info_asked_s < 2.0:
                    continue
                model.info_asked_s = now
                info = self.fleet.info(model.vehicle_id, timeout_s=1.0)
                if info is None:
                    continue
                with self.server.atomic():
                    self._build_model(model, info)
            if t is None:
                continue
            # Before the vehicle's first mocap pose its estimate is a placeholder (the origin, level):
            # the model is hidden until then, as the vehicle's MAVLink holds back its position.
            posed = _posed(t)
            with self.server.atomic():
                if posed != model.shown_posed:
                    model.frame.visible = model.setpoint.visible = model.shown_posed = posed
                model.frame.position = t.position_w_m
                model.frame.wxyz = t.attitude_wxyz
                model.setpoint.position = t.setpoint_w_m
                if abs(t.fold_rad - model.shown_fold) > math.radians(0.25):
                    self._fold_model(model, t.fold_rad)
                label = fold_label(model.vehicle_id, t.fold_rad)
                if label != model.shown_label:
                    model.label.text, model.shown_label = label, label
            if slow:
                self._update_trail(model, t)
                self._update_record(model.vehicle_id)
        views = self.view_list()
        for view in views:
            view.update_camera()
        if slow:
            self._last_slow = now
            for view in views:
                view.update_widgets(now)

    def _update_record(self, vid: str) -> None:
        record = self.records.setdefault(vid, FlightRecord())
        for t in self.fleet.history(vid, record.last_fed_s):
            record.feed(t)

    def _update_trail(self, model: _Model, t: zc.Telemetry) -> None:
        history = [h for h in self.fleet.history(model.vehicle_id, t.time_s - TRAIL_S) if _posed(h)]
        if len(history) < 3 or not _posed(t):
            return
        step = max(1, len(history) // 150)
        pts = np.array([h.position_w_m for h in history[::step]] + [t.position_w_m], dtype=np.float32)
        segments = np.stack([pts[:-1], pts[1:]], axis=1)
        if model.trail is None or len(segments) != model.trail_n:  # a new shape: a new node
            if model.trail is not None:
                model.trail.remove()
            model.trail = self.server.scene.add_line_segments(f"/trails/{model.vehicle_id}", segments, colors=model.colour,
                                                              thickness=0.006)
            model.trail_n = len(segments)
        else:
            model.trail.points = segments


def _print(line: str) -> None:
    print(line, flush=True)


def serve(fleet: Fleet, missions_dir: str, host: str, port: int, stop: threading.Event,
          access: AccessPolicy | None = None) -> int:
    """`mq-gcs panel`: run until ``stop`` is set (SIGINT/SIGTERM)."""
    panel = Panel(fleet, missions_dir, host, port, access=access, log=_print).start()
    a = panel.access
    where = ", ".join(panel.listening)
    every = " (every interface)" if host in ("0.0.0.0", "", "::") else ""
    guard = "token required" if a.require_credential else "loopback, no token"
    print(f"mq-gcs: panel at {panel.url} (listening on {where}{every}; {guard}; "
          f"{'observers only' if a.observer_only else 'operator and observers'}; missions from {missions_dir})", flush=True)
    if a.require_credential:
        for role, url in panel.login_urls():
            print(f"mq-gcs: {role} login: {url}", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        panel.stop()
    return 0
