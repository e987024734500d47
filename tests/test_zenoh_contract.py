"""The Zenoh contract (companion/links/zenoh_contract.py): keys, round trips, and decoders that
raise only PayloadError, whatever the bytes."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion import vehicle as vm
from companion.daemon.zenoh_shell import model_table, telemetry_message, vehicle_info
from companion.flight import FlightConfig
from companion.links import zenoh_contract as zc
from tests import odd_telemetry as odd
from tests.fuzzing import examples

# 1 000 examples of 10 payloads each: 10 000 bad inputs per decoder (batched: Hypothesis' own
# per-example cost would otherwise dominate the run).
BATCH = 10
FUZZ = settings(max_examples=examples(1_000), deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def telemetry(**changes) -> zc.Telemetry:
    base = dict(
        vehicle_id="sim1", time_s=12.5, mode="mission", armed=True, landed=False, position_w_m=(0.1, -0.2, 1.0),
        velocity_w_m_s=(0.0, 0.3, 0.0), attitude_wxyz=(1.0, 0.0, 0.0, 0.0), rate_b_rad_s=(0.01, 0.0, -0.02),
        estimate_converged=True, setpoint_w_m=(0.1, -0.2, 1.0), setpoint_velocity_w_m_s=(0.0, 0.3, 0.0),
        fold_rad=math.radians(70.0), fold_command_rad=math.radians(70.0), failsafe="warn",
        failsafe_reasons=("battery low (10.9 V)",), battery_v=10.9, battery_remaining=0.2, mocap_age_s=0.012,
        imu_age_s=0.0, serial_age_s=0.002, ground_link_age_s=math.inf, mass_estimate_kg=0.88,
        force_disturbance_w_n=(0.01, -0.02, -0.75), torque_disturbance_b_nm=(0.0, 0.001, 0.0), saturated=False,
        rotor_speed_rad_s=(1400.0, 1410.0, 1395.0, 1402.0), mission_id="sim1-ab12-1", mission_name="grasp",
        step_index=3, step_count=5, step_kind="goto", phase="fly", mission_finished=False)
    base.update(changes)
    return zc.Telemetry(**base)


def test_keys_of_one_vehicle_and_the_fleet_wildcards():
    keys = zc.VehicleKeys("morphquad", "sim1")
    assert (keys.telemetry, keys.events, keys.mission, keys.command, keys.info, keys.alive, keys.ground) == (
        "morphquad/sim1/telemetry", "morphquad/sim1/events", "morphquad/sim1/mission", "morphquad/sim1/command",
        "morphquad/sim1/info", "morphquad/sim1/alive", "morphquad/sim1/ground")
    assert zc.fleet_keys("lab/a")["telemetry"] == "lab/a/*/telemetry"
    assert zc.vehicle_of_key("morphquad/mq2/alive") == "mq2"
    assert zc.vehicle_of_key("morphquad/mq2/x/alive") is None
    assert zc.vehicle_of_key("other/mq2/alive") is None
    for bad in ("", "a/b", "a*", "mq 1", "é"):
        with pytest.raises(ValueError, match="vehicle id"):
            zc.VehicleKeys("morphquad", bad)


def test_telemetry_round_trips_with_unknowns_as_null():
    msg = telemetry()
    assert zc.decode_telemetry(zc.encode_telemetry(msg)) == msg
    idle = telemetry(mode="idle", battery_v=math.nan, battery_remaining=math.nan, mass_estimate_kg=math.nan,
                     force_disturbance_w_n=(math.nan,) * 3, torque_disturbance_b_nm=(math.nan,) * 3, mocap_age_s=math.inf)
    data = zc.encode_telemetry(idle)
    obj = json.loads(data)
    assert obj["v"] == 1 and obj["battery_v"] is None and obj["force_disturbance_w_n"] is None and obj["mocap_age_s"] is None
    back = zc.decode_telemetry(data)
    assert math.isnan(back.battery_v) and math.isnan(back.mass_estimate_kg) and math.isinf(back.mocap_age_s)
    assert all(math.isnan(x) for x in back.force_disturbance_w_n)
    assert back.mode == "idle"


_FLOAT_FIELDS = [n for n, k in zc.TELEMETRY_SPEC.items() if k in ("float", "vec3", "vec4", "quat")]


@settings(max_examples=examples(1_000), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(odd.telemetry | odd.finite_telemetry, odd.odd_text)
def test_telemetry_of_odd_values_is_the_specs_json_and_the_ground_station_decodes_it(core, vehicle_id):
    """The daemon's telemetry (telemetry_message of any core values) encodes to the bytes of the spec-driven
    encoder every other message uses, and the ground station's decoder reads back what the contract says:
    unknowns (NaN, ±inf) as null → NaN, a never-seen age → +inf; a non-finite required number is refused
    by both (the shell counts a send error)."""
    msg = telemetry_message(vehicle_id, core)
    required = [getattr(msg, n) for n in _FLOAT_FIELDS]
    if not all(math.isfinite(x) for v in required for x in (v if isinstance(v, tuple) else (v,))):
        for encode in (zc.encode_telemetry, lambda m: zc._encode(m, zc.TELEMETRY_SPEC)):
            with pytest.raises(ValueError, match="not JSON compliant"):
                encode(msg)
        return
    data = zc.encode_telemetry(msg)
    assert data == zc._encode(msg, zc.TELEMETRY_SPEC)
    assert list(json.loads(data)) == ["v"] + list(zc.TELEMETRY_SPEC)  # the dataclass's order
    ages = ("mocap_age_s", "imu_age_s", "serial_age_s", "ground_link_age_s")
    if any(-math.inf < getattr(msg, a) < 0.0 for a in ages):  # a finite negative age (−inf travels as null)
        with pytest.raises(zc.PayloadError, match="age cannot be negative"):
            zc.decode_telemetry(data)
        return
    nan, inf = math.nan, math.inf

    def known(x, unknown):
        return x if math.isfinite(x) else unknown

    def vec(v):
        return v if all(math.isfinite(x) for x in v) else (nan,) * 3
    expected = dataclasses.replace(
        msg, battery_v=known(msg.battery_v, nan), battery_remaining=known(msg.battery_remaining, nan),
        mass_estimate_kg=known(msg.mass_estimate_kg, nan), force_disturbance_w_n=vec(msg.force_disturbance_w_n),
        torque_disturbance_b_nm=vec(msg.torque_disturbance_b_nm), **{a: known(getattr(msg, a), inf) for a in ages})
    back = zc.decode_telemetry(data)
    assert back == expected  # NaNs compare equal as the one math.nan both use

    def exact(m):  # -0.0 and 0.0 are equal but not the same value
        return {n: str(v) if isinstance(v := getattr(m, n), str) else repr(v) for n in zc.TELEMETRY_SPEC}
    assert exact(back) == exact(expected)


@settings(max_examples=examples(300), deadline=None)
@given(odd.telemetry, odd.odd_text)
def test_the_shells_telemetry_message_carries_each_core_field(core, vehicle_id):
    """telemetry_message (positional, in the contract's order) against the core's fields by name."""
    msg, est, c = telemetry_message(vehicle_id, core), core.estimate, core.control
    expected = dict(
        vehicle_id=vehicle_id, time_s=core.time_s, mode=core.mode, armed=core.armed, landed=core.landed,
        position_w_m=est.position_w_m, velocity_w_m_s=est.velocity_w_m_s, attitude_wxyz=est.attitude_wxyz,
        rate_b_rad_s=est.rate_b_rad_s, estimate_converged=est.converged, setpoint_w_m=core.setpoint_w_m,
        setpoint_velocity_w_m_s=core.setpoint_velocity_w_m_s, fold_rad=core.fold_rad,
        fold_command_rad=core.fold_command_rad, failsafe=core.failsafe, failsafe_reasons=core.failsafe_reasons,
        battery_v=core.battery_v, battery_remaining=core.battery_remaining, mocap_age_s=core.mocap_age_s,
        imu_age_s=core.imu_age_s, serial_age_s=core.serial_age_s, ground_link_age_s=core.ground_link_age_s,
        mass_estimate_kg=c.mass_estimate_kg if c else math.nan,
        force_disturbance_w_n=c.force_disturbance_w_n if c else (math.nan,) * 3,
        torque_disturbance_b_nm=c.torque_disturbance_b_nm if c else (math.nan,) * 3,
        saturated=c.saturated if c else False, rotor_speed_rad_s=core.rotor_speed_rad_s, mission_id=core.mission_id,
        mission_name=core.mission_name, step_index=core.step_index, step_count=core.step_count,
        step_kind=core.step_kind, phase=core.phase, mission_finished=core.mission_finished)
    assert {n: repr(getattr(msg, n)) for n in zc.TELEMETRY_SPEC} == {n: repr(v) for n, v in expected.items()}


def test_telemetry_with_ints_and_bools_where_floats_are_declared_is_the_specs_json():
    """Python lets an int (or a bool) stand for a float: the written-out encoder converts as the spec's does."""
    ints = telemetry(time_s=12, position_w_m=(0, 1, True), fold_rad=1, fold_command_rad=False, battery_v=12,
                     mocap_age_s=0, mass_estimate_kg=True, force_disturbance_w_n=(0, 0, 1), rotor_speed_rad_s=(1, 2, 3, 4),
                     step_index=True, armed=1)
    assert zc.encode_telemetry(ints) == zc._encode(ints, zc.TELEMETRY_SPEC)
    assert b'"time_s":12.0,' in zc.encode_telemetry(ints) and b'"battery_v":12,' in zc.encode_telemetry(ints)


def test_every_request_and_reply_round_trips():
    cases = [
        (zc.MissionRequest("grasp.yaml", "format: morphquad-mission\n", start=True, arm=True), zc.encode_mission_request,
         zc.decode_mission_request),
        (zc.MissionReply(True, "sim1-1", "grasp", 5, True, ()), zc.encode_mission_reply, zc.decode_mission_reply),
        (zc.MissionReply(False, "", "", 0, False, ("a.yaml:3: steps[0]: bad", "a.yaml:4: steps[1]: worse")),
         zc.encode_mission_reply, zc.decode_mission_reply),
        (zc.CommandRequest("fold", fold_rad=0.7, rate_rad_s=1.0), zc.encode_command_request, zc.decode_command_request),
        (zc.CommandReply("arm", False, ("estimator not converged", "battery low")), zc.encode_command_reply,
         zc.decode_command_reply),
        (zc.EventMessage("sim1", 3.0, 7, "warning", "mission 'grasp' (sim1-1) aborted", "sim1-1", "aborted"),
         zc.encode_event, zc.decode_event),
        (zc.GroundHeartbeat("gcs", 1.7e9), zc.encode_ground, zc.decode_ground),
        (zc.ErrorReply("command.command: 'jump' is not one of ..."), zc.encode_error, zc.decode_error),
    ]
    for msg, enc, dec in cases:
        assert dec(enc(msg)) == msg
    takeoff = zc.decode_command_request(zc.encode_command_request(zc.CommandRequest("takeoff", altitude_m=1.5)))
    assert takeoff.altitude_m == 1.5 and math.isnan(takeoff.fold_rad)
    assert zc.decode_command_request(b'{"v":1,"command":"kill"}').command == "kill"  # optional fields may be left out


def test_vehicle_info_carries_the_model_table_and_interpolates_it():
    params = vm.VehicleParams()
    info = vehicle_info("sim1", params, FlightConfig(), 50.0)
    back = zc.decode_info(zc.encode_info(info))
    assert back == info
    poses = back.model.poses
    assert len(poses) >= 30 and poses[0].fold_rad == 0.0 and poses[-1].fold_rad == pytest.approx(math.radians(70.0))
    # The table is the vehicle model: folding lowers the rotors by l_a sin α and brings them in.
    f = params.frame
    assert poses[-1].rotor_c_m[0][2] - poses[0].rotor_c_m[0][2] == pytest.approx(-f.arm_length_m * math.sin(f.fold_max_rad))
    mid = back.model.pose_at(math.radians(35.0))
    exact = vm.rotor_positions_c_m(params, math.radians(35.0))
    assert mid.rotor_c_m[0] == pytest.approx(tuple(exact[0]), abs=2e-4)  # 2° table, linear in between
    assert back.model.pose_at(5.0) == poses[-1] and back.model.pose_at(-1.0) == poses[0]
    assert model_table(params).prop_radius_m == pytest.approx(f.prop_diameter_m / 2.0)


@pytest.mark.parametrize("data, field", [
    (b"", "empty payload"),
    (b"\xff\xfe", "not UTF-8"),
    (b"[1, 2]", "expected a JSON object"),
    (b'{"command": "arm"}', "command.v"),
    (b'{"v": 2, "command": "arm"}', "unsupported version 2"),
    (b'{"v": 1, "command": "jump"}', "command.command"),
    (b'{"v": 1, "command": "fold"}', "fold_rad"),
    (b'{"v": 1, "command": "takeoff", "altitude_m": -1}', "altitude_m"),
    (b'{"v": 1, "command": "takeoff", "altitude_m": 1e999}', "command.altitude_m: expected a finite number"),
    (b'{"v": 1, "command": "arm", "mission_id": 5}', "command.mission_id: expected text"),
    (b"[" * 50_000, "nested too deeply"),
])
def test_bad_commands_name_what_is_wrong(data, field):
    with pytest.raises(zc.PayloadError, match=field.replace("(", r"\(").replace(".", r"\.")):
        zc.decode_command_request(data)


def test_telemetry_errors_name_the_field():
    obj = json.loads(zc.encode_telemetry(telemetry()))
    obj["position_w_m"] = [0.0, 1.0]
    with pytest.raises(zc.PayloadError, match=r"telemetry\.position_w_m: expected 3 numbers, got 2"):
        zc.decode_telemetry(json.dumps(obj).encode())
    del obj["position_w_m"]
    with pytest.raises(zc.PayloadError, match=r"telemetry\.position_w_m: missing"):
        zc.decode_telemetry(json.dumps(obj).encode())
    obj = json.loads(zc.encode_telemetry(telemetry()))
    obj["armed"] = 1
    with pytest.raises(zc.PayloadError, match=r"telemetry\.armed: expected true or false"):
        zc.decode_telemetry(json.dumps(obj).encode())
    with pytest.raises(zc.PayloadError, match="rejected mission needs at least one reason"):
        zc.decode_mission_reply(b'{"v":1,"accepted":false,"mission_id":"","name":"","step_count":0,"started":false,"reasons":[]}')


# --- fuzz: any bytes → a message or PayloadError, nothing else -------------------------------------

GOOD = {
    "telemetry": zc.encode_telemetry(telemetry()),
    "event": zc.encode_event(zc.EventMessage("sim1", 1.0, 0, "info", "armed")),
    "mission request": zc.encode_mission_request(zc.MissionRequest("a.yaml", "steps: []")),
    "mission reply": zc.encode_mission_reply(zc.MissionReply(True, "x", "a", 1, False, ())),
    "command": zc.encode_command_request(zc.CommandRequest("takeoff", altitude_m=1.0)),
    "command reply": zc.encode_command_reply(zc.CommandReply("arm", True, ())),
    "error": zc.encode_error(zc.ErrorReply("x")),
    "ground": zc.encode_ground(zc.GroundHeartbeat("gcs", 1.0)),
    "info": zc.encode_info(vehicle_info("sim1", vm.VehicleParams(), FlightConfig(), 50.0)),
}

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=8)


