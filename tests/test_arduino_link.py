"""Tests of the Pi <-> Arduino serial link: the Python codec (companion/links/arduino.py), the
shared vectors (tests/vectors/arduino_frames.json) and the sketch's C++ frame code
(deploy/arduino/morphquad_link/mq_frame.cpp) compiled and run on the host.
"""

from __future__ import annotations

import binascii
import dataclasses
import json
import math
import re
import runpy
import shutil
import struct
import subprocess
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from tests.fuzzing import examples
from hypothesis import strategies as st

from companion.links.arduino import (
    WATCHDOG_TIMEOUT_S,
    ActuatorCommand,
    Battery,
    Decoder,
    DecoderStats,
    Direction,
    Encoder,
    Error,
    ErrorCode,
    ImuSample,
    MESSAGE_TYPES,
    MsgId,
    Ping,
    Pong,
    Status,
    crc16,
    encode,
    from_wire,
    to_wire,
)

ROOT = Path(__file__).resolve().parents[1]
SKETCH = ROOT / "deploy" / "arduino" / "morphquad_link"
VECTORS = ROOT / "tests" / "vectors" / "arduino_frames.json"
VECTOR_SCRIPT = ROOT / "tests" / "vectors" / "make_arduino_vectors.py"
HOST_SOURCE = ROOT / "tests" / "arduino_host" / "host_vectors.cpp"

DOWN_TYPES = (ActuatorCommand, Ping)


# --------------------------------------------------------------------------- helpers


