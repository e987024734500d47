"""One entry point for the flight core: `make_controller(name, params, gains)`.

A controller is a law (the ASMC of eqs. 13–24, the same with the observer off, or the PX4-like
cascaded PID) followed by the fold-aware mixer. Each tick it

1. takes Δt from successive `now_s` (it never reads a clock); the first tick, a repeated or
   earlier time, or a gap over `MAX_TICK_GAP_S` integrate nothing and re-prime differences;
2. looks up J(α) of the model at the current fold (eqs. 3–5, tabulated on a 1° grid at
   construction and interpolated; cached for the last fold angle);
3. runs the law, mixes its thrust and body torque, and hands the wrench the rotors actually
   deliver back to the law (the observer's f_c, τ_c of the next tick, eqs. 9–10).

Pure: no I/O, no clock; the object holds only the controller's own state.
"""

from __future__ import annotations

import functools
import math
from typing import Protocol

import numpy as np

from mypy_extensions import mypyc_attr

from companion.control.asmc import AdaptiveSlidingModeController
from companion.control.baselines import CascadePid
from companion.control.gains import ControlGains
from companion.control.mixer import Mixer
from companion.control.types import ControlOutput, Setpoint, VehicleState
from companion.fold_table import FoldTable, grid_nodes
from companion.messages import Vec3
from companion.vehicle import VehicleParams, mass_properties, rotor_positions_b_m

#: The names `make_controller` accepts.
CONTROLLER_NAMES = ("asmc", "asmc-nodob", "pid")
#: A longer pause between ticks than this is treated like the first tick (no integration).
MAX_TICK_GAP_S = 0.1


class ControlLaw(Protocol):
    """What `Controller` needs from a law (ASMC or PID)."""

    @property
    def mass_estimate_kg(self) -> float: ...

    @property
    def mass_resolution_kg(self) -> float:
        """How far the estimate may rest from the mass it sees with no change of mass."""

    @property
    def inertia_estimate_kgm2(self) -> Vec3: ...

    @property
    def disturbance_estimate(self) -> tuple[Vec3, Vec3]: ...

    @property
    def adapting(self) -> bool:
        """The estimates adapted on the last tick."""

    def reset(self) -> None: ...

    def update(self, dt: float, state: VehicleState, setpoint: Setpoint,
               inertia_model_kgm2: Vec3, rotor_height_m: float = 0.0) -> tuple[Vec3, Vec3, Vec3, float]: ...

    def applied(self, thrust_n: float, torque_b_nm: Vec3, saturated: bool) -> None: ...


@functools.lru_cache(maxsize=8)
def _inertia_rows(params: VehicleParams, nodes: int) -> tuple[tuple[float, float, float, float], ...]:
    """diag J and the rotor plane's height above the CoG at each grid node, once per vehicle model:
    a gain change rebuilds the controller on the loop thread, and this table costs ~20 ms here
    (~80 ms on a Pi 4); the model itself changes rarely (disarmed only)."""
    frame = params.frame
    rows = []
    for a in np.linspace(frame.fold_min_rad, frame.fold_max_rad, nodes):
        j = np.diag(mass_properties(params, float(a)).inertia_kgm2)
        h = float(np.mean(rotor_positions_b_m(params, float(a))[:, 2]))
        rows.append((float(j[0]), float(j[1]), float(j[2]), h))
    return tuple(rows)


@mypyc_attr(serializable=True)
class InertiaTable:
    """diag J(α) of the model (eqs. 3–5) on a 1° fold grid, linearly interpolated (error < 4e-5 relative), last angle cached.

    It also holds h(α), the height of the rotor plane above the CoG along body z (eq. 2: folding
    lowers the rotors by l_a sin α and moves the CoG; +2.8 cm stretched, −2.8 cm at 70°): the lever
    of the rotor drag's moment (`rotor_height_m`, after a call at the same fold)."""

    __slots__ = ("_table", "_fold", "_value", "rotor_height_m")

    def __init__(self, params: VehicleParams, grid_deg: float = 1.0) -> None:
        frame = params.frame
        rows = _inertia_rows(params, grid_nodes(frame.fold_min_rad, frame.fold_max_rad, grid_deg))
        self._table = FoldTable(frame.fold_min_rad, frame.fold_max_rad, rows)
        self._fold = math.nan
        self._value: Vec3 = (rows[0][0], rows[0][1], rows[0][2])
        self.rotor_height_m: float = rows[0][3]

    def __call__(self, fold_rad: float) -> Vec3:
        if fold_rad != self._fold:
            j = self._table(fold_rad)
            self._value = (j[0], j[1], j[2])
            self.rotor_height_m = j[3]
            self._fold = fold_rad
        return self._value


