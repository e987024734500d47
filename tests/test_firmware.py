"""The real Nano firmware: built for the ATmega328P from a clean tree, and run in an emulated one.

The board tests drive the built ELF in simavr through the C harness (sim_bridge/harness/mqfw.c)
and play the Pi themselves: frames into UART0, pulses measured at the pins, the IMU stream and
the Status out of UART0. tests/test_firmware_sitl.py flies it with the real daemon.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from companion.links import arduino as wire
from sim_bridge.firmware import CLOCK_HZ, ELF, HANG_ELF, SERVO_PIN, Firmware, sketch_servo_cal

ROOT = Path(__file__).resolve().parents[1]
HANG_MS = 1000  # the Makefile's HANG_MS: the test build's loop() stops this long after power-on

COMMAND = wire.ActuatorCommand((0.1, 0.2, 0.3, 0.4), 25.0, True)


class Board:
    """The emulated board and what it did: the test is the Pi (1 ms steps, IMU at rest)."""

    def __init__(self, elf: Path = ELF) -> None:
        self.fw = Firmware(elf)
        self.encoder = wire.Encoder()
        self.uplink = wire.Decoder(wire.Direction.UP)
        self.messages: list[tuple[float, object]] = []  # (time the step ended, message)
        self.pulses = []
        self.sent: list[tuple[float, wire.ActuatorCommand]] = []  # (time its last byte is in, command)
        self.t_s = 0.0

    def step(self, raw: bytes = b"") -> None:
        if raw:
            self.fw.uart_write(raw)
        self.fw.imu_push(self.t_s, (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0))
        self.fw.set_adc_mv(0, 12000 / 11)
        self.t_s += 0.001
        self.fw.run_until(int(round(self.t_s * CLOCK_HZ)))
        self.pulses.extend(self.fw.pulses())
        self.messages.extend((self.t_s, m) for m in self.uplink.feed(self.fw.uart_read()))

    def send(self, cmd: wire.ActuatorCommand) -> None:
        frame = self.encoder.encode(cmd)
        self.sent.append((self.t_s + len(frame) * 20e-6, cmd))  # 500 kbaud: 20 us a byte
        self.step(frame)

    def run(self, seconds: float, command: wire.ActuatorCommand | None = None, every_steps: int = 2) -> None:
        """`seconds` in 1 ms steps, sending `command` every `every_steps` steps (None: silence)."""
        for k in range(int(round(seconds * 1000))):
            if command is not None and k % every_steps == 0:
                self.send(command)
            else:
                self.step()

    def widths(self, pin: int, after_s: float = 0.0) -> list[float]:
        return [p.width_us for p in self.pulses if p.pin == pin and p.rise_s >= after_s]

    def rises(self, pin: int, after_s: float = 0.0) -> list[float]:
        return [p.rise_s for p in self.pulses if p.pin == pin and p.rise_s >= after_s]

    def of(self, kind: type, after_s: float = 0.0) -> list:
        return [m for t, m in self.messages if isinstance(m, kind) and t >= after_s]

    def close(self) -> None:
        self.fw.close()


@pytest.fixture
def board():
    b = Board()
    yield b
    b.close()


# --------------------------------------------------------------------------- build


def test_the_firmware_builds_from_a_clean_tree_within_the_nanos_budgets(tmp_path: Path) -> None:
    """`make firmware` into an empty build directory: every object from source, warnings as
    errors, flash and RAM printed and checked, a .hex avrdude can flash."""
    if shutil.which("avr-gcc") is None:
        pytest.fail("avr-gcc is missing: `make firmware` installs gcc-avr (make test does)")
    out = tmp_path / "fw"
    done = subprocess.run(["make", "--no-print-directory", "firmware", f"FW={out}"], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "-Werror" in done.stdout  # our sources are compiled with warnings as errors
    line = re.search(r"flash (\d+) / 30720 B .*RAM (\d+) / 2048 B static, (\d+) B left for the stack", done.stdout)
    assert line, done.stdout[-2000:]
    flash, ram, stack = (int(g) for g in line.groups())
    assert flash <= 30720 and stack >= 512 and ram + stack == 2048
    hex_lines = (out / "morphquad_link.hex").read_text().split()
    assert hex_lines[-1] == ":00000001FF"  # Intel HEX end-of-file record
    for record in hex_lines:  # every record's checksum: the byte sum is 0 mod 256
        data = bytes.fromhex(record[1:])
        assert record[0] == ":" and sum(data) % 256 == 0, record
    assert sum(int(r[1:3], 16) for r in hex_lines) == flash  # the .hex holds exactly the flash image
    for built in ("morphquad_link.elf", "morphquad_link_hang.elf", "libmqfw.so"):
        assert (out / built).stat().st_size > 0


def test_the_size_check_fails_a_firmware_over_budget(tmp_path: Path) -> None:
    """check_size.sh is the gate: an ELF whose static RAM leaves under 512 B for the stack fails."""
    if shutil.which("avr-gcc") is None:
        pytest.fail("avr-gcc is missing")
    src = tmp_path / "big.c"
    src.write_text("volatile unsigned char hog[1600];\nint main(void) { hog[0] = 1; return hog[1]; }\n")
    elf = tmp_path / "big.elf"
    subprocess.run(["avr-gcc", "-mmcu=atmega328p", "-Os", str(src), "-o", str(elf)], check=True)
    done = subprocess.run(["sh", str(ROOT / "deploy" / "arduino" / "check_size.sh"), str(elf)],
                          capture_output=True, text=True)
    assert done.returncode == 1 and "less than 512 B of RAM left for the stack" in done.stderr, done


# --------------------------------------------------------------------------- pulses at the pins


def test_escs_get_400_hz_minimum_pulses_from_boot_and_the_servo_none(board: Board) -> None:
    board.run(0.3)
    for pin in range(4):
        widths = board.widths(pin)
        assert len(widths) >= 110  # 400 Hz over ~0.3 s
        assert all(abs(w - 1000.0) <= 1.0 for w in widths), sorted(set(widths))
        rises = board.rises(pin)
        periods = [b - a for a, b in zip(rises, rises[1:])]
        assert all(abs(p * 1e6 - 2500.0) <= 1.0 for p in periods), (min(periods), max(periods))
    assert board.widths(SERVO_PIN) == []  # no servo pulse (no motion) before the first command


def test_a_command_sets_every_width_to_the_microsecond_and_the_servo_runs_at_50_hz(board: Board) -> None:
    board.run(0.05)
    board.run(0.3, COMMAND)
    settled = board.sent[0][0] + 0.006  # the first command, plus one frame and its pulse
    for pin, throttle in enumerate(COMMAND.throttle):
        widths = board.widths(pin, settled)
        assert widths and all(abs(w - (1000.0 + 1000.0 * throttle)) <= 1.0 for w in widths), (pin, set(widths))
    cal = sketch_servo_cal()
    servo = board.widths(SERVO_PIN)
    expected_us = cal.us_at_min + (cal.us_at_max - cal.us_at_min) * 2500 / (cal.max_cdeg - cal.min_cdeg)
    assert len(servo) >= 13 and all(abs(w - expected_us) <= 1.0 for w in servo), set(servo)
    rises = board.rises(SERVO_PIN)  # the first frame 18.75 ms or more after the last servo pulse
    periods_ms = [(b - a) * 1e3 for a, b in zip(rises, rises[1:])]
    assert all(18.75 - 0.001 <= p <= 18.75 + 2.5 for p in periods_ms), periods_ms
    rises = board.rises(0, settled)  # the frames follow the commands (every 2 ms): 2.05 ms at least
    periods_us = [(b - a) * 1e6 for a, b in zip(rises, rises[1:])]
    assert all(2050.0 - 1.0 <= p <= 2500.0 + 1.0 for p in periods_us), (min(periods_us), max(periods_us))


def test_a_new_command_never_cuts_or_stretches_a_pulse(board: Board) -> None:
    """Commands every 3 ms (not in step with the 2.5 ms frame), each a different width: every
    pulse measured is one of the commanded widths, whole."""
    board.run(0.05)
    levels = [0.0, 0.5, 0.13, 0.91, 0.27, 1.0, 0.66]
    for k in range(300):
        if k % 3 == 0:
            t = levels[(k // 3) % len(levels)]
            board.send(wire.ActuatorCommand((t, 1.0 - t, t, 1.0 - t), 10.0, True))
        else:
            board.step()
    allowed = {1000.0} | {1000.0 + 1000.0 * v for v in levels} | {2000.0 - 1000.0 * v for v in levels}
    for pin in range(4):
        widths = board.widths(pin)
        off = [w for w in widths if min(abs(w - a) for a in allowed) > 1.0]
        assert not off, (pin, off[:10])


def test_the_motor_watchdog_at_the_pins_stops_every_esc_within_100_ms(board: Board) -> None:
    board.run(0.2, COMMAND)
    last_in = board.sent[-1][0]
    board.run(0.3)
    for pin in range(4):
        after = [(p.rise_s, p.width_us) for p in board.pulses if p.pin == pin and p.rise_s > last_in]
        first_min = next(t for t, w in after if abs(w - 1000.0) <= 1.0)
        assert first_min - last_in <= 0.100, (pin, first_min - last_in)
        assert first_min - last_in >= 0.070  # the commanded width held until the 75 ms timeout
        assert all(abs(w - 1000.0) <= 1.0 for t, w in after if t >= first_min)
    status = board.of(wire.Status, last_in + 0.1)
    assert status and all(s.watchdog_tripped and not s.armed for s in status)
    board.run(0.05, wire.ActuatorCommand((0.5, 0.5, 0.5, 0.5), 25.0, False))  # valid but disarmed
    assert all(abs(w - 1000.0) <= 1.0 for pin in range(4) for w in board.widths(pin, last_in + 0.1))


def test_garbage_truncated_frames_and_bad_crcs_are_counted_in_status_and_the_imu_stream_goes_on(board: Board) -> None:
    board.run(0.05)
    good = [board.encoder.encode(COMMAND) for _ in range(60)]
    bad_crc = good[10][:-1] + bytes([good[10][-1] ^ 0xFF])
    truncated = good[20][:9]
    garbage = b"\x00\x13\x37garbage\xff" * 3
    defects = {10: bad_crc, 20: truncated, 30: garbage, 40: bad_crc}
    start = board.t_s
    for k, frame in enumerate(good):
        board.step(defects.get(k, b"") + (frame if k not in (10, 20) else b""))
        board.step()
    board.run(0.25)  # two Status reports
    status = board.of(wire.Status)[-1]
    assert status.rx_frames_ok == 58  # every intact frame
    assert status.rx_bad_crc == 3  # the two bad CRCs and the truncated frame
    assert status.rx_seq_gaps == 2  # the two frames never sent whole
    imu = [m.time_us for m in board.of(wire.ImuSample, start)]
    gaps = [b - a for a, b in zip(imu, imu[1:])]
    assert len(imu) >= 0.3 / 0.0025 - 2 and max(gaps) <= 2500 + 1500, max(gaps)  # 400 Hz throughout


def test_a_hang_in_loop_is_reset_by_the_avr_watchdog_and_the_board_boots_again() -> None:
    """The test build's loop() stops HANG_MS after power-on; the AVR watchdog (60 ms) resets it."""
    b = Board(HANG_ELF)
    try:
        b.run(HANG_MS / 1000.0 + 0.3, COMMAND)
        boots = [t for t, m in b.messages if isinstance(m, wire.Error) and m.code == wire.ErrorCode.BOOT]
        assert len(boots) == 2 and b.fw.stats().boots == 2, boots
        hang_s = HANG_MS / 1000.0
        assert hang_s + 0.050 <= boots[1] <= hang_s + 0.100, boots  # the watchdog's 60 ms (its oscillator: +-10 %)
        imu = [(t, m.time_us) for t, m in b.messages if isinstance(m, wire.ImuSample)]
        before = [t for t, _ in imu if t <= hang_s]
        after = [t for t, _ in imu if t > boots[1]]
        assert before and len(after) >= 0.15 / 0.0025  # the stream resumes at 400 Hz after the reset
        assert all(us < 300_000 for t, us in imu if t > boots[1])  # micros() restarted with the board
        # The pulse interrupt runs on through the hang (the last width, until the reset); the pins
        # float through the reset and start-up (no pulse spans it); the first pulses after it are
        # at minimum, until a command arrives.
        esc = [p for p in b.pulses if p.pin == 0]
        commanded = 1000.0 + 1000.0 * COMMAND.throttle[0]
        hung = [p for p in esc if hang_s + 0.005 < p.rise_s < boots[1] - 0.010]
        assert hung and all(abs(p.width_us - commanded) <= 1.0 for p in hung)
        gap, resumed = max(((q.rise_s - p.rise_s, q) for p, q in zip(esc, esc[1:])), key=lambda g: g[0])
        assert gap > 0.0025 and abs(resumed.width_us - 1000.0) <= 1.0, (gap, resumed)
    finally:
        b.close()