def reference_crc(data: bytes) -> int:
    """CRC-16/CCITT-FALSE bit by bit, written from the definition (independent of the codec)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def raw_frame(msg_id: int, seq: int, payload: bytes) -> bytes:
    """A frame with a correct CRC around any payload, built without the codec."""
    body = bytes((len(payload), msg_id, seq)) + payload
    return b"\xa5\x5a" + body + reference_crc(body).to_bytes(2, "little")


COMMAND = ActuatorCommand((0.1, 0.2, 0.3, 0.4), 25.0, True)


def cmd(seq: int) -> bytes:
    """A valid ActuatorCommand frame (``COMMAND``) with sequence number ``seq``."""
    return encode(COMMAND, seq)


def flip(frame: bytes, index: int) -> bytes:
    """``frame`` with the low bit of one byte flipped."""
    b = bytearray(frame)
    b[index] ^= 0x01
    return bytes(b)


def nonzero(stats: DecoderStats) -> dict[str, int]:
    """The counters that are not zero, for compact assertions."""
    return {k: v for k, v in dataclasses.asdict(stats).items() if v}


def feed_bytewise(direction: Direction, stream: bytes) -> tuple[list, DecoderStats]:
    """Decode ``stream`` one byte per feed call."""
    d = Decoder(direction)
    out = []
    for b in stream:
        out += d.feed(bytes([b]))
    return out, d.stats


def feed_whole(direction: Direction, stream: bytes) -> tuple[list, DecoderStats]:
    """Decode ``stream`` in one feed call."""
    d = Decoder(direction)
    return d.feed(stream), d.stats


def assert_in_range(m: object) -> None:
    """Every field of a decoded message lies in its documented range (written independently)."""
    def within(x, bound):
        assert isinstance(x, float) and math.isfinite(x) and -bound <= x <= bound, x

    def u(x, bits):
        assert isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 2**bits, x

    match m:
        case ActuatorCommand(throttle=t, fold_servo_deg=f, armed=a):
            assert len(t) == 4 and all(0.0 <= x <= 1.0 for x in t), t
            assert 0.0 <= f <= 90.0 and isinstance(a, bool)
        case Ping(nonce=n):
            u(n, 16)
        case ImuSample(time_us=t, accel_b_m_s2=acc, gyro_b_rad_s=gyr):
            u(t, 32)
            assert len(acc) == 3 and len(gyr) == 3
            for x in acc:
                within(x, 163.835)
            for x in gyr:
                within(x, 40.95875)
        case Battery(voltage_v=v, current_a=c):
            assert 0.0 <= v <= 65.535
            if c is not None:
                within(c, 327.67)
        case Status():
            assert isinstance(m.armed, bool) and isinstance(m.watchdog_tripped, bool)
            for x in (m.rx_frames_ok, m.rx_bad_crc, m.rx_seq_gaps, m.rx_malformed):
                u(x, 16)
            if m.servo_feedback_deg is not None:
                within(m.servo_feedback_deg, 327.67)
        case Error(code=c, detail=d):
            assert isinstance(c, ErrorCode)
            u(d, 16)
        case Pong(nonce=n, time_us=t):
            u(n, 16)
            u(t, 32)
        case _:
            raise AssertionError(f"not a message: {m!r}")
    encode(m, 0)  # a decoded message always re-encodes


# --------------------------------------------------------------------------- CRC and round trips


def test_crc_is_ccitt_false() -> None:
    assert crc16(b"123456789") == 0x29B1  # the catalogue check value
    assert crc16(b"") == 0xFFFF
    data = bytes(range(256)) * 3
    assert crc16(data) == reference_crc(data)


SAMPLES = [
    ActuatorCommand((0.0, 0.25, 0.5, 1.0), 0.0, False),
    ActuatorCommand((0.1234, 0.0001, 0.9999, 0.5), 50.0, True),
    ActuatorCommand((1.0, 1.0, 1.0, 1.0), 90.0, True),
    Ping(0),
    Ping(0x5AA5),
    ImuSample(0, (0.0, 0.0, 9.805), (0.0, 0.0, 0.0)),
    ImuSample(2**32 - 1, (163.835, -163.835, 0.005), (40.95875, -40.95875, -0.00125)),
    Battery(0.0, None),
    Battery(65.535, -327.67),
    Battery(16.8, 327.67),
    Status(False, True, 0, 0, 0, 0, None),
    Status(True, False, 65535, 65535, 65535, 65535, -327.67),
    *(Error(code, detail) for code in ErrorCode for detail in (0, 65535)),
    Pong(0, 0),
    Pong(65535, 2**32 - 1),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_every_message(msg) -> None:
    direction = Direction.DOWN if isinstance(msg, DOWN_TYPES) else Direction.UP
    frame = encode(msg, 0x42)
    assert frame[:2] == b"\xa5\x5a" and frame[2] == len(frame) - 7 and frame[4] == 0x42
    assert frame[3] == msg.ID and frame[-2:] == reference_crc(frame[2:-2]).to_bytes(2, "little")
    decoder = Decoder(direction)
    assert decoder.feed(frame) == [msg]
    assert nonzero(decoder.stats) == {"frames_ok": 1}
    msg_id, raw = to_wire(msg)
    assert from_wire(msg_id, raw) == msg


def test_all_messages_in_one_stream_each_direction() -> None:
    enc = Encoder()
    stream = b"".join(enc.encode(m) for m in SAMPLES)
    down = [m for m in SAMPLES if isinstance(m, DOWN_TYPES)]
    up = [m for m in SAMPLES if not isinstance(m, DOWN_TYPES)]
    for direction, expected, others in ((Direction.DOWN, down, up), (Direction.UP, up, down)):
        msgs, stats = feed_whole(direction, stream)
        assert msgs == expected
        assert nonzero(stats) == {"frames_ok": len(expected), "unknown_id": len(others)}


@given(
    throttle=st.tuples(*[st.floats(0.0, 1.0)] * 4),
    fold=st.floats(0.0, 90.0),
    accel=st.tuples(*[st.floats(-163.835, 163.835)] * 3),
    gyro=st.tuples(*[st.floats(-40.95875, 40.95875)] * 3),
)
def test_round_trip_is_within_half_a_count(throttle, fold, accel, gyro) -> None:
    cmd_in = ActuatorCommand(throttle, fold, True)
    imu_in = ImuSample(7, accel, gyro)
    (cmd_out,) = Decoder(Direction.DOWN).feed(encode(cmd_in, 0))
    (imu_out,) = Decoder(Direction.UP).feed(encode(imu_in, 0))
    for a, b in zip(cmd_out.throttle, throttle):
        assert abs(a - b) <= 0.5e-4 + 1e-12
    assert abs(cmd_out.fold_servo_deg - fold) <= 0.005 + 1e-12
    for a, b in zip(imu_out.accel_b_m_s2, accel):
        assert abs(a - b) <= 0.0025 + 1e-12
    for a, b in zip(imu_out.gyro_b_rad_s, gyro):
        assert abs(a - b) <= 0.000625 + 1e-12
    assert encode(cmd_out, 0) == encode(cmd_in, 0)  # quantisation is idempotent


@settings(max_examples=examples(3000), deadline=None)
@given(throttle=st.tuples(*[st.floats(-0.5, 1.5) | st.floats()] * 4), fold=st.floats(-10.0, 100.0) | st.floats(),
       armed=st.booleans())
def test_the_actuator_commands_fast_path_gives_what_the_checked_one_gives(throttle, fold, armed) -> None:
    """The daemon's every frame takes ActuatorCommand.to_wire's float fast path: the same wire
    integers as the field-by-field check, and the same refusal (NaN, inf, out of range)."""
    cmd = ActuatorCommand(throttle, fold, armed)
    try:
        expected = cmd.checked_wire()
    except ValueError:
        with pytest.raises(ValueError):
            cmd.to_wire()
        with pytest.raises(ValueError):
            encode(cmd, 0)
    else:
        assert cmd.to_wire() == expected
        (back,) = Decoder(Direction.DOWN).feed(encode(cmd, 0))
        assert back.to_wire() == expected


def _imu_frame(seq: int, t: int, raw: tuple[int, ...], fault: int) -> bytes:
    """An IMU frame from wire integers (-32768 allowed: the invalid axis), spoiled by `fault`:
    0 none, 1 a bad CRC, 2 a Battery id in the IMU's place, 3 a downlink id, 4 a wrong length byte."""
    payload = ImuSample.FORMAT.pack(t, *raw)
    msg_id = {2: 0x82, 3: 0x01}.get(fault, 0x81)
    body = bytearray((len(payload), msg_id, seq)) + payload
    if fault == 4:
        body[0] = 12
    crc = binascii.crc_hqx(bytes(body), 0xFFFF) ^ (1 if fault == 1 else 0)
    return b"\xa5\x5a" + bytes(body) + crc.to_bytes(2, "little")


