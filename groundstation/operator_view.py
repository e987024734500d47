"""One browser's view of the panel: its own controls, selection, camera, checklist and feedback.

Viser shares ``server.gui`` and ``server.scene`` between every browser tab; each ``ClientHandle``
has its own ``client.gui``, ``client.scene`` and ``client.camera``. Everything here is built on
the client's, so two operators choose vehicles, missions and camera modes independently, and the
answer to a command goes only to the one who pressed it, next to the control they pressed.

The side panel:

- **Vehicle** (the vehicles alive on Zenoh) and **Camera** (follow the selected vehicle, frame
  the mission, free);
- **Fly**: the preflight checklist (preflight.py: every arming check of the vehicle with its
  reason, the input ages, battery, fold, geofence and the link, green or red), the status, and
  the controls, each with its outcome below it (feedback.py). **Arm** is enabled only while the
  checklist is all green; the vehicle still decides;
- **Mission**: the chooser (its objects, walls and planned path are drawn in this browser's
  view), Start/Pause/Resume/Abort with the outcome beside them, the step, ETA and result;
- **Plots**: the paper's figures for the current or last flight, in mission time (figures.py);
- **Events**: the vehicle's event stream.

Every browser is a ``PanelClient`` (panel.py: Viser's client id, the address and role the panel's
front admitted it with). An **observer** gets the same view without any command control, and a
command from it (a crafted message) is refused, never sent. Every command is sent to the vehicle
its control names at the moment it was pressed (a confirmation dialog is bound to the vehicle it
asks about), and logged by the panel with the client that sent it (``Panel.record_command``).
"""

from __future__ import annotations

import math
import threading
import time

import companion.links.zenoh_contract as zc
from companion.mission import MissionRejected, load_mission, read_mission_file
from groundstation.camera import CAMERA_MODES, follow_pose, frame_pose
from groundstation.feedback import Outcome, outcome_html, outcome_of
from groundstation.figures import add_figure_plots, set_figure_data, x_range
from groundstation.mission_path import path_segments, planned_path
from groundstation.panel_access import OBSERVER
from groundstation.preflight import checklist, checklist_html
from groundstation.run import EXIT_OK, launch, step_durations
from groundstation.scene_geometry import box_edges, quat_z, wall_panels

NONE = "(no vehicle)"
NO_FILES = "(no mission files)"
SLOTS = ("arming", "takeoff", "flight", "fold", "gripper", "kill", "mission")
PATH_COLOUR = (240, 140, 0)
FOLLOW_STEP_M = 0.005  # the follow camera moves when the vehicle has moved this far


