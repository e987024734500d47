"""The panel an operator trusts (issue 17), in real headless Chromium against the real daemon and simulator.

One stack for the module: `mq-sim sitl` (circle-morph world), `mq-companion` over Zenoh, and the
panel (groundstation.panel.Panel, in this process so the test can read back what each browser's
camera reports). The simulator's motion capture reaches the vehicle through a UDP relay the
test switches on: first the vehicle has no mocap at all, then it has the simulator's.

1. Preflight: the checklist shows the vehicle's failing check (no mocap) in red with its own
   reason and Arm disabled; a refused Start shows the vehicle's reason beside the Start button;
   once the mocap runs every check turns green and Arm is enabled.
2. Follow: the mission's planned path is drawn before Start; during circle-morph the browser's
   camera (as the browser reports it) keeps the vehicle inside the central third of the view;
   the mission's result shows in the Mission tab and the plots hold the flight in mission time.
3. Replay: the daemon's flight.csv of that flight, in `mq-gcs replay`'s view: the vehicle's
   position at t is the log's row at t, the plots the browser draws are the logged series, and
   Play at 8× moves the view through the log.

Screenshots of each state go to artifacts/panel/.
"""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from groundstation.fleet import Fleet, FleetConfig
from tests.helpers import (DEPLOY, ahead_of_load, restore, ROOT, Sim, daemon_config, free_port, hardware_priority, start_daemon, stop_daemon,
                           zenoh_peer)

playwright = pytest.importorskip("playwright.sync_api", reason="pip install playwright (make test installs it)")
pytestmark = pytest.mark.realtime  # on the wall clock: make test runs these alone

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-dev-shm-usage"]
ARTIFACTS = ROOT / "artifacts" / "panel"
RED, GREEN = "rgb(207, 34, 46)", "rgb(26, 127, 55)"  # preflight.RED, preflight.GREEN as the browser computes them


class MocapRelay:
    """tests/mocap_relay.py as a child process: the simulator's mocap reaches the daemon after ``switch_on()``."""

    def __init__(self, from_port: int, to_port: int) -> None:
        # At the simulator's hardware priority (SCHED_FIFO when root, as CI is): in lockstep the simulator
        # outruns the wall clock, and a relay held off the CPU by the browser for 30 ms of wall time
        # starved the vehicle of 200 ms of mocap (a "motion capture lost" descent in the take-off).
        self.proc = subprocess.Popen([sys.executable, "-m", "tests.mocap_relay", str(from_port), str(to_port)],
                                     stdout=subprocess.PIPE, text=True, cwd=ROOT, preexec_fn=hardware_priority)
        assert self.proc.stdout.readline().strip() == "relay up"

    def switch_on(self) -> None:
        self.proc.send_signal(signal.SIGUSR1)

    def close(self) -> None:
        self.proc.kill()
        self.proc.communicate(timeout=10)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    from groundstation.panel import Panel

    if not CHROMIUM.exists():
        pytest.fail("Debian chromium is missing: `make test` installs it (apt-get install chromium)")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path_factory.mktemp("operator")
    zport = free_port()
    sim = Sim(tmp, "circle-morph", duration_s=600.0)
    daemon_mocap = free_port(socket.SOCK_DGRAM)
    relay = MocapRelay(sim.mocap_port, daemon_mocap)
    daemon = start_daemon(daemon_config(tmp, "operator", zenoh=zenoh_peer(zport)),
                          SimpleNamespace(pty=sim.pty, mocap_port=daemon_mocap))
    fleet = Fleet(FleetConfig(connect=(f"tcp/127.0.0.1:{zport}",), heartbeat_hz=5.0, history_s=120.0)).open()
    panel = Panel(fleet, DEPLOY / "missions", port=free_port()).start()
    pw = playwright.sync_playwright().start()
    browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
    priorities = ahead_of_load()
    try:
        yield SimpleNamespace(tmp=tmp, sim=sim, relay=relay, daemon=daemon, fleet=fleet, panel=panel, browser=browser)
    finally:
        browser.close()
        restore(priorities)
        pw.stop()
        panel.stop()
        fleet.close()
        stop_daemon(daemon)
        relay.close()
        sim.stop()


@pytest.fixture(scope="module")
def page(stack):
    page = stack.browser.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(90_000)  # software WebGL on a loaded machine: actions wait long
    page.goto(stack.panel.url)
    page.get_by_text("Vehicles alive: sim1").wait_for(timeout=60_000)
    yield page
    page.close()


