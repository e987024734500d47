"""Putting the daemon on a vehicle: example configs, sd_notify, the unit file, install.sh.

Real parts throughout: the configs go through the daemon's own loader, the Notifier talks to
Unix datagram sockets this test binds (a path and an abstract name), `systemd-analyze verify`
checks the unit when the tool exists, and install.sh really builds a venv and pip-installs the
checkout into a temporary root (`--root`, so the real system is never touched).

PID 1 here is not systemd, so the unit cannot be started; what systemd would see from the
daemon (the datagrams, their sender pid) is checked against the test's own socket instead.
"""

from __future__ import annotations

import array
import os
import re
import shutil
import socket
import struct
import subprocess
import tempfile
import threading
import uuid
from pathlib import Path

import pytest

from companion.config_file import ConfigError
from companion.control.gains import load_gains
from companion.daemon.config import load_daemon_config
from companion.daemon.sdnotify import Notifier
from companion.vehicle import load_vehicle_params

pytestmark = pytest.mark.xdist_group("deploy")  # its tests share one module fixture: one worker builds it (make test: --dist loadgroup)

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
LAB = DEPLOY / "config" / "lab.toml"
SITL = DEPLOY / "config" / "sitl.toml"
UNIT = DEPLOY / "systemd" / "mq-companion.service"
INSTALL = DEPLOY / "install.sh"
EXEC_PATH = "/opt/morphquad/venv/bin/mq-companion"


# --- example configs ----------------------------------------------------------------------------

def test_lab_config_loads_with_the_documented_values() -> None:
    c = load_daemon_config(LAB)
    assert (c.serial.port, c.serial.baud) == ("/dev/ttyUSB0", 500000)
    assert (c.mocap.listen_host, c.mocap.listen_port) == ("0.0.0.0", 14550)
    assert c.logs.directory == "/var/log/morphquad"
    assert (c.loop.clock, c.loop.cpu, c.loop.realtime_priority) == ("wall", 3, 50)
    assert c.vehicle_file == "/etc/morphquad/vehicle.toml"
    assert c.gains_file == "/etc/morphquad/gains.toml"
    assert c.path(c.logs.directory) == Path("/var/log/morphquad")  # absolute: not moved by base_dir


def test_sitl_config_loads_and_points_at_the_shipped_vehicle_and_gains() -> None:
    c = load_daemon_config(SITL)
    assert c.loop.clock == "sensor"
    assert c.loop.realtime_priority == 0 and c.loop.cpu == -1
    assert c.serial.port == "SET-BY-SIMULATOR"  # a placeholder that --serial-port replaces
    assert c.vehicle_file == "../vehicle.toml" and c.gains_file == "../gains.toml"
    assert c.path(c.vehicle_file).resolve() == DEPLOY / "vehicle.toml"
    assert c.path(c.gains_file).resolve() == DEPLOY / "gains.toml"
    load_vehicle_params(str(c.path(c.vehicle_file)))  # the relative paths lead to loadable files
    load_gains(c.path(c.gains_file))
    logs = Path(c.logs.directory)
    assert not logs.is_absolute()
    assert c.path(c.logs.directory).resolve().is_relative_to(REPO)  # a local folder of the checkout


@pytest.mark.parametrize("path", [LAB, SITL], ids=["lab", "sitl"])
def test_every_key_in_the_example_configs_is_commented(path: Path) -> None:
    keys = [line for line in path.read_text().splitlines()
            if re.match(r"^\s*[A-Za-z0-9_.-]+\s*=", line)]
    assert len(keys) >= 15
    uncommented = [line for line in keys if "#" not in line]
    assert uncommented == []


