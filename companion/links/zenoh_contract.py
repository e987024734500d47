"""The Zenoh contract between a vehicle and its ground stations: key expressions and payloads.

Pure (no sessions, no clock): the daemon's Zenoh shell (``companion/daemon/zenoh_shell.py``)
and the ground station (``groundstation/``) both import this module, and ``deploy/ZENOH.md``
documents it for anyone writing another client.

Key space, one per vehicle (``<prefix>/<vehicle_id>/...``, default prefix ``morphquad``):

=================================  ==========  ====================================================
key                                kind        payload
=================================  ==========  ====================================================
``<p>/<id>/alive``                 liveliness  none: the token exists while the vehicle's session lives
``<p>/<id>/telemetry``             put         ``Telemetry`` at ``telemetry_hz`` (≥ 50 Hz)
``<p>/<id>/events``                put         ``EventMessage`` for every flight-core event
``<p>/<id>/arming``                put         ``ArmingStatus`` at ``ARMING_HZ``: every arming check, pass or reason
``<p>/<id>/info``                  queryable   get → ``VehicleInfo`` (static: geofence, fold range, 3D model)
``<p>/<id>/mission``               queryable   get(``MissionRequest``) → ``MissionReply``
``<p>/<id>/command``               queryable   get(``CommandRequest``) → ``CommandReply``
``<p>/<id>/ground``                put         ``GroundHeartbeat`` from a ground station (keeps the link fresh)
=================================  ==========  ====================================================

Payloads are UTF-8 JSON objects with ``"v": 1`` (``VERSION``). A decoder accepts extra keys
(additions within a version are backward compatible) and refuses a missing or mistyped field,
a non-finite number where one is required, or another version. Every decoder raises exactly
one exception type, ``PayloadError``, naming the message and the field; never anything else,
whatever the bytes. JSON has no NaN or infinity: an unknown value (battery voltage, an estimate
while no controller runs) travels as ``null`` and decodes to NaN, an input never seen (an age)
as ``null`` decoding to +inf.

Additions within version 1: the ``arming`` key (``ArmingStatus``), added after the first. A ground
station that hears no ``arming`` from a vehicle knows its checks only from a refused arm.

Units are SI and in the field names; world frame ENU (z up), body frame FLU, quaternions
(w, x, y, z) rotating body vectors into the world (DESIGN.md §4).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, Callable, Literal, TypeAlias, TypeVar, overload

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

VERSION = 1
DEFAULT_PREFIX = "morphquad"
ENCODING = "application/json"
MAX_PAYLOAD_BYTES = 1 << 20  # a mission file is a few kB; anything near a megabyte is not ours
MAX_MISSION_ID_CHARS = 64  # a mission id: ASCII letters, digits, '-', '_' and '.'
MAX_FILE_NAME_CHARS = 255  # a mission request's file name (a file name on every file system)
_ID_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.")


def mission_id_problem(mission_id: str) -> str | None:
    """Why ``mission_id`` cannot name a mission (None: it can; "" means "the vehicle chooses")."""
    if len(mission_id) > MAX_MISSION_ID_CHARS:
        return f"mission_id: {len(mission_id)} characters; at most {MAX_MISSION_ID_CHARS} (MAX_MISSION_ID_CHARS)"
    if not set(mission_id) <= _ID_CHARS:
        return f"mission_id {mission_id[:40]!r}: ASCII letters, digits, '-', '_' and '.' only"
    return None


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """json.loads' object hook: a key given twice is an error (JSON parsers disagree on which wins)."""
    obj: dict[str, Any] = {}
    for key, value in pairs:
        if key in obj:
            raise _DuplicateKey(key)
        obj[key] = value
    return obj

COMMANDS = ("arm", "disarm", "takeoff", "land", "hold", "pause", "resume", "start", "abort", "kill", "fold",
            "grasp", "release")
"""Command names: ``pause`` is ``hold``; ``abort`` ends the mission and lands; ``start`` starts an
uploaded mission (the newest, or ``mission_id``); ``fold`` needs ``fold_rad``; ``takeoff``
takes ``altitude_m``; ``grasp``/``release`` close/open the motor-base gripper."""

MISSION_RESULTS = ("", "started", "completed", "aborted", "landed", "interrupted")
"""``EventMessage.result``: "" for a plain event; the others end (or start) mission ``mission_id``."""

ARMING_HZ = 4.0
"""How often a vehicle publishes its ``ArmingStatus`` (the panel's preflight checklist)."""

SEVERITIES = ("emergency", "alert", "critical", "error", "warning", "notice", "info", "debug")  # MAV_SEVERITY order


class PayloadError(ValueError):
    """A payload that is not a valid message of this contract; the text names message and field."""


# --------------------------------------------------------------------------- key expressions


def _check_chunk(name: str, value: str) -> str:
    # Zenoh key expressions: chunks separated by '/', no '*', '$', '?', '#' and no empty chunk
    # (zenoh.io "Key expressions" spec). Our own ids are stricter: letters, digits, '-', '_'.
    if not value or not all(c.isalnum() or c in "-_" for c in value) or not value.isascii():
        raise ValueError(f"{name} {value!r}: use letters, digits, '-' and '_' only (it is a Zenoh key chunk)")
    return value


