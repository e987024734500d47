"""Sans-IO codec for the Raspberry Pi <-> Arduino Nano serial link.

The specification is ``deploy/arduino/PROTOCOL.md``; the sketch's C++ twin is
``deploy/arduino/morphquad_link/mq_frame.cpp``. Both are checked against the shared vectors in
``tests/vectors/arduino_frames.json``.

Frame (all multi-byte fields little-endian)::

    A5 5A | len | id | seq | payload (len bytes, <= 32) | crc16 (LE)

``crc16`` is CRC-16/CCITT-FALSE over ``len .. payload`` (everything after the start of frame).

This module is pure: no I/O, no clock, no threads. The daemon and the simulator both use it:
``Encoder`` / ``encode`` turn messages into bytes, ``Decoder.feed`` turns any byte stream
back into messages and never raises on the bytes it is given.

Messages are frozen dataclasses in SI units (degrees only for the fold servo, named ``*_deg``).
The body frame is FLU (x forward, y left, z up). Each message converts to and from its wire
integers with ``to_wire`` / ``from_wire``; encoding validates every field and raises
``ValueError`` naming the field, decoding drops (and counts) frames with out-of-range values.
"""

from __future__ import annotations

import binascii
import enum
import math
import numbers
import struct
from dataclasses import dataclass, fields
from typing import ClassVar

PROTOCOL_VERSION = 1
"""Sent by the board as the detail of its ``ErrorCode.BOOT`` message."""
BAUD_RATE = 500_000
"""UART speed, 8N1 (exact on a 16 MHz ATmega328P; see PROTOCOL.md for why not 460800)."""
SOF = b"\xa5\x5a"
"""Start-of-frame marker."""
MAX_PAYLOAD = 32
"""Largest payload a receiver accepts; a larger length byte marks a false start of frame."""
OVERHEAD = 7
"""Bytes around the payload: SOF (2) + len + id + seq + CRC (2)."""
WATCHDOG_TIMEOUT_S = 0.075
"""The board holds every ESC at minimum when no valid ActuatorCommand arrived for this long."""
ESC_MIN_US = 1000
"""ESC pulse width for zero throttle (and for disarmed / watchdog-tripped motors)."""
ESC_MAX_US = 2000
"""ESC pulse width for full throttle."""

THROTTLE_SCALE = 10_000  # counts per unit throttle fraction (0.01 % resolution)
CENTI = 100  # counts per degree (fold servo, servo feedback) and per ampere
MILLI = 1000  # counts per volt
ACCEL_SCALE = 200  # counts per m/s^2: +-163.835 m/s^2 = +-16.7 g
GYRO_SCALE = 800  # counts per rad/s: +-40.96 rad/s = +-2347 deg/s
FOLD_MAX_DEG = 90.0  # largest fold servo command on the wire (the sketch clamps to its mechanics)
_INT16_NONE = -32768  # sentinel for "not measured" in optional int16 fields


class Direction(enum.Enum):
    """Which way a message travels."""

    DOWN = "down"  # Pi -> Arduino
    UP = "up"  # Arduino -> Pi


class MsgId(enum.IntEnum):
    """Message identifiers (the ``id`` byte). Downlink ids are < 0x80, uplink ids >= 0x80."""

    ACTUATOR_COMMAND = 0x01
    PING = 0x02
    IMU_SAMPLE = 0x81
    BATTERY = 0x82
    STATUS = 0x83
    ERROR = 0x84
    PONG = 0x85


class ErrorCode(enum.IntEnum):
    """Codes carried by ``Error``; each documents what its ``detail`` means."""

    BOOT = 1  # the board (re)started; detail = its PROTOCOL_VERSION
    IMU_INIT = 2  # MPU-6050 not found; detail = WHO_AM_I value read, or 0x100 + Wire status
    IMU_READ = 3  # an IMU read failed; detail = Wire status (or bytes received)
    TX_OVERRUN = 4  # uplink frames dropped for lack of TX buffer; detail = total dropped mod 2^16
    LOOP_OVERRUN = 5  # the main loop fell behind the IMU schedule; detail = lateness in us (sat.)


# --------------------------------------------------------------------------- field helpers


