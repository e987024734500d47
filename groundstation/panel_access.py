"""Who may use the browser panel: the pure rules the panel's front (panel_front.py) applies.

The panel is a command link (it arms, kills and flies vehicles), so it is guarded like one:

- **Loopback unless told otherwise.** Bound to a loopback address, the panel serves only requests
  whose ``Host`` is a loopback name (``127.0.0.1``, ``localhost``, ``[::1]``) or the host of an
  ``--allow-origin`` (a reverse proxy that keeps ``Host``): a web page on another site cannot
  reach it through DNS rebinding. No credential is needed there (give one to require it).
- **A credential off loopback.** Bound to any other address the panel serves nothing but its login
  page until the browser presents the operator's or the observer's token (``/login?token=…``, or the
  ``?token=…`` URL printed at start); it then holds a session cookie (HttpOnly, SameSite=Lax).
- **The Origin of every websocket upgrade** must be this panel's own (``http://`` or ``https://``
  plus the request's ``Host``) or one given with ``--allow-origin`` (a reverse proxy's): a page of
  another site open in the operator's browser cannot drive the panel with the operator's cookie.
- **Roles.** ``operator`` may command; ``observer`` sees everything and commands nothing.

``decide(policy, request)`` is the whole decision for one HTTP request; it does no I/O.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

OPERATOR, OBSERVER = "operator", "observer"
ROLES = (OPERATOR, OBSERVER)
COOKIE = "mq_panel_session"
LOOPBACK_NAMES = ("localhost",)
MIN_TOKEN_CHARS = 12


class AccessError(ValueError):
    """A panel access setting that cannot be used (what, and why)."""


def is_loopback(host: str) -> bool:
    """True for a loopback address or ``localhost`` (an empty host or 0.0.0.0 is every interface: False)."""
    h = host.strip().strip("[]").lower()
    if h in LOOPBACK_NAMES or h.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def host_name(host_header: str) -> str:
    """The name part of a ``Host`` header (``[::1]:8080`` → ``::1``, ``a.b:80`` → ``a.b``)."""
    h = host_header.strip()
    if h.startswith("["):
        return h[1:h.find("]")] if "]" in h else h[1:]
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


@dataclass(frozen=True, slots=True)
class AccessPolicy:
    """How the panel's front admits requests.

    ``operator_token`` / ``observer_token``: the credentials ("" = none of that kind).
    ``require_credential``: every request but the login needs a session (always true off loopback).
    ``loopback_only``: the panel listens on loopback, so every ``Host`` must be a loopback name.
    ``observer_only``: everyone is an observer, whatever credential they hold (``--observer``).
    ``allowed_origins``: further websocket Origins accepted (e.g. ``https://panel.lab``).
    ``operator_session`` / ``observer_session``: the cookie values the login hands out (random per process).
    """

    operator_token: str
    observer_token: str
    require_credential: bool
    loopback_only: bool
    observer_only: bool
    allowed_origins: tuple[str, ...]
    operator_session: str
    observer_session: str

    def __post_init__(self) -> None:
        for kind, token in (("operator", self.operator_token), ("observer", self.observer_token)):
            if token and len(token) < MIN_TOKEN_CHARS:
                raise AccessError(f"the panel's {kind} token is {len(token)} characters; use at least {MIN_TOKEN_CHARS}")
        if self.operator_token and self.operator_token == self.observer_token:
            raise AccessError("the panel's operator and observer tokens are the same: an observer could command")
        if self.require_credential and not (self.operator_token or self.observer_token):
            raise AccessError("the panel requires a credential but has no token")
        for origin in self.allowed_origins:
            parts = urlsplit(origin)
            if parts.scheme not in ("http", "https") or not parts.netloc or parts.path not in ("", "/"):
                raise AccessError(f"--allow-origin {origin!r}: expected scheme://host[:port], e.g. https://panel.lab")

    @property
    def default_role(self) -> str:
        """The role of a browser that needs no credential (loopback without a token)."""
        return OBSERVER if self.observer_only else OPERATOR


def make_policy(host: str, operator_token: str = "", observer_token: str = "", observer_only: bool = False,
                allowed_origins: tuple[str, ...] = (), require_credential: bool | None = None,
                token_source=secrets.token_urlsafe) -> AccessPolicy:
    """The policy for a panel bound to ``host``: off loopback a credential is required, and a
    token not given is generated (``token_source(18)``; the caller prints it)."""
    loopback = is_loopback(host)
    need = (not loopback or bool(operator_token) or bool(observer_token)) if require_credential is None else require_credential
    if need and not operator_token and not observer_only:
        operator_token = token_source(18)
    if need and not observer_token:
        observer_token = token_source(18)
    if observer_only:
        operator_token = ""  # nobody commands: no operator credential exists
    return AccessPolicy(operator_token, observer_token, need, loopback, observer_only,
                        tuple(o.rstrip("/") for o in allowed_origins), secrets.token_urlsafe(24), secrets.token_urlsafe(24))


# --- one request ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Request:
    """What the front saw of one HTTP request: its target, headers (lower-case names) and peer."""

    path: str  # the request target, with its query
    headers: tuple[tuple[str, str], ...]
    peer: str = ""  # "address:port" when known

    def header(self, name: str) -> str:
        name = name.lower()
        return next((v for k, v in self.headers if k.lower() == name), "")

    @property
    def is_upgrade(self) -> bool:
        return self.header("upgrade").lower() == "websocket"


@dataclass(frozen=True, slots=True)
class Decision:
    """What to do with a request.

    ``action``: "pass" (serve it: the page, an asset, or the websocket), "login" (the login page,
    status 401), "session" (a correct token: set ``cookie`` and send the browser to ``/``),
    "refuse" (status ``status``, ``reason`` in the body and in the panel's output)."""

    action: str
    role: str = ""
    status: int = 200
    reason: str = ""
    cookie: str = ""


def _cookie(header: str, name: str) -> str:
    for part in header.split(";"):
        k, _, v = part.strip().partition("=")
        if k == name:
            return v
    return ""


def _same(a: str, b: str) -> bool:
    return bool(a) and bool(b) and hmac.compare_digest(a.encode(), b.encode())


def role_of_token(policy: AccessPolicy, token: str) -> str:
    """The role a token grants ("" for none): the observer's token never grants more than observing."""
    if _same(token, policy.operator_token):
        return OPERATOR
    if _same(token, policy.observer_token):
        return OBSERVER
    return ""


def role_of_session(policy: AccessPolicy, cookie_header: str) -> str:
    value = _cookie(cookie_header, COOKIE)
    if _same(value, policy.operator_session) and policy.operator_token:
        return OPERATOR
    if _same(value, policy.observer_session):
        return OBSERVER
    return ""


def origin_ok(policy: AccessPolicy, origin: str, host_header: str) -> bool:
    """The websocket's Origin is this panel's own page (same Host) or an allowed one."""
    origin = origin.strip().rstrip("/").lower()
    if not origin or origin == "null":
        return False
    if origin in (o.lower() for o in policy.allowed_origins):
        return True
    return bool(host_header) and origin in (f"http://{host_header.lower()}", f"https://{host_header.lower()}")


def decide(policy: AccessPolicy, request: Request) -> Decision:
    """Admit, send to the login, start a session, or refuse one request (see the module's rules)."""
    host = request.header("host")
    proxied = host.lower() in (urlsplit(o).netloc.lower() for o in policy.allowed_origins)
    if policy.loopback_only and not is_loopback(host_name(host)) and not proxied:
        return Decision("refuse", status=403, reason=f"Host {host!r} is not a loopback name (the panel listens on loopback "
                                                     "only; a page that renamed this address cannot use it)")
    target = urlsplit(request.path)
    token = (parse_qs(target.query).get("token") or [""])[0]
    if token and not request.is_upgrade and target.path in ("/", "/login"):
        role = role_of_token(policy, token)
        if not role:
            return Decision("login", status=401, reason="wrong token")
        if policy.observer_only:
            role = OBSERVER
        session = policy.operator_session if role == OPERATOR else policy.observer_session
        return Decision("session", role=role, status=303, cookie=session)
    if policy.require_credential:
        role = role_of_session(policy, request.header("cookie"))
        if not role:
            if request.is_upgrade:
                return Decision("refuse", status=401, reason="no panel session: log in first")
            return Decision("login", status=401, reason="")
    else:
        role = role_of_session(policy, request.header("cookie")) or policy.default_role
    if policy.observer_only:
        role = OBSERVER
    if request.is_upgrade and not origin_ok(policy, request.header("origin"), host):
        origin = request.header("origin") or "(none)"
        return Decision("refuse", status=403, reason=f"websocket Origin {origin} is not this panel's (Host {host!r}); "
                                                     "allow a proxy's with --allow-origin")
    return Decision("pass", role=role)


def login_page(message: str = "") -> str:
    """The only page served before a credential: a form that sends the token to ``/login``."""
    import html

    note = f'<p style="color:#cf222e">{html.escape(message)}</p>' if message else ""
    return ("<!doctype html><html><head><meta charset='utf-8'><title>morphquad panel: log in</title></head>"
            "<body style='font-family:sans-serif;max-width:30em;margin:4em auto'>"
            "<h2>morphquad ground station</h2><p>This panel needs its token (printed by <code>mq-gcs panel</code> "
            "when it started, or the one it was given).</p>" + note +
            "<form method='get' action='/login'><label>Token <input name='token' type='password' autofocus "
            "autocomplete='current-password' size='30'></label> <button type='submit'>Log in</button></form>"
            "</body></html>")
