"""Issue 11: the perturbations of the robustness campaign do what they say; the draws are
reproducible; the step suite lands every step where commanded within the limits; a campaign
sample succeeds; and the real board's 50 Hz ESC refresh keeps the circle within its bound."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pickle
import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest

from companion import vehicle as vm
from companion.links.arduino import ESC_MAX_US, ESC_MIN_US, WATCHDOG_TIMEOUT_S
from companion.messages import ActuatorCommand
from sim_bridge import robustness as rb
from sim_bridge.cli import main
from sim_bridge.config import EscConfig, LoopStall, LoopTiming, Mismatch, PlantConfig
from sim_bridge.injector import FaultInjector
from sim_bridge.lockstep import At, LockstepSim
from sim_bridge.plant import Plant
from sim_bridge.scenarios import SCENARIOS, load_scenario, run_scenario
from sim_bridge.steps import MAX_OVERSHOOT_PCT, MAX_SPEED_EXCESS_PCT, run_step, step_suite
from tests.compiled import compiled_tree

PARAMS = vm.VehicleParams()
HOVER = vm.hover_rotor_speed_rad_s(PARAMS)
SAMPLE_DRAWS = 20  # per experiment; fixed seed
SAMPLE_SEED = 0


def _airborne(config: PlantConfig) -> Plant:
    return Plant(PARAMS, config, position_w_m=(0.0, 0.0, 1.0), on_ground=False, rotor_speed_rad_s=HOVER)


def _drive_every_step(config: PlantConfig, seconds: float) -> list[tuple[float, ActuatorCommand, ActuatorCommand]]:
    """A controller at the plant's rate sending a new command every step; per step: (step start,
    what was sent then, what the plant was driven with over that step)."""
    plant = _airborne(config)
    sent: list[tuple[float, ActuatorCommand]] = []
    driven: list[ActuatorCommand] = []

    def controller(now, observation):
        if sent:
            driven.append(plant.command)  # the step that began at sent[-1][0]
        k = len(sent)
        command = ActuatorCommand(tuple(HOVER - 40.0 + 0.37 * k + 11.0 * i for i in range(4)), 0.0, True)
        sent.append((now, command))
        return command

    LockstepSim(plant, controller, controller_rate_hz=1.0 / plant.dt_s).run(seconds)
    return [(t, c, d) for (t, c), d in zip(sent, driven)]


def _pulse(omega: float) -> float:
    """The board's pulse for a rotor speed, written out here from PROTOCOL.md (1000 + t·1000 µs, t = ω/ω_max)."""
    return ESC_MIN_US + omega / PARAMS.rotor.omega_max_rad_s * (ESC_MAX_US - ESC_MIN_US)


def test_50hz_esc_refresh_changes_the_rotor_command_every_20_ms_in_whole_microseconds():
    rows = _drive_every_step(dataclasses.replace(PlantConfig.ideal(seed=3), esc=EscConfig(50.0, 1.0)), 0.5)
    changes = [k for k in range(1, len(rows)) if rows[k][2].rotor_speed_rad_s != rows[k - 1][2].rotor_speed_rad_s]
    times = np.array([rows[k][0] for k in changes])
    assert len(times) >= 23
    assert np.allclose(np.diff(times), 0.020, atol=1e-9)
    for k in changes:
        t, sent, driven = rows[k]
        # What reaches the rotors is the command the board held at the update, as a whole-µs pulse.
        expected = tuple((round(_pulse(w)) - ESC_MIN_US) / (ESC_MAX_US - ESC_MIN_US) * PARAMS.rotor.omega_max_rad_s
                         for w in sent.rotor_speed_rad_s)
        assert driven.rotor_speed_rad_s == pytest.approx(expected, abs=1e-9)
    widths = np.array([_pulse(w) for _, _, d in rows for w in d.rotor_speed_rad_s])
    assert np.allclose(widths, np.round(widths), atol=1e-6)


def test_without_esc_settings_every_command_reaches_the_rotors_at_once_and_exactly():
    rows = _drive_every_step(PlantConfig.ideal(seed=3), 0.1)
    assert all(driven == sent for _, sent, driven in rows)


