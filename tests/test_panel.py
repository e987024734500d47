"""The panel in a real browser: headless Chromium (Debian's) driven by Playwright.

The page loads, the simulated vehicle appears, its controls work (arm; a refusal shows the
vehicle's reason beside the control; kill asks first), the mission chooser's Start for traverse-gap
makes the simulated vehicle pass the gap (the simulator's truth log says so), and the 3D
canvas is drawn (a screenshot, kept under artifacts/, that is not blank).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pandas as pd
import pytest

from groundstation.fleet import Fleet, FleetConfig
from sim_bridge.worldfile import load_world
from tests.helpers import ahead_of_load, restore, BIN, DEPLOY, ROOT, Sim, daemon_config, free_port, start_daemon, stop_daemon, zenoh_peer

playwright = pytest.importorskip("playwright.sync_api", reason="pip install playwright (make test installs it)")
pytestmark = pytest.mark.realtime  # on the wall clock: make test runs these alone

CHROMIUM = Path("/usr/bin/chromium")
# Playwright cannot download its own browser on this machine class (Debian's chromium is used); these flags let SwiftShader draw WebGL.
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-dev-shm-usage"]
ARTIFACTS = ROOT / "artifacts" / "panel"


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    if not CHROMIUM.exists():
        pytest.fail("Debian chromium is missing: `make test` installs it (apt-get install chromium)")
    tmp = tmp_path_factory.mktemp("panel")
    zport, http = free_port(), free_port()
    sim = Sim(tmp, "traverse-gap", duration_s=600.0)
    daemon = start_daemon(daemon_config(tmp, "panel", zenoh=zenoh_peer(zport)), sim)
    panel = subprocess.Popen([str(BIN / "mq-gcs"), "panel", "--port", str(http), "--connect", f"tcp/127.0.0.1:{zport}",
                              "--missions", str(DEPLOY / "missions")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True, cwd=ROOT)
    fleet = Fleet(FleetConfig(connect=(f"tcp/127.0.0.1:{zport}",), history_s=600.0)).open()
    try:
        line = ""
        while "panel at" not in line:
            line = panel.stdout.readline()
            assert line, "the panel exited"
        yield dict(url=f"http://127.0.0.1:{http}", sim=sim, fleet=fleet, tmp=tmp)
    finally:
        fleet.close()
        panel.terminate()
        panel.communicate(timeout=20)
        stop_daemon(daemon)
        sim.stop()


def _canvas_is_drawn(png: Path) -> tuple[bool, float]:
    import matplotlib.image as mpimg

    image = mpimg.imread(str(png))[..., :3]
    spread = float(image.reshape(-1, 3).std(axis=0).max())
    return spread > 0.05, spread


def test_the_panel_flies_traverse_gap_from_the_mission_chooser(stack):
    from playwright.sync_api import expect, sync_playwright

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    fleet = stack["fleet"]
    assert fleet.wait_for_vehicle("sim1", 30.0)
    assert fleet.wait_for(lambda: fleet.latest("sim1").estimate_converged, 60.0)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        priorities = ahead_of_load()
        try:
            page = browser.new_page(viewport={"width": 1100, "height": 720})
            page.goto(stack["url"])
            page.get_by_text("Vehicles alive: sim1").wait_for(timeout=60_000)  # the vehicle appears
            page.get_by_text("mode disarmed").first.wait_for(timeout=30_000)  # with its live status
            # Controls, on the ground: arm; a refused command shows the vehicle's reason; kill asks first.
            expect(page.get_by_role("button", name="Arm", exact=True)).to_be_enabled(timeout=90_000)  # all green
            page.get_by_role("button", name="Arm", exact=True).click(timeout=60_000)
            armed = fleet.wait_for(lambda: fleet.latest("sim1").mode == "idle", 30.0)
            # Armed, Arm is disabled (the vehicle would refuse it); a refused Hold says why beside its buttons.
            expect(page.get_by_role("button", name="Arm", exact=True)).to_be_disabled(timeout=10_000)
            page.get_by_role("button", name="Hold", exact=True).click()
            page.locator("[data-feedback=flight][data-state=refused]", has_text="on the ground").wait_for(timeout=10_000)
            page.get_by_text("sim1: hold refused").wait_for(timeout=10_000)
            page.get_by_role("button", name="Kill", exact=True).click()
            page.get_by_text("Kill sim1?").wait_for(timeout=10_000)
            page.get_by_role("button", name="Cancel").click()
            count = fleet.view("sim1").telemetry_count
            assert fleet.wait_for(lambda: fleet.view("sim1").telemetry_count > count + 25, 30.0)
            still_armed = fleet.latest("sim1").armed
            page.get_by_role("button", name="Kill", exact=True).click()
            page.get_by_role("button", name="Kill motors now").click()
            killed = fleet.wait_for(lambda: fleet.latest("sim1").mode == "disarmed", 30.0)
            page.get_by_role("tab", name="Mission").click()
            page.get_by_role("combobox", name="Mission file").click()
            page.get_by_role("option", name="traverse-gap.yaml").click()
            page.get_by_text("traverse-gap — Paper").wait_for(timeout=10_000)
            page.get_by_role("button", name="Start").click()
            done = fleet.wait_for(lambda: any(e.result in ("completed", "aborted", "landed") for e in fleet.events("sim1")),
                                  240.0, poll_s=0.2)
            page.get_by_text("completed").first.wait_for(timeout=20_000)  # the panel shows the result
            canvas = ARTIFACTS / "traverse-gap-canvas.png"
            page.locator("canvas").first.screenshot(path=str(canvas))
            page.screenshot(path=str(ARTIFACTS / "traverse-gap-page.png"))
        finally:
            browser.close()
            restore(priorities)
    assert done
    assert armed and still_armed and killed  # cancel changed nothing; the confirmed kill stopped the motors
    results = [e.result for e in fleet.events("sim1") if e.result and e.result != "started"]
    assert results == ["completed"], [e.text for e in fleet.events("sim1")]
    drawn, spread = _canvas_is_drawn(canvas)
    assert drawn, f"the 3D canvas looks blank (colour spread {spread:.3f})"
    # The simulated vehicle passed the gap: its true centre went from before the wall to beyond it,
    # inside the opening, with the arms folded at the wall.
    wall = load_world(str(DEPLOY / "worlds" / "traverse-gap.toml")).wall[0]
    truth = pd.read_csv(stack["sim"].truth)
    gx, gy, gz = wall.gap_centre_m
    assert truth.x_m.iloc[0] < gx - 0.3 and truth.x_m.max() > gx + 0.3
    at_wall = truth[(truth.x_m > gx - wall.thickness_m) & (truth.x_m < gx + wall.thickness_m)]
    assert len(at_wall) > 0
    assert (at_wall.y_m - gy).abs().max() < wall.gap_width_m / 2.0
    assert at_wall.fold_deg.min() > 60.0
    assert (at_wall.z_m - gz).abs().max() < 0.2
