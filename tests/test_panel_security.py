"""The panel is secure by default (issue 16, item 4), against real vehicles and a real browser.

Two real daemons (sim1, sim2, on bare pseudo-terminals: alive on Zenoh, disarmed, refusing what
needs sensors) and the panel in this process, bound to 0.0.0.0 (every interface: off loopback).

- Without the credential nothing but the login page is served, over HTTP or websocket; a
  websocket from a foreign Origin (a raw client sending ``Origin: http://evil.example``) is refused
  even with the credential; with it, the upgrade is accepted. On loopback, the Origin and the
  Host are checked too (`mq-gcs panel` on 127.0.0.1 and on 0.0.0.0 prints where it listens).
- Two browser contexts logged in as operators, one on sim1, one on sim2: each command reaches only
  its own vehicle (the vehicle's own "hold refused" event says which got it); the kill dialog asked
  about sim1 kills sim1 even after the selection changed under it; every command is logged with
  its client id and address.
- An observer (the read-only token) has no command controls, and a command from it is refused,
  never sent (the vehicle hears nothing).
"""

from __future__ import annotations

import os
import select
import subprocess
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import pytest

from groundstation.fleet import Fleet, FleetConfig
from groundstation.panel_access import COOKIE, make_policy
from tests.helpers import ahead_of_load, restore, BIN, DEPLOY, ROOT, BarePty, daemon_config, free_port, start_daemon, stop_daemon, zenoh_peer

playwright = pytest.importorskip("playwright.sync_api", reason="pip install playwright (make test installs it)")
websockets_sync = pytest.importorskip("websockets.sync.client")
pytestmark = pytest.mark.realtime  # on the wall clock: make test runs these alone

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-dev-shm-usage"]
VISER_PROTOCOL = "viser-v" + __import__("viser").__version__


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *args, **kwargs):
        return None


def _get(url: str, headers: dict | None = None) -> tuple[int, dict, bytes]:
    """(status, headers, body) of one GET, redirects not followed."""
    opener = urllib.request.build_opener(_NoRedirect)
    try:
        with opener.open(urllib.request.Request(url, headers=headers or {}), timeout=30) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def _ws_status(url: str, origin: str | None, cookie: str = "", host: str | None = None) -> int:
    """The HTTP status of a raw websocket upgrade (101 when accepted)."""
    from websockets.exceptions import InvalidStatus

    headers = {"Cookie": cookie} if cookie else {}
    if host is not None:
        headers["Host"] = host
    try:
        with websockets_sync.connect(url, origin=origin, additional_headers=headers, subprotocols=[VISER_PROTOCOL],
                                     open_timeout=30, close_timeout=5) as ws:
            assert ws.subprotocol == VISER_PROTOCOL
            return 101
    except InvalidStatus as exc:
        return exc.response.status_code


class ReadPty(BarePty):
    """A pseudo-terminal whose far end is read and thrown away: the daemon's writes to its Arduino never
    block or time out (a bare pty fills up, and a daemon printing a write timeout every tick fills its
    stderr pipe and stops), and it stays disarmed (no IMU, no mocap)."""

    def __init__(self) -> None:
        super().__init__()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._drain, name="pty-drain", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while not self._done.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.2)
            if ready:
                try:
                    os.read(self.master, 65536)
                except OSError:
                    return

    def stop(self) -> None:
        self._done.set()
        self._thread.join(timeout=5.0)
        super().stop()


