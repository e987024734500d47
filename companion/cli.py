"""`mq-companion`: the vehicle's command line.

    mq-companion --config FILE [--check] [--mission FILE --autostart]   the flight daemon
    mq-companion check-params FILE                                     validate a vehicle parameter file
"""

from __future__ import annotations

import argparse
import math
import sys

from companion import vehicle as vm
from companion.config_file import ConfigError


def cmd_check_params(args: argparse.Namespace) -> int:
    try:
        params = vm.load_vehicle_params(args.file)
    except ConfigError as exc:
        print(f"mq-companion: {exc}", file=sys.stderr)
        return 2
    stretched, folded = params.frame.fold_min_rad, params.frame.fold_max_rad
    print(f"{args.file}: ok — mass {params.mass_kg:.3f} kg, "
          f"width {vm.overall_width_m(params, stretched) * 100:.1f} cm stretched, "
          f"{vm.overall_width_m(params, folded) * 100:.1f} cm folded at {math.degrees(folded):.0f}°")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] != "check-params":
        from companion.daemon.main import main as daemon_main
        return daemon_main(argv)
    parser = argparse.ArgumentParser(prog="mq-companion", description="morphquad companion computer")
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser("check-params", help="validate a vehicle parameter file (e.g. deploy/vehicle.toml)")
    check.add_argument("file")
    args = parser.parse_args(argv)
    return {"check-params": cmd_check_params}[args.command](args)


if __name__ == "__main__":
    raise SystemExit(main())