@settings(max_examples=examples(1500), deadline=None)
@given(st.lists(st.tuples(st.integers(0, 255), st.integers(0, 2**32 - 1),
                          st.tuples(*[st.integers(-32768, 32767)] * 6), st.sampled_from([0, 0, 0, 1, 2, 3, 4]),
                          st.booleans()), min_size=1, max_size=30))
def test_one_imu_frame_a_read_decodes_as_the_same_bytes_in_one_stream(frames) -> None:
    """The uplink decoder's fast path (a read that is exactly one IMU frame, the daemon's every
    tick) gives the messages and counters that the general path gives for the same bytes."""
    chunks = []
    for seq, t, raw, fault, tail in frames:
        frame = _imu_frame(seq, t, raw, fault)
        chunks += [frame[:5], frame[5:]] if tail else [frame]  # some split: the general path mid-stream
    one_by_one = Decoder(Direction.UP)
    msgs = [m for chunk in chunks for m in one_by_one.feed(chunk)]
    at_once = Decoder(Direction.UP)
    assert msgs == at_once.feed(b"".join(chunks))
    assert one_by_one.stats == at_once.stats and one_by_one.pending_bytes == at_once.pending_bytes
    assert one_by_one.stats.frames_ok == sum(1 for _, _, raw, fault, _ in frames if fault == 0 and min(raw) > -32768)


def test_encoder_owns_a_wrapping_sequence_counter() -> None:
    enc = Encoder(first_seq=254)
    frames = [enc.encode(Ping(i)) for i in range(3)]
    assert [f[4] for f in frames] == [254, 255, 0]
    with pytest.raises(ValueError, match="nonce"):
        enc.encode(Ping(-1))
    assert enc.encode(Ping(3))[4] == 1  # a rejected message uses no sequence number
    msgs, stats = feed_whole(Direction.DOWN, b"".join(frames))
    assert msgs == [Ping(0), Ping(1), Ping(2)] and stats.seq_gaps == 0
    with pytest.raises(ValueError, match="seq"):
        encode(Ping(0), 256)


