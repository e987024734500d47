"""Mission file format: loading, precise rejection, envelope checks, and fuzzing of the loader."""

from __future__ import annotations

import ast
import dataclasses
import math
import sys
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from tests.fuzzing import examples
from hypothesis import strategies as st

from companion.mission import (
    Circle,
    Direction,
    Envelope,
    FoldPreset,
    Gap,
    Goto,
    Grasp,
    Hover,
    Land,
    Mission,
    MissionDefaults,
    MissionError,
    MissionObject,
    MissionRejected,
    Morph,
    Release,
    Takeoff,
    TraverseGap,
    load_and_validate,
    load_mission,
    validate,
)

RAD = math.radians
HEADER = "format: morphquad-mission\nversion: 1\nname: test\n"  # lines 1-3; "steps:" is line 4

# Paper vehicle (41 cm stretched, 32 cm folded overall width, 0-70 deg fold from a 0-50 deg servo) in a lab.
PAPER_ENVELOPE = Envelope(
    geofence_min_w_m=(-3.0, -3.0, 0.0),
    geofence_max_w_m=(3.0, 3.0, 2.5),
    max_speed_m_s=1.0,
    max_accel_m_s2=2.0,
    max_vertical_speed_m_s=0.8,
    fold_min_rad=0.0,
    fold_max_rad=RAD(70),
    servo_max_rad=RAD(50),
    max_fold_rate_rad_s=RAD(400),
    width_stretched_m=0.41,
    width_folded_m=0.32,
    gap_margin_m=0.03,
    min_altitude_m=0.3,
)

GOOD = """\
format: morphquad-mission
version: 1
name: every step
description: one of each kind
defaults:
  speed_m_s: 0.8
  accel_m_s2: 1.5
  yaw_deg: 90
objects:
  box:
    position_m: [0.0, 1.0, 0.0]
    size_m: [0.12, 0.15, 0.19]
gaps:
  door:
    centre_m: [2.0, 0.0, 1.0]
    width_m: 0.43
    height_m: 0.5
    normal_deg: 180
    wall_thickness_m: 0.05
steps:
  - kind: takeoff
    altitude_m: 1.2
  - kind: goto
    position_m: [0.5, 0.0, 1.2]
    speed_m_s: 0.6
  - kind: hover
    duration_s: 2
    position_m: [0.5, 0.0, 1.2]
  - kind: morph
    servo_deg: 50
    at_s: 2.85
  - kind: morph
    fold_deg: stretched
    rate_deg_s: 120
    parallel: true
    at_s: 7.85
  - kind: circle
    centre_m: [0.0, 0.6]
    altitude_m: 1.2
    radius_m: 0.6
    period_s: 5
    laps: 2
    direction: cw
    start_phase_deg: 90
  - kind: grasp
    object: box
    hold_s: 1.5
  - kind: release
  - kind: traverse_gap
    gap: door
    margin_m: 0.04
  - kind: morph
    fold_deg: 35
  - kind: land
    speed_m_s: 0.25
"""


def rejected(text: str, filename: str = "m.yaml") -> tuple[MissionError, ...]:
    """The errors of a mission that must be rejected."""
    with pytest.raises(MissionRejected) as info:
        load_mission(text, filename)
    assert info.value.errors, "a rejection must carry at least one error"
    return info.value.errors


def envelope_errors(text: str, envelope: Envelope = PAPER_ENVELOPE) -> list[MissionError]:
    """Envelope violations of a mission that loads."""
    return validate(load_mission(text, "m.yaml"), envelope)


def with_envelope(**changes: object) -> Envelope:
    return dataclasses.replace(PAPER_ENVELOPE, **changes)


# --------------------------------------------------------------------------- loading