def test_490hz_esc_refresh_updates_490_times_a_second_with_a_seeded_phase():
    def first_changes(seed: int) -> np.ndarray:
        rows = _drive_every_step(dataclasses.replace(PlantConfig.ideal(seed=seed), esc=EscConfig(490.0, 0.0)), 1.0)
        return np.array([rows[k][0] for k in range(1, len(rows))
                         if rows[k][2].rotor_speed_rad_s != rows[k - 1][2].rotor_speed_rad_s])

    a, b, c = first_changes(1), first_changes(1), first_changes(2)
    assert abs(len(a) - 490) <= 1
    assert np.array_equal(a, b)
    assert not np.array_equal(a[:20], c[:20])


@dataclass
class _Probe:
    """A schedule action that records what the plant is driven with at its time."""

    seen: list

    def apply(self, sim) -> None:
        self.seen.append((sim.plant.time_s, sim.plant.command))


def test_a_stall_skips_the_controller_hands_it_the_queued_samples_and_the_watchdog_cuts_past_75_ms():
    short, long = LoopStall(0.5, 0.040), LoopStall(1.0, 0.100)
    plant = _airborne(dataclasses.replace(PlantConfig.ideal(seed=1), loop=LoopTiming(stalls=(short, long))))
    calls: list[tuple[float, int]] = []
    hover = ActuatorCommand((HOVER,) * 4, 0.0, True)

    def controller(now, observation):
        calls.append((now, len(observation.imu)))
        return hover

    seen: list = []
    injector = FaultInjector((), plant)
    probes = tuple(At(t, _Probe(seen)) for t in (0.53, 1.06, 1.09))
    sim = LockstepSim(plant, controller, schedule=probes, injector=injector)
    sim.run(1.3)
    times = np.array([t for t, _ in calls])
    for stall in (short, long):
        assert not np.any((times >= stall.at_s) & (times < stall.at_s + stall.duration_s - 1e-9))
        after = int(np.searchsorted(times, stall.at_s + stall.duration_s - 1e-9))
        assert times[after] == pytest.approx(stall.at_s + stall.duration_s)
        assert calls[after][1] >= 0.9 * stall.duration_s * 400.0  # every IMU sample of the stall, at once
    assert sum(n for _, n in calls) == int(round(1.3 * 400.0))  # nothing lost
    # The board holds the last command through the 40 ms stall and past 75 ms of the long one cuts the motors.
    assert seen[0][1].armed and seen[0][1].rotor_speed_rad_s == hover.rotor_speed_rad_s
    assert seen[1][1].armed
    assert not seen[2][1].armed
    assert len(injector.trips) == 1
    cut, last = injector.trips[0]
    assert last < long.at_s and cut - last == pytest.approx(WATCHDOG_TIMEOUT_S, abs=0.0015)


def test_jitter_makes_ticks_late_by_up_to_a_period_without_losing_any():
    period = 1.0 / 400.0
    plant = _airborne(dataclasses.replace(PlantConfig.ideal(seed=4), loop=LoopTiming(late_max_s=period)))
    sim = LockstepSim(plant, lambda now, obs: ActuatorCommand((HOVER,) * 4, 0.0, True))
    sim.run(1.0)
    ticks = np.array(sim.ticks)
    lateness = ticks - np.arange(len(ticks)) * period
    assert abs(len(ticks) - 400) <= 1
    assert lateness.min() >= -1e-9 and lateness.max() < period + plant.dt_s
    assert len(np.unique(np.round(lateness, 6))) >= 3  # late by different amounts


def test_loop_timing_refuses_jitter_over_a_period_and_empty_stalls():
    plant = _airborne(dataclasses.replace(PlantConfig.ideal(), loop=LoopTiming(late_max_s=0.01)))
    with pytest.raises(ValueError, match="one period"):
        LockstepSim(plant, lambda now, obs: None)
    plant = _airborne(dataclasses.replace(PlantConfig.ideal(), loop=LoopTiming(stalls=(LoopStall(1.0, 0.0),))))
    with pytest.raises(ValueError, match="duration_s"):
        LockstepSim(plant, lambda now, obs: None)


