"""Outgoing MAVLink 2 payloads and checksums without pymavlink's per-message objects, sans-IO.

pymavlink's generated classes cost 5.0 µs an ATTITUDE frame here, 7.2 µs an ODOMETRY (a
``MAVLink_message`` and its header object, ``pack``, the checksum object), and the telemetry
streams send ~110 frames/s to each ground link, each made again per link. ``PayloadPacker``
packs a message's fields with the same ``struct`` format pymavlink's class packs with (its
``unpacker``), in the class's wire order (``ordered_fieldnames``, arrays flattened by
``array_lengths``), and truncates the trailing zero bytes as pymavlink does (MAVLink 2 payload
truncation, at least one byte stays: https://mavlink.io/en/guide/serialization.html#payload_truncation):
0.3 µs for ATTITUDE's payload, 1.4 µs framed; ODOMETRY's 2.7 and 4.6 µs. A payload is packed once
and framed for every link (companion/links/mavlink_wire.py ``MavlinkWire.emit_payload``: each
link's sequence number, checksum and signature).

``x25_crc`` is the frame checksum (CRC-16/MCRF4XX, https://mavlink.io/en/guide/serialization.html#checksum):
the reflected form of the CCITT polynomial that ``binascii.crc_hqx`` computes unreflected, so the
bytes go in bit-reversed (``bytes.translate``) and the result comes out bit-reversed: 0.35 µs for
a 40-byte frame, both steps in C (pymavlink's pure-Python fallback takes a loop per byte).

What pymavlink would refuse (an int out of its field's range, a float in an int field, text
where bytes belong) raises ``struct.error`` here too, for the caller to count and drop.
"""

from __future__ import annotations

import binascii
import operator
import struct
from typing import Any, Sequence

from pymavlink.dialects.v20 import common as mavlink

_REVERSED = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))  # each byte's bits in reverse order


def x25_crc(data: bytes) -> int:
    """The MAVLink checksum of ``data`` (CRC-16/MCRF4XX: init 0xFFFF, reflected 0x1021, no final XOR)."""
    crc = binascii.crc_hqx(data.translate(_REVERSED), 0xFFFF)
    return (_REVERSED[crc & 0xFF] << 8) | _REVERSED[crc >> 8]


class PayloadPacker:
    """One message's payload from its fields, as pymavlink's class ``cls`` packs it.

    ``pack(fields)`` takes the values in the order of the class's constructor (``fieldnames``),
    arrays as sequences of their length, char arrays as bytes; it returns the truncated payload."""

    __slots__ = ("msg_id", "crc_extra", "name", "_struct", "_order", "_arrays", "_reorder")

    def __init__(self, cls: Any) -> None:
        self.msg_id: int = cls.id
        self.crc_extra: int = cls.crc_extra
        self.name: str = cls.msgname
        self._struct = struct.Struct(cls.unpacker.format)  # pymavlink's own format: sizes and wire order
        names = list(cls.fieldnames)
        types = dict(zip(names, cls.fieldtypes))
        order = tuple(names.index(name) for name in cls.ordered_fieldnames)
        # array_lengths follows the wire order; char arrays are one bytes value ("10s")
        arrays = tuple(n if n and not types[name].startswith("char") else 0
                       for name, n in zip(cls.ordered_fieldnames, cls.array_lengths))
        self._arrays = arrays if any(arrays) else None
        in_order = order == tuple(range(len(names)))
        self._order = None if in_order and self._arrays is None else order
        # no arrays, another order (HEARTBEAT, SYS_STATUS): one C call reorders
        self._reorder = operator.itemgetter(*order) if self._arrays is None and not in_order else None

    def pack(self, fields: Sequence[Any]) -> bytes:
        """The payload, truncated; ``struct.error`` (or TypeError, IndexError) on what it cannot carry."""
        order = self._order
        if order is None:  # the constructor's order is the wire's, no arrays: most telemetry
            payload: bytes = self._struct.pack(*fields)
        elif self._reorder is not None:
            payload = self._struct.pack(*self._reorder(fields))
        else:
            flat: list[Any] = []
            arrays = self._arrays
            for k, i in enumerate(order):
                n = arrays[k] if arrays is not None else 0
                if n:
                    value = fields[i]
                    if len(value) != n:
                        raise struct.error(f"{self.name}: an array of {len(value)} values, not {n}")
                    flat.extend(value)
                else:
                    flat.append(fields[i])
            payload = self._struct.pack(*flat)
        return payload.rstrip(b"\x00") or payload[:1]


_PACKERS: dict[int, PayloadPacker] = {}


def packer(msg_id: int) -> PayloadPacker:
    """The packer of message ``msg_id`` of the common dialect (made on first use; KeyError if unknown)."""
    found = _PACKERS.get(msg_id)
    if found is None:
        found = _PACKERS[msg_id] = PayloadPacker(mavlink.mavlink_map[msg_id])
    return found


__all__ = ["PayloadPacker", "packer", "x25_crc"]
