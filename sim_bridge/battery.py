"""The simulated flight battery: a 3S LiPo whose voltage follows the charge used and the current drawn.

    V = n · OCV(SoC) − I · R,   I = P / V,   dSoC/dt = −I / C

- OCV(SoC): the resting voltage of one LiPo cell against its state of charge, the curve that
  RC battery guides publish (4.20 V full, a long plateau near 3.8 V, a knee below ~10 % and
  3.27 V empty), tabulated every 5 % and interpolated linearly;
- the load is a constant power (ESCs and regulators draw what they need whatever the
  voltage), so the current rises as the voltage sags: I solves V² − n·OCV·V + P·R = 0;
- P = Σ τ_i ω_i / η + P_avionics: the rotors' shaft power (drag torque k_m ω² times ω,
  the plant's own rotor model) through the motor and ESC efficiency, plus the Pi, the
  Arduino and the idle servo;
- R is the pack's internal resistance; the sag under load is what the Arduino measures.

A fault can add an extra sag (`sag_v`: a damaged cell, a cold pack, a loose connector).
The motors' top speed does not follow the voltage here (a speed-controlled ESC with
headroom); the flight core only reads the voltage.

Defaults: the pack of deploy/vehicle.toml ("a ~3S 1300 mAh pack"); 15 mΩ per cell is a
typical figure for a small 45–75C pack; 75 % motor+ESC efficiency and 5 W of avionics
(a Raspberry Pi 4B under load draws 4–6 W) are assumptions. At hover (~160 W of shaft
power) the pack gives ~19 A, ~14C: a 1300 mAh pack flies for about four minutes.

Pure and deterministic: `step(dt_s, shaft_power_w)` with no clock and no randomness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mypy_extensions import mypyc_attr

#: Resting voltage of one LiPo cell at 0 %, 5 %, … 100 % charge (a commonly published table).
CELL_OCV_V: tuple[float, ...] = (
    3.27, 3.61, 3.69, 3.71, 3.73, 3.75, 3.77, 3.79, 3.80, 3.82, 3.84,
    3.85, 3.87, 3.91, 3.95, 3.98, 4.02, 4.08, 4.11, 4.15, 4.20)


def cell_ocv_v(charge: float) -> float:
    """Open-circuit voltage of one cell at `charge` (0–1, clamped), by linear interpolation."""
    x = min(max(charge, 0.0), 1.0) * (len(CELL_OCV_V) - 1)
    i = min(int(x), len(CELL_OCV_V) - 2)
    f = x - i
    return CELL_OCV_V[i] + f * (CELL_OCV_V[i + 1] - CELL_OCV_V[i])


@mypyc_attr(serializable=True)
@dataclass(frozen=True, slots=True)
class BatteryConfig:
    cells: int = 3  # 3S
    capacity_ah: float = 1.3  # deploy/vehicle.toml: "a ~3S 1300 mAh pack"
    internal_resistance_ohm: float = 0.045  # the pack: 3 × 15 mΩ
    propulsion_efficiency: float = 0.75  # shaft power / electrical power of motor + ESC; assumption
    avionics_w: float = 5.0  # Raspberry Pi 4B, Arduino Nano, idle servo; assumption
    initial_charge: float = 1.0  # a freshly charged pack


@mypyc_attr(serializable=True)
class Battery:
    """One pack. `step` it with the rotors' shaft power; read `voltage_v`, `current_a`, `charge`."""

    def __init__(self, config: BatteryConfig = BatteryConfig()) -> None:
        if config.cells < 1 or not config.capacity_ah > 0.0 or config.internal_resistance_ohm < 0.0 \
                or not 0.0 < config.propulsion_efficiency <= 1.0:
            raise ValueError(f"battery: cells ≥ 1, capacity > 0, resistance ≥ 0 and efficiency in (0, 1], got {config}")
        self.config = config
        self.charge = min(max(config.initial_charge, 0.0), 1.0)
        self.sag_v = 0.0  # extra drop from a fault (sim_bridge/faults.py)
        self.current_a = 0.0
        self.used_ah = 0.0
        self.voltage_v = self._terminal(config.avionics_w)

    @property
    def resting_v(self) -> float:
        return self.config.cells * cell_ocv_v(self.charge)

    def _terminal(self, power_w: float) -> float:
        """Terminal voltage under a constant-power load, and the current it sets (stored)."""
        ocv = self.resting_v
        r = self.config.internal_resistance_ohm
        disc = ocv * ocv - 4.0 * power_w * r
        # Beyond the pack's maximum power (disc < 0) the voltage collapses to half the OCV.
        v = 0.5 * (ocv + math.sqrt(disc)) if disc > 0.0 else 0.5 * ocv
        self.current_a = power_w / v if v > 0.0 else 0.0
        return max(0.0, v - self.sag_v)

    def step(self, dt_s: float, shaft_power_w: float) -> None:
        """Draw `shaft_power_w` of rotor shaft power (plus the avionics) for `dt_s` seconds."""
        cfg = self.config
        power = max(shaft_power_w, 0.0) / cfg.propulsion_efficiency + cfg.avionics_w
        self.voltage_v = self._terminal(power)
        used = self.current_a * dt_s / 3600.0
        self.used_ah += used
        self.charge = max(0.0, self.charge - used / cfg.capacity_ah)

    def swap(self, charge: float = 1.0) -> None:
        """A fresh pack (between flights in the soak test)."""
        self.charge = min(max(charge, 0.0), 1.0)
        self.used_ah = 0.0
        self.voltage_v = self._terminal(self.config.avionics_w)
