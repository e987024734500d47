"""The board's ESC outputs as the real Arduino drives them: update instants and pulse widths.

The one place of the pulse mapping. The flight core commands rotor speeds ω; the link sends
each as an ESC throttle t = ω / ω_max in 0..1 (`companion.vehicle.throttle_from_speed`, linear,
an assumption of a calibrated ESC), and the board turns t into a pulse of
`ESC_MIN_US + t · (ESC_MAX_US − ESC_MIN_US)` µs, 1000–2000 µs (deploy/arduino/PROTOCOL.md,
`companion.links.arduino.ESC_MIN_US` / `ESC_MAX_US`). A disarmed command, or a tripped motor
watchdog, is 1000 µs: rotors stopped. The ESC reads the width back as the same linear map.

Two effects of the real board, both off by default (`sim_bridge.config.EscConfig`):
- refresh: an ESC takes a new width only at its update instants, `refresh_hz` apart from a
  seeded random phase (the Servo library of the shipped sketch: one frame every 20 ms), and
  holds it in between (sample-and-hold of the board's command at those instants);
- resolution: the width is a whole number of `pulse_step_us` (the Servo library writes
  microseconds).
The fold servo's command passes through unchanged (its own slew dominates a 20 ms frame).
"""

from __future__ import annotations

from mypy_extensions import mypyc_attr

from companion import vehicle as vm
from companion.links.arduino import ESC_MAX_US, ESC_MIN_US
from companion.messages import ActuatorCommand
from sim_bridge.config import EscConfig
from sim_bridge.noise import NormalStream


def pulse_us(params: vm.VehicleParams, omega_rad_s: float, armed: bool = True) -> float:
    """The pulse width (µs) the board writes for a rotor-speed command (1000 µs when disarmed)."""
    if not armed:
        return float(ESC_MIN_US)
    return ESC_MIN_US + vm.throttle_from_speed(params, omega_rad_s) * (ESC_MAX_US - ESC_MIN_US)


def speed_from_pulse(params: vm.VehicleParams, width_us: float) -> float:
    """The rotor-speed command an ESC reads from a pulse width (the inverse of `pulse_us`)."""
    return vm.speed_from_throttle(params, (width_us - ESC_MIN_US) / (ESC_MAX_US - ESC_MIN_US))


@mypyc_attr(serializable=True)
class Esc:
    """Four ESCs behind the board: what reaches the rotors of the command the board holds.

    Call `output(now, command)` once per plant step with the board's command at `now`.
    """

    def __init__(self, params: vm.VehicleParams, config: EscConfig, noise: NormalStream) -> None:
        if config.refresh_hz < 0.0 or config.pulse_step_us < 0.0:
            raise ValueError(f"ESC refresh_hz and pulse_step_us must not be negative, got {config}")
        self.params = params
        self.config = config
        self.period_s = 1.0 / config.refresh_hz if config.refresh_hz > 0.0 else 0.0
        self.phase_s = noise.uniform() * self.period_s  # the first frame: a random phase
        self.next_update_s = self.phase_s
        self._frames = 0
        self.updates: list[float] = []  # times of the ESC updates (for tests and plots)
        self._held = ActuatorCommand((0.0, 0.0, 0.0, 0.0), 0.0, False)

    def read(self, command: ActuatorCommand) -> tuple[tuple[float, float, float, float], bool]:
        """The rotor speeds the ESCs read from the board's pulses for `command` (quantised if set)."""
        step = self.config.pulse_step_us
        if step <= 0.0:
            return command.rotor_speed_rad_s, command.armed
        params = self.params
        speeds = tuple(speed_from_pulse(params, round(pulse_us(params, w, command.armed) / step) * step)
                       for w in command.rotor_speed_rad_s)
        return speeds, command.armed  # type: ignore[return-value]

    def output(self, now: float, command: ActuatorCommand) -> ActuatorCommand:
        if self.period_s == 0.0:
            speeds, armed = self.read(command)
            return ActuatorCommand(speeds, command.fold_servo_rad, armed)
        if now + 1e-12 >= self.next_update_s:
            while self.next_update_s <= now + 1e-12:
                self._frames += 1
                self.next_update_s = self.phase_s + self._frames * self.period_s  # k·T, no running sum
            speeds, armed = self.read(command)
            self._held = ActuatorCommand(speeds, 0.0, armed)
            self.updates.append(now)
        held = self._held
        return ActuatorCommand(held.rotor_speed_rad_s, command.fold_servo_rad, held.armed)