class OperatorView:
    """The GUI, world and camera of one browser (``client``) of ``panel``."""

    def __init__(self, panel, client, who) -> None:
        self.panel, self.client, self.fleet = panel, client, panel.fleet
        self.who = who  # panel.PanelClient: id, address, role
        self.observer = who.role == OBSERVER
        self.arm_button = None
        self.selected = NONE
        self.outcome: Outcome | None = None
        self.camera_mode = CAMERA_MODES[0]
        self._lock = threading.RLock()
        self._world_nodes: list = []
        self._path_node = None
        self._path_from = None  # (mission file, start point) the drawn path was planned from
        self._geofence_for = ""
        self._geofence_node = None
        self._framed = None  # what "frame the mission" last framed
        self._launching = False
        self._plots_key = None
        self._slow_ticks = 0
        self._checklist_state = None
        self._checklist_shown_s = -1.0
        self._followed = None  # the target the follow camera last moved to
        self._build()
        self.vehicles_changed()
        self._show_world()

    # --- building ------------------------------------------------------------------------------

    def _build(self) -> None:
        gui = self.client.gui
        gui.add_markdown("**morphquad** — missions and telemetry over Zenoh")
        if self.observer:
            gui.add_markdown("**Observer** — read-only: this browser sees every vehicle and commands none.")
        self.vehicle_list = gui.add_dropdown("Vehicle", [NONE], initial_value=NONE, hint="vehicles alive on Zenoh")
        self.vehicle_list.on_update(lambda _e: self.select(self.vehicle_list.value))
        self.alive_md = gui.add_markdown("Vehicles alive: none")
        self.camera_list = gui.add_dropdown("Camera", CAMERA_MODES, initial_value=self.camera_mode,
                                            hint="follow the selected vehicle, frame the mission's objects and path, or free")
        self.camera_list.on_update(lambda _e: self._camera_mode(self.camera_list.value))
        self.slots = {}
        tabs = gui.add_tab_group()
        with tabs.add_tab("Fly"):
            with gui.add_folder("Preflight"):
                if not self.observer:
                    self._build_arming(gui)
                self.checklist_html = gui.add_html("<div>No vehicle selected.</div>")
            self.status_md = gui.add_markdown("No vehicle selected.")
            if not self.observer:
                self._build_controls(gui)
        with tabs.add_tab("Mission"):
            files = self.panel.mission_files()
            self.mission_list = gui.add_dropdown("Mission file", files or [NO_FILES], initial_value=files[0] if files else NO_FILES)
            self.mission_list.on_update(lambda _e: self._show_world())
            gui.add_button("Rescan missions folder").on_click(lambda _e: self._rescan())
            self.mission_md = gui.add_markdown("")
            if not self.observer:
                m = gui.add_button_group("Run", ("Start", "Pause", "Resume", "Abort"))
                m.on_click(self._mission_button)
                self.slots["mission"] = gui.add_html(outcome_html(None, "mission"))
            self.progress = gui.add_progress_bar(0.0)
            self.progress_md = gui.add_markdown("No mission flying.")
        with tabs.add_tab("Plots"):
            self.plots_md = gui.add_markdown("No vehicle selected.")
            self.plots = add_figure_plots(gui)
        with tabs.add_tab("Events"):
            self.events_md = gui.add_markdown("No events yet.")

    def _build_arming(self, gui) -> None:
        """Arm and Disarm (an operator's browser only)."""
        # Arm above the checklist: the list's height changes as its lines do, the button stays put.
        self.arm_button = gui.add_button("Arm", disabled=True, hint="enabled when every preflight check is green")
        self.arm_button.on_click(lambda e: self._send("arming", "Arm", "arm"))
        gui.add_button("Disarm").on_click(lambda e: self._send("arming", "Disarm", "disarm"))
        self.slots["arming"] = gui.add_html(outcome_html(None, "arming"))

    def _build_controls(self, gui) -> None:
        """Take off, land/hold/resume, fold, gripper, kill (an operator's browser only)."""
        with gui.add_folder("Controls"):
            self.takeoff_alt = gui.add_number("Take-off altitude (m)", self.panel.takeoff_altitude_m, min=0.2, max=2.5,
                                              step=0.1)
            gui.add_button("Take off").on_click(
                lambda e: self._send("takeoff", "Take off", "takeoff", altitude_m=float(self.takeoff_alt.value)))
            self.slots["takeoff"] = gui.add_html(outcome_html(None, "takeoff"))
            g = gui.add_button_group("Flight", ("Land", "Hold", "Resume"))
            g.on_click(lambda e: self._send("flight", e.target.value, e.target.value.lower()))
            self.slots["flight"] = gui.add_html(outcome_html(None, "flight"))
            self.fold_slider = gui.add_slider("Fold (deg)", 0.0, 70.0, 1.0, 0.0, hint="fold the arms (hold first in flight)")
            gui.add_button("Fold to slider").on_click(
                lambda e: self._send("fold", f"Fold to {self.fold_slider.value:.0f}°", "fold",
                                     fold_rad=math.radians(float(self.fold_slider.value))))
            self.slots["fold"] = gui.add_html(outcome_html(None, "fold"))
            gr = gui.add_button_group("Gripper", ("Grasp", "Release"))
            gr.on_click(lambda e: self._send("gripper", e.target.value, e.target.value.lower()))
            self.slots["gripper"] = gui.add_html(outcome_html(None, "gripper"))
            gui.add_button("Kill", color="red", hint="stop the motors now (asks first)").on_click(self._confirm_kill)
            self.slots["kill"] = gui.add_html(outcome_html(None, "kill"))

    # --- selection and missions ------------------------------------------------------------------

    def vehicles_changed(self) -> None:
        alive = self.fleet.vehicles()
        options = alive or [NONE]
        self.vehicle_list.options = options
        if self.selected not in options:
            self.select(options[0])
            self.vehicle_list.value = options[0]
        self.alive_md.content = "Vehicles alive: " + (", ".join(alive) if alive else "none")

    def select(self, vid: str) -> None:
        """This browser's selection (only this browser's dropdown calls it; another's cannot reach it)."""
        if vid != NONE and vid not in self.fleet.vehicles():  # a crafted value, or a vehicle gone meanwhile
            self.panel.log(f"mq-gcs panel: {self.who.describe()} chose {vid[:60]!r}, not a vehicle alive: ignored")
            self.vehicles_changed()
            if self.vehicle_list.value != self.selected:
                self.vehicle_list.value = self.selected
            return
        with self._lock:
            if vid != self.selected:
                self.outcome = None
                self._render_slots()
            self.selected = vid
            self._followed = None
            self._geofence_for = ""
            self._path_from = None
            self._framed = None

    def _rescan(self) -> None:
        files = self.panel.mission_files() or [NO_FILES]
        self.mission_list.options = files
        if self.mission_list.value not in files:
            self.mission_list.value = files[0]
        self._show_world()

    def chosen_mission(self):
        """(file name, text, mission or None, error) of the chooser's file."""
        name = self.mission_list.value
        path = self.panel.missions_dir / name
        try:
            text = read_mission_file(str(path))
        except MissionRejected as exc:
            return name, "", None, str(exc)
        try:
            return name, text, load_mission(text, name), ""
        except MissionRejected as exc:
            return name, text, None, str(exc)

    def _show_world(self) -> None:
        """The chosen mission's objects and gaps (walls drawn around each gap), in this browser only."""
        scene = self.client.scene
        for node in self._world_nodes:
            try:
                node.remove()
            except Exception:
                pass
        self._world_nodes = []
        self._path_from = None
        self._framed = None
        name, _text, mission, error = self.chosen_mission() if self.panel.mission_files() else ("", "", None, "")
        self._mission = mission
        if mission is None:
            self.mission_md.content = f"**{name}** does not load:  \n" + error.replace("\n", "  \n") if name else "No mission files."
            return
        for obj in mission.objects:
            x, y, z = obj.position_w_m
            sz = obj.size_m[2]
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
        self.mission_md.content = (f"**{mission.name}** — {mission.description.strip()}  \n{steps}\n\n"
                                   "Planned path: orange in the view.")
        self._update_path(force=True)

    def _update_path(self, force: bool = False) -> None:
        """Draw the planned path from where the selected vehicle is now (kept while it flies this plan)."""
        with self._lock:  # the frame loop, the chooser's callback and Start all redraw it
            self._draw_path(force)

    def _draw_path(self, force: bool) -> None:
        mission = getattr(self, "_mission", None)
        if mission is None:
            return
        t = self.fleet.latest(self.selected) if self.selected != NONE else None
        if t is not None and t.mission_id and not t.mission_finished and not force:
            return  # flying: the plan drawn at Start stays
        start = t.position_w_m if t is not None else (0.0, 0.0, 0.0)
        key = (self.mission_list.value, tuple(round(x, 2) for x in start))
        if key == self._path_from and not force:
            return
        landed = t is None or t.landed
        pts = planned_path(mission, start, self.takeoff_altitude_m() if landed else None)
        self._path_points = pts
        if self._path_node is not None:
            self._path_node.remove()
        self._path_node = self.client.scene.add_line_segments("/world/planned_path", path_segments(pts), colors=PATH_COLOUR,
                                                              thickness=3.0, thickness_units="screen")
        self._path_from = key

    def takeoff_altitude_m(self) -> float:
        box = getattr(self, "takeoff_alt", None)  # an observer has no controls
        return float(box.value) if box is not None else float(self.panel.takeoff_altitude_m)

    # --- feedback -------------------------------------------------------------------------------

    def _render_slots(self) -> None:
        o = self.outcome
        for control, handle in self.slots.items():
            html = outcome_html(o, control)
            if handle.content != html:
                handle.content = html

    def set_outcome(self, outcome: Outcome | None) -> None:
        with self._lock:
            self.outcome = outcome
            self._render_slots()

    def refuse_observer(self, vid: str, name: str, arguments: str = "") -> bool:
        """True (and logged as refused) when this browser is an observer: it commands nothing."""
        if not self.observer:
            return False
        from groundstation.panel import CommandRecord

        self.panel.record_command(CommandRecord(time.time(), self.who, vid, name, arguments, False,
                                                ("observer: this browser is read-only; nothing sent",)))
        return True

    def _send(self, control: str, action: str, name: str, vid: str | None = None, **kwargs) -> None:
        """Send ``name`` to ``vid`` (the selection now, unless the control was bound to a vehicle)."""
        from groundstation.panel import CommandRecord

        vid = self.selected if vid is None else vid
        arguments = ", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in kwargs.items())
        if self.refuse_observer(vid, name, arguments):
            return
        if vid == NONE:
            self.set_outcome(outcome_of(control, action, False, ("choose a vehicle first",)))
            return
        self.set_outcome(Outcome(control, f"{vid}: {action}", "pending"))
        reply = self.fleet.command(vid, name, **kwargs)
        self.panel.record_command(CommandRecord(time.time(), self.who, vid, name, arguments, reply.accepted,
                                                tuple(reply.reasons)))
        self.set_outcome(outcome_of(control, f"{vid}: {action}", reply.accepted, reply.reasons))
        if not reply.accepted:
            self.panel.notify(self.client, f"{vid}: {name} refused", "\n".join(reply.reasons))

    def _confirm_kill(self, event) -> None:
        vid = self.selected  # the dialog is bound to this vehicle: confirming kills it, whatever changes meanwhile
        if self.refuse_observer(vid, "kill"):
            return
        if vid == NONE:
            self.set_outcome(outcome_of("kill", "Kill", False, ("choose a vehicle first",)))
            return
        gui = self.client.gui
        with gui.add_modal(f"Kill {vid}?") as modal:
            gui.add_markdown(f"The motors of **{vid}** stop at once, in the air too. The vehicle falls.")
            yes = gui.add_button("Kill motors now", color="red")
            no = gui.add_button("Cancel")

            def kill(_e) -> None:
                modal.close()
                self._send("kill", "Kill", "kill", vid=vid)

            def cancel(_e) -> None:
                modal.close()
                self.set_outcome(Outcome("kill", "Kill", "refused", ("cancelled: nothing sent",)))

            yes.on_click(kill)
            no.on_click(cancel)

    def _mission_button(self, event) -> None:
        action = event.target.value
        if self.refuse_observer(self.selected, action.lower()):
            return
        if action == "Start":
            if self.selected == NONE:
                self.set_outcome(outcome_of("mission", "Start", False, ("choose a vehicle first",)))
                return
            threading.Thread(target=self._start_mission, args=(self.selected,), daemon=True, name="panel-start").start()
        else:
            self._send("mission", action, action.lower())

    def _start_mission(self, vid: str) -> None:
        from groundstation.panel import CommandRecord

        name, text, mission, error = self.chosen_mission()
        if mission is None:
            self.set_outcome(outcome_of("mission", f"Start {name}", False, tuple(error.splitlines()) or ("does not load",)))
            return
        action = f"{vid}: Start {mission.name}"
        self.set_outcome(Outcome("mission", action, "pending"))
        self.progress_md.content = f"Starting **{mission.name}** on {vid}…"
        with self.panel._lock:
            self.panel.results.pop(vid, None)
        self._launching = True
        self._update_path(force=True)  # the plan from where it starts
        try:
            code, reply, message = launch(self.fleet, vid, text, name, mission, self.takeoff_altitude_m(), 120.0,
                                          lambda line: setattr(self.progress_md, "content", line))
        finally:
            self._launching = False
        self.panel.record_command(CommandRecord(time.time(), self.who, vid, "start", f"mission={name}", code == EXIT_OK,
                                                tuple(line.strip() for line in message.splitlines() if line.strip())))
        if code != EXIT_OK:
            reasons = tuple(line.strip() for line in message.splitlines() if line.strip())
            self.set_outcome(outcome_of("mission", action, False, reasons or ("refused",)))
            self.progress_md.content = f"**{mission.name}** not started: " + message.replace("\n", "  \n")
            self.panel.notify(self.client, f"{vid}: {mission.name} refused", message)
            return
        self.set_outcome(outcome_of("mission", action, True, (f"flying as {reply.mission_id}",)))
        t = self.fleet.latest(vid)
        with self.panel._lock:
            self.panel.mission_started[vid] = (reply.mission_id, t.time_s if t else 0.0,
                                               step_durations(mission, t.position_w_m if t else (0.0, 0.0, 0.0)))

    # --- camera -----------------------------------------------------------------------------------

    def _camera_mode(self, mode: str) -> None:
        self.camera_mode = mode
        self._framed = None
        self._followed = None

    def update_camera(self) -> None:
        """Called every frame: move this browser's camera as its mode says."""
        mode = self.camera_mode
        if mode == "free":
            return
        cam = self.client.camera
        try:
            cam.update_timestamp  # noqa: B018 - raises until the browser has reported its camera
        except AssertionError:
            return
        if mode == CAMERA_MODES[0]:
            t = self.fleet.latest(self.selected) if self.selected != NONE else None
            if t is None:
                return
            target = t.position_w_m
            if self._followed is not None and math.dist(target, self._followed) < FOLLOW_STEP_M:
                return  # still (on the ground): no camera traffic
            self._followed = target
            position, look_at = follow_pose(target)
            with self.client.atomic():
                cam.position = position
                cam.look_at = look_at
        elif self._framed != self._path_from:
            pts = [getattr(self, "_path_points", [])]
            mission = getattr(self, "_mission", None)
            points = [tuple(p) for p in pts[0]]
            if mission is not None:
                points += [o.top_w_m for o in mission.objects] + [o.position_w_m for o in mission.objects]
                points += [g.centre_w_m for g in mission.gaps]
            if not points:
                return
            position, look_at = frame_pose(points, cam.fov)
            with self.client.atomic():
                cam.position = position
                cam.look_at = look_at
            self._framed = self._path_from

    # --- widgets, 5 times a second ------------------------------------------------------------------

    def update_widgets(self, now: float) -> None:
        self._slow_ticks += 1
        vid = self.selected
        view = self.fleet.view(vid) if vid != NONE else None
        c = checklist(view, now)
        # A check turning green or red shows at once; the ages in the text refresh once a second.
        state = (vid, c.arm_enabled, tuple((r.name, r.ok, r.detail if not r.ok else "") for r in c.rows))
        if state != self._checklist_state or now - self._checklist_shown_s >= 1.0:
            self._checklist_state, self._checklist_shown_s = state, now
            self.checklist_html.content = checklist_html(c, vid)
        if self.arm_button is not None and self.arm_button.disabled != (not c.arm_enabled):
            self.arm_button.disabled = not c.arm_enabled
        if view is None or view.telemetry is None:
            self.status_md.content = "No vehicle selected." if vid == NONE else f"**{vid}**: waiting for telemetry…"
            return
        t = view.telemetry
        if view.info is not None and self._geofence_for != vid:
            if self._geofence_node is not None:
                self._geofence_node.remove()
            self._geofence_node = self.client.scene.add_line_segments("/world/geofence", box_edges(view.info.geofence_min_w_m,
                                                                             view.info.geofence_max_w_m),
                                                colors=(220, 60, 60), thickness=2.0, thickness_units="screen")
            self._geofence_for = vid
        failsafe = t.failsafe if t.failsafe == "none" else f"**{t.failsafe}**: " + "; ".join(t.failsafe_reasons)
        p, sp = t.position_w_m, t.setpoint_w_m
        self.status_md.content = (
            f"**{vid}** — mode **{t.mode}**, {'**armed**' if t.armed else 'disarmed'}"
            f"{', on the ground' if t.landed else ', flying'}  \n"
            f"failsafe: {failsafe}  \n"
            f"position ({p[0]:+.2f}, {p[1]:+.2f}, {p[2]:+.2f}) m, setpoint ({sp[0]:+.2f}, {sp[1]:+.2f}, {sp[2]:+.2f}) m  \n"
            f"fold {math.degrees(t.fold_rad):.0f}° (command {math.degrees(t.fold_command_rad):.0f}°)")
        self._update_progress(vid, t)
        self._update_path()
        if self._slow_ticks % 2 == 0:
            self._update_plots(vid)
        events = view.events[-12:]
        if events:
            self.events_md.content = "  \n".join(f"`{e.time_s:8.2f}` {e.severity}: {e.text}" for e in reversed(events))

    def _update_progress(self, vid: str, t: zc.Telemetry) -> None:
        with self.panel._lock:
            result = self.panel.results.get(vid)
        flying = bool(t.mission_id) and t.step_index >= 0 and t.step_count > 0
        if not flying or (result is not None and result.mission_id == t.mission_id):
            if self._launching:
                return  # the launcher writes its own progress
            if result is not None:
                self.progress.value = 100.0 if result.result in ("completed", "landed") else self.progress.value
                self.progress_md.content = f"Result: **{result.result}** — {result.text} (mode {t.mode})."
            else:
                self.progress.value = 0.0
                self.progress_md.content = f"No mission flying (mode {t.mode})."
            return
        with self.panel._lock:
            started = self.panel.mission_started.get(vid)
        eta = ""
        if started is not None and started[0] == t.mission_id:
            durations = started[2]
            k = min(t.step_index, len(durations) - 1)
            left = sum(durations[k + 1:]) + max(0.0, sum(durations[:k + 1]) - (t.time_s - started[1]))
            eta = f", ETA {left:.0f} s"
        self.progress.value = 100.0 * min(1.0, (t.step_index + (1.0 if t.mission_finished else 0.5)) / t.step_count)
        self.progress_md.content = (f"**{t.mission_name}** ({t.mission_id}): step {t.step_index + 1} of {t.step_count}, "
                                    f"{t.step_kind} — {t.phase}{eta}")

    def _update_plots(self, vid: str) -> None:
        record = self.panel.records.get(vid)
        if record is None:
            return
        key = (vid, record.last_fed_s if (record.flying or not record.samples) else len(record.samples), record.armed_s)
        if key == self._plots_key:
            return  # the last flight has not changed: nothing to send
        data = record.data()
        if data is None:
            return
        self._plots_key = key
        self.plots_md.content = f"**{vid}** — {record.title()}"
        set_figure_data(self.plots, data, x_range(data["error"][0]))