@dataclass(frozen=True, slots=True)
class VehicleKeys:
    """Every key expression of one vehicle."""

    prefix: str
    vehicle_id: str

    def __post_init__(self) -> None:
        for chunk in self.prefix.split("/"):
            _check_chunk("prefix chunk", chunk)
        _check_chunk("vehicle id", self.vehicle_id)

    @property
    def base(self) -> str:
        return f"{self.prefix}/{self.vehicle_id}"

    @property
    def alive(self) -> str:
        return f"{self.base}/alive"

    @property
    def telemetry(self) -> str:
        return f"{self.base}/telemetry"

    @property
    def events(self) -> str:
        return f"{self.base}/events"

    @property
    def info(self) -> str:
        return f"{self.base}/info"

    @property
    def mission(self) -> str:
        return f"{self.base}/mission"

    @property
    def command(self) -> str:
        return f"{self.base}/command"

    @property
    def ground(self) -> str:
        return f"{self.base}/ground"

    @property
    def arming(self) -> str:
        return f"{self.base}/arming"


def fleet_keys(prefix: str = DEFAULT_PREFIX) -> dict[str, str]:
    """Wildcards a ground station subscribes to: one key per kind, every vehicle (``*`` = one chunk)."""
    return {kind: f"{prefix}/*/{kind}" for kind in ("alive", "telemetry", "events", "arming")}


def vehicle_of_key(key: str, prefix: str = DEFAULT_PREFIX) -> str | None:
    """The vehicle id in ``<prefix>/<id>/<kind>``, or None when the key is not of that shape."""
    head = prefix + "/"
    if not key.startswith(head):
        return None
    rest = key[len(head):].split("/")
    if len(rest) != 2 or not rest[0]:
        return None
    return rest[0]


# --------------------------------------------------------------------------- field kinds
#
# A message is a frozen dataclass whose JSON object has the same field names. Each field has a
# kind, which says how it is written and what the decoder accepts.

def _fail(msg: str, name: str, what: str) -> PayloadError:
    return PayloadError(f"{msg}.{name}: {what}")


