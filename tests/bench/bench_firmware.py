"""The Nano firmware measured at its pins in the emulated ATmega328P (issue 12).

The bench plays the Pi: ActuatorCommand frames at 400 Hz into UART0 (each a new width, in a
phase that drifts against the board's frames), the MPU-6050 model fed a still IMU at 1 kHz,
12 V on the battery divider. Everything is counted in AVR cycles (16 MHz), so the figures are
the firmware's, not this machine's; only the real-time factor is this machine's.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from companion.links import arduino as wire
from sim_bridge.firmware import CLOCK_HZ, PHASES, Firmware

STEP_S = 0.001
BYTE_S = 10 / 500_000  # 8N1 at 500 kbaud


class _Pi:
    def __init__(self) -> None:
        self.fw = Firmware()
        self.encoder = wire.Encoder()
        self.uplink = wire.Decoder(wire.Direction.UP)
        self.t_s = 0.0
        self.emulator_s = 0.0  # wall time inside simavr and the harness (run_until)
        self.pulses = []
        self.messages = []
        self.sent = []  # (time its last byte reached the board, the width commanded on ESC 0 in µs)

    def step(self, raw: bytes = b"") -> None:
        if raw:
            self.fw.uart_write(raw)
        self.fw.imu_push(self.t_s, (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0))
        self.fw.set_adc_mv(0, 12000 / 11)
        self.t_s += STEP_S
        t0 = time.perf_counter()
        self.fw.run_until(int(round(self.t_s * CLOCK_HZ)))
        self.emulator_s += time.perf_counter() - t0
        self.pulses.extend(self.fw.pulses())
        self.messages.extend(self.uplink.feed(self.fw.uart_read()))


def _percentiles(values, scale: float = 1.0) -> str:
    v = np.asarray(values) * scale
    return f"p50 {np.percentile(v, 50):.3f}, p99 {np.percentile(v, 99):.3f}, max {v.max():.3f}"


def run() -> list[tuple[str, str]]:
    rows: list[tuple[str, str]] = []
    pi = _Pi()
    wall0 = time.perf_counter()
    for _ in range(200):  # 0.2 s free-running: minimum pulses, no commands
        pi.step()
    free = [p.rise_s for p in pi.pulses if p.pin == 0]
    periods = np.diff(free) * 1e6
    rows.append(("ESC frames without commands", f"{1e6 / periods.mean():.1f} Hz, period {periods.mean():.3f} µs "
                                                 f"± {periods.std():.3f} (min {periods.min():.3f}, max {periods.max():.3f})"))
    # 2 s of commands at 400 Hz: every 2.5 ms, a new width on every ESC.
    start_s = pi.t_s
    k = 0
    next_cmd_s = pi.t_s
    while pi.t_s < start_s + 2.0:
        raw = b""
        if pi.t_s + 1e-9 >= next_cmd_s:
            throttle = 0.05 + 0.9 * ((k * 37) % 101) / 100.0
            raw = pi.encoder.encode(wire.ActuatorCommand((throttle,) * 4, 25.0, True))
            pi.sent.append((pi.t_s + len(raw) * BYTE_S, 1000.0 + 1000.0 * throttle))
            next_cmd_s += 0.0025
            k += 1
        pi.step(raw)
    wall = time.perf_counter() - wall0
    esc = [p for p in pi.pulses if p.pin == 0 and p.rise_s > start_s + 0.01]
    periods = np.diff([p.rise_s for p in esc]) * 1e6
    rows.append(("ESC frames, commands at 400 Hz", f"{1e6 / periods.mean():.1f} Hz, period min {periods.min():.3f} µs, "
                                                    f"max {periods.max():.3f} µs (a frame starts with a new command, "
                                                    f"2050 µs after the last at the soonest)"))
    errors = [min(abs(p.width_us - w) for _, w in pi.sent) for p in esc]
    rows.append(("ESC width vs command (1 µs = 0.1 %)", f"|error| max {max(errors):.3f} µs, mean {statistics.mean(errors):.3f} µs"))
    to_rise, to_fall, superseded = [], [], 0
    for (t_in, width), (t_next, _) in zip(pi.sent[2:-2], pi.sent[3:-1]):
        p = next((p for p in esc if t_in - 0.0001 < p.rise_s < t_next and abs(p.width_us - width) <= 1.0), None)
        if p is None:  # the next command came before a frame could carry this one
            superseded += 1
            continue
        to_rise.append(p.rise_s - t_in)
        to_fall.append(p.rise_s + p.width_us * 1e-6 - t_in)
    rows.append(("command frame in → its pulse rises", _percentiles(to_rise, 1e3) + f" ms over {len(to_rise)} commands "
                                                         f"({superseded} superseded by the next before a frame)"))
    rows.append(("command frame in → its pulse ends (the ESC has it)", _percentiles(to_fall, 1e3) + " ms"))
    s = pi.fw.stats()
    parts = ", ".join(f"{PHASES[i]} {s.max_pass_phase_cycles[i]}" for i in range(1, 6) if s.max_pass_phase_cycles[i])
    rows.append(("longest loop() pass", f"{s.max_pass_cycles} cycles = {s.max_pass_cycles / CLOCK_HZ * 1e6:.0f} µs "
                                         f"({parts}; interrupts counted in the phase they interrupt) over {s.passes} passes"))
    imu = [m for m in pi.messages if isinstance(m, wire.ImuSample)]
    overruns = [m.detail for m in pi.messages if isinstance(m, wire.Error) and m.code == wire.ErrorCode.TX_OVERRUN]
    late = [m.detail for m in pi.messages if isinstance(m, wire.Error) and m.code == wire.ErrorCode.LOOP_OVERRUN]
    gaps = np.diff([m.time_us for m in imu])
    rows.append(("IMU stream at 400 Hz", f"{len(imu)} samples in {pi.t_s:.1f} s; sample spacing {gaps.min()}–{gaps.max()} µs; "
                                          f"TX overruns {overruns[-1] if overruns else 0}; loop overruns {len(late)}; "
                                          f"uplink seq gaps {pi.uplink.stats.seq_gaps}"))
    rows.append(("emulation speed (AVR alone, this machine)", f"{pi.t_s:.1f} s of AVR time in {wall:.2f} s: "
                                                               f"real-time factor {pi.t_s / wall:.2f}"))
    # The emulator proper: the sketch sleeps between loop passes and simavr skips asleep time, so
    # this is what the board costs a real-time simulator (0.27-0.31 here, commands at 400 Hz as
    # below, before it slept).
    rows.append(("  of which the emulator itself (simavr and the harness)", f"{pi.emulator_s:.2f} s: "
                                                                         f"{pi.emulator_s / pi.t_s:.2f} s of CPU a second of AVR time"))
    pi.fw.close()
    return rows


if __name__ == "__main__":
    for label, value in run():
        print(f"{label}: {value}")