def test_good_mission_loads_every_step_kind_in_si_units() -> None:
    mission = load_mission(GOOD, "good.yaml")
    assert mission.name == "every step"
    assert mission.description == "one of each kind"
    assert mission.defaults == MissionDefaults(speed_m_s=0.8, accel_m_s2=1.5, yaw_rad=RAD(90))
    assert mission.objects == (MissionObject("box", (0.0, 1.0, 0.0), (0.12, 0.15, 0.19)),)
    assert mission.gaps == (Gap("door", (2.0, 0.0, 1.0), 0.43, 0.5, math.pi, 0.05),)
    assert mission.steps == (
        Takeoff(altitude_m=1.2, speed_m_s=0.5),
        Goto(position_w_m=(0.5, 0.0, 1.2), speed_m_s=0.6, accel_m_s2=1.5, yaw_rad=RAD(90)),
        Hover(duration_s=2.0, position_w_m=(0.5, 0.0, 1.2)),
        Morph(servo_rad=RAD(50), at_s=2.85),
        Morph(preset=FoldPreset.STRETCHED, rate_rad_s=RAD(120), parallel=True, at_s=7.85),
        Circle((0.0, 0.6), 1.2, 0.6, 5.0, 2.0, Direction.CW, RAD(90)),
        Grasp("box", approach_height_m=0.3, descend_speed_m_s=0.2, hold_s=1.5),
        Release(hold_s=1.0),
        TraverseGap("door", margin_m=0.04),
        Morph(fold_rad=RAD(35)),
        Land(speed_m_s=0.25),
    )
    assert all(isinstance(v, float) for v in mission.steps[1].position_w_m)
    assert validate(mission, PAPER_ENVELOPE) == []
    assert load_and_validate(GOOD, "good.yaml", PAPER_ENVELOPE) == mission


def test_loaded_values_know_their_lines() -> None:
    source = load_mission(GOOD, "good.yaml").source
    assert source.file == "good.yaml"
    assert source.ref("steps[0]").line == 21
    assert source.ref("steps[1].position_m").line == 24
    assert source.ref("steps[1].accel_m_s2").field == "defaults.accel_m_s2"  # inherited
    assert source.ref("steps[1].accel_m_s2").line == 7
    assert source.ref("steps[10].speed_m_s").line == 55
    assert source.ref("steps[0].speed_m_s").implicit  # built-in default
    assert source.ref("steps[1].position_m[2]").field == "steps[1].position_m[2]"


def test_missions_compare_by_content_not_by_file() -> None:
    a, b = load_mission(GOOD, "a.yaml"), load_mission("\n# moved down a line\n" + GOOD, "b.yaml")
    assert a == b and hash(a) == hash(b)
    assert a.source.ref("steps[0]").line + 2 == b.source.ref("steps[0]").line


def test_dataclasses_are_frozen_and_slotted() -> None:
    step = load_mission(GOOD).steps[1]
    with pytest.raises(dataclasses.FrozenInstanceError):
        step.speed_m_s = 3.0  # type: ignore[misc]
    assert not hasattr(step, "__dict__")


def test_servo_angle_maps_linearly_onto_fold_angle() -> None:
    env = PAPER_ENVELOPE
    limits = (env.fold_min_rad, env.fold_max_rad, env.servo_max_rad)
    assert Morph(servo_rad=RAD(50)).target_fold_rad(*limits) == pytest.approx(RAD(70))
    assert Morph(servo_rad=RAD(25)).target_fold_rad(*limits) == pytest.approx(RAD(35))
    assert Morph(preset=FoldPreset.FOLDED).target_fold_rad(*limits) == env.fold_max_rad
    assert Morph(preset=FoldPreset.STRETCHED).target_fold_rad(*limits) == env.fold_min_rad
    assert env.fold_from_servo_rad(RAD(10)) == pytest.approx(RAD(14))
    with pytest.raises(ValueError):
        Morph(fold_rad=0.1, servo_rad=0.1)


def test_defaults_fill_steps_and_built_ins_fill_the_rest() -> None:
    text = HEADER + (
        "defaults: {speed_m_s: 0.7, vertical_speed_m_s: 0.4, land_speed_m_s: 0.2, fold_rate_deg_s: 90}\n"
        "steps:\n"
        "  - {kind: takeoff, altitude_m: 1}\n"
        "  - {kind: goto, position_m: [1, 0, 1]}\n"
        "  - {kind: morph, fold_deg: folded}\n"
        "  - {kind: land}\n"
    )
    takeoff, goto, morph, land = load_mission(text).steps
    assert takeoff.speed_m_s == 0.4
    assert (goto.speed_m_s, goto.accel_m_s2, goto.yaw_rad) == (0.7, 1.0, None)
    assert morph.rate_rad_s == pytest.approx(RAD(90))
    assert land.speed_m_s == 0.2