def _counts(name: str, value: object, scale: int, lo: int, hi: int) -> int:
    """Return ``round(value * scale)``; ``ValueError`` naming ``name`` unless lo <= counts <= hi.

    The check is made on the real value (``lo/scale <= value <= hi/scale``), so a value just
    outside the range is rejected rather than rounded into it.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and lo / scale <= v <= hi / scale):
        raise ValueError(f"{name}={value!r} outside [{lo / scale}, {hi / scale}]")
    return round(v * scale)


def _integer(name: str, value: object, lo: int, hi: int) -> int:
    """Return ``value`` as int; ``ValueError`` naming ``name`` unless it is an integer in [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= int(value) <= hi:
        raise ValueError(f"{name}={value!r}: expected an integer in [{lo}, {hi}]")
    return int(value)


def _flag(name: str, value: object) -> int:
    """Return 1 or 0 for a boolean field; ``ValueError`` naming ``name`` for anything else."""
    if value not in (True, False):
        raise ValueError(f"{name}={value!r}: expected a bool")
    return int(bool(value))


def _vector(name: str, value: object, n: int) -> tuple[object, ...]:
    """Return ``value`` as a tuple of ``n`` items; ``ValueError`` naming ``name`` otherwise."""
    try:
        # `value` is whatever the caller put in the field: tuple() raising TypeError is the check.
        items: tuple[object, ...] = tuple(value)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"{name}: expected {n} values, got {value!r}") from None
    if len(items) != n:
        raise ValueError(f"{name}: expected {n} values, got {len(items)}")
    return items


def _optional_counts(name: str, value: float | None, scale: int) -> int:
    """Encode an optional int16 field: ``None`` becomes the sentinel -32768."""
    return _INT16_NONE if value is None else _counts(name, value, scale, -32767, 32767)


def _optional_value(raw: int, scale: int) -> float | None:
    """Decode an optional int16 field written by ``_optional_counts``."""
    return None if raw == _INT16_NONE else raw / scale


# --------------------------------------------------------------------------- downlink messages


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """Pi -> Arduino, id 0x01, 11-byte payload ``<4H h B``. The only message that feeds the
    board's motor watchdog.

    - ``throttle``: four ESC commands as fractions 0..1, index i = ESC output i (PROTOCOL.md §5);
      wire uint16, 0..10000 counts = 0..100.00 %; the board maps 0..1 to 1000..2000 us.
    - ``fold_servo_deg``: fold servo angle gamma in degrees, 0..90 on the wire (0..50 nominal;
      the board clamps to its mechanical limits); wire int16 centi-degrees, 0..9000.
    - ``armed``: False forces every ESC to minimum whatever ``throttle`` says; wire flags byte,
      bit 0, other bits must be zero.
    """

    throttle: tuple[float, float, float, float]
    fold_servo_deg: float
    armed: bool

    ID: ClassVar[MsgId] = MsgId.ACTUATOR_COMMAND
    DIRECTION: ClassVar[Direction] = Direction.DOWN
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<4HhB")

    def to_wire(self) -> tuple[int, ...]:
        """Wire integers: four throttle counts, fold centi-degrees, flags."""
        # The daemon's every tick: plain floats in range take two comparisons each (NaN fails
        # them); anything else goes the checked way below, which names what is wrong.
        t, fold_deg, armed = self.throttle, self.fold_servo_deg, self.armed
        if type(t) is tuple and len(t) == 4 and type(fold_deg) is float and 0.0 <= fold_deg <= FOLD_MAX_DEG \
                and (armed is True or armed is False):
            t0, t1, t2, t3 = t
            if type(t0) is float and type(t1) is float and type(t2) is float and type(t3) is float \
                    and 0.0 <= t0 <= 1.0 and 0.0 <= t1 <= 1.0 and 0.0 <= t2 <= 1.0 and 0.0 <= t3 <= 1.0:
                return (round(t0 * THROTTLE_SCALE), round(t1 * THROTTLE_SCALE), round(t2 * THROTTLE_SCALE),
                        round(t3 * THROTTLE_SCALE), round(fold_deg * CENTI), 1 if armed else 0)
        return self.checked_wire()

    def checked_wire(self) -> tuple[int, ...]:
        """``to_wire`` field by field, for any field types: ``ValueError`` names the bad one."""
        throttle = _vector("throttle", self.throttle, 4)
        counts = [_counts(f"throttle[{i}]", t, THROTTLE_SCALE, 0, THROTTLE_SCALE) for i, t in enumerate(throttle)]
        fold = _counts("fold_servo_deg", self.fold_servo_deg, CENTI, 0, round(FOLD_MAX_DEG * CENTI))
        return (*counts, fold, _flag("armed", self.armed))

    @classmethod
    def from_wire(cls, raw: tuple[int, ...]) -> ActuatorCommand | None:
        """Message from wire integers, or None when a value is out of range."""
        t0, t1, t2, t3, fold, flags = raw
        if max(t0, t1, t2, t3) > THROTTLE_SCALE or not 0 <= fold <= FOLD_MAX_DEG * CENTI or flags & ~1:
            return None
        throttle = (t0 / THROTTLE_SCALE, t1 / THROTTLE_SCALE, t2 / THROTTLE_SCALE, t3 / THROTTLE_SCALE)
        return cls(throttle, fold / CENTI, bool(flags))


