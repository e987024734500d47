"""The daemon's configuration file (TOML), validated whole at start.

    mq-companion --config /etc/morphquad/companion.toml

Every key is optional except where said; an unknown or mistyped key, a key nothing reads
(RETIRED_KEYS), a value outside its parameter range (companion/params.py), or a bad value, is an
error with file, line and key (companion/config_file.py). Relative paths are relative to the
configuration file's own folder. Example files: deploy/config/lab.toml, deploy/config/sitl.toml.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from companion.config_file import ConfigError, TomlDocument, bind, load_toml_file
from companion.control.controller import CONTROLLER_NAMES
from companion.flight import FlightConfig
from companion.params import check_file_ranges


@dataclass(frozen=True, slots=True)
class LoopConfig:
    rate_hz: float = 400.0  # the control loop
    clock: str = "wall"  # "wall" (the lab) or "sensor" (SITL lockstep: time follows the simulator's timestamps)
    cpu: int = -1  # pin the loop to this CPU (−1: leave it to the scheduler)
    realtime_priority: int = 0  # SCHED_FIFO priority for the loop (0: normal scheduling)
    overrun_report_s: float = 1.0  # how often overruns are summarised in the log


@dataclass(frozen=True, slots=True)
class SerialConfig:
    port: str = "/dev/ttyUSB0"  # the Arduino Nano (in SITL: the pty the simulator prints)
    baud: int = 500000  # deploy/arduino/PROTOCOL.md


@dataclass(frozen=True, slots=True)
class MocapConfig:
    listen_host: str = "0.0.0.0"
    listen_port: int = 14560  # MAVLink over UDP from the motion-capture bridge (not 14550: QGroundControl, where our own ODOMETRY goes)
    latency_s: float = 0.01  # capture-to-arrival delay, compensated by the estimator
    # Who may send poses (deploy/README.md): datagrams from another address or port, and frames
    # from another MAVLink system or component, are counted and dropped. Empty / 0: any.
    source_host: str = ""
    source_port: int = 0
    source_system: int = 0
    source_component: int = 0


@dataclass(frozen=True, slots=True)
class LogConfig:
    directory: str = "logs"  # one folder per run: flight.csv, gcs-<link>.tlog per ground link, mavlink.tlog (mocap)
    flush_s: float = 1.0  # a kill -9 loses at most this much
    formats: tuple[str, ...] = ("csv", "ulog")  # the flight log: flight.csv, flight.ulg (PX4's ULog), or both


@dataclass(frozen=True, slots=True)
class MavlinkLinkConfig:
    """One MAVLink 2 endpoint for a ground tool (deploy/MAVLINK.md)."""

    name: str = "gcs"
    url: str = "udpout:127.0.0.1:14550"  # udpout:HOST:PORT sends first (QGroundControl listens on 14550); udpin:HOST:PORT waits for a peer
    signing_key_file: str = ""  # the link's signing key (deploy/MAVLINK.md); empty: unsigned. Unreadable: the daemon does not start
    signing_link_id: int = -1  # the link id in our signatures (0-255); -1: the link's place in [[mavlink.links]]


@dataclass(frozen=True, slots=True)
class MavlinkConfig:
    enabled: bool = True
    system_id: int = 1  # MAVLink system id of this vehicle (the component is always 1, the autopilot)
    links: tuple[MavlinkLinkConfig, ...] = (MavlinkLinkConfig(),)
    params_file: str = ""  # parameters set over MAVLink (TOML overlay); empty: <logs.directory>/../params.toml
    geodetic_origin: bool = False  # true: the world origin is at origin_lat_deg/origin_lon_deg/origin_alt_m (GLOBAL_POSITION_INT, HOME_POSITION)
    origin_lat_deg: float = 0.0  # WGS84 latitude of world x = y = 0 (±89°)
    origin_lon_deg: float = 0.0  # WGS84 longitude (±180°)
    origin_alt_m: float = 0.0  # AMSL of world z = 0 (the lab floor); SET_GPS_GLOBAL_ORIGIN may set all three while disarmed


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    enabled: bool = True
    prefix: str = "morphquad"  # key space: <prefix>/<vehicle_id>/... (deploy/ZENOH.md)
    config_file: str = ""  # a Zenoh JSON5 configuration (deploy/zenoh/); empty: peer mode, scouting off, on `listen`
    telemetry_hz: float = 50.0  # >= 50 Hz (issue 6)
    mode: str = "peer"  # without config_file: "peer" (ground stations connect to `listen`) or "client" (of a router)
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)  # without config_file: where ground stations connect
    connect: tuple[str, ...] = ()  # without config_file: peers or a router to connect to


@dataclass(frozen=True, slots=True)
class DaemonConfig:
    """The whole file."""

    vehicle_id: str = "mq1"
    vehicle_file: str = ""  # vehicle parameters (deploy/vehicle.toml); empty: built-in defaults
    gains_file: str = ""  # controller gains (deploy/gains.toml); empty: built-in defaults
    loop: LoopConfig = field(default_factory=LoopConfig)
    serial: SerialConfig = field(default_factory=SerialConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    logs: LogConfig = field(default_factory=LogConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    flight: FlightConfig = field(default_factory=FlightConfig)
    base_dir: str = ""  # set by the loader: the folder of the file, for relative paths

    def path(self, value: str) -> Path:
        """A path from the file, relative to the file's folder."""
        p = Path(value)
        return p if p.is_absolute() else Path(self.base_dir) / p