def _num(value: Any, msg: str, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(msg, name, f"expected a number, got {_show(value)}")
    try:
        result = float(value)
    except OverflowError:
        raise _fail(msg, name, "number out of range") from None
    if not math.isfinite(result):
        raise _fail(msg, name, "expected a finite number")
    return result


def _show(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "text"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


# A field's decoder: (JSON value, message name, field name) → the field's value, or PayloadError.
_Decoder: TypeAlias = Callable[[Any, str, str], Any]
# A field's encoder: the field's value → its JSON value.
_Encoder: TypeAlias = Callable[[Any], Any]
_Vec3: TypeAlias = tuple[float, float, float]
_Vec4: TypeAlias = tuple[float, float, float, float]


def _dec_float(v: Any, m: str, n: str) -> float:
    return _num(v, m, n)


def _dec_nan(v: Any, m: str, n: str) -> float:  # null: unknown
    return math.nan if v is None else _num(v, m, n)


def _dec_age(v: Any, m: str, n: str) -> float:  # null: never (inf)
    if v is None:
        return math.inf
    x = _num(v, m, n)
    if x < 0.0:
        raise _fail(m, n, f"an age cannot be negative, got {x}")
    return x


def _dec_int(v: Any, m: str, n: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _fail(m, n, f"expected an integer, got {_show(v)}")
    if not -(1 << 53) <= v <= (1 << 53):
        raise _fail(m, n, "integer out of range")
    return v


def _dec_bool(v: Any, m: str, n: str) -> bool:
    if not isinstance(v, bool):
        raise _fail(m, n, f"expected true or false, got {_show(v)}")
    return v


def _dec_str(v: Any, m: str, n: str) -> str:
    if not isinstance(v, str):
        raise _fail(m, n, f"expected text, got {_show(v)}")
    return v


@overload
def _vec(size: Literal[3], element: Callable[[Any, str, str], float]) -> Callable[[Any, str, str], _Vec3]: ...
@overload
def _vec(size: Literal[4], element: Callable[[Any, str, str], float]) -> Callable[[Any, str, str], _Vec4]: ...
@overload
def _vec(size: int, element: Callable[[Any, str, str], float]) -> Callable[[Any, str, str], tuple[float, ...]]: ...
def _vec(size: int, element: Callable[[Any, str, str], float]) -> Callable[[Any, str, str], tuple[float, ...]]:
    """A decoder of a list of exactly `size` numbers, each read with `element`."""
    def decode(v: Any, m: str, n: str) -> tuple[float, ...]:
        if not isinstance(v, list):
            raise _fail(m, n, f"expected a list of {size} numbers, got {_show(v)}")
        if len(v) != size:
            raise _fail(m, n, f"expected {size} numbers, got {len(v)}")
        return tuple(element(x, m, f"{n}[{i}]") for i, x in enumerate(v))
    return decode


def _vec_or_null(size: int) -> Callable[[Any, str, str], tuple[float, ...]]:
    inner = _vec(size, _dec_float)

    def decode(v: Any, m: str, n: str) -> tuple[float, ...]:
        return (math.nan,) * size if v is None else inner(v, m, n)
    return decode


def _str_list(v: Any, m: str, n: str) -> tuple[str, ...]:
    if not isinstance(v, list):
        raise _fail(m, n, f"expected a list of text, got {_show(v)}")
    return tuple(_dec_str(x, m, f"{n}[{i}]") for i, x in enumerate(v))


def _one_of(choices: tuple[str, ...]) -> Callable[[Any, str, str], str]:
    def decode(v: Any, m: str, n: str) -> str:
        s = _dec_str(v, m, n)
        if s not in choices:
            raise _fail(m, n, f"{s[:40]!r} is not one of {', '.join(repr(c) for c in choices if c)}")
        return s
    return decode


def _enc_finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _enc_vec(v: Iterable[float]) -> list[float] | None:
    values = [float(x) for x in v]
    if not all(math.isfinite(x) for x in values):
        return None
    return values


def _enc_list(v: Iterable[str]) -> list[str]:
    return list(v)


_VEC3 = (_vec(3, _dec_float), lambda v: [float(x) for x in v])
_VEC4 = (_vec(4, _dec_float), lambda v: [float(x) for x in v])
KIND: dict[str, tuple[_Decoder, _Encoder]] = {
    "float": (_dec_float, float),
    "nan": (_dec_nan, _enc_finite),
    "age": (_dec_age, _enc_finite),
    "int": (_dec_int, int),
    "bool": (_dec_bool, bool),
    "str": (_dec_str, str),
    "vec3": _VEC3,
    "vec4": _VEC4,
    "quat": _VEC4,
    "vec3?": (_vec_or_null(3), _enc_vec),
    "strs": (_str_list, _enc_list),
}


# json.dumps with arguments builds a JSONEncoder per call; one, made once, writes the same text.
_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
_to_json = _JSON.encode
# Per message class: its spec and (field name, encoder) in field order, made at its first message
# (dataclasses.fields() and the kind lookups per message were a fifth of a telemetry message's cost).
_PLANS: dict[type, tuple[dict[str, str], tuple[tuple[str, _Encoder], ...]]] = {}


def _plan(cls: type, spec: dict[str, str]) -> tuple[tuple[str, _Encoder], ...]:
    known = _PLANS.get(cls)
    if known is not None and known[0] is spec:
        return known[1]
    plan = tuple((f.name, _field_encoder(spec[f.name])) for f in fields(cls))
    _PLANS[cls] = (spec, plan)
    return plan


def _encode(msg: Any, spec: dict[str, str]) -> bytes:
    obj: dict[str, Any] = {"v": VERSION}
    for name, enc in _plan(type(msg), spec):
        obj[name] = enc(getattr(msg, name))
    return _to_json(obj).encode("utf-8")


def _field_encoder(kind: str) -> _Encoder:
    if kind in KIND:
        return KIND[kind][1]
    if kind.startswith("one:"):
        return str
    raise AssertionError(kind)


def _load(data: Any, msg: str) -> dict[str, Any]:
    """bytes → the JSON object of one message; PayloadError for anything else."""
    if isinstance(data, (bytearray, memoryview)):
        data = bytes(data)
    if not isinstance(data, bytes):
        raise PayloadError(f"{msg}: expected bytes, got {type(data).__name__}")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"{msg}: payload of {len(data)} bytes is larger than {MAX_PAYLOAD_BYTES}")
    if not data:
        raise PayloadError(f"{msg}: empty payload (expected a JSON object)")
    try:
        obj = json.loads(data.decode("utf-8"), object_pairs_hook=_unique_keys)
    except _DuplicateKey as exc:
        raise PayloadError(f"{msg}: the key {str(exc)[:40]!r} is given twice; each key at most once") from None
    except UnicodeDecodeError as exc:
        raise PayloadError(f"{msg}: not UTF-8 text (byte {exc.start})") from None
    except RecursionError:
        raise PayloadError(f"{msg}: JSON nested too deeply") from None
    except ValueError as exc:  # JSONDecodeError, and int() digit limits
        raise PayloadError(f"{msg}: not JSON: {str(exc)[:120]}") from None
    if not isinstance(obj, dict):
        raise PayloadError(f"{msg}: expected a JSON object, got {_show(obj)}")
    version = obj.get("v")
    if isinstance(version, bool) or not isinstance(version, int):
        raise PayloadError(f"{msg}.v: missing or not an integer version (this software reads version {VERSION})")
    if version != VERSION:
        raise PayloadError(f"{msg}.v: unsupported version {version} (this software reads version {VERSION})")
    return obj


_Message = TypeVar("_Message", bound="DataclassInstance")


def _decode(cls: type[_Message], data: Any, msg: str, spec: dict[str, str],
            defaults: dict[str, Any] | None = None) -> _Message:
    obj = _load(data, msg)
    values: dict[str, Any] = {}
    for f in fields(cls):
        kind = spec[f.name]
        if f.name not in obj:
            if defaults is not None and f.name in defaults:
                values[f.name] = defaults[f.name]
                continue
            raise _fail(msg, f.name, "missing")
        values[f.name] = _dec_field(kind, obj[f.name], msg, f.name)
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:  # a message's own consistency checks (__post_init__)
        raise PayloadError(f"{msg}: {exc}") from None


def _dec_field(kind: str, value: Any, msg: str, name: str) -> Any:
    if kind in KIND:
        return KIND[kind][0](value, msg, name)
    if kind.startswith("one:"):
        return _one_of(tuple(kind[4:].split("|")))(value, msg, name)
    raise AssertionError(kind)


# --------------------------------------------------------------------------- telemetry


@dataclass(frozen=True, slots=True)
class Telemetry:
    """One sample of the vehicle's state, published at ``telemetry_hz``.

    ``time_s`` is the vehicle's clock (wall in the lab, simulated in lockstep). Position,
    velocity and attitude are the flight core's estimate of the centre frame {F_c}; the
    setpoint is the reference it flies. ``fold_rad`` is the estimated fold angle α (0 stretched,
    70° folded), ``fold_command_rad`` the commanded one. ``failsafe`` is the active failsafe
    action (``none``, ``warn``, ``hold``, ``land``, ``descend``, ``terminate``) with one line per
    trigger in ``failsafe_reasons``. Ages are seconds since the newest valid input (+inf: none
    yet). The estimates are the controller's m̂ (kg), f̂_d (N, world) and τ̂_d (N m, body), NaN
    while no controller runs (disarmed or idle). ``step_index`` counts from 0 (−1: no mission
    step), of ``step_count``; ``step_kind`` and ``phase`` say what the step is doing.
    """

    vehicle_id: str
    time_s: float
    mode: str
    armed: bool
    landed: bool
    position_w_m: tuple[float, float, float]
    velocity_w_m_s: tuple[float, float, float]
    attitude_wxyz: tuple[float, float, float, float]
    rate_b_rad_s: tuple[float, float, float]
    estimate_converged: bool
    setpoint_w_m: tuple[float, float, float]
    setpoint_velocity_w_m_s: tuple[float, float, float]
    fold_rad: float
    fold_command_rad: float
    failsafe: str
    failsafe_reasons: tuple[str, ...]
    battery_v: float
    battery_remaining: float
    mocap_age_s: float
    imu_age_s: float
    serial_age_s: float
    ground_link_age_s: float
    mass_estimate_kg: float
    force_disturbance_w_n: tuple[float, float, float]
    torque_disturbance_b_nm: tuple[float, float, float]
    saturated: bool
    rotor_speed_rad_s: tuple[float, float, float, float]
    mission_id: str
    mission_name: str
    step_index: int
    step_count: int
    step_kind: str
    phase: str
    mission_finished: bool


TELEMETRY_SPEC = {
    "vehicle_id": "str", "time_s": "float", "mode": "str", "armed": "bool", "landed": "bool",
    "position_w_m": "vec3", "velocity_w_m_s": "vec3", "attitude_wxyz": "quat", "rate_b_rad_s": "vec3",
    "estimate_converged": "bool", "setpoint_w_m": "vec3", "setpoint_velocity_w_m_s": "vec3",
    "fold_rad": "float", "fold_command_rad": "float", "failsafe": "str", "failsafe_reasons": "strs",
    "battery_v": "nan", "battery_remaining": "nan", "mocap_age_s": "age", "imu_age_s": "age",
    "serial_age_s": "age", "ground_link_age_s": "age", "mass_estimate_kg": "nan",
    "force_disturbance_w_n": "vec3?", "torque_disturbance_b_nm": "vec3?", "saturated": "bool",
    "rotor_speed_rad_s": "vec4", "mission_id": "str", "mission_name": "str", "step_index": "int",
    "step_count": "int", "step_kind": "str", "phase": "str", "mission_finished": "bool",
}


def encode_telemetry(msg: Telemetry) -> bytes:
    """``_encode(msg, TELEMETRY_SPEC)`` written out (the same bytes, tests/test_zenoh_contract.py checks it
    on odd values): 38 µs a message instead of 51 µs on the development machine. Most of what is
    left is JSON's shortest round-trip text of its 39 floats (``float.__repr__``, 26 µs)."""
    m, fin = msg, math.isfinite
    fd, td = list(map(float, m.force_disturbance_w_n)), list(map(float, m.torque_disturbance_b_nm))
    return _to_json({
        "v": VERSION, "vehicle_id": str(m.vehicle_id), "time_s": float(m.time_s), "mode": str(m.mode),
        "armed": bool(m.armed), "landed": bool(m.landed), "position_w_m": list(map(float, m.position_w_m)),
        "velocity_w_m_s": list(map(float, m.velocity_w_m_s)), "attitude_wxyz": list(map(float, m.attitude_wxyz)),
        "rate_b_rad_s": list(map(float, m.rate_b_rad_s)), "estimate_converged": bool(m.estimate_converged),
        "setpoint_w_m": list(map(float, m.setpoint_w_m)),
        "setpoint_velocity_w_m_s": list(map(float, m.setpoint_velocity_w_m_s)), "fold_rad": float(m.fold_rad),
        "fold_command_rad": float(m.fold_command_rad), "failsafe": str(m.failsafe),
        "failsafe_reasons": list(m.failsafe_reasons),
        "battery_v": m.battery_v if fin(m.battery_v) else None,
        "battery_remaining": m.battery_remaining if fin(m.battery_remaining) else None,
        "mocap_age_s": m.mocap_age_s if fin(m.mocap_age_s) else None,
        "imu_age_s": m.imu_age_s if fin(m.imu_age_s) else None,
        "serial_age_s": m.serial_age_s if fin(m.serial_age_s) else None,
        "ground_link_age_s": m.ground_link_age_s if fin(m.ground_link_age_s) else None,
        "mass_estimate_kg": m.mass_estimate_kg if fin(m.mass_estimate_kg) else None,
        "force_disturbance_w_n": fd if all(map(fin, fd)) else None,
        "torque_disturbance_b_nm": td if all(map(fin, td)) else None,
        "saturated": bool(m.saturated), "rotor_speed_rad_s": list(map(float, m.rotor_speed_rad_s)),
        "mission_id": str(m.mission_id), "mission_name": str(m.mission_name), "step_index": int(m.step_index),
        "step_count": int(m.step_count), "step_kind": str(m.step_kind), "phase": str(m.phase),
        "mission_finished": bool(m.mission_finished),
    }).encode("utf-8")


def decode_telemetry(data: bytes) -> Telemetry:
    return _decode(Telemetry, data, "telemetry", TELEMETRY_SPEC)


# --------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class EventMessage:
    """Something a pilot must see. ``severity`` is a MAVLink MAV_SEVERITY name (``SEVERITIES``).

    With ``result`` set (``MISSION_RESULTS``) the event starts or ends mission ``mission_id``:
    ``completed`` (every step flown), ``landed`` (its last step landed and disarmed),
    ``aborted`` (abort, land, kill or a failsafe ended it) or ``interrupted`` (another mission
    replaced it). ``sequence`` counts the vehicle's events from 0, so a gap shows a lost one.
    """

    vehicle_id: str
    time_s: float
    sequence: int
    severity: str
    text: str
    mission_id: str = ""
    result: str = ""


EVENT_SPEC = {"vehicle_id": "str", "time_s": "float", "sequence": "int", "severity": "one:" + "|".join(SEVERITIES),
              "text": "str", "mission_id": "str", "result": "one:" + "|".join(MISSION_RESULTS)}


def encode_event(msg: EventMessage) -> bytes:
    return _encode(msg, EVENT_SPEC)


def decode_event(data: bytes) -> EventMessage:
    return _decode(EventMessage, data, "event", EVENT_SPEC, {"mission_id": "", "result": ""})


# --------------------------------------------------------------------------- arming checks


@dataclass(frozen=True, slots=True)
class ArmingStatus:
    """The vehicle's own arming checks, every one, at ``ARMING_HZ`` (disarmed or not).

    ``check_names[k]`` is a check of the vehicle's table (companion/safety.py ``ARMING_CHECKS``,
    plus ``no failsafe active``); ``check_reasons[k]`` is "" when it passes, else the reason the
    vehicle would give for refusing to arm. ``ready`` is true exactly when an ``arm`` command
    would pass these checks now (the vehicle still decides when the command arrives).
    """

    vehicle_id: str
    time_s: float
    ready: bool
    check_names: tuple[str, ...]
    check_reasons: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.check_names) != len(self.check_reasons):
            raise ValueError(f"arming: {len(self.check_names)} check names but {len(self.check_reasons)} reasons")
        if self.ready and any(self.check_reasons):
            raise ValueError("arming: ready with a failing check")

    @property
    def failing(self) -> tuple[tuple[str, str], ...]:
        """(name, reason) of every failing check, in table order."""
        return tuple((n, r) for n, r in zip(self.check_names, self.check_reasons) if r)


ARMING_SPEC = {"vehicle_id": "str", "time_s": "float", "ready": "bool", "check_names": "strs", "check_reasons": "strs"}


def encode_arming(msg: ArmingStatus) -> bytes:
    return _encode(msg, ARMING_SPEC)


def decode_arming(data: bytes) -> ArmingStatus:
    return _decode(ArmingStatus, data, "arming", ARMING_SPEC)


# --------------------------------------------------------------------------- missions


@dataclass(frozen=True, slots=True)
class MissionRequest:
    """Upload a mission: the YAML text exactly as in the file, and the file's name.

    The vehicle parses and checks it with its own loader and envelope, so a rejection carries
    ``file:line: field: message`` for every problem. ``start`` also starts it (``arm``: arming
    first when disarmed); otherwise it is kept, and the ``start`` command flies it.
    ``check_only`` validates and keeps nothing. ``mission_id`` proposes an id ("" : the vehicle
    makes one).
    """

    file_name: str
    text: str
    start: bool = False
    arm: bool = False
    check_only: bool = False
    mission_id: str = ""

    def __post_init__(self) -> None:
        problem = mission_id_problem(self.mission_id)
        if problem:
            raise ValueError(problem)
        if len(self.file_name) > MAX_FILE_NAME_CHARS:
            raise ValueError(f"file_name: {len(self.file_name)} characters; at most "
                             f"{MAX_FILE_NAME_CHARS} (MAX_FILE_NAME_CHARS)")


MISSION_REQUEST_SPEC = {"file_name": "str", "text": "str", "start": "bool", "arm": "bool", "check_only": "bool",
                        "mission_id": "str"}


def encode_mission_request(msg: MissionRequest) -> bytes:
    return _encode(msg, MISSION_REQUEST_SPEC)


def decode_mission_request(data: bytes) -> MissionRequest:
    return _decode(MissionRequest, data, "mission request", MISSION_REQUEST_SPEC,
                   {"start": False, "arm": False, "check_only": False, "mission_id": ""})


@dataclass(frozen=True, slots=True)
class MissionReply:
    """The vehicle's answer to a ``MissionRequest``, sent before anything moves.

    Accepted: ``mission_id`` names it (``started`` says whether it is flying now). Rejected:
    ``reasons`` holds every reason, one line each, and nothing changed on the vehicle.
    """

    accepted: bool
    mission_id: str
    name: str
    step_count: int
    started: bool
    reasons: tuple[str, ...]

    def __post_init__(self) -> None:
        if not self.accepted and not self.reasons:
            raise ValueError("a rejected mission needs at least one reason")


MISSION_REPLY_SPEC = {"accepted": "bool", "mission_id": "str", "name": "str", "step_count": "int", "started": "bool",
                      "reasons": "strs"}


def encode_mission_reply(msg: MissionReply) -> bytes:
    return _encode(msg, MISSION_REPLY_SPEC)


def decode_mission_reply(data: bytes) -> MissionReply:
    return _decode(MissionReply, data, "mission reply", MISSION_REPLY_SPEC)


# --------------------------------------------------------------------------- commands


@dataclass(frozen=True, slots=True)
class CommandRequest:
    """One command (``COMMANDS``). ``altitude_m`` for takeoff (world z, m); ``fold_rad`` for fold
    (NaN for every other command) with an optional ``rate_rad_s`` (NaN: the default fold rate);
    ``mission_id`` for start ("" : the newest uploaded mission)."""

    command: str
    altitude_m: float = 1.0
    fold_rad: float = math.nan
    rate_rad_s: float = math.nan
    mission_id: str = ""

    def __post_init__(self) -> None:
        if self.command == "fold" and not math.isfinite(self.fold_rad):
            raise ValueError("command.fold_rad: the fold command needs a fold angle")
        if self.command == "takeoff" and not (math.isfinite(self.altitude_m) and self.altitude_m > 0.0):
            raise ValueError("command.altitude_m: takeoff needs a positive altitude")
        if math.isfinite(self.rate_rad_s) and self.rate_rad_s <= 0.0:
            raise ValueError("command.rate_rad_s: a fold rate must be positive")
        problem = mission_id_problem(self.mission_id)
        if problem:
            raise ValueError(problem)


COMMAND_REQUEST_SPEC = {"command": "one:" + "|".join(COMMANDS), "altitude_m": "float", "fold_rad": "nan",
                        "rate_rad_s": "nan", "mission_id": "str"}


def encode_command_request(msg: CommandRequest) -> bytes:
    return _encode(msg, COMMAND_REQUEST_SPEC)


def decode_command_request(data: bytes) -> CommandRequest:
    return _decode(CommandRequest, data, "command", COMMAND_REQUEST_SPEC,
                   {"altitude_m": 1.0, "fold_rad": math.nan, "rate_rad_s": math.nan, "mission_id": ""})


@dataclass(frozen=True, slots=True)
class CommandReply:
    """Accepted, or refused with every reason (an arm refusal lists each failing arming check)."""

    command: str
    accepted: bool
    reasons: tuple[str, ...]

    def __post_init__(self) -> None:
        if not self.accepted and not self.reasons:
            raise ValueError("a refused command needs at least one reason")

    @property
    def reason(self) -> str:
        return "; ".join(self.reasons)


COMMAND_REPLY_SPEC = {"command": "str", "accepted": "bool", "reasons": "strs"}


def encode_command_reply(msg: CommandReply) -> bytes:
    return _encode(msg, COMMAND_REPLY_SPEC)


def decode_command_reply(data: bytes) -> CommandReply:
    return _decode(CommandReply, data, "command reply", COMMAND_REPLY_SPEC)


@dataclass(frozen=True, slots=True)
class ErrorReply:
    """What a queryable answers (as a Zenoh error reply) to a payload it cannot decode."""

    error: str


ERROR_SPEC = {"error": "str"}


def encode_error(msg: ErrorReply) -> bytes:
    return _encode(msg, ERROR_SPEC)


def decode_error(data: bytes) -> ErrorReply:
    return _decode(ErrorReply, data, "error reply", ERROR_SPEC)


# --------------------------------------------------------------------------- ground heartbeat


@dataclass(frozen=True, slots=True)
class GroundHeartbeat:
    """A ground station saying it is there (≥ 1 Hz while it watches a vehicle); ``station`` names it."""

    station: str
    time_s: float


GROUND_SPEC = {"station": "str", "time_s": "float"}


def encode_ground(msg: GroundHeartbeat) -> bytes:
    return _encode(msg, GROUND_SPEC)


def decode_ground(data: bytes) -> GroundHeartbeat:
    return _decode(GroundHeartbeat, data, "ground heartbeat", GROUND_SPEC)


# --------------------------------------------------------------------------- vehicle info


@dataclass(frozen=True, slots=True)
class ModelPose:
    """The 3D model's moving points at one fold angle, in the centre frame {F_c} (FLU, m).

    Per arm, in rotor order (front-left, rear-left, rear-right, front-right): the hinge on the
    body (joint a), the hinge on the motor base (joint b), the motor base's box centre, the
    propeller hub (rotor centre), and the CoG of the whole vehicle.
    """

    fold_rad: float
    joint_a_c_m: tuple[tuple[float, float, float], ...]
    joint_b_c_m: tuple[tuple[float, float, float], ...]
    motor_base_c_m: tuple[tuple[float, float, float], ...]
    rotor_c_m: tuple[tuple[float, float, float], ...]
    cog_c_m: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class VehicleModel:
    """The static shape: box sizes (x, y, z edges, m), radii, arm azimuths, and the fold table
    (``poses``, increasing ``fold_rad`` every few degrees; ``pose_at`` interpolates)."""

    body_size_m: tuple[float, float, float]
    arm_width_m: float
    arm_height_m: float
    motor_base_size_m: tuple[float, float, float]
    motor_radius_m: float
    motor_height_m: float
    prop_radius_m: float
    arm_azimuth_rad: tuple[float, float, float, float]
    poses: tuple[ModelPose, ...]

    def pose_at(self, fold_rad: float) -> ModelPose:
        """The table linearly interpolated at ``fold_rad`` (clamped to the table's range)."""
        return interpolate_pose(self.poses, fold_rad)


@dataclass(frozen=True, slots=True)
class VehicleInfo:
    """What a ground station needs once: who the vehicle is, where it may fly, how it looks."""

    vehicle_id: str
    software: str
    telemetry_hz: float
    geofence_min_w_m: tuple[float, float, float]
    geofence_max_w_m: tuple[float, float, float]
    fold_min_rad: float
    fold_max_rad: float
    servo_max_rad: float
    mass_kg: float
    width_stretched_m: float
    width_folded_m: float
    model: VehicleModel


def interpolate_pose(poses: tuple[ModelPose, ...], fold_rad: float) -> ModelPose:
    if not poses:
        raise ValueError("empty model table")
    if not math.isfinite(fold_rad) or fold_rad <= poses[0].fold_rad or len(poses) == 1:
        return poses[0]
    if fold_rad >= poses[-1].fold_rad:
        return poses[-1]
    lo, hi = 0, len(poses) - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if poses[mid].fold_rad <= fold_rad:
            lo = mid
        else:
            hi = mid
    a, b = poses[lo], poses[hi]
    span = b.fold_rad - a.fold_rad
    f = 0.0 if span <= 0.0 else (fold_rad - a.fold_rad) / span

    def mix(p: _Vec3, q: _Vec3) -> _Vec3:
        return (p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1]), p[2] + f * (q[2] - p[2]))

    def mix_rows(p: tuple[_Vec3, ...], q: tuple[_Vec3, ...]) -> tuple[_Vec3, ...]:
        return tuple(mix(r, s) for r, s in zip(p, q))

    return ModelPose(fold_rad, mix_rows(a.joint_a_c_m, b.joint_a_c_m), mix_rows(a.joint_b_c_m, b.joint_b_c_m),
                     mix_rows(a.motor_base_c_m, b.motor_base_c_m), mix_rows(a.rotor_c_m, b.rotor_c_m),
                     mix(a.cog_c_m, b.cog_c_m))


