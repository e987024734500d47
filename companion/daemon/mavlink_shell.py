"""The daemon's MAVLink shell: UDP endpoints for ground tools around the sans-IO link.

One non-blocking UDP socket per ``[[mavlink.links]]`` entry (deploy/MAVLINK.md):

- ``udpout:HOST:PORT`` binds an ephemeral port and sends to HOST:PORT from the start (how PX4
  SITL reaches QGroundControl on 14550 and MAVSDK on 14540);
- ``udpin:HOST:PORT`` binds HOST:PORT and sends to every peer heard from in the last
  ``PEER_TIMEOUT_S`` (up to ``MAX_PEERS``), like ``mavutil``'s udpin but with several peers.

Each tick (``service``, on the loop thread, after the core stepped) it drains every socket that
has a datagram (one ``poll`` for all of them: ~1.2 µs, where a ``recvfrom`` per socket that finds
nothing costs ~2.4 µs each, an exception included), hands each datagram to the link (``companion/links/mavlink_gcs.py``; its wire and
codec decode, the link acts on the flight core), and sends what the link returns plus what is due. Every frame in and
out of a link goes to that link's own tlog in the run's folder (``gcs-<name>.tlog``, deploy/LOGS.md),
so each tlog is what a ground station on that link would have recorded: every vehicle frame once,
in sequence (pymavlink's mavloss, mavflightmodes and mavsummarize read it as one link). Parameters set over MAVLink are written atomically to the overlay
file (``[mavlink] params_file``) and applied at start-up. A reboot request
(MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, disarmed only) re-initialises the FlightCore in place from
its current settings — a fresh estimator, controller and failsafe state, like an autopilot
reboot — keeping the object every shell refers to, and the process, serial port and logs.

Fail closed: a link with a ``signing_key_file`` that cannot be read or is not a key stops the
daemon at start with the file and the reason (``MavlinkShellError``).
"""

from __future__ import annotations

import math
import os
import select
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion.config_file import ConfigError
from companion.daemon.config import MavlinkConfig
from companion.daemon.ground import yield_gil
from companion.daemon.logs import TlogWriter
from companion.links.geodesy import GeodesyError, GeoOrigin
from companion.links.mavlink_codec import crc32_uid
from companion.links.mavlink_gcs import GcsLink, MavlinkGcs
from companion.links.mavlink_wire import load_signing_key
from companion.params import GroundParams, build_registry, load_overlay, overlay_text

PEER_TIMEOUT_S = 30.0
MAX_PEERS = 8
MAX_DATAGRAMS_PER_TICK = 256  # decoded per link per round of the ground thread (a round is 4 ticks: 64 a tick)
MAX_DISCARD_PER_TICK = 2048  # beyond that, read and dropped (counted: flood_dropped); the rest the kernel drops


class MavlinkShellError(OSError):
    """The MAVLink configuration cannot be used (the daemon must not start): says what and where.

    An OSError, so that ``mq-companion`` reports it as a link that cannot be opened and exits 2."""


def parse_url(url: str) -> tuple[str, str, int]:
    """``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` → (kind, host, port); ValueError otherwise."""
    kind, sep, rest = url.partition(":")
    host, sep2, port_text = rest.rpartition(":")
    if not sep or not sep2 or kind not in ("udpin", "udpout") or not host:
        raise ValueError(f"expected udpin:HOST:PORT or udpout:HOST:PORT, got {url!r}")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"port must be a number in {url!r}") from None
    if not 0 <= port <= 65535 or (kind == "udpout" and port == 0):
        raise ValueError(f"port out of range in {url!r}")
    return kind, host, port


