"""The daemon's configuration file (TOML), validated whole at start.

    mq-companion --config /etc/morphquad/companion.toml

Every key is optional except where said; an unknown or mistyped key, or a bad value, is an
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
    link_timeout_s: float = 0.2  # no valid frame for this long: the serial link is lost


@dataclass(frozen=True, slots=True)
class MocapConfig:
    listen_host: str = "0.0.0.0"
    listen_port: int = 14550  # MAVLink over UDP from the motion-capture bridge
    latency_s: float = 0.01  # capture-to-arrival delay, compensated by the estimator
    timeout_s: float = 0.1  # no pose for this long: mocap is stale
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


def _check(doc: TomlDocument, config: DaemonConfig) -> None:
    rules = [
        ("loop.rate_hz", 10.0 <= config.loop.rate_hz <= 2000.0, f"must be within 10–2000 Hz, got {config.loop.rate_hz}"),
        ("loop.clock", config.loop.clock in ("wall", "sensor"), f"must be \"wall\" or \"sensor\", got {config.loop.clock!r}"),
        ("loop.realtime_priority", 0 <= config.loop.realtime_priority <= 99, "must be within 0–99"),
        ("serial.baud", config.serial.baud > 0, "must be positive"),
        ("serial.link_timeout_s", config.serial.link_timeout_s > 0.0, "must be positive"),
        ("mocap.listen_port", 0 <= config.mocap.listen_port <= 65535, "must be a UDP port (0–65535)"),
        ("mocap.latency_s", 0.0 <= config.mocap.latency_s < 0.1, "must be within 0–0.1 s (the estimator keeps 0.1 s of history)"),
        ("mocap.timeout_s", config.mocap.timeout_s > 0.0, "must be positive"),
        ("logs.flush_s", 0.0 < config.logs.flush_s <= 1.0, "must be within (0, 1] s: a kill -9 may lose at most a second"),
        ("logs.formats", bool(config.logs.formats) and set(config.logs.formats) <= {"csv", "ulog"}
         and len(set(config.logs.formats)) == len(config.logs.formats),
         f"must be one or both of \"csv\", \"ulog\", got {list(config.logs.formats)}"),
        ("flight.controller", config.flight.controller in CONTROLLER_NAMES,
         f"must be one of {', '.join(CONTROLLER_NAMES)}, got {config.flight.controller!r}"),
        ("vehicle_id", config.vehicle_id.replace("-", "").replace("_", "").isalnum(), "letters, digits, - and _ only (it is a Zenoh key)"),
        ("zenoh.mode", config.zenoh.mode in ("peer", "client"), f"must be \"peer\" or \"client\", got {config.zenoh.mode!r}"),
        ("zenoh.telemetry_hz", 50.0 <= config.zenoh.telemetry_hz <= 400.0, f"must be within 50–400 Hz, got {config.zenoh.telemetry_hz}"),
        ("zenoh.prefix", all(c and c.replace("-", "").replace("_", "").isalnum() for c in config.zenoh.prefix.split("/")),
         "chunks of letters, digits, - and _ separated by / (it is a Zenoh key)"),
    ]
    for key, ok, message in rules:
        if not ok:
            raise doc.error(key, message)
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


def load_daemon_config(path: str | Path) -> DaemonConfig:
    """Load and check the daemon's file. Raises ConfigError (file, line, key) on any problem."""
    doc = load_toml_file(path)
    if "base_dir" in doc.data:
        raise doc.error("base_dir", "unknown key")
    config = bind(DaemonConfig, doc.data, doc)
    _check(doc, config)
    return replace(config, base_dir=str(Path(path).resolve().parent))


__all__ = ["ConfigError", "DaemonConfig", "LogConfig", "LoopConfig", "MavlinkConfig", "MavlinkLinkConfig", "MocapConfig",
           "SerialConfig", "ZenohConfig", "load_daemon_config"]