def _shot(page, name: str) -> None:
    """A screenshot under artifacts/panel (software WebGL on a loaded machine can take tens of seconds)."""
    page.screenshot(path=str(ARTIFACTS / name), timeout=120_000)


def _go_to(page, readout, mission_t: str, expect_t: str) -> None:
    """Type a mission time into the replay's box until the readout shows that row (a keystroke can
    land before the page listens, under load)."""
    from playwright.sync_api import expect

    box = page.get_by_label("Go to mission time (s)")
    for attempt in range(3):
        box.fill("")
        box.fill(mission_t)  # the number input sends its value on change
        try:
            expect(readout).to_have_attribute("data-t", expect_t, timeout=20_000)
            return
        except AssertionError:
            if attempt == 2:
                raise


def _browser_plots(page) -> list[tuple[float, float, int]]:
    """(x min, x max, points) of every uPlot chart the page draws (viser's own test hook)."""
    return page.evaluate("""() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(
        tp => [tp.chart.scales.x.min, tp.chart.scales.x.max, tp.chart.data[0].length])""")


def _wait(predicate, timeout_s: float, what, poll_s: float = 0.05) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out after {timeout_s:g} s waiting for {what() if callable(what) else what}"
        time.sleep(poll_s)


def test_preflight_shows_the_vehicles_failing_check_then_green_once_mocap_runs(stack, page):
    from playwright.sync_api import expect

    fleet = stack.fleet
    _wait(lambda: (v := fleet.view("sim1")) is not None and v.arming is not None, 30.0, "the vehicle's arming checks")
    own = dict(zip(fleet.view("sim1").arming.check_names, fleet.view("sim1").arming.check_reasons))
    assert own["mocap fresh"].startswith("no motion-capture pose received")  # the vehicle's own words
    mocap = page.locator('[data-check="mocap fresh"]')
    expect(mocap).to_have_attribute("data-ok", "0", timeout=30_000)
    expect(mocap).to_contain_text(own["mocap fresh"])
    expect(mocap).to_have_css("color", RED)
    arm = page.get_by_role("button", name="Arm", exact=True)
    expect(arm).to_be_disabled()
    # No pose yet: the vehicle's estimate is a placeholder at the origin, so its model is hidden.
    _wait(lambda: "sim1" in stack.panel._models and stack.panel._models["sim1"].frame is not None, 30.0, "the model")
    model = stack.panel._models["sim1"]
    _wait(lambda: not model.frame.visible and not model.setpoint.visible, 10.0, "the model hidden before a pose")
    _shot(page, "preflight-no-mocap.png")

    # A refused Start: the vehicle's reason beside the Start button.
    page.get_by_role("tab", name="Mission").click()
    page.get_by_role("combobox", name="Mission file").click()
    page.get_by_role("option", name="circle-morph.yaml", exact=True).click()
    page.get_by_text("circle-morph — Paper").wait_for(timeout=10_000)
    start = page.get_by_role("button", name="Start", exact=True)
    start.click()
    feedback = page.locator('[data-feedback="mission"][data-state="refused"]')
    expect(feedback).to_contain_text("no motion-capture pose received", timeout=60_000)
    expect(feedback).to_have_css("color", RED)
    s, f = start.bounding_box(), feedback.bounding_box()
    assert 0.0 <= f["y"] - (s["y"] + s["height"]) < 40.0, (s, f)  # right under the Run buttons
    assert not fleet.latest("sim1").armed
    _shot(page, "start-refused.png")

    # The simulator's mocap reaches the vehicle: every check green, Arm enabled.
    stack.relay.switch_on()
    page.get_by_role("tab", name="Fly").click()
    expect(page.locator('[data-check="mocap fresh"]')).to_have_attribute("data-ok", "1", timeout=60_000)
    expect(arm).to_be_enabled(timeout=90_000)
    expect(page.locator('[data-check][data-ok="0"]')).to_have_count(0, timeout=30_000)
    expect(page.locator('[data-check="estimator converged"]')).to_have_css("color", GREEN)
    _wait(lambda: fleet.view("sim1").arming.ready, 30.0, "the vehicle's own 'ready'")
    _wait(lambda: model.frame.visible and model.setpoint.visible, 10.0, "the model shown once the vehicle has a pose")
    assert np.allclose(model.frame.position, fleet.latest("sim1").position_w_m, atol=0.05)
    _shot(page, "preflight-green.png")


