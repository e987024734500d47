"""The panel's front door: the only socket a browser reaches, in front of Viser, in the same process.

Viser 1.1 has no authentication, no Origin check and no hook to add them (its HTTP and websocket
server is a closure over ``websockets.serve``). So the panel runs Viser on a free loopback port and
puts this front on the address the operator asked for. For each request the front applies
panel_access.decide(): it serves the login page, starts a session, refuses (401/403 with the
reason, printed with the peer's address), or passes the request on: a page or asset is fetched from
Viser and returned, a websocket is opened to Viser and the two are joined message by message.

The front remembers, for every websocket it joins, the local port of its own connection to Viser
with the browser's address and role (``client_for(port)``): the panel looks a Viser client up by
that port, so it knows who sent each command and which controls that browser may have. A
connection to Viser that did not come through the front has no entry, and the panel drops it.

Built on ``websockets`` (the library Viser itself serves with); it runs its own asyncio loop on
one thread. ``start()`` raises ``FrontError`` when it cannot listen; ``stop()`` closes everything.
"""

from __future__ import annotations

import asyncio
import http
import socket
import threading
from dataclasses import dataclass

from groundstation.panel_access import COOKIE, AccessPolicy, Decision, Request, decide, login_page

MAX_MESSAGE = 50 * 1024 * 1024  # as Viser's own server
BACKEND_TIMEOUT_S = 20.0


class FrontError(RuntimeError):
    """The front cannot listen (address in use, not an address of this machine, ...)."""


@dataclass(frozen=True, slots=True)
class FrontClient:
    """One browser's websocket as the front admitted it."""

    number: int  # the front's own count, in order of admission
    address: str  # the browser's "address:port" as the front saw it
    role: str  # panel_access.OPERATOR or OBSERVER