def test_unknown_key_in_a_copy_of_lab_is_rejected_with_its_line(tmp_path: Path) -> None:
    lines = LAB.read_text().splitlines()
    serial = lines.index("[serial]")
    lines.insert(serial + 1, "baudrate = 115200")  # a plausible mistake for `baud`
    copy = tmp_path / "companion.toml"
    copy.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as info:
        load_daemon_config(copy)
    err = info.value
    assert err.line == serial + 2  # 1-based line of the inserted key
    assert err.key == "serial.baudrate"
    assert "unknown key" in err.message and "'baud'" in err.message
    assert err.file == str(copy)


# --- sd_notify ----------------------------------------------------------------------------------

@pytest.fixture
def short_dir():
    """A short directory: sockaddr_un paths are limited to 107 bytes, pytest's tmp_path can exceed it."""
    d = tempfile.mkdtemp(prefix="mqsd-", dir="/tmp")
    yield Path(d)
    shutil.rmtree(d, ignore_errors=True)


def _receiver(address: str | bytes) -> socket.socket:
    """A datagram socket standing in for systemd's notify socket, passing sender credentials."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
    sock.settimeout(2.0)
    return sock


def _receive(sock: socket.socket) -> tuple[bytes, int]:
    """One datagram and the sender's pid, as systemd learns it (SCM_CREDENTIALS)."""
    creds = struct.calcsize("3i")
    data, ancillary, _, _ = sock.recvmsg(4096, socket.CMSG_SPACE(creds))
    pid = -1
    for level, kind, payload in ancillary:
        if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
            pid = array.array("i", payload[:creds])[0]
    return data, pid


def _abstract_name() -> str:
    return f"@morphquad-test/{os.getpid()}/{uuid.uuid4().hex}"


@pytest.mark.parametrize("kind", ["path", "abstract"])
def test_notifier_sends_each_message_as_one_datagram(kind: str, short_dir: Path) -> None:
    if kind == "path":
        name = str(short_dir / "notify")
        bind_to: str | bytes = name
    else:
        name = _abstract_name()
        bind_to = b"\0" + name[1:].encode()
    receiver = _receiver(bind_to)
    try:
        n = Notifier.from_environment({"NOTIFY_SOCKET": name})
        assert n.enabled
        assert n.ready() and n.watchdog() and n.status("hovering at 1.0 m") and n.stopping()
        got = [_receive(receiver) for _ in range(4)]
        assert [data for data, _ in got] == [b"READY=1", b"WATCHDOG=1", b"STATUS=hovering at 1.0 m", b"STOPPING=1"]
        assert {pid for _, pid in got} == {os.getpid()}  # what NotifyAccess=main checks
        assert (n.sent, n.errors, n.last_error) == (4, 0, "")
        # Optional status on ready/stopping travels in the same datagram.
        assert n.ready("links up")
        assert _receive(receiver)[0] == b"READY=1\nSTATUS=links up"
        n.close()
    finally:
        receiver.close()


def test_status_cannot_smuggle_another_assignment(short_dir: Path) -> None:
    name = str(short_dir / "notify")
    receiver = _receiver(name)
    try:
        n = Notifier(name)
        assert n.status("serial lost\nREADY=1")
        data = _receive(receiver)[0]
        assert data == b"STATUS=serial lost READY=1"
        assert data.count(b"\n") == 0
        n.close()
    finally:
        receiver.close()


def test_watchdog_interval_follows_watchdog_usec_and_pid() -> None:
    pid = os.getpid()
    base = {"NOTIFY_SOCKET": "/run/systemd/notify"}
    assert Notifier.from_environment({**base, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(pid)}).watchdog_interval_s == 0.5
    assert Notifier.from_environment({**base, "WATCHDOG_USEC": "3000000"}).watchdog_interval_s == 1.5  # no PID: ours
    # Someone else's watchdog (a child that inherited the environment): not ours to ping.
    assert Notifier.from_environment({**base, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(pid + 1)}).watchdog_interval_s is None
    for bad in ("0", "-5", "soon", ""):
        assert Notifier.from_environment({**base, "WATCHDOG_USEC": bad}).watchdog_interval_s is None
    assert Notifier.from_environment({**base, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "x"}).watchdog_interval_s is None
    assert Notifier.from_environment(base).watchdog_interval_s is None