def _ndc(camera, point) -> tuple[float, float]:
    """The point in the browser's view, in normalised device coordinates (±1 at the edges).

    Viser's camera: wxyz rotates camera axes into the world, OpenCV convention (x right, y down,
    z forward); ``fov`` is the vertical field of view."""
    w, x, y, z = camera.wxyz
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    p = r.T @ (np.asarray(point, dtype=float) - camera.position)
    assert p[2] > 0.0, "the vehicle is behind the camera"
    tan_v = math.tan(camera.fov / 2.0)
    return float(p[0] / p[2] / (tan_v * camera.aspect)), float(p[1] / p[2] / tan_v)


def test_follow_mode_keeps_the_vehicle_in_the_central_third_during_circle_morph(stack, page):
    from playwright.sync_api import expect

    fleet, panel = stack.fleet, stack.panel
    view = next(iter(panel.views.values()))
    assert view.camera_mode == "follow selected vehicle"  # the default
    # The planned path is drawn before Start: the take-off, then the 0.6 m circle at 1.2 m around (0, 0.6).
    page.get_by_role("tab", name="Mission").click()
    path = view._path_points
    ring = path[np.isclose(path[:, 2], 1.2)]
    assert len(ring) > 50
    assert np.allclose(np.hypot(ring[:, 0], ring[:, 1] - 0.6), 0.6, atol=1e-6)
    page.get_by_role("button", name="Start", exact=True).click()
    expect(page.locator('[data-feedback="mission"][data-state="accepted"]')).to_be_visible(timeout=120_000)
    model = panel._models["sim1"]
    reports: list = []  # the camera as the browser reports it (on_update fires on the browser's messages)

    async def report(cam) -> None:  # on viser's event loop, right as the browser's message lands
        t = fleet.latest("sim1")
        reports.append((SimpleNamespace(wxyz=np.array(cam.wxyz), position=np.array(cam.position), fov=cam.fov,
                                        aspect=cam.aspect), tuple(model.frame.position), t.phase))

    view.client.camera.on_update(report)
    _wait(lambda: fleet.latest("sim1").phase.startswith("circle"), 120.0, "the circle", poll_s=0.05)
    _wait(lambda: not fleet.latest("sim1").phase.startswith("circle"), 120.0, "the end of the circle", poll_s=0.05)
    _shot(page, "follow-after-circle.png")  # after: a screenshot stalls the page's camera reports for seconds
    on_circle = [(cam, p) for cam, p, phase in list(reports) if phase.startswith("circle")]
    assert len(on_circle) >= 3, f"only {len(on_circle)} camera reports from the browser during the circle"
    ndc = np.array([_ndc(cam, p) for cam, p in on_circle])
    worst = float(np.abs(ndc).max())
    assert worst < 1.0 / 3.0, f"the vehicle left the central third of the view: {ndc.tolist()}"
    radius = [math.hypot(p[0], p[1] - 0.6) for _, p in on_circle]
    assert min(radius) > 0.45  # the reports are from the circle itself, not its centre
    # The result in the Mission tab, then the figures of the flight in mission time.
    ended = lambda: [e for e in fleet.events("sim1") if e.result in ("completed", "aborted", "landed")  # noqa: E731
                     or e.text.startswith("failsafe:")]
    _wait(lambda: ended(), 180.0, "the mission's end (a result, or a failsafe that holds it)", poll_s=0.2)
    end = ended()[0]
    if end.result:  # the result shows in the Mission tab
        _wait(lambda: f"Result: **{end.result}**" in view.progress_md.content, 30.0,
              lambda: f"the result in the Mission tab (it says {view.progress_md.content!r})")
        expect(page.get_by_text(f"Result: {end.result}")).to_be_visible(timeout=60_000)
    else:  # the flight core's failsafe held the mission (not the panel's doing): the panel shows it
        print(f"note: the vehicle's failsafe ended circle-morph: {end.text}")
        page.get_by_role("tab", name="Events").click()
        expect(page.get_by_text(end.text).first).to_be_visible(timeout=60_000)
    _shot(page, "mission-ended.png")
    page.get_by_role("tab", name="Plots").click()
    expect(page.get_by_text("mission 'circle-morph': t in s from mission start")).to_be_visible(timeout=60_000)
    x, z, z_d = view.plots["altitude"].data
    assert x[0] < 0.0 < 20.0 < x[-1]  # the take-off before mission time 0, the whole circle after
    assert abs(z[(x > 5.0) & (x < 15.0)] - 1.2).max() < 0.15
    xf, fold, _ = view.plots["fold"].data
    assert fold[(xf > 10.0) & (xf < 12.0)].min() > 60.0  # folded at 7.7 s, stretched again at 12.7 s
    # What the browser draws: six charts over the whole flight, take-off (t < 0) to the end of the circle.
    _wait(lambda: (c := _browser_plots(page)) and len(c) == 6 and all(lo < 0.0 and hi > 20.0 and n > 100 for lo, hi, n in c),
          30.0, lambda: f"the browser's charts to span the flight: {_browser_plots(page)}", poll_s=0.5)
    _shot(page, "plots-circle-morph.png")
    print(f"follow: worst |ndc| {worst:.3f} over {len(on_circle)} camera reports on the circle")