OUT_OF_RANGE = [
    (ActuatorCommand((1.0001, 0, 0, 0), 0, True), r"throttle\[0\]"),
    (ActuatorCommand((0, 0, 0, -0.00001), 0, True), r"throttle\[3\]"),
    (ActuatorCommand((0, 0, 0), 0, True), "throttle"),
    (ActuatorCommand((0, 0, 0, 0), 90.01, True), "fold_servo_deg"),
    (ActuatorCommand((0, 0, 0, 0), -0.5, True), "fold_servo_deg"),
    (ActuatorCommand((0, 0, 0, 0), math.nan, True), "fold_servo_deg"),
    (ActuatorCommand((0, 0, 0, 0), 0, "yes"), "armed"),
    (Ping(65536), "nonce"),
    (ImuSample(-1, (0, 0, 0), (0, 0, 0)), "time_us"),
    (ImuSample(0, (0, 163.84, 0), (0, 0, 0)), r"accel_b_m_s2\.y"),
    (ImuSample(0, (0, 0, 0), (0, 0, -41.0)), r"gyro_b_rad_s\.z"),
    (ImuSample(0, (0, 0, math.inf), (0, 0, 0)), r"accel_b_m_s2\.z"),
    (Battery(-0.001, None), "voltage_v"),
    (Battery(12.0, 400.0), "current_a"),
    (Status(True, False, 0, 0, 65536, 0, None), "rx_seq_gaps"),
    (Status(True, 2, 0, 0, 0, 0, None), "watchdog_tripped"),
    (Status(True, False, 0, 0, 0, 0, 400.0), "servo_feedback_deg"),
    (Error(99, 0), "code"),  # type: ignore[arg-type]
    (Error(ErrorCode.BOOT, 70000), "detail"),
    (Pong(0, 2**32), "time_us"),
]


@pytest.mark.parametrize(("msg", "field"), OUT_OF_RANGE, ids=[f for _, f in OUT_OF_RANGE])
def test_encode_rejects_out_of_range_naming_the_field(msg, field) -> None:
    with pytest.raises(ValueError, match=field):
        encode(msg, 0)


def test_encode_rejects_what_is_not_a_message() -> None:
    with pytest.raises(TypeError):
        encode("ActuatorCommand", 0)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- decoder robustness

DEFECTS = [
    # name, bytes between cmd(0) and the closing good frame, its seq, expected nonzero counters
    ("garbage", b"\x00\x11\xa5\x42\xff\x5a", 1, {"garbage_bytes": 6}),
    ("truncated", cmd(1)[:12], 2, {"truncated": 1, "garbage_bytes": 12, "seq_gaps": 1}),
    ("bad_crc", flip(cmd(1), 9), 2, {"bad_crc": 1, "garbage_bytes": 18, "seq_gaps": 1}),
    ("seq_gap", b"", 7, {"seq_gaps": 1}),
    ("unknown_id", raw_frame(0x33, 1, b"xyz"), 2, {"unknown_id": 1}),
    ("uplink_id_on_downlink", encode(Battery(12.0, None), 1), 2, {"unknown_id": 1}),
    ("throttle_above_10000", raw_frame(0x01, 1, struct.pack("<4HhB", 0, 10001, 0, 0, 0, 1)), 2, {"malformed": 1}),
    ("fold_above_9000", raw_frame(0x01, 1, struct.pack("<4HhB", 0, 0, 0, 0, 9001, 1)), 2, {"malformed": 1}),
    ("armed_byte_2", raw_frame(0x01, 1, struct.pack("<4HhB", 0, 0, 0, 0, 0, 2)), 2, {"malformed": 1}),
    ("short_payload", raw_frame(0x01, 1, bytes(10)), 2, {"malformed": 1}),
    ("length_above_32", b"\xa5\x5a\x21\x01", 1, {"malformed": 1, "garbage_bytes": 4}),
]


@pytest.mark.parametrize(("name", "defect", "seq", "expected"), DEFECTS, ids=[d[0] for d in DEFECTS])
def test_decoder_counts_and_drops_defects_and_keeps_good_frames(name, defect, seq, expected) -> None:
    stream = cmd(0) + defect + cmd(seq)
    for feed in (feed_whole, feed_bytewise):
        msgs, stats = feed(Direction.DOWN, stream)
        assert msgs == [COMMAND, COMMAND], name
        assert nonzero(stats) == {"frames_ok": 2, **expected}, name


UPLINK_DEFECTS = [
    ("imu_axis_minus_32768", raw_frame(0x81, 1, struct.pack("<I6h", 5, 0, 0, 0, 0, -32768, 0)), {"malformed": 1}),
    ("status_reserved_flag", raw_frame(0x83, 1, struct.pack("<B4Hh", 0b100, 0, 0, 0, 0, 0)), {"malformed": 1}),
    ("error_unknown_code", raw_frame(0x84, 1, struct.pack("<BH", 0, 7)), {"malformed": 1}),
    ("battery_long_payload", raw_frame(0x82, 1, bytes(5)), {"malformed": 1}),
    ("downlink_id_on_uplink", cmd(1), {"unknown_id": 1}),
]


