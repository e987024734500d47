"""Write ``tests/vectors/arduino_frames.json``, the vectors shared by the Python codec and the
sketch's C++ frame code (``deploy/arduino/morphquad_link/mq_frame.cpp``).

Every expected value comes from ``companion.links.arduino``. Run it once after a protocol
change (``.venv/bin/python tests/vectors/make_arduino_vectors.py``) and commit the JSON;
``tests/test_arduino_link.py`` checks the committed file still equals ``render()``.

Sections: ``crc`` (data, CRC), ``encode`` (an uplink message as wire integers, its seq and the
frame the board must send) and ``decode`` (a downlink byte stream as the board receives it, the
messages as ``[id, wire integers...]`` and the decoder counters afterwards).
"""

from __future__ import annotations

import dataclasses
import json
import struct
import sys
from pathlib import Path

from companion.links.arduino import (
    PROTOCOL_VERSION,
    ActuatorCommand,
    Battery,
    Decoder,
    Direction,
    Error,
    ErrorCode,
    ImuSample,
    MsgId,
    Ping,
    Pong,
    Status,
    crc16,
    encode,
    to_wire,
)

OUT = Path(__file__).with_name("arduino_frames.json")


def raw_frame(msg_id: int, seq: int, payload: bytes) -> bytes:
    """A frame with a correct CRC around any payload (to build frames encode() refuses)."""
    body = bytes((len(payload), msg_id, seq)) + payload
    return b"\xa5\x5a" + body + crc16(body).to_bytes(2, "little")


def cmd(seq: int, throttle=(0.1, 0.2, 0.3, 0.4), fold_deg: float = 25.0, armed: bool = True) -> bytes:
    """An ActuatorCommand frame."""
    return encode(ActuatorCommand(throttle, fold_deg, armed), seq)


def actuator_payload(t0: int, fold_cdeg: int = 2500, flags: int = 1) -> bytes:
    """An ActuatorCommand payload from wire integers, in or out of range."""
    return struct.pack("<4HhB", t0, 0, 0, 0, fold_cdeg, flags)


def corrupt(frame: bytes, index: int, xor: int = 0x01) -> bytes:
    """``frame`` with one byte flipped."""
    b = bytearray(frame)
    b[index] ^= xor
    return bytes(b)


def lcg_bytes(n: int, seed: int) -> bytes:
    """Deterministic pseudo-random bytes (a 32-bit LCG), so the vectors never change."""
    out = bytearray()
    for _ in range(n):
        seed = (1664525 * seed + 1013904223) & 0xFFFFFFFF
        out.append(seed >> 24)
    return bytes(out)


def decode_streams() -> list[tuple[str, bytes]]:
    """Downlink streams exercising every decoder rule."""
    return [
        ("empty", b""),
        ("single_command", cmd(0)),
        ("disarmed_command", cmd(9, (0.0, 0.0, 0.0, 0.0), 0.0, False)),
        ("extremes_with_sof_in_header", cmd(0xA5, (0.009, 1.0, 1.0, 0.0), 90.0)),
        ("ping_with_sof_in_payload", encode(Ping(0x5AA5), 0)),
        ("seq_wraps_without_gap", cmd(254) + encode(Ping(1), 255) + cmd(0) + cmd(1)),
        ("garbage_between_frames", cmd(0) + b"\x00\x11\xa5\x42\xff" + cmd(1)),
        ("stray_first_sof_byte", b"\xa5" + cmd(0)),
        ("random_garbage_then_frame", lcg_bytes(64, 7) + cmd(3)),
        ("bad_crc_between_good", cmd(0) + corrupt(cmd(1), 7) + cmd(2)),
        ("bad_crc_in_crc_field", cmd(0) + corrupt(cmd(1), 17, 0x80) + cmd(2)),
        ("truncated_then_good", cmd(0) + cmd(1)[:10] + cmd(2)),
        ("corrupt_length_then_good", cmd(0) + corrupt(cmd(1), 2, 0x1F) + cmd(2) + cmd(3)),
        ("impossible_length", b"\xa5\x5a\xff" + cmd(0)),
        ("seq_gap", cmd(0) + cmd(1) + cmd(5)),
        ("duplicate_seq", cmd(3) + cmd(3)),
        ("unknown_ids", cmd(0) + raw_frame(0x7F, 1, b"\x01\x02\x03") + encode(Pong(1, 2), 2) + cmd(3)),
        ("throttle_out_of_range", cmd(0) + raw_frame(MsgId.ACTUATOR_COMMAND, 1, actuator_payload(10001)) + cmd(2)),
        ("fold_negative", raw_frame(MsgId.ACTUATOR_COMMAND, 0, actuator_payload(0, -1)) + cmd(1)),
        ("fold_above_90", raw_frame(MsgId.ACTUATOR_COMMAND, 0, actuator_payload(0, 9001)) + cmd(1)),
        ("reserved_flag_bits", raw_frame(MsgId.ACTUATOR_COMMAND, 0, actuator_payload(0, 0, 3)) + cmd(1)),
        ("wrong_length_for_id", raw_frame(MsgId.ACTUATOR_COMMAND, 0, actuator_payload(0)[:-1]) + cmd(1)),
        ("ends_mid_frame", cmd(0) + cmd(1)[:7]),
    ]


