"""`mq-gcs panel`: the browser panel (Viser) for every vehicle the fleet sees.

    mq-gcs panel [--host 127.0.0.1] [--port 8080] [--missions deploy/missions] [--connect tcp/HOST:PORT]

Open http://127.0.0.1:8080. The 3D view (world ENU, z up, 1 grid cell = 0.5 m) shows each
vehicle's model, with arms, motor bases and propellers folding at the live fold angle (the
vehicle's own model table from its ``info``), its trail and setpoint, the world of the chosen
mission (objects to grasp, walls with their gaps) and the geofence. The side panel has:

- **Vehicle**: a list that follows liveliness (vehicles come and go);
- **Fly**: status (mode, armed, failsafe, battery, input ages, link health) and controls (arm,
  disarm, take off, land, hold, resume, kill with a confirmation, fold slider, grasp/release);
- **Mission**: a chooser over the mission files, its description, start/pause/resume/abort and
  the live step progress with an ETA;
- **Plots**: position error, altitude, fold angle, mass estimate m̂, disturbance estimates f̂_d, τ̂_d;
- **Events**: the vehicle's event stream.

A refusal (a rejected mission, a refused arm) shows as a notification with the vehicle's
reasons, to the person who pressed the button; the vehicle's warnings go to everyone.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import companion.links.zenoh_contract as zc
from companion.mission import MissionRejected, load_mission
from companion.mission.schema import Mission
from groundstation.fleet import Fleet
from groundstation.run import EXIT_OK, launch, step_durations

NONE = "(no vehicle)"
PLOT_WINDOW_S = 20.0
PLOT_POINTS = 300
TRAIL_S = 15.0
COLOURS = ((40, 110, 220), (220, 120, 30), (40, 160, 80), (170, 60, 170), (200, 50, 50), (30, 160, 170),
           (120, 120, 30), (90, 90, 90), (230, 90, 150), (60, 60, 160))
PROBLEMS = ("emergency", "alert", "critical", "error", "warning")


# --- geometry helpers (quaternions w, x, y, z) ----------------------------------------------------


def quat_z(angle: float) -> tuple[float, float, float, float]:
    return (math.cos(angle / 2.0), 0.0, 0.0, math.sin(angle / 2.0))


def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def arm_pose(joint_a, joint_b, azimuth: float):
    """Centre and orientation of an arm box from its two hinges: R = R_z(azimuth) R_y(α) (eq. 4)."""
    d = np.subtract(joint_b, joint_a)
    alpha = math.atan2(-d[2], math.hypot(d[0], d[1]))  # R_y(α) turns the arm's x axis down by α
    q = quat_mul(quat_z(azimuth), (math.cos(alpha / 2.0), 0.0, math.sin(alpha / 2.0), 0.0))
    return tuple((np.add(joint_a, joint_b) / 2.0).tolist()), q, float(np.linalg.norm(d))


def wall_panels(gap) -> list[tuple[tuple, tuple, float]]:
    """Boxes (centre, size, yaw) of a wall around a mission's gap: 1 m either side, floor to 2.5 m."""
    cx, cy, cz = gap.centre_w_m
    yaw = gap.normal_rad
    along = (-math.sin(yaw), math.cos(yaw))
    side, height = 1.0, 2.5
    off = gap.width_m / 2.0 + side / 2.0
    panels = [((cx + along[0] * off, cy + along[1] * off, height / 2.0), (gap.wall_thickness_m, side, height), yaw),
              ((cx - along[0] * off, cy - along[1] * off, height / 2.0), (gap.wall_thickness_m, side, height), yaw)]
    bottom, top = cz - gap.height_m / 2.0, cz + gap.height_m / 2.0
    if bottom > 0.01:
        panels.append(((cx, cy, bottom / 2.0), (gap.wall_thickness_m, gap.width_m, bottom), yaw))
    if top < height - 0.01:
        panels.append(((cx, cy, (top + height) / 2.0), (gap.wall_thickness_m, gap.width_m, height - top), yaw))
    return panels


