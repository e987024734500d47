"""The paper's figures as the panel draws them (pure data, plus the one builder of the uPlot widgets).

Position error |p − p_d|, altitude z with z_d, fold α with its command, the mass estimate m̂ and
the disturbance estimates f̂_d (world) and τ̂_d (body), against time in mission time. The same
``figure_data`` feeds the live Plots tab (``FlightRecord``: the current flight or the last one)
and the replay of a flight log, so the two show the same thing for the same flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

import companion.links.zenoh_contract as zc

MAX_POINTS = 600  # per series sent to the browser
RECORD_PERIOD_S = 0.05  # the live record keeps a sample every 50 ms (20 Hz)
MAX_RECORD = 4000  # samples a flight record holds (200 s at 20 Hz; a longer flight is thinned, never cut)
RGB = ("#d62728", "#2ca02c", "#1f77b4")
FIGURES: dict[str, tuple[str, tuple[str, ...], tuple[str, ...]]] = {
    "error": ("position error (m)", ("|p − p_d|",), ("#d62728",)),
    "altitude": ("altitude (m)", ("z", "z_d"), ("#1f77b4", "#999999")),
    "fold": ("fold angle (deg)", ("α", "α command"), ("#9467bd", "#999999")),
    "mass": ("mass estimate m̂ (kg)", ("m̂",), ("#ff7f0e",)),
    "force": ("force disturbance f̂_d (N, world)", ("x", "y", "z"), RGB),
    "torque": ("torque disturbance τ̂_d (N m, body)", ("x", "y", "z"), RGB),
}


@dataclass(frozen=True, slots=True)
class Series:
    """A flight's series, one row per sample (time in s on the vehicle's clock)."""

    time_s: np.ndarray
    position_w_m: np.ndarray  # (N, 3)
    setpoint_w_m: np.ndarray  # (N, 3)
    fold_deg: np.ndarray
    fold_cmd_deg: np.ndarray
    mass_estimate_kg: np.ndarray
    force_w_n: np.ndarray  # (N, 3)
    torque_b_nm: np.ndarray  # (N, 3)


def figure_data(s: Series, t0_s: float, max_points: int = MAX_POINTS) -> dict[str, tuple[np.ndarray, ...]]:
    """uPlot data per figure: x = time − ``t0_s``, decimated to at most ``max_points`` (NaN: a gap)."""
    n = len(s.time_s)
    idx = np.arange(n) if n <= max_points else np.linspace(0, n - 1, max_points).round().astype(int)
    x = s.time_s[idx] - t0_s
    pos, sp = s.position_w_m[idx], s.setpoint_w_m[idx]
    err = np.linalg.norm(pos - sp, axis=1)
    f, tq = s.force_w_n[idx], s.torque_b_nm[idx]
    return {
        "error": (x, err),
        "altitude": (x, pos[:, 2], sp[:, 2]),
        "fold": (x, s.fold_deg[idx], s.fold_cmd_deg[idx]),
        "mass": (x, s.mass_estimate_kg[idx]),
        "force": (x, f[:, 0], f[:, 1], f[:, 2]),
        "torque": (x, tq[:, 0], tq[:, 1], tq[:, 2]),
    }


def series_of(samples: list[zc.Telemetry]) -> Series:
    """A ``Series`` of telemetry samples."""
    return Series(
        np.array([x.time_s for x in samples], dtype=float),
        np.array([x.position_w_m for x in samples], dtype=float).reshape(-1, 3),
        np.array([x.setpoint_w_m for x in samples], dtype=float).reshape(-1, 3),
        np.degrees([x.fold_rad for x in samples]).astype(float),
        np.degrees([x.fold_command_rad for x in samples]).astype(float),
        np.array([x.mass_estimate_kg for x in samples], dtype=float),
        np.array([x.force_disturbance_w_n for x in samples], dtype=float).reshape(-1, 3),
        np.array([x.torque_disturbance_b_nm for x in samples], dtype=float).reshape(-1, 3))


@dataclass(slots=True)
class FlightRecord:
    """One vehicle's current flight (armed → disarmed) or its last one, sampled at 20 Hz.

    ``t0_s`` is mission time zero: the start of the first mission flown in the flight, else the
    arming. Before any flight it is empty and ``ground`` holds the newest samples on the ground.
    """

    samples: list = field(default_factory=list)
    armed_s: float = math.nan
    mission_start_s: float = math.nan
    mission_name: str = ""
    flying: bool = False
    ground: list = field(default_factory=list)
    last_fed_s: float = -math.inf
    period_s: float = RECORD_PERIOD_S

    def feed(self, t: zc.Telemetry) -> None:
        if t.time_s <= self.last_fed_s:
            return
        if t.armed and not self.flying:
            self.samples, self.flying, self.period_s = [], True, RECORD_PERIOD_S
            self.armed_s, self.mission_start_s, self.mission_name = t.time_s, math.nan, ""
        if self.flying:
            if t.mission_name and math.isnan(self.mission_start_s) and t.step_index >= 0:
                self.mission_start_s, self.mission_name = t.time_s, t.mission_name
            if not self.samples or t.time_s - self.samples[-1].time_s >= self.period_s or not t.armed:
                self.samples.append(t)
                if len(self.samples) > MAX_RECORD:  # a long flight: keep every other sample, half as often
                    self.samples, self.period_s = self.samples[::2], self.period_s * 2.0
            if not t.armed:
                self.flying = False
        elif not self.samples:
            if not self.ground or t.time_s - self.ground[-1].time_s >= RECORD_PERIOD_S:
                self.ground.append(t)
                if len(self.ground) > 400:  # 20 s
                    del self.ground[:-400]
        self.last_fed_s = t.time_s

    @property
    def t0_s(self) -> float:
        return self.mission_start_s if math.isfinite(self.mission_start_s) else self.armed_s

    def title(self) -> str:
        if not self.samples:
            return "on the ground (no flight yet): t in s before now"
        what = f"mission '{self.mission_name}'" if self.mission_name else "flight"
        zero = "mission start" if self.mission_name else "arming"
        return f"{'current' if self.flying else 'last'} {what}: t in s from {zero}"

    def data(self) -> dict[str, tuple[np.ndarray, ...]] | None:
        if self.samples:
            return figure_data(series_of(self.samples), self.t0_s)
        if len(self.ground) >= 2:
            return figure_data(series_of(self.ground), self.ground[-1].time_s)
        return None


def x_range(x: np.ndarray, step_s: float = 10.0) -> tuple[float, float]:
    """The plots' x range for data ``x``: from its first sample to its last rounded up to ``step_s``,
    so a growing flight changes the range every ``step_s`` only."""
    lo = float(np.floor(x[0])) if len(x) else 0.0
    hi = float(np.ceil((x[-1] + 1e-9) / step_s) * step_s) if len(x) else step_s
    return lo, max(hi, lo + 1.0)


def x_scales(lo_hi: tuple[float, float]) -> dict:
    # x is mission time, not a UNIX time (uPlot's default x scale is temporal). A fixed range: viser's
    # uPlot keeps the relative x bounds across data pushes otherwise, which drifts when pushes are fast.
    return {"x": {"time": False, "range": (float(lo_hi[0]), float(lo_hi[1]))}}


def add_figure_plots(gui, lo_hi: tuple[float, float] = (0.0, 10.0)) -> dict:
    """The six uPlot widgets in ``gui`` (a server's or a client's), by figure name."""
    plots = {}
    for name, (title, labels, colours) in FIGURES.items():
        series = ({"label": "t (s)"},) + tuple({"label": lab, "stroke": c, "width": 1.5} for lab, c in zip(labels, colours))
        data = (np.zeros(2),) + tuple(np.zeros(2) for _ in labels)
        plots[name] = gui.add_uplot(data, series, title=title, aspect=2.0, scales=x_scales(lo_hi))
    return plots


def set_figure_data(plots: dict, data: dict, lo_hi: tuple[float, float]) -> None:
    """Push ``figure_data`` to the widgets, changing their x range only when ``lo_hi`` changed."""
    for name, values in data.items():
        plot = plots[name]
        scales = x_scales(lo_hi)
        if plot.scales != scales:
            plot.scales = scales
        plot.data = values