@dataclass(frozen=True, slots=True)
class Ping:
    """Pi -> Arduino, id 0x02, payload ``<H``: asks for a ``Pong`` (link check, clock offset).

    - ``nonce``: any uint16, echoed in the Pong.
    """

    nonce: int

    ID: ClassVar[MsgId] = MsgId.PING
    DIRECTION: ClassVar[Direction] = Direction.DOWN
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<H")

    def to_wire(self) -> tuple[int, ...]:
        """Wire integers: the nonce."""
        return (_integer("nonce", self.nonce, 0, 0xFFFF),)

    @classmethod
    def from_wire(cls, raw: tuple[int, ...]) -> Ping | None:
        """Message from wire integers (every value is valid)."""
        return cls(raw[0])


# --------------------------------------------------------------------------- uplink messages


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Arduino -> Pi, id 0x81, 16-byte payload ``<I 6h``: one MPU-6050 sample, body frame FLU.

    - ``time_us``: Arduino ``micros()`` when the sample was read, uint32, wraps every 71.6 min.
    - ``accel_b_m_s2``: specific force (x, y, z) in m/s^2; wire int16 at 1/200 m/s^2 per count,
      -32767..32767 (+-163.835 m/s^2, +-16.7 g).
    - ``gyro_b_rad_s``: angular rate (x, y, z) in rad/s; wire int16 at 1/800 rad/s per count,
      -32767..32767 (+-40.96 rad/s, +-2347 deg/s). -32768 is invalid in all six axes.
    """

    time_us: int
    accel_b_m_s2: tuple[float, float, float]
    gyro_b_rad_s: tuple[float, float, float]

    ID: ClassVar[MsgId] = MsgId.IMU_SAMPLE
    DIRECTION: ClassVar[Direction] = Direction.UP
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<I6h")

    def to_wire(self) -> tuple[int, ...]:
        """Wire integers: time, three accel counts, three gyro counts."""
        axes = "xyz"
        accel = _vector("accel_b_m_s2", self.accel_b_m_s2, 3)
        gyro = _vector("gyro_b_rad_s", self.gyro_b_rad_s, 3)
        return (
            _integer("time_us", self.time_us, 0, 0xFFFFFFFF),
            *(_counts(f"accel_b_m_s2.{a}", v, ACCEL_SCALE, -32767, 32767) for a, v in zip(axes, accel)),
            *(_counts(f"gyro_b_rad_s.{a}", v, GYRO_SCALE, -32767, 32767) for a, v in zip(axes, gyro)),
        )

    @classmethod
    def from_wire(cls, raw: tuple[int, ...]) -> ImuSample | None:
        """Message from wire integers, or None when an axis holds -32768."""
        time_us, ax, ay, az, gx, gy, gz = raw
        if min(ax, ay, az, gx, gy, gz) < -32767:
            return None
        accel = (ax / ACCEL_SCALE, ay / ACCEL_SCALE, az / ACCEL_SCALE)
        gyro = (gx / GYRO_SCALE, gy / GYRO_SCALE, gz / GYRO_SCALE)
        return cls(time_us, accel, gyro)


@dataclass(frozen=True, slots=True)
class Battery:
    """Arduino -> Pi, id 0x82, payload ``<H h``: flight battery, sent at 10 Hz.

    - ``voltage_v``: pack voltage in V; wire uint16 millivolts, 0..65.535 V.
    - ``current_a``: pack current in A (positive = discharging), or None when the board has no
      current sensor; wire int16 centi-amperes, -327.67..327.67 A, -32768 = not measured.
    """

    voltage_v: float
    current_a: float | None

    ID: ClassVar[MsgId] = MsgId.BATTERY
    DIRECTION: ClassVar[Direction] = Direction.UP
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<Hh")

    def to_wire(self) -> tuple[int, ...]:
        """Wire integers: millivolts, centi-amperes (or the sentinel)."""
        voltage = _counts("voltage_v", self.voltage_v, MILLI, 0, 0xFFFF)
        return (voltage, _optional_counts("current_a", self.current_a, CENTI))

    @classmethod
    def from_wire(cls, raw: tuple[int, ...]) -> Battery | None:
        """Message from wire integers (every value is valid)."""
        return cls(raw[0] / MILLI, _optional_value(raw[1], CENTI))


@dataclass(frozen=True, slots=True)
class Status:
    """Arduino -> Pi, id 0x83, 11-byte payload ``<B 4H h``: board state, sent at 10 Hz.

    - ``armed``: the board is applying armed commands (last command armed, watchdog not tripped).
    - ``watchdog_tripped``: no valid ActuatorCommand for WATCHDOG_TIMEOUT_S (or none since boot);
      every ESC is at minimum. ``armed`` is flags bit 0, ``watchdog_tripped`` bit 1, other bits 0.
    - ``rx_frames_ok``: downlink frames accepted by the board, uint16, wraps.
    - ``rx_bad_crc``: downlink frames rejected for their CRC (bad or truncated), uint16, wraps.
    - ``rx_seq_gaps``: downlink sequence discontinuities seen by the board, uint16, wraps.
    - ``rx_malformed``: downlink frames with a valid CRC but a bad length, value or unknown id.
    - ``servo_feedback_deg``: measured fold servo angle in degrees, or None when the board has
      no feedback; wire int16 centi-degrees, -32768 = not available.
    """

    armed: bool
    watchdog_tripped: bool
    rx_frames_ok: int
    rx_bad_crc: int
    rx_seq_gaps: int
    rx_malformed: int
    servo_feedback_deg: float | None

    ID: ClassVar[MsgId] = MsgId.STATUS
    DIRECTION: ClassVar[Direction] = Direction.UP
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<B4Hh")

    def to_wire(self) -> tuple[int, ...]:
        """Wire integers: flags, four counters, servo feedback (or the sentinel)."""
        flags = _flag("armed", self.armed) | _flag("watchdog_tripped", self.watchdog_tripped) << 1
        counters = (self.rx_frames_ok, self.rx_bad_crc, self.rx_seq_gaps, self.rx_malformed)
        names = ("rx_frames_ok", "rx_bad_crc", "rx_seq_gaps", "rx_malformed")
        return (
            flags,
            *(_integer(n, c, 0, 0xFFFF) for n, c in zip(names, counters)),
            _optional_counts("servo_feedback_deg", self.servo_feedback_deg, CENTI),
        )

    @classmethod
    def from_wire(cls, raw: tuple[int, ...]) -> Status | None:
        """Message from wire integers, or None when reserved flag bits are set."""
        flags, ok, bad_crc, gaps, malformed, servo = raw
        if flags & ~0b11:
            return None
        return cls(bool(flags & 1), bool(flags & 2), ok, bad_crc, gaps, malformed, _optional_value(servo, CENTI))


@dataclass(frozen=True, slots=True)
class Error:
    """Arduino -> Pi, id 0x84, payload ``<B H``: an event the Pi should log or act on.

    - ``code``: an ``ErrorCode``; unknown codes are dropped as malformed.
    - ``detail``: uint16 whose meaning depends on ``code`` (see ``ErrorCode``).
    """

    code: ErrorCode
    detail: int

    ID: ClassVar[MsgId] = MsgId.ERROR
    DIRECTION: ClassVar[Direction] = Direction.UP
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<BH")

    def to_wire(self) -> tuple[int, ...]:
        """Wire integers: code, detail."""
        try:
            code = ErrorCode(self.code)
        except (ValueError, TypeError):
            raise ValueError(f"code={self.code!r}: not an ErrorCode") from None
        return (int(code), _integer("detail", self.detail, 0, 0xFFFF))

    @classmethod
    def from_wire(cls, raw: tuple[int, ...]) -> Error | None:
        """Message from wire integers, or None for an unknown code."""
        if raw[0] not in ErrorCode._value2member_map_:
            return None
        return cls(ErrorCode(raw[0]), raw[1])


@dataclass(frozen=True, slots=True)
class Pong:
    """Arduino -> Pi, id 0x85, payload ``<H I``: the answer to a ``Ping``.

    - ``nonce``: the Ping's nonce.
    - ``time_us``: Arduino ``micros()`` when the Ping was handled; with the Pi's send and
      receive times it gives the offset between the two clocks (for ``ImuSample.time_us``).
    """

    nonce: int
    time_us: int

    ID: ClassVar[MsgId] = MsgId.PONG
    DIRECTION: ClassVar[Direction] = Direction.UP
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<HI")

    def to_wire(self) -> tuple[int, ...]:
        """Wire integers: nonce, time."""
        return (_integer("nonce", self.nonce, 0, 0xFFFF), _integer("time_us", self.time_us, 0, 0xFFFFFFFF))

    @classmethod
    def from_wire(cls, raw: tuple[int, ...]) -> Pong | None:
        """Message from wire integers (every value is valid)."""
        return cls(raw[0], raw[1])


DownMessage = ActuatorCommand | Ping
UpMessage = ImuSample | Battery | Status | Error | Pong
Message = DownMessage | UpMessage
MESSAGE_TYPES: tuple[type[Message], ...] = (ActuatorCommand, Ping, ImuSample, Battery, Status, Error, Pong)
_BY_ID: dict[int, type[Message]] = {cls.ID: cls for cls in MESSAGE_TYPES}  # MsgId is an int: any id byte looks up
_TYPES = frozenset(MESSAGE_TYPES)
_IMU_FORMAT = ImuSample.FORMAT
_IMU_PAYLOAD = _IMU_FORMAT.size
_IMU_FRAME_SIZE = OVERHEAD + _IMU_PAYLOAD
_SOF0, _SOF1 = SOF


# --------------------------------------------------------------------------- framing


def crc16(data: bytes | bytearray) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor)."""
    return binascii.crc_hqx(data, 0xFFFF)


