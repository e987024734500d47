"""Differential tests: the frames the vehicle packs itself (companion/links/mavlink_pack.py,
``MavlinkWire.frame``) against pymavlink's own packing of the same message — byte for byte, with
the same sequence number, system and component, signed and unsigned — and pymavlink's parser
reading them back to the same values. A wrong byte anywhere (field order, an array, payload
truncation, the checksum or its CRC_EXTRA, the signature) fails these."""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from companion.flight import FlightCore, FlightInputs
from companion.links import mavlink_telemetry as telem
from companion.links.geodesy import GeoOrigin
from companion.links.mavlink_gcs import GcsLink, MavlinkGcs
from companion.links.mavlink_pack import packer, x25_crc
from companion.links.mavlink_telemetry import DEFAULT_RATES_HZ
from companion.links.mavlink_wire import COMPONENT_ID, MavlinkWire, signing_timestamp
from companion.messages import ImuSample, LinkStatus, MocapPose
from companion.params import build_registry
from companion.vehicle import VehicleParams
from tests.fuzzing import examples

C = mavlink
KEY = bytes(range(7, 39))
UNIX_OFFSET_S = 1.8e9

#: What the vehicle sends: the telemetry streams, and the answers (HEARTBEAT, STATUSTEXT with its
#: field named ``id``, PARAM_VALUE, COMMAND_ACK, TIMESYNC, AUTOPILOT_VERSION, MISSION_*).
MESSAGE_IDS = tuple(sorted(set(DEFAULT_RATES_HZ) | {
    C.MAVLINK_MSG_ID_HEARTBEAT, C.MAVLINK_MSG_ID_STATUSTEXT, C.MAVLINK_MSG_ID_PARAM_VALUE,
    C.MAVLINK_MSG_ID_COMMAND_ACK, C.MAVLINK_MSG_ID_TIMESYNC, C.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    C.MAVLINK_MSG_ID_MISSION_ITEM_REACHED, C.MAVLINK_MSG_ID_MISSION_ITEM_INT, C.MAVLINK_MSG_ID_MISSION_COUNT,
    C.MAVLINK_MSG_ID_MESSAGE_INTERVAL}))
_INT_RANGES = {"uint8_t": (0, 0xFF), "int8_t": (-0x80, 0x7F), "uint16_t": (0, 0xFFFF), "int16_t": (-0x8000, 0x7FFF),
               "uint32_t": (0, 0xFFFFFFFF), "int32_t": (-0x80000000, 0x7FFFFFFF),
               "uint64_t": (0, 0xFFFFFFFFFFFFFFFF), "int64_t": (-0x8000000000000000, 0x7FFFFFFFFFFFFFFF)}


def _scalar(kind: str) -> st.SearchStrategy[Any]:
    if kind in ("float", "double"):
        # zeros (truncation), NaN, ±inf, float32 edges and beyond (struct refuses to pack > 3.4e38 as "f")
        return st.one_of(st.just(0.0), st.just(-0.0), st.just(math.nan), st.floats(allow_nan=True, allow_infinity=True),
                         st.floats(-4e38, 4e38), st.integers(-3, 3))
    lo, hi = _INT_RANGES[kind]
    # mostly zero or in range; sometimes one past either end (pymavlink's struct refuses it: so must ours)
    return st.one_of(st.just(0), st.integers(lo, hi), st.sampled_from((lo - 1, hi + 1, lo, hi)))


def _field(cls: Any, name: str, kind: str) -> st.SearchStrategy[Any]:
    n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
    if kind.startswith("char"):
        return st.binary(max_size=n + 2)  # longer than the field: struct cuts it, as pymavlink's does
    if n:
        base = kind.split("[")[0]
        return st.lists(_scalar(base), min_size=n, max_size=n)
    return _scalar(kind)


@st.composite
def messages(draw: st.DrawFn) -> tuple[Any, list[Any]]:
    cls = C.mavlink_map[draw(st.sampled_from(MESSAGE_IDS))]
    return cls, [draw(_field(cls, name, kind)) for name, kind in zip(cls.fieldnames, cls.fieldtypes)]


def _pymavlink(system_id: int = 1, key: bytes | None = None, link_id: int = 0, timestamp: int = 0) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=COMPONENT_ID)
    if key is not None:
        s = mav.signing
        s.secret_key, s.sign_outgoing, s.link_id, s.timestamp = key, True, link_id, timestamp
    return mav


def _reference(mav: mavlink.MAVLink, cls: Any, fields: list[Any]) -> bytes | type:
    """pymavlink's frame of the message (advancing its sequence as a link does), or the exception it raises."""
    try:
        frame: bytes = cls(*fields).pack(mav)
    except (struct.error, OverflowError, TypeError) as exc:
        return type(exc)
    mav.seq = (mav.seq + 1) & 0xFF
    return frame