def test_motor_time_constant_scale_slows_the_rotors_by_that_factor():
    def fraction_after_tau(scale: float) -> float:
        plant = _airborne(dataclasses.replace(PlantConfig.ideal(), mismatch=Mismatch(motor_tau_scale=scale)))
        command = ActuatorCommand((HOVER + 500.0,) * 4, 0.0, True)
        for _ in range(int(round(PARAMS.rotor.tau_up_s / plant.dt_s))):
            plant.step(command)
        return (plant.rotor_speeds_rad_s[0] - HOVER) / 500.0

    assert fraction_after_tau(1.0) == pytest.approx(1.0 - math.exp(-1.0), rel=1e-6)
    assert fraction_after_tau(2.0) == pytest.approx(1.0 - math.exp(-0.5), rel=1e-6)


def test_servo_at_half_speed_folds_half_as_far():
    def servo_after(scale: float) -> float:
        plant = _airborne(dataclasses.replace(PlantConfig.ideal(), mismatch=Mismatch(servo_speed_scale=scale)))
        command = ActuatorCommand((HOVER,) * 4, PARAMS.servo.servo_max_rad, True)
        for _ in range(50):
            plant.step(command)
        return plant.servo_rad

    assert servo_after(1.0) == pytest.approx(PARAMS.servo.slew_rad_s * 0.05)
    assert servo_after(0.5) == pytest.approx(0.5 * servo_after(1.0))


# --- the draws -----------------------------------------------------------------------------------


def test_draw_k_of_seed_s_is_always_the_same_whatever_else_is_drawn():
    later = rb.draw("circle-morph", 7, 12)
    rb.draw("circle-morph", 7, 3), rb.draw("grasp", 7, 12)
    assert rb.draw("circle-morph", 7, 12) == later
    assert rb.draw("circle-morph", 8, 12) != later and rb.draw("grasp", 7, 12) != later


def test_draws_stay_within_the_issues_ranges_and_cover_them():
    draws = [rb.draw(case, 0, k) for case in rb.CASES for k in range(60)]
    r = rb.RANGES
    for d in draws:
        assert r["mass_scale"][0] <= d.mass_scale <= r["mass_scale"][1]
        assert r["thrust_scale"][0] <= d.thrust_scale <= r["thrust_scale"][1]
        assert r["inertia_scale"][0] <= d.inertia_scale <= r["inertia_scale"][1]
        assert math.hypot(*d.cog_offset_c_m) <= 0.010 + 1e-12
        assert 0.5 <= d.motor_tau_scale <= 2.0 and 0.0 <= d.rotor_drag_scale <= 3.0
        assert 0.0 <= d.mocap_latency_s <= 0.030 and 1.0 <= d.mocap_noise_scale <= 3.0
        assert d.esc_refresh_hz in (50.0, 400.0, 490.0) and d.pulse_step_us == 1.0
        assert d.servo_speed_scale in (1.0, 0.5)
        assert 0.0 <= d.late_max_s <= 1.0 / 400.0
        assert len(d.stalls) <= 2 and all(0.010 <= s <= 0.060 for _, s in d.stalls)
        assert math.hypot(*d.wind_w_m_s[:2]) <= 3.0 and d.gust_std_m_s <= 0.3 * 3.0
    assert {d.esc_refresh_hz for d in draws} == {50.0, 400.0, 490.0}
    assert max(d.mass_scale for d in draws) > 1.15 and min(d.mass_scale for d in draws) < 0.85
    assert any(len(d.stalls) == 2 for d in draws) and any(not d.stalls for d in draws)


@pytest.mark.slow
def test_a_draw_flies_the_same_flight_bit_for_bit():
    d = rb.draw("steps", 5, 2)
    a = run_step(d.step_case, seed=d.plant_seed, plant_config=rb.plant_config(d))
    b = run_step(d.step_case, seed=d.plant_seed, plant_config=rb.plant_config(d))
    assert np.array_equal(a.position_w_m, b.position_w_m)
    assert a.metrics == b.metrics