def test_anchors_merge_keys_and_extension_keys_are_supported() -> None:
    text = HEADER + (
        "x-slow: &slow {kind: goto, speed_m_s: 0.3}\n"
        "steps:\n"
        "  - <<: *slow\n"
        "    position_m: [0, 0, 1]\n"
        "  - {<<: *slow, position_m: [1, 0, 1], speed_m_s: 0.2}\n"
    )
    first, second = load_mission(text).steps
    assert (first.position_w_m, first.speed_m_s) == ((0.0, 0.0, 1.0), 0.3)
    assert second.speed_m_s == 0.2  # a key written in the step beats the merged one


# --------------------------------------------------------------------------- rejection, one problem each

STEP = HEADER + "steps:\n"  # the first step starts on line 5

BAD_CASES = [
    # id, text, line, field, words the message must contain
    ("malformed yaml", STEP + "  - kind: goto\n    position_m: [1, 2\n", 7, "", ["invalid YAML", "flow sequence"]),
    ("bad indentation", STEP + "  - kind: hover\n   duration_s: 1\n", 6, "", ["invalid YAML"]),
    ("wrong format", "format: px4-plan\nversion: 1\nname: t\nsteps:\n  - kind: land\n", 1, "format",
     ["morphquad-mission", "px4-plan"]),
    ("wrong version", "format: morphquad-mission\nversion: 2\nname: t\nsteps:\n  - kind: land\n", 2, "version",
     ["unsupported version '2'", "version 1"]),
    ("unknown step kind", STEP + "  - kind: orbit\n", 5, "steps[0].kind",
     ["'orbit'", "takeoff, goto, hover, morph, circle, grasp, release, traverse_gap, land"]),
    ("unknown key", STEP + "  - kind: goto\n    position_m: [1, 2, 1]\n    sped_m_s: 1\n", 7, "steps[0].sped_m_s",
     ["unknown key 'sped_m_s'", "did you mean 'speed_m_s'"]),
    ("radians in a file", STEP + "  - kind: goto\n    position_m: [1, 2, 1]\n    yaw_rad: 1\n", 7,
     "steps[0].yaw_rad", ["did you mean 'yaw_deg'"]),
    ("missing required field", STEP + "  - kind: takeoff\n    speed_m_s: 0.3\n", 5, "steps[0].altitude_m",
     ["missing required field 'altitude_m'"]),
    ("missing kind", STEP + "  - altitude_m: 1\n", 5, "steps[0].kind", ["missing required field 'kind'"]),
    ("string for a number", STEP + "  - kind: goto\n    position_m: [1, two, 1]\n", 6, "steps[0].position_m[1]",
     ["expected a number", "'two'"]),
    ("bool is not a number", STEP + "  - kind: hover\n    duration_s: true\n", 6, "steps[0].duration_s",
     ["expected a number", "boolean"]),
    ("number YAML reads as text", STEP + "  - kind: hover\n    duration_s: 1e3\n", 6, "steps[0].duration_s",
     ["'1e3'", "1.0e+3"]),
    ("nan", STEP + "  - kind: goto\n    position_m: [1, 2, .nan]\n", 6, "steps[0].position_m[2]",
     ["finite", ".nan"]),
    ("inf", STEP + "  - kind: circle\n    centre_m: [0, 0]\n    altitude_m: 1\n    radius_m: .inf\n"
     "    period_s: 5\n    laps: 1\n", 8, "steps[0].radius_m", ["finite", ".inf"]),
    ("negative duration", STEP + "  - kind: hover\n    duration_s: -2.5\n", 6, "steps[0].duration_s",
     [">= 0", "-2.5", "negative"]),
    ("negative at_s", STEP + "  - kind: land\n    at_s: -1\n", 6, "steps[0].at_s", [">= 0", "-1", "mission started"]),
    ("duplicate key", STEP + "  - kind: goto\n    position_m: [1, 2, 1]\n    position_m: [1, 2, 2]\n", 7,
     "steps[0].position_m", ["duplicate key 'position_m'", "line 6"]),
    ("undefined object", HEADER + "objects:\n  box: {position_m: [0, 0, 0], size_m: [0.1, 0.1, 0.1]}\n"
     "steps:\n  - kind: grasp\n    object: bx\n", 8, "steps[0].object", ["undefined object 'bx'", "'box'"]),
    ("undefined gap", STEP + "  - kind: traverse_gap\n    gap: door\n", 6, "steps[0].gap",
     ["undefined gap 'door'", "no 'gaps:'"]),
    ("mass in a mission", HEADER + "objects:\n  box:\n    position_m: [0, 0, 0]\n    size_m: [0.1, 0.1, 0.1]\n"
     "    mass_kg: 0.077\nsteps:\n  - kind: land\n", 8, "objects.box.mass_kg", ["mass", "must not be told"]),
    ("fold and servo together", STEP + "  - kind: morph\n    fold_deg: 30\n    servo_deg: 20\n", 7,
     "steps[0].servo_deg", ["mutually exclusive"]),
    ("unknown fold word", STEP + "  - kind: morph\n    fold_deg: half\n", 6, "steps[0].fold_deg",
     ["'folded'", "'stretched'", "'half'"]),
    ("wrong vector length", STEP + "  - kind: goto\n    position_m: [1, 2]\n", 6, "steps[0].position_m",
     ["3 numbers", "got 2"]),
    ("at_s going back", STEP + "  - {kind: hover, duration_s: 1, at_s: 5}\n  - {kind: hover, duration_s: 1, "
     "at_s: 3}\n", 6, "steps[1].at_s", ["3 s", "5 s", "must not decrease"]),
    ("release without grasp", STEP + "  - kind: release\n", 5, "steps[0]", ["without a grasp"]),
    ("unsafe tag", STEP + "  - kind: hover\n    duration_s: !!python/object/apply:os.system [ls]\n", 6,
     "steps[0].duration_s", ["expected a single value"]),
    ("unknown top-level key", HEADER + "stpes: []\nsteps:\n  - kind: land\n", 4, "stpes", ["did you mean 'steps'"]),
    ("empty steps", HEADER + "steps: []\n", 4, "steps", ["at least one step"]),
    ("empty file", "", 1, "", ["empty"]),
    ("not a mapping", "- kind: land\n", 1, "", ["expected a mission"]),
    ("non-text key", STEP + "  - kind: land\n    1: 2\n", 6, "steps[0]", ["keys must be text", "number 1"]),
    ("bad direction", STEP + "  - {kind: circle, centre_m: [0, 0], altitude_m: 1, radius_m: 1, period_s: 9, "
     "laps: 1, direction: left}\n", 5, "steps[0].direction", ["'ccw' or 'cw'", "'left'"]),
]


