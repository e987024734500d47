"""`mq-gcs replay LOG`: a flight log (the daemon's flight.csv) played back in the 3D view.

    mq-gcs replay logs/2026-12-12T10-00-00_mq1/flight.csv [--host 127.0.0.1] [--port 8090]

The view shows the vehicle (its body, axes and a label with the fold angle α) where the log's row
at the replay time puts it, the setpoint, the whole logged path, and the paper's figures of the
whole flight in mission time (figures.py, the same as the live Plots tab). The Replay controls
play, pause, scrub (the slider, or type a time) and set the speed (0.25–8×); the events logged
up to the replay time are listed. Reading the log (flight_log.py) and the clock
(replay_clock.py) are pure; this module is their Viser shell. One log, one replay state,
shared by every browser that opens the page.

The log does not carry the vehicle's 3D model (a live vehicle sends it in its ``info``), so
the replay draws the body only, with the fold angle in the label.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from groundstation.figures import add_figure_plots, figure_data, set_figure_data, x_range
from groundstation.flight_log import FlightLog
from groundstation.mission_path import path_segments
from groundstation.replay_clock import SPEEDS, ReplayClock

BODY_M = (0.12, 0.12, 0.05)
ARM_M = 0.16


class Replay:
    """A Viser server replaying ``log``. ``start()``, then ``stop()``."""

    def __init__(self, log: FlightLog, host: str = "127.0.0.1", port: int = 8090, frame_hz: float = 30.0) -> None:
        self.log, self.host, self.port, self.frame_hz = log, host, port, frame_hz
        self.clock = ReplayClock(log.start_s, log.end_s)
        self.t0_s = log.mission_start_s
        self.shown_index = -1
        self.server = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}"

    def start(self) -> "Replay":
        import viser

        self.server = viser.ViserServer(host=self.host, port=self.port, label="morphquad replay")
        self.port = self.server.get_port()
        s, log = self.server, self.log
        s.scene.set_up_direction("+z")
        s.gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        s.scene.add_grid("/grid", width=8.0, height=8.0, cell_size=0.5, section_size=1.0, plane="xy")
        s.scene.add_frame("/origin", axes_length=0.3, axes_radius=0.008)
        p = log.position_w_m
        finite = np.all(np.isfinite(p), axis=1)
        if finite.any():
            lo, hi = p[finite].min(axis=0), p[finite].max(axis=0)
            centre = (lo + hi) / 2.0
            s.initial_camera.look_at = tuple(centre.tolist())
            s.initial_camera.position = tuple((centre + np.array([-2.2, -2.7, 1.8])).tolist())
            step = max(1, int(finite.sum()) // 2000)
            s.scene.add_line_segments("/replay/path", path_segments(p[finite][::step]), colors=(40, 110, 220), thickness=0.004)
        self.vehicle = s.scene.add_frame("/replay/vehicle", axes_length=0.12, axes_radius=0.005)
        s.scene.add_box("/replay/vehicle/body", color=(40, 110, 220), dimensions=BODY_M)
        for i in range(4):
            a = math.radians(45.0 + 90.0 * i)
            s.scene.add_box(f"/replay/vehicle/arm{i}", color=(90, 90, 90), dimensions=(ARM_M, 0.015, 0.01),
                            position=(math.cos(a) * ARM_M / 2.0, math.sin(a) * ARM_M / 2.0, 0.0),
                            wxyz=(math.cos(a / 2.0), 0.0, 0.0, math.sin(a / 2.0)))
        self.label = s.scene.add_label("/replay/label", "", position=(0.0, 0.0, 0.15))
        self.setpoint = s.scene.add_icosphere("/replay/setpoint", radius=0.025, color=(40, 110, 220), opacity=0.6)
        self._build_gui()
        self.show(log.start_s)
        self._thread = threading.Thread(target=self._loop, name="replay-frames", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
        if self.server is not None:
            self.server.stop()

    # --- GUI -------------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui, log = self.server.gui, self.log
        duration = log.end_s - log.start_s
        gui.add_markdown(f"**Replay** of `{log.path}`  \n{len(log.time_s)} rows, {duration:.1f} s, "
                         f"{len(log.events)} events; mission time 0 at log time {self.t0_s:.2f} s")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Replay"):
            self.readout = gui.add_html("")
            g = gui.add_button_group("Play", ("Play", "Pause"))
            g.on_click(lambda e: self._play(e.target.value == "Play"))
            self.speed = gui.add_dropdown("Speed", tuple(f"{x:g}×" for x in SPEEDS), initial_value="1×")
            self.speed.on_update(lambda _e: self._set_speed(float(self.speed.value.rstrip("×"))))
            self.slider = gui.add_slider("Mission time (s)", min=log.start_s - self.t0_s, max=max(log.end_s - self.t0_s,
                                         log.start_s - self.t0_s + 0.01), step=0.01, initial_value=log.start_s - self.t0_s)
            self.slider.on_update(self._scrubbed)
            self.goto = gui.add_number("Go to mission time (s)", 0.0, step=0.001)
            self.goto.on_update(lambda _e: self.seek(self.t0_s + float(self.goto.value)))
            self.events_md = gui.add_markdown("")
        with tabs.add_tab("Plots"):
            lo, hi = log.flight_window_s
            gui.add_markdown(f"The flight (log time {lo:.1f} to {hi:.1f} s), t in s from mission time 0")
            data = figure_data(log.series(lo, hi), self.t0_s)
            self.plots = add_figure_plots(gui, x_range(data["error"][0], 1.0))
            set_figure_data(self.plots, data, x_range(data["error"][0], 1.0))
        self._slider_set = False

    def _play(self, play: bool) -> None:
        with self._lock:
            (self.clock.play if play else self.clock.pause)(time.monotonic())

    def _set_speed(self, speed: float) -> None:
        with self._lock:
            self.clock.set_speed(speed, time.monotonic())

    def _scrubbed(self, _event) -> None:
        if self._slider_set:  # our own write while playing
            return
        self.seek(self.t0_s + float(self.slider.value))

    def seek(self, t_s: float) -> None:
        with self._lock:
            self.clock.seek(t_s, time.monotonic())
            self.show(self.clock.now(time.monotonic()))

    # --- frames -----------------------------------------------------------------------------------

    def _loop(self) -> None:
        period = 1.0 / self.frame_hz
        while not self._stop.wait(period):
            try:
                with self._lock:
                    if self.clock.playing:
                        t = self.clock.now(time.monotonic())
                        self.show(t)
                        self._slider_set = True
                        try:
                            self.slider.value = round(t - self.t0_s, 2)
                        finally:
                            self._slider_set = False
                        if self.clock.finished(time.monotonic()):
                            self.clock.pause(time.monotonic())
            except Exception as exc:  # a bad row must not stop the replay
                print(f"mq-gcs replay: frame failed: {exc!r}", flush=True)

    def show(self, t_s: float) -> None:
        """Put the view at log time ``t_s``: the row at or before it."""
        log = self.log
        k = log.index_at(t_s)
        p, q, sp = log.position_w_m[k], log.attitude_wxyz[k], log.setpoint_w_m[k]
        fold = log.fold_deg[k]
        with self.server.atomic():
            if np.all(np.isfinite(p)):
                self.vehicle.position = tuple(p.tolist())
                self.label.position = (float(p[0]), float(p[1]), float(p[2]) + 0.15)
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
                self.vehicle.wxyz = tuple((q / np.linalg.norm(q)).tolist())
            if np.all(np.isfinite(sp)):
                self.setpoint.position = tuple(sp.tolist())
            self.label.text = f"α {fold:.0f}°" if math.isfinite(fold) else "α ?"
        self.shown_index = k
        tm = log.time_s[k] - self.t0_s
        self.readout.content = (
            f'<div data-replay-row="{k}" data-t="{log.time_s[k]:.6f}" data-x="{p[0]:.6f}" data-y="{p[1]:.6f}" '
            f'data-z="{p[2]:.6f}" style="font-size:0.85em;padding:0 0.75em">'
            f"<b>mission time {tm:+.3f} s</b> (log time {log.time_s[k]:.3f} s, row {k + 1} of {len(log.time_s)})<br>"
            f"mode {log.mode[k]}, phase {log.phase[k]}<br>"
            f"position ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m, fold {fold:.1f}°</div>")
        shown = [f"`{t - self.t0_s:+8.2f}` {text}" for t, text in log.events if t <= log.time_s[k]][-10:]
        self.events_md.content = "  \n".join(reversed(shown)) if shown else "No events logged before this time."


def serve_replay(log: FlightLog, host: str, port: int, stop: threading.Event) -> int:
    replay = Replay(log, host, port).start()
    print(f"mq-gcs: replay of {log.path} at {replay.url}", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        replay.stop()
    return 0
