"""A flight log (``flight.csv`` or ``flight.ulg``, deploy/LOGS.md) drawn in the manner of the paper's figures.

    python -m sim_bridge.logplot logs/2026-12-12T10-00-00_mq1/flight.csv flight.png
    mq-sim plot logs/2026-12-12T10-00-00_mq1/flight.ulg --out flight.png

Three panels against time since the log's start: the position error (estimate − setpoint)
per axis while the controller flies, the fold angle, and the mass estimate m̂; the instants
where the fold command starts to move are marked t1, t2, … on every panel. The same plot for
a flight in the lab and one in simulation (which also draws the true fold angle).
The CSV is read with the csv module, the ULog with companion/links/ulog.py (its topics become the
CSV's columns); matplotlib is imported only when a figure is drawn.
"""

from __future__ import annotations

import csv
import os
import sys

import numpy as np

from companion.links.ulog import MAGIC, read_ulog

_TEXT_COLUMNS = ("mode", "phase", "failsafe", "events")
_GROUNDED = ("disarmed", "idle")


def _ulog_columns(data: bytes) -> dict[str, np.ndarray]:
    """A flight.ulg as flight.csv's columns: mq_state per tick, mq_control / mq_truth matched by time (NaN else)."""
    topics, _, info = read_ulog(data)
    state = topics.get("mq_state")
    if state is None:
        raise ValueError("no mq_state topic: not a morphquad flight log")
    stamps = np.array(state["timestamp"], dtype=np.int64)
    out: dict[str, np.ndarray] = {"time_s": stamps / 1e6}
    for name, values in state.items():
        if name != "timestamp" and name not in ("mode", "failsafe"):
            out[name] = np.array(values, dtype=np.float64)
    modes = info.get("mq_modes", "").split(",")
    out["mode"] = np.array([modes[m] if m < len(modes) else "?" for m in state["mode"]], dtype=str)
    for topic, fields in (("mq_control", {"mass_est_kg": "mass_est_kg"}), ("mq_truth", {"fold_deg": "true_fold_deg"})):
        for field, column in fields.items():
            col = np.full(len(stamps), np.nan)
            rows = topics.get(topic)
            if rows and rows["timestamp"]:
                at = np.searchsorted(stamps, np.array(rows["timestamp"], dtype=np.int64))
                ok = (at < len(stamps)) & (stamps[np.minimum(at, len(stamps) - 1)] == np.array(rows["timestamp"]))
                col[at[ok]] = np.array(rows[field], dtype=np.float64)[ok]
            out[column] = col
    return out


def load_flight_log(csv_path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The log's columns by name: text columns as str arrays, the others as floats (empty → NaN).

    A flight.ulg (by its ULog magic) gives the same columns the plot needs. A last row cut short by a
    crash is left out.
    """
    with open(csv_path, "rb") as f:
        head = f.read(len(MAGIC))
    if head == MAGIC:
        with open(csv_path, "rb") as f:
            return _ulog_columns(f.read())
    with open(csv_path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = [row for row in reader if len(row) == len(header)]
    columns = list(zip(*rows)) if rows else [()] * len(header)
    data = {}
    for name, values in zip(header, columns):
        if name in _TEXT_COLUMNS:
            data[name] = np.array(values, dtype=str)
        else:
            data[name] = np.array([v or "nan" for v in values], dtype=str).astype(np.float64)
    return data


def fold_instants(time_s: np.ndarray, fold_cmd_deg: np.ndarray) -> list[float]:
    """The times at which the fold command starts to move: from standing still, or reversing."""
    step = np.diff(fold_cmd_deg)
    direction = np.where(np.abs(step) > 1e-6, np.sign(step), 0.0)
    starts = np.nonzero((direction != 0.0) & (direction != np.concatenate([[0.0], direction[:-1]])))[0]
    return [float(time_s[i]) for i in starts]


def plot_flight_log(csv_path: str | os.PathLike, png_path: str | os.PathLike) -> None:
    """Draw the flight log at `csv_path` into the PNG `png_path` (see the module docstring)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = load_flight_log(csv_path)
    if len(log["time_s"]) == 0:
        raise ValueError(f"{csv_path}: the flight log has no rows")
    t = log["time_s"] - log["time_s"][0]
    err = np.column_stack([log[f"{a}_m"] - log[f"sp_{a}_m"] for a in "xyz"])
    flying = ~np.isin(log["mode"], _GROUNDED)
    if flying.any():  # the setpoint means nothing while the controller does not fly
        err[~flying] = np.nan
    marks = fold_instants(t, log["fold_cmd_deg"])

    fig, axes = plt.subplots(3, 1, figsize=(7.5, 8.0), sharex=True)
    for k, name in enumerate("xyz"):
        axes[0].plot(t, err[:, k], lw=1.0, label=f"e_{name}")
    axes[0].set_ylabel("position error [m]")
    axes[1].plot(t, log["fold_cmd_deg"], "k--", lw=1.0, label="fold command")
    axes[1].plot(t, log["fold_deg"], lw=1.3, label="fold α (estimate)")
    if np.isfinite(log["true_fold_deg"]).any():
        axes[1].plot(t, log["true_fold_deg"], lw=1.0, alpha=0.8, label="fold α (truth)")
    axes[1].set_ylabel("fold [deg]")
    axes[2].plot(t, log["mass_est_kg"], lw=1.3, label="m̂")
    axes[2].set_ylabel("mass estimate [kg]")
    for ax in axes:
        for k, at in enumerate(marks):
            ax.axvline(at, color="0.5", lw=0.8, ls=":")
            if ax is axes[0]:
                ax.annotate(f"t{k + 1}", (at, 1.0), xycoords=("data", "axes fraction"), fontsize=8,
                            ha="center", va="bottom")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time since the log's start [s]")
    peak = np.nanmax(np.linalg.norm(err, axis=1)) if np.isfinite(err).any() else float("nan")
    fig.suptitle(f"{os.path.basename(os.fspath(csv_path))}: {t[-1]:.1f} s, max |e| {peak:.3f} m", fontsize=10)
    fig.tight_layout()
    fig.savefig(png_path, dpi=150)
    plt.close(fig)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python -m sim_bridge.logplot FLIGHT.csv OUT.png")
    plot_flight_log(sys.argv[1], sys.argv[2])