def _mutations(name: str):
    """Bytes near a valid message: a field replaced, removed or added, bytes cut or flipped."""
    good = GOOD[name]
    obj = json.loads(good)
    keys = sorted(obj)

    def replace(key, value):
        o = dict(obj)
        o[key] = value
        return json.dumps(o).encode()

    def drop(key):
        o = dict(obj)
        o.pop(key, None)
        return json.dumps(o).encode()

    def flip(i, b):
        data = bytearray(good)
        data[i % len(data)] = b
        return bytes(data)

    return st.one_of(
        st.binary(max_size=300),
        st.builds(replace, st.sampled_from(keys), json_values),
        st.builds(drop, st.sampled_from(keys)),
        st.builds(lambda n: good[:n], st.integers(0, len(good))),
        st.builds(flip, st.integers(0, 10 ** 6), st.integers(0, 255)),
        st.builds(lambda v: json.dumps(v).encode(), json_values),
    )


def _check_decoder(name: str, data: bytes) -> None:
    try:
        result = zc.DECODERS[name](data)
    except zc.PayloadError as exc:
        assert str(exc)
        return
    assert result is not None


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(GOOD))
def test_fuzz_every_decoder_raises_only_payload_error(name):
    seen = []

    @FUZZ
    @given(st.lists(_mutations(name), min_size=BATCH, max_size=BATCH))
    def run(batch):
        for data in batch:
            _check_decoder(name, data)
        seen.append(len(batch))

    run()
    assert sum(seen) >= examples(1_000) * BATCH
