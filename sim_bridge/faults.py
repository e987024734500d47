"""Fault injection: a schedule of failures, and the machinery that makes them happen in the simulator.

A fault schedule is a tuple of frozen dataclasses, each with a start `at_s` and a
`duration_s` (simulated seconds; omitted: until the end of the run) and its own
parameters. World and scenario files schedule them as TOML arrays of tables:

    [[faults]]
    kind = "mocap_dropout"      # every kind: FAULT_TYPES below
    at_s = 8.0
    duration_s = 1.5

    [[faults]]
    kind = "rotor_weak"
    at_s = 10.0
    rotor = 2                   # front-left, rear-left, rear-right, front-right
    thrust_scale = 0.45

An unknown kind or key, a wrong type or a bad value is a ConfigError with file, line and key.

`FaultInjector` (sim_bridge/injector.py) applies a schedule to one simulated vehicle. It also plays what the
Arduino and the links tell the flight core when nothing is wrong, so the in-process
lockstep runner hands the core a `LinkStatus` every tick as the daemon's shells would:
battery voltage (sim_bridge/battery.py) and servo feedback from the board's 10 Hz Status,
the serial link's age from the newest uplink frame (IMU at 400 Hz, Status at 10 Hz), the
board's motor watchdog (no valid command for `WATCHDOG_TIMEOUT_S`: motors off; sim_bridge/board.py,
the one SITL's board keeps too), and,
when a ground station is simulated, the age of its newest heartbeat (1 Hz, as MAVLink
ground stations send; MAVLink common message set, HEARTBEAT).

Where each kind can be injected:
- in-process lockstep (sim_bridge/lockstep.py): every kind;
- SITL (`mq-sim sitl --faults FILE`, sim_bridge/sitl.py): every kind but `imu_nan` (the serial
  wire carries IMU samples as integers, deploy/arduino/PROTOCOL.md, which cannot hold a NaN;
  a NaN can only arise inside the daemon, so the in-process runner puts it in the samples
  the core gets), `ground_link_loss` and `offboard_stop` (the ground station and the
  offboard program are other processes, not the simulator: stop them to test this in SITL).
  In lockstep SITL the daemon's clock follows the IMU samples, so a fault that silences the
  uplink (`serial_cut` up or both, `imu_dropout`) stops the daemon's clock for its duration:
  only the board's own watchdog acts then.

Pure and deterministic: no clock, no threads, no random numbers; the same schedule on the
same seed flies the same trajectory bit for bit.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Iterable

from companion.config_file import ConfigError, TomlDocument, bind, parse_toml, read_text_file

Vec3 = tuple[float, float, float]


# --- the faults ------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Fault:
    """Base of every fault: active for `at_s ≤ t < at_s + duration_s` (simulated seconds)."""

    at_s: float
    duration_s: float = math.inf  # omitted in a file: until the end of the run

    KIND: ClassVar[str] = ""
    SITL: ClassVar[bool] = True  # can be injected through the real serial and UDP links
    IN_PROCESS: ClassVar[bool] = True  # can be injected in the in-process lockstep runner

    @property
    def end_s(self) -> float:
        return self.at_s + self.duration_s

    def active(self, time_s: float) -> bool:
        return self.at_s <= time_s < self.at_s + self.duration_s

    def problems(self) -> list[tuple[str, str]]:
        """(field, message) for every bad value."""
        out = []
        if not (math.isfinite(self.at_s) and self.at_s >= 0.0):
            out.append(("at_s", f"must be a time ≥ 0 s, got {self.at_s}"))
        if not self.duration_s > 0.0:
            out.append(("duration_s", f"must be positive, got {self.duration_s}"))
        return out

    def describe(self) -> str:
        """One line for logs and the safety report."""
        extra = ", ".join(f"{f.name}={_fmt(getattr(self, f.name))}" for f in dataclasses.fields(self)
                          if f.name not in ("at_s", "duration_s"))
        span = "" if math.isinf(self.duration_s) else f" for {self.duration_s:g} s"
        return f"{self.KIND} at {self.at_s:g} s{span}" + (f" ({extra})" if extra else "")


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


@dataclass(frozen=True, slots=True)
class MocapDropout(Fault):
    """Every motion-capture frame captured in the window is lost (markers occluded, network down)."""

    KIND: ClassVar[str] = "mocap_dropout"


@dataclass(frozen=True, slots=True)
class MocapJump(Fault):
    """Poses captured in the window are offset by `offset_w_m` (a re-zeroed or swapped rigid body)."""

    offset_w_m: Vec3 = (0.5, 0.0, 0.0)
    KIND: ClassVar[str] = "mocap_jump"


@dataclass(frozen=True, slots=True)
class ImuDropout(Fault):
    """The board sends no IMU samples (an I2C read failure); its Status frames keep coming."""

    KIND: ClassVar[str] = "imu_dropout"


@dataclass(frozen=True, slots=True)
class ImuNan(Fault):
    """IMU samples in the window carry NaN in every axis. In-process only: the wire's integers
    cannot carry a NaN (deploy/arduino/PROTOCOL.md, IMU_SAMPLE is int16 counts)."""

    KIND: ClassVar[str] = "imu_nan"
    SITL: ClassVar[bool] = False


SERIAL_DIRECTIONS = ("both", "down", "up")


@dataclass(frozen=True, slots=True)
class SerialCut(Fault):
    """The serial link is cut: `both` (cable off: uplink silent and commands lost, so the board's
    watchdog stops the motors), `down` (commands lost only: the board still reports, and says its
    watchdog tripped) or `up` (uplink silent only)."""

    direction: str = "both"
    KIND: ClassVar[str] = "serial_cut"

    def problems(self) -> list[tuple[str, str]]:
        out = Fault.problems(self)
        if self.direction not in SERIAL_DIRECTIONS:
            out.append(("direction", f"must be one of {', '.join(SERIAL_DIRECTIONS)}, got {self.direction!r}"))
        return out

    @property
    def uplink(self) -> bool:
        return self.direction in ("both", "up")

    @property
    def downlink(self) -> bool:
        return self.direction in ("both", "down")


@dataclass(frozen=True, slots=True)
class GroundLinkLoss(Fault):
    """No ground station is heard (MAVLink and Zenoh). In-process only (the ground station is
    another process in SITL)."""

    KIND: ClassVar[str] = "ground_link_loss"
    SITL: ClassVar[bool] = False


@dataclass(frozen=True, slots=True)
class OffboardStop(Fault):
    """The offboard program stops sending setpoints. In-process only; the runner that streams
    setpoints (sim_bridge/safety_report.py) asks `FaultInjector.offboard_stopped`."""

    KIND: ClassVar[str] = "offboard_stop"
    SITL: ClassVar[bool] = False


@dataclass(frozen=True, slots=True)
class GeofencePush(Fault):
    """A wind step (mean `wind_w_m_s`, gusts `gust_std_m_s`) that pushes the vehicle toward the fence."""

    wind_w_m_s: Vec3 = (6.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    KIND: ClassVar[str] = "geofence_push"

    def problems(self) -> list[tuple[str, str]]:
        out = Fault.problems(self)
        if self.gust_std_m_s < 0.0:
            out.append(("gust_std_m_s", f"must not be negative, got {self.gust_std_m_s}"))
        return out


@dataclass(frozen=True, slots=True)
class _BatterySag(Fault):
    """The pack's voltage sags by `sag_v`."""

    sag_v: float = 0.0

    def problems(self) -> list[tuple[str, str]]:
        out = Fault.problems(self)
        if not self.sag_v >= 0.0:
            out.append(("sag_v", f"must not be negative, got {self.sag_v}"))
        return out