def _ours(wire: MavlinkWire, cls: Any, fields: list[Any]) -> bytes | type:
    try:
        payload = packer(cls.id).pack(fields)
    except (struct.error, OverflowError, TypeError) as exc:
        return type(exc)
    return wire.frame(cls.id, cls.crc_extra, payload)


def _same_values(a: Any, b: Any) -> bool:
    """Equal field values, NaN equal to NaN (both came through float32)."""
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same_values(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return bool(a == b)


def _assert_parsed_alike(ours: bytes, reference: bytes, key: bytes | None = None) -> None:
    parsers = []
    for _ in range(2):
        parser = mavlink.MAVLink(None)
        if key is not None:
            parser.signing.secret_key = key  # pymavlink then checks each signature
        parsers.append(parser)
    [mine] = parsers[0].parse_buffer(ours)
    [theirs] = parsers[1].parse_buffer(reference)
    assert mine.get_type() == theirs.get_type() != "BAD_DATA"
    assert mine.get_seq() == theirs.get_seq() and mine.get_srcSystem() == theirs.get_srcSystem()
    assert mine.get_signed() == (key is not None) and mine.get_crc() == theirs.get_crc()
    for name in mine.get_fieldnames():
        assert _same_values(getattr(mine, name), getattr(theirs, name)), name


def test_the_checksum_is_pymavlinks_x25() -> None:
    data = bytes(range(256)) * 3
    for n in (0, 1, 2, 9, 40, 255, len(data)):
        assert x25_crc(data[:n]) == mavlink.x25crc(data[:n]).crc


@settings(max_examples=examples(1000), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=300))
def test_the_checksum_agrees_with_pymavlink_on_any_bytes(data: bytes) -> None:
    assert x25_crc(data) == mavlink.x25crc(data).crc


