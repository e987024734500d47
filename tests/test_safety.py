"""The pure safety core: every arming check refuses with its reason, the failsafe table's delays,
ranking and clearing (companion/safety.py)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from companion import safety
from companion.safety import Action, FailsafeMachine, Health, SafetyConfig

CONFIG = SafetyConfig()


def healthy(**changes) -> Health:
    """A vehicle standing level in the middle of the lab with every input fresh."""
    base = Health(
        time_s=10.0, armed=False, in_air=False, mode="disarmed", mocap_age_s=0.005, mocap_jumps=0, imu_age_s=0.001,
        serial_age_s=0.002, watchdog_tripped=False, estimator_converged=True, position_error_m=0.002,
        attitude_error_rad=0.01, speed_m_s=0.0, tilt_rad=0.01, position_w_m=(0.0, 0.0, 0.05),
        geofence_min_w_m=(-3.0, -3.0, 0.0), geofence_max_w_m=(3.0, 3.0, 2.5), battery_v=12.4,
        ground_link_age_s=math.inf, ground_link_seen=False, offboard=False, offboard_age_s=math.inf,
        fold_error_rad=0.0, payload_kg=0.0, mass_drop_kg=0.0, saturated=False, finite=True, autonomous=False)
    return dataclasses.replace(base, **changes)


def test_a_healthy_vehicle_passes_every_arming_check():
    assert safety.arming_checks(healthy(), CONFIG) == ()


@pytest.mark.parametrize("changes, words", [
    ({"mocap_age_s": math.inf}, "no motion-capture pose"),
    ({"mocap_age_s": 0.5}, "motion capture stale: newest pose 500 ms"),
    ({"mocap_jumps": 3}, "motion capture jumping"),
    ({"attitude_error_rad": 0.6}, "disagree on the attitude by 34°"),
    ({"tilt_rad": 0.5}, "tilted 29°"),
    ({"imu_age_s": math.inf}, "no IMU sample"),
    ({"imu_age_s": 0.2}, "IMU stale: newest sample 200 ms"),
    ({"serial_age_s": 0.5}, "serial link to the Arduino silent for 500 ms"),
    ({"watchdog_tripped": True}, "motor watchdog is tripped"),
    ({"battery_v": math.nan}, "battery voltage unknown"),
    ({"battery_v": 10.9}, "battery 10.90 V below the arming threshold 11.10 V"),
    ({"fold_error_rad": math.radians(12.0)}, "fold servo +12° from its command"),
    ({"position_w_m": (3.4, 0.0, 0.05)}, "outside the geofence by 0.40 m"),
    ({"estimator_converged": False}, "estimator not converged"),
    ({"finite": False}, "estimator state is not finite"),
    ({"settings_problems": ("battery thresholds must rise",)}, "parameters invalid: battery thresholds must rise"),
])
def test_each_failing_arming_check_refuses_with_its_reason(changes, words):
    reasons = safety.arming_checks(healthy(**changes), CONFIG)
    assert len(reasons) == 1, reasons
    assert words in reasons[0]


def test_every_arming_check_is_exercised_above():
    # One parametrised case above per check function: a new check must get its own case.
    names = {fn.__name__ for _, fn in safety.ARMING_CHECKS}
    assert names == {"check_mocap_fresh", "check_mocap_consistent", "check_imu_fresh", "check_serial_link",
                     "check_battery", "check_fold", "check_geofence", "check_estimator", "check_settings"}


def flying(**changes) -> Health:
    return healthy(**{"armed": True, "in_air": True, "mode": "hold", "position_w_m": (0.0, 0.0, 1.0), **changes})


def run(machine: FailsafeMachine, start: float, duration: float, dt: float = 0.0025, **changes):
    """Tick the machine for `duration` with the health changed; returns [(time, state)]."""
    out = []
    n = int(round(duration / dt))
    for k in range(n):
        t = start + k * dt
        out.append((t, machine.update(flying(time_s=t, **changes), CONFIG)))
    return out


RULE_CASES = [
    ("mocap_lost", {"mocap_age_s": CONFIG.mocap_timeout_s + 0.1}),
    ("mocap_jump", {"mocap_jumps": 5}),
    ("mocap_inconsistent", {"mocap_inconsistent_share": 0.5}),
    ("imu_lost", {"imu_age_s": 0.06}),
    ("imu_lost_long", {"imu_age_s": 0.35}),
    ("serial_lost", {"serial_age_s": 0.2}),
    ("arduino_watchdog", {"watchdog_tripped": True}),
    ("board_restart", {"board_restarted": True}),
    ("ground_link_lost", {"ground_link_seen": True, "ground_link_age_s": 6.0}),
    ("ground_link_lost_in_mission", {"ground_link_seen": True, "ground_link_age_s": 6.0, "autonomous": True}),
    ("offboard_lost", {"offboard": True, "offboard_age_s": 0.6}),
    ("geofence", {"position_w_m": (2.7, 0.0, 1.0), "velocity_w_m_s": (1.5, 0.0, 0.0)}),
    ("geofence_hard", {"position_w_m": (0.0, 0.0, 3.1)}),
    ("battery_low", {"battery_v": 10.7}),
    ("estimator_diverged", {"position_error_m": 0.2}),
    ("not_finite", {"finite": False}),
    ("fold_servo", {"fold_error_rad": 0.3}),
    ("payload_lost", {"payload_kg": 0.1, "mass_drop_kg": 0.08}),
    ("saturation", {"saturated": True}),
]


@pytest.mark.parametrize("rule_name, changes", RULE_CASES)
def test_each_failsafe_raises_its_action_after_its_delay_and_clears(rule_name, changes):
    rule = next(r for r in safety.FAILSAFE_RULES if r.name == rule_name)
    delay = rule.delay(CONFIG)
    machine = FailsafeMachine()
    ticks = run(machine, 0.0, delay + 0.1, **changes)
    raised_at = next(t for t, s in ticks if s.raised)
    assert raised_at == pytest.approx(delay, abs=0.003)
    before = [s for t, s in ticks if t < raised_at]
    assert all(s.action == Action.NONE for s in before)
    state = ticks[-1][1]
    assert state.action == rule.action
    assert len(state.active) >= 1
    # Gone for less than clear_s: still active; for clear_s: cleared.
    calm = run(machine, 1.0 + delay, CONFIG.clear_s + 0.01)
    cleared_at = next(t for t, s in calm if s.cleared)
    assert cleared_at - (1.0 + delay) == pytest.approx(CONFIG.clear_s, abs=0.003)
    assert calm[-1][1].action == Action.NONE


def test_a_payload_fall_within_the_estimates_resolution_is_no_loss():
    """Campaign grasp:32 (seed 0): 40 g carried, the estimate fell 18 g within the adaptive law's 25 g
    dead zone, and "payload lost" held the vehicle with the box still in the gripper."""
    resolution = 0.025
    for drop, raised in ((0.018, False), (0.024, False), (0.030, True)):
        state = run(FailsafeMachine(), 0.0, CONFIG.payload_delay_s + 0.1, payload_kg=0.040, mass_drop_kg=drop,
                    payload_resolution_kg=resolution)[-1][1]
        assert (state.action == Action.HOLD) == raised, (drop, state)
    # a large payload keeps the fractional threshold: 35 % of 200 g is 70 g, above the resolution
    state = run(FailsafeMachine(), 0.0, CONFIG.payload_delay_s + 0.1, payload_kg=0.2, mass_drop_kg=0.06,
                payload_resolution_kg=resolution)[-1][1]
    assert state.action == Action.NONE


def test_battery_critical_lands_and_outranks_battery_low():
    machine = FailsafeMachine()
    state = run(machine, 0.0, CONFIG.battery_delay_s + 0.01, battery_v=10.2)[-1][1]
    assert state.action == Action.LAND
    assert state.active[0].startswith("battery critical")  # highest action first
    assert any(r.startswith("battery low") for r in state.active)


def test_a_short_imu_gap_lands_and_only_a_long_one_or_one_without_mocap_terminates():
    """PX4's order of failure handling: degrade, then land, terminate only when flight is impossible
    (deploy/SAFETY.md, 'Short gaps'). A gap shorter than the board's 75 ms watchdog must be flyable."""
    for imu_age, mocap_age, action in ((0.04, 0.01, Action.NONE), (0.07, 0.01, Action.LAND), (0.25, 0.01, Action.LAND),
                                       (CONFIG.imu_terminate_s + 0.01, 0.01, Action.TERMINATE),
                                       (0.07, CONFIG.mocap_timeout_s + 0.01, Action.TERMINATE)):
        state = run(FailsafeMachine(), 0.0, 0.02, imu_age_s=imu_age, mocap_age_s=mocap_age)[-1][1]
        assert state.action == action, (imu_age, mocap_age, state)


