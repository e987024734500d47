"""`mq-sim`: the simulated vehicle's command line.

    mq-sim model --fold-deg A [--json] [--params FILE]   the model at one fold angle
    mq-sim demo [--controller C] [--out DIR]             the model, then the four experiments and their figures
    mq-sim scenario NAME [--controller C] [--seed N] [--json] [--plot FILE.png]
    mq-sim sitl --lockstep|--realtime [--world FILE] [--faults FILE]   the Arduino on a pty and the mocap on UDP
    mq-sim safety-report [--check] [--doc FILE]           fly every fault; write the measured table into deploy/SAFETY.md
    mq-sim plot LOG [--out FILE.png]                       the paper-style figure from a flight log
    mq-sim stack [--world FILE] [--port 8080]              make demo: simulator, daemon and panel together
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from companion import vehicle as vm
from companion.config_file import ConfigError

#: The shipped parameter file, next to the packages in a source checkout.
SHIPPED_PARAMS = Path(__file__).resolve().parents[1] / "deploy" / "vehicle.toml"


def model_summary(params: vm.VehicleParams, fold_rad: float) -> dict:
    """The model at one fold angle, as plain numbers (the `--json` object)."""
    props = vm.mass_properties(params, fold_rad)
    rotors_b = vm.rotor_positions_b_m(params, fold_rad)
    return {
        "fold_deg": math.degrees(fold_rad),
        "servo_deg": math.degrees(vm.servo_from_fold(params, fold_rad)),
        "tip_to_tip_m": vm.tip_to_tip_m(params, fold_rad),
        "frame_side_m": vm.frame_side_m(params, fold_rad),
        "overall_width_m": vm.overall_width_m(params, fold_rad),
        "mass_kg": props.mass_kg,
        "cog_offset_m": props.cog_c_m.tolist(),
        "inertia_kgm2": props.inertia_kgm2.tolist(),
        "rotor_positions_m": rotors_b.tolist(),
        "rotor_positions_c_m": vm.rotor_positions_c_m(params, fold_rad).tolist(),
        "roll_pitch_arm_m": float(abs(rotors_b[0, 1])),
        "allocation_matrix": vm.allocation_matrix(params, fold_rad).tolist(),
        "hover_rotor_speed_rad_s": vm.hover_rotor_speed_rad_s(params),
    }


def _print_model(summary: dict) -> None:
    s = summary
    j = np.array(s["inertia_kgm2"])
    print(f"fold {s['fold_deg']:.1f}° (servo {s['servo_deg']:.1f}°)")
    print(f"  tip-to-tip L      {s['tip_to_tip_m'] * 100:6.2f} cm   (eq. 1)")
    print(f"  frame side        {s['frame_side_m'] * 100:6.2f} cm")
    print(f"  overall width     {s['overall_width_m'] * 100:6.2f} cm   (with propellers)")
    print(f"  mass              {s['mass_kg']:.3f} kg")
    print(f"  CoG in F_c        ({', '.join(f'{x * 1000:+.1f}' for x in s['cog_offset_m'])}) mm   (eq. 2)")
    print(f"  J diag            ({', '.join(f'{x:.3e}' for x in np.diag(j))}) kg m²   (eqs. 3–5)")
    print(f"  roll/pitch arm    {s['roll_pitch_arm_m'] * 100:6.2f} cm")
    print(f"  hover rotor speed {s['hover_rotor_speed_rad_s']:.0f} rad/s")


def _load_params(path: str | None) -> vm.VehicleParams:
    """The file given, else the shipped deploy/vehicle.toml, else the built-in defaults (the same values)."""
    if path is None:
        if not SHIPPED_PARAMS.exists():
            print("mq-sim: using built-in vehicle parameters (no --params given)", file=sys.stderr)
            return vm.VehicleParams()
        path = str(SHIPPED_PARAMS)
    try:
        return vm.load_vehicle_params(path)
    except ConfigError as exc:
        print(f"mq-sim: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def cmd_model(args: argparse.Namespace) -> int:
    params = _load_params(args.params)
    fold = math.radians(args.fold_deg)
    lo, hi = params.frame.fold_min_rad, params.frame.fold_max_rad
    if not lo - 1e-9 <= fold <= hi + 1e-9:
        print(f"mq-sim: --fold-deg {args.fold_deg} is outside the fold range "
              f"{math.degrees(lo):.0f}–{math.degrees(hi):.0f}°", file=sys.stderr)
        return 2
    summary = model_summary(params, fold)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_model(summary)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The model stretched and folded, then the paper's four experiments with their figures."""
    from sim_bridge.plots import plot_result
    from sim_bridge.scenarios import SCENARIOS, run_scenario

    params = _load_params(args.params)
    print("morphquad simulated vehicle — the model (paper §II-B)\n")
    for fold in (params.frame.fold_min_rad, params.frame.fold_max_rad):
        _print_model(model_summary(params, fold))
        print()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"The paper's four experiments (§IV), flown by the flight core in lockstep ({args.controller}):\n")
    for name in SCENARIOS:
        result = run_scenario(name, args.controller, args.seed, params=params)
        figure = out / f"{name}.png"
        plot_result(result, str(figure))
        shown = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                          for k, v in result.metrics.items() if not k.endswith(("time_s", "_grasp_m", "_release_m", "_grasp_s", "_release_s")))
        print(f"  {name:13s} {shown}")
        print(f"  {'':13s} {result.sim_s:.1f} s flown in {result.wall_s:.1f} s; figure {figure}")
    return 0