#: Keys this file once had that nothing reads: each is an error saying which key flies instead.
RETIRED_KEYS = {
    "serial.link_timeout_s": "[flight.safety] serial_timeout_s (FS_SERIAL_TO)",
    "mocap.timeout_s": "[flight.safety] mocap_timeout_s (FS_MOCAP_TO)",
}

MAX_ID_CHARS = 64  # vehicle_id and each chunk of zenoh.prefix: Zenoh key chunks, MAVLink and log folder names
OVERRUN_REPORT_RANGE_S = (0.1, 3600.0)  # loop.overrun_report_s: the summary period (0 divided by zero)
ZENOH_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")
_HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_HOST_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789.-_")


def zenoh_endpoint_problem(endpoint: str) -> str | None:
    """Why ``endpoint`` is not a Zenoh locator ``<protocol>/<address>[?metadata][#config]`` (None: it is).

    For the IP protocols the address is ``host:port`` (an IPv6 host in brackets), port 0–65535.
    """
    if not endpoint.isascii() or any(c.isspace() for c in endpoint):
        return f"{endpoint[:80]!r}: an endpoint is ASCII without spaces, e.g. \"tcp/127.0.0.1:7447\""
    protocol, slash, rest = endpoint.partition("/")
    if not slash or protocol not in ZENOH_PROTOCOLS:
        return (f"{endpoint[:80]!r}: expected <protocol>/<address> with a protocol of {', '.join(ZENOH_PROTOCOLS)}, "
                "e.g. \"tcp/127.0.0.1:7447\"")
    address = rest.split("#", 1)[0].split("?", 1)[0]
    if not address:
        return f"{endpoint[:80]!r}: no address after {protocol}/"
    if protocol in _HOST_PORT_PROTOCOLS:
        host, colon, port = address.rpartition(":")
        if host.startswith("[") and host.endswith("]"):
            ok_host = len(host) > 2 and all(c in "0123456789abcdefABCDEF:." for c in host[1:-1])
        else:
            ok_host = bool(host) and set(host) <= _HOST_CHARS
        if not colon or not ok_host:
            return f"{endpoint[:80]!r}: the address must be host:port (IPv6 in brackets: [::1]:7447)"
        if not (port.isdigit() and int(port) <= 65535):
            return f"{endpoint[:80]!r}: the port must be a number within 0–65535, got {port[:20]!r}"
    return None