def test_a_draws_plant_config_carries_every_perturbation():
    d = rb.draw("grasp", 0, 4)
    _, world = load_scenario("grasp")
    c = rb.plant_config(d, PlantConfig(mismatch=world.mismatch))
    assert c.mismatch.mass_scale == pytest.approx(world.mismatch.mass_scale * d.mass_scale)
    assert c.mismatch.thrust_scale == pytest.approx(world.mismatch.thrust_scale * d.thrust_scale)
    assert c.mismatch.cog_offset_c_m == pytest.approx(np.add(world.mismatch.cog_offset_c_m, d.cog_offset_c_m))
    assert c.mismatch.motor_tau_scale == d.motor_tau_scale and c.mismatch.servo_speed_scale == d.servo_speed_scale
    assert c.aero.rotor_drag_coeff_n_per_rad_m == pytest.approx(PlantConfig().aero.rotor_drag_coeff_n_per_rad_m * d.rotor_drag_scale)
    assert c.aero.wind_mean_w_m_s == d.wind_w_m_s and c.aero.wind_gust_std_m_s == d.gust_std_m_s
    assert c.mocap.latency_s == d.mocap_latency_s
    assert c.mocap.position_noise_m == pytest.approx(PlantConfig().mocap.position_noise_m * d.mocap_noise_scale)
    assert c.esc == EscConfig(d.esc_refresh_hz, 1.0)
    assert c.loop.late_max_s == d.late_max_s and [(s.at_s, s.duration_s) for s in c.loop.stalls] == list(d.stalls)
    assert c.seed == d.plant_seed


def test_one_gain_at_a_time_scales_only_that_gain():
    gains = rb.scaled_gains("asmc", "k_p1", 2.0)
    base = rb.ControlGains()
    assert gains.asmc.k_p1 == tuple(2.0 * v for v in base.asmc.k_p1)
    assert dataclasses.replace(gains.asmc, k_p1=base.asmc.k_p1) == base.asmc and gains.observer == base.observer


# --- the step suite, the campaign sample, the real board's ESC refresh --------------------------------


# Draws flown by the compiled build (tests/compiled.py) in a process of its own (the draws pickled
# on its standard input: robustness.py is pure in both builds).
COMPILED_FLIGHTS = """
import json, pickle, sys
from companion import native as core_native
from sim_bridge import native, robustness as rb
records = rb.run_many(pickle.load(sys.stdin.buffer), jobs=2)
print(json.dumps({"builds": [core_native.describe(), native.describe()], "records": records}))
"""


def _outcome(record: dict) -> str:
    """A record without its timings (wall_s, cpu_s), as text (NaN compares equal to itself)."""
    return json.dumps({k: v for k, v in record.items() if k not in ("wall_s", "cpu_s")}, sort_keys=True)


def fly_compiled(draws: list[rb.Draw], pure_first: int) -> list[dict]:
    """The records of ``draws``, flown by the compiled build (less than half the pure build's CPU);
    the first ``pure_first`` of them are flown again here by the pure build and every figure of their
    records must be the same, bit for bit: the records are the pure build's too."""
    tree = compiled_tree()
    run = subprocess.run([sys.executable, "-c", COMPILED_FLIGHTS], input=pickle.dumps(draws), cwd=tree,
                         env={**os.environ, "PYTHONPATH": str(tree)}, capture_output=True, timeout=1800)
    assert run.returncode == 0, run.stderr.decode(errors="replace")[-4000:]
    out = json.loads(run.stdout.decode().splitlines()[-1])
    assert all("compiled by mypyc" in build for build in out["builds"]), out["builds"]
    records = out["records"]
    assert len(records) == len(draws)
    for compiled, pure in zip(records, rb.run_many(draws[:pure_first], jobs=1)):  # run_many keeps the draws' order
        assert _outcome(compiled) == _outcome(pure), (pure["label"], pure["step_case"])
    return records


_STEP_TEST = "test_step_lands_where_commanded_within_the_limits"