def to_wire(msg: Message) -> tuple[MsgId, tuple[int, ...]]:
    """The message id and wire integers of ``msg`` (validated; ``ValueError`` names a bad field)."""
    if type(msg) not in _TYPES:
        raise TypeError(f"not an Arduino link message: {msg!r}")
    return msg.ID, msg.to_wire()


def from_wire(msg_id: int, raw: tuple[int, ...]) -> Message | None:
    """The message for ``msg_id`` built from wire integers, or None if unknown or out of range."""
    cls = _BY_ID.get(msg_id)
    return None if cls is None else cls.from_wire(raw)


def encode(msg: Message, seq: int) -> bytes:
    """One complete frame carrying ``msg`` with sequence number ``seq`` (0..255).

    Raises ``ValueError`` naming the field when a value is out of range, ``TypeError`` when
    ``msg`` is not a link message.
    """
    if type(seq) is not int or not 0 <= seq <= 0xFF:
        seq = _integer("seq", seq, 0, 0xFF)
    msg_id, raw = to_wire(msg)
    payload = msg.FORMAT.pack(*raw)
    body = bytes((len(payload), msg_id, seq)) + payload
    return SOF + body + binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "little")


class Encoder:
    """Frames messages for one direction, owning that direction's sequence counter.

    ``seq`` is the number the next frame will carry; it wraps from 255 to 0. A message that
    ``encode`` rejects does not use up a sequence number.
    """

    def __init__(self, first_seq: int = 0) -> None:
        """Start counting at ``first_seq`` (0..255)."""
        self.seq = _integer("first_seq", first_seq, 0, 0xFF)

    def encode(self, msg: Message) -> bytes:
        """Frame ``msg`` with the next sequence number."""
        frame = encode(msg, self.seq)
        self.seq = (self.seq + 1) & 0xFF
        return frame


