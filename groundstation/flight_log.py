"""The daemon's flight log (flight.csv, deploy/LOGS.md) read for replay: one small, pure reader.

``read_flight_log(path)`` returns a ``FlightLog`` of numpy arrays, one row per control tick.
Anything that is not such a log is refused with ``FlightLogError`` saying what and where
(``path: ...`` for the file, ``path:line: column: ...`` for a row). Only the columns the replay
shows are required; others (a later version's additions) are ignored.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation.figures import Series

REQUIRED = ("time_s", "mode", "armed", "step_index", "phase", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz",
            "sp_x_m", "sp_y_m", "sp_z_m", "fold_deg", "fold_cmd_deg", "mass_est_kg", "fd_x_n", "fd_y_n", "fd_z_n",
            "td_x_nm", "td_y_nm", "td_z_nm", "failsafe", "events")
TEXT = ("mode", "phase", "failsafe", "events")
OPTIONAL_NUMERIC = ("battery_v",)


class FlightLogError(ValueError):
    """A file that is not a readable flight log; the text says where."""


@dataclass(frozen=True, slots=True)
class FlightLog:
    path: str
    time_s: np.ndarray
    mode: tuple[str, ...]
    armed: np.ndarray
    step_index: np.ndarray
    phase: tuple[str, ...]
    position_w_m: np.ndarray  # (N, 3)
    attitude_wxyz: np.ndarray  # (N, 4)
    setpoint_w_m: np.ndarray  # (N, 3)
    fold_deg: np.ndarray
    fold_cmd_deg: np.ndarray
    mass_est_kg: np.ndarray
    force_w_n: np.ndarray
    torque_b_nm: np.ndarray
    events: tuple[tuple[float, str], ...]  # (time_s, "severity: text") in log order

    @property
    def start_s(self) -> float:
        return float(self.time_s[0])

    @property
    def end_s(self) -> float:
        return float(self.time_s[-1])

    def index_at(self, t_s: float) -> int:
        """The row shown at log time ``t_s``: the last one at or before it (clamped to the log)."""
        k = int(np.searchsorted(self.time_s, t_s, side="right")) - 1
        return min(max(k, 0), len(self.time_s) - 1)

    @property
    def mission_start_s(self) -> float:
        """Mission time zero: the first row of a mission step, else the first armed row, else the start."""
        for mask in (self.step_index >= 0, self.armed > 0):
            hits = np.flatnonzero(mask)
            if len(hits):
                return float(self.time_s[hits[0]])
        return self.start_s

    @property
    def flight_window_s(self) -> tuple[float, float]:
        """Log times from 2 s before the first armed row to 2 s after the last (the whole log if never armed)."""
        armed = np.flatnonzero(self.armed > 0)
        if not len(armed):
            return self.start_s, self.end_s
        return (max(self.start_s, float(self.time_s[armed[0]]) - 2.0), min(self.end_s, float(self.time_s[armed[-1]]) + 2.0))

    def series(self, from_s: float = -math.inf, to_s: float = math.inf) -> Series:
        """The figures' series of the rows with ``from_s <= time_s <= to_s``."""
        k = (self.time_s >= from_s) & (self.time_s <= to_s)
        return Series(self.time_s[k], self.position_w_m[k], self.setpoint_w_m[k], self.fold_deg[k], self.fold_cmd_deg[k],
                      self.mass_est_kg[k], self.force_w_n[k], self.torque_b_nm[k])


def _number(text: str, path: str, line: int, column: str) -> float:
    if text == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise FlightLogError(f"{path}:{line}: column {column}: {text[:40]!r} is not a number") from None


def read_flight_log(path: str | Path) -> FlightLog:
    name = str(path)
    try:
        handle = open(path, newline="", encoding="utf-8")
    except OSError as exc:
        raise FlightLogError(f"{name}: cannot open: {exc.strerror or exc}") from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = next(reader)
        except StopIteration:
            raise FlightLogError(f"{name}: empty file, not a flight log (flight.csv, deploy/LOGS.md)") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise FlightLogError(f"{name}:1: not a flight log (flight.csv, deploy/LOGS.md): not CSV text ({exc})") from None
        missing = [c for c in REQUIRED if c not in header]
        if missing:
            shown = ",".join(header)[:80]
            raise FlightLogError(f"{name}:1: not a flight log (flight.csv, deploy/LOGS.md): the header lacks "
                                 f"{', '.join(missing[:6])}{' …' if len(missing) > 6 else ''} (it begins {shown!r})")
        col = {c: header.index(c) for c in REQUIRED}
        numeric = [c for c in REQUIRED if c not in TEXT]
        values: dict[str, list[float]] = {c: [] for c in numeric}
        texts: dict[str, list[str]] = {c: [] for c in TEXT}
        events: list[tuple[float, str]] = []
        line = 1
        previous = -math.inf
        try:
            for row in reader:
                line += 1
                if len(row) != len(header):
                    raise FlightLogError(f"{name}:{line}: {len(row)} fields, the header has {len(header)}")
                for c in numeric:
                    values[c].append(_number(row[col[c]], name, line, c))
                for c in TEXT:
                    texts[c].append(row[col[c]])
                t = values["time_s"][-1]
                if not math.isfinite(t):
                    raise FlightLogError(f"{name}:{line}: column time_s: no time")
                if t < previous:
                    raise FlightLogError(f"{name}:{line}: column time_s: {t} is before the previous row's {previous} "
                                         "(the clock stepped back: split the log there)")
                previous = t
                if row[col["events"]]:
                    events.extend((t, e.strip()) for e in row[col["events"]].split(" | ") if e.strip())
        except csv.Error as exc:
            raise FlightLogError(f"{name}:{line}: not CSV: {exc}") from None
        except UnicodeDecodeError as exc:
            raise FlightLogError(f"{name}:{line}: not UTF-8 text: {exc}") from None
    if line == 1:
        raise FlightLogError(f"{name}: a header and no rows: the run logged nothing")
    a = {c: np.array(v, dtype=float) for c, v in values.items()}

    def stack(*cols: str) -> np.ndarray:
        return np.stack([a[c] for c in cols], axis=1)

    return FlightLog(
        path=name, time_s=a["time_s"], mode=tuple(texts["mode"]), armed=a["armed"],
        step_index=np.nan_to_num(a["step_index"], nan=-1.0).astype(int), phase=tuple(texts["phase"]),
        position_w_m=stack("x_m", "y_m", "z_m"), attitude_wxyz=stack("qw", "qx", "qy", "qz"),
        setpoint_w_m=stack("sp_x_m", "sp_y_m", "sp_z_m"), fold_deg=a["fold_deg"], fold_cmd_deg=a["fold_cmd_deg"],
        mass_est_kg=a["mass_est_kg"], force_w_n=stack("fd_x_n", "fd_y_n", "fd_z_n"),
        torque_b_nm=stack("td_x_nm", "td_y_nm", "td_z_nm"), events=tuple(events))