def test_replay_of_the_sitl_flight_log_shows_the_logged_rows(stack):

    from groundstation.flight_log import read_flight_log
    from groundstation.replay import Replay

    stop_daemon(stack.daemon)  # closes the log
    logs = sorted((stack.tmp / "logs-operator").glob("*/flight.csv"))
    assert len(logs) == 1, logs
    truth = pd.read_csv(logs[0], low_memory=False)  # the reference, read independently of the replay's reader
    log = read_flight_log(logs[0])
    replay = Replay(log, port=free_port()).start()
    page = stack.browser.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(90_000)
    try:
        page.goto(replay.url)
        readout = page.locator("[data-replay-row]")
        readout.wait_for(timeout=60_000)
        t0 = log.mission_start_s
        assert t0 == truth.time_s[truth.step_index >= 0].iloc[0]
        for mission_t in (3.0, 9.5, 16.25):
            row = truth[truth.time_s <= t0 + mission_t].iloc[-1]
            _go_to(page, readout, f"{mission_t:g}", f"{row.time_s:.6f}")
            for axis in "xyz":
                assert float(readout.get_attribute(f"data-{axis}")) == pytest.approx(row[f"{axis}_m"], abs=1e-6)
            assert replay.vehicle.position == pytest.approx((row.x_m, row.y_m, row.z_m), abs=1e-6)
            if mission_t == 9.5:
                _shot(page, "replay-folded.png")
        # The plots are the logged series: each plotted point is the log's row at that time.
        x, z, z_d = replay.plots["altitude"].data
        times = t0 + np.asarray(x)
        k = np.searchsorted(truth.time_s.to_numpy(), times, side="right") - 1
        assert np.allclose(z, truth.z_m.to_numpy()[k], equal_nan=True)
        assert np.allclose(z_d, truth.sp_z_m.to_numpy()[k], equal_nan=True)
        xf, fold, _ = replay.plots["fold"].data
        assert np.allclose(fold, truth.fold_deg.to_numpy()[np.searchsorted(truth.time_s.to_numpy(), t0 + np.asarray(xf),
                                                                            side="right") - 1], equal_nan=True)
        page.get_by_role("tab", name="Plots").click()
        lo, hi = x[0], x[-1]
        _wait(lambda: (c := _browser_plots(page)) and len(c) == 6 and all(a <= lo and b >= hi and n == len(x) for a, b, n in c),
              30.0, lambda: f"the browser's charts to hold the logged series: {_browser_plots(page)}", poll_s=0.5)
        _shot(page, "replay-plots.png")
        # 8×: log time runs well ahead of the wall clock.
        page.get_by_role("tab", name="Replay").click()
        page.get_by_role("combobox", name="Speed").click()
        page.get_by_role("option", name="8×").click()
        _wait(lambda: replay.clock.speed == 8.0, 10.0, "the speed change")
        _go_to(page, readout, "0", f"{truth[truth.time_s <= t0].time_s.iloc[-1]:.6f}")
        wall0 = time.monotonic()
        page.get_by_role("button", name="Play", exact=True).click()
        _wait(lambda: float(readout.get_attribute("data-t")) > t0 + 8.0, 60.0, "8 s of log played", poll_s=0.2)
        # (The clock's 8× is exact, tests/test_panel_logic.py; the page only shows it as fast as it can draw.)
        print(f"replay: 8 s of log shown in {time.monotonic() - wall0:.1f} s at 8×")
        page.get_by_role("button", name="Pause", exact=True).click()
    finally:
        page.close()
        replay.stop()