@dataclass(frozen=True, slots=True)
class DecoderStats:
    """Counters of one ``Decoder`` since it was made (plain ints; they never wrap).

    - ``frames_ok``: frames delivered as messages.
    - ``bad_crc``: candidate frames whose CRC did not match.
    - ``truncated``: candidate frames whose CRC did not match and inside which another start of
      frame begins: a frame cut short (or with a corrupted length) followed by the next one.
    - ``malformed``: frames with a valid CRC but a wrong length for their id or an out-of-range
      value, plus headers whose length byte exceeds ``MAX_PAYLOAD``.
    - ``unknown_id``: frames with a valid CRC whose id is unknown or belongs to the other direction.
    - ``seq_gaps``: times a CRC-valid frame's sequence number was not the previous one plus 1
      (mod 256); a lost run of frames counts once.
    - ``garbage_bytes``: bytes skipped while hunting for a start of frame, including the bytes of
      rejected candidates (which are rescanned, so a good frame inside them is still found).
    """

    frames_ok: int = 0
    bad_crc: int = 0
    truncated: int = 0
    malformed: int = 0
    unknown_id: int = 0
    seq_gaps: int = 0
    garbage_bytes: int = 0


class Decoder:
    """Streaming frame decoder for the messages travelling in one ``Direction``.

    Resynchronisation: hunt for ``SOF``; read the length; wait for the whole candidate; check
    the CRC. A rejected candidate costs one byte: the search resumes just after its first SOF
    byte, so a frame cut short by the next frame loses only itself. A CRC-valid frame is
    consumed whole, whatever its id or contents. Decisions depend only on the bytes, never on
    how they were split between ``feed`` calls.
    """

    def __init__(self, direction: Direction) -> None:
        """Decode messages travelling ``direction`` (the daemon uses UP, the simulator DOWN)."""
        self._direction = direction
        self._buf = bytearray()
        self._last_seq: int | None = None
        self._n = dict.fromkeys((f.name for f in fields(DecoderStats)), 0)

    @property
    def stats(self) -> DecoderStats:
        """A snapshot of the counters."""
        return DecoderStats(**self._n)

    @property
    def pending_bytes(self) -> int:
        """Bytes held back because they may start a frame not yet complete."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Message]:
        """Append ``data`` (any bytes-like object) to the stream; return the messages it
        completes, in order. Never raises on the content of the bytes."""
        buf, n = self._buf, self._n
        if not buf and len(data) == _IMU_FRAME_SIZE and self._direction is Direction.UP:
            # The daemon's every tick: one whole IMU frame read on its own. The same checks and
            # counts as below, in fewer steps (the general path costs it ~4× as much after the
            # loop's sleep); anything else about it takes the general path.
            if data[0] == _SOF0 and data[1] == _SOF1 and data[2] == _IMU_PAYLOAD and data[3] == MsgId.IMU_SAMPLE \
                    and binascii.crc_hqx(data[2:-2], 0xFFFF) == data[-2] | data[-1] << 8:
                time_us, ax, ay, az, gx, gy, gz = _IMU_FORMAT.unpack_from(data, 5)
                if ax > -32768 and ay > -32768 and az > -32768 and gx > -32768 and gy > -32768 and gz > -32768:
                    seq, last = data[4], self._last_seq
                    if last is not None and seq != (last + 1) & 0xFF:
                        n["seq_gaps"] += 1
                    self._last_seq = seq
                    n["frames_ok"] += 1
                    return [ImuSample(time_us, (ax / ACCEL_SCALE, ay / ACCEL_SCALE, az / ACCEL_SCALE),
                                      (gx / GYRO_SCALE, gy / GYRO_SCALE, gz / GYRO_SCALE))]
        buf += data
        out: list[Message] = []
        i, size = 0, len(buf)
        while True:
            j = buf.find(SOF, i)
            if j < 0:  # no start of frame; keep a trailing first SOF byte
                keep = size - 1 if size > i and buf[-1] == SOF[0] else size
                n["garbage_bytes"] += keep - i
                i = keep
                break
            n["garbage_bytes"] += j - i
            i = j
            if size - i < 3:
                break
            length = buf[i + 2]
            if length > MAX_PAYLOAD:
                n["malformed"] += 1
                n["garbage_bytes"] += 1
                i += 1
                continue
            end = i + OVERHEAD + length
            if end > size:
                break
            if crc16(buf[i + 2 : end - 2]) != buf[end - 2] | buf[end - 1] << 8:
                inner_sof = buf.find(SOF, i + 1, end) >= 0 or buf[end - 1] == SOF[0]
                n["truncated" if inner_sof else "bad_crc"] += 1
                n["garbage_bytes"] += 1
                i += 1
                continue
            self._frame(buf[i + 3], buf[i + 4], bytes(buf[i + 5 : end - 2]), out)
            i = end
        del buf[:i]
        return out

    def _frame(self, msg_id: int, seq: int, payload: bytes, out: list[Message]) -> None:
        """Account for one CRC-valid frame and append its message to ``out`` if it is valid."""
        n = self._n
        if self._last_seq is not None and seq != (self._last_seq + 1) & 0xFF:
            n["seq_gaps"] += 1
        self._last_seq = seq
        cls = _BY_ID.get(msg_id)
        if cls is None or cls.DIRECTION is not self._direction:
            n["unknown_id"] += 1
            return
        msg = cls.from_wire(cls.FORMAT.unpack(payload)) if len(payload) == cls.FORMAT.size else None
        if msg is None:
            n["malformed"] += 1
            return
        n["frames_ok"] += 1
        out.append(msg)