def _wait(predicate, timeout_s: float, what: str, poll_s: float = 0.05) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out after {timeout_s:g} s waiting for {what}"
        time.sleep(poll_s)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    from groundstation.panel import Panel

    if not CHROMIUM.exists():
        pytest.fail("Debian chromium is missing: `make test` installs it (apt-get install chromium)")
    tmp = tmp_path_factory.mktemp("panel-security")
    links, daemons, endpoints = [ReadPty(), ReadPty()], [], []
    fleet = panel = pw = browser = None
    priorities: dict[int, int] = {}
    lines: list[str] = []
    try:
        for vid, link in zip(("sim1", "sim2"), links):
            port = free_port()
            endpoints.append(f"tcp/127.0.0.1:{port}")
            daemons.append(start_daemon(daemon_config(tmp, vid, clock="wall", vehicle_id=vid, zenoh=zenoh_peer(port)), link))
        fleet = Fleet(FleetConfig(connect=tuple(endpoints), heartbeat_hz=5.0)).open()
        assert fleet.wait_for_vehicle("sim1", 30.0) and fleet.wait_for_vehicle("sim2", 30.0)
        panel = Panel(fleet, DEPLOY / "missions", host="0.0.0.0", port=free_port(), access=make_policy("0.0.0.0"),
                      log=lines.append).start()
        pw = playwright.sync_playwright().start()
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        priorities = ahead_of_load()
        base = f"http://127.0.0.1:{panel.port}"
        yield SimpleNamespace(fleet=fleet, panel=panel, browser=browser, base=base, ws=f"ws://127.0.0.1:{panel.port}/",
                              lines=lines, daemons=daemons)
    finally:
        if browser is not None:
            browser.close()
        restore(priorities)
        if pw is not None:
            pw.stop()
        if panel is not None:
            panel.stop()
        if fleet is not None:
            fleet.close()
        for d in daemons:
            stop_daemon(d)
        for link in links:
            link.stop()


def _session_cookie(stack, token: str) -> str:
    status, headers, _ = _get(f"{stack.base}/?token={token}")
    assert status == 303 and headers["Location"] == "/"
    cookie = headers["Set-Cookie"]
    assert "HttpOnly" in cookie and "SameSite=Lax" in cookie
    return cookie.split(";")[0]


# --- off loopback: the credential and the Origin -----------------------------------------------------------


def test_off_loopback_nothing_but_the_login_is_served_without_the_credential(stack):
    status, _, body = _get(f"{stack.base}/")
    assert status == 401 and b"needs its token" in body and b"viser" not in body.lower()
    status, _, body = _get(f"{stack.base}/index.html")
    assert status == 401 and b"<form" in body
    status, _, body = _get(f"{stack.base}/?token=not-the-token-at-all")
    assert status == 401 and b"Wrong token" in body
    assert any("refused 127.0.0.1:" in line and "wrong token" in line for line in stack.lines)
    # A websocket without a session: refused, from the right Origin too.
    assert _ws_status(stack.ws, origin=stack.base) == 401
    # The operator's token: a session cookie, then the viewer's page.
    cookie = _session_cookie(stack, stack.panel.access.operator_token)
    status, _, body = _get(f"{stack.base}/", {"Cookie": cookie})
    assert status == 200 and b"viser" in body.lower()
    # A cookie of another value is no session.
    assert _get(f"{stack.base}/", {"Cookie": f"{COOKIE}=guess"})[0] == 401


def test_a_foreign_origin_is_refused_even_with_the_credential(stack):
    cookie = _session_cookie(stack, stack.panel.access.operator_token)
    assert _ws_status(stack.ws, origin="http://evil.example", cookie=cookie) == 403
    assert _ws_status(stack.ws, origin=None, cookie=cookie) == 403  # no Origin: not a page of this panel
    assert any("Origin http://evil.example is not this panel's" in line for line in stack.lines)
    assert _ws_status(stack.ws, origin=stack.base, cookie=cookie) == 101  # the panel's own page: accepted


def test_a_connection_straight_to_the_viewer_backend_gets_no_panel(stack):
    """Viser's own port (loopback, behind the front) is no way around it: such a browser is dropped."""
    backend = stack.panel.server.get_port()
    n = len(stack.panel.views)
    page = stack.browser.new_page()
    try:
        page.goto(f"http://127.0.0.1:{backend}/")
        _wait(lambda: any("did not come through the panel's front" in line for line in stack.lines), 60.0,
              "the panel to drop the backend client")
        assert len(stack.panel.views) == n
        assert page.get_by_role("button", name="Arm", exact=True).count() == 0
    finally:
        page.close()


# --- per-browser state, bound confirmations, the command log ----------------------------------------------------


def _operator_page(stack, vid: str):
    context = stack.browser.new_context(viewport={"width": 1100, "height": 760})
    page = context.new_page()
    page.set_default_timeout(60_000)
    page.goto(f"{stack.base}/?token={stack.panel.access.operator_token}")
    page.get_by_text("Vehicles alive: sim1, sim2").wait_for(timeout=60_000)
    page.get_by_role("combobox", name="Vehicle").click()
    page.get_by_role("option", name=vid, exact=True).click()
    page.get_by_text(f"{vid}: not ready").first.wait_for(timeout=30_000)  # this browser's checklist follows its choice
    return context, page


