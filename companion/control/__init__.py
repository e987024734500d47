"""Control laws of the flight core (paper §III): pure, no I/O, no clock.

- `observer`   momentum-based disturbance observer (eqs. 9–12)
- `asmc`       cascade adaptive sliding-mode controller (eqs. 13–24)
- `attitude`   desired attitude from force and heading (Lee 2010); Euler model W, B, C
- `mixer`      fold-aware allocation with prioritised desaturation
- `baselines`  PX4-like cascaded PID; asmc-nodob is the ASMC with the observer off
- `gains`      gains bound from `deploy/gains.toml`
- `controller` `make_controller(name, params, gains)` → `.update(now_s, state, setpoint, fold_rad)`
"""

from companion.control.controller import CONTROLLER_NAMES, Controller, make_controller
from companion.control.gains import ControlGains, load_gains
from companion.control.types import ControlOutput, Setpoint, VehicleState

__all__ = ["CONTROLLER_NAMES", "Controller", "ControlGains", "ControlOutput", "Setpoint", "VehicleState",
           "load_gains", "make_controller"]