def uplink_messages() -> list[tuple[str, int, object]]:
    """Uplink messages the board encodes, with the seq to use."""
    return [
        ("imu_level", 0, ImuSample(1_000_000, (0.0, 0.0, 9.805), (0.0, 0.0, 0.0))),
        ("imu_extremes", 255, ImuSample(0xFFFFFFFF, (163.835, -163.835, -0.005), (40.95875, -40.95875, 0.00125))),
        ("battery_with_current", 7, Battery(16.8, 12.34)),
        ("battery_without_current", 8, Battery(11.1, None)),
        ("status_tripped", 9, Status(False, True, 65535, 1, 2, 3, None)),
        ("status_armed_feedback", 10, Status(True, False, 1000, 0, 0, 0, 25.5)),
        ("error_boot", 0, Error(ErrorCode.BOOT, PROTOCOL_VERSION)),
        ("error_tx_overrun", 11, Error(ErrorCode.TX_OVERRUN, 513)),
        ("pong_sof_in_nonce", 0xA5, Pong(0x5AA5, 123_456_789)),
    ]


def build() -> dict:
    """The vector file's content."""
    crc = [
        {"name": "check_123456789", "data": b"123456789".hex(), "crc": crc16(b"123456789")},
        {"name": "empty", "data": "", "crc": crc16(b"")},
        {"name": "command_body", "data": cmd(0)[2:-2].hex(), "crc": crc16(cmd(0)[2:-2])},
    ]
    enc = []
    for name, seq, msg in uplink_messages():
        msg_id, raw = to_wire(msg)  # type: ignore[arg-type]
        frame = encode(msg, seq).hex()  # type: ignore[arg-type]
        enc.append({"name": name, "id": int(msg_id), "seq": seq, "fields": list(raw), "frame": frame})
    dec = []
    for name, stream in decode_streams():
        decoder = Decoder(Direction.DOWN)
        msgs = decoder.feed(stream)
        dec.append({
            "name": name,
            "stream": stream.hex(),
            "messages": [[int(m.ID), *m.to_wire()] for m in msgs],
            "stats": dataclasses.asdict(decoder.stats),
        })
    return {
        "about": "Shared vectors for the Pi-Arduino link; generated by make_arduino_vectors.py, do not edit.",
        "protocol_version": PROTOCOL_VERSION,
        "count": len(crc) + len(enc) + len(dec),
        "crc": crc,
        "encode": enc,
        "decode": dec,
    }


def render() -> str:
    """``build()`` as JSON text, one vector per line."""
    parts = []
    for key, value in build().items():
        if isinstance(value, list):
            rows = ",\n".join("  " + json.dumps(v) for v in value)
            parts.append(f" {json.dumps(key)}: [\n{rows}\n ]")
        else:
            parts.append(f" {json.dumps(key)}: {json.dumps(value)}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def main() -> int:
    """Write the JSON file next to this script."""
    OUT.write_text(render())
    print(f"wrote {OUT} ({build()['count']} vectors)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
