"""`mq-gcs`: the ground station's command line.

    mq-gcs validate FILE [FILE ...]              check mission files offline: format, fields, references
    mq-gcs vehicles [--watch]                    the vehicles alive on Zenoh (liveliness)
    mq-gcs run FILE --vehicle ID                 fly a mission file and follow it (exit 0: success)
    mq-gcs panel [--host H] [--port P]           the browser panel (http://127.0.0.1:8080; off loopback it needs a
                 [--token T] [--observer]       token, printed at start when not given: groundstation/panel_access.py)
    mq-gcs replay LOG [--host H] [--port P]      play a flight log (flight.csv) in the 3D view (http://127.0.0.1:8090)
    mq-gcs router --config deploy/zenoh/router.json5   a Zenoh router for the lab (deploy/ZENOH.md)

Zenoh options (vehicles, run, panel): ``--connect ENDPOINT`` (repeatable; default
tcp/127.0.0.1:7447, the daemon's embedded default), ``--listen ENDPOINT``, ``--zenoh-config
FILE`` (a JSON5 file such as deploy/zenoh/groundstation.json5, which wins over the others) and
``--prefix`` (the key space, default ``morphquad``).

The vehicle checks a mission again, whole, against its own envelope (geofence, speeds, fold
range, gap widths) before anything moves; offline, the ground station checks everything that
does not depend on the vehicle.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from companion.extras import run_command
from companion.mission import MissionRejected, load_mission, read_mission_file

#: Missions shipped with a source checkout (the panel's default chooser folder).
SHIPPED_MISSIONS = Path(__file__).resolve().parents[1] / "deploy" / "missions"


def cmd_validate(args: argparse.Namespace) -> int:
    status = 0
    for name in args.files:
        try:
            mission = load_mission(read_mission_file(name), name)
        except MissionRejected as exc:
            print(str(exc), file=sys.stderr)
            status = 1
            continue
        kinds = ", ".join(step.kind for step in mission.steps)
        print(f"{name}: ok — '{mission.name}', {len(mission.steps)} steps ({kinds})")
    return status


def _fleet_config(args: argparse.Namespace, heartbeat_hz: float = 0.0):
    from groundstation.fleet import DEFAULT_ENDPOINT, FleetConfig

    return FleetConfig(prefix=args.prefix, connect=tuple(args.connect or (DEFAULT_ENDPOINT,)), listen=tuple(args.listen or ()),
                       mode=args.mode, config_file=args.zenoh_config or "", station=args.station, heartbeat_hz=heartbeat_hz)


def _open_fleet(args: argparse.Namespace, heartbeat_hz: float = 0.0, on_presence=None):
    from groundstation.fleet import Fleet

    try:
        fleet = Fleet(_fleet_config(args, heartbeat_hz))
        if on_presence is not None:  # before open: the liveliness history arrives at once
            fleet.on_presence(on_presence)
        return fleet.open()
    except Exception as exc:  # zenoh.ZError: a bad config file, certificate or endpoint
        print(f"mq-gcs: cannot open the Zenoh session: {exc}", file=sys.stderr)
        return None


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def cmd_vehicles(args: argparse.Namespace) -> int:
    from groundstation.fleet import alive_vehicles

    if not args.watch:
        try:
            found = alive_vehicles(_fleet_config(args), args.timeout)
        except Exception as exc:
            print(f"mq-gcs: cannot open the Zenoh session: {exc}", file=sys.stderr)
            return 2
        for vid in found:
            print(vid)
        if not found:
            print("mq-gcs: no vehicle alive", file=sys.stderr)
        return 0
    stop = _stop_on_signals()
    fleet = _open_fleet(args, on_presence=lambda vid, alive: print(f"{'+' if alive else '-'} {vid}", flush=True))
    if fleet is None:
        return 2
    try:
        while not stop.wait(0.2):
            pass
    finally:
        fleet.close()
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from groundstation.run import EXIT_FILE, EXIT_VEHICLE, RunOptions, run_mission

    try:  # the file first: a bad file is the user's to fix, whatever the network does
        load_mission(read_mission_file(args.file), args.file)
    except MissionRejected as exc:
        print(f"mq-gcs: mission rejected offline:\n{exc}", file=sys.stderr)
        return EXIT_FILE
    fleet = _open_fleet(args, heartbeat_hz=5.0)
    if fleet is None:
        return EXIT_VEHICLE
    try:
        return run_mission(fleet, args.file, RunOptions(args.vehicle, args.takeoff_altitude, args.timeout, args.find_timeout))
    except KeyboardInterrupt:
        print("mq-gcs: interrupted; the vehicle carries on with what it was told (hold or land it from the panel)",
              file=sys.stderr)
        return 130
    finally:
        fleet.close()


def cmd_panel(args: argparse.Namespace) -> int:
    import os

    import viser  # noqa: F401 - the 'ground' extra, checked before any link opens (main() says what to install)

    from groundstation.panel import serve
    from groundstation.panel_access import AccessError, make_policy
    from groundstation.panel_front import FrontError

    try:
        access = make_policy(args.host, operator_token=args.token or os.environ.get("MQ_PANEL_TOKEN", ""),
                             observer_token=args.observer_token or os.environ.get("MQ_PANEL_OBSERVER_TOKEN", ""),
                             observer_only=args.observer, allowed_origins=tuple(args.allow_origin or ()))
    except AccessError as exc:
        print(f"mq-gcs panel: {exc}", file=sys.stderr)
        return 2
    fleet = _open_fleet(args, heartbeat_hz=5.0)
    if fleet is None:
        return 2
    stop = _stop_on_signals()
    try:
        return serve(fleet, args.missions, args.host, args.port, stop, access)
    except FrontError as exc:  # the front cannot listen there
        print(f"mq-gcs panel: {exc}", file=sys.stderr)
        return 2
    finally:
        fleet.close()


def cmd_replay(args: argparse.Namespace) -> int:
    import viser  # noqa: F401 - the 'ground' extra
    from groundstation.flight_log import FlightLogError, read_flight_log
    from groundstation.replay import serve_replay

    try:
        log = read_flight_log(args.log)
    except FlightLogError as exc:
        print(f"mq-gcs: {exc}", file=sys.stderr)
        return 2
    return serve_replay(log, args.host, args.port, _stop_on_signals())


def cmd_router(args: argparse.Namespace) -> int:
    """A Zenoh session in router mode is a Zenoh router (deploy/ZENOH.md; zenohd uses the same file)."""
    import zenoh

    try:
        config = zenoh.Config.from_file(args.config)
        config.insert_json5("mode", '"router"')
        session = zenoh.open(config)
    except Exception as exc:
        print(f"mq-gcs: cannot start the router from {args.config}: {exc}", file=sys.stderr)
        return 2
    stop = _stop_on_signals()
    print(f"mq-gcs: Zenoh router {session.zid()} up ({args.config}); Ctrl-C stops it", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


def _zenoh_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="a Zenoh endpoint to connect to (repeatable; "
                                                                          "default tcp/127.0.0.1:7447)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", help="a Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config (deploy/zenoh/groundstation.json5)")
    p.add_argument("--mode", default="peer", choices=("peer", "client"), help="Zenoh mode without --zenoh-config "
                   "(default peer: it waits for the vehicle to come up)")
    p.add_argument("--prefix", default="morphquad", help="the key space (default morphquad)")
    p.add_argument("--station", default="gcs", help="this ground station's name in its heartbeat")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mq-gcs", description="morphquad ground station")
    sub = parser.add_subparsers(dest="command", required=True)
    validate = sub.add_parser("validate", help="check mission files offline (the vehicle checks its envelope too)")
    validate.add_argument("files", nargs="+", metavar="FILE")
    vehicles = sub.add_parser("vehicles", help="list the vehicles alive on Zenoh")
    vehicles.add_argument("--watch", action="store_true", help="follow vehicles coming and going until Ctrl-C")
    vehicles.add_argument("--timeout", type=float, default=1.0, help="how long to wait for answers (s, default 1)")
    _zenoh_options(vehicles)
    run = sub.add_parser("run", help="fly a mission file on a vehicle and follow it")
    run.add_argument("file", metavar="FILE")
    run.add_argument("--vehicle", required=True, help="the vehicle id (mq-gcs vehicles)")
    run.add_argument("--takeoff-altitude", type=float, default=1.0,
                     help="take off to this height first when on the ground and the mission has no takeoff (m)")
    run.add_argument("--timeout", type=float, default=600.0, help="give up after this long (s)")
    run.add_argument("--find-timeout", type=float, default=10.0, help="wait this long for the vehicle to appear (s)")
    _zenoh_options(run)
    panel = sub.add_parser("panel", help="the browser panel (Viser)")
    panel.add_argument("--host", default="127.0.0.1", help="the address to listen on (default 127.0.0.1, this machine "
                       "only; any other address requires a token)")
    panel.add_argument("--port", type=int, default=8080, help="the port (default 8080; 0 picks a free one)")
    panel.add_argument("--token", help="the operator's token (default: $MQ_PANEL_TOKEN, else generated and printed when "
                       "the panel is off loopback; given on loopback, it is required there too)")
    panel.add_argument("--observer-token", help="a read-only token (default: $MQ_PANEL_OBSERVER_TOKEN, else generated "
                       "and printed whenever a token is required)")
    panel.add_argument("--observer", action="store_true", help="read-only panel: no browser can command")
    panel.add_argument("--allow-origin", action="append", metavar="URL", help="also accept websockets from this Origin "
                       "(an authenticating reverse proxy's, e.g. https://panel.lab; repeatable)")
    panel.add_argument("--missions", default=str(SHIPPED_MISSIONS), help="the mission chooser's folder (default deploy/missions)")
    _zenoh_options(panel)
    replay = sub.add_parser("replay", help="play a flight log (the daemon's flight.csv) in the 3D view")
    replay.add_argument("log", metavar="LOG", help="a flight.csv written by mq-companion (deploy/LOGS.md)")
    replay.add_argument("--host", default="127.0.0.1")
    replay.add_argument("--port", type=int, default=8090)
    router = sub.add_parser("router", help="a Zenoh router from a JSON5 config (the lab's; deploy/ZENOH.md)")
    router.add_argument("--config", required=True, help="deploy/zenoh/router.json5")
    args = parser.parse_args(argv)
    commands = {"validate": cmd_validate, "vehicles": cmd_vehicles, "run": cmd_run, "panel": cmd_panel, "replay": cmd_replay,
                "router": cmd_router}
    return run_command("mq-gcs", args.command, commands[args.command], args)


if __name__ == "__main__":
    raise SystemExit(main())
