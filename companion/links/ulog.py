"""PX4's ULog file format, sans-IO: bytes for a header, formats, subscriptions, data, text; and a reader.

The format (https://docs.px4.io/main/en/dev_log/ulog_file_format.html): a 16-byte header (magic
``ULog`` 0x01 0x12 0x35, version 1, start time in µs), then messages of ``uint16 size, uint8 type,
payload``: the definitions section (``B`` flag bits — first —, ``F`` formats ``name:type field;…``,
``I`` information, ``P`` parameters), then the data section (``A`` subscribe a format under a
message id, ``D`` data = ``uint16 msg_id`` + the fields packed little-endian without padding, the
first field always ``uint64_t timestamp`` in µs; ``L`` logged text with a level and a timestamp;
``S`` sync). pyulog, PlotJuggler and PX4 Flight Review read it.

``UlogEncoder`` turns topic definitions and values into those bytes (the file writer is
companion/daemon/logs.py ``UlogFlightWriter``); ``read_ulog`` reads a file back into columns per
topic (for ``mq-sim plot``; tests read it with pyulog too). No I/O here beyond the reader's bytes.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import struct
from dataclasses import dataclass

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
SYNC = bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))
_TYPES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
          "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?", "char": "c"}
#: Logged-text levels: ASCII '0' (emergency) … '7' (debug), as syslog and MAV_SEVERITY.
LEVELS = {"emergency": b"0", "alert": b"1", "critical": b"2", "error": b"3", "warning": b"4", "notice": b"5",
          "info": b"6", "debug": b"7"}


class UlogError(ValueError):
    """A definition or a file that is not valid ULog (says what and where)."""


@dataclass(frozen=True, slots=True)
class Topic:
    """One ULog format: its name and its fields as (type, name[, array length]) after the timestamp."""

    name: str
    fields: tuple[tuple[str, str, int], ...]  # (ULog type, field name, array length; 0 = scalar)

    @classmethod
    def of(cls, name: str, spec: str) -> "Topic":
        """From ``"float x;float[4] q;uint8_t mode"`` (the timestamp is implied and comes first)."""
        fields = []
        for part in filter(None, (p.strip() for p in spec.split(";"))):
            kind, _, field = part.partition(" ")
            length = 0
            if "[" in kind:
                kind, _, n = kind.partition("[")
                length = int(n.rstrip("]"))
            if kind not in _TYPES or not field.isidentifier():
                raise UlogError(f"topic {name}: bad field {part!r}")
            fields.append((kind, field, length))
        return cls(name, tuple(fields))

    def format_text(self) -> str:
        parts = ["uint64_t timestamp"] + [f"{k}[{n}] {f}" if n else f"{k} {f}" for k, f, n in self.fields]
        return f"{self.name}:" + ";".join(parts) + ";"

    def struct(self) -> struct.Struct:
        return struct.Struct("<Q" + "".join(f"{n}{_TYPES[k]}" if n else _TYPES[k] for k, _, n in self.fields))


def _message(kind: bytes, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise UlogError(f"a ULog message holds at most 65535 bytes, got {len(payload)}")
    return struct.pack("<HB", len(payload), kind[0]) + payload


class UlogEncoder:
    """The bytes of one ULog file, piece by piece: ``start`` (header and definitions), then ``data``
    and ``text`` per tick. Topics are subscribed in the order given, message ids 0, 1, …"""

    def __init__(self, topics: tuple[Topic, ...]) -> None:
        self.topics = topics
        self._packers = {t.name: (i, t.struct()) for i, t in enumerate(topics)}

    def start(self, time_us: int, info: Mapping[str, str] | None = None,
              params: Mapping[str, float | int] | None = None) -> bytes:
        info, params = info or {}, params or {}
        out = [MAGIC + bytes((VERSION,)) + struct.pack("<Q", time_us),
               _message(b"B", bytes(16) + bytes(24))]  # flag bits: nothing incompatible, no appended data
        for topic in self.topics:
            out.append(_message(b"F", topic.format_text().encode("ascii")))
        for key, value in info.items():
            data = value.encode("utf-8")
            k = f"char[{len(data)}] {key}".encode("ascii")
            out.append(_message(b"I", bytes((len(k),)) + k + data))
        for key, number in params.items():
            if isinstance(number, int) and not isinstance(number, bool):
                k, data = f"int32_t {key}".encode("ascii"), struct.pack("<i", number)
            else:
                k, data = f"float {key}".encode("ascii"), struct.pack("<f", float(number))
            out.append(_message(b"P", bytes((len(k),)) + k + data))
        for i, topic in enumerate(self.topics):
            out.append(_message(b"A", struct.pack("<BH", 0, i) + topic.name.encode("ascii")))
        return b"".join(out)

    def data(self, name: str, time_us: int, values: tuple[float | tuple[float, ...], ...]) -> bytes:
        """One sample of topic ``name``; an array field is given as a tuple in its place."""
        msg_id, packer = self._packers[name]
        flat: list[float] = []
        for v in values:
            if isinstance(v, tuple):
                flat.extend(v)
            else:
                flat.append(v)
        return _message(b"D", struct.pack("<H", msg_id) + packer.pack(time_us, *flat))

    def packer(self, names: tuple[str, ...]) -> "DataPacker":
        """One precompiled ``struct.Struct`` for a data message of each of ``names``, back to back
        (a writer's per-tick set: one ``pack`` call instead of one call, a flatten and two joins per
        message)."""
        return DataPacker(self, names)

    @staticmethod
    def text(level: str, time_us: int, text: str) -> bytes:
        return _message(b"L", LEVELS.get(level, b"6") + struct.pack("<Q", time_us) + text.encode("utf-8", "replace"))

    @staticmethod
    def sync() -> bytes:
        return _message(b"S", SYNC)


class DataPacker:
    """Data messages of several topics packed by one ``struct.Struct``: each message is its 5-byte
    header (``uint16 size, uint8 'D', uint16 msg_id``, the constant ``headers[k]``, packed as ``5s``)
    then the timestamp and the topic's fields, scalars and array elements flattened in order. So
    ``struct.pack(headers[0], t, *fields0, headers[1], t, *fields1, …)`` gives the same bytes as
    ``UlogEncoder.data`` of each topic, joined (tests/test_ulog.py checks it byte for byte)."""

    def __init__(self, encoder: UlogEncoder, names: tuple[str, ...]) -> None:
        fmt, headers = "<", []
        for name in names:
            msg_id, packer = encoder._packers[name]
            size = 2 + packer.size  # msg_id + timestamp and fields
            if size > 0xFFFF:
                raise UlogError(f"topic {name}: a ULog message holds at most 65535 bytes, got {size}")
            headers.append(struct.pack("<HBH", size, ord("D"), msg_id))
            fmt += "5s" + packer.format[1:]  # the topic's struct without its '<'
        self.names = names
        self.headers: tuple[bytes, ...] = tuple(headers)
        self.struct = struct.Struct(fmt)


def read_ulog(data: bytes) -> tuple[dict[str, dict[str, list[Any]]], list[tuple[int, str, str]], dict[str, str]]:
    """({topic: {field: values}}, [(timestamp_us, level, text)], info) of a ULog file's bytes.

    Array fields come as ``name[0]``, ``name[1]``, … (pyulog's naming). A file cut short by a crash
    ends on a whole message (the writer's flush guarantee); a torn last message is ignored."""
    if data[:7] != MAGIC:
        raise UlogError("not a ULog file (no ULog magic)")
    formats: dict[str, tuple[list[str], struct.Struct]] = {}
    subscribed: dict[int, str] = {}
    columns: dict[str, dict[str, list[Any]]] = {}  # values as struct unpacks them (numbers, bools, bytes)
    texts: list[tuple[int, str, str]] = []
    info: dict[str, str] = {}
    levels = {v: k for k, v in LEVELS.items()}
    i = 16
    while i + 3 <= len(data):
        size, kind = struct.unpack_from("<HB", data, i)
        payload = data[i + 3:i + 3 + size]
        if len(payload) < size:
            break
        i += 3 + size
        if kind == ord("F"):
            name, _, spec = payload.decode("ascii").partition(":")
            names, codes = [], "<"
            for part in filter(None, spec.split(";")):
                t, _, f = part.partition(" ")
                n = 0
                if "[" in t:
                    t, _, rest = t.partition("[")
                    n = int(rest.rstrip("]"))
                codes += f"{n}{_TYPES[t]}" if n else _TYPES[t]
                names += [f"{f}[{k}]" for k in range(n)] if n else [f]
            formats[name] = (names, struct.Struct(codes))
        elif kind == ord("I"):
            klen = payload[0]
            key = payload[1:1 + klen].decode("ascii").partition(" ")[2]
            info[key] = payload[1 + klen:].decode("utf-8", "replace")
        elif kind == ord("A"):
            msg_id = struct.unpack_from("<H", payload, 1)[0]
            subscribed[msg_id] = payload[3:].decode("ascii")
            names, _ = formats[subscribed[msg_id]]
            columns.setdefault(subscribed[msg_id], {n: [] for n in names})
        elif kind == ord("D"):
            topic = subscribed.get(struct.unpack_from("<H", payload, 0)[0])
            if topic is None:
                continue
            names, packer = formats[topic]
            cols = columns[topic]
            for field, v in zip(names, packer.unpack_from(payload, 2)):
                cols[field].append(v)
        elif kind == ord("L"):
            texts.append((struct.unpack_from("<Q", payload, 1)[0], levels.get(payload[:1], "info"),
                          payload[9:].decode("utf-8", "replace")))
    return columns, texts, info


__all__ = ["LEVELS", "MAGIC", "DataPacker", "Topic", "UlogEncoder", "UlogError", "read_ulog"]
