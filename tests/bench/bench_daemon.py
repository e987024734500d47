"""Daemon benchmark, in SITL real time at 400 Hz: achieved rate, loop jitter, CPU, and the
latency from an IMU sample leaving the simulated Arduino to the actuator frame coming back.

The baseline measured in the same run is a bare sleep loop at the same rate: the jitter the
machine itself imposes on any process that sleeps 2.5 ms, whatever it runs.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tests.helpers import cpu_hogs, free_udp_port, hardware_priority

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SECONDS = 8.0


def _sleep_loop_jitter(rate_hz: float, seconds: float) -> np.ndarray:
    period, lateness = 1.0 / rate_hz, []
    next_tick = time.monotonic()
    for _ in range(int(seconds * rate_hz)):
        next_tick += period
        pause = next_tick - time.monotonic()
        if pause > 0.0:
            time.sleep(pause)
        lateness.append(time.monotonic() - next_tick)
    return np.array(lateness)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


PI_FACTOR = 4.0  # a Raspberry Pi 4 runs pure Python ~4x slower than this machine (3-6x; README, "The daemon on a Pi")


def _sitl_config(tmp: Path, wall_clock: bool) -> Path:
    """deploy/config/sitl.toml for a run in `tmp` (its logs there; the shipped vehicle and gains):
    lockstep on the sensor clock, or real time on the wall clock with SCHED_FIFO as the systemd
    unit runs the loop (when root)."""
    text = (ROOT / "deploy" / "config" / "sitl.toml").read_text()
    if wall_clock:
        text = text.replace('clock = "sensor"', 'clock = "wall"')
        text = re.sub(r"realtime_priority = \d+", "realtime_priority = 50" if os.geteuid() == 0 else "realtime_priority = 0", text)
    text = re.sub(r'directory = "[^"]*"', f'directory = "{tmp}/logs"', text)
    text = text.replace('"../vehicle.toml"', f'"{ROOT}/deploy/vehicle.toml"').replace('"../gains.toml"', f'"{ROOT}/deploy/gains.toml"')
    config = tmp / "companion.toml"
    config.write_text(text)
    return config


def _fly(hogs: int, tree: Path | None = None, profile: bool = True) -> dict:
    """The daemon flying circle-morph in real-time SITL, with `hogs` busy processes beside it; with
    `tree`, the daemon runs the compiled flight core built there (tests/compiled.py); with
    `profile`, with --profile (its stage clocks cost CPU of their own: thread_time is a system call)."""
    with tempfile.TemporaryDirectory() as tmp:
        port, config = free_udp_port(), _sitl_config(Path(tmp), wall_clock=True)
        sim = subprocess.Popen([str(BIN / "mq-sim"), "sitl", "--realtime", "--duration", str(SECONDS + 1.0),
                                "--mocap-port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=hardware_priority)
        pty = sim.stdout.readline().split(": ", 1)[1].strip()
        daemon = subprocess.Popen([str(BIN / "mq-companion"), "--config", str(config), "--serial-port", pty,
                                   "--mocap-port", str(port), "--mission", str(ROOT / "deploy/missions/circle-morph-flight.yaml"),
                                   "--autostart", *(["--profile"] if profile else [])], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  env={**os.environ, "PYTHONPATH": str(tree)} if tree else None)
        with cpu_hogs(hogs, SECONDS + 1.0):
            time.sleep(0.5)
            cpu0, wall0 = _cpu_s(daemon.pid), time.monotonic()
            time.sleep(SECONDS - 0.5)
            cpu = (_cpu_s(daemon.pid) - cpu0) / (time.monotonic() - wall0)
            daemon.send_signal(signal.SIGTERM)
            _, err = daemon.communicate(timeout=20)
            sim_out, _ = sim.communicate(timeout=20)
        run_dir = sorted(p for p in (Path(tmp) / "logs").iterdir() if p.is_dir())[-1]
        times = np.loadtxt(run_dir / "flight.csv", delimiter=",", skiprows=1, usecols=0)
    build = re.search(r"flight core: ([^\n]*)", err)
    stages = re.findall(r"^\s+(\w+)\s+wall\s+([\d.]+) µs\s+CPU\s+([\d.]+) µs\s+worst wall\s+([\d.]+) ms", err, re.M)
    threads = re.search(r"whole process \(every thread\): ([\d.]+) µs = loop thread ([\d.]+) \(its stages ([\d.]+), "
                        r"the wait and the wake-up (-?[\d.]+)\) \+ ground thread ([\d.]+) \+ other threads (-?[\d.]+)", err)
    return {"times": times, "cpu": cpu, "err": err, "threads": threads, "build": build.group(1) if build else "?", "sim_out": sim_out, "stages": stages,
            "overruns": re.search(r"stopped after (\d+) ticks, (\d+) overruns", err),
            "latency": re.search(r"p50 ([\d.]+) ms p99 ([\d.]+) ms over (\d+)", sim_out)}


def _instructions(seconds: float, tree: Path | None = None) -> tuple[int, int]:
    """(ticks, instructions) of the whole daemon under callgrind, flying circle-morph in lockstep
    SITL for `seconds` (the sensor clock: the ground links and the flight log run in place, so
    every instruction of a tick is counted, whatever else the machine is doing)."""
    env = {**os.environ, "PYTHONPATH": str(tree)} if tree else None
    with tempfile.TemporaryDirectory() as tmp:
        port, config = free_udp_port(), _sitl_config(Path(tmp), wall_clock=False)
        sim = subprocess.Popen([str(BIN / "mq-sim"), "sitl", "--lockstep", "--duration", str(seconds), "--mocap-port", str(port),
                                "--reply-timeout", "1500"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        pty = sim.stdout.readline().split(": ", 1)[1].strip()
        out = Path(tmp) / "callgrind.out"
        daemon = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", "--cache-sim=no",
                                 str(BIN / "python"), str(BIN / "mq-companion"), "--config", str(config), "--serial-port", pty,
                                 "--mocap-port", str(port), "--mission", str(ROOT / "deploy/missions/circle-morph-flight.yaml"),
                                 "--autostart"], capture_output=True, text=True, env=env, timeout=3000)
        sim.communicate(timeout=120)
        ticks = re.search(r"stopped after (\d+) ticks", daemon.stderr)
        total = re.search(r"^(?:summary|totals): (\d+)", out.read_text(errors="replace"), re.M) if out.exists() else None
        if not ticks or not total:
            raise RuntimeError(f"the daemon under callgrind did not finish its flight:\n{daemon.stderr[-2000:]}")
        return int(ticks.group(1)), int(total.group(1))


def _instruction_rows(tree: Path) -> list[tuple[str, str]]:
    """Instructions per tick, pure and compiled core: two flights each (2 and 4 s), the difference
    per tick (start-up cancels). The CPU figures drift by tens of per cent with the machine; this one
    repeats within a few per cent, so it is the figure to compare two versions of the code by."""
    if shutil.which("valgrind") is None:
        return [("daemon instructions a tick (callgrind)", "valgrind is not installed (apt-get install valgrind; make bench does)")]
    rows = []
    for label, build in (("", None), (", compiled core", tree)):
        (t1, i1), (t2, i2) = _instructions(2.0, build), _instructions(4.0, build)
        rows.append((f"daemon instructions a tick (callgrind, lockstep SITL){label}",
                     f"{(i2 - i1) / (t2 - t1) / 1e3:.0f} k (every thread: the ground links and the flight log run in "
                     f"place on the sensor clock; the flights' difference over {t2 - t1} ticks)"))
    return rows


def _latency_goal_met(latency: re.Match) -> bool:
    """Issue 13's IMU → actuator goal, on a flight's `latency` match (p50, p99 in ms): p50 ≤ 0.4, p99 ≤ 1."""
    return float(latency.group(1)) <= 0.4 and float(latency.group(2)) <= 1.0


def _cpu_rows(r: dict, label: str, profiled: dict) -> list[tuple[str, str]]:
    """The CPU figures of `r` (a flight without --profile), the breakdown of `profiled` (one with it)."""
    per_tick_us = r["cpu"] / 400.0 * 1e6
    rows = [(f"daemon CPU, every thread{label}", f"{r['cpu'] * 100:5.1f} % of one core = {per_tick_us:.0f} µs per 2.5 ms tick "
                                                 f"(MAVLink to two links, Zenoh, flight log on; flight core: {r['build']})"),
            (f"Pi budget (× {PI_FACTOR:.0f}, README){label}",
             f"{per_tick_us * PI_FACTOR:.0f} µs of each 2500 µs tick = {per_tick_us * PI_FACTOR / 25.0:.0f} % of a Pi 4 core "
             f"(goal ≤ 20 %: {'met' if per_tick_us * PI_FACTOR / 25.0 <= 20.0 else 'NOT met'})")]
    t = profiled["threads"]
    if t:
        rows.append((f"  where it goes (--profile, CPU µs a tick){label}",
                     f"{t.group(1)} with --profile = loop thread {t.group(2)} (its stages {t.group(3)}, waiting and waking {t.group(4)}), "
                     f"ground thread {t.group(5)}, other threads {t.group(6)}"))
    ground = re.search(r"the ground thread's CPU per tick: ([^\n]*)", profiled["err"])
    if ground:
        rows.append((f"  the ground thread's work (--profile, CPU a tick){label}", ground.group(1)))
    for name, wall_us, cpu_us, worst_ms in profiled["stages"]:
        rows.append((f"  loop thread, stage '{name}'{label}", f"CPU {float(cpu_us):6.1f} µs, wall {float(wall_us):6.1f} µs (mean), "
                                                               f"worst wall {float(worst_ms):.2f} ms"))
    return rows


# FlightCore.step's CPU time back to back, and after the thread has slept as the loop thread does
# between ticks (2 ms), in alternate blocks of one flight: what waking costs this machine's caches.
_WAKE = """
import json, time
import numpy as np
from companion.flight import FlightCore
from sim_bridge import scenarios
original, count, runs = FlightCore.step, [0], {True: [], False: []}
def timed(self, *args):
    count[0] += 1
    slept = (count[0] // 100) % 2 == 1
    if slept:
        time.sleep(0.002)
    start = time.thread_time()
    value = original(self, *args)
    runs[slept].append(time.thread_time() - start)
    return value
FlightCore.step = timed
scenarios.run_scenario("hover-morph", "asmc", 0)
print(json.dumps({k: float(np.median(v)) * 1e6 for k, v in (("back_to_back", runs[False]), ("after_sleep", runs[True]))}))
"""


def run() -> list[tuple[str, str]]:
    from tests.bench.bench_flight import fresh_process
    from tests.compiled import compiled_tree

    tree = compiled_tree()
    rows = []
    for hogs in (0, 2):
        r = _fly(hogs)
        times, overruns, latency = r["times"], r["overruns"], r["latency"]
        tag = "" if not hogs else f" — with {hogs} CPU hogs beside it"
        intervals = np.diff(times)
        jitter = np.abs(intervals - 0.0025) * 1e3
        rate = (len(times) - 1) / (times[-1] - times[0])
        rows.append((f"achieved loop rate{tag}", f"{rate:7.2f} Hz (400 configured, {abs(rate - 400.0) / 4.0:.2f} % off), "
                                                f"{overruns.group(2) if overruns else '?'} missed slots in {overruns.group(1) if overruns else '?'} ticks"))
        rows.append((f"loop jitter |Δt − 2.5 ms|{tag}", f"p50 {np.percentile(jitter, 50):.3f} ms, p99 {np.percentile(jitter, 99):.3f} ms, "
                                                      f"max {jitter.max():.3f} ms"))
        if latency:
            rows.append((f"IMU sample out → actuator frame back{tag}",
                         f"p50 {latency.group(1)} ms, p99 {latency.group(2)} ms over {latency.group(3)} samples"))
        if hogs:
            ok = abs(rate - 400.0) <= 4.0 and latency is not None and float(latency.group(2)) <= 1.5
            rows.append(("  goal (issue 13): 400 Hz within 1 %, p99 ≤ 1.5 ms with two hogs", "met" if ok else "NOT met"))
            continue
        # The pure and the compiled core in turn, the least CPU of two flights each without
        # --profile (the machine's speed drifts by tens of per cent from one minute to the next);
        # the breakdown from a flight with it (this first one for the pure core).
        profiled_compiled = _fly(0, tree)
        pure, compiled = [], []
        for _ in range(2):
            pure.append(_fly(0, profile=False))
            compiled.append(_fly(0, tree, profile=False))
        best_pure, best_compiled = min(pure, key=lambda f: f["cpu"]), min(compiled, key=lambda f: f["cpu"])
        rows.extend(_cpu_rows(best_pure, "", r))
        rows.extend(_cpu_rows(best_compiled, ", compiled core", profiled_compiled))
        each = {name: ", ".join(f"{f['cpu'] / 400.0 * 1e6:.0f}" for f in flights) for name, flights in (("pure", pure), ("compiled", compiled))}
        wake = fresh_process(_WAKE)
        rows.append(("  FlightCore.step's CPU, back to back / after a 2 ms sleep",
                     f"{wake['back_to_back']:.1f} / {wake['after_sleep']:.1f} µs (median, one flight in alternate blocks): "
                     f"{wake['after_sleep'] / wake['back_to_back']:.2f}× once the thread has slept, as the loop thread does "
                     f"each tick (cold caches), which the daemon's figures carry and a hot benchmark does not"))
        rows.append(("  compiled core against pure, same run", f"{best_compiled['cpu'] / best_pure['cpu'] * 100:.0f} % of the CPU "
                                                              f"(µs a tick, in turn: pure {each['pure']}; compiled {each['compiled']})"))
        if latency:
            rows.append(("  goal: IMU → actuator p50 ≤ 0.4 ms, p99 ≤ 1 ms", "met" if _latency_goal_met(latency) else "NOT met"))
        # The same latency without --profile (its stage clocks are system calls on the way), per build.
        for name, flights in (("pure", pure), ("compiled", compiled)):
            found = [f["latency"] for f in flights if f["latency"]]
            if found:
                ok = all(map(_latency_goal_met, found))
                rows.append((f"  IMU → actuator frame, no --profile, {name} core",
                             "; ".join(f"p50 {m.group(1)} / p99 {m.group(2)} ms" for m in found) +
                             f" (goal p50 ≤ 0.4, p99 ≤ 1 ms: {'met' if ok else 'NOT met'} in every flight)"))
        rows.extend(_instruction_rows(tree))
        base = _sleep_loop_jitter(400.0, 4.0) * 1e3
        rows.append(("baseline: a bare 400 Hz sleep loop, lateness", f"p50 {np.percentile(base, 50):.3f} ms, "
                                                                     f"p99 {np.percentile(base, 99):.3f} ms, max {base.max():.3f} ms"))
    return rows