@pytest.mark.parametrize(("text", "line", "field", "words"), [c[1:] for c in BAD_CASES],
                         ids=[c[0] for c in BAD_CASES])
def test_each_bad_case_gives_exactly_one_precise_error(text: str, line: int, field: str, words: list[str]) -> None:
    errors = rejected(text, "bad.yaml")
    assert len(errors) == 1, "\n".join(map(str, errors))
    error = errors[0]
    assert (error.file, error.line, error.field) == ("bad.yaml", line, field)
    for word in words:
        assert word in error.message, f"{word!r} not in {error.message!r}"


def test_all_errors_of_a_file_are_reported_in_file_order() -> None:
    text = HEADER + (
        "defaults: {speed_m_s: fast}\n"            # 4
        "steps:\n"                                  # 5
        "  - kind: goto\n"                          # 6
        "    position_m: [1, 2]\n"                  # 7
        "  - kind: hover\n"                         # 8
        "    duration_s: -1\n"                      # 9
        "  - kind: jump\n"                          # 10
        "  - kind: land\n"                          # 11
        "    speed_m_s: 0.3\n"                      # 12
        "    speed_m_s: 0.2\n"                      # 13
    )
    errors = rejected(text, "many.yaml")
    assert [(e.line, e.field) for e in errors] == [
        (4, "defaults.speed_m_s"),
        (7, "steps[0].position_m"),
        (9, "steps[1].duration_s"),
        (10, "steps[2].kind"),
        (13, "steps[3].speed_m_s"),
    ]