def _key_chunk(text: str) -> bool:
    """ASCII letters, digits, - and _ (a Zenoh key chunk that is safe everywhere), 1..MAX_ID_CHARS long."""
    return 0 < len(text) <= MAX_ID_CHARS and text.isascii() and text.replace("-", "").replace("_", "").isalnum()


def _log_directory_problem(path: Path) -> str | None:
    """Why the log directory cannot be made or used (None: it exists as a folder, or can be made)."""
    for ancestor in (path, *path.parents):
        if ancestor.exists():
            if not ancestor.is_dir():
                return f"{str(ancestor)!r} exists and is not a folder; logs.directory must be a folder"
            return None
    return None


def _check(doc: TomlDocument, config: DaemonConfig) -> None:
    lo_report, hi_report = OVERRUN_REPORT_RANGE_S
    rules = [
        ("loop.rate_hz", 10.0 <= config.loop.rate_hz <= 2000.0, f"must be within 10–2000 Hz, got {config.loop.rate_hz}"),
        ("loop.clock", config.loop.clock in ("wall", "sensor"), f"must be \"wall\" or \"sensor\", got {config.loop.clock!r}"),
        ("loop.realtime_priority", 0 <= config.loop.realtime_priority <= 99, "must be within 0–99"),
        ("loop.overrun_report_s", lo_report <= config.loop.overrun_report_s <= hi_report,
         f"must be within {lo_report:g}–{hi_report:g} s (OVERRUN_REPORT_RANGE_S), got {config.loop.overrun_report_s:g}"),
        ("loop.cpu", -1 <= config.loop.cpu <= 1023, "must be a CPU number, or −1 for any"),
        ("serial.baud", 0 < config.serial.baud <= 4_000_000, "must be within 1–4000000"),
        ("mocap.listen_port", 0 <= config.mocap.listen_port <= 65535, "must be a UDP port (0–65535)"),
        ("mocap.latency_s", 0.0 <= config.mocap.latency_s < 0.1, "must be within 0–0.1 s (the estimator keeps 0.1 s of history)"),
        ("mavlink.system_id", 1 <= config.mavlink.system_id <= 255, "must be within 1–255"),
        ("logs.flush_s", 0.0 < config.logs.flush_s <= 1.0, "must be within (0, 1] s: a kill -9 may lose at most a second"),
        ("logs.formats", bool(config.logs.formats) and set(config.logs.formats) <= {"csv", "ulog"}
         and len(set(config.logs.formats)) == len(config.logs.formats),
         f"must be one or both of \"csv\", \"ulog\", got {list(config.logs.formats)}"),
        ("flight.controller", config.flight.controller in CONTROLLER_NAMES,
         f"must be one of {', '.join(CONTROLLER_NAMES)}, got {config.flight.controller!r}"),
        ("vehicle_id", _key_chunk(config.vehicle_id),
         f"ASCII letters, digits, - and _ only, at most {MAX_ID_CHARS} (MAX_ID_CHARS) (it is a Zenoh key), "
         f"got {config.vehicle_id[:80]!r}"),
        ("zenoh.mode", config.zenoh.mode in ("peer", "client"), f"must be \"peer\" or \"client\", got {config.zenoh.mode!r}"),
        ("zenoh.telemetry_hz", 50.0 <= config.zenoh.telemetry_hz <= 400.0, f"must be within 50–400 Hz, got {config.zenoh.telemetry_hz}"),
        ("zenoh.prefix", all(_key_chunk(c) for c in config.zenoh.prefix.split("/")),
         f"chunks of ASCII letters, digits, - and _ (each at most {MAX_ID_CHARS}, MAX_ID_CHARS) separated by / "
         f"(it is a Zenoh key), got {config.zenoh.prefix[:80]!r}"),
    ]
    for key, ok, message in rules:
        if not ok:
            raise doc.error(key, message)
    for i, link in enumerate(config.mavlink.links):
        if not -1 <= link.signing_link_id <= 255:
            raise doc.error("mavlink.links", f"[{i}].signing_link_id must be within 0–255, or −1, "
                                              f"got {link.signing_link_id}")
    for key in ("listen", "connect"):
        for i, endpoint in enumerate(getattr(config.zenoh, key)):
            problem = zenoh_endpoint_problem(endpoint)
            if problem:
                raise doc.error(f"zenoh.{key}", f"[{i}] {problem}")
    if config.mavlink.geodetic_origin:
        from companion.links.geodesy import check_origin
        m = config.mavlink
        for key, problem in zip(("origin_lat_deg", "origin_lon_deg", "origin_alt_m"),
                                (check_origin(m.origin_lat_deg, 0.0, 0.0), check_origin(0.0, m.origin_lon_deg, 0.0),
                                 check_origin(0.0, 0.0, m.origin_alt_m))):
            if problem:
                raise doc.error(f"mavlink.{key}", problem[0])
    m = config.mocap
    for key, value, hi in (("source_port", m.source_port, 65535), ("source_system", m.source_system, 255),
                           ("source_component", m.source_component, 255)):
        if not 0 <= value <= hi:
            raise doc.error(f"mocap.{key}", f"must be within 0–{hi} (0: any), got {value}")
    if config.mavlink.enabled:
        for index, link in enumerate(config.mavlink.links):
            kind, _, rest = link.url.partition(":")
            host, _, port = rest.rpartition(":")
            if kind == "udpout" and port == str(m.listen_port) and host in ("127.0.0.1", "localhost", "0.0.0.0", m.listen_host):
                raise doc.error(f"mavlink.links[{index}].url", f"{link.url} sends to this daemon's own mocap port "
                                f"(mocap.listen_port {m.listen_port}): it would take its own ODOMETRY for motion capture")
    for key, value in (("flight.max_speed_m_s", config.flight.max_speed_m_s), ("flight.gap_margin_m", config.flight.gap_margin_m)):
        if not (math.isfinite(value) and value > 0.0):
            raise doc.error(key, f"must be positive, got {value}")
    # The parameter protocol's ranges (companion/params.py, deploy/MAVLINK.md) bind the file too.
    check_file_ranges(doc, config.flight, "flight", "flight.")
    f, s = config.flight, config.flight.safety
    if not all(lo < hi for lo, hi in zip(f.geofence_min_w_m, f.geofence_max_w_m)):
        raise doc.error("flight.geofence_max_w_m", f"must be above geofence_min_w_m on every axis, got "
                                                   f"{list(f.geofence_min_w_m)} .. {list(f.geofence_max_w_m)}")
    if not s.battery_critical_v < s.battery_low_v < s.battery_arm_v:
        raise doc.error("flight.safety", "battery thresholds must rise: battery_critical_v < battery_low_v < battery_arm_v")


def load_daemon_config(path: str | Path) -> DaemonConfig:
    """Load and check the daemon's file. Raises ConfigError (file, line, key) on any problem."""
    doc = load_toml_file(path)
    if "base_dir" in doc.data:
        raise doc.error("base_dir", "unknown key")
    for dotted, instead in RETIRED_KEYS.items():
        table, _, key = dotted.partition(".")
        section = doc.data.get(table)
        if isinstance(section, dict) and key in section:
            raise doc.error(dotted, f"no longer read by anything (remove it); the failsafe that flies is {instead}")
    config = bind(DaemonConfig, doc.data, doc)
    _check(doc, config)
    config = replace(config, base_dir=str(Path(path).resolve().parent))
    problem = _log_directory_problem(config.path(config.logs.directory))
    if problem:
        raise doc.error("logs.directory", problem)
    return config


__all__ = ["ConfigError", "DaemonConfig", "LogConfig", "LoopConfig", "MavlinkConfig", "MavlinkLinkConfig", "MocapConfig",
           "SerialConfig", "ZenohConfig", "load_daemon_config"]
