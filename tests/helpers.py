"""What the tests that start processes share: free ports, the simulator's priority, and for the
Zenoh tests the simulator, the daemon (with a ``[zenoh]`` section each, so that parallel runs
never share a port), a router and lab certificates.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import re
import signal
import socket
import subprocess
import sys
import time
import tty
from pathlib import Path
from typing import Iterator

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
DEPLOY = ROOT / "deploy"


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    return free_port(socket.SOCK_DGRAM)


HARDWARE_PRIORITY = 40  # the simulated hardware's, below the daemon's


@contextlib.contextmanager
def paced_as_hardware() -> Iterator[None]:
    """This process at `hardware_priority` for the block, when root: a test that plays the Arduino
    itself (writing its frames on the wall clock) must keep its pace as the board would."""
    try:
        before = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(HARDWARE_PRIORITY))
    except (OSError, AttributeError):
        yield
        return
    try:
        yield
    finally:
        os.sched_setscheduler(0, before[0], before[1])


def hardware_priority() -> None:
    """The simulator plays hardware, which never stalls: SCHED_FIFO 40, below the daemon's 50, when
    root (as CI is); a ``preexec_fn`` for the real-time simulator. On a loaded 2-core machine a
    normal-priority simulator is sometimes held off the CPU for more than the IMU timeout (50 ms),
    and the daemon's failsafe then rightly stops the motors in flight, or its loop counts the
    simulator's lateness as its own overruns; that is a fault test's business, not these."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(HARDWARE_PRIORITY))
    except (OSError, AttributeError):
        pass


def _hog(stop_at: float) -> None:
    while time.monotonic() < stop_at:
        pass


@contextlib.contextmanager
def cpu_hogs(count: int, seconds: float) -> Iterator[None]:
    """`count` busy processes beside the test (each stops by itself after `seconds`, and at the end
    of the block): a loaded machine, as a lab's laptop or a busy Pi may be."""
    hogs = [multiprocessing.Process(target=_hog, args=(time.monotonic() + seconds,)) for _ in range(count)]
    for h in hogs:
        h.start()
    try:
        yield
    finally:
        for h in hogs:
            h.terminate()
            h.join()


BROWSER_NICE = -10
BROWSER_PROCESSES = ("chrom", "headless", "node")  # Chromium's processes and Playwright's driver