@settings(max_examples=examples(2000), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(batch=st.lists(messages(), min_size=1, max_size=4), system_id=st.integers(1, 255), seq=st.integers(0, 255))
def test_unsigned_frames_are_pymavlinks_byte_for_byte(batch: list[tuple[Any, list[Any]]], system_id: int,
                                                      seq: int) -> None:
    wire, mav = MavlinkWire(system_id), _pymavlink(system_id)
    wire.seq = mav.seq = seq
    for cls, fields in batch:
        ours, reference = _ours(wire, cls, fields), _reference(mav, cls, fields)
        assert ours == reference, cls.msgname  # the same frame, or the same refusal
        if isinstance(ours, bytes):
            assert isinstance(reference, bytes)
            _assert_parsed_alike(ours, reference)
        else:  # refused: the link's sequence stays where pymavlink's stays
            assert wire.seq == mav.seq


@settings(max_examples=examples(800), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(batch=st.lists(messages(), min_size=1, max_size=4), link_id=st.integers(0, 255),
       now=st.floats(0.0, 1e6), received=st.integers(0, 2**40))
def test_signed_frames_are_pymavlinks_byte_for_byte(batch: list[tuple[Any, list[Any]]], link_id: int, now: float,
                                                    received: int) -> None:
    wire = MavlinkWire(1, signing_key=KEY, signing_link_id=link_id, unix_offset_s=UNIX_OFFSET_S)
    wire._sign_ts = received  # the newest timestamp a ground station signed with (authenticate)
    wire.tick(now)
    mav = _pymavlink(1, KEY, link_id, max(received, signing_timestamp(now + UNIX_OFFSET_S)))
    for cls, fields in batch:
        ours, reference = _ours(wire, cls, fields), _reference(mav, cls, fields)
        assert ours == reference, cls.msgname
        if isinstance(ours, bytes):
            assert isinstance(reference, bytes)
            _assert_parsed_alike(ours, reference, key=KEY)


def test_edge_payloads_match_pymavlink() -> None:
    """Named cases the property may draw rarely: every byte zero (one byte stays), trailing zeros
    cut inside an extension field, NaN, a char field of exactly its length, a 255-byte payload."""
    cases = [
        (C.MAVLink_attitude_message, [0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        (C.MAVLink_attitude_quaternion_message, [5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0]]),
        (C.MAVLink_attitude_quaternion_message, [5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0, 1.0, 0.0, 0.0]]),
        (C.MAVLink_odometry_message, [9, C.MAV_FRAME_LOCAL_NED, C.MAV_FRAME_BODY_FRD, 1.0, math.nan, -2.0,
                                      [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [math.nan] + [0.0] * 20,
                                      [math.nan] + [0.0] * 20, 0, C.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100]),
        (C.MAVLink_sys_status_message, [1, 1, 1, 0, 12000, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
        (C.MAVLink_named_value_float_message, [3, b"FOLD_DEG", 35.0]),
        (C.MAVLink_named_value_float_message, [3, b"0123456789", 0.0]),
        (C.MAVLink_actuator_output_status_message, [2**64 - 1, 0b111111, [math.inf, -1.0] + [0.0] * 30]),
        (C.MAVLink_heartbeat_message, [2, 12, 0, 0, 3, 3]),
        (C.MAVLink_statustext_message, [4, b"x" * 50, 7, 2]),
        (C.MAVLink_statustext_message, [4, b"", 0, 0]),
    ]
    wire, mav = MavlinkWire(1), _pymavlink(1)
    signed = MavlinkWire(1, signing_key=KEY, signing_link_id=3, unix_offset_s=UNIX_OFFSET_S)
    signed.tick(10.0)
    signed_mav = _pymavlink(1, KEY, 3, signing_timestamp(10.0 + UNIX_OFFSET_S))
    for cls, fields in cases:
        ours, reference = _ours(wire, cls, fields), _reference(mav, cls, fields)
        assert isinstance(ours, bytes) and ours == reference, cls.msgname
        _assert_parsed_alike(ours, reference)
        ours, reference = _ours(signed, cls, fields), _reference(signed_mav, cls, fields)
        assert isinstance(ours, bytes) and ours == reference, cls.msgname
        _assert_parsed_alike(ours, reference, key=KEY)


def test_emit_frames_a_pymavlink_message_in_the_links_sequence() -> None:
    """``emit`` (the answers) and ``emit_payload`` (the streams) number one sequence and sign alike."""
    wire = MavlinkWire(1, signing_key=KEY, signing_link_id=4, unix_offset_s=UNIX_OFFSET_S)
    wire.tick(1.0)
    mav = _pymavlink(1, KEY, 4, signing_timestamp(1.0 + UNIX_OFFSET_S))
    hb = [2, 12, 0, 0, 3, 3]
    att = [7, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0]
    wire.emit(C.MAVLink_heartbeat_message(*hb))
    wire.emit_payload(C.MAVLINK_MSG_ID_ATTITUDE, C.MAVLink_attitude_message.crc_extra, packer(30).pack(att))
    wire.emit(C.MAVLink_statustext_message(6, b"hello", 9, 0))  # a field named id: not the message id
    expected = [_reference(mav, C.MAVLink_heartbeat_message, hb), _reference(mav, C.MAVLink_attitude_message, att),
                _reference(mav, C.MAVLink_statustext_message, [6, b"hello", 9, 0])]
    assert wire.take() == expected
    assert wire.stats.frames_out == 3 and wire.stats.bytes_out == sum(len(f) for f in expected if isinstance(f, bytes))


def test_the_signing_timestamp_wraps_as_pymavlinks() -> None:
    """Past 2**48 (a clock set absurdly far ahead) the 6 bytes keep the low bits, as pymavlink's; no error."""
    wire = MavlinkWire(1, signing_key=KEY, unix_offset_s=1e12)
    wire.tick(0.0)
    ts = signing_timestamp(1e12)
    assert ts >= 2**48
    frame = _ours(wire, C.MAVLink_heartbeat_message, [2, 12, 0, 0, 3, 3])
    assert frame == _reference(_pymavlink(1, KEY, 0, ts), C.MAVLink_heartbeat_message, [2, 12, 0, 0, 3, 3])


# --- what a link sends: every stream against pymavlink's encoding of the same telemetry ------------

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)


def _vehicle() -> tuple[FlightCore, MavlinkGcs, list[GcsLink]]:
    core = FlightCore(VehicleParams())
    gcs = MavlinkGcs(build_registry(core.settings), origin=ORIGIN)
    links = [gcs.link("a", unix_offset_s=UNIX_OFFSET_S),
             gcs.link("b", signing_key=KEY, signing_link_id=2, unix_offset_s=UNIX_OFFSET_S)]
    return core, gcs, links


def _step(core: FlightCore, k: int) -> Any:
    t = k * 0.0025
    mocap = (MocapPose(t - 0.01, (0.3, -0.2, 0.05), (0.9659258, 0.0, 0.0, 0.2588190)),) if k % 4 == 0 else ()
    imu = (ImuSample(t, (0.0, 0.0, 9.80665), (0.0, 0.0, 0.01)),)
    return core.step(t, FlightInputs(mocap, imu, LinkStatus(0.0, False, 12.4, None, 0.0, True)))


def _expected(link: GcsLink, gcs: MavlinkGcs, now: float, telemetry: Any, frame: bytes) -> bytes | None:
    """pymavlink's frame of the stream ``frame`` carries, made from the same telemetry with the same
    sequence number (and signature block): None for a message that is not one of the shared streams."""
    [msg] = mavlink.MAVLink(None).parse_buffer(frame)
    mid = msg.get_msgId()
    if mid not in telem.SHARED_PAYLOADS and mid != C.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
        return None
    ms = link.boot_ms(now)
    if mid == C.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
        [ref] = [m for m in telem.fold_messages(ms, telemetry) if m.name == msg.name]
    else:
        ref = telem.telemetry_message(mid, telemetry, telem.StreamContext(now, ms, UNIX_OFFSET_S, gcs.home_w_m,
                                                                         gcs.origin))
    signed = link.signing_key is not None
    mav = _pymavlink(1, link.signing_key, frame[-13], int.from_bytes(frame[-12:-6], "little")) if signed \
        else _pymavlink(1)
    mav.seq = msg.get_seq()
    return bytes(ref.pack(mav))


def test_every_stream_a_link_sends_is_pymavlinks_frame_of_the_same_telemetry() -> None:
    """Three links, one signed, 3 s of a converged vehicle: each telemetry frame is the one pymavlink
    packs from ``telemetry_message`` — though a payload is packed once for the links that share it."""
    core, gcs, links = _vehicle()
    links.append(gcs.link("c", unix_offset_s=UNIX_OFFSET_S))
    links[2].boot_ms(-0.1)  # c's boot time is 100 ms ahead of a's and b's: a payload of theirs is not c's
    seen: dict[str, set[int]] = {link.name: set() for link in links}
    for k in range(1200):
        out = _step(core, k)
        gcs.observe(out.telemetry, core)
        now = k * 0.0025
        for link in links:
            for frame in link.service(now, out.telemetry, out.events, core):
                expected = _expected(link, gcs, now, out.telemetry, frame)
                if expected is not None:
                    assert frame == expected
                    seen[link.name].add(frame[7] | frame[8] << 8 | frame[9] << 16)
    assert out.telemetry.estimate.converged and gcs.home_w_m is not None
    shared = {mid for mid in telem.SHARED_PAYLOADS if links[0].streams.interval_us(mid) > 0}
    assert seen["a"] == seen["b"] == seen["c"] == shared | {C.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT}  # HOME, GPI too
    assert all(link.stats.unencodable == 0 for link in links)


_ODD = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e3, 1e3), st.just(math.nan),
                 st.just(1e30), st.just(0.0))
_VEC = st.tuples(_ODD, _ODD, _ODD)


@settings(max_examples=examples(300), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(position=_VEC, velocity=_VEC, rate=_VEC, quat=st.tuples(_ODD, _ODD, _ODD, _ODD), fold=_ODD,
       battery=_ODD, remaining=st.one_of(_ODD, st.floats(0.0, 1.0)), home=st.one_of(st.none(), _VEC))
def test_odd_telemetry_is_sent_as_pymavlink_would_or_counted(position, velocity, rate, quat, fold, battery, remaining,
                                                             home) -> None:
    """NaN, inf and huge values: each stream is pymavlink's frame of the same values, or — where
    encoding them fails (an int field from NaN, a float past float32) — not sent and counted."""
    core, gcs, links = _vehicle()
    out = _step(core, 0)
    t = out.telemetry
    est = dataclasses.replace(t.estimate, position_w_m=position, velocity_w_m_s=velocity, rate_b_rad_s=rate,
                              attitude_wxyz=quat, converged=True)
    t = dataclasses.replace(t, estimate=est, fold_rad=fold, fold_command_rad=fold, battery_v=battery,
                            battery_remaining=remaining)
    gcs.home_w_m = home
    for link in links:
        frames = link.service(0.0, t, (), core)  # the first service: every stream is due
        sent = set()
        all_sent = {frame[7] | frame[8] << 8 | frame[9] << 16 for frame in frames}
        for frame in frames:
            expected = _expected(link, gcs, 0.0, t, frame)
            if expected is not None:
                assert frame == expected
                sent.add(frame[7] | frame[8] << 8 | frame[9] << 16)
        refused = 0
        for mid in telem.SHARED_PAYLOADS | {C.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT}:
            if link.streams.interval_us(mid) <= 0:
                continue
            try:  # what pymavlink makes of the same values
                if mid == C.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
                    [m.pack(_pymavlink()) for m in telem.fold_messages(0, t)]
                    ok = True
                else:
                    msg = telem.telemetry_message(mid, t, telem.StreamContext(0.0, 0, UNIX_OFFSET_S, home, ORIGIN))
                    ok = msg is not None and bool(msg.pack(_pymavlink()))
                    if msg is None:
                        continue
            except (struct.error, ValueError, OverflowError):
                ok = False
            assert (mid in sent) == ok, mid
            refused += not ok
        # SYS_STATUS is the link's own (its counters): a battery voltage below 0 V cannot be carried either
        assert link.stats.unencodable == refused + (C.MAVLINK_MSG_ID_SYS_STATUS not in all_sent)
