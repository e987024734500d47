"""The mission executor and its reference trajectories, driven by a perfect follower."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.mission import load_mission
from companion.mission.executor import ExecutorLimits, MissionExecutor
from companion.mission.trajectory import Arc, Line

LIMITS = ExecutorLimits(fold_min_rad=0.0, fold_max_rad=math.radians(70), servo_max_rad=math.radians(50),
                        width_stretched_m=0.41, grasp_clearance_m=0.04, landed_height_m=0.06, gap_margin_m=0.03)


def mission(steps: str, extra: str = "") -> str:
    return f"format: morphquad-mission\nversion: 1\nname: t\n{extra}steps:\n{steps}"


def fly(text: str, seconds: float, start=(0.0, 0.0, 1.0), dt=0.0025, fold_rate=math.radians(560)):
    """Follow the reference perfectly; the arms move at the servo's speed."""
    ex = MissionExecutor(load_mission(text), LIMITS, 0.0, start)
    fold, log = 0.0, []
    position, velocity = start, (0.0, 0.0, 0.0)
    for k in range(int(seconds / dt)):
        now = k * dt
        cmd = ex.update(now, position, velocity, fold)
        step = fold_rate * dt if cmd.fold_rate_rad_s is None else cmd.fold_rate_rad_s * dt
        fold += max(-step, min(step, cmd.fold_rad - fold))
        position, velocity = cmd.setpoint.position_w_m, cmd.setpoint.velocity_w_m_s
        log.append((now, *position, *velocity, fold, cmd.step_index, cmd.finished, cmd.setpoint.yaw_rad))
        if cmd.finished:
            break
    return np.array(log, dtype=float), ex


def test_line_respects_speed_and_acceleration_and_arrives():
    line = Line((0, 0, 1), (3, 4, 1), 1.0, 0.5)
    t = np.linspace(0, line.duration_s, 2001)
    p = np.array([line.sample(x)[0] for x in t])
    v = np.array([np.linalg.norm(line.sample(x)[1]) for x in t])
    assert v.max() <= 1.0 + 1e-9
    assert np.allclose(p[-1], (3, 4, 1))
    assert np.abs(np.diff(v) / np.diff(t)).max() <= 0.5 + 1e-6
    assert line.duration_s == pytest.approx(5.0 / 1.0 + 1.0 / 0.5)


def test_arc_speed_on_circle_and_smooth_ends():
    arc = Arc((0.0, 0.6), 1.2, 0.6, 5.0, 2)
    t = np.linspace(0, arc.duration_s, 4001)
    samples = [arc.sample(x) for x in t]
    p = np.array([s[0] for s in samples])
    v = np.array([s[1] for s in samples])
    assert np.allclose(np.linalg.norm(p[:, :2] - (0.0, 0.6), axis=1), 0.6)
    assert np.linalg.norm(v[0]) == 0.0 and np.linalg.norm(v[-1]) < 1e-9
    mid = np.linalg.norm(v[len(t) // 2])
    assert mid == pytest.approx(2 * math.pi * 0.6 / 5.0)
    # velocity is the derivative of position
    dp = np.gradient(p, t, axis=0)
    assert np.abs(dp[1:-1] - v[1:-1]).max() < 1e-2


def test_steps_in_order_with_continuous_reference():
    log, ex = fly(mission("  - {kind: takeoff, altitude_m: 1.5}\n  - {kind: goto, position_m: [1, 0, 1.5]}\n"
                          "  - {kind: hover, duration_s: 1}\n  - {kind: land}\n"), 30.0, start=(0.0, 0.0, 0.06))
    # The land step descends to below the floor and does not end by itself: the flight core's
    # touchdown detector (the only one) disarms on the floor.
    assert not ex.finished and log[-1, 3] == pytest.approx(LIMITS.landed_height_m - 0.1, abs=1e-9)
    jumps = np.linalg.norm(np.diff(log[:, 1:4], axis=0), axis=1)
    assert jumps.max() < 0.01  # at most a step's travel at full speed
    assert log[:, 1].max() == pytest.approx(1.0, abs=1e-6)
    assert log[:, 3].max() == pytest.approx(1.5, abs=1e-6)
    assert list(dict.fromkeys(log[:, 8].astype(int))) == [0, 1, 2, 3]


def test_timed_parallel_morphs_fly_during_a_circle():
    text = mission("  - {kind: circle, centre_m: [0, 0.6], altitude_m: 1.0, radius_m: 0.6, period_s: 5, laps: 2, start_phase_deg: -90}\n"
                   "  - {kind: morph, fold_deg: folded, parallel: true, at_s: 3.0}\n"
                   "  - {kind: morph, fold_deg: stretched, parallel: true, at_s: 6.0}\n"
                   "  - {kind: hover, duration_s: 1}\n")
    log, ex = fly(text, 20.0)
    assert ex.finished
    t, fold, step = log[:, 0], log[:, 7], log[:, 8]
    first_fold = t[np.argmax(fold > 0.01)]
    assert first_fold == pytest.approx(3.0, abs=0.01)
    assert fold[(t > 3.5) & (t < 6.0)].min() == pytest.approx(math.radians(70))
    assert fold[t > 6.5].max() == pytest.approx(0.0)
    assert np.all(step[(t > 3.0) & (t < 10.0)] == 0)  # still on the circle while folding


def test_at_s_delays_a_step():
    log, _ = fly(mission("  - {kind: hover, duration_s: 0.5}\n  - {kind: goto, position_m: [1, 0, 1], at_s: 2.0}\n"), 10.0)
    t, x = log[:, 0], log[:, 1]
    assert x[t < 2.0].max() == 0.0
    assert x[t > 2.1].max() > 0.0


def test_grasp_descends_closes_and_lifts():
    objects = "objects:\n  box: {position_m: [0.5, 0, 0], size_m: [0.12, 0.15, 0.19]}\n"
    log, ex = fly(mission("  - {kind: grasp, object: box, approach_height_m: 0.3}\n  - {kind: release}\n", objects), 30.0)
    assert ex.finished
    z, fold = log[:, 3], log[:, 7]
    assert z.min() == pytest.approx(0.19 + 0.04)
    closed = fold > math.radians(69.5)
    assert closed.any()
    assert np.allclose(z[closed][:5], 0.23, atol=1e-6)  # closes at the bottom
    assert fold[-1] == pytest.approx(0.0)


def test_traverse_folds_only_when_needed():
    def gap(width):
        return (f"gaps:\n  g: {{centre_m: [1, 0, 1], width_m: {width}, height_m: 1.0, normal_deg: 0, wall_thickness_m: 0.05}}\n")
    narrow, _ = fly(mission("  - {kind: traverse_gap, gap: g}\n", gap(0.43)), 30.0)
    wide, _ = fly(mission("  - {kind: traverse_gap, gap: g}\n", gap(0.6)), 30.0)
    x_narrow, fold_narrow = narrow[:, 1], narrow[:, 7]
    assert fold_narrow[np.abs(x_narrow - 1.0) < 0.1].min() == pytest.approx(math.radians(70))
    assert fold_narrow[-1] == pytest.approx(0.0)
    assert wide[:, 7].max() == 0.0
    assert narrow[:, 1].max() > 1.5