def test_rejection_lists_every_error_as_file_line_field_message() -> None:
    with pytest.raises(MissionRejected) as info:
        load_mission(STEP + "  - kind: hover\n    duration_s: -1\n  - kind: jump\n", "lab/m1.yaml")
    lines = str(info.value).splitlines()
    assert lines[0] == "lab/m1.yaml:6: steps[0].duration_s: must be >= 0, got -1; a duration cannot be negative"
    assert lines[1].startswith("lab/m1.yaml:7: steps[1].kind: unknown step kind 'jump'")
    assert len(lines) == 2


def test_grasp_bookkeeping_catches_double_grasp_and_morph_while_holding() -> None:
    text = HEADER + (
        "objects: {b: {position_m: [0, 0, 0], size_m: [0.1, 0.1, 0.1]}}\n"
        "steps:\n"
        "  - {kind: grasp, object: b}\n"          # 6
        "  - {kind: morph, fold_deg: 0}\n"         # 7
        "  - {kind: grasp, object: b}\n"           # 8
    )
    errors = rejected(text)
    assert [(e.line, e.field) for e in errors] == [(7, "steps[1]"), (8, "steps[2]")]
    assert "release" in errors[0].message and "'b'" in errors[1].message


# --------------------------------------------------------------------------- envelope


def test_waypoint_outside_geofence_and_speed_above_max_carry_the_numbers() -> None:
    errors = envelope_errors(STEP + "  - kind: goto\n    position_m: [3.5, 0, 0.1]\n    speed_m_s: 1.5\n")
    assert [(e.line, e.field) for e in errors] == [
        (6, "steps[0].position_m[0]"), (6, "steps[0].position_m[2]"), (7, "steps[0].speed_m_s")]
    assert "x = 3.50 m" in errors[0].message and "maximum x = 3.00 m" in errors[0].message
    assert "z = 0.10 m" in errors[1].message and "minimum altitude 0.30 m" in errors[1].message
    assert "1.50 m/s" in errors[2].message and "1.00 m/s" in errors[2].message


def test_takeoff_above_geofence_and_too_fast() -> None:
    errors = envelope_errors(STEP + "  - kind: takeoff\n    altitude_m: 3\n    speed_m_s: 1.2\n")
    assert [(e.line, e.field) for e in errors] == [(6, "steps[0].altitude_m"), (7, "steps[0].speed_m_s")]
    assert "3.00 m" in errors[0].message and "2.50 m" in errors[0].message
    assert "1.20 m/s" in errors[1].message and "0.80 m/s" in errors[1].message


def test_fold_and_servo_angles_outside_range_and_rate_too_high() -> None:
    errors = envelope_errors(STEP + "  - {kind: morph, fold_deg: 80, rate_deg_s: 500}\n"
                             "  - {kind: morph, servo_deg: 60}\n  - {kind: morph, fold_deg: -5}\n")
    fields = [e.field for e in errors]
    assert fields == ["steps[0].fold_deg", "steps[0].rate_deg_s", "steps[1].servo_deg", "steps[2].fold_deg"]
    assert "80.0 deg" in errors[0].message and "0.0 to 70.0 deg" in errors[0].message
    assert "500.0 deg/s" in errors[1].message and "400.0 deg/s" in errors[1].message
    assert "60.0 deg" in errors[2].message and "50.0 deg" in errors[2].message
    assert "-5.0 deg" in errors[3].message


def test_circle_too_fast_and_outside_geofence() -> None:
    errors = envelope_errors(STEP + "  - {kind: circle, centre_m: [2.6, 0], altitude_m: 1, radius_m: 0.6, "
                             "period_s: 2, laps: 1}\n")
    by_field = {e.field: e.message for e in errors if e.field != "steps[0].period_s"}
    assert set(by_field) == {"steps[0].centre_m[0]"}
    assert "x = 3.20 m" in by_field["steps[0].centre_m[0]"] and "3.00 m" in by_field["steps[0].centre_m[0]"]
    speed = [e.message for e in errors if "speed" in e.message and e.field == "steps[0].period_s"]
    assert len(speed) == 1 and "1.88 m/s" in speed[0] and "1.00 m/s" in speed[0]


def test_the_paper_circle_fits_the_paper_envelope() -> None:
    # r = 0.6 m, one lap in 5 s: 0.75 m/s, 0.95 m/s^2.
    text = STEP + "  - {kind: circle, centre_m: [0, 0.6], altitude_m: 1.2, radius_m: 0.6, period_s: 5, laps: 3}\n"
    assert envelope_errors(text) == []
    slow = with_envelope(max_speed_m_s=0.7)
    assert [e.field for e in envelope_errors(text, slow)] == ["steps[0].period_s"]