def _rows(value: Any, msg: str, name: str) -> tuple[tuple[float, float, float], ...]:
    if not isinstance(value, list) or len(value) != 4:
        raise _fail(msg, name, "expected 4 points (one per arm)")
    return tuple(_vec(3, _dec_float)(p, msg, f"{name}[{i}]") for i, p in enumerate(value))


def _positive(value: Any, msg: str, name: str) -> float:
    x = _num(value, msg, name)
    if x <= 0.0:
        raise _fail(msg, name, f"must be positive, got {x}")
    return x


def _get(obj: dict[str, Any], name: str, msg: str) -> Any:
    if name not in obj:
        raise _fail(msg, name, "missing")
    return obj[name]


def encode_info(msg: VehicleInfo) -> bytes:
    m = msg.model

    def pts(rows: tuple[_Vec3, ...]) -> list[list[float]]:
        return [[float(x) for x in r] for r in rows]

    obj = {
        "v": VERSION, "vehicle_id": msg.vehicle_id, "software": msg.software, "telemetry_hz": msg.telemetry_hz,
        "geofence_min_w_m": list(msg.geofence_min_w_m), "geofence_max_w_m": list(msg.geofence_max_w_m),
        "fold_min_rad": msg.fold_min_rad, "fold_max_rad": msg.fold_max_rad, "servo_max_rad": msg.servo_max_rad,
        "mass_kg": msg.mass_kg, "width_stretched_m": msg.width_stretched_m, "width_folded_m": msg.width_folded_m,
        "model": {
            "body_size_m": list(m.body_size_m), "arm_width_m": m.arm_width_m, "arm_height_m": m.arm_height_m,
            "motor_base_size_m": list(m.motor_base_size_m), "motor_radius_m": m.motor_radius_m,
            "motor_height_m": m.motor_height_m, "prop_radius_m": m.prop_radius_m,
            "arm_azimuth_rad": list(m.arm_azimuth_rad),
            "poses": [{"fold_rad": p.fold_rad, "joint_a_c_m": pts(p.joint_a_c_m), "joint_b_c_m": pts(p.joint_b_c_m),
                       "motor_base_c_m": pts(p.motor_base_c_m), "rotor_c_m": pts(p.rotor_c_m),
                       "cog_c_m": list(p.cog_c_m)} for p in m.poses],
        },
    }
    return _to_json(obj).encode("utf-8")