@dataclass(frozen=True, slots=True)
class BatteryLow(_BatterySag):
    """The pack's voltage sags by `sag_v` (a weak cell): below the low threshold, above critical."""

    sag_v: float = 1.4
    KIND: ClassVar[str] = "battery_low"


@dataclass(frozen=True, slots=True)
class BatteryCritical(_BatterySag):
    """The pack's voltage sags by `sag_v` (a failing cell): below the critical threshold."""

    sag_v: float = 2.4
    KIND: ClassVar[str] = "battery_critical"


@dataclass(frozen=True, slots=True)
class ServoStall(Fault):
    """The fold servo holds its angle whatever it is commanded (a jammed gear, a stripped spline)."""

    KIND: ClassVar[str] = "servo_stall"


@dataclass(frozen=True, slots=True)
class PayloadDrop(Fault):
    """The carried object slips out of the closed gripper at `at_s` (once; the duration is unused)."""

    KIND: ClassVar[str] = "payload_drop"


@dataclass(frozen=True, slots=True)
class RotorWeak(Fault):
    """Rotor `rotor` (0 front-left, 1 rear-left, 2 rear-right, 3 front-right) makes only
    `thrust_scale` of its thrust and drag torque at any speed (a chipped propeller): once it
    cannot keep up the mixer saturates."""

    rotor: int = 0
    thrust_scale: float = 0.5
    KIND: ClassVar[str] = "rotor_weak"

    def problems(self) -> list[tuple[str, str]]:
        out = Fault.problems(self)
        if not 0 <= self.rotor <= 3:
            out.append(("rotor", f"must be 0–3, got {self.rotor}"))
        if not 0.0 <= self.thrust_scale <= 1.0:
            out.append(("thrust_scale", f"must be within 0–1, got {self.thrust_scale}"))
        return out


