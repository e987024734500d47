"""The real Nano firmware in the loop: the built ELF in an emulated ATmega328P (simavr).

``make firmware`` builds ``build/firmware/morphquad_link.elf`` (the sketch in
deploy/arduino/morphquad_link) and ``build/firmware/libmqfw.so``, the C harness in
sim_bridge/harness/mqfw.c: UART0 bytes in and out, an MPU-6050 register model on TWI, the
battery divider on ADC0, pin-level capture of every ESC and servo pulse, the AVR watchdog.

:class:`Firmware` is the thin ctypes shell over the harness. :class:`FirmwareBoard` is the board
as the simulator sees it: advance it by a plant step (exactly 16 MHz × dt cycles), give it the
IMU's samples and the pack voltage, pass bytes in and out, and read what the ESCs and the servo
do from the pulses measured at the pins (:class:`PulseDecoder`, a pure core: an ESC whose pulses
stop for ``ESC_SIGNAL_LOSS_S`` stops its motor, as ESCs do when their signal is lost).
"""

from __future__ import annotations

import ctypes
import math
import re
from dataclasses import dataclass
from pathlib import Path

from companion import vehicle as vm
from companion.links import arduino as wire
from companion.messages import ActuatorCommand

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "firmware"
ELF = BUILD / "morphquad_link.elf"
HANG_ELF = BUILD / "morphquad_link_hang.elf"  # loop() hangs once (MQ_TEST_HANG_AFTER_MS in the Makefile)
HANG_FLIGHT_ELF = BUILD / "morphquad_link_hang_flight.elf"  # ... 9 s after power-on, in flight (HANG_FLIGHT_MS)
LIBRARY = BUILD / "libmqfw.so"
SKETCH = ROOT / "deploy" / "arduino" / "morphquad_link" / "morphquad_link.ino"

CLOCK_HZ = 16_000_000
ESC_PINS = 4  # PORTB bits 0..3 (D8..D11) are ESC outputs 0..3; bit 4 (D12) is the fold servo
SERVO_PIN = 4
ESC_MIN_US, ESC_MAX_US = 1000.0, 2000.0
MIN_TOLERANCE_US = 2.0  # a pulse this close to 1000 µs is minimum (the measured edges are within 1 µs)
ESC_SIGNAL_LOSS_S = 0.1  # an ESC that sees no pulse for this long stops its motor (BLHeli: ~0.1–0.25 s)
BATTERY_DIVIDER = 11.0  # 10k:1k (the sketch's kBatteryMvPerCountX1023)


class FirmwareError(RuntimeError):
    """The firmware or its harness cannot run (not built, unreadable ELF, AVR crashed)."""


@dataclass(frozen=True, slots=True)
class ServoCal:
    """The sketch's fold-servo calibration (kFoldCal): angles in centidegrees, pulses in µs."""

    min_cdeg: int
    max_cdeg: int
    us_at_min: int
    us_at_max: int

    def deg_from_us(self, width_us: float) -> float:
        span = (self.us_at_max - self.us_at_min) or 1
        frac = min(max((width_us - self.us_at_min) / span, 0.0), 1.0)
        return (self.min_cdeg + frac * (self.max_cdeg - self.min_cdeg)) / 100.0


@dataclass(frozen=True, slots=True)
class FeedbackCal:
    """The sketch's servo-pot calibration (kFeedbackAdcAt0, kFeedbackAdcAt50): ADC counts at 0° and 50°."""

    counts_at_0: int
    counts_at_50: int

    def millivolts(self, servo_deg: float, vref_mv: float = 5000.0) -> float:
        counts = self.counts_at_0 + (self.counts_at_50 - self.counts_at_0) * servo_deg / 50.0
        return (counts + 0.5) * vref_mv / 1023.0  # mid-step: the ADC reads back `counts`