def decode_info(data: bytes) -> VehicleInfo:
    msg = "info"
    obj = _load(data, msg)
    model = _get(obj, "model", msg)
    if not isinstance(model, dict):
        raise _fail(msg, "model", f"expected an object, got {_show(model)}")
    mm = "info.model"
    raw_poses = _get(model, "poses", mm)
    if not isinstance(raw_poses, list) or not raw_poses:
        raise _fail(mm, "poses", "expected a non-empty list of fold poses")
    poses = []
    for k, p in enumerate(raw_poses):
        pm = f"info.model.poses[{k}]"
        if not isinstance(p, dict):
            raise PayloadError(f"{pm}: expected an object, got {_show(p)}")
        poses.append(ModelPose(_num(_get(p, "fold_rad", pm), pm, "fold_rad"),
                               _rows(_get(p, "joint_a_c_m", pm), pm, "joint_a_c_m"),
                               _rows(_get(p, "joint_b_c_m", pm), pm, "joint_b_c_m"),
                               _rows(_get(p, "motor_base_c_m", pm), pm, "motor_base_c_m"),
                               _rows(_get(p, "rotor_c_m", pm), pm, "rotor_c_m"),
                               _vec(3, _dec_float)(_get(p, "cog_c_m", pm), pm, "cog_c_m")))
        if k and poses[-1].fold_rad <= poses[-2].fold_rad:
            raise PayloadError(f"{pm}.fold_rad: the table must increase in fold angle")
    vm = VehicleModel(
        body_size_m=_vec(3, _positive)(_get(model, "body_size_m", mm), mm, "body_size_m"),
        arm_width_m=_positive(_get(model, "arm_width_m", mm), mm, "arm_width_m"),
        arm_height_m=_positive(_get(model, "arm_height_m", mm), mm, "arm_height_m"),
        motor_base_size_m=_vec(3, _positive)(_get(model, "motor_base_size_m", mm), mm, "motor_base_size_m"),
        motor_radius_m=_positive(_get(model, "motor_radius_m", mm), mm, "motor_radius_m"),
        motor_height_m=_positive(_get(model, "motor_height_m", mm), mm, "motor_height_m"),
        prop_radius_m=_positive(_get(model, "prop_radius_m", mm), mm, "prop_radius_m"),
        arm_azimuth_rad=_vec(4, _dec_float)(_get(model, "arm_azimuth_rad", mm), mm, "arm_azimuth_rad"),
        poses=tuple(poses))
    return VehicleInfo(
        vehicle_id=_dec_str(_get(obj, "vehicle_id", msg), msg, "vehicle_id"),
        software=_dec_str(_get(obj, "software", msg), msg, "software"),
        telemetry_hz=_positive(_get(obj, "telemetry_hz", msg), msg, "telemetry_hz"),
        geofence_min_w_m=_vec(3, _dec_float)(_get(obj, "geofence_min_w_m", msg), msg, "geofence_min_w_m"),
        geofence_max_w_m=_vec(3, _dec_float)(_get(obj, "geofence_max_w_m", msg), msg, "geofence_max_w_m"),
        fold_min_rad=_num(_get(obj, "fold_min_rad", msg), msg, "fold_min_rad"),
        fold_max_rad=_num(_get(obj, "fold_max_rad", msg), msg, "fold_max_rad"),
        servo_max_rad=_positive(_get(obj, "servo_max_rad", msg), msg, "servo_max_rad"),
        mass_kg=_positive(_get(obj, "mass_kg", msg), msg, "mass_kg"),
        width_stretched_m=_positive(_get(obj, "width_stretched_m", msg), msg, "width_stretched_m"),
        width_folded_m=_positive(_get(obj, "width_folded_m", msg), msg, "width_folded_m"),
        model=vm)


