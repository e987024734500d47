"""Aerodynamic effects the controller does not model: each a pure function with its source.

The numbers are defaults of `AeroConfig` (sim_bridge/config.py); the formulas are here.
"""

from __future__ import annotations

import math

#: Ground-effect factors are capped here: the image-rotor formulas diverge as z → R/4.
GROUND_EFFECT_MAX = 1.6


def ground_effect_multirotor(height_m: float, rotor_radius_m: float, rotor_spacing_m: float,
                             body_distance_m: float, body_coefficient: float) -> float:
    """Sanchez-Cuevas, Heredia & Ollero (2017, Int. J. Aerospace Eng., art. 1823056) for a quadrotor.

    T_IGE / T_OGE = 1 / (1 − (R/4z)² − R² z / √((d² + 4z²)³) − (R² z / 2) / √((2d² + 4z²)³)
                     − 2 R² z K_b / √((b² + 4z²)³))

    with d the distance between adjacent rotors, √2·d the diagonal one, b the distance from
    the rotor to the vehicle's centre and K_b the body coefficient. The image rotors of the
    neighbours add to the single-rotor term, so the effect grows as the arms fold: the rotors
    come closer (d shrinks) and lower (z shrinks), as the paper's §IV-E observed.
    """
    z = height_m
    if z <= 0.0:
        return GROUND_EFFECT_MAX
    # math.pow, not **: the same libm pow, which a compiled build (make compiled) calls unboxed.
    r2 = math.pow(rotor_radius_m, 2.0)
    d2 = math.pow(rotor_spacing_m, 2.0)
    b2 = math.pow(body_distance_m, 2.0)
    four_z2 = 4.0 * z * z
    denominator = (1.0 - math.pow(rotor_radius_m / (4.0 * z), 2.0)
                   - r2 * z / math.sqrt(math.pow(d2 + four_z2, 3.0))
                   - 0.5 * r2 * z / math.sqrt(math.pow(2.0 * d2 + four_z2, 3.0))
                   - 2.0 * r2 * z * body_coefficient / math.sqrt(math.pow(b2 + four_z2, 3.0)))
    return GROUND_EFFECT_MAX if denominator <= 1.0 / GROUND_EFFECT_MAX else 1.0 / denominator


def interaction_severity(tip_gap_m: float, prop_diameter_m: float, decay_diameters: float) -> float:
    """How strongly two side-by-side rotors interact, 1 at touching tips, → 0 far apart.

    s = exp(−(gap / D) / λ). Zhou, Ning, Li & Hu (2017, AIAA 2017-3744, "An experimental
    investigation on rotor-to-rotor interactions of small UAV propellers") measured, for
    side-by-side propellers, a mean thrust loss of a few percent and thrust fluctuations that
    grow steeply as the tip gap falls below about one diameter; the exponential in gap/D with
    decay λ reproduces that trend. λ and the loss and fluctuation scales are assumptions.
    """
    gap_ratio = max(0.0, tip_gap_m) / prop_diameter_m
    return math.exp(-gap_ratio / decay_diameters)


def gauss_markov_coefficients(dt_s: float, corner_hz: float) -> tuple[float, float]:
    """Discrete first-order Gauss–Markov (Ornstein–Uhlenbeck) process x ← a x + b w, w ~ N(0, 1).

    Band-limited noise with unit variance and a −3 dB corner at `corner_hz`: a = exp(−2π f_c dt),
    b = √(1 − a²). Used for rotor-interaction turbulence and wind gusts (Dryden-like, first order).
    """
    a = math.exp(-2.0 * math.pi * corner_hz * dt_s)
    return a, math.sqrt(1.0 - a * a)
