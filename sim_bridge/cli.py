"""`mq-sim`: the simulated vehicle's command line.

    mq-sim model --fold-deg A [--json] [--params FILE]   the model at one fold angle
    mq-sim demo [--controller C] [--out DIR]             the model, then the four experiments and their figures
    mq-sim scenario NAME [--controller C] [--seed N] [--json] [--plot FILE.png]
    mq-sim sitl --lockstep|--realtime [--world FILE] [--faults FILE]   the Arduino on a pty and the mocap on UDP
    mq-sim sitl --firmware [ELF] --lockstep|--realtime ...   the same with the built sketch in an emulated ATmega328P
    mq-sim safety-report [--check] [--doc FILE]           fly every fault; write the measured table into deploy/SAFETY.md
    mq-sim plot LOG [--out FILE.png]                       the paper-style figure from a flight log
    mq-sim stack [--world FILE] [--port 8080] [--firmware]  make demo: simulator, daemon and panel together
    mq-sim margins [--fold-deg A …] [--esc-hz HZ …] [--gains FILE] [--json]   loop margins around hover
    mq-sim stack [--world FILE] [--port 8080]              make demo: simulator, daemon and panel together
    mq-sim robustness [--n N] [--seed S] [--jobs J] [--out DIR] [--cases C,..]   the Monte Carlo campaign
    mq-sim robustness --suite | --gains | --replay CASE:K    the step suite; one gain at a time; one draw again
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np

from companion import vehicle as vm
from companion.config_file import ConfigError
from companion.extras import run_command

#: The shipped parameter file, next to the packages in a source checkout.
SHIPPED_PARAMS = Path(__file__).resolve().parents[1] / "deploy" / "vehicle.toml"
#: What `make firmware` builds (sim_bridge/firmware.py).
FIRMWARE_ELF = Path(__file__).resolve().parents[1] / "build" / "firmware" / "morphquad_link.elf"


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


def _figures_possible() -> None:
    """Fail at once, not after the flights, when the figures' extra is not installed."""
    import matplotlib  # noqa: F401 - the 'sim' extra (main() turns its absence into a message)


def cmd_demo(args: argparse.Namespace) -> int:
    """The model stretched and folded, then the paper's four experiments with their figures."""
    _figures_possible()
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

    if args.plot:
        _figures_possible()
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


def _step_row(r: dict) -> str:
    m = r["metrics"]

    def num(key: str, scale: float = 1.0, digits: int = 1) -> str:
        value = m.get(key)
        return "–" if not isinstance(value, (int, float)) or isinstance(value, bool) else f"{value * scale:.{digits}f}"

    return (f"| {r['step_case']} | {'yes' if r['success'] else 'NO'} | {'yes' if m.get('within_limits') else 'no'} | "
            f"{num('final_err_m', 100)} | {num('overshoot_pct', digits=0)} | {num('speed_excess_pct', digits=0)} | "
            f"{num('settle_s', digits=2) if m.get('settle_s') != 'inf' else 'inf'} | {num('max_height_m', digits=2)} | "
            f"{r['cpu_s']:.2f} | {m.get('failure') or r['failure']} |")


_STEP_HEADER = ("| step | success | within limits | final err cm | overshoot % | speed excess % | settle s | "
                "max height m | CPU s | what went wrong |\n|---|---|---|---|---|---|---|---|---|---|")


