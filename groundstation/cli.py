"""`mq-gcs`: the ground station's command line.

    mq-gcs validate FILE [FILE ...]   check mission files offline: format, fields, references

The vehicle checks a mission again, whole, against its own envelope (geofence, speeds, fold
range, gap widths) before anything moves; offline, the ground station checks everything that
does not depend on the vehicle.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from companion.mission import MissionRejected, load_mission


def cmd_validate(args: argparse.Namespace) -> int:
    status = 0
    for name in args.files:
        path = Path(name)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            print(f"{name}: cannot read: {exc.strerror or exc}", file=sys.stderr)
            status = 1
            continue
        try:
            mission = load_mission(text, name)
        except MissionRejected as exc:
            print(str(exc), file=sys.stderr)
            status = 1
            continue
        kinds = ", ".join(step.kind for step in mission.steps)
        print(f"{name}: ok — '{mission.name}', {len(mission.steps)} steps ({kinds})")
    return status


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mq-gcs", description="morphquad ground station")
    sub = parser.add_subparsers(dest="command", required=True)
    validate = sub.add_parser("validate", help="check mission files offline (the vehicle checks its envelope too)")
    validate.add_argument("files", nargs="+", metavar="FILE")
    args = parser.parse_args(argv)
    return {"validate": cmd_validate}[args.command](args)


if __name__ == "__main__":
    raise SystemExit(main())
