"""Issue 16, items 5 and 6, and "one validation for every way a value enters": the limits on
what is accepted at all, on the real parsers and codecs (files in tmp_path, real bytes).

Each limit is a named constant; its error names the limit and the file, line and field.
The command lines over the same files are in tests/test_bad_files.py.
"""

from __future__ import annotations

import json
import pytest

from companion.config_file import MAX_TEXT_FILE_BYTES, ConfigError, load_toml_file, read_text_file
from companion.links import zenoh_contract as zc
from companion.mission import (
    MAX_DURATION_S,
    MAX_LAPS,
    MAX_MISSION_BYTES,
    MAX_NAME_CHARS,
    MAX_STEPS,
    Hover,
    Mission,
    MissionRejected,
    Takeoff,
    load_mission,
    read_mission_file,
    validate,
)

HEAD = "format: morphquad-mission\nversion: 1\nname: t\nsteps:\n"


def rejected(text: str) -> str:
    with pytest.raises(MissionRejected) as err:
        load_mission(text, "m.yaml")
    return str(err.value)


# --- missions ------------------------------------------------------------------------------------


@pytest.mark.parametrize("step, expected", [
    ("{kind: hover, duration_s: 1.0e+300}", "m.yaml:6: steps[1].duration_s: must be at most 3600 s (MAX_DURATION_S), got 1e+300"),
    ("{kind: hover, duration_s: 1.0, at_s: 1.0e+300}", "m.yaml:6: steps[1].at_s: must be at most 3600 s (MAX_DURATION_S), got 1e+300"),
    ("{kind: circle, centre_m: [0, 0], altitude_m: 1.0, radius_m: 0.5, period_s: 5.0, laps: 1.0e+300}",
     "m.yaml:6: steps[1].laps: must be at most 100 (MAX_LAPS), got 1e+300"),
    ("{kind: circle, centre_m: [0, 0], altitude_m: 1.0, radius_m: 0.5, period_s: 100.0, laps: 40}",
     "m.yaml:6: steps[1].laps: laps × period_s = 4000 s is longer than 3600 s (MAX_DURATION_S)"),
    ("{kind: release, hold_s: 1.0e+300}", "m.yaml:6: steps[1].hold_s: must be at most 3600 s (MAX_DURATION_S)"),
])
def test_durations_and_laps_beyond_the_limits_reject_the_mission(step, expected):
    message = rejected(HEAD + "  - {kind: takeoff, altitude_m: 1.0}\n  - " + step + "\n")
    assert expected in message, message


def test_more_steps_than_max_steps_are_refused_quickly():
    text = HEAD + "  - {kind: hover, duration_s: 1.0}\n" * (MAX_STEPS + 1)
    message = rejected(text)
    assert f"m.yaml:5: steps: {MAX_STEPS + 1} steps; at most {MAX_STEPS} (MAX_STEPS)" in message
    assert len(HEAD + "  - {kind: hover, duration_s: 1.0}\n" * MAX_STEPS) < MAX_MISSION_BYTES
    load_mission(HEAD + "  - {kind: takeoff, altitude_m: 1.0}\n" + "  - {kind: hover, duration_s: 1.0}\n" * (MAX_STEPS - 1),
                 "m.yaml")  # exactly the limit loads


def test_a_mission_larger_than_max_mission_bytes_is_refused_before_it_is_parsed():
    text = HEAD + "  - {kind: land}\n" + "#" * MAX_MISSION_BYTES + "\n"
    assert rejected(text) == f"m.yaml: larger than the limit of {MAX_MISSION_BYTES} bytes (MAX_MISSION_BYTES)"


def test_names_longer_than_the_limit_are_refused():
    long = "n" * (MAX_NAME_CHARS + 1)
    message = rejected(HEAD.replace("name: t", f"name: {long}") + "  - {kind: land}\n")
    assert f"m.yaml:3: name: {MAX_NAME_CHARS + 1} characters; at most {MAX_NAME_CHARS} (MAX_NAME_CHARS)" in message
    text = (HEAD.replace("steps:\n", f"objects:\n  {long}: {{position_m: [0, 0, 0], size_m: [0.1, 0.1, 0.1]}}\nsteps:\n")
            + "  - {kind: land}\n")
    assert f"a name of {MAX_NAME_CHARS + 1} characters; at most {MAX_NAME_CHARS} (MAX_NAME_CHARS)" in rejected(text)


def test_a_mission_built_in_code_is_held_to_the_same_limits():
    """MAVLink plans and programs build Missions without text: the envelope check applies the limits."""
    from companion.flight import FlightCore
    from companion.vehicle import VehicleParams

    envelope = FlightCore(VehicleParams()).envelope
    mission = Mission("m", (Takeoff(1.0), Hover(1e300), Hover(1.0, at_s=MAX_DURATION_S * 2)))
    messages = [str(e) for e in validate(mission, envelope)]
    assert "<mission>: steps[1].duration_s: 1e+300 s is longer than 3600 s (MAX_DURATION_S)" in messages, messages
    assert "<mission>: steps[2].at_s: 7200 s is longer than 3600 s (MAX_DURATION_S)" in messages, messages
    assert validate(Mission("m", (Takeoff(1.0), Hover(MAX_DURATION_S))), envelope) == []
    assert MAX_LAPS == 100.0