def sketch_feedback_cal(path: Path = SKETCH) -> FeedbackCal | None:
    """The pot calibration, or None when the sketch has no feedback pin (kServoFeedbackPin = -1)."""
    text = path.read_text(encoding="utf-8")
    pin = re.search(r"kServoFeedbackPin\s*=\s*(-?\w+)", text)
    cal = re.search(r"kFeedbackAdcAt0\s*=\s*(\d+)\s*,\s*kFeedbackAdcAt50\s*=\s*(\d+)", text)
    if not pin or not cal:
        raise FirmwareError(f"{path}: no kServoFeedbackPin / kFeedbackAdcAt0, kFeedbackAdcAt50 definitions found")
    if pin.group(1) == "-1":
        return None
    if pin.group(1) != "A1":
        raise FirmwareError(f"{path}: the harness wires the servo pot to A1, the sketch says {pin.group(1)}")
    return FeedbackCal(int(cal.group(1)), int(cal.group(2)))


def sketch_servo_cal(path: Path = SKETCH) -> ServoCal:
    """kFoldCal as the sketch defines it (one source for the firmware and the simulator)."""
    text = path.read_text(encoding="utf-8")
    match = re.search(r"kFoldCal\s*=\s*\{\s*(-?\d+)\s*,\s*(-?\d+)\s*,\s*(\d+)\s*,\s*(\d+)\s*\}", text)
    if not match:
        raise FirmwareError(f"{path}: no `kFoldCal = {{min, max, us_min, us_max}}` definition found")
    return ServoCal(*(int(g) for g in match.groups()))


@dataclass(frozen=True, slots=True)
class Pulse:
    pin: int
    rise_s: float
    width_us: float


class _PulseC(ctypes.Structure):
    _fields_ = [("rise_cycle", ctypes.c_uint64), ("fall_cycle", ctypes.c_uint64),
                ("pin", ctypes.c_int32), ("reserved", ctypes.c_int32)]


PHASES = ("", "serial", "pulses", "imu", "reports", "serial again", "idle")


class Stats(ctypes.Structure):
    _fields_ = [("boots", ctypes.c_uint64), ("passes", ctypes.c_uint64), ("max_pass_cycles", ctypes.c_uint64),
                ("max_pass_at_cycle", ctypes.c_uint64), ("max_pass_phase_cycles", ctypes.c_uint64 * len(PHASES)),
                ("rx_bytes_in", ctypes.c_uint64), ("tx_bytes_out", ctypes.c_uint64),
                ("rx_queue_dropped", ctypes.c_uint64), ("tx_queue_dropped", ctypes.c_uint64),
                ("pulses_dropped", ctypes.c_uint64), ("imu_reads", ctypes.c_uint64)]


def _load_library(path: Path) -> ctypes.CDLL:
    if not path.exists():
        raise FirmwareError(f"{path} is not built: run `make firmware`")
    lib = ctypes.CDLL(str(path))
    lib.mqfw_open.restype = ctypes.c_void_p
    lib.mqfw_open.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_int]
    lib.mqfw_close.argtypes = [ctypes.c_void_p]
    lib.mqfw_cycle.restype = ctypes.c_uint64
    lib.mqfw_cycle.argtypes = [ctypes.c_void_p]
    lib.mqfw_run_until.restype = ctypes.c_int
    lib.mqfw_run_until.argtypes = [ctypes.c_void_p, ctypes.c_uint64]
    lib.mqfw_uart_write.restype = ctypes.c_int
    lib.mqfw_uart_write.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int]
    lib.mqfw_uart_pending.restype = ctypes.c_int
    lib.mqfw_uart_pending.argtypes = [ctypes.c_void_p]
    lib.mqfw_uart_read.restype = ctypes.c_int
    lib.mqfw_uart_read.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int]
    lib.mqfw_imu_push.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.POINTER(ctypes.c_double),
                                  ctypes.POINTER(ctypes.c_double)]
    lib.mqfw_set_adc_mv.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint32]
    lib.mqfw_pulses.restype = ctypes.c_int
    lib.mqfw_pulses.argtypes = [ctypes.c_void_p, ctypes.POINTER(_PulseC), ctypes.c_int]
    lib.mqfw_stats.argtypes = [ctypes.c_void_p, ctypes.POINTER(Stats)]
    return lib