DECODERS: dict[str, Callable[[bytes], Any]] = {
    "telemetry": decode_telemetry, "event": decode_event, "mission request": decode_mission_request,
    "mission reply": decode_mission_reply, "command": decode_command_request, "command reply": decode_command_reply,
    "error": decode_error, "ground": decode_ground, "info": decode_info, "arming": decode_arming,
}
"""Every decoder, by message name (the fuzz test walks this table)."""


__all__ = [
    "ARMING_HZ", "ArmingStatus", "decode_arming", "encode_arming",
    "COMMANDS", "DECODERS", "DEFAULT_PREFIX", "ENCODING", "MAX_FILE_NAME_CHARS", "MAX_MISSION_ID_CHARS", "MAX_PAYLOAD_BYTES",
    "MISSION_RESULTS", "SEVERITIES", "VERSION", "mission_id_problem",
    "CommandReply", "CommandRequest", "ErrorReply", "EventMessage", "GroundHeartbeat", "MissionReply",
    "MissionRequest", "ModelPose", "PayloadError", "Telemetry", "VehicleInfo", "VehicleKeys", "VehicleModel",
    "decode_command_reply", "decode_command_request", "decode_error", "decode_event", "decode_ground", "decode_info",
    "decode_mission_reply", "decode_mission_request", "decode_telemetry", "encode_command_reply",
    "encode_command_request", "encode_error", "encode_event", "encode_ground", "encode_info", "encode_mission_reply",
    "encode_mission_request", "encode_telemetry", "fleet_keys", "interpolate_pose", "vehicle_of_key",
]


def embedded_config(mode: str = "peer", listen: Iterable[str] = (), connect: Iterable[str] = ()) -> Any:
    """The ``zenoh.Config`` of the embedded default, for the daemon and the ground station alike:
    on the endpoints given, without scouting (insert_json5 with the keys of zenoh 1.x's JSON5 config).

    Multicast and gossip scouting are off: peers meet only at the endpoints given. The lease
    is 2 s (default 10 s), so a frozen peer's liveliness token goes within about 2 s. (Building a
    config opens nothing: this module stays free of I/O.)
    """
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("transport/link/tx/lease", "2000")
    return c
