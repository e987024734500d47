"""`mq-gcs panel`: the browser panel (Viser) for every vehicle the fleet sees.

    mq-gcs panel [--host 127.0.0.1] [--port 8080] [--missions deploy/missions] [--connect tcp/HOST:PORT]

Open http://127.0.0.1:8080. The 3D view (world ENU, z up, 1 grid cell = 0.5 m) shows each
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

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import companion.links.zenoh_contract as zc
from groundstation.figures import FlightRecord
from groundstation.fleet import Fleet
from groundstation.operator_view import OperatorView
from groundstation.scene_geometry import arm_pose, quat_z

TRAIL_S = 15.0
COLOURS = ((40, 110, 220), (220, 120, 30), (40, 160, 80), (170, 60, 170), (200, 50, 50), (30, 160, 170),
           (120, 120, 30), (90, 90, 90), (230, 90, 150), (60, 60, 160))
PROBLEMS = ("emergency", "alert", "critical", "error", "warning")


def fold_label(vehicle_id: str, fold_rad: float) -> str:
    """The vehicle's label in the view: its id and fold angle α in whole degrees."""
    return f"{vehicle_id}  α {math.degrees(fold_rad):.0f}°"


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


class Panel:
    """The Viser server and its update loop. ``start()``, then ``stop()``."""

    def __init__(self, fleet: Fleet, missions_dir: str | Path, host: str = "127.0.0.1", port: int = 8080,
                 frame_hz: float = 30.0, takeoff_altitude_m: float = 1.0) -> None:
        self.fleet = fleet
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

        self.server = viser.ViserServer(host=self.host, port=self.port, label="morphquad ground station")
        self.port = self.server.get_port()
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
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}"

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
        if self.server is not None:
            self.server.stop()

    def _on_connect(self, client) -> None:
        view = OperatorView(self, client)
        with self._lock:
            self.views[client.client_id] = view

    def _on_disconnect(self, client) -> None:
        with self._lock:
            self.views.pop(client.client_id, None)

    def view_list(self) -> list["OperatorView"]:
        with self._lock:
            return list(self.views.values())

    def mission_files(self) -> list[str]:
        if not self.missions_dir.is_dir():
            return []
        return sorted(p.name for p in self.missions_dir.glob("*.yaml"))

    # --- notifications ---------------------------------------------------------------------------

    def notify(self, client, title: str, body: str, colour: str = "red") -> None:
        clients = [client] if client is not None else list(self.server.get_clients().values())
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
        for handle in [model.frame, model.setpoint, model.trail, model.label]:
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
            with self.server.atomic():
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
        history = self.fleet.history(model.vehicle_id, t.time_s - TRAIL_S)
        if len(history) < 3:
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


def serve(fleet: Fleet, missions_dir: str, host: str, port: int, stop: threading.Event) -> int:
    """`mq-gcs panel`: run until ``stop`` is set (SIGINT/SIGTERM)."""
    panel = Panel(fleet, missions_dir, host, port).start()
    print(f"mq-gcs: panel at {panel.url} (missions from {missions_dir})", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        panel.stop()
    return 0