class Firmware:
    """One emulated board running `elf` (the I/O shell: every call goes to the C harness)."""

    CPU_DONE, CPU_CRASHED = 6, 7  # simavr's cpu_Done, cpu_Crashed

    def __init__(self, elf: Path = ELF, library: Path = LIBRARY) -> None:
        if not Path(elf).exists():
            raise FirmwareError(f"{elf} is not built: run `make firmware`")
        self._lib = _load_library(library)
        err = ctypes.create_string_buffer(256)
        handle = self._lib.mqfw_open(str(elf).encode(), err, len(err))
        if not handle:
            raise FirmwareError(err.value.decode() or f"cannot start {elf}")
        self._h = ctypes.c_void_p(handle)
        self._buf = ctypes.create_string_buffer(8192)
        self._pulses = (_PulseC * 1024)()
        self._accel = (ctypes.c_double * 3)()
        self._gyro = (ctypes.c_double * 3)()
        self.elf = Path(elf)

    @property
    def cycle(self) -> int:
        return int(self._lib.mqfw_cycle(self._h))

    def run_until(self, cycle: int) -> None:
        state = self._lib.mqfw_run_until(self._h, cycle)
        if state in (self.CPU_DONE, self.CPU_CRASHED):
            raise FirmwareError(f"the AVR stopped (simavr state {state}) at cycle {self.cycle} "
                                f"({self.cycle / CLOCK_HZ:.6f} s) running {self.elf}")

    def uart_write(self, data: bytes) -> None:
        taken = self._lib.mqfw_uart_write(self._h, data, len(data))
        if taken < len(data):
            raise FirmwareError(f"the emulated UART's input queue is full: {len(data) - taken} bytes lost")

    def uart_pending(self) -> int:
        return int(self._lib.mqfw_uart_pending(self._h))

    def uart_read(self) -> bytes:
        out = b""
        while True:
            n = self._lib.mqfw_uart_read(self._h, self._buf, len(self._buf))
            out += self._buf.raw[:n]
            if n < len(self._buf):
                return out

    def imu_push(self, time_s: float, accel_b_m_s2, gyro_b_rad_s) -> None:
        self._accel[:] = accel_b_m_s2
        self._gyro[:] = gyro_b_rad_s
        self._lib.mqfw_imu_push(self._h, time_s, self._accel, self._gyro)

    def set_adc_mv(self, channel: int, millivolts: float) -> None:
        self._lib.mqfw_set_adc_mv(self._h, channel, max(0, int(round(millivolts))))

    def pulses(self) -> list[Pulse]:
        out: list[Pulse] = []
        while True:
            n = self._lib.mqfw_pulses(self._h, self._pulses, len(self._pulses))
            out.extend(Pulse(p.pin, p.rise_cycle / CLOCK_HZ, (p.fall_cycle - p.rise_cycle) * 1e6 / CLOCK_HZ)
                       for p in self._pulses[:n])
            if n < len(self._pulses):
                return out

    def stats(self) -> Stats:
        s = Stats()
        self._lib.mqfw_stats(self._h, ctypes.byref(s))
        return s

    def close(self) -> None:
        if self._h:
            self._lib.mqfw_close(self._h)
            self._h = None