def test_a_default_above_the_limit_is_reported_once_at_the_default() -> None:
    text = HEADER + ("defaults: {speed_m_s: 2.0}\nsteps:\n  - {kind: goto, position_m: [0, 0, 1]}\n"
                     "  - {kind: goto, position_m: [1, 0, 1]}\n")
    errors = envelope_errors(text)
    assert [(e.line, e.field) for e in errors] == [(4, "defaults.speed_m_s")]
    assert "2.00 m/s" in errors[0].message


def test_a_built_in_default_above_the_limit_says_so() -> None:
    errors = envelope_errors(STEP + "  - {kind: goto, position_m: [0, 0, 1]}\n", with_envelope(max_speed_m_s=0.3))
    assert len(errors) == 1 and errors[0].line == 5
    assert "0.50 m/s" in errors[0].message and "built-in default" in errors[0].message


GAP_MISSION = HEADER + (
    "gaps:\n"
    "  slot: {centre_m: [1.5, 0, 1.0], width_m: %s, height_m: 0.4, normal_deg: 0, wall_thickness_m: 0.1}\n"
    "steps:\n"
    "  - kind: takeoff\n"
    "    altitude_m: 1.0\n"
    "  - kind: traverse_gap\n"          # line 9
    "    gap: slot\n"                   # line 10
    "  - kind: land\n"
)


def test_traverse_gap_of_the_paper_needs_folding() -> None:
    # 43 cm passage; 41 cm stretched + 3 cm margin does not fit, 32 cm folded + 3 cm does.
    text = GAP_MISSION % "0.43"
    assert envelope_errors(text) == []
    mission = load_and_validate(text, "gap.yaml", PAPER_ENVELOPE)
    assert mission.steps[1] == TraverseGap("slot")

    errors = envelope_errors(text, with_envelope(fold_allowed=False))
    assert len(errors) == 1
    assert (errors[0].line, errors[0].field) == (10, "steps[1].gap")
    for width in ("0.43 m", "0.41 m", "0.32 m", "0.03 m"):
        assert width in errors[0].message, errors[0].message
    assert "not allowed" in errors[0].message


def test_a_gap_the_stretched_vehicle_fits_needs_no_folding() -> None:
    assert envelope_errors(GAP_MISSION % "0.44", with_envelope(fold_allowed=False)) == []  # exactly 0.41 + 0.03


def test_a_gap_too_narrow_even_folded() -> None:
    errors = envelope_errors(GAP_MISSION % "0.30")
    assert [e.message for e in errors] == ["gap 'slot' is 0.30 m wide; the folded vehicle needs 0.32 m + 0.03 m margin"]
    assert errors[0].line == 10
    # The folded vehicle alone would fit 0.34 m; with the margin it does not. 0.35 m fits exactly.
    assert [e.field for e in envelope_errors(GAP_MISSION % "0.34")] == ["steps[1].gap"]
    assert envelope_errors(GAP_MISSION % "0.35") == []


def test_a_gap_margin_below_the_minimum() -> None:
    text = (GAP_MISSION % "0.43").replace("gap: slot\n", "gap: slot\n    margin_m: 0.01\n")
    errors = envelope_errors(text)
    assert [(e.line, e.field) for e in errors] == [(11, "steps[1].margin_m")]
    assert "0.01 m" in errors[0].message and "0.03 m" in errors[0].message


def test_folding_forbidden_rejects_fold_steps_and_grasps_but_not_stretching() -> None:
    text = HEADER + (
        "objects: {b: {position_m: [0, 0, 0], size_m: [0.1, 0.1, 0.1]}}\n"
        "steps:\n"
        "  - {kind: morph, fold_deg: folded}\n"     # 6
        "  - {kind: morph, fold_deg: stretched}\n"  # 7
        "  - {kind: grasp, object: b}\n"            # 8
        "  - {kind: release}\n"
    )
    errors = envelope_errors(text, with_envelope(fold_allowed=False))
    assert [(e.line, e.field) for e in errors] == [(6, "steps[0].fold_deg"), (8, "steps[2]")]
    assert "70.0 deg" in errors[0].message