def cmd_robustness(args: argparse.Namespace) -> int:
    _figures_possible()  # the campaign's figure is written at the end of hours of flights
    from sim_bridge import robustness as rb
    from sim_bridge.steps import STEP_CASES, step_case

    out = Path(args.out)
    try:
        if not 1 <= args.jobs <= rb.MAX_JOBS:
            raise ValueError(f"--jobs must be within 1 and {rb.MAX_JOBS}, got {args.jobs}")
        cases = tuple(rb.check_case(c) for c in args.cases.split(",")) if args.cases else rb.CASES
        steps = tuple(step_case(c) for c in args.steps.split(",")) if args.steps else tuple(STEP_CASES.values())
        replay = rb.parse_replay(args.replay) if args.replay else None
        if not 1 <= args.n <= rb.MAX_N:
            raise ValueError(f"--n must be within 1 and {rb.MAX_N} draws per case, got {args.n}")
    except ValueError as exc:
        print(f"mq-sim robustness: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    if replay is not None:
        record = rb.fly(rb.draw(replay[0], args.seed, replay[1]), args.controller)
        print(json.dumps(record, indent=1))
        return 0 if record["success"] else 1

    out.mkdir(parents=True, exist_ok=True)
    partial = (out / "flights.jsonl").open("w")  # each flight as it lands: an interrupted campaign keeps them

    def progress(record: dict) -> None:
        partial.write(json.dumps(record) + "\n")
        partial.flush()
        name = record["step_case"] if args.suite or args.gains else record["label"] + (
            f" ({record['step_case']})" if record["step_case"] else "")
        gain = f"{record['gain']} ×{record['scale']:g} " if "gain" in record else ""
        print(f"  {'ok  ' if record['success'] else 'FAIL'} {gain}{name} {record['cpu_s']:.1f} s CPU"
              f"{': ' + record['failure'] if record['failure'] else ''}", flush=True)

    if args.suite:
        draws = [rb.dataclasses.replace(rb.nominal("steps", args.seed), step_case=c.name) for c in steps]
        records = rb.run_many(draws, args.jobs, args.controller, progress=progress)
        out.mkdir(parents=True, exist_ok=True)
        (out / "steps.json").write_text(json.dumps({"seed": args.seed, "controller": args.controller, "flights": records}, indent=1))
        ok = sum(r["success"] for r in records)
        within = sum(bool(r["metrics"].get("within_limits")) for r in records)
        text = (f"# Step suite, nominal airframe, {args.controller}, seed {args.seed}\n\n{ok}/{len(records)} succeed, "
                f"{within}/{len(records)} within the limits (overshoot ≤ 10 %, speed ≤ limit + 10 %).\n\n"
                + _STEP_HEADER + "\n" + "\n".join(_step_row(r) for r in records) + "\n")
        (out / "steps.md").write_text(text)
        print(text)
        print(f"{len(records)} flights in {time.perf_counter() - start:.0f} s; {out / 'steps.md'}, {out / 'steps.json'}")
        return 0 if within == len(records) else 1
    if args.gains:
        records = rb.gain_sweep(args.controller, steps, args.jobs, progress=progress)
        out.mkdir(parents=True, exist_ok=True)
        (out / "gains.json").write_text(json.dumps({"controller": args.controller, "flights": records}, indent=1))
        text = rb.gains_markdown(records, args.controller)
        (out / "gains.md").write_text(text)
        print(text)
        print(f"{len(records)} flights in {time.perf_counter() - start:.0f} s; {out / 'gains.md'}, {out / 'gains.json'}")
        return 0 if all(r["success"] for r in records) else 1
    draws = rb.campaign_draws(cases, args.n, args.seed)
    print(f"robustness: {len(draws)} flights ({args.n} per case: {', '.join(cases)}), seed {args.seed}, {args.jobs} job(s)")
    records = rb.run_many(draws, args.jobs, args.controller, progress=progress)
    summary = rb.write_report(records, out, args.seed)
    print(rb.markdown(summary, records, "Robustness campaign", args.seed))
    print(f"{len(records)} flights in {time.perf_counter() - start:.0f} s; "
          f"{out / 'robustness.md'}, {out / 'robustness.json'}, {out / 'robustness.png'}")
    return 0 if all(r["success"] for r in records) else 1


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def cmd_sitl(args: argparse.Namespace) -> int:
    from sim_bridge.faults import check_sitl, load_faults
    from sim_bridge.sitl import Sitl, SitlConfig, open_pty
    from sim_bridge.worldfile import load_world

    params = _load_params(args.params)
    try:
        world = load_world(args.world)
        check_sitl(world.faults, args.world, lockstep=args.lockstep)
        faults = load_faults(args.faults) if args.faults else ()
        check_sitl(faults, args.faults or "", lockstep=args.lockstep)
    except ConfigError as exc:
        print(f"mq-sim: {exc}", file=sys.stderr)
        return 2
    if not args.reply_timeout > 0.0:
        print(f"mq-sim: --reply-timeout must be positive seconds, not {args.reply_timeout!r}", file=sys.stderr)
        return 2
    master, _slave, path = open_pty()
    config = SitlConfig(lockstep=args.lockstep, mocap_port=args.mocap_port, mocap_kind=args.mocap_kind,
                        loop_rate_hz=args.loop_rate_hz, duration_s=args.duration, seed=args.seed,
                        reply_timeout_s=args.reply_timeout)
    if args.daemon_loss is not None and not (args.firmware and args.lockstep):
        print("mq-sim: --daemon-loss needs --firmware and --lockstep", file=sys.stderr)
        return 2
    if args.firmware:
        from sim_bridge.firmware import FirmwareError
        from sim_bridge.firmware_sitl import FirmwareSitl
        try:
            sitl = FirmwareSitl(params, world, config, master, truth_log=args.truth_log, faults=faults,
                                elf=Path(args.firmware), daemon_loss_s=args.daemon_loss)
        except FirmwareError as exc:
            print(f"mq-sim: --firmware: {exc}", file=sys.stderr)
            return 2
    else:
        sitl = Sitl(params, world, config, master, truth_log=args.truth_log, faults=faults)
    print(f"serial: {path}", flush=True)
    # Ctrl-C and SIGTERM (mq-sim stack, systemd) end a run with its summary. Both are set here, as the
    # daemon and mq-gcs do: a simulator started as a background job of a script (`mq-sim sitl ... &`)
    # inherits SIGINT ignored, and Python then leaves it ignored, so Ctrl-C (or `kill -INT`) did nothing.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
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

    return run(args.world, args.missions, args.config, args.host, args.port, firmware=args.firmware,
               hardware_priority=args.hardware_priority)


def cmd_plot(args: argparse.Namespace) -> int:
    _figures_possible()
    from sim_bridge.logplot import plot_flight_log

    try:
        plot_flight_log(args.log, args.out)
    except (OSError, ValueError) as exc:
        print(f"mq-sim: {args.log}: {exc}", file=sys.stderr)
        return 2
    print(f"figure: {args.out}")
    return 0


#: The shipped gain file, next to the packages in a source checkout.
SHIPPED_GAINS = SHIPPED_PARAMS.parent / "gains.toml"


def cmd_margins(args: argparse.Namespace) -> int:
    """Gain, phase and delay margins of every loop around hover (sim_bridge/margins.py)."""
    from companion.control.gains import ControlGains, load_gains
    from sim_bridge import margins as mg

    params = _load_params(args.params)
    try:
        gains = load_gains(args.gains) if args.gains else (load_gains(SHIPPED_GAINS) if SHIPPED_GAINS.exists()
                                                            else ControlGains())
    except (ConfigError, OSError) as exc:
        print(f"mq-sim: {exc}", file=sys.stderr)
        return 2
    if args.outside_boundary_layer:
        if args.controller == "pid":
            print("mq-sim: --outside-boundary-layer is for the sliding-mode controllers (asmc, asmc-nodob)", file=sys.stderr)
            return 2
        gains = mg.outside_layer_gains(gains)
    lo, hi = math.degrees(params.frame.fold_min_rad), math.degrees(params.frame.fold_max_rad)
    bad = [a for a in args.fold_deg if not (math.isfinite(a) and lo - 1e-9 <= a <= hi + 1e-9)]
    if bad:
        print(f"mq-sim: --fold-deg {bad[0]:g} is outside the fold range {lo:.0f}–{hi:.0f}°", file=sys.stderr)
        return 2
    try:
        setups = [mg.MarginSetup(esc_hz=hz, loop_delay_ticks=args.loop_delay_ticks, controller=args.controller)
                  for hz in args.esc_hz]
    except ValueError as exc:
        print(f"mq-sim: {exc}", file=sys.stderr)
        return 2
    results: list = []
    for setup in setups:
        print(f"measuring at ESC {setup.esc_hz:g} Hz, folds {', '.join(f'{a:g}°' for a in args.fold_deg)} …",
              file=sys.stderr, flush=True)
        results.extend(mg.margins_table(params, gains, tuple(args.fold_deg), tuple(args.loops), setup))
    checks = []
    if args.check_delay:
        setup = setups[0]
        trim = mg.fold_trim(mg.hover_trim(params, gains, setup), args.fold_deg[0])
        measured = [r.margins.delay_margin_ms for r in results
                    if r.loop == args.check_delay and r.esc_hz == setup.esc_hz and r.fold_deg == args.fold_deg[0]]
        predicted = measured[0] if measured else mg.measure_loop(trim, args.check_delay).margins.delay_margin_ms
        if not math.isfinite(predicted):
            print(f"mq-sim: {args.check_delay}: no gain crossover in the measured band, nothing to check", file=sys.stderr)
            return 2
        try:
            simulated = mg.instability_delay_ms(trim, args.check_delay, 2.0 * predicted + 5.0)
        except ValueError as exc:
            print(f"mq-sim: {exc}", file=sys.stderr)
            return 1
        checks.append({"loop": args.check_delay, "fold_deg": args.fold_deg[0], "esc_hz": setup.esc_hz,
                       "predicted_delay_margin_ms": round(predicted, 2), "unstable_at_extra_delay_ms": simulated})
    if args.json:
        print(json.dumps({"goals": {"gain_margin_db": mg.GOAL_GAIN_MARGIN_DB, "phase_margin_deg": mg.GOAL_PHASE_MARGIN_DEG,
                                    "delay_margin_ms": mg.GOAL_DELAY_MARGIN_MS},
                          "loops": [r.row() for r in results], "delay_checks": checks}))
    else:
        print(mg.format_table(tuple(results)))
        for c in checks:
            print(f"{c['loop']} at {c['fold_deg']:g}°, ESC {c['esc_hz']:g} Hz: predicted delay margin "
                  f"{c['predicted_delay_margin_ms']:.1f} ms; the closed loop goes unstable with "
                  f"{c['unstable_at_extra_delay_ms']:.0f} ms of extra delay")
    if args.check and not all(r.margins.meets_goals() for r in results):
        return 1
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
    sitl.add_argument("--reply-timeout", type=float, default=30.0, metavar="S",
                      help="lockstep: wall seconds without an actuator frame before the daemon counts as gone "
                           "(default 30; longer for a daemon under a debugger or valgrind)")
    sitl.add_argument("--truth-log", help="CSV of the true pose at 100 Hz")
    sitl.add_argument("--faults", metavar="FILE", help="a fault schedule: [[faults]] tables (sim_bridge/faults.py)")
    sitl.add_argument("--firmware", nargs="?", const=str(FIRMWARE_ELF), metavar="ELF",
                      help="the board is the built sketch in an emulated ATmega328P (default ELF: make firmware's)")
    sitl.add_argument("--daemon-loss", type=float, metavar="S",
                      help="with --firmware --lockstep: after S wall seconds without a command, run on without the daemon")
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
    stack.add_argument("--firmware", nargs="?", const=str(FIRMWARE_ELF), metavar="ELF",
                       help="the board is the built sketch in an emulated ATmega328P (make firmware)")
    stack.add_argument("--hardware-priority", type=int, default=0, metavar="N",
                       help="the simulator at SCHED_FIFO priority N (root): it keeps real time on a busy machine, "
                            "as the vehicle's hardware does (default 0: normal scheduling)")
    plot = sub.add_parser("plot", help="draw the paper-style figure from a daemon's flight log (flight.csv or flight.ulg)")
    plot.add_argument("log", help="a flight.csv or flight.ulg written by mq-companion")
    plot.add_argument("--out", default="flight.png", help="the PNG to write (default flight.png)")
    margins = sub.add_parser("margins", help="gain, phase and delay margins of every loop around hover, at fold 0/35/70°")
    margins.add_argument("--fold-deg", type=float, nargs="+", default=[0.0, 35.0, 70.0], metavar="A",
                         help="fold angles (default 0 35 70)")
    margins.add_argument("--esc-hz", type=float, nargs="+", default=[400.0], metavar="HZ",
                         help="ESC refresh rates (default 400, what the shipped sketch drives; 50 is an ESC on the Servo library)")
    margins.add_argument("--loops", nargs="+", default=["roll", "pitch", "yaw", "x", "y", "z"],
                         choices=("roll", "pitch", "yaw", "x", "y", "z"), metavar="LOOP",
                         help="loops to measure: roll pitch yaw x y z (default all)")
    margins.add_argument("--gains", metavar="FILE", help="a gains file (default the shipped deploy/gains.toml)")
    margins.add_argument("--controller", choices=CONTROLLERS, default="asmc")
    margins.add_argument("--loop-delay-ticks", type=int, default=1,
                         help="ticks from the flight core's command to the ESCs (default 1: computation and transport)")
    margins.add_argument("--check-delay", metavar="LOOP", choices=("roll", "pitch", "yaw", "x", "y", "z"),
                         help="also fly the closed loop with extra delay in LOOP (first fold, first ESC rate) and "
                              "report the least delay that destabilises it, against the predicted delay margin")
    margins.add_argument("--outside-boundary-layer", action="store_true",
                         help="the incremental loops for errors beyond the boundary layers (slopes K_p1, K_zeta1 "
                              "instead of K_p2/sigma1, K_zeta2/sigma2)")
    margins.add_argument("--check", action="store_true", help="exit 1 if a loop misses the goals")
    margins.add_argument("--json", action="store_true", help="one JSON object")
    robust = sub.add_parser("robustness", help="Monte Carlo campaign over the experiments and the step suite (issue 11)")
    robust.add_argument("--n", type=int, default=20, help="draws per case (default 20)")
    robust.add_argument("--seed", type=int, default=0, help="campaign seed: draw K of seed S is always the same flight")
    robust.add_argument("--jobs", type=int, default=1, help="flights in parallel processes (default 1)")
    robust.add_argument("--out", default="artifacts/robustness", help="where the table, JSON and figure go")
    robust.add_argument("--cases", help="comma-separated subset of: " + ", ".join(("hover-morph", "circle-morph", "grasp",
                                                                                  "traverse-gap", "steps")))
    robust.add_argument("--steps", help="comma-separated step cases for --suite / --gains (default: the whole suite)")
    robust.add_argument("--controller", choices=CONTROLLERS, default="asmc")
    mode = robust.add_mutually_exclusive_group()
    mode.add_argument("--replay", metavar="CASE:K", help="fly draw K of CASE (with --seed) again and print it")
    mode.add_argument("--suite", action="store_true", help="the step suite once, on the nominal airframe")
    mode.add_argument("--gains", action="store_true", help="the step suite with each gain ×0.5 and ×2 in turn")
    args = parser.parse_args(argv)
    commands = {"model": cmd_model, "demo": cmd_demo, "scenario": cmd_scenario, "sitl": cmd_sitl, "plot": cmd_plot,
                "safety-report": cmd_safety_report, "stack": cmd_stack, "margins": cmd_margins,
                "robustness": cmd_robustness}
    return run_command("mq-sim", args.command, commands[args.command], args)


if __name__ == "__main__":
    raise SystemExit(main())