@pytest.mark.parametrize(("name", "defect", "expected"), UPLINK_DEFECTS, ids=[d[0] for d in UPLINK_DEFECTS])
def test_uplink_decoder_drops_out_of_range_frames(name, defect, expected) -> None:
    stream = encode(Pong(1, 2), 0) + defect + encode(Pong(3, 4), 2)
    for feed in (feed_whole, feed_bytewise):
        msgs, stats = feed(Direction.UP, stream)
        assert msgs == [Pong(1, 2), Pong(3, 4)], name
        assert nonzero(stats) == {"frames_ok": 2, **expected}, name


def test_decoder_survives_everything_in_one_stream() -> None:
    stream = b"".join([
        cmd(0), b"\x00\x11\xa5\x42\xff", cmd(1),  # garbage
        cmd(2)[:10], cmd(3),  # truncated: seq 2 lost
        flip(cmd(4), 8), cmd(5),  # bad CRC: seq 4 lost
        cmd(9),  # gap
        raw_frame(0x33, 10, b""), raw_frame(0x01, 11, struct.pack("<4HhB", 20000, 0, 0, 0, 0, 1)),
        cmd(12), encode(Ping(0x5AA5), 13), cmd(255)[:6],  # SOF inside a payload; a pending tail
    ])
    expected_stats = {
        "frames_ok": 7, "truncated": 1, "bad_crc": 1, "unknown_id": 1, "malformed": 1,
        "seq_gaps": 3, "garbage_bytes": 5 + 10 + 18,
    }
    whole, whole_stats = feed_whole(Direction.DOWN, stream)
    assert whole == [COMMAND] * 6 + [Ping(0x5AA5)]
    assert nonzero(whole_stats) == expected_stats
    assert feed_bytewise(Direction.DOWN, stream) == (whole, whole_stats)
    d = Decoder(Direction.DOWN)
    d.feed(stream)
    assert d.pending_bytes == 6
    assert d.feed(cmd(255)[6:]) == [COMMAND]  # the tail completes later
    assert d.stats.seq_gaps == 4  # 13 -> 255


def test_sequence_wraps_at_256() -> None:
    _, stats = feed_whole(Direction.DOWN, cmd(255) + cmd(0))
    assert stats.seq_gaps == 0
    _, stats = feed_whole(Direction.DOWN, cmd(255) + cmd(1))
    assert stats.seq_gaps == 1


def test_uplink_decoder_rejects_downlink_messages() -> None:
    msgs, stats = feed_whole(Direction.UP, cmd(0) + encode(Pong(1, 2), 1))
    assert msgs == [Pong(1, 2)] and nonzero(stats) == {"frames_ok": 1, "unknown_id": 1}


# --------------------------------------------------------------------------- fuzzing

ANY_MESSAGE = st.one_of(
    st.builds(ActuatorCommand, st.tuples(*[st.floats(0, 1)] * 4), st.floats(0, 90), st.booleans()),
    st.builds(Ping, st.integers(0, 0xFFFF)),
    st.builds(
        ImuSample,
        st.integers(0, 2**32 - 1),
        st.tuples(*[st.floats(-163.835, 163.835)] * 3),
        st.tuples(*[st.floats(-40.95875, 40.95875)] * 3),
    ),
    st.builds(Battery, st.floats(0, 65.535), st.none() | st.floats(-327.67, 327.67)),
    st.builds(
        Status, st.booleans(), st.booleans(), *[st.integers(0, 0xFFFF)] * 4, st.none() | st.floats(-327.67, 327.67)
    ),
    st.builds(Error, st.sampled_from(ErrorCode), st.integers(0, 0xFFFF)),
    st.builds(Pong, st.integers(0, 0xFFFF), st.integers(0, 2**32 - 1)),
)
VALID_FRAME = st.builds(encode, ANY_MESSAGE, st.integers(0, 255))
EDGE_WORDS = st.sampled_from(  # little-endian edges: int16 min/max, 10000/10001, 9000/9001, flags
    [b"\x00\x80", b"\x01\x80", b"\xff\x7f", b"\x10\x27", b"\x11\x27", b"\x28\x23", b"\x29\x23",
     b"\xff\xff", b"\x00", b"\x01", b"\x02", b"\x03", b"\x04", b"\x05", b"\x06"]
)
PAYLOAD_SIZE = {m.ID: m.FORMAT.size for m in MESSAGE_TYPES}