def child_pids(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            pass
    return kids


def process_tree(pid: int) -> Iterator[int]:
    """`pid` and every process below it, each once."""
    todo, seen = [pid], set()
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        todo += child_pids(p)
        yield p


def ahead_of_load(nice: int = BROWSER_NICE) -> dict[int, int]:
    """This test process's threads (the panel's server) and the browser's processes it started
    (Chromium and Playwright's driver) at `nice`, when root (as CI is): the operator's browser runs on the operator's laptop, not beside
    the vehicle's load. Beside two CPU hogs on 2 cores, Chromium's software WebGL drew no frame for
    60 s and Playwright's click timed out (issue 13). Returns the previous values, for `restore`."""
    before: dict[int, int] = {}
    me = os.getpid()
    for pid in process_tree(me):
        try:
            name = Path(f"/proc/{pid}/comm").read_text().strip()
        except OSError:
            continue
        if pid != me and not name.startswith(BROWSER_PROCESSES):  # the daemons keep the unit's priorities
            continue
        for task in Path(f"/proc/{pid}/task").glob("*"):
            tid = int(task.name)
            try:
                before[tid] = os.getpriority(os.PRIO_PROCESS, tid)
                os.setpriority(os.PRIO_PROCESS, tid, nice)
            except OSError:  # not root, or gone
                before.pop(tid, None)
    return before


def restore(before: dict[int, int]) -> None:
    for tid, nice in before.items():
        try:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError:
            pass


def daemon_config(tmp: Path, name: str, clock: str = "sensor", vehicle_id: str = "sim1", zenoh: str = "") -> Path:
    """deploy/config/sitl.toml with absolute paths, logs in ``tmp``, and ``zenoh`` as its [zenoh] keys."""
    text = (DEPLOY / "config" / "sitl.toml").read_text()
    text = text.replace('vehicle_file = "../vehicle.toml"', f'vehicle_file = "{DEPLOY / "vehicle.toml"}"')
    text = text.replace('gains_file = "../gains.toml"', f'gains_file = "{DEPLOY / "gains.toml"}"')
    text = re.sub(r'directory = "[^"]*"', f'directory = "{tmp / ("logs-" + name)}"', text)
    text = text.replace('clock = "sensor"', f'clock = "{clock}"')
    text = re.sub(r'^vehicle_id = "[^"]*"', f'vehicle_id = "{vehicle_id}"', text, flags=re.M)
    if "[zenoh]" in text:
        text = text.replace("[zenoh]", "[zenoh]\n" + zenoh, 1)
    else:
        text += "\n[zenoh]\n" + zenoh + "\n"
    path = tmp / f"companion-{name}.toml"
    path.write_text(text)
    return path


def zenoh_peer(port: int) -> str:
    """[zenoh] keys: the embedded peer listening on ``port``."""
    return f'listen = ["tcp/127.0.0.1:{port}"]\n'


def first_line(proc: subprocess.Popen) -> str:
    """The first line `proc` prints (text mode), read byte by byte from its pipe: a buffered
    `proc.stdout.readline()` may also take the lines after it into the file object's buffer, and
    `communicate()` reads the pipe itself, so those lines were lost. Under load the simulator's
    "board: BOOT" came in the same read as its first line, and a test saw no BOOT."""
    assert proc.stdout is not None
    fd, line = proc.stdout.fileno(), bytearray()
    while not line.endswith(b"\n"):
        chunk = os.read(fd, 1)
        if not chunk:
            break
        line += chunk
    return line.decode()


class Sim:
    """`mq-sim sitl` as a child process; its first line is the pty path."""

    def __init__(self, tmp: Path, world: str, duration_s: float, mode: str = "lockstep", name: str = "sim",
                 extra: tuple[str, ...] = ()) -> None:
        self.mocap_port = free_port(socket.SOCK_DGRAM)
        self.truth = tmp / f"truth-{name}.csv"
        self.proc = subprocess.Popen(
            [str(BIN / "mq-sim"), "sitl", f"--{mode}", "--world", str(DEPLOY / "worlds" / f"{world}.toml"),
             "--duration", str(duration_s), "--mocap-port", str(self.mocap_port), "--truth-log", str(self.truth),
             *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
            preexec_fn=hardware_priority if mode == "realtime" else None)
        line = first_line(self.proc)
        assert line.startswith("serial: "), line + self.proc.stderr.read()
        self.pty = line.split(": ", 1)[1].strip()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate(timeout=20)

    def finish(self, timeout: float = 60.0) -> tuple[str, str]:
        """Ctrl-C, as a user ends a run: what it printed after its first line (stdout, stderr)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.communicate()


class BarePty:
    """A pseudo-terminal nobody drives: the daemon runs, ticks on its clock, and stays disarmed."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        self.pty = os.ttyname(self.slave)
        self.mocap_port = free_port(socket.SOCK_DGRAM)

    def stop(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def start_daemon(config: Path, link, *extra: str) -> subprocess.Popen:
    """`mq-companion` on ``link``'s pty (a Sim or a BarePty); returns once it says it is up."""
    proc = subprocess.Popen(
        [str(BIN / "mq-companion"), "--config", str(config), "--serial-port", link.pty, "--mocap-port",
         str(link.mocap_port), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    lines = []
    while True:
        line = proc.stderr.readline()
        lines.append(line)
        if not line or "mq-companion: up" in line:
            break
    assert "mq-companion: up" in lines[-1], "".join(lines) + (proc.stderr.read() if proc.poll() is not None else "")
    proc.startup = "".join(lines)  # type: ignore[attr-defined]
    return proc


def stop_daemon(proc: subprocess.Popen, timeout: float = 20.0) -> str:
    """SIGTERM, then its whole stderr (what it printed from start to stop)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return getattr(proc, "startup", "") + err


def mq_gcs(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "mq-gcs"), *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout)


def make_certs(out: Path, vehicles: tuple[str, ...] = ("sim1",)) -> Path:
    subprocess.run(["bash", str(DEPLOY / "zenoh" / "make-certs.sh"), str(out), "localhost", *vehicles],
                   check=True, capture_output=True, text=True)
    return out


def lab_config(name: str, out_dir: Path, certs: Path, port: int, identity: str | None = None) -> Path:
    """deploy/zenoh/<name>.json5 with the certificates in ``certs``, on localhost:``port``;
    ``identity`` swaps the certificate (e.g. "observer" in groundstation.json5)."""
    text = (DEPLOY / "zenoh" / f"{name}.json5").read_text()
    text = text.replace("/etc/morphquad/zenoh/", f"{certs}/")
    text = text.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}").replace("tls/router.lab:7447", f"tls/localhost:{port}")
    if identity is not None:
        for own in ("groundstation", "vehicle"):
            text = text.replace(f"{certs}/{own}.pem", f"{certs}/{identity}.pem")
            text = text.replace(f"{certs}/{own}-key.pem", f"{certs}/{identity}-key.pem")
    path = out_dir / f"{name}-{identity or 'own'}.json5"
    path.write_text(text)
    return path
