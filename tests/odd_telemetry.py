"""Hypothesis strategies for the flight core's `Telemetry` with odd values, for the tests that check an
encoder of it (flight.csv, flight.ulg, Zenoh telemetry) by decoding its output with a real reader.

Every float may be NaN, ±inf, huge (beyond float32, up to float64's largest), subnormal, −0.0 or
negative; texts are any unicode (commas, quotes, line breaks, emoji, the empty string); the mode and
the failsafe are mostly the core's names and sometimes any text; the step index any integer.
"""

from __future__ import annotations

from hypothesis import strategies as st

from companion.control.types import ControlOutput
from companion.estimation import Estimate
from companion.flight import MODES, Telemetry
from companion.messages import SEVERITIES, Event

FAILSAFES = ("none", "warn", "hold", "land", "descend", "terminate")

odd_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 35.0, 1e-45, 5e-324, 3.4e38, 3.4028235e38, 3.5e38, 1.7976931348623157e308,
                     -3.5e38, float("nan"), float("inf"), float("-inf")]),
    st.floats(-1e4, 1e4),
)
odd_text = st.text(max_size=12) | st.sampled_from(["", "climb, then hold", 'say "x"', "a\nb\r", "tilted 25°", "🚁"])


finite_floats = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, -0.0, 1.0, 35.0, 1e-45, 5e-324, 3.4e38, 3.5e38, 1.7976931348623157e308, -3.5e38]),
    st.floats(-1e4, 1e4),
)


def core_telemetry(numbers):
    """The core's Telemetry with every float drawn from `numbers`."""
    def vec(n: int):
        return st.tuples(*([numbers] * n))

    controls = st.builds(
        ControlOutput, rotor_thrust_n=vec(4), rotor_speed_rad_s=vec(4), force_w_n=vec(3), torque_b_nm=vec(3),
        attitude_setpoint=vec(3), saturated=st.booleans(), mass_estimate_kg=numbers, inertia_estimate_kgm2=vec(3),
        force_disturbance_w_n=vec(3), torque_disturbance_b_nm=vec(3), adapting=st.booleans())
    estimates = st.builds(
        Estimate, time_s=numbers, position_w_m=vec(3), velocity_w_m_s=vec(3), attitude_wxyz=vec(4),
        rate_b_rad_s=vec(3), gyro_bias_b_rad_s=vec(3), converged=st.booleans(), last_innovation_m=numbers)
    return st.builds(
        Telemetry, time_s=numbers, mode=st.sampled_from(MODES) | odd_text, armed=st.booleans(), estimate=estimates,
        setpoint_w_m=vec(3), setpoint_velocity_w_m_s=vec(3), fold_rad=numbers, fold_command_rad=numbers,
        step_index=st.integers(-(1 << 40), 1 << 40) | st.integers(-2, 40), step_kind=odd_text, phase=odd_text,
        mission_finished=st.booleans(), control=st.none() | controls, mocap_age_s=numbers, imu_age_s=numbers,
        landed=st.booleans(), failsafe=st.sampled_from(FAILSAFES) | odd_text,
        failsafe_reasons=st.lists(odd_text, max_size=3).map(tuple), battery_v=numbers, battery_remaining=numbers,
        serial_age_s=numbers, ground_link_age_s=numbers, mission_name=odd_text, mission_id=odd_text,
        step_count=st.integers(0, 1 << 40), rotor_speed_rad_s=vec(4), failsafe_rules=st.just(()), target_w_m=vec(3))


telemetry = core_telemetry(odd_floats)
finite_telemetry = core_telemetry(finite_floats)  # every float finite (huge, subnormal, −0.0 still)

events = st.lists(st.builds(Event, time_s=odd_floats, severity=st.sampled_from(SEVERITIES) | odd_text, text=odd_text),
                  max_size=3).map(tuple)

truths = st.none() | st.tuples(odd_floats, odd_floats, odd_floats, odd_floats)