def box_edges(lo, hi) -> np.ndarray:
    """The 12 edges of an axis-aligned box as (12, 2, 3) segments."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    c = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0), (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    pairs = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.array([[c[a], c[b]] for a, b in pairs], dtype=np.float32)


def _fmt_age(age: float) -> str:
    if not math.isfinite(age):
        return "never"
    return f"{age * 1000:.0f} ms" if age < 1.0 else f"{age:.1f} s"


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
        self._selected = NONE
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.RLock()
        self._mission_started_s: dict[str, tuple[str, float, list[float]]] = {}  # vid → (mission id, start, durations)
        self._last_slow = 0.0
        self._world_nodes: list = []
        self._geofence_for = ""
        self._results: dict[str, zc.EventMessage] = {}  # vid → the last mission result event
        self._launching: set[str] = set()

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
        self._build_gui()
        self.fleet.on_presence(self._on_presence)
        self.fleet.on_event(self._on_event)
        for vid in self.fleet.vehicles():
            self._on_presence(vid, True)
        self._show_world()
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

    # --- GUI -------------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        gui.add_markdown("**morphquad** — missions and telemetry over Zenoh")
        self.vehicle_list = gui.add_dropdown("Vehicle", [NONE], initial_value=NONE, hint="vehicles alive on Zenoh")
        self.vehicle_list.on_update(lambda _e: self._select(self.vehicle_list.value))
        self.alive_md = gui.add_markdown("Vehicles alive: none")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Fly"):
            self.status_md = gui.add_markdown("No vehicle selected.")
            with gui.add_folder("Controls"):
                b = gui.add_button_group("Arming", ("Arm", "Disarm"))
                b.on_click(lambda e: self._send(e, e.target.value.lower()))
                self.takeoff_alt = gui.add_number("Take-off altitude (m)", self.takeoff_altitude_m, min=0.2, max=2.5, step=0.1)
                gui.add_button("Take off", icon=None).on_click(
                    lambda e: self._send(e, "takeoff", altitude_m=float(self.takeoff_alt.value)))
                g = gui.add_button_group("Flight", ("Land", "Hold", "Resume"))
                g.on_click(lambda e: self._send(e, e.target.value.lower()))
                self.fold_slider = gui.add_slider("Fold (deg)", 0.0, 70.0, 1.0, 0.0, hint="fold the arms (hold first in flight)")
                gui.add_button("Fold to slider").on_click(
                    lambda e: self._send(e, "fold", fold_rad=math.radians(float(self.fold_slider.value))))
                gr = gui.add_button_group("Gripper", ("Grasp", "Release"))
                gr.on_click(lambda e: self._send(e, e.target.value.lower()))
                gui.add_button("Kill", color="red", hint="stop the motors now (asks first)").on_click(self._confirm_kill)
        with tabs.add_tab("Mission"):
            files = self._mission_files()
            self.mission_list = gui.add_dropdown("Mission file", files or ["(no mission files)"],
                                                 initial_value=files[0] if files else "(no mission files)")
            self.mission_list.on_update(lambda _e: self._show_world())
            gui.add_button("Rescan missions folder").on_click(lambda _e: self._rescan())
            self.mission_md = gui.add_markdown("")
            m = gui.add_button_group("Run", ("Start", "Pause", "Resume", "Abort"))
            m.on_click(self._mission_button)
            self.progress = gui.add_progress_bar(0.0)
            self.progress_md = gui.add_markdown("No mission flying.")
        with tabs.add_tab("Plots"):
            def plot(title, labels, colours):
                series = ({"label": "t (s)"},) + tuple({"label": l, "stroke": c, "width": 1.5} for l, c in zip(labels, colours))
                data = (np.zeros(2),) + tuple(np.zeros(2) for _ in labels)
                # x is seconds before now, not a UNIX time (uPlot's default x scale is temporal)
                return gui.add_uplot(data, series, title=title, aspect=2.0, scales={"x": {"time": False}})

            rgb = ("#d62728", "#2ca02c", "#1f77b4")
            self.plots = {
                "error": plot("position error (m)", ("|p − p_d|",), ("#d62728",)),
                "altitude": plot("altitude (m)", ("z", "z_d"), ("#1f77b4", "#999999")),
                "fold": plot("fold angle (deg)", ("α", "α command"), ("#9467bd", "#999999")),
                "mass": plot("mass estimate m̂ (kg)", ("m̂",), ("#ff7f0e",)),
                "force": plot("force disturbance f̂_d (N, world)", ("x", "y", "z"), rgb),
                "torque": plot("torque disturbance τ̂_d (N m, body)", ("x", "y", "z"), rgb),
            }
        with tabs.add_tab("Events"):
            self.events_md = gui.add_markdown("No events yet.")

    def _mission_files(self) -> list[str]:
        if not self.missions_dir.is_dir():
            return []
        return sorted(p.name for p in self.missions_dir.glob("*.yaml"))

    def _rescan(self) -> None:
        files = self._mission_files() or ["(no mission files)"]
        self.mission_list.options = files
        if self.mission_list.value not in files:
            self.mission_list.value = files[0]
        self._show_world()

    def _chosen_mission(self) -> tuple[str, str, Mission | None, str]:
        """(file name, text, mission or None, error) of the chooser's file."""
        name = self.mission_list.value
        path = self.missions_dir / name
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            return name, "", None, f"{path}: cannot read: {exc.strerror or exc}"
        try:
            return name, text, load_mission(text, name), ""
        except MissionRejected as exc:
            return name, text, None, str(exc)

    # --- notifications ---------------------------------------------------------------------------

    def _notify(self, client, title: str, body: str, colour: str = "red") -> None:
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            try:
                c.add_notification(title, body, auto_close_seconds=12.0, color=colour)
            except Exception:
                pass

    def _on_event(self, e: zc.EventMessage) -> None:
        if e.result in ("completed", "landed", "aborted", "interrupted"):
            with self._lock:
                self._results[e.vehicle_id] = e
        if e.severity in PROBLEMS:
            self._notify(None, f"{e.vehicle_id}: {e.severity}", e.text, "red" if e.severity != "warning" else "yellow")
        elif e.result in ("completed", "landed"):
            self._notify(None, f"{e.vehicle_id}: mission {e.result}", e.text, "green")

    # --- controls --------------------------------------------------------------------------------

    def _send(self, event, name: str, **kwargs) -> None:
        vid = self._selected
        if vid == NONE:
            self._notify(event.client, "no vehicle", "choose a vehicle first")
            return
        reply = self.fleet.command(vid, name, **kwargs)
        if not reply.accepted:
            self._notify(event.client, f"{vid}: {name} refused", "\n".join(reply.reasons))

    def _confirm_kill(self, event) -> None:
        vid = self._selected
        client = event.client
        if vid == NONE or client is None:
            return
        with client.gui.add_modal(f"Kill {vid}?") as modal:
            client.gui.add_markdown(f"The motors of **{vid}** stop at once, in the air too. The vehicle falls.")
            yes = client.gui.add_button("Kill motors now", color="red")
            no = client.gui.add_button("Cancel")

            def kill(e) -> None:
                modal.close()
                self._send(e, "kill")

            yes.on_click(kill)
            no.on_click(lambda _e: modal.close())

    def _mission_button(self, event) -> None:
        action = event.target.value
        vid = self._selected
        if vid == NONE:
            self._notify(event.client, "no vehicle", "choose a vehicle first")
            return
        if action == "Pause":
            self._send(event, "pause")
        elif action == "Resume":
            self._send(event, "resume")
        elif action == "Abort":
            self._send(event, "abort")
        else:
            threading.Thread(target=self._start_mission, args=(event.client, vid), daemon=True,
                             name="panel-start").start()

    def _start_mission(self, client, vid: str) -> None:
        name, text, mission, error = self._chosen_mission()
        if mission is None:
            self._notify(client, f"{name} does not load", error)
            return
        self.progress_md.content = f"Starting **{mission.name}** on {vid}…"
        with self._lock:
            self._launching.add(vid)
            self._results.pop(vid, None)
        try:
            code, reply, message = launch(self.fleet, vid, text, name, mission, float(self.takeoff_alt.value), 120.0,
                                          lambda text: setattr(self.progress_md, "content", text))
        finally:
            with self._lock:
                self._launching.discard(vid)
        if code != EXIT_OK:
            self._notify(client, f"{vid}: {mission.name} refused", message)
            self.progress_md.content = f"**{mission.name}** not started: " + message.replace("\n", "  \n")
            return
        t = self.fleet.latest(vid)
        with self._lock:
            self._mission_started_s[vid] = (reply.mission_id, t.time_s if t else 0.0,
                                            step_durations(mission, t.position_w_m if t else (0.0, 0.0, 0.0)))

    # --- vehicles ---------------------------------------------------------------------------------

    def _on_presence(self, vid: str, alive: bool) -> None:
        with self._lock:
            alive_ids = self.fleet.vehicles()
            if alive and vid not in self._models:
                self._models[vid] = _Model(vid, COLOURS[len(self._models) % len(COLOURS)])
            elif not alive and vid in self._models:
                self._remove_model(self._models.pop(vid))
            options = alive_ids or [NONE]
            self.vehicle_list.options = options
            if self._selected not in options:
                self._select(options[0])
                self.vehicle_list.value = options[0]
            self.alive_md.content = "Vehicles alive: " + (", ".join(alive_ids) if alive_ids else "none")

    def _select(self, vid: str) -> None:
        with self._lock:
            self._selected = vid
            self._geofence_for = ""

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
        model.label = scene.add_label(f"{base}/label", vid, position=(0.0, 0.0, 0.12))
        model.setpoint = scene.add_icosphere(f"/setpoints/{vid}", radius=0.025, color=model.colour, opacity=0.6)
        model.trail = None
        model.info = info
        model.shown_fold = 0.0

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

    def _show_world(self) -> None:
        """The chosen mission's objects and gaps (walls drawn around each gap)."""
        scene = self.server.scene
        for node in self._world_nodes:
            try:
                node.remove()
            except Exception:
                pass
        self._world_nodes = []
        name, _text, mission, error = self._chosen_mission() if self._mission_files() else ("", "", None, "")
        if mission is None:
            self.mission_md.content = f"**{name}** does not load:  \n" + error.replace("\n", "  \n") if name else "No mission files."
            return
        for obj in mission.objects:
            x, y, z = obj.position_w_m
            sx, sy, sz = obj.size_m
            self._world_nodes.append(scene.add_box(f"/world/object/{obj.name}", color=(190, 140, 70), dimensions=obj.size_m,
                                                   position=(x, y, z + sz / 2.0)))
            self._world_nodes.append(scene.add_label(f"/world/object/{obj.name}_label", obj.name, position=(x, y, z + sz + 0.05)))
        for gap in mission.gaps:
            for k, (centre, size, yaw) in enumerate(wall_panels(gap)):
                self._world_nodes.append(scene.add_box(f"/world/gap/{gap.name}/{k}", color=(150, 150, 160), dimensions=size,
                                                       position=centre, wxyz=quat_z(yaw), opacity=0.6))
            self._world_nodes.append(scene.add_label(f"/world/gap/{gap.name}_label", f"{gap.name} ({gap.width_m * 100:.0f} cm)",
                                                     position=(gap.centre_w_m[0], gap.centre_w_m[1], 2.6)))
        steps = "  \n".join(f"{k + 1}. {s.kind}" for k, s in enumerate(mission.steps))
        self.mission_md.content = f"**{mission.name}** — {mission.description.strip()}  \n{steps}"

    def _show_geofence(self, info: zc.VehicleInfo) -> None:
        self.server.scene.add_line_segments("/world/geofence", box_edges(info.geofence_min_w_m, info.geofence_max_w_m),
                                            colors=(220, 60, 60), thickness=2.0,
                                            thickness_units="screen")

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
        """One scene update: every vehicle's pose and fold; the slower widgets a few times a second."""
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
            if slow:
                self._update_trail(model, t)
        if slow:
            self._last_slow = now
            self._update_widgets()

    def _update_trail(self, model: _Model, t: zc.Telemetry) -> None:
        history = self.fleet.history(model.vehicle_id, t.time_s - TRAIL_S)
        if len(history) < 3:
            return
        step = max(1, len(history) // 150)
        pts = np.array([h.position_w_m for h in history[::step]] + [t.position_w_m], dtype=np.float32)
        segments = np.stack([pts[:-1], pts[1:]], axis=1)
        if model.trail is None or len(segments) != model.trail_n:  # a new shape: a new node
            model.trail = self.server.scene.add_line_segments(f"/trails/{model.vehicle_id}", segments, colors=model.colour,
                                                              thickness=0.006)
            model.trail_n = len(segments)
        else:
            model.trail.points = segments

    def _update_widgets(self) -> None:
        vid = self._selected
        view = self.fleet.view(vid) if vid != NONE else None
        if view is None or view.telemetry is None:
            self.status_md.content = "No vehicle selected." if vid == NONE else f"**{vid}**: waiting for telemetry…"
            return
        t = view.telemetry
        if view.info is not None and self._geofence_for != vid:
            self._show_geofence(view.info)
            self._geofence_for = vid
        link_age = time.monotonic() - view.seen_s
        link = "ok" if link_age < 0.5 else f"**stale** ({link_age:.1f} s)"
        battery = "unknown" if math.isnan(t.battery_v) else (
            f"{t.battery_v:.2f} V" + ("" if math.isnan(t.battery_remaining) else f" ({t.battery_remaining * 100:.0f} %)"))
        failsafe = t.failsafe if t.failsafe == "none" else f"**{t.failsafe}**: " + "; ".join(t.failsafe_reasons)
        p, sp = t.position_w_m, t.setpoint_w_m
        self.status_md.content = (
            f"**{vid}** — mode **{t.mode}**, {'**armed**' if t.armed else 'disarmed'}"
            f"{', on the ground' if t.landed else ', flying'}  \n"
            f"failsafe: {failsafe}  \nbattery: {battery}  \n"
            f"position ({p[0]:+.2f}, {p[1]:+.2f}, {p[2]:+.2f}) m, setpoint ({sp[0]:+.2f}, {sp[1]:+.2f}, {sp[2]:+.2f}) m  \n"
            f"fold {math.degrees(t.fold_rad):.0f}° (command {math.degrees(t.fold_command_rad):.0f}°)  \n"
            f"ages: mocap {_fmt_age(t.mocap_age_s)}, IMU {_fmt_age(t.imu_age_s)}, serial {_fmt_age(t.serial_age_s)}, "
            f"ground link {_fmt_age(t.ground_link_age_s)}  \nZenoh link: {link} ({view.telemetry_count} samples)")
        self._update_progress(vid, t)
        self._update_plots(vid, t)
        events = view.events[-12:]
        if events:
            self.events_md.content = "  \n".join(f"`{e.time_s:8.2f}` {e.severity}: {e.text}" for e in reversed(events))

    def _update_progress(self, vid: str, t: zc.Telemetry) -> None:
        if not t.mission_id or t.step_index < 0 or t.step_count <= 0:
            with self._lock:
                result = self._results.get(vid)
                launching = vid in self._launching
            if launching:
                return  # the launcher writes its own progress
            if result is not None:
                self.progress.value = 100.0 if result.result in ("completed", "landed") else self.progress.value
                self.progress_md.content = f"{result.text} (mode {t.mode})."
            else:
                self.progress.value = 0.0
                self.progress_md.content = f"No mission flying (mode {t.mode})."
            return
        with self._lock:
            started = self._mission_started_s.get(vid)
        eta = ""
        if started is not None and started[0] == t.mission_id:
            durations = started[2]
            k = min(t.step_index, len(durations) - 1)
            left = sum(durations[k + 1:]) + max(0.0, sum(durations[:k + 1]) - (t.time_s - started[1]))
            eta = f", ETA {left:.0f} s"
        self.progress.value = 100.0 * min(1.0, (t.step_index + (1.0 if t.mission_finished else 0.5)) / t.step_count)
        self.progress_md.content = (f"**{t.mission_name}** ({t.mission_id}): step {t.step_index + 1} of {t.step_count}, "
                                    f"{t.step_kind} — {t.phase}{eta}")

    def _update_plots(self, vid: str, t: zc.Telemetry) -> None:
        history = self.fleet.history(vid, t.time_s - PLOT_WINDOW_S)
        if len(history) < 2:
            return
        step = max(1, len(history) // PLOT_POINTS)
        h = history[::step]
        time_s = np.array([x.time_s for x in h]) - t.time_s
        pos = np.array([x.position_w_m for x in h])
        sp = np.array([x.setpoint_w_m for x in h])
        err = np.linalg.norm(pos - sp, axis=1)
        nan_to_none = lambda a: np.where(np.isfinite(a), a, np.nan)  # noqa: E731 - uPlot draws gaps at NaN
        force = np.array([x.force_disturbance_w_n for x in h])
        torque = np.array([x.torque_disturbance_b_nm for x in h])
        self.plots["error"].data = (time_s, err)
        self.plots["altitude"].data = (time_s, pos[:, 2], sp[:, 2])
        self.plots["fold"].data = (time_s, np.degrees([x.fold_rad for x in h]), np.degrees([x.fold_command_rad for x in h]))
        self.plots["mass"].data = (time_s, nan_to_none(np.array([x.mass_estimate_kg for x in h])))
        self.plots["force"].data = (time_s, *(nan_to_none(force[:, k]) for k in range(3)))
        self.plots["torque"].data = (time_s, *(nan_to_none(torque[:, k]) for k in range(3)))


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