def _view_of(stack, vid: str, exclude=()):
    """The panel's one operator view whose selection is ``vid`` (not one in ``exclude``)."""
    found = []

    def one() -> bool:
        found[:] = [v for v in stack.panel.view_list() if v.selected == vid and v not in exclude and not v.observer]
        return len(found) == 1

    _wait(one, 30.0, f"one operator view on {vid}")
    return found[0]


def _holds(fleet, vid: str) -> int:
    return sum(1 for e in fleet.events(vid) if e.text.startswith("hold refused"))


def test_two_browsers_each_command_only_their_own_vehicle(stack):
    fleet, panel = stack.fleet, stack.panel
    ctx_a, a = _operator_page(stack, "sim1")
    ctx_b, b = _operator_page(stack, "sim2")
    try:
        view_a = _view_of(stack, "sim1")
        view_b = _view_of(stack, "sim2", exclude=(view_a,))
        assert view_a.who.client_id != view_b.who.client_id
        before = (_holds(fleet, "sim1"), _holds(fleet, "sim2"))
        # A's Hold goes to sim1, and only there (the vehicle's own refusal event says who heard it).
        a.get_by_role("button", name="Hold", exact=True).click()
        a.locator("[data-feedback=flight][data-state=refused]", has_text="sim1: Hold").wait_for(timeout=30_000)
        _wait(lambda: _holds(fleet, "sim1") == before[0] + 1, 30.0,
              f"sim1's 'hold refused' event ({[e.text for e in fleet.events('sim1')]}, {list(panel.command_log)})")
        # B's Hold goes to sim2.
        b.get_by_role("button", name="Hold", exact=True).click()
        b.locator("[data-feedback=flight][data-state=refused]", has_text="sim2: Hold").wait_for(timeout=30_000)
        _wait(lambda: _holds(fleet, "sim2") == before[1] + 1, 30.0, "sim2's 'hold refused' event")
        assert _holds(fleet, "sim1") == before[0] + 1  # A's vehicle heard one hold: its own
        assert view_a.selected == "sim1" and view_b.selected == "sim2"  # neither changed the other's selection
        # Every command logged with its client.
        holds = [r for r in panel.command_log if r.command == "hold"]
        assert [(r.vehicle_id, r.client.client_id) for r in holds[-2:]] == [("sim1", view_a.who.client_id),
                                                                             ("sim2", view_b.who.client_id)]
        assert all(r.client.address.startswith("127.0.0.1:") and r.client.role == "operator" for r in holds[-2:])
        assert any(f"command hold to sim1 from client {view_a.who.client_id} (127.0.0.1:" in line for line in stack.lines)

        # A asks "Kill sim1?"; the selection under it changes (B's, then A's own); A confirms: sim1 is killed.
        a.get_by_role("button", name="Kill", exact=True).click()
        a.get_by_text("Kill sim1?").wait_for(timeout=30_000)
        b.get_by_role("combobox", name="Vehicle").click()
        b.get_by_role("option", name="sim1", exact=True).click()
        _wait(lambda: view_b.selected == "sim1", 30.0, "B's selection")
        view_a.select("sim2")  # anything else changing A's selection while the dialog is open
        assert view_a.selected == "sim2"
        n = len(panel.command_log)
        a.get_by_role("button", name="Kill motors now").click()
        _wait(lambda: any(r.command == "kill" for r in list(panel.command_log)[n:]), 30.0, "the kill to be sent")
        kills = [r for r in list(panel.command_log)[n:] if r.command == "kill"]
        assert [(r.vehicle_id, r.client.client_id, r.accepted) for r in kills] == [("sim1", view_a.who.client_id, True)]
        a.locator("[data-feedback=kill][data-state=accepted]", has_text="sim1: Kill").wait_for(timeout=30_000)
    finally:
        ctx_a.close()
        ctx_b.close()


# --- the observer ----------------------------------------------------------------------------------------------


