"""A flight log (``flight.csv``, deploy/LOGS.md) drawn in the manner of the paper's figures.

    python -m sim_bridge.logplot logs/2026-12-12T10-00-00_mq1/flight.csv flight.png

Three panels against time since the log's start: the position error (estimate − setpoint)
per axis while the controller flies, the fold angle, and the mass estimate m̂; the instants
where the fold command starts to move are marked t1, t2, … on every panel. The same plot for
a flight in the lab and one in simulation (which also draws the true fold angle).
The CSV is read with the csv module; matplotlib is imported only when a figure is drawn.
"""

from __future__ import annotations

import csv
import os
import sys

import numpy as np

_TEXT_COLUMNS = ("mode", "phase", "failsafe", "events")
_GROUNDED = ("disarmed", "idle")


def load_flight_log(csv_path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The log's columns by name: text columns as str arrays, the others as floats (empty → NaN).

    A last row cut short by a crash is left out.
    """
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
