"""MAVLink 2 on the wire, sans-IO: framing, message signing and the counters of one link.

``MavlinkWire`` is one endpoint's bytes: ``frames(buf)`` finds the well-formed frames in a
datagram and yields each message with what its signature says (``authenticate``);
``permitted`` applies the signing policy; ``emit`` packs an outgoing message (signed when the
link has a key) into the queue that ``take`` empties. No sockets, no clock, no vehicle: the
caller passes ``now`` (``tick``). Nothing raises on any input bytes: what is bad is counted
(``LinkStats``) and dropped. The codec is pymavlink's generated dialect
``pymavlink.dialects.v20.common`` (never ``mavutil``).

Outgoing frames are framed here (``emit_payload``: header, sequence number, checksum with the
message's CRC_EXTRA, signature) from a payload packed once for every link
(companion/links/mavlink_pack.py); ``emit`` takes a pymavlink message (the answers, a few a
second) and frames its payload the same way, so one link's frames share one sequence and one
signing clock. tests/test_mavlink_pack.py holds every frame to pymavlink's own.

Signing (https://mavlink.io/en/guide/message_signing.html): per link, from a 32-byte key.
An outgoing frame is signed as pymavlink signs (``MAVLink_message.sign_packet``): incompat flag
1, then the link id, a 6-byte timestamp that goes up by one every frame and never falls behind
the link's clock, and the first 6 bytes of SHA-256(key + frame + link id + timestamp).
Incoming signatures are checked here, not by pymavlink's ``decode``: pymavlink records a
stream's timestamp *before* it checks the signature (``check_signature``), so one forged frame
with a far-future timestamp would lock the real ground station out as "replayed". Here a
timestamp is recorded only for a frame whose signature is good. On a signed link, unsigned
frames are accepted only for reading (HEARTBEAT, parameter reads, MAV_CMD_REQUEST_MESSAGE), so
a tool without the key still sees telemetry; commands, parameter sets and setpoints must be
signed, and are rejected and counted otherwise (unsigned, bad signature, replayed).
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass, fields
from typing import Iterator, cast

from pymavlink.dialects.v20 import common as mavlink

from companion.links.mavlink_pack import x25_crc

COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1: MAVSDK only finds an autopilot on component 1
MAX_QUEUE = 2000  # frames queued for one link at most (older ones are dropped, counted)

#: Messages a tool without the key may send on a signed link: reading only.
UNSIGNED_READ_MESSAGES = frozenset((mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
                                    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mavlink.MAVLINK_MSG_ID_TIMESYNC))
UNSIGNED_READ_COMMANDS = frozenset((mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
                                    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES))

# Signing timestamps: units of 10 µs since 2015-01-01 00:00:00 UTC (message_signing.html).
SIGNING_EPOCH_UNIX_S = 1420070400.0
REPLAY_WINDOW = 6_000_000  # a new stream's first timestamp may be at most one minute behind ours
MAX_SIGNING_STREAMS = 256  # streams whose last timestamp is remembered (a flood of made-up ones resets them)

_V1, _V2 = 0xFE, 0xFD
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_SIG_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_TIMESTAMP_MASK = (1 << 48) - 1  # a signature's timestamp is 6 bytes (pymavlink keeps the low 6 of 8)
_BYTE = [bytes((i,)) for i in range(256)]
_HEADER = struct.Struct("<BBBBBBBHB")  # magic, length, incompat and compat flags, seq, system, component, id (3 bytes)
_CRC = struct.Struct("<H")


def load_signing_key(path: str) -> bytes:
    """A 32-byte signing key from a file: 64 hex digits (one line) or 32 raw bytes.

    Raises ValueError (what and where) on anything else; OSError if unreadable.
    """
    with open(path, "rb") as f:
        data = f.read(4096)
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise ValueError(f"{path}: a signing key must be 64 hex digits or 32 raw bytes, got {len(data)} bytes")


def signing_timestamp(unix_s: float) -> int:
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


@dataclass(slots=True)
class LinkStats:
    """Counters of one link since it opened."""

    datagrams_in: int = 0
    bytes_in: int = 0
    frames_in: int = 0  # well-formed frames (CRC good), before signing checks
    bad_frames: int = 0  # runs of bytes that were no well-formed frame
    unknown_messages: int = 0  # ids outside the common dialect (no CRC to check them by)
    unsigned_rejected: int = 0  # on a signed link: an unsigned frame that needed a signature
    bad_signature: int = 0  # signed with another key, or altered
    replayed: int = 0  # good signature, old timestamp
    unsigned_accepted: int = 0  # on a signed link: unsigned reads (HEARTBEAT, parameter reads)
    not_for_us: int = 0  # addressed to another system or component
    ignored: int = 0  # well-formed messages this vehicle does not act on
    rejected_values: int = 0  # messages with values out of range or not finite
    commands: int = 0
    commands_accepted: int = 0
    commands_refused: int = 0
    param_sets: int = 0
    param_sets_refused: int = 0
    setpoints: int = 0
    frames_out: int = 0
    bytes_out: int = 0
    queue_dropped: int = 0
    unencodable: int = 0  # telemetry messages not sent: a value their fields cannot carry (NaN in an int, …)

    def summary(self) -> str:
        return " ".join(f"{f.name}={getattr(self, f.name)}" for f in fields(self))


def _frame_end(buf: bytes, i: int) -> tuple[int, int] | None:
    """(end, incompat flags) of the frame that would start at ``buf[i]`` (a magic byte), or None if
    its header cannot be one (unknown incompat flags) or it runs past the buffer."""
    if buf[i] == _V2:
        flags = buf[i + 2]
        if flags & ~_SIGNED:
            return None
        end = i + buf[i + 1] + 12 + (_SIG_LEN if flags & _SIGNED else 0)
    else:
        flags = 0
        end = i + buf[i + 1] + 8
    return (end, flags) if end <= len(buf) else None


class MavlinkWire:
    """One endpoint's frames: its parser, its sequence numbers and signing state, its counters and queue."""

    def __init__(self, system_id: int, *, signing_key: bytes | None = None, signing_link_id: int = 0,
                 unix_offset_s: float = 0.0, stats: LinkStats | None = None) -> None:
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("a signing key is 32 bytes")
        if not 0 <= signing_link_id <= 255:
            raise ValueError("signing_link_id must be 0..255")
        self.system_id = system_id
        self.stats = stats if stats is not None else LinkStats()
        self._rx = mavlink.MAVLink(file=None)  # never given the key: signatures are checked here
        self._payloads = mavlink.MAVLink(file=None)  # packs an answer's payload (``emit``); never signs
        self.signing_key = signing_key
        self.signing_link_id = signing_link_id
        self.seq = 0  # the next outgoing frame's sequence number
        self._flags = _SIGNED if signing_key is not None else 0  # an outgoing frame's incompat flags
        self.unix_offset_s = unix_offset_s  # daemon clock → Unix time, for signing timestamps
        self._sign_ts = 0
        self._tx_ts = 0  # the next outgoing signature's timestamp
        self._streams_ts: dict[tuple[int, int, int], int] = {}
        self._queue: list[bytes] = []

    # --- time -----------------------------------------------------------------------------

    def tick(self, now: float) -> None:
        """Advance the signing clock to ``now`` (never backwards)."""
        if self.signing_key is None:
            return  # the signing clock serves signatures only
        ts = signing_timestamp(now + self.unix_offset_s)
        if ts > self._sign_ts:
            self._sign_ts = ts
        if self._tx_ts < self._sign_ts:
            self._tx_ts = self._sign_ts

    # --- sending ----------------------------------------------------------------------------

    def frame(self, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
        """The next frame of this link around ``payload`` (already truncated), signed when the link has a key."""
        seq = self.seq
        self.seq = (seq + 1) & 0xFF
        body = _HEADER.pack(_V2, len(payload), self._flags, 0, seq, self.system_id, COMPONENT_ID, msg_id & 0xFFFF,
                            msg_id >> 16) + payload
        frame = body + _CRC.pack(x25_crc(body[1:] + _BYTE[crc_extra]))  # the checksum skips the magic
        key = self.signing_key
        if key is not None:
            ts = self._tx_ts
            self._tx_ts = ts + 1
            frame += _BYTE[self.signing_link_id] + (ts & _TIMESTAMP_MASK).to_bytes(6, "little")
            frame += hashlib.sha256(key + frame).digest()[:6]
        stats = self.stats
        stats.frames_out += 1
        stats.bytes_out += len(frame)
        return frame

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        """The next frame of this link carrying ``msg`` (its payload as pymavlink packs it)."""
        msg.pack(self._payloads)
        return self.frame(msg.get_msgId(), msg.crc_extra, cast(bytes, msg.get_payload()))  # msg.id: a field of some

    def emit_payload(self, msg_id: int, crc_extra: int, payload: bytes) -> None:
        """Frame ``payload`` into the queue (the oldest frame dropped, counted, when it is full)."""
        if len(self._queue) >= MAX_QUEUE:
            self._queue.pop(0)
            self.stats.queue_dropped += 1
        self._queue.append(self.frame(msg_id, crc_extra, payload))

    def emit(self, msg: mavlink.MAVLink_message) -> None:
        """Pack ``msg`` into the queue (the oldest frame dropped, counted, when it is full)."""
        msg.pack(self._payloads)
        self.emit_payload(msg.get_msgId(), msg.crc_extra, cast(bytes, msg.get_payload()))

    def take(self) -> list[bytes]:
        out, self._queue = self._queue, []
        return out

    # --- receiving ------------------------------------------------------------------------

    def frames(self, buf: bytes) -> Iterator[tuple[mavlink.MAVLink_message, bool | None]]:
        """(message, authenticated) for each well-formed frame; counts the rest."""
        size, i, bad_run = len(buf), 0, False
        while i < size:
            if buf[i] != _V2 and buf[i] != _V1:
                bad_run, i = True, i + 1
                continue
            if size - i < 3:
                break
            found = _frame_end(buf, i)
            msg = self._decode(buf[i:found[0]]) if found is not None else None
            if msg is None or found is None:
                bad_run, i = True, i + 1
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):
                self.stats.unknown_messages += 1
                i += 1
                continue
            if bad_run:
                self.stats.bad_frames += 1
                bad_run = False
            self.stats.frames_in += 1
            end, flags = found
            yield msg, self.authenticate(buf[i:end], flags, msg)
            i = end
        if bad_run or i < size:
            self.stats.bad_frames += 1

    def _decode(self, frame: bytes) -> mavlink.MAVLink_message | None:
        try:
            return self._rx.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - MAVError, and others on odd bytes
            return None

    def authenticate(self, frame: bytes, flags: int, msg: mavlink.MAVLink_message) -> bool | None:
        """True: signed with our key, fresh; None: unsigned (or the link is unsigned); False: rejected."""
        key = self.signing_key
        if key is None or not flags & _SIGNED:
            return None
        link_id = frame[-13]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        digest = hashlib.sha256(key + frame[:-6]).digest()[:6]
        if digest != frame[-6:]:
            self.stats.bad_signature += 1
            return False
        stream = (link_id, msg.get_srcSystem(), msg.get_srcComponent())
        last = self._streams_ts.get(stream)
        if (last is not None and timestamp <= last) or (last is None and timestamp + REPLAY_WINDOW < self._sign_ts):
            self.stats.replayed += 1
            return False
        if len(self._streams_ts) > MAX_SIGNING_STREAMS and stream not in self._streams_ts:
            self._streams_ts.clear()  # bounded: a flood of made-up streams costs their history, not memory
        self._streams_ts[stream] = timestamp
        if timestamp > self._sign_ts:
            self._sign_ts = timestamp
        return True

    def permitted(self, msg: mavlink.MAVLink_message, auth: bool | None) -> bool:
        """Signing policy: on a signed link only reads may come unsigned."""
        if self.signing_key is None or auth is True:
            return True
        if auth is False:
            return False  # counted as bad signature or replay already
        mid = msg.get_msgId()
        if mid in UNSIGNED_READ_MESSAGES or (mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG
                                             and msg.command in UNSIGNED_READ_COMMANDS):
            self.stats.unsigned_accepted += 1
            return True
        self.stats.unsigned_rejected += 1
        return False

    def trusted(self, auth: bool | None) -> bool:
        """Whether a permitted frame comes from a ground station that may command us."""
        return self.signing_key is None or auth is True

    def echoed(self, msg: mavlink.MAVLink_message) -> bool:
        """One of our own frames come back (counted as ignored)."""
        if msg.get_srcSystem() == self.system_id and msg.get_srcComponent() == COMPONENT_ID:
            self.stats.ignored += 1
            return True
        return False


__all__ = ["COMPONENT_ID", "LinkStats", "MAX_QUEUE", "MavlinkWire", "REPLAY_WINDOW", "SIGNING_EPOCH_UNIX_S",
           "UNSIGNED_READ_COMMANDS", "UNSIGNED_READ_MESSAGES", "load_signing_key", "signing_timestamp"]
