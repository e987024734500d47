"""The panel's access rules, pure (groundstation/panel_access.py): who is served, who logs in, which
websocket Origins pass, and what an observer token grants."""

from __future__ import annotations

import pytest

from groundstation.panel_access import (COOKIE, OBSERVER, OPERATOR, AccessError, AccessPolicy, Request, decide, host_name,
                                        is_loopback, make_policy)

OP, OB = "operator-token-1234", "observer-token-5678"


def _req(path="/", upgrade=False, host="10.0.0.5:8080", origin="", cookie="") -> Request:
    h = [("host", host)]
    if upgrade:
        h.append(("upgrade", "websocket"))
    if origin:
        h.append(("origin", origin))
    if cookie:
        h.append(("cookie", cookie))
    return Request(path, tuple(h), "10.0.0.9:5555")


def _lan(**kw) -> AccessPolicy:
    return make_policy("0.0.0.0", operator_token=OP, observer_token=OB, **kw)


def test_loopback_names_and_hosts():
    for host in ("127.0.0.1", "127.3.2.1", "::1", "[::1]", "localhost", "LocalHost", "panel.localhost"):
        assert is_loopback(host), host
    for host in ("0.0.0.0", "", "::", "10.0.0.5", "evil.example", "localhost.evil.example"):
        assert not is_loopback(host), host
    assert host_name("[::1]:8080") == "::1" and host_name("a.b:80") == "a.b" and host_name("localhost") == "localhost"


def test_off_loopback_a_credential_is_required_and_generated_when_not_given():
    made = iter(("generated-operator-token", "generated-observer-token"))
    p = make_policy("0.0.0.0", token_source=lambda n: next(made))
    assert p.require_credential and not p.loopback_only
    assert (p.operator_token, p.observer_token) == ("generated-operator-token", "generated-observer-token")  # printed
    with pytest.raises(AccessError, match="must|requires a credential"):
        AccessPolicy("", "", True, False, False, (), "s1", "s2")
    loop = make_policy("127.0.0.1")
    assert not loop.require_credential and loop.loopback_only and loop.default_role == OPERATOR
    assert make_policy("127.0.0.1", operator_token=OP).require_credential  # a token given on loopback is required too


def test_bad_settings_are_refused_with_what_is_wrong():
    with pytest.raises(AccessError, match="operator token is 5 characters"):
        make_policy("0.0.0.0", operator_token="short")
    with pytest.raises(AccessError, match="same"):
        make_policy("0.0.0.0", operator_token=OP, observer_token=OP)
    with pytest.raises(AccessError, match="--allow-origin 'panel.lab'"):
        make_policy("0.0.0.0", allowed_origins=("panel.lab",))


def test_without_a_session_only_the_login_is_served():
    p = _lan()
    assert decide(p, _req("/")).action == "login"
    assert decide(p, _req("/index.html")).action == "login"
    d = decide(p, _req("/", upgrade=True, origin="http://10.0.0.5:8080"))
    assert (d.action, d.status) == ("refuse", 401)
    assert decide(p, _req("/", cookie=f"{COOKIE}=guess")).action == "login"
    wrong = decide(p, _req("/login?token=nope"))
    assert (wrong.action, wrong.reason) == ("login", "wrong token")


def test_a_token_starts_a_session_of_its_role_and_the_session_admits():
    p = _lan()
    op = decide(p, _req(f"/login?token={OP}"))
    assert (op.action, op.role, op.cookie) == ("session", OPERATOR, p.operator_session)
    ob = decide(p, _req(f"/?token={OB}"))
    assert (ob.action, ob.role, ob.cookie) == ("session", OBSERVER, p.observer_session)
    assert decide(p, _req("/", cookie=f"a=b; {COOKIE}={p.operator_session}")) .role == OPERATOR
    assert decide(p, _req("/", cookie=f"{COOKIE}={p.observer_session}")).role == OBSERVER
    ws = decide(p, _req("/", upgrade=True, origin="http://10.0.0.5:8080", cookie=f"{COOKIE}={p.observer_session}"))
    assert (ws.action, ws.role) == ("pass", OBSERVER)  # an observer's websocket is an observer's


def test_the_websocket_origin_must_be_the_panels_own_or_allowed():
    p = _lan(allowed_origins=("https://panel.lab/",))
    cookie = f"{COOKIE}={p.operator_session}"
    for origin, ok in (("http://10.0.0.5:8080", True), ("https://10.0.0.5:8080", True), ("https://panel.lab", True),
                       ("http://evil.example", False), ("http://10.0.0.5:8081", False), ("null", False), ("", False),
                       ("http://10.0.0.5:8080.evil.example", False)):
        d = decide(p, _req("/", upgrade=True, origin=origin, cookie=cookie))
        assert (d.action == "pass") == ok, (origin, d)
        if not ok:
            assert d.status == 403 and "Origin" in d.reason


def test_on_loopback_the_host_must_be_a_loopback_name_and_the_origin_is_checked():
    p = make_policy("127.0.0.1")
    assert decide(p, _req("/", host="127.0.0.1:8080")).action == "pass"
    assert decide(p, _req("/", host="localhost:8080")).role == OPERATOR
    rebinding = decide(p, _req("/", host="evil.example:8080"))
    assert (rebinding.action, rebinding.status) == ("refuse", 403) and "loopback" in rebinding.reason
    d = decide(p, _req("/", upgrade=True, host="127.0.0.1:8080", origin="http://evil.example"))
    assert (d.action, d.status) == ("refuse", 403)
    assert decide(p, _req("/", upgrade=True, host="127.0.0.1:8080", origin="http://127.0.0.1:8080")).action == "pass"


def test_observer_only_grants_nobody_more_than_observing():
    p = make_policy("127.0.0.1", observer_only=True)
    assert p.default_role == OBSERVER and not p.operator_token
    assert decide(p, _req("/", host="localhost:1")).role == OBSERVER
    lan = make_policy("0.0.0.0", observer_only=True, operator_token=OP, observer_token=OB)
    assert lan.operator_token == ""  # no operator credential exists
    assert decide(lan, _req(f"/?token={OP}")).action == "login"  # the operator's token is no token here
    assert decide(lan, _req(f"/?token={OB}")).role == OBSERVER


def test_behind_a_reverse_proxy_its_host_and_origin_pass_on_loopback():
    p = make_policy("127.0.0.1", allowed_origins=("https://panel.lab",))
    d = decide(p, _req("/", upgrade=True, host="panel.lab", origin="https://panel.lab"))
    assert d.action == "pass"
    assert decide(p, _req("/", host="other.lab")).action == "refuse"