def test_every_rule_has_a_case_above():
    covered = {name for name, _ in RULE_CASES} | {"battery_critical"}  # flown in its own test below
    assert covered == {rule.name for rule in safety.FAILSAFE_RULES}


def test_the_highest_action_wins_and_a_trigger_that_flickers_does_not_raise():
    machine = FailsafeMachine()
    state = run(machine, 0.0, 0.01, offboard=True, offboard_age_s=1.0, imu_age_s=0.4)[-1][1]
    assert state.action == Action.TERMINATE
    flicker = FailsafeMachine()
    for k in range(400):  # battery sags below critical every other tick: never 2 s in a row
        t = k * 0.0025
        s = flicker.update(flying(time_s=t, battery_v=10.2 if k % 2 else 12.0), CONFIG)
        assert s.action == Action.NONE


def test_ground_link_loss_needs_a_ground_station_to_have_spoken():
    machine = FailsafeMachine()
    state = run(machine, 0.0, 0.1, ground_link_seen=False, ground_link_age_s=math.inf)[-1][1]
    assert state.action == Action.NONE


def test_disarming_resets_the_machine():
    machine = FailsafeMachine()
    assert run(machine, 0.0, 0.01, finite=False)[-1][1].action == Action.TERMINATE
    assert machine.update(healthy(time_s=1.0, finite=False), CONFIG).action == Action.NONE  # disarmed
    assert machine.update(flying(time_s=1.01), CONFIG).action == Action.NONE


def test_every_rule_is_documented_in_the_generated_table():
    table = safety.rules_markdown()
    for rule in safety.FAILSAFE_RULES:
        assert f"`{rule.name}`" in table and f"**{rule.action.label}**" in table
    assert len(table.splitlines()) == len(safety.FAILSAFE_RULES) + 2


def test_safety_md_carries_the_tables_the_code_generates():
    from pathlib import Path
    text = (Path(__file__).resolve().parents[1] / "deploy" / "SAFETY.md").read_text(encoding="utf-8")
    from companion.command_table import markdown as commands_markdown
    for marker, table in (("rules", safety.rules_markdown()), ("arming", safety.arming_markdown()),
                          ("commands", commands_markdown())):
        inside = text.split(f"<!-- {marker}:begin -->\n", 1)[1].split(f"\n<!-- {marker}:end -->", 1)[0]
        assert inside == table, f"deploy/SAFETY.md's {marker} table is stale: regenerate it (mq-sim safety-report)"
    for field in dataclasses.fields(SafetyConfig):
        assert f"`{field.name}`" in text, f"SafetyConfig.{field.name} has no default argued in deploy/SAFETY.md"