def test_grasp_approach_above_the_geofence() -> None:
    text = HEADER + ("objects: {shelf_box: {position_m: [0, 0, 2.0], size_m: [0.1, 0.1, 0.3]}}\nsteps:\n"
                     "  - {kind: grasp, object: shelf_box, approach_height_m: 0.4}\n  - {kind: release}\n")
    errors = envelope_errors(text)
    assert [e.field for e in errors] == ["steps[0].approach_height_m"]
    assert "2.70 m" in errors[0].message and "2.50 m" in errors[0].message


def test_load_and_validate_reports_format_and_envelope_errors_together() -> None:
    text = STEP + "  - kind: goto\n    position_m: [9, 0, 1]\n  - kind: hover\n    duration_s: -1\n"
    with pytest.raises(MissionRejected) as info:
        load_and_validate(text, "both.yaml", PAPER_ENVELOPE)
    assert [(e.line, e.field) for e in info.value.errors] == [(6, "steps[0].position_m[0]"),
                                                             (8, "steps[1].duration_s")]


def test_a_mission_built_in_code_is_validated_without_lines() -> None:
    mission = Mission(name="code", steps=(Goto((0.0, 0.0, 5.0)),))
    errors = validate(mission, PAPER_ENVELOPE)
    assert [(e.line, e.field) for e in errors] == [(None, "steps[0].position_m[2]")]
    assert str(errors[0]).startswith("<mission>: steps[0].position_m[2]: waypoint z = 5.00 m")


def test_every_example_in_the_format_documentation_is_a_valid_mission() -> None:
    readme = Path(__file__).resolve().parents[1] / "deploy" / "missions" / "README.md"
    blocks = readme.read_text().split("```yaml\n")[1:]
    assert len(blocks) >= 3
    kinds: set[str] = set()
    for i, block in enumerate(blocks):
        mission = load_and_validate(block.split("```")[0], f"README.md example {i}", PAPER_ENVELOPE)
        kinds |= {step.kind for step in mission.steps}
    assert kinds == {"takeoff", "goto", "hover", "morph", "circle", "grasp", "release", "traverse_gap", "land"}


# --------------------------------------------------------------------------- purity


def test_mission_package_imports_only_stdlib_numpy_yaml_and_mypy_extensions() -> None:
    # The ground station imports this package: it may lean on the core's plain data types only,
    # and on companion.config_file (read_mission_file's size-limited UTF-8 read), itself stdlib only.
    # mypy_extensions is a base dependency (one pure-Python file, which companion.control.types
    # imports too): its mypyc_attr marks the executor's classes for the compiled build.
    allowed = set(sys.stdlib_module_names) | {"numpy", "yaml", "mypy_extensions", "companion.control.types",
                                              "companion.mission", "companion.config_file"}
    package = Path(__file__).resolve().parents[1] / "companion" / "mission"
    files = sorted(package.glob("*.py"))
    config_file = package.parent / "config_file.py"
    for node in ast.walk(ast.parse(config_file.read_text(), str(config_file))):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            assert all(n.split(".")[0] in sys.stdlib_module_names for n in names), f"config_file.py imports {names}"
    assert {f.name for f in files} >= {"__init__.py", "schema.py", "loader.py", "envelope.py"}
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            else:
                continue
            for name in names:
                assert name.split(".")[0] in allowed or name.startswith(tuple(a for a in allowed if "." in a)), \
                    f"{path.name} imports {name}"


# --------------------------------------------------------------------------- fuzzing

TOKENS = ["", " ", "  ", "\n", "\t", ":", ": ", "- ", "[", "]", "{", "}", ",", "&a ", "*a", "<<: ", "? ", "#",
          "'", '"', "|", ">", "---", "...", "%YAML 1.1", "!!python/object:os.system ", "!!binary ", "!x ",
          "!!set ", "!!omap ", ".nan", "-.inf", "1e3", "0x1F", "1:30", "2001-13-01", "~", "yes", "null", "-1",
          "0", "9" * 400, "\x00", "\ufeff", "\x85", "kind: goto", "kind: morph", "at_s: -1", "fold_deg: folded",
          "servo_deg: 20", "object: box", "gap: door", "position_m: [1, 2, 3]", "steps:", "objects:"]