@dataclass(frozen=True, slots=True)
class EstimatorDivergence(Fault):
    """What makes the estimate drift from the truth: a gyro bias step (body rad/s), an
    accelerometer bias step (body m/s²) and a mocap position bias ramp (m/s, world) from `at_s`."""

    gyro_bias_b_rad_s: Vec3 = (0.0, 0.0, 0.0)
    accel_bias_b_m_s2: Vec3 = (0.0, 0.0, 0.0)
    mocap_drift_w_m_s: Vec3 = (0.0, 0.0, 0.0)
    KIND: ClassVar[str] = "estimator_divergence"


@dataclass(frozen=True, slots=True)
class BoardRestart(Fault):
    """The Arduino restarts (a watchdog reset, a brown-out): for `duration_s` (default 50 ms) it
    is silent and its outputs are off; then it sends BOOT, its micros() starts again from zero, and
    it drives the motors again from the next valid command. SITL in real time only: the daemon's
    board clock is what it tests (in lockstep the board's time is the daemon's)."""

    duration_s: float = 0.05
    KIND: ClassVar[str] = "board_restart"
    IN_PROCESS: ClassVar[bool] = False


@dataclass(frozen=True, slots=True)
class BoardClockJump(Fault):
    """The board's IMU timestamps jump by `jump_s` (a corrupted stamp that passed the CRC, for a
    window of one sample, or a new time base, until the end). SITL in real time only."""

    jump_s: float = 9.331
    KIND: ClassVar[str] = "board_clock_jump"
    IN_PROCESS: ClassVar[bool] = False

    def problems(self) -> list[tuple[str, str]]:
        out = Fault.problems(self)
        if not (math.isfinite(self.jump_s) and abs(self.jump_s) < 4000.0):
            out.append(("jump_s", f"must be a finite time within ±4000 s (micros() wraps at 4295 s), got {self.jump_s}"))
        return out


FAULT_CLASSES: tuple[type[Fault], ...] = (
    MocapDropout, MocapJump, ImuDropout, ImuNan, SerialCut, GroundLinkLoss, OffboardStop, GeofencePush,
    BatteryLow, BatteryCritical, ServoStall, PayloadDrop, RotorWeak, EstimatorDivergence, BoardRestart, BoardClockJump)
FAULT_TYPES: dict[str, type[Fault]] = {cls.KIND: cls for cls in FAULT_CLASSES}
FAULT_KINDS: tuple[str, ...] = tuple(FAULT_TYPES)


# --- loading -------------------------------------------------------------------------------

_HEADER_RE = re.compile(r"^\s*\[\[\s*([A-Za-z0-9_.-]+)\s*\]\]\s*(#.*)?$")
_OTHER_HEADER_RE = re.compile(r"^\s*\[")
_ENTRY_KEY_RE = re.compile(r"^\s*([A-Za-z0-9_-]+)\s*=")


