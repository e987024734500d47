"""Loop margins (sim_bridge/margins.py, `mq-sim margins`): the arithmetic on loops with a
hand-computed answer, the measurement against a known delay and against closed-loop
flights with extra delay, and the goals of issue 11 with the shipped gains."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from companion import vehicle as vm
from companion.control.gains import load_gains
from sim_bridge import margins as mg
from sim_bridge.cli import SHIPPED_GAINS, main
from sim_bridge.config import Mismatch

pytestmark = pytest.mark.xdist_group("margins")  # its tests share one module fixture: one worker builds it (make test: --dist loadgroup)

PARAMS = vm.VehicleParams()


def _jw(f_hz: np.ndarray) -> np.ndarray:
    return 2j * math.pi * f_hz


F = np.logspace(-2, 2, 4000)


def test_integrator_with_delay_has_the_textbook_margins():
    # L = ω_c/s · e^{−sT}: crossover ω_c, PM = 90° − ω_c T, DM = π/(2ω_c) − T,
    # phase −180° at ω_180 = π/(2T) where |L| = ω_c/ω_180.
    wc, delay = 8.0, 0.03
    m = mg.margins_from_response(F, wc / _jw(F) * np.exp(-_jw(F) * delay))
    assert m.crossover_hz == pytest.approx(wc / (2 * math.pi), rel=1e-3)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(wc * delay), abs=0.05)
    assert m.delay_margin_ms == pytest.approx(1000.0 * (math.pi / (2 * wc) - delay), abs=0.05)
    assert m.gain_margin_db == pytest.approx(20 * math.log10(math.pi / (2 * delay) / wc), abs=0.02)
    assert m.gain_margin_low_db == -math.inf


def test_third_order_loop_gain_margin():
    # L = K / (s (s+1) (s+2)): ∠L = −180° at ω = √2, where |L| = K/6.
    k = 2.0
    s = _jw(F)
    m = mg.margins_from_response(F, k / (s * (s + 1) * (s + 2)))
    assert m.gain_margin_db == pytest.approx(20 * math.log10(6.0 / k), abs=0.02)
    assert m.meets_goals() is False  # PM of this loop is about 33°
    assert 0.0 < m.phase_margin_deg < 45.0


def test_conditionally_stable_loop_has_a_lower_gain_margin():
    # L = (s+1)² / s³: ∠L = 2 atan ω − 270° is −180° at ω = 1, where |L| = 2 > 1: halving the gain destabilises.
    s = _jw(F)
    m = mg.margins_from_response(F, (s / (2 * math.pi) + 1) ** 2 / (s / (2 * math.pi)) ** 3)
    assert m.gain_margin_low_db == pytest.approx(-20 * math.log10(2.0), abs=0.02)
    assert m.gain_margin_db == math.inf


def test_bad_responses_are_refused():
    with pytest.raises(ValueError):
        mg.margins_from_response(np.array([1.0, 1.0]), np.array([1.0, 2.0]))
    with pytest.raises(ValueError):
        mg.MarginSetup(esc_hz=0.0)
    with pytest.raises(ValueError):
        mg.MarginSetup(loop_delay_ticks=-1)


@pytest.fixture(scope="module")
def shipped():
    """The shipped gains at fold 0, 35, 70°, ESC refresh 400 Hz: the trims and every loop's result."""
    gains = load_gains(SHIPPED_GAINS)
    stretched = mg.hover_trim(PARAMS, gains)
    trims, results = {}, {}
    for fold in mg.FOLDS_DEG:
        trim = trims[fold] = mg.fold_trim(stretched, fold)
        base = mg.baseline_run(trim)
        for loop in mg.LOOPS:
            results[fold, loop] = mg.measure_loop(trim, loop, baseline=base)
    return trims, results


@pytest.mark.slow  # the module fixture measures 18 loops (20 s)
def test_every_loop_at_every_fold_is_measured_and_printed(shipped):
    _, results = shipped
    table = mg.format_table(tuple(results.values()))
    for fold in mg.FOLDS_DEG:
        for loop in mg.LOOPS:
            r = results[fold, loop]
            assert r.fold_deg == pytest.approx(fold)
            m = r.margins
            assert all(math.isfinite(x) for x in (m.phase_margin_deg, m.delay_margin_ms, m.crossover_hz)), (fold, loop)
            assert any(line.split()[1:3] == [f"{fold:g}", loop] for line in table.splitlines()), (fold, loop)
            row = json.loads(json.dumps(r.row()))
            assert row["loop"] == loop and row["delay_margin_ms"] == pytest.approx(m.delay_margin_ms, abs=1e-3)
    # the airframe is symmetric: roll and pitch, x and y must agree (a wrong break point would not)
    for fold in mg.FOLDS_DEG:
        for a, b in (("roll", "pitch"), ("x", "y")):
            assert results[fold, a].margins.phase_margin_deg == pytest.approx(results[fold, b].margins.phase_margin_deg, abs=1.0)