KEY_NAMES = ["kind", "at_s", "speed_m_s", "position_m", "fold_deg", "servo_deg", "rate_deg_s", "parallel", "gap",
             "object", "mass_kg", "altitude_m", "duration_s", "hold_s", "margin_m", "steps", "objects", "gaps", "<<"]
GOOD_DATA = yaml.safe_load(GOOD)
JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8) | st.sampled_from(
        ["folded", "stretched", "ccw", "cw", "box", "door", "goto", "morph"]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=8,
)


@st.composite
def mutated_text(draw: st.DrawFn) -> str:
    """The good mission with characters, tokens and lines deleted, inserted, duplicated or swapped."""
    text = GOOD
    for _ in range(draw(st.integers(1, 8))):
        op = draw(st.sampled_from(["delete", "insert", "token", "line", "value"]))
        i = draw(st.integers(0, len(text)))
        if op == "value":  # replace what follows one "key: " with a token
            lines = text.split("\n")
            j = draw(st.integers(0, len(lines) - 1))
            head, sep, _ = lines[j].partition(": ")
            lines[j] = head + (sep or ": ") + draw(st.sampled_from(TOKENS))
            text = "\n".join(lines)
        elif op == "delete":
            text = text[:i] + text[i + draw(st.integers(1, 20)):]
        elif op == "insert":
            text = text[:i] + draw(st.text(max_size=5)) + text[i:]
        elif op == "token":
            text = text[:i] + draw(st.sampled_from(TOKENS)) + text[i + draw(st.integers(0, 6)):]
        else:
            lines = text.split("\n")
            j, k = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            action = draw(st.sampled_from(["dup", "drop", "swap", "indent", "dedent"]))
            if action == "dup":
                lines.insert(k, lines[j])
            elif action == "drop":
                del lines[j]
            elif action == "swap":
                lines[j], lines[k] = lines[k], lines[j]
            elif action == "indent":
                lines[j] = "  " + lines[j]
            else:
                lines[j] = lines[j][2:]
            text = "\n".join(lines)
    return text


def _paths(node: object, prefix: tuple = ()) -> list[tuple]:
    """Every path (tuple of keys and indices) into a YAML data tree."""
    children = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    paths = []
    for key, child in children:
        paths.append(prefix + (key,))
        paths.extend(_paths(child, prefix + (key,)))
    return paths


@st.composite
def mutated_data(draw: st.DrawFn) -> str:
    """The good mission with values replaced, keys deleted or renamed at random places, dumped back to YAML."""
    data = yaml.safe_load(GOOD)
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(data)
        if not paths:
            break
        *parents, key = draw(st.sampled_from(paths))
        parent = data
        for p in parents:
            parent = parent[p]
        action = draw(st.sampled_from(["replace", "replace", "delete", "rename"]))
        if action == "replace" or not isinstance(parent, dict):
            parent[key] = draw(JSONISH)
        elif action == "delete":
            del parent[key]
        else:
            parent[draw(st.sampled_from(KEY_NAMES) | st.text(max_size=8))] = parent.pop(key)
    return yaml.safe_dump(data, allow_unicode=True, sort_keys=False)


@pytest.mark.slow
@settings(max_examples=examples(10000), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.text(max_size=300), mutated_text(), mutated_data()))
def test_loader_only_ever_returns_a_mission_or_raises_mission_rejected(text: str) -> None:
    try:
        mission = load_mission(text, "fuzz.yaml")
    except MissionRejected as rejection:
        assert rejection.errors
        for error in rejection.errors:
            assert isinstance(error, MissionError) and error.file == "fuzz.yaml"
            assert error.line is None or error.line >= 1
            assert error.message
        str(rejection)
    else:
        assert isinstance(mission, Mission)
        for error in validate(mission, PAPER_ENVELOPE):  # never raises either
            assert error.line is None or error.line >= 1
    try:
        load_and_validate(text, "fuzz.yaml", PAPER_ENVELOPE)
    except MissionRejected:
        pass


def test_the_fuzz_seed_mission_is_itself_valid() -> None:
    assert isinstance(load_mission(yaml.safe_dump(GOOD_DATA, sort_keys=False)), Mission)