@st.composite
def crc_valid_junk(draw) -> bytes:
    """A frame with the right CRC, any id and a payload (mostly of the id's size) of edge values."""
    msg_id = draw(st.sampled_from([*MsgId, 0x00, 0x7F, 0xFF]))
    size = draw(st.just(PAYLOAD_SIZE.get(msg_id, 3)) | st.integers(0, 36))
    words = draw(st.lists(EDGE_WORDS | st.binary(min_size=1, max_size=2), min_size=size, max_size=size))
    return raw_frame(msg_id, draw(st.integers(0, 255)), b"".join(words)[:size])


@st.composite
def crc_fixed_mutant(draw) -> bytes:
    """A valid frame with one edge value patched into its payload and the CRC made right again."""
    frame = draw(VALID_FRAME)
    payload = bytearray(frame[5:-2])
    at = draw(st.integers(0, len(payload) - 1))
    payload[at : at + 2] = draw(EDGE_WORDS)
    return raw_frame(frame[3], frame[4], bytes(payload[: len(frame) - 7]))


CRC_VALID_JUNK = crc_valid_junk() | crc_fixed_mutant()


@st.composite
def mutated(draw, chunks) -> bytes:
    """Concatenated chunks with random flips, insertions and deletions."""
    data = bytearray(b"".join(draw(st.lists(chunks, max_size=12))))
    for _ in range(draw(st.integers(0, 6))):
        op, at, byte = draw(st.sampled_from("fid")), draw(st.integers(0, len(data))), draw(st.integers(0, 255))
        if op == "i":
            data.insert(at, byte)
        elif data and at < len(data):
            if op == "f":
                data[at] ^= byte or 1
            else:
                del data[at]
    return bytes(data)


STREAMS = st.one_of(
    st.binary(max_size=400),
    mutated(VALID_FRAME),
    mutated(st.one_of(VALID_FRAME, CRC_VALID_JUNK, st.binary(max_size=20), st.just(b"\xa5\x5a"))),
    st.lists(CRC_VALID_JUNK | VALID_FRAME, max_size=8).map(b"".join),
)


@pytest.mark.slow
@settings(max_examples=examples(10000), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stream=STREAMS, cuts=st.lists(st.integers(0, 400), max_size=8))
def test_decoder_never_raises_and_yields_only_in_range_messages(stream, cuts) -> None:
    for direction in Direction:
        msgs, stats = feed_whole(direction, stream)
        for m in msgs:
            assert m.DIRECTION is direction
            assert_in_range(m)
        assert stats.frames_ok == len(msgs)
        chunked = Decoder(direction)
        points = sorted({0, len(stream), *(c for c in cuts if c < len(stream))})
        pieces = [chunked.feed(stream[a:b]) for a, b in zip(points, points[1:])]
        assert [m for p in pieces for m in p] == msgs and chunked.stats == stats
        assert stats.garbage_bytes + chunked.pending_bytes <= len(stream)


# --------------------------------------------------------------------------- shared vectors


def load_vectors() -> dict:
    """The committed vector file."""
    return json.loads(VECTORS.read_text())


def test_vector_file_is_what_the_codec_produces() -> None:
    render = runpy.run_path(str(VECTOR_SCRIPT))["render"]
    assert VECTORS.read_text() == render(), "run tests/vectors/make_arduino_vectors.py and commit the JSON"


def test_python_codec_matches_every_vector() -> None:
    v = load_vectors()
    assert v["count"] == len(v["crc"]) + len(v["encode"]) + len(v["decode"]) >= 30
    for c in v["crc"]:
        assert crc16(bytes.fromhex(c["data"])) == c["crc"] == reference_crc(bytes.fromhex(c["data"]))
    for e in v["encode"]:
        msg = from_wire(e["id"], tuple(e["fields"]))
        assert msg is not None and encode(msg, e["seq"]).hex() == e["frame"], e["name"]
    for d in v["decode"]:
        stream = bytes.fromhex(d["stream"])
        for feed in (feed_whole, feed_bytewise):
            msgs, stats = feed(Direction.DOWN, stream)
            assert [[int(m.ID), *m.to_wire()] for m in msgs] == d["messages"], d["name"]
            assert dataclasses.asdict(stats) == d["stats"], d["name"]
    names = {d["name"] for d in v["decode"]}
    assert {"truncated_then_good", "bad_crc_between_good", "seq_gap", "unknown_ids", "throttle_out_of_range"} <= names