@pytest.mark.slow  # the module fixture measures 18 loops (20 s)
def test_a_delay_at_the_break_point_lowers_the_delay_margin_by_that_delay(shipped):
    trims, results = shipped
    before = results[0.0, "roll"].margins
    after = mg.measure_loop(trims[0.0], "roll", extra_delay_s=0.010).margins
    assert after.crossover_hz == pytest.approx(before.crossover_hz, rel=0.02)
    assert before.delay_margin_ms - after.delay_margin_ms == pytest.approx(10.0, abs=1.0)


@pytest.mark.slow  # the module fixture measures 18 loops (20 s)
def test_the_measurement_is_inside_the_boundary_layer(shipped):
    # Four times the excitation gives the same loop: the controller is linear where it is measured.
    trims, results = shipped
    louder = mg.measure_loop(trims[70.0], "z", amplitude_scale=4.0)
    np.testing.assert_allclose(louder.loop_transfer, results[70.0, "z"].loop_transfer, rtol=0.02)


@pytest.mark.slow  # the module fixture measures 18 loops (20 s)
def test_the_predicted_delay_margin_is_where_the_closed_loop_goes_unstable(shipped):
    trims, results = shipped
    predicted = results[0.0, "roll"].margins.delay_margin_ms
    tolerance = max(2.0, 0.1 * predicted)
    assert not mg.is_unstable(trims[0.0], "roll", (predicted - tolerance) / 1000.0)
    assert mg.is_unstable(trims[0.0], "roll", (predicted + tolerance) / 1000.0)


# Issue 11's goal is GM ≥ 6 dB, PM ≥ 45°, DM ≥ 20 ms on every loop at every fold, at the 400 Hz ESC
# refresh the shipped sketch drives (README, "Loop margins"; before the softer position loop of
# 2026-12-18 roll and pitch had 30° and x, y, z 40°).


@pytest.mark.slow  # the module fixture measures 18 loops (20 s)
def test_shipped_gains_meet_every_margin_goal_on_every_loop_at_every_fold(shipped):
    """GM ≥ 6 dB, PM ≥ 45° and DM ≥ 20 ms on roll, pitch, yaw, x, y, z at 0°, 35° and 70° (ESC 400 Hz)."""
    _, results = shipped
    misses = [f"{fold:g}° {loop}: GM {r.margins.gain_margin_db:.1f} dB, PM {r.margins.phase_margin_deg:.1f}°, "
              f"DM {r.margins.delay_margin_ms:.1f} ms"
              for (fold, loop), r in results.items() if not r.margins.meets_goals()]
    assert not misses, "loops below the goals:\n" + "\n".join(misses)


@pytest.mark.slow  # two take-offs and two measurements (about 10 s)
def test_the_actuation_prediction_gives_roll_its_phase_back_at_50hz_with_slow_motors():
    """Outside the attitude layer (the slope K_ζ1, `outside_layer_gains`) with 50 Hz ESCs and rotors
    twice as slow as the model, roll had 7° of phase margin and limit-cycled in the campaign
    (README, Robustness); the K_ζ terms on s2 predicted over the ESC hold and the model's motor lag
    (asmc.py, "Actuation prediction") give it back about half the phase the slow motors took."""
    gains = mg.outside_layer_gains(load_gains(SHIPPED_GAINS))
    off = dataclasses.replace(gains, asmc=dataclasses.replace(gains.asmc, actuation_prediction=False))
    slow = dataclasses.replace(mg.quiet_plant_config(), mismatch=Mismatch(motor_tau_scale=2.0))
    setup = mg.MarginSetup(esc_hz=50.0)
    on_m, off_m = (mg.measure_loop(mg.hover_trim(PARAMS, g, setup, slow), "roll").margins for g in (gains, off))
    assert off_m.phase_margin_deg < 12.0  # the limit cycle's loop (7.2° measured)
    assert on_m.phase_margin_deg >= off_m.phase_margin_deg + 5.0  # 15.9° measured
    assert on_m.delay_margin_ms >= off_m.delay_margin_ms + 5.0  # 5.5 → 14.0 ms measured


@pytest.mark.parametrize("argv, message", [
    (["margins", "--esc-hz", "0"], "ESC refresh"),
    (["margins", "--fold-deg", "80"], "outside the fold range"),
    (["margins", "--gains", "/nonexistent/gains.toml"], "gains.toml"),
])
def test_bad_options_are_clear_errors(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err