def test_without_notify_socket_the_notifier_is_a_no_op(short_dir: Path) -> None:
    n = Notifier.from_environment({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid())})
    assert not n.enabled
    assert n.watchdog_interval_s is None  # it cannot ping, so it must not ask the loop to
    assert n.ready() and n.watchdog() and n.stopping() and n.status("x")
    assert (n.sent, n.errors) == (0, 0)
    assert not Notifier.from_environment({"NOTIFY_SOCKET": ""}).enabled
    # The real environment of this test has no NOTIFY_SOCKET either (not run by systemd).
    assert Notifier.from_environment().enabled == ("NOTIFY_SOCKET" in os.environ)


def test_notifier_survives_the_path_socket_disappearing_and_recovers(short_dir: Path) -> None:
    name = str(short_dir / "notify")
    receiver = _receiver(name)
    n = Notifier(name, 0.5)
    assert n.ready() and _receive(receiver)[0] == b"READY=1"
    receiver.close()
    os.unlink(name)
    assert n.watchdog() is False  # no exception
    assert n.stopping() is False
    assert n.errors == 2 and n.sent == 1
    assert name in n.last_error
    # systemd came back (daemon-reexec recreates the socket): sendto finds it again.
    receiver = _receiver(name)
    try:
        assert n.watchdog()
        assert _receive(receiver)[0] == b"WATCHDOG=1"
        assert (n.sent, n.errors) == (2, 2)
    finally:
        receiver.close()
        n.close()


def test_notifier_survives_the_abstract_socket_disappearing() -> None:
    name = _abstract_name()
    receiver = _receiver(b"\0" + name[1:].encode())
    n = Notifier(name)
    assert n.ready() and _receive(receiver)[0] == b"READY=1"
    receiver.close()
    assert n.watchdog() is False
    assert n.errors == 1 and n.last_error


def test_a_full_notify_queue_never_blocks_the_caller(short_dir: Path) -> None:
    name = str(short_dir / "notify")
    receiver = _receiver(name)  # never read: its queue fills up
    n = Notifier(name)
    results: list[bool] = []

    def flood() -> None:
        for _ in range(20000):
            results.append(n.watchdog())
            if not results[-1]:
                break

    worker = threading.Thread(target=flood, daemon=True)
    worker.start()
    worker.join(timeout=10.0)
    try:
        assert not worker.is_alive(), "sendto blocked on a full queue"
        assert results and results[-1] is False and n.errors == 1
        assert n.sent == len(results) - 1 > 0
    finally:
        receiver.close()
        n.close()


def test_unsupported_notify_socket_is_counted_not_raised() -> None:
    n = Notifier.from_environment({"NOTIFY_SOCKET": "vsock:2:1234", "WATCHDOG_USEC": "1000000"})
    assert n.enabled
    assert n.ready() is False
    assert n.errors == 1 and "vsock" in n.last_error


# --- the systemd unit ---------------------------------------------------------------------------

def _unit_entries(text: str) -> dict[str, list[tuple[str, str]]]:
    """Sections of a unit file as ordered (key, value) lists: keys like DeviceAllow= repeat."""
    sections: dict[str, list[tuple[str, str]]] = {}
    current = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], [])
            continue
        assert current is not None, f"entry outside a section: {raw!r}"
        key, sep, value = line.partition("=")
        assert sep, f"not an assignment: {raw!r}"
        current.append((key.strip(), value.strip()))
    return sections


def _values(entries: list[tuple[str, str]], key: str) -> list[str]:
    return [v for k, v in entries if k == key]


def _one(entries: list[tuple[str, str]], key: str) -> str:
    values = _values(entries, key)
    assert len(values) == 1, f"{key}= appears {len(values)} times"
    return values[0]