class PulseDecoder:
    """What the ESCs and the fold servo do, from the pulses measured at the pins (pure).

    Each ESC follows its newest pulse: 1000–2000 µs is throttle 0–1. An ESC that has seen no
    pulse for ``ESC_SIGNAL_LOSS_S`` (a board in reset, pins floating) stops its motor. The servo
    holds the angle of its newest pulse (no pulse yet: the parked 0°)."""

    def __init__(self, servo_cal: ServoCal) -> None:
        self.servo_cal = servo_cal
        self.width_us = [None] * ESC_PINS  # type: list[float | None]
        self.last_s = [-math.inf] * (ESC_PINS + 1)
        self.servo_deg = 0.0
        self.servo_width_us: float | None = None

    def take(self, pulses: list[Pulse]) -> None:
        for p in pulses:
            end_s = p.rise_s + p.width_us * 1e-6
            self.last_s[p.pin] = end_s
            if p.pin == SERVO_PIN:
                self.servo_width_us = p.width_us
                self.servo_deg = self.servo_cal.deg_from_us(p.width_us)
            else:
                self.width_us[p.pin] = p.width_us

    def throttles(self, now_s: float) -> tuple[float, float, float, float]:
        out = []
        for i in range(ESC_PINS):
            w = self.width_us[i]
            if w is None or now_s - self.last_s[i] > ESC_SIGNAL_LOSS_S:
                out.append(0.0)
            else:
                out.append(min(max((w - ESC_MIN_US) / (ESC_MAX_US - ESC_MIN_US), 0.0), 1.0))
        return tuple(out)  # type: ignore[return-value]

    def all_minimum(self, now_s: float) -> bool:
        """Every ESC at minimum (within MIN_TOLERANCE_US of 1000 µs), or without signal."""
        return all(t <= MIN_TOLERANCE_US / (ESC_MAX_US - ESC_MIN_US) for t in self.throttles(now_s))


class FirmwareBoard:
    """The emulated board as the simulator drives it, one plant step at a time."""

    def __init__(self, params: vm.VehicleParams, elf: Path = ELF) -> None:
        self.params = params
        self.fw = Firmware(elf)
        self.pins = PulseDecoder(sketch_servo_cal())
        self.pulse_log: list[Pulse] = []  # every pulse, when `keep_pulses`
        self.keep_pulses = False
        self._battery_mv: int | None = None
        self.feedback = sketch_feedback_cal()
        self._feedback_mv: int | None = None

    def step(self, until_s: float, imu: tuple | None, battery_v: float, imu_time_s: float = 0.0,
             servo_deg: float = 0.0) -> bytes:
        """Feed the inputs (the servo's true angle to its pot on A1), run the AVR to `until_s`
        (exact cycles) and return its uplink bytes."""
        if imu is not None:
            self.fw.imu_push(imu_time_s, imu[0], imu[1])
        mv = int(round(battery_v / BATTERY_DIVIDER * 1000.0))
        if mv != self._battery_mv:
            self.fw.set_adc_mv(0, mv)
            self._battery_mv = mv
        if self.feedback is not None:
            mv = int(round(self.feedback.millivolts(servo_deg)))
            if mv != self._feedback_mv:
                self.fw.set_adc_mv(1, mv)
                self._feedback_mv = mv
        self.fw.run_until(int(round(until_s * CLOCK_HZ)))
        pulses = self.fw.pulses()
        if self.keep_pulses:
            self.pulse_log.extend(pulses)
        self.pins.take(pulses)
        return self.fw.uart_read()

    def command(self, now_s: float) -> ActuatorCommand:
        """What the plant's rotors and servo get: the ESCs' throttles as rotor speeds, the servo angle."""
        throttles = self.pins.throttles(now_s)
        speeds = tuple(vm.speed_from_throttle(self.params, t) for t in throttles)
        armed = not self.pins.all_minimum(now_s)  # some ESC above its minimum: the motors run
        return ActuatorCommand(speeds, math.radians(self.pins.servo_deg), armed)  # type: ignore[arg-type]

    def close(self) -> None:
        self.fw.close()


def decode_uplink(decoder: wire.Decoder, data: bytes) -> list:
    """Messages in uplink bytes (for the simulator's bookkeeping; the daemon decodes its own copy)."""
    return decoder.feed(data)
