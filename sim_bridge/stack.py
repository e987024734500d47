"""`mq-sim stack` (`make demo`): the simulated vehicle, the companion daemon and the panel, together.

    mq-sim stack [--world deploy/worlds/demo.toml] [--missions deploy/demo/missions]
                 [--config deploy/config/demo.toml] [--host 127.0.0.1] [--port 8080] [--firmware [ELF]]
                 [--hardware-priority N]

Starts three processes, each the same program a lab runs:

1. ``mq-sim sitl --realtime --world WORLD`` — the airframe, the Arduino on a pty, the mocap on UDP;
2. ``mq-companion --config CONFIG --serial-port PTY --mocap-port P`` — the flight daemon, on the
   wall clock, with its Zenoh shell on the config's ``[zenoh] listen`` endpoint;
3. ``mq-gcs panel --connect ENDPOINT --missions MISSIONS`` — the browser panel.

With ``--hardware-priority N`` (root) the simulator runs at SCHED_FIFO priority N, as the
vehicle's own chips never wait for a CPU: on a busy machine the simulated board then keeps real
time. Without it, a simulator held off the CPU falls behind the wall clock; it says so (``[sim]
real time: ... behind``), and the daemon sees its IMU samples late, as it would a stalled board.

It prints the panel's URL and waits. Ctrl-C (or SIGTERM, or any of the three exiting) stops
them all, newest first, each with SIGTERM (the daemon disarms and closes its logs), then SIGKILL
for any that has not stopped within 10 s. sim_bridge does not import the ground station or the
daemon: it only starts their programs.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
DEFAULT_WORLD = DEPLOY / "worlds" / "demo.toml"
DEFAULT_MISSIONS = DEPLOY / "demo" / "missions"
DEFAULT_CONFIG = DEPLOY / "config" / "demo.toml"


def _program(name: str) -> str:
    """The console script next to this interpreter (the venv's), else on PATH."""
    local = Path(sys.executable).parent / name
    return str(local) if local.exists() else name


def zenoh_endpoint(config_path: Path) -> str:
    """Where the daemon of ``config_path`` listens for ground stations ([zenoh] listen[0])."""
    with open(config_path, "rb") as f:
        zenoh = tomllib.load(f).get("zenoh", {})
    listen = zenoh.get("listen") or ["tcp/127.0.0.1:7447"]
    return listen[0].replace("0.0.0.0", "127.0.0.1")


def mocap_port(config_path: Path) -> int:
    with open(config_path, "rb") as f:
        return int(tomllib.load(f).get("mocap", {}).get("listen_port", 14550))


class Stack:
    """The three processes; ``start()``, then ``wait()`` until one ends or ``stop()`` is called."""

    def __init__(self, world: Path, missions: Path, config: Path, host: str, port: int, out=sys.stdout,
                 firmware: str | None = None, hardware_priority: int = 0) -> None:
        self.world, self.missions, self.config = world, missions, config
        self.hardware_priority = hardware_priority  # SCHED_FIFO priority of the simulator; 0: normal
        self.firmware = firmware  # an ELF: the board is the emulated firmware (mq-sim sitl --firmware)
        self.host, self.port, self.out = host, port, out
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.stopping = threading.Event()
        self._echo_threads: list[threading.Thread] = []  # what the simulator and the panel print, passed on

    def say(self, text: str) -> None:
        print(f"mq-sim stack: {text}", file=self.out, flush=True)

    def _spawn(self, name: str, argv: list[str], **kw) -> subprocess.Popen:
        proc = subprocess.Popen(argv, start_new_session=True, **kw)  # Ctrl-C reaches us only; we stop them in order
        self.procs.append((name, proc))
        return proc

    def start(self) -> str:
        port = mocap_port(self.config)
        board = ["--firmware", self.firmware] if self.firmware else []
        sim = self._spawn("simulator", [_program("mq-sim"), "sitl", "--realtime", "--world", str(self.world),
                                        "--duration", "86400", "--mocap-port", str(port), *board],
                          stdout=subprocess.PIPE, text=True)
        if self.hardware_priority > 0:  # set from here, so that a refusal is an error that says why
            try:
                os.sched_setscheduler(sim.pid, os.SCHED_FIFO, os.sched_param(self.hardware_priority))
            except (OSError, ValueError) as exc:
                raise RuntimeError(f"--hardware-priority {self.hardware_priority}: the simulator cannot run at "
                                   f"SCHED_FIFO priority {self.hardware_priority} ({exc}); it needs root or "
                                   f"CAP_SYS_NICE, and a priority from 1 to 99") from exc
        line = sim.stdout.readline()
        if not line.startswith("serial: "):
            raise RuntimeError(f"the simulator did not start: {line.strip() or 'no output'}")
        pty = line.split(": ", 1)[1].strip()
        self._echo_in_background("sim", sim.stdout)
        self.say(f"simulator up ({self.world.name}), its Arduino on {pty}")
        self._spawn("daemon", [_program("mq-companion"), "--config", str(self.config), "--serial-port", pty,
                               "--mocap-port", str(port)])
        endpoint = zenoh_endpoint(self.config)
        panel = self._spawn("panel", [_program("mq-gcs"), "panel", "--host", self.host, "--port", str(self.port),
                                      "--connect", endpoint, "--missions", str(self.missions)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        url = ""
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            line = panel.stdout.readline()
            if not line:
                raise RuntimeError("the panel exited before it served a page")
            if "panel at " in line:
                url = line.split("panel at ", 1)[1].split()[0]
                break
        self._echo_in_background("panel", panel.stdout)
        return url

    def _echo_in_background(self, name: str, stream) -> None:
        thread = threading.Thread(target=self._echo, args=(name, stream), daemon=True)
        thread.start()
        self._echo_threads.append(thread)

    def _echo(self, name: str, stream) -> None:
        for line in stream:
            if line.strip() and "Connection" not in line:
                print(f"[{name}] {line.rstrip()}", file=self.out, flush=True)

    def wait(self) -> str:
        """Until one process ends (its name) or ``stop()`` is asked ("")."""
        while not self.stopping.wait(0.2):
            for name, proc in self.procs:
                if proc.poll() is not None:
                    return name
        return ""

    def stop(self) -> None:
        self.stopping.set()

    def shutdown(self, grace_s: float = 10.0) -> None:
        for name, proc in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.say(f"{name} did not stop in {grace_s:g} s: killing it")
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        for thread in self._echo_threads:  # their last lines (the simulator's summary) before we return
            thread.join(timeout=5.0)


def run(world: str | None, missions: str | None, config: str | None, host: str, port: int,
        firmware: str | None = None, hardware_priority: int = 0) -> int:
    stack = Stack(Path(world or DEFAULT_WORLD), Path(missions or DEFAULT_MISSIONS), Path(config or DEFAULT_CONFIG), host, port,
                  firmware=firmware, hardware_priority=hardware_priority)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stack.stop())
    try:
        url = stack.start()
        stack.say(f"open {url} — pick a mission in the Mission tab and press Start (Ctrl-C stops everything)")
        ended = stack.wait()
        if ended:
            stack.say(f"the {ended} stopped; stopping the rest")
    except RuntimeError as exc:
        stack.say(str(exc))
        stack.shutdown()
        return 1
    stack.shutdown()
    stack.say("stopped")
    return 0 if not ended else 1