@pytest.fixture(scope="module")
def suite_flights(request) -> dict:
    """The selected cases of the step suite on the nominal airframe (seed 0), flown two at a time by
    the compiled build, the first of them again by the pure build (`fly_compiled`)."""
    names = [item.callspec.params["case"].name for item in request.session.items
             if getattr(item, "originalname", "") == _STEP_TEST]
    draws = [dataclasses.replace(rb.nominal("steps"), step_case=name) for name in names]
    return {record["step_case"]: record for record in fly_compiled(draws, pure_first=1)}


@pytest.mark.slow
@pytest.mark.xdist_group("compiled")  # one worker flies the suite once (make test: --dist loadgroup), on the compiled build
@pytest.mark.parametrize("case", step_suite(), ids=lambda c: c.name)
def test_step_lands_where_commanded_within_the_limits(case, suite_flights):
    m = suite_flights[case.name]["metrics"]
    assert suite_flights[case.name]["success"], suite_flights[case.name]["failure"]
    assert m["overshoot_pct"] <= MAX_OVERSHOOT_PCT, m["failure"]
    assert m["speed_excess_pct"] <= MAX_SPEED_EXCESS_PCT, m["failure"]


@pytest.mark.slow
@pytest.mark.xdist_group("compiled")  # the worker that builds the compiled tree (tests/test_compiled.py)
def test_a_campaign_sample_over_the_four_experiments_ends_every_draw_safely():
    """Issue 11's must-show: this sample succeeds on every draw — no contact, no failsafe above warn,
    no terminate, no motors stopped in the air, the experiment done. 80 of 80 do since the wind's
    moment is fed forward (asmc.py, "Wind moment"); before it 79 (seed 0: traverse-gap:0 touched the
    gap's edge in 2.65 m/s of wind after the fold), before the actuation prediction 78 (hover-morph:17,
    1.9× slower motors on 50 Hz ESCs, landed on the saturation failsafe), before the thrust-priority
    mixer 14 of 80 flew away. A flight within its experiment's nominal bounds is also a success,
    never the other way round.

    The compiled build flies the sample (130 s of CPU instead of 300: the pure sample was the
    longest test of make test, 180 s on two processes) and the pure build flies the first draw of each
    experiment again: every figure of those records must be the same, bit for bit, so the sample
    is the pure build's too, and it also flies the compiled core and simulator through 80 random
    airframes, winds and boards."""
    # campaign_draws is draw-major: its first len(SCENARIOS) draws are draw 0 of each experiment
    records = fly_compiled(rb.campaign_draws(SCENARIOS, SAMPLE_DRAWS, SAMPLE_SEED), pure_first=len(SCENARIOS))
    assert len(records) == SAMPLE_DRAWS * len(SCENARIOS)
    unsafe = [f"{r['label']}: {r['failure']}" for r in records
              if "did not finish" in r["failure"] or r["metrics"].get("failsafe") == "terminate"
              or r["metrics"].get("disarmed_in_air_s") is not None]
    assert not unsafe, "\n".join(unsafe)
    assert all(r["success"] == (r["failure"] == "") for r in records)
    assert all(r["success"] for r in records if r["metrics"].get("within_bounds"))
    succeeded = sum(r["success"] for r in records)
    within = sum(bool(r["metrics"].get("within_bounds")) for r in records)
    print(f"campaign sample: {succeeded}/{len(records)} draws succeed, {within} within every nominal bound")
    failed = [f"{r['label']}: {r['failure']}" for r in records if not r["success"]]
    assert not failed, "\n".join(failed)


def _fly_without_and_with(d: rb.Draw, feature: str) -> tuple[dict, dict]:
    """Draw ``d`` flown with the ASMC's ``feature`` (a bool gain) off, then with the shipped gains."""
    gains = rb.ControlGains()
    off = dataclasses.replace(gains, asmc=dataclasses.replace(gains.asmc, **{feature: False}))
    return rb.fly(d, gains=off), rb.fly(d, gains=gains)