def test_unit_file_structure() -> None:
    unit = _unit_entries(UNIT.read_text())
    assert set(unit) == {"Unit", "Service", "Install"}
    s = unit["Service"]
    assert _one(s, "Type") == "notify"
    assert _one(s, "NotifyAccess") == "main"
    assert _one(s, "WatchdogSec") == "1"
    assert _one(s, "Restart") == "on-failure"
    assert float(_one(s, "RestartSec")) > 0
    assert _one(s, "User") == "morphquad"
    assert "dialout" in _one(s, "SupplementaryGroups").split()
    exec_start = _one(s, "ExecStart").split()
    assert exec_start == [EXEC_PATH, "--config", "/etc/morphquad/companion.toml"]
    assert _one(s, "KillSignal") == "SIGTERM"
    assert 0 < float(_one(s, "TimeoutStopSec")) <= 10
    assert _one(s, "StateDirectory") == "morphquad" and _one(s, "LogsDirectory") == "morphquad"
    assert _one(s, "ProtectSystem") == "strict"
    assert _one(s, "NoNewPrivileges") == "yes"
    for absent in ("RestrictRealtime", "PrivateDevices", "PrivateUsers", "PrivateNetwork", "CPUSchedulingPolicy"):
        assert _values(s, absent) == [], f"{absent}= would break real time, serial or UDP"
    assert _one(unit["Install"], "WantedBy") == "multi-user.target"


def test_unit_agrees_with_the_lab_config() -> None:
    """The unit's limits and the config that runs under it must fit together."""
    s = _unit_entries(UNIT.read_text())["Service"]
    lab = load_daemon_config(LAB)
    # The loop may raise itself exactly as far as the config asks.
    assert int(_one(s, "LimitRTPRIO")) == lab.loop.realtime_priority
    # The loop's core is kept free of the daemon's other threads.
    cpus: set[int] = set()
    for part in _one(s, "CPUAffinity").replace(",", " ").split():
        lo, _, hi = part.partition("-")
        cpus.update(range(int(lo), int(hi or lo) + 1))
    assert lab.loop.cpu not in cpus and cpus
    # The log directory is writable and the serial device class is allowed.
    assert lab.logs.directory in _one(s, "ReadWritePaths").split()
    assert _one(s, "DevicePolicy") == "closed"
    port_class = re.sub(r"\d+$", "", Path(lab.serial.port).name)  # ttyUSB0 -> ttyUSB
    assert f"char-{port_class} rw" in _values(s, "DeviceAllow")
    # sd_notify needs AF_UNIX, mocap needs AF_INET.
    families = _one(s, "RestrictAddressFamilies").split()
    assert {"AF_UNIX", "AF_INET"} <= set(families)