@mypyc_attr(serializable=True)
class Controller:
    """A control law and the mixer, ticked with `update(now_s, state, setpoint, fold_rad)`."""

    __slots__ = ("name", "law", "mixer", "_inertia", "_last_now")

    def __init__(self, name: str, law: ControlLaw, mixer: Mixer, inertia: InertiaTable) -> None:
        self.name = name
        self.law = law
        self.mixer = mixer
        self._inertia = inertia
        self._last_now: float | None = None

    def reset(self) -> None:
        """Back to the state after construction: estimates nominal, integrators empty."""
        self.law.reset()
        self._last_now = None

    def update(self, now_s: float, state: VehicleState, setpoint: Setpoint, fold_rad: float) -> ControlOutput:
        """One control tick at time `now_s` (seconds, any epoch) with the fold angle α in radians."""
        last = self._last_now
        dt = 0.0 if last is None else now_s - last
        if not 0.0 < dt <= MAX_TICK_GAP_S:
            dt = 0.0
        self._last_now = now_s
        law = self.law
        inertia = self._inertia
        force, torque, attitude_sp, thrust = law.update(dt, state, setpoint, inertia(fold_rad), inertia.rotor_height_m)
        thrusts, speeds, saturated, applied = self.mixer.mix(thrust, torque, fold_rad)
        law.applied(applied[0], (applied[1], applied[2], applied[3]), saturated)
        force_d, torque_d = law.disturbance_estimate
        return ControlOutput(thrusts, speeds, force, torque, attitude_sp, saturated,
                             law.mass_estimate_kg, law.inertia_estimate_kgm2, force_d, torque_d, law.adapting)


def motor_lag_s(params: VehicleParams) -> float:
    """The rotors' time constant for small changes: the up/down lag ω̇ = e/τ̄ + δ|e| has
    1/τ̄ = (1/τ_up + 1/τ_down)/2 (`sim_bridge.margins`), 36 ms for the model's 30/45 ms."""
    rotor = params.rotor
    return 2.0 / (1.0 / rotor.tau_up_s + 1.0 / rotor.tau_down_s)


def make_controller(name: str, params: VehicleParams, gains: ControlGains | None = None) -> Controller:
    """Build the controller called `name` ("asmc", "asmc-nodob" or "pid") for the vehicle `params`.

    `gains` defaults to the dataclass defaults (the same values as `deploy/gains.toml`).
    An unknown name raises ValueError listing the choices.
    """
    if name not in CONTROLLER_NAMES:
        raise ValueError(f"unknown controller {name!r}; choose one of: {', '.join(CONTROLLER_NAMES)}")
    gains = ControlGains() if gains is None else gains
    mass = params.mass_kg
    mixer = Mixer(params, gains.mixer.yaw_collective_margin, rp_collective_margin=gains.mixer.rp_collective_margin)
    if name == "pid":
        law: ControlLaw = CascadePid(gains.pid, mass)
    else:
        rotor = params.rotor
        law = AdaptiveSlidingModeController(gains.asmc, gains.observer, mass, use_observer=(name == "asmc"),
                                            thrust_full_n=4.0 * mixer.thrust_max_n,
                                            actuation_delay_s=gains.asmc.actuation_transport_delay_s
                                            + 0.5 / rotor.esc_refresh_hz,
                                            motor_lag_s=motor_lag_s(params))
    return Controller(name, law, mixer, InertiaTable(params))