# --------------------------------------------------------------------------- the sketch's C++ on the host


@pytest.fixture(scope="module")
def host_vectors(tmp_path_factory) -> Path:
    """mq_frame.cpp + host_vectors.cpp built with g++ into a pytest temporary directory."""
    if shutil.which("g++") is None:
        pytest.skip("g++ not installed")
    exe = tmp_path_factory.mktemp("arduino_host") / "host_vectors"
    cmd_line = [
        "g++", "-std=c++17", "-Wall", "-Wextra", "-Werror", "-O1", f"-I{SKETCH}",
        str(SKETCH / "mq_frame.cpp"), str(HOST_SOURCE), "-o", str(exe),
    ]
    build = subprocess.run(cmd_line, capture_output=True, text=True, timeout=120)
    assert build.returncode == 0, build.stderr
    return exe


def test_cpp_frame_code_passes_every_shared_vector(host_vectors: Path) -> None:
    run = subprocess.run([str(host_vectors), str(VECTORS)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    checked = re.search(r"^checked (\d+) vectors$", run.stdout, re.M)
    timeout = re.search(r"^watchdog_timeout_us (\d+)$", run.stdout, re.M)
    assert checked and timeout, run.stdout
    assert int(checked[1]) == load_vectors()["count"]
    assert int(timeout[1]) == round(WATCHDOG_TIMEOUT_S * 1e6) <= 100_000


def run_watchdog(exe: Path, t0_us: int, events: list[tuple[int, str]]) -> list[tuple[int, list[int], bool]]:
    """Drive the C++ watchdog with (elapsed_us, event) lines; return (elapsed, ESC us, tripped)."""
    script = "".join(f"{t} {e}\n" for t, e in events)
    run = subprocess.run([str(exe), "watchdog", str(t0_us)], input=script, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    rows = [list(map(int, line.split())) for line in run.stdout.splitlines()]
    assert len(rows) == len(events)
    return [(r[0], r[1:5], bool(r[5])) for r in rows]


@pytest.mark.parametrize(
    "t0_us", [0, 2**32 - 100_000, 2**32 - 250_000], ids=["boot", "wrap_while_fed", "wrap_in_silence"]
)
def test_cpp_watchdog_stops_motors_within_100_ms(host_vectors: Path, t0_us: int) -> None:
    ms = 1000
    events = [(0, "t")]  # before any command
    events += [(t * ms, "a" if t <= 200 and t % 10 == 0 else "t") for t in range(0, 400)]  # 100 Hz, then silence
    events += [(t * ms, "a" if t == 400 else "t") for t in range(400, 600)]  # one command, then silence
    events += [(600 * ms + 2**32, "t"), (700 * ms + 2**32, "d")]  # 71.6 min later; a disarmed command
    rows = run_watchdog(host_vectors, t0_us, events)

    assert rows[0][1:] == ([1000] * 4, True)  # tripped from boot
    fed = [r for r in rows[1:] if r[0] <= 200 * ms]
    assert all(us == [1500] * 4 and not tripped for _, us, tripped in fed)  # commands every 10 ms never trip
    stop_1 = next(t for t, us, _ in rows[1:] if t > 200 * ms and us == [1000] * 4)
    assert 0 < stop_1 - 200 * ms <= 100 * ms
    assert all(us == [1000] * 4 and tripped for t, us, tripped in rows if stop_1 <= t < 400 * ms)
    resumed = [r for r in rows if 400 * ms <= r[0] < 450 * ms]
    assert all(us == [1500] * 4 and not tripped for _, us, tripped in resumed)
    stop_2 = next(t for t, us, _ in rows if t > 400 * ms and us == [1000] * 4)
    assert 0 < stop_2 - 400 * ms <= 100 * ms
    assert rows[-2][1:] == ([1000] * 4, True)  # the micros() wrap does not revive an old command
    assert rows[-1][1:] == ([1000] * 4, False)  # fed, but disarmed: still minimum