def test_an_observer_sees_the_vehicles_and_cannot_command(stack):
    fleet, panel = stack.fleet, stack.panel
    context = stack.browser.new_context(viewport={"width": 1100, "height": 760})
    page = context.new_page()
    page.set_default_timeout(60_000)
    try:
        page.goto(f"{stack.base}/?token={panel.access.observer_token}")
        page.get_by_text("Vehicles alive: sim1, sim2").wait_for(timeout=60_000)
        page.get_by_text("read-only").first.wait_for(timeout=30_000)
        page.get_by_text("sim1: not ready").first.wait_for(timeout=30_000)  # the checklist, as an operator sees it
        for name in ("Arm", "Disarm", "Take off", "Hold", "Land", "Kill", "Fold to slider", "Grasp"):
            assert page.get_by_role("button", name=name, exact=True).count() == 0, name
        page.get_by_role("tab", name="Mission").click()
        page.get_by_text("Planned path").first.wait_for(timeout=30_000)
        for name in ("Start", "Pause", "Abort"):
            assert page.get_by_role("button", name=name, exact=True).count() == 0, name
        observer = [v for v in panel.view_list() if v.observer]
        assert len(observer) == 1 and observer[0].who.role == "observer"
        # A command that reaches the observer's view anyway (a crafted message) is refused, not sent.
        before, n = _holds(fleet, "sim1"), len(panel.command_log)
        observer[0]._send("flight", "Hold", "hold")
        observer[0]._confirm_kill(None)
        records = list(panel.command_log)[n:]
        assert [(r.command, r.accepted, r.client.role) for r in records] == [("hold", False, "observer"),
                                                                               ("kill", False, "observer")]
        assert "read-only" in records[0].reasons[0]
        time.sleep(1.0)  # had it been sent, sim1's refusal event would be here by now (answers take ~10 ms)
        assert _holds(fleet, "sim1") == before
        assert page.get_by_text("Kill sim1?").count() == 0
    finally:
        context.close()


# --- `mq-gcs panel`: where it listens, and loopback ----------------------------------------------------------------


class PanelCli:
    """`mq-gcs panel ARGS` (its Zenoh pointed at nothing); a thread collects what it prints."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen([str(BIN / "mq-gcs"), "panel", "--connect", f"tcp/127.0.0.1:{free_port()}", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stdout.readline, "")), daemon=True)
        self._reader.start()

    @property
    def text(self) -> str:
        return "".join(list(self.lines))

    def wait_for(self, what: str, timeout_s: float = 60.0) -> None:
        _wait(lambda: what in self.text or self.proc.poll() is not None, timeout_s, f"{what!r} from mq-gcs panel")
        assert what in self.text, self.text

    def end(self) -> str:
        """SIGTERM; everything it printed."""
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=20)
        self._reader.join(timeout=10)
        return self.text


def test_mq_gcs_panel_on_every_interface_says_so_and_prints_the_tokens():
    port = free_port()
    cli = PanelCli("--host", "0.0.0.0", "--port", str(port))
    try:
        cli.wait_for("observer login:")
        status = _get(f"http://127.0.0.1:{port}/")[0]
    finally:
        text = cli.end()
    assert f"listening on 0.0.0.0:{port} (every interface); token required" in text, text
    assert "http://127.0.0.1" not in text  # it does not claim to be loopback only
    logins = [line for line in text.splitlines() if " login: " in line]
    assert len(logins) == 2 and "operator login: http://" in logins[0] and f":{port}/?token=" in logins[0], text
    assert "observer login: " in logins[1]
    assert status == 401


def test_mq_gcs_panel_on_loopback_checks_origin_and_host_and_refuses_a_short_token():
    port = free_port()
    cli = PanelCli("--port", str(port))
    try:
        cli.wait_for("panel at")
        assert f"listening on 127.0.0.1:{port}; loopback, no token" in cli.text, cli.text
        url = f"ws://127.0.0.1:{port}/"
        assert _ws_status(url, origin="http://evil.example") == 403
        assert _ws_status(url, origin="http://evil.example:8080", host="evil.example:8080") == 403  # DNS rebinding
        assert _get(f"http://127.0.0.1:{port}/", {"Host": "evil.example"})[0] == 403
        assert _ws_status(url, origin=f"http://127.0.0.1:{port}") == 101
        assert _get(f"http://127.0.0.1:{port}/")[0] == 200
    finally:
        text = cli.end()
    assert "Origin http://evil.example is not this panel's" in text
    bad = subprocess.run([str(BIN / "mq-gcs"), "panel", "--host", "0.0.0.0", "--token", "short"], capture_output=True,
                         text=True, cwd=ROOT, timeout=60)
    assert bad.returncode == 2 and "operator token is 5 characters; use at least 12" in bad.stderr