# --- files ---------------------------------------------------------------------------------------


def test_dev_zero_is_read_only_up_to_the_limit():
    with pytest.raises(ConfigError) as err:
        read_text_file("/dev/zero")
    assert str(err.value) == (f"/dev/zero: larger than the limit of {MAX_TEXT_FILE_BYTES} bytes (MAX_TEXT_FILE_BYTES); "
                              "is this the right file?")
    with pytest.raises(MissionRejected) as err:
        read_mission_file("/dev/zero")
    assert "MAX_MISSION_BYTES" in str(err.value)


@pytest.mark.parametrize("data, expected", [
    (b'a = 1\nb = "caf\xe9"\n', "x.toml:2: not UTF-8 text (byte 0xe9 at offset 14, line 2); save the file as UTF-8"),
    ("a = 1\n".encode("utf-16"), "x.toml:1: UTF-16 text (byte-order mark at offset 0); save the file as UTF-8"),
    (b"a = 1\n\n\x00b = 2\n", "x.toml:3: a NUL byte: a binary file, not text (offset 7, line 3)"),
    (b"a = 1\n\xff\x00", "x.toml:2: not UTF-8 text (byte 0xff at offset 6, line 2)"),
])
def test_a_file_that_is_not_utf8_text_names_its_line_and_byte_offset(tmp_path, data, expected):
    path = tmp_path / "x.toml"
    path.write_bytes(data)
    for read in (load_toml_file, read_text_file):
        with pytest.raises(ConfigError) as err:
            read(path)
        assert str(err.value).startswith(str(tmp_path / expected)), str(err.value)
    with pytest.raises(MissionRejected) as err:
        read_mission_file(str(path))
    assert str(err.value).startswith(str(tmp_path / expected))


def test_a_utf8_byte_order_mark_is_allowed(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbfa = 1\n")
    assert load_toml_file(path).data == {"a": 1}


def test_the_vehicle_and_gains_files_are_held_to_the_parameter_ranges(tmp_path):
    from companion.control.gains import load_gains
    from companion.vehicle import load_vehicle_params

    (tmp_path / "v.toml").write_text("[mass]\nbody_kg = 1000.0\n", encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_vehicle_params(str(tmp_path / "v.toml"))
    assert "v.toml:2: mass.body_kg: 1000 kg is outside the allowed range 0.001..10 kg (parameter MQ_M_BODY" in str(err.value)
    (tmp_path / "g.toml").write_text("[observer]\nk_f = [0.5, 0.5, 1e6]\n", encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_gains(tmp_path / "g.toml")
    assert "g.toml:2: observer.k_f: [2] = 1e+06 1/s is outside the allowed range 0..50 1/s (parameter MQ_DOB_KF_Z" \
        in str(err.value)


# --- Zenoh payloads ------------------------------------------------------------------------------


def test_a_duplicate_json_key_is_refused_not_the_last_one_taken():
    """A "hold" then "disarm" in one command disarmed; now the payload is refused whole."""
    with pytest.raises(zc.PayloadError) as err:
        zc.decode_command_request(b'{"v": 1, "command": "hold", "command": "disarm"}')
    assert str(err.value) == "command: the key 'command' is given twice; each key at most once"
    with pytest.raises(zc.PayloadError, match="the key 'start' is given twice"):
        zc.decode_mission_request(b'{"v": 1, "file_name": "m", "text": "", "start": false, "start": true}')


def test_a_mission_id_longer_than_the_limit_is_refused():
    for decode, body in ((zc.decode_mission_request, {"file_name": "m.yaml", "text": "x"}),
                         (zc.decode_command_request, {"command": "start"})):
        data = json.dumps({"v": 1, **body, "mission_id": "a" * 500_000}).encode()
        with pytest.raises(zc.PayloadError) as err:
            decode(data)
        assert f"mission_id: 500000 characters; at most {zc.MAX_MISSION_ID_CHARS} (MAX_MISSION_ID_CHARS)" in str(err.value)
    with pytest.raises(zc.PayloadError, match="mission_id 'caf\u00e9': ASCII letters"):
        zc.decode_command_request(json.dumps({"v": 1, "command": "start", "mission_id": "caf\u00e9"}).encode())
    ok = zc.decode_mission_request(json.dumps({"v": 1, "file_name": "m", "text": "x",
                                               "mission_id": "a" * zc.MAX_MISSION_ID_CHARS}).encode())
    assert ok.mission_id == "a" * zc.MAX_MISSION_ID_CHARS

