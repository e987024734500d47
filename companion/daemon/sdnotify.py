"""A tiny sd_notify(3) client: tell systemd we are ready, alive, stopping, and what we are doing.

    notifier = Notifier.from_environment()      # disabled no-op when not started by systemd
    ...open the links...
    notifier.ready()                            # Type=notify: the unit becomes "active" now
    every tick: if it is time, notifier.watchdog()   # at notifier.watchdog_interval_s (WatchdogSec/2)
    on SIGTERM: notifier.stopping()

The protocol (systemd's sd_notify(3)): one datagram of newline-separated ``KEY=VALUE``
assignments, sent to the Unix datagram socket named by ``$NOTIFY_SOCKET``. A name starting with
``/`` is a path; one starting with ``@`` is in the abstract namespace (the ``@`` stands for a
leading NUL byte). systemd learns the sender's pid from the kernel (SCM_CREDENTIALS), which is
what ``NotifyAccess=main`` checks, so the datagram carries no identity of its own.

Choices, and why:

* **No clock inside.** The notifier never decides *when* to ping; the daemon's loop does, from
  its own `Clock`, and pings only while it holds its rate. A watchdog thread pinging on its own
  timer would keep a wedged loop looking healthy, which defeats the watchdog.
* **Never raises out.** Telling systemd is advisory; the flight loop must not die because the
  socket vanished (systemd re-exec, a test tearing its socket down). Failures are counted in
  `errors`, the last one kept in `last_error`, and the daemon can log them.
* **Non-blocking socket, `sendto` each time.** A full receive queue gives EAGAIN (counted)
  instead of stalling the real-time loop. Not connecting means the path is looked up again on
  every send, so a socket that disappears and comes back (``systemctl daemon-reexec``) works
  again without any reconnect logic.
* **The socket is opened on the first send**, not in the constructor: constructing a Notifier
  starts nothing (DESIGN.md §4), and a disabled one never opens anything.
* **Threads.** Calls from several threads are safe (a datagram send is atomic), but a counter
  may then miss an increment; there is no lock, so a real-time thread never waits on a
  normal-priority one (Python's locks have no priority inheritance).
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping

__all__ = ["Notifier"]


def _socket_address(name: str) -> bytes | None:
    """The sockaddr_un path for a ``$NOTIFY_SOCKET`` value, or None if it is not one we speak.

    ``/run/systemd/notify`` is a filesystem path; ``@name`` is the abstract name ``\\0name``.
    systemd also knows ``vsock:`` addresses (for virtual machines); a vehicle never sees them.
    """
    if name.startswith("/"):
        return os.fsencode(name)
    if name.startswith("@") and len(name) > 1:
        return b"\0" + os.fsencode(name[1:])
    return None


def _watchdog_interval_s(environ: Mapping[str, str], pid: int) -> float | None:
    """Half the watchdog timeout systemd announced for *this* process, or None.

    systemd sets ``WATCHDOG_USEC`` to WatchdogSec in microseconds and ``WATCHDOG_PID`` to the
    main pid. A child that inherited the environment must not think the watchdog is its job,
    so a ``WATCHDOG_PID`` other than ours (or unparsable) means no watchdog, as in
    sd_watchdog_enabled(3). Pinging at half the timeout is systemd's own advice: one late
    ping never trips it.
    """
    raw_usec = environ.get("WATCHDOG_USEC", "")
    try:
        usec = int(raw_usec)
    except ValueError:
        return None
    if usec <= 0:
        return None
    raw_pid = environ.get("WATCHDOG_PID")
    if raw_pid is not None and raw_pid != "":
        try:
            if int(raw_pid) != pid:
                return None
        except ValueError:
            return None
    return usec / 2.0 / 1e6


def _one_line(text: str) -> str:
    """A newline would end the assignment and start another (``STATUS=x\\nREADY=1``): flatten it."""
    return " ".join(text.replace("\0", " ").splitlines()) if text else ""


class Notifier:
    """Sends sd_notify datagrams to one socket; a disabled Notifier does nothing and succeeds.

    Attributes, all read-only for callers:

    * ``enabled``: systemd asked for notifications (``NOTIFY_SOCKET`` was set).
    * ``watchdog_interval_s``: how often to call `watchdog()` (half of WatchdogSec), or None
      when the unit has no watchdog for this process.
    * ``sent``, ``errors``: datagrams delivered to the socket, and sends that failed.
    * ``last_error``: the reason of the latest failure ("" if none).

    Every send method returns True when the datagram reached the socket (or the Notifier is
    disabled, when there is nothing to do), False when it failed; it never raises.
    """

    __slots__ = ("_name", "_address", "_sock", "watchdog_interval_s", "sent", "errors", "last_error")

    def __init__(self, notify_socket: str | None, watchdog_interval_s: float | None = None) -> None:
        """`notify_socket` is a ``$NOTIFY_SOCKET`` value (None or "": disabled). Opens nothing."""
        self._name = notify_socket or None
        self._address = _socket_address(self._name) if self._name else None
        self._sock: socket.socket | None = None
        # A disabled notifier cannot ping, so it never asks to be pinged.
        self.watchdog_interval_s = watchdog_interval_s if self._name else None
        self.sent = 0
        self.errors = 0
        self.last_error = ""

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] = os.environ) -> Notifier:
        """The Notifier systemd set up for this process: NOTIFY_SOCKET, WATCHDOG_USEC, WATCHDOG_PID.

        Without NOTIFY_SOCKET (started from a shell, by the simulator, in a test) the result is
        disabled: every call is a no-op that returns True, and `watchdog_interval_s` is None.
        The environment is read, never changed.
        """
        name = environ.get("NOTIFY_SOCKET") or None
        return cls(name, _watchdog_interval_s(environ, os.getpid()) if name else None)

    @property
    def enabled(self) -> bool:
        """True when systemd expects notifications from us."""
        return self._name is not None

    # --- the messages the daemon sends -----------------------------------------------------

    def ready(self, status: str | None = None) -> bool:
        """``READY=1``: start-up is finished (links open); a Type=notify unit becomes active."""
        return self.notify("READY=1" if status is None else f"READY=1\nSTATUS={_one_line(status)}")

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the loop is alive. Call it every `watchdog_interval_s` from the loop."""
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1``: shutdown has begun (on SIGTERM, before disarming and closing logs)."""
        return self.notify("STOPPING=1" if status is None else f"STOPPING=1\nSTATUS={_one_line(status)}")

    def status(self, text: str) -> bool:
        """``STATUS=text``: one line shown by ``systemctl status`` (newlines become spaces)."""
        return self.notify(f"STATUS={_one_line(text)}")

    # --- the transport -----------------------------------------------------------------------

    def notify(self, message: str) -> bool:
        """Send one raw sd_notify message (newline-separated assignments). Never raises."""
        if self._name is None:
            return True
        if self._address is None:
            return self._failed(f"unsupported NOTIFY_SOCKET {self._name!r} (need a /path or an @abstract name)")
        try:
            sock = self._sock
            if sock is None:
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)  # close-on-exec by default
                sock.setblocking(False)
                self._sock = sock
            sock.sendto(message.encode("utf-8"), self._address)
        except OSError as exc:
            return self._failed(f"{self._name}: {exc.strerror or exc}")
        self.sent += 1
        return True

    def close(self) -> None:
        """Close the socket, if one was opened. A later send opens a new one."""
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    def _failed(self, reason: str) -> bool:
        self.errors += 1
        self.last_error = reason
        return False

    def __repr__(self) -> str:
        return (f"Notifier(socket={self._name!r}, watchdog_interval_s={self.watchdog_interval_s!r}, "
                f"sent={self.sent}, errors={self.errors})")