def _entry_lines(text: str, table: str) -> list[dict[str, int]]:
    """For each `[[table]]` in `text`: its header line and the line of each of its keys.

    `companion.config_file.key_lines` keeps the first line of a dotted key only, so the n-th
    entry of an array of tables is found here, by a scan of the headers (after tomllib has
    accepted the text).
    """
    entries: list[dict[str, int]] = []
    current: dict[str, int] | None = None
    for number, line in enumerate(text.splitlines(), start=1):
        header = _HEADER_RE.match(line)
        if header:
            current = {"": number} if header.group(1) == table else None
            if current is not None:
                entries.append(current)
            continue
        if _OTHER_HEADER_RE.match(line) and "=" not in line.split("#")[0]:
            current = None
            continue
        if current is not None:
            key = _ENTRY_KEY_RE.match(line)
            if key:
                current.setdefault(key.group(1), number)
    return entries


def faults_from_doc(doc: TomlDocument, text: str, key: str = "faults") -> tuple[Fault, ...]:
    """The `[[faults]]` of a parsed TOML document (`text` is its source, for line numbers)."""
    items = doc.data.get(key, [])
    if not isinstance(items, list) or not all(isinstance(item, dict) for item in items):
        raise doc.error(key, "must be an array of tables: write each fault as [[faults]]")
    lines = _entry_lines(text, key)
    faults = []
    for index, item in enumerate(items):
        name = f"{key}[{index}]"
        where = lines[index] if index < len(lines) else {}
        sub = TomlDocument(doc.file, item, {f"{name}.{k}" if k else name: n for k, n in where.items()}
                           or {name: doc.line_of(key)})
        kind = item.get("kind")
        if not isinstance(kind, str):
            raise sub.error(f"{name}.kind" if "kind" in item else name,
                            f"needs kind = one of {', '.join(FAULT_KINDS)}"
                            + ("" if kind is None else f" (got {type(kind).__name__} {kind!r})"))
        cls = FAULT_TYPES.get(kind)
        if cls is None:
            close = difflib.get_close_matches(kind, FAULT_KINDS, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f"; choose one of {', '.join(FAULT_KINDS)}"
            raise sub.error(f"{name}.kind", f"unknown fault kind {kind!r}{hint}")
        rest = {k: v for k, v in item.items() if k != "kind"}
        if "at_s" not in rest:
            raise sub.error(name, f"{kind}: missing required key at_s (when the fault starts, simulated seconds)")
        fault = bind(cls, rest, sub, name)
        for field_name, message in fault.problems():
            raise sub.error(f"{name}.{field_name}", message)
        faults.append(fault)
    return tuple(faults)


def parse_faults(text: str, file: str) -> tuple[Fault, ...]:
    """A fault file: nothing but `[[faults]]` tables."""
    doc = parse_toml(text, file)
    for top in doc.data:
        if top != "faults":
            raise doc.error(top, "unknown key: a fault file holds only [[faults]] tables")
    return faults_from_doc(doc, text)


def load_faults(path: str | Path) -> tuple[Fault, ...]:
    """Read a fault file; every problem is a ConfigError with file, line and key."""
    return parse_faults(read_text_file(path), str(path))


def check_sitl(faults: Iterable[Fault], file: str = "", lockstep: bool = False) -> None:
    """Raise ConfigError for a fault SITL cannot inject (and say why)."""
    for index, fault in enumerate(faults):
        if lockstep and not fault.IN_PROCESS:
            raise ConfigError(file, 0, f"faults[{index}].kind", f"{fault.KIND} needs --realtime: in lockstep the "
                              "board's time is the daemon's clock, which it would move")
        if not fault.SITL:
            reason = {"imu_nan": "the serial wire carries IMU samples as integers, which cannot hold a NaN",
                      "ground_link_loss": "the ground station is another process: stop it instead",
                      "offboard_stop": "the offboard program is another process: stop it instead"}[fault.KIND]
            raise ConfigError(file, 0, f"faults[{index}].kind", f"{fault.KIND} is in-process only: {reason}")


__all__ = ["FAULT_CLASSES", "FAULT_KINDS", "FAULT_TYPES", "BatteryCritical", "BatteryLow", "ConfigError",
           "EstimatorDivergence", "Fault", "GeofencePush", "GroundLinkLoss", "ImuDropout", "ImuNan",
           "MocapDropout", "MocapJump", "OffboardStop", "PayloadDrop", "RotorWeak", "SerialCut", "ServoStall",
           "check_sitl", "faults_from_doc", "load_faults", "parse_faults"]