@dataclass(slots=True)
class _Endpoint:
    link: GcsLink
    sock: socket.socket
    kind: str
    target: tuple[str, int] | None  # udpout's fixed peer
    peers: dict = field(default_factory=dict)  # udpin: address → daemon time last heard
    send_errors: int = 0
    flood_dropped: int = 0  # datagrams beyond MAX_DATAGRAMS_PER_TICK, read and not decoded
    tlog: TlogWriter | None = None  # this link's frames in and out

    def destinations(self, now: float) -> list:
        if self.target is not None:
            return [self.target]
        stale = [a for a, t in self.peers.items() if now - t > PEER_TIMEOUT_S or now < t - 1.0]
        for a in stale:
            del self.peers[a]
        return list(self.peers)


def _socket(where: str, url: str, kind: str, host: str, port: int) -> tuple[socket.socket, tuple[str, int] | None]:
    """A non-blocking UDP socket: bound to HOST:PORT (udpin), or to an ephemeral port sending to HOST:PORT."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        if kind == "udpin":
            sock.bind((host, port))
            target = None
        else:
            sock.bind(("0.0.0.0" if host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
            target = (socket.gethostbyname(host), port)
    except OSError as exc:
        sock.close()
        raise MavlinkShellError(f"{where}: cannot open {url}: {exc.strerror or exc}") from None
    sock.setblocking(False)
    return sock, target


class MavlinkShell:
    """MAVLink for ground tools, serviced once per daemon tick (``Daemon._open_shells``)."""

    def __init__(self, daemon, config: MavlinkConfig) -> None:
        self.daemon = daemon
        self.config = config
        self.last_ground_s = -math.inf
        self.endpoints: list[_Endpoint] = []
        self._poll = select.poll()  # every endpoint's socket, for datagrams waiting
        self._fds: list[tuple[int, _Endpoint]] = []  # (socket's fd, endpoint), in the endpoints' order
        self._announced = False
        self.core = core = daemon.shell_core  # the core, or on the wall clock its proxy for the ground thread
        self.threaded = not daemon.sensor_clock
        if not 1 <= config.system_id <= 255:
            raise MavlinkShellError(f"mavlink.system_id must be 1..255, got {config.system_id}")
        registry = build_registry(core.settings)
        self.params_path = self._params_path(daemon.config, config)
        ground, overlay = self._apply_overlay(registry)
        self.gcs = MavlinkGcs(registry, system_id=config.system_id, uid=crc32_uid(daemon.config.vehicle_id),
                              ground=ground, origin=self._origin(config), mission=daemon.mission)
        self.gcs.overlay = dict(overlay)
        unix_offset = daemon.tlog_epoch_s if not daemon.sensor_clock else time.time()
        names: set[str] = set()
        try:
            for index, link_config in enumerate(config.links):
                where = f"mavlink.links[{index}] ({link_config.name!r})"
                if link_config.name in names:
                    raise MavlinkShellError(f"{where}: duplicate link name")
                names.add(link_config.name)
                self._open(where, index, link_config, unix_offset)
        except BaseException:
            self.close(quiet=True)
            raise

    def _apply_overlay(self, registry) -> tuple[GroundParams, dict]:
        """The parameters set over MAVLink before (the overlay file), applied to the core: (ground, overlay)."""
        ground, overlay = GroundParams(), {}
        if self.params_path.exists():
            try:
                settings, ground, overlay = load_overlay(str(self.params_path), registry, self.core.settings, ground)
            except ConfigError as exc:
                raise MavlinkShellError(f"parameter overlay: {exc}") from None
            result = self.core.apply_settings(0.0, settings)
            if not result.accepted:
                raise MavlinkShellError(f"parameter overlay {self.params_path}: {result.reason}")
        return ground, overlay

    @staticmethod
    def _origin(config: MavlinkConfig) -> GeoOrigin | None:
        try:
            return GeoOrigin(config.origin_lat_deg, config.origin_lon_deg, config.origin_alt_m) \
                if config.geodetic_origin else None
        except GeodesyError as exc:
            raise MavlinkShellError(f"mavlink.origin: {exc}") from None

    def _signing_key(self, where: str, link_config) -> bytes | None:
        if not link_config.signing_key_file:
            return None
        path = self.daemon.config.path(link_config.signing_key_file)
        try:
            return load_signing_key(str(path))
        except OSError as exc:
            raise MavlinkShellError(f"{where}: signing key {path}: cannot read: {exc.strerror or exc}") from None
        except ValueError as exc:
            raise MavlinkShellError(f"{where}: signing key {exc}") from None

    def _open(self, where: str, index: int, link_config, unix_offset: float) -> None:
        """One ``[[mavlink.links]]`` entry: its link, its socket and its tlog (an endpoint)."""
        daemon = self.daemon
        try:
            kind, host, port = parse_url(link_config.url)
        except ValueError as exc:
            raise MavlinkShellError(f"{where}: url: {exc}") from None
        key = self._signing_key(where, link_config)
        link_id = link_config.signing_link_id if link_config.signing_link_id >= 0 else index
        if link_id > 255:
            raise MavlinkShellError(f"{where}: signing_link_id must be 0..255")
        link = self.gcs.link(link_config.name, signing_key=key, signing_link_id=link_id, unix_offset_s=unix_offset)
        sock, target = _socket(where, link_config.url, kind, host, port)
        endpoint = _Endpoint(link, sock, kind, target)
        self.endpoints.append(endpoint)
        self._fds.append((sock.fileno(), endpoint))
        self._poll.register(sock, select.POLLIN)
        try:
            endpoint.tlog = TlogWriter(Path(daemon.run_dir) / tlog_name(link_config.name), daemon.config.logs.flush_s)
        except OSError as exc:
            raise MavlinkShellError(f"{where}: cannot open its tlog: {exc.strerror or exc}") from None

    @staticmethod
    def _params_path(daemon_config, config: MavlinkConfig) -> Path:
        if config.params_file:
            return daemon_config.path(config.params_file)
        return daemon_config.path(daemon_config.logs.directory).parent / "params.toml"

    def describe(self) -> str:
        parts = []
        for ep in self.endpoints:
            signed = "signed" if ep.link.signing_key is not None else "unsigned"
            if ep.target is not None:
                parts.append(f"{ep.link.name} → {ep.target[0]}:{ep.target[1]} ({signed})")
            else:
                host, port = ep.sock.getsockname()
                parts.append(f"{ep.link.name} on {host}:{port} ({signed})")
        return "MAVLink system %d: %s; %d parameters (overlay %s)" % (
            self.gcs.system_id, ", ".join(parts) or "no links", len(self.gcs.registry), self.params_path)

    # --- the tick -------------------------------------------------------------------------

    def _tlog(self, now: float, ep: _Endpoint, frame: bytes) -> None:
        t = now + self.daemon.tlog_epoch_s
        if t >= 0.0 and ep.tlog is not None:
            try:
                ep.tlog.write(t, frame)
            except (ValueError, OSError):
                pass

    def service(self, now: float, outputs) -> None:
        daemon = self.daemon
        if not self._announced:  # after the daemon's "up" line
            self._announced = True
            daemon.log(self.describe())
        core = self.core
        telemetry = outputs.telemetry
        gcs = self.gcs
        gcs.observe(telemetry, core)
        if self._fds:
            # the endpoints with a datagram (or an error: _receive reads it and goes on), in their order
            ready = self._poll.poll(0)
            if ready:
                fds = {fd for fd, _ in ready}
                for fd, ep in self._fds:
                    if fd in fds:
                        self._receive(now, ep)
        for ep in self.endpoints:
            self._send(now, ep, ep.link.service(now, telemetry, outputs.events, core))
        last = -math.inf
        for ep in self.endpoints:
            if ep.link.last_ground_s > last:
                last = ep.link.last_ground_s
        self.last_ground_s = last
        if gcs.overlay_dirty:
            gcs.overlay_dirty = False
            self._write_overlay()
        if gcs.reboot_requested:
            gcs.reboot_requested = False
            self._reboot_core()

    def _receive(self, now: float, ep: _Endpoint) -> None:
        """Every datagram waiting on ``ep`` (up to MAX_DATAGRAMS_PER_TICK) to its link, the replies out;
        a peer that sent a frame the link accepted is remembered (udpin)."""
        link = ep.link
        for _ in range(MAX_DATAGRAMS_PER_TICK):  # noqa: B007 (_ paces the yields)
            try:
                data, address = ep.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable from a vanished peer, and the like
                continue
            self._tlog(now, ep, data)
            before = link.stats.frames_in - link.stats.unsigned_rejected - link.stats.bad_signature - link.stats.replayed
            replies = link.receive(now, data, self.core)
            after = link.stats.frames_in - link.stats.unsigned_rejected - link.stats.bad_signature - link.stats.replayed
            if ep.target is None and after > before:
                if address in ep.peers or len(ep.peers) < MAX_PEERS:
                    ep.peers[address] = now
            self._send(now, ep, replies)
            if self.threaded and _ % 8 == 7:
                yield_gil()  # on the ground thread: let the loop have the GIL between datagrams
        else:  # a flood: the excess is read and dropped, so it costs little and is counted
            self._discard(ep)

    @staticmethod
    def _discard(ep: _Endpoint) -> None:
        for _ in range(MAX_DISCARD_PER_TICK):
            try:
                ep.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            ep.flood_dropped += 1

    def _send(self, now: float, ep: _Endpoint, frames: list[bytes]) -> None:
        if not frames:
            return
        destinations = ep.destinations(now)
        sendto = ep.sock.sendto
        t = now + self.daemon.tlog_epoch_s  # as _tlog, once for the batch
        tlog = ep.tlog if t >= 0.0 else None
        for frame in frames:
            if tlog is not None:
                try:
                    tlog.write(t, frame)
                except (ValueError, OSError):
                    pass
            for address in destinations:
                try:
                    sendto(frame, address)
                except OSError:  # nobody listening (ECONNREFUSED), a full buffer: UDP may drop
                    ep.send_errors += 1

    def _write_overlay(self) -> None:
        """The overlay file, atomically: a crash leaves the old file or the new one, never half."""
        path = self.params_path
        tmp = path.with_name(path.name + ".tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(overlay_text(self.gcs.overlay, self.gcs.registry))
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except OSError as exc:
            self.daemon.log(f"cannot write the parameter overlay {path}: {exc.strerror or exc}")

    def _reboot_core(self) -> None:
        """Reboot the flight core in place: the same object (every shell holds a reference to it)
        initialised afresh from its current settings — new estimator, controller, failsafe state."""
        daemon = self.daemon
        if self.core.reboot(daemon.last_tick_s, "rebooted by a ground station").accepted:
            daemon.log("flight core rebooted on request of a ground station (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)")

    def close(self, quiet: bool = False) -> None:
        for ep in self.endpoints:
            try:
                self._poll.unregister(ep.sock)
            except (KeyError, ValueError, OSError):
                pass
            try:
                ep.sock.close()
            except OSError:
                pass
            if ep.tlog is not None:
                try:
                    ep.tlog.close()
                except OSError:
                    pass
            if not quiet:
                self.daemon.log(f"mavlink {ep.link.name}: {ep.link.stats.summary()} send_errors={ep.send_errors} "
                                f"flood_dropped={ep.flood_dropped}")
        self.endpoints = []
        self._fds = []


def tlog_name(link_name: str) -> str:
    """The tlog of one ground link in the run's folder: ``gcs-<name>.tlog`` (odd characters as ``_``)."""
    return "gcs-" + "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in link_name) + ".tlog"


__all__ = ["MavlinkShell", "MavlinkShellError", "parse_url", "tlog_name"]