class PanelFront:
    """Listens on ``host:port`` (0 picks a free port) and forwards what ``policy`` admits to Viser on
    ``127.0.0.1:backend_port``."""

    def __init__(self, policy: AccessPolicy, host: str, port: int, backend_port: int, log=print) -> None:
        self.policy, self.host, self.port, self.backend_port = policy, host, port, backend_port
        self.log = log
        self.bound: list[tuple[str, int]] = []  # the addresses really listened on
        self.refusals = 0
        self._clients: dict[int, FrontClient] = {}  # local port of our connection to Viser → the browser
        self._lock = threading.Lock()
        self._count = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    # --- life --------------------------------------------------------------------------------------

    def start(self) -> "PanelFront":
        ready = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(ready,), name="panel-front", daemon=True)
        self._thread.start()
        if not ready.wait(30.0):
            raise FrontError(f"the panel's front did not come up on {self.host}:{self.port} within 30 s")
        if self._error is not None:
            raise FrontError(f"cannot listen on {self.host}:{self.port}: {self._error}") from self._error
        return self

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    def client_for(self, backend_peer_port: int) -> FrontClient | None:
        """The browser behind the front's connection to Viser from local port ``backend_peer_port``."""
        with self._lock:
            return self._clients.get(backend_peer_port)

    def _run(self, ready: threading.Event) -> None:
        self._loop = asyncio.new_event_loop()
        try:
            self._loop.run_until_complete(self._serve(ready))
        except BaseException as exc:  # reported by start()
            self._error = exc
            ready.set()
        finally:
            self._loop.close()

    async def _serve(self, ready: threading.Event) -> None:
        import websockets.asyncio.server as wss

        self._stop = asyncio.Event()
        async with wss.serve(self._join, self.host, self.port, process_request=self._gate, max_size=MAX_MESSAGE,
                             compression=None, select_subprotocol=_first_viser_subprotocol) as server:
            self.bound = [s.getsockname()[:2] for s in server.sockets]
            self.port = self.bound[0][1]
            ready.set()
            await self._stop.wait()

    # --- HTTP: the gate ------------------------------------------------------------------------------

    async def _gate(self, connection, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        peer = _peer(connection)
        req = Request(request.path, tuple((k.lower(), v) for k, v in request.headers.raw_items()), peer)
        d: Decision = decide(self.policy, req)
        if d.action == "pass":
            if req.is_upgrade:
                connection.panel_role = d.role  # read by _join
                return None
            return await self._fetch(request)
        if d.action == "session":
            headers = Headers([("Location", "/"), ("Set-Cookie", f"{COOKIE}={d.cookie}; HttpOnly; SameSite=Lax; Path=/"),
                               ("Content-Length", "0"), ("Cache-Control", "no-store")])
            self.log(f"mq-gcs panel: {peer} logged in as {d.role}")
            return Response(http.HTTPStatus.SEE_OTHER, "See Other", headers, b"")
        if d.action == "login":
            if d.reason:
                self.refusals += 1
                self.log(f"mq-gcs panel: refused {peer}: {d.reason}")
            body = login_page("Wrong token." if d.reason else "").encode()
            return Response(http.HTTPStatus.UNAUTHORIZED, "Unauthorized",
                            Headers([("Content-Type", "text/html; charset=utf-8"), ("Content-Length", str(len(body))),
                                     ("Cache-Control", "no-store")]), body)
        self.refusals += 1
        self.log(f"mq-gcs panel: refused {peer} {request.path.split('?')[0]!r}: {d.reason}")
        body = (d.reason + "\n").encode()
        return Response(http.HTTPStatus(d.status), http.HTTPStatus(d.status).phrase,
                        Headers([("Content-Type", "text/plain; charset=utf-8"), ("Content-Length", str(len(body)))]), body)

    async def _fetch(self, request):
        """The page or asset from Viser (one GET, the connection closed after it)."""
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        reader, writer = await asyncio.wait_for(asyncio.open_connection("127.0.0.1", self.backend_port), BACKEND_TIMEOUT_S)
        try:
            gzip = "gzip" if "gzip" in request.headers.get("Accept-Encoding", "") else "identity"
            writer.write(f"GET {request.path} HTTP/1.1\r\nHost: 127.0.0.1:{self.backend_port}\r\n"
                         f"Accept-Encoding: {gzip}\r\nConnection: close\r\n\r\n".encode("latin-1"))
            await writer.drain()
            raw = await asyncio.wait_for(reader.read(), BACKEND_TIMEOUT_S)
        finally:
            writer.close()
        head, _, body = raw.partition(b"\r\n\r\n")
        lines = head.decode("latin-1").split("\r\n")
        status = int(lines[0].split()[1])
        keep = ("content-type", "content-encoding")
        headers = [(k.strip(), v.strip()) for k, _, v in (line.partition(":") for line in lines[1:]) if k.strip().lower() in keep]
        headers += [("Content-Length", str(len(body))), ("Cache-Control", "no-store"), ("X-Frame-Options", "DENY")]
        return Response(http.HTTPStatus(status), http.HTTPStatus(status).phrase, Headers(headers), body)

    # --- websockets: joined to Viser -------------------------------------------------------------------

    async def _join(self, browser) -> None:
        import websockets
        import websockets.asyncio.client as wsc

        peer, role = _peer(browser), getattr(browser, "panel_role", "")
        if not role:  # cannot happen: the gate admitted it
            await browser.close(1008, "not admitted")
            return
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        try:
            await asyncio.wait_for(loop.sock_connect(sock, ("127.0.0.1", self.backend_port)), BACKEND_TIMEOUT_S)
        except (OSError, asyncio.TimeoutError) as exc:
            sock.close()
            self.log(f"mq-gcs panel: cannot reach the viewer for {peer}: {exc!r}")
            await browser.close(1011, "panel backend unavailable")
            return
        local_port = sock.getsockname()[1]
        with self._lock:
            self._count += 1
            self._clients[local_port] = FrontClient(self._count, peer, role)
        try:
            protocols = [browser.subprotocol] if browser.subprotocol else None
            async with wsc.connect(f"ws://127.0.0.1:{self.backend_port}/", sock=sock, subprotocols=protocols,
                                   max_size=MAX_MESSAGE, compression=None, open_timeout=BACKEND_TIMEOUT_S,
                                   ping_interval=None) as viewer:
                await _pipe(browser, viewer)
        except (OSError, websockets.exceptions.WebSocketException, asyncio.TimeoutError) as exc:
            self.log(f"mq-gcs panel: the viewer connection of {peer} failed: {exc!r}")
        finally:
            with self._lock:
                self._clients.pop(local_port, None)
            await browser.close()


async def _pipe(a, b) -> None:
    """Copy messages both ways until either side closes; then close the other with its code."""
    import websockets

    async def copy(src, dst) -> None:
        try:
            async for message in src:
                await dst.send(message)
        except websockets.exceptions.ConnectionClosed:
            pass
        code = src.close_code or 1000
        await dst.close(code if code not in (1005, 1006, 1015) else 1000, src.close_reason or "")

    tasks = [asyncio.create_task(copy(a, b)), asyncio.create_task(copy(b, a))]
    done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    for t in pending:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


def _first_viser_subprotocol(_connection, subprotocols):
    return next((p for p in subprotocols if p.startswith("viser-v")), None)


def _peer(connection) -> str:
    addr = connection.remote_address
    if not addr:
        return "unknown"
    host, port = addr[0], addr[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