def cmd_scenario(args: argparse.Namespace) -> int:
    from sim_bridge.scenarios import run_scenario

    params = _load_params(args.params)
    result = run_scenario(args.name, args.controller, args.seed, params=params)
    if args.plot:
        from sim_bridge.plots import plot_result
        plot_result(result, args.plot)
    if args.json:
        print(json.dumps(result.summary()))
    else:
        print(f"{result.scenario} with {result.controller}, seed {result.seed}: "
              f"{result.sim_s:.1f} s simulated in {result.wall_s:.1f} s ({result.sim_s / result.wall_s:.0f}× real time)")
        for key, value in result.metrics.items():
            print(f"  {key:24s} {value:.4g}" if isinstance(value, float) else f"  {key:24s} {value}")
        if args.plot:
            print(f"  figure: {args.plot}")
    return 0


def cmd_sitl(args: argparse.Namespace) -> int:
    from sim_bridge.faults import check_sitl, load_faults
    from sim_bridge.sitl import Sitl, SitlConfig, open_pty
    from sim_bridge.worldfile import load_world

    params = _load_params(args.params)
    try:
        world = load_world(args.world)
        check_sitl(world.faults, args.world)
        faults = load_faults(args.faults) if args.faults else ()
        check_sitl(faults, args.faults or "")
    except ConfigError as exc:
        print(f"mq-sim: {exc}", file=sys.stderr)
        return 2
    master, _slave, path = open_pty()
    config = SitlConfig(lockstep=args.lockstep, mocap_port=args.mocap_port, mocap_kind=args.mocap_kind,
                        loop_rate_hz=args.loop_rate_hz, duration_s=args.duration, seed=args.seed)
    sitl = Sitl(params, world, config, master, truth_log=args.truth_log, faults=faults)
    print(f"serial: {path}", flush=True)
    try:
        sitl.run()
    except TimeoutError as exc:
        print(f"mq-sim: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        sitl.close()
    if args.realtime:
        print(sitl.latency_summary(), flush=True)
    return 0


def cmd_safety_report(args: argparse.Namespace) -> int:
    from sim_bridge.safety_report import main as report_main

    return report_main(args.doc, check=args.check, seed=args.seed, params=_load_params(args.params), as_json=args.json)


def cmd_stack(args: argparse.Namespace) -> int:
    from sim_bridge.stack import run

    return run(args.world, args.missions, args.config, args.host, args.port)


def cmd_plot(args: argparse.Namespace) -> int:
    from sim_bridge.logplot import plot_flight_log

    try:
        plot_flight_log(args.log, args.out)
    except (OSError, ValueError) as exc:
        print(f"mq-sim: {args.log}: {exc}", file=sys.stderr)
        return 2
    print(f"figure: {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mq-sim", description="The simulated morphing quadrotor.")
    parser.add_argument("--params", default=None, help="vehicle parameter file (default: the shipped deploy/vehicle.toml)")
    sub = parser.add_subparsers(dest="command", required=True)
    model = sub.add_parser("model", help="print geometry and mass properties at one fold angle")
    model.add_argument("--fold-deg", type=float, required=True)
    model.add_argument("--json", action="store_true", help="one JSON object")
    demo = sub.add_parser("demo", help="the model, then the paper's four experiments with figures")
    demo.add_argument("--controller", default="asmc", choices=("asmc", "asmc-nodob", "pid"))
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", default="artifacts/figures", help="where the figures go (default artifacts/figures)")
    from sim_bridge.scenarios import CONTROLLERS, SCENARIOS
    scenario = sub.add_parser("scenario", help="fly one of the paper's experiments in lockstep")
    scenario.add_argument("name", choices=SCENARIOS)
    scenario.add_argument("--controller", choices=CONTROLLERS, default="asmc")
    scenario.add_argument("--seed", type=int, default=0)
    scenario.add_argument("--json", action="store_true", help="one JSON object")
    scenario.add_argument("--plot", metavar="FILE.png", help="draw the paper-style figure")
    sitl = sub.add_parser("sitl", help="play the Arduino on a pty and the mocap on UDP for the real daemon")
    mode = sitl.add_mutually_exclusive_group(required=True)
    mode.add_argument("--lockstep", action="store_true", help="the daemon's clock follows the simulator (tests, CI)")
    mode.add_argument("--realtime", action="store_true", help="wall-clock pace (the demo)")
    sitl.add_argument("--world", default=str(SHIPPED_PARAMS.parent / "worlds" / "circle-morph.toml"))
    sitl.add_argument("--mocap-port", type=int, default=14560,
                      help="the daemon's mocap UDP port (default 14560; 14550 is QGroundControl's)")
    sitl.add_argument("--mocap-kind", default="odometry", choices=("odometry", "att_pos_mocap", "vision_position_estimate"))
    sitl.add_argument("--loop-rate-hz", type=float, default=400.0, help="the daemon's loop rate (lockstep)")
    sitl.add_argument("--duration", type=float, default=60.0, help="simulated seconds")
    sitl.add_argument("--seed", type=int, default=0)
    sitl.add_argument("--truth-log", help="CSV of the true pose at 100 Hz")
    sitl.add_argument("--faults", metavar="FILE", help="a fault schedule: [[faults]] tables (sim_bridge/faults.py)")
    report = sub.add_parser("safety-report", help="fly every fault in lockstep and write the measured table into deploy/SAFETY.md")
    report.add_argument("--doc", default=str(SHIPPED_PARAMS.parent / "SAFETY.md"), help="the document to update")
    report.add_argument("--check", action="store_true", help="do not write: exit 1 if the document's table is stale")
    report.add_argument("--seed", type=int, default=0)
    report.add_argument("--json", action="store_true", help="print the measured rows as JSON too")
    stack = sub.add_parser("stack", help="make demo: the simulated vehicle in real time, the daemon and the panel")
    stack.add_argument("--world", help="world file (default deploy/worlds/demo.toml)")
    stack.add_argument("--missions", help="the panel's mission folder (default deploy/demo/missions)")
    stack.add_argument("--config", help="the daemon's config (default deploy/config/demo.toml)")
    stack.add_argument("--host", default="127.0.0.1", help="the panel's address (default 127.0.0.1)")
    stack.add_argument("--port", type=int, default=8080, help="the panel's port (default 8080)")
    plot = sub.add_parser("plot", help="draw the paper-style figure from a daemon's flight log (flight.csv or flight.ulg)")
    plot.add_argument("log", help="a flight.csv or flight.ulg written by mq-companion")
    plot.add_argument("--out", default="flight.png", help="the PNG to write (default flight.png)")
    args = parser.parse_args(argv)
    commands = {"model": cmd_model, "demo": cmd_demo, "scenario": cmd_scenario, "sitl": cmd_sitl, "plot": cmd_plot,
                "safety-report": cmd_safety_report, "stack": cmd_stack}
    return commands[args.command](args)


if __name__ == "__main__":
    raise SystemExit(main())