def test_systemd_analyze_verify_is_silent(tmp_path: Path) -> None:
    """`systemd-analyze verify` reports bad values and unknown keys as warnings (exit 0), so any
    stderr output fails. It also insists that ExecStart's binary exists, and the real one lives
    in /opt/morphquad/venv, which this machine does not have. So the unit is verified as a copy
    whose ExecStart names the same path under a temporary root (`tmp/opt/morphquad/venv/bin/
    mq-companion`, an executable stand-in), every other line unchanged."""
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not installed (apt-get install systemd)")
    fake_exec = tmp_path / EXEC_PATH.lstrip("/")
    fake_exec.parent.mkdir(parents=True)
    fake_exec.write_text("#!/bin/sh\nexit 0\n")
    fake_exec.chmod(0o755)
    text = UNIT.read_text()
    assert text.count(f"ExecStart={EXEC_PATH} ") == 1
    copy = tmp_path / "mq-companion.service"
    copy.write_text(text.replace(f"ExecStart={EXEC_PATH} ", f"ExecStart={fake_exec} "))
    result = subprocess.run([tool, "verify", str(copy)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stderr == "", result.stderr

    # The check is worth something: the same tool, same copy, one misspelt key, is not silent.
    copy.write_text(copy.read_text().replace("WatchdogSec=1", "WatchdogSecs=1"))
    bad = subprocess.run([tool, "verify", str(copy)], capture_output=True, text=True, timeout=60)
    assert "WatchdogSecs" in bad.stderr


# --- install.sh ---------------------------------------------------------------------------------

def test_install_script_parses() -> None:
    result = subprocess.run(["bash", "-n", str(INSTALL)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    text = INSTALL.read_text()
    assert "set -euo pipefail" in text
    assert os.access(INSTALL, os.X_OK)


def test_install_script_rejects_bad_options(tmp_path: Path) -> None:
    for args, message in ((["--frobnicate"], "unknown option"), (["--purge"], "--purge only goes with --uninstall")):
        result = subprocess.run(["bash", str(INSTALL), "--root", str(tmp_path / "r"), *args],
                                capture_output=True, text=True, timeout=60)
        assert result.returncode == 2 and message in result.stderr
    assert not (tmp_path / "r").exists()


def test_a_compiled_install_says_what_it_builds_and_with_what(tmp_path: Path) -> None:
    """--compiled: the pure install (for the dependencies), mypy beside it, then setup.py compiling
    companion/native.py's modules; a real compiled install takes about a minute here, several on a
    Pi (it was run by hand: 'flight core: compiled by mypyc (14 of 14 modules)', 4.5 min beside a full make test)."""
    root = tmp_path / "r"
    dry = _run_install(root, "--dry-run", "--compiled")
    assert not root.exists()
    lines = [line for line in dry.splitlines() if "pip install" in line]
    assert len(lines) == 3, dry
    assert "mypy>=2.5,<3" in lines[1] and "setuptools" in lines[1]
    assert "MQ_COMPILE=1" in lines[2] and "--no-build-isolation" in lines[2] and "--no-deps" in lines[2]
    assert "MQ_COMPILE" not in _run_install(tmp_path / "p", "--dry-run")  # the plain install stays pure


def _run_install(root: Path, *args: str) -> str:
    # Run from an unrelated directory: the script must find its checkout from $0 alone.
    env = {**os.environ, "TMPDIR": str(root.parent)}
    result = subprocess.run(["bash", str(INSTALL), "--root", str(root), *args], capture_output=True, text=True,
                            cwd=root.parent, env=env, timeout=900)
    assert result.returncode == 0, f"stdout:\n{result.stdout}\nstderr:\n{result.stderr}"
    return result.stdout


def _tree(root: Path) -> dict[str, bytes]:
    """Every file under root except the venv (pip rewrites it on each run, on purpose)."""
    venv = root / "opt/morphquad/venv"
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and not p.is_relative_to(venv)}


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str, str]:
    """A dry run, then a real install, into the same temporary root (about 30 s: pip)."""
    root = tmp_path_factory.mktemp("install") / "root"
    build_before = (REPO / "build").exists()
    dry = _run_install(root, "--dry-run")
    assert not root.exists(), "--dry-run created files"
    real = _run_install(root)
    # setuptools builds in the source tree; install.sh builds from a copy so that a root-owned
    # build/ never lands in the user's checkout.
    assert build_before or not (REPO / "build").exists(), "install.sh left build/ in the checkout"
    return root, dry, real


ETC = "etc/morphquad"
CONFIGS = {"companion.toml": LAB, "vehicle.toml": DEPLOY / "vehicle.toml", "gains.toml": DEPLOY / "gains.toml"}


@pytest.mark.slow
def test_install_into_a_temporary_root(installed: tuple[Path, str, str]) -> None:
    root, dry, real = installed
    # The dry run announced the steps the real run then did.
    for step in ("python3 -m venv", "pip install", f"{ETC}/companion.toml", "mq-companion.service"):
        assert step in dry and step in real
    for line in ("system user morphquad", "enabling mq-companion.service"):
        assert line in real
    assert real.count("skipped: staging") >= 2  # useradd and systemctl, said so
    # Config: copies of the shipped files, readable by the daemon's group only.
    for name, source in CONFIGS.items():
        target = root / ETC / name
        assert target.read_bytes() == source.read_bytes()
        assert target.stat().st_mode & 0o777 == 0o640
        assert not (root / ETC / f"{name}.dist").exists()
    assert "companion.toml: ok" in real and "gains.toml: ok" in real  # checked with the installed package
    # The unit, unchanged, where systemd looks for it.
    assert (root / "etc/systemd/system/mq-companion.service").read_bytes() == UNIT.read_bytes()
    assert (root / "opt/morphquad/README.md").read_bytes() == (DEPLOY / "README.md").read_bytes()
    for d in ("var/lib/morphquad", "var/log/morphquad"):
        assert (root / d).is_dir()
    # A working venv with this checkout in it, entry point where ExecStart= says.
    venv = root / "opt/morphquad/venv"
    exe = root / EXEC_PATH.lstrip("/")
    assert os.access(exe, os.X_OK)
    probe = subprocess.run([str(venv / "bin/python"), "-c",
                            "import companion.daemon.sdnotify as m, companion; print(m.__file__)"],
                           capture_output=True, text=True, cwd=root, timeout=60)
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.strip().startswith(str(venv))  # installed, not imported from the checkout


@pytest.mark.slow
def test_rerun_keeps_edits_updates_unedited_files_and_uninstalls(installed: tuple[Path, str, str]) -> None:
    """Runs after test_install_into_a_temporary_root (file order): it changes the shared root."""
    root, _, _ = installed
    etc = root / ETC
    # The user edits companion.toml (a valid change).
    edited = LAB.read_text().replace("listen_port = 14550", "listen_port = 14551")
    assert edited != LAB.read_text()
    (etc / "companion.toml").write_text(edited)
    # vehicle.toml is as an *older* release shipped it, never edited: it must be updated.
    old = "# an older release of vehicle.toml\n" + (DEPLOY / "vehicle.toml").read_text()
    (etc / "vehicle.toml").write_text(old)
    (root / "opt/morphquad/shipped/vehicle.toml").write_text(old)

    second = _run_install(root)
    assert (etc / "companion.toml").read_text() == edited  # not overwritten
    assert (etc / "companion.toml.dist").read_bytes() == LAB.read_bytes()  # the shipped one beside it
    assert "you edited it" in second and "companion.toml.dist" in second
    assert (etc / "vehicle.toml").read_bytes() == (DEPLOY / "vehicle.toml").read_bytes()
    assert "not edited since the last install" in second
    assert not (etc / "vehicle.toml.dist").exists() and not (etc / "gains.toml.dist").exists()
    assert "companion.toml: ok" in second  # the edited file still passes the schema

    # Idempotent: a third run changes nothing outside the venv and installs no config.
    before = _tree(root)
    third = _run_install(root)
    assert _tree(root) == before
    assert "vehicle.toml: up to date" in third and "gains.toml: up to date" in third
    assert re.search(rf"install -m 0640 \S+ \S+/{ETC}/(vehicle|gains)\.toml$", third, re.M) is None
    assert re.search(r"^\s+up to date$", third, re.M)  # the unit

    # Putting the edit back to the shipped text makes the .dist obsolete.
    shutil.copyfile(LAB, etc / "companion.toml")
    fourth = _run_install(root)
    assert not (etc / "companion.toml.dist").exists() and "no longer needed" in fourth

    # Uninstall keeps config, state and logs; --purge removes them.
    _run_install(root, "--uninstall")
    assert not (root / "opt/morphquad").exists()
    assert not (root / "etc/systemd/system/mq-companion.service").exists()
    assert (etc / "companion.toml").exists() and (root / "var/log/morphquad").is_dir()
    _run_install(root, "--uninstall", "--purge")
    assert not etc.exists() and not (root / "var/lib/morphquad").exists() and not (root / "var/log/morphquad").exists()