@pytest.mark.slow
def test_the_gap_draw_that_touched_the_edge_in_wind_passes_with_the_winds_moment_fed_forward():
    """traverse-gap:0 of seed 0: 2.65 m/s of wind with gusts, rotor drag ×2.24. The fold at the gap
    turns the wind's rotor-drag moment over; left to τ̂_d (`wind_moment_feedforward` off) roll flew
    1–2° off for seconds and the vehicle drifted 63 mm sideways, 11 mm past the 52 mm of clearance on
    each side, and touched the edge. Fed forward from f̂_d it passes (11 mm left at the worst gust)."""
    d = rb.draw("traverse-gap", SAMPLE_SEED, 0)
    assert math.hypot(*d.wind_w_m_s[:2]) > 2.5 and d.rotor_drag_scale > 2.0
    before, after = _fly_without_and_with(d, "wind_moment_feedforward")
    assert not before["success"] and "contacts" in before["failure"]
    assert after["success"], after["failure"]
    assert after["metrics"]["min_clearance_m"] > 0.005


@pytest.mark.slow
def test_slow_motors_on_50hz_escs_no_longer_limit_cycle_into_the_saturation_failsafe():
    """hover-morph:17 of seed 0: rotors 1.9× slower than the model, 50 Hz ESCs, 13 % heavier, 8 %
    weaker. With the K_ζ terms on the measured s2 (the paper's law, `actuation_prediction` off) roll and
    pitch limit-cycle outside the boundary layer and the flight lands on "rotors saturated"; with them
    on s2 predicted over the ESC hold and the motor lag (asmc.py) it flies the experiment. The flight
    core is told the ESC rate (`rotor.esc_refresh_hz`, `rb.vehicle_params`), not the slow motors."""
    d = rb.draw("hover-morph", SAMPLE_SEED, 17)
    assert d.esc_refresh_hz == 50.0 and d.motor_tau_scale > 1.8
    assert rb.vehicle_params(d).rotor.esc_refresh_hz == 50.0
    before, after = _fly_without_and_with(d, "actuation_prediction")
    assert not before["success"] and "rotors saturated" in before["failure"]
    assert after["success"], after["failure"]


@pytest.mark.slow
def test_circle_morph_with_the_boards_50hz_esc_refresh_stays_within_the_circles_bound():
    _, world = load_scenario("circle-morph")
    m = run_scenario("circle-morph", plant_config=PlantConfig(mismatch=world.mismatch, esc=EscConfig(50.0, 1.0))).metrics
    assert m["max_track_err_m"] <= 0.05
    assert m["rms_track_err_m"] <= 0.02


# --- the command line ----------------------------------------------------------------------------


@pytest.mark.parametrize("argv, message", [
    (["--n", "0"], "--n must be within 1 and"), (["--jobs", "0"], "--jobs must be within 1 and"),
    (["--cases", "hover,grasp"], "unknown campaign case 'hover'"), (["--replay", "grasp"], "--replay wants CASE:K"),
    (["--suite", "--steps", "z+9@0"], "unknown step case 'z+9@0'"),
])
def test_robustness_refuses_bad_arguments_with_what_and_the_limit(argv, message, capsys, tmp_path):
    assert main(["robustness", "--out", str(tmp_path), *argv]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_robustness_writes_its_table_json_and_figure_and_replays_a_draw(tmp_path, capsys):
    main(["robustness", "--cases", "steps", "--n", "2", "--seed", "3", "--out", str(tmp_path)])
    data = json.loads((tmp_path / "robustness.json").read_text())
    assert [r["label"] for r in data["flights"]] == ["steps:0", "steps:1"]
    assert data["summary"]["steps"]["flights"] == 2
    assert "| steps | 2 |" in (tmp_path / "robustness.md").read_text()
    assert (tmp_path / "robustness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len((tmp_path / "flights.jsonl").read_text().splitlines()) == 2
    capsys.readouterr()
    main(["robustness", "--seed", "3", "--replay", "steps:1"])
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["metrics"] == data["flights"][1]["metrics"]
    assert replayed["draw"] == data["flights"][1]["draw"]
